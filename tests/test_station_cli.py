"""Station files for users: every problem at once, the commented template, the shipped example."""

import dataclasses
import re

import numpy as np
import pytest

from ems_core import dynamics, paths
from ems_core.beyond import station_file
from ems_core.cli import main
from ems_core.station import (
    Station,
    StationError,
    default_station,
    load_station,
    parameter_names,
    problems,
    validate,
)

EXAMPLE = paths.PROJECT_DIR / "examples" / "small_station.toml"


def _sec(section, **kw):
    return {section: dataclasses.replace(getattr(Station(), section), **kw)}


def _station_without_validation(**sections) -> Station:
    """A Station holding possibly invalid sections, built without running validate (to call problems on it)."""
    s = object.__new__(Station)
    base = Station()
    for f in dataclasses.fields(Station):
        object.__setattr__(s, f.name, sections.get(f.name, getattr(base, f.name)))
    return s


# -- every problem at once ---------------------------------------------------------


def test_every_problem_is_reported_in_one_error_with_its_field():
    changes = {**_sec("air", volume_m3=0.0), **_sec("timetable", price_peak_eur_per_kwh=-0.01),
               **_sec("braking", receptivity_ar=1.0)}
    with pytest.raises(StationError) as e:
        Station(**changes)
    found = e.value.problems
    assert [p.fields for p in found] == [("air.volume_m3",), ("timetable.price_peak_eur_per_kwh",), ("braking.receptivity_ar",)]
    msg = str(e.value)
    assert msg.startswith("3 problems:\n"), msg
    for p in found:
        assert f"  - {p.message}" in msg.splitlines()


def test_a_single_problem_keeps_its_message_alone():
    with pytest.raises(StationError) as e:
        Station(**_sec("air", volume_m3=0.0))
    assert str(e.value) == "air.volume_m3 must be positive, got 0.0"


def test_a_field_of_the_wrong_type_is_reported_once_and_the_others_still_checked():
    s = _station_without_validation(**_sec("battery", capacity_kwh="80", soc_max_kwh=90.0), **_sec("air", volume_m3=-1.0))
    found = problems(s)
    # the window-within-capacity check reads capacity_kwh: skipped, not a TypeError and not a second report
    assert [p.fields for p in found] == [("battery.capacity_kwh",), ("air.volume_m3",)], found
    assert "must be a finite number, got '80' (str)" in found[0].message


BAD_STATIONS = [
    _sec("battery", capacity_kwh=-80.0, soc_min_kwh=60.0, soc_max_kwh=30.0, charge_efficiency=0.0, power_min_kw=5.0),
    _sec("battery", soc_min_kwh=24.0, soc_max_kwh=26.0, initial_soc_kwh=30.0),
    _sec("ventilation", airflow_low_m3s=70.0, efficiency_m3_per_kwh=0.0),
    _sec("air", deposition_per_h=-1.0, generation_ug_h_per_m3=-1.0),
    _sec("timetable", trains_breaks_h=(0.0, 1.26, 1.27, 5.5, 7.0, 9.5, 16.5, 19.5, 21.0, 24.0),
         trains_per_h=(24.0, 10.0, 0.0, 36.0, 64.0, 52.0, 64.0, 44.0, 32.0)),
    _sec("timetable", offpeak_start_h=25.0, offpeak_end_h=-1.0, demand_base_kw=-1.0, outdoor_bumps=((30.0, 0.0, 1.0),)),
    _sec("timetable", outdoor_base_ugm3=-5.0),
    _sec("time", timestep_min=7.0),
    _sec("time", timestep_min=3.0),  # the PM10 step is unstable (optimizers only)
    {"name": "", "provenance": {}, "calibration": 3},
    {"battery": 3, "air": "x"},
]


@pytest.mark.parametrize("changes", BAD_STATIONS)
def test_every_problem_names_each_of_its_fields(changes):
    found = problems(_station_without_validation(**changes), optimizers=True)
    assert found
    names = set(parameter_names()) | {"name", "provenance", "calibration", *(f.name for f in dataclasses.fields(Station))}
    for p in found:
        assert p.fields and set(p.fields) <= names, p
        for f in p.fields:
            assert f in p.message, (f, p.message)


def test_the_battery_window_must_hold_one_step_of_full_power_with_the_numbers():
    """3 kWh window, ±100 kW, Δ = 2 min, ρ = 0.95: a full step stores 100·(1/30)·0.95 = 3.1667 kWh and
    draws 100·(1/30)/0.95 = 3.5088 kWh; the largest powers that fit are 3/((1/30)·0.95) = 94.737 kW
    and 3·0.95·30 = 85.5 kW."""
    s = _station_without_validation(**_sec("battery", soc_min_kwh=24.0, soc_max_kwh=27.0))
    charge, discharge = problems(s)
    assert charge.fields == ("battery.soc_min_kwh", "battery.soc_max_kwh", "battery.power_max_kw")
    assert "cannot hold one step of full power" in charge.message
    assert "battery.power_max_kw=100.0 kW for one step of 2.0 min stores 3.16667 kWh" in charge.message, charge.message
    assert "bring |battery.power_max_kw| down to 94.7368 kW" in charge.message
    assert "battery.power_min_kw=-100.0 kW for one step of 2.0 min draws 3.50877 kWh" in discharge.message, discharge.message
    assert "bring |battery.power_min_kw| down to 85.5 kW" in discharge.message
    with pytest.raises(StationError, match=r"^2 problems:"):
        validate(s)


@pytest.mark.parametrize("power_kw, refused", [(89.0, False), (91.0, True)])
def test_the_full_power_check_is_exact_at_the_boundary(power_kw, refused):
    """Lossless battery, 3 kWh window, Δ = 2 min: one full step is power/30 kWh, so 90 kW is the limit."""
    b = dict(soc_min_kwh=24.0, soc_max_kwh=27.0, charge_efficiency=1.0, discharge_efficiency=1.0,
             power_min_kw=-power_kw, power_max_kw=power_kw)
    found = problems(_station_without_validation(**_sec("battery", **b)))
    assert bool(found) == refused
    if refused:
        assert [p.fields[-1] for p in found] == ["battery.power_max_kw", "battery.power_min_kw"]


def test_a_piece_of_the_trains_profile_shorter_than_a_step_is_reported():
    """0.6 minutes of 10 trains/h between two midpoints (1.25 h and 1.2833 h): no step would ever see it."""
    s = _station_without_validation(**BAD_STATIONS[4])
    (p,) = problems(s)
    assert "the piece [1.26, 1.27) h (timetable.trains_per_h[1] = 10.0) holds no step's midpoint" in p.message


@pytest.mark.parametrize("minutes, unstable", [(2.5, False), (3.0, True)])
def test_an_unstable_pm10_step_is_a_problem_for_the_optimizers_only(minutes, unstable):
    """Oracle: dynamics.pm10_coefficients and the SDP's stage_data, which refuses A <= 0."""
    from ems_core.dynamics import stage_data

    s = Station(**_sec("time", timestep_min=minutes))  # a valid station either way
    assert problems(s) == []
    found = problems(s, optimizers=True)
    A, _ = dynamics.pm10_coefficients(s)
    assert bool(found) == unstable == bool(A.min() <= 0)
    if unstable:
        (p,) = found
        assert p.optimizers_only
        assert f"A = 1 - Δ·" in p.message and f"= {A.min():.6g} <= 0" in p.message, p.message
        with pytest.raises(ValueError, match="A > 0"):
            stage_data(s)
    else:
        stage_data(s)


# -- the template --------------------------------------------------------------------


def test_every_field_has_a_comment_and_a_unit_that_agrees_with_the_docs():
    comments = station_file.field_comments()
    assert sorted(comments) == sorted(parameter_names())
    assert [k for k, c in comments.items() if not c] == []
    doc_units = {}
    for line in (paths.PROJECT_DIR / "docs" / "station.md").read_text(encoding="utf-8").splitlines():
        m = re.match(r"^\| `([a-z_]+\.[a-z0-9_]+)` \| ([^|]*) \|", line)
        if m:
            doc_units[m[1]] = m[2].strip()
    assert {k: station_file.unit_of(k) for k in parameter_names()} == doc_units


@pytest.mark.parametrize("complete", [False, True])
def test_the_template_loads_as_the_default_station(tmp_path, complete):
    path = station_file.write_template(tmp_path / "mine.toml", complete=complete)
    s, base = load_station(path), default_station()
    assert dataclasses.replace(s, name=base.name) == base
    assert s.provenance == base.provenance
    text = path.read_text(encoding="utf-8")
    comments = station_file.field_comments()
    for key in parameter_names():
        sec, name = key.split(".")
        assert re.search(rf"^{'' if complete else '# '}{name} = ", text, re.M), key
        assert f"# {comments[key]} [{station_file.unit_of(key)}]" in text, key
    assert s.name == (base.name if complete else "mine")


def test_uncommenting_one_line_of_the_template_changes_that_value_only(tmp_path):
    path = station_file.write_template(tmp_path / "mine.toml")
    text = path.read_text(encoding="utf-8")
    assert text.count("\n# capacity_kwh = 80.0\n") == 1
    path.write_text(text.replace("\n# capacity_kwh = 80.0\n", "\ncapacity_kwh = 100.0\n"), encoding="utf-8")
    s, base = load_station(path), default_station()
    assert s.battery.capacity_kwh == 100.0
    assert dataclasses.replace(s, name=base.name, battery=base.battery) == base
    assert s.provenance["battery.capacity_kwh"].status == "choice"
    assert "mine.toml" in s.provenance["battery.capacity_kwh"].source
    assert all(s.provenance[k] == base.provenance[k] for k in parameter_names() if k != "battery.capacity_kwh")


def test_station_new_refuses_to_overwrite_without_force(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    assert main(["station", "new", str(path)]) == 0
    assert path.is_file()
    path.write_text("# my edits\n")
    assert main(["station", "new", str(path)]) == 1
    assert "exists; pass --force" in capsys.readouterr().err
    assert path.read_text() == "# my edits\n"
    assert main(["station", "new", str(path), "--force"]) == 0
    assert load_station(path).battery == default_station().battery
    assert main(["station", "new", str(tmp_path / "no" / "such" / "dir.toml")]) == 1


def test_station_check_prints_a_summary_or_every_problem(tmp_path, capsys):
    assert main(["station", "check", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out.strip()
    assert len(out.splitlines()) == 1 and "valid station 'Small suburban station (example)'" in out, out

    bad = tmp_path / "bad.toml"
    bad.write_text('extends = "default"\n[battery]\nsoc_max_kwh = 27.0\n[braking]\nreceptivity_ar = 1.0\n'
                   '[timetable]\noffpeak_start_h = 25.0\n[time]\ntimestep_min = 3.0\n')
    assert main(["station", "check", str(bad)]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == f"{bad}: 5 problems", lines
    fields = ["braking.receptivity_ar", "timetable.offpeak_start_h", "battery.power_max_kw", "battery.power_min_kw",
              "PM10 step unstable"]
    assert len(lines) == 1 + len(fields)
    for f in fields:
        assert sum(f in ln for ln in lines[1:]) >= 1, (f, lines)


def test_station_check_warns_when_the_soc_window_no_longer_is_the_share_its_comment_says(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    assert main(["station", "new", str(path)]) == 0
    text = path.read_text(encoding="utf-8")
    path.write_text(text.replace("\n# capacity_kwh = 80.0\n", "\ncapacity_kwh = 200.0\n"), encoding="utf-8")
    capsys.readouterr()
    assert main(["station", "check", str(path)]) == 0  # valid: the kWh values are what the model reads
    out = capsys.readouterr().out.splitlines()
    assert "valid station" in out[0] and len(out) == 3, out
    assert "soc_min_kwh = 24 kWh is 12 % of battery.capacity_kwh = 200 kWh, not the 30 %" in out[1]
    assert "set soc_min_kwh = 60, and initial_soc_kwh = 60" in out[1] and "set soc_max_kwh = 180" in out[2]
    fixed = path.read_text(encoding="utf-8").replace("# soc_min_kwh = 24.0", "soc_min_kwh = 60.0") \
        .replace("# soc_max_kwh = 72.0", "soc_max_kwh = 180.0").replace("# initial_soc_kwh = 24.0", "initial_soc_kwh = 60.0")
    path.write_text(fixed, encoding="utf-8")
    assert main(["station", "check", str(path)]) == 0 and len(capsys.readouterr().out.splitlines()) == 1
    # a window chosen on purpose, its share in its own comment (as the example's 20 %), is not warned about
    path.write_text(fixed.replace("soc_min_kwh = 60.0", "soc_min_kwh = 40.0  # 20 % of capacity")
                    .replace("initial_soc_kwh = 60.0", "initial_soc_kwh = 40.0"), encoding="utf-8")
    assert station_file.check_file(path).warnings == ()
    assert station_file.check_file(EXAMPLE).warnings == ()
    assert station_file.stated_capacity_shares("") == {"soc_min_kwh": 0.3, "soc_max_kwh": 0.9}  # the shipped comments
    b = default_station().battery  # which state the shipped station's own shares
    assert (b.soc_min_kwh / b.capacity_kwh, b.soc_max_kwh / b.capacity_kwh) == (0.3, 0.9)


def test_station_check_reports_an_unreadable_file_as_one_problem(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('extends = "default"\n[battery]\ncapacity_mwh = 1.0\n')
    result = station_file.check_file(bad)
    assert not result.ok and result.station is None
    (p,) = result.problems
    assert p.fields == ("file",) and "unknown field(s) in [battery]: ['capacity_mwh']" in p.message
    assert station_file.check_file(tmp_path / "missing.toml").problems[0].message.startswith("station file not found")


# -- the shipped example -------------------------------------------------------------


def test_the_example_station_is_valid_and_differs_in_battery_timetable_and_tariff():
    result = station_file.check_file(EXAMPLE)
    assert result.ok, result.problems
    s, base = result.station, default_station()
    assert (s.battery.capacity_kwh, s.battery.power_max_kw) != (base.battery.capacity_kwh, base.battery.power_max_kw)
    assert s.timetable.trains_per_h != base.timetable.trains_per_h
    assert s.timetable.price_peak_eur_per_kwh != base.timetable.price_peak_eur_per_kwh
    assert s.timetable.offpeak_start_h != base.timetable.offpeak_start_h
    assert (s.air.volume_m3, s.ventilation) == (base.air.volume_m3, base.ventilation)


#: c_0 is written with 6 significant digits (as the calibration writes it)
C0_RTOL = 5e-6


def test_the_example_simulates_its_reference_case():
    """Reference case (high airflow, battery idle, no braking): energy and cost in closed form,
    Σ_k Δ (d_k + u^v_high) and Σ_k p_k Δ (d_k + u^v_high), and c_0 its periodic steady state."""
    from ems_core.policies import ReferencePolicy, run_day

    s = load_station(EXAMPLE)
    T = s.n_steps
    day = run_day(s, ReferencePolicy(), np.zeros(T + 1)).trajectory
    inp = s.inputs
    power_kw = inp.demand_kw[1:] + s.ventilation.powers_kw[1]
    assert day.energy_kwh == pytest.approx(float(np.sum(s.dt_h * power_kw)), rel=1e-12)
    assert day.cost_eur == pytest.approx(float(np.sum(inp.price_eur_per_kwh[1:] * s.dt_h * power_kw)), rel=1e-12)
    assert np.all(day.soc_kwh == s.battery.initial_soc_kwh)
    assert s.air.initial_pm10_ugm3 == pytest.approx(dynamics.periodic_pm10(s, mode=1), rel=C0_RTOL)
    assert day.pm10_ugm3[-1] == pytest.approx(day.pm10_ugm3[0], rel=C0_RTOL)
    # fewer trains than the default: less PM10
    ref = run_day(default_station(), ReferencePolicy(), np.zeros(T + 1)).trajectory
    assert day.mean_pm10_ugm3 < ref.mean_pm10_ugm3
