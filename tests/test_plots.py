"""The figures' one style (ems_core/plots/_style.py): a display name, colour and marker for every strategy
the assessment knows, one hour axis, whole-number ticks for counts, and the figures that use them."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ems_core import paths  # noqa: E402
from ems_core.assess import STRATEGIES  # noqa: E402
from ems_core.plots import _style  # noqa: E402

PLOTS_DIR = paths.PACKAGE_DIR / "plots"


def test_every_strategy_of_the_registry_has_one_name_colour_and_marker():
    """A strategy added to the assessment without a style would be drawn as its key, in a default colour."""
    for table in (_style.STRATEGY_NAMES, _style.STRATEGY_COLORS, _style.STRATEGY_MARKERS):
        assert set(STRATEGIES) <= set(table), f"missing {sorted(set(STRATEGIES) - set(table))}"
    names = [_style.STRATEGY_NAMES[s] for s in STRATEGIES]
    assert len(set(names)) == len(names), f"two strategies share a display name: {names}"
    for s in STRATEGIES:  # a key or a display name (the studies' files hold either) finds the same style
        name = _style.strategy_name(s)
        assert _style.strategy_name(name) == name and _style.strategy_key(name) == s
        assert _style.strategy_color(name) == _style.STRATEGY_COLORS[s]
        assert _style.strategy_marker(name) == _style.STRATEGY_MARKERS[s]


def test_the_strategy_names_are_those_of_the_tables():
    from ems_core.report import LABELS

    assert _style.STRATEGY_NAMES is LABELS


def test_the_hour_axis_runs_over_the_day_with_a_tick_every_three_hours():
    fig, ax = plt.subplots()
    ax.plot([0.5, 30.0], [0.0, 1.0])  # data beyond the day: the axis still shows the day
    _style.hour_axis(ax)
    assert ax.get_xlim() == (0.0, 24.0)
    np.testing.assert_array_equal(ax.get_xticks(), np.arange(0, 25, 3))
    assert ax.get_xlabel() == "hour of day (h)"
    plt.close(fig)


def test_count_ticks_are_whole_numbers():
    """A histogram of a few values gets fractional count ticks from matplotlib, whole ones from integer_ticks."""
    fig, ax = plt.subplots()
    ax.hist([0.0, 1.0, 1.0, 2.0], bins=3)
    fig.canvas.draw()
    assert any(t != int(t) for t in ax.get_yticks()), "the case no longer shows what it guards against"
    _style.integer_ticks(ax.yaxis)
    fig.canvas.draw()
    ticks = ax.get_yticks()
    assert len(ticks) >= 2 and all(t == int(t) for t in ticks)
    plt.close(fig)


def _calls(path: Path) -> list[ast.Call]:
    return [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Call)]


@pytest.mark.parametrize("path", sorted(p for p in PLOTS_DIR.glob("*.py") if p.stem != "_style"), ids=lambda p: p.stem)
def test_no_figure_draws_its_own_hour_axis(path):
    """Hour ticks are set by _style.hour_axis only: a ``range(0, 25, k)`` in a figure module is a second hour axis."""
    for call in _calls(path):
        if isinstance(call.func, ast.Name) and call.func.id == "range" and len(call.args) >= 2:
            args = [a.value for a in call.args if isinstance(a, ast.Constant)]
            assert args[:2] != [0, 25], f"{path.name}:{call.lineno} sets hour ticks; use _style.hour_axis"
    assert "hour of day" not in path.read_text(), f"{path.name} writes its own hour label; use _style.hour_axis"


@pytest.mark.parametrize("path", sorted(PLOTS_DIR.glob("*.py")), ids=lambda p: p.stem)
def test_no_figure_module_has_its_own_strategy_names_or_colours(path):
    """One mapping: a dict literal with strategy keys outside _style is a second one."""
    if path.stem == "_style":
        return
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Dict):
            keys = {k.value for k in node.keys if isinstance(k, ast.Constant)}
            assert not keys & set(STRATEGIES), f"{path.name}:{node.lineno} maps strategies; use plots._style"
