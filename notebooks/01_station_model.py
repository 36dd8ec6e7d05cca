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
# # 1. The station model and its reference case
#
# This notebook reproduces §II (energy system model) and §V-A (reference case) of
# Rigaut et al., *Stochastic Optimization of Braking Energy Storage and Ventilation
# in a Subway Station*. The station is a typed object read from
# `ems_core/data/default_station.toml`; every value there carries its provenance
# (seen in a public source, proposed, calibrated, or a modelling choice).

# %%
import numpy as np
import pandas as pd

from ems_core import dynamics, paper, paths
from ems_core.plots import station as plots
from ems_core.station import station_from
from ems_core.studies import station_reference

st = station_from(station)
FIG = paths.figures_dir(profile, st.run_tag)
pd.DataFrame(
    [{"parameter": k, "status": p.status, "source": p.source} for k, p in sorted(st.provenance.items())]
).groupby("status").size().rename("parameters").to_frame()

# %% [markdown]
# ## The electrical network (paper Fig. 1)
#
# All flows meet at one node: $d + u^v + u^b = b + u^r$. The station's demand $D$ and
# the ventilation $U^v$ consume, the trains' braking $B$ produces, the battery $U^b$
# goes both ways, and the national grid supplies the shortfall $U^r \geq 0$; when
# $u^r < 0$ the braking surplus is wasted.

# %%
plots.save_network_schematic(FIG);

# %% [markdown]
# ### The balance on one step
#
# One step at the morning peak, three ways: the reference case (high airflow, battery idle, no
# braking recovered); low airflow with braking a quarter above what the station then draws, so
# that the surplus is wasted ($u^r < 0$); and the same with the battery charging the surplus.
# The grid power $u^r$ is the balance solved by hand; `dynamics.grid_energy_kwh` is the
# simulator's $E^r_{t+1} = \Delta(d_{t+1} + u^v_t + u^b_t) - b_{t+1}$, the same balance in kWh.

# %% tags=["nbval-check-output"]
t = int(round(8.0 / st.dt_h))  # the step [8:00, 8:00 + Δ)
d = st.inputs.demand_kw[t + 1]
uv = np.asarray(st.ventilation.powers_kw)[[1, 0, 0]]  # ventilation power of each case (kW)
b = np.array([0.0, 1.25, 1.25]) * (d + uv[1])  # braking power recovered (kW)
ub = np.array([0.0, 0.0, min(b[2] - d - uv[2], st.battery.power_max_kw)])  # battery power (kW, > 0 charges)
ur = d + uv + ub - b  # (Balance) solved for the grid: u^r = d + u^v + u^b − b
er = dynamics.grid_energy_kwh(st, t, ub, np.array([1, 0, 0]), b * st.dt_h)  # the simulator's E^r (kWh)
pd.DataFrame({"d (kW)": d, "u^v (kW)": uv, "u^b (kW)": ub, "b (kW)": b, "u^r (kW)": ur,
              "E^r / Δ (kW)": er / st.dt_h, "bought (€)": st.inputs.price_eur_per_kwh[t + 1] * np.maximum(er, 0.0)},
             index=["reference", "braking, low airflow", "braking, battery charging"]).round(3)

# %% [markdown]
# ## Daily inputs
#
# Trains, demand, price and outdoor PM10 are deterministic, as in the paper (§V-A).
# Entry $k$ of each daily array is the value on the interval $[(k-1)\Delta, k\Delta)$.

# %%
plots.save_daily_inputs(st, FIG);

# %% [markdown]
# ## The reference case (§V-A)
#
# Ventilation at 60 m³/s all day, no battery, no braking recovered. PM10 follows the
# discrete dynamics (cdyndis), forward Euler at $\Delta$ = 2 min, from the periodic
# steady state of the reference day. The unknown parameters $\alpha$, $\beta$, base
# demand and price level were solved by `ems_core.calibration.calibrate` so that the
# day reproduces the paper's four figures.

# %% tags=["nbval-check-output"]
plots.save_reference_day(st, FIG)
pd.DataFrame(station_reference.reference_case_rows(st))

# %% [markdown]
# ## Forward Euler against an adaptive solver (§II-D)
#
# The paper checked that Euler at $\Delta$ = 2 min matches a 5th-order adaptive
# method within a fraction of a percent on average (its figure is printed below, from
# `ems_core.paper`). We integrate (Cidyn) with scipy's DOP853 (tolerances 1e-10) on the same
# piecewise-constant inputs, restarted at each step.

# %% tags=["nbval-check-output"]
err = dynamics.euler_error(st)  # the reference day's PM10, Euler against DOP853, relative error over t = 1..T
paper_mean, paper_std = paper.EULER_ERROR_PCT
print(f"mean relative error of Euler: {err.mean_relative_error_pct:.2f} ± {err.std_relative_error_pct:.2f} % "
      f"(max {err.max_relative_error_pct:.1f} %); paper: {paper_mean} ± {paper_std} %")

# %% [markdown]
# Where does the error sit? Euler contracts a transient by $1-k\Delta$ per step where the
# exact solution contracts it by $e^{-k\Delta}$, with $k$ the total air-exchange plus
# deposition rate. The error is largest just after a jump of the inputs (the timetable
# switches from no train to full service in one step), and the tests check that halving
# $\Delta$ halves it (first order).

# %% tags=["nbval-check-output"]
A, _ = dynamics.pm10_coefficients(st)
k_dt = 1.0 - A[:, 1]  # kΔ of each step at the high airflow: c_{t+1} = (1 − kΔ) c_t + B_t
exact = dynamics.pm10_exact(st, 1)  # the closed form, c → c_∞ + (c − c_∞) e^{−kΔ} on each step
euler = dynamics.reference_case(st).pm10_ugm3
worst = int(np.argmax(np.abs(euler - exact) / exact))
n = st.inputs.trains_per_h
print(f"kΔ ranges over [{k_dt.min():.2f}, {k_dt.max():.2f}]; the largest relative error is at "
      f"{worst * st.dt_h:.2f} h, where trains per hour go {n[worst - 1]:.0f} → {n[worst]:.0f}")

# %% [markdown]
# ## What this notebook records
#
# `reference_case.json` and `reference_case.{csv,md}` in the station's figures folder for the
# profile: the reference day's figures beside the paper's, Euler's error beside the paper's, and
# the station's calibration record.

# %%
reference = station_reference.write_reference_case(st, FIG, profile, err)
print(f"wrote {paths.relative_to_project(FIG / 'reference_case.json')}")
