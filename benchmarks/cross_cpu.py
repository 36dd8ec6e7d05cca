"""The same inputs on two builds of the numerical stack: which numbers agree exactly, which to ulps.

    .venv/bin/python benchmarks/cross_cpu.py --profile quick|paper [--n-scenarios 500]

NumPy, OpenBLAS and Numba pick their machine code at run time from the CPU: NumPy has
AVX-512 versions of float64 ``exp`` and ``log``, OpenBLAS one kernel per CPU family (its
matrix products sum in another order on each), and Numba compiles for the host CPU. The
same code can therefore give floats that differ in their last bits on another machine.
This script runs every strategy of the assessment on the first ``--n-scenarios`` sealed
assessment scenarios twice, in two fresh processes that share no cache:

* ``host``: this machine as it is;
* ``baseline``: the other paths this machine can take: NumPy's run-time dispatch
  above its baseline turned off (``NPY_DISABLE_CPU_FEATURES``, every group from
  ``X86_V3`` up, AVX-512 included), Numba compiling for a generic x86-64
  (``NUMBA_CPU_NAME=generic``) and OpenBLAS's pre-AVX kernels
  (``OPENBLAS_CORETYPE=Prescott``).

Each run generates the scenario sets, fits the laws, solves the optimizers and plays the
days from nothing. The comparison counts, per strategy, the decisions that differ (a
ventilation mode, or a battery power more than :data:`ems_core.ulps.CROSS_MACHINE_ULPS` ulps
of its scale :func:`ems_core.ulps.power_scale_kw` apart), the largest per-scenario difference
of the daily money and criterion, in € and in ulps, and whether Table I's printed digits
(mean ± standard deviation of the money saving) are the same. It writes
``cross_cpu.md`` / ``.csv`` / ``.json`` and the README's ``cross_cpu_summary.md`` to
``paths.figures_dir(profile)``, or to ``--out``.
``tests/test_cross_cpu.py`` runs it on a small case in ``make test``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PROJECT = Path(__file__).resolve().parent.parent
#: the strategies compared, in the results table's order (the clairvoyant bracket included)
STRATEGIES = ("reference", "greedy", "mpc", "sdpo", "sdpa", "sdpl", "perfect_foresight")
#: the second build: every NumPy dispatch group above the x86-64 baseline off, Numba's
#: generic target, OpenBLAS's pre-AVX kernels (names as ``np.show_runtime()`` prints them)
BASELINE_ENV = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
    "NUMBA_CPU_NAME": "generic",
    "OPENBLAS_CORETYPE": "Prescott",
}
BUILDS = {"host": {}, "baseline": BASELINE_ENV}


def _station():
    from ems_core.station import default_station
    from ems_core.tuning import with_pm10_price

    choice = PROJECT / "figures" / "pm10_price_choice.json"  # the paper profile's tuned λ, committed
    st = default_station()
    return with_pm10_price(st, json.loads(choice.read_text())["pm10_price"]) if choice.exists() else st


def build_info() -> dict:
    """What this process's numerical stack runs on: NumPy's dispatch, Numba's target, OpenBLAS's kernels."""
    import numba
    from numpy._core._multiarray_umath import __cpu_features__
    from threadpoolctl import threadpool_info

    blas = [i for i in threadpool_info() if i.get("user_api") == "blas"]
    return {"numpy_dispatch": sorted(k for k, on in __cpu_features__.items() if on and k.startswith(("X86_V", "AVX512"))),
            "numba_cpu_name": numba.config.CPU_NAME or "host",
            "openblas_architecture": blas[0].get("architecture") if blas else None}


def dump(profile_name: str, n_scenarios: int, strategies: list[str], out: Path) -> None:
    """Every strategy's controls and daily costs on the first ``n_scenarios`` assessment scenarios, into ``out``."""
    from ems_core.assess import builder_of
    from ems_core.policies import run_day
    from ems_core.profiles import get_profile
    from ems_core.scenarios import load_or_make_sets

    profile = get_profile(profile_name)
    station = _station()
    opt, ass = load_or_make_sets(station, profile)
    w = np.array(ass.braking_kwh[:n_scenarios])
    arrays = {"braking_kwh": w, "optimization_braking_kwh": np.array(opt.braking_kwh),
              "pm10_price": np.array(station.objective.pm10_price_eur_m3_per_ug), "build": np.array(json.dumps(build_info()))}
    for name in strategies:
        t0 = time.perf_counter()
        policy = builder_of(name)(station, profile)
        days = [run_day(station, policy, wi, recover_braking=name != "reference").trajectory for wi in w]
        arrays[f"{name}__ub_kw"] = np.stack([d.battery_kw for d in days])
        arrays[f"{name}__mode"] = np.stack([d.mode for d in days]).astype(np.int8)
        arrays[f"{name}__cost_eur"] = np.array([d.cost_eur for d in days])
        arrays[f"{name}__objective"] = np.array([d.objective for d in days])
        print(f"[{os.environ.get('EMS_CROSS_CPU_BUILD', '?')}] {name}: {len(days)} days in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)
    np.savez(out, **arrays)


def compare(a: dict, b: dict, station, strategies: list[str]) -> list[dict]:
    """One row per strategy (and one per scenario set): what differs between two dumps."""
    from ems_core.ulps import CROSS_MACHINE_ULPS, power_scale_kw, ulps_apart

    scale_kw = power_scale_kw(station)
    rows = []
    for key, what in (("optimization_braking_kwh", "optimization scenarios"), ("braking_kwh", "assessment scenarios")):
        u = ulps_apart(a[key], b[key])
        rows.append({"what": f"braking energy, {what}", "values": int(u.size), "values_differing": int(np.sum(u > 0)),
                     "max_ulps": float(u.max(initial=0.0))})
    ref_a, ref_b = a["reference__cost_eur"], b["reference__cost_eur"]
    for name in strategies:
        mode_diff = a[f"{name}__mode"] != b[f"{name}__mode"]
        u_power = ulps_apart(a[f"{name}__ub_kw"], b[f"{name}__ub_kw"], scale_kw)
        row = {"what": name, "values": int(mode_diff.size),
               "decisions_differing": int(np.sum(mode_diff | (u_power > CROSS_MACHINE_ULPS))),
               "modes_differing": int(np.sum(mode_diff)), "powers_differing": int(np.sum(u_power > 0)),
               "max_power_ulps": float(u_power.max(initial=0.0)),
               "max_power_diff_kw": float(np.abs(a[f"{name}__ub_kw"] - b[f"{name}__ub_kw"]).max(initial=0.0))}
        for field in ("cost_eur", "objective"):
            x, y = a[f"{name}__{field}"], b[f"{name}__{field}"]
            row[f"max_{field}_diff"] = float(np.abs(x - y).max(initial=0.0))
            row[f"max_{field}_ulps"] = float(ulps_apart(x, y).max(initial=0.0))
        sa, sb = a[f"{name}__cost_eur"] - ref_a, b[f"{name}__cost_eur"] - ref_b
        row["table_i_host"] = _printed(sa)
        row["table_i_baseline"] = _printed(sb)
        row["same_printed_digits"] = row["table_i_host"] == row["table_i_baseline"]
        rows.append(row)
    return rows


def _printed(saving_eur: np.ndarray) -> str:
    """Table I's cell: mean ± standard deviation of the money saving (3 significant digits each)."""
    return f"{np.mean(saving_eur):.3g} ± {np.std(saving_eur, ddof=1) if saving_eur.size > 1 else 0.0:.3g}"


def run(profile_name: str, n_scenarios: int, strategies: list[str], out_dir: Path | None, work: Path) -> dict:
    from ems_core import outputs, paths
    from ems_core.ulps import CROSS_MACHINE_ULPS, power_scale_kw

    dumps = {}
    for build, env_extra in BUILDS.items():
        env = {k: v for k, v in os.environ.items() if k not in BASELINE_ENV and k != "NUMBA_CACHE_DIR"}
        env.update(env_extra, EMS_SUBWAY_BUILD_DIR=str(work / f"{build}-build"), EMS_CROSS_CPU_BUILD=build)
        path = work / f"{build}.npz"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--dump", str(path), "--profile", profile_name,
               "--n-scenarios", str(n_scenarios), "--strategies", *strategies]
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, cwd=PROJECT)
        print(f"[{build}] done in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        with np.load(path) as f:
            dumps[build] = dict(f)
        dumps[build]["build"] = json.loads(str(dumps[build]["build"]))
    station = _station()
    rows = compare(dumps["host"], dumps["baseline"], station, strategies)
    summary = {
        "profile": profile_name, "n_scenarios": n_scenarios, "strategies": strategies,
        "baseline_env": BASELINE_ENV, "cross_machine_ulps": CROSS_MACHINE_ULPS, "power_scale_kw": power_scale_kw(station),
        "pm10_price": float(dumps["host"]["pm10_price"]), "builds": {b: d["build"] for b, d in dumps.items()},
        "decisions_differing": sum(r.get("decisions_differing", 0) for r in rows),
        "max_cost_eur_diff": max(r.get("max_cost_eur_diff", 0.0) for r in rows),
        "max_objective_diff": max(r.get("max_objective_diff", 0.0) for r in rows),
        "table_i_same": all(r.get("same_printed_digits", True) for r in rows),
        "rows": rows,
    }
    out_dir = out_dir or paths.figures_dir(profile_name)
    out_dir.mkdir(parents=True, exist_ok=True)
    preamble = (f"# One input, two builds of the numerical stack ({profile_name} profile, first {n_scenarios} sealed "
                f"assessment scenarios)\n\nGenerated by `benchmarks/cross_cpu.py --profile {profile_name} "
                f"--n-scenarios {n_scenarios}`. `host`: this machine as it is; `baseline`: "
                + ", ".join(f"`{k}={v}`" for k, v in BASELINE_ENV.items())
                + f". A decision differs when its ventilation mode differs or its battery powers are more than "
                f"{CROSS_MACHINE_ULPS} ulps apart, in ulps of the power scale ({power_scale_kw(station):.0f} kW: the SoC "
                "window's top per step, `ems_core.ulps`); costs and braking in ulps of the values.")
    outputs.write_table(out_dir / "cross_cpu", rows, digits=3, preamble=preamble)
    outputs.write_json(out_dir / "cross_cpu.json", summary, profile=profile_name)
    (out_dir / "cross_cpu_summary.md").write_text(summary_markdown(summary))
    return summary


def summary_markdown(summary: dict) -> str:
    """The README's few lines: what was compared, and what differed."""
    rows = summary["rows"]
    plays = [r for r in rows if not r["what"].startswith("braking energy")]
    braking = [r for r in rows if r["what"].startswith("braking energy")]
    n_decisions = sum(r["values"] for r in plays)
    worst_cost = max(plays, key=lambda r: r["max_cost_eur_ulps"])
    worst_obj = max(plays, key=lambda r: r["max_objective_ulps"])
    worst_power = max(plays, key=lambda r: r["max_power_ulps"])
    lines = [
        f"{summary['n_scenarios']:,} sealed assessment scenarios of the {summary['profile']} profile, "
        f"{len(plays)} strategies, on this machine and on the second build "
        f"(`benchmarks/cross_cpu.py`; `cross_cpu.md` beside this file has a row per strategy).",
        "",
        "| what | value |",
        "|---|---|",
        f"| decisions compared (step × scenario × strategy) | {n_decisions:,} |",
        f"| decisions that differ | {summary['decisions_differing']:,} |",
        f"| braking values that differ, largest difference | {sum(r['values_differing'] for r in braking):,}, "
        f"{max(r['max_ulps'] for r in braking):.3g} ulps |",
        f"| largest difference of a battery power | {worst_power['max_power_ulps']:.3g} ulps of "
        f"{summary['power_scale_kw']:.0f} kW ({worst_power['what']}) |",
        f"| largest difference of a daily bill | {worst_cost['max_cost_eur_diff']:.3g} €, "
        f"{worst_cost['max_cost_eur_ulps']:.3g} ulps ({worst_cost['what']}) |",
        f"| largest difference of a daily criterion | {worst_obj['max_objective_diff']:.3g} €, "
        f"{worst_obj['max_objective_ulps']:.3g} ulps ({worst_obj['what']}) |",
        f"| tolerance (`ems_core.ulps.CROSS_MACHINE_ULPS`) | {summary['cross_machine_ulps']} ulps |",
        f"| Table I's printed digits the same | {'yes' if summary['table_i_same'] else 'no'} |",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--n-scenarios", type=int, default=None, help="assessment scenarios (default: 20 quick, 500 paper)")
    ap.add_argument("--strategies", nargs="+", default=list(STRATEGIES), choices=STRATEGIES)
    ap.add_argument("--out", type=Path, default=None, help="folder for cross_cpu.md/.csv/.json (default: the profile's figures)")
    ap.add_argument("--dump", type=Path, default=None, help=argparse.SUPPRESS)  # one build's run (a subprocess of this script)
    args = ap.parse_args(argv)
    n = args.n_scenarios or (20 if args.profile == "quick" else 500)
    if n < 1:
        ap.error(f"--n-scenarios must be at least 1, got {n}")
    strategies = list(dict.fromkeys(["reference", *args.strategies]))  # savings are against the reference
    if args.dump is not None:
        dump(args.profile, n, strategies, args.dump)
        return 0
    with tempfile.TemporaryDirectory(prefix="cross_cpu_") as work:
        summary = run(args.profile, n, strategies, args.out, Path(work))
    for r in summary["rows"]:
        print(r)
    print(f"decisions differing: {summary['decisions_differing']}, largest cost difference "
          f"{summary['max_cost_eur_diff']:.3g} €, Table I's digits the same: {summary['table_i_same']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
