"""Choosing λ, the price of PM10 discomfort (€·m³/µg per step), by a stated rule.

The paper fixed λ "by trial and error" and ended with optimized strategies whose
mean PM10 is close to the reference's (Table I and §V-A, in :mod:`ems_core.paper`):
comparable air quality. In our model PM10 does not depend on the battery or on
braking recovery (the paper's footnote: generation is not reduced by recovery), and
more airflow never raises it, so no strategy can end below the reference's
mean: a low-airflow step costs air quality, little when c is near c^o (at
night), much at rush hour. We therefore make the paper's choice explicit: λ is
the smallest value on a grid for which SDPO's mean PM10 over optimization
scenarios stays within ``PM10_TOLERANCE_UGM3`` of the reference case's (the
same tolerance as our reproduction of the paper's reference mean). The sweep
(money against mean PM10 for each λ) is kept beside the choice. Only
optimization scenarios are used.

The choice is cached as JSON, keyed on the station, the profile's scenario and
grid settings, the rule's constants and the code it runs: this module's and the
swept strategy's, its solver, laws, online policy and the runner
(:func:`ems_core.assess.strategy_code`, as the assessment's chunks are keyed).
It is written atomically, with the λ grid it was chosen on and a checksum of its
content; on read, a file that cannot be read, whose checksum does not match
(an edit), or whose λ is not a number of the grid it records, is recomputed, with
a note naming it: a cached λ is one the rule chose, or none.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ems_core import assess, dynamics, fingerprint, outputs, paths, progress
from ems_core.calibration import ACCEPTED_TOLERANCE
from ems_core.profiles import Profile, get_profile
from ems_core.station import Provenance, Station, default_station

#: mean PM10 may exceed the reference's by at most this much (µg/m³): the tolerance
#: to which the default station reproduces the paper's reference mean
PM10_TOLERANCE_UGM3 = ACCEPTED_TOLERANCE.mean_pm10_ugm3
#: λ candidates (€·m³/µg per step), from "air quality is free" to "always high airflow"
LAMBDA_GRID = (0.0, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 3e-4, 5e-4, 7e-4, 1e-3, 2e-3, 5e-3)
#: optimization scenarios the sweep runs on, per profile
N_TUNING = {"quick": 20, "paper": 300}
#: the strategy whose sweep chooses λ
STRATEGY = "sdpo"
#: the layout of a cached choice (format, choice, lambda_grid, checksum)
CHOICE_FORMAT = "ems-subway/lambda-choice/1"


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
        "(ems_core.tuning.choose_pm10_price)",
    )
    return dataclasses.replace(s, provenance=prov)


def choose_pm10_price(
    station: Station,
    profile: Profile,
    optimization_braking: np.ndarray,
    *,
    strategy: str = STRATEGY,
    executor: str = "process",
    n_workers: int | None = None,
    scheduler: str | None = None,
    cache_root: Path | None = None,
) -> LambdaChoice:
    """Sweep λ on optimization scenarios; keep the smallest that meets the PM10 target."""
    n = min(N_TUNING.get(profile.name, 100), len(optimization_braking))
    w = optimization_braking[:n]
    ref = float(dynamics.reference_case(station).mean_pm10_ugm3)
    target = ref + PM10_TOLERANCE_UGM3
    rows: dict[int, dict] = {}
    max_evals = 2 + int(np.ceil(np.log2(len(LAMBDA_GRID))))

    def evaluate(i: int) -> dict:
        if i not in rows:
            lam = LAMBDA_GRID[i]
            progress.note(f"λ sweep: {strategy} at λ = {lam:g} on {n} optimization scenarios "
                          f"(evaluation {len(rows) + 1} of at most {max_evals})")
            s = station.replace(objective__pm10_price_eur_m3_per_ug=float(lam))
            res = assess.assess(
                s, profile, w, [strategy], executor=executor, n_workers=n_workers, scheduler=scheduler,
                progress=False, cache_root=cache_root or paths.cache_dir(profile.name, "tuning"),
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


def choice_key(station: Station, profile: Profile, strategy: str = STRATEGY) -> str:
    """Everything the λ choice depends on: station, scenario and grid settings, the rule, the code.

    The code is this module's closure and the swept strategy's (:func:`ems_core.assess.strategy_code`):
    the runner imports a strategy's builder by name, so the first alone misses the solver, its
    kernels, the laws and the online policy that the sweep runs.
    """
    d = profile.describe()
    return fingerprint.digest(station.to_dict(), profile.name, d["scenarios"], d["sdp"], LAMBDA_GRID,
                              PM10_TOLERANCE_UGM3, N_TUNING, strategy, fingerprint.code_digest("ems_core.tuning"),
                              assess.strategy_code(strategy))


def _checksum(record: dict) -> str:
    return fingerprint.digest({k: v for k, v in record.items() if k != "checksum"}, length=64)


def _check_choice(record) -> tuple[LambdaChoice | None, str]:
    """(the choice a cached record holds, "") or (None, what is wrong with it)."""
    if not isinstance(record, dict) or record.get("format") != CHOICE_FORMAT:
        return None, f"not a λ choice of format {CHOICE_FORMAT!r}"
    if record.get("checksum") != _checksum(record):
        return None, "its content does not match its checksum (edited?)"
    grid = record.get("lambda_grid")
    if grid != list(LAMBDA_GRID):
        return None, f"chosen on the λ grid {grid}, not {list(LAMBDA_GRID)}"
    try:
        choice = LambdaChoice(**record["choice"])
    except (KeyError, TypeError) as e:
        return None, f"its choice is incomplete ({type(e).__name__}: {e})"
    lam = choice.pm10_price
    if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam not in grid:
        return None, f"its λ {lam!r} is not a value of the grid it records"
    return choice, ""


def _read_choice(path: Path) -> LambdaChoice | None:
    """The cached choice at ``path``, or None (absent; or damaged, edited or off the grid: said on stderr)."""
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (ValueError, OSError) as e:  # not JSON, not UTF-8, unreadable
        choice, why = None, f"unreadable ({type(e).__name__})"
    else:
        choice, why = _check_choice(record)
    if choice is None:
        progress.note(f"the cached λ choice {path} is {why}; recomputing it")
    return choice


def _write_choice(path: Path, choice: LambdaChoice) -> None:
    record = {"format": CHOICE_FORMAT, "choice": dataclasses.asdict(choice), "lambda_grid": list(LAMBDA_GRID)}
    record["checksum"] = _checksum(record)
    text = json.dumps(record, indent=2)
    outputs.write_text(path, text)


def tuned_station(profile: str | Profile, station: Station | None = None, *, executor: str = "process",
                  n_workers: int | None = None, scheduler: str | None = None) -> tuple[Station, LambdaChoice]:
    """The station with λ chosen by :func:`choose_pm10_price` (cached, see the module docstring)."""
    from ems_core.scenarios import load_or_make_sets

    profile = get_profile(profile) if isinstance(profile, str) else profile
    station = station or default_station()
    path = paths.cache_dir(profile.name, "tuning") / f"lambda_{choice_key(station, profile)}.json"
    choice = _read_choice(path)
    if choice is None:
        progress.note(f"choosing λ: scenario sets and SDPO sweeps ({profile.name} profile)")
        opt, _ = load_or_make_sets(station, profile)
        choice = choose_pm10_price(station, profile, opt.braking_kwh, executor=executor, n_workers=n_workers,
                                   scheduler=scheduler)
        _write_choice(path, choice)
        progress.note(f"λ = {choice.pm10_price:g} €·m³/µg per step")
    return with_pm10_price(station, choice.pm10_price), choice
