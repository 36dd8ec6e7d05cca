"""The laws package as laid out: one module per job, imports in one direction, cache keys that
follow them, a core that never reaches the study which chose its options; the vectorised mean forecast."""

from __future__ import annotations

import ast

import numpy as np
import pytest

from ems_core import fingerprint, laws, paths
from ems_core.scenarios import ScenarioSet

LAWS_DIR = paths.PROJECT_DIR / "ems_core" / "laws"
#: What each module of ems_core.laws may import from the package: quantize <- offline <- fitted, ar1 <- fitted.
#: Importing the package itself (``ems_core.laws``) from one of its modules is a cycle and is not allowed.
ALLOWED = {"quantize": set(), "offline": {"quantize"}, "ar1": set(), "holdout": set(),
           "fitted": {"ar1", "offline", "quantize"}}


def _package_imports(stem: str) -> tuple[set[str], set[str]]:
    """(modules of ems_core.laws, other ems_core top-level parts) named by the imports of laws/<stem>.py."""
    tree = ast.parse((LAWS_DIR / f"{stem}.py").read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package ems_core.laws
                base = ".".join(["ems_core", "laws"][: 3 - node.level] + ([base] if base else []))
            names.add(base)
    inside = {n.split(".")[2] if n.count(".") >= 2 else "__init__" for n in names if n.startswith("ems_core.laws")}
    outside = {n.split(".")[1] for n in names if n.startswith("ems_core.") and not n.startswith("ems_core.laws")}
    return inside, outside


def test_each_module_imports_only_those_above_it():
    stems = {p.stem for p in LAWS_DIR.glob("*.py")} - {"__init__"}
    assert stems == set(ALLOWED), "a new module of ems_core.laws must say in ALLOWED where it sits"
    for stem in sorted(stems):
        inside, outside = _package_imports(stem)
        assert inside <= ALLOWED[stem], f"ems_core.laws.{stem} imports {sorted(inside - ALLOWED[stem])}"
        assert outside <= {"scenarios"}, f"ems_core.laws.{stem} imports ems_core.{sorted(outside - {'scenarios'})}"


@pytest.mark.parametrize("entry", ["ems_core.laws", "ems_core.sdp.build", "ems_core.mpc.forecast",
                                   "ems_core.beyond.policy_file", "ems_core.beyond.oracle"])
def test_cache_keys_cover_every_law_module_and_no_study(entry):
    """A change to any module of the package changes the keys of what uses it (through the package's
    re-exports), and the study that chose the options is outside the core's closure."""
    closure = set(fingerprint.module_closure(entry))
    modules = {f"ems_core.laws.{stem}" for stem in ALLOWED}
    assert modules <= closure, f"{entry}: its code key misses {sorted(modules - closure)}"
    assert not any(m.startswith("ems_core.studies") for m in closure)


@pytest.fixture(scope="module")
def law():
    """A log-AR(1) on synthetic braking with zeros (30 % of steps off), and one all-zero step."""
    rng = np.random.default_rng(3)
    w = rng.gamma(2.0, 1.0, (400, 31)) * (rng.random((400, 31)) < 0.7)
    w[:, 15] = 0.0
    return laws.fit_log_ar1(ScenarioSet.from_array(w, "optimization", description="synthetic"), centred=True)


def test_forecast_mean_is_the_mean_forecast_of_each_start(law):
    """The vectorised forecast is the scalar one, start by start (same coefficients, same arithmetic: exact)."""
    starts = np.array([0.0, 0.4, 2.5, 9.0])
    for t, h in ((0, 5), (10, 30), (28, 5)):
        got = law.forecast_mean(t, starts, h)
        assert got.shape == (starts.size, min(h, law.n_steps - t))
        np.testing.assert_array_equal(got, np.stack([law.forecast(t, s, h) for s in starts]))
    assert law.forecast_mean(law.n_steps, starts, 3).shape == (starts.size, 0)
    np.testing.assert_array_equal(law.forecast_mean(4, 1.5, 3)[0], law.forecast(4, 1.5, 3))


@pytest.mark.parametrize("call", [
    lambda law: law.forecast_mean(3, [1.0, -0.5], 4),
    lambda law: law.forecast_mean(3, [np.nan], 4),
    lambda law: law.forecast_mean(law.n_steps + 1, [1.0], 4),
    lambda law: law.forecast_mean(3, [1.0], 0),
    lambda law: law.simulate_paths(3, np.array([-1.0]), 4, 10, np.random.default_rng(0)),
    lambda law: law.simulate_paths(3, np.array([1.0]), 4, 0, np.random.default_rng(0)),
    lambda law: law.simulate_paths(-1, np.array([1.0]), 4, 10, np.random.default_rng(0)),
])
def test_forecasts_refuse_bad_input(law, call):
    with pytest.raises(ValueError):
        call(law)
