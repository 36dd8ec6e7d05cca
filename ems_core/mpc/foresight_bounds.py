"""Bracket the clairvoyant optimum of one scenario: a valid lower bound and a feasible plan.

Told the whole braking scenario ``b_1..b_T``, the best any strategy can do is
the *clairvoyant optimum* ``J* = min Σ_t L_t`` (money + λ c) over the day's
controls. :func:`foresight_bracket` returns ``lower ≤ J* ≤ upper`` without a
MILP, in a fixed number of steps (no wall-clock limit decides anything, so
the numbers do not depend on the machine's speed or load).

**The coupling.** PM10 depends on the ventilation only, the SoC on the
battery only; the two meet in the money term, through the grid energy
``E_t = a_t + v y_t + Δ u^b_t`` with ``a_t = Δ(d_{t+1} + u^v_low) − b_{t+1}``,
``v = Δ(u^v_high − u^v_low)`` and ``y_t ∈ {0, 1}`` the high airflow.

**Lower bound (Lagrangian).** For every energy price ``μ_t ∈ [0, p_t]``,
``p_t E^+ ≥ μ_t E`` for either sign of ``E``, so for every feasible day::

    Σ L_t  ≥  Σ μ_t a_t  +  [Σ λ c_{t+1} + μ_t v y_t]  +  [Σ μ_t Δ u^b_t]

and the two brackets separate: the ventilation priced at ``μ v``
(:mod:`ems_core.mpc.foresight_ventilation`, whose grid recursion is itself a
valid lower bound because its value functions are concave) and the battery
buying and selling at ``μ`` (:class:`~ems_core.mpc.foresight_battery.BatteryChain`,
exact). Hence ``L(μ) = Σ μ a + Ŵ(μ) + B(μ) ≤ J*`` for **every** such ``μ``:
the bound is valid whatever the search for ``μ`` does. Its best value is the
bound of the problem with the ventilation convexified (a Dantzig–Wolfe
bound), at least as strong as the MILP's LP relaxation with McCormick rows:
that relaxation also contains the convex hull of the ventilation set.

**Upper bound (plan).** For a ventilation schedule ``y``, PM10 is fixed and
the battery is an exact 1-D convex problem (:mod:`ems_core.mpc.foresight_battery`),
whose duals are energy prices ``μ(y)``: ``P(y) + G(y)`` (PM10 cost plus the
battery's optimal money) is a feasible day's Σ L_t.

**The search** looks for good prices (steps 1-3) and good schedules (all steps):

1. *Lagrangian cycle*: ``y → μ(y) → y' = argmin`` of the ventilation priced at
   ``μ(y) v``, from the all-high schedule, until a schedule repeats (it cycles
   between near-ties) or ``n_cycle`` rounds;
2. *line search*: golden section of ``L`` on the segment between the last
   two price vectors (``L`` is concave, so along a segment too);
3. *two-column master*: the convexified problem restricted to two schedules,
   ``min_γ (1−γ) P(ȳ) + γ P(y') + G((1−γ) ȳ + γ y')`` (``G`` of a fractional
   schedule: the same battery problem, convex in ``γ``),
   by golden section; ``L`` is then searched between the battery's prices at
   the two ends of the final bracket (``G`` is piecewise linear: its prices
   jump at the minimum, and the best multiplier lies between). The schedule
   of the best ``L`` is the next column (a Frank–Wolfe step on
   Dantzig–Wolfe's master), for ``n_master`` rounds;
4. *local descent* from the best plan: the ventilation re-optimized against
   the exact grid cost of each mode with the battery plan fixed
   (``p (E⁰_t)^+`` against ``p (E⁰_t + v)^+``), then the battery re-solved;
   kept only if Σ L_t falls. Then *relinking*: each run of steps where a
   runner-up schedule differs is copied onto the best one, kept if it helps.

Every schedule met on the way (steps 1-3) is a plan candidate: its battery
is solved exactly and its Σ L_t kept if best.

The plan is finally re-simulated by :func:`ems_core.dynamics.simulate`; its
Σ L_t is ``upper``.

**The paper's model only.** The separation above, the ventilation DP and the
battery chain are written for the paper's stage cost: a station that charges
ventilation switches, imposes a minimum dwell or charges battery wear
(``ventilation.switch_cost_eur``, ``ventilation.min_dwell_steps``,
``battery.wear_cost_eur_per_kwh``) is refused with :class:`UnsupportedStation`
rather than bracketed wrongly. Its clairvoyant optimum is the MILP's, which
carries those costs: :func:`ems_core.mpc.foresight_milp.solve_foresight_milp`
(to a gap, no time limit).

Every step is deterministic: the same scenario gives the same numbers, and
a scenario's numbers do not depend on the others (nothing is carried from
one scenario to the next). CPU times are recorded for the benchmarks only.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ems_core import dynamics
from ems_core.mpc.foresight_battery import BatteryChain
from ems_core.mpc.foresight_ventilation import VentilationGrid
from ems_core.station import Station

#: A plan replaces the incumbent only if it is cheaper by more than this (€): the
#: battery solver is exact to ~1e-12 €, so smaller "gains" are rounding.
IMPROVEMENT_TOL_EUR = 1e-9
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_clock = time.thread_time  # CPU time of this thread: what a scenario costs, whatever else runs


class UnsupportedStation(ValueError):
    """The station charges or constrains what the bracket does not model (switching, dwell, wear)."""


def check_paper_model(station: Station) -> None:
    """Raise :class:`UnsupportedStation` unless the station has the paper's stage cost (module doc)."""
    extra = station.operating_costs
    if extra:
        given = ", ".join(f"{k} = {x}" for k, x in extra.items())
        raise UnsupportedStation(
            f"foresight_bracket bounds the paper's model only (no switching cost, a one-step dwell, no wear cost); "
            f"this station has {given}. Its clairvoyant optimum is the MILP's: "
            f"ems_core.mpc.solve_foresight_milp (to a gap, no time limit).")


@dataclass(frozen=True)
class BracketSettings:
    """How hard :func:`foresight_bracket` searches. Counts only: nothing depends on time."""

    n_pm10: int = 96  # points per step of the ventilation DP's PM10 grid (the bound tightens with it)
    n_cycle: int = 6  # most rounds of the Lagrangian cycle (it stops at the first repeated schedule)
    n_line: int = 10  # evaluations of L in the golden-section search between the cycle's last prices
    n_master: int = 2  # rounds of the two-column convexified problem (its minimum gives prices)
    n_primal: int = 12  # evaluations of its objective in each round's golden section
    n_dual: int = 6  # evaluations of L between the prices at the ends of that section's bracket
    n_descent: int = 3  # most rounds of the fixed-battery ventilation descent
    n_relink: int = 4  # runner-up schedules relinked onto the best
    max_relink_evals: int = 24  # plans evaluated while relinking, at most

    def __post_init__(self):
        for name in ("n_pm10", "n_cycle", "n_line", "n_master", "n_primal", "n_dual", "n_descent", "n_relink",
                     "max_relink_evals"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        if self.n_pm10 < 2 or self.n_cycle < 1 or self.n_primal < 2 or self.n_dual < 2:
            raise ValueError("need n_pm10 ≥ 2, n_cycle ≥ 1, n_primal ≥ 2 and n_dual ≥ 2")


@dataclass(frozen=True)
class ForesightBracket:
    """``lower ≤`` clairvoyant optimum ``≤ upper`` on one scenario, and the plan that costs ``upper``."""

    lower_eur: float  # valid lower bound of min Σ L_t (money + λ c)
    upper_eur: float  # Σ L_t of the plan, re-simulated by dynamics.simulate
    battery_kw: np.ndarray  # (T,) the plan's u^b_t
    mode: np.ndarray  # (T,) the plan's ventilation mode (0 low, 1 high)
    money_eur: float  # money part of upper
    discomfort_eur: float  # λ Σ c part of upper
    energy_price_eur_per_kwh: np.ndarray  # (T,) the μ that gives lower_eur
    n_plans: int  # ventilation schedules whose battery was solved exactly
    n_bounds: int  # evaluations of L(μ)
    lower_cpu_s: float  # CPU time (this thread) spent on L(μ) evaluations: a measurement, decides nothing
    upper_cpu_s: float  # CPU time spent on plans: battery solves, descent, relinking, the final simulation
    cpu_s: float  # total CPU time of the call
    wall_s: float  # total wall time of the call
    settings: BracketSettings = field(default_factory=BracketSettings)

    @property
    def width_eur(self) -> float:
        return self.upper_eur - self.lower_eur

    @property
    def relative_width(self) -> float:
        """(upper − lower) / upper."""
        return self.width_eur / abs(self.upper_eur) if self.upper_eur else float("nan")

    def as_dict(self) -> dict:
        return {"lower_eur": self.lower_eur, "upper_eur": self.upper_eur, "width_eur": self.width_eur,
                "relative_width": self.relative_width, "money_eur": self.money_eur,
                "discomfort_eur": self.discomfort_eur, "n_plans": self.n_plans, "n_bounds": self.n_bounds,
                "lower_cpu_s": self.lower_cpu_s, "upper_cpu_s": self.upper_cpu_s, "cpu_s": self.cpu_s,
                "wall_s": self.wall_s}


class _Day:
    """One scenario's data and solvers; evaluates plans and bounds, keeps the best of each."""

    def __init__(self, station: Station, braking_kwh: np.ndarray, settings: BracketSettings,
                 soc0_kwh: float | None, pm10_0_ugm3: float | None):
        T, dt = station.n_steps, station.dt_h
        inp = station.inputs
        uv_low, uv_high = station.ventilation.powers_kw
        self.T = T
        self.price = np.ascontiguousarray(inp.price_eur_per_kwh[1:], dtype=float)
        self.a = dt * (inp.demand_kw[1:] + uv_low) - braking_kwh[1:]  # grid energy, low airflow, battery idle
        self.v = dt * (uv_high - uv_low)
        self.dt = dt
        self.battery = BatteryChain(station, soc0_kwh=soc0_kwh)
        self.vent = VentilationGrid(station, settings.n_pm10, pm10_0_ugm3=pm10_0_ugm3)
        self.zeros = np.zeros(T)
        self.plans: dict[bytes, float] = {}  # schedule bytes → Σ L_t (exact)
        self.schedules: dict[bytes, np.ndarray] = {}
        self.best_upper, self.best_mode, self.best_battery = math.inf, None, None
        self.best_lower, self.best_mu = -math.inf, None
        self.n_bounds = 0
        self.t_lower = self.t_upper = 0.0

    def plan(self, mode: np.ndarray):
        """Σ L_t of a schedule with its exact battery; returns (cost, battery plan)."""
        t0 = _clock()
        bat = self.battery.money(self.a + self.v * mode)
        cost = bat.money_eur + self.vent.pm10_cost(mode)
        key = mode.tobytes()
        if key not in self.plans:
            self.plans[key] = cost
            self.schedules[key] = mode.copy()
        if cost < self.best_upper - IMPROVEMENT_TOL_EUR:
            self.best_upper, self.best_mode, self.best_battery = cost, mode.copy(), bat
        self.t_upper += _clock() - t0
        return cost, bat

    def bound(self, mu: np.ndarray) -> tuple[float, np.ndarray]:
        """L(μ) (module doc), kept if best, and the ventilation DP's schedule at μ."""
        t0 = _clock()
        mu = np.minimum(np.maximum(mu, 0.0), self.price)
        day = self.vent.solve(self.zeros, mu * self.v)
        value = float(np.dot(mu, self.a)) + day.lower_bound_eur + self.battery.linear_value(mu)
        self.n_bounds += 1
        if value > self.best_lower:
            self.best_lower, self.best_mu = value, mu.copy()
        self.t_lower += _clock() - t0
        return value, day.mode

    def master(self, y_a: np.ndarray, y_b: np.ndarray, settings: BracketSettings) -> None:
        """Lower bounds from the ventilation convexified on two schedules at a time.

        ``F(γ) = (1−γ) P(ȳ) + γ P(y_b) + G((1−γ) ȳ + γ y_b)`` (P the PM10 cost, G
        the exact battery money of a fractional schedule) is convex in γ: golden
        section finds its minimum, where the battery's energy prices are the
        Lagrangian's best on these columns. G is piecewise linear, so its prices
        jump there: L is searched on the segment between the prices at the two
        ends of the final golden bracket. The schedule of the best L is the next
        column (a Frank-Wolfe step of Dantzig-Wolfe's master); rounds stop when
        it repeats.
        """
        ybar, pbar = y_a.astype(float), self.vent.pm10_cost(y_a)
        used = {y_a.tobytes()}
        for _ in range(settings.n_master):
            if y_b.tobytes() in used and len(used) > 1:
                break
            used.add(y_b.tobytes())
            yb, pb = y_b.astype(float), self.vent.pm10_cost(y_b)

            def master_value(g: float) -> float:
                t0 = _clock()
                mix = (1.0 - g) * ybar + g * yb
                value = (1.0 - g) * pbar + g * pb + self.battery.money_value(self.a + self.v * mix)
                self.t_lower += _clock() - t0
                return value

            g, _, lo, hi = _golden_min(master_value, settings.n_primal)
            t0 = _clock()
            mu_lo = self.battery.money(self.a + self.v * ((1.0 - lo) * ybar + lo * yb)).energy_price_eur_per_kwh
            mu_hi = self.battery.money(self.a + self.v * ((1.0 - hi) * ybar + hi * yb)).energy_price_eur_per_kwh
            self.t_lower += _clock() - t0
            ybar, pbar = (1.0 - g) * ybar + g * yb, (1.0 - g) * pbar + g * pb
            found = {}

            def neg_bound(h: float) -> float:
                value, sched = self.bound((1.0 - h) * mu_lo + h * mu_hi)
                found[h] = (value, sched)
                if sched.tobytes() not in self.plans:
                    self.plan(sched)
                return -value

            h, _, _, _ = _golden_min(neg_bound, settings.n_dual)
            y_b = found[h][1]

    def descend(self, mode: np.ndarray, bat, cost: float, rounds: int):
        """Ventilation against the fixed battery's exact grid cost, then the battery re-solved."""
        for _ in range(rounds):
            t0 = _clock()
            e0 = self.a + self.dt * bat.battery_kw
            k_low = self.price * np.maximum(e0, 0.0)
            k_high = self.price * np.maximum(e0 + self.v, 0.0)
            new = self.vent.solve(k_low, k_high).mode
            self.t_upper += _clock() - t0
            if np.array_equal(new, mode):
                break
            c, b = self.plan(new)
            if c >= cost - IMPROVEMENT_TOL_EUR:
                break
            mode, bat, cost = new, b, c
        return mode, bat, cost

    def relink(self, mode: np.ndarray, cost: float, others: list[np.ndarray], max_evals: int):
        """Copy each run of steps where a runner-up differs onto ``mode``; keep what lowers Σ L_t."""
        evals = 0
        for other in others:
            improved = True
            while improved and evals < max_evals:
                improved = False
                for s, e in _runs(mode != other):
                    if evals >= max_evals:
                        break
                    trial = mode.copy()
                    trial[s:e] = other[s:e]
                    c, _ = self.plan(trial)
                    evals += 1
                    if c < cost - IMPROVEMENT_TOL_EUR:
                        mode, cost, improved = trial, c, True
                        break
        return mode, cost


def _runs(diff: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [s, e) where ``diff`` is True."""
    idx = np.flatnonzero(diff)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[cut + 1]])
    ends = np.concatenate([idx[cut], [idx[-1]]]) + 1
    return list(zip(starts.tolist(), ends.tolist()))


def foresight_bracket(
    station: Station,
    braking_kwh,
    *,
    settings: BracketSettings | None = None,
    soc0_kwh: float | None = None,
    pm10_0_ugm3: float | None = None,
) -> ForesightBracket:
    """Lower bound and feasible clairvoyant plan on one scenario (``T + 1`` braking values, kWh).

    See the module doc for the method. ``lower_eur ≤ J* ≤ upper_eur`` always;
    ``upper_eur`` is what :func:`ems_core.dynamics.simulate` gives for
    ``(battery_kw, mode)`` on this scenario. The paper's model only: a station with a
    switching cost, a dwell or a wear cost raises :class:`UnsupportedStation`.
    """
    check_paper_model(station)
    t_start, wall_start = _clock(), time.perf_counter()
    settings = settings or BracketSettings()
    T = station.n_steps
    w = np.asarray(braking_kwh, dtype=float)
    if w.shape != (T + 1,):
        raise ValueError(f"one scenario of T+1={T + 1} values expected, got shape {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("braking energy must be finite and non-negative")
    day = _Day(station, w, settings, soc0_kwh, pm10_0_ugm3)

    # 1. Lagrangian cycle from the all-high schedule
    mode = np.ones(T, dtype=np.int64)
    mus, modes = [], []
    for _ in range(settings.n_cycle):
        _, bat = day.plan(mode)
        mus.append(bat.energy_price_eur_per_kwh)
        modes.append(mode)
        _, nxt = day.bound(bat.energy_price_eur_per_kwh)
        if nxt.tobytes() in day.plans:
            break
        mode = nxt
    # 2. golden section of L on the segment between the last two price vectors
    if len(mus) >= 2 and settings.n_line >= 2 and not np.array_equal(mus[-1], mus[-2]):
        m1, m2 = mus[-1], mus[-2]

        def neg_bound(g: float) -> float:
            value, sched = day.bound((1.0 - g) * m1 + g * m2)
            if sched.tobytes() not in day.plans:
                day.plan(sched)
            return -value

        _golden_min(neg_bound, settings.n_line)
    # 3. the convexified problem on two columns at a time, and the prices at its minimum
    if len(mus) >= 2 and settings.n_master >= 1:
        day.master(modes[-1], modes[-2], settings)
    # 4. local descent and relinking from the best plan
    ranked = sorted(day.plans.items(), key=lambda kv: (kv[1], kv[0]))
    best = day.schedules[ranked[0][0]]
    others = [day.schedules[k] for k, _ in ranked[1 : 1 + settings.n_relink]]
    _, bat = day.plan(best)
    mode, bat, cost = day.descend(best, bat, day.plans[best.tobytes()], settings.n_descent)
    mode, cost = day.relink(mode, cost, others, settings.max_relink_evals)
    _, bat = day.plan(mode)
    day.descend(mode, bat, cost, settings.n_descent)

    t0 = _clock()
    tr = dynamics.simulate(station, day.best_battery.battery_kw, day.best_mode, w, soc0_kwh=soc0_kwh,
                           pm10_0_ugm3=pm10_0_ugm3)
    money, discomfort = float(tr.money_eur.sum()), float(tr.discomfort.sum())
    day.t_upper += _clock() - t0
    return ForesightBracket(
        lower_eur=float(day.best_lower),
        upper_eur=money + discomfort,
        battery_kw=np.array(day.best_battery.battery_kw),
        mode=day.best_mode.copy(),
        money_eur=money,
        discomfort_eur=discomfort,
        energy_price_eur_per_kwh=day.best_mu,
        n_plans=len(day.plans),
        n_bounds=day.n_bounds,
        lower_cpu_s=day.t_lower,
        upper_cpu_s=day.t_upper,
        cpu_s=_clock() - t_start,
        wall_s=time.perf_counter() - wall_start,
        settings=settings,
    )


def _golden_min(f, n_evals: int) -> tuple[float, float, float, float]:
    """Golden-section search of f on [0, 1] with ``n_evals ≥ 2`` evaluations.

    Returns ``(x, f(x), a, b)``: the best point met and the final bracket [a, b] around it.
    """
    a, b = 0.0, 1.0
    x1, x2 = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(n_evals - 2):
        if f1 <= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - _GOLDEN * (b - a)
            f1 = f(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + _GOLDEN * (b - a)
            f2 = f(x2)
    return (x1, f1, a, b) if f1 <= f2 else (x2, f2, a, b)
