"""The deterministic problem (the paper's equation detproblem) over a horizon, as a MILP.

From step ``t0``, with the state ``(s, c)`` known and a braking forecast
``b̃_{t0+1..t0+h}`` (kWh per step), over ``j = 0..h-1`` (absolute step
``t = t0 + j``)::

    min   Σ_j  p_{t+1} e_j + λ c_{j+1}                                   (Σ L_t)
    s.t.  s_{j+1} = s_j + Δ (ρ_c u⁺_j + u⁻_j / ρ_d)                       (sdyndis)
          c_{j+1} = A⁰_t c_j + B⁰_t + g (c^o_{t+1} y_j − a_j)             (cdyndis)
          e_j ≥ Δ (d_{t+1} + u^v_low + (u^v_high − u^v_low) y_j + u⁺_j + u⁻_j) − b̃_{t+1},  e_j ≥ 0
          a_j = y_j c_j  through the big-M / McCormick rows below
          s_min ≤ s_{j+1} ≤ s_max,   0 ≤ u⁺_j ≤ ū,   u_ ≤ u⁻_j ≤ 0,   y_j ∈ {0, 1}

``y_j = 1`` is the high airflow. ``A⁰, B⁰`` are the low-mode coefficients of
:func:`ems_core.dynamics.pm10_coefficients`; the high mode differs by
``A¹ = A⁰ − g``, ``B¹ = B⁰ + g c^o`` with ``g = Δ ρ_v (u^v_high − u^v_low) / v``,
which is how the paper's product ``u^v_t · c_t`` appears. ``e_j`` is the grid
energy's positive part ``(E^r_{t+1})^+``: a variable bounded below by the
balance, exact at the optimum because its price is positive.

The product ``a_j = y_j c_j`` (appendix B of the paper) is linearized with
bounds ``c̲_j ≤ c_j ≤ c̄_j``::

    c̲_j y_j ≤ a_j ≤ c̄_j y_j,     c_j − c̄_j (1 − y_j) ≤ a_j ≤ c_j − c̲_j (1 − y_j)

With ``c̲ = 0, c̄ = C̄`` these are the paper's rows (``bounds="bigm"``); with
the per-step reachable envelope (:func:`pm10_envelope`, ``bounds="envelope"``,
the default) they are McCormick's rows on tighter bounds. For a binary ``y``
both give ``a_j = y_j c_j`` exactly. ``a_0`` needs no rows: ``c_0`` is data.

``C̄`` (:func:`pm10_upper_bound`): the Euler map ``c ↦ A c + B`` with
``0 < A < 1`` satisfies ``A c + B ≤ max(c, B / (1 − A))``, so by induction no
control ever takes ``c`` above ``max(c_0, max_{t,m} B[t,m] / (1 − A[t,m]))``,
the highest steady state of any step and mode (the low airflow at the peak).

The split ``u^b = u⁺ + u⁻`` drops the complementarity ``u⁺ u⁻ = 0`` as the
paper does: both nonzero at once moves no more energy than the net power and
loses some in the round trip, so it never lowers the cost. It can *tie*
(found: at night, when braking would be wasted anyway, PuLP's HiGHS returned
61 kW both ways in one step), so the solver's objective carries a tiny
tie-break ``ε Δ (u⁺ − u⁻)`` (:data:`THROUGHPUT_PENALTY_EUR_PER_KWH`) that makes
the complementary split strictly better; :attr:`Plan.complementarity_kw`
measures what is left and the controllers apply the net power ``u⁺ + u⁻``.

Ventilation blocks: ``y`` may be shared by blocks of ``block_steps`` steps
(one binary a block, counted from ``t0``), the lever measured by ``benchmarks/bench_mpc.py``;
a tuple gives the block lengths (the last one repeated), e.g. ``(5, 5, 10)``.
``block_steps=1`` is the paper's problem.

Operable policies (issue 13): the station's switching cost ``σ``
(``ventilation.switch_cost_eur``), minimum dwell ``d`` (``ventilation.min_dwell_steps``)
and battery wear cost ``w`` (``battery.wear_cost_eur_per_kwh``) add to the objective
and the rows, with ``v_j = y_{block(j)}`` the mode of step ``j`` and ``v_{-1}`` the
mode the controller played at ``t0 − 1`` (:attr:`HorizonData.prev_mode`; none at the
day's first step, where no switch is charged and no dwell binds)::

    + σ Σ z_k + w Δ Σ_j (u⁺_j − u⁻_j)
    z_k ≥ v_t − v_{t−1},  z_k ≥ v_{t−1} − v_t                (t: first step of block k, k ≥ 1; and t = 0)
    v_t − v_{t−1} ≤ v_τ,  v_{t−1} − v_t ≤ 1 − v_τ           (τ = t..min(t+d−1, h−1): min-up, min-down)
    v_j = v_{-1}                                           (j < held_steps: the dwell carried in)

Within a block ``v`` is constant, so only block boundaries get a ``z_k`` and dwell
rows (:func:`mode_rows`). ``z_k ∈ [0, 1]`` is continuous: for binary ``y`` and
``σ > 0`` the minimum puts it at ``|v_t − v_{t−1}|``, so it is binary at every
integer point without being branched on. ``held_steps = max(0, d − k)`` when
the mode in force at ``t0`` has been held ``k`` steps (the dwell of a switch
made before the horizon). The wear term is the tie-break's throughput with a
real price: with ``w > 0`` the complementary split is strictly better, and
``w Δ (u⁺ − u⁻) = w Δ |u^b|``. With ``σ = 0``, ``d = 1`` and ``w = 0`` (the
paper's model, the defaults) none of this is built: the model is the one above,
unchanged.

Two back ends solve the same model: :func:`solve_pulp` (the readable PuLP
model; CBC or PuLP's HiGHS interface, the reference formulation) and
:mod:`ems_core.mpc.highs` (the same rows as arrays, straight into highspy).
:mod:`ems_core.mpc.enumdp` solves the block problem exactly without a MILP
solver (every ventilation schedule, the battery by convex piecewise-linear
dynamic programming), the fast path. Tests check that they all agree.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ems_core import dynamics
from ems_core.station import Station

#: ε of the tie-break: the solver's objective adds ε Δ (u⁺ − u⁻), the energy through the
#: battery. Without it, charging and discharging at once ties with the net power whenever
#: braking is wasted anyway (seen: 61 kW both ways at night with PuLP's HiGHS), and the
#: plan's SoC then differs from what the net power gives. 1e-6 €/kWh on at most ~300 kWh
#: a day through the battery is < 3e-4 € a day, under any MIP gap we use; Plan.objective
#: excludes it (it is Σ L_t only).
THROUGHPUT_PENALTY_EUR_PER_KWH = 1e-6

#: Solver statuses of a :class:`Plan`.
OPTIMAL = "optimal"  # proved within the requested gap
FEASIBLE = "feasible"  # stopped (time limit) with an incumbent
FAILED = "failed"  # no solution: the controller falls back


def pm10_upper_bound(station: Station, pm10_0_ugm3: float | None = None) -> float:
    """C̄ (µg/m³): a bound on c_t valid for every control and step (module doc)."""
    A, B = dynamics.pm10_coefficients(station)
    if np.any(A <= 0) or np.any(A >= 1):
        raise ValueError("the PM10 Euler map needs 0 < A < 1 for C̄ (Δ too large for the air change rate?)")
    c0 = station.air.initial_pm10_ugm3 if pm10_0_ugm3 is None else pm10_0_ugm3
    return float(max(c0, np.max(B / (1.0 - A))))


def pm10_envelope(station: Station, t0: int, h: int, pm10_0_ugm3: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-step bounds (c̲_j, c̄_j), j = 0..h, of c_{t0+j} from c_{t0}, over every ventilation schedule.

    Both ends are attained by some schedule (:func:`ems_core.dynamics.pm10_reachable_steps`).
    """
    A, B = dynamics.pm10_coefficients(station)
    if not (0 <= t0 and t0 + h <= A.shape[0]):
        raise ValueError(f"steps {t0}..{t0 + h} outside the day (T = {A.shape[0]})")
    lo, hi = np.empty(h + 1), np.empty(h + 1)
    c0 = float(pm10_0_ugm3)
    dynamics.pm10_reachable_steps(A, B, int(t0), c0, c0, lo, hi)
    return lo, hi


def block_map(h: int, lengths) -> np.ndarray:
    """Index of the ventilation binary of each of the h steps; ``lengths`` are the block sizes, the last repeated.

    ``(10,)``: blocks of 10; ``(5, 5, 10)``: 5, 5, then 10, 10, ... (the first blocks as long
    as the re-planning step, the far ones coarser).
    """
    lengths = [int(b) for b in lengths]
    out = np.empty(h, dtype=np.int64)
    j, k = 0, 0
    while j < h:
        n = lengths[min(k, len(lengths) - 1)]
        out[j : j + n] = k
        j, k = j + n, k + 1
    return out


@lru_cache(maxsize=64)
def _block_map_cached(h: int, lengths: tuple) -> np.ndarray:
    out = block_map(h, lengths)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class HorizonData:
    """One deterministic problem: the horizon's own numbers, and the station's record it reads."""

    t0: int  # first decision step
    h: int  # number of decision steps (truncated at T)
    soc0_kwh: float  # s_{t0}
    pm10_0_ugm3: float  # c_{t0}
    braking_kwh: np.ndarray  # (h,) forecast b̃_{t0+1..t0+h}
    price: np.ndarray  # (h,) p_{t+1} (€/kWh), a view of stage.price_eur_per_kwh
    base_load_kwh: np.ndarray  # (h,) Δ (d_{t+1} + u^v_low), a view of stage.load_kwh[:, 0]
    vent_extra_kwh: float  # Δ (u^v_high − u^v_low)
    A0: np.ndarray  # (h,) low-mode A[t, 0], a view of stage.pm10_a
    B0: np.ndarray  # (h,) low-mode B[t, 0]
    gco: np.ndarray  # (h,) g c^o_{t+1} = B[t, 1] − B[t, 0]
    g: float  # A[t0, 0] − A[t0, 1] = Δ ρ_v (u^v_high − u^v_low) / v (dimensionless)
    pm10_lo: np.ndarray  # (h+1,) c̲_j used in the linearization
    pm10_hi: np.ndarray  # (h+1,) c̄_j
    block: np.ndarray  # (h,) index of the ventilation binary of step j
    n_blocks: int
    stage: dynamics.StageData  # the station: battery (stage.battery), λ (pm10_price), σ, d, w
    throughput_penalty: float = 0.0  # ε (€/kWh through the battery, either way): the tie-break below
    prev_mode: int = -1  # v_{-1}: mode of step t0 − 1 (0 low, 1 high); −1: none (day's first step; σ = 0, d = 1)
    held_steps: int = 0  # steps j < held_steps must keep prev_mode (the dwell carried in from before t0)

    @property
    def mode_costs(self) -> bool:
        """Switching charged or constrained: the model has the rows of :func:`mode_rows`."""
        return self.stage.mode_in_state

    @property
    def battery_penalty(self) -> float:
        """€ per kWh through the battery in the solver's objective: the tie-break ε plus the wear cost w."""
        if self.stage.wear_cost_eur_per_kwh:
            return self.throughput_penalty + self.stage.wear_cost_eur_per_kwh
        return self.throughput_penalty

    @property
    def held_blocks(self) -> int:
        """Blocks 0..held_blocks−1 hold a step j < held_steps: their binary is fixed to prev_mode."""
        return int(self.block[self.held_steps - 1]) + 1 if self.held_steps > 0 else 0


def horizon_data(station: Station, t0: int, h: int, soc0_kwh: float, pm10_0_ugm3: float, braking_kwh, *,
                 block_steps: int | tuple[int, ...] = 1, bounds: str = "envelope",
                 throughput_penalty: float = THROUGHPUT_PENALTY_EUR_PER_KWH, prev_mode: int | None = None,
                 steps_in_mode: int | None = None) -> HorizonData:
    """The deterministic problem from step ``t0`` over ``min(h, T − t0)`` steps.

    Parameters
    ----------
    station : Station
        Its record :func:`ems_core.dynamics.stage_data` is sliced, not copied.
    t0, h : int
        First decision step and horizon (steps).
    soc0_kwh, pm10_0_ugm3 : float
        The state at ``t0`` (kWh, µg/m³).
    braking_kwh : array_like
        At least ``min(h, T − t0)`` forecast values b̃_{t0+1}, ... (kWh, ≥ 0).
    block_steps : int or tuple of int
        Ventilation block lengths, the last repeated (:func:`block_map`).
    bounds : str
        ``"envelope"`` (per-step McCormick bounds) or ``"bigm"`` (the paper's 0 ≤ c ≤ C̄).
    throughput_penalty : float
        ε (€ per kWh through the battery).
    prev_mode, steps_in_mode : int or None
        The mode played at ``t0 − 1`` (``None`` at the day's first step) and how many steps it has
        been held (``None``: long enough for any dwell), as :meth:`ems_core.policies.Policy.observe_mode`
        gives them; ignored when the station charges and constrains no switch.

    Returns
    -------
    HorizonData
    """
    stage = dynamics.stage_data(station)
    T = stage.n_steps
    if not 0 <= t0 < T:
        raise ValueError(f"t0 must lie in [0, {T}), got {t0}")
    if stage.mode_in_state:
        prev, held = _carried_in(t0, prev_mode, steps_in_mode, stage.min_dwell_steps)
    else:
        prev, held = -1, 0
    lengths = _block_lengths(block_steps)
    h = int(min(h, T - t0))
    w = _forecast(braking_kwh, h)
    lo, hi = _pm10_bounds(station, stage, t0, h, float(pm10_0_ugm3), bounds)
    block = _block_map_cached(h, lengths)
    uv0, uv1 = station.ventilation.powers_kw
    return HorizonData(t0=t0, h=h, soc0_kwh=float(soc0_kwh), pm10_0_ugm3=float(pm10_0_ugm3), braking_kwh=w,
                       vent_extra_kwh=station.dt_h * (uv1 - uv0), pm10_lo=lo, pm10_hi=hi, block=block,
                       n_blocks=int(block[-1]) + 1, stage=stage, throughput_penalty=float(throughput_penalty),
                       prev_mode=prev, held_steps=min(held, h), **_stage_views(stage, t0, h))


def _stage_views(stage, t0: int, h: int) -> dict:
    """The per-step numbers of steps t0..t0+h−1 of :class:`HorizonData`: views of the StageData."""
    sl = slice(t0, t0 + h)
    A, B = stage.pm10_a, stage.pm10_b
    return dict(price=stage.price_eur_per_kwh[sl], base_load_kwh=stage.load_kwh[sl, 0], A0=A[sl, 0], B0=B[sl, 0],
                gco=B[sl, 1] - B[sl, 0], g=float(A[t0, 0] - A[t0, 1]))


def _block_lengths(block_steps) -> tuple:
    lengths = (block_steps,) if np.isscalar(block_steps) else tuple(block_steps)
    if not lengths or any(int(b) != b or b < 1 for b in lengths):
        raise ValueError(f"block_steps must be a positive integer or a sequence of them, got {block_steps!r}")
    return lengths


def _forecast(braking_kwh, h: int) -> np.ndarray:
    w = np.asarray(braking_kwh, dtype=float)[:h]
    if w.shape != (h,):
        raise ValueError(f"need {h} braking forecast values, got {np.asarray(braking_kwh).shape}")
    if not (w.min() >= 0.0 and w.max() < np.inf):  # NaN fails the first test
        raise ValueError("braking forecast must be finite and non-negative")
    return w


def _pm10_bounds(station: Station, stage, t0: int, h: int, c0: float, bounds: str) -> tuple[np.ndarray, np.ndarray]:
    """(c̲_j, c̄_j), j = 0..h, of the linearization: the reachable envelope or the paper's big-M box."""
    if bounds == "envelope":
        lo, hi = np.empty(h + 1), np.empty(h + 1)
        dynamics.pm10_reachable_steps(stage.pm10_a, stage.pm10_b, int(t0), c0, c0, lo, hi)  # pm10_envelope
        return lo, hi
    if bounds == "bigm":
        return np.zeros(h + 1), np.full(h + 1, pm10_upper_bound(station, c0))
    raise ValueError(f"bounds must be 'envelope' or 'bigm', got {bounds!r}")


def _carried_in(t0: int, prev_mode, steps_in_mode, dwell: int) -> tuple[int, int]:
    """``(prev_mode, held_steps)`` of :class:`HorizonData` from the controller's state at ``t0``."""
    if prev_mode is None:
        if t0 > 0:
            raise ValueError(f"prev_mode is needed at t0 = {t0} > 0 when switching is charged or constrained "
                             "(a policy is told it by Policy.observe_mode before each decision)")
        return -1, 0
    if prev_mode not in (0, 1):
        raise ValueError(f"prev_mode must be 0 (low), 1 (high) or None, got {prev_mode!r}")
    if steps_in_mode is None:
        return int(prev_mode), 0
    if int(steps_in_mode) != steps_in_mode or steps_in_mode < 1:
        raise ValueError(f"steps_in_mode must be a whole number ≥ 1, got {steps_in_mode!r}")
    return int(prev_mode), max(0, dwell - int(steps_in_mode))


@dataclass(frozen=True, eq=False)  # compared and hashed by identity: one object per cached structure
class ModeRows:
    """The switching and dwell rows of a horizon, over the binaries ``y`` and the switch columns ``z``.

    Entry ``e`` puts ``coef[e]`` (±1) on column ``col[e]`` of ``y`` (``is_z[e]`` false) or of ``z``
    in row ``row[e]``; row ``r`` reads ``Σ coef · var + p_coef[r] · v_{-1} ∈ [lo[r], up[r]]``, the
    previous mode being data. ``z_block[i]``: the block whose first step ``z_i`` counts a switch into.
    """

    n_rows: int
    z_block: np.ndarray
    row: np.ndarray
    col: np.ndarray
    is_z: np.ndarray
    coef: np.ndarray
    lo: np.ndarray
    up: np.ndarray
    p_coef: np.ndarray

    def bounds(self, prev_mode: int) -> tuple[np.ndarray, np.ndarray]:
        """Row bounds of ``Σ coef · var`` with the previous mode moved to the right-hand side."""
        p = float(max(prev_mode, 0))
        return self.lo - self.p_coef * p, self.up - self.p_coef * p


def mode_rows(data: HorizonData) -> ModeRows:
    """The rows of the module doc for ``data`` (cached on the block map, σ > 0, v_{-1} known and d)."""
    return _mode_rows(data.h, tuple(int(b) for b in data.block), data.stage.switch_cost_eur > 0.0, data.prev_mode >= 0,
                      int(data.stage.min_dwell_steps))


@lru_cache(maxsize=64)
def _mode_rows(h: int, block: tuple, switch: bool, has_prev: bool, dwell: int) -> ModeRows:
    blk = np.asarray(block, dtype=np.int64)
    nb = int(blk[-1]) + 1
    starts = np.searchsorted(blk, np.arange(nb))
    inf = np.inf
    rows: list[tuple[list[tuple[int, bool, float]], float, float, float]] = []  # (terms, lo, up, p_coef)
    z_block = ([0] if has_prev else []) + list(range(1, nb)) if switch else []
    for i, k in enumerate(z_block):
        if k == 0:  # z − v_0 + v_{-1} ≥ 0,  z + v_0 − v_{-1} ≥ 0
            rows.append(([(i, True, 1.0), (0, False, -1.0)], 0.0, inf, 1.0))
            rows.append(([(i, True, 1.0), (0, False, 1.0)], 0.0, inf, -1.0))
        else:
            rows.append(([(i, True, 1.0), (k, False, -1.0), (k - 1, False, 1.0)], 0.0, inf, 0.0))
            rows.append(([(i, True, 1.0), (k, False, 1.0), (k - 1, False, -1.0)], 0.0, inf, 0.0))
    if dwell > 1:
        for k in range(0 if has_prev else 1, nb):
            last = int(blk[min(int(starts[k]) + dwell - 1, h - 1)])
            for k2 in range(k + 1, last + 1):  # τ in blocks after k (τ in block k gives a void row)
                if k == 0:  # v_0 − v_{-1} ≤ v_τ,  v_{-1} − v_0 ≤ 1 − v_τ
                    rows.append(([(0, False, 1.0), (k2, False, -1.0)], -inf, 0.0, -1.0))
                    rows.append(([(0, False, -1.0), (k2, False, 1.0)], -inf, 1.0, 1.0))
                else:
                    rows.append(([(k, False, 1.0), (k - 1, False, -1.0), (k2, False, -1.0)], -inf, 0.0, 0.0))
                    rows.append(([(k, False, -1.0), (k - 1, False, 1.0), (k2, False, 1.0)], -inf, 1.0, 0.0))
    r_idx = [r for r, (terms, *_) in enumerate(rows) for _ in terms]
    terms = [t for terms, *_ in rows for t in terms]
    out = ModeRows(
        n_rows=len(rows),
        z_block=np.array(z_block, dtype=np.int64),
        row=np.array(r_idx, dtype=np.int64),
        col=np.array([c for c, _, _ in terms], dtype=np.int64),
        is_z=np.array([z for _, z, _ in terms], dtype=bool),
        coef=np.array([a for _, _, a in terms], dtype=float),
        lo=np.array([lo for _, lo, _, _ in rows], dtype=float),
        up=np.array([up for _, _, up, _ in rows], dtype=float),
        p_coef=np.array([pc for *_, pc in rows], dtype=float),
    )
    for a in (out.z_block, out.row, out.col, out.is_z, out.coef, out.lo, out.up, out.p_coef):
        a.setflags(write=False)
    return out


def switch_count(data: HorizonData, mode) -> int:
    """Changes of mode in a plan's schedule, the one into step 0 included when v_{-1} is known."""
    m = np.asarray(mode, dtype=np.int64)
    n = int(np.count_nonzero(m[1:] != m[:-1]))
    return n + int(data.prev_mode >= 0 and m.size > 0 and m[0] != data.prev_mode)


@dataclass(frozen=True)
class Plan:
    """A solution of the deterministic problem: controls and predicted states over the horizon."""

    status: str  # OPTIMAL | FEASIBLE | FAILED
    solver: str  # which back end
    t0: int
    objective: float  # predicted Σ L_t on the forecast (money + λ c, + switching and wear costs), NaN if failed
    battery_kw: np.ndarray  # (h,) net u^b = u⁺ + u⁻
    charge_kw: np.ndarray  # (h,) u⁺
    discharge_kw: np.ndarray  # (h,) u⁻ (≤ 0)
    mode: np.ndarray  # (h,) 0 low / 1 high
    soc_kwh: np.ndarray  # (h+1,)
    pm10_ugm3: np.ndarray  # (h+1,)
    product: np.ndarray  # (h,) a_j (a_0 = y_0 c_0)
    grid_kwh: np.ndarray  # (h,) e_j
    solve_time_s: float  # wall time of the solve call (build excluded)
    build_time_s: float  # wall time spent building the model
    mip_gap: float  # relative gap reached (NaN where the back end does not say)
    dual_bound: float  # best bound on the optimum (NaN where unknown)
    relaxed: bool = False  # LP relaxation (y continuous)
    switch_cost_eur: float = 0.0  # σ × the plan's mode changes (switch_count), in objective
    wear_cost_eur: float = 0.0  # w × the plan's battery throughput (kWh), in objective

    @property
    def ok(self) -> bool:
        return self.status in (OPTIMAL, FEASIBLE)

    @property
    def complementarity_kw(self) -> float:
        """max_j min(u⁺_j, −u⁻_j) (kW): power through the battery both ways in one step (0 when complementarity holds)."""
        if not self.ok or self.charge_kw.size == 0:
            return 0.0
        return float(np.max(np.minimum(self.charge_kw, -self.discharge_kw)))

    def money_eur(self, price: np.ndarray) -> float:
        return float(np.dot(price, self.grid_kwh))


def failed_plan(solver: str, t0: int, h: int, solve_time_s: float, build_time_s: float, relaxed: bool = False) -> Plan:
    nan = np.full(h, np.nan)
    return Plan(FAILED, solver, t0, float("nan"), nan, nan, nan, np.ones(h, dtype=np.int64), np.full(h + 1, np.nan),
                np.full(h + 1, np.nan), nan, nan, solve_time_s, build_time_s, float("nan"), float("nan"), relaxed)


def plan_from_values(data: HorizonData, status, solver, ubp, ubm, soc, c, a, e, y, solve_time_s, build_time_s,
                     mip_gap=float("nan"), dual_bound=float("nan"), relaxed=False) -> Plan:
    """Assemble a :class:`Plan` from the variable values (soc, c: j = 1..h; a: j = 1..h-1; y per block)."""
    ubp = np.clip(np.asarray(ubp, dtype=float), 0.0, data.stage.power_max_kw)
    ubm = np.clip(np.asarray(ubm, dtype=float), data.stage.power_min_kw, 0.0)
    yb = np.asarray(y, dtype=float)
    ys = yb[data.block]
    mode = (ys > 0.5).astype(np.int64)
    soc_all = np.concatenate([[data.soc0_kwh], np.asarray(soc, dtype=float)])
    c_all = np.concatenate([[data.pm10_0_ugm3], np.asarray(c, dtype=float)])
    a_all = np.concatenate([[ys[0] * data.pm10_0_ugm3], np.asarray(a, dtype=float)])
    e = np.asarray(e, dtype=float)
    obj = float(np.dot(data.price, e) + data.stage.pm10_price * c_all[1:].sum())
    switch_eur, wear_eur = operating_costs(data, mode, data.stage.dt_h * float(np.sum(ubp - ubm)))
    if data.mode_costs or data.stage.wear_cost_eur_per_kwh:
        obj += switch_eur + wear_eur
    return Plan(status, solver, data.t0, obj, ubp + ubm, ubp, ubm, mode, soc_all, c_all,
                a_all, e, solve_time_s, build_time_s, float(mip_gap), float(dual_bound), relaxed, switch_eur, wear_eur)


def operating_costs(data: HorizonData, mode, throughput_kwh: float) -> tuple[float, float]:
    """``(σ × switches, w × throughput)`` of a plan's schedule and battery throughput (kWh)."""
    switch_eur = data.stage.switch_cost_eur * switch_count(data, mode) if data.stage.switch_cost_eur else 0.0
    return switch_eur, data.stage.wear_cost_eur_per_kwh * throughput_kwh if data.stage.wear_cost_eur_per_kwh else 0.0


# -- the PuLP model ----------------------------------------------------------------------


def build_pulp(data: HorizonData, *, relax: bool = False):
    """The paper's MILP as a PuLP problem; returns ``(problem, variables)``."""
    import pulp

    h, nb = data.h, data.n_blocks
    J = range(h)
    prob = pulp.LpProblem("mpc_detproblem", pulp.LpMinimize)
    ubp = [prob.add_variable(f"ubp_{j}", 0.0, data.stage.power_max_kw) for j in J]
    ubm = [prob.add_variable(f"ubm_{j}", data.stage.power_min_kw, 0.0) for j in J]
    soc = [prob.add_variable(f"soc_{j + 1}", data.stage.soc_min_kwh, data.stage.soc_max_kwh) for j in J]
    c = [prob.add_variable(f"c_{j + 1}", data.pm10_lo[j + 1], data.pm10_hi[j + 1]) for j in J]
    e = [prob.add_variable(f"e_{j}", 0.0, data.base_load_kwh[j] + data.vent_extra_kwh + data.stage.dt_h * data.stage.power_max_kw) for j in J]
    cat = pulp.LpContinuous if relax else pulp.LpBinary
    y = [prob.add_variable(f"y_{k}", 0, 1, cat=cat) for k in range(nb)]
    a = {j: prob.add_variable(f"a_{j}", min(0.0, data.pm10_lo[j]), data.pm10_hi[j]) for j in range(1, h)}

    eps = data.battery_penalty * data.stage.dt_h  # the tie-break ε, plus the wear cost w if any
    objective = pulp.lpSum(data.price[j] * e[j] + data.stage.pm10_price * c[j] + eps * (ubp[j] - ubm[j]) for j in J)
    z = []
    if data.mode_costs:  # switching cost and dwell (module doc)
        rows = mode_rows(data)
        z = [prob.add_variable(f"z_{i}", 0.0, 1.0) for i in range(rows.z_block.size)]
        objective += data.stage.switch_cost_eur * pulp.lpSum(z)
        lo, up = rows.bounds(data.prev_mode)
        for r in range(rows.n_rows):
            at = np.flatnonzero(rows.row == r)
            expr = pulp.lpSum(rows.coef[i] * (z[rows.col[i]] if rows.is_z[i] else y[rows.col[i]]) for i in at)
            if np.isfinite(lo[r]):
                prob += expr >= lo[r], f"mode_lo_{r}"
            if np.isfinite(up[r]):
                prob += expr <= up[r], f"mode_up_{r}"
        for k in range(data.held_blocks):  # the dwell carried in
            y[k].lowBound = y[k].upBound = data.prev_mode
    prob += objective

    def soc_prev(j):
        return data.soc0_kwh if j == 0 else soc[j - 1]

    for j in J:
        yj = y[data.block[j]]
        prob += soc[j] == soc_prev(j) + data.stage.dt_h * (data.stage.charge_efficiency * ubp[j] + (1.0 / data.stage.discharge_efficiency) * ubm[j]), f"soc_dyn_{j}"
        if j == 0:
            prob += c[0] == data.A0[0] * data.pm10_0_ugm3 + data.B0[0] + (data.gco[0] - data.g * data.pm10_0_ugm3) * yj, "pm10_dyn_0"
        else:
            prob += c[j] == data.A0[j] * c[j - 1] + data.B0[j] + data.gco[j] * yj - data.g * a[j], f"pm10_dyn_{j}"
            lo, hi = data.pm10_lo[j], data.pm10_hi[j]
            prob += a[j] <= hi * yj, f"prod_ub_y_{j}"
            prob += a[j] >= lo * yj, f"prod_lb_y_{j}"
            prob += a[j] <= c[j - 1] - lo * (1 - yj), f"prod_ub_c_{j}"
            prob += a[j] >= c[j - 1] - hi * (1 - yj), f"prod_lb_c_{j}"
        prob += (
            e[j] >= data.base_load_kwh[j] + data.vent_extra_kwh * yj + data.stage.dt_h * (ubp[j] + ubm[j]) - data.braking_kwh[j],
            f"grid_{j}",
        )
    return prob, dict(ubp=ubp, ubm=ubm, soc=soc, c=c, e=e, y=y, a=a, z=z)


def pulp_solver(name: str, *, time_limit_s: float | None, mip_gap: float | None, relax: bool = False):
    import pulp

    if name == "cbc":
        # PuLP's bundled CBC binary, through COIN_CMD (PULP_CBC_CMD is deprecated in PuLP 3.3; same binary)
        from pulp.apis.coin_api import pulp_cbc_path

        return pulp.COIN_CMD(path=pulp_cbc_path, msg=False, timeLimit=time_limit_s, gapRel=mip_gap, mip=not relax,
                             threads=1)
    if name in ("highs", "pulp-highs"):
        return pulp.HiGHS(msg=False, timeLimit=time_limit_s, gapRel=mip_gap, mip=not relax, threads=1)
    raise ValueError(f"unknown PuLP solver {name!r}: expected 'cbc' or 'highs'")


def solve_pulp(data: HorizonData, solver: str = "cbc", *, time_limit_s: float | None = 5.0,
               mip_gap: float | None = 1e-3, relax: bool = False) -> Plan:
    """Build and solve the PuLP model; a :class:`Plan` whose status says what happened."""
    import pulp

    t_build = time.perf_counter()
    prob, v = build_pulp(data, relax=relax)
    build = time.perf_counter() - t_build
    label = "cbc" if solver == "cbc" else "pulp-highs"
    t0 = time.perf_counter()
    try:
        prob.solve(pulp_solver(solver, time_limit_s=time_limit_s, mip_gap=mip_gap, relax=relax))
    except pulp.PulpSolverError:
        return failed_plan(label, data.t0, data.h, time.perf_counter() - t0, build, relax)
    elapsed = time.perf_counter() - t0
    if prob.sol_status == pulp.LpSolutionOptimal:
        status = OPTIMAL
    elif prob.sol_status == pulp.LpSolutionIntegerFeasible:
        status = FEASIBLE
    else:
        return failed_plan(label, data.t0, data.h, elapsed, build, relax)
    val = lambda xs: [x.value() if x.value() is not None else 0.0 for x in xs]  # noqa: E731
    a = val([v["a"][j] for j in range(1, data.h)])
    return plan_from_values(data, status, label, val(v["ubp"]), val(v["ubm"]), val(v["soc"]), val(v["c"]), a,
                            val(v["e"]), val(v["y"]), elapsed, build, relaxed=relax)
