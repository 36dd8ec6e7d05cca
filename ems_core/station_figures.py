"""Figures and tables of the station model (notebook 01, paper §II and §V-A)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

from ems_core import dynamics, outputs
from ems_core.calibration import ACCEPTED_TOLERANCE, ReferenceTargets, reference_figures
from ems_core.station import Station

PAPER_EULER_ERROR_PCT = (0.06, 0.09)  # paper §II-D: mean ± std relative error of Euler


def network_schematic(ax=None):
    """The paper's Figure 1: flows at the station's electrical node."""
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
        ax.add_patch(FancyBboxPatch((x - 0.15, y - 0.08), 0.30, 0.16, boxstyle="round,pad=0.02", fc="#eef5fb", ec="#068ed3", lw=1.5))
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


def daily_inputs_figure(station: Station):
    inp = station.inputs
    h = np.arange(1, station.n_steps + 1) * station.dt_h  # end of each interval
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    series = [
        (inp.trains_per_h, "trains per hour $n_t$ (h$^{-1}$)"),
        (inp.demand_kw, "station demand $d_t$ (kW)"),
        (inp.price_eur_per_kwh, "electricity price $p_t$ (€/kWh)"),
        (inp.outdoor_pm10_ugm3, "outdoor PM10 $c^o_t$ (µg/m³)"),
    ]
    for ax, (y, label) in zip(axes.flat, series):
        ax.step(h, y[1:], where="pre", color="#068ed3")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("hour of day")
        ax.set_xticks(range(0, 25, 4))
    fig.suptitle(f"Deterministic daily inputs of the {station.name}")
    fig.tight_layout()
    return fig


def reference_day_figure(station: Station):
    tr = dynamics.reference_case(station)
    h = np.arange(station.n_steps + 1) * station.dt_h
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.plot(h, tr.pm10_ugm3, label="station PM10 $c_t$ (ventilation 60 m³/s)", color="#c0392b")
    ax.plot(h[1:], station.inputs.outdoor_pm10_ugm3[1:], label="outdoor $c^o_t$", color="grey", ls="--")
    ax.axhline(float(tr.mean_pm10_ugm3), color="#c0392b", ls=":", lw=1, label=f"daily mean {float(tr.mean_pm10_ugm3):.1f} µg/m³")
    ax.set_xlabel("hour of day")
    ax.set_ylabel("PM10 (µg/m³)")
    ax.set_xticks(range(0, 25, 2))
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=9)
    ax.set_title("Reference case: no battery, no braking recovered, high airflow all day")
    fig.tight_layout()
    return fig


def reference_case_rows(station: Station) -> list[dict]:
    fig = reference_figures(station)
    paper, tol = ReferenceTargets(), ACCEPTED_TOLERANCE
    names = {
        "mean_pm10_ugm3": "daily mean PM10 (µg/m³)",
        "max_pm10_ugm3": "daily max PM10 (µg/m³)",
        "energy_kwh": "station consumption (kWh)",
        "cost_eur": "its cost (€)",
    }
    return [
        {
            "figure": names[k],
            "paper": getattr(paper, k),
            "ours": round(v, 3),
            "tolerance": getattr(tol, k),
            "within": abs(v - getattr(paper, k)) <= getattr(tol, k),
        }
        for k, v in asdict(fig).items()
    ]


def write_reference_case(station: Station, out_dir: Path, profile: str) -> dict:
    """Write reference_case.json (keys as the issue fixes), .csv/.md and euler_error.json."""
    fig = reference_figures(station)
    err = dynamics.euler_error(station)
    data = asdict(fig)
    data["euler_vs_adaptive"] = {
        "mean_relative_error_pct": err.mean_relative_error_pct,
        "std_relative_error_pct": err.std_relative_error_pct,
        "max_relative_error_pct": err.max_relative_error_pct,
        "method": f"scipy solve_ivp {err.method}, rtol=atol=1e-10, restarted at each step",
        "paper_mean_pct": PAPER_EULER_ERROR_PCT[0],
        "paper_std_pct": PAPER_EULER_ERROR_PCT[1],
    }
    data["calibration"] = dict(station.calibration)
    outputs.write_json(out_dir / "reference_case.json", data, profile=profile, station=station.name)
    rows = reference_case_rows(station)
    rows.append(
        {
            "figure": "forward Euler vs adaptive solver, mean ± std relative error (%)",
            "paper": f"{PAPER_EULER_ERROR_PCT[0]} ± {PAPER_EULER_ERROR_PCT[1]}",
            "ours": f"{err.mean_relative_error_pct:.2f} ± {err.std_relative_error_pct:.2f}",
            "tolerance": "reported",
            "within": "",
        }
    )
    outputs.write_table(out_dir / "reference_case", rows)
    return data
