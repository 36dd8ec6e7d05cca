"""What notebook 02 records beside its own cells: the sealed sets, the checks of the laws' options.

:func:`prepare` draws and checks the two sealed sets, :func:`select_form` and
:func:`select_forecast` run the measurements that must agree with the options of
:mod:`ems_core.laws`, :func:`write_record` writes ``braking_laws.json``; the rest are the
statistics the figures show. docs/braking.md and docs/laws.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ems_core import laws, outputs, scenarios
from ems_core.laws import LogAR1
from ems_core.profiles import Profile, get_profile
from ems_core.scenarios import ScenarioSet
from ems_core.station import Station
from ems_core.studies import law_selection

#: the log-AR(1) form the optimizers use (:data:`ems_core.laws.OPTIMIZER_CENTRED`)
FORM_USED = "centred" if laws.OPTIMIZER_CENTRED else "uncentred"
FORMS = ("uncentred", "centred")


@dataclass(frozen=True)
class BrakingSets:
    """The profile's two sealed sets, the key of the cached copies, and how long drawing them took."""

    station: Station
    profile: Profile
    opt: ScenarioSet
    ass: ScenarioSet
    sets_key: str  # the key of the cached sets the optimizers read
    generation_s: float


def prepare(station: Station, profile: str | Profile) -> BrakingSets:
    """Draw both sealed sets (timed) and check them against the cached sets the optimizers read.

    Raises
    ------
    RuntimeError
        If a cached set is not the set the generator draws now.
    """
    prof = get_profile(profile) if isinstance(profile, str) else profile
    t0 = time.perf_counter()
    opt, ass = scenarios.make_sets(station, prof.scenarios)
    generation_s = time.perf_counter() - t0
    cached_opt, cached_ass = scenarios.load_or_make_sets(station, prof)  # what the optimizers will read
    for fresh, cached in ((opt, cached_opt), (ass, cached_ass)):
        if fresh.braking_kwh.tobytes() != cached.braking_kwh.tobytes():
            raise RuntimeError(f"the cached {fresh.role} set ({cached.key}) is not the set the generator draws now")
    return BrakingSets(station, prof, opt, ass, cached_opt.key, generation_s)


def set_statistics(sets: BrakingSets) -> dict[str, dict]:
    """Daily braking of each set and its share of service steps without braking.

    By role, :func:`ems_core.scenarios.summary` (kWh, shares).
    """
    return {s.role: scenarios.summary(s, sets.station.inputs.trains_per_h) for s in (sets.opt, sets.ass)}


def select_form(opt: ScenarioSet) -> dict:
    """Uncentred against centred fit, scored one step ahead on a held-out part of the optimization set.

    It returns :func:`ems_core.studies.law_selection.compare_forms`: each form's a and held-out
    errors (kWh², log).

    Raises
    ------
    RuntimeError
        If the measurement contradicts :data:`ems_core.laws.OPTIMIZER_CENTRED`.
    """
    forms = law_selection.compare_forms(opt)
    if not forms["better_on_mse_kwh2"] == forms["better_on_mse_log"] == FORM_USED:
        raise RuntimeError(f"the measurement contradicts laws.OPTIMIZER_CENTRED: better on kWh² "
                           f"{forms['better_on_mse_kwh2']}, on log W {forms['better_on_mse_log']}")
    return forms


def form_rows(forms: dict) -> list[dict]:
    """The held-out comparison of :func:`select_form`, one row a form.

    Its columns: ``form``, ``a``, ``held_out_mse_kwh2`` (kWh²) and ``held_out_mse_log``.
    """
    return [{"form": name, "a": forms[name]["a"], "held_out_mse_kwh2": forms[name]["mse_kwh2"],
             "held_out_mse_log": forms[name]["mse_log"]} for name in FORMS]


def select_forecast(opt: ScenarioSet, horizon: int) -> dict:
    """Mean, median and per-step profile forecasts over the MPC ``horizon`` (steps), scored on held-out scenarios.

    It returns :func:`ems_core.studies.law_selection.compare_forecasts` (errors in kWh and kWh²)
    and ``seconds``, the time the comparison took (s).

    Raises
    ------
    RuntimeError
        If the measurement contradicts :data:`ems_core.laws.FORECAST_STATISTIC`.
    """
    t0 = time.perf_counter()
    fc = law_selection.compare_forecasts(opt, horizon)
    seconds = time.perf_counter() - t0
    if not fc["better_on_mse"] == fc["better_on_total_rmse"] == laws.FORECAST_STATISTIC:
        raise RuntimeError(f"the measurement contradicts laws.FORECAST_STATISTIC: better on MSE {fc['better_on_mse']}, "
                           f"on the horizon total {fc['better_on_total_rmse']}")
    return fc | {"seconds": seconds}


def forecast_rows(fc: dict) -> list[dict]:
    """The forecast comparison of :func:`select_forecast`, one row a statistic.

    Its columns: ``statistic``, ``rmse_kwh``, ``mae_kwh``, ``horizon_total_bias_kwh``, ``horizon_total_rmse_kwh``.
    """
    return [{"statistic": k, "rmse_kwh": float(np.sqrt(fc[k]["mse"])), "mae_kwh": fc[k]["mae"],
             "horizon_total_bias_kwh": fc[k]["total_bias_kwh"], "horizon_total_rmse_kwh": fc[k]["total_rmse_kwh"]}
            for k in ("mean", "median", "profile")]


def write_record(sets: BrakingSets, out_dir: str | Path, *, fits: dict[str, LogAR1], forms: dict, kmeans: dict,
                 forecasts: dict) -> Path:
    """Write ``braking_laws.json``, what notebook 02 found, into ``out_dir``, and return its path.

    Parameters
    ----------
    fits : dict of LogAR1
        Both forms fitted on the whole optimization set, by name (``uncentred``, ``centred``).
    forms, forecasts : dict
        What :func:`select_form` and :func:`select_forecast` returned.
    kmeans : dict
        The k-means law's ``n_atoms``, ``max_abs_step_mean_error_kwh`` (kWh) and ``seconds`` (s).
    """
    law = fits[FORM_USED]
    reduced = {k: {m: forecasts[k][m] for m in ("mse", "mae", "total_bias_kwh", "total_rmse_kwh")}
               for k in ("mean", "median", "profile")}
    record = {
        "a": {name: {"a": f.a, "stderr": f.a_stderr, "n_pairs": f.n_pairs} for name, f in fits.items()},
        "a_used": law.a,
        "form_used": FORM_USED,
        "holdout_comparison": forms,
        "forecast_statistic_used": laws.FORECAST_STATISTIC,
        "forecast_comparison": {k: v for k, v in forecasts.items() if k not in ("mean", "median", "seconds")} | reduced,
        "zero_rule": {"prior_count": laws.PRIOR_COUNT, "min_pairs": laws.MIN_PAIRS,
                      "steps_with_fallback_residuals": int(law.residual_fallback.sum())},
        "scenario_statistics": set_statistics(sets),
        "kmeans": kmeans,
        "generation_s": sets.generation_s,
        "forecast_comparison_s": forecasts["seconds"],
        "counts": {"optimization": sets.opt.n, "assessment": sets.ass.n, "n_steps": sets.opt.n_steps},
        "seeds": {"root": sets.profile.scenarios.seed, "optimization_spawn_key": list(sets.opt.spawn_key),
                  "assessment_spawn_key": list(sets.ass.spawn_key), "sets_key": sets.sets_key},
        "generator": {k: v for k, v in sets.opt.generator.items() if k != "trains_per_h"},
    }
    return outputs.write_json(Path(out_dir) / "braking_laws.json", record, profile=sets.profile.name,
                              station=sets.station.name)


# -- the statistics beside the laws' figures ---------------------------------------------


def log_autocorrelation(opt: ScenarioSet, max_lag: int = 10) -> dict[str, np.ndarray]:
    """Autocorrelation of log W over pairs of positive values, at lags 1 to ``max_lag`` (steps).

    Returns
    -------
    dict of ndarray
        ``lag``; ``raw``, of log W as it is (what the uncentred fit sees); ``centred``, of log W
        minus its per-step mean over positive values (what the centred fit sees).
    """
    W = opt.braking_kwh
    pos = W > 0
    logw = np.where(pos, np.log(np.where(pos, W, 1.0)), 0.0)
    cnt = pos.sum(axis=0)
    m = np.where(cnt > 0, logw.sum(axis=0) / np.maximum(cnt, 1), 0.0)
    out = {"lag": np.arange(1, max_lag + 1), "raw": np.empty(max_lag), "centred": np.empty(max_lag)}
    for k in range(1, max_lag + 1):
        both = pos[:, :-k] & pos[:, k:]
        x, y = logw[:, :-k][both], logw[:, k:][both]
        out["raw"][k - 1] = (x @ y) / np.sqrt((x @ x) * (y @ y))  # uncentred: about the origin
        tt = np.nonzero(both)[1]
        xc, yc = x - m[:-k][tt], y - m[k:][tt]
        out["centred"][k - 1] = (xc @ yc) / np.sqrt((xc @ xc) * (yc @ yc))
    return out


def residuals_standardized(law: LogAR1) -> np.ndarray:
    """Residuals z_t minus their step's mean, pooled over steps with memory, divided by their std (no unit).

    Steps with fallback residuals are left out.
    """
    parts = []
    for t in range(1, law.n_steps + 1):
        z = law.residuals(t)
        if z.size >= 2 and not law.residual_fallback[t]:
            parts.append(z - z.mean())
    z = np.concatenate(parts)
    return z / z.std()


def empirical_conditional_mean(opt: ScenarioSet, t: int, n_bins: int = 8) -> dict[str, np.ndarray]:
    """Mean of W_t over scenarios binned by W_{t-1}, with standard errors.

    Parameters
    ----------
    n_bins : int
        Quantile bins of the positive values of W_{t-1}, after the bin of zero.

    Returns
    -------
    dict of ndarray
        ``w_prev`` (kWh, 0 then each bin's mean), ``mean`` and ``se`` of W_t in each bin (kWh).
    """
    prev, cur = opt.braking_kwh[:, t - 1], opt.braking_kwh[:, t]
    pos = prev > 0
    edges = np.quantile(prev[pos], np.linspace(0, 1, n_bins + 1))
    idx = np.clip(np.searchsorted(edges, prev[pos], side="left") - 1, 0, n_bins - 1)
    centre = np.array([prev[pos][idx == b].mean() for b in range(n_bins)])
    mean = np.array([cur[pos][idx == b].mean() for b in range(n_bins)])
    se = np.array([cur[pos][idx == b].std(ddof=1) / np.sqrt((idx == b).sum()) for b in range(n_bins)])
    return {"w_prev": np.concatenate([[0.0], centre]), "mean": np.concatenate([[cur[~pos].mean()], mean]),
            "se": np.concatenate([[cur[~pos].std(ddof=1) / np.sqrt((~pos).sum())], se])}


#: a cumulative probability counts as reaching a quantile level within this much: the round-off of a
#: cumulative sum of at most a few dozen probabilities that sum to 1
CDF_ATOL = 1e-12


def discrete_quantiles(atoms_kwh, probs, levels) -> np.ndarray:
    """Quantiles of one discrete law per step: the smallest atom of positive probability whose cumulative
    probability reaches each level.

    Parameters
    ----------
    atoms_kwh, probs : array_like, shape (n, K)
        Each row a law: atoms in ascending order and their probabilities.
    levels : sequence of float
        Levels in [0, 1].

    Returns
    -------
    ndarray, shape (len(levels), n)
        The inverse of each row's distribution function at each level (kWh).
    """
    a, p = np.asarray(atoms_kwh, dtype=float), np.asarray(probs, dtype=float)
    cdf = np.cumsum(p, axis=1)
    cdf /= cdf[:, -1:]  # exactly 1 from the last atom of positive probability on: it reaches every level
    lv = np.asarray(levels, dtype=float)
    if lv.ndim != 1 or ((lv < 0) | (lv > 1)).any():
        raise ValueError(f"quantile levels must be a list of numbers in [0, 1], got {levels!r}")
    k = np.argmax((cdf[None, :, :] >= lv[:, None, None] - CDF_ATOL) & (p[None, :, :] > 0), axis=2)
    return np.take_along_axis(a[None, :, :].repeat(lv.size, axis=0), k[:, :, None], axis=2)[:, :, 0]


def zero_probability(atoms_kwh, probs) -> np.ndarray:
    """Probability of no braking at each step of a discrete law, the mass of its zero atoms."""
    return np.where(np.asarray(atoms_kwh) == 0.0, np.asarray(probs, dtype=float), 0.0).sum(axis=1)
