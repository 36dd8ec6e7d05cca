"""The braking laws the optimizers consume (paper §V-B1, §V-C), fitted on the optimization set only.

Row or index t is W_t, the braking (kWh) on [(t−1)Δ, tΔ); every fitting function refuses
the assessment set. One module a job, each importing only those above it: quantize, offline
(μ_of), ar1 (the log-AR(1) fit), fitted (μ_on, f^w, forecasts), holdout. docs/laws.md.
"""

from ems_core.laws.quantize import N_INIT, quantize_1d
from ems_core.laws.offline import PROB_SUM_TOL, ConditionalLaw, DiscreteLaw, kmeans_law
from ems_core.laws.ar1 import MIN_PAIRS, PRIOR_COUNT, Ar1Estimate, estimate_log_ar1
from ems_core.laws.fitted import (
    FORECAST_STATISTIC,
    MEDIAN_PATHS,
    MEDIAN_SEED,
    OPTIMIZER_CENTRED,
    LogAR1,
    fit_for_optimizers,
    fit_log_ar1,
)
from ems_core.laws.holdout import holdout_split

__all__ = [
    "N_INIT",
    "quantize_1d",
    "PROB_SUM_TOL",
    "ConditionalLaw",
    "DiscreteLaw",
    "kmeans_law",
    "MIN_PAIRS",
    "PRIOR_COUNT",
    "Ar1Estimate",
    "estimate_log_ar1",
    "FORECAST_STATISTIC",
    "MEDIAN_PATHS",
    "MEDIAN_SEED",
    "OPTIMIZER_CENTRED",
    "LogAR1",
    "fit_for_optimizers",
    "fit_log_ar1",
    "holdout_split",
]
