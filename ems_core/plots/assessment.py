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
from ems_core.plots._style import (BLUE, DARK_BLUE, RED, hour_axis, hours_grid, integer_ticks, save, strategy_color,
                                    strategy_name)
from ems_core.station import Station
from ems_core.studies.assessment import (QUANTILES, most_different_scenario, savings_gap_pct, scenario_trajectories,
                                         soc_quantiles, win_matrix)


def plot_pm10_price_sweep(choice: dict, ax=None):
    """The λ sweep: SDPO's daily money cost against its mean PM10 at each λ, the PM10 target dotted.

    ``choice``: the ``pm10_price_choice.json`` record (:class:`ems_core.tuning.LambdaChoice`).
    Values of λ whose points coincide (within a hundredth of each axis) share one label.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.6))
    sweep = sorted(choice["sweep"], key=lambda r: r["pm10_price"])
    x, y = np.array([r["mean_pm10_ugm3"] for r in sweep]), np.array([r["money_eur"] for r in sweep])
    ax.plot(x, y, "o-", color=strategy_color("sdpo"), label=strategy_name("sdpo"))
    cell = np.round(np.column_stack([(x - x.min()) / max(np.ptp(x), 1e-300), (y - y.min()) / max(np.ptp(y), 1e-300)])
                    * 100)
    groups: dict[tuple, list[int]] = {}
    for i, key in enumerate(map(tuple, cell)):
        groups.setdefault(key, []).append(i)
    for idx in groups.values():
        lams = [f"{sweep[i]['pm10_price']:g}" for i in idx]
        ax.annotate("λ = " + (lams[0] if len(lams) == 1 else f"{lams[0]}–{lams[-1]}"), (x[idx[0]], y[idx[0]]),
                    fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.axvline(choice["target_mean_pm10_ugm3"], color=RED, ls=":", label="PM10 target")
    ax.set_xlabel("mean PM10 (µg/m³)")
    ax.set_ylabel("daily money cost (€)")
    ax.set_title("SDPO at each PM10 price λ (€·m³/µg per step)")
    ax.margins(0.12)
    ax.legend()
    return ax


def plot_gap_histogram(res: AssessmentResult, a: str = "sdpa", b: str = "mpc", ax=None):
    """The paper's Figure 5, relative savings gap (S_a − S_b) / |S_b|: its distribution and a KDE."""
    gap = savings_gap_pct(res, a, b)
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.6))
    sns.histplot(gap, bins=min(60, max(10, len(gap) // 20)), color=BLUE, alpha=0.85, kde=len(gap) > 1, ax=ax)
    ax.axvline(0.0, color="red", ls=":", lw=2)
    na, nb = strategy_name(a), strategy_name(b)
    ax.set_xlabel(f"relative savings gap {na} − {nb} (% of {nb}'s savings; below 0: {na} saves more)")
    ax.set_ylabel("scenarios")
    integer_ticks(ax.yaxis)
    ax.set_title(f"{(gap < 0).sum():,} of {len(gap):,} scenarios left of zero: {na} saves more")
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
        ax.set_title(f"{strategy_name(s)}: state of charge over {len(res.controls[s][0]):,} scenarios")
        hour_axis(ax)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("SoC (% of capacity)")
    axes[0][0].legend(loc="upper left")
    fig.tight_layout()
    return fig


def plot_one_scenario(station: Station, res: AssessmentResult, index: int | None = None, strategies=("sdpa", "mpc")):
    """The paper's Figures 7-8 on one scenario: each strategy's airflow (a strip each), its PM10, and its PM10
    minus the reference's. Returns the Figure.

    ``index`` None: the scenario on which the two first ``strategies`` choose different airflows at the most
    steps (:func:`ems_core.studies.assessment.most_different_scenario`).
    """
    if index is None:
        index = most_different_scenario(res, *strategies[:2])
    trs = scenario_trajectories(station, res, index, strategies)
    h = hours_grid(station.n_steps + 1, station.dt_h)
    airflow = np.asarray(station.ventilation.airflows_m3s)
    fig, axes = plt.subplots(len(trs) + 2, 1, figsize=(9, 1.0 * len(trs) + 5.5), sharex=True,
                             gridspec_kw={"height_ratios": [0.6] * len(trs) + [2.2, 1.6]})
    ref = trs["reference"]
    for ax, (s, tr) in zip(axes, trs.items()):
        kw = dict(color=strategy_color(s), label=strategy_name(s))
        ax.fill_between(h[1:], airflow[0], airflow[tr.mode], step="pre", alpha=0.35, lw=0, color=kw["color"])
        ax.step(h[1:], airflow[tr.mode], where="pre", lw=1.0, color=kw["color"])
        ax.set_yticks(airflow)
        ax.set_ylim(airflow.min() - 0.1 * np.ptp(airflow), airflow.max() + 0.15 * np.ptp(airflow))
        ax.set_ylabel(f"{kw['label']}\n(m³/s)", rotation=0, ha="right", va="center", fontsize=8)
        axes[-2].plot(h, tr.pm10_ugm3, lw=1.2, ls="--" if s == "reference" else "-", zorder=3 if s == "reference" else 2,
                      **{**kw, "label": f"{kw['label']} (daily mean {tr.mean_pm10_ugm3:.1f} µg/m³)"})
        axes[-1].plot(h, tr.pm10_ugm3 - ref.pm10_ugm3, lw=1.2, **kw)
    title = f"Assessment scenario {index}: airflow, PM10, and PM10 against the reference's"
    if len(strategies) >= 2 and all(s in trs for s in strategies[:2]):
        a, b = (trs[s].mode for s in strategies[:2])
        title += (f"\n{strategy_name(strategies[0])} and {strategy_name(strategies[1])} choose different airflows "
                  f"at {int((a != b).sum())} of its {a.size} steps")
    axes[0].set_title(title)
    axes[-2].set_ylabel("PM10 (µg/m³)")
    axes[-2].legend(fontsize=8)
    axes[-1].set_ylabel("PM10 − the\nreference's (µg/m³)")
    for ax in axes:
        ax.grid(alpha=0.3)
    hour_axis(axes[-1])
    fig.tight_layout()
    return fig


def plot_win_matrix(win_rows: list[dict], metric: str = "cost_eur", ax=None):
    """Pairwise win counts as a heat map: the share of scenarios on which the row's strategy costs
    strictly less than the column's (``metric``: ``"cost_eur"`` money, ``"objective"`` the criterion)."""
    names, m = win_matrix(win_rows, metric)
    names = [strategy_name(n) for n in names]
    if ax is None:
        _, ax = plt.subplots(figsize=(1.2 * len(names) + 2.5, 0.9 * len(names) + 1.5))
    sns.heatmap(m, annot=True, fmt=".0%", vmin=0.0, vmax=1.0, cmap="RdBu_r", center=0.5, square=True,
                xticklabels=names, yticklabels=names, cbar_kws={"label": "share of scenarios the row wins"}, ax=ax)
    ax.tick_params(axis="y", labelrotation=0)
    what = "money cost" if metric == "cost_eur" else "criterion (money + λ·PM10)"
    ax.set(xlabel="… against this strategy", ylabel="this strategy …",
           title=f"Share of scenarios on which the row's strategy\nhas the lower daily {what} than the column's")
    ax.figure.tight_layout()
    return ax


# -- the files notebook 05 writes ------------------------------------------------------------


def save_pm10_price_sweep(choice: dict, out_dir: str | Path) -> Path:
    """``pm10_price_sweep.png``."""
    return save(plot_pm10_price_sweep(choice).figure, out_dir, "pm10_price_sweep")


def save_gap_histogram(res: AssessmentResult, out_dir: str | Path, a: str = "sdpa", b: str = "mpc") -> Path:
    """``gap_<a>_<b>.png``."""
    return save(plot_gap_histogram(res, a, b).figure, out_dir, f"gap_{a}_{b}")


def save_soc_fan(station: Station, res: AssessmentResult, out_dir: str | Path, strategies=("sdpa", "mpc")) -> Path:
    """``soc_fan_chart.png``."""
    return save(plot_soc_fan(station, res, strategies), out_dir, "soc_fan_chart")


def save_one_scenario(station: Station, res: AssessmentResult, out_dir: str | Path, index: int | None = None,
                      strategies=("sdpa", "mpc")) -> Path:
    """``ventilation_pm10_one_scenario.png``."""
    return save(plot_one_scenario(station, res, index, strategies), out_dir, "ventilation_pm10_one_scenario")


def save_win_matrix(win_rows: list[dict], out_dir: str | Path, metric: str = "cost_eur") -> Path:
    """``win_matrix_<metric>.png``."""
    return save(plot_win_matrix(win_rows, metric).figure, out_dir, f"win_matrix_{metric}")
