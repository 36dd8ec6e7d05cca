"""Calibrating the braking generator on what the paper publishes about SDPO (Table I).

The event median and the receptivity spread are chosen so that SDPO, run through a
profile's whole pipeline, reproduces the paper's four SDPO figures; docs/braking.md.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from ems_core import assess, paper, paths, progress, tuning
from ems_core.profiles import Profile
from ems_core.calibration import round_significant
from ems_core.station import Provenance, Station

#: generator parameters the calibration moves, with their bounds
FREE = {"event_median_kwh": (0.3, 3.0), "receptivity_sd": (0.02, 0.8)}
#: the fixed start of every calibration (never the file's current values, so that a rerun
#: reproduces its result): the neighbourhood where SDPO's savings are of the paper's size
START = {"event_median_kwh": 1.0, "receptivity_sd": 0.3}
#: calibrated values are rounded to this many significant digits, finer than the sampling
#: error of SDPO's mean saving on the evaluation subsample
SIGNIFICANT_DIGITS = 4
#: relative finite-difference step: several times the noise of one SDPO day in the mean
DIFF_STEP = 0.03
#: stop when a step moves the parameters by less than this, relatively: far below the
#: sampling error of the targets themselves on the evaluation subsample
X_TOL = 2e-3
#: the evaluation stream of the profile's seed (0 and 1 are the optimization and assessment sets)
EVALUATION_SPAWN_KEY = (2,)
#: evaluation scenarios per trial (the documented subsample)
N_EVALUATION = {"quick": 20, "paper": 300}


def targets() -> dict[str, float]:
    """SDPO in the paper's Table I: money and energy savings, mean and standard deviation."""
    (m, ms), (e, es) = paper.TABLE_I["sdpo"]["money"], paper.TABLE_I["sdpo"]["energy"]
    return {"money_mean_eur": m, "money_std_eur": ms, "energy_mean_kwh": e, "energy_std_kwh": es}


@dataclass
class BrakingCalibration:
    """The calibrated station, its parameters, SDPO's figures at the solution, and every trial."""
    station: Station  # the calibrated station (λ as it came in)
    parameters: dict[str, float]
    achieved: dict[str, float]  # SDPO's four figures at the solution
    targets: dict[str, float]
    residuals: dict[str, float]  # achieved − target
    trials: list[dict] = field(default_factory=list)  # every evaluation, in order
    n_evaluation: int = 0
    pm10_price: float = 0.0
    seconds: float = 0.0

    def as_dict(self) -> dict:
        """The record stored in the station file (without the station)."""
        d = dataclasses.asdict(self)
        d.pop("station")
        return d


def evaluation_braking(station: Station, profile: Profile, n: int) -> np.ndarray:
    """``n`` evaluation scenarios (kWh per step, shape (n, T+1)), from a stream independent of both sealed sets."""
    from ems_core.scenarios import generate_braking

    seq = np.random.SeedSequence(profile.scenarios.seed, spawn_key=EVALUATION_SPAWN_KEY)
    return generate_braking(station, n, np.random.default_rng(seq))


def sdpo_figures(station: Station, profile: Profile, n_evaluation: int, *, executor: str = "process",
                 cache_root: Path | None = None) -> dict[str, float]:
    """SDPO's money (€) and energy (kWh) savings against the reference on the evaluation scenarios.

    Their means and standard deviations, by name.
    """
    w = evaluation_braking(station, profile, n_evaluation)
    res = assess.assess(station, profile, w, ["reference", "sdpo"], executor=executor, progress=False,
                        cache_root=cache_root)
    money = res.metrics["sdpo"]["cost_eur"] - res.metrics["reference"]["cost_eur"]
    energy = res.metrics["sdpo"]["energy_kwh"] - res.metrics["reference"]["energy_kwh"]
    return {"money_mean_eur": float(money.mean()), "money_std_eur": float(money.std(ddof=1)),
            "energy_mean_kwh": float(energy.mean()), "energy_std_kwh": float(energy.std(ddof=1))}


def with_braking(station: Station, parameters: dict[str, float], source: str | None = None) -> Station:
    """The station with some ``braking`` fields set, marked "calibrated" from ``source`` if given."""
    st = station.replace(**{f"braking__{k}": float(v) for k, v in parameters.items()})
    if source is None:
        return st
    prov = dict(st.provenance)
    for k in parameters:
        prov[f"braking.{k}"] = Provenance("calibrated", source)
    return dataclasses.replace(st, provenance=prov)


def calibrate_braking(station: Station, profile: Profile, *, n_evaluation: int | None = None,
                      executor: str = "process", max_trials: int = 12) -> BrakingCalibration:
    """Least squares of the generator's free parameters on SDPO's four Table I figures.

    Parameters
    ----------
    n_evaluation : int, optional
        Evaluation scenarios per trial; default :data:`N_EVALUATION` of the profile.
    max_trials : int
        Solver iterations at most.
    """
    t0 = time.perf_counter()
    n_eval = n_evaluation or N_EVALUATION.get(profile.name, 100)
    tuned, choice = tuning.tuned_station(profile, station, executor=executor)
    tgt = targets()
    names = list(FREE)
    trials: list[dict] = []
    residual = _residual(tuned, profile, n_eval, executor, tgt, trials)
    x0 = np.array([START[k] for k in names])
    lo, hi = np.array([FREE[k][0] for k in names]), np.array([FREE[k][1] for k in names])
    with tempfile.TemporaryDirectory(prefix="ems-braking-calibration-") as scratch, paths.temporary_build_dir(scratch):
        # each trial's scenario sets, laws and value functions are throw-away: kept out of build/
        sol = least_squares(residual, np.clip(x0, lo, hi), bounds=(lo, hi), diff_step=DIFF_STEP, x_scale="jac",
                            xtol=X_TOL, max_nfev=max_trials)
    best = {k: round_significant(float(v), SIGNIFICANT_DIGITS) for k, v in zip(names, sol.x)}
    with tempfile.TemporaryDirectory(prefix="ems-braking-calibration-") as scratch, paths.temporary_build_dir(scratch):
        residual(np.array([best[k] for k in names]))  # the rounded values, evaluated: what the file will hold
    achieved = trials[-1]
    source = (f"calibrated: SDPO on {n_eval} evaluation scenarios of the {profile.name} profile reproduces the paper's "
              "Table I SDPO savings (ems_core.braking_calibration; docs/braking.md)")
    calibrated = with_braking(station, best, source)
    result = BrakingCalibration(
        calibrated, best, {k: achieved[k] for k in tgt}, tgt, {k: achieved[k] - tgt[k] for k in tgt},
        trials, n_eval, choice.pm10_price, time.perf_counter() - t0,
    )
    record = {k: v for k, v in result.as_dict().items() if k != "seconds"}
    record.update(profile=profile.name, free=list(FREE), start=START, evaluation_spawn_key=list(EVALUATION_SPAWN_KEY),
                  solver="scipy.optimize.least_squares (trf)", diff_step=DIFF_STEP)
    result.station = dataclasses.replace(calibrated, calibration={**calibrated.calibration, "braking": record})
    return result


def _residual(tuned: Station, profile: Profile, n_eval: int, executor: str, tgt: dict[str, float], trials: list[dict]):
    """The residuals of SDPO's four figures at ``x`` against the targets, relative; each evaluation noted in ``trials``."""
    names = list(FREE)
    scale = np.array([abs(v) for v in tgt.values()])

    def residual(x: np.ndarray) -> np.ndarray:
        params = dict(zip(names, map(float, x)))
        got = sdpo_figures(with_braking(tuned, params), profile, n_eval, executor=executor)
        r = (np.array([got[k] for k in tgt]) - np.array(list(tgt.values()))) / scale
        trials.append({**params, **got, "cost": float(0.5 * r @ r)})
        progress.note(f"braking calibration, trial {len(trials)}: "
                      + ", ".join(f"{k} = {v:.4g}" for k, v in params.items())
                      + f" -> SDPO {got['money_mean_eur']:.1f} ± {got['money_std_eur']:.2f} €, "
                        f"{got['energy_mean_kwh']:.0f} ± {got['energy_std_kwh']:.1f} kWh")
        return r

    return residual
