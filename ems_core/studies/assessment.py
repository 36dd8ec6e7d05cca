"""What notebook 05 draws from an assessment: the savings gap between two strategies, the state of
charge's quantiles over the day, one scenario's trajectories, and the win counts as a matrix.

The assessment itself (λ, the sealed sets, every strategy, the report's tables) is
:func:`ems_core.experiment.run`; this module only reads its result.
"""

from __future__ import annotations

import numpy as np

from ems_core import dynamics
from ems_core.assess import AssessmentResult
from ems_core.report import paired
from ems_core.station import Station

#: the quantiles of the SoC fan chart: symmetric pairs around the median
QUANTILES = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)


def savings_gap_pct(res: AssessmentResult, a: str, b: str) -> np.ndarray:
    """Per scenario, (S_a − S_b) / |S_b| in %, S a strategy's cost minus the reference's (the paper's Figure 5).

    Negative: ``a`` saves more than ``b``. Paired on the scenarios both ran.
    """
    ca, cb = paired(res, a, b)
    ref = res.metrics["reference"]["cost_eur"][: len(ca)]
    return ((ca - ref) - (cb - ref)) / np.abs(cb - ref) * 100.0


def soc_quantiles(station: Station, res: AssessmentResult, strategy: str, quantiles=QUANTILES) -> np.ndarray:
    """Quantiles over the scenarios of the state of charge (% of capacity) at each of the T+1 times,
    shape (len(quantiles), T+1), replayed from the recorded controls."""
    ub, mode = res.controls[strategy]
    tr = dynamics.simulate(station, ub, mode, res.braking_kwh[: len(ub)])
    return np.quantile(tr.soc_kwh / station.battery.capacity_kwh * 100, quantiles, axis=0)


def scenario_trajectories(station: Station, res: AssessmentResult, index: int, strategies) -> dict[str, dynamics.Trajectory]:
    """The reference and ``strategies`` (those that ran) on assessment scenario ``index``, replayed."""
    out = {}
    for s in [s for s in ("reference", *strategies) if s in res.strategies]:
        ub, mode = res.controls[s]
        w = res.braking_kwh[index] if s != "reference" else np.zeros_like(res.braking_kwh[index])
        out[s] = dynamics.simulate(station, ub[index], mode[index], w)
    return out


def most_different_scenario(res: AssessmentResult, a: str, b: str) -> int:
    """The scenario on which ``a`` and ``b`` choose different ventilation modes at the most steps.

    Ties go to the first such scenario; on scenarios only one of them ran, nothing is compared.
    """
    (_, mode_a), (_, mode_b) = res.controls[a], res.controls[b]
    n = min(len(mode_a), len(mode_b))
    if n == 0:
        raise ValueError(f"no scenario that both {a} and {b} ran")
    return int(np.argmax((np.asarray(mode_a[:n]) != np.asarray(mode_b[:n])).sum(axis=1)))


def win_matrix(win_rows: list[dict], metric: str = "cost_eur") -> tuple[list[str], np.ndarray]:
    """The pairwise win counts of :func:`ems_core.report.win_counts` as a matrix: entry (i, j) is the
    share of scenarios on which strategy i costs strictly less than j (NaN on the diagonal)."""
    rows = [r for r in win_rows if r["metric"] == metric]
    names = list(dict.fromkeys(n for r in rows for n in (r["a"], r["b"])))
    m = np.full((len(names), len(names)), np.nan)
    for r in rows:
        i, j = names.index(r["a"]), names.index(r["b"])
        m[i, j] = r["a_wins"] / r["scenarios"]
        m[j, i] = r["b_wins"] / r["scenarios"]
    return names, m

