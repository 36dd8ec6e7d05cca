"""Figures of notebook 02: braking scenarios (paper §V-A), the log-AR(1) (§V-B1), μ_of by k-means (§V-C).

Plotting only: the numbers come from :mod:`ems_core.scenarios`, :mod:`ems_core.laws` and the
study :mod:`ems_core.studies.braking`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import seaborn as sns
from scipy import stats

from ems_core.laws import DiscreteLaw, LogAR1
from ems_core.plots._style import BLUE, DARK_BLUE, ORANGE, RED, hour_axis, hours_end, save
from ems_core.scenarios import ScenarioSet
from ems_core.studies.braking import (discrete_quantiles, empirical_conditional_mean, log_autocorrelation,
                                     residuals_standardized, zero_probability)

SET_COLORS = {"optimization": BLUE, "assessment": ORANGE}
#: the quantile levels of the μ_of figure: symmetric pairs around the median
KMEANS_LEVELS = (0.05, 0.25, 0.5, 0.75, 0.95)


def plot_braking_calibration(calibration: dict, ax=None):
    """The braking generator's calibration: SDPO's savings at each trial, in order, against the paper's.

    ``calibration``: the station's ``calibration["braking"]`` record.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.6))
    trials = calibration["trials"]
    ax.plot([t["energy_mean_kwh"] for t in trials], [t["money_mean_eur"] for t in trials], "o-", ms=4,
            label="trials, in order")
    target = calibration["targets"]
    ax.plot(target["energy_mean_kwh"], target["money_mean_eur"], "r*", ms=12, label="paper, SDPO")
    ax.set_xlabel("SDPO energy savings (kWh/day)")
    ax.set_ylabel("SDPO money savings (€/day)")
    ax.legend()
    return ax


def plot_scenario_sample(opt: ScenarioSet, ass: ScenarioSet, dt_h: float, n_show: int = 3, axes=None):
    """The paper's "Braking energy scenarios" figure: a few scenarios of each sealed set over the day.

    Braking power (kW) = energy per step / Δ; thin lines are single scenarios, the thick
    line the set's mean. Returns the Figure.
    """
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, sharey=True)
    h = hours_end(opt.braking_kwh.shape[1], dt_h)
    for ax, s in zip(axes, (opt, ass)):
        for i in range(min(n_show, s.n)):
            ax.plot(h, s.braking_kwh[i, 1:] / dt_h, lw=0.5, alpha=0.7, color=SET_COLORS[s.role])
        ax.plot(h, s.braking_kwh[:, 1:].mean(axis=0) / dt_h, lw=2, color="black", label="mean of the set")
        ax.set_title(f"The {s.role} set: {min(n_show, s.n)} of its {s.n:,} simulated days, and its mean")
        ax.set_ylabel("braking power (kW)")
        ax.legend(loc="upper left", fontsize=8)
    hour_axis(axes[-1])
    return axes[0].figure


def plot_daily_energy(opt: ScenarioSet, ass: ScenarioSet, ax=None):
    """Distribution of the daily braking energy Σ_{t=1}^{T} W_t in both sets: densities and their KDEs."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    daily = {s.role: s.daily_kwh() for s in (opt, ass)}
    labels = {role: f"{role}: {d.mean():,.0f} ± {d.std(ddof=1):,.0f} kWh" for role, d in daily.items()}
    data = {"daily braking energy (kWh)": np.concatenate(list(daily.values())),
            "set": np.concatenate([np.full(d.size, labels[role], dtype=object) for role, d in daily.items()])}
    bins = np.histogram_bin_edges(data["daily braking energy (kWh)"], bins="auto")  # shared by both sets
    sns.histplot(data, x="daily braking energy (kWh)", hue="set", stat="density", common_norm=False,
                 bins=bins, kde=True, alpha=0.4, ax=ax,
                 palette={labels[r]: SET_COLORS[r] for r in daily})
    ax.get_legend().set_title(None)
    return ax


def plot_zero_rule(law: LogAR1, dt_h: float, ax=None):
    """The on/off chain of the zero rule over the day."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 3))
    h = hours_end(law.p_on.size, dt_h)
    ax.plot(h, law.p_on_after_on[1:], lw=1, label="P(W_t > 0 | W_{t-1} > 0)")
    ax.plot(h, law.p_on_after_off[1:], lw=1, label="P(W_t > 0 | W_{t-1} = 0)")
    ax.plot(h, law.p_on[1:], "k--", lw=1, label="P(W_t > 0)")
    ax.set_ylabel("probability")
    hour_axis(ax)
    ax.legend(fontsize=8, loc="lower center")
    return ax


def plot_ar1_diagnostics(opt: ScenarioSet, uncentred: LogAR1, centred: LogAR1, max_lag: int = 10, axes=None,
                         receptivity_ar: float | None = None):
    """Left: autocorrelation of log W against a^k of both fits. Right: QQ plot of the centred residuals.

    With ``receptivity_ar`` (the generator's latent AR coefficient), also the decay
    ``ρ₁·ar^(k-1)`` that a latent AR(1) plus independent noise implies. Returns the Figure.
    """
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 4))
    acf = log_autocorrelation(opt, max_lag)
    ax = axes[0]
    ax.plot(acf["lag"], acf["raw"], "o", color="grey", label="log W about 0 (uncentred)")
    ax.plot(acf["lag"], acf["centred"], "s", color=BLUE, label="log W minus its step mean (centred)")
    for law, color in ((uncentred, "grey"), (centred, BLUE)):
        ax.plot(acf["lag"], law.a ** acf["lag"], "-", color=color,
                label=f"a^k, {'centred' if law.centred else 'uncentred'} a = {law.a:.3f}")
    if receptivity_ar is not None:
        ax.plot(acf["lag"], acf["centred"][0] * receptivity_ar ** (acf["lag"] - 1), ":", color=BLUE,
                label=f"ρ₁·{receptivity_ar:g}^(k-1): latent receptivity AR + noise")
    ax.set_xlabel("lag k (steps of Δ)")
    ax.set_ylabel("autocorrelation, positive pairs")
    ax.set_ylim(-0.05, 1.02)
    ax.legend(fontsize=8)
    ax.set_title("memory of log W")
    ax = axes[1]
    z = residuals_standardized(centred)
    (osm, osr), (slope, intercept, r) = stats.probplot(z, dist="norm")
    step = max(1, osm.size // 4000)  # a few thousand points draw the same curve
    ax.plot(osm[::step], osr[::step], ".", ms=2, color=BLUE)
    ax.plot(osm, slope * osm + intercept, "k-", lw=1, label=f"normal fit, r = {r:.3f}")
    ax.set_xlabel("normal quantiles")
    ax.set_ylabel("standardized residual")
    ax.set_title(f"residuals of the centred fit ({z.size:,} samples)")
    ax.legend(fontsize=8)
    return ax.figure


def plot_conditional_means(held_out: ScenarioSet, uncentred: LogAR1, centred: LogAR1, t: int, dt_h: float, ax=None):
    """μ_on at one step: E[W_t | W_{t-1} = w] of both fits against binned means of held-out scenarios."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    emp = empirical_conditional_mean(held_out, t)
    ax.errorbar(emp["w_prev"], emp["mean"], yerr=2 * emp["se"], fmt="o", color="black", ms=4,
                label=f"held-out scenarios ({held_out.n:,}), ± 2 SE")
    w = np.linspace(0.0, emp["w_prev"].max() * 1.1, 200)
    for law, color in ((uncentred, "grey"), (centred, BLUE)):
        ax.plot(w[1:], law.conditional(t, w[1:]).mean(), color=color,
                label=f"{'centred' if law.centred else 'uncentred'}, a = {law.a:.3f}")
        ax.plot([0.0], law.conditional(t, 0.0).mean(), "x", color=color, ms=8)
    ax.set_xlabel("w_{t-1} (kWh)")
    ax.set_ylabel("E[W_t | W_{t-1} = w] (kWh)")
    ax.set_title(f"μ_on at t = {t} ({t * dt_h:.2f} h); crosses: after a zero step", fontsize=10)
    ax.legend(fontsize=8)
    return ax


def plot_kmeans_atoms(mu: DiscreteLaw, dt_h: float, axes=None):
    """μ_of over the day: the quantile bands and the mean of each step's law (top), and its probability of
    no braking (bottom). Returns the Figure."""
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    a0, a1 = axes
    T1, K = mu.atoms_kwh.shape
    h = hours_end(T1, dt_h)
    q = discrete_quantiles(mu.atoms_kwh[1:], mu.probs[1:], KMEANS_LEVELS)
    for k in range(len(KMEANS_LEVELS) // 2):
        lo, hi = KMEANS_LEVELS[k], KMEANS_LEVELS[-1 - k]
        a0.fill_between(h, q[k], q[-1 - k], step="pre", color=BLUE, alpha=0.2 + 0.2 * k, lw=0,
                        label=f"{lo:.0%}-{hi:.0%} of the law")
    a0.step(h, q[len(KMEANS_LEVELS) // 2], where="pre", color=DARK_BLUE, lw=1, label="median")
    a0.step(h, mu.mean()[1:], where="pre", color=RED, lw=1, label="mean (equal to the sample mean)")
    a0.set_ylabel("braking (kWh per step)")
    a0.set_title(f"μ_of, the k-means law of the braking: {K} atoms a step")
    a0.legend(loc="upper left", ncol=2)
    a1.step(h, zero_probability(mu.atoms_kwh[1:], mu.probs[1:]), where="pre", color=DARK_BLUE, lw=1)
    a1.set_ylim(-0.05, 1.05)
    a1.set_ylabel("P(no braking)")
    for ax in axes:
        ax.grid(alpha=0.3)
    hour_axis(a1)
    return a0.figure


def plot_forecast_comparison(cmp: dict, dt_h: float, axes=None):
    """Mean against median forecast on held-out optimization scenarios: RMSE and MAE per lead. Returns the Figure."""
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 3.5))
    lead = np.arange(1, cmp["horizon"] + 1) * dt_h * 60
    for k, style in (("mean", "-"), ("median", "--"), ("profile", ":")):
        if k not in cmp:
            continue
        name = "per-step mean profile (a = 0)" if k == "profile" else k
        axes[0].plot(lead, np.sqrt(cmp[k]["mse_by_lead"]), style,
                     label=f"{name}: horizon-total bias {cmp[k]['total_bias_kwh']:+.1f} kWh")
        axes[1].plot(lead, cmp[k]["mae_by_lead"], style, label=name)
    axes[0].set_ylabel("RMSE (kWh per step)")
    axes[1].set_ylabel("MAE (kWh per step)")
    for ax in axes:
        ax.set_xlabel("lead (min)")
        ax.legend(fontsize=8)
    axes[0].set_title(f"root mean squared error (lower: {cmp['better_on_mse']})", fontsize=10)
    axes[1].set_title("mean absolute error", fontsize=10)
    return axes[0].figure


# -- the files notebook 02 writes ------------------------------------------------------------


def save_braking_calibration(calibration: dict, out_dir: str | Path) -> Path:
    """``braking_calibration.png``."""
    return save(plot_braking_calibration(calibration).figure, out_dir, "braking_calibration")


def save_scenario_sample(opt: ScenarioSet, ass: ScenarioSet, dt_h: float, out_dir: str | Path) -> Path:
    """``braking_scenarios.png``."""
    return save(plot_scenario_sample(opt, ass, dt_h), out_dir, "braking_scenarios")


def save_daily_energy(opt: ScenarioSet, ass: ScenarioSet, out_dir: str | Path) -> Path:
    """``braking_daily_energy.png``."""
    return save(plot_daily_energy(opt, ass).figure, out_dir, "braking_daily_energy")


def save_zero_rule(law: LogAR1, dt_h: float, out_dir: str | Path) -> Path:
    """``braking_zero_rule.png``."""
    return save(plot_zero_rule(law, dt_h).figure, out_dir, "braking_zero_rule")


def save_ar1_diagnostics(opt: ScenarioSet, uncentred: LogAR1, centred: LogAR1, out_dir: str | Path, *,
                         receptivity_ar: float | None = None) -> Path:
    """``braking_ar1_diagnostics.png``."""
    fig = plot_ar1_diagnostics(opt, uncentred, centred, receptivity_ar=receptivity_ar)
    return save(fig, out_dir, "braking_ar1_diagnostics")


def save_conditional_means(held_out: ScenarioSet, uncentred: LogAR1, centred: LogAR1, t: int, dt_h: float,
                           out_dir: str | Path) -> Path:
    """``braking_conditional_mean.png``."""
    return save(plot_conditional_means(held_out, uncentred, centred, t, dt_h).figure, out_dir, "braking_conditional_mean")


def save_kmeans_atoms(mu: DiscreteLaw, dt_h: float, out_dir: str | Path) -> Path:
    """``braking_kmeans_law.png``."""
    return save(plot_kmeans_atoms(mu, dt_h), out_dir, "braking_kmeans_law")


def save_forecast_comparison(cmp: dict, dt_h: float, out_dir: str | Path) -> Path:
    """``braking_forecast_mean_vs_median.png``."""
    return save(plot_forecast_comparison(cmp, dt_h), out_dir, "braking_forecast_mean_vs_median")
