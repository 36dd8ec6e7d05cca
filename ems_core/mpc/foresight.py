"""Perfect foresight: the deterministic problem over the whole day with the true scenario.

Told the whole scenario in advance, the MILP of :mod:`ems_core.mpc.milp` from
``t0 = 0`` over ``h = T`` with one ventilation binary per step is the
*clairvoyant* problem: its optimum is a lower bound of ``Σ L_t`` for every
non-anticipative strategy on that scenario (each of them plays some feasible
control sequence of this very problem). Three numbers come out of it
(:class:`ForesightResult`):

* ``lp_bound``: the LP relaxation (``y ∈ [0, 1]``), a cheap valid lower bound;
* ``dual_bound``: HiGHS's best bound when the MILP stops (at the gap or the
  time limit), minus the most the tie-break ε of :mod:`ems_core.mpc.milp`
  can add (``ε Δ T (ū − u_)``, 5e-3 € on the default day): a valid lower bound,
  usually tighter than the LP's;
* ``objective``: the incumbent, the cost of the plan :class:`PerfectForesightPolicy`
  plays (an *upper* bound of the clairvoyant optimum, within ``mip_gap`` of it).

So ``max(lp_bound, dual_bound) ≤ clairvoyant optimum ≤ objective``, and the
assessment compares every strategy against ``dual_bound`` when it claims a
bound, against ``objective`` when it plays the plan.

The full-day problem with one binary a step is hard;
HiGHS (highspy) is used here for its dual bound, with a time limit and a gap.
``block_steps > 1`` gives a *restricted* problem (a plan, not a bound) and is
refused for the bound. A time limit makes the numbers depend on the machine's
speed; :mod:`ems_core.mpc.foresight_bounds` brackets the same optimum without
one (a Lagrangian lower bound and a searched plan, in a fixed number of
steps), and :class:`ForesightBracketPolicy` plays its plan;
:func:`ems_core.mpc.foresight_milp.solve_foresight_milp` is the MILP to a gap
with no time limit, started from that plan, for checks on a subsample.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ems_core import dynamics
from ems_core.mpc import milp
from ems_core.mpc.foresight_bounds import BracketSettings, ForesightBracket, foresight_bracket
from ems_core.mpc.highs import HighsSolver
from ems_core.policies import Policy
from ems_core.station import Station


@dataclass(frozen=True)
class ForesightResult:
    plan: milp.Plan  # the MILP incumbent over the day
    relaxation: milp.Plan | None  # the LP relaxation (None if not asked)
    objective: float  # Σ L_t of the plan (money + λ c)
    dual_bound: float  # best bound of the MILP (valid lower bound)
    lp_bound: float  # LP relaxation value (valid lower bound), NaN if not asked
    money_eur: float  # money part of the plan
    mip_gap: float
    solve_time_s: float

    def as_dict(self) -> dict:
        return {
            "objective": self.objective,
            "dual_bound": self.dual_bound,
            "lp_bound": self.lp_bound,
            "money_eur": self.money_eur,
            "mip_gap": self.mip_gap,
            "status": self.plan.status,
            "solve_time_s": self.solve_time_s,
        }


def solve_perfect_foresight(
    station: Station,
    braking_kwh,
    *,
    time_limit_s: float | None = 60.0,
    mip_gap: float = 1e-4,
    relaxation: bool = True,
    block_steps: int = 1,
    soc0_kwh: float | None = None,
    pm10_0_ugm3: float | None = None,
) -> ForesightResult:
    """The clairvoyant MILP on one scenario (T+1 values), and its LP relaxation."""
    T = station.n_steps
    w = np.asarray(braking_kwh, dtype=float)
    if w.shape != (T + 1,):
        raise ValueError(f"one scenario of T+1={T + 1} values expected, got {w.shape}")
    s0 = station.battery.initial_soc_kwh if soc0_kwh is None else soc0_kwh
    c0 = station.air.initial_pm10_ugm3 if pm10_0_ugm3 is None else pm10_0_ugm3
    d = milp.horizon_data(station, 0, T, s0, c0, w[1:], block_steps=block_steps)
    solver = HighsSolver(time_limit_s=time_limit_s, mip_gap=mip_gap)
    plan = solver.solve(d)
    if not plan.ok:
        raise RuntimeError(f"perfect-foresight MILP found no solution in {time_limit_s} s")
    # The solver's objective carries the tie-break ε Δ (u⁺ − u⁻) ≥ 0, so its dual bound bounds
    # Σ L + penalty; the penalty is at most ε Δ T (ū − u_), subtracted to keep a valid bound on Σ L.
    bat = station.battery
    max_penalty = d.throughput_penalty * d.stage.dt_h * T * (bat.power_max_kw - bat.power_min_kw)
    # The LP relaxation is solved without the tie-break: its value is a bound on Σ L as it is.
    lp = solver.solve(dataclasses.replace(d, throughput_penalty=0.0), relax=True) if relaxation else None
    bound = plan.dual_bound - max_penalty if block_steps == 1 else float("nan")
    return ForesightResult(
        plan=plan,
        relaxation=lp,
        objective=plan.objective,
        dual_bound=bound,
        lp_bound=lp.objective if lp is not None and block_steps == 1 else float("nan"),
        money_eur=plan.money_eur(d.price),
        mip_gap=plan.mip_gap,
        solve_time_s=plan.solve_time_s + plan.build_time_s,
    )


class PerfectForesightPolicy(Policy):
    """Plays the clairvoyant plan; ``start_day`` receives the scenario (``clairvoyant = True``)."""

    name = "perfect_foresight"
    clairvoyant = True

    def __init__(self, station: Station, *, time_limit_s: float | None = 60.0, mip_gap: float = 1e-4,
                 relaxation: bool = False):
        super().__init__()
        self.station = station
        self.time_limit_s, self.mip_gap, self.relaxation = time_limit_s, mip_gap, relaxation
        self.result: ForesightResult | None = None
        self.clips = 0

    def start_day(self, braking_kwh=None) -> None:
        if braking_kwh is None:
            raise ValueError("perfect foresight needs the scenario: run it through run_day (clairvoyant=True)")
        self.clips = 0
        self.result = solve_perfect_foresight(self.station, braking_kwh, time_limit_s=self.time_limit_s,
                                              mip_gap=self.mip_gap, relaxation=self.relaxation)
        self.offline_time_s = self.result.solve_time_s

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        plan = self.result.plan
        u = float(plan.battery_kw[t])
        lo, hi = dynamics.feasible_power_range(self.station, soc_kwh)
        uc = min(max(u, lo), hi)
        if abs(uc - u) > 1e-6:
            self.clips += 1
        return uc, int(plan.mode[t])


class ForesightBracketPolicy(Policy):
    """Plays the plan of :func:`~ems_core.mpc.foresight_bounds.foresight_bracket` (``clairvoyant = True``).

    ``result`` is the day's :class:`~ems_core.mpc.foresight_bounds.ForesightBracket`:
    ``result.upper_eur`` is the Σ L_t this policy achieves, ``result.lower_eur`` a
    valid bound of the clairvoyant optimum. No time limit anywhere.
    """

    name = "perfect_foresight"
    clairvoyant = True

    def __init__(self, station: Station, *, settings: BracketSettings | None = None):
        super().__init__()
        self.station = station
        self.settings = settings or BracketSettings()
        self.result: ForesightBracket | None = None
        self.clips = 0

    def start_day(self, braking_kwh=None) -> None:
        if braking_kwh is None:
            raise ValueError("perfect foresight needs the scenario: run it through run_day (clairvoyant=True)")
        self.clips = 0
        self.result = foresight_bracket(self.station, braking_kwh, settings=self.settings)
        self.offline_time_s = self.result.wall_s

    def day_summary(self) -> dict[str, float]:
        """The day's bracket: ``lower_eur`` (a valid bound) and ``upper_eur`` (this plan's Σ L_t)."""
        if self.result is None:
            return {}
        return {"lower_eur": self.result.lower_eur, "upper_eur": self.result.upper_eur}

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        u = float(self.result.battery_kw[t])
        lo, hi = dynamics.feasible_power_range(self.station, soc_kwh)
        uc = min(max(u, lo), hi)
        if abs(uc - u) > 1e-6:
            self.clips += 1
        return uc, int(self.result.mode[t])
