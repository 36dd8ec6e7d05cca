"""A user's policy in the sealed assessment: the protocol, the guard's faults, the report and the CLI."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from ems_core import assess, cli, paths, tuning
from ems_core.beyond import own_policy
from ems_core.beyond.own_policy import GuardedPolicy, ProtocolError
from ems_core.policies import GreedyPolicy, Policy, run_day
from ems_core.profiles import QUICK
from ems_core.station import default_station, from_dict

EXAMPLE = paths.PROJECT_DIR / "examples" / "threshold_controller.py"


@pytest.fixture(scope="module")
def station():
    return default_station()


@pytest.fixture(scope="module")
def braking(station):
    rng = np.random.default_rng(11)
    return rng.gamma(2.0, 1.5, (3, station.n_steps + 1)) * (station.inputs.trains_per_h > 0)


class Faulty:
    """Greedy, except at ``step`` of every day, where it does ``what``."""

    def __init__(self, station, what, step=5):
        self.greedy, self.what, self.step = GreedyPolicy(station), what, step

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        if t != self.step:
            return self.greedy.decide(t, soc_kwh, pm10_ugm3, last_braking_kwh)
        if self.what == "raise":
            raise ZeroDivisionError("boom")
        if self.what == "sleep":
            time.sleep(0.2)
            return 0.0, 1
        return {"nan": (float("nan"), 1), "huge": (1e9, 1), "mode": (0.0, 3), "none": None,
                "bool": (0.0, True)}[self.what]


@pytest.mark.parametrize("what, kind", [("raise", "raised"), ("nan", "not_finite"), ("huge", "infeasible_power"),
                                        ("mode", "bad_mode"), ("none", "bad_output"), ("bool", "bad_mode"),
                                        ("sleep", "timeout")])
def test_each_fault_is_counted_located_and_replaced_by_the_safe_control(station, braking, what, kind):
    guard = GuardedPolicy(station, Faulty(station, what), "faulty", time_limit_s=0.05)
    for i, w in enumerate(braking):
        day = run_day(station, guard, w)
        assert (day.failures, day.fallback_decisions) == (1, 1)
        assert day.extras[f"faults_{kind}"] == 1.0 and sum(day.extras.values()) == 1.0
        tr = day.trajectory
        assert tr.battery_kw[5] == 0.0 and tr.mode[5] == tr.mode[4]  # idle, the previous mode
    assert guard.fault_counts[kind] == len(braking) and sum(guard.fault_counts.values()) == len(braking)
    assert [(f.scenario, f.step, f.kind) for f in guard.faults] == [(i, 5, kind) for i in range(len(braking))]


def test_a_fault_at_the_first_step_falls_back_to_high_airflow(station, braking):
    guard = GuardedPolicy(station, Faulty(station, "raise", step=0), "faulty")
    tr = run_day(station, guard, braking[0]).trajectory
    assert (tr.battery_kw[0], tr.mode[0]) == (0.0, 1)


def test_a_sound_policy_decides_as_it_would_alone(station, braking):
    """The guard is transparent: the same trajectory, bit for bit, and no fault."""
    guard = GuardedPolicy(station, GreedyPolicy(station), "greedy_guarded")
    for w in braking:
        alone = run_day(station, GreedyPolicy(station), w).trajectory
        day = run_day(station, guard, w)
        assert day.fallback_decisions == 0 and day.clips == 0
        np.testing.assert_array_equal(day.trajectory.battery_kw, alone.battery_kw)
        np.testing.assert_array_equal(day.trajectory.mode, alone.mode)
        assert day.trajectory.objective == alone.objective


def test_a_broken_minimum_dwell_is_a_fault(braking):
    st = default_station()
    st = from_dict({**st.to_dict(), "ventilation": {**st.to_dict()["ventilation"], "min_dwell_steps": 3}})

    class Flapping:
        def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
            return 0.0, t % 2

    guard = GuardedPolicy(st, Flapping(), "flapping")
    day = run_day(st, guard, braking[0])  # run_day's simulator re-checks the dwell: it does not raise
    assert guard.fault_counts["dwell"] == day.fallback_decisions > 0
    assert guard.faults[0].step == 2 and guard.faults[0].kind == "dwell"  # the first mode may be left at once


def test_a_power_past_its_bound_by_rounding_is_clipped_and_counted(station, braking):
    class Over:
        def __init__(self):
            self.station = station

        def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
            from ems_core import dynamics
            return dynamics.feasible_power_range(self.station, soc_kwh)[1] + 0.5 * own_policy.CLIP_TOL_KW, 1

    guard = GuardedPolicy(station, Over(), "over")
    day = run_day(station, guard, braking[0])
    assert day.clips == station.n_steps and day.fallback_decisions == 0


def test_objects_off_the_protocol_are_refused_in_one_line(station):
    class NoDecide:
        pass

    class Clairvoyant(GreedyPolicy):
        clairvoyant = True

    class TwoArgs:
        def decide(self, t, soc):
            return 0.0, 1

    for obj, words in [(NoDecide(), "has no method decide"), (Clairvoyant(station), "clairvoyant"),
                       (TwoArgs(), "must take")]:
        with pytest.raises(ProtocolError, match=words):
            own_policy.check_protocol(obj)
    with pytest.raises(ValueError, match="positive"):
        GuardedPolicy(station, GreedyPolicy(station), "g", time_limit_s=0.0)
    for name in ("sdpo", "my policy", ""):
        with pytest.raises(ValueError):
            own_policy.check_name(name)


def test_policies_are_loaded_by_module_or_by_file(station):
    assert own_policy.load_policy("ems_core.policies:GreedyPolicy") is GreedyPolicy
    cls = own_policy.load_policy(f"{EXAMPLE}:ThresholdController")
    obj = own_policy.instantiate(cls, station, QUICK)
    u, m = obj.decide(0, station.battery.initial_soc_kwh, station.air.initial_pm10_ugm3, 0.0)
    assert m in (0, 1) and np.isfinite(u)
    for spec, words in [("ems_core.policies", "package.module:Name"), ("no_such_module_xyz:A", "cannot import"),
                        ("ems_core.policies:Nope", "has no 'Nope'"), ("/no/such/file.py:A", "cannot import")]:
        with pytest.raises(ProtocolError, match=words):
            own_policy.load_policy(spec)


def test_code_digest_follows_the_module_source():
    a = own_policy.code_digest(GreedyPolicy)
    assert a == own_policy.code_digest(GreedyPolicy(default_station())) and len(a) == 16
    assert a != own_policy.code_digest(own_policy.GuardedPolicy)


def test_run_guarded_uses_the_chunk_runner_and_caches_nothing(station, braking, tmp_path):
    guard = GuardedPolicy(station, Faulty(station, "raise"), "mine")
    before = set(assess.STRATEGIES)
    res = own_policy.run_guarded(station, QUICK, "mine", guard, braking)
    assert set(assess.STRATEGIES) == before and not any(k[2] == "mine" for k in assess._POLICIES)
    m = res.metrics["mine"]
    np.testing.assert_array_equal(m["fallback_decisions"], np.ones(len(braking)))
    np.testing.assert_array_equal(m["faults_raised"], np.ones(len(braking)))
    assert not list(paths.BUILD_DIR.rglob("mine_*.npz"))  # its chunks went to a removed temporary folder


def _result(names, costs, objective=None, lower=None, upper=None):
    """A hand-made AssessmentResult: ``costs[name]`` per scenario; every other metric zero."""
    n = len(next(iter(costs.values())))
    metrics = {}
    for s in names:
        m = {k: np.zeros(n) for k in assess.METRICS}
        m["cost_eur"] = np.asarray(costs[s], dtype=float)
        m["objective"] = np.asarray((objective or costs)[s], dtype=float)
        metrics[s] = m
    if lower is not None:
        metrics["perfect_foresight"]["lower_eur"] = np.asarray(lower, float)
        metrics["perfect_foresight"]["upper_eur"] = np.asarray(upper, float)
    return assess.AssessmentResult("quick", list(names), metrics, {s: (np.zeros((n, 1)), np.zeros((n, 1))) for s in names},
                                   {s: 0.0 for s in names}, np.zeros((n, 2)), np.arange(n))


def test_comparisons_count_wins_by_brute_force():
    rng = np.random.default_rng(3)
    costs = {s: rng.normal(10, 1, 9).round(1) for s in ("reference", "sdpo", "mpc", "mine")}
    costs["mine"][:3] = costs["sdpo"][:3]  # three ties
    rows = own_policy.comparison_rows(_result(list(costs), costs), "mine", metrics=("cost_eur",))
    assert [r["against"] for r in rows] == ["SDPO", "MPC"]
    for r, other in zip(rows, ("sdpo", "mpc")):
        pairs = list(zip(costs["mine"], costs[other]))
        assert r["policy_wins"] == sum(a < b for a, b in pairs) and r["against_wins"] == sum(a > b for a, b in pairs)
        assert r["ties"] == sum(a == b for a, b in pairs)
        assert r["ci95_low_eur"] < r["mean_policy_minus_against_eur"] == pytest.approx(np.mean(costs["mine"] - costs[other]))


def test_baselines_rank_by_criterion_with_the_bracket_share():
    """The share closed form: (ref − x) / (ref − bound), with every day alike."""
    costs = {"reference": [10.0, 10.0], "greedy": [8.0, 8.0], "sdpo": [6.0, 6.0], "mine": [7.0, 7.0],
             "perfect_foresight": [5.5, 5.5]}
    res = _result(list(costs), costs, lower=[5.0, 5.0], upper=[5.5, 5.5])
    rows = own_policy.baselines_rows(res)
    assert [r["strategy"] for r in rows] == ["Perfect foresight", "SDPO", "mine", "Greedy"]
    mine = rows[2]
    assert mine["rank"] == 3 and mine["bracket_share_vs_lower"] == pytest.approx(3 / 5)
    assert mine["bracket_share_vs_plan"] == pytest.approx(3 / 4.5)


def _untuned(monkeypatch, station):
    monkeypatch.setattr(tuning, "tuned_station", lambda profile, st=None, **kw: (st or station, None))


def test_assess_own_policies_writes_its_report_in_a_folder_of_its_own(monkeypatch, station, tmp_path):
    _untuned(monkeypatch, station)
    own = own_policy.assess_own_policies({"faulty": lambda st, pr: Faulty(st, "nan")}, QUICK,
                                         strategies=["reference", "greedy"], executor="serial", n_scenarios=4)
    assert own.out_dir.is_relative_to(paths.BUILD_DIR / "quick" / "own")
    names = {p.name for p in own.out_dir.iterdir()}
    assert {"results_table.md", "comparisons.csv", "baselines.md", "faults.csv", "faults_summary.md",
            "own_results.json", "station_used.toml"} <= names
    assert own.data["faults"] == [{"policy": "faulty", "scenarios": 4, "scenarios_with_faults": 4, "faults": 4,
                                   **{k: 4 * (k == "not_finite") for k in own_policy.FAULT_KINDS}}]
    assert [r["against"] for r in own.data["comparisons"]] == ["Greedy", "Greedy"]
    assert "faulty" in own.data["strategies"]
    lines = (own.out_dir / "faults.csv").read_text().splitlines()
    assert lines[0] == "policy,scenario,step,kind,message" and len(lines) == 5
    assert lines[1].startswith("faulty,0,5,not_finite,")


def test_cli_assess_policy_runs_the_shipped_example(monkeypatch, station, capsys):
    _untuned(monkeypatch, station)
    monkeypatch.setattr(own_policy, "DEFAULT_STRATEGIES", ("reference", "greedy"))
    real = own_policy.assess_own_policies
    monkeypatch.setattr(own_policy, "assess_own_policies", lambda *a, **kw: real(*a, **{**kw, "n_scenarios": 3}))
    rc = cli.main(["assess", "--executor", "serial", "--policy", f"mine={EXAMPLE}:ThresholdController"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "mine" in out.out and "report in " in out.out


def test_cli_assess_policy_refuses_a_bad_spec_in_one_line(capsys):
    rc = cli.main(["assess", "--policy", "ems_core.policies"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1


def test_a_policy_subclass_keeps_its_own_counts(station, braking):
    class Clipper(Policy):
        def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
            self.stats.clips += 1
            return 0.0, 1

    day = run_day(station, GuardedPolicy(station, Clipper(), "clipper"), braking[0])
    assert day.clips == station.n_steps


def test_fault_records_are_capped_but_every_fault_is_counted(station, braking, monkeypatch):
    monkeypatch.setattr(own_policy, "MAX_FAULT_RECORDS", 2)

    class Always:
        def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
            raise RuntimeError("no")

    guard = GuardedPolicy(station, Always(), "always")
    run_day(station, guard, braking[0])
    assert len(guard.faults) == 2 and guard.fault_counts["raised"] == station.n_steps
    assert dataclasses.asdict(guard.faults[0]) == {"scenario": 0, "step": 0, "kind": "raised", "message": "RuntimeError: no"}


def test_a_hanging_decision_is_stopped_and_the_alarm_handler_restored(station, braking, monkeypatch):
    import signal

    monkeypatch.setattr(own_policy, "HANG_LIMIT_S", 0.2)

    class Hangs:
        def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
            if t == 3:
                time.sleep(30.0)
            return 0.0, 1

    before = signal.getsignal(signal.SIGALRM)
    guard = GuardedPolicy(station, Hangs(), "hangs", time_limit_s=0.1)
    t0 = time.perf_counter()
    day = run_day(station, guard, braking[0])
    assert time.perf_counter() - t0 < 10.0  # stopped at the hang limit, not after 30 s
    assert guard.faults[0].step == 3 and guard.faults[0].kind == "timeout" and day.fallback_decisions == 1
    assert signal.getsignal(signal.SIGALRM) is before and signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


def test_assess_own_policies_checks_every_argument_before_any_work(monkeypatch, station):
    def no_tuning(*a, **kw):
        raise AssertionError("tuned before the arguments were checked")

    monkeypatch.setattr(tuning, "tuned_station", no_tuning)
    good = {"g": GreedyPolicy(station)}
    for kw, words in [(dict(policies={}), "no policy"), (dict(policies={"sdpo": GreedyPolicy(station)}), "project"),
                      (dict(policies={"x": object()}), "has no method decide"),
                      (dict(policies=good, strategies=["nope"]), "unknown strategies"),
                      (dict(policies=good, executor="threads"), "executor"),
                      (dict(policies=good, time_limit_s=-1.0), "time limit"),
                      (dict(policies=good, n_scenarios=1), "n_scenarios")]:
        policies = kw.pop("policies")
        with pytest.raises((ValueError, ProtocolError), match=words):
            own_policy.assess_own_policies(policies, QUICK, **kw)


def test_a_project_strategy_passed_as_a_users_gives_the_projects_numbers(monkeypatch, station):
    """The oracle of the whole path: greedy's builder under another name ties greedy on every scenario."""
    from ems_core.policies import build_greedy_policy

    _untuned(monkeypatch, station)
    own = own_policy.assess_own_policies({"greedy_again": build_greedy_policy}, QUICK,
                                         strategies=["reference", "greedy"], executor="serial", n_scenarios=5)
    res = own.result
    for k in assess.METRICS:
        if not k.startswith("decision"):
            np.testing.assert_array_equal(res.metrics["greedy_again"][k], res.metrics["greedy"][k], err_msg=k)
    np.testing.assert_array_equal(res.controls["greedy_again"][0], res.controls["greedy"][0])
    assert all(r["ties"] == 5 and r["policy_wins"] == r["against_wins"] == 0 for r in own.data["comparisons"])
