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
executor = "process"  # "serial", "process" or "dask"
scheduler = None  # a dask scheduler address, e.g. "tcp://10.0.0.5:8786", to run on many machines
n_workers = None  # local workers (process pool or LocalCluster); None: 2

# %% [markdown]
# # 5. Out-of-sample assessment
#
# Paper §V-D and §V-E. Every strategy runs, one observation at a time, on the sealed
# *assessment* scenarios, which none of them saw while it was designed: the reference
# case (high airflow, no battery, no braking recovered), a greedy rule, MPC, SDPO, SDPA,
# SDPL (SDP on a smoothed braking level, beyond the paper) and the clairvoyant
# perfect-foresight bracket, all on every sealed scenario. The station simulator re-checks every
# bound on every step. Results are cached by chunk: a rerun resumes where it stopped.

# %%
import numpy as np
import pandas as pd
from IPython.display import Markdown, display

from ems_core import assess, dynamics, experiment, outputs, paths, report, scenarios
from ems_core.plots import assessment as plots
from ems_core.policies import run_day
from ems_core.profiles import get_profile
from ems_core.sdp import build_sdpa_policy
from ems_core.station import station_from
from ems_core.ulps import ulps_apart

st = station_from(station)
FIG = paths.figures_dir(profile, st.run_tag)  # where experiment.run writes this station's report
run_on = {"executor": "dask" if scheduler else executor, "scheduler": scheduler, "n_workers": n_workers}
tuned, lam = experiment.tuned_station(profile, st, **run_on)  # λ by the rule of the next section (cached)
opt, sealed = scenarios.load_or_make_sets(tuned, get_profile(profile))
print(f"λ = {lam.pm10_price:g} €·m³/µg per step; {opt.n:,} optimization and {sealed.n:,} sealed assessment scenarios")

# %% [markdown]
# ## One day of one policy
#
# SDPA on the first sealed scenario, as the assessment plays it. `run_day` runs the closed loop:
# at each step the policy observes the state $(s_t, c_t)$ and the last braking $w_t$, decides
# $(u^b_t, m_t)$ from the value functions notebook 03 cached, and the state moves by $f_t$; the
# braking of the step is revealed only after the decision. The simulator `dynamics.simulate` then
# replays the day's controls and checks every bound on every step. The reference day is the
# simulator on explicit controls: high airflow, battery idle, no braking recovered.

# %%
policy = build_sdpa_policy(tuned, profile, opt)
w = sealed.braking_kwh[0]  # the first sealed scenario: T + 1 braking energies (kWh per step)
day = run_day(tuned, policy, w)
T = tuned.n_steps
ref = dynamics.simulate(tuned, np.zeros(T), np.ones(T, dtype=int), np.zeros(T + 1))
tr = day.trajectory
print(f"{T} decisions in {day.decision_times_s.sum():.2f} s; faults: {day.failures} failed, "
      f"{day.fallback_decisions} fallback, {day.clips} clipped")

# %% [markdown]
# The day's cost split: the money paid for the energy bought, the discomfort price $\lambda \sum c$,
# and the switching and wear charges (zero in the paper's model), whose sum is the criterion the
# policy minimizes. The money saved against the reference splits exactly into the braking energy
# used (valued at its step's price), what the ventilation saved, and what moving energy in time
# through the battery earned net of its losses (`assess.savings_split`).

# %% tags=["nbval-check-output"]
split = assess.savings_split(tuned, tr)
costs = pd.DataFrame({"Reference (€)": [ref.cost_eur, ref.discomfort.sum(), ref.switch_cost_eur, ref.wear_cost_eur, ref.objective],
                      "SDPA (€)": [tr.cost_eur, tr.discomfort.sum(), tr.switch_cost_eur, tr.wear_cost_eur, tr.objective]},
                     index=pd.Index(["money", "λ Σ c", "switching", "wear", "criterion"], name="the day's cost"))
saved = ref.cost_eur - tr.cost_eur
print(f"saved {saved:.2f} € = braking {split['saving_braking_eur']:.2f} + ventilation {split['saving_ventilation_eur']:.2f} "
      f"+ battery shift {split['saving_battery_shift_eur']:.2f} € (the split misses by {abs(saved - sum(split.values())):.1e} €)")
outputs.display_table(costs)

# %% [markdown]
# The same day by blocks of four hours: the braking available and wasted, the battery's charge and
# discharge, the energy bought and its price, the hours at the high airflow.

# %%
block = pd.Index((np.arange(T) * tuned.dt_h // 4 * 4).astype(int), name="from hour")
outputs.display_table(pd.DataFrame({"braking (kWh)": tr.braking_kwh, "wasted (kWh)": tr.wasted_braking_kwh,
              "charged (kWh)": np.maximum(tr.battery_kw, 0.0) * tuned.dt_h,
              "discharged (kWh)": np.maximum(-tr.battery_kw, 0.0) * tuned.dt_h, "bought (kWh)": tr.grid_kwh,
              "money (€)": tr.money_eur, "high airflow (h)": tr.mode * tuned.dt_h}, index=block).groupby(level=0).sum())

# %% [markdown]
# ## Every strategy on every sealed scenario
#
# `experiment.run` plays each strategy's day, as above, on every sealed scenario (reading the
# cached chunks of a previous run) and writes the report. Its SDPA day on the first scenario is
# the day above, to the bit.

# %%
tuned, res, results = experiment.run(profile, station=st, **run_on)
print(f"the assessment's SDPA on scenario 0: {res.metrics['sdpa']['cost_eur'][0]:.6f} €, the day above "
      f"{tr.cost_eur:.6f} € ({ulps_apart(res.metrics['sdpa']['cost_eur'][0], tr.cost_eur):.0f} ulps apart); "
      f"same controls: {np.array_equal(res.controls['sdpa'][0][0], tr.battery_kw) and np.array_equal(res.controls['sdpa'][1][0], tr.mode)}")

# %% [markdown]
# ## The price of PM10 discomfort λ
#
# The paper chose λ by trial and error; we make the rule explicit (see
# `ems_core.experiment`): the smallest λ of a grid for which SDPO keeps the mean PM10 of
# the optimization scenarios within a tolerance of the reference's. Money and PM10 are
# reported apart below: λ·c is not money.

# %%
choice = outputs.read_json(FIG / "pm10_price_choice.json")
plots.save_pm10_price_sweep(choice, FIG)
print(f"λ = {choice['pm10_price']:g} €·m³/µg per step ({choice['strategy']}, {choice['n_scenarios']} optimization scenarios)")

# %% [markdown]
# ## The results table (paper Table I)

# %%
display(Markdown((FIG / "results.md").read_text()))

# %% [markdown]
# ## Where the money comes from
#
# Each strategy's saving against the reference splits exactly into the braking energy
# it used (valued at its step's price), what the ventilation saved, and what moving
# energy in time through the battery earned net of its losses (off-peak/peak arbitrage).

# %%
table = pd.read_csv(FIG / "results_table.csv").set_index("strategy")
outputs.display_table(table[["saving_braking_eur", "saving_ventilation_eur", "saving_battery_shift_eur", "failed_solves",
                             "fallback_decisions", "clipped_decisions"]])

# %% [markdown]
# ## Pairwise comparisons
#
# Win counts on the scenarios both strategies ran: as a figure (the share of scenarios on which the
# row's strategy costs strictly less than the column's, on the money), then as matrices of counts
# with the paired mean difference, on the money and on the criterion (`win_counts.csv` holds every
# pair with its paired 95 % Student interval); last, the share of the clairvoyant savings each
# strategy captures, against both sides of the clairvoyant bracket.

# %% tags=["nbval-check-output"]
plots.save_win_matrix(results["win_counts"], FIG)
display(Markdown((FIG / "win_counts.md").read_text()))
if (FIG / "foresight_share.csv").is_file():
    display(outputs.display_table(pd.read_csv(FIG / "foresight_share.csv")))

# %% [markdown]
# ## The clairvoyant bracket
#
# Told the whole scenario, the best any strategy can do is the clairvoyant optimum. On every
# scenario it is bracketed without a time limit: a Lagrangian lower bound and a feasible plan
# (`ems_core.beyond.foresight.bracket`, `docs/foresight.md`); on a subsample the exact day-long MILP,
# solved to its stated gap and started from the plan, shows how tight the bracket is.

# %%
display(outputs.display_table(pd.read_csv(FIG / "foresight_bracket.csv")))

# %% [markdown]
# ## Relative savings gap between SDPA and MPC (paper Fig. 5)

# %%
plots.save_gap_histogram(res, FIG, "sdpa", "mpc");

# %% [markdown]
# ## State of charge over the day (paper Fig. 6)

# %%
plots.save_soc_fan(tuned, res, FIG, ("sdpa", "mpc"));

# %% [markdown]
# ## Ventilation and PM10 over one scenario (paper Figs. 7 and 8)
#
# The scenario shown is the one on which SDPA and MPC choose different airflows at the most steps
# (the first of a tie): on most days their ventilation and the PM10 it leaves are hard to tell
# apart. Each strategy's airflow has its own strip; the last panel shows each PM10 minus the
# reference's.

# %%
plots.save_one_scenario(tuned, res, FIG, strategies=("sdpa", "mpc"));

# %% [markdown]
# ## Our conclusions beside the paper's
#
# The sentences below are generated from `results.json`, so that they stay true
# whatever the profile or the station.

# %%
display(Markdown(report.conclusions(outputs.read_json(FIG / "results.json"))))

# %% [markdown]
# ## The paper's claims, checked
#
# Each conclusion of the paper, our figure, and whether it holds by its stated rule
# (`ems_core.paper.CLAIMS`): a mean difference holds when its paired 95 % interval lies below
# zero, a win count when our share of wins lies in the range the paper's words give. The braking
# generator was calibrated on SDPO's savings only (`docs/braking.md`): every other line is held out.

# %%
display(Markdown((FIG / "claims.md").read_text()))
