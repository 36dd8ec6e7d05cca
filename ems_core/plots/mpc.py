"""Figures of notebook 04 (one MPC day); each takes the objects of :mod:`ems_core.studies.mpc_day`."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import seaborn as sns

from ems_core.plots._style import HOUR_LABEL, hour_axis, hours_grid, integer_ticks, save, strategy_color, strategy_name

#: the MPC's per-solve time target (ms)
SOLVE_TARGET_MS = 10.0


def plot_forecast_vs_realized(day, *, window_h=(6.0, 10.0), n_fans: int = 6, axes=None):
    """Realized braking against the MPC's forecasts: the first forecast value at every re-planning
    step over the day (top) and a few whole horizon forecasts in a morning window (bottom).
    Returns the Figure."""
    w = day.braking_kwh
    T = w.size - 1
    dt_h = 24.0 / T
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(10, 6), constrained_layout=True)
    a0, a1 = axes
    t_real = np.arange(1, T + 1) * dt_h
    a0.plot(t_real, w[1:], color="0.5", lw=0.7, label="realized $w_{t+1}$")
    ts = sorted(day.mpc.forecasts)
    a0.plot([(t + 1) * dt_h for t in ts], [day.mpc.forecasts[t][0] for t in ts], ".", color=strategy_color("mpc"), ms=3,
            label=r"forecast $\tilde w_{t+1}$ at re-planning steps")
    a0.set(ylabel="braking (kWh per step)", title=f"Braking, {day.scenario}, AR(1) {day.mpc.statistic}")
    hour_axis(a0)
    a0.legend(loc="upper right", fontsize=8)
    lo, hi = (int(x / dt_h) for x in window_h)
    a1.plot(t_real[lo:hi], w[1 + lo : 1 + hi], color="0.5", lw=1.0, label="realized")
    in_win = [t for t in ts if lo <= t < hi]
    for t in in_win[:: max(1, len(in_win) // n_fans)]:
        f = day.mpc.forecasts[t]
        a1.plot((t + 1 + np.arange(f.size)) * dt_h, f, lw=1.2)
    a1.set(xlabel=HOUR_LABEL, ylabel="braking (kWh per step)",
           title=f"Horizon forecasts (h = {day.mpc.horizon_steps} steps)")
    a1.legend(loc="upper right", fontsize=8)
    return a0.figure


def plot_decisions(day, axes=None):
    """SoC, battery power, ventilation mode and PM10 of greedy, MPC and perfect foresight on the same day
    (and the reference's PM10). Returns the Figure."""
    if axes is None:
        _, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True, constrained_layout=True)
    names = ("greedy", "mpc", "perfect_foresight")
    capacity_kwh = day.mpc.station.battery.capacity_kwh
    for name in names:
        tr, kw = day.trajectories[name], dict(color=strategy_color(name), label=strategy_name(name))
        T = tr.battery_kw.size
        t = hours_grid(T + 1, 24.0 / T)
        axes[0].plot(t, tr.soc_kwh / capacity_kwh * 100, lw=1, **kw)
        axes[1].step(t[:-1], tr.battery_kw, where="post", lw=0.6, alpha=0.8, **kw)
        axes[2].step(t[:-1], tr.mode + 0.04 * names.index(name), where="post", lw=1, **kw)
        axes[3].plot(t, tr.pm10_ugm3, lw=1, color=kw["color"])
    ref = day.trajectories["reference"]
    n = ref.pm10_ugm3.size
    axes[3].plot(hours_grid(n, 24.0 / (n - 1)), ref.pm10_ugm3, color=strategy_color("reference"), lw=1, ls="--",
                 label=strategy_name("reference"))
    axes[0].set(ylabel="SoC (% of capacity)", title=f"Decisions on {day.scenario}")
    axes[0].legend(ncol=3)
    axes[1].set(ylabel="battery power $u^b$ (kW)")
    axes[2].set(ylabel="ventilation", yticks=[0, 1], yticklabels=["low", "high"])
    axes[3].set(ylabel="PM10 (µg/m³)")
    axes[3].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
    hour_axis(axes[3])
    return axes[0].figure


def plot_solver_timings(rows, ax=None):
    """Per-solve time distribution of the same MPC day with each solver (log scale), the target dotted."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 3.5), constrained_layout=True)
    labels = {r["solver"]: f"{r['solver']}: median {r['solve_median_ms']:.1f} ms, day {r['day_wall_s']:.1f} s" for r in rows}
    data = {"time a solve (ms, build + solve)": np.concatenate([r["solve_times_ms"] for r in rows]),
            "solver": np.concatenate([np.full(len(r["solve_times_ms"]), labels[r["solver"]], dtype=object) for r in rows])}
    sns.histplot(data, x="time a solve (ms, build + solve)", hue="solver", log_scale=True, element="step", fill=False,
                 bins=50, ax=ax)
    ax.get_legend().set_title(None)
    ax.set(ylabel="solves", title=f"One MPC day, {rows[0]['solves']} solves each")
    integer_ticks(ax.yaxis)
    ax.axvline(SOLVE_TARGET_MS, color="k", ls=":", lw=1)
    return ax


# -- the files notebook 04 writes ------------------------------------------------------------


def save_forecast_vs_realized(day, out_dir: str | Path) -> Path:
    """``mpc_forecast_vs_realized.png``."""
    return save(plot_forecast_vs_realized(day), out_dir, "mpc_forecast_vs_realized")


def save_decisions(day, out_dir: str | Path) -> Path:
    """``mpc_decisions.png``."""
    return save(plot_decisions(day), out_dir, "mpc_decisions")


def save_solver_timings(rows, out_dir: str | Path) -> Path:
    """``mpc_solver_timings.png``."""
    return save(plot_solver_timings(rows).figure, out_dir, "mpc_solver_timings")
