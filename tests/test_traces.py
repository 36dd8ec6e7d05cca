"""Measured braking traces: read back bit for bit, the same laws, the documented split, clear errors."""

import dataclasses
import datetime as dt
import hashlib
import json
import math

import numpy as np
import pytest

from ems_core import laws
from ems_core.beyond import traces
from ems_core.cli import main
from ems_core.profiles import ScenarioSizes
from ems_core.scenarios import ScenarioSet, SealedSetError, make_sets
from ems_core.station import default_station

SIZES = ScenarioSizes(n_optimization=40, n_assessment=20, n_atoms=4, seed=5)
SEED = 7
K = 4


@pytest.fixture(scope="module")
def station():
    return default_station()


@pytest.fixture(scope="module")
def generated(station):
    """The generator's two sets, and all their days as one set (what a measured file would hold)."""
    opt, ass = make_sets(station, SIZES)
    days = ScenarioSet(np.vstack([opt.braking_kwh, ass.braking_kwh]), "optimization", SIZES.seed, (), opt.generator,
                       station.name)
    return opt, ass, days


def _split_oracle(n, seed, share):
    """The split of docs/traces.md, written out again: permute, the first round(share·n) to assessment."""
    perm = np.random.default_rng(np.random.SeedSequence(seed)).permutation(n)
    n_ass = int(share * n + 0.5)
    return sorted(perm[n_ass:].tolist()), sorted(perm[:n_ass].tolist())


@pytest.mark.parametrize("fmt", ["wide", "long"])
def test_a_written_trace_file_reads_back_bit_for_bit(tmp_path, station, generated, fmt):
    _, _, days = generated
    path = traces.write_traces(days, tmp_path / f"t.{fmt}.csv", fmt)
    t = traces.read_traces(path, station)
    assert t.format == fmt
    assert np.array_equal(t.braking_kwh, days.braking_kwh)
    assert t.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert len(t.lead_in_days) == (days.n if fmt == "long" else 0)


@pytest.mark.parametrize("fmt", ["wide", "long"])
def test_importing_a_generated_file_gives_the_same_laws(tmp_path, station, generated, fmt):
    """The imported optimization set is the documented subset of the days, so both laws are those of the
    generator's scenarios on the same days: every array equal, bit for bit."""
    _, _, days = generated
    path = traces.write_traces(days, tmp_path / "t.csv", fmt)
    r = traces.import_traces(path, station, n_atoms=K, seed=SEED)
    opt_rows, ass_rows = _split_oracle(days.n, SEED, 0.5)
    assert np.array_equal(r.optimization.braking_kwh, days.braking_kwh[opt_rows])
    assert np.array_equal(r.assessment.braking_kwh, days.braking_kwh[ass_rows])
    same_days = ScenarioSet.from_array(days.braking_kwh[opt_rows])
    for fit in (lambda s: laws.kmeans_law(s, K), lambda s: laws.fit_log_ar1(s, centred=True)):
        got, want = fit(r.optimization), fit(same_days)
        for f in dataclasses.fields(got):
            a, b = getattr(got, f.name), getattr(want, f.name)
            if isinstance(a, np.ndarray):
                assert np.array_equal(a, b, equal_nan=True), f.name
            elif f.name not in ("source", "_cache"):
                assert a == b, f.name


#: the AR coefficient of two fits on different days of the same generator: within this many
#: standard errors of their difference (a two-sided 4σ band, wide enough for a fixed-seed test)
A_SE_BAND = 4.0


def test_the_imported_half_of_the_days_has_the_generators_law(tmp_path, station, generated):
    """Against the generator's own optimization set (other days, same law): a agrees within 4 σ."""
    opt, _, days = generated
    r = traces.import_traces(traces.write_traces(days, tmp_path / "t.csv"), station, n_atoms=K, seed=SEED)
    got, want = laws.fit_log_ar1(r.optimization, centred=True), laws.fit_log_ar1(opt, centred=True)
    assert abs(got.a - want.a) < A_SE_BAND * math.hypot(got.a_stderr, want.a_stderr)


def test_the_split_is_the_documented_one_and_no_day_is_in_both_sets(tmp_path, station, generated):
    _, _, days = generated
    path = traces.write_traces(days, tmp_path / "t.csv")
    labels = [(dt.date(2001, 1, 1) + dt.timedelta(days=i)).isoformat() for i in range(days.n)]
    for seed, share in ((SEED, 0.5), (SEED + 1, 0.5), (SEED, 0.25)):
        r = traces.import_traces(path, station, n_atoms=K, seed=seed, assessment_share=share)
        opt_rows, ass_rows = _split_oracle(days.n, seed, share)
        assert r.optimization.generator["days"] == [labels[i] for i in opt_rows]
        assert r.assessment.generator["days"] == [labels[i] for i in ass_rows]
        assert set(opt_rows).isdisjoint(ass_rows) and sorted(opt_rows + ass_rows) == list(range(days.n))
        assert (r.optimization.role, r.assessment.role) == ("optimization", "assessment")
    a = traces.import_traces(path, station, n_atoms=K, seed=SEED).assessment.generator["days"]
    b = traces.import_traces(path, station, n_atoms=K, seed=SEED + 1).assessment.generator["days"]
    assert a != b


def test_the_imported_sets_are_sealed_and_say_where_they_come_from(tmp_path, station, generated):
    _, _, days = generated
    path = traces.write_traces(days, tmp_path / "t.csv")
    r = traces.import_traces(path, station, n_atoms=K, seed=SEED)
    with pytest.raises(SealedSetError):
        laws.fit_log_ar1(r.assessment)
    files = traces.save_imported(r, tmp_path / "sets")
    opt = ScenarioSet.load(files["optimization"], role="optimization", key=r.optimization.key)
    ass = ScenarioSet.load(files["assessment"], role="assessment", key=r.optimization.key)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    for s in (opt, ass):
        assert s.generator["source_file"] == "t.csv" and s.generator["source_sha256"] == sha
        assert s.generator["split"] == {"rule": traces.SPLIT_RULE, "seed": SEED, "assessment_share": 0.5, "n_days": days.n}
    summary = json.loads(files["summary"].read_text())
    assert summary["source_sha256"] == sha and len(summary["optimization_days"]) == opt.n
    with pytest.raises(FileExistsError, match="--force"):
        traces.save_imported(r, tmp_path / "sets")


def _long_file(tmp_path, rows, name="long.csv"):
    p = tmp_path / name
    p.write_text("timestamp,energy_kwh\n" + "".join(f"{a},{b}\n" for a, b in rows))
    return p


def test_the_long_format_is_resampled_by_the_documented_rule(tmp_path, station):
    """By hand, Δ = 2 min: a record at kΔ belongs to step k (entry k+1), one a microsecond earlier to
    step k-1; entry 0 is the previous day's last step; the first day is only a lead-in."""
    rows = [
        ("2016-03-01T23:58:00", 0.5),  # day 1, last step (719): day 2's entry 0
        ("2016-03-01T23:59:59.999999", 0.25),  # the same step
        ("2016-03-01T10:00:00", 9.0),  # day 1 only
        ("2016-03-02T00:00:00", 1.0),  # day 2, step 0: entry 1
        ("2016-03-02T00:01:59.999999", 2.0),  # still step 0
        ("2016-03-02T00:02:00", 4.0),  # step 1: entry 2
        ("2016-03-02 23:58:30", 8.0),  # step 719: entry 720 (a space between date and time is ISO too)
        ("2016-03-03T00:00:00", 16.0),  # day 3, entry 1
    ]
    t = traces.read_traces(_long_file(tmp_path, rows), station)
    assert t.days == ("2016-03-02", "2016-03-03") and t.lead_in_days == ("2016-03-01",)
    want = np.zeros((2, station.n_steps + 1))
    want[0, [0, 1, 2, 720]] = [0.75, 3.0, 4.0, 8.0]
    want[1, [0, 1]] = [8.0, 16.0]
    assert np.array_equal(t.braking_kwh, want)


def test_a_gap_in_a_long_file_makes_the_next_day_a_lead_in(tmp_path, station):
    rows = [("2016-03-01T12:00:00", 1.0), ("2016-03-02T12:00:00", 1.0), ("2016-03-04T12:00:00", 1.0),
            ("2016-03-05T12:00:00", 1.0)]
    t = traces.read_traces(_long_file(tmp_path, rows), station)
    assert t.days == ("2016-03-02", "2016-03-05") and t.lead_in_days == ("2016-03-01", "2016-03-04")


def _wide_file(tmp_path, station, edit=None, n_days=3, name="wide.csv"):
    T = station.n_steps
    lines = [",".join(["day"] + [f"w_{k}" for k in range(T + 1)])]
    for i in range(n_days):
        lines.append(",".join([f"2016-03-0{i + 1}"] + ["1.5"] * (T + 1)))
    if edit:
        lines = edit(lines)
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _cell(line, col, text):
    def edit(lines):
        cells = lines[line - 1].split(",")
        cells[col] = text
        lines[line - 1] = ",".join(cells)
        return lines
    return edit


@pytest.mark.parametrize(
    "edit, message",
    [
        (_cell(3, 13, "nan"), r"line 3 \(day '2016-03-02'\), column w_12: NaN"),
        (_cell(2, 1, "-0.5"), r"line 2 \(day '2016-03-01'\), column w_0: negative energy -0.5 kWh"),
        (_cell(4, 721, ""), r"line 4 \(day '2016-03-03'\), column w_720: empty"),
        (_cell(2, 5, "1,5"), r"line 2 \(day '2016-03-01'\): 722 values, expected T\+1 = 721"),
        (_cell(2, 5, "abc"), r"line 2 \(day '2016-03-01'\), column w_4: not a number: 'abc'"),
        (_cell(2, 5, "inf"), r"column w_4: infinite energy"),
        (_cell(3, 0, "2016-03-01"), r"line 3 \(day '2016-03-01'\): the day is already on line 2"),
        (lambda lines: lines[:2] + [lines[2].rsplit(",", 1)[0]] + lines[3:], r"line 3 \(day '2016-03-02'\): 720 values, expected T\+1 = 721"),
        (lambda lines: [lines[0].rsplit(",", 1)[0]] + lines[1:], r"line 1: the header has 720 step columns, the station needs T\+1 = 721"),
        (_cell(1, 3, "w_x"), r"line 1, column 4: header 'w_x', expected 'w_2'"),
        (lambda lines: ["date,value"] + lines[1:], r"line 1: header 'date,value' is neither wide"),
    ],
)
def test_a_bad_wide_file_names_the_line_and_the_column(tmp_path, station, edit, message):
    with pytest.raises(traces.TraceError, match=message):
        traces.read_traces(_wide_file(tmp_path, station, edit), station)


def test_every_bad_value_is_listed_up_to_a_limit(tmp_path, station):
    def edit(lines):
        for j in range(1, 31):
            lines = _cell(2, j, "nan")(lines)
        return lines

    with pytest.raises(traces.TraceError) as e:
        traces.read_traces(_wide_file(tmp_path, station, edit), station)
    msg = str(e.value)
    assert "30 bad values:" in msg and msg.count(": NaN") == traces.MAX_REPORTED
    assert f"... and {30 - traces.MAX_REPORTED} more" in msg


@pytest.mark.parametrize(
    "rows, message",
    [
        ([("2016-03-01T08:00:00", 1.0), ("2016-03-01T08:00:00", 2.0)], r"line 3, column timestamp: 2016-03-01T08:00:00 repeats line 2"),
        ([("2016-03-01T08:00:00", "nan")], r"line 2 \(2016-03-01T08:00:00\), column energy_kwh: NaN"),
        ([("2016-03-01T08:00:00", -1.0)], r"line 2 \(2016-03-01T08:00:00\), column energy_kwh: negative energy -1.0 kWh"),
        ([("2016-03-01T08:00:00", "")], r"column energy_kwh: empty"),
        ([("01/03/2016 08:00", 1.0)], r"line 2, column timestamp: not an ISO 8601 date and time: '01/03/2016 08:00'"),
        ([("2016-03-01T08:00:00+01:00", 1.0)], r"line 2, column timestamp: '2016-03-01T08:00:00\+01:00' has a UTC offset"),
    ],
)
def test_a_bad_long_file_names_the_line_and_the_column(tmp_path, station, rows, message):
    with pytest.raises(traces.TraceError, match=message):
        traces.read_traces(_long_file(tmp_path, rows), station)


def test_too_few_days_is_an_error_that_states_the_minimum(tmp_path, station):
    """K = 20 atoms need 20 optimization days; with half the days assessed, 40 days (39 leave 19)."""
    assert traces.minimum_days(20, 0.5) == 40
    assert traces.minimum_days(1, 0.5) == 2
    assert traces.minimum_days(4, 0.25) == 5  # 5 days: 1.25 rounds to 1 assessed, 4 left
    assert traces.n_assessment_days(7, 0.5) == 4  # halves round up: 7 days leave 3 ...
    assert traces.minimum_days(4, 0.5) == 8  # ... so K = 4 takes 8
    path = _wide_file(tmp_path, station, n_days=39)
    with pytest.raises(traces.TraceError, match=r"39 day\(s\) are too few: .* K = 20 atoms .* at least 20 days, .* at least 40 days"):
        traces.import_traces(path, station, n_atoms=20, seed=1)
    path = _wide_file(tmp_path, station, n_days=40)
    r = traces.import_traces(path, station, n_atoms=20, seed=1)
    assert (r.optimization.n, r.assessment.n) == (20, 20)


def test_scenarios_import_command(tmp_path, station, generated, capsys):
    _, _, days = generated
    path = traces.write_traces(days, tmp_path / "t.csv", "long")
    out = tmp_path / "sets"
    args = ["scenarios", "import", str(path), "--out", str(out), "--seed", str(SEED), "--profile", "quick"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert f"imported {days.n} days" in text and f"{days.n} lead-in day(s)" in text
    opt = ScenarioSet.load(out / "optimization.npz", role="optimization")
    assert np.array_equal(opt.braking_kwh, days.braking_kwh[_split_oracle(days.n, SEED, 0.5)[0]])
    assert main(args) == 1
    assert "--force" in capsys.readouterr().err
    assert main(args + ["--force", "--assessment-share", "0.25"]) == 0
    bad = _wide_file(tmp_path, station, _cell(2, 1, "-0.5"), name="bad.csv")
    assert main(["scenarios", "import", str(bad), "--out", str(tmp_path / "bad")]) == 1
    assert "negative energy" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
