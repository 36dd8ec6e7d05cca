"""What the paper reports, in one place: its Table I, its win counts, its claims (§V-A, §V-E).

Every side-by-side column and claim check reads these values; savings follow the paper's
sign (negative: money saved). docs/assessment.md, "The report".
"""

from __future__ import annotations

from dataclasses import dataclass

#: §V-A, the reference case (ventilation at 60 m³/s, no battery, no braking recovered)
REFERENCE_CASE = {"mean_pm10_ugm3": 108.0, "max_pm10_ugm3": 182.0, "energy_kwh": 2160.0, "cost_eur": 161.0}
#: §III-D: forward Euler against an adaptive solver, mean ± std relative error (%)
EULER_ERROR_PCT = (0.06, 0.09)

#: Table I: offline and online time, money savings (€), PM10 (µg/m³), energy savings (kWh), ± std
TABLE_I = {
    "sdpa": {"offline": "3h47", "online_ms": 4.0, "money": (-74.1, 4.87), "pm10": (106, 0.11), "energy": (-1050, 69.8)},
    "sdpo": {"offline": "0h06", "online_ms": 0.25, "money": (-73.1, 4.54), "pm10": (107, 0.11), "energy": (-970, 59.55)},
    "mpc": {"offline": "0h00", "online_ms": 8.5, "money": (-71.1, 4.44), "pm10": (107, 0.08), "energy": (-942, 59.2)},
}
#: §V-E: on how many of the 10,000 assessment scenarios ``a`` costs less than ``b`` (money)
WINS = {("sdpa", "mpc"): 9967, ("sdpa", "sdpo"): 8221, ("sdpo", "mpc"): 10000}
N_ASSESSMENT = 10_000


@dataclass(frozen=True)
class Claim:
    """One statement of the paper, and the rule by which our run confirms it or not."""

    key: str
    text: str  # the paper's statement, in its words where it has them
    kind: str  # "share" | "better" | "wins" | "pm10" | "spread"
    a: str = ""  # strategies the claim is about
    b: str = ""
    low: float = 0.0  # for "share" and "wins": the range of our figure that confirms the claim
    high: float = 1.0


#: The paper's conclusions, each with the test we apply. "better": the paired mean
#: difference of money a − b and its Student 95 % interval lies below zero. "wins": the
#: share of scenarios where a costs less lies in [low, high]; the ranges are the paper's
#: own words ("almost all", "most", "all"), not its exact counts, which no other braking
#: data could be expected to reproduce.
CLAIMS = (
    Claim("savings_share", "SDP and MPC save of the order of one third to one half of the daily bill "
          "(Table I: 44-46 %)", "share", low=1 / 3, high=1 / 2),
    Claim("sdpa_beats_sdpo", "SDPA saves more money than SDPO on average", "better", "sdpa", "sdpo"),
    Claim("sdpo_beats_mpc", "SDPO saves more money than MPC on average", "better", "sdpo", "mpc"),
    Claim("sdpa_beats_mpc", "SDPA saves more money than MPC on average", "better", "sdpa", "mpc"),
    Claim("sdpa_wins_mpc", "SDPA outperforms MPC for 9,967 of the 10,000 scenarios (almost all: ≥ 95 %)", "wins",
          "sdpa", "mpc", low=0.95, high=1.0),
    Claim("sdpa_wins_sdpo", "SDPA outperforms SDPO for 8,221 of the 10,000 scenarios (most: > 50 %)", "wins",
          "sdpa", "sdpo", low=0.5, high=1.0),
    Claim("sdpo_wins_mpc", "SDPO outperforms MPC for all the scenarios", "wins", "sdpo", "mpc", low=1.0, high=1.0),
    Claim("comparable_pm10", "The optimized strategies keep a comparable air quality: mean PM10 within "
          "2 µg/m³ of the reference's (Table I: 106-107 against 108)", "pm10", high=2.0),
    Claim("spread_exceeds_gaps", "The differences in mean savings (of order 3 €) are smaller than the standard "
          "deviations (of order 4.5 €)", "spread"),
)
