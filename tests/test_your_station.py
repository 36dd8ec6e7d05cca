"""Any station file, any scenario sets, end to end: where the outputs go, what the caches are keyed on,
what a bad argument says. (The whole pipeline on examples/small_station.toml runs in ``make test``:
``python -m ems_core reproduce --profile quick --station examples/small_station.toml``.)"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ems_core import assess, experiment, paths
from ems_core.beyond import traces
from ems_core.cli import main
from ems_core.profiles import QUICK, ScenarioSizes, with_imported_sets
from ems_core.scenarios import ScenarioFileError, ScenarioSet, load_or_make_sets, make_sets
from ems_core.station import default_station, load_station, station_from

EXAMPLE = paths.PROJECT_DIR / "examples" / "small_station.toml"
SIZES = ScenarioSizes(n_optimization=30, n_assessment=12, n_atoms=4, seed=3)


def test_the_shipped_station_has_no_run_tag_and_any_changed_value_has_one():
    st = default_station()
    assert st.run_tag is None and station_from(None).run_tag is None and station_from("").run_tag is None
    other = st.replace(battery__capacity_kwh=st.battery.capacity_kwh + 1.0)
    assert other.run_tag is not None and other.run_tag.startswith("paris-like-default-station-")
    assert other.run_tag != st.replace(battery__capacity_kwh=st.battery.capacity_kwh + 2.0).run_tag


def test_a_provenance_note_does_not_fork_the_outputs_but_a_value_does(tmp_path):
    st = load_station(EXAMPLE)
    text = EXAMPLE.read_text().replace("half the default's 80 kWh", "another comment")
    (tmp_path / "a.toml").write_text(text.replace('source = "examples/small_station.toml: a smaller battery',
                                                  'source = "another note: a smaller battery'))
    assert load_station(tmp_path / "a.toml").run_tag == st.run_tag
    (tmp_path / "b.toml").write_text(text.replace("capacity_kwh = 40.0", "capacity_kwh = 41.0"))
    assert load_station(tmp_path / "b.toml").run_tag != st.run_tag


def test_outputs_of_another_station_go_to_its_own_folder_never_figures():
    st = load_station(EXAMPLE)
    figures, exports = experiment.output_dirs(QUICK, st, assess.STRATEGIES)
    base = paths.BUILD_DIR / "quick" / "runs" / st.run_tag
    assert (figures, exports) == (base / "figures", base / "exports")
    assert figures == paths.figures_dir("quick", st.run_tag)  # the folder its notebooks write
    paper_figures, _ = experiment.output_dirs(dataclasses.replace(QUICK, name="paper"), st, assess.STRATEGIES)
    assert paths.PAPER_FIGURES_DIR not in paper_figures.parents and paper_figures != paths.PAPER_FIGURES_DIR
    # the shipped station, given explicitly, is the canonical run
    assert experiment.output_dirs(QUICK, default_station(), assess.STRATEGIES)[0] == paths.figures_dir("quick")


@pytest.mark.parametrize("tag", ["", "../x", ".hidden", "a/b"])
def test_a_run_folder_needs_a_plain_tag(tag):
    with pytest.raises(ValueError, match="run tag"):
        paths.run_dir("quick", tag)


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Sets written by `scenarios import` from a trace file of generated days."""
    st = default_station()
    opt, ass = make_sets(st, SIZES)
    days = ScenarioSet(np.vstack([opt.braking_kwh, ass.braking_kwh]), "optimization", SIZES.seed, (), opt.generator,
                       st.name)
    d = tmp_path_factory.mktemp("imported")
    path = traces.write_traces(days, d / "t.csv", "wide")
    result = traces.import_traces(path, st, n_atoms=SIZES.n_atoms, seed=11)
    traces.save_imported(result, d / "sets")
    return d / "sets", result


def test_imported_sets_replace_the_generated_ones_and_key_every_cache(imported):
    folder, result = imported
    prof = with_imported_sets(QUICK, folder)
    assert (prof.scenarios.n_optimization, prof.scenarios.n_assessment) == (result.optimization.n, result.assessment.n)
    opt, ass = load_or_make_sets(default_station(), prof)
    assert np.array_equal(opt.braking_kwh, result.optimization.braking_kwh)
    assert np.array_equal(ass.braking_kwh, result.assessment.braking_kwh)
    # chunk keys and the λ key read the scenarios section: the imported sets' checksums are in them
    st = default_station().to_dict()
    assert assess.chunk_key("sdpo", st, prof) != assess.chunk_key("sdpo", st, QUICK)
    assert assess.chunk_key("reference", st, prof) == assess.chunk_key("reference", st, QUICK)  # reads no set
    assert not experiment.is_canonical(prof, None, assess.STRATEGIES)


def test_imported_sets_changed_after_setup_or_of_another_T_are_refused(imported, tmp_path):
    folder, result = imported
    prof = with_imported_sets(QUICK, folder)
    moved = tmp_path / "sets"
    moved.mkdir()
    for role, sset in (("optimization", result.assessment), ("assessment", result.assessment)):
        ScenarioSet(sset.braking_kwh, role, None, (), {}, "x").save(moved / f"{role}.npz")
    changed = dataclasses.replace(prof, scenarios=dataclasses.replace(prof.scenarios, imported_dir=str(moved)))
    with pytest.raises(ScenarioFileError, match="changed since"):
        load_or_make_sets(default_station(), changed)
    short = default_station().replace(time__timestep_min=4.0)
    with pytest.raises(ScenarioFileError, match="steps a day"):
        load_or_make_sets(short, prof)


def _mixed(folder, optimization, assessment):
    folder.mkdir()
    optimization.save(folder / "optimization.npz")
    assessment.save(folder / "assessment.npz")
    return folder


def test_sets_of_two_splits_are_refused_with_one_line(imported, tmp_path, capsys):
    """The probe: the optimization set of one import beside the assessment set of another (the same days, split
    with another seed) was assessed, although 7 of its 20 assessment days were optimization days."""
    folder, result = imported
    other = traces.import_traces(result.traces.path, default_station(), n_atoms=SIZES.n_atoms, seed=12)
    shared = set(result.optimization.generator["days"]) & set(other.assessment.generator["days"])
    assert shared  # the fault is there to be found
    mixed = _mixed(tmp_path / "mixed", result.optimization, other.assessment)
    with pytest.raises(ValueError, match="not the two sides of one split"):
        with_imported_sets(QUICK, mixed)
    assert main(["assess", "--scenarios", str(mixed), "--strategies", "greedy"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: imported scenarios:") and err.count("\n") == 1 and "scenarios import" in err
    # one split's key on a set whose record lists an optimization day among its own: refused too
    days = list(result.assessment.generator["days"])
    days[0] = result.optimization.generator["days"][0]
    a = result.assessment
    forged = ScenarioSet(a.braking_kwh, a.role, a.seed_entropy, a.spawn_key, dict(a.generator, days=days), a.station_name, a.key)
    with pytest.raises(ValueError, match="1 of the .* assessment days are optimization days too"):
        with_imported_sets(QUICK, _mixed(tmp_path / "forged", result.optimization, forged))
    # sets that record no split at all are not the two sides of one
    bare = [ScenarioSet(s.braking_kwh, s.role, None, (), {}, "x") for s in (result.optimization, result.assessment)]
    with pytest.raises(ValueError, match="split not recorded"):
        with_imported_sets(QUICK, _mixed(tmp_path / "bare", *bare))
    assert with_imported_sets(QUICK, folder).scenarios.imported_dir == str(folder.resolve())  # one import: accepted


def test_with_imported_sets_names_a_missing_folder(tmp_path):
    with pytest.raises(ValueError, match="scenarios import"):
        with_imported_sets(QUICK, tmp_path / "nothing")
    with pytest.raises(ValueError, match="not found"):
        with_imported_sets(QUICK, tmp_path)


@pytest.mark.parametrize("argv, message", [
    (["assess", "--station", "no/such.toml"], "no/such.toml"),
    (["assess", "--scenarios", "no/such/dir"], "not a folder"),
    (["reproduce", "--station", "no/such.toml"], "no/such.toml"),
])
def test_bad_station_or_scenarios_arguments_are_one_clear_error(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and message in err


def test_a_station_with_operating_costs_runs_without_the_paper_model_only_strategies():
    st = default_station().replace(ventilation__switch_cost_eur=0.01)
    kept, why = assess.applicable_strategies(st)
    assert kept == [s for s in assess.STRATEGIES if s not in assess.PAPER_MODEL_ONLY]
    assert "perfect_foresight" in why and "ventilation.switch_cost_eur" in why
    assert assess.applicable_strategies(default_station()) == (list(assess.STRATEGIES), "")
    # every strategy it can run is its whole run: the station's own folder, the one its notebooks write
    figures, _ = experiment.output_dirs(QUICK, st, assess.STRATEGIES)
    assert figures == paths.figures_dir("quick", st.run_tag)
