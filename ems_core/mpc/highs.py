"""The MILP of :mod:`ems_core.mpc.milp` as arrays, solved in memory by highspy.

Same variables and rows as :func:`ems_core.mpc.milp.build_pulp` (the tests
check both give the same optimum), laid out in one vector::

    [u⁺_0..h-1 | u⁻_0..h-1 | s_1..h | c_1..h | e_0..h-1 | a_1..h-1 | y_0..nb-1 | z_0..nz-1]

(``z``, the switch columns, and the switching and dwell rows after the grid rows,
only when the station charges or constrains switching: :func:`ems_core.mpc.milp.mode_rows`).
The sparsity pattern depends only on ``(h, block_steps)`` (and those rows' structure)
and is built once (:class:`_Pattern`); each solve fills the values and bounds with numpy and
hands the model to a :class:`highspy.Highs` object kept between solves
(options set once). The optional warm start passes the previous plan, shifted,
as a MIP start.
"""

from __future__ import annotations

import time
from functools import lru_cache

import numpy as np

from ems_core.mpc.milp import (
    FEASIBLE,
    OPTIMAL,
    HorizonData,
    ModeRows,
    Plan,
    failed_plan,
    mode_rows,
    plan_from_values,
)


def quiet_highs():
    """A ``highspy.Highs`` whose log is off from its first line.

    ``highspy.Highs()`` prints HiGHS's banner while it is being built (its
    ``__init__`` enables the logging callbacks before any option can be set), so
    setting ``output_flag`` afterwards is too late. This builds the C++ object,
    turns the log off, then finishes the wrapper's own initialisation. Should a
    future highspy change that initialisation, it falls back to the plain
    constructor (a banner, nothing worse).

    It also sets one thread. HiGHS's task scheduler is global to the process and
    its thread count is fixed by the first solve: an object asking for another
    count afterwards fails every solve (``kError``, model status not set). So every
    HiGHS object of the project, PuLP's included (:func:`ems_core.mpc.milp.pulp_solver`),
    uses one thread, and assessment parallelism comes from processes.
    """
    import highspy

    try:
        from highspy.highs import HighsCallback

        h = highspy.Highs.__new__(highspy.Highs)
        super(highspy.Highs, h).__init__()  # the compiled _Highs object alone: no log yet
        super(highspy.Highs, h).setOptionValue("output_flag", False)
        h.callbacks = [HighsCallback(highspy.cb.HighsCallbackType(i), h)
                       for i in range(int(highspy.cb.HighsCallbackType.kCallbackMax) + 1)]
        h.enableCallbacks()
    except (AttributeError, ImportError, TypeError):
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    return h


class _Pattern:
    """Row/column structure of the model for a horizon ``h`` and a block map."""

    def __init__(self, h: int, block: tuple[int, ...], mode_rows: ModeRows | None = None):
        self.horizon_steps = h
        blk = np.asarray(block, dtype=np.int64)
        nb = int(blk[-1]) + 1
        self.nb = nb
        self.nz = 0 if mode_rows is None else int(mode_rows.z_block.size)
        self.mode_rows = mode_rows
        J = np.arange(h)
        o_ubp, o_ubm, o_soc, o_c, o_e, o_a = 0, h, 2 * h, 3 * h, 4 * h, 5 * h
        o_y = 6 * h - 1
        o_z = o_y + nb
        self.n_col = o_z + self.nz
        self.o = dict(ubp=o_ubp, ubm=o_ubm, soc=o_soc, c=o_c, e=o_e, a=o_a, y=o_y, z=o_z)
        rows, cols, kinds = [], [], []  # kinds: which coefficient goes in each entry
        r = 0

        def add(row, col, kind):
            rows.append(np.asarray(row)), cols.append(np.asarray(col)), kinds.append(np.full(np.size(row), kind))

        # soc dynamics, rows 0..h-1: s_{j+1} − s_j − Δρ_c u⁺ − Δ/ρ_d u⁻ = (s_0 if j = 0 else 0)
        add(r + J, o_soc + J, 0)  # +1
        add(r + J[1:], o_soc + J[1:] - 1, 1)  # −1
        add(r + J, o_ubp + J, 2)  # −Δρ_c
        add(r + J, o_ubm + J, 3)  # −Δ/ρ_d
        self.r_soc = r
        r += h
        # pm10 dynamics, rows h..2h-1: c_{j+1} − A⁰ c_j − gco y + g a_j = B⁰ (j ≥ 1); j = 0 folds c_0
        add(r + J, o_c + J, 0)  # +1
        add(r + J[1:], o_c + J[1:] - 1, 4)  # −A⁰_j
        add(r + J, o_y + blk, 5)  # −gco_j (j ≥ 1), −(gco_0 − g c_0) (j = 0)
        add(r + J[1:], o_a + J[1:] - 1, 6)  # +g
        self.r_pm10 = r
        r += h
        # product rows, 4 per j = 1..h-1
        K = J[1:]
        n = h - 1
        self.r_prod = r
        base = r + 4 * np.arange(n)
        # (i) a − c̄ y ≤ 0
        add(base, o_a + K - 1, 0), add(base, o_y + blk[K], 7)
        # (ii) a − c̲ y ≥ 0
        add(base + 1, o_a + K - 1, 0), add(base + 1, o_y + blk[K], 8)
        # (iii) a − c_j − c̲ y ≤ −c̲
        add(base + 2, o_a + K - 1, 0), add(base + 2, o_c + K - 1, 1), add(base + 2, o_y + blk[K], 8)
        # (iv) a − c_j − c̄ y ≥ −c̄
        add(base + 3, o_a + K - 1, 0), add(base + 3, o_c + K - 1, 1), add(base + 3, o_y + blk[K], 7)
        r += 4 * n
        # grid rows: e − Δu⁺ − Δu⁻ − Δ(u^v_high − u^v_low) y ≥ base load − b̃
        self.r_grid = r
        add(r + J, o_e + J, 0), add(r + J, o_ubp + J, 9), add(r + J, o_ubm + J, 9), add(r + J, o_y + blk, 10)
        r += h
        # switching and dwell rows (coefficients ±1: kinds 0 and 1)
        self.r_mode = r
        if mode_rows is not None and mode_rows.n_rows:
            mr = mode_rows
            add(r + mr.row, np.where(mr.is_z, o_z, o_y) + mr.col, np.where(mr.coef > 0, 0, 1))
            r += mr.n_rows
        self.n_row = r
        rows, cols, kinds = np.concatenate(rows), np.concatenate(cols), np.concatenate(kinds)
        # the step j each entry belongs to, for the per-step coefficients
        stepj = np.zeros_like(rows)
        for lo_r, size, per in ((self.r_soc, h, 1), (self.r_pm10, h, 1), (self.r_grid, h, 1)):
            m = (rows >= lo_r) & (rows < lo_r + size)
            stepj[m] = rows[m] - lo_r
        m = (rows >= self.r_prod) & (rows < self.r_prod + 4 * n)
        stepj[m] = (rows[m] - self.r_prod) // 4 + 1
        order = np.lexsort((rows, cols))  # column-major
        self.rows, self.cols, self.kinds, self.stepj = rows[order], cols[order], kinds[order], stepj[order]
        self.start = np.searchsorted(self.cols, np.arange(self.n_col + 1)).astype(np.int32)
        self.index = self.rows.astype(np.int32)
        self.block = blk

    def values(self, d: HorizonData) -> np.ndarray:
        j = self.stepj
        table = np.zeros((11, self.horizon_steps))
        table[0] = 1.0
        table[1] = -1.0
        table[2] = -d.stage.dt_h * d.stage.charge_efficiency
        table[3] = -d.stage.dt_h / d.stage.discharge_efficiency
        table[4] = -d.A0
        table[5] = -d.gco
        table[5, 0] = -(d.gco[0] - d.g * d.pm10_0_ugm3)
        table[6] = d.g
        table[7] = -d.pm10_hi[: self.horizon_steps]
        table[8] = -d.pm10_lo[: self.horizon_steps]
        table[9] = -d.stage.dt_h
        table[10] = -d.vent_extra_kwh
        return table[self.kinds, j]


@lru_cache(maxsize=32)
def _pattern(h: int, block: tuple[int, ...], mode_rows: ModeRows | None = None) -> _Pattern:
    return _Pattern(h, block, mode_rows)


class HighsSolver:
    """A highspy model kept between solves: ``solve(data) -> Plan``.

    ``presolve`` and the other HiGHS options are set once; ``warm_start``
    passes the previous plan shifted to the new start as a MIP start.
    """

    label = "highspy"

    def __init__(self, *, time_limit_s: float | None = 5.0, mip_gap: float | None = 1e-3, presolve: str = "on",
                 threads: int = 1, warm_start: bool = False, options: dict | None = None):
        import highspy

        self._hp = highspy
        self.solver = quiet_highs()
        self.solver.setOptionValue("threads", threads)
        self.solver.setOptionValue("presolve", presolve)
        self._presolve = presolve
        if time_limit_s is not None:
            self.solver.setOptionValue("time_limit", float(time_limit_s))
        self.time_limit_s = None if time_limit_s is None else float(time_limit_s)
        if mip_gap is not None:
            self.solver.setOptionValue("mip_rel_gap", float(mip_gap))
        for k, v in (options or {}).items():
            self.solver.setOptionValue(k, v)
        self.warm_start = warm_start
        self.retries = 0  # solves rerun after a numerical error (see solve)
        self._last: Plan | None = None

    def _set_time_limit(self, lp: bool) -> None:
        """HiGHS 1.16 measures an LP's time limit on the object's cumulative run clock, a MIP's from
        its own start (measured: after 3 s of MIPs an LP with time_limit=1 stops at once). So the LP
        limit is set past the clock, the MIP limit as is."""
        if self.time_limit_s is None:
            return
        self.solver.setOptionValue("time_limit", float(self.time_limit_s) + (self.solver.getRunTime() if lp else 0.0))

    def _model(self, d: HorizonData, relax: bool):
        hp = self._hp
        p = _pattern(d.h, tuple(int(b) for b in d.block), mode_rows(d) if d.mode_costs else None)
        h, nb, o = d.h, p.nb, p.o
        inf = hp.kHighsInf
        cost = np.zeros(p.n_col)
        cost[o["e"] : o["e"] + h] = d.price
        cost[o["c"] : o["c"] + h] = d.stage.pm10_price
        cost[o["ubp"] : o["ubp"] + h] = d.battery_penalty * d.stage.dt_h  # ε, plus the wear cost
        cost[o["ubm"] : o["ubm"] + h] = -d.battery_penalty * d.stage.dt_h
        lo = np.empty(p.n_col)
        up = np.empty(p.n_col)
        lo[o["ubp"] : o["ubp"] + h], up[o["ubp"] : o["ubp"] + h] = 0.0, d.stage.power_max_kw
        lo[o["ubm"] : o["ubm"] + h], up[o["ubm"] : o["ubm"] + h] = d.stage.power_min_kw, 0.0
        lo[o["soc"] : o["soc"] + h], up[o["soc"] : o["soc"] + h] = d.stage.soc_min_kwh, d.stage.soc_max_kwh
        lo[o["c"] : o["c"] + h], up[o["c"] : o["c"] + h] = d.pm10_lo[1:], d.pm10_hi[1:]
        lo[o["e"] : o["e"] + h] = 0.0
        # a finite bound (the most the station can draw) keeps dual simplex away from "excessive primal values"
        up[o["e"] : o["e"] + h] = d.base_load_kwh + d.vent_extra_kwh + d.stage.dt_h * d.stage.power_max_kw
        lo[o["a"] : o["a"] + h - 1] = np.minimum(0.0, d.pm10_lo[1:h])
        up[o["a"] : o["a"] + h - 1] = d.pm10_hi[1:h]
        lo[o["y"] :], up[o["y"] :] = 0.0, 1.0
        rlo = np.empty(p.n_row)
        rup = np.empty(p.n_row)
        rs = slice(p.r_soc, p.r_soc + h)
        rlo[rs] = rup[rs] = 0.0
        rlo[p.r_soc] = rup[p.r_soc] = d.soc0_kwh
        rp = slice(p.r_pm10, p.r_pm10 + h)
        rlo[rp] = rup[rp] = d.B0
        rlo[p.r_pm10] = rup[p.r_pm10] = d.A0[0] * d.pm10_0_ugm3 + d.B0[0]
        n = h - 1
        base = p.r_prod + 4 * np.arange(n)
        clo, chi = d.pm10_lo[1:h], d.pm10_hi[1:h]
        rlo[base], rup[base] = -inf, 0.0
        rlo[base + 1], rup[base + 1] = 0.0, inf
        rlo[base + 2], rup[base + 2] = -inf, -clo
        rlo[base + 3], rup[base + 3] = -chi, inf
        rg = slice(p.r_grid, p.r_grid + h)
        rlo[rg], rup[rg] = d.base_load_kwh - d.braking_kwh, inf
        if p.mode_rows is not None:  # switching and dwell
            cost[o["z"] : o["z"] + p.nz] = d.stage.switch_cost_eur
            lo[o["z"] : o["z"] + p.nz], up[o["z"] : o["z"] + p.nz] = 0.0, 1.0
            rm = slice(p.r_mode, p.n_row)
            rlo[rm], rup[rm] = p.mode_rows.bounds(d.prev_mode)  # ±inf for the one-sided rows
            lo[o["y"] : o["y"] + d.held_blocks] = up[o["y"] : o["y"] + d.held_blocks] = d.prev_mode

        lp = hp.HighsLp()
        lp.num_col_, lp.num_row_ = p.n_col, p.n_row
        lp.col_cost_, lp.col_lower_, lp.col_upper_ = cost, lo, up
        lp.row_lower_, lp.row_upper_ = rlo, rup
        lp.a_matrix_.format_ = hp.MatrixFormat.kColwise
        lp.a_matrix_.start_ = p.start
        lp.a_matrix_.index_ = p.index
        lp.a_matrix_.value_ = p.values(d)
        if not relax:
            integ = ([hp.HighsVarType.kContinuous] * o["y"] + [hp.HighsVarType.kInteger] * nb
                     + [hp.HighsVarType.kContinuous] * p.nz)
            lp.integrality_ = integ
        return lp, p

    def solve(self, d: HorizonData, *, relax: bool = False) -> Plan:
        hp = self._hp
        t_build = time.perf_counter()
        lp, p = self._model(d, relax)
        self.solver.passModel(lp)
        if self.warm_start and not relax and self._last is not None and self._last.ok:
            self._set_start(d, p)
        build = time.perf_counter() - t_build
        t0 = time.perf_counter()
        self._set_time_limit(lp=relax)
        run_status = self.solver.run()
        ms = self.solver.getModelStatus()
        if run_status == hp.HighsStatus.kError or ms in (hp.HighsModelStatus.kNotset, hp.HighsModelStatus.kSolveError):
            # Numerical trouble (seen: "dual simplex detected excessive primal values" on the
            # full-day LP relaxation after presolve): retry once with presolve toggled.
            self.retries += 1
            old = self._presolve
            self.solver.setOptionValue("presolve", "off" if old != "off" else "on")
            self.solver.passModel(lp)
            self.solver.run()
            self.solver.setOptionValue("presolve", old)
            ms = self.solver.getModelStatus()
        elapsed = time.perf_counter() - t0
        info = self.solver.getInfo()
        has_sol = info.primal_solution_status == 2  # kSolutionStatusFeasible
        if ms == hp.HighsModelStatus.kOptimal:
            status = OPTIMAL
        elif has_sol and ms in (hp.HighsModelStatus.kTimeLimit, hp.HighsModelStatus.kIterationLimit,
                                hp.HighsModelStatus.kSolutionLimit, hp.HighsModelStatus.kInterrupt):
            status = FEASIBLE
        else:
            self._last = None
            return failed_plan(self.label, d.t0, d.h, elapsed, build, relax)
        x = np.asarray(self.solver.getSolution().col_value)
        o, h = p.o, d.h
        gap = float(info.mip_gap) if not relax else 0.0
        bound = float(info.mip_dual_bound) if not relax else float(info.objective_function_value)
        plan = plan_from_values(
            d, status, self.label, x[o["ubp"] : o["ubp"] + h], x[o["ubm"] : o["ubm"] + h], x[o["soc"] : o["soc"] + h],
            x[o["c"] : o["c"] + h], x[o["a"] : o["a"] + h - 1], x[o["e"] : o["e"] + h], x[o["y"] :], elapsed, build,
            mip_gap=gap, dual_bound=bound, relaxed=relax,
        )
        self._last = plan
        return plan

    def solve_enumerate(self, d: HorizonData) -> Plan:
        """Exact for the block problem: one LP per ventilation schedule, hot-started, the best kept.

        With ``y`` fixed to a 0/1 vector the McCormick rows pin ``a = y c``, so
        each LP is the deterministic problem for that schedule; ``2^n_blocks``
        of them, visited in Gray-code order so that consecutive LPs differ in
        one bound and the dual simplex restarts from the previous basis. Gap 0
        (up to the LP tolerances); worth it while ``n_blocks ≤ 4`` or so.
        """
        hp = self._hp
        t_build = time.perf_counter()
        lp, p = self._model(d, relax=True)
        self.solver.passModel(lp)
        build = time.perf_counter() - t_build
        t0 = time.perf_counter()
        nb = p.nb
        idx = np.arange(p.o["y"], p.o["y"] + nb, dtype=np.int32)
        held = d.held_blocks  # blocks whose binary the dwell carried in fixes: other schedules are skipped
        y = np.zeros(nb)
        best_obj, best_x = np.inf, None
        limit = self.time_limit_s if self.time_limit_s is not None else np.inf
        self._set_time_limit(lp=True)
        timed_out = False
        for k in range(2**nb):
            if k:
                bit = (k & -k).bit_length() - 1  # Gray code: flip one binary
                y[bit] = 1.0 - y[bit]
            if held and np.any(y[:held] != d.prev_mode):
                continue
            self.solver.changeColsBounds(nb, idx, y, y)
            self.solver.run()
            if self.solver.getModelStatus() == hp.HighsModelStatus.kOptimal:
                obj = self.solver.getInfo().objective_function_value
                if obj < best_obj:
                    best_obj, best_x = obj, np.array(self.solver.getSolution().col_value)
            if time.perf_counter() - t0 > limit and k < 2**nb - 1:
                timed_out = True
                break
        elapsed = time.perf_counter() - t0
        if best_x is None:
            return failed_plan(self.label, d.t0, d.h, elapsed, build)
        o, h, x = p.o, d.h, best_x
        return plan_from_values(
            d, FEASIBLE if timed_out else OPTIMAL, self.label + "-enum", x[o["ubp"] : o["ubp"] + h],
            x[o["ubm"] : o["ubm"] + h], x[o["soc"] : o["soc"] + h], x[o["c"] : o["c"] + h], x[o["a"] : o["a"] + h - 1],
            x[o["e"] : o["e"] + h], x[o["y"] :], elapsed, build, mip_gap=float("nan") if timed_out else 0.0,
            dual_bound=float("nan") if timed_out else best_obj,
        )

    def _set_start(self, d: HorizonData, p: _Pattern) -> None:
        """MIP start: the previous plan's ventilation shifted to the new t0, completed by HiGHS."""
        last = self._last
        k = d.t0 - last.t0
        if k < 0 or k >= last.mode.size:
            return
        modes = np.concatenate([last.mode[k:], np.full(max(0, d.h - (last.mode.size - k)), last.mode[-1])])[: d.h]
        yb = np.zeros(p.nb)
        for b in range(p.nb):
            yb[b] = float(np.round(modes[p.block == b].mean()))
        idx = np.arange(p.o["y"], p.o["y"] + p.nb, dtype=np.int32)
        # a sparse start: only the binaries; HiGHS fixes them and solves the LP for the rest
        self.solver.setSolution(int(p.nb), idx, yb)
