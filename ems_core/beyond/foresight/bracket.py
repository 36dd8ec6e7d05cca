"""Bracket the clairvoyant optimum of one scenario: a valid lower bound and a feasible plan, no MILP.

:func:`foresight_bracket` returns ``lower ≤ J* ≤ upper`` for the paper's model in a fixed number
of steps (nothing depends on the machine's speed): a Lagrangian bound that prices the grid energy
(the ventilation DP of :mod:`ems_core.beyond.foresight.ventilation` plus the exact battery chain of
:mod:`ems_core.mpc.battery`), and the best plan its search meets. The method: docs/foresight.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ems_core import dynamics
from ems_core.mpc.battery import BatteryChain
from ems_core.beyond.foresight.ventilation import VentilationGrid
from ems_core.station import Station

#: A plan replaces the incumbent only if it is cheaper by more than this (€): the
#: battery solver is exact to ~1e-12 €, so smaller "gains" are rounding.
IMPROVEMENT_TOL_EUR = 1e-9
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_clock = time.thread_time  # CPU time of this thread: what a scenario costs, whatever else runs


class UnsupportedStation(ValueError):
    """The station charges or constrains what the bracket does not model (switching, dwell, wear)."""


def check_paper_model(station: Station) -> None:
    """Raise :class:`UnsupportedStation` unless the station has the paper's stage cost.

    A station that charges ventilation switches, imposes a dwell or charges battery wear is refused.
    """
    extra = station.operating_costs
    if extra:
        given = ", ".join(f"{k} = {x}" for k, x in extra.items())
        raise UnsupportedStation(
            f"foresight_bracket bounds the paper's model only (no switching cost, a one-step dwell, no wear cost); "
            f"this station has {given}. Its clairvoyant optimum is the MILP's: "
            f"ems_core.beyond.foresight.solve_foresight_milp (to a gap, no time limit).")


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
        """upper − lower (€)."""
        return self.upper_eur - self.lower_eur

    @property
    def relative_width(self) -> float:
        """(upper − lower) / upper."""
        return self.width_eur / abs(self.upper_eur) if self.upper_eur else float("nan")

    def as_dict(self) -> dict:
        """The numbers of the bracket (no arrays), by field name."""
        return {"lower_eur": self.lower_eur, "upper_eur": self.upper_eur, "width_eur": self.width_eur,
                "relative_width": self.relative_width, "money_eur": self.money_eur,
                "discomfort_eur": self.discomfort_eur, "n_plans": self.n_plans, "n_bounds": self.n_bounds,
                "lower_cpu_s": self.lower_cpu_s, "upper_cpu_s": self.upper_cpu_s, "cpu_s": self.cpu_s,
                "wall_s": self.wall_s}


class _Day:
    """One scenario's data and solvers; evaluates plans and bounds, keeps the best of each."""

    def __init__(self, station: Station, braking_kwh: np.ndarray, settings: BracketSettings,
                 soc0_kwh: float | None, pm10_0_ugm3: float | None):
        stage = dynamics.stage_data(station)
        uv_low, uv_high = station.ventilation.powers_kw
        self.T = stage.n_steps
        self.price = stage.price_eur_per_kwh
        self.a = stage.load_kwh[:, 0] - braking_kwh[1:]  # grid energy, low airflow, battery idle
        self.v = stage.dt_h * (uv_high - uv_low)
        self.dt = stage.dt_h
        s0 = stage.soc0_kwh if soc0_kwh is None else soc0_kwh
        self.battery = BatteryChain(stage, self.price, s0, throughput_penalty_eur_per_kwh=0.0, tie_break="lowest-soc")
        self.vent = VentilationGrid(stage, settings.n_pm10, pm10_0_ugm3=pm10_0_ugm3)
        self.zeros = np.zeros(self.T)
        self.plans: dict[bytes, float] = {}  # schedule bytes → Σ L_t (exact)
        self.schedules: dict[bytes, np.ndarray] = {}
        self.best_upper, self.best_mode, self.best_battery = math.inf, None, None
        self.best_lower, self.best_mu = -math.inf, None
        self.n_bounds = 0
        self.t_lower = self.t_upper = 0.0

    def plan(self, mode: np.ndarray):
        """Σ L_t of a schedule with its exact battery; returns (cost, battery plan)."""
        t0 = _clock()
        bat = self.battery.plan(self.a + self.v * mode, duals=True)
        cost = bat.cost_eur + self.vent.pm10_cost(mode)
        key = mode.tobytes()
        if key not in self.plans:
            self.plans[key] = cost
            self.schedules[key] = mode.copy()
        if cost < self.best_upper - IMPROVEMENT_TOL_EUR:
            self.best_upper, self.best_mode, self.best_battery = cost, mode.copy(), bat
        self.t_upper += _clock() - t0
        return cost, bat

    def bound(self, mu: np.ndarray) -> tuple[float, np.ndarray]:
        """L(μ) (docs/foresight.md), kept if best, and the ventilation DP's schedule at μ."""
        t0 = _clock()
        mu = np.minimum(np.maximum(mu, 0.0), self.price)
        day = self.vent.solve(self.zeros, mu * self.v)
        value = float(np.dot(mu, self.a)) + day.lower_bound_eur + self.battery.linear_value(mu)
        self.n_bounds += 1
        if value > self.best_lower:
            self.best_lower, self.best_mu = value, mu.copy()
        self.t_lower += _clock() - t0
        return value, day.mode

    def _prices(self, net_load: np.ndarray) -> np.ndarray:
        """The battery's energy prices μ for a net load (the duals of its exact plan)."""
        return self.battery.plan(net_load, duals=True).energy_price_eur_per_kwh

    def master(self, y_a: np.ndarray, y_b: np.ndarray, settings: BracketSettings) -> None:
        """Lower bounds from the ventilation convexified on two schedules at a time (docs/foresight.md, step 3)."""
        ybar, pbar = y_a.astype(float), self.vent.pm10_cost(y_a)
        used = {y_a.tobytes()}
        for _ in range(settings.n_master):
            if y_b.tobytes() in used and len(used) > 1:
                break
            used.add(y_b.tobytes())
            ybar, pbar, y_b = self._master_round(ybar, pbar, y_b, settings)

    def _master_round(self, ybar, pbar, y_b, settings: BracketSettings):
        """One column: F(γ) minimized by golden section, then L between the prices at its bracket's ends.

        Returns the new convex combination ``(ȳ, P(ȳ))`` and the next column.
        """
        yb, pb = y_b.astype(float), self.vent.pm10_cost(y_b)

        def master_value(g: float) -> float:
            t0 = _clock()
            mix = (1.0 - g) * ybar + g * yb
            value = (1.0 - g) * pbar + g * pb + self.battery.value(self.a + self.v * mix)
            self.t_lower += _clock() - t0
            return value

        g, _, lo, hi = _golden_min(master_value, settings.n_primal)
        t0 = _clock()
        mu_lo = self._prices(self.a + self.v * ((1.0 - lo) * ybar + lo * yb))
        mu_hi = self._prices(self.a + self.v * ((1.0 - hi) * ybar + hi * yb))
        self.t_lower += _clock() - t0
        found = {}

        def neg_bound(h: float) -> float:
            value, sched = self.bound((1.0 - h) * mu_lo + h * mu_hi)
            found[h] = (value, sched)
            if sched.tobytes() not in self.plans:
                self.plan(sched)
            return -value

        h, _, _, _ = _golden_min(neg_bound, settings.n_dual)
        return (1.0 - g) * ybar + g * yb, (1.0 - g) * pbar + g * pb, found[h][1]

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
    """A valid lower bound and a feasible clairvoyant plan on one scenario.

    Parameters
    ----------
    station : Station
        The paper's model only: a switching cost, a dwell or a wear cost raises :class:`UnsupportedStation`.
    braking_kwh : array_like, shape (T + 1,)
        The scenario (kWh a step, ≥ 0).
    settings : BracketSettings, optional
        How hard to search (counts only).
    soc0_kwh, pm10_0_ugm3 : float, optional
        The initial state (kWh, µg/m³); the station's by default.

    Returns
    -------
    ForesightBracket
        ``lower_eur ≤ J* ≤ upper_eur`` (€), ``upper_eur`` being what :func:`ems_core.dynamics.simulate`
        charges the plan ``(battery_kw, mode)`` on this scenario.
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
    _search_prices(day, settings)
    _improve_best(day, settings)
    t0 = _clock()
    tr = dynamics.simulate(station, day.best_battery.battery_kw, day.best_mode, w, soc0_kwh=soc0_kwh,
                           pm10_0_ugm3=pm10_0_ugm3)
    money, discomfort = float(tr.money_eur.sum()), float(tr.discomfort.sum())
    day.t_upper += _clock() - t0
    return ForesightBracket(
        lower_eur=float(day.best_lower), upper_eur=money + discomfort, battery_kw=np.array(day.best_battery.battery_kw),
        mode=day.best_mode.copy(), money_eur=money, discomfort_eur=discomfort, energy_price_eur_per_kwh=day.best_mu,
        n_plans=len(day.plans), n_bounds=day.n_bounds, lower_cpu_s=day.t_lower, upper_cpu_s=day.t_upper,
        cpu_s=_clock() - t_start, wall_s=time.perf_counter() - wall_start, settings=settings,
    )


def _search_prices(day: _Day, settings: BracketSettings) -> None:
    """Steps 1-3 of the search: the Lagrangian cycle, the line search, the two-column master."""
    # 1. Lagrangian cycle from the all-high schedule
    mode = np.ones(day.T, dtype=np.int64)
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


def _improve_best(day: _Day, settings: BracketSettings) -> None:
    """Step 4: local descent and relinking from the best plan met."""
    ranked = sorted(day.plans.items(), key=lambda kv: (kv[1], kv[0]))
    best = day.schedules[ranked[0][0]]
    others = [day.schedules[k] for k, _ in ranked[1 : 1 + settings.n_relink]]
    _, bat = day.plan(best)
    mode, bat, cost = day.descend(best, bat, day.plans[best.tobytes()], settings.n_descent)
    mode, cost = day.relink(mode, cost, others, settings.max_relink_evals)
    _, bat = day.plan(mode)
    day.descend(mode, bat, cost, settings.n_descent)


def _golden_min(f, n_evals: int) -> tuple[float, float, float, float]:
    """Golden-section search of f on [0, 1] in ``n_evals ≥ 2`` evaluations: (best x, f(x), final bracket a, b)."""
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
