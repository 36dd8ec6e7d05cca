"""Model predictive control (paper §IV-A, §V-B, appendix B) and the perfect-foresight bound.

* :mod:`~ems_core.mpc.milp`: the deterministic problem as a MILP (PuLP model, C̄, envelopes).
* :mod:`~ems_core.mpc.highs`: the same model in memory for highspy (MILP or block enumeration).
* :mod:`~ems_core.mpc.forecast`: forecasters (log-AR(1) via :mod:`ems_core.laws`, references, oracle).
* :mod:`~ems_core.mpc.controller`: :class:`MpcPolicy`.
* :mod:`~ems_core.mpc.foresight`: the clairvoyant MILP, its LP relaxation, :class:`PerfectForesightPolicy`.

The assessment builds the strategies with :func:`build_mpc_policy`,
:func:`build_perfect_foresight_policy` (and :class:`ems_core.policies.GreedyPolicy`).
"""

from __future__ import annotations

import logging

from ems_core.mpc.controller import MpcPolicy
from ems_core.mpc.foresight import ForesightResult, PerfectForesightPolicy, solve_perfect_foresight
from ems_core.mpc.forecast import ExactForecast, PersistenceForecast, ProfileForecast, make_forecaster
from ems_core.mpc.milp import horizon_data, pm10_envelope, pm10_upper_bound, solve_pulp

log = logging.getLogger(__name__)

__all__ = [
    "MpcPolicy",
    "PerfectForesightPolicy",
    "ForesightResult",
    "solve_perfect_foresight",
    "ExactForecast",
    "PersistenceForecast",
    "ProfileForecast",
    "make_forecaster",
    "horizon_data",
    "pm10_envelope",
    "pm10_upper_bound",
    "solve_pulp",
    "build_mpc_policy",
    "build_perfect_foresight_policy",
    "default_forecaster",
    "FORESIGHT_SETTINGS",
]

#: Perfect-foresight MILP settings per profile: (time limit s, relative gap). The
#: full-day problem has 720 binaries; measured on the default station with HiGHS,
#: gap 1e-2 takes 0.4-7 s and 1e-3 5-7 s a scenario (the LP relaxation, 0.2-0.4 s,
#: is within 0.3 % of the incumbent).
FORESIGHT_SETTINGS = {"quick": (10.0, 1e-2), "paper": (30.0, 1e-3)}


def default_forecaster(station, profile):
    """The profile's forecaster, fitted on its optimization set: the log-AR(1) if
    :mod:`ems_core.laws` provides it, else the per-step mean profile (logged)."""
    from ems_core import scenarios

    opt, _ = scenarios.load_or_make_sets(station, profile)
    try:
        return make_forecaster(opt, prefer="ar1")
    except (ImportError, AttributeError) as e:  # laws not there yet
        log.warning("log-AR(1) forecaster unavailable (%s); using the per-step mean profile", e)
        return make_forecaster(opt, prefer="profile")


def build_mpc_policy(station, profile, forecaster=None, **overrides) -> MpcPolicy:
    """MPC with the profile's settings (``profile.mpc``); ``overrides`` replace any keyword of :class:`MpcPolicy`."""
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


def build_perfect_foresight_policy(station, profile, **overrides) -> PerfectForesightPolicy:
    """The clairvoyant plan player with :data:`FORESIGHT_SETTINGS` of the profile."""
    name = profile if isinstance(profile, str) else profile.name
    tl, gap = FORESIGHT_SETTINGS.get(name, FORESIGHT_SETTINGS["quick"])
    kw = dict(time_limit_s=tl, mip_gap=gap)
    kw.update(overrides)
    return PerfectForesightPolicy(station, **kw)
