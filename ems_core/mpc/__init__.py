"""Model predictive control (paper §IV-A, §V-B, appendix B).

* :mod:`~ems_core.mpc.milp`: one horizon's deterministic problem, as data and as the paper's MILP in PuLP.
* :mod:`~ems_core.mpc.enumdp`: the same problem solved exactly without a MILP solver (``enum-dp``), on
  :mod:`~ems_core.mpc.battery`, the exact battery chain (which the clairvoyant bracket of
  :mod:`ems_core.beyond.foresight` shares).
* :mod:`~ems_core.mpc.forecast`: the forecasters; :mod:`~ems_core.mpc.controller`: :class:`MpcPolicy`.

docs/mpc.md explains the method.
"""

from __future__ import annotations

import logging

from ems_core.mpc.controller import MpcPolicy
from ems_core.mpc.forecast import ExactForecast, PersistenceForecast, ProfileForecast, make_forecaster
from ems_core.mpc.milp import horizon_data, pm10_envelope, pm10_upper_bound, solve_pulp

log = logging.getLogger(__name__)

__all__ = [
    "MpcPolicy",
    "ExactForecast",
    "PersistenceForecast",
    "ProfileForecast",
    "make_forecaster",
    "horizon_data",
    "pm10_envelope",
    "pm10_upper_bound",
    "solve_pulp",
    "build_mpc_policy",
    "default_forecaster",
]


def default_forecaster(station, profile):
    """The profile's forecaster, fitted on the optimization set of the station's scenario sets (loaded or made).

    It is the log-AR(1) of :mod:`ems_core.laws` (paper §V-B), through the law cache, or the
    per-step mean profile (:class:`ProfileForecast`, logged) where the laws cannot give it.
    """
    from ems_core import law_cache, scenarios
    from ems_core.profiles import get_profile

    profile = get_profile(profile) if isinstance(profile, str) else profile
    opt, _ = scenarios.load_or_make_sets(station, profile)
    try:
        return law_cache.log_ar1(opt, law_cache.folder(profile))  # make_forecaster(opt, prefer="ar1"), fitted once
    except (ImportError, AttributeError) as e:  # laws not there yet
        log.warning("log-AR(1) forecaster unavailable (%s); using the per-step mean profile", e)
        return make_forecaster(opt, prefer="profile")


def build_mpc_policy(station, profile, forecaster=None, **overrides) -> MpcPolicy:
    """The MPC with the profile's ``mpc`` settings: horizon, re-planning step, solver, time limit, gap and blocks.

    Parameters
    ----------
    forecaster : object, optional
        Anything with ``forecast``; :func:`default_forecaster` if omitted.
    **overrides
        Any keyword of :class:`MpcPolicy`, replacing the profile's.
    """
    if isinstance(profile, str):
        from ems_core.profiles import get_profile

        profile = get_profile(profile)
    m = profile.mpc
    kw = dict(horizon_steps=m.horizon_steps, replan_steps=m.replan_steps, solver=m.solver,
              time_limit_s=m.time_limit_s, mip_gap=m.mip_gap, block_steps=m.ventilation_block_steps)
    try:
        from ems_core.laws import FORECAST_STATISTIC

        kw["statistic"] = FORECAST_STATISTIC
    except ImportError:
        pass
    kw.update(overrides)
    if forecaster is None:
        forecaster = default_forecaster(station, profile)
    return MpcPolicy(station, forecaster, **kw)
