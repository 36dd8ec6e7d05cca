"""Figures of notebook 03: value-function slices and policy maps (paper §IV-B, §V-C).

The policy maps are drawn with ``imshow`` on the grids' physical extent (SoC in % of capacity,
PM10 in µg/m³), not with seaborn's ``heatmap``, whose axes are cell indices.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ems_core.plots._style import save
from ems_core.sdp import SdpResult, policy_at
from ems_core.studies.sdp_study import step_of_hour

HOURS = (3.0, 8.0, 18.0)  # night, morning peak, evening


def _soc_pct(soc_kwh, station):
    """A state of charge in % of the station's capacity, as every figure shows it."""
    return np.asarray(soc_kwh) / station.battery.capacity_kwh * 100.0


def _w_index(result: SdpResult, w_kwh: float | None) -> int:
    """Index on the w grid nearest ``w_kwh`` (SDPO has no w axis: 0)."""
    return 0 if result.kind == "sdpo" else int(np.argmin(np.abs(result.grids.w_kwh - (w_kwh or 0.0))))


def plot_value_slices(result: SdpResult, station, hours=HOURS, w_kwh: float | None = None):
    """V_t − min V_t over SoC (lines: PM10 values) and over PM10 (lines: SoC values) at a few hours.

    The level of V_t falls through the day (less day left to pay for); its shape is what a
    decision reads, so each panel shows V_t minus its minimum over the grid, with the
    minimum in the title. Returns the Figure.
    """
    g = result.grids
    fig, axes = plt.subplots(2, len(hours), figsize=(4 * len(hours), 6.5), squeeze=False)
    l = _w_index(result, w_kwh)
    soc_pct = _soc_pct(g.soc_kwh, station)
    for k, h in enumerate(hours):
        t = step_of_hour(station, h)
        V = result.values[t, l] - result.values[t, l].min()
        for j in np.linspace(0, g.pm10_ugm3.size - 1, 4).astype(int):
            axes[0, k].plot(soc_pct, V[j], label=f"c = {g.pm10_ugm3[j]:.0f} µg/m³")
        for i in np.linspace(0, g.soc_kwh.size - 1, 4).astype(int):
            axes[1, k].plot(g.pm10_ugm3, V[:, i], label=f"s = {soc_pct[i]:.0f} %")
        axes[0, k].set_title(f"{result.kind.upper()} at {h:g} h: min $V_t$ = {result.values[t, l].min():.1f} €"
                             + ("" if result.kind == "sdpo" else f", w = {g.w_kwh[l]:.2f} kWh"), fontsize=9)
        axes[0, k].set_xlabel("SoC (% of capacity)")
        axes[1, k].set_xlabel("PM10 (µg/m³)")
    axes[0, 0].set_ylabel("$V_t - \\min V_t$ (€)")
    axes[1, 0].set_ylabel("$V_t - \\min V_t$ (€)")
    axes[0, -1].legend(fontsize=8)
    axes[1, -1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_policy_maps(result: SdpResult, station, law, hours=HOURS, w_values_kwh=(None,)):
    """u^b (kW) and ventilation mode over (s, c) at a few hours; for SDPA one pair of rows per w value.

    Returns the Figure.
    """
    g = result.grids
    rows = [_w_index(result, w) for w in w_values_kwh]
    fig, axes = plt.subplots(2 * len(rows), len(hours), figsize=(4 * len(hours), 3.3 * 2 * len(rows)), squeeze=False)
    soc_pct = _soc_pct(g.soc_kwh, station)
    ext = [soc_pct[0], soc_pct[-1], g.pm10_ugm3[0], g.pm10_ugm3[-1]]
    for k, h in enumerate(hours):
        t = step_of_hour(station, h)
        ub, mode = policy_at(result, station, law, t)
        for r, l in enumerate(rows):
            wtxt = "" if result.kind == "sdpo" else f", w = {g.w_kwh[l]:.2f} kWh"
            a1, a2 = axes[2 * r, k], axes[2 * r + 1, k]
            im = a1.imshow(ub[l], origin="lower", aspect="auto", extent=ext, cmap="coolwarm",
                           vmin=g.ub_kw[0], vmax=g.ub_kw[-1])
            a1.set_title(f"$u^b$ (kW) at {h:g} h{wtxt}", fontsize=9)
            im2 = a2.imshow(mode[l], origin="lower", aspect="auto", extent=ext, cmap="Greys", vmin=0, vmax=1)
            a2.set_title(f"ventilation (0 low, 1 high) at {h:g} h{wtxt}", fontsize=9)
            for a in (a1, a2):
                a.set_xlabel("SoC (% of capacity)")
                a.set_ylabel("PM10 (µg/m³)")
            if k == len(hours) - 1:
                fig.colorbar(im, ax=a1)
                fig.colorbar(im2, ax=a2, ticks=[0, 1])
    fig.suptitle(f"{result.kind.upper()} policy on the offline grids")
    fig.tight_layout()
    return fig


def plot_value_in_w(result: SdpResult, station, hours=HOURS):
    """SDPA: V_t(s, c_0, w) − V_t(s, c_0, 0) over the last braking w, for a few SoC values. Returns the Figure."""
    g = result.grids
    fig, axes = plt.subplots(1, len(hours), figsize=(4 * len(hours), 3.2), squeeze=False)
    c0 = station.air.initial_pm10_ugm3
    for k, h in enumerate(hours):
        t = step_of_hour(station, h)
        ax = axes[0, k]
        for s in np.linspace(g.soc_kwh[0], g.soc_kwh[-1], 4):
            v = result.value_at(t, np.full(g.w_kwh.size, s), np.full(g.w_kwh.size, c0), g.w_kwh)
            ax.plot(g.w_kwh, v - v[0], marker=".", label=f"s = {_soc_pct(s, station):.0f} %")
        ax.set_title(f"SDPA at {h:g} h, c = {c0:.0f} µg/m³", fontsize=9)
        ax.set_xlabel("last braking w (kWh)")
    axes[0, 0].set_ylabel("$V_t(s, c, w) - V_t(s, c, 0)$ (€)")
    axes[0, -1].legend(fontsize=8)
    fig.tight_layout()
    return fig


# -- the files notebook 03 writes ------------------------------------------------------------


def save_value_slices(result: SdpResult, station, out_dir: str | Path) -> Path:
    """``<kind>_value_slices.png``."""
    return save(plot_value_slices(result, station), out_dir, f"{result.kind}_value_slices")


def save_value_in_w(result: SdpResult, station, out_dir: str | Path) -> Path:
    """``sdpa_value_in_w.png``."""
    return save(plot_value_in_w(result, station), out_dir, f"{result.kind}_value_in_w")


def save_policy_maps(result: SdpResult, station, law, out_dir: str | Path, *, w_values_kwh=(None,)) -> Path:
    """``<kind>_policy_maps.png``."""
    return save(plot_policy_maps(result, station, law, w_values_kwh=w_values_kwh), out_dir, f"{result.kind}_policy_maps")
