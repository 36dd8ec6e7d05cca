"""SDPO and SDPA offline: the laws tabulated, then backward induction (paper §IV-B).

The recursions, their factorizations and costs, and the mode state: docs/sdp.md ("The
kernels", "Operation counts", "Switching cost, minimum dwell, battery wear").
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from ems_core.dynamics import StageData, as_stage_data
from ems_core.laws import PROB_SUM_TOL
from ems_core.sdp import _kernels
from ems_core.sdp.grids import Grids, interpolate, pm10_step, soc_shifts

# -- the laws the solvers accept (duck typing; ems_core.laws provides them) -------------


class DiscreteLawLike(Protocol):
    """μ_of: row t of ``atoms_kwh`` (kWh) and ``probs``, shape (T+1, K), is the law of W_t."""

    atoms_kwh: np.ndarray
    probs: np.ndarray


class ConditionalLawLike(Protocol):
    """Discrete laws, one per row (n, K): ``atoms_kwh`` (kWh) and ``probs``."""

    atoms_kwh: np.ndarray
    probs: np.ndarray


class MarkovLawLike(Protocol):
    """μ_on and f^w: ``conditional(t, w_prev, n_atoms)`` is the law of W_t given W_{t−1}, a row per w_prev."""

    def conditional(self, t: int, w_prev_kwh: np.ndarray, n_atoms: int | None = None) -> ConditionalLawLike: ...


def _check_law_rows(atoms: np.ndarray, probs: np.ndarray, what: str) -> None:
    """Refuse laws with mismatched shapes, non-finite or negative entries, or rows not summing to 1."""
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
    """The value functions of one solve, with what made them.

    ``values[t, l, j, i]`` is V_t(s_i, c_j, w_l) (€), V_T = 0, n_w = 1 for SDPO; ``policy`` holds
    the first minimiser's code m · n_u + u. With the mode in the state both gain an axis
    k = m·d + r after t.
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
        """T, the number of steps."""
        return self.values.shape[0] - 1

    @property
    def offline_time_s(self) -> float:
        """Seconds of the offline solve, NaN if unknown."""
        return float(self.timings.get("total_s", np.nan))

    @property
    def n_mode_states(self) -> int:
        """2d with the mode in the state, 0 without."""
        return self.values.shape[1] if self.values.ndim == 5 else 0

    def value_at(self, t: int, soc_kwh, pm10_ugm3, w_kwh=None, mode_state: int | None = None) -> np.ndarray:
        """V_t interpolated at states, clamped to the grids (€).

        Parameters
        ----------
        soc_kwh, pm10_ugm3, w_kwh : float or ndarray
            States (kWh, µg/m³, kWh; ``w_kwh`` for SDPA only); they broadcast.
        mode_state : int or None
            k = m·d + r with the mode in the state; None: the day's start, min_m V_t[(m, 0)].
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
        """The (u^b kW, mode) of policy codes m · n_u + u."""
        nu = self.grids.ub_kw.size
        codes = np.asarray(codes)
        return self.grids.ub_kw[codes % nu], codes // nu


# -- tabulation -------------------------------------------------------------------------


def tabulate_sdpo(data: StageData, grids: Grids, law_of: DiscreteLawLike) -> np.ndarray:
    """SDPO's expected money G[t, m, u] = p_{t+1} E_{μ_of}[(Δ(d_{t+1} + u^v_m + u) − W_{t+1})^+] (€).

    ``law_of`` has T+1 rows, row t the law of W_t; G has shape (T, 2, n_u).
    """
    T = data.n_steps
    atoms = np.asarray(law_of.atoms_kwh, dtype=float)
    probs = np.asarray(law_of.probs, dtype=float)
    if atoms.ndim != 2 or atoms.shape[0] != T + 1:
        raise ValueError(f"μ_of must have T+1 = {T + 1} rows (row t: law of W_t), got atoms {atoms.shape}")
    _check_law_rows(atoms, probs, "μ_of")
    nu = grids.ub_kw.size
    x = data.load_kwh[:, :, None] + data.dt_h * grids.ub_kw[None, None, :]  # Δ(d + u^v_m + u), increasing in u
    out = np.empty((2 * T, nu))
    a2 = np.ascontiguousarray(np.repeat(atoms[1:], 2, axis=0))
    p2 = np.ascontiguousarray(np.repeat(probs[1:], 2, axis=0))
    _kernels.expected_shortfall(np.ascontiguousarray(x.reshape(2 * T, nu)), a2, p2, out)
    return out.reshape(T, 2, nu) * data.price_eur_per_kwh[:, None, None]


def step_tables(data: StageData, grids: Grids, t: int, atoms: np.ndarray, probs: np.ndarray,
                next_w: np.ndarray, w_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The expected money and the w transition of step t → t+1.

    Parameters
    ----------
    atoms, probs : ndarray (n_w, K)
        W_{t+1} given w_l in row l (kWh, probabilities).
    next_w : ndarray (n_w, K)
        The next w at each atom (``atoms`` for SDPA; the next level for SDPL).
    w_grid : ndarray (n_w,)

    Returns
    -------
    G : ndarray (n_w, 2, n_u)
        Expected money (€).
    M : ndarray (n_w, n_w)
        Interpolation weights of E_z V(·, w') in w.
    """
    nw, nu = w_grid.size, grids.ub_kw.size
    du = data.dt_h * grids.ub_kw
    steps = np.diff(du)
    du_step = float(steps[0]) if np.allclose(steps, steps[0], rtol=1e-12, atol=0) else 0.0
    G = np.empty((nw, 2, nu))
    _kernels.expected_money_modes(du, du_step, np.ascontiguousarray(data.load_kwh[t]), atoms, probs, G)
    M = np.empty((nw, nw))
    _kernels.w_transition(w_grid, _kernels.w_lookup(w_grid), next_w, probs, M)
    return G * data.price_eur_per_kwh[t], M


def tabulate_sdpa_step(data: StageData, grids: Grids, law: MarkovLawLike, t: int, n_atoms: int | None):
    """SDPA's (G, M, atoms, probs) of step t → t+1 (:func:`step_tables`), from ``law.conditional(t + 1, w grid, n_atoms)``."""
    w = grids.w_kwh
    cond = law.conditional(t + 1, w, n_atoms)
    atoms = np.ascontiguousarray(cond.atoms_kwh, dtype=float)
    probs = np.ascontiguousarray(cond.probs, dtype=float)
    if atoms.ndim != 2 or atoms.shape[0] != w.size:
        raise ValueError(f"conditional({t + 1}, w grid) must return one row per w point, got {atoms.shape}")
    _check_law_rows(atoms, probs, f"conditional law at t={t + 1}")
    G, M = step_tables(data, grids, t, atoms, probs, atoms, w)
    return G, M, atoms, probs


@dataclass(frozen=True)
class SdpTables:
    """What the backward recursion consumes, tabulated from the laws."""

    kind: str  # "sdpo" | "sdpa"
    money: np.ndarray  # SDPO (T, 2, n_u); SDPA (T, n_w, 2, n_u), €
    wmap: np.ndarray | None  # SDPA (T, n_w, n_w)
    law_digest: str  # sha256 of the law arrays (SDPO) or of the tables (SDPA) the recursion consumes
    tabulate_s: float


def tabulate(data: StageData, grids: Grids, law, kind: str, n_atoms: int | None = None) -> SdpTables:
    """Tabulate the expected money of every step (and SDPA's w transitions), wear included.

    Parameters
    ----------
    law : DiscreteLawLike or MarkovLawLike
        μ_of for SDPO, the conditional law for SDPA.
    kind : {"sdpo", "sdpa"}
    n_atoms : int or None
        SDPA: passed to ``law.conditional``.
    """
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
    """Add the wear κ |u| Δ (€) of each offline power to ``money`` (..., n_u), in place."""
    if data.wear_cost_eur_per_kwh > 0:
        money += data.wear_cost_eur_per_kwh * data.dt_h * np.abs(grids.ub_kw)


# -- the backward recursion ----------------------------------------------------------------


def mode_table(data: StageData) -> np.ndarray:
    """The modes the Bellman step tries per output state, a (K, 2) bool array.

    Without the mode in the state one row of both modes; with it K = 2d rows, row m·d + r allowing m alone.
    """
    if not data.mode_in_state:
        return np.ones((1, 2), dtype=np.bool_)
    K, d = data.n_mode_states, data.min_dwell_steps
    modes = np.zeros((K, 2), dtype=np.bool_)
    modes[np.arange(K), np.arange(K) // d] = True  # mode state k = m·d + r is entered with mode m
    return modes


def backward(data: StageData, grids: Grids, tables: SdpTables, *, store_policy: bool = False):
    """Backward induction from V_T = 0.

    Returns
    -------
    values : ndarray
        V_t (€), (T+1, n_w, n_c, n_s), or (T+1, 2d, n_w, n_c, n_s) with the mode in the state.
    policy : ndarray or None
        Codes m · n_u + u (int16) of the first minimisers if ``store_policy``, one step fewer.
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
    """Limit the BLAS pool during the recursion (docs/sdp.md, "Threads")."""
    try:
        from threadpoolctl import threadpool_limits

        return threadpool_limits(limits=n, user_api="blas")
    except ImportError:  # pragma: no cover
        import contextlib

        return contextlib.nullcontext()


def _backward_loop(data: StageData, grids: Grids, tables: SdpTables, modes: np.ndarray, values: np.ndarray,
                   policy: np.ndarray | None) -> None:
    """Fill values[t] (and policy[t]) for t = T−1..0, mode states combined after each step."""
    T, combine, store = data.n_steps, data.mode_in_state, policy is not None
    K, nw, nc, ns = values.shape[1:]
    sh = soc_shifts(data, grids)
    ev = np.empty((K, nw, nc, ns)) if tables.kind == "sdpa" else None
    H = np.empty((K, nw, nc, ns)) if combine else None
    H_arg = np.empty((K, nw, nc, ns), dtype=np.int16) if combine and store else None
    no_arg = np.empty((1, 1, 1, 1), dtype=np.int16)
    step = _kernels.bellman_for(int(modes.sum()) * nw * nc * ns * grids.ub_kw.size)
    for t in range(T - 1, -1, -1):
        nxt = _expected_next(tables, values[t + 1], ev, t)
        money = tables.money[t] if tables.kind == "sdpa" else tables.money[t][None]
        out_arg = (H_arg if combine else policy[t]) if store else no_arg
        step(nxt, money, pm10_step(data, grids, t), sh, modes, H if combine else values[t], out_arg, store)
        if combine:
            _combine_modes(H, H_arg, data.min_dwell_steps, data.switch_cost_eur, values[t],
                           policy[t] if store else None)


def _expected_next(tables: SdpTables, v_next: np.ndarray, ev: np.ndarray | None, t: int) -> np.ndarray:
    """E_z V_{t+1}: V_{t+1} for SDPO, M_t V_{t+1}[k] per mode state for SDPA (into ``ev``)."""
    if tables.kind != "sdpa":
        return v_next
    K, nw, nc, ns = v_next.shape
    for k in range(K):
        np.matmul(tables.wmap[t], v_next[k].reshape(nw, nc * ns), out=ev[k].reshape(nw, nc * ns))
    return ev


def _combine_modes(H: np.ndarray, H_arg: np.ndarray | None, d: int, switch_cost_eur: float, out_v: np.ndarray,
                   out_arg: np.ndarray | None) -> None:
    """V_t[(p, r ≥ 1)] = H[(p, r − 1)], V_t[(p, 0)] = min(H[(p, 0)], H[(1 − p, d − 1)] + K), keep on a tie."""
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


def solve(problem, grids: Grids, law, kind: str, *, n_atoms: int | None = None,
          store_policy: bool = False) -> SdpResult:
    """Solve SDPO or SDPA offline, without a cache.

    Parameters
    ----------
    problem : ems_core.station.Station or ems_core.dynamics.StageData
    law : DiscreteLawLike or MarkovLawLike
        μ_of for SDPO, the conditional law for SDPA.
    kind : {"sdpo", "sdpa"}
    n_atoms : int or None
        SDPA: passed to ``law.conditional``.
    store_policy : bool
        Keep the first minimiser of every state.
    """
    data = as_stage_data(problem)
    t0 = time.perf_counter()
    tables = tabulate(data, grids, law, kind, n_atoms)
    values, policy, bellman_s = backward(data, grids, tables, store_policy=store_policy)
    timings = {"tabulate_s": tables.tabulate_s, "bellman_s": bellman_s, "total_s": time.perf_counter() - t0}
    g = grids if kind == "sdpa" else grids.without_w()
    return SdpResult(kind, g, values, policy, timings)


def solve_sdpo(problem, grids: Grids, law_of: DiscreteLawLike, *, store_policy: bool = False) -> SdpResult:
    """SDPO offline: V_t(s, c) with the per-step law μ_of (:func:`solve`)."""
    return solve(problem, grids, law_of, "sdpo", store_policy=store_policy)


def solve_sdpa(problem, grids: Grids, law: MarkovLawLike, *, n_atoms: int | None = None,
               store_policy: bool = False) -> SdpResult:
    """SDPA offline: V_t(s, c, w) with ``law.conditional(t + 1, w grid, n_atoms)`` (:func:`solve`)."""
    return solve(problem, grids, law, "sdpa", n_atoms=n_atoms, store_policy=store_policy)


def policy_at(result: SdpResult, problem, law, t: int, *, n_atoms: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The offline policy at step t, recomputed from V_{t+1} of a solve without the mode in the state.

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
