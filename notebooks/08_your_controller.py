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
# # 8. Your controller
#
# This notebook shows how a new controller is measured here. A controller is any object that
# follows the decision protocol of `docs/own-controller.md`: at each step it reads the time, the
# state of charge, the PM10, the last braking, and the previous mode and its dwell, and it returns
# a battery power and a ventilation mode. It never sees the day's future braking, and it never
# sees the sealed assessment set before the assessment.
#
# The example is model-free. A rule of five thresholds (`ems_core.beyond.learned.ThresholdRule`)
# sets high airflow above a PM10 level. Its battery stores the braking surplus, covers the load
# when the price is high and the state of charge is above a reserve, and buys when the price is
# low. A cross-entropy search tunes the thresholds. It plays each candidate on days of the
# optimization set in the Gymnasium environment (`ems_core.beyond.gym_env.StationEnv`), and the
# environment refuses the assessment set. The trained rule then goes through the same sealed
# assessment as the project's strategies (`ems_core.beyond.own_policy.assess_own_policies`,
# also `python -m ems_core assess --policy module:Name`). The quick profile trains on a tiny
# budget, only to show the machinery; the paper profile gives the budget of
# `ems_core.studies.own_controller.SETTINGS`. Every number below is read from the files the
# study writes.

# %%
from IPython.display import Markdown, display

from ems_core import paths
from ems_core.station import station_from
from ems_core.studies import own_controller
from ems_core.tuning import tuned_station

ST = station_from(station)
FIG = paths.figures_dir(profile, ST.run_tag)
tuned, choice = tuned_station(profile, ST)  # the λ of notebook 05 (cached)
cfg = own_controller.settings_for(profile)
print(f"station: {ST.name}; λ = {choice.pm10_price:g} €·m³/µg per step; training budget {cfg}; "
      f"outputs in {paths.relative_to_project(FIG)}")

# %% [markdown]
# ## 1. Training on the optimization set
#
# Each iteration draws a population of threshold vectors and plays each one on the same
# optimization days. It keeps the cheapest quarter and refits its Gaussian to them. The
# cost is the mean daily criterion: the bill plus λ·PM10, the sum of minus the rewards.

# %%
training = own_controller.train(tuned, profile, FIG)
display(Markdown((FIG / "own_controller_training.md").read_text()))
print("thresholds:", {k: round(v, 4) for k, v in training["theta"].items()})

# %% [markdown]
# ## 2. The sealed assessment
#
# The rule runs behind the guard of a user's policy. A decision that raises, returns NaN or an
# infeasible control, or takes longer than the time limit is counted, and the safe control
# replaces it. The project's strategies come from the assessment's cache. The table ranks every
# strategy by its mean daily criterion, with the share of the clairvoyant bracket's saving that
# it captures. This is the table a new controller's row goes into.

# %%
own = own_controller.assess_learned(ST, profile, training["theta"], FIG)
display(Markdown((own.out_dir / "baselines.md").read_text()))

# %% [markdown]
# The learned rule against the project's strategies, scenario by scenario: on how many sealed
# scenarios it is cheaper, and the paired 95 % interval of the mean difference (€ a day).

# %%
display(Markdown((own.out_dir / "comparisons.md").read_text()))
display(Markdown((own.out_dir / "faults_summary.md").read_text()))

# %% [markdown]
# ## Closing note
#
# This note is generated from `own_controller_training.json` and `own_controller/own_results.json`.
# It says where the learned rule lands between the greedy rule and SDP, and what its training
# cost.

# %%
display(Markdown(own_controller.write_note(FIG, profile)))
