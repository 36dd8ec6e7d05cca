"""Your controller (notebook 08): a threshold rule trained in the environment, then assessed on the sealed set.

The training sees episodes of the optimization set only (:class:`ems_core.beyond.gym_env.StationEnv`);
the assessment is :func:`ems_core.beyond.own_policy.assess_own_policies`, beside every project
strategy. docs/own-controller.md, "Notebook 08".
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ems_core import outputs, progress
from ems_core.beyond import learned, own_policy
from ems_core.beyond.gym_env import StationEnv
from ems_core.profiles import Profile, get_profile
from ems_core.scenarios import load_or_make_sets
from ems_core.station import Station


@dataclass(frozen=True)
class TrainingSettings:
    """The cross-entropy budget of one profile: iterations × population × days episodes."""

    iterations: int
    population: int
    days: int  # optimization days every candidate is played on (the same days for all: paired)
    elite_share: float = 0.25
    seed: int = 8


#: per profile. The quick one only shows the machinery (a few seconds); the paper one is the budget of the results
SETTINGS = {
    "quick": TrainingSettings(iterations=3, population=8, days=3),
    "paper": TrainingSettings(iterations=20, population=24, days=16),
}
#: the name the learned rule has in the report
NAME = "learned_rule"


def settings_for(profile: str | Profile) -> TrainingSettings:
    """The :data:`SETTINGS` of a profile or its name."""
    return SETTINGS[profile if isinstance(profile, str) else profile.name]


def train(station: Station, profile: str | Profile, out_dir: str | Path, *,
          settings: TrainingSettings | None = None) -> dict:
    """Tune :class:`~ems_core.beyond.learned.ThresholdRule` by cross-entropy on optimization days; write its record.

    ``station`` is the tuned one (its λ prices the PM10). Writes ``own_controller_training.{csv,md,json}``
    into ``out_dir`` and returns the JSON's contents.
    """
    prof = get_profile(profile) if isinstance(profile, str) else profile
    cfg = settings or settings_for(prof)
    opt, _ = load_or_make_sets(station, prof)
    env = StationEnv(station, opt)
    days = np.sort(np.random.default_rng(cfg.seed).choice(opt.n, size=min(cfg.days, opt.n), replace=False))
    lower, upper = learned.search_box(station)
    bar = progress.bar(total=cfg.iterations, desc="cross-entropy", unit="iteration")
    t0, cpu0 = time.perf_counter(), time.process_time()
    try:
        res = learned.cross_entropy(lambda th: learned.rule_cost(env, th, days), lower, upper,
                                    iterations=cfg.iterations, population=cfg.population,
                                    elite_share=cfg.elite_share, seed=cfg.seed, on_iteration=lambda _: bar.update())
    finally:
        bar.close()
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    steps = res.evaluations * len(days) * station.n_steps
    record = {"settings": asdict(cfg), "days": days.tolist(), "theta": dict(zip(learned.PARAMETERS, res.theta.tolist())),
              "training_cost_eur": res.cost, "evaluations": res.evaluations, "env_steps": steps,
              "wall_time_s": wall, "cpu_time_s": cpu, "steps_per_s": steps / wall if wall > 0 else float("nan"),
              "cpu_count": os.cpu_count(), "history": res.history}
    out = Path(out_dir)
    outputs.write_table(out / "own_controller_training", res.history,
                        preamble=f"Cross-entropy search of the threshold rule on {len(days)} optimization days "
                                 f"(mean daily criterion, €), {res.evaluations} candidates.")
    outputs.write_json(out / "own_controller_training.json", record, profile=prof.name)
    return record


def assess_learned(station: Station | None, profile: str | Profile, theta: dict, out_dir: str | Path):
    """The trained rule on the sealed set beside every project strategy; its report in ``out_dir/own_controller``.

    ``station`` is the untuned one (None: the shipped station), as the assessment tunes λ itself.
    """
    def build(st, prof):
        """The rule on the tuned station."""
        return learned.ThresholdRule(st, [theta[k] for k in learned.PARAMETERS])

    return own_policy.assess_own_policies({NAME: build}, profile, station=station,
                                          out_dir=Path(out_dir) / "own_controller")


def closing_note(training: dict, results: dict) -> str:
    """The closing note from ``own_controller_training.json`` and ``own_results.json``."""
    rows = {r["strategy"]: r for r in results["baselines"]}
    me = rows[NAME]
    cmp = {r["against"]: r for r in results["comparisons"] if r["metric"] == "objective"}
    lines = [f"- The learned rule ranks {me['rank']} of {len(rows)} by the mean daily criterion "
             f"({me['criterion_eur']:.2f} €; {-me['money_savings_eur']:.2f} € a day of electricity saved against the reference, "
             f"mean PM10 {me['pm10_mean_ugm3']:.1f} µg/m³), on {me['scenarios']:,} sealed scenarios."]
    if np.isfinite(me["bracket_share_vs_lower"]):
        lines.append(f"- It captures {100 * me['bracket_share_vs_lower']:.1f} % of the clairvoyant saving "
                     f"(against the bracket's lower bound; {100 * me['bracket_share_vs_plan']:.1f} % against its plan).")
    for other in ("Greedy", "SDPO", "MPC"):
        c = cmp.get(other)
        if c:
            lines.append(f"- Against {other}: cheaper on {c['policy_wins']:,} of {c['scenarios']:,} scenarios, "
                         f"{c['mean_policy_minus_against_eur']:+.3f} € a day [{c['ci95_low_eur']:+.3f}, "
                         f"{c['ci95_high_eur']:+.3f}].")
    s = training["settings"]
    lines.append(f"- Training: {training['evaluations']} candidates ({s['iterations']} iterations of {s['population']}) "
                 f"on {len(training['days'])} optimization days, {training['env_steps']:,} environment steps in "
                 f"{training['wall_time_s']:.1f} s wall ({training['cpu_time_s']:.1f} s CPU, one process, "
                 f"{training['cpu_count']} cores on the machine).")
    faults = sum(r["faults"] for r in results["faults"])
    lines.append(f"- Faulty decisions in the assessment: {faults:,}.")
    return "\n".join(lines) + "\n"


def write_note(out_dir: str | Path, profile: str) -> str:
    """Write ``own_controller_note.md`` from the files :func:`train` and :func:`assess_learned` wrote; returns it."""
    out = Path(out_dir)
    note = closing_note(outputs.read_json(out / "own_controller_training.json"),
                        outputs.read_json(out / "own_controller" / "own_results.json"))
    outputs.write_text(out / "own_controller_note.md", note)
    return note
