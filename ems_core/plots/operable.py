"""Figures of notebook 07 (operable policies): the switching and wear sweeps, the equal-dwell comparison.

Every ``plot_*`` function draws from the content of ``operable.json``
(:func:`ems_core.studies.operable.run`), never from a recomputation, and returns its
Figure; ``ax`` may be given (two axes for the sweeps, one for the comparison). Every
``save_*`` function draws and writes ``out_dir/<name>.png``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ems_core.plots._style import save

COLORS = {"SDPO": "tab:purple", "SDPA": "tab:red", "MPC": "tab:blue"}
MARKERS = {"SDPO": "o", "SDPA": "s", "MPC": "^"}


def _label_points(a, rows: list[dict], x: str, y: str, value: str, fmt, color) -> None:
    """One label per distinct point: the sweep values that land on it, joined (first–last)."""
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((round(r[x], 9), round(r[y], 9)), []).append(r[value])
    for (px, py), vals in groups.items():
        text = fmt(vals[0]) if len(vals) == 1 else f"{fmt(vals[0])}–{fmt(vals[-1])}"
        a.annotate(text, (px, py), fontsize=7, xytext=(3, 3), textcoords="offset points", color=color)


def _save(fig, out_dir: str | Path, stem: str) -> Path:
    """The shared PNG writer (plots/_style.py), then the figure is closed: notebook 07 shows the PNG files."""
    path = save(fig, out_dir, stem)
    plt.close(fig)
    return path


def _axes(ax, n: int, width: float = 10.5, height: float = 3.8):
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


def plot_switching(results: dict, ax=None):
    """Switches a day against the bill saving (left) and the mean PM10 (right), one curve per strategy,
    each point a switching cost (€ per switch, labelled)."""
    fig, (a1, a2) = _axes(ax, 2)
    for s, rows in _by_strategy(results["switching"]).items():
        x = [r["switches_per_day"] for r in rows]
        for a, key in ((a1, "bill_saving_eur"), (a2, "pm10_mean_ugm3")):
            a.plot(x, [r[key] for r in rows], "-", marker=MARKERS.get(s, "o"), color=COLORS.get(s), label=s,
                   lw=1.2, ms=5, alpha=0.8)
        _label_points(a1, rows, "switches_per_day", "bill_saving_eur", "switch_cost_eur", lambda v: f"{v:g} €",
                      COLORS.get(s))
    a2.axhline(results["reference"]["pm10_mean_ugm3"], color="0.5", ls=":", lw=1, label="reference")
    a1.set_ylabel("bill saving against the reference (€/day)")
    a2.set_ylabel("mean PM10 (µg/m³)")
    for a in (a1, a2):
        a.set_xlabel("ventilation switches per day")
        a.grid(alpha=0.3)
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    fig.suptitle("Switching cost sweep: each point is a cost per switch", fontsize=10)
    fig.tight_layout()
    return fig


def plot_wear(results: dict, ax=None):
    """Equivalent full cycles a day against the bill saving (left) and the saving net of wear (right),
    one curve per strategy, each point a wear cost (labelled in multiples of the example pack's)."""
    fig, (a1, a2) = _axes(ax, 2)
    for s, rows in _by_strategy(results["wear"]).items():
        x = [r["cycles_per_day"] for r in rows]
        for a, key in ((a1, "bill_saving_eur"), (a2, "operating_saving_eur")):
            a.plot(x, [r[key] for r in rows], "-", marker=MARKERS.get(s, "o"), color=COLORS.get(s), label=s,
                   lw=1.2, ms=5, alpha=0.8)
        _label_points(a1, rows, "cycles_per_day", "bill_saving_eur", "wear_multiple", lambda v: f"×{v:g}",
                      COLORS.get(s))
    a1.set_ylabel("bill saving against the reference (€/day)")
    a2.set_ylabel("bill saving − wear charges (€/day)")
    for a in (a1, a2):
        a.set_xlabel("battery equivalent full cycles per day")
        a.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle(f"Wear cost sweep, in multiples of the example pack's "
                 f"{results['realistic_wear_cost_eur_per_kwh']:.4f} € per kWh of throughput", fontsize=10)
    fig.tight_layout()
    return fig


def plot_dwell(results: dict, ax=None):
    """Each strategy's daily criterion minus MPC's with the same dwell, paired, with its 95 % interval."""
    fig, (a,) = _axes(ax, 1, width=7.5, height=0.45 * len(results["dwell"]) + 1.2)
    rows = [r for r in results["dwell"] if "criterion_minus_mpc_dwell_eur" in r]
    y = np.arange(len(rows))[::-1]
    for yi, r in zip(y, rows):
        lo, hi = r["criterion_minus_mpc_dwell_ci95"]
        color = COLORS.get(r["strategy"].split(" ")[0].rstrip(","), "0.4")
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
