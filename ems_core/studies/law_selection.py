"""The model-selection study of the braking laws: which log-AR(1) form, which forecast statistic.

:func:`compare_forms` and :func:`compare_forecasts` measure the choices
:data:`~ems_core.laws.fitted.OPTIMIZER_CENTRED` and :data:`~ems_core.laws.fitted.FORECAST_STATISTIC`
out of sample, on the held-out part of the optimization set. docs/laws.md, "Choosing a law's options".
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ems_core.laws import MEDIAN_SEED, OPTIMIZER_CENTRED, LogAR1, fit_log_ar1, holdout_split
from ems_core.scenarios import ScenarioSet, require_optimization


def one_step_scores(law: LogAR1, held_out: ScenarioSet) -> dict[str, float]:
    """One-step-ahead errors of ``law`` on held-out scenarios (of the optimization set).

    ``mse_kwh2``: of the conditional mean E[W_t | W_{t-1}] over every pair (t-1, t) where step t
    has braking in some scenario (zero rule included); ``mse_log``: of the conditional mean of
    log W_t (``a log w + mean z_t``) over pairs of positive values.
    """
    require_optimization(held_out)
    W = held_out.braking_kwh
    pred = law.one_step_mean(W)
    cols = law.p_on[1:] > 0
    err = (pred - W[:, 1:])[:, cols]
    pair = (W[:, :-1] > 0) & (W[:, 1:] > 0)
    tt = np.nonzero(pair)[1] + 1
    mean_z = np.array([law.residuals(t).mean() if law.residuals(t).size else np.nan for t in range(law.n_steps + 1)])
    lp = np.log(W[:, :-1][pair])
    lc = np.log(W[:, 1:][pair])
    el = lc - (law.a * lp + mean_z[tt])
    el = el[np.isfinite(el)]
    return {"mse_kwh2": float(np.mean(err**2)), "mse_log": float(np.mean(el**2)), "n_pairs": int(err.size),
            "n_positive_pairs": int(el.size)}


def compare_forms(opt_set: ScenarioSet, holdout_fraction: float = 0.2) -> dict[str, Any]:
    """Uncentred against centred fit: a, and one-step scores on a held-out part of the optimization set."""
    fit_part, held = holdout_split(opt_set, holdout_fraction)
    out: dict[str, Any] = {"holdout_fraction": holdout_fraction, "n_fit": fit_part.n, "n_held_out": held.n}
    for name, centred in (("uncentred", False), ("centred", True)):
        law = fit_log_ar1(fit_part, centred=centred)
        out[name] = {"a": law.a, "a_stderr": law.a_stderr, **one_step_scores(law, held)}
    out["better_on_mse_kwh2"] = "centred" if out["centred"]["mse_kwh2"] < out["uncentred"]["mse_kwh2"] else "uncentred"
    out["better_on_mse_log"] = "centred" if out["centred"]["mse_log"] < out["uncentred"]["mse_log"] else "uncentred"
    return out


def compare_forecasts(opt_set: ScenarioSet, horizon: int, *, holdout_fraction: float = 0.2, origin_every: int = 10,
                      n_held_out: int = 200, n_paths: int = 400, centred: bool = OPTIMIZER_CENTRED,
                      seed: int = MEDIAN_SEED) -> dict[str, Any]:
    """Mean against median forecast on held-out optimization scenarios, per lead 1..horizon.

    From origins every ``origin_every`` steps (where step t+1 can have braking), both forecasts
    of W_{t+1..t+h} from the observed W_t are scored against the realized values: MSE and MAE
    per lead, and the error of the horizon total (the energy the battery could store). The
    median comes from ``n_paths`` simulated paths per start. ``"profile"``, the per-step mean
    of the fit part whatever W_t (a = 0), is a reference outside the mean/median verdict.
    """
    fit_part, held = holdout_split(opt_set, holdout_fraction)
    law = fit_log_ar1(fit_part, centred=centred)
    W = held.braking_kwh[:n_held_out]
    T = law.n_steps
    rng = np.random.default_rng(seed)
    profile = fit_part.braking_kwh.mean(axis=0)
    errs = {"mean": [], "median": [], "profile": []}
    tot = {"mean": [], "median": [], "profile": [], "realized": []}
    for t in range(0, T - horizon + 1, origin_every):
        if law.p_on[t + 1 : t + horizon + 1].max() == 0:
            continue
        real = W[:, t + 1 : t + horizon + 1]
        mean_fc = law.forecast_mean(t, W[:, t], horizon)
        med_fc = np.median(law.simulate_paths(t, W[:, t], horizon, n_paths, rng), axis=1)
        prof_fc = np.broadcast_to(profile[t + 1 : t + horizon + 1], real.shape)
        for k, fc in (("mean", mean_fc), ("median", med_fc), ("profile", prof_fc)):
            errs[k].append(fc - real)
            tot[k].append(fc.sum(axis=1))
        tot["realized"].append(real.sum(axis=1))
    out: dict[str, Any] = {"horizon": horizon, "origin_every": origin_every, "n_held_out": int(W.shape[0]),
                           "n_paths_median": n_paths, "centred": centred}
    real_tot = np.concatenate(tot["realized"])
    for k in ("mean", "median", "profile"):
        e = np.concatenate(errs[k], axis=0)
        et = np.concatenate(tot[k]) - real_tot
        out[k] = {"mse_by_lead": (e**2).mean(axis=0).tolist(), "mae_by_lead": np.abs(e).mean(axis=0).tolist(),
                  "mse": float((e**2).mean()), "mae": float(np.abs(e).mean()),
                  "total_bias_kwh": float(et.mean()), "total_rmse_kwh": float(np.sqrt((et**2).mean()))}
    out["better_on_mse"] = "mean" if out["mean"]["mse"] < out["median"]["mse"] else "median"
    out["better_on_total_rmse"] = "mean" if out["mean"]["total_rmse_kwh"] < out["median"]["total_rmse_kwh"] else "median"
    return out
