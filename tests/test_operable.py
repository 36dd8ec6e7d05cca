"""Operable policies (issue 13): switching cost, minimum dwell, battery wear.

The defaults (no switching cost, a one-step dwell, no wear cost) are the
paper's model: with them every strategy must give the controls and daily costs
it gave before these features existed: the same decisions, and floats equal to
the cross-machine tolerance of :mod:`ems_core.ulps`. ``golden_defaults.npz``
holds them, computed by :func:`golden_runs` with the code of commit 2ae0064,
main just before issue 13 was merged.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ems_core.policies import run_day
from ems_core.profiles import QUICK
from ems_core.station import default_station

GOLDEN_PATH = Path(__file__).parent / "data" / "golden_defaults.npz"
#: one or two float64 divisions against the same written by hand: a few ulps
DIVISION_RTOL = 1e-15
#: float64 sums of a day of per-step charges against the same sum written by hand
SUM_RTOL = 1e-12
#: the per-scenario CSV keeps 9 significant digits
EXPORT_RTOL = 1e-8
#: (strategy, number of quick-profile assessment scenarios) of the golden file
GOLDEN_RUNS = (("reference", 5), ("greedy", 5), ("sdpo", 5), ("sdpa", 5), ("mpc", 2))


def _golden_policy(name: str, station, opt_set):
    from ems_core.mpc import build_mpc_policy
    from ems_core.policies import GreedyPolicy, ReferencePolicy
    from ems_core.sdp.build import build_sdpa_policy, build_sdpo_policy

    if name == "reference":
        return ReferencePolicy()
    if name == "greedy":
        return GreedyPolicy(station)
    if name == "sdpo":
        return build_sdpo_policy(station, QUICK, opt_set, cache=False)
    if name == "sdpa":
        return build_sdpa_policy(station, QUICK, opt_set, cache=False)
    return build_mpc_policy(station, QUICK)  # the profile's default (fast) solver


def golden_runs(station=None) -> dict[str, np.ndarray]:
    """Per strategy of :data:`GOLDEN_RUNS`: controls (u^b, mode) per step and the daily money and criterion."""
    from ems_core.scenarios import load_or_make_sets

    station = station or default_station()
    opt, ass = load_or_make_sets(station, QUICK)
    n_max = max(n for _, n in GOLDEN_RUNS)
    out = {"braking_kwh": np.array(ass.braking_kwh[:n_max])}
    for name, n in GOLDEN_RUNS:
        policy = _golden_policy(name, station, opt)
        days = [run_day(station, policy, w, recover_braking=name != "reference").trajectory for w in ass.braking_kwh[:n]]
        out[f"{name}__ub_kw"] = np.stack([d.battery_kw for d in days])
        out[f"{name}__mode"] = np.stack([d.mode for d in days]).astype(np.int8)
        out[f"{name}__cost_eur"] = np.array([d.cost_eur for d in days])
        out[f"{name}__objective"] = np.array([d.objective for d in days])
    return out


@pytest.mark.slow
def test_defaults_reproduce_the_golden_runs():
    """Every decision exactly, every float to the cross-machine tolerance (``ems_core.ulps``).

    The golden file was written on another machine (its NumPy had AVX-512 ``exp`` and ``log``),
    so its braking values, powers and costs may differ from this machine's in their last bits.
    """
    from ems_core.ulps import disagreement, power_scale_kw

    station = default_station()
    golden = dict(np.load(GOLDEN_PATH))
    now = golden_runs(station)
    assert sorted(now) == sorted(golden)
    problems = {}
    for key in golden:
        field = key.rpartition("__")[2]
        if field == "mode":
            problems[key] = disagreement(now[key], golden[key], exact=True)
        elif field == "ub_kw":
            problems[key] = disagreement(now[key], golden[key], scale=power_scale_kw(station))
        else:  # braking_kwh, cost_eur, objective
            problems[key] = disagreement(now[key], golden[key])
    problems = {k: v for k, v in problems.items() if v}
    assert not problems, "differs from the golden runs (issue 13's defaults):\n" + "\n".join(f"{k}: {v}" for k, v in problems.items())


# -- the station's three fields ------------------------------------------------------------


def test_the_defaults_are_the_papers_model_and_round_trip_through_toml(tmp_path):
    from ems_core.station import load_station

    st = default_station()
    assert (st.ventilation.switch_cost_eur, st.ventilation.min_dwell_steps, st.battery.wear_cost_eur_per_kwh) == (0.0, 1, 0.0)
    assert not st.ventilation.mode_in_state
    mine = st.replace(ventilation__switch_cost_eur=0.25, ventilation__min_dwell_steps=10,
                      battery__wear_cost_eur_per_kwh=0.013)
    back = load_station(mine.to_toml(tmp_path / "mine.toml"))
    assert back == mine
    assert type(back.ventilation.min_dwell_steps) is int
    assert back.ventilation.mode_in_state and back.run_tag is not None


@pytest.mark.parametrize("changes, message", [
    ({"ventilation__switch_cost_eur": -0.1}, "ventilation.switch_cost_eur must be non-negative"),
    ({"ventilation__min_dwell_steps": 0}, "ventilation.min_dwell_steps must be at least 1"),
    ({"ventilation__min_dwell_steps": 10.0}, r"ventilation.min_dwell_steps must be a whole number, got 10.0 \(float\)"),
    ({"ventilation__min_dwell_steps": True}, "ventilation.min_dwell_steps must be a whole number"),
    ({"ventilation__min_dwell_steps": 721}, "ventilation.min_dwell_steps=721 is longer than the day's 720 steps"),
    ({"battery__wear_cost_eur_per_kwh": -1e-3}, "battery.wear_cost_eur_per_kwh must be non-negative"),
])
def test_bad_operating_costs_are_refused_by_name(changes, message):
    from ems_core.station import StationError

    with pytest.raises(StationError, match=message):
        default_station().replace(**changes)


def test_a_dwell_of_a_whole_day_is_accepted_and_keeps_a_mode_to_the_end_of_the_day():
    """d = T, the longest dwell accepted (T + 1 is refused above): one switch is allowed, any second one is too soon."""
    from ems_core.dynamics import InfeasibleControl, simulate

    st = default_station().replace(ventilation__min_dwell_steps=720)
    T = st.n_steps
    assert T == 720
    simulate(st, np.zeros(T), _modes(T, [(1, 1), (0, T - 1)]), np.zeros(T + 1))  # the day's first mode, left at step 1
    with pytest.raises(InfeasibleControl, match=rf"changed at step 1 and again at step {T - 1}"):
        simulate(st, np.zeros(T), _modes(T, [(1, 1), (0, T - 2), (1, 1)]), np.zeros(T + 1))


def test_wear_cost_from_a_pack_price_is_the_hand_division():
    from ems_core.station import wear_cost_from_pack

    # 100 €/kWh over 1,000 cycles at half depth: 1,000 kWh of throughput per kWh of capacity
    assert wear_cost_from_pack(100.0, 1000, 0.5) == 100.0 / 1000.0
    assert wear_cost_from_pack(127.0, 6000, 0.8) == pytest.approx(127.0 / 9600.0, rel=DIVISION_RTOL)  # docs/station.md: 0.013
    # the derivation: a pack of C kWh cycled cycle_life times at depth D moves 2·N·D·C kWh and costs P·C
    P, N, D, C = 127.0, 6000, 0.8, 80.0
    assert wear_cost_from_pack(P, N, D) * (2 * N * D * C) == pytest.approx(P * C, rel=DIVISION_RTOL)
    for bad in ((-1.0, 6000, 0.8), (127.0, 0, 0.8), (127.0, 6000, 0.0), (127.0, 6000, 1.5), (float("nan"), 1, 1)):
        with pytest.raises(ValueError, match="wear_cost_from_pack"):
            wear_cost_from_pack(*bad)


# -- the simulator: charges, counts, the dwell ------------------------------------------------


def _modes(T, runs):
    """A mode sequence from (mode, length) runs, padded with the last mode to T steps."""
    m = np.concatenate([np.full(n, mode) for mode, n in runs])
    return np.concatenate([m, np.full(T - m.size, m[-1])]).astype(int)


def test_switches_throughput_and_cycles_are_counted_and_charged():
    from ems_core.dynamics import simulate

    st = default_station().replace(ventilation__switch_cost_eur=0.5, ventilation__min_dwell_steps=3,
                                   battery__wear_cost_eur_per_kwh=0.02)
    T, dt = st.n_steps, st.dt_h
    mode = _modes(T, [(1, 5), (0, 3), (1, 4), (0, 1)])  # switches at steps 5, 8, 12: three, each run ≥ 3 steps
    ub = np.zeros(T)
    ub[:20], ub[20:30] = 60.0, -45.0  # 20·Δ·60 + 10·Δ·45 = 40 + 15 kWh of throughput
    tr = simulate(st, ub, mode, np.zeros(T + 1))
    assert int(tr.switches) == 3
    assert np.flatnonzero(tr.switched).tolist() == [5, 8, 12]
    assert tr.throughput_kwh == pytest.approx(20 * dt * 60.0 + 10 * dt * 45.0, rel=SUM_RTOL)
    assert tr.cycles == pytest.approx(55.0 / (2 * (72.0 - 24.0)), rel=SUM_RTOL)
    assert tr.switch_cost_eur == 3 * 0.5
    assert tr.wear_cost_eur == pytest.approx(0.02 * 55.0, rel=SUM_RTOL)
    paper = (tr.money_eur + tr.discomfort).sum()
    assert tr.objective == pytest.approx(paper + 1.5 + 0.02 * 55.0, rel=SUM_RTOL)
    assert tr.cost_eur == tr.money_eur.sum()  # money stays the bill


def test_the_step_charges_agree_with_the_simulator():
    from ems_core.dynamics import operating_cost, simulate

    st = default_station().replace(ventilation__switch_cost_eur=0.3, battery__wear_cost_eur_per_kwh=0.01)
    rng = np.random.default_rng(5)
    T = st.n_steps
    mode = rng.integers(0, 2, T)
    ub = np.where(np.arange(T) % 2 == 0, 12.0, -10.0)  # the SoC creeps up from the floor, inside the window
    tr = simulate(st, ub, mode, np.zeros(T + 1))
    by_step = [operating_cost(st, ub[t], mode[t], None if t == 0 else mode[t - 1]) for t in range(T)]
    np.testing.assert_allclose(by_step, tr.switch_eur + tr.wear_eur, rtol=SUM_RTOL)


@pytest.mark.parametrize("runs, dwell, breaks_at", [
    ([(1, 1), (0, 3), (1, 3)], 3, None),  # the day's first mode may be left at step 1
    ([(1, 4), (0, 2), (1, 3)], 3, (4, 6)),  # left after 2 of its 3 steps
    ([(0, 10), (1, 1), (0, 5)], 2, (10, 11)),
    ([(0, 717), (1, 3)], 5, None),  # a run cut by the end of the day breaks nothing
    ([(0, 2), (1, 1), (0, 1)], 1, None),  # a one-step dwell is the paper's model: anything goes
])
def test_a_mode_left_before_its_dwell_is_an_infeasible_control(runs, dwell, breaks_at):
    from ems_core.dynamics import InfeasibleControl, simulate

    st = default_station().replace(ventilation__min_dwell_steps=dwell)
    T = st.n_steps
    mode = _modes(T, runs)
    if breaks_at is None:
        simulate(st, np.zeros(T), mode, np.zeros(T + 1))
        return
    with pytest.raises(InfeasibleControl, match=rf"changed at step {breaks_at[0]} and again at step {breaks_at[1]}"):
        simulate(st, np.zeros(T), mode, np.zeros(T + 1))
    # and on a batch, the scenario is named
    batch = np.stack([np.ones(T, dtype=int), mode])
    with pytest.raises(InfeasibleControl, match=r"in scenario \(1,\)"):
        simulate(st, np.zeros((2, T)), batch, np.zeros((2, T + 1)))


class _Scripted:
    """A policy playing a fixed mode sequence and recording what it is told."""

    def __new__(cls, modes):
        from ems_core.policies import Policy

        class Scripted(Policy):
            def __init__(self):
                super().__init__()
                self.seen = []

            def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
                self.seen.append((self.prev_mode, self.steps_in_mode))
                return 0.0, int(modes[t])

        return Scripted()


def test_run_day_tells_the_policy_its_previous_mode_and_how_long_it_was_held():
    from ems_core.policies import locked_mode

    st = default_station().replace(ventilation__min_dwell_steps=3)
    T = st.n_steps
    modes = _modes(T, [(1, 2), (0, 3), (1, 3)])
    pol = _Scripted(modes)
    run_day(st, pol, np.zeros(T + 1))
    # the day's first mode is credited d − 1 = 2 steps before the day: held 3 at t = 1, free to leave
    assert pol.seen[:9] == [(None, 0), (1, 3), (1, 4), (0, 1), (0, 2), (0, 3), (1, 1), (1, 2), (1, 3)]
    locks = [locked_mode(3, p, k) for p, k in pol.seen[:9]]
    assert locks == [None, None, None, 0, 0, None, 1, 1, None]


# -- counting in the assessment and its exports -------------------------------------------


def test_the_results_table_and_the_per_scenario_export_give_the_counts(tmp_path):
    import csv
    import gzip

    from ems_core import assess, report
    from ems_core.assess import AssessmentResult
    from ems_core.dynamics import simulate

    st = default_station()
    T = st.n_steps
    ub = np.zeros((3, T))
    ub[:, :24] = 60.0  # 24 steps at 60 kW: 48 kWh of throughput, half a cycle of the 48 kWh window
    ub[1, :48] = np.r_[np.full(24, 60.0), np.full(24, -40.0)]  # and back: 48 + 32 kWh
    modes = np.stack([_modes(T, [(1, 5), (0, 5)]), _modes(T, [(1, 10), (0, 10), (1, 10), (0, 10)]),
                      np.ones(T, dtype=int)])  # 1, 3 and 0 switches
    w = np.zeros((3, T + 1))
    trs = {"reference": simulate(st, np.zeros((3, T)), np.ones((3, T), dtype=int), w), "sdpo": simulate(st, ub, modes, w)}
    metrics = {}
    for s, tr in trs.items():
        m = assess.metrics_of(st, tr)
        m.update({k: np.zeros(3) for k in assess.METRICS if k not in m})
        metrics[s] = m
    res = AssessmentResult("quick", list(trs), metrics, {s: (tr.battery_kw, tr.mode) for s, tr in trs.items()},
                           {s: 0.0 for s in trs}, w, np.arange(3))
    row = {r["strategy"]: r for r in report.results_rows(res)}["SDPO"]
    assert (row["switches_per_day_mean"], row["switches_per_day_max"]) == (4 / 3, 3)
    assert row["throughput_kwh_per_day"] == pytest.approx((48 + 80 + 48) / 3, rel=SUM_RTOL)
    assert row["cycles_per_day"] == pytest.approx((48 + 80 + 48) / 3 / 96, rel=SUM_RTOL)
    md = report.table_markdown(report.results_rows(res), {"profile": "quick", "n_assessment": 3, "seed": 1,
                                                           "pm10_price": 5e-4})
    assert "| 1.3 / 3 | 59 (0.61) |" in md
    assert "Money is the electricity bill" not in md  # no charges at the defaults
    report.write_all(st, res, tmp_path, {"profile": "quick", "n_assessment": 3, "seed": 1, "pm10_price": 5e-4})
    with gzip.open(tmp_path / "per_scenario_metrics.csv.gz", "rt") as f:
        rows = [r for r in csv.DictReader(f) if r["strategy"] == "sdpo"]
    assert [int(r["switches"]) for r in rows] == [1, 3, 0]
    assert [float(r["throughput_kwh"]) for r in rows] == pytest.approx([48.0, 80.0, 48.0], rel=EXPORT_RTOL)
    assert [float(r["cycles"]) for r in rows] == pytest.approx([0.5, 80 / 96, 0.5], rel=EXPORT_RTOL)


# -- SDP with the mode in the state ------------------------------------------------------------

#: kernel vs reference: the same formulas in another summation order (as tests/test_sdp.py)
KERNEL_RTOL = 1e-12
#: (switch cost €, dwell, wear €/kWh) of the tiny SDP cases: a cost alone, a dwell alone, both with wear
OPERATING = [(0.3, 1, 0.0), (0.0, 3, 0.0), (0.2, 2, 0.01)]


def _tiny(T=3, **costs):
    from test_sdp import tiny_data, tiny_grids, tiny_laws

    names = ("switch_cost_eur", "min_dwell_steps", "wear_cost_eur_per_kwh")
    return tiny_data(T=T, **dict(zip(names, costs.get("costs", (0.0, 1, 0.0))))), tiny_grids(), tiny_laws(T=T)


@pytest.mark.parametrize("kind", ["sdpo", "sdpa"])
@pytest.mark.parametrize("costs", OPERATING)
def test_the_mode_state_recursion_equals_the_textbook_loop(kind, costs):
    from ems_core.sdp import solve_sdpa, solve_sdpo
    from _reference_sdp import reference_values

    data, grids, (law_of, law) = _tiny(costs=costs)
    res = solve_sdpo(data, grids, law_of) if kind == "sdpo" else solve_sdpa(data, grids, law)
    ref = reference_values(data, grids, law_of if kind == "sdpo" else law, kind)
    nw = 1 if kind == "sdpo" else grids.w_kwh.size
    assert res.values.shape == ref.shape == (4, 2 * costs[1], nw, 5, 6)
    np.testing.assert_allclose(res.values, ref, rtol=KERNEL_RTOL, atol=0)
    assert np.ptp(res.values[0], axis=0).max() > 0  # the mode state matters: a test that could fail


def test_wear_alone_keeps_the_state_and_equals_the_textbook_loop():
    from ems_core.sdp import solve_sdpa
    from _reference_sdp import reference_values

    data, grids, (_, law) = _tiny(costs=(0.0, 1, 0.02))
    res = solve_sdpa(data, grids, law)
    assert res.values.ndim == 4 and res.n_mode_states == 0
    np.testing.assert_allclose(res.values, reference_values(data, grids, law, "sdpa"), rtol=KERNEL_RTOL, atol=0)
    free = solve_sdpa(dataclasses_replace(data, wear_cost_eur_per_kwh=0.0), grids, law).values
    assert np.all(res.values >= free) and np.any(res.values > free)


def dataclasses_replace(obj, **changes):
    import dataclasses

    return dataclasses.replace(obj, **changes)


def test_one_state_per_mode_then_the_minimum_is_the_two_mode_step():
    """The Bellman kernel with two output states, one mode each, on the same next values, then the
    minimum over them: the paper's step (one state, both modes), bit for bit, and the same first minimiser."""
    from ems_core.sdp import _kernels
    from test_sdp import _random_step

    ev, money, pm10, sh = _random_step(np.random.default_rng(8))
    v2, a2 = np.empty(ev.shape), np.empty(ev.shape, np.int16)
    _kernels.bellman_step(ev, money, pm10, sh, np.ones((1, 2), np.bool_), v2, a2, True)
    per_mode = []
    for kernel in (_kernels.bellman_step, _kernels.bellman_step_serial):
        H, A = np.empty((2, *ev.shape[1:])), np.empty((2, *ev.shape[1:]), np.int16)
        kernel(np.concatenate([ev, ev]), money, pm10, sh, np.eye(2, dtype=np.bool_), H, A, True)
        per_mode.append((H, A))
    np.testing.assert_array_equal(per_mode[0][0], per_mode[1][0])  # parallel and serial twins agree
    np.testing.assert_array_equal(per_mode[0][1], per_mode[1][1])
    H, A = per_mode[0]
    np.testing.assert_array_equal(np.minimum(H[0], H[1]), v2[0])
    np.testing.assert_array_equal(np.where(H[1] < H[0], A[1], A[0]), a2[0])  # first minimiser in the order (mode, u)
    assert np.any(H[1] < H[0]) and np.any(H[0] < H[1])  # both modes win somewhere: a test that could fail


def _allowed(seq, d):
    """True if the mode sequence keeps every mode set at t ≥ 1 for d steps (the day's first mode is free)."""
    switches = [t for t in range(1, len(seq)) if seq[t] != seq[t - 1]]
    return all(b - a >= d for a, b in zip(switches, switches[1:]))


@pytest.mark.parametrize("switch_cost, dwell, wear", [(0.05, 1, 0.0), (0.0, 2, 0.0), (0.03, 3, 0.01), (0.0, 1, 0.02)])
def test_sdpo_with_the_mode_state_equals_brute_force_over_policies(switch_cost, dwell, wear):
    """Grid-aligned problem (tests/test_sdp.py): every visited state is a grid point, the noise moves
    no state, so the best policy is the best open-loop sequence; enumerate every (u, m)^T sequence that
    the dwell allows, charging each switch and each kWh through the battery, from the day's start."""
    import itertools

    from ems_core.sdp import Grids, solve_sdpo
    from test_sdp import tiny_data, tiny_laws

    T, hc, c0 = 5, 10.0, 60.0
    rng = np.random.default_rng(7)
    data = tiny_data(
        T=T, pm10_a=np.ones((T, 2)), pm10_b=np.tile([hc, -hc], (T, 1)),
        dt_h=1.0, charge_efficiency=1.0, discharge_efficiency=1.0,
        soc_min_kwh=0.0, soc_max_kwh=3.0, power_min_kw=-1.0, power_max_kw=1.0,
        pm10_price=rng.uniform(0.001, 0.01), load_kwh=np.sort(rng.uniform(0.5, 2.0, (T, 2)), axis=1),
        switch_cost_eur=switch_cost, min_dwell_steps=dwell, wear_cost_eur_per_kwh=wear,
    )
    grids = Grids(soc_kwh=np.linspace(0, 3, 4), pm10_ugm3=c0 + hc * np.arange(-T, T + 1),
                  ub_kw=np.array([-1.0, 0.0, 1.0]), ub_online_kw=np.array([-1.0, 0.0, 1.0]))
    law_of, _ = tiny_laws(T=T, K=4, seed=5)
    res = solve_sdpo(data, grids, law_of)

    def money(t, u, m):
        x = data.load_kwh[t, m] + data.dt_h * u
        return data.price_eur_per_kwh[t] * np.sum(law_of.probs[t + 1] * np.maximum(x - law_of.atoms_kwh[t + 1], 0.0))

    n_allowed = 0  # c0 is grid point T of the PM10 grid
    for i, s0 in enumerate(grids.soc_kwh):
        best = np.inf
        for modes in itertools.product((0, 1), repeat=T):
            if not _allowed(modes, dwell):
                continue
            n_allowed += i == 0
            for powers in itertools.product(grids.ub_kw, repeat=T):
                s, c, total = s0, c0, 0.0
                for t, (u, m) in enumerate(zip(powers, modes)):
                    s, c = s + u, c + (hc if m == 0 else -hc)
                    if s < 0.0 or s > 3.0:
                        break
                    total += money(t, u, m) + data.pm10_price * c + wear * abs(u)
                    total += switch_cost * (t > 0 and m != modes[t - 1])
                else:
                    best = min(best, total)
        start = float(res.value_at(0, s0, c0))  # no previous mode: min_m V_0[(m, 0)]
        assert start == pytest.approx(best, rel=KERNEL_RTOL)
    assert n_allowed == (2**T if dwell == 1 else sum(_allowed(m, dwell) for m in itertools.product((0, 1), repeat=T)))
    assert dwell == 1 or n_allowed < 2**T  # the dwell removes sequences: a test that could fail


@pytest.mark.parametrize("kind", ["sdpo", "sdpa"])
def test_online_decisions_with_the_mode_state_attain_the_reference_minimum(kind):
    from ems_core.sdp import SdpaPolicy, SdpoPolicy, solve_sdpa, solve_sdpo
    from _reference_sdp import reference_online_value

    data, grids, (law_of, law) = _tiny(T=4, costs=(0.02, 3, 0.01))
    res = solve_sdpo(data, grids, law_of) if kind == "sdpo" else solve_sdpa(data, grids, law)
    pol = (SdpoPolicy if kind == "sdpo" else SdpaPolicy)(res, data, law)
    rng = np.random.default_rng(4)
    d, seen_modes = 3, set()
    for _ in range(60):
        t = int(rng.integers(0, data.n_steps))
        s, c, w = rng.uniform(24, 30), rng.uniform(10, 130), float(rng.choice([0.0, rng.uniform(0, 5)]))
        prev = None if rng.uniform() < 0.2 else int(rng.integers(0, 2))
        held = int(rng.integers(1, 6))
        pol.observe_mode(prev, held)
        u, m = pol.decide(t, s, c, w)
        k = None if prev is None else prev * d + max(0, d - held)
        cond = law.conditional(t + 1, [w])
        ref = reference_online_value(data, res.grids, res.values[t + 1], t, s, c, cond.atoms_kwh[0], cond.probs[0], k)
        assert pol.last_value == pytest.approx(ref, rel=KERNEL_RTOL)
        if prev is not None and held < d:
            assert m == prev  # the dwell binds
        seen_modes.add((prev, m))
    assert (0, 1) in seen_modes or (1, 0) in seen_modes  # some decision switched


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sdpo", "sdpa"])
def test_sdp_policies_keep_the_dwell_and_switch_less_in_closed_loop(kind):
    """Quick profile, real laws: a 20-minute dwell and a switching cost are kept over whole days."""
    from ems_core.scenarios import load_or_make_sets
    from ems_core.sdp.build import build_sdpa_policy, build_sdpo_policy

    build = build_sdpo_policy if kind == "sdpo" else build_sdpa_policy
    st = default_station()
    opt, ass = load_or_make_sets(st, QUICK)
    free = build(st, QUICK, opt, cache=False)
    op = st.replace(ventilation__switch_cost_eur=0.05, ventilation__min_dwell_steps=10)
    held = build(op, QUICK, opt, cache=False)
    n_free = n_held = 0
    for w in ass.braking_kwh[:3]:
        n_free += int(run_day(st, free, w).trajectory.switches)
        tr = run_day(op, held, w).trajectory  # the simulator refuses a broken dwell
        n_held += int(tr.switches)
        sw = np.flatnonzero(tr.switched)
        assert np.all(np.diff(sw) >= 10)
    assert n_held < n_free


# -- the study of notebook 07 ------------------------------------------------------------------


def test_the_paired_interval_is_students():
    from scipy import stats

    from ems_core.studies.operable import t_interval

    d = np.array([1.0, 2.0, 4.0, 7.0])
    half = stats.t.ppf(0.975, 3) * d.std(ddof=1) / 2.0
    assert t_interval(d) == pytest.approx((3.5, 3.5 - half, 3.5 + half), rel=DIVISION_RTOL)


@pytest.mark.slow
def test_the_operable_study_writes_what_the_notebook_reads(tmp_path):
    """A tiny run of the three experiments: every file, numbers that agree with a direct replay."""
    from ems_core import outputs
    from ems_core.plots import operable as plots
    from ems_core.profiles import SdpGrid
    from ems_core.scenarios import load_or_make_sets
    from ems_core.studies import operable

    st = default_station()
    cfg = operable.OperableSettings(n_scenarios=2, switch_costs_eur=(0.0, 0.25), wear_multiples=(0.0, 3.0),
                                    dwell_steps=4, mpc_fine_block_steps=3,
                                    sdpa_dwell_grid=SdpGrid(n_soc=11, n_pm10=11, n_w=4, n_ub=11, n_ub_online=21))
    res = operable.run(st, QUICK, tmp_path, settings=cfg)
    on_disk = outputs.read_json(tmp_path / "operable.json")
    assert on_disk["switching"] == res["switching"]
    for name in ("switching", "wear", "dwell"):
        assert (tmp_path / f"operable_{name}.md").is_file() and (tmp_path / f"operable_{name}.csv").is_file()
    assert len(res["switching"]) == 3 * 2 and len(res["wear"]) == 3 * 2 and len(res["dwell"]) == 7
    # a cell replayed by hand: SDPO at the dearest switching cost, on the same two scenarios
    from ems_core.sdp.build import build_sdpo_policy

    opt, ass = load_or_make_sets(st, QUICK)
    dear = st.replace(ventilation__switch_cost_eur=0.25)
    pol = build_sdpo_policy(dear, QUICK, opt, cache=False)
    trs = [run_day(dear, pol, w).trajectory for w in ass.braking_kwh[:2]]
    row = next(r for r in res["switching"] if r["strategy"] == "SDPO" and r["switch_cost_eur"] == 0.25)
    assert row["switches_per_day"] == np.mean([t.switches for t in trs])
    assert row["switch_charges_eur"] == pytest.approx(0.25 * row["switches_per_day"], rel=SUM_RTOL)
    assert row["criterion_eur"] == pytest.approx(np.mean([t.objective for t in trs]), rel=SUM_RTOL)
    # the wear sweep moves the battery: dearer wear, less throughput (a test that could fail)
    for s in ("SDPO", "SDPA", "MPC"):
        w0, w3 = (r for r in res["wear"] if r["strategy"] == s)
        assert w3["throughput_kwh_per_day"] < w0["throughput_kwh_per_day"]
    # the equal-dwell rows are paired against MPC with the same dwell, itself at zero
    base = next(r for r in res["dwell"] if r["baseline"])
    assert base["criterion_minus_mpc_dwell_eur"] == 0.0 and base["min_dwell_steps"] == 4
    note = (tmp_path / "operable_note.md").read_text()
    assert f"{base['criterion_eur']:.2f} €" in note
    for save in (plots.save_switching, plots.save_wear, plots.save_dwell):
        assert save(res, tmp_path).stat().st_size > 0
