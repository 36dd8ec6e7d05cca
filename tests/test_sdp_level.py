"""SDPL (ems_core.beyond.sdpl): the smoothed-level law, its offline recursion and its online decision.

Oracles: the level recursion by hand; the fit on series drawn from the model
itself (γ within standard errors, β found); the offline values against the
textbook loop (every state, control and atom, V_{t+1} interpolated at the next
level); the online decision against the brute-force minimum over its candidates.
"""

from __future__ import annotations

import numpy as np
import pytest

from _reference_sdp import online_candidates
from ems_core.dynamics import SOC_ROUNDING_TOL_KWH as SOC_TOL_KWH
from ems_core.dynamics import StageData
from ems_core.scenarios import ScenarioSet, SealedSetError
from ems_core.sdp import Grids
from ems_core.sdp.grids import interpolate, power_grid
from ems_core.beyond.sdpl import LevelLaw, SdplPolicy, build_sdpl_policy, fit_level_law, level_grid, solve_level

#: kernel vs the textbook loop: same formulas, other summation orders (see tests/test_sdp.py).
KERNEL_RTOL = 1e-12
#: Statistical tolerance in standard errors (two-sided normal tail beyond 4.5 σ: 7e-6).
N_SE = 4.5


def tiny_data(T=4, seed=0) -> StageData:
    rng = np.random.default_rng(seed)
    return StageData(
        pm10_a=rng.uniform(0.4, 0.9, (T, 2)), pm10_b=rng.uniform(5.0, 40.0, (T, 2)),
        price_eur_per_kwh=rng.uniform(0.05, 0.09, T), load_kwh=np.sort(rng.uniform(1.5, 3.0, (T, 2)), axis=1),
        dt_h=1 / 30, charge_efficiency=0.95, discharge_efficiency=0.9, soc_min_kwh=24.0, soc_max_kwh=30.0,
        power_min_kw=-100.0, power_max_kw=100.0, pm10_price=5e-3, soc0_kwh=24.0, pm10_0_ugm3=60.0,
    )


def tiny_law(T=4, night=(2,), seed=1) -> LevelLaw:
    """Five V samples per step (one of them 0); step ``night`` has no braking at all (m_t = 0)."""
    rng = np.random.default_rng(seed)
    v = np.sort(np.concatenate([np.zeros((T, 1)), rng.uniform(0.3, 4.0, (T, 4))], axis=1), axis=1)
    mean = np.concatenate([[1.2], v.mean(axis=1)])
    for t in night:
        v[t - 1] = 0.0
        mean[t] = 0.0
    off = np.concatenate([[0, 0], 5 * np.arange(1, T + 1)])
    return LevelLaw(0.7, 0.6, mean, v.ravel(), off)


def tiny_grids(levels=(0.4, 0.8, 1.3, 2.5), n_s=6, n_c=5) -> Grids:
    return Grids(soc_kwh=np.linspace(24.0, 30.0, n_s), pm10_ugm3=np.linspace(20.0, 120.0, n_c),
                 ub_kw=power_grid(-100.0, 100.0, 5), ub_online_kw=power_grid(-100.0, 100.0, 11),
                 w_kwh=np.array(levels), name="tiny-level")


# -- the law ----------------------------------------------------------------------------------------


def test_levels_follow_the_recursion_by_hand():
    law = tiny_law()
    W = np.array([[0.0, 2.0, 0.0, 1.0, 3.0], [1.5, 0.0, 0.0, 0.0, 0.5]])
    L = law.levels(W)
    b, m = law.beta, law.step_mean_kwh
    for i in range(2):
        prev = 1.0
        for t in range(5):
            prev = b * prev + (1 - b) * (W[i, t] / m[t] if m[t] > 0 else 1.0)  # night: relax to 1
            assert L[i, t] == pytest.approx(prev, rel=1e-15)
            assert law.next_level(t, L[i, t - 1] if t else 1.0, W[i, t]) == pytest.approx(prev, rel=1e-15)


def test_conditional_law_is_level_to_the_gamma_times_v():
    law = tiny_law()
    lv = np.array([0.5, 1.0, 2.0])
    cond = law.conditional(3, lv)
    v, p = law.v_law(3)
    np.testing.assert_allclose(cond.atoms_kwh, lv[:, None] ** 0.6 * v[None, :], rtol=1e-15)
    assert np.allclose(cond.probs.sum(axis=1), 1.0) and v[0] == 0.0 and p[0] == pytest.approx(0.2)
    W = np.array([[1.0, 2.0, 0.0, 1.0, 3.0]])
    L = law.levels(W)
    ev = np.array([np.dot(*law.v_law(t)[::-1]) for t in range(1, 5)])
    np.testing.assert_allclose(law.one_step_mean(W)[0], L[0, :-1] ** 0.6 * ev, rtol=1e-14)
    with pytest.raises(ValueError):
        law.conditional(0, lv)
    with pytest.raises(ValueError):
        law.conditional(1, [0.0])


def draw_level_model(n, T, beta, gamma, rng, night=()):
    """W_{t+1} = ℓ_t^γ V_{t+1}, V = 0 w.p. 0.2 else lognormal(0.5, 0.6); m_t from the model's mean level."""
    W = np.zeros((n, T + 1))
    level = np.ones(n)
    W[:, 0] = rng.lognormal(0.5, 0.6, n)
    m = np.full(T + 1, np.exp(0.5 + 0.18) * 0.8)  # E[V] with ℓ ≈ 1; used only to normalise
    for t in range(T + 1):
        if t > 0:
            v = np.where(rng.random(n) < 0.2, 0.0, rng.lognormal(0.5, 0.6, n))
            W[:, t] = 0.0 if t in night else level**gamma * v
        level = beta * level + (1 - beta) * (W[:, t] / m[t] if t not in night else 1.0)
    return W


def test_fit_finds_the_model_that_generated_the_series():
    rng = np.random.default_rng(5)
    W = draw_level_model(3000, 60, beta=0.9, gamma=0.8, rng=rng, night=(20, 21))
    opt = ScenarioSet.from_array(W, "optimization", description="level model")
    law = fit_level_law(opt)
    assert law.beta == 0.9  # the held-out one-step error picks the smoothing that generated the data
    # γ: within-step least squares; its standard error from the same regression, on the levels of the fit
    L = law.levels(W)
    y, x = W[:, 1:], np.log(L[:, :-1])
    pos = y > 0
    xc = x - np.where(pos, x, 0).sum(0) / np.maximum(pos.sum(0), 1)
    yc = np.log(np.where(pos, y, 1)) - np.where(pos, np.log(np.where(pos, y, 1)), 0).sum(0) / np.maximum(pos.sum(0), 1)
    e = (yc - law.gamma * xc)[pos]
    se = np.sqrt(e @ e / e.size / (xc[pos] @ xc[pos]))
    # the fit's m_t is the sample mean, not the generator's constant: ℓ differs by a per-step factor,
    # which the per-step intercepts absorb only approximately; allow it on top of the sampling error
    assert abs(law.gamma - 0.8) < N_SE * se + 0.02
    assert np.all(law.v_values[law.v_offsets[21] : law.v_offsets[22]] == 0)  # a night step: V is 0


def test_the_fit_refuses_the_sealed_set():
    W = draw_level_model(50, 10, 0.8, 0.5, np.random.default_rng(0))
    with pytest.raises(SealedSetError):
        fit_level_law(ScenarioSet.from_array(W, "assessment"))
    with pytest.raises(ValueError):
        fit_level_law(ScenarioSet.from_array(W), betas=(1.0,))


# -- offline and online against the textbook loops --------------------------------------------------


def q_value(data, grids, Vnext, law, t, s, c, u, m, level):
    """E[L_t + V_{t+1}(s', c', ℓ'(ℓ, W))] at the atoms of W_{t+1} | ℓ, or inf if s' leaves the bounds."""
    s1 = s + float(data.soc_increment_kwh(u))
    if s1 < data.soc_min_kwh - SOC_TOL_KWH or s1 > data.soc_max_kwh + SOC_TOL_KWH:
        return np.inf
    c1 = data.pm10_a[t, m] * c + data.pm10_b[t, m]
    cond = law.conditional(t + 1, [level])
    a, p = cond.atoms_kwh[0], cond.probs[0]
    money = data.price_eur_per_kwh[t] * np.maximum(data.load_kwh[t, m] + data.dt_h * u - a, 0.0)
    ev = interpolate(grids, Vnext, np.full(a.size, s1), np.full(a.size, c1), law.next_level(t + 1, level, a))
    return float(np.sum(p * (money + data.pm10_price * c1 + ev)))


def test_offline_values_equal_the_textbook_loop():
    data, grids, law = tiny_data(), tiny_grids(n_s=5, n_c=4), tiny_law()
    res = solve_level(data, grids, law)
    T = data.n_steps
    V = np.zeros_like(res.values)
    for t in range(T - 1, -1, -1):
        for l, lv in enumerate(grids.w_kwh):
            for j, c in enumerate(grids.pm10_ugm3):
                for i, s in enumerate(grids.soc_kwh):
                    V[t, l, j, i] = min(q_value(data, grids, V[t + 1], law, t, s, c, u, m, lv)
                                        for m in (0, 1) for u in grids.ub_kw)
    np.testing.assert_allclose(res.values, V, rtol=KERNEL_RTOL)
    assert np.ptp(res.values[0], axis=0).max() > 0  # the level matters: a test that could fail


def test_online_decision_attains_the_brute_force_minimum_and_tracks_the_level():
    data, grids, law = tiny_data(), tiny_grids(), tiny_law()
    res = solve_level(data, grids, law)
    pol = SdplPolicy(res, data, law)
    rng = np.random.default_rng(4)
    for day in range(3):
        pol.start_day()
        level = 1.0
        for t in range(data.n_steps):  # t = 1 → 2 is the night step (every atom 0)
            s, c, w = rng.uniform(24, 30), rng.uniform(10, 130), float(rng.choice([0.0, rng.uniform(0, 5)]))
            pol.decide(t, s, c, w)
            level = float(law.next_level(t, level, w))
            assert pol.level == pytest.approx(level, rel=1e-15)
            ref = min(q_value(data, grids, res.values[t + 1], law, t, s, c, u, m, level)
                      for m in (0, 1) for u in online_candidates(data, grids.ub_online_kw, s))
            assert pol.last_value == pytest.approx(ref, rel=KERNEL_RTOL)
    with pytest.raises(RuntimeError):
        pol.decide(0, 25.0, 50.0, 1.0)  # the day was not restarted: the level would be stale
    pol.start_day()
    with pytest.raises(RuntimeError):
        pol.decide(1, 25.0, 50.0, 1.0)  # steps must come in order


def test_level_grid_is_bin_medians_of_the_visited_levels():
    W = draw_level_model(200, 30, 0.8, 0.6, np.random.default_rng(2))
    opt = ScenarioSet.from_array(W)
    law = fit_level_law(opt)
    g = level_grid(law, opt, 6)
    L = law.levels(W)[:, :-1].ravel()
    np.testing.assert_allclose(g, np.quantile(L, (np.arange(6) + 0.5) / 6), rtol=1e-15)


@pytest.mark.slow
def test_build_sdpl_policy_plays_a_day_on_the_quick_profile():
    from ems_core.policies import GreedyPolicy, run_day
    from ems_core.profiles import QUICK
    from ems_core.scenarios import load_or_make_sets
    from ems_core.station import default_station

    st = default_station()
    opt, ass = load_or_make_sets(st, QUICK)
    pol = build_sdpl_policy(st, QUICK, opt)
    assert pol.result.grids.w_kwh.size == QUICK.sdp.n_w and pol.law.source["role"] == "optimization"
    greedy = run_day(st, GreedyPolicy(st), ass.braking_kwh[0]).trajectory.objective
    for i in range(2):  # two days in a row: start_day resets the level
        day = run_day(st, pol, ass.braking_kwh[i])
        assert day.failures == 0
    assert run_day(st, pol, ass.braking_kwh[0]).trajectory.objective < greedy


def test_memoryless_control_is_the_empirical_marginal_whatever_the_level():
    from ems_core.beyond.sdpl import memoryless

    W = draw_level_model(200, 30, 0.8, 0.6, np.random.default_rng(3))
    opt = ScenarioSet.from_array(W)
    law = fit_level_law(opt)
    ctl = memoryless(law, opt)
    assert (ctl.gamma, ctl.beta) == (0.0, law.beta) and law.gamma > 0.3
    for t in (1, 17, 30):
        cond = ctl.conditional(t, [0.3, 1.0, 3.0])
        vals, counts = np.unique(W[:, t], return_counts=True)
        for row in range(3):
            np.testing.assert_array_equal(cond.atoms_kwh[row], vals)
            np.testing.assert_allclose(cond.probs[row], counts / W.shape[0], rtol=1e-15)
