"""Policy files: exported, loaded, replayed decision for decision; refused from another station or code; decide."""

import json

import numpy as np
import pytest

from ems_core import laws, paths
from ems_core.beyond import policy_file, policy_values
from ems_core.cli import main
from ems_core.policies import run_day
from ems_core.profiles import ScenarioSizes, SdpGrid
from ems_core.scenarios import make_sets
from ems_core.sdp import SdpaPolicy, SdpoPolicy, make_grids, solve_cached
from ems_core.sdp.solve import SdpResult
from ems_core.station import default_station, load_station

EXAMPLE = paths.PROJECT_DIR / "examples" / "small_station.toml"
#: tiny grids and sets: the point is the file, not the policy's quality
TINY = SdpGrid(n_soc=6, n_pm10=6, n_w=4, n_ub=5, n_ub_online=9)
SIZES = ScenarioSizes(n_optimization=60, n_assessment=3, n_atoms=4, seed=9)


def _build(station, kind):
    opt, ass = make_sets(station, SIZES)
    law_on = laws.fit_for_optimizers(opt)
    if kind == "sdpo":
        res = solve_cached(station, make_grids(station, TINY), laws.kmeans_law(opt, SIZES.n_atoms), "sdpo", cache_dir=None)
        return SdpoPolicy(res, station, law_on), ass
    grids = make_grids(station, TINY, braking_samples_kwh=opt.braking_kwh)
    return SdpaPolicy(solve_cached(station, grids, law_on, "sdpa", cache_dir=None), station, law_on), ass


@pytest.fixture(scope="module")
def station():
    return default_station()


@pytest.fixture(scope="module", params=["sdpo", "sdpa"])
def exported(request, station, tmp_path_factory):
    policy, ass = _build(station, request.param)
    path = policy_file.export_policy(policy, tmp_path_factory.mktemp("pol") / f"{request.param}.npz", station=station,
                                     built_from={"test": True})
    return request.param, policy, ass, path


def test_an_exported_policy_replays_a_day_bit_for_bit(station, exported):
    kind, policy, ass, path = exported
    loaded = policy_file.load_policy(path, station=station)
    assert type(loaded.policy) is type(policy) and loaded.policy.uses_fw_tables == policy.uses_fw_tables
    for w in ass.braking_kwh:
        a, b = run_day(station, policy, w).trajectory, run_day(station, loaded.policy, w).trajectory
        for name in ("battery_kw", "mode", "soc_kwh", "pm10_ugm3"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert a.objective == b.objective
    assert np.any(a.battery_kw != 0)  # a day that uses the battery: the replay is not trivially equal


def test_decide_is_the_online_search_with_its_expected_cost_to_go(station, exported):
    kind, policy, _, path = exported
    loaded = policy_file.load_policy(path)
    for t, soc, c, w in ((0, 24.0, 71.7, 0.0), (300, 50.0, 120.0, 2.5), (719, 72.0, 90.0, 1.0)):
        d = loaded.decide(t, soc, c, w)
        assert (d.battery_kw, d.ventilation_mode) == policy.decide(t, soc, c, w)
        assert abs(d.expected_cost_to_go - policy.last_value) <= _cost_tolerance(loaded, policy, t)
        assert d.ventilation == ("low", "high")[d.ventilation_mode]
        assert d.airflow_m3s == station.ventilation.airflows_m3s[d.ventilation_mode]
        assert d.strategy == policy.name
    # at t = T-1, V_T = 0: the expected cost-to-go is the last step's expected cost, ≥ λ c' > 0
    assert loaded.decide(719, 24.0, 90.0, 0.0).expected_cost_to_go > 0
    for bad in ((720, 24.0, 70.0, 0.0), (-1, 24.0, 70.0, 0.0), (1.5, 24.0, 70.0, 0.0), (0, 23.0, 70.0, 0.0),
                (0, 24.0, float("nan"), 0.0), (0, 24.0, 70.0, -1.0)):
        with pytest.raises(ValueError):
            loaded.decide(*bad)


#: a float32 value is within half an ulp, 2^-24 of its magnitude, of the float64 it rounds; a decision's cost-to-go
#: is its stage cost plus a convex combination of values: off by at most 2^-24 of the largest, and float64 rounding
FLOAT32_HALF_ULP = 2.0**-24
FLOAT64_SLACK = 1e-12


def _cost_tolerance(loaded, policy, t: int) -> float:
    """How far the file's expected cost-to-go at step t may be from the float64 policy's: 0 on a float64 step."""
    if t + 1 == policy.result.n_steps or loaded.header["values"]["float64_steps"].count(t + 1):
        return 0.0
    return FLOAT32_HALF_ULP * float(np.abs(policy.result.values[t + 1]).max()) + FLOAT64_SLACK


def test_the_file_decides_as_the_float64_policy_on_every_documented_check_state(station, exported):
    """V_t is float32 in the file exactly where float32 values decided as the float64 ones on the check states of
    docs/policy-format.md, redrawn here; and the loaded file decides as the float64 policy on all of them."""
    kind, policy, _, path = exported
    loaded = policy_file.load_policy(path)
    T = policy.result.n_steps
    rounded = SdpResult(kind, policy.result.grids, policy.result.values.astype(np.float32).astype(np.float64))
    twin = type(policy)(rounded, station, policy.law, n_atoms=policy.n_atoms)
    rng = np.random.default_rng(policy_values.CHECK_SEED)
    f64 = set(loaded.header["values"]["float64_steps"])
    for t in range(1, T):
        states = policy_values._check_states(policy, rng)
        want = [policy.decide(t - 1, *x) for x in states]
        assert (want != [twin.decide(t - 1, *x) for x in states]) == (t in f64), t
        assert want == [loaded.policy.decide(t - 1, *x) for x in states], t
    assert 0 < len(f64) < T - 1  # both kinds of step occur: the check is not vacuous on these grids
    assert loaded.header["values"]["float32_steps"] == T - 1 - len(f64)


def test_value_slabs_decode_to_themselves_bit_for_bit():
    """Any float32 or float64 slab, signs, zeros, infinities, NaN and subnormals included."""
    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.float64):
        slab = (rng.standard_normal((3, 4, 7)) * 10.0 ** rng.integers(-30, 30, (3, 4, 7))).astype(dtype)
        slab.flat[:5] = [0.0, -0.0, np.inf, -np.inf, np.finfo(dtype).tiny / 4]
        slab.flat[5] = np.nan
        back = policy_values.decode_slab(policy_values.encode_slab(slab), slab.shape, slab.dtype.itemsize * 8)
        assert back.dtype == np.float64 and not back.flags.writeable
        assert back.astype(dtype).tobytes() == slab.tobytes()


def test_the_file_holds_v1_to_v_t_only(exported):
    _, policy, _, path = exported
    loaded = policy_file.load_policy(path)
    values = loaded.policy.result.values
    T = policy.result.n_steps
    first = values[5]
    loaded.read_all_values()  # what serve does after its load: every step decoded once, and kept
    assert np.flatnonzero(values._made).tolist() == list(range(1, T + 1))
    assert np.shares_memory(values[5], first) and np.array_equal(values[5], first)  # made once, into .full
    assert values.shape == policy.result.values.shape and len(values) == T + 1
    assert not np.any(values[T]) and np.shares_memory(values[-1], values[T])
    with pytest.raises(IndexError, match="V_0 is not in a policy file"):
        values[0]
    with pytest.raises(TypeError):
        values[1:3]
    full = np.asarray(values)
    assert np.isnan(full[0]).all() and np.array_equal(full[1:], values.__array__()[1:])


def test_a_file_from_another_station_is_refused_with_the_differences(station, exported):
    _, _, _, path = exported
    other = load_station(EXAMPLE)
    with pytest.raises(policy_file.PolicyFileError, match=r"solved for another station") as e:
        policy_file.load_policy(path, station=other)
    msg = str(e.value)
    assert "battery.capacity_kwh: 80.0 in the file, 40.0 here" in msg, msg
    # λ is the policy's setting, not the station's: the same station with another λ is accepted
    policy_file.load_policy(path, station=station.replace(objective__pm10_price_eur_m3_per_ug=1e-3))


def _rewrite(path, out, edit_header=None, edit_arrays=None, *, reseal=True):
    """The file with its header or arrays edited; ``reseal``: its header checksum made to match again, as in a
    file that another version wrote (the checks behind the checksum), else as a hand edit leaves it."""
    with np.load(path, allow_pickle=False) as z:
        header = json.loads(str(z["header"]))
        arrays = {k: z[k] for k in z.files if k != "header"}
    if edit_header:
        edit_header(header)
    if edit_arrays:
        edit_arrays(arrays)
    if reseal:
        header["header_sha256"] = policy_file.header_checksum(header)
    np.savez(out, header=np.array(json.dumps(header)), **arrays)
    return out


def test_a_file_from_another_code_version_is_refused_unless_asked(exported, tmp_path):
    _, policy, _, path = exported
    old = _rewrite(path, tmp_path / "old.npz", lambda h: h.update(code_version="0" * 64))
    with pytest.raises(policy_file.PolicyFileError, match=r"written by another code version \(000000000000\.\.\., ems_core"):
        policy_file.load_policy(old)
    loaded = policy_file.load_policy(old, check_code=False)
    assert loaded.decide(100, 40.0, 80.0, 1.0).battery_kw == policy.decide(100, 40.0, 80.0, 1.0)[0]


def _scale_law_a(h):
    h["law"]["a"] *= 0.5


#: the probe's edits of the header's scalars: each was accepted and moved the decision or its label
HEADER_EDITS = {
    "law.a x 0.5": _scale_law_a,
    "n_atoms": lambda h: h.update(n_atoms=3),
    "kind sdpo <-> sdpa": lambda h: h.update(kind={"sdpo": "sdpa", "sdpa": "sdpo"}[h["kind"]]),
    "stage.power_max_kw": lambda h: h["stage"].update(power_max_kw=1.0),
    "grids.name": lambda h: h["grids"].update(name="paper"),
    "pm10_price": lambda h: h.update(pm10_price_eur_m3_per_ug=1.0),
    "an array's sha256 with its array": lambda h: h["arrays"]["values_blob"].update(sha256="0" * 64),
}


@pytest.mark.parametrize("edit", HEADER_EDITS.values(), ids=HEADER_EDITS.keys())
def test_an_edited_header_is_refused_with_one_line(exported, tmp_path, capsys, edit):
    _, _, _, path = exported
    bad = _rewrite(path, tmp_path / "bad.npz", edit, reseal=False)
    with pytest.raises(policy_file.PolicyFileError, match="does not match its checksum header_sha256"):
        policy_file.load_policy(bad)
    assert main(["decide", "--policy", str(bad), "--t", "300", "--soc", "50", "--pm10", "120", "--w", "2.5"]) == 1
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("error: policy file") and err.count("\n") == 1 and "header_sha256" in err


@pytest.mark.parametrize("edit, message", [
    (HEADER_EDITS["kind sdpo <-> sdpa"], "but the header says strategy"),
    (lambda h: h.update(n_atoms="abc"), "n_atoms 'abc'"),
    (lambda h: h.update(n_atoms=0), "n_atoms 0"),
    (lambda h: h["law"].pop("a"), "lack what the policy needs"),
])
def test_a_resealed_header_that_does_not_hold_together_is_refused(exported, tmp_path, edit, message):
    """Behind the checksum (a file another version wrote, say): what the header claims must still hold together."""
    _, _, _, path = exported
    with pytest.raises(policy_file.PolicyFileError, match=message):
        policy_file.load_policy(_rewrite(path, tmp_path / "bad.npz", edit))


@pytest.mark.parametrize(
    "edit_header, edit_arrays, message",
    [
        (lambda h: h.update(format_version=policy_file.FORMAT_VERSION + 1), None,
         f"format version {policy_file.FORMAT_VERSION + 1}; this code reads version {policy_file.FORMAT_VERSION} only"),
        (lambda h: h.update(format="something/else"), None, "format 'something/else'"),
        (lambda h: h["station"]["battery"].update(capacity_kwh=90.0), None, "does not match its station_sha256"),
        (None, lambda a: a["values_blob"].__setitem__(100, a["values_blob"][100] ^ 1),
         "array 'values_blob' is missing or does not match"),
        (None, lambda a: a.pop("law__p_on"), "array 'law__p_on' is missing"),
    ],
)
def test_a_changed_file_is_refused(exported, tmp_path, edit_header, edit_arrays, message):
    _, _, _, path = exported

    def edit_values(arrays):
        for k in arrays:
            arrays[k] = arrays[k].copy()
        edit_arrays(arrays)

    bad = _rewrite(path, tmp_path / "bad.npz", edit_header, edit_values if edit_arrays else None)
    with pytest.raises(policy_file.PolicyFileError, match=message):
        policy_file.load_policy(bad)


#: bits flipped in a policy file, at fixed-seed random positions
N_FLIPS = 60


def test_a_flipped_bit_is_refused_or_harmless(exported, tmp_path):
    """A damaged file is refused with a PolicyFileError (a zlib, zip or header-parser error is one), or, when the
    bit is zip metadata nobody reads, decides exactly as the intact file."""
    _, policy, _, path = exported
    intact = path.read_bytes()
    expected = policy_file.load_policy(path).decide(100, 40.0, 80.0, 1.0)
    bad = tmp_path / "flipped.npz"
    for bit in np.random.default_rng(11).choice(len(intact) * 8, N_FLIPS, replace=False):
        damaged = bytearray(intact)
        damaged[bit // 8] ^= 1 << (bit % 8)
        bad.write_bytes(bytes(damaged))
        try:
            loaded = policy_file.load_policy(bad)
        except policy_file.PolicyFileError:
            continue
        assert loaded.decide(100, 40.0, 80.0, 1.0) == expected, bit


def test_the_header_is_documented_json_with_everything_needed(exported):
    kind, policy, _, path = exported
    with np.load(path, allow_pickle=False) as z:
        header = json.loads(str(z["header"]))
        names = set(z.files)
    assert header["format"] == "ems-subway/policy" and header["format_version"] == policy_file.FORMAT_VERSION
    assert header["kind"] == kind and header["code_version"] == policy_file.code_version()
    assert header["station_sha256"] == policy_file.station_digest(default_station())
    assert header["station"] == default_station().to_dict()
    assert names == {"header", "values_blob", "values_offsets", "values_bits", *(f"law__{k}" for k in policy_file.LAW_ARRAYS),
                     *(f"grid__{k}" for k in policy_file.GRID_ARRAYS if kind == "sdpa" or k != "w_kwh"),
                     *(f"stage__{k}" for k in policy_file.STAGE_ARRAYS)}
    assert sorted(header["stage"]) == sorted(policy_file.STAGE_SCALARS)
    doc = (paths.PROJECT_DIR / "docs" / "policy-format.md").read_text(encoding="utf-8")
    for key in [*header, *names, *header["law"], *header["grids"], *header["stage"], *header["values"],
                *header["values"]["check"]]:
        assert f"`{key}`" in doc, f"docs/policy-format.md does not describe {key!r}"


def test_the_example_station_policy_respects_its_own_battery(tmp_path):
    """The shipped example station through SDPO, the file and back: its ±60 kW and 8-36 kWh hold."""
    st = load_station(EXAMPLE)
    policy, ass = _build(st, "sdpo")
    loaded = policy_file.load_policy(policy_file.export_policy(policy, tmp_path / "p.npz", station=st), station=st)
    day = run_day(st, loaded.policy, ass.braking_kwh[0]).trajectory
    assert np.all(np.abs(day.battery_kw) <= 60.0) and day.soc_kwh.min() >= 8.0 - 1e-9 and day.soc_kwh.max() <= 36.0 + 1e-9
    assert np.any(day.battery_kw != 0)


def test_decide_command_prints_json(exported, capsys, tmp_path):
    kind, policy, _, path = exported
    assert main(["decide", "--policy", str(path), "--t", "300", "--soc", "50", "--pm10", "120", "--w", "2.5"]) == 0
    out = json.loads(capsys.readouterr().out)
    u, m = policy.decide(300, 50.0, 120.0, 2.5)
    want = policy_file.load_policy(path).decide(300, 50.0, 120.0, 2.5)
    assert (out["battery_kw"], out["ventilation_mode"], out["expected_cost_to_go"]) == (u, m, want.expected_cost_to_go)
    assert main(["decide", "--policy", str(path), "--t", "300", "--soc", "5", "--pm10", "120", "--w", "2.5"]) == 1
    assert "soc_kwh must lie in the SoC window" in capsys.readouterr().err
    assert main(["decide", "--policy", str(path), "--station", str(EXAMPLE), "--t", "3", "--soc", "30", "--pm10", "1",
                 "--w", "0"]) == 1
    assert "solved for another station" in capsys.readouterr().err
    assert main(["decide", "--policy", str(tmp_path / "none.npz"), "--t", "3", "--soc", "30", "--pm10", "1", "--w", "0"]) == 1


@pytest.mark.slow
def test_policy_export_command_on_the_quick_profile(tmp_path, capfd):
    """The command end to end: the quick profile's SDPO with the station's λ (no λ sweep), then decide."""
    out = tmp_path / "sdpo.npz"
    args = ["policy", "export", "--strategy", "sdpo", "--pm10-price", "station", "--out", str(out)]  # quick by default
    assert main(args) == 0
    printed = capfd.readouterr()
    assert "wrote" in printed.out
    loaded = policy_file.load_policy(out, station=default_station())
    values_mb = np.prod(loaded.policy.result.values.shape) * 8 / 1e6  # the cost said before the solve: the values' memory
    assert f"holds {values_mb:.3g} MB of value functions in memory" in printed.err
    assert main(args) == 1
    assert "--force" in capfd.readouterr().err
    assert loaded.header["built_from"]["profile"] == "quick"
    assert loaded.header["grids"]["n_soc"] == 21


@pytest.mark.slow
def test_policy_export_from_imported_traces(tmp_path, capsys):
    """Measured traces (here written from generated days) → scenarios import → policy export --scenarios."""
    from ems_core.beyond import traces

    st = default_station()
    opt, ass = make_sets(st, SIZES)
    csv = traces.write_traces(opt, tmp_path / "traces.csv")
    assert main(["scenarios", "import", str(csv), "--out", str(tmp_path / "sets"), "--profile", "quick"]) == 0
    out = tmp_path / "p.npz"
    assert main(["policy", "export", "--strategy", "sdpa", "--profile", "quick", "--pm10-price", "2e-4",
                 "--scenarios", str(tmp_path / "sets"), "--out", str(out)]) == 0
    loaded = policy_file.load_policy(out, station=st)
    rec = loaded.header["built_from"]
    assert rec["optimization_set"]["generator_rule"] == "measured braking traces (ems_core.beyond.traces)"
    assert rec["pm10_price_rule"] == "set by the user" and loaded.header["pm10_price_eur_m3_per_ug"] == 2e-4
    assert loaded.header["law"]["n_scenarios"] == rec["optimization_set"]["n"] == SIZES.n_optimization // 2


def test_an_export_says_what_it_costs_from_the_grid_sizes(tmp_path, monkeypatch):
    from ems_core.cli import export_cost
    from ems_core.profiles import get_profile

    st, paper, quick = default_station(), get_profile("paper"), get_profile("quick")
    T = st.n_steps
    said = export_cost("sdpa", paper, st)
    assert f"holds {(T + 1) * 30 * 81 * 101 * 8 / 1e9:.3g} GB of value functions" in said  # (T+1) × n_w × n_pm10 × n_soc float64
    # the solve's time: a benchmark's, scaled by T · n_soc · n_pm10 · n_w · n_ub · K
    (tmp_path / "figures").mkdir()
    bench = {"profile": "paper", "T": 720, "n_atoms_mu_of": 20, "grid": {"n_soc": 101, "n_pm10": 81, "n_ub": 41},
             "offline": [{"method": "SDPA", "n_w": 30, "offline_2threads_s": 100.0}]}
    (tmp_path / "figures" / "sdp_benchmark.json").write_text(json.dumps(bench))
    monkeypatch.setattr(paths, "PROJECT_DIR", tmp_path)
    g, K = quick.sdp, quick.scenarios.n_atoms
    expected = 100.0 * (T * g.n_soc * g.n_pm10 * g.n_w * g.n_ub * K) / (720 * 101 * 81 * 30 * 41 * 20)
    assert f"its solve takes about {expected:.2g} s" in export_cost("sdpa", quick, st)
    (tmp_path / "figures" / "sdp_benchmark.json").unlink()
    assert "its solve takes" not in export_cost("sdpa", quick, st)  # no benchmark, no time claimed
