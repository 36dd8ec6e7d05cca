"""The decision interface every strategy offers, the tie rule, the two baselines, and :func:`run_day`.

A :class:`Policy` is told the state and the last braking at each step and returns its
controls; :func:`run_day` plays it in closed loop. The information structure, the
ventilation's own state and the baselines: docs/model.md.
"""

from __future__ import annotations

import time
import types
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, NamedTuple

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

    def compiled(self) -> CompiledDecision | None:
        """The policy's decision as compiled code, which :func:`run_day` plays without Python per step; None: ``decide``."""
        return None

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


class CompiledDecision(NamedTuple):
    """A decision in compiled code: ``decide(tables, t, s_t, c_t, w_t, prev_mode, steps_in_mode) -> (u^b, mode)``.

    ``decide`` is a jitted function, ``tables`` a plain tuple of what it reads (and its scratch
    arrays); ``prev_mode`` is −1 at t = 0. docs/model.md, "The closed loop".
    """

    decide: Any
    tables: tuple


class _CompiledPolicy(Policy):
    """A built-in policy whose ``decide`` is its compiled decision, called from Python."""

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        d = self.compiled()
        prev = -1 if self.prev_mode is None else int(self.prev_mode)
        u, m = d.decide(d.tables, int(t), float(soc_kwh), float(pm10_ugm3), float(last_braking_kwh), prev,
                        int(self.steps_in_mode))
        return float(u), int(m)


def locked_mode(min_dwell_steps: int, prev_mode: int | None, steps_in_mode: int) -> int | None:
    """The mode that step t must keep under the minimum dwell, or None when it may choose."""
    if prev_mode is None or steps_in_mode >= min_dwell_steps:
        return None
    return prev_mode


@jit
def mode_state_after(min_dwell_steps, prev_mode, steps_in_mode, mode):
    """The ventilation state (prev_mode, steps_in_mode) of step t+1 after ``mode`` at step t; ``prev_mode`` −1 at t = 0."""
    if prev_mode < 0:  # the day's first mode, credited min_dwell_steps − 1 steps before the day
        return mode, min_dwell_steps
    if mode != prev_mode:
        return mode, 1
    return mode, steps_in_mode + 1


def next_mode_state(min_dwell_steps: int, prev_mode: int | None, steps_in_mode: int, mode: int) -> tuple[int, int]:
    """The ventilation state (prev_mode, steps_in_mode) of step t+1 after ``mode`` at step t (:func:`mode_state_after`)."""
    m, held = mode_state_after(min_dwell_steps, -1 if prev_mode is None else prev_mode, steps_in_mode, mode)
    return int(m), int(held)


@jit
def reference_decision(tables, t, soc_kwh, pm10_ugm3, w_kwh, prev_mode, steps_in_mode):
    """The reference case's control: battery idle, high airflow."""
    return 0.0, 1


class ReferencePolicy(_CompiledPolicy):
    """The paper's reference case (§V-A): high airflow all day, battery idle."""

    name = "reference"

    def compiled(self) -> CompiledDecision:
        """:func:`reference_decision`."""
        return CompiledDecision(reference_decision, ())


@jit
def greedy_decision(tables, t, soc_kwh, pm10_ugm3, w_kwh, prev_mode, steps_in_mode):
    """The greedy control: the surplus w_t − load stored, the shortfall discharged, within the feasible powers.

    ``tables`` is (load kWh (T,), the battery's :class:`~ems_core.dynamics.BatteryParams` tuple, the mode).
    """
    load_kwh, battery, mode = tables
    bat = dynamics.BatteryParams(*battery)
    lo, hi = dynamics.power_range_kw(soc_kwh, bat.dt_h, bat.charge_efficiency, bat.discharge_efficiency,
                                     bat.soc_min_kwh, bat.soc_max_kwh, bat.power_min_kw, bat.power_max_kw)
    net_kw = (load_kwh[t] - w_kwh) / bat.dt_h  # > 0: shortfall
    u = min(-net_kw, hi) if net_kw < 0 else max(-net_kw, lo)
    return u, mode


class GreedyPolicy(_CompiledPolicy):
    """The greedy baseline: store the braking surplus forecast by persistence, discharge to cover the load.

    ``mode`` is the ventilation mode, kept all day.
    """

    name = "greedy"

    def __init__(self, station: Station, mode: int = 1):
        super().__init__()
        self.station = station
        self.mode = mode
        self._load_kwh = station.dt_h * (station.inputs.demand_kw[1:] + station.ventilation.powers_kw[mode])
        self._tables = (np.ascontiguousarray(self._load_kwh, dtype=float),
                        tuple(dynamics.battery_params(station)), int(mode))

    def compiled(self) -> CompiledDecision:
        """:func:`greedy_decision` on this station's loads."""
        return CompiledDecision(greedy_decision, self._tables)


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
    decision_times_s: np.ndarray  # (T,) wall time of each decide call; played compiled, the day's mean
    failures: int  # failed solves (see DecisionStats)
    fallback_decisions: int = 0  # decisions taken by the safe rule after a failed solve
    clips: int = 0  # decisions whose planned power was clipped
    extras: dict = field(default_factory=dict)  # Policy.day_summary()


def _scenarios(station: Station, braking_kwh, recover_braking: bool) -> np.ndarray:
    """The braking scenarios (n, T+1) as floats, zero when not recovered; ``ValueError`` on a wrong length."""
    T = station.n_steps
    w = np.asarray(braking_kwh, dtype=float)
    if w.ndim not in (1, 2) or w.shape[-1] != T + 1:
        raise ValueError(f"scenarios of T+1={T + 1} values expected, got shape {w.shape}")
    w = np.atleast_2d(w)
    return np.zeros_like(w) if not recover_braking else np.ascontiguousarray(w)


def run_day(
    station: Station,
    policy: Policy,
    braking_kwh: np.ndarray,
    *,
    recover_braking: bool = True,
    compiled: bool = True,
) -> DayResult:
    """Play ``policy`` in closed loop on one braking scenario, its controls re-simulated by the simulator.

    A policy that offers :meth:`Policy.compiled` is played in compiled code, any other step by step.

    Parameters
    ----------
    braking_kwh : ndarray, (T+1,), kWh per step
    recover_braking : bool
        False sets the braking to zero (the paper's reference case).
    compiled : bool
        False plays every policy step by step through ``decide``, each call timed.

    Returns
    -------
    DayResult
        Its trajectory is :func:`ems_core.dynamics.simulate`'s.

    Raises
    ------
    ems_core.dynamics.InfeasibleControl
        The policy broke a bound or the minimum dwell.
    """
    if np.ndim(braking_kwh) != 1:
        raise ValueError(f"one scenario of T+1={station.n_steps + 1} values expected, got shape {np.shape(braking_kwh)}")
    days = play_days(station, policy, braking_kwh, recover_braking=recover_braking, compiled=compiled)
    w = _scenarios(station, braking_kwh, recover_braking)[0]
    traj = dynamics.simulate(station, days.battery_kw[0], days.mode[0], w)
    times = days.decision_times_s if days.decision_times_s is not None else np.full(station.n_steps,
                                                                                      days.decision_mean_s[0])
    return DayResult(traj, times, int(days.failures[0]), int(days.fallback_decisions[0]), int(days.clips[0]),
                     {k: float(v[0]) for k, v in days.extras.items()})


@dataclass(frozen=True)
class PlayedDays:
    """Days played in closed loop, a row a scenario: the controls, decision times, fault counts and figures."""
    battery_kw: np.ndarray  # (n, T) u^b_t, kW
    mode: np.ndarray  # (n, T) int64
    decision_mean_s: np.ndarray  # (n,) mean wall time of a decision; played compiled, the chunk's mean
    decision_max_s: np.ndarray  # (n,) the largest; played compiled, the chunk's mean
    failures: np.ndarray  # (n,) int64, as in DecisionStats
    fallback_decisions: np.ndarray  # (n,) int64
    clips: np.ndarray  # (n,) int64
    extras: dict  # name -> (n,) Policy.day_summary(), NaN on a day without it
    decision_times_s: np.ndarray | None = None  # (T,) of the last day, when played step by step


def compiled_decision(policy: Policy) -> CompiledDecision | None:
    """``policy.compiled()``, or None when a subclass overrides ``decide`` below the class that defines ``compiled``.

    Such a subclass decides otherwise than the compiled decision it inherits: it is played step by step.
    """
    mro = type(policy).__mro__
    owner = next(k for k in mro if "compiled" in vars(k))
    decider = next(k for k in mro if "decide" in vars(k))
    if decider is not owner and issubclass(decider, owner):
        return None
    return policy.compiled()


def play_days(station: Station, policy: Policy, braking_kwh: np.ndarray, *, recover_braking: bool = True,
              compiled: bool = True) -> PlayedDays:
    """Play ``policy`` in closed loop on each scenario, a row of ``braking_kwh`` ((n, T+1) or (T+1,), kWh per step).

    In compiled code when the policy offers it and ``compiled`` is True, else step by step. Not
    re-simulated: :func:`run_day` and the assessment check the controls with the simulator.
    """
    w = _scenarios(station, braking_kwh, recover_braking)
    n, T = w.shape[0], station.n_steps
    compiled = compiled_decision(policy) if compiled else None
    if compiled is not None:
        policy.stats.reset()
        ub, mode = np.empty((n, T)), np.empty((n, T), dtype=np.int64)
        t0 = time.perf_counter()
        play_compiled(compiled.decide, compiled.tables, loop_station(station), w, ub, mode)
        per = np.full(n, (time.perf_counter() - t0) / (n * T))
        zero = np.zeros(n, dtype=np.int64)
        return PlayedDays(ub, mode, per, per.copy(), zero, zero.copy(), zero.copy(), {})
    return _play_python(station, policy, w)


def _play_python(station: Station, policy: Policy, w: np.ndarray) -> PlayedDays:
    """:func:`play_days` of a policy without a compiled decision: :func:`_closed_loop` a day."""
    n, T = w.shape[0], station.n_steps
    ub, mode = np.empty((n, T)), np.empty((n, T), dtype=np.int64)
    mean, top = np.empty(n), np.empty(n)
    counts = np.zeros((3, n), dtype=np.int64)
    extras: dict[str, np.ndarray] = {}
    times = None
    for i in range(n):
        policy.stats.reset()
        policy.start_day(w[i] if policy.clairvoyant else None)
        ub[i], mode[i], times = _closed_loop(station, policy, w[i])
        mean[i], top[i] = times.mean(), times.max()
        st = policy.stats
        counts[:, i] = st.failures, st.fallback_decisions, st.clips
        for k, v in policy.day_summary().items():  # a policy's own per-day figures (a bound, a solve status)
            extras.setdefault(k, np.full(n, np.nan))[i] = v
    return PlayedDays(ub, mode, mean, top, counts[0], counts[1], counts[2], extras, times)


class LoopStation(NamedTuple):
    """What the compiled closed loop reads of the station: the PM10 step, the battery, the initial state, the dwell."""

    pm10_a: np.ndarray  # (T, 2)
    pm10_b: np.ndarray  # (T, 2) µg/m³
    battery: tuple  # dynamics.BatteryParams
    soc0_kwh: float
    pm10_0_ugm3: float
    min_dwell_steps: int


def loop_station(station: Station) -> tuple:
    """The :class:`LoopStation` of ``station``, as the plain tuple :func:`play_compiled` takes."""
    A, B = dynamics.pm10_coefficients(station)
    return (A, B, tuple(dynamics.battery_params(station)), float(station.battery.initial_soc_kwh),
            float(station.air.initial_pm10_ugm3), int(station.ventilation.min_dwell_steps))


def _play(tables, station, braking_kwh, ub_out, mode_out):
    """The closed loop of the decision ``_decide`` on each scenario, a row of ``braking_kwh`` (n, T+1).

    The template of :func:`play_compiled`'s loops, compiled once per decision with ``_decide`` bound to it.
    """
    st = LoopStation(*station)
    n, T = ub_out.shape
    for i in range(n):
        s = st.soc0_kwh
        c = st.pm10_0_ugm3
        prev = -1
        held = 0
        for t in range(T):
            u, m = _decide(tables, t, s, c, braking_kwh[i, t], prev, held)
            ub_out[i, t] = u
            mode_out[i, t] = m
            s, c = dynamics.step_state(t, s, c, u, m, st.pm10_a, st.pm10_b, st.battery)
            prev, held = mode_state_after(st.min_dwell_steps, prev, held, m)


_decide = reference_decision  # the template's decision; each loop of _LOOPS binds its own
_LOOPS: dict = {}


def _loop_for(decide):
    """The closed loop compiled for ``decide``, under its own name: the decision is a global, so the code is cached on disk."""
    loop = _LOOPS.get(decide)
    if loop is None:
        f = decide.py_func
        name = f"_play__{f.__module__.replace('.', '_')}__{f.__name__}"
        scope = dict(_play.__globals__, _decide=decide)
        g = types.FunctionType(_play.__code__.replace(co_name=name, co_qualname=name), scope, name)
        g.__qualname__ = name
        loop = _LOOPS[decide] = jit(g)
    return loop


def play_compiled(decide, tables, station, braking_kwh, ub_out, mode_out) -> None:
    """The closed loop of a compiled decision on each scenario, a row of ``braking_kwh`` (n, T+1), in one call.

    ``decide`` and ``tables`` are a :class:`CompiledDecision`'s, ``station`` a :class:`LoopStation`
    tuple; ``ub_out`` (n, T, kW) and ``mode_out`` (n, T) receive the controls.
    """
    _loop_for(decide)(tables, station, braking_kwh, ub_out, mode_out)


def _closed_loop(station: Station, policy: Policy, w: np.ndarray):
    """The day's decisions, each told the state the previous ones led to: (ub_kw, mode, times_s), each (T,)."""
    T = station.n_steps
    A, B = dynamics.pm10_coefficients(station)
    battery = tuple(dynamics.battery_params(station))
    ub = np.empty(T)
    mode = np.empty(T, dtype=np.int64)
    times = np.empty(T)
    s, c = float(station.battery.initial_soc_kwh), float(station.air.initial_pm10_ugm3)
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
        s, c = dynamics.step_state(t, s, c, float(u), int(m), A, B, battery)  # re-checked by simulate
        prev, held = next_mode_state(dwell, prev, held, int(m))
    return ub, mode, times
