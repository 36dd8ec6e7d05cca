"""The Gymnasium environment: the checker passes, an SDPO episode costs what run_day says, the sealed set is refused."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ems_core import ulps
from ems_core.beyond.gym_env import NO_MODE, FlatStationEnv, StationEnv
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


def _play(env: StationEnv, policy, day: int):
    """One episode driven by a protocol policy: (stage costs, battery kW, modes)."""
    obs, _ = env.reset(options={"day": day})
    policy.start_day(None)
    stages, ub, modes = [], [], []
    done = False
    while not done:
        prev = None if obs["prev_mode"] == NO_MODE else int(obs["prev_mode"])
        policy.observe_mode(prev, int(obs["steps_in_mode"]))
        u, m = policy.decide(int(obs["t"]), float(obs["soc_kwh"][0]), float(obs["pm10_ugm3"][0]),
                             float(obs["last_braking_kwh"][0]))
        obs, r, done, trunc, info = env.step({"battery_kw": np.array([u]), "mode": m})
        assert not trunc and not info["clipped"] and not info["mode_imposed"]
        stages.append(info["stage_eur"])
        assert r == -info["stage_eur"]
        ub.append(u)
        modes.append(m)
    return np.array(stages), np.array(ub), np.array(modes)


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
    stages, ub, modes = _play(StationEnv(station, opt), policy_factory(), day)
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
