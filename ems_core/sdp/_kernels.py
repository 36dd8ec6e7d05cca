"""Private jitted loops of the Bellman recursion. Arrays in, arrays out (``out`` arguments).

Nothing here reads a station, a file or a global, or draws random numbers;
the public wrappers in :mod:`ems_core.sdp.solve` and :mod:`ems_core.sdp.policy`
check the inputs. Layout: value arrays are (n_w, n_c, n_s), SoC innermost.
"""

from __future__ import annotations

import types

import numpy as np
from numba import prange

from ems_core._jit import jit
from ems_core.dynamics import power_range_kw, soc_change_kwh
from ems_core.policies import first_within_tolerance

#: Below this much work per call (state cells × controls, or rows × atoms), the
#: serial twin of a kernel is used: a parallel region costs a fork/join per
#: call (720 per solve), and on a loaded 2-core machine a join waits for a
#: descheduled thread; above it the work amortizes both.
PARALLEL_MIN_WORK = 200_000


def _serial_twin(kernel, name: str):
    """The same loop compiled without threads (prange runs as range), under its own cache name."""
    f = kernel.py_func
    code = f.__code__.replace(co_name=name, co_qualname=name)
    g = types.FunctionType(code, f.__globals__, name, f.__defaults__, f.__closure__)
    g.__qualname__ = name
    g.__doc__ = f"Serial twin of :func:`{f.__name__}`."
    return jit(g)


@jit(parallel=True)
def expected_shortfall(x, atoms, probs, out):
    """out[r, i] = Σ_k probs[r, k] (x[r, i] − atoms[r, k])^+ ; each row of x sorted ascending.

    Each atom is binned once (binary search) into the sorted x row, then two
    running sums give E[(x − W)^+] = x·P(W < x) − E[W; W < x] at every x:
    O(K log n_x + n_x) per row instead of O(K n_x).
    """
    n, nx = x.shape
    K = atoms.shape[1]
    for r in prange(n):
        P = np.zeros(nx + 1)
        S = np.zeros(nx + 1)
        for k in range(K):
            a = atoms[r, k]
            p = probs[r, k]
            lo = 0
            hi = nx
            while lo < hi:  # first i with x[r, i] > a
                mid = (lo + hi) // 2
                if x[r, mid] > a:
                    hi = mid
                else:
                    lo = mid + 1
            P[lo] += p
            S[lo] += p * a
        cp = 0.0
        cs = 0.0
        for i in range(nx):
            cp += P[i]
            cs += S[i]
            v = x[r, i] * cp - cs
            out[r, i] = v if v > 0.0 else 0.0


@jit(parallel=True)
def expected_money_modes(du, du_step, load, atoms, probs, out):
    """out[r, m, i] = Σ_k probs[r, k] (load[m] + du[i] − atoms[r, k])^+, both modes in one pass.

    ``du`` (n_u,) = Δ·u^b grid, increasing; ``du_step > 0`` says it is uniform
    with that step: each atom's bin is then found in O(1) instead of by
    binary search (an atom binned one off at an exact tie contributes
    (x − a)^+ = 0 either way). Same running sums as :func:`expected_shortfall`.
    """
    n, K = atoms.shape
    nu = du.size
    for r in prange(n):
        for m in range(2):
            P = np.zeros(nu + 1)
            S = np.zeros(nu + 1)
            lm = load[m]
            for k in range(K):
                p = probs[r, k]
                if p == 0.0:
                    continue
                a = atoms[r, k]
                y = a - lm  # atom contributes to every i with du[i] > y
                if du_step > 0.0:
                    f = (y - du[0]) / du_step
                    if f < 0.0:
                        lo = 0
                    elif f >= nu:
                        lo = nu
                    else:
                        lo = int(f) + 1
                        if lo > nu:
                            lo = nu
                else:
                    lo = 0
                    hi = nu
                    while lo < hi:
                        mid = (lo + hi) // 2
                        if du[mid] > y:
                            hi = mid
                        else:
                            lo = mid + 1
                P[lo] += p
                S[lo] += p * a
            cp = 0.0
            cs = 0.0
            for i in range(nu):
                cp += P[i]
                cs += S[i]
                v = (lm + du[i]) * cp - cs
                out[r, m, i] = v if v > 0.0 else 0.0


@jit(parallel=True)
def w_transition(wgrid, lut, atoms, probs, out):
    """out[l, q]: weight of grid point w_q in E_z V(·, f^w(w_l, z)) under linear interpolation in w.

    Atoms are clamped to [w_0, w_{n-1}] (constant extrapolation). Rows sum to
    Σ_k probs[l, k]. ``lut`` (L,) maps L uniform cells of [w_0, w_{n-1}] to
    the grid interval holding each cell's left edge (:func:`w_lookup`), so an
    atom's interval is found in O(1) plus a short forward scan.
    """
    n = atoms.shape[0]
    nw = wgrid.size
    K = atoms.shape[1]
    L = lut.size
    w0 = wgrid[0]
    scale = L / (wgrid[nw - 1] - w0)
    for l in prange(n):
        for q in range(nw):
            out[l, q] = 0.0
        for k in range(K):
            a = atoms[l, k]
            p = probs[l, k]
            if p == 0.0:
                continue
            if a <= w0:
                out[l, 0] += p
                continue
            if a >= wgrid[nw - 1]:
                out[l, nw - 1] += p
                continue
            cell = int((a - w0) * scale)
            if cell >= L:
                cell = L - 1
            lo = lut[cell]
            while wgrid[lo + 1] <= a:  # wgrid[lo] <= a < wgrid[lo + 1]
                lo += 1
            hi = lo + 1
            psi = (a - wgrid[lo]) / (wgrid[hi] - wgrid[lo])
            out[l, lo] += p * (1.0 - psi)
            out[l, hi] += p * psi


def w_lookup(wgrid: np.ndarray, n_cells: int = 4096) -> np.ndarray:
    """For :func:`w_transition`: interval index (0..n-2) of each uniform cell's left edge."""
    edges = wgrid[0] + (wgrid[-1] - wgrid[0]) * np.arange(n_cells) / n_cells
    return np.clip(np.searchsorted(wgrid, edges, side="right") - 1, 0, wgrid.size - 2).astype(np.int64)


@jit(parallel=True)
def bellman_step(ev, money, lam_c, cq, cphi, sk, stheta, slo, shi, out_v, out_arg, store_arg):
    """One backward step: out_v[l, j, i] = min over (mode m, control u) of

        money[l, m, u] + lam_c[j, m] + EV_l(s_i + Δs(u), c'(c_j, m)),

    where ``ev`` (n_w, n_c, n_s) already holds E_z V_{t+1} on the w grid (for
    SDPO, n_w = 1 and ev = V_{t+1}), c' lies at PM10 index cq[j, m] + cphi[j, m]
    and s' at SoC index i + sk[u] + stheta[u], feasible for slo[u] <= i <= shi[u].
    ``out_arg`` receives m * n_u + u of the first minimiser when store_arg.
    """
    nw, nc, ns = ev.shape
    nu = sk.size
    for r in prange(nw * nc):
        l = r // nc
        j = r % nc
        best = out_v[l, j]
        for i in range(ns):
            best[i] = np.inf
        arg = np.full(ns, -1, dtype=np.int16)
        row = np.empty(ns + 1)
        for m in range(2):
            q = cq[j, m]
            phi = cphi[j, m]
            e0 = ev[l, q]
            e1 = ev[l, q + 1]
            for i in range(ns):
                row[i] = (1.0 - phi) * e0[i] + phi * e1[i]
            row[ns] = row[ns - 1]  # read with weight 0 only (θ = 0 at the top bound)
            for u in range(nu):
                lo = slo[u]
                hi = shi[u]
                if hi < lo:
                    continue
                base = money[l, m, u] + lam_c[j, m]
                th = stheta[u]
                w0 = 1.0 - th
                rv = row[lo + sk[u]:]
                bv = best[lo:]
                n = hi - lo + 1
                if store_arg:
                    av = arg[lo:]
                    code = np.int16(m * nu + u)
                    for ii in range(n):  # unconditional stores (selects): the loop vectorizes
                        v = base + w0 * rv[ii] + th * rv[ii + 1]
                        b = bv[ii]
                        better = v < b
                        av[ii] = code if better else av[ii]
                        bv[ii] = v if better else b
                else:
                    for ii in range(n):
                        v = base + w0 * rv[ii] + th * rv[ii + 1]
                        b = bv[ii]
                        bv[ii] = v if v < b else b
        if store_arg:
            for i in range(ns):
                out_arg[l, j, i] = arg[i]


@jit(parallel=True)
def bellman_mode_step(ev, money, lam_c, cq, cphi, sk, stheta, slo, shi, modes, out_v, out_arg, store_arg):
    """:func:`bellman_step` for each next mode state k, one mode each: out_v[k, l, j, i] = min over u of

        money[l, m, u] + lam_c[j, m] + EV_k,l(s_i + Δs(u), c'(c_j, m)),    m = modes[k],

    the inner minima of the recursion with the mode in the state (ems_core.sdp.solve),
    where each next mode state k has its own ``ev[k]`` (K, n_w, n_c, n_s). One
    parallel region over (k, l, j) per step, not one per mode state. Same loop, same
    order, same first-minimiser rule as :func:`bellman_step`; ``out_arg`` receives m * n_u + u.
    """
    K, nw, nc, ns = ev.shape
    nu = sk.size
    for r in prange(K * nw * nc):
        k = r // (nw * nc)
        l = (r // nc) % nw
        j = r % nc
        m = modes[k]
        best = out_v[k, l, j]
        for i in range(ns):
            best[i] = np.inf
        arg = np.full(ns, -1, dtype=np.int16)
        row = np.empty(ns + 1)
        q = cq[j, m]
        phi = cphi[j, m]
        e0 = ev[k, l, q]
        e1 = ev[k, l, q + 1]
        for i in range(ns):
            row[i] = (1.0 - phi) * e0[i] + phi * e1[i]
        row[ns] = row[ns - 1]  # read with weight 0 only (θ = 0 at the top bound)
        for u in range(nu):
            lo = slo[u]
            hi = shi[u]
            if hi < lo:
                continue
            base = money[l, m, u] + lam_c[j, m]
            th = stheta[u]
            w0 = 1.0 - th
            rv = row[lo + sk[u]:]
            bv = best[lo:]
            n = hi - lo + 1
            if store_arg:
                av = arg[lo:]
                code = np.int16(m * nu + u)
                for ii in range(n):
                    v = base + w0 * rv[ii] + th * rv[ii + 1]
                    b = bv[ii]
                    better = v < b
                    av[ii] = code if better else av[ii]
                    bv[ii] = v if better else b
            else:
                for ii in range(n):
                    v = base + w0 * rv[ii] + th * rv[ii + 1]
                    b = bv[ii]
                    bv[ii] = v if v < b else b
        if store_arg:
            for i in range(ns):
                out_arg[k, l, j, i] = arg[i]


@jit
def _bin(y, grid, step):
    """First i with grid[i] > y (0..n); O(1) when the grid is uniform with ``step`` > 0."""
    n = grid.size
    if step > 0.0:
        f = (y - grid[0]) / step
        if f < 0.0:
            return 0
        if f >= n - 1:
            return n if y >= grid[n - 1] else n - 1
        return int(f) + 1
    lo = 0
    hi = n
    while lo < hi:
        mid = (lo + hi) // 2
        if grid[mid] > y:
            hi = mid
        else:
            lo = mid + 1
    return lo


@jit
def online_decision(
    soc, pm10, ub_grid, ub_step, atoms, probs, vnext0, vnext1, mode_cost, mode_ok, wgrid, wlut,
    soc_lo, soc_h, pm10_lo, pm10_h, a_t, b_t, price, load, dt, rho_c, rho_d, soc_min, soc_max, pmin, pmax,
    lam, wear_dt, tie_rtol, out,
):
    """Best (u^b, mode) at one state against a discrete law of W_{t+1}: exhaustive search.

    Candidates: the points of ``ub_grid`` strictly inside the feasible power
    range (s' in [soc_min, soc_max] exactly), plus the two powers that bring
    s' onto a bound. ``vnext0``, ``vnext1`` are V_{t+1} on (n_w, n_c, n_s) of
    the state each mode leads to (the same array without the mode in the
    state); with n_w = 1 they do not depend on w (SDPO), otherwise they are
    interpolated at each atom in w (SDPA; ``wlut`` from :func:`w_lookup`).
    Mode m is searched only if ``mode_ok[m]``, and pays ``mode_cost[m]``
    (a switching cost); every power pays ``wear_dt·|u^b|`` (wear, € per kW
    for one step). Expected money: atoms binned once per mode on the
    (uniform, ``ub_step`` > 0) power grid, running sums, and a direct sum for
    the two bound powers: O(K) per decision. Writes (u^b, mode, value) into ``out``.

    Ties (:data:`ems_core.policies.DECISION_TIE_RTOL`, passed as ``tie_rtol``): the
    decision is the first candidate, in the order searched (mode 0 then 1; in a mode,
    the lower bound power, the grid powers upwards, the upper bound power), whose value
    is within ``tie_rtol`` (relative) of the minimum, so that two candidates equal up to
    rounding give the same decision on every machine.
    """
    nw, nc, ns = vnext0.shape
    nu = ub_grid.size
    K = atoms.size
    lo_u, hi_u = power_range_kw(soc, dt, rho_c, rho_d, soc_min, soc_max, pmin, pmax)
    # weights of the law on the w grid
    wvec = np.zeros(nw)
    if nw == 1:
        wvec[0] = 1.0
    else:
        L = wlut.size
        w0 = wgrid[0]
        scale = L / (wgrid[nw - 1] - w0)
        for k in range(K):
            a = atoms[k]
            p = probs[k]
            if p == 0.0:
                continue
            if a <= w0:
                wvec[0] += p
            elif a >= wgrid[nw - 1]:
                wvec[nw - 1] += p
            else:
                cell = int((a - w0) * scale)
                if cell >= L:
                    cell = L - 1
                lo = wlut[cell]
                while wgrid[lo + 1] <= a:
                    lo += 1
                psi = (a - wgrid[lo]) / (wgrid[lo + 1] - wgrid[lo])
                wvec[lo] += p * (1.0 - psi)
                wvec[lo + 1] += p * psi
    cand_v = np.empty(2 * (nu + 2))
    cand_u = np.empty(2 * (nu + 2))
    cand_m = np.empty(2 * (nu + 2), dtype=np.int64)
    n_cand = 0
    P = np.empty(nu + 1)
    S = np.empty(nu + 1)
    short = np.empty(nu)
    du = np.empty(nu)
    for i in range(nu):
        du[i] = dt * ub_grid[i]
    row = np.empty(ns)
    for m in range(2):
        if not mode_ok[m]:
            continue
        vnext = vnext0 if m == 0 else vnext1
        extra = mode_cost[m]
        lm = load[m]
        for i in range(nu + 1):
            P[i] = 0.0
            S[i] = 0.0
        x_lo = lm + dt * lo_u
        x_hi = lm + dt * hi_u
        sh_lo = 0.0
        sh_hi = 0.0
        for k in range(K):
            p = probs[k]
            if p == 0.0:
                continue
            a = atoms[k]
            j = _bin(a - lm, du, dt * ub_step)
            P[j] += p
            S[j] += p * a
            if x_lo > a:
                sh_lo += p * (x_lo - a)
            if x_hi > a:
                sh_hi += p * (x_hi - a)
        cp = 0.0
        cs = 0.0
        for i in range(nu):
            cp += P[i]
            cs += S[i]
            v = (lm + du[i]) * cp - cs
            short[i] = v if v > 0.0 else 0.0
        # E_w V_{t+1}(·, c') along SoC
        c1 = a_t[m] * pm10 + b_t[m]
        pos = (min(max(c1, pm10_lo), pm10_lo + pm10_h * (nc - 1)) - pm10_lo) / pm10_h
        q = min(int(np.floor(pos)), nc - 2)
        phi = pos - q
        for i in range(ns):
            acc = 0.0
            for l in range(nw):
                if wvec[l] != 0.0:
                    acc += wvec[l] * ((1.0 - phi) * vnext[l, q, i] + phi * vnext[l, q + 1, i])
            row[i] = acc
        lamc = lam * c1
        for i in range(-1, nu + 1):  # -1: the lower bound power, nu: the upper one
            if i == -1:
                u = lo_u
                sh = sh_lo
            elif i == nu:
                if not hi_u > lo_u:
                    continue
                u = hi_u
                sh = sh_hi
            else:
                u = ub_grid[i]
                if not (u > lo_u and u < hi_u):
                    continue
                sh = short[i]
            s1 = soc + soc_change_kwh(u, dt, rho_c, rho_d)
            ps = (min(max(s1, soc_lo), soc_lo + soc_h * (ns - 1)) - soc_lo) / soc_h
            qi = min(int(np.floor(ps)), ns - 2)
            th = ps - qi
            v = price * sh + lamc + (1.0 - th) * row[qi] + th * row[qi + 1]
            if extra != 0.0:  # without operating costs the sum is the paper's, bit for bit
                v += extra
            if wear_dt != 0.0:
                v += wear_dt * abs(u)
            cand_v[n_cand] = v
            cand_u[n_cand] = u
            cand_m[n_cand] = m
            n_cand += 1
    j = first_within_tolerance(cand_v[:n_cand], tie_rtol)
    if j < 0:  # no candidate (no mode allowed): the value is +inf
        out[0] = 0.0
        out[1] = 1
        out[2] = np.inf
    else:
        out[0] = cand_u[j]
        out[1] = cand_m[j]
        out[2] = cand_v[j]


expected_shortfall_serial = _serial_twin(expected_shortfall, "expected_shortfall_serial")
expected_money_modes_serial = _serial_twin(expected_money_modes, "expected_money_modes_serial")
w_transition_serial = _serial_twin(w_transition, "w_transition_serial")
bellman_step_serial = _serial_twin(bellman_step, "bellman_step_serial")
bellman_mode_step_serial = _serial_twin(bellman_mode_step, "bellman_mode_step_serial")


def pick(kernel, serial, work: int):
    """The parallel kernel for large work, its serial twin otherwise."""
    return kernel if work >= PARALLEL_MIN_WORK else serial
