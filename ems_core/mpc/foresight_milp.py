"""The clairvoyant MILP solved to a stated gap with no time limit: the check of the bracket.

:func:`solve_foresight_milp` solves the paper's MILP (:mod:`ems_core.mpc.milp`,
one ventilation binary a step, McCormick rows on the per-step PM10
envelope) over the whole day with HiGHS until the relative gap
``(incumbent − dual bound) / incumbent`` is at most ``mip_gap``. There is no
time limit: the answer depends on the model, the gap and HiGHS's version,
not on the machine's speed. Anything but "optimal within the gap" raises
:class:`MilpCheckError`.

The bracket's plan (:func:`ems_core.mpc.foresight_bounds.foresight_bracket`)
is handed to HiGHS twice: as a complete MIP start (every column, from the
re-simulated plan) and as the objective cutoff ``objective_bound``, so
branch and bound prunes every node that cannot beat it. The result says
where the MILP lands in the bracket: a valid bound net of the tie-break
(``dual_bound_eur``) and the incumbent's Σ L_t re-simulated
(``objective_eur``), which is never above the start's.

A station with a switching cost, a minimum dwell or a wear cost (issue 13) is
solved with them: the model then has the switch columns and the dwell rows of
:func:`ems_core.mpc.milp.mode_rows`. The bracket refuses such a station
(:func:`~ems_core.mpc.foresight_bounds.check_paper_model`), so the start is
then :func:`clairvoyant_mpc_start`, the day of an MPC told the true scenario
(a feasible plan that pays the costs, in a fraction of a second), a weaker
start and cutoff than the bracket's: expect the check to take longer.

The model's arrays are those of :mod:`ems_core.mpc.highs` (the same rows as
the PuLP model of :mod:`ems_core.mpc.milp`, which the MILP tests compare);
this module only adds the start, the cutoff and the checks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ems_core import dynamics
from ems_core.mpc import milp
from ems_core.mpc.highs import HighsSolver, quiet_highs
from ems_core.station import Station

#: The cutoff sits this far (relative) above the start's solver objective, so that
#: HiGHS accepts the start itself (its objective recomputed by HiGHS differs from ours
#: by the primal feasibility tolerance, ~1e-9 relative).
CUTOFF_MARGIN_REL = 1e-7


class MilpCheckError(RuntimeError):
    """The MILP did not end optimal within the requested gap."""


@dataclass(frozen=True)
class ForesightMilp:
    objective_eur: float  # Σ L_t of the incumbent, re-simulated with its net battery power
    solver_objective_eur: float  # HiGHS's objective (Σ L_t + the tie-break ε Δ (u⁺ − u⁻))
    dual_bound_eur: float  # valid lower bound of min Σ L_t: HiGHS's bound minus the most the tie-break adds
    mip_gap: float  # relative gap HiGHS reached
    mip_gap_asked: float
    battery_kw: np.ndarray  # (T,) incumbent's net power u⁺ + u⁻
    mode: np.ndarray  # (T,) incumbent's ventilation
    start_eur: float  # Σ L_t of the MIP start (NaN without one)
    nodes: int  # branch-and-bound nodes
    build_time_s: float
    solve_time_s: float  # wall time of the solve (measurement only)

    def as_dict(self) -> dict:
        return {"objective_eur": self.objective_eur, "dual_bound_eur": self.dual_bound_eur, "mip_gap": self.mip_gap,
                "mip_gap_asked": self.mip_gap_asked, "start_eur": self.start_eur, "nodes": self.nodes,
                "build_time_s": self.build_time_s, "solve_time_s": self.solve_time_s}


def _start_values(station: Station, offsets: dict, n_col: int, h: int, battery_kw, mode, w,
                  z_block=()) -> np.ndarray:
    """Every column's value for the plan (battery_kw, mode), from the simulator (layout of ems_core.mpc.highs);
    ``z_block``: the steps whose switch columns there are (one binary a step, so block = step)."""
    tr = dynamics.simulate(station, battery_kw, mode, w)
    u = np.asarray(battery_kw, dtype=float)
    m = np.asarray(mode, dtype=float)
    x = np.zeros(n_col)
    o = offsets
    x[o["ubp"] : o["ubp"] + h] = np.maximum(u, 0.0)
    x[o["ubm"] : o["ubm"] + h] = np.minimum(u, 0.0)
    x[o["soc"] : o["soc"] + h] = tr.soc_kwh[1:]
    x[o["c"] : o["c"] + h] = tr.pm10_ugm3[1:]
    x[o["e"] : o["e"] + h] = tr.grid_kwh
    x[o["a"] : o["a"] + h - 1] = m[1:] * tr.pm10_ugm3[1:h]
    x[o["y"] : o["y"] + h] = m
    zb = np.asarray(z_block, dtype=np.int64)
    if zb.size:  # z_k = |v_k − v_{k−1}| (no switch column into step 0: no previous mode at the day's start)
        x[o["z"] : o["z"] + zb.size] = np.abs(m[zb] - m[zb - 1])
    return x


def clairvoyant_mpc_start(station: Station, braking_kwh, *, horizon_steps: int = 60, replan_steps: int = 5,
                          block_steps: int = 5):
    """A feasible day for the MIP start when the bracket cannot give one: the closed-loop day of
    the MPC (fast solver ``enum-dp``) told the true scenario. It pays the station's switching and
    wear costs and keeps its dwell; returns its ``(battery_kw, mode)`` as an object with those fields."""
    from types import SimpleNamespace

    from ems_core.mpc.controller import MpcPolicy
    from ems_core.mpc.forecast import ExactForecast
    from ems_core.policies import run_day

    w = np.asarray(braking_kwh, dtype=float)
    pol = MpcPolicy(station, ExactForecast(w), horizon_steps=horizon_steps, replan_steps=replan_steps,
                    solver="enum-dp", block_steps=block_steps)
    tr = run_day(station, pol, w).trajectory
    return SimpleNamespace(battery_kw=np.asarray(tr.battery_kw), mode=np.asarray(tr.mode))


def solve_foresight_milp(
    station: Station,
    braking_kwh,
    *,
    mip_gap: float = 1e-3,
    start=None,
    threads: int = 1,
    presolve: str = "off",
    options: dict | None = None,
) -> ForesightMilp:
    """The day-long clairvoyant MILP to a relative gap ``mip_gap``, no time limit (module doc).

    The day starts from the station's initial SoC and PM10.
    ``start`` is a :class:`~ems_core.mpc.foresight_bounds.ForesightBracket` (or
    anything with ``battery_kw`` and ``mode``, e.g. :func:`clairvoyant_mpc_start`) of
    this scenario: MIP start and cutoff. The station's switching, dwell and wear costs
    are in the model (module doc). ``presolve`` is HiGHS's option: off by default, since the start and the
    cutoff leave it little to reduce (``benchmarks/bench_foresight.py`` times both).
    ``options`` are further HiGHS options (a time limit among them is refused).
    Raises :class:`MilpCheckError` unless HiGHS proves the gap.
    """
    import highspy

    T = station.n_steps
    w = np.asarray(braking_kwh, dtype=float)
    if w.shape != (T + 1,):
        raise ValueError(f"one scenario of T+1={T + 1} values expected, got shape {w.shape}")
    if not 0.0 < mip_gap < 1.0:
        raise ValueError(f"mip_gap must lie in (0, 1), got {mip_gap}")
    t_build = time.perf_counter()
    b = station.battery
    data = milp.horizon_data(station, 0, T, b.initial_soc_kwh, station.air.initial_pm10_ugm3, w[1:])
    lp, pattern = HighsSolver(time_limit_s=None, mip_gap=mip_gap)._model(data, relax=False)
    o, h_ = pattern.o, data.h
    h = quiet_highs()  # no banner; one thread, as every HiGHS object of the process
    h.setOptionValue("threads", int(threads))
    h.setOptionValue("mip_rel_gap", float(mip_gap))
    h.setOptionValue("mip_abs_gap", 0.0)
    h.setOptionValue("presolve", presolve)
    for k, val in (options or {}).items():
        if k == "time_limit":
            raise ValueError("no time limit: the check must not depend on the machine's speed")
        h.setOptionValue(k, val)
    h.passModel(lp)
    start_eur = float("nan")
    if start is not None:
        z_block = pattern.mode_rows.z_block if pattern.mode_rows is not None else ()
        x0 = _start_values(station, o, pattern.n_col, h_, start.battery_kw, start.mode, w, z_block)
        start_eur = float(dynamics.simulate(station, start.battery_kw, start.mode, w).objective)
        h.setSolution(_solution(highspy, x0))
        obj0 = float(np.dot(np.asarray(lp.col_cost_), x0))
        h.setOptionValue("objective_bound", obj0 + CUTOFF_MARGIN_REL * max(1.0, abs(obj0)))
    build = time.perf_counter() - t_build
    t0 = time.perf_counter()
    h.run()
    elapsed = time.perf_counter() - t0
    status = h.getModelStatus()
    info = h.getInfo()
    if status != highspy.HighsModelStatus.kOptimal or info.primal_solution_status != 2:
        raise MilpCheckError(f"perfect-foresight MILP ended {h.modelStatusToString(status)}, not optimal within "
                             f"gap {mip_gap} (gap reached {info.mip_gap})")
    x = np.asarray(h.getSolution().col_value)
    ubp = np.clip(x[o["ubp"] : o["ubp"] + h_], 0.0, b.power_max_kw)
    ubm = np.clip(x[o["ubm"] : o["ubm"] + h_], b.power_min_kw, 0.0)
    ub = _feasible_net(station, ubp + ubm)
    mode = (x[o["y"] : o["y"] + pattern.nb][data.block] > 0.5).astype(np.int64)
    objective = float(dynamics.simulate(station, ub, mode, w).objective)
    max_penalty = data.throughput_penalty * data.stage.dt_h * T * (b.power_max_kw - b.power_min_kw)
    return ForesightMilp(
        objective_eur=objective,
        solver_objective_eur=float(info.objective_function_value),
        dual_bound_eur=float(info.mip_dual_bound) - max_penalty,
        mip_gap=float(info.mip_gap),
        mip_gap_asked=float(mip_gap),
        battery_kw=ub,
        mode=mode,
        start_eur=start_eur,
        nodes=int(info.mip_node_count),
        build_time_s=build,
        solve_time_s=elapsed,
    )


def _feasible_net(station: Station, ub: np.ndarray) -> np.ndarray:
    """The net powers, each clipped to what keeps the SoC in its window (as the plan player does).

    The MILP may split a step's power both ways (u⁺ u⁻ ≠ 0, discouraged by the tie-break);
    its net power then stores more than the MILP's SoC says, and could overfill.
    """
    out = np.empty_like(ub)
    s = station.battery.initial_soc_kwh
    for t, u in enumerate(ub):
        lo, hi = dynamics.feasible_power_range(station, s)
        out[t] = min(max(u, lo), hi)
        s = float(dynamics.soc_next(station, s, out[t]))
    return out


def _solution(highspy, x0: np.ndarray):
    sol = highspy.HighsSolution()
    sol.col_value = x0.tolist()
    sol.value_valid = True
    return sol
