"""The braking-memory map: at each memory a, the paper's log-AR(1) generator calibrated on SDPO, then SDPA, SDPO and MPC.

    NUMBA_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/braking_memory.py --profile quick|paper \\
        [--a 0,0.25,0.5,0.6,0.7,0.8,0.9] [--n-optimization N] [--n-assessment N] [--n-evaluation N] [--max-trials N]

Writes ``braking_memory.csv/.md/.json`` (the map, a* with its interval, the run's provenance:
commit, profile, sizes, seconds per a). The paper profile with its own sizes and the whole grid
writes to ``figures/``; any other run writes to ``build/<profile>/figures/`` (quick) or
``build/paper/partial/`` (a part of the paper run), never to ``figures/``. docs/braking_memory.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

from bench_beyond import _commit

from ems_core import paths
from ems_core.outputs import markdown_table
from ems_core.profiles import get_profile
from ems_core.station import default_station
from ems_core.studies import braking_memory as bm


def _sizes(profile, args):
    changes = {k: v for k, v in (("n_optimization", args.n_optimization), ("n_assessment", args.n_assessment))
               if v is not None}
    return dataclasses.replace(profile, scenarios=dataclasses.replace(profile.scenarios, **changes)), bool(changes)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--a", default=",".join(f"{a:g}" for a in bm.A_GRID), help="the memories, comma-separated")
    ap.add_argument("--n-optimization", type=int, default=None, help="default the profile's")
    ap.add_argument("--n-assessment", type=int, default=None, help="default the profile's")
    ap.add_argument("--n-evaluation", type=int, default=None, help="calibration scenarios per trial")
    ap.add_argument("--max-trials", type=int, default=12, help="calibration iterations at most")
    ap.add_argument("--executor", choices=["serial", "process"], default="process")
    args = ap.parse_args(argv)
    try:
        grid = tuple(float(x) for x in args.a.split(","))
    except ValueError:
        ap.error(f"--a takes comma-separated numbers, got {args.a!r}")
    profile, resized = _sizes(get_profile(args.profile), args)
    whole = args.profile == "paper" and not resized and grid == bm.A_GRID and args.n_evaluation is None \
        and args.max_trials == 12
    out_dir = paths.figures_dir(args.profile) if args.profile == "quick" or whole else paths.BUILD_DIR / "paper" / "partial"
    t0 = time.perf_counter()
    rows = bm.braking_memory_map(default_station(), profile, grid, n_evaluation=args.n_evaluation,
                                 max_trials=args.max_trials, executor=args.executor)
    files = bm.write_map(rows, out_dir, profile=args.profile, commit=_commit(), a_grid=list(grid),
                         n_optimization=profile.scenarios.n_optimization, n_assessment=profile.scenarios.n_assessment,
                         n_evaluation=args.n_evaluation, max_trials=args.max_trials, seed=profile.scenarios.seed,
                         executor=args.executor, wall_s=time.perf_counter() - t0)
    print(markdown_table(rows, bm.SHOWN))
    for name, s in bm.infer_a_star(rows).items():
        print(f"{name}: paper {s['target']:+.4g}, a* = {s['a_star']}, consistent a in [{s['a_low']}, {s['a_high']}]")
    print("wrote", ", ".join(str(p) for p in files.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
