"""Timing the SDP solvers: offline (1 and 2 threads), online per decision, memory, growth,
and what the ventilation mode in the state costs (:func:`operable_rows`).

Imported by ``benchmarks/bench_sdp.py`` (run as a script, this folder is on its path).
The online timing is the study's, :func:`ems_core.studies.sdp_study.time_online`, the one
notebook 03 shows. Times are wall
clock, best of ``repeat``, JIT compilation excluded (one warm-up solve); the
CPU time of the process is recorded beside it, because on a shared 2-core
machine other processes steal cycles (the load average is recorded too).
Peak memory is the peak of NumPy allocations during one solve
(``tracemalloc``; the value arrays dominate) and the process's maximum RSS.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import time
import tracemalloc
from pathlib import Path

import numba
import numpy as np
from threadpoolctl import threadpool_limits

from ems_core import paper
from ems_core.dynamics import as_stage_data
from ems_core.outputs import write_json, write_table
from ems_core.profiles import get_profile
from ems_core.sdp.build import sdp_cache_dir, solve_cached
from ems_core.sdp.grids import Grids, make_grids
from ems_core.sdp.policy import SdpaPolicy, SdpoPolicy
from ems_core.sdp.solve import backward, tabulate
from ems_core.studies.sdp_study import paper_offline_s, time_online


def time_offline(station, grids: Grids, law, kind: str, *, threads: int, repeat: int = 3) -> dict:
    """Best-of-``repeat`` wall and CPU times of tabulation + backward induction."""
    data = as_stage_data(station)
    numba.set_num_threads(threads)
    best = None
    with threadpool_limits(limits=threads):
        for _ in range(repeat):
            c0, w0 = time.process_time(), time.perf_counter()
            tables = tabulate(data, grids, law, kind)
            _, _, bellman_s = backward(data, grids, tables)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            row = {"wall_s": wall, "cpu_s": cpu, "tabulate_s": tables.tabulate_s, "bellman_s": bellman_s}
            if best is None or wall < best["wall_s"]:
                best = row
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return best


def peak_memory(station, grids: Grids, law, kind: str) -> float:
    """Peak MB of NumPy allocations during one solve."""
    data = as_stage_data(station)
    tracemalloc.start()
    tables = tabulate(data, grids, law, kind)
    backward(data, grids, tables)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 1e6


def run_benchmark(profile: str = "quick", *, repeat: int = 3, growth: bool = True, n_days: int = 3,
                  operable: bool = True, log=print) -> dict:
    """Every measurement of the SDP benchmark for one profile, as rows of tables."""
    from ems_core import laws
    from ems_core.scenarios import load_or_make_sets
    from ems_core.station import default_station

    prof = get_profile(profile)
    station = default_station()
    opt, ass = load_or_make_sets(station, prof)
    law_of = laws.kmeans_law(opt, prof.scenarios.n_atoms)
    law = laws.fit_for_optimizers(opt)
    base = make_grids(station, prof.sdp, braking_samples_kwh=opt.braking_kwh, name=prof.name)
    out: dict = {"profile": profile, "grid": base.sizes(), "T": station.n_steps, "n_atoms_mu_of": prof.scenarios.n_atoms,
                 "cpu_count": os.cpu_count(), "load_average_start": os.getloadavg()}
    laws_of = (("sdpo", law_of), ("sdpa", law))
    for kind, lw in laws_of:  # warm-up: JIT compilation (or numba's on-disk cache) excluded from every time
        small = make_grids(station, dataclasses.replace(prof.sdp, n_soc=5, n_pm10=5, n_w=3, n_ub=5),
                           braking_samples_kwh=opt.braking_kwh)
        backward(as_stage_data(station), small, tabulate(as_stage_data(station), small, lw, kind))
    out["offline"] = offline_rows(station, base, laws_of, repeat, log)
    out["cache"], (r0, r2) = cache_rows(station, prof, base, law_of, law, log)
    out["online"] = online_rows(station, base, (SdpoPolicy(r0, station, law), SdpaPolicy(r2, station, law)),
                                ass.braking_kwh[:n_days], log)
    out["growth"] = growth_rows(station, prof, opt, laws_of, repeat, log) if growth else []
    out["operable"] = operable_rows(profile, repeat=max(1, repeat - 1), n_days=n_days, log=log) if operable else []
    out["load_average_end"] = os.getloadavg()
    out["max_rss_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
    return out


def offline_rows(station, base: Grids, laws_of, repeat: int, log=print) -> list[dict]:
    """Offline times on 1 and 2 threads, CPU times and peak memory, one row per method."""
    rows = []
    for kind, lw in laws_of:
        g = base if kind == "sdpa" else base.without_w()
        by_threads = {}
        for threads in (1, 2):
            r = time_offline(station, g, lw, kind, threads=threads, repeat=repeat)
            by_threads[threads] = r
            log(f"{kind} offline, {threads} thread(s): {r['wall_s']:.3f} s wall ({r['cpu_s']:.3f} s CPU)")
        rows.append({
            "method": kind.upper(), **g.sizes(),
            "offline_1thread_s": by_threads[1]["wall_s"], "offline_2threads_s": by_threads[2]["wall_s"],
            "speedup_2_over_1": by_threads[1]["wall_s"] / by_threads[2]["wall_s"],
            "bellman_2threads_s": by_threads[2]["bellman_s"], "tabulate_2threads_s": by_threads[2]["tabulate_s"],
            "cpu_1thread_s": by_threads[1]["cpu_s"], "cpu_2threads_s": by_threads[2]["cpu_s"],
            "peak_numpy_MB": peak_memory(station, g, lw, kind),
            "values_MB": (station.n_steps + 1) * int(np.prod(g.shape)) * 8 / 1e6,
        })
    return rows


def cache_rows(station, prof, base: Grids, law_of, law, log=print):
    """SDPA recomputed against saved and loaded (the big one); returns (rows, (SDPO result, SDPA result))."""
    cdir = sdp_cache_dir(prof)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    r1 = solve_cached(station, base, law, "sdpa", cache_dir=cdir, recompute=True)
    r2 = solve_cached(station, base, law, "sdpa", cache_dir=cdir)
    rows = [{"method": "SDPA", "values_MB": r1.values.nbytes / 1e6, "recompute_s": r1.timings["total_s"],
             "save_s": r1.timings.get("save_s", np.nan), "load_s": r2.timings["load_s"],
             "tabulate_on_hit_s": r2.timings["tabulate_now_s"]}]
    log(f"cache: recompute {r1.timings['total_s']:.2f} s, save {r1.timings.get('save_s', 0):.2f} s, "
        f"load {r2.timings['load_s']:.2f} s ({r1.values.nbytes / 1e6:.0f} MB)")
    r0 = solve_cached(station, base.without_w(), law_of, "sdpo", cache_dir=cdir)
    return rows, (r0, r2)


def online_rows(station, base: Grids, policies, braking_days, log=print) -> list[dict]:
    """Per-decision times over closed-loop days (:func:`ems_core.studies.sdp_study.time_online`), one row per policy."""
    rows = []
    for pol in policies:
        o = time_online(pol, station, braking_days)
        rows.append({"method": pol.name, "n_ub_online": base.ub_online_kw.size, **o})
        log(f"{pol.name} online: median {o['online_median_ms']:.4f} ms, p99 {o['online_p99_ms']:.4f} ms")
    return rows


def growth_rows(station, prof, opt, laws_of, repeat: int, log=print) -> list[dict]:
    """Offline time (2 threads) as each grid axis is halved and doubled."""
    spec, paper = prof.sdp, prof.name == "paper"
    axes = {"sdpo": ("n_soc", "n_pm10", "n_ub"), "sdpa": ("n_soc", "n_w", "n_ub")}
    rows = []
    for kind, lw in laws_of:
        for axis in axes[kind]:
            n0 = getattr(spec, axis)
            for f in (0.5, 1.0, 2.0):
                n = max(3, int(round(n0 * f)) | 1) if axis != "n_w" else max(3, int(round(n0 * f)))
                if kind == "sdpa" and paper and axis != "n_w" and f == 2.0:
                    continue  # a 2.8 GB value array: skip on the paper grid
                if kind == "sdpa" and paper and axis != "n_soc" and f == 1.0:
                    continue  # the same base grid again: measured once (n_soc) on the paper grid
                g = make_grids(station, dataclasses.replace(spec, **{axis: n}), braking_samples_kwh=opt.braking_kwh,
                               name="growth")
                g = g if kind == "sdpa" else g.without_w()
                r = time_offline(station, g, lw, kind, threads=2, repeat=max(1, repeat - 1))
                rows.append({"method": kind.upper(), "axis": axis, "n": n, "factor": f, "wall_s": r["wall_s"],
                             "bellman_s": r["bellman_s"], "cells_x_controls": int(np.prod(g.shape)) * g.ub_kw.size})
                log(f"growth {kind} {axis}={n}: {r['wall_s']:.3f} s")
    return rows


#: the operating costs of the benchmark's rows with the mode in the state: a switching cost alone
#: (2 mode states), and with it a 20-minute dwell (10 steps of the default station: 20 mode states)
OPERABLE_CASES = ((0.05, 1), (0.05, 10))
#: a solve whose value array would exceed this (MB) is not run, and its row says so
OPERABLE_MAX_VALUES_MB = 4_000.0


def operable_rows(profile: str = "quick", *, repeat: int = 3, n_days: int = 3, log=print) -> list[dict]:
    """What the mode in the state costs: offline (2 threads) and online times with switching on, against off.

    One row per method and case of :data:`OPERABLE_CASES`, beside the same solve
    without operating costs; the values grow 2d times, so a case whose values
    exceed :data:`OPERABLE_MAX_VALUES_MB` is reported and skipped.
    """
    from ems_core import laws
    from ems_core.scenarios import load_or_make_sets
    from ems_core.station import default_station

    prof = get_profile(profile)
    station = default_station()
    opt, ass = load_or_make_sets(station, prof)
    law_of, law = laws.kmeans_law(opt, prof.scenarios.n_atoms), laws.fit_for_optimizers(opt)
    base = make_grids(station, prof.sdp, braking_samples_kwh=opt.braking_kwh, name=prof.name)
    rows = []
    for kind, lw, cls in (("sdpo", law_of, SdpoPolicy), ("sdpa", law, SdpaPolicy)):
        g = base if kind == "sdpa" else base.without_w()
        off_mb = (station.n_steps + 1) * int(np.prod(g.shape)) * 8 / 1e6
        cases = [(0.0, 1), *OPERABLE_CASES]
        ref = None
        for cost, dwell in cases:
            st = station.replace(ventilation__switch_cost_eur=cost, ventilation__min_dwell_steps=dwell)
            data = as_stage_data(st)
            n_states = data.n_mode_states
            mb = off_mb * max(1, n_states)
            row = {"method": kind.upper(), "switch_cost_eur": cost, "min_dwell_steps": dwell,
                   "mode_states": n_states, "values_MB": mb, "offline_2threads_s": "", "bellman_2threads_s": "",
                   "online_median_ms": "", "online_p99_ms": "", "offline_ratio_to_off": "",
                   "online_ratio_to_off": "", "note": ""}
            if mb > OPERABLE_MAX_VALUES_MB:
                row["note"] = f"skipped: {mb / 1e3:.1f} GB of values"
                rows.append(row)
                log(f"{kind} switching {cost} € dwell {dwell}: skipped ({mb / 1e3:.1f} GB)")
                continue
            # warm-up (JIT) on a small grid with the same code path
            small = make_grids(st, dataclasses.replace(prof.sdp, n_soc=5, n_pm10=5, n_w=3, n_ub=5),
                               braking_samples_kwh=opt.braking_kwh)
            small = small if kind == "sdpa" else small.without_w()
            backward(data, small, tabulate(data, small, lw, kind))
            r = time_offline(st, g, lw, kind, threads=2, repeat=repeat)
            res = solve_cached(st, g, lw, kind)
            o = time_online(cls(res, st, law), st, ass.braking_kwh[:n_days])
            row.update(offline_2threads_s=r["wall_s"], bellman_2threads_s=r["bellman_s"],
                       online_median_ms=o["online_median_ms"], online_p99_ms=o["online_p99_ms"])
            if ref is None:
                ref = row
            row["offline_ratio_to_off"] = row["offline_2threads_s"] / ref["offline_2threads_s"]
            row["online_ratio_to_off"] = row["online_median_ms"] / ref["online_median_ms"]
            rows.append(row)
            log(f"{kind} switching {cost} € dwell {dwell}: offline {r['wall_s']:.3f} s, "
                f"online median {o['online_median_ms']:.4f} ms")
    return rows


def timing_rows(bench: dict) -> list[dict]:
    """Offline and online times beside the paper's, one row per method."""
    on = {r["method"]: r for r in bench["online"]}
    rows = []
    for r in bench["offline"]:
        m = r["method"]
        rows.append({
            "method": m,
            "offline_s (2 threads)": r["offline_2threads_s"],
            "offline_s (1 thread)": r["offline_1thread_s"],
            "paper_offline_s": paper_offline_s(m),
            "offline_speedup_vs_paper": paper_offline_s(m) / r["offline_2threads_s"],
            "online_median_ms": on[m]["online_median_ms"],
            "online_p99_ms": on[m]["online_p99_ms"],
            "paper_online_ms": paper.TABLE_I[m.lower()]["online_ms"],
        })
    return rows


def write_benchmark(bench: dict, out_dir: Path) -> list[Path]:
    prof = bench["profile"]
    g = bench["grid"]
    pre = (f"SDP benchmark, profile {prof}: grid SoC {g['n_soc']} × PM10 {g['n_pm10']} × w {g['n_w']} × u^b {g['n_ub']}"
           f" × 2 modes, T = {bench['T']}; {bench['cpu_count']} cores, load average {bench['load_average_start'][0]:.2f}"
           f" at start (other processes share the machine). Best of repeats, JIT excluded.")
    files = list(write_table(out_dir / "sdp_benchmark", timing_rows(bench), preamble=pre))
    files += list(write_table(out_dir / "sdp_benchmark_offline", bench["offline"], preamble=pre))
    files += list(write_table(out_dir / "sdp_benchmark_online", bench["online"], preamble=pre))
    files += list(write_table(out_dir / "sdp_benchmark_cache", bench["cache"], preamble=pre))
    if bench["growth"]:
        files += list(write_table(out_dir / "sdp_benchmark_growth", bench["growth"], preamble=pre))
    if bench.get("operable"):
        files += write_operable(bench["operable"], out_dir, prof, bench["load_average_start"][0])
    files.append(write_json(out_dir / "sdp_benchmark.json", bench, profile=prof))
    return files


def write_operable(rows: list[dict], out_dir: Path, profile: str, load_average: float) -> list[Path]:
    """``sdp_benchmark_operable.{md,csv}``: the cost of the mode in the state."""
    from ems_core.outputs import write_table

    pre = (f"SDP with the ventilation mode in the state (switching cost, minimum dwell), profile {profile}: "
           "offline on 2 threads (best of repeats, JIT excluded) and online per decision over closed-loop days, "
           f"against the same grid without operating costs; load average {load_average:.2f} at start "
           "(other processes share the machine).")
    return list(write_table(out_dir / "sdp_benchmark_operable", rows, preamble=pre))
