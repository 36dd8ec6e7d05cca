"""The battery chain of ems_core.mpc.battery in plain NumPy: the slow oracle of its kernels.

The same problem and the same tie rules, computed another way: value functions as
(breakpoints, values) arrays, the infimal convolution by one argsort of all slopes, and the
forward step by evaluating φ = f_j + V_{j+1}(s + ·) at every breakpoint it has (a convex
piecewise-linear function is minimal at one of them).
"""

from __future__ import annotations

import numpy as np

from ems_core.dynamics import BatteryParams
from ems_core.mpc.battery import BatteryPlan, tie_code
from ems_core.mpc.milp import THROUGHPUT_PENALTY_EUR_PER_KWH


def _f(x, p, L, rc, rd, eps):
    """f_j(x) = p (L + g(x))^+ + ε |g(x)|."""
    g = np.where(x >= 0, x / rc, rd * x)
    return p * np.maximum(L + g, 0.0) + eps * np.abs(g)


def _infimal_convolution(zx, zv, fx, fv, smin, smax):
    """V_j from V_{j+1} (breakpoints zx, values zv) and f_j (fx, fv): merge by one argsort, cut to the window."""
    wx, wv = -fx[::-1], fv[::-1]  # F(w) = f(-w)
    lens = np.concatenate([np.diff(zx), np.diff(wx)])
    slopes = np.concatenate([np.diff(zv) / np.where(np.diff(zx) > 0, np.diff(zx), 1.0),
                             np.diff(wv) / np.where(np.diff(wx) > 0, np.diff(wx), 1.0)])
    keep = lens > 0
    lens, slopes = lens[keep], slopes[keep]
    order = np.argsort(slopes, kind="stable")
    x = np.concatenate([[zx[0] + wx[0]], zx[0] + wx[0] + np.cumsum(lens[order])])
    v = np.concatenate([[zv[0] + wv[0]], zv[0] + wv[0] + np.cumsum(lens[order] * slopes[order])])
    inner = (x > smin) & (x < smax)
    nx = np.concatenate([[smin], x[inner], [smax]])
    return nx, np.interp(nx, x, v)


def solve_battery_reference(price_eur_per_kwh, net_load_kwh, soc0_kwh: float, battery: BatteryParams, *,
                            throughput_penalty_eur_per_kwh: float = THROUGHPUT_PENALTY_EUR_PER_KWH,
                            tie_break: str = "nearest-idle", tie_tol_eur: float = 1e-12) -> BatteryPlan:
    """What :func:`ems_core.mpc.battery.solve_battery` returns, in NumPy; minimizers are the candidates
    within ``tie_tol_eur`` of the minimum."""
    tie = tie_code(tie_break)
    b = battery
    eps = float(throughput_penalty_eur_per_kwh)
    p = np.asarray(price_eur_per_kwh, dtype=float)
    L = np.asarray(net_load_kwh, dtype=float)
    rc, rd, smin, smax, dt = b.charge_efficiency, b.discharge_efficiency, b.soc_min_kwh, b.soc_max_kwh, b.dt_h
    s0 = min(max(float(soc0_kwh), smin), smax)
    h = p.size
    xlo, xhi = dt * b.power_min_kw / rd, dt * rc * b.power_max_kw

    def f_points(j):
        xs = -L[j] * rc if L[j] <= 0 else -L[j] / rd
        pts = np.unique(np.clip(np.array([xlo, 0.0, xs, xhi]), xlo, xhi))
        return pts, _f(pts, p[j], L[j], rc, rd, eps)

    V = [None] * (h + 1)
    V[h] = (np.array([smin, smax]), np.zeros(2))
    for j in range(h - 1, -1, -1):
        V[j] = _infimal_convolution(*V[j + 1], *f_points(j), smin, smax)
    value = float(np.interp(s0, *V[0]))

    x_out, soc = np.empty(h), np.empty(h + 1)
    s = s0
    soc[0] = s
    for j in range(h):
        xa, xb = max(xlo, smin - s), min(xhi, smax - s)
        zx, zv = V[j + 1]
        fx, _ = f_points(j)
        cand = np.concatenate([[xa, xb, 0.0], fx, zx - s])
        cand = np.unique(cand[(cand >= xa) & (cand <= xb)])
        phi = _f(cand, p[j], L[j], rc, rd, eps) + np.interp(s + cand, zx, zv)
        near = cand[phi <= phi.min() + tie_tol_eur]
        x = (near.min(), min(max(0.0, near.min()), near.max()), near.max())[tie]
        s_new = min(max(s + x, smin), smax)
        x_out[j] = s_new - s
        s = s_new
        soc[j + 1] = s
    g = np.where(x_out >= 0, x_out / rc, rd * x_out)
    u = np.clip(g / dt, b.power_min_kw, b.power_max_kw)
    e = np.maximum(L + dt * u, 0.0)
    money = float(np.dot(p, e))
    return BatteryPlan(u, soc, e, money, money + eps * float(np.sum(dt * np.abs(u))), value)
