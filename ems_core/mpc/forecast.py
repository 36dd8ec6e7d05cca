"""Braking forecasts for the MPC: ``forecast(t, w_t_kwh, horizon, statistic) -> W̃_{t+1..t+horizon}``.

The controller takes any object with this method; :func:`make_forecaster` builds the paper's
log-AR(1) (§V-B), the others are references and test oracles. docs/mpc.md, "The forecast".
"""

from __future__ import annotations

import numpy as np


class ExactForecast:
    """The true scenario as the forecast: an oracle for tests, which breaks the information structure.

    ``braking_kwh`` is the scenario (kWh a step, shape (T+1,)).
    """

    def __init__(self, braking_kwh):
        self.braking_kwh = np.asarray(braking_kwh, dtype=float)

    def forecast(self, t: int, w_t_kwh: float, horizon: int, statistic: str = "mean") -> np.ndarray:
        """The scenario's values w_{t+1..t+horizon} (kWh), truncated at T; ``w_t_kwh`` and ``statistic`` unused."""
        return self.braking_kwh[t + 1 : t + 1 + horizon].copy()


class ProfileForecast:
    """The per-step mean (or median) of a set of scenarios (kWh a step, shape (n, T+1)), whatever w_t.

    It is the forecast a log-AR(1) with a = 0 would give, and the stand-in where no AR(1) fit is at hand.
    """

    def __init__(self, braking_kwh_set):
        w = np.asarray(braking_kwh_set, dtype=float)
        if w.ndim != 2:
            raise ValueError("a set of scenarios (n, T+1) is expected")
        self.mean_kwh = w.mean(axis=0)
        self.median_kwh = np.median(w, axis=0)

    def forecast(self, t: int, w_t_kwh: float, horizon: int, statistic: str = "mean") -> np.ndarray:
        """The profile's values at t+1..t+horizon (kWh), truncated at T: the mean, or the median if asked."""
        prof = self.mean_kwh if statistic == "mean" else self.median_kwh
        return prof[t + 1 : t + 1 + horizon].copy()


class PersistenceForecast:
    """W̃_{t+k} = w_t for every k, truncated at T = ``n_steps``: the greedy rule's forecast."""

    def __init__(self, n_steps: int):
        self.n_steps = n_steps

    def forecast(self, t: int, w_t_kwh: float, horizon: int, statistic: str = "mean") -> np.ndarray:
        """``w_t_kwh`` repeated over min(horizon, T − t) steps (kWh)."""
        return np.full(max(0, min(horizon, self.n_steps - t)), float(w_t_kwh))


def make_forecaster(opt_set, *, prefer: str = "ar1"):
    """The MPC's forecaster, anything with ``forecast(t, w_t_kwh, horizon, statistic)``, fitted on the optimization set.

    Parameters
    ----------
    opt_set : ScenarioSet or array_like, shape (n, T+1)
        The optimization scenarios (kWh a step); a sealed assessment set is refused.
    prefer : {"ar1", "profile"}
        The log-AR(1) of :mod:`ems_core.laws` (paper §V-B), or :class:`ProfileForecast`.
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
