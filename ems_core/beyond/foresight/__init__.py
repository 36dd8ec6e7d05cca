"""The clairvoyant bracket: beyond the paper, bounds on what knowing the whole day is worth.

* :mod:`~ems_core.beyond.foresight.bracket`: :func:`foresight_bracket`, a valid lower bound and a
  feasible plan of the clairvoyant optimum without a MILP, for the paper's model;
  :mod:`~ems_core.beyond.foresight.ventilation`: its priced ventilation DP (the battery is
  :mod:`ems_core.mpc.battery`'s exact chain).
* :mod:`~ems_core.beyond.foresight.policy`: :class:`ForesightBracketPolicy`, which plays the bracket's plan.
* :mod:`~ems_core.beyond.foresight.milp`: the clairvoyant MILP to a gap with no time limit, started
  from the bracket's plan; :mod:`~ems_core.beyond.foresight.check`: that check as a strategy.

docs/foresight.md explains the method.
"""

from __future__ import annotations

from dataclasses import dataclass

from ems_core.beyond.foresight.bracket import BracketSettings, ForesightBracket, UnsupportedStation, foresight_bracket
from ems_core.beyond.foresight.milp import ForesightMilp, MilpCheckError, clairvoyant_mpc_start, solve_foresight_milp
from ems_core.beyond.foresight.policy import ForesightBracketPolicy

__all__ = [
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
    "FORESIGHT_SETTINGS",
    "foresight_settings",
    "build_foresight_bracket_policy",
]


@dataclass(frozen=True)
class ForesightSettings:
    """The clairvoyant bracket and its MILP check in one profile."""

    bracket: BracketSettings  # the search counts of foresight_bracket, run on every assessment scenario
    milp_check_scenarios: int  # solve_foresight_milp (no time limit) runs on the first this-many assessment scenarios
    milp_check_gap: float  # the relative gap that check proves


#: Clairvoyant settings per profile.
FORESIGHT_SETTINGS = {
    "quick": ForesightSettings(bracket=BracketSettings(), milp_check_scenarios=5, milp_check_gap=1e-3),
    "paper": ForesightSettings(bracket=BracketSettings(), milp_check_scenarios=200, milp_check_gap=1e-3),
}


def foresight_settings(profile) -> ForesightSettings:
    """The clairvoyant settings of a profile or its name (an unknown name gets the quick profile's)."""
    name = profile if isinstance(profile, str) else profile.name
    return FORESIGHT_SETTINGS.get(name, FORESIGHT_SETTINGS["quick"])


def build_foresight_bracket_policy(station, profile, **overrides) -> ForesightBracketPolicy:
    """The bracket's plan player for a station of the paper's model, with the profile's :data:`FORESIGHT_SETTINGS`.

    ``overrides`` are keywords of :class:`ForesightBracketPolicy`, replacing the profile's.
    """
    kw = dict(settings=foresight_settings(profile).bracket)
    kw.update(overrides)
    return ForesightBracketPolicy(station, **kw)
