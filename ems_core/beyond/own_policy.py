"""Bring your own controller: the decision protocol, loading a user's policy, and its fault-tolerant assessment.

A user's policy is any object with the :class:`~ems_core.policies.Policy` methods (``decide``, and
optionally ``observe_mode`` and ``start_day``). :func:`assess_own_policies` puts it into the sealed
assessment beside the project's strategies, behind a :class:`GuardedPolicy` that turns every fault
into a counted, located record and a safe control. The protocol and the report: docs/own-controller.md.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import math
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ems_core import assess, dynamics, fingerprint, outputs, paths, progress, report
from ems_core.policies import DecisionStats, Policy, locked_mode
from ems_core.profiles import Profile
from ems_core.station import Station

#: the longest one decision may take (s): past it the decision is discarded, counted as a ``timeout``
#: and replaced by the safe control; the run's first decision (a JIT compiles then) is not limited
#: (docs/own-controller.md, "Faults")
DECISION_TIME_LIMIT_S = 1.0
#: a decision still running after this many seconds is stopped (SIGALRM, main thread only) as a ``timeout``
HANG_LIMIT_S = 60.0
#: how far outside the feasible battery range (kW) a power is clipped into it rather than refused
CLIP_TOL_KW = 1e-6
#: the kinds of fault a user's decision can have, in the order of the report's columns
FAULT_KINDS = ("raised", "timeout", "bad_output", "not_finite", "infeasible_power", "bad_mode", "dwell")
#: the project's strategies a user's policy is compared with, scenario by scenario
COMPARED_WITH = ("sdpo", "sdpa", "sdpl", "mpc", "greedy")
#: at most this many faults are kept in detail (scenario, step, message); all are counted
MAX_FAULT_RECORDS = 1000


class ProtocolError(TypeError):
    """An object that does not follow the decision protocol, or a policy spec that names none."""


class DecisionTimeout(Exception):
    """A decision ran past its time limit."""


@dataclass(frozen=True)
class Fault:
    """One faulty decision: where it happened, of which kind, and what was wrong."""

    scenario: int
    step: int
    kind: str  # one of FAULT_KINDS
    message: str


def load_policy(spec: str):
    """The object a spec ``package.module:Name`` or ``path/to/file.py:Name`` names.

    Raises
    ------
    ProtocolError
        The spec has no ``:Name``, or its module or name cannot be found.
    """
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise ProtocolError(f"a policy is named as package.module:Name or path/to/file.py:Name, got {spec!r}")
    try:
        module = _import_module(module_name)
    except (ImportError, OSError, SyntaxError) as e:
        raise ProtocolError(f"cannot import {module_name!r} for policy {spec!r}: {e}") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ProtocolError(f"{module_name!r} has no {attr!r} (policy {spec!r})") from None


def _import_module(name: str):
    """A module by dotted name, or from a ``.py`` file's path."""
    if not name.endswith(".py"):
        return importlib.import_module(name)
    path = Path(name).resolve()
    if not path.is_file():
        raise ImportError(f"no file {path}")
    mod_name = f"_own_policy_{fingerprint.digest(str(path), length=12)}"
    mod_spec = importlib.util.spec_from_file_location(mod_name, path)
    module = importlib.util.module_from_spec(mod_spec)
    sys.modules[mod_name] = module
    mod_spec.loader.exec_module(module)
    return module


def instantiate(obj, station: Station, profile: Profile):
    """The decision object of ``obj``: itself if it has ``decide``, else ``obj(station, profile)``.

    Raises
    ------
    ProtocolError
        ``obj`` neither decides nor builds an object that does, or it is clairvoyant.
    """
    if not _decides(obj):
        if not callable(obj):
            raise ProtocolError(f"{obj!r} has no decide(t, soc_kwh, pm10_ugm3, last_braking_kwh) and is not a builder")
        obj = obj(station, profile)
    check_protocol(obj)
    return obj


def _decides(obj) -> bool:
    return not inspect.isclass(obj) and callable(getattr(obj, "decide", None))


def check_protocol(obj) -> None:
    """Refuse (:class:`ProtocolError`) an object without ``decide`` of four arguments, or a clairvoyant one."""
    if not _decides(obj):
        raise ProtocolError(f"{obj!r} has no method decide(t, soc_kwh, pm10_ugm3, last_braking_kwh)")
    try:
        inspect.signature(obj.decide).bind(0, 0.0, 0.0, 0.0)
    except TypeError:
        raise ProtocolError(f"{type(obj).__name__}.decide must take (t, soc_kwh, pm10_ugm3, last_braking_kwh)") from None
    except ValueError:  # a builtin without a signature: trust it
        pass
    if getattr(obj, "clairvoyant", False):
        raise ProtocolError(f"{type(obj).__name__} is clairvoyant: a controller never sees the day's future braking")


def code_digest(obj) -> str:
    """A digest of the source of the module that defines ``obj`` (its class's, for an instance)."""
    target = obj if inspect.isclass(obj) or inspect.isfunction(obj) else type(obj)
    module = inspect.getmodule(target)
    try:
        src = inspect.getsource(module) if module is not None else repr(target)
    except (OSError, TypeError):
        src = repr(target)
    return fingerprint.digest(getattr(module, "__name__", ""), src, length=16)


# -- the guard: every decision checked, every fault counted and located ------------------------


def _expired(signum, frame):
    raise DecisionTimeout(f"no decision within {HANG_LIMIT_S:g} s")


def _alarm_usable() -> bool:
    """True where a SIGALRM timer can stop a decision: the main thread of a Unix process."""
    return hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()


class GuardedPolicy(Policy):
    """A user's policy behind checks: a faulty decision is recorded and replaced by the safe control.

    The safe control is the battery idle (always feasible) and the mode the dwell imposes, else the
    previous one, else high airflow (docs/own-controller.md, "Faults").

    Parameters
    ----------
    inner : object
        Follows the protocol (:func:`check_protocol`).
    time_limit_s : float
        The per-decision limit, :data:`DECISION_TIME_LIMIT_S` by default.
    """

    def __init__(self, station: Station, inner, name: str, time_limit_s: float = DECISION_TIME_LIMIT_S):
        check_protocol(inner)
        if not (isinstance(time_limit_s, (int, float)) and time_limit_s > 0 and math.isfinite(time_limit_s)):
            raise ValueError(f"the decision time limit must be a positive number of seconds, got {time_limit_s!r}")
        super().__init__()
        self.station, self.inner, self.name, self.time_limit_s = station, inner, name, float(time_limit_s)
        own = getattr(inner, "stats", None)
        self.stats = own if isinstance(own, DecisionStats) else DecisionStats()  # a Policy's own counts go on
        self.offline_time_s = float(getattr(inner, "offline_time_s", 0.0) or 0.0)
        self.faults: list[Fault] = []
        self.fault_counts = {k: 0 for k in FAULT_KINDS}
        self.scenario = -1
        self._day = {k: 0 for k in FAULT_KINDS}
        self._warm = False  # the first decision may compile: it is not time-limited
        self._previous_handler = None  # the SIGALRM handler before the day's, while a day runs

    def start_day(self, braking_kwh=None) -> None:
        """Start the next scenario; the inner policy is told nothing of the day's braking."""
        self.scenario += 1
        self._day = {k: 0 for k in FAULT_KINDS}
        if self._previous_handler is None and _alarm_usable():  # one handler a day, not one a decision
            self._previous_handler = signal.signal(signal.SIGALRM, _expired)
        start = getattr(self.inner, "start_day", None)
        if callable(start):
            start(None)

    def observe_mode(self, prev_mode, steps_in_mode) -> None:
        """Keep the ventilation state and pass it on to the inner policy."""
        super().observe_mode(prev_mode, steps_in_mode)
        observe = getattr(self.inner, "observe_mode", None)
        if callable(observe):
            observe(prev_mode, steps_in_mode)

    def day_summary(self) -> dict[str, float]:
        """The day's faults of each kind, recorded by the assessment as ``faults_<kind>``; the day's end."""
        if self._previous_handler is not None:
            signal.signal(signal.SIGALRM, self._previous_handler)
            self._previous_handler = None
        return {f"faults_{k}": float(v) for k, v in self._day.items()}

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        """The inner policy's controls if they are sound, else the safe control (the fault is recorded)."""
        alarm = self._previous_handler is not None
        t0 = time.perf_counter()
        try:
            if alarm:
                signal.setitimer(signal.ITIMER_REAL, max(HANG_LIMIT_S, self.time_limit_s))
            try:
                out = self.inner.decide(t, soc_kwh, pm10_ugm3, last_braking_kwh)
            finally:
                if alarm:
                    signal.setitimer(signal.ITIMER_REAL, 0.0)
        except DecisionTimeout as e:
            return self._fault(t, soc_kwh, "timeout", str(e))
        except Exception as e:  # noqa: BLE001 (a user's policy may raise anything; Ctrl-C still stops the run)
            return self._fault(t, soc_kwh, "raised", f"{type(e).__name__}: {e}")
        finally:
            warm, self._warm = self._warm, True
        if warm and time.perf_counter() - t0 > self.time_limit_s:
            return self._fault(t, soc_kwh, "timeout", f"no decision within {self.time_limit_s:g} s")
        kind, message, control = self._checked(soc_kwh, out)
        return control if kind is None else self._fault(t, soc_kwh, kind, message)

    def _checked(self, soc_kwh: float, out):
        """(None, "", control) for a sound decision, clipped within :data:`CLIP_TOL_KW`; else (kind, message, None)."""
        try:
            u, m = out
            u = float(u)
        except (TypeError, ValueError):
            return "bad_output", f"decide returned {out!r}, not (battery_kw, mode)", None
        if not math.isfinite(u):
            return "not_finite", f"battery power {u!r}", None
        lo, hi = dynamics.feasible_power_range(self.station, soc_kwh)
        if u < lo - CLIP_TOL_KW or u > hi + CLIP_TOL_KW:
            return "infeasible_power", f"battery power {u:.6g} kW outside [{lo:.6g}, {hi:.6g}] at SoC {soc_kwh:.6g} kWh", None
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m not in (0, 1):
            return "bad_mode", f"ventilation mode {m!r}, not 0 or 1", None
        lock = locked_mode(self.station.ventilation.min_dwell_steps, self.prev_mode, self.steps_in_mode)
        if lock is not None and int(m) != lock:
            return "dwell", f"mode {int(m)} while the minimum dwell keeps mode {lock}", None
        if u < lo or u > hi:
            self.stats.clips += 1
            u = min(max(u, lo), hi)
        return None, "", (u, int(m))

    def _fault(self, t: int, soc_kwh: float, kind: str, message: str) -> tuple[float, int]:
        """Record a fault of step ``t`` and return the safe control."""
        self.fault_counts[kind] += 1
        self._day[kind] += 1
        self.stats.failures += 1
        self.stats.fallback_decisions += 1
        if len(self.faults) < MAX_FAULT_RECORDS:
            self.faults.append(Fault(self.scenario, int(t), kind, message[:300]))
        lock = locked_mode(self.station.ventilation.min_dwell_steps, self.prev_mode, self.steps_in_mode)
        mode = lock if lock is not None else (1 if self.prev_mode is None else self.prev_mode)
        return 0.0, int(mode)


# -- the sealed assessment of a user's policy ---------------------------------------------------

#: the project's strategies assessed beside a user's by default: every one but the MILP check
DEFAULT_STRATEGIES = tuple(s for s in assess.STRATEGIES if s not in assess.CHECKS)


@dataclass
class OwnAssessment:
    """The assessment of user policies beside the project's: the merged result, the faults, where the report is."""

    station: Station
    result: assess.AssessmentResult
    faults: dict[str, list[Fault]]  # policy name -> its recorded faults (at most MAX_FAULT_RECORDS each)
    fault_counts: dict[str, dict[str, int]]  # policy name -> kind -> count
    out_dir: Path
    data: dict = field(default_factory=dict)  # the contents of own_results.json


def check_name(name: str) -> str:
    """``name`` if it can name a policy in the report (letters, digits, ``_`` and ``-``, not a project strategy)."""
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ValueError(f"a policy's name is letters, digits, '_' and '-', got {name!r}")
    if name in assess.STRATEGIES:
        raise ValueError(f"{name!r} is a project strategy's name; choose another for your policy")
    return name


def run_guarded(station: Station, profile: Profile, name: str, guard: GuardedPolicy, braking_kwh: np.ndarray,
                ) -> assess.AssessmentResult:
    """Play ``guard`` on the scenarios ``braking_kwh`` (n, T+1) with the assessment's own chunk runner.

    It runs in this process (serially, so that the time limit holds), into a temporary cache that is
    removed afterwards: a user's policy is never cached.
    """
    assess.STRATEGIES[name] = lambda station, profile: guard
    try:
        with tempfile.TemporaryDirectory(prefix="own-policy-") as tmp:
            return assess.assess(station, profile, braking_kwh, [name], executor="serial", cache_root=Path(tmp),
                                 progress=True)
    finally:
        del assess.STRATEGIES[name]
        for k in [k for k in assess._POLICIES if k[2] == name]:
            del assess._POLICIES[k]


def merge_results(a: assess.AssessmentResult, b: assess.AssessmentResult) -> assess.AssessmentResult:
    """One result with the strategies of ``a`` then those of ``b``, on the same scenarios."""
    if not np.array_equal(a.braking_kwh, b.braking_kwh):
        raise ValueError("the two results are not on the same assessment scenarios")
    return assess.AssessmentResult(
        a.profile, [*a.strategies, *b.strategies], {**a.metrics, **b.metrics}, {**a.controls, **b.controls},
        {**a.offline_time_s, **b.offline_time_s}, a.braking_kwh,
        a.scenario_indices if len(a.scenario_indices) >= len(b.scenario_indices) else b.scenario_indices,
        a.wall_time_s + b.wall_time_s, {**a.compute_time_s, **b.compute_time_s}, {**a.n_chunks, **b.n_chunks})


def assess_own_policies(policies: dict, profile: str | Profile = "quick", *, station: Station | None = None,
                        strategies=DEFAULT_STRATEGIES, executor: str = "process", n_workers: int | None = None,
                        scheduler: str | None = None, time_limit_s: float = DECISION_TIME_LIMIT_S, n_scenarios: int | None = None,
                        out_dir: Path | None = None) -> OwnAssessment:
    """Assess user policies on the sealed set beside the project's strategies and write their report.

    Parameters
    ----------
    policies : dict of str to object
        Name -> a protocol object, or a builder ``(station, profile) -> object`` (:func:`instantiate`).
    strategies : sequence of str
        The project's strategies beside them (cached as usual); the reference is added if missing.
    executor, n_workers, scheduler
        How the project's strategies run (:func:`ems_core.assess.assess`); a user's policy runs here, serially.
    time_limit_s : float
        The per-decision limit (s).
    n_scenarios : int, optional
        Only the first that many sealed scenarios (a quick look); default all.
    out_dir : Path, optional
        Default a folder of its own under ``build/<profile>/own/``, never ``figures/``.

    Raises
    ------
    ProtocolError
        A policy that does not follow the protocol.
    ValueError
        A bad name, strategy, executor or count.
    """
    from ems_core.profiles import get_profile, validate_profile
    from ems_core.scenarios import load_or_make_sets
    from ems_core.tuning import tuned_station

    profile = validate_profile(get_profile(profile) if isinstance(profile, str) else profile)
    names, strategies = _checked_arguments(policies, strategies, executor, n_workers, time_limit_s, n_scenarios)
    station, _ = tuned_station(profile, station, executor=executor, n_workers=n_workers, scheduler=scheduler)
    strategies, why = assess.applicable_strategies(station, strategies)
    if why:
        progress.note(f"assessing {why}")
    guards = {n: GuardedPolicy(station, instantiate(policies[n], station, profile), n, time_limit_s) for n in names}
    _, sealed = load_or_make_sets(station, profile)
    w = sealed.braking_kwh[: n_scenarios or sealed.n]
    progress.note(f"assessing {', '.join(strategies)} and {', '.join(names)} on {len(w):,} sealed scenarios")
    res = assess.assess(station, profile, w, strategies, executor=executor, n_workers=n_workers, scheduler=scheduler)
    for n, g in guards.items():
        res = merge_results(res, run_guarded(station, profile, n, g, w))
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir(profile, station, strategies, guards, time_limit_s)
    own = OwnAssessment(station, res, {n: g.faults for n, g in guards.items()},
                        {n: dict(g.fault_counts) for n, g in guards.items()}, out_dir)
    own.data = write_report(own, profile.name, {"time_limit_s": time_limit_s, "n_assessment": len(w)})
    progress.note(f"report written to {paths.relative_to_project(out_dir)}")
    return own


def _checked_arguments(policies: dict, strategies, executor: str, n_workers, time_limit_s, n_scenarios):
    """The policies' names and the strategies (reference added), every argument checked before any work."""
    names = [check_name(n) for n in policies]
    if not names:
        raise ValueError("no policy to assess: pass {name: policy}")
    for obj in policies.values():  # an object now, before λ is tuned; a builder's object once it is built
        if _decides(obj) or not callable(obj):
            check_protocol(obj)
    strategies, _ = assess.with_reference(assess.validate_strategies(strategies))
    assess.validate_executor(executor, n_workers)
    if isinstance(time_limit_s, bool) or not isinstance(time_limit_s, (int, float)) or not 0 < time_limit_s < math.inf:
        raise ValueError(f"the decision time limit must be a positive number of seconds, got {time_limit_s!r}")
    if n_scenarios is not None and (isinstance(n_scenarios, bool) or not isinstance(n_scenarios, int) or n_scenarios < 2):
        raise ValueError(f"n_scenarios must be a whole number ≥ 2 (the intervals need two), got {n_scenarios!r}")
    return names, strategies


def default_out_dir(profile: Profile, station: Station, strategies, guards: dict, time_limit_s: float) -> Path:
    """``build/<profile>/own/<names>-<digest>``: the digest holds the station, settings, strategies and policies' code."""
    key = fingerprint.digest(station.to_dict(), profile.describe(), list(strategies), time_limit_s,
                             {n: code_digest(g.inner) for n, g in guards.items()}, length=8)
    return paths.BUILD_DIR / profile.name / "own" / f"{'+'.join(guards)}-{key}"


# -- the report ------------------------------------------------------------------------------------


def comparison_rows(res: assess.AssessmentResult, name: str, metrics=("objective", "cost_eur")) -> list[dict]:
    """``name`` against each of :data:`COMPARED_WITH` it ran beside: paired wins, mean difference and its 95 % interval."""
    rows = []
    for metric in metrics:
        for other in (s for s in COMPARED_WITH if s in res.strategies):
            xa, xb = report.paired(res, name, other, metric)
            d = xa - xb
            mean, lo, hi = report.paired_t_interval(d)
            rows.append({"metric": metric, "policy": name, "against": report.LABELS.get(other, other),
                         "scenarios": len(d), "policy_wins": int((d < 0).sum()), "against_wins": int((d > 0).sum()),
                         "ties": int((d == 0).sum()), "mean_policy_minus_against_eur": mean,
                         "ci95_low_eur": lo, "ci95_high_eur": hi})
    return rows


def baselines_rows(res: assess.AssessmentResult) -> list[dict]:
    """Every strategy ranked by its mean daily criterion, with its money saving and the share of the bracket it captures.

    The clairvoyant bracket's own row, when present, heads the table as the bound no controller reaches.
    """
    share = {r["strategy"]: r for r in report.foresight_share(res)}
    rows = []
    for r in report.results_rows(res):
        if r["strategy"] == report.LABELS["reference"]:
            continue
        s = share.get(r["strategy"], {})
        rows.append({"strategy": r["strategy"], "criterion_eur": r["criterion_eur"],
                     "money_savings_eur": r["money_savings_eur"], "pm10_mean_ugm3": r["pm10_mean_ugm3"],
                     "bracket_share_vs_lower": s.get("share_vs_lower", float("nan")),
                     "bracket_share_vs_plan": s.get("share_vs_plan", float("nan")),
                     "switches_per_day": r["switches_per_day_mean"], "cycles_per_day": r["cycles_per_day"],
                     "online_time_ms": r["online_time_ms"], "scenarios": r["scenarios"]})
    rows.sort(key=lambda r: r["criterion_eur"])
    return [{"rank": i + 1, **r} for i, r in enumerate(rows)]


BASELINES_PREAMBLE = (
    "Every strategy on the sealed assessment scenarios, best first by its mean daily criterion "
    "(money + λ·PM10, €). The bracket shares are the part of the clairvoyant saving over the reference "
    "that a strategy captures, against the bracket's lower bound and against its feasible plan "
    "(docs/own-controller.md, \"Baselines a controller should beat\").")


def write_baselines(res: assess.AssessmentResult, out_dir: Path) -> list[dict]:
    """Write ``baselines.{csv,md}`` (:func:`baselines_rows`) into ``out_dir``; returns its rows."""
    rows = baselines_rows(res)
    outputs.write_table(Path(out_dir) / "baselines", rows, digits=4, preamble=BASELINES_PREAMBLE)
    return rows


def fault_rows(own: OwnAssessment) -> list[dict]:
    """Per user policy: its faults of each kind, and on how many scenarios any happened."""
    rows = []
    for name, counts in own.fault_counts.items():
        m = own.result.metrics[name]
        rows.append({"policy": name, "scenarios": own.result.n_scenarios(name),
                     "scenarios_with_faults": int((m["fallback_decisions"] > 0).sum()),
                     "faults": int(sum(counts.values())), **counts})
    return rows


def write_report(own: OwnAssessment, profile: str, meta: dict) -> dict:
    """Write the report of an :class:`OwnAssessment` into its folder as one set of files; returns own_results.json."""
    res, names = own.result, list(own.faults)
    rows = report.results_rows(res)
    comparisons = [r for n in names for r in comparison_rows(res, n)]
    share = report.foresight_share(res)
    faults = fault_rows(own)
    meta = {**meta, "policies": names}
    with outputs.staged(own.out_dir) as out:
        outputs.write_table(out / "results_table", rows)
        outputs.write_table(out / "comparisons", comparisons)
        if share:
            outputs.write_table(out / "foresight_share", share)
        baselines = write_baselines(res, out)
        outputs.write_table(out / "faults_summary", faults)
        outputs.write_csv(out / "faults.csv", [fault_row(f, n) for n in names for f in own.faults[n]],
                          ["policy", "scenario", "step", "kind", "message"])
        own.station.to_toml(out / "station_used.toml")
        data = {"policies": names, "strategies": {r["strategy"]: r for r in rows}, "comparisons": comparisons,
                "foresight_share": share, "baselines": baselines, "faults": faults}
        outputs.write_json(out / "own_results.json", data, profile=profile, **meta)
    return data


def fault_row(f: Fault, policy: str) -> dict:
    """A fault as a row of ``faults.csv``."""
    return {"policy": policy, "scenario": f.scenario, "step": f.step, "kind": f.kind, "message": f.message}
