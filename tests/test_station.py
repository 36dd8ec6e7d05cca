"""Station object: TOML round trip, provenance, validation errors."""

import dataclasses
import math

import numpy as np
import pytest

from ems_core import paths
from ems_core.station import Station, StationError, default_station, load_station


def test_default_station_loads_and_every_parameter_has_provenance():
    s = default_station()
    missing = [k for k in s.parameter_names() if k not in s.provenance]
    assert missing == []
    assert {p.status for p in s.provenance.values()} <= {"seen", "proposed", "calibrated", "choice"}
    # the calibrated values are marked as such
    assert s.provenance["air.generation_ug_h_per_m3"].status == "calibrated"


def test_toml_round_trip(tmp_path):
    s = default_station()
    path = s.to_toml(tmp_path / "s.toml")
    s2 = load_station(path)
    assert s2 == s
    assert s2.provenance == s.provenance
    assert s2.calibration == s.calibration


def test_missing_station_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="station file not found"):
        load_station(tmp_path / "nope.toml")


def test_unknown_field_in_toml_is_refused(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[battery]\ncapacity_kwh = 80.0\ncapacity_mwh = 1.0\n')
    with pytest.raises(StationError, match=r"unknown field\(s\) in \[battery\]: \['capacity_mwh'\]"):
        load_station(p)


def test_daily_inputs_shapes_and_periodicity():
    s = default_station()
    inp = s.inputs
    T = s.n_steps
    assert T == 720
    for arr in (inp.trains_per_h, inp.demand_kw, inp.price_eur_per_kwh, inp.outdoor_pm10_ugm3):
        assert arr.shape == (T + 1,)
        assert np.all(np.isfinite(arr))
    # entry 0 is the previous day's last interval, identical to entry T
    assert inp.trains_per_h[0] == inp.trains_per_h[T]
    assert inp.outdoor_pm10_ugm3[0] == pytest.approx(inp.outdoor_pm10_ugm3[T])
    # no train between 1.25 h and 5.5 h: demand at its night value
    night = (inp.midpoints_h > 1.25) & (inp.midpoints_h < 5.5)
    assert np.all(inp.trains_per_h[night] == 0)
    assert np.all(inp.demand_kw[night] == s.timetable.demand_night_kw)


def test_replace_marks_provenance_as_user_choice():
    s = default_station().replace(battery__capacity_kwh=100.0, battery__soc_max_kwh=90.0)
    assert s.battery.capacity_kwh == 100.0
    assert s.provenance["battery.capacity_kwh"].status == "choice"


def _sec(section, **kw):
    base = getattr(Station(), section)
    return {section: dataclasses.replace(base, **kw)}


@pytest.mark.parametrize(
    "changes, message",
    [
        (_sec("air", volume_m3=0.0), "air.volume_m3 must be positive"),
        (_sec("air", volume_m3=-5.0), "air.volume_m3 must be positive"),
        (_sec("battery", capacity_kwh=-80.0), "battery.capacity_kwh must be positive"),
        (_sec("battery", soc_max_kwh=90.0), r"SoC bounds \[24.0, 90.0\] kWh must lie within \[0, capacity_kwh=80.0\]"),
        (_sec("battery", soc_min_kwh=-1.0), "must lie within"),
        (_sec("battery", soc_min_kwh=60.0, soc_max_kwh=30.0, initial_soc_kwh=40.0), "SoC bounds reversed or empty"),
        (_sec("battery", charge_efficiency=1.2), r"battery.charge_efficiency must be in \(0, 1\]"),
        (_sec("battery", discharge_efficiency=0.0), r"battery.discharge_efficiency must be in \(0, 1\]"),
        (_sec("battery", power_min_kw=10.0), "power_min_kw <= 0 <= power_max_kw"),
        (_sec("battery", initial_soc_kwh=10.0), "initial_soc_kwh=10.0 lies outside the SoC window"),
        (_sec("ventilation", airflow_low_m3s=60.0), "two distinct positive values"),
        (_sec("ventilation", airflow_low_m3s=-30.0), "airflow_low_m3s must be positive"),
        (_sec("timetable", trains_per_h=(24, 0, 36)), "profile of the wrong length"),
        (_sec("timetable", trains_per_h=(24, 0, 36, 64, math.nan, 64, 44, 32)), "no NaN"),
        (_sec("timetable", price_peak_eur_per_kwh=-0.01), "negative price: timetable.price_peak_eur_per_kwh"),
        (_sec("timetable", trains_breaks_h=(0.0, 1.25, 5.5, 7.0, 9.5, 16.5, 19.5, 21.0, 23.0)), "increase strictly from 0 to horizon_h"),
        (_sec("air", deposition_per_h=math.nan), "air.deposition_per_h must be a finite number"),
        (_sec("braking", receptivity_ar=1.0), "receptivity_ar must lie in"),
        (_sec("objective", pm10_price_eur_m3_per_ug=-1.0), "must be non-negative"),
    ],
)
def test_validation_errors_are_named(changes, message):
    with pytest.raises(StationError, match=message):
        Station(**changes)


def test_shipped_station_file_is_the_package_data():
    assert paths.DEFAULT_STATION_TOML.is_file()
    assert paths.DEFAULT_STATION_TOML.parent == paths.PACKAGE_DIR / "data"


def test_readme_sections_are_filled_from_files(tmp_path):
    from ems_core.outputs import fill_marked_sections, update_readme

    text = "a\n<!-- BEGIN t -->\nold\n<!-- END t -->\nb\n"
    assert fill_marked_sections(text, {"t": "| x |\n"}) == "a\n<!-- BEGIN t -->\n| x |\n<!-- END t -->\nb\n"
    with pytest.raises(KeyError, match="no section marked 'u'"):
        fill_marked_sections(text, {"u": "x"})
    (tmp_path / "README.md").write_text(text)
    (tmp_path / "t.md").write_text("new\n")
    assert update_readme(tmp_path / "README.md", tmp_path) == ["t"]
    assert "new" in (tmp_path / "README.md").read_text()
