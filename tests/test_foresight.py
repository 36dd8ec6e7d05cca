"""The clairvoyant bracket: battery and ventilation solvers against oracles, the bracket against brute force and MILP."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import sparse
from scipy.optimize import linprog

from ems_core import dynamics, policies, scenarios
from ems_core.beyond.foresight import FORESIGHT_SETTINGS, ForesightBracketPolicy, build_foresight_bracket_policy
from ems_core.beyond.foresight import ventilation as fv
from ems_core.mpc.battery import BatteryChain
from ems_core.beyond.foresight.bracket import BracketSettings, foresight_bracket
from ems_core.beyond.foresight.milp import solve_foresight_milp
from ems_core.station import default_station

from _reference_battery import solve_battery_reference

#: Two exact solvers of the same LP (or one solver twice, or a plan and its re-simulation):
#: float64 sums over at most 720 steps of terms ≤ 1 € round to ~1e-13 €.
EXACT_TOL_EUR = 1e-9
#: scipy's linprog (HiGHS) stops at primal and dual feasibility 1e-7 on rows of a few kWh
#: priced ≤ 0.1 €/kWh: its optimum is off by ≲ 1e-7 € a row, summed over ≤ 720 rows.
LINPROG_TOL_EUR = 1e-5
#: The MILP's incumbent and bound are feasible to HiGHS's 1e-7 per row (and its objective
#: carries the tie-break, subtracted in the bound): 1e-6 € covers both on these days.
MILP_TOL_EUR = 1e-6
#: The ventilation DP against its NumPy twin: the same interpolations summed in another order.
REFERENCE_RTOL = 1e-12


@pytest.fixture(scope="module")
def station():
    """The shipped station with the paper profile's tuned λ (a real trade-off between airflow and money)."""
    return default_station().replace(objective__pm10_price_eur_m3_per_ug=1e-3)


@pytest.fixture(scope="module")
def days(station):
    """Two braking days of the scenario generator (fixed seed)."""
    return scenarios.generate_braking(station, 2, np.random.default_rng(11))


@pytest.fixture(scope="module")
def tiny_station():
    """T = 8 steps of 2 min, a 3 kWh battery from empty, off-peak for the first three steps.

    Small enough to enumerate all 2^8 ventilation schedules; λ makes the high
    airflow worth about what it costs, so the optimum mixes both modes.
    """
    H = 8 * 2.0 / 60.0
    return default_station().replace(
        time__horizon_h=H,
        timetable__trains_breaks_h=(0.0, H / 2, H),
        timetable__trains_per_h=(64.0, 24.0),
        timetable__offpeak_start_h=0.0,
        timetable__offpeak_end_h=0.1,
        timetable__outdoor_bumps=(),
        battery__soc_min_kwh=0.0,
        battery__soc_max_kwh=3.0,
        battery__initial_soc_kwh=0.0,
        battery__power_min_kw=-60.0,
        battery__power_max_kw=60.0,
        objective__pm10_price_eur_m3_per_ug=1.5e-3,
    )


@pytest.fixture(scope="module")
def short_station(station):
    """A 2-hour 'day' (T = 60): service then a quiet hour, peak price at the end."""
    return station.replace(
        time__horizon_h=2.0,
        timetable__trains_breaks_h=(0.0, 0.5, 1.25, 2.0),
        timetable__trains_per_h=(64.0, 36.0, 0.0),
        timetable__offpeak_start_h=1.0,
        timetable__offpeak_end_h=0.5,
        timetable__outdoor_bumps=(),
    )


def net_load(station, braking_kwh, mode) -> np.ndarray:
    """x_t = Δ (d_{t+1} + u^v(mode_t)) − b_{t+1}: the grid energy with the battery idle."""
    uv = np.asarray(station.ventilation.powers_kw)[np.asarray(mode)]
    return station.dt_h * (station.inputs.demand_kw[1:] + uv) - braking_kwh[1:]


def bound_chain(station, soc0_kwh=None) -> BatteryChain:
    """The battery chain as the bracket builds it: the day's prices, no tie-break, the leftmost minimizer."""
    data = dynamics.stage_data(station)
    return BatteryChain(data, data.price_eur_per_kwh, data.soc0_kwh if soc0_kwh is None else soc0_kwh,
                        throughput_penalty_eur_per_kwh=0.0, tie_break="lowest-soc")


def linprog_battery(station, x, energy_price=None) -> float:
    """min Σ p_t e_t, e_t ≥ x_t + Δ(u⁺ + u⁻), e ≥ 0, over the battery (the MILP's split form), by linprog.

    With ``energy_price`` μ: min Σ μ_t Δ (u⁺_t + u⁻_t) instead (no grid positive part).
    """
    T, dt, b = station.n_steps, station.dt_h, station.battery
    p = station.inputs.price_eur_per_kwh[1:]
    eye, zero = sparse.identity(T, format="csr"), sparse.csr_matrix((T, T))
    shift = sparse.eye(T, k=-1, format="csr")
    # variables [u⁺ (T) | u⁻ (T) | e (T) | s_1..s_T (T)]; s_t − s_{t−1} − Δ ρ_c u⁺ − Δ/ρ_d u⁻ = 0 (s_0 on the rhs)
    a_eq = sparse.hstack([-dt * b.charge_efficiency * eye, -dt / b.discharge_efficiency * eye, zero, eye - shift])
    b_eq = np.zeros(T)
    b_eq[0] = b.initial_soc_kwh
    bounds = ([(0.0, b.power_max_kw)] * T + [(b.power_min_kw, 0.0)] * T
              + [(0.0, None) if energy_price is None else (0.0, 0.0)] * T + [(b.soc_min_kwh, b.soc_max_kwh)] * T)
    if energy_price is None:
        a_ub = sparse.hstack([dt * eye, dt * eye, -eye, zero])  # Δu⁺ + Δu⁻ − e ≤ −x
        b_ub = -np.asarray(x)
        cost = np.concatenate([np.zeros(2 * T), p, np.zeros(T)])
    else:
        a_ub, b_ub = None, None
        mu = np.asarray(energy_price)
        cost = np.concatenate([dt * mu, dt * mu, np.zeros(2 * T)])
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
    assert res.status == 0, res.message
    return float(res.fun)


# -- the battery with the ventilation fixed --------------------------------------------------


def test_battery_matches_linprog_and_the_numpy_twin(station, days):
    """Full day, two schedules: the value equals linprog's and the NumPy twin's
    (tests/_reference_battery.py); the plan re-simulates to the money it claims."""
    rng = np.random.default_rng(2)
    T = station.n_steps
    for w, mode in ((days[0], np.ones(T, dtype=int)), (days[1], rng.integers(0, 2, T))):
        x = net_load(station, w, mode)
        day = bound_chain(station).plan(x)
        assert day.cost_eur == pytest.approx(day.value_eur, abs=EXACT_TOL_EUR)
        assert day.cost_eur == pytest.approx(linprog_battery(station, x), abs=LINPROG_TOL_EUR)
        data = dynamics.stage_data(station)
        other = solve_battery_reference(data.price_eur_per_kwh, x, data.soc0_kwh, data.battery,
                                        throughput_penalty_eur_per_kwh=0.0, tie_break="lowest-soc")
        assert day.cost_eur == pytest.approx(other.cost_eur, abs=EXACT_TOL_EUR)
        assert day.value_eur == pytest.approx(other.value_eur, abs=EXACT_TOL_EUR)
        tr = dynamics.simulate(station, day.battery_kw, mode, w)
        assert float(tr.money_eur.sum()) == pytest.approx(day.cost_eur, abs=EXACT_TOL_EUR)
        np.testing.assert_allclose(tr.soc_kwh, day.soc_kwh, atol=1e-9)


@pytest.mark.parametrize("case", ["deficit", "surplus"])
def test_battery_closed_forms(station, case):
    """A deficit every step at one price: the battery is idle (a round trip loses ρ_c ρ_d), money Σ p x.
    A surplus every step: nothing is bought, money 0."""
    T = station.n_steps
    x = np.full(T, 2.0) if case == "deficit" else np.full(T, -1.0)
    s = station.replace(timetable__price_offpeak_eur_per_kwh=0.08, timetable__price_peak_eur_per_kwh=0.08)
    day = bound_chain(s).plan(x)
    expected = 0.08 * x.sum() if case == "deficit" else 0.0
    assert day.cost_eur == pytest.approx(expected, abs=EXACT_TOL_EUR)
    if case == "deficit":
        np.testing.assert_array_equal(day.battery_kw, 0.0)


def test_battery_duals_close_the_duality_gap(station, days):
    """μ_t ∈ [0, p_t] and Σ μ x + min Σ μ Δu = money (LP duality); the linear battery against linprog."""
    T = station.n_steps
    p = station.inputs.price_eur_per_kwh[1:]
    for w, mode in ((days[0], np.zeros(T, dtype=int)), (days[1], np.ones(T, dtype=int))):
        x = net_load(station, w, mode)
        day = bound_chain(station).plan(x, duals=True)
        mu = day.energy_price_eur_per_kwh
        assert np.all(mu >= 0.0) and np.all(mu <= p)
        lin = bound_chain(station).linear_value(mu)
        assert float(mu @ x) + lin == pytest.approx(day.cost_eur, abs=EXACT_TOL_EUR)
        assert lin == pytest.approx(linprog_battery(station, x, energy_price=mu), abs=LINPROG_TOL_EUR)


def test_battery_refuses_bad_input(station):
    chain = bound_chain(station)
    with pytest.raises(ValueError, match="net load"):
        chain.plan(np.zeros(3))
    with pytest.raises(ValueError, match="non-negative"):
        chain.linear_value(np.full(station.n_steps, -1.0))
    with pytest.raises(ValueError, match="SoC window"):
        bound_chain(station, soc0_kwh=station.battery.soc_max_kwh + 1.0)


# -- the priced ventilation ------------------------------------------------------------------


def reference_ventilation(grid: fv.VentilationGrid, k_low, k_high) -> np.ndarray:
    """The grid recursion of foresight_ventilation in NumPy (np.interp), Ŵ of every step."""
    T, n = grid.T, grid.n_points
    W = np.zeros((T + 1, n))
    pts = [np.linspace(grid.lo[t], grid.hi[t], n) for t in range(T + 1)]
    for t in range(T - 1, -1, -1):
        vals = []
        for m, k in ((0, k_low), (1, k_high)):
            c1 = grid.A[t, m] * pts[t] + grid.B[t, m]
            vals.append(grid.lam * c1 + k[t] + np.interp(c1, pts[t + 1], W[t + 1]))
        W[t] = np.minimum(*vals)
    return W


def test_ventilation_kernel_matches_numpy_reference(station):
    T = station.n_steps
    rng = np.random.default_rng(4)
    grid = fv.VentilationGrid(station, 16)
    k_low, k_high = np.zeros(T), rng.uniform(0.0, 0.04, T)
    grid.solve(k_low, k_high)
    np.testing.assert_allclose(grid._W, reference_ventilation(grid, k_low, k_high), rtol=REFERENCE_RTOL)


def brute_force_ventilation(station, k_low, k_high) -> float:
    T = station.n_steps
    best = np.inf
    for bits in itertools.product((0, 1), repeat=T):
        m = np.array(bits)
        best = min(best, fv.schedule_pm10_cost(station, m) + float(np.where(m == 1, k_high, k_low).sum()))
    return best


@pytest.mark.parametrize("n_points", [2, 5, 200])
def test_ventilation_bound_is_below_every_schedule(tiny_station, n_points):
    """Concave value functions: the interpolated grid recursion never exceeds the true minimum (all
    2^8 schedules), for any grid size; its schedule costs at least that minimum; 200 points are close."""
    T = tiny_station.n_steps
    rng = np.random.default_rng(n_points)
    for _ in range(3):
        k_low, k_high = rng.uniform(0.0, 0.02, T), rng.uniform(0.0, 0.05, T)
        exact = brute_force_ventilation(tiny_station, k_low, k_high)
        day = fv.solve_ventilation(tiny_station, k_low, k_high, n_points=n_points)
        assert day.lower_bound_eur <= exact + EXACT_TOL_EUR
        assert day.cost_eur >= exact - EXACT_TOL_EUR
        if n_points >= 200:
            # the interpolation error of a concave piecewise-linear Ŵ on a 200-point grid
            assert exact - day.lower_bound_eur <= 1e-3 * abs(exact)


# -- the bracket ------------------------------------------------------------------------------


def brute_force_optimum(station, braking_kwh) -> float:
    """min over all 2^T schedules of λ Σ c + the battery solved by linprog: the clairvoyant optimum."""
    T = station.n_steps
    best = np.inf
    for bits in itertools.product((0, 1), repeat=T):
        m = np.array(bits)
        money = linprog_battery(station, net_load(station, braking_kwh, m))
        best = min(best, fv.schedule_pm10_cost(station, m) + money)
    return best


@pytest.mark.parametrize("seed", [0, 1])
def test_bracket_contains_the_brute_force_optimum(tiny_station, seed):
    rng = np.random.default_rng(seed)
    T = tiny_station.n_steps
    w = rng.gamma(1.2, 2.5, size=T + 1)  # surpluses and deficits around the 3 kWh a step the station uses
    exact = brute_force_optimum(tiny_station, w)
    br = foresight_bracket(tiny_station, w)
    assert br.lower_eur <= exact + LINPROG_TOL_EUR
    assert exact <= br.upper_eur + LINPROG_TOL_EUR


def test_bracket_plan_resimulates_and_lower_bounds_other_plans(station, days):
    """upper is the simulator's Σ L_t of the plan; lower is below greedy, the reference and random plans."""
    T = station.n_steps
    rng = np.random.default_rng(7)
    for w in days:
        br = foresight_bracket(station, w)
        tr = dynamics.simulate(station, br.battery_kw, br.mode, w)
        assert float(tr.objective) == pytest.approx(br.upper_eur, abs=EXACT_TOL_EUR)
        assert br.money_eur + br.discomfort_eur == pytest.approx(br.upper_eur, abs=EXACT_TOL_EUR)
        assert br.lower_eur <= br.upper_eur
        greedy = policies.run_day(station, policies.GreedyPolicy(station), w).trajectory.objective
        ref = policies.run_day(station, policies.ReferencePolicy(), w).trajectory.objective
        others = [greedy, ref]
        for _ in range(4):  # random schedules, each with its exact battery
            m = rng.integers(0, 2, T)
            bat = bound_chain(station).plan(net_load(station, w, m))
            others.append(float(dynamics.simulate(station, bat.battery_kw, m, w).objective))
        assert all(br.lower_eur <= o for o in others)
        assert br.upper_eur <= min(others)


def test_bracket_is_deterministic(station, days):
    a = foresight_bracket(station, days[0])
    b = foresight_bracket(station, days[0])
    assert (a.lower_eur, a.upper_eur, a.n_plans, a.n_bounds) == (b.lower_eur, b.upper_eur, b.n_plans, b.n_bounds)
    np.testing.assert_array_equal(a.battery_kw, b.battery_kw)
    np.testing.assert_array_equal(a.mode, b.mode)
    np.testing.assert_array_equal(a.energy_price_eur_per_kwh, b.energy_price_eur_per_kwh)


def test_bracket_contains_the_milp_optimum(short_station):
    """T = 60: the MILP to a 1e-6 gap (no time limit) lands inside the bracket."""
    rng = np.random.default_rng(3)
    n = short_station.inputs.trains_per_h
    w = rng.gamma(1.5, 1.0, size=n.size) * (n / 30.0)
    br = foresight_bracket(short_station, w)
    m = solve_foresight_milp(short_station, w, mip_gap=1e-6, start=br)
    assert br.lower_eur <= m.objective_eur + MILP_TOL_EUR
    assert m.dual_bound_eur <= br.upper_eur + MILP_TOL_EUR
    assert m.objective_eur <= m.start_eur + MILP_TOL_EUR  # never worse than its start
    assert m.start_eur == pytest.approx(br.upper_eur, abs=EXACT_TOL_EUR)


def test_bracket_contains_the_full_day_milp(station, days):
    """The default day, MILP to the paper profile's check gap from the bracket's plan (no time limit)."""
    w = days[0]
    br = foresight_bracket(station, w)
    gap = FORESIGHT_SETTINGS["paper"].milp_check_gap
    m = solve_foresight_milp(station, w, mip_gap=gap, start=br)
    assert m.mip_gap <= gap
    assert br.lower_eur <= m.objective_eur + MILP_TOL_EUR
    assert m.dual_bound_eur <= br.upper_eur + MILP_TOL_EUR


def test_milp_check_has_no_time_limit(short_station):
    w = np.zeros(short_station.n_steps + 1)
    with pytest.raises(ValueError, match="no time limit"):
        solve_foresight_milp(short_station, w, options={"time_limit": 5.0})


def test_bracket_policy_plays_its_plan(station, days):
    pol = build_foresight_bracket_policy(station, "quick")
    assert isinstance(pol, ForesightBracketPolicy) and pol.clairvoyant
    res = policies.run_day(station, pol, days[1])
    assert res.trajectory.objective == pytest.approx(pol.result.upper_eur, abs=EXACT_TOL_EUR)
    assert pol.clips == 0
    assert res.extras == {"lower_eur": pol.result.lower_eur, "upper_eur": pol.result.upper_eur}
    with pytest.raises(ValueError, match="needs the scenario"):
        pol.start_day(None)


def test_bracket_refuses_bad_input(station):
    T = station.n_steps
    with pytest.raises(ValueError, match="T\\+1"):
        foresight_bracket(station, np.zeros(T))
    with pytest.raises(ValueError, match="non-negative"):
        foresight_bracket(station, np.full(T + 1, -1.0))
    with pytest.raises(ValueError, match="non-negative integer"):
        BracketSettings(n_line=1.5)
