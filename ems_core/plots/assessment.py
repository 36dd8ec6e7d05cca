"""Figures of notebook 05 (paper §V-E, Figures 5-8): the λ sweep, the savings gap, the state of charge
over the day, one scenario's ventilation and PM10, and the pairwise win counts.

The numbers come from :mod:`ems_core.report` and :mod:`ems_core.studies.assessment`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import seaborn as sns

from ems_core.assess import AssessmentResult
from ems_core.plots._style import BLUE, DARK_BLUE, hours_grid, save
from ems_core.report import LABELS
from ems_core.station import Station
from ems_core.studies.assessment import QUANTILES, savings_gap_pct, scenario_trajectories, soc_quantiles, win_matrix


def plot_pm10_price_sweep(choice: dict, ax=None):
    """The λ sweep: SDPO's daily money cost against its mean PM10 at each λ, the PM10 target dotted.

    ``choice``: the ``pm10_price_choice.json`` record (:class:`ems_core.tuning.LambdaChoice`).
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.6))
    sweep = choice["sweep"]
    ax.plot([r["mean_pm10_ugm3"] for r in sweep], [r["money_eur"] for r in sweep], "o-")
    for r in sweep:
        ax.annotate(f"λ={r['pm10_price']:g}", (r["mean_pm10_ugm3"], r["money_eur"]), fontsize=7, xytext=(3, 3),
                    textcoords="offset points")
    ax.axvline(choice["target_mean_pm10_ugm3"], color="red", ls=":", label="target")
    ax.set_xlabel("mean PM10 (µg/m³)")
    ax.set_ylabel("daily money cost (€)")
    ax.legend()
    return ax


def plot_gap_histogram(res: AssessmentResult, a: str = "sdpa", b: str = "mpc", ax=None):
    """The paper's Figure 5, relative savings gap (S_a − S_b) / |S_b|: its distribution and a KDE."""
    gap = savings_gap_pct(res, a, b)
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.6))
    sns.histplot(gap, bins=min(60, max(10, len(gap) // 20)), color=BLUE, alpha=0.85, kde=len(gap) > 1, ax=ax)
    ax.axvline(0.0, color="red", ls=":", lw=2)
    ax.set_xlabel(f"relative savings gap {LABELS[a]} − {LABELS[b]} (% of {LABELS[b]}'s savings)")
    ax.set_ylabel("scenarios")
    ax.set_title(f"{(gap < 0).sum():,} of {len(gap):,} scenarios left of zero: {LABELS[a]} saves more")
    ax.figure.tight_layout()
    return ax


def plot_soc_fan(station: Station, res: AssessmentResult, strategies=("sdpa", "mpc")):
    """The paper's Figure 6: quantile bands of the state of charge over the day, one panel a strategy. Returns the Figure."""
    strategies = [s for s in strategies if s in res.strategies]
    fig, axes = plt.subplots(1, len(strategies), figsize=(5.5 * len(strategies), 3.6), sharey=True, squeeze=False)
    h = hours_grid(station.n_steps + 1, station.dt_h)
    for ax, s in zip(axes[0], strategies):
        q = soc_quantiles(station, res, s)
        for k in range(len(QUANTILES) // 2):
            ax.fill_between(h, q[k], q[-1 - k], color=BLUE, alpha=0.18 + 0.12 * k, lw=0,
                            label=f"{QUANTILES[k]:.0%}-{QUANTILES[-1 - k]:.0%}")
        ax.plot(h, q[len(QUANTILES) // 2], color=DARK_BLUE, lw=1.2, label="median")
        ax.set_title(f"{LABELS[s]}: state of charge over {len(res.controls[s][0]):,} scenarios")
        ax.set_xlabel("hour of day")
        ax.set_xticks(range(0, 25, 4))
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("SoC (% of capacity)")
    axes[0][0].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return fig


def plot_one_scenario(station: Station, res: AssessmentResult, index: int = 0, strategies=("sdpa", "mpc")):
    """The paper's Figures 7-8: ventilation airflow and PM10 over one scenario, against the reference. Returns the Figure."""
    h = hours_grid(station.n_steps + 1, station.dt_h)
    airflow = np.asarray(station.ventilation.airflows_m3s)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for s, tr in scenario_trajectories(station, res, index, strategies).items():
        a1.step(h[1:], airflow[tr.mode], where="pre", label=LABELS[s], lw=1.2)
        a2.plot(h, tr.pm10_ugm3, label=f"{LABELS[s]} (mean {tr.mean_pm10_ugm3:.1f})", lw=1.2)
    a1.set_ylabel("airflow (m³/s)")
    a1.set_yticks(airflow)
    a1.legend(fontsize=8, ncol=3)
    a2.set_ylabel("PM10 (µg/m³)")
    a2.set_xlabel("hour of day")
    a2.set_xticks(range(0, 25, 2))
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    a1.set_title(f"Assessment scenario {index}: ventilation and air quality")
    fig.tight_layout()
    return fig


def plot_win_matrix(win_rows: list[dict], metric: str = "cost_eur", ax=None):
    """Pairwise win counts as a heat map: the share of scenarios on which the row's strategy costs
    strictly less than the column's (``metric``: ``"cost_eur"`` money, ``"objective"`` the criterion)."""
    names, m = win_matrix(win_rows, metric)
    if ax is None:
        _, ax = plt.subplots(figsize=(1.2 * len(names) + 2.5, 0.9 * len(names) + 1.5))
    sns.heatmap(m, annot=True, fmt=".0%", vmin=0.0, vmax=1.0, cmap="RdBu_r", center=0.5, square=True,
                xticklabels=names, yticklabels=names, cbar_kws={"label": "share of scenarios"}, ax=ax)
    what = "money" if metric == "cost_eur" else "criterion (money + λ·PM10)"
    ax.set(xlabel="costs more: column", ylabel="costs less: row", title=f"Pairwise wins on the daily {what}")
    ax.figure.tight_layout()
    return ax


# -- the files notebook 05 writes ------------------------------------------------------------


def save_pm10_price_sweep(choice: dict, out_dir: str | Path) -> Path:
    """``pm10_price_sweep.png``."""
    return save(plot_pm10_price_sweep(choice).figure, out_dir, "pm10_price_sweep", dpi=150)


def save_gap_histogram(res: AssessmentResult, out_dir: str | Path, a: str = "sdpa", b: str = "mpc") -> Path:
    """``gap_<a>_<b>.png``."""
    return save(plot_gap_histogram(res, a, b).figure, out_dir, f"gap_{a}_{b}", dpi=150)


def save_soc_fan(station: Station, res: AssessmentResult, out_dir: str | Path, strategies=("sdpa", "mpc")) -> Path:
    """``soc_fan_chart.png``."""
    return save(plot_soc_fan(station, res, strategies), out_dir, "soc_fan_chart", dpi=150)


def save_one_scenario(station: Station, res: AssessmentResult, out_dir: str | Path, index: int = 0,
                      strategies=("sdpa", "mpc")) -> Path:
    """``ventilation_pm10_one_scenario.png``."""
    return save(plot_one_scenario(station, res, index, strategies), out_dir, "ventilation_pm10_one_scenario", dpi=150)


def save_win_matrix(win_rows: list[dict], out_dir: str | Path, metric: str = "cost_eur") -> Path:
    """``win_matrix_<metric>.png``."""
    return save(plot_win_matrix(win_rows, metric).figure, out_dir, f"win_matrix_{metric}", dpi=150)
