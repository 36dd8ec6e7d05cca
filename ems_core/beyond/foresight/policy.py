"""The clairvoyant bracket's plan as a strategy: :class:`ForesightBracketPolicy`.

docs/foresight.md explains the bracket, its bound and its MILP check.
"""

from __future__ import annotations

from ems_core import dynamics
from ems_core.beyond.foresight.bracket import BracketSettings, ForesightBracket, foresight_bracket
from ems_core.policies import Policy
from ems_core.station import Station

#: A clip of the planned power smaller than this (kW) is rounding, not a correction.
CLIP_TOL_KW = 1e-6


class ForesightBracketPolicy(Policy):
    """Play the plan of the day's clairvoyant bracket, for a station of the paper's model.

    ``settings`` are the bracket's search counts (the defaults if omitted). ``result`` is the
    day's :class:`~ems_core.beyond.foresight.bracket.ForesightBracket`: ``result.upper_eur`` is the
    Σ L_t (€) this policy achieves, ``result.lower_eur`` a valid lower bound of the clairvoyant
    optimum (€). ``clairvoyant = True``: the simulator hands :meth:`start_day` the scenario.
    """

    name = "perfect_foresight"
    clairvoyant = True

    def __init__(self, station: Station, *, settings: BracketSettings | None = None):
        super().__init__()
        self.station = station
        self.settings = settings or BracketSettings()
        self.result: ForesightBracket | None = None
        self.clips = 0

    def start_day(self, braking_kwh=None) -> None:
        """Bracket the day of ``braking_kwh`` (kWh a step, (T+1,)), which is required."""
        if braking_kwh is None:
            raise ValueError("perfect foresight needs the scenario: run it through run_day (clairvoyant=True)")
        self.clips = 0
        self.result = foresight_bracket(self.station, braking_kwh, settings=self.settings)
        self.offline_time_s = self.result.wall_s

    def day_summary(self) -> dict[str, float]:
        """The day's ``lower_eur`` (a valid bound, €) and ``upper_eur`` (this plan's Σ L_t, €); empty before a day."""
        if self.result is None:
            return {}
        return {"lower_eur": self.result.lower_eur, "upper_eur": self.result.upper_eur}

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        """The plan's control at step ``t``, its power clipped to the SoC's feasible range (kW)."""
        u = float(self.result.battery_kw[t])
        lo, hi = dynamics.feasible_power_range(self.station, soc_kwh)
        uc = min(max(u, lo), hi)
        if abs(uc - u) > CLIP_TOL_KW:
            self.clips += 1
        return uc, int(self.result.mode[t])
