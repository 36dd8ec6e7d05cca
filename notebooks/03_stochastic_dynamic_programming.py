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
# # 3. Stochastic dynamic programming: SDPO and SDPA
#
# This notebook reproduces §IV-B and §V-C of Rigaut et al. Two offline–online
# algorithms compute value functions $V_t$ by backward induction of the Bellman
# equation, then decide online by exhaustive search over the controls
# $u = (u^b, u^v)$:
#
# * **SDPO** on the physical state $x = (s, c)$, offline with $\mu^{of}_{t+1}$ (k-means
#   atoms of the optimization scenarios at each step), online with
#   $\mu^{on}_{t+1}(w_t, \cdot)$, the log-AR(1) conditional law of $W_{t+1}$ given the last
#   braking $w_t$ (all residual samples);
# * **SDPA** on the augmented state $(s, c, w)$, with $W_{t+1} = f^w(W_t, Z_{t+1})$ and the
#   stagewise-independent $Z$: optimal for the log-AR(1) model, up to the grids.
#
# $V_{t+1}$ is interpolated multilinearly between grid points, and controls that would
# take the SoC out of $[\underline s, \overline s]$ are excluded exactly. The kernels and
# their factorizations (expected cost tabulated per $(t, u)$, $\mathbb E_z V_{t+1}$ as a
# matrix on the $w$ grid, SoC interpolation as a fixed shift) are described in
# `docs/sdp.md`; their oracles are in `tests/test_sdp.py`. This notebook first solves SDPO on a
# small grid in front of the reader and checks one step of the recursion by brute force, then
# builds the profile's SDPO and SDPA.

# %%
import numpy as np
import pandas as pd
from scipy.interpolate import RegularGridInterpolator

from ems_core import dynamics, experiment, paths, scenarios
from ems_core.plots import sdp as plots
from ems_core.profiles import SdpGrid, get_profile
from ems_core.sdp import build_sdpa_policy, build_sdpo_policy, fit_laws, make_grids, solve_sdpo
from ems_core.station import station_from
from ems_core.studies import sdp_study
from ems_core.ulps import CROSS_MACHINE_ULPS, ulps_apart

st = station_from(station)
FIG = paths.figures_dir(profile, st.run_tag)
prof = get_profile(profile)
# the station of the assessment: λ chosen by the rule of ems_core.experiment (notebook 05)
tuned, lam = experiment.tuned_station(profile, st)
opt, ass = scenarios.load_or_make_sets(tuned, prof)
law_of, law = fit_laws(opt, prof)  # μ_of: k-means atoms of each step; μ_on and f^w: the log-AR(1) (notebook 02)
print(f"λ = {lam.pm10_price:g} €·m³/µg per step; μ_of: {law_of.n_atoms} atoms per step, fitted on "
      f"{opt.n:,} optimization scenarios")

# %% [markdown]
# ## The Bellman recursion on a small grid
#
# With the stage cost and the dynamics of notebook 01, and $\mu^{of}_{t+1}$ the atoms $w_k$ with
# probabilities $\pi_k$, SDPO's recursion (eq. Bellman) is, on the state $x = (s, c)$ and the
# controls $u = (u^b, m)$,
#
# $$V_T = 0, \qquad V_t(s, c) = \min_{u^b,\, m} \sum_k \pi_k\, p_{t+1}
# \bigl(\Delta(d_{t+1} + u^v_m + u^b) - w_k\bigr)^+ + \lambda\, c'(c, m) + V_{t+1}\bigl(s'(s, u^b), c'(c, m)\bigr),$$
#
# with $s' = s + \Delta(\rho_c (u^b)^+ + (u^b)^-/\rho_d)$ and $c' = A_t[m]\, c + B_t[m]$. Only the
# money depends on the braking; the next state does not. $V_{t+1}$ is interpolated bilinearly
# between grid points, and a battery power that would take the SoC out of
# $[\underline s, \overline s]$ is excluded. On a grid of a few points the whole day solves in
# seconds (the small grid is the paper's model: a station with switching costs or a minimum dwell
# has the mode in its state, and this section drops them).

# %%
model = tuned if not tuned.ventilation.mode_in_state else tuned.replace(ventilation__switch_cost_eur=0.0,
                                                                        ventilation__min_dwell_steps=1)
small = make_grids(model, SdpGrid(n_soc=11, n_pm10=9, n_w=2, n_ub=9, n_ub_online=9), name="small")
res = solve_sdpo(model, small, law_of)
print(f"SDPO on {small.soc_kwh.size} SoC × {small.pm10_ugm3.size} PM10 points, {small.ub_kw.size} battery powers "
      f"× 2 modes, {model.n_steps} steps: {res.offline_time_s:.2f} s")

# %% [markdown]
# $V_0$ on the small grid, the expected cost of the day (€, money plus $\lambda c$) from each
# state: lower with a fuller battery, higher with dirtier air.

# %% tags=["nbval-check-output"]
pd.DataFrame(res.values[0, 0], index=pd.Index(small.pm10_ugm3.round(1), name="c (µg/m³)"),
             columns=pd.Index(small.soc_kwh.round(1), name="s (kWh)")).round(2)

# %% [markdown]
# ### One Bellman step by brute force
#
# At the morning peak and one state of the grid, the right-hand side of the recursion written out
# with NumPy arrays: axis 0 the battery powers, axis 1 the two ventilation modes, axis 2 the atoms
# of $\mu^{of}_{t+1}$; $V_{t+1}$ interpolated by scipy's `RegularGridInterpolator`, the next PM10
# clamped to the grid as the solver does. The minimum over the feasible controls is set beside the
# solver's $V_t$ at that state; the two sum the same terms in another order, so they may differ by
# rounding only: the cell fails beyond `ems_core.ulps.CROSS_MACHINE_ULPS` units in the last place.

# %% tags=["nbval-check-output"]
t, j, i = sdp_study.step_of_hour(model, 8.0), 4, 5  # the step at 8 h; the state (c_j, s_i) inside the grid
s, c = small.soc_kwh[i], small.pm10_ugm3[j]
bat, dt, inp = model.battery, model.dt_h, model.inputs
u = small.ub_kw[:, None, None]  # axis 0: every battery power (kW, > 0 charges)
uv = np.asarray(model.ventilation.powers_kw)[None, :, None]  # axis 1: both ventilation modes (kW)
w, pi = law_of.atoms_kwh[t + 1], law_of.probs[t + 1]  # axis 2: the atoms of μ_of at t+1 (kWh), their probabilities
bought = np.maximum(dt * (inp.demand_kw[t + 1] + uv + u) - w, 0.0)  # (E^r)^+ for every control, mode and atom (kWh)
money = inp.price_eur_per_kwh[t + 1] * (pi * bought).sum(axis=2) + bat.wear_cost_eur_per_kwh * np.abs(u[:, :, 0]) * dt
s_next = s + dt * (bat.charge_efficiency * np.maximum(u[:, :, 0], 0.0) + np.minimum(u[:, :, 0], 0.0) / bat.discharge_efficiency)
A, B = dynamics.pm10_coefficients(model)
c_next = A[t] * c + B[t]  # one value per mode
V_next = RegularGridInterpolator((small.pm10_ugm3, small.soc_kwh), res.values[t + 1, 0])
points = np.stack(np.broadcast_arrays(np.clip(c_next, small.pm10_ugm3[0], small.pm10_ugm3[-1]),
                                      np.clip(s_next, bat.soc_min_kwh, bat.soc_max_kwh)), axis=-1)
q = money + model.objective.pm10_price_eur_m3_per_ug * c_next + V_next(points)  # (powers, modes)
tol = dynamics.SOC_ROUNDING_TOL_KWH  # a state a rounding error past the window is on its bound
feasible = (s_next >= bat.soc_min_kwh - tol) & (s_next <= bat.soc_max_kwh + tol)
q = np.where(feasible, q, np.inf)
best = np.unravel_index(np.argmin(q), q.shape)  # (power, mode) of the first minimum
brute, solver = q[best], res.values[t, 0, j, i]
print(f"t = {t} (8 h), s = {s:.1f} kWh, c = {c:.1f} µg/m³: best u^b = {small.ub_kw[best[0]]:g} kW, mode {best[1]}")
print(f"brute force {brute:.10f} €, solver {solver:.10f} €: {ulps_apart(brute, solver):.0f} ulps apart")
assert ulps_apart(brute, solver) <= CROSS_MACHINE_ULPS  # the same sums in another order: rounding only

# %% [markdown]
# ## The profile's SDPO and SDPA
#
# The same recursion on the profile's grids, and SDPA's on the augmented state $(s, c, w)$, built
# as the assessment builds them: through the cache of value functions (a rerun reads them).

# %%
sdpo = build_sdpo_policy(tuned, prof, opt, law_of=law_of, law_on=law)
sdpa = build_sdpa_policy(tuned, prof, opt, law=law)
pd.DataFrame(sdp_study.policy_rows(sdpo, sdpa))

# %% [markdown]
# ## The grids
#
# SoC: uniform on $[\underline s, \overline s]$; PM10: uniform on the envelope reachable
# from $c_0$ under any ventilation sequence (plus 5 %), clamped beyond; $u^b$: uniform on
# $[\underline{u^b}, \overline{u^b}]$ with $0$ on the grid (so every state has a feasible
# control), finer online; $w$ (SDPA): $0$ and quantiles of the observed positive braking.

# %% tags=["nbval-check-output"]
pd.DataFrame(sdp_study.grid_rows(sdpa.result.grids))

# %% [markdown]
# ## Value functions
#
# $V_t$ is the expected cost to go (money plus the discomfort price $\lambda c$) from step $t$.
# It decreases with the state of charge (stored energy replaces bought energy) and
# increases with PM10 (dirtier air costs $\lambda c$ now and later).

# %%
plots.save_value_slices(sdpo.result, tuned, FIG);

# %% [markdown]
# For SDPA the last braking $w$ is a state. After a step with braking, the next one is
# $w^a e^{Z^+}$ (the log-AR(1) memory): the larger $w$, the more braking expected and the
# lower the cost to go. After a step without braking ($w = 0$) the next value follows the
# zero rule of `ems_core.laws.ar1` (the law of the positive values, not $0^a$), which is why
# $w = 0$ and a small positive $w$ need not give close values. The differences are
# small against the daily cost to go (the figure above): one step of memory carries
# little information.

# %%
plots.save_value_in_w(sdpa.result, tuned, FIG);

# %% [markdown]
# ## Policy maps
#
# The first minimiser over the offline control grid at every grid state, at night
# (3 h), at the morning peak (8 h) and in the evening (18 h). For SDPA the decision also
# depends on the last braking $w$. At 3 h (no train between 1:15 and 5:30, off-peak price
# until 6 h) the battery map is speckled: discharging now or an hour later saves the same
# off-peak price, and the braking of the morning service refills the battery anyway, so
# every discharge power up to the load ties (to rounding error at the grid states we checked) and
# the first minimiser jumps between them from one grid state to the next: the values, not
# the indices, are what the recursion determines. Ventilation
# switches to the high airflow above a PM10 threshold that depends on the hour.

# %%
plots.save_policy_maps(sdpo.result, tuned, law_of, FIG);

# %%
w_low, w_high = 0.0, float(sdpa.result.grids.w_kwh[-3])  # no braking, and a large braking
plots.save_policy_maps(sdpa.result, tuned, law, FIG, w_values_kwh=(w_low, w_high));

# %% [markdown]
# ## Grid refinement
#
# How the value at $t = 0$ in the initial state $(s_0, c_0)$ moves as the grids are refined:
# SDPO along SoC, PM10 and $u^b$ together, SDPA along $w$ (mean over the observed $w_0$).

# %%
pd.DataFrame(sdp_study.refinement_table(tuned, prof, opt, (law_of, law), FIG))

# %% [markdown]
# ## Computation times beside the paper's
#
# The paper (Core i7 2.2 GHz, Julia) gives its offline and online times in Table I; they stand
# beside ours in the table below (`ems_core.paper`). Here: the recorded time of the solve that made the
# cached value functions (tabulation of the laws plus the backward induction), and the wall
# time of every `decide` call in closed loop on a few assessment scenarios. The full
# benchmark (1 and 2 threads, memory, growth with each grid size) is
# `benchmarks/bench_sdp.py`.

# %%
pd.DataFrame(sdp_study.timing_table((sdpo, sdpa), tuned, prof, (opt, ass), FIG))
