"""Braking forecasts for the MPC: ``forecast(t, w_t_kwh, horizon, statistic) -> W̃_{t+1..t+horizon}``.

The controller takes any object with this method. The paper's forecast
(§V-B) is the log-AR(1) of :func:`ems_core.laws.fit_for_optimizers`, fitted on
the optimization set only; :func:`make_forecaster` builds it, and the
statistic is :data:`ems_core.laws.FORECAST_STATISTIC` (the conditional mean:
lower squared error at every lead and an unbiased horizon total, measured by
the laws; benchmarks/bench_mpc.py also compares the two by MPC cost). The others here are
references and test oracles:

* :class:`ExactForecast` returns the true scenario: with it (and h = T) the
  MPC is the perfect-foresight plan. For tests only; it breaks the
  information structure on purpose.
* :class:`ProfileForecast` ignores ``w_t`` and returns the per-step mean of
  the optimization set: the forecast a log-AR(1) with a = 0 would give, and
  the stand-in while no AR(1) fit is at hand.
* :class:`PersistenceForecast` repeats ``w_t`` (the greedy rule's forecast).

All truncate at T: from step t there are at most T − t values.
"""

from __future__ import annotations

import numpy as np


class ExactForecast:
    """The true scenario (an oracle for tests), shape (T+1,)."""

    def __init__(self, braking_kwh):
        self.braking_kwh = np.asarray(braking_kwh, dtype=float)

    def forecast(self, t: int, w_t_kwh: float, horizon: int, statistic: str = "mean") -> np.ndarray:
        return self.braking_kwh[t + 1 : t + 1 + horizon].copy()


class ProfileForecast:
    """Per-step mean (or median) of a set of scenarios, whatever ``w_t``."""

    def __init__(self, braking_kwh_set):
        w = np.asarray(braking_kwh_set, dtype=float)
        if w.ndim != 2:
            raise ValueError("a set of scenarios (n, T+1) is expected")
        self.mean_kwh = w.mean(axis=0)
        self.median_kwh = np.median(w, axis=0)

    def forecast(self, t: int, w_t_kwh: float, horizon: int, statistic: str = "mean") -> np.ndarray:
        prof = self.mean_kwh if statistic == "mean" else self.median_kwh
        return prof[t + 1 : t + 1 + horizon].copy()


class PersistenceForecast:
    """W̃_{t+k} = w_t for every k, truncated at T."""

    def __init__(self, n_steps: int):
        self.n_steps = n_steps

    def forecast(self, t: int, w_t_kwh: float, horizon: int, statistic: str = "mean") -> np.ndarray:
        return np.full(max(0, min(horizon, self.n_steps - t)), float(w_t_kwh))


def make_forecaster(opt_set, *, prefer: str = "ar1"):
    """The MPC's forecaster from the *optimization* set (a ScenarioSet or an (n, T+1) array).

    ``prefer="ar1"``: the log-AR(1) of :mod:`ems_core.laws` (paper §V-B);
    ``"profile"``: :class:`ProfileForecast`. Sealed assessment sets are refused.
    """
    from ems_core import scenarios

    if isinstance(opt_set, scenarios.ScenarioSet):
        scenarios.require_optimization(opt_set)
        arr = opt_set.braking_kwh
    else:
        arr = np.asarray(opt_set, dtype=float)
    if prefer == "profile":
        return ProfileForecast(arr)
    if prefer != "ar1":
        raise ValueError(f"prefer must be 'ar1' or 'profile', got {prefer!r}")
    from ems_core import laws

    sset = opt_set if isinstance(opt_set, scenarios.ScenarioSet) else scenarios.ScenarioSet.from_array(arr)
    return laws.fit_for_optimizers(sset)
