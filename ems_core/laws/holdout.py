"""The held-out part of the optimization set, on which the options of a law are chosen out of sample.

docs/laws.md, "Choosing a law's options".
"""

from __future__ import annotations

from ems_core.scenarios import ScenarioSet, require_optimization


def holdout_split(opt_set: ScenarioSet, holdout_fraction: float = 0.2) -> tuple[ScenarioSet, ScenarioSet]:
    """The (fit, held-out) parts of the optimization set.

    The held-out part is its last ``holdout_fraction`` of scenarios, a fraction in (0, 1).
    """
    require_optimization(opt_set)
    if not (0 < holdout_fraction < 1):
        raise ValueError(f"holdout_fraction must lie in (0, 1), got {holdout_fraction}")
    n_hold = max(1, int(round(opt_set.n * holdout_fraction)))
    if n_hold >= opt_set.n:
        raise ValueError(f"a set of {opt_set.n} scenarios cannot be split")
    return opt_set.subset(slice(0, opt_set.n - n_hold)), opt_set.subset(slice(opt_set.n - n_hold, None))
