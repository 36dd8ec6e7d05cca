"""Benchmark of the training environment: how many steps a second ``env.step`` takes, beside run_day.

    .venv/bin/python benchmarks/bench_env.py --profile quick|paper [--repeat 3]

On the profile's optimization set of the shipped station, plays whole days of

* :class:`ems_core.beyond.gym_env.StationEnv` (the protocol's Dict form) and
  :class:`~ems_core.beyond.gym_env.FlatStationEnv` (one Box each way), driven by fixed
  actions drawn in advance, so that the time is the environment's;
* :func:`ems_core.policies.run_day` with the greedy rule, alone and behind the guard of a
  user's policy (:class:`ems_core.beyond.own_policy.GuardedPolicy`): the assessment's loop.

Prints the table and writes ``env_benchmark.md`` / ``.csv`` and ``env_benchmark.json`` to
``paths.figures_dir(profile)`` (paper → ``figures/``, quick → ``build/quick/figures/``). Wall
times (``time.perf_counter``), best and median of ``--repeat`` runs; the machine's load at the
start is in the preamble. Nothing measured here decides a result, and no test asserts a time.
"""

from __future__ import annotations

import os
import statistics
import time

import _repeat_bench  # benchmarks/, this script's folder
import numpy as np

from ems_core.beyond.gym_env import FlatStationEnv, StationEnv
from ems_core.beyond.own_policy import GuardedPolicy
from ems_core.policies import GreedyPolicy, run_day
from ems_core.profiles import get_profile
from ems_core.scenarios import load_or_make_sets
from ems_core.station import default_station

COLUMNS = ["what", "steps", "best_us_per_step", "median_us_per_step", "steps_per_s", "repeats"]
#: days played per repeat
DAYS = {"quick": 5, "paper": 20}


def _row(what: str, steps: int, totals: list[float]) -> dict:
    best, med = min(totals), statistics.median(totals)
    return {"what": what, "steps": steps, "best_us_per_step": 1e6 * best / steps,
            "median_us_per_step": 1e6 * med / steps, "steps_per_s": steps / best, "repeats": len(totals)}


def _episodes(env, actions: list) -> float:
    """Wall time (s) of one episode per list of actions."""
    t0 = time.perf_counter()
    for day, acts in enumerate(actions):
        env.reset(options={"day": day})
        for a in acts:
            env.step(a)
    return time.perf_counter() - t0


def _days(station, policy_of, w: np.ndarray) -> float:
    t0 = time.perf_counter()
    for day in w:
        run_day(station, policy_of(), day)
    return time.perf_counter() - t0


def run_benchmark(profile_name: str, *, repeat: int = 3) -> dict:
    prof = get_profile(profile_name)
    station = default_station()
    opt, _ = load_or_make_sets(station, prof)
    n_days, T = min(DAYS[prof.name], opt.n), station.n_steps
    rng = np.random.default_rng(0)
    b = station.battery
    flat = [list(rng.uniform(-1.0, 1.0, (T, 2))) for _ in range(n_days)]
    dict_acts = [[{"battery_kw": np.array([rng.uniform(b.power_min_kw, b.power_max_kw)]), "mode": int(rng.integers(2))}
                  for _ in range(T)] for _ in range(n_days)]
    w = opt.braking_kwh[:n_days]
    load0 = os.getloadavg()
    cases = [
        ("StationEnv.step (Dict spaces)", lambda: _episodes(StationEnv(station, opt), dict_acts)),
        ("FlatStationEnv.step (one Box each way)", lambda: _episodes(FlatStationEnv(station, opt), flat)),
        ("run_day, greedy (a decision and its step)", lambda: _days(station, lambda: GreedyPolicy(station), w)),
        ("run_day, greedy behind the guard of a user's policy",
         lambda: _days(station, lambda: GuardedPolicy(station, GreedyPolicy(station), "greedy"), w)),
    ]
    cases[0][1]()  # warm-up: the jitted battery formulas compile once
    rows = []
    for what, fn in cases:
        rows.append(_row(what, n_days * T, [fn() for _ in range(repeat)]))
        print(f"  {what}: {rows[-1]['steps_per_s']:,.0f} steps/s", flush=True)
    return {"profile": prof.name, "station": station.name, "days": n_days, "n_steps": T, "rows": rows,
            "cpu_count": os.cpu_count(), "load_average_start": list(load0), "load_average_end": list(os.getloadavg())}


def write_benchmark(bench: dict, out_dir) -> list:
    pre = (f"Training-environment benchmark, profile {bench['profile']}, station {bench['station']!r}: "
           f"{bench['days']} days of T = {bench['n_steps']} steps; wall time, best and median of repeats; one "
           f"process on {bench['cpu_count']} cores, load average {bench['load_average_start'][0]:.2f} at start "
           "(other processes share the machine).")
    return _repeat_bench.write_files(bench, out_dir, "env_benchmark", pre, COLUMNS)


def main(argv=None) -> int:
    return _repeat_bench.main(__doc__, run_benchmark, write_benchmark, COLUMNS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
