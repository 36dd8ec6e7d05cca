"""The paper's equations against hand computations and closed forms."""

import numpy as np
import pytest

from ems_core import dynamics
from ems_core.dynamics import InfeasibleControl, simulate
from ems_core.policies import GreedyPolicy, ReferencePolicy, run_day
from ems_core.station import Station, Timetable, default_station

#: float64 rounding over a few hundred additions of O(100) values
FLOAT_TOL = 1e-9


def constant_station(n=40.0, co=25.0) -> Station:
    """Constant trains and outdoor PM10 all day: the PM10 map has a fixed point."""
    tt = Timetable(trains_breaks_h=(0.0, 24.0), trains_per_h=(n,), outdoor_base_ugm3=co, outdoor_bumps=())
    return Station(timetable=tt)


@pytest.mark.parametrize("mode", [0, 1])
def test_pm10_converges_to_the_hand_steady_state(mode):
    s = constant_station()
    a = s.air
    n, co, dt = 40.0, 25.0, s.dt_h
    uv = (30.0, 60.0)[mode] * 3600.0 / 9600.0  # kW
    k = 9600.0 / 20000.0 * uv + a.natural_ventilation_per_train * n  # h^-1
    # fixed point of c = c - Δδc + Δαn² + Δk(co - c): c* = (αn² + k co) / (δ + k)
    c_star = (a.generation_ug_h_per_m3 * n**2 + k * co) / (a.deposition_per_h + k)
    T = s.n_steps
    tr = simulate(s, np.zeros(T), np.full(T, mode), np.zeros(T + 1))
    assert tr.pm10_ugm3[-1] == pytest.approx(c_star, rel=1e-12)
    # and the exact ODE solution has the same steady state
    assert dynamics.pm10_exact(s, mode)[-1] == pytest.approx(c_star, rel=1e-12)


def test_soc_after_a_known_sequence_is_the_hand_sum():
    s = default_station()
    T, dt, b = s.n_steps, s.dt_h, s.battery
    ub = np.zeros(T)
    ub[:10] = 60.0  # charge 60 kW for 20 min
    ub[10:20] = -30.0  # discharge 30 kW for 20 min
    tr = simulate(s, ub, np.ones(T, dtype=int), np.zeros(T + 1))
    expected_after_charge = b.initial_soc_kwh + 10 * dt * 0.95 * 60.0
    expected_end = expected_after_charge - 10 * dt * 30.0 / 0.95
    assert tr.soc_kwh[10] == pytest.approx(expected_after_charge, abs=FLOAT_TOL)
    assert tr.soc_kwh[20] == pytest.approx(expected_end, abs=FLOAT_TOL)
    assert tr.soc_kwh[-1] == pytest.approx(expected_end, abs=FLOAT_TOL)


def test_balance_equation_holds_at_every_step():
    s = default_station()
    T, dt = s.n_steps, s.dt_h
    rng = np.random.default_rng(1)
    w = rng.gamma(2.0, 1.5, size=(5, T + 1))
    res = [run_day(s, GreedyPolicy(s), w[i]).trajectory for i in range(5)]
    for tr in res:
        d = s.inputs.demand_kw[1:]
        # d + u^v + u^b = b + u^r, with u^r Δ = grid - wasted
        lhs = dt * (d + tr.ventilation_kw + tr.battery_kw)
        rhs = tr.braking_kwh + tr.grid_kwh - tr.wasted_braking_kwh
        np.testing.assert_allclose(lhs, rhs, atol=FLOAT_TOL)
        assert np.all((tr.grid_kwh == 0) | (tr.wasted_braking_kwh == 0))


def test_reference_case_closed_form():
    s = default_station()
    tr = dynamics.reference_case(s)
    inp, dt = s.inputs, s.dt_h
    hand_energy = dt * np.sum(inp.demand_kw[1:] + 22.5)
    hand_cost = dt * np.sum(inp.price_eur_per_kwh[1:] * (inp.demand_kw[1:] + 22.5))
    assert tr.energy_kwh == pytest.approx(hand_energy, rel=1e-12)
    assert tr.cost_eur == pytest.approx(hand_cost, rel=1e-12)
    # ReferencePolicy through the closed-loop runner gives the same day
    day = run_day(s, ReferencePolicy(), np.ones(s.n_steps + 1), recover_braking=False)
    assert day.trajectory.cost_eur == pytest.approx(tr.cost_eur, rel=1e-12)


def test_simulator_refuses_controls_that_leave_the_soc_window():
    s = default_station()
    T = s.n_steps
    with pytest.raises(InfeasibleControl, match="SoC leaves"):
        simulate(s, np.full(T, -50.0), np.ones(T, dtype=int), np.zeros(T + 1))
    with pytest.raises(InfeasibleControl, match="battery power outside"):
        simulate(s, np.full(T, 150.0), np.ones(T, dtype=int), np.zeros(T + 1))
    with pytest.raises(InfeasibleControl, match="ventilation mode"):
        simulate(s, np.zeros(T), np.full(T, 2), np.zeros(T + 1))
    with pytest.raises(ValueError, match="non-negative"):
        simulate(s, np.zeros(T), np.ones(T, dtype=int), -np.ones(T + 1))


def test_ode_reference_matches_the_closed_form():
    """solve_ivp (DOP853, rtol 1e-10) against the exact exponential solution."""
    s = default_station()
    mode = np.random.default_rng(0).integers(0, 2, s.n_steps)
    np.testing.assert_allclose(dynamics.pm10_ode_reference(s, mode), dynamics.pm10_exact(s, mode), rtol=1e-8)


def test_forward_euler_is_first_order():
    """Halving Δ halves the Euler error against the exact solution (order-1 oracle)."""
    errors = []
    for minutes in (2.0, 1.0, 0.5):
        s = Station(time=Station().time.__class__(timestep_min=minutes))
        T = s.n_steps
        eul = simulate(s, np.zeros(T), np.ones(T, dtype=int), np.zeros(T + 1)).pm10_ugm3
        errors.append(np.mean(np.abs(eul - dynamics.pm10_exact(s, 1))))
    ratios = errors[0] / errors[1], errors[1] / errors[2]
    # first order: ratio → 2 as Δ → 0; 2 min is not yet asymptotic (kΔ ≈ 0.7)
    assert 1.6 < ratios[0] < 2.6 and 1.8 < ratios[1] < 2.2


#: Euler at Δ = 2 min against the adaptive solver, on the default reference day. The paper
#: reports 0.06 ± 0.09 %; our trains profile has steps (0 → 36 trains/h at 5:30) that the
#: paper's smoother data may not, so the transient after them dominates: we accept up to 1 %.
EULER_MEAN_REL_ERROR_MAX_PCT = 1.0


def test_euler_against_adaptive_solver_on_the_reference_day():
    err = dynamics.euler_error(default_station())
    assert 0.0 < err.mean_relative_error_pct < EULER_MEAN_REL_ERROR_MAX_PCT


def test_one_step_f_and_L_agree_with_the_simulator():
    """f_t (soc_next, pm10_next) and L_t (stage_cost) step by step give the simulated day."""
    s = default_station()
    T = s.n_steps
    rng = np.random.default_rng(3)
    # 10 steps charging 23 kW, 10 discharging 20 kW: the SoC drifts up by 0.27 kWh a cycle
    ub = np.where((np.arange(T) // 10) % 2 == 0, 23.0, -20.0)
    mode = rng.integers(0, 2, T)
    w = rng.gamma(2.0, 1.5, T + 1)
    tr = simulate(s, ub, mode, w)
    soc, c = tr.soc_kwh[0], tr.pm10_ugm3[0]
    for t in range(T):
        c_next = dynamics.pm10_next(s, t, c, mode[t])
        money, discomfort = dynamics.stage_cost(s, t, ub[t], mode[t], w[t + 1], c_next)
        soc, c = dynamics.soc_next(s, soc, ub[t]), c_next
        assert soc == pytest.approx(tr.soc_kwh[t + 1], abs=FLOAT_TOL)
        assert c == pytest.approx(tr.pm10_ugm3[t + 1], rel=1e-12)
        assert money == pytest.approx(tr.money_eur[t], abs=FLOAT_TOL)
        assert discomfort == pytest.approx(tr.discomfort[t], rel=1e-12)
