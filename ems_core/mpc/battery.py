"""The exact 1-D battery chain: one backward slope merge, one forward walk, and their duals.

With the ventilation fixed, the MPC's horizon (:mod:`ems_core.mpc.enumdp`) and the clairvoyant
bracket's day (:mod:`ems_core.beyond.foresight.bracket`) leave one battery whose stage costs are
convex and piecewise linear in the SoC change: :func:`solve_battery` solves it once, :class:`BatteryChain`
many times on one horizon. The derivation, the tie rules and the duals: docs/mpc.md, "The battery chain".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ems_core._jit import jit
from ems_core.dynamics import SOC_ROUNDING_TOL_KWH, BatteryParams, StageData, power_for_soc_change_kw
from ems_core.mpc.milp import THROUGHPUT_PENALTY_EUR_PER_KWH

#: Tie rules of the forward walk among equally cheap SoC changes, and their kernel codes.
TIE_BREAKS = {"lowest-soc": 0, "nearest-idle": 1, "highest-soc": 2}
#: Stage costs of a chain: the money ``p (L + g)^+ + ε |g|`` or the bound's linear ``μ g``.
MONEY, LINEAR = 0, 1
#: A grid energy |E_j| below this (kWh) counts as balanced (E_j = 0) when the energy price is
#: read off a plan: the forward walk lands on E_j = 0 through a product and a sum of O(1) kWh
#: values, exact to ~1e-15; 1e-9 kWh is far above that and far below any energy that matters.
BALANCE_TOL_KWH = 1e-9
#: A SoC (kWh) within this of a kink counts as on it when a subgradient is read: positions are
#: sums of a few O(10) kWh lengths, exact to ~1e-14.
KINK_TOL_KWH = 1e-12


class StageCosts(NamedTuple):
    """The stage costs ``f_j`` of one chain, as one Numba argument."""

    kind: int  # MONEY: p_j (L_j + g(x))^+ + ε |g(x)|;  LINEAR: μ_j g(x)
    price: np.ndarray  # (h,) p_j (MONEY) or μ_j (LINEAR), €/kWh
    net_load: np.ndarray  # (h,) L_j, kWh: the grid energy with the battery idle (read by MONEY only)
    eps: float  # ε, € per kWh through the battery (MONEY only)


class ChainWork(NamedTuple):
    """The value functions ``V_0..V_h`` of a chain of h steps, and the kernels' scratch."""

    off: np.ndarray  # (h+1,) first segment of V_j in lens / slopes (V_h first, then V_{h-1}, ...)
    lens: np.ndarray  # segment lengths (kWh of SoC)
    slopes: np.ndarray  # segment slopes (€ per kWh of SoC), increasing within each V_j
    cnt: np.ndarray  # (h+1,) number of segments of V_j
    val: np.ndarray  # (h+1,) V_j(s_min) (€)
    bx: np.ndarray  # (4,) breakpoints of one f_j
    bs: np.ndarray  # (3,) slopes of one f_j
    tl: np.ndarray  # merge buffer: lengths
    ts: np.ndarray  # merge buffer: slopes


def chain_work(h: int) -> ChainWork:
    """Work arrays for chains of ``h`` steps (V_j has at most 1 + 3 (h − j) segments)."""
    n = (h + 1) * (2 + 3 * h) // 2  # Σ_j 1 + 3 (h − j): room for the longest V_j of every j
    m = 4 + 3 * h
    return ChainWork(np.zeros(h + 1, dtype=np.int64), np.empty(n), np.empty(n), np.zeros(h + 1, dtype=np.int64),
                     np.zeros(h + 1), np.empty(4), np.empty(3), np.empty(m), np.empty(m))


# -- the stage pieces -------------------------------------------------------------------------


@jit(inline=True)
def _step_range(bat):
    """[x_lo, x_hi] (kWh of SoC): one step of full discharge and of full charge."""
    return bat.dt_h * bat.power_min_kw / bat.discharge_efficiency, bat.dt_h * bat.charge_efficiency * bat.power_max_kw


@jit(inline=True)
def _money_pieces(p, L, xlo, xhi, rc, rd, eps, bx, bs):
    """f_j = p (L + g)^+ + ε |g| on [xlo, xhi]: breakpoints bx[0..n], slopes bs[0..n-1]; returns (n, f_j(xlo))."""
    xs = -L * rc if L <= 0.0 else -L / rd  # L + g(xs) = 0
    k1 = min(0.0, xs)
    k2 = max(0.0, xs)
    n = 0
    bx[0] = xlo
    if xlo < k1 < xhi:
        n += 1
        bx[n] = k1
    if xlo < k2 < xhi and k2 > bx[n]:
        n += 1
        bx[n] = k2
    if xhi > bx[n]:
        n += 1
        bx[n] = xhi
    for i in range(n):
        m = 0.5 * (bx[i] + bx[i + 1])  # the sign of L + g is constant on a piece
        if m < 0.0:
            bs[i] = rd * ((p if L + rd * m > 0.0 else 0.0) - eps)
        else:
            bs[i] = ((p if L + m / rc > 0.0 else 0.0) + eps) / rc
    return n, p * max(L + rd * xlo, 0.0) - eps * rd * xlo


@jit(inline=True)
def _linear_pieces(mu, xlo, xhi, rc, rd, bx, bs):
    """f_j = μ g on [xlo, xhi]: slope μ ρ_d below 0, μ / ρ_c above; returns (n, f_j(xlo))."""
    n = 0
    bx[0] = xlo
    if xlo < 0.0 < xhi:
        n += 1
        bx[n] = 0.0
    if xhi > bx[n]:
        n += 1
        bx[n] = xhi
    for i in range(n):
        bs[i] = mu * rd if 0.5 * (bx[i] + bx[i + 1]) < 0.0 else mu / rc
    return n, mu * rd * xlo


@jit(inline=True)
def _pieces(kind, p, L, eps, xlo, xhi, rc, rd, bx, bs):
    """The pieces of one f_j (``kind`` MONEY or LINEAR, price p, net load L) into (bx, bs); returns (n, f_j(xlo))."""
    if kind == LINEAR:
        return _linear_pieces(p, xlo, xhi, rc, rd, bx, bs)
    return _money_pieces(p, L, xlo, xhi, rc, rd, eps, bx, bs)


# -- backward: the slope merge --------------------------------------------------------------------
#
# The entry kernels unpack the records once: a record's field read inside a loop, or an array passed
# to a call, costs reference counting that is dearer than these short steps.


@jit(inline=True)
def _merge(lens, slopes, on, nv, bx, bs, n, tl, ts):
    """V_{j+1} (nv segments from on) and w ↦ f_j(−w) (n pieces) merged by slope into (tl, ts); returns the count."""
    a = 0
    b = 0
    m = 0
    while a < nv or b < n:
        if b >= n or (a < nv and slopes[on + a] <= -bs[n - 1 - b]):
            tl[m] = lens[on + a]
            ts[m] = slopes[on + a]
            a += 1
        else:
            i = n - 1 - b
            tl[m] = bx[i + 1] - bx[i]
            ts[m] = -bs[i]
            b += 1
        m += 1
    return m


@jit(inline=True)
def _cut_below(tl, ts, m, cut, v):
    """Drop the first ``cut`` kWh of the m merged segments, adding their cost to v; returns (first kept, v)."""
    k = 0
    while k < m and cut > 0.0:
        if tl[k] <= cut:
            v += ts[k] * tl[k]
            cut -= tl[k]
            k += 1
        else:
            v += ts[k] * cut
            tl[k] -= cut
            cut = 0.0
    return k, v


@jit(inline=True)
def _keep(tl, ts, k, m, width, lens, slopes, o):
    """Merged segments k..m-1, cut to ``width`` kWh, stored from o (equal slopes joined); returns their count."""
    c = 0
    rem = width
    while k < m and rem > 0.0:
        ln = min(tl[k], rem)
        if ln > 0.0:
            if c > 0 and slopes[o + c - 1] == ts[k]:
                lens[o + c - 1] += ln
            else:
                lens[o + c] = ln
                slopes[o + c] = ts[k]
                c += 1
        rem -= ln
        k += 1
    return c


@jit
def _backward(bat, stage, ws):
    """V_h..V_0 into ws: V_j is ws.val[j] at s_min, then ws.cnt[j] segments from ws.off[j]."""
    off, lens, slopes, cnt, val, bx, bs, tl, ts = ws
    kind, price, net, eps = stage
    h = price.size
    xlo, xhi = _step_range(bat)
    rc, rd = bat.charge_efficiency, bat.discharge_efficiency
    width = bat.soc_max_kwh - bat.soc_min_kwh
    off[h] = 0  # V_h first, then V_{h-1} right after it, ...: the memory touched stays compact
    if width > 0.0:
        lens[0] = width
        slopes[0] = 0.0
        cnt[h] = 1
    else:
        cnt[h] = 0
    val[h] = 0.0
    for j in range(h - 1, -1, -1):
        n, f0 = _pieces(kind, price[j], net[j], eps, xlo, xhi, rc, rd, bx, bs)
        fhi = f0
        for i in range(n):
            fhi += bs[i] * (bx[i + 1] - bx[i])
        # the merged function lives on [s_min − x_hi, s_max − x_lo] and starts at V_{j+1}(s_min) + f_j(x_hi)
        m = _merge(lens, slopes, off[j + 1], cnt[j + 1], bx, bs, n, tl, ts)
        k, v = _cut_below(tl, ts, m, xhi, val[j + 1] + fhi)
        off[j] = off[j + 1] + cnt[j + 1]
        cnt[j] = _keep(tl, ts, k, m, width, lens, slopes, off[j])
        val[j] = v


@jit
def _value_at(s, smin, ws, j):
    """V_j(s) (its last segment extended against rounding)."""
    o = ws.off[j]
    n = ws.cnt[j]
    lens, slopes = ws.lens, ws.slopes
    v = ws.val[j]
    z = smin
    for k in range(n):
        ln = s - z if k == n - 1 else min(lens[o + k], s - z)
        if ln <= 0.0:
            break
        v += slopes[o + k] * ln
        z += lens[o + k]
    return v


# -- forward: the walk over φ = f_j + V_{j+1}(s + ·) ---------------------------------------------


@jit(inline=True)
def _minimizer(bx, bs, n, lens, slopes, on, nv, s, smin, xa, xb, tie):
    """The minimizer of φ = f_j + V(s + ·) on [xa, xb] that the tie rule picks, by a walk over φ's pieces."""
    inf = np.inf
    i = 0
    while i < n - 1 and bx[i + 1] <= xa:
        i += 1
    k = 0
    zend = smin + lens[on] if nv > 1 else inf  # the last segment is extended (rounding)
    while k < nv - 1 and zend - s <= xa:
        k += 1
        zend = zend + lens[on + k] if k < nv - 1 else inf
    cur, i, k, zend = _walk(bx, bs, n, lens, slopes, on, nv, s, xb, i, k, zend, xa, False, xb)
    if tie == 0 or (tie == 1 and cur >= 0.0):
        return cur
    stop = 0.0 if tie == 1 else xb  # along φ's flat part, up to x = 0 (nearest-idle) or its end
    cur, i, k, zend = _walk(bx, bs, n, lens, slopes, on, nv, s, xb, i, k, zend, cur, True, stop)
    return min(cur, stop)


@jit(inline=True)
def _walk(bx, bs, n, lens, slopes, on, nv, s, xb, i, k, zend, cur, flat, stop):
    """Move ``cur`` over φ's pieces while φ falls (or, ``flat``, stays level short of ``stop``); at most to ``xb``."""
    while True:
        slope = bs[i] + slopes[on + k]
        if (slope > 0.0 or cur >= stop) if flat else slope >= 0.0:
            return cur, i, k, zend
        cur = min(bx[i + 1], zend - s, xb)
        if cur >= xb:
            return xb, i, k, zend
        if i < n - 1 and bx[i + 1] <= cur:
            i += 1
        if k < nv - 1 and zend - s <= cur:
            k += 1
            zend = zend + lens[on + k] if k < nv - 1 else np.inf


@jit
def _forward(bat, stage, s0, tie, ws, x_out, soc_out):
    """SoC changes x_out (h,) and SoC soc_out (h+1,) from s0, with V_1..V_h of :func:`_backward` in ws."""
    off, lens, slopes, cnt, _, bx, bs, _, _ = ws
    kind, price, net, eps = stage
    xlo, xhi = _step_range(bat)
    rc, rd = bat.charge_efficiency, bat.discharge_efficiency
    smin, smax = bat.soc_min_kwh, bat.soc_max_kwh
    s = min(max(s0, smin), smax)
    soc_out[0] = s
    for j in range(price.size):
        n, _ = _pieces(kind, price[j], net[j], eps, xlo, xhi, rc, rd, bx, bs)
        xa = max(xlo, smin - s)
        xb = min(xhi, smax - s)
        x = 0.0
        if xa < xb:  # then n ≥ 1 and V_{j+1} has segments
            x = _minimizer(bx, bs, n, lens, slopes, off[j + 1], cnt[j + 1], s, smin, xa, xb, tie)
        s_new = min(max(s + x, smin), smax)
        x_out[j] = s_new - s
        s = s_new
        soc_out[j + 1] = s


@jit
def _controls(bat, stage, x, u_out, e_out):
    """Power u_out and bought energy e_out of SoC changes x; returns (money, money + ε × throughput)."""
    _, price, net, eps = stage
    dt, rc, rd = bat.dt_h, bat.charge_efficiency, bat.discharge_efficiency
    pmin, pmax = bat.power_min_kw, bat.power_max_kw
    money = 0.0
    thr = 0.0
    for j in range(x.size):
        u = min(max(power_for_soc_change_kw(x[j], dt, rc, rd), pmin), pmax)
        u_out[j] = u
        e = max(net[j] + dt * u, 0.0)
        e_out[j] = e
        money += price[j] * e
        thr += dt * abs(u)
    return money, money + eps * thr


# -- duals ------------------------------------------------------------------------------------------


@jit(inline=True)
def _subgradient(z, lens, slopes, start, count):
    """[left, right] slopes at z of a convex piecewise-linear function; −inf / +inf at the domain's ends."""
    left = -np.inf
    right = np.inf
    acc = 0.0
    found = False
    for q in range(count):
        ln = lens[start + q]
        if ln <= 0.0:
            continue
        if acc < z - KINK_TOL_KWH:
            left = slopes[start + q]
        if not found and acc + ln > z + KINK_TOL_KWH:
            right = slopes[start + q]
            found = True
        acc += ln
    if z <= KINK_TOL_KWH:
        left = -np.inf
    if not found:
        right = np.inf
    return left, right


@jit(inline=True)
def _next_price(nu, lo, hi):
    """ν in [lo, hi] moved the least from the previous ν (the lowest allowed at the first step, ν < 0)."""
    if hi < lo:  # rounding at a kink
        hi = lo
    if nu < 0.0:
        nu = lo if lo > -np.inf else min(hi, 0.0)
        if nu < 0.0:
            nu = 0.0
    return min(max(nu, lo), hi)


@jit
def _soc_prices(bat, stage, x, soc, ws, nu_out):
    """SoC prices ν_{j+1} ∈ ∂f_j(x_j) ∩ −∂V_{j+1}(s_{j+1}) along the path, with V_1..V_h in ws."""
    off, lens, slopes, cnt, _, bx, bs, _, _ = ws
    kind, price, net, eps = stage
    xlo, xhi = _step_range(bat)
    rc, rd, smin = bat.charge_efficiency, bat.discharge_efficiency, bat.soc_min_kwh
    pl = np.empty(3)
    nu = -1.0
    for j in range(x.size):
        n, _ = _pieces(kind, price[j], net[j], eps, xlo, xhi, rc, rd, bx, bs)
        for i in range(n):
            pl[i] = bx[i + 1] - bx[i]
        hl, hr = _subgradient(x[j] - xlo, pl, bs, 0, n)
        vl, vr = _subgradient(soc[j + 1] - smin, lens, slopes, off[j + 1], cnt[j + 1])
        nu = _next_price(nu, max(hl, -vr), min(hr, -vl))
        nu_out[j] = nu


@jit
def _energy_prices(stage, x, nu, rc, rd, mu_out):
    """μ_j ∈ p_j ∂(·)^+(E_j) consistent with ν_{j+1}, clipped to [0, p_j]."""
    _, price, net, _ = stage
    for j in range(x.size):
        d = x[j]
        e = net[j] + (d / rc if d >= 0.0 else rd * d)
        p = price[j]
        if e > BALANCE_TOL_KWH:
            m = p
        elif e < -BALANCE_TOL_KWH:
            m = 0.0
        elif d > 0.0:
            m = rc * nu[j]
        elif d < 0.0:
            m = nu[j] / rd
        else:
            m = nu[j]
        mu_out[j] = min(max(m, 0.0), p)


# -- the Python layer --------------------------------------------------------------------------------


@dataclass(frozen=True)
class BatteryPlan:
    """The optimal battery schedule of one chain, with its duals when asked."""

    battery_kw: np.ndarray  # (h,) u_j, the net power (u⁺ or u⁻, never both)
    soc_kwh: np.ndarray  # (h+1,) s_0..s_h
    grid_kwh: np.ndarray  # (h,) (L_j + Δ u_j)^+, the energy bought
    cost_eur: float  # Σ p_j grid_j, the money (no tie-break)
    objective_eur: float  # cost_eur + ε Σ Δ|u_j|: what is minimized, recomputed from the controls
    value_eur: float  # V_0(s_0) from the backward pass (= objective_eur up to rounding)
    energy_price_eur_per_kwh: np.ndarray | None = None  # (h,) μ_j in [0, p_j], dual of the grid row of step j
    soc_price_eur_per_kwh: np.ndarray | None = None  # (h,) ν_{j+1}, dual of the SoC dynamics


def tie_code(tie_break: str) -> int:
    """The kernel code of a tie rule, a key of :data:`TIE_BREAKS`."""
    try:
        return TIE_BREAKS[tie_break]
    except KeyError:
        raise ValueError(f"tie_break must be one of {sorted(TIE_BREAKS)}, got {tie_break!r}") from None


def check_battery(battery: BatteryParams | StageData) -> BatteryParams:
    """The battery record (h, kWh, kW) of a chain, from itself or the :class:`StageData` that holds it, checked.

    It must be finite, with ``Δ > 0``, ``s_min ≤ s_max``, ``u_ ≤ 0 ≤ ū`` and efficiencies in (0, 1].
    """
    bat = battery.battery if isinstance(battery, StageData) else battery
    if not isinstance(bat, BatteryParams):
        raise TypeError(f"a battery chain takes a BatteryParams or a StageData, got {type(battery).__name__}")
    if not all(math.isfinite(v) for v in bat):
        raise ValueError(f"battery limits must be finite, got {bat}")
    if bat.dt_h <= 0:
        raise ValueError(f"dt_h must be positive, got {bat.dt_h}")
    if bat.soc_min_kwh > bat.soc_max_kwh:
        raise ValueError(f"need soc_min_kwh ≤ soc_max_kwh, got {bat.soc_min_kwh} > {bat.soc_max_kwh}")
    if not bat.power_min_kw <= 0.0 <= bat.power_max_kw:
        raise ValueError(f"need power_min_kw ≤ 0 ≤ power_max_kw, got {bat.power_min_kw}, {bat.power_max_kw}")
    for name in ("charge_efficiency", "discharge_efficiency"):
        if not 0.0 < getattr(bat, name) <= 1.0:
            raise ValueError(f"{name} must lie in (0, 1], got {getattr(bat, name)}")
    return bat


def initial_soc(bat: BatteryParams, soc0_kwh: float) -> float:
    """The chain's first SoC (kWh): ``soc0_kwh`` clipped into the window if only rounding puts it outside.

    More than :data:`ems_core.dynamics.SOC_ROUNDING_TOL_KWH` outside the window is an error.
    """
    s0 = float(soc0_kwh)
    if not bat.soc_min_kwh - SOC_ROUNDING_TOL_KWH <= s0 <= bat.soc_max_kwh + SOC_ROUNDING_TOL_KWH:
        raise ValueError(f"soc0_kwh = {s0} outside the SoC window [{bat.soc_min_kwh}, {bat.soc_max_kwh}]")
    return min(max(s0, bat.soc_min_kwh), bat.soc_max_kwh)


class BatteryChain:
    """Exact battery chains on fixed prices and battery, the work arrays kept between solves.

    Parameters
    ----------
    battery : BatteryParams or StageData
        The battery (:func:`check_battery`).
    price_eur_per_kwh : array_like, shape (h,)
        p_j, the price of the energy bought at step j (≥ 0, €/kWh).
    soc0_kwh : float
        s_0 (kWh).
    throughput_penalty_eur_per_kwh : float
        ε ≥ 0 (€ per kWh through the battery): the MPC's tie-break, plus any wear cost.
    tie_break : str
        Which minimizer the forward walk takes (:data:`TIE_BREAKS`).
    """

    def __init__(self, battery, price_eur_per_kwh, soc0_kwh: float, *,
                 throughput_penalty_eur_per_kwh: float = THROUGHPUT_PENALTY_EUR_PER_KWH,
                 tie_break: str = "nearest-idle"):
        self._tie = tie_code(tie_break)
        self.battery = check_battery(battery)
        p = np.ascontiguousarray(price_eur_per_kwh, dtype=float)
        if p.ndim != 1 or not np.all(np.isfinite(p)):
            raise ValueError(f"prices must be 1-D and finite, got shape {p.shape}")
        if np.any(p < 0):
            raise ValueError("prices must be non-negative (f_j is convex only then)")
        eps = float(throughput_penalty_eur_per_kwh)
        if not (np.isfinite(eps) and eps >= 0):
            raise ValueError(f"throughput penalty must be finite and non-negative, got {eps}")
        self.price, self.eps = p, eps
        self.soc0_kwh = initial_soc(self.battery, soc0_kwh)
        self.h = p.size
        self._ws = chain_work(self.h)

    def _money(self, net_load_kwh) -> StageCosts:
        L = np.ascontiguousarray(net_load_kwh, dtype=float)
        if L.shape != self.price.shape or not np.all(np.isfinite(L)):
            raise ValueError(f"price and net load must be 1-D of the same length and finite, got {self.price.shape} "
                             f"and a net load of shape {L.shape}")
        return StageCosts(MONEY, self.price, L, self.eps)

    def _value(self, stage: StageCosts) -> float:
        _backward(self.battery, stage, self._ws)
        return float(_value_at(self.soc0_kwh, self.battery.soc_min_kwh, self._ws, 0))

    def plan(self, net_load_kwh, *, duals: bool = False) -> BatteryPlan:
        """The optimal schedule for one net load, with the energy and SoC prices if ``duals``.

        Parameters
        ----------
        net_load_kwh : array_like, shape (h,)
            L_j, the grid energy of step j with the battery idle (kWh, either sign).
        """
        stage = self._money(net_load_kwh)
        value = self._value(stage)
        h, bat, ws = self.h, self.battery, self._ws
        x, soc, u, e = np.empty(h), np.empty(h + 1), np.empty(h), np.empty(h)
        _forward(bat, stage, self.soc0_kwh, self._tie, ws, x, soc)
        money, obj = _controls(bat, stage, x, u, e)
        mu = nu = None
        if duals:
            mu, nu = np.empty(h), np.empty(h)
            _soc_prices(bat, stage, x, soc, ws, nu)
            _energy_prices(stage, x, nu, bat.charge_efficiency, bat.discharge_efficiency, mu)
        return BatteryPlan(u, soc, e, float(money), float(obj), value, mu, nu)

    def value(self, net_load_kwh) -> float:
        """The optimal objective ``V_0(s_0)`` (€, money plus ε × throughput) for one net load L_j (kWh, (h,)).

        It runs the backward pass only, no plan.
        """
        return self._value(self._money(net_load_kwh))

    def linear_value(self, energy_price_eur_per_kwh) -> float:
        """``min Σ_j μ_j Δ u_j`` (€) over the battery's feasible schedules: the battery part of the Lagrangian bound.

        Parameters
        ----------
        energy_price_eur_per_kwh : array_like, shape (h,)
            μ_j ≥ 0 (€/kWh).
        """
        mu = np.ascontiguousarray(energy_price_eur_per_kwh, dtype=float)
        if mu.shape != self.price.shape or not np.all(np.isfinite(mu)) or np.any(mu < 0):
            raise ValueError(f"energy prices must be {self.h} finite non-negative values")
        return self._value(StageCosts(LINEAR, mu, mu, 0.0))


def solve_battery(price_eur_per_kwh, net_load_kwh, soc0_kwh: float, battery, *,
                  throughput_penalty_eur_per_kwh: float = THROUGHPUT_PENALTY_EUR_PER_KWH,
                  tie_break: str = "nearest-idle", duals: bool = False) -> BatteryPlan:
    """The exact optimal battery schedule over ``h = len(price)`` steps, with no terminal value.

    Parameters
    ----------
    price_eur_per_kwh : array_like, shape (h,)
        p_j ≥ 0 (€/kWh).
    net_load_kwh : array_like, shape (h,)
        L_j, the grid energy of step j with the battery idle (kWh, either sign).
    soc0_kwh : float
        s_0 (kWh).
    throughput_penalty_eur_per_kwh : float
        ε ≥ 0 (€ per kWh through the battery).
    tie_break : str
        Which optimal schedule (:data:`TIE_BREAKS`).
    duals : bool
        Also return the energy and SoC prices.
    """
    chain = BatteryChain(battery, price_eur_per_kwh, soc0_kwh,
                         throughput_penalty_eur_per_kwh=throughput_penalty_eur_per_kwh, tie_break=tie_break)
    return chain.plan(net_load_kwh, duals=duals)
