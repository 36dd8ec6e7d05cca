"""The value-of-information ladder, from notebook 05's assessment.

Reference → greedy → MPC → SDPO → SDPA → perfect foresight (the bracket's plan): each rung
knows more of the braking to come. Nothing is recomputed: the costs are read from notebook 05's
``per_scenario_metrics.csv.gz``, every saving and gain paired with its Student 95 % interval
(:func:`ems_core.studies.runner.paired_interval`). docs/beyond.md, "The value-of-information ladder".
"""

from __future__ import annotations

import csv
import gzip
from pathlib import Path

import numpy as np

from ems_core import outputs, paths
from ems_core.station import Station
from ems_core.studies import runner

#: the rungs, from knowing least to knowing most
LADDER = ("reference", "greedy", "mpc", "sdpo", "sdpa", "perfect_foresight")
#: what each rung knows of the braking to come
KNOWS = {
    "reference": "nothing (no recovery)",
    "greedy": "the braking of the step",
    "mpc": "a point forecast from the last observation",
    "sdpo": "the braking's law, step by step",
    "sdpa": "the law given the last observation",
    "perfect_foresight": "the whole day",
}
METRICS_FILE = "per_scenario_metrics.csv.gz"


def read_costs(path: str | Path, strategies=LADDER, metric: str = "cost_eur") -> dict[str, np.ndarray]:
    """``metric`` per scenario for each strategy, on the scenarios all of them ran, in scenario order."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: run notebook 05 (the assessment) first, on the same profile and station")
    by: dict[str, dict[int, float]] = {s: {} for s in strategies}
    with gzip.open(path, "rt", newline="") as f:
        for row in csv.DictReader(f):
            if row["strategy"] in by:
                by[row["strategy"]][int(row["scenario"])] = float(row[metric])
    missing = [s for s, v in by.items() if not v]
    if missing:
        raise ValueError(f"{path} holds no {metric} for {missing}: was notebook 05 run on every strategy?")
    common = sorted(set.intersection(*(set(v) for v in by.values())))
    return {s: np.array([v[i] for i in common]) for s, v in by.items()}


def ladder_rows(costs: dict[str, np.ndarray], strategies=LADDER) -> list[dict]:
    """One row per rung: its saving against the first rung and its gain over the rung below, paired."""
    base = costs[strategies[0]]
    rows = []
    for k, s in enumerate(strategies):
        mean, lo, hi = runner.paired_interval(base, costs[s])  # > 0: money saved
        row = {"strategy": s, "knows": KNOWS.get(s, ""), "scenarios": len(base), "daily_saving_eur": mean,
               "saving_ci95_low_eur": lo, "saving_ci95_high_eur": hi}
        if k:
            below = costs[strategies[k - 1]]
            g, glo, ghi = runner.paired_interval(below, costs[s])
            row.update(step_from=strategies[k - 1], step_gain_eur=g, step_ci95_low_eur=glo, step_ci95_high_eur=ghi,
                       step_share_of_days_better=float(np.mean(costs[s] < below)))
        else:
            row.update(step_from="", step_gain_eur=0.0, step_ci95_low_eur=0.0, step_ci95_high_eur=0.0,
                       step_share_of_days_better=0.0)
        rows.append(row)
    return rows


def run(station: Station, profile: str, out_dir: str | Path, *, source_dir: str | Path | None = None) -> dict:
    """Read notebook 05's per-scenario costs and write ``voi_ladder.{json,csv,md}``; return the JSON's content.

    ``source_dir`` defaults to the station's figures folder.
    """
    src = Path(source_dir) if source_dir is not None else paths.figures_dir(profile, station.run_tag)
    costs = read_costs(src / METRICS_FILE)
    rows = ladder_rows(costs)
    data = {"rows": rows, "ladder": list(LADDER), "source": str(paths.relative_to_project(src / METRICS_FILE)),
            "n_scenarios": rows[0]["scenarios"]}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    outputs.write_json(out / "voi_ladder.json", data, profile=profile)
    outputs.write_table(out / "voi_ladder", rows, digits=4, preamble=(
        f"Daily money saving against the reference case on {rows[0]['scenarios']:,} sealed assessment scenarios "
        "(notebook 05), and each rung's gain over the one below, with paired 95 % intervals."))
    return data


