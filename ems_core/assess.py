"""Out-of-sample assessment: every strategy on every sealed assessment scenario.

Paper §V-D. Each strategy is named in :data:`STRATEGIES` by a builder
``(station, profile) -> Policy``; the builders fit what they need on the
*optimization* set only (the assessment scenarios reach a policy one
observation at a time, through :func:`ems_core.policies.run_day`).

The runner cuts the assessment set into chunks; a chunk is one task
(strategy × scenario range) that any executor can run: ``"serial"`` (this
process), ``"process"`` (a local process pool, the default) or ``"dask"``
(``dask.distributed``, on a :class:`~distributed.LocalCluster` or a scheduler
address). Finished chunks are written to the cache as ``.npz`` files keyed by
every input; a rerun skips them, so an interrupted run resumes where it
stopped. Policies are deterministic given a scenario, so the numbers do not
depend on the executor or on the chunking.

Per scenario we keep the money cost (€), the grid energy (kWh), the criterion
Σ L_t, mean and max PM10, braking recovered and wasted, ventilation energy,
decision times, solver failures, the three-way split of the savings (see
:func:`savings_split`) and the controls themselves.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ems_core import dynamics, paths
from ems_core.policies import GreedyPolicy, Policy, ReferencePolicy, run_day
from ems_core.profiles import Profile, get_profile
from ems_core.station import Station, from_dict

# -- the strategies --------------------------------------------------------------


def _build_reference(station: Station, profile: Profile) -> Policy:
    return ReferencePolicy()


def _build_greedy(station: Station, profile: Profile) -> Policy:
    return GreedyPolicy(station)


def _build_sdpo(station: Station, profile: Profile) -> Policy:
    from ems_core.sdp import build_sdpo_policy

    return build_sdpo_policy(station, profile)


def _build_sdpa(station: Station, profile: Profile) -> Policy:
    from ems_core.sdp import build_sdpa_policy

    return build_sdpa_policy(station, profile)


def _build_mpc(station: Station, profile: Profile) -> Policy:
    from ems_core.mpc import build_mpc_policy

    return build_mpc_policy(station, profile)


def _build_perfect_foresight(station: Station, profile: Profile) -> Policy:
    from ems_core.mpc import build_perfect_foresight_policy

    return build_perfect_foresight_policy(station, profile)


#: name -> builder; the order is the results table's
STRATEGIES: dict[str, Callable[[Station, Profile], Policy]] = {
    "reference": _build_reference,
    "greedy": _build_greedy,
    "mpc": _build_mpc,
    "sdpo": _build_sdpo,
    "sdpa": _build_sdpa,
    "perfect_foresight": _build_perfect_foresight,
}

METRICS = (
    "cost_eur",
    "energy_kwh",
    "objective",
    "mean_pm10_ugm3",
    "max_pm10_ugm3",
    "recovered_braking_kwh",
    "wasted_braking_kwh",
    "ventilation_kwh",
    "saving_braking_eur",
    "saving_ventilation_eur",
    "saving_battery_shift_eur",
    "decision_mean_s",
    "decision_max_s",
    "failures",
)


def savings_split(station: Station, tr: dynamics.Trajectory) -> dict[str, np.ndarray]:
    """Split the money saved against the reference case into three exact parts.

    With E^r = Δ(d + u^v + u^b) − b and w = (E^r)^- the wasted braking,
    p (E^r)^+ = pΔd + pΔu^v + pΔu^b − p(b − w). Against the reference cost
    Σ pΔ(d + u^v_high), the saving is therefore exactly

    * braking recovered: Σ p (b − w), the braking used, valued at its step's price;
    * ventilation: Σ pΔ(u^v_high − u^v);
    * battery shift: −Σ pΔu^b, what moving energy in time earned (off-peak/peak
      arbitrage) net of the round-trip losses.
    """
    p = station.inputs.price_eur_per_kwh[1:]
    dt = station.dt_h
    high = station.ventilation.powers_kw[1]
    return {
        "saving_braking_eur": (p * (tr.braking_kwh - tr.wasted_braking_kwh)).sum(-1),
        "saving_ventilation_eur": (p * dt * (high - tr.ventilation_kw)).sum(-1),
        "saving_battery_shift_eur": -(p * dt * tr.battery_kw).sum(-1),
    }


def metrics_of(station: Station, tr: dynamics.Trajectory) -> dict[str, np.ndarray]:
    out = {
        "cost_eur": tr.cost_eur,
        "energy_kwh": tr.energy_kwh,
        "objective": tr.objective,
        "mean_pm10_ugm3": tr.mean_pm10_ugm3,
        "max_pm10_ugm3": tr.max_pm10_ugm3,
        "recovered_braking_kwh": tr.recovered_braking_kwh,
        "wasted_braking_kwh": tr.wasted_braking_kwh.sum(-1),
        "ventilation_kwh": tr.ventilation_kw.sum(-1) * station.dt_h,
    }
    out.update(savings_split(station, tr))
    return out


# -- one chunk: the unit of work of every executor --------------------------------


@dataclass(frozen=True)
class ChunkTask:
    station: dict  # Station.to_dict(), so the task pickles small and plain
    profile: str
    strategy: str
    start: int  # first scenario index of the chunk
    braking_kwh: np.ndarray  # (n, T+1)
    out_path: str


_POLICIES: dict[tuple, tuple[Policy, float]] = {}  # per worker process: built once, reused by its chunks


def _policy_for(station: Station, profile: Profile, strategy: str) -> tuple[Policy, float]:
    builder = STRATEGIES[strategy]
    key = (json.dumps(station.to_dict(), sort_keys=True, default=str), profile.name, strategy, builder)
    if key not in _POLICIES:
        t0 = time.perf_counter()
        policy = builder(station, profile)
        build_s = time.perf_counter() - t0
        _POLICIES[key] = (policy, getattr(policy, "offline_time_s", 0.0) or build_s)
    return _POLICIES[key]


def run_chunk(task: ChunkTask) -> str:
    """Run one strategy on a range of scenarios; write its results to ``task.out_path``."""
    station = from_dict(task.station)
    profile = get_profile(task.profile)
    policy, offline_s = _policy_for(station, profile, task.strategy)
    n, T = task.braking_kwh.shape[0], station.n_steps
    ub = np.empty((n, T))
    mode = np.empty((n, T), dtype=np.int8)
    dec_mean, dec_max, fails = np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)
    for i in range(n):
        day = run_day(station, policy, task.braking_kwh[i], recover_braking=task.strategy != "reference")
        ub[i], mode[i] = day.trajectory.battery_kw, day.trajectory.mode
        dec_mean[i], dec_max[i], fails[i] = day.decision_times_s.mean(), day.decision_times_s.max(), day.failures
    w = task.braking_kwh if task.strategy != "reference" else np.zeros_like(task.braking_kwh)
    tr = dynamics.simulate(station, ub, mode, w)  # vectorised re-simulation checks every bound again
    res = metrics_of(station, tr)
    res.update(decision_mean_s=dec_mean, decision_max_s=dec_max, failures=fails)
    tmp = Path(task.out_path + ".tmp.npz")
    np.savez_compressed(tmp, start=task.start, ub_kw=ub, mode=mode, offline_time_s=offline_s, **res)
    os.replace(tmp, task.out_path)  # atomic: a chunk file is complete or absent
    return task.out_path


# -- executors -----------------------------------------------------------------------


def _run_serial(tasks, progress):
    for task in tasks:
        yield run_chunk(task)


def _run_processes(tasks, progress, n_workers):
    ctx = get_context("spawn")  # numba's threading layer is not fork-safe
    with ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx) as pool:
        futures = [pool.submit(run_chunk, t) for t in tasks]
        for f in as_completed(futures):
            yield f.result()


def _run_dask(tasks, progress, scheduler, n_workers):
    from distributed import Client, LocalCluster, as_completed as dask_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futures = client.map(run_chunk, tasks, pure=False)
        for f in dask_completed(futures):
            yield f.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# -- the runner ------------------------------------------------------------------------


def strategy_settings_key(strategy: str, profile: Profile) -> str:
    """The profile settings a strategy's decisions depend on, hashed into its chunk names.

    Only those: changing the MPC horizon recomputes MPC's chunks and no other, and
    the assessment's own settings (chunk size, caps) change nothing that is cached.
    """
    d = profile.describe()
    section = {"sdpo": "sdp", "sdpa": "sdp", "mpc": "mpc"}.get(strategy)
    return _digest(strategy, d[section] if section else None)[:8]


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(np.ascontiguousarray(p).tobytes())
            h.update(str(p.shape).encode())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


@dataclass
class AssessmentResult:
    """Per-scenario metrics and controls of each strategy on one assessment set."""

    profile: str
    strategies: list[str]
    metrics: dict[str, dict[str, np.ndarray]]  # strategy -> metric -> (n,)
    controls: dict[str, tuple[np.ndarray, np.ndarray]]  # strategy -> (ub_kw (n, T), mode (n, T))
    offline_time_s: dict[str, float]
    braking_kwh: np.ndarray  # (n, T+1) the assessment scenarios
    scenario_indices: np.ndarray  # which scenarios of the assessment set (n,)
    wall_time_s: float = 0.0

    def n_scenarios(self, strategy: str) -> int:
        return len(self.metrics[strategy]["cost_eur"])


def assess(
    station: Station,
    profile: Profile,
    braking_kwh: np.ndarray,
    strategies: Iterable[str] = tuple(STRATEGIES),
    *,
    executor: str = "process",
    n_workers: int | None = None,
    scheduler: str | None = None,
    chunk_size: int | None = None,
    n_scenarios: dict[str, int] | None = None,
    cache_root: Path | None = None,
    max_chunks: int | None = None,
    progress: bool = True,
) -> AssessmentResult:
    """Run ``strategies`` on the assessment scenarios ``braking_kwh`` (n, T+1).

    ``n_scenarios`` caps the count for a strategy (MPC is the slow one; the
    cap is stated in every table). ``max_chunks`` stops after that many new
    chunks (an interruption, for tests); a rerun resumes from the cache.
    """
    strategies = list(strategies)
    unknown = [s for s in strategies if s not in STRATEGIES]
    if unknown:
        raise ValueError(f"unknown strategies {unknown}; known: {list(STRATEGIES)}")
    if executor not in ("serial", "process", "dask"):
        raise ValueError(f"executor must be 'serial', 'process' or 'dask', got {executor!r}")
    w = np.asarray(braking_kwh, dtype=float)
    if w.ndim != 2 or w.shape[1] != station.n_steps + 1:
        raise ValueError(f"assessment scenarios must have shape (n, {station.n_steps + 1}), got {w.shape}")
    chunk_size = chunk_size or profile.assess.chunk_size
    n_workers = n_workers or min(2, os.cpu_count() or 1)
    caps = dict(n_scenarios or {})
    sdict = station.to_dict()
    root = Path(cache_root) if cache_root else paths.cache_dir(profile.name, "assess")
    run_dir = root / _digest(sdict, profile.name, profile.describe()["scenarios"], w)
    run_dir.mkdir(parents=True, exist_ok=True)

    tasks, files = [], {s: [] for s in strategies}
    for s in strategies:
        n = min(caps.get(s, len(w)), len(w))
        # at least four chunks per worker, so that a capped strategy (MPC on a few
        # hundred scenarios) still keeps every worker busy
        size = min(chunk_size, max(1, -(-n // (4 * n_workers))))
        for start in range(0, n, size):
            stop = min(start + size, n)
            out = run_dir / f"{s}_{strategy_settings_key(s, profile)}_{start:06d}_{stop:06d}.npz"
            files[s].append(out)
            if not out.is_file():
                tasks.append(ChunkTask(sdict, profile.name, s, start, w[start:stop], str(out)))
    if max_chunks is not None:
        tasks = tasks[:max_chunks]

    t0 = time.perf_counter()
    if tasks:
        runner = {
            "serial": lambda: _run_serial(tasks, progress),
            "process": lambda: _run_processes(tasks, progress, n_workers),
            "dask": lambda: _run_dask(tasks, progress, scheduler, n_workers),
        }[executor]()
        from tqdm.auto import tqdm

        for _ in tqdm(runner, total=len(tasks), desc=f"assessment ({executor})", unit="chunk", disable=not progress):
            pass
    wall = time.perf_counter() - t0
    if max_chunks is not None and any(not f.is_file() for fs in files.values() for f in fs):
        raise InterruptedError(f"stopped after {max_chunks} new chunk(s); rerun to resume from {run_dir}")
    return load_result(profile.name, strategies, files, w, wall)


def load_result(profile: str, strategies: list[str], files: dict[str, list[Path]], w: np.ndarray, wall: float = 0.0) -> AssessmentResult:
    metrics, controls, offline = {}, {}, {}
    idx = None
    for s in strategies:
        parts = []
        for f in files[s]:
            try:
                with np.load(f) as z:
                    parts.append({k: z[k] for k in z.files})
            except Exception as e:  # a damaged chunk: say which, and how to recover
                raise RuntimeError(f"assessment chunk {f} is unreadable ({e}); delete it and rerun") from e
        metrics[s] = {m: np.concatenate([p[m] for p in parts]) for m in METRICS}
        controls[s] = (np.concatenate([p["ub_kw"] for p in parts]), np.concatenate([p["mode"] for p in parts]))
        offline[s] = float(max(p["offline_time_s"] for p in parts))
        n = len(metrics[s]["cost_eur"])
        idx = np.arange(n) if idx is None or n > len(idx) else idx
    return AssessmentResult(profile, strategies, metrics, controls, offline, w, idx, wall)
