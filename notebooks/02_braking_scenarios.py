# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% tags=["parameters"]
profile = "quick"  # papermill: "quick" or "paper"
station = None  # papermill: a station TOML file; None: the shipped station

# %% [markdown]
# # 2. Braking-energy scenarios and the laws the optimizers use
#
# This notebook reproduces §V-A ("Braking energy scenarios for algorithms design"),
# §V-B1 (the log-AR(1) forecast) and §V-C (μ_of by k-means, μ_on by the AR(1), f^w for
# SDPA) of Rigaut et al. The paper's generating rule is not public; ours is described in
# `docs/braking.md`: on each 2-minute step a Poisson number of braking events with mean
# $n_t\Delta$, each of lognormal energy, the step's total scaled by a slowly varying line
# receptivity $e^{X_t}$, $X_{t+1} = a X_t + \sigma\,\varepsilon$. Its parameters live in the
# station file with their provenance; two of them are calibrated on the paper's SDPO results.
#
# Two **sealed** sets are drawn from independent streams (`SeedSequence(seed).spawn(2)`):
# the optimization set, the only one the laws below may see, and the assessment set,
# kept for the out-of-sample comparison of the strategies. The fitting functions refuse
# an assessment set (`SealedSetError`), by code, not by convention.

# %%
import time

import numpy as np
import pandas as pd

from ems_core import laws, outputs, paths
from ems_core.plots import scenarios as plots
from ems_core.station import station_from
from ems_core.studies import braking

st = station_from(station)
FIG = paths.figures_dir(profile, st.run_tag)
S = braking.prepare(st, profile)  # both sealed sets, checked against the cached ones the optimizers read
opt, ass = S.opt, S.ass
print(f"{opt.n:,} optimization + {ass.n:,} assessment scenarios of {opt.n_steps + 1} steps "
      f"generated in {S.generation_s:.2f} s (seed {S.profile.scenarios.seed})")

# %% [markdown]
# ## The generator, calibrated on the paper's SDPO savings
#
# The paper gives its braking rule only as "calibrated on realistic data". What it does publish is
# SDPO's outcome (Table I). The generator's event median and receptivity spread are calibrated so that
# SDPO, run through the paper profile's whole pipeline, reproduces those four figures
# (`python -m ems_core calibrate-braking`, `docs/braking.md`). The record, with every trial, is kept in
# the station file; everything else in Table I is a held-out check (notebook 05). A station file
# without a braking calibration record (a user's own) shows nothing here.

# %%
cal = st.calibration.get("braking")
if cal:
    plots.save_braking_calibration(cal, FIG)
    print(", ".join(f"{k} = {v:g}" for k, v in cal["parameters"].items()), f"({len(cal['trials'])} trials, "
          f"{cal['n_evaluation']} evaluation scenarios, λ = {cal['pm10_price']:g})")
pd.DataFrame({"target": cal["targets"], "achieved": cal["achieved"], "residual": cal["residuals"]}) if cal else None

# %% [markdown]
# ## The braking scenarios (the paper's Figure "Braking energy scenarios")
#
# A few scenarios of each set over the day, as a braking power (energy per step / Δ).
# No braking from 01:15 to 05:30 (no trains), bursts at the morning and evening peaks.

# %%
plots.save_scenario_sample(opt, ass, st.dt_h, FIG);

# %% [markdown]
# ## Daily braking energy
#
# The two sets come from the same rule, so their distributions agree, while they share no
# scenario (tests/test_scenarios.py): the daily energy of each set, and the share of service
# steps (trains running) without any braking.

# %% tags=["nbval-check-output"]
plots.save_daily_energy(opt, ass, FIG)
pd.DataFrame(braking.set_statistics(S)).T[["n", "daily_kwh_mean", "daily_kwh_std", "zero_share_service_steps"]]

# %% [markdown]
# ## The log-AR(1) and its zero rule (§V-B1)
#
# Eq. (log_AR1), $\log W_{t+1} = a \log W_t + Z_{t+1}$, has no value at $W = 0$, and with
# $f^w(w, z) = w^a e^z$ the value $w = 0$ would be absorbing. Our rule (`ems_core.laws.ar1`
# docstring): whether $W_t > 0$ is a two-state chain with per-step probabilities
# $P(W_t>0 \mid W_{t-1}>0)$ and $P(W_t>0 \mid W_{t-1}=0)$; after a positive step,
# $W_t = W_{t-1}^a e^{Z_t}$ with the residual samples of step $t$; after a zero step, a
# positive $W_t$ is drawn from the positive values of step $t$. So $w = 0$ is left as soon
# as trains run, and night steps stay at zero whatever $w$ is.

# %% tags=["nbval-check-output"]
uncentred = laws.fit_log_ar1(opt)  # eq. (log_AR1) as the paper writes it: through the origin
centred = laws.fit_log_ar1(opt, centred=True)  # log W about each step's mean
law = centred if laws.OPTIMIZER_CENTRED else uncentred  # what laws.fit_for_optimizers returns
plots.save_zero_rule(law, st.dt_h, FIG)
pd.DataFrame([uncentred.describe(), centred.describe()], index=["uncentred", "centred"])[["a", "a_stderr", "n_pairs"]]

# %% [markdown]
# ### Uncentred or centred?
#
# The paper writes the AR(1) without intercept. Fitted through the origin on all steps at
# once, $a$ absorbs the day's level of $\log W$ (always around $\log 2$) and comes out
# large; centred on each step's mean it measures the memory the receptivity factor
# actually gives, much smaller (both in the table above). Both keep per-step residual samples (the intercept lives
# in them), so both share $f^w(w, z) = w^a e^z$; they differ in how much $W_t$ depends on
# $w_{t-1}$. We fit each on four fifths of the optimization set and score one-step
# predictions on the held-out fifth.

# %%
forms = braking.select_form(opt)  # fails if the measurement contradicts laws.OPTIMIZER_CENTRED
print(f"the optimizers use the {braking.FORM_USED} form (laws.fit_for_optimizers)")
plots.save_ar1_diagnostics(opt, uncentred, centred, FIG, receptivity_ar=st.braking.receptivity_ar)
pd.DataFrame(braking.form_rows(forms)).set_index("form")

# %% [markdown]
# Left: the autocorrelation of $\log W$ at lag $k$ against $a^k$. About the origin the
# series looks persistent because its level never moves far from $\log 2$: that is what
# the uncentred $a$ measures. About each step's mean, the lag-1 correlation is the
# centred $a$, but the correlation then decays slowly, at the rate of the latent
# receptivity factor (dotted line), not like $a^k$: the generator is a latent AR(1) seen
# through independent event-count noise (an ARMA(1,1) in $\log W$), and a log-AR(1)
# keeps only one lag of it. This is the memory the paper's model (and SDPA's one-lag
# augmented state) leaves out; the multi-step forecasts below return to the per-step
# profile within a few steps. Right: the QQ plot of the centred residuals against a
# normal law.
#
# μ_on at a morning-peak step: the conditional mean of $W_t$ given $w_{t-1}$, of each fit
# (trained on four fifths) against held-out scenarios binned by $w_{t-1}$.

# %%
fit_part, held_out = laws.holdout_split(opt)
peak_t = int(round(8.0 / st.dt_h))  # the step that starts at 8 h
plots.save_conditional_means(held_out, laws.fit_log_ar1(fit_part), laws.fit_log_ar1(fit_part, centred=True),
                             peak_t, st.dt_h, FIG);

# %% [markdown]
# ## μ_of: per-step k-means (§V-C)
#
# SDPO's offline law: the values of the optimization set at each step, quantized by
# k-means into $K$ atoms (the profile's `scenarios.n_atoms`). A step with zeros keeps an exact
# atom at 0 with the zero share; the other atoms are the means of their clusters, so each
# step's mean is preserved exactly: the cell measures how far each step's mean of the atoms is
# from the sample mean. The figure shows each step's law by its quantiles (the bands hold the
# central 50 % and 90 % of its probability) and, below, the share of the zero atom: the
# probability of no braking at that step.

# %%
t0 = time.perf_counter()
mu_of = laws.kmeans_law(opt, S.profile.scenarios.n_atoms)  # one DiscreteLaw: atoms and probabilities, (T+1, K)
kmeans_s = time.perf_counter() - t0
mean_error = np.abs(mu_of.mean() - opt.braking_kwh.mean(axis=0))  # each step's mean of the atoms against the sample's (kWh)
kmeans = {"n_atoms": mu_of.n_atoms, "max_abs_step_mean_error_kwh": float(mean_error.max()), "seconds": kmeans_s}
print(f"K = {kmeans['n_atoms']} atoms per step in {kmeans['seconds']:.1f} s; largest error on a step's mean: "
      f"{kmeans['max_abs_step_mean_error_kwh']:.1e} kWh")
plots.save_kmeans_atoms(mu_of, st.dt_h, FIG);

# %% [markdown]
# ## The MPC forecast: mean or median? (§V-B1)
#
# From an observed $w_t$, the forecast of $W_{t+1..t+h}$ over the MPC horizon: the
# conditional mean (exact under the fitted law) or the conditional median (Monte Carlo).
# Scored on held-out optimization scenarios, from origins every 20 minutes; the per-step
# mean profile (no use of $w_t$, what $a = 0$ would forecast) is shown for reference.

# %%
fc = braking.select_forecast(opt, S.profile.mpc.horizon_steps)  # fails if it contradicts laws.FORECAST_STATISTIC
print(f"the MPC uses the {laws.FORECAST_STATISTIC} (laws.FORECAST_STATISTIC)")
plots.save_forecast_comparison(fc, st.dt_h, FIG)
pd.DataFrame(braking.forecast_rows(fc)).set_index("statistic")

# %% [markdown]
# The median has the lower absolute error (its own criterion), but it sits below the
# mean of these right-skewed laws, so over a horizon it under-forecasts the braking energy
# the battery could store; the mean has the lower squared error and an unbiased total.
# Beyond the first leads the mean forecast is the per-step profile: with the small centred
# $a$ of the table above, $a^k$ is negligible after a few steps (the memory the one-lag model
# leaves out, seen in the autocorrelation above).
#
# ## What this notebook records
#
# `braking_laws.json` in the station's figures folder for the profile: both fits, the form and
# the forecast statistic used, the scenario statistics, the timings, the counts and seeds.

# %%
record = braking.write_record(S, FIG, fits={"uncentred": uncentred, "centred": centred}, forms=forms, kmeans=kmeans,
                              forecasts=fc)
print(f"wrote {paths.relative_to_project(record)}")

# %%
r = outputs.read_json(FIG / "braking_laws.json")
s = r["scenario_statistics"]["optimization"]
print(f"Closing note ({r['meta']['profile']} profile): a = {r['a']['uncentred']['a']:.3f} uncentred, "
      f"{r['a']['centred']['a']:.3f} centred (the optimizers use the {r['form_used']} form); "
      f"daily braking {s['daily_kwh_mean']:,.0f} ± {s['daily_kwh_std']:,.0f} kWh; "
      f"{100 * s['zero_share_service_steps']:.1f} % of service steps without braking; "
      f"{r['counts']['optimization']:,} + {r['counts']['assessment']:,} scenarios generated in {r['generation_s']:.1f} s.")
