"""What the best-and-median benchmarks share (bench_env, bench_laws, bench_scenarios): their files and command line."""

from __future__ import annotations

import argparse

from ems_core import paths
from ems_core.outputs import markdown_table, write_json, write_table


def write_files(bench: dict, out_dir, stem: str, preamble: str, columns=None) -> list:
    """``stem``.{csv,md} (the rows, after ``preamble``) and ``stem``.json (the whole benchmark) in ``out_dir``."""
    files = list(write_table(out_dir / stem, bench["rows"], preamble=preamble, columns=columns))
    files.append(write_json(out_dir / f"{stem}.json", bench, profile=bench["profile"]))
    return files


def main(doc: str, run_benchmark, write_benchmark, columns, argv=None, *, add_arguments=None) -> int:
    """The command line: ``--profile``, ``--repeat`` and what ``add_arguments(parser)`` adds, passed on by name."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--repeat", type=int, default=3)
    if add_arguments is not None:
        add_arguments(ap)
    args = vars(ap.parse_args(argv))
    profile = args.pop("profile")
    bench = run_benchmark(profile, **args)
    print()
    print(markdown_table(bench["rows"], columns))
    for f in write_benchmark(bench, paths.figures_dir(profile)):
        print("wrote", f)
    return 0
