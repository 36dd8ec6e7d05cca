"""The ventilation alone, with a price on each mode: a lower bound on a PM10 grid, and a schedule.

Solves ``min Σ_t λ c_{t+1} + k_t(m_t)`` over the mode schedules by a DP on per-step PM10 grids;
its value functions are concave, so the interpolated recursion is a valid lower bound whatever
the grid. The argument: docs/foresight.md, "The priced ventilation".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ems_core import dynamics
from ems_core._jit import jit
from ems_core.dynamics import StageData
from ems_core.policies import DECISION_TIE_RTOL, first_within_tolerance
from ems_core.station import Station

#: Relative widening of each step's PM10 envelope: c' = A c + B from a grid point is
#: inside the next envelope in exact arithmetic and a few ulps (1e-16 relative) off in
#: float64; 1e-9 keeps it inside with a wide margin at no cost (the grid moves by
#: ~1e-7 µg/m³).
ENVELOPE_PAD = 1e-9


@jit
def _grid_step(A, B, lam, cost_low, cost_high, lo, hi, W, t):
    """Ŵ_t on the grid of step t from Ŵ_{t+1}; c' = A c_j + B lies affinely in j on the next grid, so no branch."""
    n = W.shape[1]
    top = n - 1.0
    h0 = (hi[t] - lo[t]) / (n - 1)
    h1 = (hi[t + 1] - lo[t + 1]) / (n - 1)
    inv1 = 1.0 / h1 if h1 > 0.0 else 0.0
    l1 = lo[t + 1]
    nxt = W[t + 1]
    cur = W[t]
    c_lo0 = A[t, 0] * lo[t] + B[t, 0]  # c' of the grid's first point, low mode
    c_lo1 = A[t, 1] * lo[t] + B[t, 1]
    al0 = (c_lo0 - l1) * inv1  # its position on the next grid; + be * j for point j
    al1 = (c_lo1 - l1) * inv1
    be0 = A[t, 0] * h0 * inv1
    be1 = A[t, 1] * h0 * inv1
    g0 = lam * c_lo0 + cost_low[t]  # stage cost at point 0; + d * j for point j
    g1 = lam * c_lo1 + cost_high[t]
    d0 = lam * A[t, 0] * h0
    d1 = lam * A[t, 1] * h0
    for j in range(n):
        p0 = min(max(al0 + be0 * j, 0.0), top)
        q0 = min(int(p0), n - 2)
        v0 = g0 + d0 * j + nxt[q0] + (p0 - q0) * (nxt[q0 + 1] - nxt[q0])
        p1 = min(max(al1 + be1 * j, 0.0), top)
        q1 = min(int(p1), n - 2)
        v1 = g1 + d1 * j + nxt[q1] + (p1 - q1) * (nxt[q1 + 1] - nxt[q1])
        cur[j] = min(v0, v1)


@jit
def _bound_at(W, lo, hi, c0):
    """Ŵ_0(c0), interpolated on the grid of step 0 (which holds c0)."""
    n = W.shape[1]
    h = (hi[0] - lo[0]) / (n - 1)
    pos = (c0 - lo[0]) / h if h > 0.0 else 0.0
    pos = min(max(pos, 0.0), n - 1.0)
    q = min(int(pos), n - 2)
    phi = pos - q
    return W[0, q] + phi * (W[0, q + 1] - W[0, q])


@jit
def _grid_forward(A, B, lam, cost_low, cost_high, lo, hi, W, modes, c0, tie_rtol):
    """The forward schedule from the true c0 into ``modes``: each step's best mode on Ŵ_{t+1}, high on ties."""
    T = A.shape[0]
    n = W.shape[1]
    c = c0
    vm = np.empty(2)
    for t in range(T):
        h1 = (hi[t + 1] - lo[t + 1]) / (n - 1)
        inv1 = 1.0 / h1 if h1 > 0.0 else 0.0
        for m in range(2):
            c1 = A[t, m] * c + B[t, m]
            pos = (c1 - lo[t + 1]) * inv1
            pos = min(max(pos, 0.0), n - 1.0)
            q = min(int(pos), n - 2)
            phi = pos - q
            k = cost_high[t] if m == 1 else cost_low[t]
            vm[1 - m] = lam * c1 + k + W[t + 1, q] + phi * (W[t + 1, q + 1] - W[t + 1, q])
        bm = 0 if first_within_tolerance(vm, tie_rtol) == 1 else 1  # high first (vm[0]): it wins ties (DECISION_TIE_RTOL)
        modes[t] = bm
        c = A[t, bm] * c + B[t, bm]


@jit
def _ventilation_dp(A, B, lam, cost_low, cost_high, lo, hi, W, modes, c0, tie_rtol):
    """Ŵ (T+1, n) on the per-step grids [lo_t, hi_t] and the forward schedule into ``modes``; returns Ŵ_0(c0)."""
    T = A.shape[0]
    for j in range(W.shape[1]):
        W[T, j] = 0.0
    for t in range(T - 1, -1, -1):
        _grid_step(A, B, lam, cost_low, cost_high, lo, hi, W, t)
    bound = _bound_at(W, lo, hi, c0)
    _grid_forward(A, B, lam, cost_low, cost_high, lo, hi, W, modes, c0, tie_rtol)
    return bound


@jit
def _pm10_cost(A, B, lam, modes, c0):
    """λ Σ_{t=1}^{T} c_t of a schedule (the simulator's recursion)."""
    c = c0
    total = 0.0
    for t in range(modes.size):
        m = modes[t]
        c = A[t, m] * c + B[t, m]
        total += c
    return lam * total


@dataclass(frozen=True)
class VentilationDay:
    """The priced ventilation problem's lower bound and forward schedule."""

    mode: np.ndarray  # (T,) the forward schedule (0 low, 1 high)
    lower_bound_eur: float  # Ŵ_0(c_0) ≤ min over schedules of Σ λ c_{t+1} + k_t(m_t)
    cost_eur: float  # Σ λ c_{t+1} + k_t(m_t) of ``mode`` (≥ the true minimum)


class VentilationGrid:
    """The per-step PM10 grids of one station and initial PM10, and the solver on them.

    Parameters
    ----------
    problem : Station or StageData
        The station (its PM10 map, λ and c_0).
    n_points : int
        Grid points a step (≥ 2); the bound tightens as it grows.
    pm10_0_ugm3 : float, optional
        c_0 (µg/m³); the station's by default.
    """

    def __init__(self, problem: Station | StageData, n_points: int, *, pm10_0_ugm3: float | None = None):
        if int(n_points) != n_points or n_points < 2:
            raise ValueError(f"n_points must be an integer ≥ 2, got {n_points!r}")
        stage = dynamics.as_stage_data(problem)
        A, B = stage.pm10_a, stage.pm10_b
        if np.any(A <= 0.0) or np.any(A >= 1.0):
            raise ValueError("the PM10 map needs 0 < A < 1 (concave value functions): reduce the time step")
        self.T = stage.n_steps
        self.A, self.B = np.ascontiguousarray(A), np.ascontiguousarray(B)
        self.lam = float(stage.pm10_price)
        self.c0 = float(stage.pm10_0_ugm3 if pm10_0_ugm3 is None else pm10_0_ugm3)
        lo, hi = np.empty(self.T + 1), np.empty(self.T + 1)
        dynamics.pm10_reachable_steps(self.A, self.B, 0, self.c0, self.c0, lo, hi)  # the envelope from c_0
        pad = ENVELOPE_PAD * np.maximum(1.0, np.abs(hi))
        self.lo, self.hi = lo - pad, hi + pad
        self.n_points = int(n_points)
        self._W = np.empty((self.T + 1, self.n_points))

    def solve(self, cost_low_eur, cost_high_eur) -> VentilationDay:
        """The lower bound and the forward schedule for the mode costs k_t(0), k_t(1) (€ a step, shape (T,))."""
        k0 = np.ascontiguousarray(cost_low_eur, dtype=float)
        k1 = np.ascontiguousarray(cost_high_eur, dtype=float)
        if k0.shape != (self.T,) or k1.shape != (self.T,) or not (np.all(np.isfinite(k0)) and np.all(np.isfinite(k1))):
            raise ValueError(f"mode costs must be two arrays of {self.T} finite values")
        modes = np.empty(self.T, dtype=np.int64)
        bound = _ventilation_dp(self.A, self.B, self.lam, k0, k1, self.lo, self.hi, self._W, modes, self.c0,
                                DECISION_TIE_RTOL)
        cost = _pm10_cost(self.A, self.B, self.lam, modes, self.c0) + float(np.where(modes == 1, k1, k0).sum())
        return VentilationDay(modes, float(bound), float(cost))

    def pm10_cost(self, mode) -> float:
        """λ Σ_{t=1}^{T} c_t (€) of a schedule, 0 (low) or 1 (high) a step, shape (T,)."""
        m = np.ascontiguousarray(mode, dtype=np.int64)
        return float(_pm10_cost(self.A, self.B, self.lam, m, self.c0))


def solve_ventilation(problem: Station | StageData, cost_low_eur, cost_high_eur, *, n_points: int = 128,
                      pm10_0_ugm3: float | None = None) -> VentilationDay:
    """The priced ventilation problem: a lower bound and a schedule, for mode costs k_t(m) (€, shape (T,)).

    ``n_points`` and ``pm10_0_ugm3`` are :class:`VentilationGrid`'s.
    """
    return VentilationGrid(problem, n_points, pm10_0_ugm3=pm10_0_ugm3).solve(cost_low_eur, cost_high_eur)


def schedule_pm10_cost(problem: Station | StageData, mode, *, pm10_0_ugm3: float | None = None) -> float:
    """λ Σ_{t=1}^{T} c_t (€) of a ventilation schedule (0 low, 1 high, shape (T,)): the discomfort part of Σ L_t."""
    stage = dynamics.as_stage_data(problem)
    c0 = stage.pm10_0_ugm3 if pm10_0_ugm3 is None else pm10_0_ugm3
    m = np.ascontiguousarray(mode, dtype=np.int64)
    if m.shape != (stage.n_steps,) or not np.all((m == 0) | (m == 1)):
        raise ValueError(f"a schedule is {stage.n_steps} modes of 0 or 1")
    return float(_pm10_cost(np.ascontiguousarray(stage.pm10_a), np.ascontiguousarray(stage.pm10_b),
                            stage.pm10_price, m, float(c0)))
