"""Command line: ``python -m ems_core reproduce | calibrate | ...``."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from ems_core import paths


def notebooks_in_order() -> list[Path]:
    nbs = sorted(p for p in paths.NOTEBOOKS_DIR.glob("[0-9][0-9]_*.ipynb"))
    if not nbs:
        raise FileNotFoundError(f"no NN_topic.ipynb notebooks under {paths.NOTEBOOKS_DIR}")
    return nbs


def reproduce(profile: str, only: list[str] | None = None) -> int:
    """Execute every notebook in order with papermill; stop at the first failure."""
    import papermill as pm

    os.environ.setdefault("MPLBACKEND", "Agg")
    out_dir = paths.executed_notebooks_dir(profile)
    nbs = notebooks_in_order()
    if only:
        nbs = [p for p in nbs if any(p.name.startswith(o) for o in only)]
    t_all = time.perf_counter()
    for i, nb in enumerate(nbs, 1):
        print(f"[{i}/{len(nbs)}] {nb.name} (profile {profile})", flush=True)
        t0 = time.perf_counter()
        try:
            pm.execute_notebook(
                str(nb),
                str(out_dir / nb.name),
                parameters={"profile": profile},
                kernel_name="python3",
                cwd=str(paths.NOTEBOOKS_DIR),
                progress_bar=sys.stderr.isatty(),
            )
        except pm.PapermillExecutionError as e:
            print(
                f"\nFAILED: {nb.name}, cell {e.exec_count} (index {e.cell_index}): {e.ename}: {e.evalue}\n"
                f"executed copy with the traceback: {out_dir / nb.name}",
                file=sys.stderr,
            )
            return 1
        print(f"      done in {time.perf_counter() - t0:.1f} s", flush=True)
    print(f"all {len(nbs)} notebooks ran in {time.perf_counter() - t_all:.1f} s; "
          f"figures in {paths.figures_dir(profile)}", flush=True)
    if profile == "paper" and not only:
        from ems_core.outputs import update_readme

        filled = update_readme(paths.PROJECT_DIR / "README.md", paths.figures_dir(profile))
        print(f"README sections refreshed from figures/: {', '.join(filled) or 'none'}")
    return 0


def calibrate_default(out: Path) -> int:
    from ems_core.calibration import calibrate
    from ems_core.station import Station

    result = calibrate(Station())
    result.station.to_toml(out)
    print(f"wrote {out}")
    for k, v in result.as_dict()["residuals"].items():
        print(f"  residual {k}: {v:+.3e}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ems_core", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("reproduce", help="run every notebook in order (papermill)")
    r.add_argument("--profile", choices=["quick", "paper"], default="quick")
    r.add_argument("--only", nargs="*", help="notebook name prefixes, e.g. 01 03")
    c = sub.add_parser("calibrate", help="calibrate the default station and write its TOML")
    c.add_argument("--out", type=Path, default=paths.DEFAULT_STATION_TOML)
    a = sub.add_parser("assess", help="tune λ, assess every strategy on the sealed scenarios, write the report")
    a.add_argument("--profile", choices=["quick", "paper"], default="quick")
    a.add_argument("--executor", choices=["serial", "process", "dask"], default="process")
    a.add_argument("--workers", type=int, default=None, help="local workers (process pool or LocalCluster)")
    a.add_argument("--scheduler", default=None, help="dask scheduler address, e.g. tcp://10.0.0.5:8786 (implies --executor dask)")
    a.add_argument("--strategies", nargs="*", default=None)
    args = parser.parse_args(argv)
    if args.cmd == "assess":
        from ems_core import assess as assess_mod, experiment

        executor = "dask" if args.scheduler else args.executor
        strategies = args.strategies or list(assess_mod.STRATEGIES)
        t0 = time.perf_counter()
        _, res, _ = experiment.run(args.profile, strategies=strategies, executor=executor, n_workers=args.workers, scheduler=args.scheduler)
        out = paths.figures_dir(args.profile)
        print((out / "results.md").read_text())
        print(f"assessment done in {time.perf_counter() - t0:.1f} s; tables and figures in {out}")
        return 0
    if args.cmd == "reproduce":
        return reproduce(args.profile, args.only)
    if args.cmd == "calibrate":
        return calibrate_default(args.out)
    return 2
