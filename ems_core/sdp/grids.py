"""The grids of the SDP (SoC, PM10, battery power, last braking) and where a next state falls on them.

:class:`Grids` holds the grids of paper §IV-B, :func:`make_grids` builds them from a
profile's sizes; why each is laid out so: docs/sdp.md ("The grids").
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ems_core import dynamics
from ems_core.dynamics import StageData, as_stage_data
from ems_core.profiles import SdpGrid
from ems_core.station import Station

#: Two SoC shifts closer than this (in grid steps) to an integer count as on-grid:
#: a float64 ratio of kWh values carries ~1e-15 relative rounding.
SHIFT_SNAP = 1e-9


@dataclass(frozen=True)
class Grids:
    """The discretization of states and controls: uniform SoC and PM10, power grids, SDPA's w grid."""

    soc_kwh: np.ndarray  # (n_s,) uniform on [soc_min, soc_max]
    pm10_ugm3: np.ndarray  # (n_c,) uniform on [c_lo, c_hi]
    ub_kw: np.ndarray  # (n_u,) offline battery powers, contains 0
    ub_online_kw: np.ndarray  # (n_uo,) online battery powers, contains 0
    w_kwh: np.ndarray | None = None  # (n_w,) last-braking grid (SDPA), increasing, w[0] = 0
    name: str = "custom"

    def __post_init__(self):
        for nm in ("soc_kwh", "pm10_ugm3"):
            g = np.asarray(getattr(self, nm), dtype=float)
            if g.ndim != 1 or g.size < 2 or np.any(np.diff(g) <= 0):
                raise ValueError(f"{nm} must be an increasing 1-D grid of at least 2 points")
            h = g[1] - g[0]
            if np.max(np.abs(np.diff(g) - h)) > 1e-9 * max(1.0, abs(g[-1])):
                raise ValueError(f"{nm} must be uniform")
        for nm in ("ub_kw", "ub_online_kw"):
            g = np.asarray(getattr(self, nm), dtype=float)
            if g.ndim != 1 or np.any(np.diff(g) <= 0) or not np.any(g == 0.0):
                raise ValueError(f"{nm} must be increasing and contain 0 (u^b = 0 keeps every state feasible)")
        if self.w_kwh is not None:
            w = np.asarray(self.w_kwh, dtype=float)
            if w.ndim != 1 or w.size < 2 or np.any(np.diff(w) <= 0) or w[0] < 0:
                raise ValueError("w_kwh must be an increasing grid of at least 2 non-negative points")

    @property
    def shape(self) -> tuple[int, ...]:
        """(n_w, n_c, n_s), the layout of the value arrays (n_w = 1 without w)."""
        nw = 1 if self.w_kwh is None else self.w_kwh.size
        return (nw, self.pm10_ugm3.size, self.soc_kwh.size)

    def sizes(self) -> dict[str, int]:
        """The number of points of each grid (n_w = 0 without a w grid)."""
        return {
            "n_soc": int(self.soc_kwh.size),
            "n_pm10": int(self.pm10_ugm3.size),
            "n_w": 0 if self.w_kwh is None else int(self.w_kwh.size),
            "n_ub": int(self.ub_kw.size),
            "n_ub_online": int(self.ub_online_kw.size),
        }

    def without_w(self) -> "Grids":
        """The same grids without the w grid (SDPO's)."""
        return replace(self, w_kwh=None)

    def fingerprint(self) -> str:
        """SHA-256 (hex) of every grid's points."""
        h = hashlib.sha256()
        for g in (self.soc_kwh, self.pm10_ugm3, self.ub_kw, self.ub_online_kw):
            h.update(np.asarray(g, dtype=float).tobytes())
            h.update(b"|")
        if self.w_kwh is not None:
            h.update(np.asarray(self.w_kwh, dtype=float).tobytes())
        return h.hexdigest()


def power_grid(lo_kw: float, hi_kw: float, n: int) -> np.ndarray:
    """``n`` uniform powers on [lo_kw, hi_kw] (kW, lo_kw ≤ 0 ≤ hi_kw), with 0 inserted if not a point."""
    g = np.linspace(lo_kw, hi_kw, n)
    g[np.abs(g) < 1e-12 * max(1.0, hi_kw - lo_kw)] = 0.0
    if not np.any(g == 0.0):
        g = np.sort(np.append(g, 0.0))
    return g


def pm10_reachable_range(station: Station | StageData, n_days: int = 3) -> tuple[float, float]:
    """The lowest and highest PM10 (µg/m³) reachable from c_0 over ``n_days`` days, any ventilation.

    Per-step bounds of one horizon: :func:`ems_core.mpc.milp.pm10_envelope`.
    """
    d = as_stage_data(station)
    lo, hi = np.empty(d.n_steps + 1), np.empty(d.n_steps + 1)
    lo[-1] = hi[-1] = d.pm10_0_ugm3
    cmin, cmax = lo[-1], hi[-1]
    for _ in range(n_days):
        dynamics.pm10_reachable_steps(d.pm10_a, d.pm10_b, 0, lo[-1], hi[-1], lo, hi)
        cmin, cmax = min(cmin, lo.min()), max(cmax, hi.max())
    return float(cmin), float(cmax)


def braking_grid(samples_kwh: np.ndarray, n_w: int) -> np.ndarray:
    """SDPA's w grid (kWh): 0 and the medians of n_w − 1 equal-probability bins of the positive ``samples_kwh``.

    The medians are the quantiles at levels (k + ½)/(n_w − 1), k < n_w − 1; ``n_w`` ≥ 2.
    """
    w = np.asarray(samples_kwh, dtype=float).ravel()
    pos = w[w > 0]
    if n_w < 2:
        raise ValueError("n_w must be at least 2")
    if pos.size == 0:
        return np.linspace(0.0, 1.0, n_w)
    q = np.quantile(pos, (np.arange(n_w - 1) + 0.5) / (n_w - 1))  # bin medians, not the sample's extremes
    g = np.unique(np.concatenate([[0.0], q]))
    if g.size < n_w:  # ties among quantiles: complete with uniform points
        g = np.unique(np.concatenate([g, np.linspace(0.0, pos.max(), n_w - g.size + 2)]))[:n_w]
        g = np.unique(np.concatenate([g[:-1], [pos.max()]]))
    return g


def make_grids(
    station: Station,
    spec: SdpGrid,
    *,
    braking_samples_kwh: np.ndarray | None = None,
    pm10_bounds_ugm3: tuple[float, float] | None = None,
    name: str = "custom",
) -> Grids:
    """The grids of the sizes in ``spec`` for a station.

    Parameters
    ----------
    braking_samples_kwh : ndarray or None
        Braking values (kWh) to place the w grid on (:func:`braking_grid`); None: no w grid.
    pm10_bounds_ugm3 : (float, float) or None
        The PM10 range (µg/m³); None: :func:`pm10_reachable_range` widened by 5 % of its span each side.
    name : str
        The grids' name, the cache file's.
    """
    b = station.battery
    if pm10_bounds_ugm3 is None:
        lo, hi = pm10_reachable_range(station)
        pad = 0.05 * (hi - lo)
        pm10_bounds_ugm3 = (max(0.0, lo - pad), hi + pad)
    w = None if braking_samples_kwh is None else braking_grid(braking_samples_kwh, spec.n_w)
    return Grids(
        soc_kwh=np.linspace(b.soc_min_kwh, b.soc_max_kwh, spec.n_soc),
        pm10_ugm3=np.linspace(*pm10_bounds_ugm3, spec.n_pm10),
        ub_kw=power_grid(b.power_min_kw, b.power_max_kw, spec.n_ub),
        ub_online_kw=power_grid(b.power_min_kw, b.power_max_kw, spec.n_ub_online),
        w_kwh=w,
        name=name,
    )


def profile_grids(station: Station, profile, braking_samples_kwh: np.ndarray | None = None) -> Grids:
    """The grids of a profile, named after it (:func:`make_grids`)."""
    from ems_core.profiles import get_profile

    p = get_profile(profile) if isinstance(profile, str) else profile
    return make_grids(station, p.sdp, braking_samples_kwh=braking_samples_kwh, name=p.name)


class SocShifts(NamedTuple):
    """Where s' = s_i + Δs(u) falls on the uniform SoC grid per offline power u.

    s' is at index position i + k[u] + theta[u]; u is feasible from i exactly when lo[u] ≤ i ≤ hi[u] (never if hi < lo).
    """

    k: np.ndarray  # (n_u,) int64
    theta: np.ndarray  # (n_u,) float in [0, 1)
    lo: np.ndarray  # (n_u,) int64, first feasible SoC index
    hi: np.ndarray  # (n_u,) int64, last feasible SoC index


def soc_shifts(data: StageData, grids: Grids) -> SocShifts:
    """The SoC shift and exact feasibility of every offline power; the SoC grid must span [soc_min, soc_max]."""
    s = grids.soc_kwh
    hs = s[1] - s[0]
    if abs(s[0] - data.soc_min_kwh) > 1e-9 or abs(s[-1] - data.soc_max_kwh) > 1e-9:
        raise ValueError("the SoC grid must span exactly [soc_min, soc_max]")
    r = data.soc_increment_kwh(grids.ub_kw) / hs
    k = np.floor(r).astype(np.int64)
    theta = r - k
    near = np.abs(r - np.round(r)) < SHIFT_SNAP
    k[near] = np.round(r[near]).astype(np.int64)
    theta[near] = 0.0
    n = s.size
    lo = np.maximum(0, -k)
    hi = np.where(theta == 0.0, n - 1 - k, n - 2 - k)
    hi = np.minimum(hi, n - 1)
    return SocShifts(k, theta, lo.astype(np.int64), hi.astype(np.int64))


class Pm10Step(NamedTuple):
    """Where c' = A_t[m] c_j + B_t[m] falls on the PM10 grid, and its price.

    Fields are (n_c, 2) over (grid point j, mode m): c', clamped, sits at index q + phi; lam_c is λ c' (€).
    """

    q: np.ndarray  # (n_c, 2) int64
    phi: np.ndarray  # (n_c, 2) in [0, 1]
    lam_c: np.ndarray  # (n_c, 2) €


def pm10_step(data: StageData, grids: Grids, t: int) -> Pm10Step:
    """The next PM10 of every grid point and mode at step t, on the grid and priced."""
    c = grids.pm10_ugm3
    nxt = data.pm10_a[t][None, :] * c[:, None] + data.pm10_b[t][None, :]
    q, phi = bracket_uniform(c, nxt)
    return Pm10Step(q, phi, data.pm10_price * nxt)


def bracket_uniform(grid: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where points ``x`` fall on a uniform grid, clamped: (left index in 0..n − 2, int64; right weight in [0, 1])."""
    h = grid[1] - grid[0]
    pos = (np.clip(x, grid[0], grid[-1]) - grid[0]) / h
    q = np.minimum(np.floor(pos).astype(np.int64), grid.size - 2)
    return q, pos - q


def interpolate(grids: Grids, values: np.ndarray, soc_kwh, pm10_ugm3, w_kwh=None) -> np.ndarray:
    """Multilinear interpolation of one V_t (€), clamped outside the grids.

    Parameters
    ----------
    values : ndarray (n_w, n_c, n_s) or (n_c, n_s)
        V_t on the grids (€).
    soc_kwh, pm10_ugm3, w_kwh : float or ndarray
        States (kWh, µg/m³, kWh; ``w_kwh`` only with a w axis); they broadcast.
    """
    s, c = np.broadcast_arrays(np.asarray(soc_kwh, float), np.asarray(pm10_ugm3, float))
    qs, ts = bracket_uniform(grids.soc_kwh, s)
    qc, tc = bracket_uniform(grids.pm10_ugm3, c)
    V = np.asarray(values)
    if V.ndim == 2:
        V = V[None]
    if grids.w_kwh is None or V.shape[0] == 1:
        ql, tl = np.zeros(s.shape, np.int64), np.zeros(s.shape)
        V = np.concatenate([V[:1], V[:1]])
    else:
        wg = grids.w_kwh
        w = np.clip(np.broadcast_to(np.asarray(w_kwh, float), s.shape), wg[0], wg[-1])
        ql = np.clip(np.searchsorted(wg, w, side="right") - 1, 0, wg.size - 2)
        tl = (w - wg[ql]) / (wg[ql + 1] - wg[ql])
    out = np.zeros(s.shape)
    for dl, fl in ((0, 1 - tl), (1, tl)):
        for dc, fc in ((0, 1 - tc), (1, tc)):
            for ds, fs in ((0, 1 - ts), (1, ts)):
                out += fl * fc * fs * V[ql + dl, qc + dc, qs + ds]
    return out
