"""Model predictive control (paper §IV-A, §V-B, appendix B) and the perfect-foresight bound.

* :mod:`~ems_core.mpc.milp`: the deterministic problem as a MILP (PuLP model, C̄, envelopes).
* :mod:`~ems_core.mpc.highs`: the same model in memory for highspy (MILP or block enumeration).
* :mod:`~ems_core.mpc.forecast`: forecasters (log-AR(1) via :mod:`ems_core.laws`, references, oracle).
* :mod:`~ems_core.mpc.controller`: :class:`MpcPolicy`.
* :mod:`~ems_core.mpc.foresight`: the clairvoyant MILP, its LP relaxation, :class:`PerfectForesightPolicy`,
  and :class:`ForesightBracketPolicy`, which plays the bracket's plan.
* :mod:`~ems_core.mpc.foresight_bounds`: :func:`foresight_bracket`, a valid lower bound and a feasible
  plan of the clairvoyant optimum without a MILP, for the paper's model (a station with switching,
  dwell or wear costs raises :class:`UnsupportedStation`) (:mod:`~ems_core.mpc.battery`: the exact
  battery chain with its duals; :mod:`~ems_core.mpc.foresight_ventilation`: the priced ventilation DP).
* :mod:`~ems_core.mpc.foresight_milp`: the clairvoyant MILP to a gap with no time limit, started from
  the bracket's plan (the check on a subsample).

The assessment builds the strategies with :func:`build_mpc_policy`,
:func:`build_perfect_foresight_policy` or :func:`build_foresight_bracket_policy`
(and :class:`ems_core.policies.GreedyPolicy`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from ems_core.mpc.controller import MpcPolicy
from ems_core.mpc.foresight import (
    ForesightBracketPolicy,
    ForesightResult,
    PerfectForesightPolicy,
    solve_perfect_foresight,
)
from ems_core.mpc.foresight_bounds import BracketSettings, ForesightBracket, UnsupportedStation, foresight_bracket
from ems_core.mpc.foresight_milp import ForesightMilp, MilpCheckError, clairvoyant_mpc_start, solve_foresight_milp
from ems_core.mpc.forecast import ExactForecast, PersistenceForecast, ProfileForecast, make_forecaster
from ems_core.mpc.milp import horizon_data, pm10_envelope, pm10_upper_bound, solve_pulp

log = logging.getLogger(__name__)

__all__ = [
    "MpcPolicy",
    "PerfectForesightPolicy",
    "ForesightResult",
    "solve_perfect_foresight",
    "ForesightBracketPolicy",
    "BracketSettings",
    "ForesightBracket",
    "foresight_bracket",
    "UnsupportedStation",
    "clairvoyant_mpc_start",
    "ForesightMilp",
    "MilpCheckError",
    "solve_foresight_milp",
    "ForesightSettings",
    "build_foresight_bracket_policy",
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
    "foresight_settings",
]


@dataclass(frozen=True)
class ForesightSettings:
    """Perfect foresight in one profile."""

    time_limit_s: float  # the time-limited MILP player (PerfectForesightPolicy): its limit per scenario
    mip_gap: float  # and its relative gap
    bracket: BracketSettings  # foresight_bracket, on every assessment scenario (no time limit)
    milp_check_scenarios: int  # solve_foresight_milp (no time limit) on the first this-many assessment scenarios
    milp_check_gap: float  # the relative gap that check proves


#: Perfect-foresight settings per profile. The full-day MILP has 720 binaries: with a time
#: limit its result depends on the machine (figures/foresight_benchmark.md measures both ways).
FORESIGHT_SETTINGS = {
    "quick": ForesightSettings(time_limit_s=10.0, mip_gap=1e-2, bracket=BracketSettings(), milp_check_scenarios=5,
                               milp_check_gap=1e-3),
    "paper": ForesightSettings(time_limit_s=30.0, mip_gap=1e-3, bracket=BracketSettings(), milp_check_scenarios=200,
                               milp_check_gap=1e-3),
}


def foresight_settings(profile) -> ForesightSettings:
    name = profile if isinstance(profile, str) else profile.name
    return FORESIGHT_SETTINGS.get(name, FORESIGHT_SETTINGS["quick"])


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
    """The time-limited MILP plan player with :data:`FORESIGHT_SETTINGS` of the profile."""
    fs = foresight_settings(profile)
    kw = dict(time_limit_s=fs.time_limit_s, mip_gap=fs.mip_gap)
    kw.update(overrides)
    return PerfectForesightPolicy(station, **kw)


def build_foresight_bracket_policy(station, profile, **overrides) -> ForesightBracketPolicy:
    """The bracket's plan player (:func:`foresight_bracket`) with :data:`FORESIGHT_SETTINGS` of the profile."""
    kw = dict(settings=foresight_settings(profile).bracket)
    kw.update(overrides)
    return ForesightBracketPolicy(station, **kw)
