"""The deterministic MILP: a problem solved on paper, the linearizations, the two solve paths agreeing."""

from __future__ import annotations

import numpy as np
import pytest

from ems_core import dynamics
from ems_core.mpc import milp
from ems_core.mpc.enumdp import solve_enum_dp
from ems_core.station import default_station

from _hand_problems import hand_horizon

#: Primal feasibility of HiGHS and CBC is 1e-7 on rows whose entries are O(1-100):
#: values compared against a hand optimum may be off by that, times the row scale.
VALUE_TOL = 1e-6
#: PuLP reads CBC's solution file, which prints 8 significant digits: values up to ~240 µg/m³
#: come back to ±5e-6, so checks on CBC's primal values use this instead of VALUE_TOL.
CBC_VALUE_TOL = 1e-5
#: Relative gap asked of the solvers when two of them are compared.
COMPARE_GAP = 1e-6

SOLVERS = ["cbc", "pulp-highs", "enum-dp"]


def solve(data, name, *, gap=COMPARE_GAP, time_limit_s=60.0, relax=False):
    if name == "enum-dp":  # exact, no gap nor time limit, no relaxation
        assert not relax
        return solve_enum_dp(data)
    return milp.solve_pulp(data, name, time_limit_s=time_limit_s, mip_gap=gap, relax=relax)


@pytest.fixture(scope="module")
def station():
    return default_station()


def hand_problem(**changes) -> milp.HorizonData:
    """Two steps of one hour with round numbers (derivation in test_hand_problem_optimum).

    Battery lossless, SoC in [0, 10] kWh from 0, power ±10 kW. Step 0: price 1,
    braking 5 kWh, load 2 kWh; step 1: price 3, no braking, load 2 kWh. High
    ventilation adds 1 kWh. PM10: c' = 0.5 c + 10 (low), and the high mode
    subtracts g (c − 20) with g = 0.25; c_0 = 40; λ = 0.01.
    """
    kw = dict(
        t0=0, h=2, soc0_kwh=0.0, pm10_0_ugm3=40.0, braking_kwh=np.array([5.0, 0.0]), price=np.array([1.0, 3.0]),
        base_load_kwh=np.array([2.0, 2.0]), vent_extra_kwh=1.0, A0=np.array([0.5, 0.5]), B0=np.array([10.0, 10.0]),
        gco=np.array([5.0, 5.0]), g=0.25, pm10_lo=np.array([40.0, 0.0, 0.0]), pm10_hi=np.array([40.0, 100.0, 100.0]),
        block=np.array([0, 1]), n_blocks=2, lam=0.01, dt_h=1.0, rho_c=1.0, rho_d=1.0, soc_min_kwh=0.0,
        soc_max_kwh=10.0, power_min_kw=-10.0, power_max_kw=10.0,
    )
    kw.update(changes)
    return hand_horizon(**kw)


@pytest.mark.parametrize("name", SOLVERS)
def test_hand_problem_optimum(name):
    """On paper: c_1 = 30 − 5 y_0; c_2 = 0.5 c_1 + 10 − 0.25 (c_1 − 20) y_1, so
    λ(c_1 + c_2) is 0.55, 0.475, 0.525, 0.4625 for (y_0, y_1) = 00, 10, 01, 11.
    Money: the 3 − y_0 kWh of surplus braking are stored for free and cover the
    2 + y_1 kWh of step 1 if y_0 + y_1 ≤ 1 (money 0); for 11 the missing kWh is
    bought at step 0's price 1 (cheaper than 3): money 1. Optimum: y = (1, 0),
    u = (+2, −2) kW, s = (0, 2, 0), c = (40, 25, 22.5), objective 0.475."""
    plan = solve(hand_problem(), name)
    assert plan.status == milp.OPTIMAL
    assert plan.objective == pytest.approx(0.475, abs=VALUE_TOL)
    np.testing.assert_array_equal(plan.mode, [1, 0])
    np.testing.assert_allclose(plan.battery_kw, [2.0, -2.0], atol=VALUE_TOL)
    np.testing.assert_allclose(plan.soc_kwh, [0.0, 2.0, 0.0], atol=VALUE_TOL)
    np.testing.assert_allclose(plan.pm10_ugm3, [40.0, 25.0, 22.5], atol=VALUE_TOL)
    np.testing.assert_allclose(plan.grid_kwh, [0.0, 0.0], atol=VALUE_TOL)


@pytest.mark.parametrize("name", ["pulp-highs", "enum-dp"])
def test_hand_problem_both_high_when_pm10_is_dear(name):
    """With λ = 1: PM10 costs 55, 47.5, 52.5, 46.25 against money 0, 0, 0, 1, so y = (1, 1) and 47.25."""
    plan = solve(hand_problem(lam=1.0), name)
    assert plan.status == milp.OPTIMAL
    np.testing.assert_array_equal(plan.mode, [1, 1])
    assert plan.objective == pytest.approx(47.25, abs=VALUE_TOL)
    # the kWh missing at step 1 is bought at step 0 (price 1), not at step 1 (price 3)
    np.testing.assert_allclose(plan.grid_kwh, [1.0, 0.0], atol=VALUE_TOL)


def test_pm10_upper_bound_is_valid(station):
    """C̄ bounds c over random schedules from C̄ itself and from c_0, and the envelope holds."""
    cbar = milp.pm10_upper_bound(station)
    A, B = dynamics.pm10_coefficients(station)
    assert cbar == pytest.approx(max(station.air.initial_pm10_ugm3, np.max(B / (1 - A))))
    rng = np.random.default_rng(5)
    T = station.n_steps
    modes = rng.integers(0, 2, size=(64, T))
    modes[0] = 0  # all low
    for c0 in (station.air.initial_pm10_ugm3, cbar, 0.0):
        tr = dynamics.simulate(station, np.zeros(T), modes, np.zeros(T + 1), pm10_0_ugm3=c0)
        assert tr.pm10_ugm3.max() <= cbar + 1e-9
    lo, hi = milp.pm10_envelope(station, 0, T, station.air.initial_pm10_ugm3)
    tr = dynamics.simulate(station, np.zeros(T), modes, np.zeros(T + 1))
    assert np.all(tr.pm10_ugm3 >= lo - 1e-9) and np.all(tr.pm10_ugm3 <= hi + 1e-9)
    assert hi.max() <= cbar + 1e-9


def test_envelope_is_attained(station):
    """The upper (lower) envelope is the trajectory of the schedule that maximizes (minimizes) each step."""
    T = station.n_steps
    A, B = dynamics.pm10_coefficients(station)
    c0 = 80.0
    lo, hi = milp.pm10_envelope(station, 0, T, c0)
    for env, pick in ((hi, np.argmax), (lo, np.argmin)):
        c, modes = c0, []
        for t in range(T):
            m = int(pick(A[t] * c + B[t]))
            modes.append(m)
            c = A[t, m] * c + B[t, m]
        tr = dynamics.simulate(station, np.zeros(T), np.array(modes), np.zeros(T + 1), pm10_0_ugm3=c0)
        np.testing.assert_allclose(tr.pm10_ugm3, env, rtol=1e-12)


def _peak_problem(station, bounds="envelope", block_steps=5, h=20, t0=480):
    rng = np.random.default_rng(11)
    w = rng.gamma(2.0, 0.8, size=h)
    return milp.horizon_data(station, t0, h, 40.0, 95.0, w, block_steps=block_steps, bounds=bounds)


@pytest.mark.parametrize("bounds", ["envelope", "bigm"])
def test_product_and_complementarity_at_optimum(station, bounds):
    """a_j = y_j c_j (big-M and McCormick) and u⁺ u⁻ = 0 at the optimum, and the plan re-simulates."""
    d = _peak_problem(station, bounds)
    A, B = dynamics.pm10_coefficients(station)
    for name in ("pulp-highs", "cbc", "enum-dp"):
        tol = CBC_VALUE_TOL if name == "cbc" else VALUE_TOL
        plan = solve(d, name)
        assert plan.status == milp.OPTIMAL
        y = plan.mode.astype(float)
        np.testing.assert_allclose(plan.product, y * plan.pm10_ugm3[:-1], atol=tol)
        assert plan.complementarity_kw <= tol
        # each step of the plan is the simulator's step for its controls
        t = d.t0 + np.arange(d.h)
        np.testing.assert_allclose(plan.pm10_ugm3[1:], A[t, plan.mode] * plan.pm10_ugm3[:-1] + B[t, plan.mode], atol=tol)
        np.testing.assert_allclose(plan.soc_kwh[1:], dynamics.soc_next(station, plan.soc_kwh[:-1], plan.battery_kw), atol=tol)


def test_bigm_and_envelope_same_optimum(station):
    """Both linearizations are exact for binary y: same optimum (only the relaxation differs)."""
    a = solve(_peak_problem(station, "envelope"), "pulp-highs")
    b = solve(_peak_problem(station, "bigm"), "pulp-highs")
    assert a.status == b.status == milp.OPTIMAL
    assert a.objective == pytest.approx(b.objective, rel=2 * COMPARE_GAP, abs=VALUE_TOL)
    ra = solve(_peak_problem(station, "envelope"), "pulp-highs", relax=True)
    rb = solve(_peak_problem(station, "bigm"), "pulp-highs", relax=True)
    assert rb.objective <= ra.objective + VALUE_TOL <= a.objective + 2 * VALUE_TOL


def test_solvers_agree(station):
    """CBC, PuLP's HiGHS and enum-dp: same optimum within 2·gap·|obj| + VALUE_TOL."""
    d = _peak_problem(station, block_steps=5)
    plans = {name: solve(d, name) for name in SOLVERS}
    for name, p in plans.items():
        assert p.status == milp.OPTIMAL, name
    ref = plans["enum-dp"].objective  # exact
    for name, p in plans.items():
        assert abs(p.objective - ref) <= 2 * COMPARE_GAP * abs(ref) + VALUE_TOL, name


def test_lp_relaxation_below_milp(station):
    d = _peak_problem(station, block_steps=1, h=12)
    lp = solve(d, "pulp-highs", relax=True)
    ip = solve(d, "pulp-highs")
    assert lp.status == ip.status == milp.OPTIMAL
    assert lp.objective <= ip.objective + VALUE_TOL


def test_time_limit_without_solution_fails_cleanly(station):
    d = _peak_problem(station, block_steps=1, h=30)
    for plan in (milp.solve_pulp(d, "pulp-highs", time_limit_s=1e-9, mip_gap=0.0),
                 milp.solve_pulp(d, "cbc", time_limit_s=0, mip_gap=0.0)):
        assert plan.status == milp.FAILED and not plan.ok
        assert np.isnan(plan.objective)


def test_horizon_truncated_at_day_end(station):
    T = station.n_steps
    d = milp.horizon_data(station, T - 3, 30, 30.0, 80.0, np.ones(30))
    assert d.h == 3
    with pytest.raises(ValueError):
        milp.horizon_data(station, 0, 30, 30.0, 80.0, np.ones(5))


def test_unknown_pulp_solver_is_refused_by_name(station):
    d = _peak_problem(station)
    with pytest.raises(ValueError, match="unknown PuLP solver 'highs'"):
        milp.solve_pulp(d, "highs")
