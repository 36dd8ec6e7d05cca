"""Hand-built deterministic problems of the MPC tests: a horizon's numbers and a StageData that agrees.

:func:`hand_horizon` takes the numbers of a problem worked on paper as one flat set of keywords
(the horizon's own, and the station's: ``lam``, ``dt_h``, the battery's, ``switch_cost_eur``,
``min_dwell_steps``, ``wear_cost_eur_per_kwh``) and builds the :class:`ems_core.mpc.milp.HorizonData`,
its station record being a StageData of ``h`` steps from ``t0 = 0`` with the same PM10 maps,
prices and loads.
"""

from __future__ import annotations

import numpy as np

from ems_core.dynamics import StageData
from ems_core.mpc import milp

#: The hand problems' station keywords, and the StageData field each one sets.
STATION_FIELDS = {
    "lam": "pm10_price", "dt_h": "dt_h", "rho_c": "charge_efficiency", "rho_d": "discharge_efficiency",
    "soc_min_kwh": "soc_min_kwh", "soc_max_kwh": "soc_max_kwh", "power_min_kw": "power_min_kw",
    "power_max_kw": "power_max_kw", "switch_cost_eur": "switch_cost_eur", "min_dwell_steps": "min_dwell_steps",
    "wear_cost_eur_per_kwh": "wear_cost_eur_per_kwh",
}


def hand_horizon(**kw) -> milp.HorizonData:
    """The problem of ``kw`` (the module doc) as a HorizonData holding its own StageData."""
    station = {STATION_FIELDS[k]: kw.pop(k) for k in list(kw) if k in STATION_FIELDS}
    A0, B0, gco, g = (np.asarray(kw[k], dtype=float) for k in ("A0", "B0", "gco", "g"))
    base, vent = np.asarray(kw["base_load_kwh"], dtype=float), float(kw["vent_extra_kwh"])
    stage = StageData(pm10_a=np.stack([A0, A0 - g], axis=1), pm10_b=np.stack([B0, B0 + gco], axis=1),
                      price_eur_per_kwh=np.asarray(kw["price"], dtype=float),
                      load_kwh=np.stack([base, base + vent], axis=1), soc0_kwh=float(kw["soc0_kwh"]),
                      pm10_0_ugm3=float(kw["pm10_0_ugm3"]), **station)
    return milp.HorizonData(stage=stage, **kw)
