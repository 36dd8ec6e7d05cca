"""Slow pure-NumPy Bellman references: the oracles of the jitted kernels (tests only).

Straight from eq. (Bellman): for every state, every control, every atom,
interpolate V_{t+1} at the next state. No factorization, no shift trick:
SoC feasibility is checked on the physical s', to within
:data:`ems_core.dynamics.SOC_ROUNDING_TOL_KWH`. The kernels use exact index arithmetic
instead: the two agree whenever no s' lies that close to a bound without being on it.
With operating costs, every control pays its wear, and with the mode in the
state (k = m·d + r: last mode m, r steps still imposed) every state tries
every mode the dwell allows, pays the switching cost and moves to its next
mode state, as the rules say, not as the kernels factor them.
"""

from __future__ import annotations

import numpy as np

from ems_core.dynamics import SOC_ROUNDING_TOL_KWH, StageData
from ems_core.sdp.grids import Grids, interpolate


def _interp1(grid: np.ndarray, x: float) -> tuple[int, float]:
    x = min(max(x, grid[0]), grid[-1])
    q = int(np.clip(np.searchsorted(grid, x, side="right") - 1, 0, grid.size - 2))
    return q, (x - grid[q]) / (grid[q + 1] - grid[q])


def interp(grids: Grids, V: np.ndarray, s: float, c: float, w: float | None = None) -> float:
    """Multilinear interpolation of V (n_w, n_c, n_s) at one point, clamped."""
    qs, ts = _interp1(grids.soc_kwh, s)
    qc, tc = _interp1(grids.pm10_ugm3, c)
    if V.shape[0] == 1:
        ql, tl, V = 0, 0.0, np.concatenate([V, V])
    else:
        ql, tl = _interp1(grids.w_kwh, w)
    out = 0.0
    for dl, fl in ((0, 1 - tl), (1, tl)):
        for dc, fc in ((0, 1 - tc), (1, tc)):
            for ds, fs in ((0, 1 - ts), (1, ts)):
                out += fl * fc * fs * V[ql + dl, qc + dc, qs + ds]
    return out


def q_value(data: StageData, grids: Grids, Vnext: np.ndarray, t: int, s: float, c: float, u: float, m: int,
            atoms: np.ndarray, probs: np.ndarray) -> float:
    """Σ_k π_k [L_t(x, u, a_k) + V_{t+1}(f_t(x, u, a_k) [, a_k])], or inf if s' leaves the bounds."""
    s1 = s + float(data.soc_increment_kwh(u))
    if s1 < data.soc_min_kwh - SOC_ROUNDING_TOL_KWH or s1 > data.soc_max_kwh + SOC_ROUNDING_TOL_KWH:
        return np.inf
    c1 = data.pm10_a[t, m] * c + data.pm10_b[t, m]
    x = data.load_kwh[t, m] + data.dt_h * u
    atoms, probs = np.asarray(atoms, float), np.asarray(probs, float)
    money = data.price_eur_per_kwh[t] * np.maximum(x - atoms, 0.0)
    if Vnext.shape[0] == 1:  # V_{t+1} does not depend on w: one interpolation
        ev = interp(grids, Vnext, s1, c1)
    else:  # one trilinear interpolation per atom (vectorized over atoms)
        ev = interpolate(grids, Vnext, np.full(atoms.size, s1), np.full(atoms.size, c1), atoms)
    wear = data.wear_cost_eur_per_kwh * data.dt_h * abs(u)
    return float(np.sum(probs * (money + data.pm10_price * c1 + ev))) + wear


def mode_moves(d: int, k: int | None) -> list[tuple[int, int, bool]]:
    """(mode chosen, next mode state, switched) for every choice the dwell allows from mode state k.

    k = m·d + r: last mode m, still imposed for r more steps (this one included);
    None: the day's start, with no previous mode (no switch, the first mode counts as held).
    """
    if k is None:
        return [(m, m * d, False) for m in (0, 1)]
    p, r = divmod(k, d)
    if r > 0:  # imposed: keep it, one step fewer to go
        return [(p, p * d + r - 1, False)]
    return [(p, p * d, False), (1 - p, (1 - p) * d + d - 1, True)]


def reference_values(data: StageData, grids: Grids, law, kind: str, n_atoms: int | None = None) -> np.ndarray:
    """V_t for t = 0..T, layout (T+1, n_w, n_c, n_s) (with the mode state: (T+1, 2d, n_w, n_c, n_s)), by the textbook loop."""
    if data.mode_in_state:
        return _reference_values_modes(data, grids, law, kind, n_atoms)
    T = data.n_steps
    g = grids if kind == "sdpa" else grids.without_w()
    nw, nc, ns = g.shape
    V = np.zeros((T + 1, nw, nc, ns))
    for t in range(T - 1, -1, -1):
        if kind == "sdpa":
            cond = law.conditional(t + 1, g.w_kwh, n_atoms)
            rows = [(np.asarray(cond.atoms_kwh)[l], np.asarray(cond.probs)[l]) for l in range(nw)]
        else:
            rows = [(np.asarray(law.atoms_kwh)[t + 1], np.asarray(law.probs)[t + 1])]
        for l in range(nw):
            atoms, probs = rows[l]
            for j, c in enumerate(g.pm10_ugm3):
                for i, s in enumerate(g.soc_kwh):
                    V[t, l, j, i] = min(
                        q_value(data, g, V[t + 1], t, s, c, u, m, atoms, probs) for m in (0, 1) for u in g.ub_kw
                    )
    return V


def _law_rows(data, g, law, kind, t, n_atoms):
    if kind == "sdpa":
        cond = law.conditional(t + 1, g.w_kwh, n_atoms)
        return [(np.asarray(cond.atoms_kwh)[l], np.asarray(cond.probs)[l]) for l in range(g.w_kwh.size)]
    return [(np.asarray(law.atoms_kwh)[t + 1], np.asarray(law.probs)[t + 1])]


def _reference_values_modes(data: StageData, grids: Grids, law, kind: str, n_atoms: int | None) -> np.ndarray:
    T, d, K = data.n_steps, data.min_dwell_steps, data.n_mode_states
    g = grids if kind == "sdpa" else grids.without_w()
    nw, nc, ns = g.shape
    V = np.zeros((T + 1, K, nw, nc, ns))
    for t in range(T - 1, -1, -1):
        rows = _law_rows(data, g, law, kind, t, n_atoms)
        for k in range(K):
            moves = mode_moves(d, k)
            for l in range(nw):
                atoms, probs = rows[l]
                for j, c in enumerate(g.pm10_ugm3):
                    for i, s in enumerate(g.soc_kwh):
                        V[t, k, l, j, i] = min(
                            q_value(data, g, V[t + 1, k1], t, s, c, u, m, atoms, probs) + data.switch_cost_eur * sw
                            for m, k1, sw in moves for u in g.ub_kw
                        )
    return V


def online_candidates(data: StageData, ub_grid: np.ndarray, s: float) -> np.ndarray:
    """The online candidate powers: feasible grid points plus the two bound-hitting powers."""
    lo, hi = data.power_range_kw(s)
    return np.unique(np.concatenate([[lo, hi], ub_grid[(ub_grid > lo) & (ub_grid < hi)]]))


def reference_online_value(data: StageData, grids: Grids, Vnext: np.ndarray, t: int, s: float, c: float,
                           atoms: np.ndarray, probs: np.ndarray, mode_state: int | None = None) -> float:
    """min over the online candidates of q_value: what an online decision must attain.

    With the mode in the state, ``Vnext`` is V_{t+1} over every mode state and
    ``mode_state`` the current one (None: the day's start).
    """
    cands = online_candidates(data, grids.ub_online_kw, s)
    if not data.mode_in_state:
        return min(q_value(data, grids, Vnext, t, s, c, u, m, atoms, probs) for m in (0, 1) for u in cands)
    return min(q_value(data, grids, Vnext[k1], t, s, c, u, m, atoms, probs) + data.switch_cost_eur * sw
               for m, k1, sw in mode_moves(data.min_dwell_steps, mode_state) for u in cands)
