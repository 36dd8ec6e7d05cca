"""The decision interface every strategy offers, and the two baselines.

A strategy is a :class:`Policy`: at each step ``t`` it is told the state
``(s_t, c_t)`` and the last observed braking energy ``w_t`` (kWh on
``[(t-1)Δ, tΔ)``) and returns ``(u^b_t kW, ventilation mode)``. This is the
paper's information structure (§III-D): ``U_t`` is measurable with respect to
``W_0..W_t``. :func:`run_day` plays a policy against one braking scenario in
closed loop and hands the controls to :func:`ems_core.dynamics.simulate`,
which re-checks every bound: the runner does not trust the policy.

The ventilation's own state, for a station that charges switches or imposes a
minimum dwell (docs/station.md, "Operating costs"): before each ``decide``,
:func:`run_day` calls ``policy.observe_mode(prev_mode, steps_in_mode)``, which
by default stores them as ``policy.prev_mode`` and ``policy.steps_in_mode``:

* ``prev_mode``: the mode of step t−1 (0 low, 1 high), ``None`` at t = 0;
* ``steps_in_mode``: how many consecutive steps up to t−1 that mode has been
  held, the day's first mode being credited ``min_dwell_steps − 1`` steps
  before the day (it may be left at once). The mode may change at step t
  exactly when ``prev_mode is None or steps_in_mode >= min_dwell_steps``
  (:func:`locked_mode`); :func:`next_mode_state` is the update.

Baselines:

* :class:`ReferencePolicy`: paper §V-A, ventilation high, battery idle. With
  ``recover_braking=False`` in :func:`run_day` it is the paper's reference
  case (no braking recovered at all).
* :class:`GreedyPolicy`: a simple rule, the baseline every optimizer must
  beat. It forecasts the next step's braking by persistence (``ŵ = w_t``),
  stores the forecast surplus over the load as far as power and room allow,
  and otherwise discharges to cover the forecast shortfall; ventilation
  stays high.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from ems_core import dynamics
from ems_core._jit import jit
from ems_core.station import Station


@dataclass
class DecisionStats:
    """What a policy records over a day: decision times, and what went wrong.

    A re-planning policy (MPC) solves once every N_mpc decisions, so its faults are
    counted twice over: ``failures`` counts *solves* that failed or timed out without
    a plan, ``fallback_decisions`` the *decisions* then taken by the safe rule until
    the next solve. ``clips`` counts decisions whose planned battery power had to be
    clipped into the feasible range.
    """

    decision_times_s: list[float] = field(default_factory=list)
    failures: int = 0  # solves that failed (no plan): the policy fell back to a safe control
    fallback_decisions: int = 0  # decisions taken by the safe rule because a solve failed
    clips: int = 0  # decisions whose planned battery power was clipped into the feasible range

    def reset(self) -> None:
        self.decision_times_s.clear()
        self.failures = self.fallback_decisions = self.clips = 0


#: Ties between controls. A search over a finite set of controls (the SDP policies' online
#: search, enum-dp's ventilation schedules, the clairvoyant bracket's forward pass) decides for
#: the first control, in its own search order, whose value is within this relative tolerance
#: of the minimum (:func:`first_within_tolerance`). Two controls whose
#: values differ only by rounding then give the same decision on every machine, whatever
#: SIMD path NumPy, OpenBLAS or Numba take there (``benchmarks/cross_cpu.py`` measures how
#: far apart two builds' numbers are). 1e-9 is far above rounding (a day's criterion sums
#: 720 stage costs, each a few float64 operations, so it carries errors of order 1e-13
#: relative) and far below anything the models can resolve (the value functions are
#: interpolated on grids of a few kWh and µg/m³). The greedy rule makes no choice among
#: controls: its power is a continuous function of the state, the same in both branches
#: where they meet (no braking surplus nor shortfall gives 0 kW), so it needs no tie rule.
DECISION_TIE_RTOL = 1e-9


@jit
def first_within_tolerance(values, rtol):
    """Index of the first of ``values`` within ``rtol`` (relative) of their minimum; −1 if none is finite.

    The decision rule of every exhaustive search (:data:`DECISION_TIE_RTOL`):
    values that differ by rounding only (another CPU's SIMD path, another summation order)
    tie, and the tie goes to the first in the search's own order, which is the same everywhere.
    """
    n = values.size
    vmin = np.inf
    for i in range(n):
        if values[i] < vmin:
            vmin = values[i]
    if not vmin < np.inf:
        return -1
    limit = vmin + rtol * abs(vmin)
    for i in range(n):
        if values[i] <= limit:
            return i
    return -1


class Policy(ABC):
    """A non-anticipative strategy: ``decide(t, s_t, c_t, w_t) -> (u^b_t kW, mode_t)``."""

    name: str = "policy"
    #: offline computation time (s) spent building the policy, for the results table
    offline_time_s: float = 0.0
    #: True only for the clairvoyant bound, which is told the whole scenario
    clairvoyant: bool = False
    #: the mode of the previous step (0 low, 1 high; None at t = 0), set by :meth:`observe_mode`
    prev_mode: int | None = None
    #: steps the previous mode has been held (see the module doc), set by :meth:`observe_mode`
    steps_in_mode: int = 0

    def __init__(self) -> None:
        self.stats = DecisionStats()

    def observe_mode(self, prev_mode: int | None, steps_in_mode: int) -> None:
        """Told by :func:`run_day` before each :meth:`decide`: the previous mode and how long it has been held."""
        self.prev_mode = prev_mode
        self.steps_in_mode = steps_in_mode

    def start_day(self, braking_kwh: np.ndarray | None = None) -> None:
        """Called before step 0. Only clairvoyant policies may read ``braking_kwh``."""

    def day_summary(self) -> dict[str, float]:
        """Per-day figures of the policy's own, after a day (a bound, say); recorded by the assessment."""
        return {}

    @abstractmethod
    def decide(self, t: int, soc_kwh: float, pm10_ugm3: float, last_braking_kwh: float) -> tuple[float, int]:
        """Controls for step t: battery power (kW, > 0 charges) and ventilation mode (0 low, 1 high)."""


def locked_mode(min_dwell_steps: int, prev_mode: int | None, steps_in_mode: int) -> int | None:
    """The mode step t must keep under the minimum dwell, or None when it may choose (module doc)."""
    if prev_mode is None or steps_in_mode >= min_dwell_steps:
        return None
    return prev_mode


def next_mode_state(min_dwell_steps: int, prev_mode: int | None, steps_in_mode: int, mode: int) -> tuple[int, int]:
    """(prev_mode, steps_in_mode) at step t+1 after ``mode`` at step t."""
    if prev_mode is None:  # the day's first mode, credited min_dwell_steps − 1 steps before the day
        return mode, min_dwell_steps
    if mode != prev_mode:
        return mode, 1
    return mode, steps_in_mode + 1


class ReferencePolicy(Policy):
    """Ventilation at the high airflow all day, battery idle (paper §V-A)."""

    name = "reference"

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        return 0.0, 1


class GreedyPolicy(Policy):
    """Persistence-forecast rule: store the forecast braking surplus, discharge to cover the load."""

    name = "greedy"

    def __init__(self, station: Station, mode: int = 1):
        super().__init__()
        self.station = station
        self.mode = mode
        self._load_kwh = station.dt_h * (station.inputs.demand_kw[1:] + station.ventilation.powers_kw[mode])

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        lo, hi = dynamics.feasible_power_range(self.station, soc_kwh)
        net_kw = (self._load_kwh[t] - last_braking_kwh) / self.station.dt_h  # > 0: shortfall
        u = min(-net_kw, hi) if net_kw < 0 else max(-net_kw, lo)
        return float(u), self.mode


def build_reference_policy(station: Station, profile) -> Policy:
    """The reference case's policy (the assessment runs it with no braking recovered)."""
    return ReferencePolicy()


def build_greedy_policy(station: Station, profile) -> Policy:
    """The greedy baseline; it reads no profile setting."""
    return GreedyPolicy(station)


@dataclass(frozen=True)
class DayResult:
    trajectory: dynamics.Trajectory
    decision_times_s: np.ndarray  # (T,) wall time of each decide call
    failures: int  # failed solves (see DecisionStats)
    fallback_decisions: int = 0  # decisions taken by the safe rule after a failed solve
    clips: int = 0  # decisions whose planned power was clipped
    extras: dict = field(default_factory=dict)  # Policy.day_summary()


def run_day(
    station: Station,
    policy: Policy,
    braking_kwh: np.ndarray,
    *,
    recover_braking: bool = True,
) -> DayResult:
    """Play ``policy`` in closed loop on one braking scenario (T+1 values, kWh per step).

    ``recover_braking=False`` sets the braking to zero (the paper's reference case).
    Before each decision the policy is told the previous mode and how long it has
    been held (:meth:`Policy.observe_mode`). The controls are re-simulated by
    :func:`dynamics.simulate`, which raises if any bound or the minimum dwell is violated.
    """
    T = station.n_steps
    w = np.asarray(braking_kwh, dtype=float)
    if w.shape != (T + 1,):
        raise ValueError(f"one scenario of T+1={T + 1} values expected, got shape {w.shape}")
    if not recover_braking:
        w = np.zeros_like(w)
    policy.stats.reset()
    policy.start_day(w if policy.clairvoyant else None)
    A, B = (x.tolist() for x in dynamics.pm10_coefficients(station))
    b = station.battery
    dt, rho_c, rho_d = station.dt_h, b.charge_efficiency, b.discharge_efficiency
    ub = np.empty(T)
    mode = np.empty(T, dtype=np.int64)
    times = np.empty(T)
    s, c = float(b.initial_soc_kwh), float(station.air.initial_pm10_ugm3)
    w_list = w.tolist()
    clock = time.perf_counter
    observe = policy.observe_mode
    dwell = station.ventilation.min_dwell_steps
    prev, held = None, 0
    for t in range(T):
        observe(prev, held)
        t0 = clock()
        u, m = policy.decide(t, s, c, w_list[t])
        times[t] = clock() - t0
        ub[t], mode[t] = u, m
        s += dynamics.soc_change_kwh(float(u), dt, rho_c, rho_d)  # f^s_t, re-checked by simulate below
        c = A[t][m] * c + B[t][m]
        prev, held = next_mode_state(dwell, prev, held, int(m))
    traj = dynamics.simulate(station, ub, mode, w)
    st = policy.stats
    return DayResult(traj, times, st.failures, st.fallback_decisions, st.clips, dict(policy.day_summary()))
