"""Parallel against serial, kernel by kernel, in the SDP's offline solves end to end.

    .venv/bin/python benchmarks/bench_sdp_threads.py --profile quick|paper [--repeat 3] [--steps N]

On the profile's grids (``ems_core.profiles``), each offline solve (SDPO; SDPA; SDPO with
a switching cost, two mode states) is timed end to end, tabulation and backward
induction, once with every jitted kernel parallel (``prange`` on Numba's threads), once
with all of them serial, and once per kernel with that kernel alone serial. Both
compilations of every loop are built here from its source in ``ems_core.sdp._kernels``,
whichever ``ems_core`` ships. In the same runs, each kernel's own time
(all its calls in one solve) is summed. A serial compilation pays where it makes the
whole solve faster by more than ``PAYS_SHARE`` of it (column ``pays``), and so does a
parallel one. Variants are run in turn within
each repeat, best of ``--repeat`` for each time, after a warm-up (JIT compilation excluded).
``serial_saves_share`` is the kernel's own time parallel less serial, over the whole solve
all parallel: the share of the solve its serial compilation saves.
``--steps N`` solves the first N steps of the day only (the same per-step sizes).

Prints the table and writes ``sdp_threads.{md,csv}`` to ``paths.figures_dir(profile)``
(``figures/`` for the paper profile, ``build/quick/figures/`` for the quick one); with
``--steps``, under ``build/<profile>/benchmarks/`` instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
import types
from contextlib import contextmanager

import numba

from ems_core import laws, paths
from ems_core._jit import jit
from ems_core.dynamics import as_stage_data
from ems_core.outputs import markdown_table, write_table
from ems_core.profiles import get_profile
from ems_core.scenarios import load_or_make_sets
from ems_core.sdp import _kernels, make_grids
from ems_core.sdp.solve import backward, tabulate
from ems_core.station import default_station

#: the jitted loops of the offline solves (written with prange; ems_core compiles each as docs/sdp.md says)
KERNELS = ("expected_shortfall", "expected_money_modes", "w_transition", "bellman_step")
#: a serial compilation pays when it makes the whole solve faster by more than this share
PAYS_SHARE = 0.10


def compiled(kernel, parallel: bool):
    """The kernel's loop compiled with threads (``prange`` on Numba's threads) or without, under its own name."""
    f = kernel.py_func
    name = f"{f.__name__}_{'parallel' if parallel else 'serial'}"
    code = f.__code__.replace(co_name=name, co_qualname=name)
    g = types.FunctionType(code, f.__globals__, name, f.__defaults__, f.__closure__)
    g.__qualname__ = name
    return jit(g, parallel=parallel)


class Timed:
    """A kernel that sums the wall time of its calls."""

    def __init__(self, kernel):
        self.kernel, self.seconds, self.calls = kernel, 0.0, 0

    def __call__(self, *args):
        t0 = time.perf_counter()
        self.kernel(*args)
        self.seconds += time.perf_counter() - t0
        self.calls += 1


@contextmanager
def kernels_as(chosen: dict):
    """Run the solvers with ``chosen[name]`` (a Timed kernel) in place of each kernel of :data:`KERNELS`."""
    saved = {n: getattr(_kernels, n) for n in dir(_kernels) if n.split("_serial")[0] in KERNELS}
    try:
        for name, timed in chosen.items():
            for attr in (name, f"{name}_serial"):  # the serial twin too, where the solver may pick one
                if attr in saved:
                    setattr(_kernels, attr, timed)
        yield
    finally:
        for n, k in saved.items():
            setattr(_kernels, n, k)


def first_steps(data, law_of, n: int | None):
    """The stage data and SDPO law of the first ``n`` steps of the day (all of it for None)."""
    if n is None or n >= data.n_steps:
        return data, law_of
    cut = {f: getattr(data, f)[:n] for f in ("pm10_a", "pm10_b", "price_eur_per_kwh", "load_kwh")}
    return dataclasses.replace(data, **cut), dataclasses.replace(law_of, atoms_kwh=law_of.atoms_kwh[:n + 1],
                                                               probs=law_of.probs[:n + 1])


def solve_once(data, grids, law, kind: str, chosen: dict) -> tuple[float, dict]:
    """Wall time (s) of one offline solve with the chosen kernels, and each kernel's own seconds."""
    timed = {n: Timed(k) for n, k in chosen.items()}
    with kernels_as(timed):
        t0 = time.perf_counter()
        backward(data, grids, tabulate(data, grids, law, kind))
        wall = time.perf_counter() - t0
    return wall, {n: (t.seconds, t.calls) for n, t in timed.items() if t.calls}


def cases(profile: str, steps: int | None):
    """(label, stage data, grids, law, kind) of each solve timed on the profile's grids."""
    prof = get_profile(profile)
    station = default_station()
    opt, _ = load_or_make_sets(station, prof)
    law_of, law = laws.kmeans_law(opt, prof.scenarios.n_atoms), laws.fit_for_optimizers(opt)
    grids = make_grids(station, prof.sdp, braking_samples_kwh=opt.braking_kwh, name=prof.name)
    switching = station.replace(ventilation__switch_cost_eur=0.05)
    out = []
    for label, st, g, lw, kind in (("SDPO", station, grids.without_w(), law_of, "sdpo"),
                                   ("SDPA", station, grids, law, "sdpa"),
                                   ("SDPO, 2 mode states", switching, grids.without_w(), law_of, "sdpo")):
        data, lw_of = first_steps(as_stage_data(st), law_of, steps)
        out.append((label, data, g, lw_of if kind == "sdpo" else lw, kind))
    return out


def pays(serial_saves_share: float) -> str:
    """Which compilation pays: "serial" or "parallel" if it saves more than :data:`PAYS_SHARE` of the solve, else "neither"."""
    if serial_saves_share > PAYS_SHARE:
        return "serial"
    return "parallel" if -serial_saves_share > PAYS_SHARE else "neither"


def run(profile: str, *, repeat: int = 3, steps: int | None = None, log=print) -> list[dict]:
    """One row per (solve, kernel it calls): the kernel's time parallel and serial, the solve's with each."""
    parallel = {n: compiled(getattr(_kernels, n), True) for n in KERNELS}
    serial = {n: compiled(getattr(_kernels, n), False) for n in KERNELS}
    rows = []
    for label, data, grids, law, kind in cases(profile, steps):
        solve_once(data, grids, law, kind, serial)  # warm-up: compile both variants at these types
        _, used = solve_once(data, grids, law, kind, parallel)
        variants = {"parallel": parallel, "serial": serial} | {n: parallel | {n: serial[n]} for n in used}
        wall = {name: [] for name in variants}  # per variant: the solve's seconds, then each kernel's
        own = {name: {n: [] for n in used} for name in variants}
        for _ in range(repeat):
            for name, chosen in variants.items():
                w, per = solve_once(data, grids, law, kind, chosen)
                wall[name].append(w)
                for n in used:
                    own[name][n].append(per[n][0])
        t_par, t_ser = min(wall["parallel"]), min(wall["serial"])
        log(f"{label}: {t_par:.3f} s all parallel, {t_ser:.3f} s all serial")
        for n in used:
            k_par, k_ser = min(own["parallel"][n]), min(own["serial"][n])
            saves = (k_par - k_ser) / t_par
            rows.append({"profile": profile, "solve": label, "steps": data.n_steps, "kernel": n, "calls": used[n][1],
                         "kernel_parallel_s": k_par, "kernel_serial_s": k_ser, "solve_all_parallel_s": t_par,
                         "solve_this_serial_s": min(wall[n]), "solve_all_serial_s": t_ser,
                         "serial_saves_share": saves, "pays": pays(saves)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--steps", type=int, default=None, help="solve the first N steps of the day only")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    rows = run(args.profile, repeat=args.repeat, steps=args.steps)
    threads = numba.get_num_threads()
    whole_day = args.steps is None
    pre = (f"Parallel against serial compilations of the SDP kernels, profile {args.profile}"
           f"{'' if whole_day else f', first {args.steps} steps of the day'}: {threads} Numba threads, "
           f"{os.cpu_count()} cores, load average {load:.2f} at start (other processes share the machine). "
           f"Best of {args.repeat}, JIT excluded. serial_saves_share: the kernel's own time parallel less serial, "
           f"over the whole solve all parallel; a compilation pays when it saves more than {PAYS_SHARE:.0%} of it.")
    print(pre)
    print(markdown_table(rows))
    # the profile's figures folder (paper: figures/; quick: under build/quick/) for a whole day only
    out_dir = paths.figures_dir(args.profile) if whole_day else paths.BUILD_DIR / args.profile / "benchmarks"
    for f in write_table(out_dir / "sdp_threads", rows, preamble=pre):
        print("wrote", f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
