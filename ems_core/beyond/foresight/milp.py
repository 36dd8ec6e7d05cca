"""The clairvoyant MILP solved to a stated gap with no time limit: the check of the bracket.

It is the paper's MILP of :func:`ems_core.mpc.milp.build_pulp` over the whole day, handed to
highspy directly for a complete MIP start and HiGHS's dual bound, which PuLP does not pass or
return: the one module of the package that solves with highspy directly. docs/foresight.md, "The exact MILP check".
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ems_core import dynamics
from ems_core.mpc import milp
from ems_core.station import Station

#: The cutoff sits this far (relative) above the start's solver objective, so that
#: HiGHS accepts the start itself (its objective recomputed by HiGHS differs from ours
#: by the primal feasibility tolerance, ~1e-9 relative).
CUTOFF_MARGIN_REL = 1e-7


class MilpCheckError(RuntimeError):
    """The MILP did not end optimal within the requested gap."""


@dataclass(frozen=True)
class ForesightMilp:
    """The day-long MILP's answer: its incumbent re-simulated, and where it stands against its bound."""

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
        """The scalar fields by name (€, s, counts)."""
        return {"objective_eur": self.objective_eur, "dual_bound_eur": self.dual_bound_eur, "mip_gap": self.mip_gap,
                "mip_gap_asked": self.mip_gap_asked, "start_eur": self.start_eur, "nodes": self.nodes,
                "build_time_s": self.build_time_s, "solve_time_s": self.solve_time_s}


# -- the PuLP model as highspy arrays -------------------------------------------------------------

#: Row groups of the PuLP model in the order they are handed to HiGHS (name prefixes of build_pulp)
_ROW_GROUPS = ("soc_dyn_", "pm10_dyn_", "prod_", "grid_", "mode_")
_PRODUCT_ROWS = ("ub_y", "lb_y", "ub_c", "lb_c")


def _row_key(name: str, order: int) -> tuple:
    """Sort key of a constraint of :func:`~ems_core.mpc.milp.build_pulp`: group, step, product row."""
    group = next(g for g, prefix in enumerate(_ROW_GROUPS) if name.startswith(prefix))
    if group == 2:  # prod_<kind>_<j>
        kind, _, j = name[len("prod_"):].rpartition("_")
        return group, int(j), _PRODUCT_ROWS.index(kind)
    if group == 4:  # the switching and dwell rows keep the order they were built in
        return group, order, 0
    return group, int(name.rpartition("_")[2]), 0


@dataclass(frozen=True)
class _Columns:
    """The columns of the day's model in HiGHS's order: ``[u⁺ | u⁻ | s | c | e | a | y | z]``."""

    variables: list  # the PuLP variables in that order
    offsets: dict  # first column of each group
    n_blocks: int
    z_block: np.ndarray  # the block whose first step each switch column counts


def _columns(data: milp.HorizonData, v: dict) -> _Columns:
    """Order the PuLP variables of ``build_pulp`` into :class:`_Columns`."""
    h = data.h
    groups = (("ubp", v["ubp"]), ("ubm", v["ubm"]), ("soc", v["soc"]), ("c", v["c"]), ("e", v["e"]),
              ("a", [v["a"][j] for j in range(1, h)]), ("y", v["y"]), ("z", v["z"]))
    offsets, cols = {}, []
    for name, xs in groups:
        offsets[name] = len(cols)
        cols.extend(xs)
    z_block = milp.mode_rows(data).z_block if data.mode_costs else np.empty(0, dtype=np.int64)
    return _Columns(cols, offsets, data.n_blocks, z_block)


def _highs_lp(highspy, prob, columns: _Columns):
    """The PuLP problem as a ``highspy.HighsLp`` over ``columns``, rows in :data:`_ROW_GROUPS` order."""
    inf = highspy.kHighsInf
    index = {x.name: k for k, x in enumerate(columns.variables)}
    constraints = prob.constraints()
    order = sorted(range(len(constraints)), key=lambda r: _row_key(constraints[r].name, r))
    rows, cols, vals, lo, up = [], [], [], [], []
    for i, r in enumerate(order):
        con = constraints[r]
        for x, a in con.items():
            rows.append(i), cols.append(index[x.name]), vals.append(a)
        lb, ub = con.getLb(), con.getUb()
        lo.append(-inf if lb is None else lb), up.append(inf if ub is None else ub)
    rows, cols, vals = np.array(rows), np.array(cols), np.array(vals, dtype=float)
    at = np.lexsort((rows, cols))  # column-major
    xs = columns.variables
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = len(xs), len(order)
    lp.col_cost_ = np.array([prob.objective.get(x, 0.0) for x in xs], dtype=float)
    lp.col_lower_ = np.array([x.lowBound for x in xs], dtype=float)
    lp.col_upper_ = np.array([x.upBound for x in xs], dtype=float)
    lp.row_lower_, lp.row_upper_ = np.array(lo, dtype=float), np.array(up, dtype=float)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.searchsorted(cols[at], np.arange(len(xs) + 1)).astype(np.int32)
    lp.a_matrix_.index_ = rows[at].astype(np.int32)
    lp.a_matrix_.value_ = vals[at]
    lp.integrality_ = [highspy.HighsVarType.kInteger if x.cat == "Integer" else highspy.HighsVarType.kContinuous
                       for x in xs]
    return lp


# -- the start -------------------------------------------------------------------------------------


def _start_values(station: Station, columns: _Columns, battery_kw, mode, w) -> np.ndarray:
    """Every column's value for the plan (battery_kw, mode), from the simulator (one binary a step)."""
    tr = dynamics.simulate(station, battery_kw, mode, w)
    u = np.asarray(battery_kw, dtype=float)
    m = np.asarray(mode, dtype=float)
    h = u.size
    x = np.zeros(len(columns.variables))
    o = columns.offsets
    x[o["ubp"] : o["ubp"] + h] = np.maximum(u, 0.0)
    x[o["ubm"] : o["ubm"] + h] = np.minimum(u, 0.0)
    x[o["soc"] : o["soc"] + h] = tr.soc_kwh[1:]
    x[o["c"] : o["c"] + h] = tr.pm10_ugm3[1:]
    x[o["e"] : o["e"] + h] = tr.grid_kwh
    x[o["a"] : o["a"] + h - 1] = m[1:] * tr.pm10_ugm3[1:h]
    x[o["y"] : o["y"] + h] = m
    zb = columns.z_block
    if zb.size:  # z_k = |v_k − v_{k−1}| (no switch column into step 0: no previous mode at the day's start)
        x[o["z"] : o["z"] + zb.size] = np.abs(m[zb] - m[zb - 1])
    return x


def clairvoyant_mpc_start(station: Station, braking_kwh, *, horizon_steps: int = 60, replan_steps: int = 5,
                          block_steps: int = 5):
    """A feasible day for the MIP start where the bracket cannot give one, operating costs included.

    Parameters
    ----------
    braking_kwh : array_like, shape (T+1,)
        The scenario (kWh a step), told to the MPC as its forecast.
    horizon_steps, replan_steps, block_steps : int
        The settings of that MPC (solver ``enum-dp``).

    Returns
    -------
    types.SimpleNamespace
        ``battery_kw`` (T,) in kW and ``mode`` (T,): the closed-loop day, which pays the
        station's switching and wear costs and keeps its dwell.
    """
    from types import SimpleNamespace

    from ems_core.mpc.controller import MpcPolicy
    from ems_core.mpc.forecast import ExactForecast
    from ems_core.policies import run_day

    w = np.asarray(braking_kwh, dtype=float)
    pol = MpcPolicy(station, ExactForecast(w), horizon_steps=horizon_steps, replan_steps=replan_steps,
                    solver="enum-dp", block_steps=block_steps)
    tr = run_day(station, pol, w).trajectory
    return SimpleNamespace(battery_kw=np.asarray(tr.battery_kw), mode=np.asarray(tr.mode))


# -- the solve -------------------------------------------------------------------------------------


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
    """The day-long clairvoyant MILP to a relative gap, with no time limit.

    The day starts from the station's initial SoC and PM10; its switching, dwell and wear costs are in the model.

    Parameters
    ----------
    braking_kwh : array_like, shape (T+1,)
        The scenario (kWh a step).
    mip_gap : float
        Relative gap to prove, in (0, 1).
    start : object, optional
        Anything with ``battery_kw`` and ``mode`` for this scenario (a
        :class:`~ems_core.beyond.foresight.bracket.ForesightBracket`, :func:`clairvoyant_mpc_start`):
        the MIP start and the objective cutoff.
    threads : int
        HiGHS's thread count (one everywhere in the project).
    presolve : str
        HiGHS's ``presolve`` option; off, since the start and the cutoff leave it little to reduce.
    options : dict, optional
        Further HiGHS options; a time limit among them is refused.

    Raises
    ------
    MilpCheckError
        Unless HiGHS proves the gap.
    """
    import highspy

    w = _scenario(station, braking_kwh, mip_gap)
    t_build = time.perf_counter()
    b = station.battery
    data = milp.horizon_data(station, 0, station.n_steps, b.initial_soc_kwh, station.air.initial_pm10_ugm3, w[1:])
    prob, v = milp.build_pulp(data)
    columns = _columns(data, v)
    lp = _highs_lp(highspy, prob, columns)
    h = _configured_highs(mip_gap, threads, presolve, options)
    h.passModel(lp)
    start_eur = float("nan")
    if start is not None:
        x0 = _start_values(station, columns, start.battery_kw, start.mode, w)
        start_eur = float(dynamics.simulate(station, start.battery_kw, start.mode, w).objective)
        h.setSolution(_solution(highspy, x0))
        obj0 = float(np.dot(np.asarray(lp.col_cost_), x0))
        h.setOptionValue("objective_bound", obj0 + CUTOFF_MARGIN_REL * max(1.0, abs(obj0)))
    build = time.perf_counter() - t_build
    t0 = time.perf_counter()
    h.run()
    elapsed = time.perf_counter() - t0
    return _result(highspy, h, station, data, columns, w, mip_gap, start_eur, build, elapsed)


def _scenario(station: Station, braking_kwh, mip_gap: float) -> np.ndarray:
    """The scenario as floats, after checking its shape and the gap."""
    T = station.n_steps
    w = np.asarray(braking_kwh, dtype=float)
    if w.shape != (T + 1,):
        raise ValueError(f"one scenario of T+1={T + 1} values expected, got shape {w.shape}")
    if not 0.0 < mip_gap < 1.0:
        raise ValueError(f"mip_gap must lie in (0, 1), got {mip_gap}")
    return w


def _configured_highs(mip_gap: float, threads: int, presolve: str, options: dict | None):
    """A quiet HiGHS with the check's options; a time limit is refused."""
    h = milp.quiet_highs()
    h.setOptionValue("threads", int(threads))
    h.setOptionValue("mip_rel_gap", float(mip_gap))
    h.setOptionValue("mip_abs_gap", 0.0)
    h.setOptionValue("presolve", presolve)
    for k, val in (options or {}).items():
        if k == "time_limit":
            raise ValueError("no time limit: the check must not depend on the machine's speed")
        h.setOptionValue(k, val)
    return h


def _result(highspy, h, station: Station, data: milp.HorizonData, columns: _Columns, w, mip_gap: float,
            start_eur: float, build: float, elapsed: float) -> ForesightMilp:
    """Read the incumbent back, re-simulate it, and net the bound of the tie-break."""
    status = h.getModelStatus()
    info = h.getInfo()
    if status != highspy.HighsModelStatus.kOptimal or info.primal_solution_status != 2:
        raise MilpCheckError(f"perfect-foresight MILP ended {h.modelStatusToString(status)}, not optimal within "
                             f"gap {mip_gap} (gap reached {info.mip_gap})")
    x = np.asarray(h.getSolution().col_value)
    o, T, b = columns.offsets, data.h, station.battery
    ubp = np.clip(x[o["ubp"] : o["ubp"] + T], 0.0, b.power_max_kw)
    ubm = np.clip(x[o["ubm"] : o["ubm"] + T], b.power_min_kw, 0.0)
    ub = _feasible_net(station, ubp + ubm)
    mode = (x[o["y"] : o["y"] + columns.n_blocks][data.block] > 0.5).astype(np.int64)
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

    A MILP step that splits its power both ways stores more than the MILP's SoC says, and could overfill.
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
