"""The decision interface every strategy offers, the tie rule, the two baselines, and :func:`run_day`.

A :class:`Policy` is told the state and the last braking at each step and returns its
controls; :func:`run_day` plays it in closed loop. The information structure, the
ventilation's own state and the baselines: docs/model.md.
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
    """What a policy records over a day: its decision times, and its failed solves, fallbacks and clips."""

    decision_times_s: list[float] = field(default_factory=list)
    failures: int = 0  # solves that failed (no plan): the policy fell back to a safe control
    fallback_decisions: int = 0  # decisions taken by the safe rule because a solve failed
    clips: int = 0  # decisions whose planned battery power was clipped into the feasible range

    def reset(self) -> None:
        """Forget the day's times and counts."""
        self.decision_times_s.clear()
        self.failures = self.fallback_decisions = self.clips = 0


#: Ties between controls: a search over a finite set of controls decides for the first, in its own
#: order, whose value is within this relative tolerance of the minimum (:func:`first_within_tolerance`),
#: so that values apart by rounding only decide alike on every machine (docs/model.md, "Ties").
DECISION_TIE_RTOL = 1e-9


@jit
def first_within_tolerance(values, rtol):
    """The index of the first of ``values`` within ``rtol`` of their minimum (−1 when none is finite).

    This is the decision rule of every search; ``rtol`` is :data:`DECISION_TIE_RTOL`.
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
    """A non-anticipative strategy: ``decide(t, s_t, c_t, w_t) -> (u^b_t, mode_t)``."""

    name: str = "policy"
    #: offline computation time (s) spent building the policy, for the results table
    offline_time_s: float = 0.0
    #: True only for the clairvoyant bound, which is told the whole scenario
    clairvoyant: bool = False
    #: the mode of the previous step (0 low, 1 high; None at t = 0), set by :meth:`observe_mode`
    prev_mode: int | None = None
    #: steps the previous mode has been held (docs/model.md), set by :meth:`observe_mode`
    steps_in_mode: int = 0

    def __init__(self) -> None:
        self.stats = DecisionStats()

    def observe_mode(self, prev_mode: int | None, steps_in_mode: int) -> None:
        """Be told the mode of step t−1 (None at t = 0) and for how many steps up to t−1 it has been held.

        Called before each :meth:`decide`.
        """
        self.prev_mode = prev_mode
        self.steps_in_mode = steps_in_mode

    def start_day(self, braking_kwh: np.ndarray | None = None) -> None:
        """Prepare a day, before step 0; clairvoyant policies only are given the day's ``braking_kwh`` (T+1,)."""

    def day_summary(self) -> dict[str, float]:
        """The policy's own figures of the day just played (a bound, say), recorded by the assessment."""
        return {}

    @abstractmethod
    def decide(self, t: int, soc_kwh: float, pm10_ugm3: float, last_braking_kwh: float) -> tuple[float, int]:
        """The controls of step t.

        Parameters
        ----------
        t : int, the step 0..T−1
        soc_kwh, pm10_ugm3 : float
            The state: kWh, µg/m³.
        last_braking_kwh : float, kWh
            w_t, the braking on [(t−1)Δ, tΔ).

        Returns
        -------
        (ub_kw, mode) : tuple
            Battery power (kW, > 0 charges) and ventilation mode (0 low, 1 high).
        """


def locked_mode(min_dwell_steps: int, prev_mode: int | None, steps_in_mode: int) -> int | None:
    """The mode that step t must keep under the minimum dwell, or None when it may choose."""
    if prev_mode is None or steps_in_mode >= min_dwell_steps:
        return None
    return prev_mode


def next_mode_state(min_dwell_steps: int, prev_mode: int | None, steps_in_mode: int, mode: int) -> tuple[int, int]:
    """The ventilation state (prev_mode, steps_in_mode) of step t+1 after ``mode`` at step t."""
    if prev_mode is None:  # the day's first mode, credited min_dwell_steps − 1 steps before the day
        return mode, min_dwell_steps
    if mode != prev_mode:
        return mode, 1
    return mode, steps_in_mode + 1


class ReferencePolicy(Policy):
    """The paper's reference case (§V-A): high airflow all day, battery idle."""

    name = "reference"

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        return 0.0, 1


class GreedyPolicy(Policy):
    """The greedy baseline: store the braking surplus forecast by persistence, discharge to cover the load.

    ``mode`` is the ventilation mode, kept all day.
    """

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
    """The reference case's policy (the assessment runs it with no braking recovered); ``profile`` is unused."""
    return ReferencePolicy()


def build_greedy_policy(station: Station, profile) -> Policy:
    """The greedy baseline; ``profile`` is unused."""
    return GreedyPolicy(station)


@dataclass(frozen=True)
class DayResult:
    """One closed-loop day: its trajectory, decision times and fault counts, and the policy's own figures."""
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
    """Play ``policy`` in closed loop on one braking scenario, its controls re-simulated by the simulator.

    Parameters
    ----------
    braking_kwh : ndarray, (T+1,), kWh per step
    recover_braking : bool
        False sets the braking to zero (the paper's reference case).

    Returns
    -------
    DayResult
        Its trajectory is :func:`ems_core.dynamics.simulate`'s.

    Raises
    ------
    ems_core.dynamics.InfeasibleControl
        The policy broke a bound or the minimum dwell.
    """
    T = station.n_steps
    w = np.asarray(braking_kwh, dtype=float)
    if w.shape != (T + 1,):
        raise ValueError(f"one scenario of T+1={T + 1} values expected, got shape {w.shape}")
    if not recover_braking:
        w = np.zeros_like(w)
    policy.stats.reset()
    policy.start_day(w if policy.clairvoyant else None)
    ub, mode, times = _closed_loop(station, policy, w)
    traj = dynamics.simulate(station, ub, mode, w)
    st = policy.stats
    return DayResult(traj, times, st.failures, st.fallback_decisions, st.clips, dict(policy.day_summary()))


def _closed_loop(station: Station, policy: Policy, w: np.ndarray):
    """The day's decisions, each told the state the previous ones led to: (ub_kw, mode, times_s), each (T,)."""
    T = station.n_steps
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
        s += dynamics.soc_change_kwh(float(u), dt, rho_c, rho_d)  # f^s_t, re-checked by simulate
        c = A[t][m] * c + B[t][m]
        prev, held = next_mode_state(dwell, prev, held, int(m))
    return ub, mode, times
