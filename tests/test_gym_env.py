"""The Gymnasium environment: the checker passes, an SDPO episode costs what run_day says, the sealed set is refused."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ems_core import ulps
from ems_core.beyond.gym_env import FlatStationEnv, StationEnv, play_episode
from ems_core.policies import GreedyPolicy, run_day
from ems_core.profiles import QUICK
from ems_core.scenarios import ScenarioSet, SealedSetError, load_or_make_sets
from ems_core.station import default_station, from_dict

#: the episode's return is a sequential sum of T = 720 stage costs, run_day's objective NumPy's pairwise
#: sum of the same terms: each rounding of a sum of n positive terms is within n ulps of the total, so
#: T ulps bound the gap with room (the terms themselves agree to 0 ulps, checked exactly)
RETURN_ULPS = 720


@pytest.fixture(scope="module")
def station():
    return default_station()


@pytest.fixture(scope="module")
def sets(station):
    return load_or_make_sets(station, QUICK)


#: the protocol's form keeps the battery power in kW, which the checker advises against (a normalized
#: Box suits RL libraries better: the flat form has one, and passes with no warning)
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space:UserWarning")
def test_check_env_passes_on_the_protocols_form(station, sets):
    check_env(StationEnv(station, sets[0]), skip_render_check=True)


def test_check_env_passes_on_the_flat_form_without_a_warning(station, sets):
    check_env(FlatStationEnv(station, sets[0]), skip_render_check=True)


def test_the_assessment_set_is_refused(station, sets):
    with pytest.raises(SealedSetError, match="sealed"):
        StationEnv(station, sets[1])


def test_reset_draws_optimization_days_and_refuses_bad_ones(station, sets):
    env = StationEnv(station, sets[0])
    days = {env.reset(seed=s)[1]["day"] for s in range(20)}
    assert len(days) > 1 and all(0 <= d < sets[0].n for d in days)
    assert env.reset(seed=4)[1] == env.reset(seed=4)[1]
    for bad in (-1, sets[0].n, 1.5, True):
        with pytest.raises(ValueError, match="day must be"):
            env.reset(options={"day": bad})
    with pytest.raises(RuntimeError, match="reset"):
        StationEnv(station, sets[0]).step({"battery_kw": np.array([0.0]), "mode": 1})


def _episode_equals_run_day(station, opt, policy_factory, day):
    w = opt.braking_kwh[day]
    ref = run_day(station, policy_factory(), w).trajectory
    ep = play_episode(StationEnv(station, opt), policy_factory(), day)
    assert not ep.changed.any()  # the policy's controls are feasible: the env applied them as they were
    stages, ub, modes = ep.stage_eur, ep.battery_kw, ep.mode
    np.testing.assert_array_equal(ub, ref.battery_kw)  # the same decisions, from the same states
    np.testing.assert_array_equal(modes, ref.mode)
    expected = ref.money_eur + ref.discomfort
    if ref.switch_eur.any() or ref.wear_eur.any():
        expected = expected + ref.switch_eur + ref.wear_eur
    assert ulps.disagreement(stages, expected, exact=True) is None  # each stage cost bit for bit
    assert np.sum(stages) == ref.objective  # the same pairwise sum of the same terms
    assert ulps.ulps_apart(sum(stages), ref.objective) <= RETURN_ULPS


def test_a_greedy_episode_costs_what_run_day_says(station, sets):
    _episode_equals_run_day(station, sets[0], lambda: GreedyPolicy(station), day=3)


def test_operating_costs_enter_the_reward_as_the_simulator_adds_them(sets):
    d = default_station().to_dict()
    d["ventilation"] = {**d["ventilation"], "switch_cost_eur": 0.37, "min_dwell_steps": 3}
    d["battery"] = {**d["battery"], "wear_cost_eur_per_kwh": 0.011}
    st = from_dict(d)

    class Alternating(GreedyPolicy):
        def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
            u, _ = super().decide(t, soc_kwh, pm10_ugm3, last_braking_kwh)
            return u, (t // 3) % 2

    _episode_equals_run_day(st, sets[0], lambda: Alternating(st), day=1)


def test_the_env_clips_into_the_feasible_range_and_the_dwell(sets):
    d = default_station().to_dict()
    d["ventilation"] = {**d["ventilation"], "min_dwell_steps": 4}
    st = from_dict(d)
    env = StationEnv(st, sets[0])
    env.reset(options={"day": 0})
    env.step({"battery_kw": np.array([0.0]), "mode": 0})
    env.step({"battery_kw": np.array([0.0]), "mode": 1})  # t = 1: a switch
    _, _, _, _, info = env.step({"battery_kw": np.array([st.battery.power_max_kw]), "mode": 0})
    assert info["mode_imposed"] and info["mode"] == 1
    assert info["clipped"] == (info["battery_kw"] < st.battery.power_max_kw)


def test_the_flat_wrapper_maps_its_boxes_onto_the_protocol(station, sets):
    env = FlatStationEnv(station, sets[0])
    obs, _ = env.reset(options={"day": 2})
    assert obs.shape == (6,) and obs[0] == 0 and obs[4] == -1.0
    obs, _, _, _, info = env.step(np.array([0.0, 0.3]))
    assert info["mode"] == 1 and obs[4] == 1.0 and obs[0] == 1 and info["battery_kw"] == 0.0
    b = station.battery
    for share, kw in ((1.0, b.power_max_kw), (-1.0, b.power_min_kw), (-0.5, 0.5 * b.power_min_kw)):
        _, _, _, _, info = env.step(np.array([share, -0.2]))
        assert info["mode"] == 0 and (info["battery_kw"] == kw or info["clipped"])  # the SoC may clip it


@pytest.mark.slow
def test_an_sdpo_episode_costs_what_run_day_says(station, sets):
    """The project's SDPO (quick profile grids) played in the environment, against run_day on the same day."""
    from ems_core.sdp.build import build_sdpo_policy

    pol = build_sdpo_policy(station, QUICK, sets[0])
    _episode_equals_run_day(station, sets[0], lambda: pol, day=5)


def test_a_user_array_is_an_optimization_set_unless_marked(station):
    w = np.zeros((2, station.n_steps + 1))
    StationEnv(station, ScenarioSet.from_array(w))
    with pytest.raises(SealedSetError):
        StationEnv(station, ScenarioSet.from_array(w, role="assessment"))


# -- notebook 08's model-free rule and its search ---------------------------------------------


def test_cross_entropy_finds_the_minimum_of_a_quadratic():
    from ems_core.beyond.learned import cross_entropy

    target = np.array([2.0, 7.0, 5.0])

    def f(x):
        return float(np.sum((x - target) ** 2))

    kw = dict(iterations=20, population=30, seed=5)
    res = cross_entropy(f, np.zeros(3), np.full(3, 10.0), **kw)
    # the spread's floor is 1 % of the box (0.1): the best point lies within a few floors of the minimum
    assert np.abs(res.theta - target).max() < 0.3 and res.evaluations == 600
    assert [r["best_cost_eur"] for r in res.history] == sorted((r["best_cost_eur"] for r in res.history), reverse=True)
    again = cross_entropy(f, np.zeros(3), np.full(3, 10.0), **kw)
    np.testing.assert_array_equal(again.theta, res.theta)  # seeded: the same search
    with pytest.raises(ValueError, match="population"):
        cross_entropy(f, np.zeros(3), np.ones(3), iterations=1, population=1)


def test_the_threshold_rule_with_its_extremes_is_the_greedy_rule(station, sets):
    """PM10 threshold 0 (always high), discharge at any price down to the window's floor, never buy."""
    from ems_core.beyond.learned import ThresholdRule

    rule = ThresholdRule(station, [0.0, 0.0, 0.0, -1.0, 0.0])
    for day in (0, 4):
        w = sets[0].braking_kwh[day]
        day_a = run_day(station, rule_policy(rule), w)
        assert day_a.fallback_decisions == 0 and day_a.clips == 0  # the guard found nothing to replace
        a = day_a.trajectory
        b = run_day(station, GreedyPolicy(station), w).trajectory
        np.testing.assert_array_equal(a.mode, b.mode)
        # the shortfall is (load − w)/Δ in greedy, load/Δ − w/Δ here: apart by rounding only
        assert ulps.disagreement(a.battery_kw, b.battery_kw, scale=ulps.power_scale_kw(station), ulps=64) is None
        assert a.objective == pytest.approx(b.objective, rel=1e-12)


def rule_policy(rule):
    from ems_core.beyond.own_policy import GuardedPolicy

    return GuardedPolicy(default_station(), rule, "rule")


def test_the_threshold_rule_is_always_feasible(station, sets):
    from ems_core.beyond.learned import ThresholdRule, search_box

    lo, hi = search_box(station)
    rng = np.random.default_rng(2)
    env = StationEnv(station, sets[0])
    for _ in range(4):
        theta = rng.uniform(lo, hi)
        ep = play_episode(env, ThresholdRule(station, theta), int(rng.integers(sets[0].n)))
        assert not ep.changed.any()
    with pytest.raises(ValueError, match="five|5 finite"):
        ThresholdRule(station, [1.0, 2.0])


def test_notebook_08s_training_writes_its_record(station, tmp_path):
    from ems_core import outputs
    from ems_core.beyond.learned import PARAMETERS, ThresholdRule, rule_cost
    from ems_core.studies import own_controller

    cfg = own_controller.TrainingSettings(iterations=2, population=3, days=2)
    rec = own_controller.train(station, QUICK, tmp_path, settings=cfg)
    assert outputs.read_json(tmp_path / "own_controller_training.json")["theta"] == rec["theta"]
    assert rec["evaluations"] == 6 and rec["env_steps"] == 6 * 2 * station.n_steps
    assert len(rec["history"]) == 2 and (tmp_path / "own_controller_training.md").is_file()
    opt, _ = load_or_make_sets(station, QUICK)
    theta = [rec["theta"][k] for k in PARAMETERS]
    assert rule_cost(StationEnv(station, opt), theta, rec["days"]) == rec["training_cost_eur"]  # replayed exactly
    ThresholdRule(station, theta)


def test_notebook_08s_note_reads_its_numbers_from_the_files():
    from ems_core.studies import own_controller

    training = {"settings": {"iterations": 2, "population": 3}, "days": [1, 2], "evaluations": 6, "env_steps": 8640,
                "wall_time_s": 1.25, "cpu_time_s": 1.0, "cpu_count": 2}
    base = {"rank": 3, "criterion_eur": 12.345, "money_savings_eur": -6.5, "pm10_mean_ugm3": 100.0, "scenarios": 40,
            "bracket_share_vs_lower": 0.5, "bracket_share_vs_plan": 0.55}
    results = {"baselines": [{**base, "strategy": own_controller.NAME}, {**base, "strategy": "SDPO"}],
               "comparisons": [{"metric": "objective", "against": "SDPO", "policy_wins": 7, "scenarios": 40,
                                "mean_policy_minus_against_eur": 0.25, "ci95_low_eur": 0.125, "ci95_high_eur": 0.375}],
               "faults": [{"faults": 3}]}
    note = own_controller.closing_note(training, results)
    for s in ("ranks 3 of 2", "12.35 €", "6.50 € a day of electricity saved", "50.0 %", "55.0 %",
              "cheaper on 7 of 40", "+0.250 € a day [+0.125, +0.375]", "6 candidates (2 iterations of 3)",
              "8,640 environment steps in 1.2 s wall", "Faulty decisions in the assessment: 3."):
        assert s in note, s
