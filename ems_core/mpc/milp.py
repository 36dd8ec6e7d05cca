"""One horizon's deterministic problem (the paper's equation detproblem) and its MILP in PuLP.

:func:`horizon_data` gathers its numbers into a :class:`HorizonData`; :func:`build_pulp` writes
the paper's MILP of appendix B and :func:`solve_pulp` solves it with CBC or HiGHS through PuLP
into a :class:`Plan`. The model, its linearizations and why: docs/mpc.md.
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
    """C̄ (µg/m³): a bound on c_t valid for every control and step.

    Why it bounds c_t: docs/mpc.md, "The problem of one re-planning step".
    """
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
    soc0_kwh, pm10_0_ugm3 : float
        The state at ``t0`` (kWh, µg/m³).
    braking_kwh : array_like
        At least ``min(h, T − t0)`` forecast values b̃_{t0+1}, ... (kWh, ≥ 0).
    block_steps : int or tuple of int
        Ventilation block lengths, the last repeated (:func:`block_map`).
    bounds : {"envelope", "bigm"}
        Per-step McCormick bounds, or the paper's 0 ≤ c ≤ C̄.
    throughput_penalty : float
        ε (€ per kWh through the battery).
    prev_mode, steps_in_mode : int or None
        The mode played at ``t0 − 1`` (``None`` at the day's first step) and how many steps it has
        been held (``None``: long enough for any dwell), as :meth:`ems_core.policies.Policy.observe_mode`
        gives them; ignored when the station charges and constrains no switch.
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
    """The switching and dwell rows of docs/mpc.md for ``data`` (cached on the block map, σ > 0, v_{-1} known and d)."""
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
    """A solution of one horizon's problem: controls and predicted states."""

    status: str  # OPTIMAL, FEASIBLE (stopped with an incumbent) or FAILED
    solver: str  # one of ems_core.mpc.controller.SOLVERS
    t0: int  # the horizon's first step
    objective: float  # predicted Σ L_t on the forecast (€): money, λ c, switching and wear; NaN if failed
    battery_kw: np.ndarray  # (h,) net power u⁺ + u⁻ (kW)
    charge_kw: np.ndarray  # (h,) u⁺ ≥ 0 (kW)
    discharge_kw: np.ndarray  # (h,) u⁻ ≤ 0 (kW)
    mode: np.ndarray  # (h,) ventilation, 0 low and 1 high
    soc_kwh: np.ndarray  # (h+1,) predicted SoC (kWh), from the observed state
    pm10_ugm3: np.ndarray  # (h+1,) predicted PM10 (µg/m³), from the observed state
    product: np.ndarray  # (h,) a_j = y_j c_j of the linearization (µg/m³)
    grid_kwh: np.ndarray  # (h,) e_j, the energy bought (kWh)
    solve_time_s: float  # wall time of the solve (s)
    build_time_s: float  # wall time of building the model (s)
    mip_gap: float  # relative gap reached; 0 for enum-dp, NaN where PuLP does not say
    switch_cost_eur: float = 0.0  # σ × the mode changes (€), in objective
    wear_cost_eur: float = 0.0  # w × the battery throughput (€), in objective

    @property
    def ok(self) -> bool:
        """The plan has controls to play (optimal, or feasible at the time limit)."""
        return self.status in (OPTIMAL, FEASIBLE)

    @property
    def complementarity_kw(self) -> float:
        """max_j min(u⁺_j, −u⁻_j) (kW): power through the battery both ways in one step (0 when complementarity holds)."""
        if not self.ok or self.charge_kw.size == 0:
            return 0.0
        return float(np.max(np.minimum(self.charge_kw, -self.discharge_kw)))

    def money_eur(self, price: np.ndarray) -> float:
        """The plan's grid bill at ``price`` (€/kWh, shape (h,)), in €."""
        return float(np.dot(price, self.grid_kwh))


def failed_plan(solver: str, t0: int, h: int, solve_time_s: float, build_time_s: float) -> Plan:
    """The :data:`FAILED` plan of a solve that found nothing: NaN controls, the high airflow."""
    nan = np.full(h, np.nan)
    return Plan(FAILED, solver, t0, float("nan"), nan, nan, nan, np.ones(h, dtype=np.int64), np.full(h + 1, np.nan),
                np.full(h + 1, np.nan), nan, nan, solve_time_s, build_time_s, float("nan"))


def operating_costs(data: HorizonData, mode, throughput_kwh: float) -> tuple[float, float]:
    """``(σ × switches, w × throughput)`` of a plan's schedule and battery throughput (kWh)."""
    switch_eur = data.stage.switch_cost_eur * switch_count(data, mode) if data.stage.switch_cost_eur else 0.0
    return switch_eur, data.stage.wear_cost_eur_per_kwh * throughput_kwh if data.stage.wear_cost_eur_per_kwh else 0.0


# -- the PuLP model ----------------------------------------------------------------------

#: The PuLP back ends by solver name.
PULP_BACKENDS = ("cbc", "pulp-highs")


def build_pulp(data: HorizonData, *, relax: bool = False):
    """The paper's MILP of one horizon as a PuLP problem, and its variables by name.

    The variables are the lists ``ubp``, ``ubm``, ``soc`` (s_1..s_h), ``c`` (c_1..c_h), ``e``,
    ``y`` (one a block), ``z`` (the switch columns) and the dict ``a`` of a_j, j = 1..h-1.
    ``relax`` makes the ventilation binaries continuous in [0, 1] (the LP relaxation).
    """
    import pulp

    prob = pulp.LpProblem("mpc_detproblem", pulp.LpMinimize)
    v = _pulp_variables(prob, data, relax)
    eps = data.battery_penalty * data.stage.dt_h  # the tie-break ε, plus the wear cost w if any
    objective = pulp.lpSum(data.price[j] * v["e"][j] + data.stage.pm10_price * v["c"][j] + eps * (v["ubp"][j] - v["ubm"][j])
                           for j in range(data.h))
    if data.mode_costs:  # switching cost and dwell (docs/mpc.md)
        objective += _pulp_mode_rows(prob, data, v)
    prob += objective
    for j in range(data.h):
        _pulp_step_rows(prob, data, v, j)
    return prob, v


def _pulp_variables(prob, data: HorizonData, relax: bool) -> dict:
    """The columns of :func:`build_pulp`, with their bounds."""
    import pulp

    J, add = range(data.h), prob.add_variable
    e_max = data.base_load_kwh + data.vent_extra_kwh + data.stage.dt_h * data.stage.power_max_kw  # the most a step can draw
    cat = pulp.LpContinuous if relax else pulp.LpBinary
    return dict(
        ubp=[add(f"ubp_{j}", 0.0, data.stage.power_max_kw) for j in J],
        ubm=[add(f"ubm_{j}", data.stage.power_min_kw, 0.0) for j in J],
        soc=[add(f"soc_{j + 1}", data.stage.soc_min_kwh, data.stage.soc_max_kwh) for j in J],
        c=[add(f"c_{j + 1}", data.pm10_lo[j + 1], data.pm10_hi[j + 1]) for j in J],
        e=[add(f"e_{j}", 0.0, e_max[j]) for j in J],
        y=[add(f"y_{k}", 0, 1, cat=cat) for k in range(data.n_blocks)],
        a={j: add(f"a_{j}", min(0.0, data.pm10_lo[j]), data.pm10_hi[j]) for j in range(1, data.h)},
        z=[],
    )


def _pulp_mode_rows(prob, data: HorizonData, v: dict):
    """Add the switch columns ``z`` and the rows of :func:`mode_rows`; fix the blocks the dwell holds.

    Returns the switching cost's term of the objective.
    """
    import pulp

    rows = mode_rows(data)
    z = v["z"]
    z.extend(prob.add_variable(f"z_{i}", 0.0, 1.0) for i in range(rows.z_block.size))
    y = v["y"]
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
    return data.stage.switch_cost_eur * pulp.lpSum(z)


def _pulp_step_rows(prob, data: HorizonData, v: dict, j: int) -> None:
    """Step j's rows: the SoC and PM10 dynamics, the McCormick rows of a_j (j ≥ 1), the grid energy."""
    ubp, ubm, soc, c, a, e = v["ubp"][j], v["ubm"][j], v["soc"], v["c"], v["a"], v["e"][j]
    yj = v["y"][data.block[j]]
    soc_prev = data.soc0_kwh if j == 0 else soc[j - 1]
    prob += soc[j] == soc_prev + data.stage.dt_h * (data.stage.charge_efficiency * ubp + (1.0 / data.stage.discharge_efficiency) * ubm), f"soc_dyn_{j}"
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
        e >= data.base_load_kwh[j] + data.vent_extra_kwh * yj + data.stage.dt_h * (ubp + ubm) - data.braking_kwh[j],
        f"grid_{j}",
    )


def quiet_highs():
    """A ``highspy.Highs`` that prints nothing, its log off from its first line, ``threads`` set to 1.

    Why it is built this way: docs/mpc.md, "The MILP back ends, and their settings".
    """
    import highspy

    try:
        from highspy.highs import HighsCallback

        h = highspy.Highs.__new__(highspy.Highs)
        super(highspy.Highs, h).__init__()  # the compiled _Highs object alone: no log yet
        super(highspy.Highs, h).setOptionValue("output_flag", False)
        h.callbacks = [HighsCallback(highspy.cb.HighsCallbackType(i), h)
                       for i in range(int(highspy.cb.HighsCallbackType.kCallbackMax) + 1)]
        h.enableCallbacks()
    except (AttributeError, ImportError, TypeError):
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    return h


@lru_cache(maxsize=1)
def _quiet_pulp_highs():
    """PuLP's HiGHS interface on a :func:`quiet_highs` object: no banner, one thread."""
    import pulp

    class QuietHiGHS(pulp.HiGHS):
        def createAndConfigureSolver(self, lp):
            # PuLP's own builds ``highspy.Highs()``, which prints the banner before msg=False applies
            lp.solverModel = quiet_highs()
            if self.gapRel is not None:
                lp.solverModel.setOptionValue("mip_rel_gap", self.gapRel)
            if self.timeLimit is not None:
                lp.solverModel.setOptionValue("time_limit", float(self.timeLimit))

    return QuietHiGHS


def pulp_solver(name: str, *, time_limit_s: float | None, mip_gap: float | None, relax: bool = False):
    """A PuLP solver object, one thread, its log off.

    Parameters
    ----------
    name : {"cbc", "pulp-highs"}
        PuLP's bundled CBC, or PuLP's HiGHS interface.
    time_limit_s, mip_gap : float or None
        Time limit (s) and relative gap; None for none and the solver's own.
    relax : bool
        Solve as an LP, whatever the variables' categories.
    """
    import pulp

    if name == "cbc":
        # PuLP's bundled CBC binary, through COIN_CMD (PULP_CBC_CMD is deprecated in PuLP 3.3; same binary)
        from pulp.apis.coin_api import pulp_cbc_path

        return pulp.COIN_CMD(path=pulp_cbc_path, msg=False, timeLimit=time_limit_s, gapRel=mip_gap, mip=not relax,
                             threads=1)
    if name == "pulp-highs":
        return _quiet_pulp_highs()(msg=False, timeLimit=time_limit_s, gapRel=mip_gap, mip=not relax, threads=1)
    raise ValueError(f"unknown PuLP solver {name!r}: expected one of {PULP_BACKENDS}")


def solve_pulp(data: HorizonData, solver: str = "cbc", *, time_limit_s: float | None = 5.0,
               mip_gap: float | None = 1e-3, relax: bool = False) -> Plan:
    """Build the PuLP model of one horizon and solve it with ``solver`` (``"cbc"`` or ``"pulp-highs"``).

    ``time_limit_s``, ``mip_gap`` and ``relax`` are :func:`pulp_solver`'s. The plan's status says
    whether the solver proved the gap, stopped with an incumbent or found nothing.
    """
    import pulp

    backend = pulp_solver(solver, time_limit_s=time_limit_s, mip_gap=mip_gap, relax=relax)
    t_build = time.perf_counter()
    prob, v = build_pulp(data, relax=relax)
    build = time.perf_counter() - t_build
    t0 = time.perf_counter()
    try:
        prob.solve(backend)
    except pulp.PulpSolverError:
        return failed_plan(solver, data.t0, data.h, time.perf_counter() - t0, build)
    elapsed = time.perf_counter() - t0
    status = {pulp.LpSolutionOptimal: OPTIMAL, pulp.LpSolutionIntegerFeasible: FEASIBLE}.get(prob.sol_status)
    if status is None:
        return failed_plan(solver, data.t0, data.h, elapsed, build)
    return _plan_from_pulp(data, v, status, solver, elapsed, build)


def _plan_from_pulp(data: HorizonData, v: dict, status: str, solver: str, solve_time_s: float,
                    build_time_s: float) -> Plan:
    """The :class:`Plan` of a solved PuLP model: controls clipped to their bounds, costs recomputed."""

    def val(xs):
        return np.array([x.value() if x.value() is not None else 0.0 for x in xs], dtype=float)

    ubp = np.clip(val(v["ubp"]), 0.0, data.stage.power_max_kw)
    ubm = np.clip(val(v["ubm"]), data.stage.power_min_kw, 0.0)
    ys = val(v["y"])[data.block]
    mode = (ys > 0.5).astype(np.int64)
    soc_all = np.concatenate([[data.soc0_kwh], val(v["soc"])])
    c_all = np.concatenate([[data.pm10_0_ugm3], val(v["c"])])
    a_all = np.concatenate([[ys[0] * data.pm10_0_ugm3], val(v["a"][j] for j in range(1, data.h))])
    e = val(v["e"])
    obj = float(np.dot(data.price, e) + data.stage.pm10_price * c_all[1:].sum())
    switch_eur, wear_eur = operating_costs(data, mode, data.stage.dt_h * float(np.sum(ubp - ubm)))
    if data.mode_costs or data.stage.wear_cost_eur_per_kwh:
        obj += switch_eur + wear_eur
    return Plan(status, solver, data.t0, obj, ubp + ubm, ubp, ubm, mode, soc_all, c_all, a_all, e, solve_time_s,
                build_time_s, float("nan"), switch_eur, wear_eur)
