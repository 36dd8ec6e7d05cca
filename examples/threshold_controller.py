"""An example controller to assess with ``python -m ems_core assess --policy examples/threshold_controller.py:ThresholdController``.

It follows the decision protocol of docs/own-controller.md without subclassing anything: high
airflow when the PM10 is above a threshold, and a battery that stores the last braking's surplus
and covers the shortfall, as the greedy baseline does.
"""

import numpy as np


class ThresholdController:
    """High airflow above ``pm10_threshold_ugm3``; the battery stores the braking surplus and covers the load."""

    name = "threshold"

    def __init__(self, station, profile=None, pm10_threshold_ugm3=110.0):
        self.dt_h = station.dt_h
        self.powers_kw = np.asarray(station.ventilation.powers_kw, dtype=float)
        self.demand_kw = np.asarray(station.inputs.demand_kw, dtype=float)
        b = station.battery
        self.battery = (b.soc_min_kwh, b.soc_max_kwh, b.power_min_kw, b.power_max_kw,
                        b.charge_efficiency, b.discharge_efficiency)
        self.threshold = float(pm10_threshold_ugm3)

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        """Battery power (kW, > 0 charges) and ventilation mode (0 low, 1 high) of step ``t``."""
        mode = 1 if pm10_ugm3 > self.threshold else 0
        s_min, s_max, p_min, p_max, rho_c, rho_d = self.battery
        hi = max(0.0, min(p_max, (s_max - soc_kwh) / (rho_c * self.dt_h)))
        lo = min(0.0, max(p_min, -(soc_kwh - s_min) * rho_d / self.dt_h))
        net_kw = self.demand_kw[t + 1] + self.powers_kw[mode] - last_braking_kwh / self.dt_h  # > 0: shortfall
        return (min(-net_kw, hi) if net_kw < 0 else max(-net_kw, lo)), mode
