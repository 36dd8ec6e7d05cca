"""What every figure module shares: the strategies' names and colours, the hour axis, the sign of a
saving, integer count ticks, and saving a PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator

from ems_core.report import LABELS

BLUE = "#068ed3"  # the project's main colour; also the optimization set
ORANGE = "#d35306"  # the assessment set (sealed)
DARK_BLUE = "#034e75"
RED = "#c0392b"
#: the display name of each strategy, in every figure as in every table (the tables' own mapping)
STRATEGY_NAMES = LABELS
#: one colour per strategy, the same in every figure
STRATEGY_COLORS = {"reference": "0.45", "greedy": "tab:orange", "mpc": "tab:blue", "sdpo": "tab:purple",
                   "sdpa": "tab:red", "sdpl": "tab:brown", "perfect_foresight": "tab:green",
                   "foresight_milp": "tab:olive"}
#: one marker per strategy, for figures whose curves may coincide
STRATEGY_MARKERS = {"reference": "D", "greedy": "v", "mpc": "^", "sdpo": "o", "sdpa": "s", "sdpl": "P",
                    "perfect_foresight": "*", "foresight_milp": "X"}
#: the hours of the day's ticks (h): every figure over the day uses the same axis
HOUR_TICKS_H = tuple(range(0, 25, 3))
HOUR_LABEL = "hour of day (h)"
#: the axis of a money difference with the reference, with the sign of Table I's savings
COST_VS_REFERENCE = "daily cost − the reference's (€)\nbelow 0: cheaper"
DPI = 150
_KEYS = {**{v: k for k, v in LABELS.items()}, **{k: k for k in LABELS}}


def strategy_key(name: str) -> str:
    """The registry key of a strategy given by its key or its display name (unknown names unchanged)."""
    return _KEYS.get(name, name)


def strategy_name(name: str) -> str:
    """The display name of a strategy given by its key or its display name."""
    return STRATEGY_NAMES.get(strategy_key(name), name)


def strategy_color(name: str, default: str = "0.3") -> str:
    """The colour of a strategy given by its key or its display name."""
    return STRATEGY_COLORS.get(strategy_key(name), default)


def strategy_marker(name: str, default: str = "o") -> str:
    """The marker of a strategy given by its key or its display name."""
    return STRATEGY_MARKERS.get(strategy_key(name), default)


def hour_axis(ax, label: bool = True) -> None:
    """Give ``ax`` the day's hour axis: 0 to 24 h, a tick every 3 h."""
    ax.set_xlim(HOUR_TICKS_H[0], HOUR_TICKS_H[-1])
    ax.set_xticks(HOUR_TICKS_H)
    if label:
        ax.set_xlabel(HOUR_LABEL)


def integer_ticks(axis) -> None:
    """Put ticks on ``axis`` (``ax.xaxis`` or ``ax.yaxis``) at whole numbers only, for counts."""
    axis.set_major_locator(MaxNLocator(integer=True))


def hours_end(n_entries: int, dt_h: float) -> np.ndarray:
    """Where to draw entries 1..n_entries-1 of a daily array: entry k covers [(k-1)Δ, kΔ), drawn at kΔ (h)."""
    return np.arange(1, n_entries) * dt_h


def hours_grid(n_points: int, dt_h: float) -> np.ndarray:
    """The times of the n_points states of a day, 0, Δ, ..., TΔ (h)."""
    return np.arange(n_points) * dt_h


def save(fig, out_dir: str | Path, stem: str) -> Path:
    """Write ``fig`` as ``out_dir/stem.png`` (tight bounding box, :data:`DPI`); the figure stays open,
    so a notebook still shows it."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise FileNotFoundError(f"no folder {out_dir} to save {stem}.png into")
    path = out_dir / f"{stem}.png"
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path
