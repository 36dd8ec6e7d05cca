"""Figures of the station model (notebook 01, paper §II and §V-A)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

from ems_core import dynamics
from ems_core.plots._style import BLUE, RED, hour_axis, hours_end, hours_grid, save
from ems_core.station import Station


def plot_network_schematic(ax=None):
    """The paper's Figure 1: the flows at the station's electrical node."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6.5, 4.5))
    boxes = {
        "station\n(demand)": (0.0, 0.5),
        "trains\n(braking)": (0.5, 1.0),
        "battery": (1.0, 0.5),
        "ventilation": (0.0, 0.0),
        "national grid": (1.0, 0.0),
    }
    node = (0.5, 0.5)
    for label, (x, y) in boxes.items():
        ax.add_patch(FancyBboxPatch((x - 0.15, y - 0.08), 0.30, 0.16, boxstyle="round,pad=0.02", fc="#eef5fb", ec=BLUE, lw=1.5))
        ax.text(x, y, label, ha="center", va="center", fontsize=10)
    ax.add_patch(plt.Circle(node, 0.035, fc="white", ec="black", lw=1.5))

    def arrow(a, b, label, both=False, offset=(0.0, 0.0)):
        style = "<|-|>" if both else "-|>"
        ax.add_patch(FancyArrowPatch(a, b, arrowstyle=style, mutation_scale=16, lw=1.6, color="black", shrinkA=4, shrinkB=4))
        mx, my = (a[0] + b[0]) / 2 + offset[0], (a[1] + b[1]) / 2 + offset[1]
        ax.text(mx, my, label, fontsize=13, fontweight="bold", ha="center", va="center")

    arrow((0.465, 0.5), (0.13, 0.5), "$D$", offset=(0, 0.05))
    arrow((0.5, 0.92), (0.5, 0.535), "$B$", offset=(0.05, 0))
    arrow((0.535, 0.5), (0.87, 0.5), "$U^b$", both=True, offset=(0, 0.05))
    arrow((0.475, 0.475), (0.1, 0.08), "$U^v$", offset=(-0.03, 0.06))
    arrow((0.9, 0.08), (0.525, 0.475), "$U^r$", offset=(0.04, 0.06))
    ax.set_xlim(-0.2, 1.2)
    ax.set_ylim(-0.15, 1.15)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title("Electrical network: $D + U^v + U^b = B + U^r$")
    return ax


def plot_daily_inputs(station: Station, axes=None):
    """Trains per hour, demand, price and outdoor PM10 over the day (a 2 × 2 grid of Axes); returns the Figure."""
    inp = station.inputs
    h = hours_end(station.n_steps + 1, station.dt_h)
    if axes is None:
        _, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    axes = np.asarray(axes)
    series = [
        (inp.trains_per_h, "trains per hour $n_t$ (h$^{-1}$)"),
        (inp.demand_kw, "station demand $d_t$ (kW)"),
        (inp.price_eur_per_kwh, "electricity price $p_t$ (€/kWh)"),
        (inp.outdoor_pm10_ugm3, "outdoor PM10 $c^o_t$ (µg/m³)"),
    ]
    for ax, (y, label) in zip(axes.flat, series):
        ax.step(h, y[1:], where="pre", color=BLUE)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes.flat:
        hour_axis(ax, label=ax in axes[-1])
    fig = axes.flat[0].figure
    fig.suptitle(f"Deterministic daily inputs of the {station.name}")
    fig.tight_layout()
    return fig


def plot_reference_day(station: Station, ax=None):
    """PM10 of the reference case (high airflow all day, no battery) against the outdoor PM10."""
    tr = dynamics.reference_case(station)
    h = hours_grid(station.n_steps + 1, station.dt_h)
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 3.6))
    airflow = station.ventilation.airflows_m3s[1]  # mode 1, the high airflow of the reference case
    ax.plot(h, tr.pm10_ugm3, label=f"station PM10 $c_t$ (ventilation {airflow:g} m³/s)", color=RED)
    ax.plot(h[1:], station.inputs.outdoor_pm10_ugm3[1:], label="outdoor $c^o_t$", color="grey", ls="--")
    ax.axhline(float(tr.mean_pm10_ugm3), color=RED, ls=":", lw=1, label=f"daily mean {float(tr.mean_pm10_ugm3):.1f} µg/m³")
    ax.set_ylabel("PM10 (µg/m³)")
    hour_axis(ax)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=9)
    ax.set_title("Reference case: no battery, no braking recovered, high airflow all day")
    ax.figure.tight_layout()
    return ax


def save_network_schematic(out_dir: str | Path) -> Path:
    """``network_schematic.png``."""
    return save(plot_network_schematic().figure, out_dir, "network_schematic")


def save_daily_inputs(station: Station, out_dir: str | Path) -> Path:
    """``daily_inputs.png``."""
    return save(plot_daily_inputs(station), out_dir, "daily_inputs")


def save_reference_day(station: Station, out_dir: str | Path) -> Path:
    """``reference_day_pm10.png``."""
    return save(plot_reference_day(station).figure, out_dir, "reference_day_pm10")
