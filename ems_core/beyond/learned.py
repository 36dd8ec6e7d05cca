"""A model-free controller: a five-threshold rule, and the cross-entropy search that tunes it in the environment.

:class:`ThresholdRule` follows the decision protocol and reads only the observation and the station's
daily inputs (prices, demand); :func:`cross_entropy` searches its thresholds on episodes of
:class:`ems_core.beyond.gym_env.StationEnv`, so on the optimization set only. docs/own-controller.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ems_core.beyond.gym_env import StationEnv, play_episode
from ems_core.station import Station

#: the rule's parameters, in the order of its vector θ
PARAMETERS = ("pm10_high_ugm3", "discharge_price_eur_per_kwh", "reserve_share", "charge_price_eur_per_kwh",
              "charge_target_share")


class ThresholdRule:
    """High airflow above a PM10 threshold; the battery stores surplus braking, covers the load and buys cheap.

    At each step: the braking surplus by persistence (last braking against the load) charges the battery;
    a shortfall is covered from the battery when the price is at least ``discharge_price`` and the SoC above
    its reserve; at a price of at most ``charge_price`` the battery buys up to its target. The shares are
    of the SoC window. ``theta`` holds :data:`PARAMETERS` in order.
    """

    name = "threshold_rule"

    def __init__(self, station: Station, theta):
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (len(PARAMETERS),) or not np.all(np.isfinite(theta)):
            raise ValueError(f"theta must be {len(PARAMETERS)} finite numbers ({', '.join(PARAMETERS)}), got {theta!r}")
        self.theta = theta
        b = station.battery
        self.dt_h = station.dt_h
        self.price = station.inputs.price_eur_per_kwh[1:].tolist()
        powers = station.ventilation.powers_kw
        self.load_kw = [[d + powers[0], d + powers[1]] for d in station.inputs.demand_kw[1:].tolist()]
        self.b = (b.soc_min_kwh, b.soc_max_kwh, b.power_min_kw, b.power_max_kw, b.charge_efficiency,
                  b.discharge_efficiency)
        w = b.soc_max_kwh - b.soc_min_kwh
        c_hi, p_dis, reserve, p_chg, target = theta.tolist()
        self._rule = (c_hi, p_dis, b.soc_min_kwh + min(max(reserve, 0.0), 1.0) * w, p_chg,
                      b.soc_min_kwh + min(max(target, 0.0), 1.0) * w)

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        """Battery power (kW, > 0 charges) and ventilation mode (0 low, 1 high) of step ``t``."""
        c_hi, p_dis, reserve, p_chg, target = self._rule
        s_min, s_max, p_min, p_max, rho_c, rho_d = self.b
        dt = self.dt_h
        mode = 1 if pm10_ugm3 > c_hi else 0
        hi = max(0.0, min(p_max, (s_max - soc_kwh) / (rho_c * dt)))
        lo = min(0.0, max(p_min, -(soc_kwh - s_min) * rho_d / dt))
        net_kw = self.load_kw[t][mode] - last_braking_kwh / dt  # > 0: a shortfall
        price = self.price[t]
        if net_kw < 0.0:
            return min(-net_kw, hi), mode
        if price >= p_dis and soc_kwh > reserve:
            return max(-net_kw, lo, -(soc_kwh - reserve) * rho_d / dt), mode
        if price <= p_chg and soc_kwh < target:
            return min(hi, (target - soc_kwh) / (rho_c * dt)), mode
        return 0.0, mode


def search_box(station: Station) -> tuple[np.ndarray, np.ndarray]:
    """The bounds (lower, upper) of θ: PM10 over the reference day's range and twice it, prices over the day's."""
    from ems_core import dynamics

    ref = dynamics.reference_case(station).pm10_ugm3
    p = station.inputs.price_eur_per_kwh
    return (np.array([0.5 * ref.min(), p.min(), 0.0, p.min(), 0.0]),
            np.array([2.0 * ref.max(), p.max(), 1.0, p.max(), 1.0]))


def rule_cost(env: StationEnv, theta, days) -> float:
    """The mean daily criterion (€) of :class:`ThresholdRule` ``theta`` over episodes of ``days``."""
    rule = ThresholdRule(env.station, theta)
    return float(np.mean([play_episode(env, rule, d).stage_eur.sum() for d in days]))


@dataclass
class SearchResult:
    """A cross-entropy search: the best θ seen, its cost, and one row per iteration."""

    theta: np.ndarray
    cost: float
    history: list[dict] = field(default_factory=list)
    evaluations: int = 0


def cross_entropy(objective: Callable[[np.ndarray], float], lower, upper, *, iterations: int, population: int,
                  elite_share: float = 0.25, seed: int = 0, mean=None, min_std_share: float = 0.01,
                  on_iteration: Callable[[dict], None] | None = None) -> SearchResult:
    """Minimize ``objective`` over the box [lower, upper] by the cross-entropy method.

    Each iteration draws ``population`` points from a diagonal Gaussian (clipped into the box), keeps
    the ``elite_share`` cheapest (the first in draw order on ties) and refits the Gaussian to them; its
    spread never falls below ``min_std_share`` of the box.

    Parameters
    ----------
    mean : array_like, optional
        The first Gaussian's centre; default the box's.
    on_iteration : callable, optional
        Called with each iteration's row (progress).
    """
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    if iterations < 1 or population < 2 or not 0.0 < elite_share <= 1.0:
        raise ValueError(f"need iterations ≥ 1, population ≥ 2 and 0 < elite_share ≤ 1, got "
                         f"{iterations}, {population}, {elite_share}")
    rng = np.random.default_rng(seed)
    mu = (lower + upper) / 2.0 if mean is None else np.clip(np.asarray(mean, dtype=float), lower, upper)
    sd = (upper - lower) / 4.0
    floor = min_std_share * (upper - lower)
    n_elite = max(1, int(round(elite_share * population)))
    best = SearchResult(mu.copy(), float("inf"))
    for it in range(iterations):
        pts = np.clip(mu + sd * rng.standard_normal((population, mu.size)), lower, upper)
        costs = np.array([objective(p) for p in pts])
        order = np.argsort(costs, kind="stable")
        elite = pts[order[:n_elite]]
        mu, sd = elite.mean(axis=0), np.maximum(elite.std(axis=0), floor)
        best.evaluations += population
        if costs[order[0]] < best.cost:
            best.theta, best.cost = pts[order[0]].copy(), float(costs[order[0]])
        row = {"iteration": it + 1, "evaluations": best.evaluations, "best_cost_eur": best.cost,
               "population_mean_eur": float(costs.mean()), "elite_mean_eur": float(costs[order[:n_elite]].mean())}
        best.history.append(row)
        if on_iteration is not None:
            on_iteration(row)
    return best
