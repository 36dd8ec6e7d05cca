"""The paper's experiment, end to end: λ, the sealed sets, the assessment, the report.

Notebook 05 and ``python -m ems_core assess`` both call :func:`run`, so the
command line and the notebook produce the same files.

**Choosing λ** (the price of PM10 discomfort, €·m³/µg per step). The paper fixed
it "by trial and error" and ended with optimized strategies at a mean PM10 of
106–107 µg/m³ against 108 for the reference: comparable air quality. In our
model PM10 does not depend on the battery or on braking recovery (the paper's
footnote: generation is not reduced by recovery), and more airflow never
raises it, so no strategy can end below the reference's mean: a low-airflow
step costs air quality, little when c is near c^o (at night), much at rush
hour. We therefore make the paper's choice explicit: λ is the smallest
value on a grid for which SDPO's mean PM10 over optimization scenarios stays
within ``PM10_TOLERANCE_UGM3`` of the reference case's (the same tolerance as
our reproduction of the paper's reference mean). The sweep (money against
mean PM10 for each λ) is written beside the choice. Only optimization
scenarios are used.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ems_core import assess, dynamics, outputs, paths, report
from ems_core.profiles import Profile, get_profile
from ems_core.station import Provenance, Station, default_station

#: mean PM10 may exceed the reference's by at most this much (µg/m³): the ± 1 µg/m³
#: to which the default station reproduces the paper's reference mean
PM10_TOLERANCE_UGM3 = 1.0
#: λ candidates (€·m³/µg per step), from "air quality is free" to "always high airflow"
LAMBDA_GRID = (0.0, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 3e-4, 5e-4, 7e-4, 1e-3, 2e-3, 5e-3)
#: optimization scenarios the sweep runs on, per profile
N_TUNING = {"quick": 20, "paper": 300}


@dataclass(frozen=True)
class LambdaChoice:
    pm10_price: float
    reference_mean_pm10_ugm3: float
    target_mean_pm10_ugm3: float
    strategy: str
    n_scenarios: int
    sweep: list[dict]  # one row per λ: mean money cost, mean PM10, share of low-airflow steps


def with_pm10_price(station: Station, lam: float) -> Station:
    """The station with λ set, its provenance saying how it was chosen."""
    s = station.replace(objective__pm10_price_eur_m3_per_ug=float(lam))
    prov = dict(s.provenance)
    prov["objective.pm10_price_eur_m3_per_ug"] = Provenance(
        "choice",
        f"smallest λ of a sweep keeping mean PM10 within {PM10_TOLERANCE_UGM3} µg/m³ of the reference "
        "(ems_core.experiment.choose_pm10_price)",
    )
    return dataclasses.replace(s, provenance=prov)


def choose_pm10_price(
    station: Station,
    profile: Profile,
    optimization_braking: np.ndarray,
    *,
    strategy: str = "sdpo",
    executor: str = "process",
    cache_root: Path | None = None,
) -> LambdaChoice:
    """Sweep λ on optimization scenarios; keep the smallest that meets the PM10 target."""
    n = min(N_TUNING.get(profile.name, 100), len(optimization_braking))
    w = optimization_braking[:n]
    ref = float(dynamics.reference_case(station).mean_pm10_ugm3)
    target = ref + PM10_TOLERANCE_UGM3
    rows: dict[int, dict] = {}

    def evaluate(i: int) -> dict:
        if i not in rows:
            lam = LAMBDA_GRID[i]
            s = station.replace(objective__pm10_price_eur_m3_per_ug=float(lam))
            res = assess.assess(
                s, profile, w, [strategy], executor=executor, progress=False,
                cache_root=cache_root or paths.cache_dir(profile.name, "tuning"),
            )
            m = res.metrics[strategy]
            rows[i] = {
                "pm10_price": lam,
                "money_eur": float(m["cost_eur"].mean()),
                "mean_pm10_ugm3": float(m["mean_pm10_ugm3"].mean()),
                "low_airflow_share": float((res.controls[strategy][1] == 0).mean()),
            }
        return rows[i]

    # Mean PM10 decreases with λ (a dearer PM10 never buys less airflow), so bisect the
    # grid for the first λ that meets the target: log2(len(grid)) + 2 solves, not len(grid).
    lo, hi = 0, len(LAMBDA_GRID) - 1
    if evaluate(hi)["mean_pm10_ugm3"] > target:
        raise RuntimeError(f"no λ in {LAMBDA_GRID} brings mean PM10 under {target:.1f} µg/m³: extend LAMBDA_GRID")
    if evaluate(lo)["mean_pm10_ugm3"] <= target:
        hi = lo
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if evaluate(mid)["mean_pm10_ugm3"] <= target:
            hi = mid
        else:
            lo = mid
    chosen = LAMBDA_GRID[hi]
    sweep = [rows[i] for i in sorted(rows)]
    return LambdaChoice(chosen, ref, target, strategy, n, sweep)


def tuned_station(profile: str | Profile, station: Station | None = None) -> tuple[Station, LambdaChoice]:
    """The station with λ chosen by :func:`choose_pm10_price` (cached per station and profile)."""
    from ems_core.scenarios import load_or_make_sets

    profile = get_profile(profile) if isinstance(profile, str) else profile
    station = station or default_station()
    key = assess._digest(station.to_dict(), profile.name, profile.describe()["scenarios"], profile.describe()["sdp"],
                         LAMBDA_GRID, PM10_TOLERANCE_UGM3, N_TUNING)
    path = paths.cache_dir(profile.name, "tuning") / f"lambda_{key}.json"
    if path.is_file():
        choice = LambdaChoice(**json.loads(path.read_text()))
    else:
        opt, _ = load_or_make_sets(station, profile)
        choice = choose_pm10_price(station, profile, opt.braking_kwh)
        path.write_text(json.dumps(choice.__dict__, indent=2))
    return with_pm10_price(station, choice.pm10_price), choice


def run(
    profile: str | Profile,
    *,
    strategies=tuple(assess.STRATEGIES),
    executor: str = "process",
    n_workers: int | None = None,
    scheduler: str | None = None,
    station: Station | None = None,
) -> tuple[Station, assess.AssessmentResult, dict]:
    """Tune λ, run every strategy on the sealed assessment set, write the report."""
    from ems_core.scenarios import load_or_make_sets

    profile = get_profile(profile) if isinstance(profile, str) else profile
    station, choice = tuned_station(profile, station)
    opt, sealed = load_or_make_sets(station, profile)
    caps = {"mpc": profile.assess.n_mpc_scenarios, "perfect_foresight": profile.assess.n_foresight_scenarios}
    res = assess.assess(
        station, profile, sealed.braking_kwh, strategies, executor=executor, n_workers=n_workers,
        scheduler=scheduler, n_scenarios=caps,
    )
    out = paths.figures_dir(profile.name)
    meta = {
        "profile": profile.name,
        "n_assessment": sealed.n,
        "n_optimization": opt.n,
        "seed": profile.scenarios.seed,
        "pm10_price": choice.pm10_price,
        "caps": caps,
        "profile_settings": profile.describe(),
    }
    outputs.write_table(out / "pm10_price_sweep", choice.sweep)
    outputs.write_json(out / "pm10_price_choice.json", choice.__dict__, profile=profile.name)
    export_dir = paths.BUILD_DIR / profile.name / "exports"
    data = report.write_all(station, res, out, meta, export_dir=export_dir)
    return station, res, data
