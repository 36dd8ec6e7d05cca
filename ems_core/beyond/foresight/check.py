"""The exact clairvoyant MILP beside the bracket, as a strategy the assessment can run.

:class:`ForesightMilpPolicy` solves the day-long MILP
(:func:`~ems_core.beyond.foresight.milp.solve_foresight_milp`) to its gap, with no time limit,
from the bracket's plan, and plays its incumbent; the assessment runs it on the profile's first
``milp_check_scenarios`` assessment scenarios. docs/foresight.md, "The exact MILP check".
"""

from __future__ import annotations

from types import SimpleNamespace

from ems_core.beyond.foresight.policy import ForesightBracketPolicy
from ems_core.beyond.foresight.bracket import UnsupportedStation, check_paper_model
from ems_core.beyond.foresight.milp import clairvoyant_mpc_start, solve_foresight_milp

_NAN = float("nan")


class ForesightMilpPolicy(ForesightBracketPolicy):
    """Plays the MILP's incumbent; records the MILP's objective, bound and gap beside the bracket."""

    name = "foresight_milp"

    def __init__(self, station, *, settings=None, mip_gap: float = 1e-3):
        super().__init__(station, settings=settings)
        self.mip_gap = float(mip_gap)
        self.milp = None

    def start_day(self, braking_kwh=None) -> None:
        try:
            check_paper_model(self.station)
        except UnsupportedStation:  # no bracket: start from the clairvoyant MPC's day
            if braking_kwh is None:
                raise ValueError("perfect foresight needs the scenario: run it through run_day (clairvoyant=True)")
            self.clips = 0
            self.milp = solve_foresight_milp(self.station, braking_kwh, mip_gap=self.mip_gap,
                                             start=clairvoyant_mpc_start(self.station, braking_kwh))
            self.result = SimpleNamespace(battery_kw=self.milp.battery_kw, mode=self.milp.mode)
            self._bracket = SimpleNamespace(lower_eur=_NAN, upper_eur=_NAN)
            self.offline_time_s = self.milp.build_time_s + self.milp.solve_time_s
            return
        super().start_day(braking_kwh)  # the bracket: MIP start and cutoff
        self.milp = solve_foresight_milp(self.station, braking_kwh, mip_gap=self.mip_gap, start=self.result)
        bracket = self.result
        self.result = type(bracket)(**{**bracket.__dict__, "battery_kw": self.milp.battery_kw, "mode": self.milp.mode})
        self._bracket = bracket

    def day_summary(self) -> dict[str, float]:
        if self.milp is None:
            return {}
        b, m = self._bracket, self.milp
        return {"bracket_lower_eur": b.lower_eur, "bracket_upper_eur": b.upper_eur,
                "milp_objective_eur": m.objective_eur, "milp_dual_bound_eur": m.dual_bound_eur,
                "milp_gap": m.mip_gap, "milp_nodes": float(m.nodes), "milp_solve_s": m.solve_time_s}


def build_foresight_milp_policy(station, profile) -> ForesightMilpPolicy:
    """The MILP check with the profile's :data:`~ems_core.beyond.foresight.FORESIGHT_SETTINGS`."""
    from ems_core.beyond.foresight import foresight_settings

    fs = foresight_settings(profile)
    return ForesightMilpPolicy(station, settings=fs.bracket, mip_gap=fs.milp_check_gap)
