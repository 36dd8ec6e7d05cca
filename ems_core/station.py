"""The station: every parameter with its unit, its comment and its provenance.

A :class:`Station` is an immutable, validated bundle of the paper's
parameters (§II), grouped by the part of the system they describe. Units are
in the field names (``capacity_kwh``, ``airflow_high_m3s``); the paper's SoC in
"%" is a fraction of ``capacity_kwh`` and every SoC here is in kWh.

Every value carries its provenance (``seen`` in a public source, ``proposed``
from inference, ``calibrated`` by :mod:`ems_core.calibration`, or a modelling
``choice``), keyed by its dotted name, as in ``../shared/STATION.md``.

Time convention (paper §III-A): step ``t`` covers ``[tΔ, (t+1)Δ)``; the
transition ``t → t+1`` uses the exogenous values indexed ``t+1``. Daily input
arrays therefore have ``T + 1`` entries: entry ``k ≥ 1`` is the value on
``[(k-1)Δ, kΔ)`` (taken at its midpoint), entry ``0`` the last interval of
the previous (identical) day.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal, Mapping

import numpy as np

from ems_core import paths

Status = Literal["seen", "proposed", "calibrated", "choice"]
_STATUSES = ("seen", "proposed", "calibrated", "choice")


class StationError(ValueError):
    """A station parameter is missing, of the wrong kind or out of range."""


@dataclass(frozen=True)
class Provenance:
    status: Status  # seen | proposed | calibrated | choice
    source: str  # where the value comes from, in words a reader can follow


@dataclass(frozen=True)
class TimeGrid:
    timestep_min: float = 2.0  # Δ, decision step (paper §III-A)
    horizon_h: float = 24.0  # T0, one day

    @property
    def dt_h(self) -> float:
        """Δ in hours."""
        return self.timestep_min / 60.0

    @property
    def n_steps(self) -> int:
        """T = T0 / Δ."""
        return int(round(self.horizon_h / self.dt_h))

    def interval_midpoints_h(self) -> np.ndarray:
        """Midpoint (h, in [0, T0)) of the interval that entry k of a daily array covers."""
        k = np.arange(self.n_steps + 1)
        return np.mod((k - 0.5) * self.dt_h, self.horizon_h)


@dataclass(frozen=True)
class Battery:
    capacity_kwh: float = 80.0  # nominal energy capacity
    soc_min_kwh: float = 24.0  # lower SoC bound s_min (30 % of capacity)
    soc_max_kwh: float = 72.0  # upper SoC bound s_max (90 % of capacity)
    charge_efficiency: float = 0.95  # ρ_c in (0, 1]
    discharge_efficiency: float = 0.95  # ρ_d in (0, 1]
    power_min_kw: float = -100.0  # u^b lower bound (discharge, ≤ 0)
    power_max_kw: float = 100.0  # u^b upper bound (charge, ≥ 0)
    initial_soc_kwh: float = 24.0  # s_0: at the floor, so no strategy starts with free energy


@dataclass(frozen=True)
class Ventilation:
    airflow_low_m3s: float = 30.0  # low mode airflow
    airflow_high_m3s: float = 60.0  # high ("comfort") mode airflow, the reference case
    efficiency_m3_per_kwh: float = 9600.0  # ρ_v, air moved per kWh of fan electricity

    @property
    def airflows_m3s(self) -> tuple[float, float]:
        return (self.airflow_low_m3s, self.airflow_high_m3s)

    @property
    def powers_kw(self) -> tuple[float, float]:
        """u^v of each mode (kW): airflow (m³/h) / ρ_v (m³/kWh)."""
        return tuple(q * 3600.0 / self.efficiency_m3_per_kwh for q in self.airflows_m3s)


@dataclass(frozen=True)
class AirQuality:
    volume_m3: float = 20_000.0  # v, station volume as a single zone
    deposition_per_h: float = 1.0  # δ, apparent deposition rate
    generation_ug_h_per_m3: float = 0.7494  # α, particle generation by braking trains (× n²)
    natural_ventilation_per_train: float = 0.1294  # β, piston-effect air exchange per train (× n)
    initial_pm10_ugm3: float = 71.6  # c_0: periodic steady state of the reference day


@dataclass(frozen=True)
class Timetable:
    """Deterministic daily inputs: trains, demand, prices, outdoor PM10."""

    trains_breaks_h: tuple[float, ...] = (0.0, 1.25, 5.5, 7.0, 9.5, 16.5, 19.5, 21.0, 24.0)
    trains_per_h: tuple[float, ...] = (24, 0, 36, 64, 52, 64, 44, 32)  # n_t, both directions
    demand_night_kw: float = 30.0  # d_t while no train runs
    demand_base_kw: float = 58.49  # d_t in service = base + per_train × n_t
    demand_per_train_kw: float = 0.35
    price_offpeak_eur_per_kwh: float = 0.0545  # p_t from offpeak_start_h to offpeak_end_h
    price_peak_eur_per_kwh: float = 0.0817  # p_t otherwise
    offpeak_start_h: float = 22.0
    offpeak_end_h: float = 6.0
    outdoor_base_ugm3: float = 25.0  # c^o_t baseline
    # Gaussian bumps on c^o_t: (centre h, width h, amplitude µg/m³)
    outdoor_bumps: tuple[tuple[float, float, float], ...] = (
        (8.5, 1.5, 6.0),
        (18.5, 1.5, 5.0),
        (3.5, 1.5, -4.0),
    )


@dataclass(frozen=True)
class Braking:
    """Parameters of the braking-energy scenario generator (ems_core.scenarios)."""

    event_median_kwh: float = 1.5  # median energy of one braking event
    event_sigma_log: float = 0.35  # σ of log event energy
    receptivity_ar: float = 0.9  # X_{t+1} = ar·X_t + sd·ε: slowly varying line receptivity
    receptivity_sd: float = 0.15


@dataclass(frozen=True)
class Objective:
    pm10_price_eur_m3_per_ug: float = 5e-4  # λ, price of PM10 discomfort per step (not money)


@dataclass(frozen=True)
class DailyInputs:
    """The deterministic exogenous arrays, each of length T + 1 (see module doc)."""

    trains_per_h: np.ndarray  # n_t (h⁻¹)
    demand_kw: np.ndarray  # d_t (kW)
    price_eur_per_kwh: np.ndarray  # p_t (€/kWh)
    outdoor_pm10_ugm3: np.ndarray  # c^o_t (µg/m³)
    midpoints_h: np.ndarray  # the time (h) each entry stands for


_ICSP = "ICSP 2016 slides, trigaut/trigaut.github.io docs/ICSP16TRigaut.pdf"
_PGMO = "PGMO 2016 slides, trigaut/trigaut.github.io docs/PGMO16TRigaut.pdf"
_STATION_MD = "../shared/STATION.md, 'Proposed' table"

#: Provenance of the dataclass defaults (../shared/STATION.md, value by value).
DEFAULT_PROVENANCE: dict[str, Provenance] = {
    "time.timestep_min": Provenance("seen", "paper §III-A: Δ = 2 min"),
    "time.horizon_h": Provenance("seen", "paper §III-A: T0 = 24 h"),
    "battery.capacity_kwh": Provenance("seen", f"80 kWh battery, {_PGMO}"),
    "battery.soc_min_kwh": Provenance("seen", f"30 % floor in the SoC plot of {_PGMO}; paper §II-A example 30 %"),
    "battery.soc_max_kwh": Provenance("seen", "paper §II-A example bounds 30 %-90 %"),
    "battery.charge_efficiency": Provenance("proposed", _STATION_MD),
    "battery.discharge_efficiency": Provenance("proposed", _STATION_MD),
    "battery.power_min_kw": Provenance("proposed", f"{_STATION_MD}: power bound about ±100 kW"),
    "battery.power_max_kw": Provenance("proposed", f"{_STATION_MD}: power bound about ±100 kW"),
    "battery.initial_soc_kwh": Provenance("choice", "at the floor: final cost K = 0, so a full start would be free energy (STATION.md)"),
    "ventilation.airflow_low_m3s": Provenance("seen", f"optimized ventilation switching 30/60 m³/s, {_ICSP}"),
    "ventilation.airflow_high_m3s": Provenance("seen", "paper §V-A reference case; operator's 'comfort mode'"),
    "ventilation.efficiency_m3_per_kwh": Provenance("proposed", f"ventilation ≈ 25 % of 2,160 kWh ({_ICSP} pie chart)"),
    "air.volume_m3": Provenance("proposed", f"{_STATION_MD}: 10.8 air changes/h at 60 m³/s, inside 4-40"),
    "air.deposition_per_h": Provenance("proposed", f"{_STATION_MD}: order of magnitude of PM10 deposition"),
    "air.generation_ug_h_per_m3": Provenance("proposed", _STATION_MD),
    "air.natural_ventilation_per_train": Provenance("proposed", _STATION_MD),
    "air.initial_pm10_ugm3": Provenance("proposed", f"{_STATION_MD}: periodic steady state of the reference day"),
    "timetable.trains_breaks_h": Provenance("seen", "Paris metro public timetables: service 05:30-01:15, peak headways 2-3 min"),
    "timetable.trains_per_h": Provenance("proposed", f"{_STATION_MD}, from the public timetables"),
    "timetable.demand_night_kw": Provenance("proposed", _STATION_MD),
    "timetable.demand_base_kw": Provenance("proposed", _STATION_MD),
    "timetable.demand_per_train_kw": Provenance("proposed", _STATION_MD),
    "timetable.price_offpeak_eur_per_kwh": Provenance("proposed", _STATION_MD),
    "timetable.price_peak_eur_per_kwh": Provenance("proposed", _STATION_MD),
    "timetable.offpeak_start_h": Provenance("proposed", f"{_STATION_MD}: off-peak 22-6 h"),
    "timetable.offpeak_end_h": Provenance("proposed", f"{_STATION_MD}: off-peak 22-6 h"),
    "timetable.outdoor_base_ugm3": Provenance("seen", f"50 outdoor PM10 scenarios centred near 25 µg/m³, {_ICSP}"),
    "timetable.outdoor_bumps": Provenance("proposed", f"{_STATION_MD}: morning +6, evening +5, night -4 (Gaussian, 1.5 h wide: our choice)"),
    "braking.event_median_kwh": Provenance("proposed", f"{_STATION_MD}; about 2 kWh a braking in {_PGMO}"),
    "braking.event_sigma_log": Provenance("proposed", _STATION_MD),
    "braking.receptivity_ar": Provenance("proposed", f"{_STATION_MD}: slowly varying line receptivity"),
    "braking.receptivity_sd": Provenance("proposed", _STATION_MD),
    "objective.pm10_price_eur_m3_per_ug": Provenance("choice", "λ: placeholder of ../shared/MPC_NOTES.md until the λ sweep (assessment) sets it"),
}


@dataclass(frozen=True)
class Station:
    name: str = "Paris-like default station"
    time: TimeGrid = field(default_factory=TimeGrid)
    battery: Battery = field(default_factory=Battery)
    ventilation: Ventilation = field(default_factory=Ventilation)
    air: AirQuality = field(default_factory=AirQuality)
    timetable: Timetable = field(default_factory=Timetable)
    braking: Braking = field(default_factory=Braking)
    objective: Objective = field(default_factory=Objective)
    provenance: Mapping[str, Provenance] = field(default_factory=lambda: dict(DEFAULT_PROVENANCE), compare=False)
    calibration: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self):
        validate(self)

    # -- derived quantities -------------------------------------------------
    @property
    def dt_h(self) -> float:
        return self.time.dt_h

    @property
    def n_steps(self) -> int:
        return self.time.n_steps

    @cached_property
    def inputs(self) -> DailyInputs:
        return daily_inputs(self)

    def replace(self, **changes: Any) -> "Station":
        """A copy with some fields changed: ``s.replace(battery__capacity_kwh=100)``.

        Keys with a double underscore reach into a section; provenance of a
        changed value becomes ``choice: set by the user``.
        """
        sections: dict[str, dict[str, Any]] = {}
        top: dict[str, Any] = {}
        prov = dict(self.provenance)
        for key, value in changes.items():
            if "__" in key:
                sec, name = key.split("__", 1)
                sections.setdefault(sec, {})[name] = value
                prov[f"{sec}.{name}"] = Provenance("choice", "set by the user")
            else:
                top[key] = value
        for sec, vals in sections.items():
            top[sec] = dataclasses.replace(getattr(self, sec), **vals)
        top.setdefault("provenance", prov)
        return dataclasses.replace(self, **top)

    def parameter_names(self) -> list[str]:
        return [f"{sec}.{f.name}" for sec in _SECTIONS for f in dataclasses.fields(getattr(self, sec))]

    # -- TOML ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name}
        for sec in _SECTIONS:
            out[sec] = {k: _to_toml_value(v) for k, v in dataclasses.asdict(getattr(self, sec)).items()}
        out["provenance"] = {k: {"status": p.status, "source": p.source} for k, p in sorted(self.provenance.items())}
        if self.calibration:
            out["calibration"] = dict(self.calibration)
        return out

    def to_toml(self, path: str | Path) -> Path:
        import tomli_w

        path = Path(path)
        path.write_text(
            "# ems-subway station file: units are in the names; provenance per value below.\n"
            + tomli_w.dumps(self.to_dict())
        )
        return path


_SECTIONS = ("time", "battery", "ventilation", "air", "timetable", "braking", "objective")
_SECTION_TYPES = {
    "time": TimeGrid,
    "battery": Battery,
    "ventilation": Ventilation,
    "air": AirQuality,
    "timetable": Timetable,
    "braking": Braking,
    "objective": Objective,
}


def _to_toml_value(v):
    if isinstance(v, tuple):
        return [_to_toml_value(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _to_field_value(v):
    if isinstance(v, list):
        return tuple(_to_field_value(x) for x in v)
    return v


def from_dict(d: Mapping[str, Any]) -> Station:
    unknown = set(d) - set(_SECTIONS) - {"name", "provenance", "calibration"}
    if unknown:
        raise StationError(f"unknown station section(s): {sorted(unknown)}")
    kwargs: dict[str, Any] = {"name": d.get("name", "unnamed station")}
    for sec in _SECTIONS:
        cls = _SECTION_TYPES[sec]
        values = dict(d.get(sec, {}))
        allowed = {f.name for f in dataclasses.fields(cls)}
        bad = set(values) - allowed
        if bad:
            raise StationError(f"unknown field(s) in [{sec}]: {sorted(bad)}; expected some of {sorted(allowed)}")
        kwargs[sec] = cls(**{k: _to_field_value(v) for k, v in values.items()})
    prov = {}
    for key, p in d.get("provenance", {}).items():
        if p.get("status") not in _STATUSES:
            raise StationError(f"provenance of {key!r}: status must be one of {_STATUSES}, got {p.get('status')!r}")
        prov[key] = Provenance(p["status"], str(p.get("source", "")))
    kwargs["provenance"] = prov
    kwargs["calibration"] = dict(d.get("calibration", {}))
    return Station(**kwargs)


def load_station(path: str | Path) -> Station:
    """Read a station TOML file (see ``ems_core/data/default_station.toml``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"station file not found: {path}")
    with path.open("rb") as f:
        return from_dict(tomllib.load(f))


def default_station() -> Station:
    """The shipped Paris-like station, calibrated on the paper's reference case."""
    return load_station(paths.DEFAULT_STATION_TOML)


# -- validation ----------------------------------------------------------------


def _finite(name: str, x: float) -> None:
    if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
        raise StationError(f"{name} must be a finite number, got {x!r}")


def _positive(name: str, x: float) -> None:
    _finite(name, x)
    if x <= 0:
        raise StationError(f"{name} must be positive, got {x!r}")


def validate(s: Station) -> None:
    """Raise :class:`StationError` naming the first parameter out of range. Nothing is clipped."""
    for sec in _SECTIONS:
        obj = getattr(s, sec)
        if not isinstance(obj, _SECTION_TYPES[sec]):
            raise StationError(f"station.{sec} must be a {_SECTION_TYPES[sec].__name__}")
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if isinstance(v, float | int) and not isinstance(v, bool):
                _finite(f"{sec}.{f.name}", v)

    t = s.time
    _positive("time.timestep_min", t.timestep_min)
    _positive("time.horizon_h", t.horizon_h)
    if abs(t.horizon_h / t.dt_h - round(t.horizon_h / t.dt_h)) > 1e-9:
        raise StationError("time.horizon_h must be a whole number of time steps")

    b = s.battery
    _positive("battery.capacity_kwh", b.capacity_kwh)
    if not (0.0 <= b.soc_min_kwh <= b.capacity_kwh and 0.0 <= b.soc_max_kwh <= b.capacity_kwh):
        raise StationError(
            f"battery SoC bounds [{b.soc_min_kwh}, {b.soc_max_kwh}] kWh must lie within [0, capacity_kwh={b.capacity_kwh}]"
        )
    if b.soc_min_kwh >= b.soc_max_kwh:
        raise StationError(f"battery SoC bounds reversed or empty: soc_min_kwh={b.soc_min_kwh} >= soc_max_kwh={b.soc_max_kwh}")
    for name in ("charge_efficiency", "discharge_efficiency"):
        e = getattr(b, name)
        if not (0.0 < e <= 1.0):
            raise StationError(f"battery.{name} must be in (0, 1], got {e}")
    if not (b.power_min_kw <= 0.0 <= b.power_max_kw) or b.power_min_kw == b.power_max_kw:
        raise StationError(
            f"battery power bounds must satisfy power_min_kw <= 0 <= power_max_kw and differ, got [{b.power_min_kw}, {b.power_max_kw}]"
        )
    if not (b.soc_min_kwh <= b.initial_soc_kwh <= b.soc_max_kwh):
        raise StationError(
            f"battery.initial_soc_kwh={b.initial_soc_kwh} lies outside the SoC window [{b.soc_min_kwh}, {b.soc_max_kwh}]"
        )

    v = s.ventilation
    _positive("ventilation.airflow_low_m3s", v.airflow_low_m3s)
    _positive("ventilation.airflow_high_m3s", v.airflow_high_m3s)
    if v.airflow_low_m3s >= v.airflow_high_m3s:
        raise StationError(
            f"ventilation airflow modes must be two distinct positive values with low < high, got {v.airflows_m3s}"
        )
    _positive("ventilation.efficiency_m3_per_kwh", v.efficiency_m3_per_kwh)

    a = s.air
    _positive("air.volume_m3", a.volume_m3)
    for name in ("deposition_per_h", "generation_ug_h_per_m3", "natural_ventilation_per_train", "initial_pm10_ugm3"):
        if getattr(a, name) < 0:
            raise StationError(f"air.{name} must be non-negative, got {getattr(a, name)}")

    tt = s.timetable
    breaks, values = tt.trains_breaks_h, tt.trains_per_h
    if any(not isinstance(x, (int, float)) or not math.isfinite(x) for x in (*breaks, *values)):
        raise StationError("timetable.trains_breaks_h and trains_per_h must be finite numbers (no NaN)")
    if len(breaks) != len(values) + 1:
        raise StationError(
            f"timetable profile of the wrong length: {len(breaks)} breaks need {len(breaks) - 1} values, got {len(values)}"
        )
    if breaks[0] != 0.0 or abs(breaks[-1] - t.horizon_h) > 1e-12 or any(np.diff(breaks) <= 0):
        raise StationError(f"timetable.trains_breaks_h must increase strictly from 0 to horizon_h={t.horizon_h}")
    if any(x < 0 for x in values):
        raise StationError("timetable.trains_per_h must be non-negative")
    for name in ("demand_night_kw", "demand_base_kw", "demand_per_train_kw"):
        if getattr(tt, name) < 0:
            raise StationError(f"timetable.{name} must be non-negative, got {getattr(tt, name)}")
    for name in ("price_offpeak_eur_per_kwh", "price_peak_eur_per_kwh"):
        if getattr(tt, name) < 0:
            raise StationError(f"negative price: timetable.{name} = {getattr(tt, name)}")
    for bump in tt.outdoor_bumps:
        if len(bump) != 3 or any(not math.isfinite(x) for x in bump) or bump[1] <= 0:
            raise StationError(f"timetable.outdoor_bumps entries are (centre_h, width_h > 0, amplitude), got {bump}")

    br = s.braking
    _positive("braking.event_median_kwh", br.event_median_kwh)
    if br.event_sigma_log < 0 or br.receptivity_sd < 0:
        raise StationError("braking.event_sigma_log and receptivity_sd must be non-negative")
    if not (-1.0 < br.receptivity_ar < 1.0):
        raise StationError(f"braking.receptivity_ar must lie in (-1, 1) for a stationary factor, got {br.receptivity_ar}")

    if s.objective.pm10_price_eur_m3_per_ug < 0:
        raise StationError("objective.pm10_price_eur_m3_per_ug (λ) must be non-negative")

    inp = daily_inputs(s)
    if np.min(inp.outdoor_pm10_ugm3) < 0:
        raise StationError("outdoor PM10 profile goes negative: check timetable.outdoor_bumps")


def daily_inputs(s: Station) -> DailyInputs:
    """The exogenous arrays of length T + 1 (entry k: interval [(k-1)Δ, kΔ))."""
    tt = s.timetable
    mid = s.time.interval_midpoints_h()
    idx = np.searchsorted(np.asarray(tt.trains_breaks_h), mid, side="right") - 1
    n = np.asarray(tt.trains_per_h, dtype=float)[idx]
    demand = np.where(n > 0, tt.demand_base_kw + tt.demand_per_train_kw * n, tt.demand_night_kw)
    start, end = tt.offpeak_start_h, tt.offpeak_end_h
    offpeak = (mid >= start) | (mid < end) if start > end else (mid >= start) & (mid < end)
    price = np.where(offpeak, tt.price_offpeak_eur_per_kwh, tt.price_peak_eur_per_kwh)
    co = np.full_like(mid, tt.outdoor_base_ugm3)
    H = s.time.horizon_h
    for centre, width, amp in tt.outdoor_bumps:
        d = np.abs(mid - centre)
        d = np.minimum(d, H - d)  # periodic day
        co += amp * np.exp(-0.5 * (d / width) ** 2)
    for arr in (n, demand, price, co, mid):
        arr.setflags(write=False)
    return DailyInputs(trains_per_h=n, demand_kw=demand, price_eur_per_kwh=price, outdoor_pm10_ugm3=co, midpoints_h=mid)
