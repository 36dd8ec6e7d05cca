"""Figures of notebook 04 (one MPC day); each takes the objects of :mod:`ems_core.mpc.oneday`."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ems_core import paths

_COLORS = {"reference": "0.6", "greedy": "tab:orange", "mpc": "tab:blue", "perfect_foresight": "tab:green"}


def _hours(n):
    return np.arange(n) * 24.0 / (n - 1 if n > 1 else 1)


def forecast_vs_realized(day, *, window_h=(6.0, 10.0), n_fans=6, save=True):
    """Realized braking against the MPC's forecasts: the first forecast value at every re-planning
    step over the day (top) and a few full horizon forecasts in a morning window (bottom)."""
    w = day.braking_kwh
    T = w.size - 1
    dt_h = 24.0 / T
    t_real = np.arange(1, T + 1) * dt_h
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(10, 6), constrained_layout=True)
    a0.plot(t_real, w[1:], color="0.5", lw=0.7, label="realized $w_{t+1}$")
    ts = sorted(day.mpc.forecasts)
    a0.plot([(t + 1) * dt_h for t in ts], [day.mpc.forecasts[t][0] for t in ts], ".", color="tab:blue", ms=3,
            label=r"forecast $\tilde w_{t+1}$ at re-planning steps")
    a0.set(xlabel="hour", ylabel="braking (kWh / step)", title=f"Braking, {day.scenario}, AR(1) {day.mpc.statistic}")
    a0.legend(loc="upper right", fontsize=8)
    lo, hi = (int(x / dt_h) for x in window_h)
    a1.plot(t_real[lo:hi], w[1 + lo : 1 + hi], color="0.5", lw=1.0, label="realized")
    in_win = [t for t in ts if lo <= t < hi]
    for t in in_win[:: max(1, len(in_win) // n_fans)]:
        f = day.mpc.forecasts[t]
        a1.plot((t + 1 + np.arange(f.size)) * dt_h, f, lw=1.2)
    a1.set(xlabel="hour", ylabel="kWh / step", title=f"Horizon forecasts (h = {day.mpc.horizon_steps} steps)")
    a1.legend(loc="upper right", fontsize=8)
    if save:
        fig.savefig(paths.figures_dir(day.profile) / "mpc_forecast_vs_realized.png", dpi=120)
    return fig


def decisions(day, *, save=True):
    """SoC, ventilation mode and PM10 of MPC and perfect foresight (and greedy) on the same day."""
    fig, axs = plt.subplots(4, 1, figsize=(10, 9), sharex=True, constrained_layout=True)
    names = ("greedy", "mpc", "perfect_foresight")
    for name in names:
        tr = day.trajectories[name]
        T = tr.battery_kw.size
        t = np.arange(T + 1) * 24.0 / T
        axs[0].plot(t, tr.soc_kwh, color=_COLORS[name], lw=1, label=name)
        axs[1].step(t[:-1], tr.battery_kw, where="post", color=_COLORS[name], lw=0.6, alpha=0.8)
        axs[2].step(t[:-1], tr.mode + 0.04 * names.index(name), where="post", color=_COLORS[name], lw=1)
        axs[3].plot(t, tr.pm10_ugm3, color=_COLORS[name], lw=1)
    ref = day.trajectories["reference"]
    axs[3].plot(np.arange(ref.pm10_ugm3.size) * 24.0 / (ref.pm10_ugm3.size - 1), ref.pm10_ugm3, color="0.6", lw=1,
                ls="--", label="reference")
    axs[0].set(ylabel="SoC (kWh)", title=f"Decisions on {day.scenario}")
    axs[0].legend(fontsize=8, ncol=3)
    axs[1].set(ylabel="$u^b$ (kW)")
    axs[2].set(ylabel="ventilation", yticks=[0, 1], yticklabels=["low", "high"])
    axs[3].set(ylabel="PM10 (µg/m³)", xlabel="hour")
    axs[3].legend(fontsize=8)
    if save:
        fig.savefig(paths.figures_dir(day.profile) / "mpc_decisions.png", dpi=120)
    return fig


def solver_timings(rows, profile: str, *, save=True):
    """Per-solve time distribution of the same MPC day with each solver (log scale)."""
    fig, ax = plt.subplots(figsize=(8, 3.5), constrained_layout=True)
    bins = np.logspace(0, 4, 50)
    for r in rows:
        ax.hist(r["solve_times_ms"], bins=bins, histtype="step", lw=1.5,
                label=f"{r['solver']}: median {r['solve_median_ms']:.1f} ms, day {r['day_wall_s']:.1f} s")
    ax.set(xscale="log", xlabel="time a solve (ms, build + solve)", ylabel="solves",
           title=f"One MPC day, {rows[0]['solves']} solves each")
    ax.axvline(10, color="k", ls=":", lw=1)
    ax.legend(fontsize=8)
    if save:
        fig.savefig(paths.figures_dir(profile) / "mpc_solver_timings.png", dpi=120)
    return fig
