"""Benchmark of the noise laws: fitting μ_of and the log-AR(1), and the calls the optimizers make.

    .venv/bin/python benchmarks/bench_laws.py --profile quick|paper [--repeat 3]

On the profile's optimization set of the shipped station, times

* the fits: :func:`ems_core.laws.kmeans_law` (the profile's ``n_atoms``) and
  :func:`ems_core.laws.fit_for_optimizers`;
* what SDPA's offline tabulation asks of the law: ``conditional(t + 1, w grid)``
  for every step of the day on a grid of the profile's ``n_w`` points, the
  first pass (each step's residual and positive laws quantized and cached)
  and a second pass (cached);
* one online call as SDPA's policy makes it, ``conditional(t, w, n_atoms=10)``
  on 30 values of ``w`` at one step, cached (the measure a former test held
  to 5 ms);
* the MPC forecaster's call, ``forecast(t, w, h)`` at the profile's horizon,
  at every step of the day, first and second pass.

Prints the table and writes ``laws_benchmark.md`` / ``.csv`` and
``laws_benchmark.json`` to ``paths.figures_dir(profile)`` (paper →
``figures/``, quick → ``build/quick/figures/``). Wall times
(``time.perf_counter``), best and median of ``--repeat`` runs; every repeat of
a "first pass" fits a fresh law, so that its cache starts empty. The machine's
load at the start is in the preamble. Nothing measured here decides a result,
and no test asserts a time.
"""

from __future__ import annotations

import os
import statistics
import time

import _repeat_bench  # benchmarks/, this script's folder
import numpy as np

from ems_core import laws
from ems_core.profiles import get_profile
from ems_core.scenarios import load_or_make_sets
from ems_core.station import default_station

COLUMNS = ["what", "calls", "best_ms_per_call", "median_ms_per_call", "best_total_s", "repeats"]
#: the online call: w values and atoms per law, as SDPA's policy asks at one step
ONLINE_W_KWH = np.linspace(0.0, 15.0, 30)
ONLINE_N_ATOMS = 10
#: the step of the online call and of the forecast origin in the single-call rows
ONLINE_STEP = 300
#: calls timed together for the cached online call (one is too short for the clock)
ONLINE_CALLS = 100


def _row(what: str, calls: int, totals: list[float]) -> dict:
    best, med = min(totals), statistics.median(totals)
    return {"what": what, "calls": calls, "best_ms_per_call": 1e3 * best / calls,
            "median_ms_per_call": 1e3 * med / calls, "best_total_s": best, "repeats": len(totals)}


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run_benchmark(profile_name: str, *, repeat: int = 3) -> dict:
    prof = get_profile(profile_name)
    station = default_station()
    opt, _ = load_or_make_sets(station, prof)
    T = opt.n_steps
    n_atoms, n_w, h = prof.scenarios.n_atoms, prof.sdp.n_w, prof.mpc.horizon_steps
    # a w grid of n_w points over the sample's positive range (its layout does not change the work)
    pos = opt.braking_kwh[opt.braking_kwh > 0]
    w_grid = np.concatenate([[0.0], np.quantile(pos, np.linspace(0.0, 1.0, n_w - 1))])
    load0 = os.getloadavg()
    rows = []

    t = [_timed(lambda: laws.kmeans_law(opt, n_atoms)) for _ in range(repeat)]
    rows.append(_row(f"kmeans_law ({opt.n} scenarios, {n_atoms} atoms, T = {T})", 1, t))
    t = [_timed(lambda: laws.fit_for_optimizers(opt)) for _ in range(repeat)]
    rows.append(_row(f"fit_for_optimizers ({opt.n} scenarios)", 1, t))
    print(f"  fits: kmeans_law {rows[0]['best_total_s']:.3f} s, fit_for_optimizers {rows[1]['best_total_s']:.3f} s", flush=True)

    def day_of_conditionals(law):
        for k in range(T):
            law.conditional(k + 1, w_grid)

    def day_of_forecasts(law):
        for k in range(T):
            law.forecast(k, 1.0, h)

    first_c, second_c, first_f, second_f = [], [], [], []
    for _ in range(repeat):
        law = laws.fit_for_optimizers(opt)  # an empty cache
        first_c.append(_timed(lambda: day_of_conditionals(law)))
        second_c.append(_timed(lambda: day_of_conditionals(law)))
        first_f.append(_timed(lambda: day_of_forecasts(law)))
        second_f.append(_timed(lambda: day_of_forecasts(law)))
    rows.append(_row(f"conditional(t + 1, w grid of {n_w}) over the day, first pass", T, first_c))
    rows.append(_row(f"conditional(t + 1, w grid of {n_w}) over the day, cached", T, second_c))

    law = laws.fit_for_optimizers(opt)
    law.conditional(ONLINE_STEP, ONLINE_W_KWH, n_atoms=ONLINE_N_ATOMS)  # fills the cache of this step
    t = []
    for _ in range(repeat):
        t.append(_timed(lambda: [law.conditional(ONLINE_STEP, ONLINE_W_KWH, n_atoms=ONLINE_N_ATOMS)
                                 for _ in range(ONLINE_CALLS)]))
    rows.append(_row(f"conditional(t, {ONLINE_W_KWH.size} w, n_atoms={ONLINE_N_ATOMS}), cached", ONLINE_CALLS, t))
    rows.append(_row(f"forecast(t, w, h = {h}) over the day, first pass", T, first_f))
    rows.append(_row(f"forecast(t, w, h = {h}) over the day, cached", T, second_f))
    for r in rows[2:]:
        print(f"  {r['what']}: {r['best_ms_per_call']:.3f} ms a call", flush=True)
    return {"profile": prof.name, "station": station.name, "n_optimization": opt.n, "n_steps": T,
            "n_atoms": n_atoms, "n_w": n_w, "horizon_steps": h, "rows": rows, "cpu_count": os.cpu_count(),
            "load_average_start": list(load0), "load_average_end": list(os.getloadavg())}


def write_benchmark(bench: dict, out_dir) -> list:
    pre = (f"Noise-law benchmark, profile {bench['profile']}, station {bench['station']!r}: "
           f"{bench['n_optimization']:,} optimization scenarios, T = {bench['n_steps']}; wall time, best and "
           f"median of repeats; {bench['cpu_count']} cores, load average {bench['load_average_start'][0]:.2f} "
           "at start (other processes share the machine).")
    return _repeat_bench.write_files(bench, out_dir, "laws_benchmark", pre)


def main(argv=None) -> int:
    return _repeat_bench.main(__doc__, run_benchmark, write_benchmark, COLUMNS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
