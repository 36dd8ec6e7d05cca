"""What `make reproduce` costs from nothing: a fresh clone, the venv build, every notebook.

    .venv/bin/python benchmarks/bench_reproduce.py --profile paper [--copy-figures]

Clones this repository's committed HEAD into a temporary folder and runs the
README's command there (``make reproduce PROFILE=...``), exactly as a new user
would: the virtual environment is built from the lock, every cache is empty.
It then reads what that run wrote (the per-notebook times, the per-strategy
compute times of the assessment) and measures the peak resident memory of the
largest process and the disk used by ``build/``. The tables go to
``figures/reproduce_benchmark.{md,csv,json}`` for the paper profile (under
``build/quick/figures/`` for the quick one).

``--copy-figures`` copies the clone's ``figures/`` into this work tree and
refreshes the README's generated sections from them, so that the committed
figures are the ones a run from nothing produced.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ems_core import outputs, paths  # noqa: E402


def _du_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6 if path.exists() else 0.0


def write_machine_needs(profile: str, data: dict, out_dir: Path = ROOT / "figures") -> Path:
    """``figures/machine_needs_<profile>.md``: what a run from nothing needed (the README quotes it).

    ``data`` holds the fields of the run's ``reproduce_benchmark.json``.
    """
    rows = [
        {"what": "wall time of the command from nothing, venv build included", "value": f"{data['wall_s'] / 60:.1f} min"},
        {"what": "peak resident memory of the largest process", "value": f"{data['peak_rss_largest_process_mb'] / 1024:.2f} GB"},
        {"what": "disk used by build/ (caches, executed notebooks, exports)", "value": f"{data['build_dir_mb'] / 1024:.2f} GB"},
        {"what": "disk used by .venv/", "value": f"{data['venv_mb'] / 1024:.2f} GB"},
    ]
    command = "make reproduce PROFILE=paper" if profile == "paper" else "make test"
    stem = Path(out_dir) / f"machine_needs_{profile}"
    outputs.write_table(stem, rows, preamble=f"`{command}` in a fresh clone of {data['commit'][:10]} on "
                                             f"{data['cpu_count']} cores (`benchmarks/bench_reproduce.py`).")
    return stem.with_suffix(".md")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--copy-figures", action="store_true", help="copy the clone's figures/ and README here")
    ap.add_argument("--keep", action="store_true", help="keep the clone (its path is printed)")
    ap.add_argument("--command", choices=["reproduce", "test"], default="reproduce",
                    help="the README command to measure: make reproduce PROFILE=..., or make test (quick)")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="only rewrite machine_needs_<profile>.md from a reproduce_benchmark.json of an earlier run")
    args = ap.parse_args(argv)
    if args.from_json is not None:
        print(write_machine_needs(args.profile, json.loads(args.from_json.read_text())).read_text())
        return 0

    work = Path(tempfile.mkdtemp(prefix="ems-reproduce-"))
    clone = work / "p"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=clone, capture_output=True, text=True, check=True).stdout.strip()
    env = {k: v for k, v in os.environ.items() if k not in ("EMS_SUBWAY_BUILD_DIR", "VIRTUAL_ENV", "PYTHONPATH")}
    print(f"reproducing {head[:10]} ({args.profile}) in {clone}", flush=True)
    t0 = time.perf_counter()
    cmd = ["make", "test"] if args.command == "test" else ["make", "reproduce", f"PROFILE={args.profile}"]
    run = subprocess.run(cmd, cwd=clone, env=env)
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # kB on Linux
    if run.returncode != 0:
        print(f"make reproduce failed (exit {run.returncode}); the clone is kept in {clone}", file=sys.stderr)
        return run.returncode

    figures = clone / ("figures" if args.profile == "paper" else f"build/{args.profile}/figures")
    nb_times = json.loads((clone / "build" / args.profile / "reproduce_times.json").read_text())["notebooks"]
    rest = "the unit tests, nbval, the example station and the site" if args.command == "test" else "the run's own start"
    rows = [{"step": f"everything else (venv build, package install; {rest})",
             "seconds": wall - sum(r["seconds"] for r in nb_times)}]
    rows += [{"step": r["notebook"], "seconds": r["seconds"]} for r in nb_times]
    rows.append({"step": f"total ({' '.join(cmd)} from nothing)", "seconds": wall})
    strategy_rows = []
    times_csv = figures / "assessment_times.csv"
    if times_csv.is_file():
        import csv

        with times_csv.open() as f:
            strategy_rows = [dict(r) for r in csv.DictReader(f)]
    resources = {"peak_rss_largest_process_mb": peak_mb, "build_dir_mb": _du_mb(clone / "build"),
                 "venv_mb": _du_mb(clone / ".venv"), "cpu_count": os.cpu_count(),
                 "load_average_after": os.getloadavg()}

    out = paths.figures_dir(args.profile)
    outputs.write_table(out / "reproduce_benchmark", rows, digits=4,
                        preamble=f"`{' '.join(cmd)}` in a fresh clone of {head[:10]}, from nothing, "
                                 f"on {os.cpu_count()} cores.")
    if strategy_rows:
        outputs.write_table(out / "reproduce_benchmark_strategies", strategy_rows, digits=4)
    outputs.write_json(out / "reproduce_benchmark.json", {"commit": head, "wall_s": wall, "steps": rows,
                                                          "strategies": strategy_rows, **resources},
                       profile=args.profile)
    print((out / "reproduce_benchmark.md").read_text())
    print(json.dumps(resources, indent=2))
    print(write_machine_needs(args.profile, {"commit": head, "wall_s": wall, **resources}).read_text())
    if args.copy_figures and args.profile == "paper":
        for f in figures.iterdir():
            # this run's own tables were written into figures/ above; the clone's are the last run's
            if f.is_file() and not f.name.startswith(("reproduce_benchmark", "machine_needs_")):
                shutil.copy2(f, ROOT / "figures" / f.name)
        filled = outputs.update_marked_pages(paths.marked_pages(), ROOT / "figures")
        print(f"copied {figures} into {ROOT / 'figures'}; README and docs/ sections refreshed: {', '.join(filled)}")
    if args.keep:
        print(f"clone kept in {clone}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
