"""Benchmark of the clairvoyant bracket: its cost per scenario, its width, and the MILP inside it.

    .venv/bin/python benchmarks/bench_foresight.py --profile quick|paper [--scenarios N] [--milp M]

On the assessment station (λ as the profile's last run chose it, read from
``pm10_price_choice.json`` in the figures folder, or ``--pm10-price``) and
the first ``N`` sealed assessment scenarios of the profile, writes
``foresight_benchmark.md`` / ``.csv`` to ``paths.figures_dir(profile)``
(``figures/`` for paper, ``build/quick/figures/`` for quick):

1. *bracket*: CPU time per scenario of the lower bound, of the plan, in all
   (mean, p90, max), and the width ``upper − lower`` in € and relative (mean,
   p90, max);
2. *MILP check* on the first ``M`` of them (the paper profile's check count):
   :func:`solve_foresight_milp` at the profile's check gap, no time limit,
   started from the bracket's plan (again with presolve on, on fewer)
   (its time, its gap, where its incumbent and its bound fall: position
   ``(objective − lower) / (upper − lower)``, 1 when it does not beat the
   plan, and its bound's distance below ``lower``).

CPU times: the bracket's own (its thread's ``time.thread_time``), the MILPs'
``time.process_time`` (HiGHS's threads included). The machine's load and the
commit are in the table's metadata. Nothing measured here decides a result.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from ems_core import paths, scenarios
from ems_core.beyond.foresight import foresight_bracket, foresight_settings, solve_foresight_milp
from ems_core.outputs import write_sections
from ems_core.profiles import get_profile
from ems_core.station import default_station
from ems_core.tuning import with_pm10_price

import _mpc_timing as timing  # benchmarks/, this script's folder

DEFAULTS = {"quick": dict(scenarios=100, milp=5, presolve_on=5),
            "paper": dict(scenarios=300, milp=200, presolve_on=20)}
BRACKET_COLS = ["n_scenarios", "lower_cpu_ms_mean", "upper_cpu_ms_mean", "cpu_ms_mean", "cpu_ms_p90", "cpu_ms_max",
                "cpu_s_per_10000", "width_eur_mean", "width_eur_p90", "width_eur_max", "relative_width_mean",
                "relative_width_max", "plans_mean", "bounds_mean", "upper_eur_mean", "lower_eur_mean"]
MILP_COLS = ["what", "n_scenarios", "mip_gap_asked", "cpu_s_mean", "cpu_s_max", "wall_s_mean", "gap_reached_max",
             "nodes_mean", "beats_plan", "improvement_eur_max", "position_mean", "position_min",
             "bound_below_lower_eur_mean", "bound_below_lower_eur_min", "inside_bracket"]
ROW_COLS = ["scenario", "lower_eur", "upper_eur", "width_eur", "relative_width", "cpu_ms", "milp_objective_eur",
            "milp_dual_bound_eur", "milp_position", "milp_cpu_s"]
#: a MILP "beats" the plan when its incumbent is cheaper by more than the solvers' feasibility noise
BEAT_TOL_EUR = 1e-6


def assessment_station(profile_name: str, pm10_price: float | None):
    """The shipped station with the assessment's λ, and where that λ comes from (nothing is tuned here)."""
    station = default_station()
    if pm10_price is not None:
        return with_pm10_price(station, pm10_price), "--pm10-price"
    path = paths.figures_dir(profile_name) / "pm10_price_choice.json"
    if path.is_file():
        where = path.relative_to(paths.PROJECT_DIR) if path.is_relative_to(paths.PROJECT_DIR) else path
        return with_pm10_price(station, json.loads(path.read_text())["pm10_price"]), str(where)
    return station, "the station's own λ (no pm10_price_choice.json yet)"


def stats(x) -> tuple[float, float, float]:
    x = np.asarray(x, dtype=float)
    return float(x.mean()), float(np.percentile(x, 90)), float(x.max())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--scenarios", type=int, default=None, help="assessment scenarios bracketed")
    ap.add_argument("--milp", type=int, default=None, help="of those, how many also get the MILP check")
    ap.add_argument("--presolve-on", type=int, default=None, help="of those, how many get it again with presolve on")
    ap.add_argument("--pm10-price", type=float, default=None, help="λ (default: the profile's last choice)")
    args = ap.parse_args(argv)
    prof = get_profile(args.profile)
    d = DEFAULTS[prof.name]
    n = d["scenarios"] if args.scenarios is None else args.scenarios
    n_milp = min(n, d["milp"] if args.milp is None else args.milp)
    n_on = min(n_milp, d["presolve_on"] if args.presolve_on is None else args.presolve_on)
    fs = foresight_settings(prof)
    t_start = time.perf_counter()
    station, lam_source = assessment_station(prof.name, args.pm10_price)
    lam = station.objective.pm10_price_eur_m3_per_ug
    _, sealed = scenarios.load_or_make_sets(station, prof)
    w = sealed.braking_kwh[:n]
    print(f"profile {prof.name}: λ = {lam} ({lam_source}), {n} scenarios, MILP check on {n_milp} "
          f"(gap {fs.milp_check_gap})", flush=True)

    foresight_bracket(station, w[0], settings=fs.bracket)  # compile the kernels outside the timings
    brackets = []
    for k in range(n):
        brackets.append(foresight_bracket(station, w[k], settings=fs.bracket))
        if (k + 1) % 50 == 0:
            print(f"  {k + 1} bracketed", flush=True)
    lower = np.array([b.lower_eur for b in brackets])
    upper = np.array([b.upper_eur for b in brackets])
    width = upper - lower
    rel = width / upper
    cpu = np.array([b.cpu_s for b in brackets])
    c_mean, c_p90, c_max = stats(cpu * 1e3)
    w_mean, w_p90, w_max = stats(width)
    bracket_rows = [{
        "n_scenarios": n, "lower_cpu_ms_mean": 1e3 * float(np.mean([b.lower_cpu_s for b in brackets])),
        "upper_cpu_ms_mean": 1e3 * float(np.mean([b.upper_cpu_s for b in brackets])), "cpu_ms_mean": c_mean,
        "cpu_ms_p90": c_p90, "cpu_ms_max": c_max, "cpu_s_per_10000": 1e4 * float(cpu.mean()),
        "width_eur_mean": w_mean, "width_eur_p90": w_p90, "width_eur_max": w_max,
        "relative_width_mean": float(rel.mean()), "relative_width_max": float(rel.max()),
        "plans_mean": float(np.mean([b.n_plans for b in brackets])),
        "bounds_mean": float(np.mean([b.n_bounds for b in brackets])),
        "upper_eur_mean": float(upper.mean()), "lower_eur_mean": float(lower.mean()),
    }]
    print(f"  bracket: {c_mean:.1f} ms CPU a scenario, width mean {w_mean:.4f} €, max {w_max:.4f} €", flush=True)

    rows = [{"scenario": k, "lower_eur": lower[k], "upper_eur": upper[k], "width_eur": width[k],
             "relative_width": rel[k], "cpu_ms": 1e3 * cpu[k]} for k in range(n)]
    milp_rows = []
    for presolve, count in (("off", n_milp), ("on", n_on)):
        milps = []
        for k in range(count):
            c0 = time.process_time()
            m = solve_foresight_milp(station, w[k], mip_gap=fs.milp_check_gap, start=brackets[k], presolve=presolve)
            cpu_s = time.process_time() - c0
            pos = (m.objective_eur - lower[k]) / width[k] if width[k] > 0 else float("nan")
            milps.append((m, cpu_s, pos))
            if presolve == "off":
                rows[k].update(milp_objective_eur=m.objective_eur, milp_dual_bound_eur=m.dual_bound_eur,
                               milp_position=pos, milp_cpu_s=cpu_s)
            if (k + 1) % 20 == 0 or k + 1 == count:
                print(f"  MILP #{k} (presolve {presolve}): {cpu_s:.2f} CPU-s, position {pos:.3f}, bound "
                      f"{lower[k] - m.dual_bound_eur:.4f} € below lower", flush=True)
        if milps:
            milp_rows.append(_milp_row(f"solve_foresight_milp from the plan (cutoff, no time limit, presolve {presolve})",
                                       milps, lower, upper, fs.milp_check_gap))

    meta = {"profile": prof.describe(), "machine": timing.machine(), "pm10_price": lam, "pm10_price_from": lam_source,
            "scenarios": f"first {n} sealed assessment scenarios ({sealed.key})", "bracket_settings": fs.bracket,
            "cpu_clock": "bracket: time.thread_time; MILPs: time.process_time", "git": _git_state(),
            "wall_s": round(time.perf_counter() - t_start, 1)}
    sections = [("The bracket (lower bound and plan) per scenario", bracket_rows, BRACKET_COLS)]
    if milp_rows:
        sections.append(("The MILP beside the bracket (position: (MILP objective − lower) / width)", milp_rows,
                         MILP_COLS))
    sections.append((f"Scenario by scenario (first {min(n, 20)})", rows[:20], ROW_COLS))
    csv_path, md_path = write_sections(paths.figures_dir(prof.name) / "foresight_benchmark", sections, meta=meta,
                                       title=f"Clairvoyant bracket, profile {prof.name}")
    print(md_path.read_text())
    print(f"wrote {md_path} and {csv_path}")
    return 0


def _git_state() -> str:
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=paths.PROJECT_DIR, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=paths.PROJECT_DIR,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (" (with uncommitted changes)" if dirty else "")


def _milp_row(what, milps, lower, upper, gap) -> dict:
    k = len(milps)
    objs = np.array([m.objective_eur for m, _, _ in milps])
    bounds = np.array([m.dual_bound_eur for m, _, _ in milps])
    pos = np.array([p for _, _, p in milps])
    return {
        "what": what, "n_scenarios": k, "mip_gap_asked": gap,
        "cpu_s_mean": float(np.mean([c for _, c, _ in milps])), "cpu_s_max": float(np.max([c for _, c, _ in milps])),
        "wall_s_mean": float(np.mean([m.solve_time_s + m.build_time_s for m, _, _ in milps])),
        "gap_reached_max": float(np.max([m.mip_gap for m, _, _ in milps])),
        "nodes_mean": float(np.mean([m.nodes for m, _, _ in milps])),
        "beats_plan": int(np.sum(objs < upper[:k] - BEAT_TOL_EUR)),
        "improvement_eur_max": float(np.max(upper[:k] - objs)),
        "position_mean": float(np.nanmean(pos)), "position_min": float(np.nanmin(pos)),
        "bound_below_lower_eur_mean": float(np.mean(lower[:k] - bounds)),
        "bound_below_lower_eur_min": float(np.min(lower[:k] - bounds)),
        "inside_bracket": int(np.sum((objs >= lower[:k]) & (bounds <= upper[:k] + BEAT_TOL_EUR))),
    }


if __name__ == "__main__":
    sys.exit(main())
