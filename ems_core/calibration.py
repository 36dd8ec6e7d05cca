"""Calibrate the unknown station parameters on the paper's reference case (§V-A).

The paper gives four figures of its reference day (ventilation at 60 m³/s,
no battery, no braking recovered) but not the parameters behind them. We
solve for the four parameters that those figures pin down, holding the rest
at their seen or proposed values:

* ``air.generation_ug_h_per_m3`` (α) and ``air.natural_ventilation_per_train``
  (β): the daily mean and max of PM10, a 2 × 2 nonlinear system solved by
  ``scipy.optimize.least_squares``, with c_0 at the periodic steady state of
  the reference day (recomputed for every trial α, β);
* ``timetable.demand_base_kw``: the daily energy (linear in it);
* the price level, with the peak/off-peak ratio held fixed: the daily cost
  (linear in it).

:func:`calibrate` returns the calibrated station and the residuals, which
the default station file stores under ``[calibration]``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.optimize import brentq, least_squares

from ems_core import dynamics
from ems_core.station import Provenance, Station


@dataclass(frozen=True)
class ReferenceTargets:
    """The paper's reference-case figures (§V-A)."""

    mean_pm10_ugm3: float = 108.0
    max_pm10_ugm3: float = 182.0
    energy_kwh: float = 2160.0
    cost_eur: float = 161.0


#: Tolerances the default station must meet (../shared/STATION.md).
ACCEPTED_TOLERANCE = ReferenceTargets(mean_pm10_ugm3=1.0, max_pm10_ugm3=2.0, energy_kwh=10.0, cost_eur=1.0)


@dataclass(frozen=True)
class ReferenceFigures:
    mean_pm10_ugm3: float
    max_pm10_ugm3: float
    energy_kwh: float
    cost_eur: float


def reference_figures(station: Station) -> ReferenceFigures:
    tr = dynamics.reference_case(station)
    return ReferenceFigures(
        float(tr.mean_pm10_ugm3), float(tr.max_pm10_ugm3), float(tr.energy_kwh), float(tr.cost_eur)
    )


def _with_air(station: Station, alpha: float, beta: float) -> Station:
    air = replace(station.air, generation_ug_h_per_m3=alpha, natural_ventilation_per_train=beta)
    s = replace(station, air=air)
    c0 = dynamics.periodic_pm10(s, mode=1)
    return replace(s, air=replace(air, initial_pm10_ugm3=c0))


@dataclass(frozen=True)
class CalibrationResult:
    station: Station
    figures: ReferenceFigures
    residuals: ReferenceFigures  # figures − targets
    targets: ReferenceTargets

    def as_dict(self) -> dict:
        return {
            "targets": asdict(self.targets),
            "figures": asdict(self.figures),
            "residuals": asdict(self.residuals),
        }


def calibrate(station: Station, targets: ReferenceTargets = ReferenceTargets()) -> CalibrationResult:
    """Solve α, β, base demand and price level so that the reference day hits ``targets``."""
    # 1. α, β from mean and max PM10 (the only figures they affect).
    a0 = station.air
    x0 = np.array([a0.generation_ug_h_per_m3, a0.natural_ventilation_per_train])

    def resid(x):
        fig = reference_figures(_with_air(station, x[0], x[1]))
        return [fig.mean_pm10_ugm3 - targets.mean_pm10_ugm3, fig.max_pm10_ugm3 - targets.max_pm10_ugm3]

    sol = least_squares(resid, x0, bounds=([1e-6, 0.0], [100.0, 10.0]), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    if not sol.success:
        raise RuntimeError(f"PM10 calibration failed: {sol.message}")
    s = _with_air(station, *sol.x)

    # 2. base demand from the daily energy: energy(d) is affine and increasing in d.
    def energy_gap(d):
        return reference_figures(replace(s, timetable=replace(s.timetable, demand_base_kw=d))).energy_kwh - targets.energy_kwh

    d = brentq(energy_gap, 0.0, 1e4, xtol=1e-12)
    s = replace(s, timetable=replace(s.timetable, demand_base_kw=d))

    # 3. price level at a fixed peak/off-peak ratio, from the daily cost (linear).
    tt = s.timetable
    ratio = tt.price_peak_eur_per_kwh / tt.price_offpeak_eur_per_kwh
    cost_per_unit = reference_figures(
        replace(s, timetable=replace(tt, price_offpeak_eur_per_kwh=1.0, price_peak_eur_per_kwh=ratio))
    ).cost_eur
    off = targets.cost_eur / cost_per_unit
    s = replace(s, timetable=replace(tt, price_offpeak_eur_per_kwh=off, price_peak_eur_per_kwh=off * ratio))

    fig = reference_figures(s)
    res = ReferenceFigures(**{k: getattr(fig, k) - getattr(targets, k) for k in asdict(fig)})
    src = "ems_core.calibration.calibrate on the paper's reference case (§V-A)"
    prov = dict(station.provenance)
    for key in (
        "air.generation_ug_h_per_m3",
        "air.natural_ventilation_per_train",
        "air.initial_pm10_ugm3",
        "timetable.demand_base_kw",
        "timetable.price_offpeak_eur_per_kwh",
        "timetable.price_peak_eur_per_kwh",
    ):
        prov[key] = Provenance("calibrated", src)
    prov["air.initial_pm10_ugm3"] = Provenance("calibrated", "periodic steady state of the reference day (dynamics.periodic_pm10)")
    result = CalibrationResult(station=s, figures=fig, residuals=res, targets=targets)
    s = replace(s, provenance=prov, calibration=result.as_dict())
    return replace(result, station=s)


def within_tolerance(fig: ReferenceFigures, targets: ReferenceTargets = ReferenceTargets(), tol: ReferenceTargets = ACCEPTED_TOLERANCE) -> dict[str, bool]:
    return {k: abs(getattr(fig, k) - getattr(targets, k)) <= getattr(tol, k) for k in asdict(fig)}
