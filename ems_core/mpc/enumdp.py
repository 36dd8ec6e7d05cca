"""The block problem of the MPC solved exactly without a MILP solver: solver ``"enum-dp"``.

With the ventilation held over ``n_blocks`` blocks (:func:`ems_core.mpc.milp.block_map`),
the deterministic problem of :mod:`ems_core.mpc.milp` has ``2^n_blocks``
ventilation schedules. For each one:

* the PM10 trajectory is fixed (the battery does not enter it):
  ``c_{j+1} = A⁰_j c_j + B⁰_j + y_j (g c^o − g c_j)``, so ``λ Σ_j c_{j+1}`` is a
  number computed in closed form;
* the net load ``L_j = Δ(d + u^v(y_j)) − b̃`` is fixed, and what is left is the
  battery problem of :mod:`ems_core.mpc.battery`, solved exactly by its
  convex piecewise-linear dynamic programming (backward pass only: its
  value ``V_0(s_0)`` is the schedule's optimal energy cost, tie-break
  included).

**Switching cost, dwell, wear** (:mod:`ems_core.mpc.milp`, station fields): a
schedule's switches and its dwell feasibility depend on its code alone
(:func:`_code_costs`): the switches sit at block boundaries (and into step 0
when the previous mode is known); the dwell holds iff consecutive switches
are at least ``d`` steps apart, the first at least ``held_steps`` from ``t0``
(a switch at ``t`` keeps the mode on ``t..t+d−1``: the MILP's min-up/min-down
rows). An infeasible schedule is skipped, a feasible one adds
``σ × switches``. The wear cost ``w`` per kWh of ``Δ |u^b|`` has the form of
the tie-break, so the battery DP runs with ``ε + w`` in its place.

The schedule of least ``V_0(s_0) + λ Σ c`` (+ its switching cost) wins (the first in binary order on an
exact tie); the forward pass is run for it alone. This is the MILP's optimum:
the MILP's objective (with the tie-break ε) is minimized exactly over every
binary point, and for a fixed binary point the McCormick rows pin
``a = y c``, leaving the LP that the battery DP solves exactly
(:mod:`ems_core.mpc.battery`). So gap 0 up to floating-point rounding, no
time limit and no failure on valid input: the work is ``2^n_blocks`` backward
passes of ``O(h · n)`` each, fixed in advance. Past
:data:`ENUM_DP_MAX_BLOCKS` blocks the controller hands the problem to the
HiGHS MILP instead (:func:`ems_core.mpc.controller.make_solver`), with that
solver's time limit and fallback.
"""

from __future__ import annotations

import time

import numpy as np

from ems_core._jit import jit
from ems_core.dynamics import SOC_ROUNDING_TOL_KWH
from ems_core.mpc.battery import _backward, _controls, _forward, _value_at, _Workspace, tie_code
from ems_core.mpc.milp import OPTIMAL, HorizonData, Plan, operating_costs
from ems_core.policies import DECISION_TIE_RTOL, first_within_tolerance

#: Most ventilation blocks enumerated (2^12 = 4096 backward passes); past it the controller
#: solves the MILP.
ENUM_DP_MAX_BLOCKS = 12

LABEL = "enum-dp"

#: ``code_cost`` of :func:`_enumerate` when switching is free and unconstrained.
_NO_CODE_COST = np.empty(0)


@jit
def _code_costs(starts, prev, held, dwell, sigma, out):
    """σ × switches of each schedule code into out (2^n_blocks,), inf where the dwell is broken.

    ``starts[k]``: first step of block k; ``prev``: the mode before step 0 (−1: none);
    switches must be ≥ ``dwell`` steps apart, the first one at step ≥ ``held``.
    """
    nb = starts.size
    for code in range(out.size):
        n = 0
        last = held - dwell  # a virtual switch this far back: the dwell carried in
        ok = True
        for k in range(nb):
            bit = (code >> k) & 1
            if k == 0:
                switch = prev >= 0 and bit != prev
            else:
                switch = bit != ((code >> (k - 1)) & 1)
            if switch:
                if starts[k] - last < dwell:
                    ok = False
                    break
                last = starts[k]
                n += 1
        out[code] = sigma * n if ok else np.inf


@jit
def _enumerate(price, base, vent_extra, braking, A0, B0, gco, g, c0, block, n_blocks, lam, xlo, xhi, smin, smax,
               rc, rd, eps, dt, pmin, pmax, s0, tie, off, lens, slopes, cnt, val, bx, bs, tl, ts, net, totals,
               pm10_out, x_out, soc_out, u_out, e_out, code_cost, tie_rtol):
    """Every schedule's optimum into totals (2^n_blocks,); the best one's trajectories into the outputs.

    ``code_cost`` is empty (no switching cost nor dwell) or each schedule's switching cost
    (:func:`_code_costs`, inf: skipped). Returns the best schedule's code (bit k = mode of
    block k) and its Σ L (money + λ Σ c, no ε, no switching cost). Ties between schedules
    (:data:`ems_core.policies.DECISION_TIE_RTOL`, ``tie_rtol``): the first schedule, in the
    order of their codes, within ``tie_rtol`` of the best total.
    """
    h = price.size
    costed = code_cost.size > 0
    for code in range(1 << n_blocks):
        if costed and code_cost[code] == np.inf:
            totals[code] = np.inf
            continue
        c = c0
        csum = 0.0
        for j in range(h):
            y = (code >> block[j]) & 1
            c = A0[j] * c + B0[j] + y * (gco[j] - g * c)
            csum += c
            net[j] = base[j] + vent_extra * y - braking[j]
        _backward(price, net, xlo, xhi, smin, smax, rc, rd, eps, off, lens, slopes, cnt, val, bx, bs, tl, ts)
        v = _value_at(s0, smin, off[0], cnt[0], lens, slopes, val[0]) + lam * csum
        if costed:
            v += code_cost[code]
        totals[code] = v
    best = first_within_tolerance(totals, tie_rtol)
    if best < 0:  # every schedule was skipped: the caller's data admits none
        best = 0
    c = c0
    pm10_out[0] = c
    for j in range(h):
        y = (best >> block[j]) & 1
        c = A0[j] * c + B0[j] + y * (gco[j] - g * c)
        pm10_out[j + 1] = c
        net[j] = base[j] + vent_extra * y - braking[j]
    _backward(price, net, xlo, xhi, smin, smax, rc, rd, eps, off, lens, slopes, cnt, val, bx, bs, tl, ts)
    _forward(price, net, xlo, xhi, smin, smax, rc, rd, eps, s0, off, lens, slopes, cnt, bx, bs, tie, x_out, soc_out)
    money, _ = _controls(x_out, price, net, dt, rc, rd, pmin, pmax, eps, u_out, e_out)
    csum = 0.0
    for j in range(h):
        csum += pm10_out[j + 1]
    return best, money + lam * csum


class EnumDpSolver:
    """``solve(data) -> Plan``: the exact block problem (module doc). It cannot time out; the work
    arrays are kept between solves of the same horizon. ``tie_break``: which optimal battery plan
    (:data:`ems_core.mpc.battery.TIE_BREAKS`)."""

    label = LABEL

    def __init__(self, tie_break: str = "nearest-idle"):
        self.tie_break = tie_break
        self._tie = tie_code(tie_break)
        self._ws: dict[int, _Workspace] = {}
        self.last_totals: np.ndarray | None = None  # each schedule's optimum (with ε), of the last solve

    def solve(self, d: HorizonData) -> Plan:
        t_build = time.perf_counter()
        h, nb = d.h, d.n_blocks
        if nb > ENUM_DP_MAX_BLOCKS:
            raise ValueError(f"{nb} ventilation blocks: enum-dp enumerates at most {ENUM_DP_MAX_BLOCKS}")
        if d.price.min() < 0:
            raise ValueError("prices must be non-negative (the battery DP needs a convex step cost)")
        s0 = d.soc0_kwh
        if not d.soc_min_kwh - SOC_ROUNDING_TOL_KWH <= s0 <= d.soc_max_kwh + SOC_ROUNDING_TOL_KWH:
            raise ValueError(f"soc0_kwh = {s0} outside [{d.soc_min_kwh}, {d.soc_max_kwh}]")
        if not (d.power_min_kw <= 0.0 <= d.power_max_kw and 0 < d.rho_c <= 1 and 0 < d.rho_d <= 1):
            raise ValueError("need power_min ≤ 0 ≤ power_max and efficiencies in (0, 1]")
        ws = self._ws.get(h)
        if ws is None:
            ws = self._ws[h] = _Workspace(h)
        totals = np.empty(1 << nb)
        net, x = np.empty(h), np.empty(h)
        c, soc = np.empty(h + 1), np.empty(h + 1)
        u, e = np.empty(h), np.empty(h)
        dt = d.dt_h
        code_cost = np.empty(1 << nb) if d.mode_costs else _NO_CODE_COST
        build = time.perf_counter() - t_build
        t0 = time.perf_counter()
        if d.mode_costs:
            starts = np.searchsorted(d.block, np.arange(nb))
            _code_costs(starts, d.prev_mode, d.held_steps, d.min_dwell_steps, d.switch_cost_eur, code_cost)
        best, objective = _enumerate(
            d.price, d.base_load_kwh, d.vent_extra_kwh, d.braking_kwh, d.A0, d.B0, d.gco, d.g, d.pm10_0_ugm3,
            d.block, nb, d.lam, dt * d.power_min_kw / d.rho_d, dt * d.rho_c * d.power_max_kw, d.soc_min_kwh,
            d.soc_max_kwh, d.rho_c, d.rho_d, d.battery_penalty, dt, d.power_min_kw, d.power_max_kw,
            min(max(s0, d.soc_min_kwh), d.soc_max_kwh), self._tie, ws.off, ws.lens, ws.slopes, ws.cnt, ws.val, ws.bx, ws.bs,
            ws.tl, ws.ts, net, totals, c, x, soc, u, e, code_cost, DECISION_TIE_RTOL,
        )
        elapsed = time.perf_counter() - t0
        self.last_totals = totals
        mode = (best >> d.block) & 1
        switch_eur, wear_eur = operating_costs(d, mode, dt * float(np.sum(np.abs(u))))
        if d.mode_costs or d.wear_cost_eur_per_kwh:
            objective += switch_eur + wear_eur
        return Plan(OPTIMAL, LABEL, d.t0, float(objective), u, np.maximum(u, 0.0), np.minimum(u, 0.0), mode, soc, c,
                    mode * c[:-1], e, elapsed, build, 0.0, switch_eur, wear_eur)


def solve_enum_dp(d: HorizonData, *, tie_break: str = "nearest-idle") -> Plan:
    """One-off exact solve of the block problem (:class:`EnumDpSolver`)."""
    return EnumDpSolver(tie_break).solve(d)
