"""Benchmark of the braking scenario generator: wall time of generate_braking and make_sets.

    .venv/bin/python benchmarks/bench_scenarios.py --profile quick|paper [--repeat 3] [--sizes 3000,15000]

On the shipped station, times :func:`ems_core.scenarios.generate_braking` for
the profile's set sizes (optimization, assessment, both together: the paper
profile's 5,000 + 10,000 = 15,000 is what ``make reproduce`` generates) and
:func:`ems_core.scenarios.make_sets` for the profile's two sets. Prints the
table and writes ``scenarios_benchmark.md`` / ``.csv`` and
``scenarios_benchmark.json`` to ``paths.figures_dir(profile)`` (paper →
``figures/``, quick → ``build/quick/figures/``).

Wall times (``time.perf_counter``), best and median of ``--repeat`` runs, each
from a fresh ``Generator`` of the same seed. The machine's load at the start
is in the table's preamble: other processes share the machine, so compare
best times. Nothing measured here decides a result, and no test asserts a time.
"""

from __future__ import annotations

import os
import statistics
import time

import _repeat_bench  # benchmarks/, this script's folder
import numpy as np

from ems_core.profiles import get_profile
from ems_core.scenarios import generate_braking, make_sets
from ems_core.station import default_station

COLUMNS = ["what", "n_scenarios", "best_s", "median_s", "repeats", "scenarios_per_s", "array_mb"]
#: seed of every timed draw (the values are not looked at, only the time)
SEED = 4


def _times(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _row(what: str, n: int, times: list[float], n_steps: int) -> dict:
    best = min(times)
    return {"what": what, "n_scenarios": n, "best_s": best, "median_s": statistics.median(times),
            "repeats": len(times), "scenarios_per_s": n / best, "array_mb": n * (n_steps + 1) * 8 / 1e6}


def run_benchmark(profile_name: str, *, repeat: int = 3, sizes: list[int] | None = None) -> dict:
    prof = get_profile(profile_name)
    station = default_station()
    sz = prof.scenarios
    sizes = sizes or sorted({sz.n_optimization, sz.n_assessment, sz.n_optimization + sz.n_assessment})
    load0 = os.getloadavg()
    generate_braking(station, 10, np.random.default_rng(SEED))  # first call: imports and allocations outside the timings
    rows = []
    for n in sizes:
        t = _times(lambda n=n: generate_braking(station, n, np.random.default_rng(SEED)), repeat)
        rows.append(_row("generate_braking", n, t, station.n_steps))
        print(f"  generate_braking({n:,}): best {min(t):.3f} s", flush=True)
    t = _times(lambda: make_sets(station, sz), repeat)
    rows.append(_row("make_sets (optimization + assessment)", sz.n_optimization + sz.n_assessment, t, station.n_steps))
    print(f"  make_sets: best {min(t):.3f} s", flush=True)
    return {"profile": prof.name, "station": station.name, "n_steps": station.n_steps, "rows": rows,
            "cpu_count": os.cpu_count(), "load_average_start": list(load0), "load_average_end": list(os.getloadavg())}


def write_benchmark(bench: dict, out_dir) -> list:
    pre = (f"Scenario generator benchmark, profile {bench['profile']}, station {bench['station']!r} "
           f"(T = {bench['n_steps']}): wall time, best and median of repeats; {bench['cpu_count']} cores, "
           f"load average {bench['load_average_start'][0]:.2f} at start (other processes share the machine).")
    return _repeat_bench.write_files(bench, out_dir, "scenarios_benchmark", pre)


def _sizes_argument(ap) -> None:
    ap.add_argument("--sizes", type=_sizes, default=None, help="comma-separated scenario counts (default: the profile's set sizes)")


def _sizes(text: str) -> list[int] | None:
    return [int(s) for s in text.split(",") if s.strip()] or None


def main(argv=None) -> int:
    return _repeat_bench.main(__doc__, run_benchmark, write_benchmark, COLUMNS, argv, add_arguments=_sizes_argument)


if __name__ == "__main__":
    raise SystemExit(main())
