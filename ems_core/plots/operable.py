"""Figures of notebook 07 (operable policies): the switching and wear sweeps, the equal-dwell comparison.

Every ``plot_*`` function draws from the content of ``operable.json``
(:func:`ems_core.studies.operable.run`), never from a recomputation, and returns its
Figure; ``ax`` may be given (three axes for the sweeps, one for the comparison). Every
``save_*`` function draws and writes ``out_dir/<name>.png``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ems_core.plots._style import (COST_VS_REFERENCE, save, strategy_color, strategy_marker,
                                    strategy_name)


def _save(fig, out_dir: str | Path, stem: str) -> Path:
    """The shared PNG writer (plots/_style.py), then the figure is closed: notebook 07 shows the PNG files."""
    path = save(fig, out_dir, stem)
    plt.close(fig)
    return path


def _axes(ax, n: int, width: float = 10.5, height: float = 4.0):
    if ax is None:
        fig, axes = plt.subplots(1, n, figsize=(width, height), squeeze=False)
        return fig, list(axes[0])
    axes = list(np.atleast_1d(ax))
    if len(axes) != n:
        raise ValueError(f"expected {n} axes, got {len(axes)}")
    return axes[0].figure, axes


def _by_strategy(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        out.setdefault(r["strategy"], []).append(r)
    return out


def _sweep(results: dict, sweep: str, swept: str, panels, axes, swept_label: str):
    """Each panel's quantity against the swept cost, one curve per strategy; the cost axis is symmetric-log
    (linear below its smallest positive value), ticked at the swept values."""
    values = sorted({r[swept] for r in results[sweep]})
    for s, rows in _by_strategy(results[sweep]).items():
        rows = sorted(rows, key=lambda r: r[swept])
        for a, (key, sign, _) in zip(axes, panels):
            a.plot([r[swept] for r in rows], [sign * r[key] for r in rows], "-", marker=strategy_marker(s),
                   color=strategy_color(s), label=strategy_name(s), lw=1.2, ms=5, alpha=0.85)
    for a, (_, _, ylabel) in zip(axes, panels):
        positive = [v for v in values if v > 0]
        if positive:
            a.set_xscale("symlog", linthresh=min(positive))
        a.set_xticks(values, [f"{v:g}" for v in values])
        a.minorticks_off()
        a.set_xlabel(swept_label)
        a.set_ylabel(ylabel)
        a.grid(alpha=0.3)


def _legend_below(fig, axes) -> None:
    """One legend for all the axes, under them (every curve of every panel, once)."""
    seen = {}
    for a in axes:
        for h, label in zip(*a.get_legend_handles_labels()):
            seen.setdefault(label, h)
    fig.tight_layout()
    fig.legend(seen.values(), seen.keys(), loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=len(seen),
               frameon=False)


def plot_switching(results: dict, ax=None):
    """Switches a day, the daily cost against the reference's and the mean PM10, each against the cost of a
    switch, one curve per strategy (three axes)."""
    fig, axes = _axes(ax, 3, width=13.0)
    panels = (("switches_per_day", 1, "ventilation switches per day"),
              ("bill_saving_eur", -1, COST_VS_REFERENCE), ("pm10_mean_ugm3", 1, "mean PM10 (µg/m³)"))
    _sweep(results, "switching", "switch_cost_eur", panels, axes, "cost of a switch (€)")
    axes[2].axhline(results["reference"]["pm10_mean_ugm3"], color=strategy_color("reference"), ls=":", lw=1,
                    label=strategy_name("reference"))
    fig.suptitle("Switching cost sweep: what each strategy does as a switch costs more")
    _legend_below(fig, axes)
    return fig


def plot_wear(results: dict, ax=None):
    """Equivalent full cycles a day and the daily cost against the reference's, without and with the wear
    charges, each against the wear cost in multiples of the example pack's (three axes)."""
    fig, axes = _axes(ax, 3, width=13.0)
    panels = (("cycles_per_day", 1, "battery equivalent full cycles per day"),
              ("bill_saving_eur", -1, COST_VS_REFERENCE),
              ("operating_saving_eur", -1, COST_VS_REFERENCE.replace("cost", "cost with wear", 1)))
    _sweep(results, "wear", "wear_multiple", panels, axes, "wear cost (× the example pack's)")
    fig.suptitle(f"Wear cost sweep, in multiples of the example pack's "
                 f"{results['realistic_wear_cost_eur_per_kwh']:.4f} € per kWh of throughput")
    _legend_below(fig, axes)
    fig.tight_layout()
    return fig


def plot_dwell(results: dict, ax=None):
    """Each strategy's daily criterion minus MPC's with the same dwell, paired, with its 95 % interval."""
    fig, (a,) = _axes(ax, 1, width=7.5, height=0.45 * len(results["dwell"]) + 1.2)
    rows = [r for r in results["dwell"] if "criterion_minus_mpc_dwell_eur" in r]
    y = np.arange(len(rows))[::-1]
    for yi, r in zip(y, rows):
        lo, hi = r["criterion_minus_mpc_dwell_ci95"]
        color = strategy_color(r["strategy"].split(" ")[0].rstrip(","), "0.4")
        a.errorbar(r["criterion_minus_mpc_dwell_eur"], yi, xerr=[[r["criterion_minus_mpc_dwell_eur"] - lo],
                                                                   [hi - r["criterion_minus_mpc_dwell_eur"]]],
                   fmt="o", color=color, capsize=3)
    a.axvline(0.0, color="0.5", ls=":", lw=1)
    a.set_yticks(y)
    a.set_yticklabels([r["strategy"] for r in rows], fontsize=8)
    a.set_xlabel(f"daily criterion − MPC's (blocks {results['mpc_block_steps']}, dwell {results['dwell_steps']}), €")
    a.set_title(f"Equal {results['dwell_minutes']:g}-minute dwell: paired differences, 95 % intervals", fontsize=10)
    a.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return fig


def save_switching(results: dict, out_dir: str | Path) -> Path:
    """``operable_switching.png``."""
    return _save(plot_switching(results), out_dir, "operable_switching")


def save_wear(results: dict, out_dir: str | Path) -> Path:
    """``operable_wear.png``."""
    return _save(plot_wear(results), out_dir, "operable_wear")


def save_dwell(results: dict, out_dir: str | Path) -> Path:
    """``operable_dwell.png``."""
    return _save(plot_dwell(results), out_dir, "operable_dwell")
