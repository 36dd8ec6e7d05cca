"""Calibration: targets met, parameters recovered, shipped file up to date."""

from dataclasses import replace

import pytest

from ems_core.calibration import ReferenceTargets, calibrate, reference_figures, within_tolerance
from ems_core.station import Station, default_station

#: least_squares runs to xtol = ftol = 1e-14 on a well-conditioned 2 × 2 system
RECOVERY_RTOL = 1e-6


def test_default_station_reproduces_the_paper_reference_case():
    fig = reference_figures(default_station())
    assert all(within_tolerance(fig).values()), fig
    assert fig.mean_pm10_ugm3 == pytest.approx(108, abs=1)
    assert fig.max_pm10_ugm3 == pytest.approx(182, abs=2)
    assert fig.energy_kwh == pytest.approx(2160, abs=10)
    assert fig.cost_eur == pytest.approx(161, abs=1)


def test_calibration_recovers_the_parameters_that_made_the_figures():
    truth = Station()
    ratio = truth.timetable.price_peak_eur_per_kwh / truth.timetable.price_offpeak_eur_per_kwh  # held by calibrate
    truth = replace(
        truth,
        air=replace(truth.air, generation_ug_h_per_m3=0.9, natural_ventilation_per_train=0.2),
        timetable=replace(truth.timetable, demand_base_kw=50.0, price_offpeak_eur_per_kwh=0.06, price_peak_eur_per_kwh=0.06 * ratio),
    )
    from ems_core.calibration import _with_air

    truth = _with_air(truth, 0.9, 0.2)
    fig = reference_figures(truth)
    targets = ReferenceTargets(fig.mean_pm10_ugm3, fig.max_pm10_ugm3, fig.energy_kwh, fig.cost_eur)
    got = calibrate(Station(), targets).station  # starts from STATION.md's proposal
    assert got.air.generation_ug_h_per_m3 == pytest.approx(0.9, rel=RECOVERY_RTOL)
    assert got.air.natural_ventilation_per_train == pytest.approx(0.2, rel=RECOVERY_RTOL)
    assert got.timetable.demand_base_kw == pytest.approx(50.0, rel=RECOVERY_RTOL)
    assert got.timetable.price_offpeak_eur_per_kwh == pytest.approx(0.06, rel=RECOVERY_RTOL)
    assert got.timetable.price_peak_eur_per_kwh == pytest.approx(0.06 * ratio, rel=RECOVERY_RTOL)


def test_shipped_station_is_a_fresh_calibration():
    """The TOML in ems_core/data was written by `python -m ems_core calibrate`, not by hand."""
    fresh = calibrate(Station()).station
    shipped = default_station()
    for section in ("air", "timetable"):
        a, b = getattr(fresh, section), getattr(shipped, section)
        for k, v in vars(a).items():
            if isinstance(v, float):
                assert getattr(b, k) == pytest.approx(v, rel=1e-9), f"{section}.{k} is stale: rerun `python -m ems_core calibrate`"
    res = shipped.calibration["residuals"]
    assert max(abs(v) for v in res.values()) < 1e-6
