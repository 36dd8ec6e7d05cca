"""Figures of notebook 06 (beyond the paper): sizing, the Pareto front over λ, the
value-of-information ladder, robustness to the braking law, measured PM10.

Every ``plot_*`` function draws from the JSON content a study wrote
(:mod:`ems_core.studies`), never from a recomputation, and returns its Figure; every
``save_*`` function draws and writes ``out_dir/<name>.png``.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ems_core.plots._style import COST_VS_REFERENCE, hour_axis, save, strategy_color, strategy_name


_save = save  # the shared PNG writer (plots/_style.py)


def _grid(rows: list[dict], value: str):
    caps = sorted({r["capacity_kwh"] for r in rows})
    pows = sorted({r["power_kw"] for r in rows})
    z = np.full((len(caps), len(pows)), np.nan)
    for r in rows:
        v = r[value]
        z[caps.index(r["capacity_kwh"]), pows.index(r["power_kw"])] = np.nan if v is None else v
    return caps, pows, z


def plot_sizing(data: dict, axes=None):
    """Heat maps of the storage's daily saving and of the NPV over capacity × power, the best
    size and the station's own marked (``data``: the content of ``sizing.json``)."""
    import seaborn as sns

    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    grid_rows = [r for r in data["rows"] if r["capacity_kwh"] in data["grid"]["capacities_kwh"]
                 and r["power_kw"] in data["grid"]["powers_kw"]]
    panels = (("storage_daily_saving_eur", "daily cost with the storage − without (€)", -1.0, ".2f", "viridis_r"),
              ("npv_eur", "net present value (k€)", 1e-3, ".1f", "RdYlGn"))
    for ax, (key, title, scale, fmt, cmap) in zip(np.ravel(axes), panels):
        caps, pows, z = _grid(grid_rows, key)
        kw = {"center": 0.0} if key == "npv_eur" and np.nanmin(z) < 0 < np.nanmax(z) else {}
        sns.heatmap(z * scale, ax=ax, annot=True, fmt=fmt, cmap=cmap, cbar_kws={"label": title},
                    xticklabels=[f"{p:g}" for p in pows], yticklabels=[f"{c:g}" for c in caps], **kw)
        ax.invert_yaxis()
        ax.set_xlabel("power bound (kW)")
        ax.set_ylabel("capacity (kWh)")
        for cell, style in ((data["best"], dict(ec="black", lw=2.5)), (data["default"], dict(ec="white", lw=2, ls="--"))):
            if cell["capacity_kwh"] in caps and cell["power_kw"] in pows:
                ax.add_patch(plt.Rectangle((pows.index(cell["power_kw"]), caps.index(cell["capacity_kwh"])), 1, 1,
                                           fill=False, **style))
        ax.set_title(title)
    fig = np.ravel(axes)[0].figure
    fig.suptitle(f"SDPO per battery size on {data['n_scenarios']} scenarios (solid: best NPV, dashed: the station's own)",
                 fontsize=10)
    fig.tight_layout()
    return fig


def save_sizing(data: dict, out_dir: str | Path) -> Path:
    """``sizing_heatmap.png``."""
    return _save(plot_sizing(data), out_dir, "sizing_heatmap")


def plot_pareto(data: dict, ax=None):
    """Mean money cost against mean PM10 for each λ and strategy (``pareto_front.json``), the chosen λ ringed."""
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4.5))
    chosen = []
    for s in data["strategies"]:
        rows = sorted((r for r in data["rows"] if r["strategy"] == s), key=lambda r: r["pm10_price"])
        x = np.array([r["mean_pm10_ugm3"] for r in rows])
        y = np.array([r["money_eur"] for r in rows])
        eff = np.array([r["efficient"] for r in rows])
        ax.plot(x, y, "-", color=strategy_color(s), alpha=0.5)
        ax.scatter(x[eff], y[eff], color=strategy_color(s), label=f"{strategy_name(s)} (efficient)", zorder=3)
        ax.scatter(x[~eff], y[~eff], facecolor="none", edgecolor=strategy_color(s),
                   label=f"{strategy_name(s)} (dominated)", zorder=3)
        for r in (r for r in rows if r["chosen"]):
            chosen.append((r["mean_pm10_ugm3"], r["money_eur"], f"{strategy_name(s)} {r['pm10_price']:g}"))
    if chosen:
        ax.scatter([c[0] for c in chosen], [c[1] for c in chosen], s=220, facecolor="none", edgecolor="black", lw=1.5,
                   zorder=4, label="chosen λ: " + ", ".join(c[2] for c in chosen))
    ref = data["reference"]
    ax.axvline(ref["mean_pm10_ugm3"], color=strategy_color("reference"), ls=":",
               label=f"reference case: {ref['mean_pm10_ugm3']:.1f} µg/m³, {ref['money_eur']:.0f} €")
    ax.margins(0.08)
    ax.set_xlabel("mean PM10 (µg/m³)")
    ax.set_ylabel("mean daily money cost (€)")
    ax.set_title(f"Money against PM10 over λ ({data['n_scenarios']} scenarios)")
    ax.legend(fontsize=8)
    return ax.figure


def save_pareto(data: dict, out_dir: str | Path) -> Path:
    """``pareto_front.png``."""
    return _save(plot_pareto(data), out_dir, "pareto_front")


def plot_ladder(data: dict, ax=None):
    """Each rung's daily cost against the reference's with its paired 95 % interval, and what each step
    changes (``voi_ladder.json``); the sign of Table I's savings, below 0 cheaper."""
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 4.8))
    rows = data["rows"]
    x = np.arange(len(rows))
    mean = -np.array([r["daily_saving_eur"] for r in rows])
    err = np.array([[r["saving_ci95_high_eur"] - r["daily_saving_eur"] for r in rows],
                    [r["daily_saving_eur"] - r["saving_ci95_low_eur"] for r in rows]])
    ax.bar(x, mean, yerr=err, capsize=4, color=[strategy_color(r["strategy"], "0.5") for r in rows])
    for i, r in enumerate(rows[1:], 1):
        ax.annotate(f"{-r['step_gain_eur']:+.2f} €\n[{-r['step_ci95_high_eur']:+.2f}, {-r['step_ci95_low_eur']:+.2f}]",
                    (i, mean[i]), xytext=(0, -6), textcoords="offset points", ha="center", va="top", fontsize=7)
    ax.set_xticks(x, [strategy_name(r["strategy"]) + "\n" + textwrap.fill(f"({r['knows']})", 18)
                      for r in rows], fontsize=7)
    ax.xaxis.tick_top()
    ax.set_ylabel(COST_VS_REFERENCE)
    ax.set_ylim(min(mean.min() * 1.2, -1.0), 0)
    ax.set_title(f"What knowing more is worth ({data['n_scenarios']:,} scenarios; under each bar: "
                 "what its step changes)")
    return ax.figure


def save_ladder(data: dict, out_dir: str | Path) -> Path:
    """``voi_ladder.png``."""
    return _save(plot_ladder(data), out_dir, "voi_ladder")


def plot_robustness(data: dict, ax=None):
    """The cost of designing on the wrong braking law, per strategy and assessment law (``robustness.json``)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(7.5, 4.2))
    laws = list(dict.fromkeys(r["assessed_on"] for r in data["rows"]))
    strategies = data["strategies"]
    width = 0.8 / len(laws)
    for k, law in enumerate(laws):
        rows = [next(r for r in data["rows"] if r["strategy"] == s and r["assessed_on"] == law) for s in strategies]
        mean = np.array([r["misspecification_cost_eur"] for r in rows])
        err = np.array([[r["misspecification_cost_eur"] - r["ci95_low_eur"] for r in rows],
                        [r["ci95_high_eur"] - r["misspecification_cost_eur"] for r in rows]])
        ax.bar(np.arange(len(strategies)) + (k - (len(laws) - 1) / 2) * width, mean, width, yerr=err, capsize=3,
               label=f"assessed on the {law} law, designed on the {rows[0]['designed_on']}")
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(np.arange(len(strategies)), [strategy_name(s) for s in strategies])
    ax.set_ylabel("extra daily cost of the wrong law (€)")
    ax.set_title(f"Designed on one braking law, assessed on the other ({data['n_scenarios']} scenarios)")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    return ax.figure


def save_robustness(data: dict, out_dir: str | Path) -> Path:
    """``robustness.png``."""
    return _save(plot_robustness(data), out_dir, "robustness")


def plot_pm10_profiles(data: dict, ax=None):
    """Measured weekday hourly PM10 (mean, median, quartiles) against the model's reference day
    and the fitted alternative (``pm10_real_data.json``)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 4.5))
    rows = data["rows"]
    h = np.array([r["hour"] for r in rows]) + 0.5
    ax.fill_between(h, [r["q25_ugm3"] for r in rows], [r["q75_ugm3"] for r in rows], color="tab:orange", alpha=0.2,
                    step="mid", label="measured, quartiles")
    ax.plot(h, [r["mean_ugm3"] for r in rows], "o-", color="tab:orange", label="measured, mean")
    ax.plot(h, [r["median_ugm3"] for r in rows], "--", color="tab:orange", label="measured, median")
    ax.plot(h, [r["model_ugm3"] for r in rows], "s-", color="tab:blue", label="model, reference day")
    ax.plot(h, [r["fitted_ugm3"] for r in rows], ":", color="tab:green", lw=2, label="model fitted to the measurements")
    for night in data["model_vs_measured_mean"]["night_hours"]:
        ax.axvspan(night, night + 1, color="0.9", zorder=0)
    hour_axis(ax)
    ax.set_xlabel(ax.get_xlabel() + "; grey: no train in the model")
    ax.set_ylabel("PM10 (µg/m³)")
    ax.set_title("Châtelet, weekdays 2013-2016, against the model")
    ax.legend(fontsize=8)
    return ax.figure


def save_pm10_profiles(data: dict, out_dir: str | Path) -> Path:
    """``pm10_real_data.png``."""
    return _save(plot_pm10_profiles(data), out_dir, "pm10_real_data")
