"""The braking-memory map: what memory of the braking the paper's SDPA result asks for (docs/braking_memory.md).

At each memory a, the paper's log-AR(1) generator is calibrated on SDPO's four Table I
figures, then SDPA, SDPO and MPC are assessed on its sealed set; :func:`infer_a_star`
reads off the a at which SDPA meets the paper's figures.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ems_core import assess, braking_calibration, outputs, paper, paths, progress
from ems_core.beyond import oracle
from ems_core.profiles import Profile
from ems_core.station import Station

#: the memories of the map
A_GRID = (0.0, 0.25, 0.5, 0.6, 0.7, 0.8, 0.9)
#: what the map assesses at each a
STRATEGIES = ("reference", "sdpo", "sdpa", "mpc")
#: the paired comparisons (a − b), each on money and on the criterion
PAIRS = (("sdpa", "sdpo"), ("sdpo", "mpc"), ("sdpa", "mpc"))
#: the paper's figures SDPA is read against: Table I's SDPA − SDPO money, and §V-E's wins of SDPA over SDPO
PAPER_POINT = {
    "sdpa_minus_sdpo_money_eur": paper.TABLE_I["sdpa"]["money"][0] - paper.TABLE_I["sdpo"]["money"][0],
    "sdpa_wins_sdpo_share": paper.WINS[("sdpa", "sdpo")] / paper.N_ASSESSMENT,
}
#: the columns of the map read against each paper figure: (mean, interval low, interval high)
READ_ON = {
    "sdpa_minus_sdpo_money_eur": ("sdpa_minus_sdpo_money_eur", "sdpa_minus_sdpo_money_ci95_low_eur",
                                  "sdpa_minus_sdpo_money_ci95_high_eur"),
    "sdpa_wins_sdpo_share": ("sdpa_wins_sdpo_share", "sdpa_wins_sdpo_share_ci95_low", "sdpa_wins_sdpo_share_ci95_high"),
}
#: the stem of the map's files
FILE_STEM = "braking_memory"


def map_row(station: Station, profile: Profile, a: float, *, n_evaluation: int | None = None, max_trials: int = 12,
            executor: str = "process") -> dict[str, Any]:
    """The map at memory ``a``: the calibrated generator, and the strategies on its sealed set.

    Parameters
    ----------
    n_evaluation, max_trials
        The calibration's (:func:`ems_core.braking_calibration.calibrate_log_ar1`).
    """
    from ems_core.scenarios import load_or_make_sets
    from ems_core.sdp.build import build_sdpa_policy, fit_laws

    t0 = time.perf_counter()
    cal = braking_calibration.calibrate_log_ar1(station, profile, a, n_evaluation=n_evaluation, executor=executor,
                                                max_trials=max_trials)
    t1 = time.perf_counter()
    st, par = cal.station, cal.parameters
    law = oracle.LogAr1Braking(a, par["level_kwh"], par["spread_log"]).law(st)
    on_law = oracle.profile_on_law(law, profile, paths.cache_dir(profile.name, "braking-memory"))
    opt, ass = load_or_make_sets(st, on_law)
    res = assess.assess(st, on_law, ass.braking_kwh, STRATEGIES, executor=executor, progress=False)
    v0 = oracle.sdpa_forecast_eur(st, build_sdpa_policy(st, on_law), ass.braking_kwh[:, 0])
    row: dict[str, Any] = {"a": float(a), "level_kwh": par["level_kwh"], "spread_log": par["spread_log"],
                           "marginal_sd_log": oracle.LogAr1Braking(a, par["level_kwh"], par["spread_log"]).marginal_sd_log,
                           "sdpa_law_fitted_a": float(fit_laws(opt, on_law)[1].a),
                           "n_optimization": opt.n, "n_assessment": ass.n, "sets_key": opt.key, "pm10_price": cal.pm10_price,
                           "calibration_trials": len(cal.trials)}
    row.update({f"calibration_sdpo_{k}": v for k, v in cal.achieved.items()})
    row.update(differences(res.metrics, v0))
    row.update(seconds_calibration=t1 - t0, seconds_assessment=time.perf_counter() - t1)
    return row


def differences(metrics: dict[str, dict[str, np.ndarray]], v0: np.ndarray) -> dict[str, Any]:
    """The map's figures from the per-scenario ``metrics`` of :data:`STRATEGIES` and SDPA's forecasts ``v0`` (€).

    Paired differences with their 95 % Student intervals, strict win counts on money with the
    Wilson interval of SDPA's share over SDPO, the savings against the reference (mean and
    standard deviation), and SDPA's forecast minus its realized criterion.
    """
    from scipy import stats

    out: dict[str, Any] = {}
    for x, y in PAIRS:
        for what, metric in (("money", "cost_eur"), ("criterion", "objective")):
            d = oracle.paired_difference(metrics[x][metric], metrics[y][metric])
            out.update({f"{x}_minus_{y}_{what}_eur": d.mean_diff, f"{x}_minus_{y}_{what}_ci95_low_eur": d.ci_low,
                        f"{x}_minus_{y}_{what}_ci95_high_eur": d.ci_high})
            if what == "money":
                out[f"{x}_wins_{y}"] = d.a_wins
    n = len(metrics["sdpa"]["cost_eur"])
    ci = stats.binomtest(out["sdpa_wins_sdpo"], n).proportion_ci(oracle.CI_LEVEL, method="wilson")
    out.update(sdpa_wins_sdpo_share=out["sdpa_wins_sdpo"] / n, sdpa_wins_sdpo_share_ci95_low=float(ci.low),
               sdpa_wins_sdpo_share_ci95_high=float(ci.high))
    ref = metrics["reference"]
    for s in ("sdpa", "sdpo", "mpc"):
        for what, metric, unit in (("money", "cost_eur", "eur"), ("energy", "energy_kwh", "kwh")):
            saving = np.asarray(metrics[s][metric]) - np.asarray(ref[metric])
            out[f"{s}_{what}_saving_{unit}"] = float(saving.mean())
            out[f"{s}_{what}_saving_sd_{unit}"] = float(saving.std(ddof=1))
    f = oracle.paired_difference(v0, metrics["sdpa"]["objective"])
    out.update(sdpa_forecast_minus_realized_eur=f.mean_diff, sdpa_forecast_minus_realized_ci95_low_eur=f.ci_low,
               sdpa_forecast_minus_realized_ci95_high_eur=f.ci_high)
    return out


def braking_memory_map(station: Station, profile: Profile, a_grid=A_GRID, **options) -> list[dict[str, Any]]:
    """:func:`map_row` at every memory of ``a_grid``, in order; ``options`` are its keywords."""
    rows = []
    for i, a in enumerate(a_grid):
        progress.note(f"braking memory map: a = {a:g} ({i + 1} of {len(a_grid)}), calibration then assessment")
        rows.append(map_row(station, profile, float(a), **options))
        r = rows[-1]
        progress.note(f"a = {a:g}: SDPA − SDPO {r['sdpa_minus_sdpo_money_eur']:+.3f} €, SDPA wins {r['sdpa_wins_sdpo']} "
                      f"of {r['n_assessment']} ({r['seconds_calibration'] + r['seconds_assessment']:.0f} s)")
    return rows


def _crossings(a: np.ndarray, y: np.ndarray, target: float) -> list[float]:
    """Where the piecewise-linear curve through (a, y) equals ``target``."""
    out = [float(x) for x, v in zip(a, y) if v == target]
    for i in range(a.size - 1):
        d0, d1 = y[i] - target, y[i + 1] - target
        if d0 * d1 < 0:
            out.append(float(a[i] + (a[i + 1] - a[i]) * d0 / (d0 - d1)))
    return sorted(out)


def consistent_memories(a, mean, low, high, target: float) -> dict[str, Any]:
    """The memory where the map's mean meets ``target``, and the memories whose interval holds it.

    The three curves are linear between the grid's points. ``a_star`` is the first crossing of
    the mean (None if none on the grid); ``a_low``, ``a_high`` bound the set of a on the grid's
    span where ``low ≤ target ≤ high`` (None if empty; a set of isolated points counts as empty),
    ``pieces`` lists its intervals, ``connected`` says whether it is one, and
    ``open_low``/``open_high`` whether it reaches an end of the grid (so that it may extend beyond).
    """
    a, mean, low, high = (np.asarray(v, dtype=float) for v in (a, mean, low, high))
    if a.ndim != 1 or a.size < 2 or np.any(np.diff(a) <= 0) or not (a.shape == mean.shape == low.shape == high.shape):
        raise ValueError(f"a must increase strictly over at least 2 points, with one mean and interval each; got a = {a}")
    star = _crossings(a, mean, target)
    cand = sorted({float(a[0]), float(a[-1]), *_crossings(a, low, target), *_crossings(a, high, target)})
    # membership changes only at the candidates: each piece between two is inside or not as its midpoint is
    # (the candidates themselves are crossings, where float rounding could tip either way)
    pieces = [(x, y) for x, y in zip(cand[:-1], cand[1:])
              if np.interp((x + y) / 2, a, low) <= target <= np.interp((x + y) / 2, a, high)]
    out: dict[str, Any] = {"target": float(target), "a_star": star[0] if star else None,
                           "a_low": pieces[0][0] if pieces else None, "a_high": pieces[-1][1] if pieces else None}
    joined = [list(pieces[0])] if pieces else []
    for x, y in pieces[1:]:
        if x == joined[-1][1]:
            joined[-1][1] = y
        else:
            joined.append([x, y])
    out.update(pieces=joined, connected=len(joined) == 1,
               open_low=bool(pieces) and pieces[0][0] == a[0], open_high=bool(pieces) and pieces[-1][1] == a[-1])
    return out


def infer_a_star(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """:func:`consistent_memories` of each paper figure (:data:`PAPER_POINT`) on the map's ``rows``."""
    rows = sorted(rows, key=lambda r: r["a"])
    a = [r["a"] for r in rows]
    return {name: consistent_memories(a, *([r[c] for r in rows] for c in READ_ON[name]), PAPER_POINT[name])
            for name in PAPER_POINT}


#: the Markdown table's columns (the CSV holds every column)
SHOWN = ("a", "level_kwh", "spread_log", "sdpa_law_fitted_a", "calibration_sdpo_money_mean_eur",
         "sdpa_minus_sdpo_money_eur", "sdpa_minus_sdpo_money_ci95_low_eur", "sdpa_minus_sdpo_money_ci95_high_eur",
         "sdpa_minus_sdpo_criterion_eur", "sdpo_minus_mpc_money_eur", "sdpo_minus_mpc_criterion_eur",
         "sdpa_wins_sdpo", "sdpo_wins_mpc", "sdpa_wins_mpc", "n_assessment", "sdpa_money_saving_eur",
         "sdpa_energy_saving_kwh", "mpc_money_saving_eur", "mpc_energy_saving_kwh", "sdpa_forecast_minus_realized_eur",
         "seconds_calibration", "seconds_assessment")


def write_map(rows: list[dict[str, Any]], out_dir: str | Path, *, profile: str, **meta: Any) -> dict[str, Path]:
    """Write the map (``braking_memory.csv/.md``) and, with a* and the run's ``meta``, ``braking_memory.json``."""
    out_dir = Path(out_dir)
    a_star = infer_a_star(rows)
    lines = [f"- {name}: paper {s['target']:+.4g}; a* = {_fmt(s['a_star'])}, consistent a in "
             f"[{_fmt(s['a_low'])}, {_fmt(s['a_high'])}]" + ("" if s["connected"] or not s["pieces"] else
                                                         " in pieces " + ", ".join(f"[{x:.3f}, {y:.3f}]" for x, y in s["pieces"]))
             for name, s in a_star.items()]
    csv, md = outputs.write_table(out_dir / FILE_STEM, rows, columns=list(SHOWN) + [k for k in rows[0] if k not in SHOWN],
                                  preamble="\n".join(lines), markdown=outputs.markdown_table(rows, SHOWN))
    js = outputs.write_json(out_dir / f"{FILE_STEM}.json", {"rows": rows, "a_star": a_star, "paper": PAPER_POINT},
                            profile=profile, **meta)
    return {"md": md, "csv": csv, "json": js}


def _fmt(x: float | None) -> str:
    return "none on the grid" if x is None else f"{x:.3f}"
