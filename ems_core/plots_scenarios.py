"""Figures of notebook 02 (paper §V-A braking scenarios, §V-B1 log-AR(1), §V-C k-means μ_of).

Plotting only: every number comes from :mod:`ems_core.scenarios` and
:mod:`ems_core.laws`. Each function draws on given axes (or new ones) and
returns them; the notebook saves the figures.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from scipy import stats

from ems_core.laws import DiscreteLaw, LogAR1
from ems_core.scenarios import ScenarioSet

OPT_COLOR = "#068ed3"  # optimization set
ASS_COLOR = "#d35306"  # assessment set (sealed)


def _hours(n_cols: int, dt_h: float) -> np.ndarray:
    """End of each interval (h): entry k covers [(k-1)Δ, kΔ), drawn at kΔ (k ≥ 1)."""
    return np.arange(1, n_cols) * dt_h


def scenario_sample(opt: ScenarioSet, ass: ScenarioSet, dt_h: float, n_show: int = 3, axes=None):
    """The paper's "Braking energy scenarios" figure: a few scenarios of each sealed set over the day.

    Braking power (kW) = energy per step / Δ; thin lines are single scenarios,
    the thick line the set's mean.
    """
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, sharey=True)
    h = _hours(opt.braking_kwh.shape[1], dt_h)
    for ax, s, color in zip(axes, (opt, ass), (OPT_COLOR, ASS_COLOR)):
        for i in range(min(n_show, s.n)):
            ax.plot(h, s.braking_kwh[i, 1:] / dt_h, lw=0.5, alpha=0.7, color=color)
        ax.plot(h, s.braking_kwh[:, 1:].mean(axis=0) / dt_h, lw=2, color="black", label="mean of the set")
        ax.set_title(f"{s.role} set: {s.n:,} scenarios (seed {s.seed_entropy}, spawn key {list(s.spawn_key)}); {min(n_show, s.n)} shown",
                     fontsize=10)
        ax.set_ylabel("braking power (kW)")
        ax.legend(loc="upper left", fontsize=8)
    axes[-1].set_xlabel("time of day (h)")
    axes[-1].set_xticks(range(0, 25, 3))
    return axes


def daily_energy(opt: ScenarioSet, ass: ScenarioSet, ax=None):
    """Distribution of the daily braking energy Σ_{t=1}^{T} W_t in both sets."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    d_opt, d_ass = opt.daily_kwh(), ass.daily_kwh()
    bins = np.linspace(min(d_opt.min(), d_ass.min()), max(d_opt.max(), d_ass.max()), 50)
    for d, s, color in ((d_opt, opt, OPT_COLOR), (d_ass, ass, ASS_COLOR)):
        ax.hist(d, bins=bins, density=True, alpha=0.5, color=color,
                label=f"{s.role}: {d.mean():,.0f} ± {d.std(ddof=1):,.0f} kWh")
    ax.set_xlabel("daily braking energy (kWh)")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    return ax


def log_autocorrelation(opt: ScenarioSet, max_lag: int = 10) -> dict[str, np.ndarray]:
    """Autocorrelation of log W over pairs of positive values, at lags 1..max_lag.

    ``raw``: of log W as it is (what the uncentred fit sees); ``centred``: of
    log W minus its per-step mean over positive values (what the centred fit sees).
    """
    W = opt.braking_kwh
    pos = W > 0
    logw = np.where(pos, np.log(np.where(pos, W, 1.0)), 0.0)
    cnt = pos.sum(axis=0)
    m = np.where(cnt > 0, logw.sum(axis=0) / np.maximum(cnt, 1), 0.0)
    out = {"lag": np.arange(1, max_lag + 1), "raw": np.empty(max_lag), "centred": np.empty(max_lag)}
    for k in range(1, max_lag + 1):
        both = pos[:, :-k] & pos[:, k:]
        x, y = logw[:, :-k][both], logw[:, k:][both]
        out["raw"][k - 1] = (x @ y) / np.sqrt((x @ x) * (y @ y))  # uncentred: about the origin
        tt = np.nonzero(both)[1]
        xc, yc = x - m[:-k][tt], y - m[k:][tt]
        out["centred"][k - 1] = (xc @ yc) / np.sqrt((xc @ xc) * (yc @ yc))
    return out


def ar1_diagnostics(opt: ScenarioSet, uncentred: LogAR1, centred: LogAR1, max_lag: int = 10, axes=None,
                    receptivity_ar: float | None = None):
    """Left: autocorrelation of log W against a^k of both fits. Right: QQ plot of the residuals.

    With ``receptivity_ar`` (the generator's latent AR coefficient), also the
    decay ``ρ₁·ar^(k-1)`` that a latent AR(1) plus independent noise implies.
    """
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 4))
    acf = log_autocorrelation(opt, max_lag)
    ax = axes[0]
    ax.plot(acf["lag"], acf["raw"], "o", color="grey", label="log W about 0 (uncentred)")
    ax.plot(acf["lag"], acf["centred"], "s", color=OPT_COLOR, label="log W minus its step mean (centred)")
    for law, color in ((uncentred, "grey"), (centred, OPT_COLOR)):
        ax.plot(acf["lag"], law.a ** acf["lag"], "-", color=color, label=f"a^k, {'centred' if law.centred else 'uncentred'} a = {law.a:.3f}")
    if receptivity_ar is not None:
        ax.plot(acf["lag"], acf["centred"][0] * receptivity_ar ** (acf["lag"] - 1), ":", color=OPT_COLOR,
                label=f"ρ₁·{receptivity_ar:g}^(k-1): latent receptivity AR + noise")
    ax.set_xlabel("lag k (steps of Δ)")
    ax.set_ylabel("autocorrelation, positive pairs")
    ax.set_ylim(-0.05, 1.02)
    ax.legend(fontsize=8)
    ax.set_title("memory of log W")
    ax = axes[1]
    z = residuals_standardized(centred)
    (osm, osr), (slope, intercept, r) = stats.probplot(z, dist="norm")
    step = max(1, osm.size // 4000)
    ax.plot(osm[::step], osr[::step], ".", ms=2, color=OPT_COLOR)
    ax.plot(osm, slope * osm + intercept, "k-", lw=1, label=f"normal fit, r = {r:.3f}")
    ax.set_xlabel("normal quantiles")
    ax.set_ylabel("standardized residual")
    ax.set_title(f"residuals of the centred fit ({z.size:,} samples)")
    ax.legend(fontsize=8)
    return axes


def residuals_standardized(law: LogAR1) -> np.ndarray:
    """Residuals z_t minus their step's mean, pooled over steps with memory, divided by their std."""
    parts = []
    for t in range(1, law.n_steps + 1):
        z = law.residuals(t)
        if z.size >= 2 and not law.residual_fallback[t]:
            parts.append(z - z.mean())
    z = np.concatenate(parts)
    return z / z.std()


def zero_rule(law: LogAR1, dt_h: float, ax=None):
    """The on/off chain of the zero rule over the day."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 3))
    h = _hours(law.p_on.size, dt_h)
    ax.plot(h, law.p_on_after_on[1:], lw=1, label="P(W_t > 0 | W_{t-1} > 0)")
    ax.plot(h, law.p_on_after_off[1:], lw=1, label="P(W_t > 0 | W_{t-1} = 0)")
    ax.plot(h, law.p_on[1:], "k--", lw=1, label="P(W_t > 0)")
    ax.set_xlabel("time of day (h)")
    ax.set_ylabel("probability")
    ax.set_xticks(range(0, 25, 3))
    ax.legend(fontsize=8, loc="lower center")
    return ax


def empirical_conditional_mean(opt: ScenarioSet, t: int, n_bins: int = 8) -> dict[str, np.ndarray]:
    """Mean of W_t over scenarios binned by W_{t-1} (zero, then quantile bins of the positive values)."""
    prev, cur = opt.braking_kwh[:, t - 1], opt.braking_kwh[:, t]
    pos = prev > 0
    edges = np.quantile(prev[pos], np.linspace(0, 1, n_bins + 1))
    idx = np.clip(np.searchsorted(edges, prev[pos], side="left") - 1, 0, n_bins - 1)
    centre = np.array([prev[pos][idx == b].mean() for b in range(n_bins)])
    mean = np.array([cur[pos][idx == b].mean() for b in range(n_bins)])
    se = np.array([cur[pos][idx == b].std(ddof=1) / np.sqrt((idx == b).sum()) for b in range(n_bins)])
    return {"w_prev": np.concatenate([[0.0], centre]), "mean": np.concatenate([[cur[~pos].mean()], mean]),
            "se": np.concatenate([[cur[~pos].std(ddof=1) / np.sqrt((~pos).sum())], se])}


def conditional_means(held_out: ScenarioSet, uncentred: LogAR1, centred: LogAR1, t: int, dt_h: float, ax=None):
    """μ_on at one step: E[W_t | W_{t-1} = w] of both fits against binned means of held-out scenarios."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    emp = empirical_conditional_mean(held_out, t)
    ax.errorbar(emp["w_prev"], emp["mean"], yerr=2 * emp["se"], fmt="o", color="black", ms=4,
                label=f"held-out scenarios ({held_out.n:,}), ± 2 SE")
    w = np.linspace(0.0, emp["w_prev"].max() * 1.1, 200)
    for law, color in ((uncentred, "grey"), (centred, OPT_COLOR)):
        ax.plot(w[1:], law.conditional(t, w[1:]).mean(), color=color, label=f"{'centred' if law.centred else 'uncentred'}, a = {law.a:.3f}")
        ax.plot([0.0], law.conditional(t, 0.0).mean(), "x", color=color, ms=8)
    ax.set_xlabel("w_{t-1} (kWh)")
    ax.set_ylabel("E[W_t | W_{t-1} = w] (kWh)")
    ax.set_title(f"μ_on at t = {t} ({t * dt_h:.2f} h); crosses: after a zero step", fontsize=10)
    ax.legend(fontsize=8)
    return ax


def kmeans_atoms(mu: DiscreteLaw, dt_h: float, ax=None):
    """μ_of over the day: each step's atoms (kWh), coloured by their probability."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 4))
    T1, K = mu.atoms_kwh.shape
    h = np.repeat(_hours(T1, dt_h)[:, None], K, axis=1)
    a, p = mu.atoms_kwh[1:], mu.probs[1:]
    used = p > 0
    service = (a > 0).any(axis=1)[:, None] & used
    vmax = float(p[service].max()) if service.any() else 1.0
    sc = ax.scatter(h[used], a[used], c=np.minimum(p[used], vmax), s=2 + 30 * np.minimum(p[used], vmax) / vmax,
                    cmap="viridis", vmin=0, vmax=vmax)
    ax.plot(h[:, 0], mu.mean()[1:], "r-", lw=1, label="mean (equal to the sample mean)")
    plt.colorbar(sc, ax=ax, label="probability (capped at the largest of service steps)")
    ax.set_xlabel("time of day (h)")
    ax.set_ylabel("atom (kWh per step)")
    ax.set_xticks(range(0, 25, 3))
    ax.set_title(f"μ_of: k-means with K = {K} atoms per step")
    ax.legend(fontsize=8, loc="upper left")
    return ax


def forecast_comparison(cmp: dict, dt_h: float, axes=None):
    """Mean against median forecast on held-out optimization scenarios: RMSE and MAE per lead."""
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 3.5))
    lead = np.arange(1, cmp["horizon"] + 1) * dt_h * 60
    for k, style in (("mean", "-"), ("median", "--"), ("profile", ":")):
        if k not in cmp:
            continue
        name = "per-step mean profile (a = 0)" if k == "profile" else k
        axes[0].plot(lead, np.sqrt(cmp[k]["mse_by_lead"]), style, label=f"{name}: horizon-total bias {cmp[k]['total_bias_kwh']:+.1f} kWh")
        axes[1].plot(lead, cmp[k]["mae_by_lead"], style, label=name)
    axes[0].set_ylabel("RMSE (kWh per step)")
    axes[1].set_ylabel("MAE (kWh per step)")
    for ax in axes:
        ax.set_xlabel("lead (min)")
        ax.legend(fontsize=8)
    axes[0].set_title(f"root mean squared error (lower: {cmp['better_on_mse']})", fontsize=10)
    axes[1].set_title("mean absolute error", fontsize=10)
    return axes
