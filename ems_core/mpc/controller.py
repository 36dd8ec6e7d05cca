"""The MPC controller (paper §IV-A): re-solve every N_mpc steps over h, apply the first N_mpc controls.

At a re-planning step ``t`` the controller forecasts ``W̃_{t+1..t+h}`` from the
last observation ``w_t``, solves the deterministic problem of
:mod:`ems_core.mpc.milp` from the observed state ``(s_t, c_t)``, and plays the
plan's controls at ``t, ..., t + N_mpc − 1`` (the horizon is truncated at T).

Safety, never hidden:

* **Fallback.** If a solve ends without a feasible solution (error, time
  limit before any incumbent), the controller plays the *safe control*
  until the next re-planning step: battery idle (``u^b = 0``, which keeps any
  feasible SoC feasible) and ventilation high (the operator's comfort mode,
  the reference case). Each such solve counts once in ``stats.failures``.
  A time-out *with* an incumbent is played and counted in
  :attr:`MpcPolicy.timeouts` (its gap is in the solve log).
* **Clipping.** The applied battery power is clipped to
  :func:`ems_core.dynamics.feasible_power_range` of the *actual* SoC. The
  SoC dynamics carry no noise, so the plan's SoC is the actual one up to
  rounding and the solver's feasibility tolerance; a clip larger than
  :data:`CLIP_TOL_KW` is counted in :attr:`MpcPolicy.clips`.

Switching cost and dwell (station fields, :mod:`ems_core.mpc.milp`): each
solve is told the mode played at ``t − 1`` and how many steps it has been
held (:meth:`ems_core.policies.Policy.observe_mode`, called by the simulator
before each decision), so the plan pays for a switch into its first step and
keeps the dwell of a switch made before it. The fallback keeps the previous
mode while that dwell binds (:func:`ems_core.policies.locked_mode`) and goes
high once it allows, so the safe control never breaks the dwell either.

Solvers (``solver=``): ``"enum-dp"`` (:mod:`ems_core.mpc.enumdp`) enumerates the
ventilation-block schedules and solves the battery of each exactly by convex
piecewise-linear dynamic programming, no MILP solver: gap 0 and a fixed amount
of work, so it cannot time out (only an exception on invalid input would make
the controller fall back); the fastest (``benchmarks/bench_mpc.py``). Past
:data:`~ems_core.mpc.enumdp.ENUM_DP_MAX_BLOCKS` blocks, and for the LP
relaxation, it hands the problem to the highspy MILP. ``"highs"`` is the in-memory
highspy MILP of :mod:`ems_core.mpc.highs`; ``"highs-enum"`` the same model solved
exactly by one hot-started LP per ventilation-block schedule (≤ 4 blocks; more
go to the MILP); ``"pulp-highs"`` PuLP's HiGHS interface; ``"cbc"`` PuLP's
bundled CBC (the paper's kind of MILP solve, and the reference formulation).
The MILP solvers keep the time limit, the fallback and the failure counts
above. ``tie_break`` chooses which of enum-dp's optimal battery plans is
played (:data:`ems_core.mpc.battery.TIE_BREAKS`): the same predicted cost,
not quite the same closed loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ems_core import dynamics
from ems_core.mpc import milp
from ems_core.mpc.enumdp import ENUM_DP_MAX_BLOCKS, EnumDpSolver
from ems_core.mpc.highs import HighsSolver
from ems_core.policies import Policy, locked_mode
from ems_core.profiles import MPC_SOLVERS
from ems_core.station import Station

#: A clip of the planned battery power smaller than this (kW) is rounding, not a correction:
#: 1e-6 kW over Δ = 2 min is ~3e-8 kWh, the order of HiGHS/CBC primal feasibility (1e-7 on rows in kWh).
CLIP_TOL_KW = 1e-6

#: "highs-enum" enumerates 2^n_blocks schedules up to this many blocks (16 LPs), and hands
#: larger problems to the MILP, which ``benchmarks/bench_mpc.py`` finds faster on them.
ENUM_MAX_BLOCKS = 4

SOLVERS = MPC_SOLVERS  # one list, in ems_core.profiles: `--set mpc.solver=...` is checked against it before any work


def make_solver(name: str, *, time_limit_s: float | None, mip_gap: float | None, warm_start: bool = False,
                presolve: str = "on", tie_break: str = "nearest-idle"):
    """A callable ``(HorizonData, relax=False) -> Plan`` for one of :data:`SOLVERS`.

    ``tie_break`` (``"enum-dp"`` only): which optimal battery plan, see
    :data:`ems_core.mpc.battery.TIE_BREAKS`; the MILP solvers return whichever vertex they find.
    """
    if name == "enum-dp":
        ed = EnumDpSolver(tie_break)
        milp_solver: list[HighsSolver] = []  # built on first need only

        def solve(d, relax=False):
            if relax or d.n_blocks > ENUM_DP_MAX_BLOCKS:  # the LP relaxation, or too many schedules
                if not milp_solver:
                    milp_solver.append(HighsSolver(time_limit_s=time_limit_s, mip_gap=mip_gap, warm_start=warm_start,
                                                   presolve=presolve))
                return milp_solver[0].solve(d, relax=relax)
            return ed.solve(d)

        return solve
    if name in ("highs", "highs-enum"):
        hs = HighsSolver(time_limit_s=time_limit_s, mip_gap=mip_gap, warm_start=warm_start, presolve=presolve)
        if name == "highs-enum":

            def solve(d, relax=False):
                if relax:
                    return hs.solve(d, relax=True)
                return hs.solve_enumerate(d) if d.n_blocks <= ENUM_MAX_BLOCKS else hs.solve(d)

            return solve
        return hs.solve
    if name in ("cbc", "pulp-highs"):
        backend = "cbc" if name == "cbc" else "highs"

        def solve(d, relax=False):
            return milp.solve_pulp(d, backend, time_limit_s=time_limit_s, mip_gap=mip_gap, relax=relax)

        return solve
    raise ValueError(f"unknown solver {name!r}: expected one of {SOLVERS}")


@dataclass(frozen=True)
class SolveRecord:
    t: int  # step of the solve
    status: str  # optimal | feasible | failed
    solve_time_s: float
    build_time_s: float
    mip_gap: float
    objective: float  # predicted Σ L over the horizon, on the forecast
    complementarity_kw: float  # max min(u⁺, −u⁻) (kW) in the plan


class MpcPolicy(Policy):
    """Model predictive control with a braking forecaster (any object with ``forecast``)."""

    name = "mpc"

    def __init__(
        self,
        station: Station,
        forecaster,
        *,
        horizon_steps: int = 30,
        replan_steps: int = 5,
        solver: str = "highs",
        time_limit_s: float | None = 5.0,
        mip_gap: float | None = 1e-3,
        block_steps: int = 10,
        statistic: str = "mean",
        bounds: str = "envelope",
        warm_start: bool = False,
        tie_break: str = "nearest-idle",
    ):
        super().__init__()
        if replan_steps < 1 or horizon_steps < replan_steps:
            raise ValueError("need 1 ≤ replan_steps ≤ horizon_steps (paper: h_t ≥ N_mpc)")
        self.station = station
        self.forecaster = forecaster
        self.horizon_steps = int(horizon_steps)
        self.replan_steps = int(replan_steps)
        self.solver = solver
        self.block_steps = block_steps if np.isscalar(block_steps) else tuple(int(b) for b in block_steps)
        self.statistic = statistic
        self.bounds = bounds
        self.time_limit_s, self.mip_gap = time_limit_s, mip_gap
        self._solve = make_solver(solver, time_limit_s=time_limit_s, mip_gap=mip_gap, warm_start=warm_start,
                                  tie_break=tie_break)
        self.name = f"mpc-{solver}"
        self.start_day()

    def start_day(self, braking_kwh=None) -> None:
        self.plan: milp.Plan | None = None
        self._plan_t = -(10**9)
        self.solve_log: list[SolveRecord] = []
        self.forecasts: dict[int, np.ndarray] = {}  # t -> the forecast used at that re-planning step
        self.plans: list[milp.Plan] = []
        self.clips = 0
        self.timeouts = 0

    # -- the decision ----------------------------------------------------------------
    def _replan(self, t: int, soc: float, pm10: float, w: float) -> None:
        fc = np.asarray(self.forecaster.forecast(t, w, self.horizon_steps, statistic=self.statistic), dtype=float)
        self.forecasts[t] = fc
        d = milp.horizon_data(self.station, t, self.horizon_steps, soc, pm10, fc, block_steps=self.block_steps,
                              bounds=self.bounds, prev_mode=self.prev_mode, steps_in_mode=self.steps_in_mode)
        try:
            plan = self._solve(d)
        except Exception:  # a solver crash is a failure like any other: fall back, count it
            plan = milp.failed_plan(self.solver, t, d.h, float("nan"), float("nan"))
        self.solve_log.append(SolveRecord(t, plan.status, plan.solve_time_s, plan.build_time_s, plan.mip_gap,
                                          plan.objective, plan.complementarity_kw))
        self.plans.append(plan)
        self._plan_t = t
        if plan.ok:
            self.plan = plan
            self.timeouts += plan.status == milp.FEASIBLE
        else:
            self.plan = None
            self.stats.failures += 1

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        if t - self._plan_t >= self.replan_steps:
            self._replan(t, soc_kwh, pm10_ugm3, last_braking_kwh)
        if self.plan is None:  # safe control until the next re-planning step
            self.stats.fallback_decisions += 1
            return 0.0, self._safe_mode()
        k = t - self._plan_t
        u = float(self.plan.battery_kw[k])
        lo, hi = dynamics.feasible_power_range(self.station, soc_kwh)
        uc = min(max(u, lo), hi)
        if abs(uc - u) > CLIP_TOL_KW:
            self.clips += 1
            self.stats.clips += 1
        return uc, int(self.plan.mode[k])

    def _safe_mode(self) -> int:
        """High airflow, unless the dwell of the last switch still holds the mode."""
        locked = locked_mode(self.station.ventilation.min_dwell_steps, self.prev_mode, self.steps_in_mode)
        return 1 if locked is None else int(locked)

    # -- summaries --------------------------------------------------------------------
    def solve_times_s(self) -> np.ndarray:
        return np.array([r.solve_time_s + r.build_time_s for r in self.solve_log])

    def summary(self) -> dict:
        st = self.solve_times_s()
        gaps = np.array([r.mip_gap for r in self.solve_log if r.status != milp.FAILED])
        return {
            "solver": self.solver,
            "horizon_steps": self.horizon_steps,
            "replan_steps": self.replan_steps,
            "block_steps": self.block_steps,
            "solves": len(self.solve_log),
            "failures": self.stats.failures,
            "timeouts_with_incumbent": self.timeouts,
            "clips": self.clips,
            "solve_median_ms": float(np.median(st) * 1e3) if st.size else float("nan"),
            "solve_max_ms": float(np.max(st) * 1e3) if st.size else float("nan"),
            "solve_total_s": float(np.sum(st)) if st.size else 0.0,
            "max_gap": float(np.nanmax(gaps)) if gaps.size and np.isfinite(gaps).any() else float("nan"),
            "max_complementarity_kw": float(max((r.complementarity_kw for r in self.solve_log), default=0.0)),
        }
