"""SDPO and SDPA offline: backward induction of the Bellman equation, paper §IV-B.

SDPO, state x = (s, c), offline law μ_of (per-step discrete atoms)::

    V_T = 0,   V_t(s, c) = min_{u^b, m} G_t(u^b, m) + λ c'(c, m) + V_{t+1}(s'(s, u^b), c'(c, m))

SDPA, state (s, c, w), W_{t+1} | W_t = w from the conditional law::

    V_t(s, c, w) = min_{u^b, m} G_t(w, u^b, m) + λ c'(c, m) + (E_z V_{t+1})(s', c', w)

The factorizations that this module is built on:

1. The next physical state does not depend on the braking noise; only the
   money term does. So the expected money ``G_t(u, m) = p_{t+1} E[(Δ(d_{t+1}
   + u^v_m + u) − W_{t+1})^+]`` is tabulated once per (t, u, m) (per (t, w, u,
   m) for SDPA) by :func:`_kernels.expected_shortfall`, not once per state.
2. ``c'`` depends on (c, m) only and ``s'`` on (s, u) only: PM10 brackets are
   computed once per step, SoC shifts once per solve. With a uniform SoC
   grid, ``s' = s_i + Δs(u)`` sits at index ``i + k_u + θ_u`` for every i:
   interpolation along SoC is a fixed shift on a contiguous row.
3. Interpolation is linear in V, so for SDPA ``(E_z V_{t+1})(·, ·, w_l) =
   Σ_q M_t[l, q] V_{t+1}(·, ·, w_q)`` with an (n_w × n_w) matrix M_t (linear
   interpolation in w at the atoms of W_{t+1} | w_l, :func:`_kernels.w_transition`),
   applied once per step as one matrix product.

Operation count per step (n_s SoC, n_c PM10, n_w w, n_u powers, 2 modes, K atoms):

* SDPO: 2 n_c n_s (PM10 interpolation) + 2 n_u n_c n_s · 4 flops (two
  multiply-adds, compare, select) ≈ 8 n_u n_c n_s; tabulation 2 (K log n_u
  + n_u). On the paper grid (101 × 81, n_u = 41): ≈ 2.7 M flops per step,
  1.9 G for T = 720.
* SDPA: 2 n_w² n_c n_s (the matrix product) + n_w × the SDPO step;
  tabulation 2 n_w K (each atom binned in O(1) on the uniform u^b grid and
  on a lookup table of the w grid) + n_w (2 n_u + n_w). Paper grid with
  n_w = 30 and all K ≈ 5,000 residual samples: ≈ 96 M flops per step and
  0.3 M atom binnings, 69 G flops for T = 720.
* The straightforward loop (state × control × atom, interpolating V at
  every atom) costs n_w n_c n_s · 2 n_u · K · (8-point interpolation, ≈ 20
  flops): for K = 5,000 about 1.4·10^15 flops on the same grid; even with
  K = 20 atoms, ≈ 5.8·10^12, 85 times the factorized recursion.

Ties between controls are broken by the first minimiser in the order
(mode, u); values, not indices, are what two correct solvers share.

**Operating costs** (the station's switching cost K, minimum dwell d and wear
cost κ, docs/station.md). The wear cost κ |u| Δ depends on the control alone:
it is added to the tabulated money ``G_t(u, m)`` and changes nothing else.
Switching costs and the dwell make the last mode part of the state: with
``K > 0`` or ``d > 1`` the state gains k = m·d + r, the last mode m and the
steps r ∈ 0..d−1 for which it is still imposed (2d discrete states; the
values become (T+1, 2d, n_w, n_c, n_s)). A choice of mode m leads to the
next mode state k' = (m, r'), with r' = r − 1 when m is imposed, 0 when m
is kept freely and d − 1 after a switch. The factorization extends: for each
next mode state k', the inner minimum over the battery power

    H_t[k'](·) = min_u G_t(u, m) + λ c'(c, m) + (E) V_{t+1}[k'](s', c' [, w])

is a single-mode Bellman step, all 2d of them in one call
(:func:`_kernels.bellman_step`, one parallel region per step), and

    V_t[(p, r ≥ 1)] = H_t[(p, r − 1)],    V_t[(p, 0)] = min(H_t[(p, 0)], H_t[(1 − p, d − 1)] + K)

(keep on a tie). A step therefore costs 2d single-mode passes, d times the
two-mode pass without the mode state, plus 2d products with M_t for SDPA;
memory is 2d times the values. The day's first step has no previous mode:
its value is min_m V_0[(m, 0)] (no switch is paid and the first mode counts
as already held). Without operating costs the recursion is the paper's,
the same code and the same numbers as before they existed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from ems_core.dynamics import StageData, as_stage_data
from ems_core.sdp import _kernels
from ems_core.sdp.grids import Grids, interpolate, pm10_step, soc_shifts

# -- the laws the solvers accept (duck typing; ems_core.laws provides them) -------------


class DiscreteLawLike(Protocol):
    """μ_of: row t is the law of W_t (t = 0..T), atoms (T+1, K) and probabilities (T+1, K)."""

    atoms_kwh: np.ndarray
    probs: np.ndarray


class ConditionalLawLike(Protocol):
    atoms_kwh: np.ndarray  # (n, K)
    probs: np.ndarray  # (n, K)


class MarkovLawLike(Protocol):
    """μ_on / f^w: conditional(t, w_prev, n_atoms) is the law of W_t given W_{t-1} = w_prev."""

    def conditional(self, t: int, w_prev_kwh: np.ndarray, n_atoms: int | None = None) -> ConditionalLawLike: ...


#: Relative tolerance on Σ probs = 1 of a law handed to the solvers.
PROB_SUM_TOL = 1e-9


def _check_law_rows(atoms: np.ndarray, probs: np.ndarray, what: str) -> None:
    if atoms.shape != probs.shape:
        raise ValueError(f"{what}: atoms {atoms.shape} and probs {probs.shape} differ in shape")
    if not (np.all(np.isfinite(atoms)) and np.all(np.isfinite(probs))):
        raise ValueError(f"{what}: non-finite atoms or probabilities")
    if np.any(probs < 0) or np.any(np.abs(probs.sum(axis=-1) - 1.0) > PROB_SUM_TOL):
        raise ValueError(f"{what}: probabilities must be non-negative and sum to 1 per row")
    if np.any(atoms < 0):
        raise ValueError(f"{what}: braking atoms must be non-negative (kWh)")


@dataclass
class SdpResult:
    """Value functions of one solve, with what made them.

    ``values[t, l, j, i] = V_t(s_i, c_j, w_l)`` for t = 0..T (V_T = 0); SDPO has
    n_w = 1 (no w axis). ``policy[t, l, j, i]`` (optional, int16) is the code
    ``m * n_u + u`` of the first minimiser on the offline grids, −1 never.
    With the mode in the state (operating costs), both gain an axis after t:
    ``values[t, k, l, j, i]``, k = m·d + r (module doc).
    """

    kind: str  # "sdpo" | "sdpa"
    grids: Grids
    values: np.ndarray  # (T+1, n_w, n_c, n_s) float64
    policy: np.ndarray | None = None  # (T, n_w, n_c, n_s) int16
    timings: dict = field(default_factory=dict)  # tabulate_s, bellman_s, total_s (and load_s from a cache)
    key: str = ""  # hash of every input (cache key)
    from_cache: bool = False

    @property
    def n_steps(self) -> int:
        return self.values.shape[0] - 1

    @property
    def offline_time_s(self) -> float:
        return float(self.timings.get("total_s", np.nan))

    @property
    def n_mode_states(self) -> int:
        """2d with the mode in the state (values[t, k, ...]), 0 without."""
        return self.values.shape[1] if self.values.ndim == 5 else 0

    def value_at(self, t: int, soc_kwh, pm10_ugm3, w_kwh=None, mode_state: int | None = None) -> np.ndarray:
        """V_t interpolated at states (clamped to the grids).

        With the mode in the state, ``mode_state`` is k = m·d + r; None gives the
        value of the day's start, with no previous mode: min_m V_t[(m, 0)].
        """
        g = self.grids if self.kind == "sdpa" else self.grids.without_w()
        if not self.n_mode_states:
            return interpolate(g, self.values[t], soc_kwh, pm10_ugm3, w_kwh)
        if mode_state is not None:
            return interpolate(g, self.values[t, mode_state], soc_kwh, pm10_ugm3, w_kwh)
        d = self.n_mode_states // 2
        return np.minimum(interpolate(g, self.values[t, 0], soc_kwh, pm10_ugm3, w_kwh),
                          interpolate(g, self.values[t, d], soc_kwh, pm10_ugm3, w_kwh))

    def decode(self, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u^b kW, mode) of policy codes."""
        nu = self.grids.ub_kw.size
        codes = np.asarray(codes)
        return self.grids.ub_kw[codes % nu], codes // nu


# -- tabulation -------------------------------------------------------------------------


def _x_rows(data: StageData, grids: Grids, t: int) -> np.ndarray:
    """(2, n_u): grid energy before braking, Δ(d_{t+1} + u^v_m + u), increasing in u."""
    return data.load_kwh[t][:, None] + data.dt_h * grids.ub_kw[None, :]


def tabulate_sdpo(data: StageData, grids: Grids, law_of: DiscreteLawLike) -> np.ndarray:
    """G[t, m, u] = p_{t+1} E_{μ_of}[(Δ(d + u^v_m + u) − W_{t+1})^+], (T, 2, n_u)."""
    T = data.n_steps
    atoms = np.asarray(law_of.atoms_kwh, dtype=float)
    probs = np.asarray(law_of.probs, dtype=float)
    if atoms.ndim != 2 or atoms.shape[0] != T + 1:
        raise ValueError(f"μ_of must have T+1 = {T + 1} rows (row t: law of W_t), got atoms {atoms.shape}")
    _check_law_rows(atoms, probs, "μ_of")
    nu = grids.ub_kw.size
    x = np.empty((T, 2, nu))
    for t in range(T):
        x[t] = _x_rows(data, grids, t)
    out = np.empty((2 * T, nu))
    a2 = np.ascontiguousarray(np.repeat(atoms[1:], 2, axis=0))
    p2 = np.ascontiguousarray(np.repeat(probs[1:], 2, axis=0))
    k = _kernels.pick(_kernels.expected_shortfall, _kernels.expected_shortfall_serial, a2.size)
    k(x.reshape(2 * T, nu), a2, p2, out)
    return out.reshape(T, 2, nu) * data.price_eur_per_kwh[:, None, None]


def tabulate_sdpa_step(data: StageData, grids: Grids, law, t: int, n_atoms: int | None):
    """(G (n_w, 2, n_u), M (n_w, n_w), atoms, probs) for the transition t → t+1."""
    w = grids.w_kwh
    cond = law.conditional(t + 1, w, n_atoms)
    atoms = np.ascontiguousarray(cond.atoms_kwh, dtype=float)
    probs = np.ascontiguousarray(cond.probs, dtype=float)
    if atoms.ndim != 2 or atoms.shape[0] != w.size:
        raise ValueError(f"conditional({t + 1}, w grid) must return one row per w point, got {atoms.shape}")
    _check_law_rows(atoms, probs, f"conditional law at t={t + 1}")
    nw, nu = w.size, grids.ub_kw.size
    du = data.dt_h * grids.ub_kw
    steps = np.diff(du)
    du_step = float(steps[0]) if np.allclose(steps, steps[0], rtol=1e-12, atol=0) else 0.0
    G = np.empty((nw, 2, nu))
    work = 2 * atoms.size
    _kernels.pick(_kernels.expected_money_modes, _kernels.expected_money_modes_serial, work)(
        du, du_step, np.ascontiguousarray(data.load_kwh[t]), atoms, probs, G)
    M = np.empty((nw, nw))
    _kernels.pick(_kernels.w_transition, _kernels.w_transition_serial, 4 * atoms.size)(
        w, _kernels.w_lookup(w), atoms, probs, M)
    return G * data.price_eur_per_kwh[t], M, atoms, probs


@dataclass(frozen=True)
class SdpTables:
    """What the backward recursion consumes, tabulated from the laws."""

    kind: str
    money: np.ndarray  # SDPO (T, 2, n_u); SDPA (T, n_w, 2, n_u)
    wmap: np.ndarray | None  # SDPA (T, n_w, n_w)
    law_digest: str  # sha256 of the law arrays (SDPO) or of the tables (SDPA) the recursion consumes
    tabulate_s: float


def tabulate(data: StageData, grids: Grids, law, kind: str, n_atoms: int | None = None) -> SdpTables:
    import hashlib

    t0 = time.perf_counter()
    h = hashlib.sha256()
    if kind == "sdpo":
        money = tabulate_sdpo(data, grids, law)
        h.update(np.ascontiguousarray(law.atoms_kwh, float).tobytes())
        h.update(np.ascontiguousarray(law.probs, float).tobytes())
        wmap = None
    elif kind == "sdpa":
        if grids.w_kwh is None:
            raise ValueError("SDPA needs a w grid (Grids.w_kwh)")
        T, nw, nu = data.n_steps, grids.w_kwh.size, grids.ub_kw.size
        money = np.empty((T, nw, 2, nu))
        wmap = np.empty((T, nw, nw))
        for t in range(T):
            money[t], wmap[t], _, _ = tabulate_sdpa_step(data, grids, law, t, n_atoms)
        # the key covers what the recursion reads: a change of the law that leaves
        # these tables unchanged cannot change the values either
        h.update(money.tobytes())
        h.update(wmap.tobytes())
        h.update(repr(n_atoms).encode())
    else:
        raise ValueError(f"kind must be 'sdpo' or 'sdpa', got {kind!r}")
    add_wear(money, data, grids)  # κ is in the stage fingerprint, hence in every cache key
    return SdpTables(kind, money, wmap, h.hexdigest(), time.perf_counter() - t0)


def add_wear(money: np.ndarray, data: StageData, grids: Grids) -> None:
    """money[..., u] += κ |u| Δ, in place: the battery's wear is a cost of the control alone (none at κ = 0)."""
    if data.wear_cost_eur_per_kwh > 0:
        money += data.wear_cost_eur_per_kwh * data.dt_h * np.abs(grids.ub_kw)


# -- the backward recursion ----------------------------------------------------------------


def mode_table(data: StageData) -> np.ndarray:
    """The modes the Bellman step tries for each output state.

    Parameters
    ----------
    data : ems_core.dynamics.StageData
        Its switching cost and dwell say whether the mode is in the state.

    Returns
    -------
    ndarray (K, 2) bool
        Without the mode in the state, one row allowing both modes (the paper's
        recursion); with it, K = 2d rows, row k = m·d + r allowing mode m alone.
    """
    if not data.mode_in_state:
        return np.ones((1, 2), dtype=np.bool_)
    K, d = data.n_mode_states, data.min_dwell_steps
    modes = np.zeros((K, 2), dtype=np.bool_)
    modes[np.arange(K), np.arange(K) // d] = True  # mode state k = m·d + r is entered with mode m
    return modes


def backward(data: StageData, grids: Grids, tables: SdpTables, *, store_policy: bool = False):
    """Backward induction from V_T = 0.

    Parameters
    ----------
    data : ems_core.dynamics.StageData
        The stage arrays.
    grids : Grids
        The grids (the w grid is used only for SDPA tables).
    tables : SdpTables
        The tabulated laws, from :func:`tabulate`.
    store_policy : bool
        Whether to keep the first minimiser of every state.

    Returns
    -------
    values : ndarray
        V_t (€), (T+1, n_w, n_c, n_s), or (T+1, 2d, n_w, n_c, n_s) with the mode in the state.
    policy : ndarray or None
        The codes m · n_u + u (int16), with the shape of ``values`` less one step.
    seconds : float
        Wall time of the recursion.
    """
    T = data.n_steps
    shape = (grids if tables.kind == "sdpa" else grids.without_w()).shape
    if 2 * grids.ub_kw.size > np.iinfo(np.int16).max:
        raise ValueError("too many controls for int16 policy codes")
    modes = mode_table(data)
    values = np.empty((T + 1, modes.shape[0], *shape))
    values[T] = 0.0
    policy = np.empty((T, modes.shape[0], *shape), dtype=np.int16) if store_policy else None
    t0 = time.perf_counter()
    with _blas_threads(1):
        _backward_loop(data, grids, tables, modes, values, policy)
    seconds = time.perf_counter() - t0
    if not data.mode_in_state:  # the paper's state has no mode axis
        values = values.reshape(T + 1, *shape)
        policy = None if policy is None else policy.reshape(T, *shape)
    return values, policy, seconds


def _blas_threads(n: int):
    """Limit the BLAS pool during the recursion (why: docs/sdp.md, "Threads")."""
    try:
        from threadpoolctl import threadpool_limits

        return threadpool_limits(limits=n, user_api="blas")
    except ImportError:  # pragma: no cover
        import contextlib

        return contextlib.nullcontext()


def _backward_loop(data: StageData, grids: Grids, tables: SdpTables, modes: np.ndarray, values: np.ndarray,
                   policy: np.ndarray | None) -> None:
    """Fill values[t] (and policy[t]) for t = T−1..0, one Bellman step each, mode states combined after."""
    T, combine, store = data.n_steps, data.mode_in_state, policy is not None
    K, nw, nc, ns = values.shape[1:]
    sh = soc_shifts(data, grids)
    ev = np.empty((K, nw, nc, ns)) if tables.kind == "sdpa" else None
    H = np.empty((K, nw, nc, ns)) if combine else None
    H_arg = np.empty((K, nw, nc, ns), dtype=np.int16) if combine and store else None
    no_arg = np.empty((1, 1, 1, 1), dtype=np.int16)
    step = _kernels.pick(_kernels.bellman_step, _kernels.bellman_step_serial,
                         int(modes.sum()) * nw * nc * ns * grids.ub_kw.size)
    for t in range(T - 1, -1, -1):
        nxt = _expected_next(tables, values[t + 1], ev, t)
        money = tables.money[t] if tables.kind == "sdpa" else tables.money[t][None]
        out_arg = (H_arg if combine else policy[t]) if store else no_arg
        step(nxt, money, pm10_step(data, grids, t), sh, modes, H if combine else values[t], out_arg, store)
        if combine:
            _combine_modes(H, H_arg, data.min_dwell_steps, data.switch_cost_eur, values[t],
                           policy[t] if store else None)


def _expected_next(tables: SdpTables, v_next: np.ndarray, ev: np.ndarray | None, t: int) -> np.ndarray:
    """E_z V_{t+1} on the grids: V_{t+1} itself for SDPO, M_t V_{t+1}[k] per mode state k for SDPA (into ``ev``)."""
    if tables.kind != "sdpa":
        return v_next
    K, nw, nc, ns = v_next.shape
    for k in range(K):
        np.matmul(tables.wmap[t], v_next[k].reshape(nw, nc * ns), out=ev[k].reshape(nw, nc * ns))
    return ev


def _combine_modes(H: np.ndarray, H_arg: np.ndarray | None, d: int, switch_cost_eur: float, out_v: np.ndarray,
                   out_arg: np.ndarray | None) -> None:
    """V_t[(p, r ≥ 1)] = H[(p, r − 1)]; V_t[(p, 0)] = min(H[(p, 0)], H[(1 − p, d − 1)] + K), keeping on a tie."""
    for p in (0, 1):
        if d > 1:
            out_v[p * d + 1:(p + 1) * d] = H[p * d:(p + 1) * d - 1]
        keep, switch = H[p * d], H[(1 - p) * d + d - 1] + switch_cost_eur
        better = switch < keep
        out_v[p * d] = keep
        np.copyto(out_v[p * d], switch, where=better)
        if out_arg is not None:
            if d > 1:
                out_arg[p * d + 1:(p + 1) * d] = H_arg[p * d:(p + 1) * d - 1]
            out_arg[p * d] = H_arg[p * d]
            np.copyto(out_arg[p * d], H_arg[(1 - p) * d + d - 1], where=better)


def solve(
    problem,
    grids: Grids,
    law,
    kind: str,
    *,
    n_atoms: int | None = None,
    store_policy: bool = False,
) -> SdpResult:
    """Solve SDPO (``law`` = μ_of) or SDPA (``law`` with ``conditional``) without any cache."""
    data = as_stage_data(problem)
    t0 = time.perf_counter()
    tables = tabulate(data, grids, law, kind, n_atoms)
    values, policy, bellman_s = backward(data, grids, tables, store_policy=store_policy)
    timings = {"tabulate_s": tables.tabulate_s, "bellman_s": bellman_s, "total_s": time.perf_counter() - t0}
    g = grids if kind == "sdpa" else grids.without_w()
    return SdpResult(kind, g, values, policy, timings)


def solve_sdpo(problem, grids: Grids, law_of: DiscreteLawLike, *, store_policy: bool = False) -> SdpResult:
    """SDPO offline: V_t(s, c) on grids.soc × grids.pm10 with the per-step law μ_of."""
    return solve(problem, grids, law_of, "sdpo", store_policy=store_policy)


def solve_sdpa(problem, grids: Grids, law: MarkovLawLike, *, n_atoms: int | None = None,
               store_policy: bool = False) -> SdpResult:
    """SDPA offline: V_t(s, c, w) with W_{t+1} | W_t = w from ``law.conditional(t+1, w_grid, n_atoms)``."""
    return solve(problem, grids, law, "sdpa", n_atoms=n_atoms, store_policy=store_policy)


def policy_at(result: SdpResult, problem, law, t: int, *, n_atoms: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The offline policy at step t, recomputed from V_{t+1}.

    Parameters
    ----------
    result : SdpResult
        An SDPO or SDPA solve without the mode in the state.
    problem : ems_core.station.Station or ems_core.dynamics.StageData
        What was solved.
    law
        The law it was solved with (μ_of for SDPO, the conditional law for SDPA).
    t : int
        The step.
    n_atoms : int or None
        As in :func:`solve_sdpa`.

    Returns
    -------
    ub_kw, mode : ndarray (n_w, n_c, n_s)
        The first minimiser's battery power (kW) and mode at every grid state.
    """
    data = as_stage_data(problem)
    if result.n_mode_states:
        raise ValueError("policy_at maps a policy without the mode in the state; solve with store_policy=True "
                         "for one with it (policy[t, k] for each mode state k)")
    grids = result.grids
    nw, nc, ns = grids.shape
    if result.kind == "sdpa":
        money, M, _, _ = tabulate_sdpa_step(data, grids, law, t, n_atoms)
        ev = (M @ result.values[t + 1].reshape(nw, -1)).reshape(nw, nc, ns)
    else:
        money = tabulate_sdpo(data, grids, law)[t][None]
        ev = result.values[t + 1]
    money = np.array(money)
    add_wear(money, data, grids)
    v = np.empty((1, nw, nc, ns))
    arg = np.empty((1, nw, nc, ns), dtype=np.int16)
    _kernels.bellman_step(np.ascontiguousarray(ev)[None], np.ascontiguousarray(money), pm10_step(data, grids, t),
                          soc_shifts(data, grids), mode_table(data), v, arg, True)
    return result.decode(arg[0])


__all__: Sequence[str] = ("SdpResult", "SdpTables", "solve", "solve_sdpo", "solve_sdpa", "tabulate", "backward", "policy_at")
