"""A solved SDPO or SDPA as a file to take away: export, load, decide, serve.

One ``.npz`` without pickle, its value functions compact (:mod:`ems_core.beyond.policy_values`),
read back into the project's own policy objects; the format, what a loaded policy decides
and when a file is refused: docs/policy-format.md. The CLI's ``policy export``, ``decide``
and ``serve`` call :func:`export_for_station`, :meth:`ExportedPolicy.decide` and :func:`serve`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ems_core import __version__, fingerprint, outputs
from ems_core.beyond import policy_values
from ems_core.dynamics import SOC_ROUNDING_TOL_KWH, as_stage_data
from ems_core.laws import LogAR1
from ems_core.sdp.grids import Grids
from ems_core.sdp.policy import SdpaPolicy, SdpoPolicy
from ems_core.sdp.solve import SdpResult
from ems_core.station import Station, StationError, from_dict

FORMAT = "ems-subway/policy"
#: Bumped whenever the file's layout or the meaning of an entry changes; a reader refuses any other.
#: Version 2: the header's ``header_sha256``, a checksum of every other entry of the header.
#: Version 3: the value functions as compressed slabs, V_1..V_{T-1}, float32 where checked (policy_values).
FORMAT_VERSION = 3
#: The sections the station digest covers: the station itself, not its name, λ, provenance or calibration.
STATION_SECTIONS = ("time", "battery", "ventilation", "air", "timetable", "braking")
#: The log-AR(1) law: scalar fields (in the header) and array fields (in the npz, prefixed "law__").
LAW_SCALARS = ("a", "centred", "a_stderr", "n_pairs", "n_scenarios", "mean_log_all")
LAW_ARRAYS = ("p_on_after_on", "p_on_after_off", "p_on", "mean_log", "residual_values", "residual_offsets",
              "residual_fallback", "positive_values", "positive_offsets")
GRID_ARRAYS = ("soc_kwh", "pm10_ugm3", "ub_kw", "ub_online_kw", "w_kwh")
#: The stage data the online search reads (ems_core.dynamics.StageData, sdp.policy.online_records):
#: arrays ("stage__") and scalars.
STAGE_ARRAYS = ("pm10_a", "pm10_b", "price_eur_per_kwh", "load_kwh")
STAGE_SCALARS = ("dt_h", "charge_efficiency", "discharge_efficiency", "soc_min_kwh", "soc_max_kwh", "power_min_kw",
                 "power_max_kw", "pm10_price", "soc0_kwh", "pm10_0_ugm3")
_KINDS = {"sdpo": SdpoPolicy, "sdpa": SdpaPolicy}
_MODES = ("low", "high")


class PolicyFileError(ValueError):
    """A policy file that cannot be used, and why."""


def station_digest(station: Station) -> str:
    """SHA-256 of the station's sections :data:`STATION_SECTIONS`, as canonical JSON."""
    d = station.to_dict()
    payload = {sec: d[sec] for sec in STATION_SECTIONS}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def code_version() -> str:
    """The code digest of this module and every module it can run."""
    return fingerprint.code_digest("ems_core.beyond.policy_file")


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def header_checksum(header: dict[str, Any]) -> str:
    """``header_sha256``: the digest of every other entry of the header, as its JSON reads back."""
    return fingerprint.digest({k: v for k, v in header.items() if k != "header_sha256"}, length=64)


def _differences(a: dict, b: dict) -> list[str]:
    """The dotted fields that differ between two station dicts, with both values."""
    out = []
    for sec in STATION_SECTIONS:
        for k in sorted(set(a.get(sec, {})) | set(b.get(sec, {}))):
            va, vb = a.get(sec, {}).get(k), b.get(sec, {}).get(k)
            if va != vb:
                out.append(f"{sec}.{k}: {va!r} in the file, {vb!r} here")
    return out


# -- export --------------------------------------------------------------------------


def export_policy(policy: SdpoPolicy | SdpaPolicy, path: str | Path, *, station: Station,
                  built_from: dict[str, Any] | None = None) -> Path:
    """Write ``policy``, solved for ``station``, to ``path`` whole or not at all (docs/policy-format.md).

    ``built_from`` (profile, optimization set, λ rule) is recorded as given.
    """
    kind = next((k for k, cls in _KINDS.items() if type(policy) is cls), None)
    if kind is None:
        raise TypeError(f"export_policy takes an SdpoPolicy or an SdpaPolicy, got {type(policy).__name__}")
    if policy.result.n_mode_states:
        raise ValueError(f"format version {FORMAT_VERSION} holds no ventilation mode state: a policy solved for "
                         "a station with a switching cost or a minimum dwell cannot be exported")
    law = policy.law
    if not isinstance(law, LogAR1):
        raise TypeError(f"the online law must be an ems_core.laws.LogAR1 to be exported, got {type(law).__name__}")
    data = as_stage_data(station)
    if data.fingerprint() != policy.data.fingerprint():
        raise ValueError(f"this policy was not solved for station {station.name!r}: their stage data differ")
    arrays, values_record = _arrays(policy, data, station)
    header = _header(policy, kind, station, data, arrays, built_from) | {"values": values_record}
    header = json.loads(json.dumps(header, allow_nan=True))  # the checksum of the header as a reader parses it
    header["header_sha256"] = header_checksum(header)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with outputs.atomic_file(path, "wb") as f:  # whole, or the old file kept
        np.savez(f, header=np.array(json.dumps(header, allow_nan=True)), **arrays)
    return path


def _arrays(policy, data, station: Station) -> tuple[dict[str, np.ndarray], dict]:
    """The file's arrays (the value slabs, the grids, the online law's tables, the stage data) and the values' record."""
    law, grids = policy.law, policy.result.grids
    arrays, record = policy_values.encode_values(policy, station)
    for name in GRID_ARRAYS:
        g = getattr(grids, name)
        if g is not None:
            arrays[f"grid__{name}"] = np.ascontiguousarray(g, dtype=np.float64)
    for name in LAW_ARRAYS:
        arrays[f"law__{name}"] = np.ascontiguousarray(getattr(law, name))
    for name in STAGE_ARRAYS:
        arrays[f"stage__{name}"] = np.ascontiguousarray(getattr(data, name), dtype=np.float64)
    return arrays, record


def _header(policy, kind: str, station: Station, data, arrays: dict, built_from) -> dict:
    """The file's JSON header, with every array's checksum (the header's own is added by the caller)."""
    res, grids, law = policy.result, policy.result.grids, policy.law
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "strategy": policy.name,
        "n_atoms": policy.n_atoms,
        "station_sha256": station_digest(station),
        "station": station.to_dict(),
        "pm10_price_eur_m3_per_ug": station.objective.pm10_price_eur_m3_per_ug,
        "stage_fingerprint": data.fingerprint(),
        "stage": {k: float(getattr(data, k)) for k in STAGE_SCALARS},
        "n_steps": res.n_steps,
        "grids": {"name": grids.name, **grids.sizes()},
        "law": {"class": "ems_core.laws.LogAR1", **{k: getattr(law, k) for k in LAW_SCALARS}, "source": law.source},
        "code_version": code_version(),
        "ems_core_version": __version__,
        "result_key": res.key,
        "offline_time_s": res.offline_time_s,
        "built_from": built_from or {},
        "arrays": {k: {"dtype": str(v.dtype), "shape": list(v.shape), "sha256": _sha(v)} for k, v in arrays.items()},
    }


def export_for_station(strategy: str, station: Station, profile, path: str | Path, *, pm10_price: str | float = "tuned",
                       opt_set=None, force: bool = False) -> Path:
    """Build a profile's SDPO or SDPA (:mod:`ems_core.sdp.build`, through its caches) and export it.

    Parameters
    ----------
    strategy : {"sdpo", "sdpa"}
    pm10_price : "tuned", "station" or float
        λ: the assessment's rule (:mod:`ems_core.tuning`, default), the station's own, or this value.
    opt_set : ems_core.scenarios.ScenarioSet or None
        An optimization set, from ``scenarios import`` say, instead of the profile's.
    force : bool
        Overwrite an existing ``path``.
    """
    from ems_core import tuning
    from ems_core.profiles import get_profile
    from ems_core.scenarios import load_or_make_sets, require_optimization
    from ems_core.sdp.build import build_sdpa_policy, build_sdpo_policy

    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; pass --force to overwrite it")
    if strategy not in _KINDS:
        raise ValueError(f"strategy must be one of {sorted(_KINDS)}, got {strategy!r}")
    profile = get_profile(profile) if isinstance(profile, str) else profile
    generated = opt_set is None
    opt_set = load_or_make_sets(station, profile)[0] if generated else require_optimization(opt_set)
    if pm10_price == "tuned":
        if generated:  # the assessment's own choice, cached
            station, _ = tuning.tuned_station(profile, station)
        else:  # the same rule, on the given optimization set
            station = tuning.with_pm10_price(station, tuning.choose_pm10_price(station, profile, opt_set.braking_kwh).pm10_price)
        lam_rule = f"tuned: {station.provenance['objective.pm10_price_eur_m3_per_ug'].source}"
    elif pm10_price == "station":
        lam_rule = "the station's own value"
    else:
        station = tuning.with_pm10_price(station, float(pm10_price))
        lam_rule = "set by the user"
    build = build_sdpo_policy if strategy == "sdpo" else build_sdpa_policy
    policy = build(station, profile, opt_set)
    built_from = {"profile": profile.name, "profile_settings": profile.describe(), "pm10_price_rule": lam_rule,
                  "optimization_set": {k: v for k, v in opt_set.describe().items() if k != "generator"}
                  | {"generator_rule": opt_set.generator.get("rule", "")}}
    return export_policy(policy, path, station=station, built_from=built_from)


# -- load and decide -------------------------------------------------------------------


@dataclass(frozen=True)
class Decision:
    """The controls of one step and the expected cost from there on."""

    t: int  # the step decided, on [tΔ, (t+1)Δ)
    battery_kw: float  # u^b_t, > 0 charges the battery
    ventilation_mode: int  # 0 low, 1 high
    ventilation: str  # "low" | "high"
    airflow_m3s: float  # the mode's airflow
    expected_cost_to_go: float  # min over the controls of E[L_t + V_{t+1}]: € plus λ-priced PM10, from step t to T
    strategy: str  # "SDPO" | "SDPA"

    def as_dict(self) -> dict[str, Any]:
        """The fields as a dict."""
        return asdict(self)


class ExportedPolicy:
    """A policy read from a file: ``.policy`` the SdpoPolicy or SdpaPolicy, ``.station`` its station."""

    def __init__(self, policy: SdpoPolicy | SdpaPolicy, station: Station, header: dict[str, Any], path: Path):
        self.policy = policy
        self.station = station
        self.header = header
        self.path = path

    @property
    def n_steps(self) -> int:
        """T, the number of steps."""
        return self.policy.result.n_steps

    def read_all_values(self) -> None:
        """Decode every step's value slab now (each is otherwise decoded on its first decision)."""
        self.policy.result.values.read_all()

    def decide(self, t: int, soc_kwh: float, pm10_ugm3: float, w_kwh: float) -> Decision:
        """The decision at step ``t`` in state (SoC kWh, PM10 µg/m³) after the braking W_t = ``w_kwh`` (kWh).

        W_t is the energy braked on [(t−1)Δ, tΔ). PM10 beyond the grid is clamped, as in the closed loop.

        Raises
        ------
        ValueError
            ``t`` outside 0..T−1, a SoC outside the battery's window, a negative or non-finite PM10 or w.
        """
        T = self.n_steps
        if isinstance(t, bool) or int(t) != t or not (0 <= t < T):
            raise ValueError(f"t must be a step in 0..{T - 1}, got {t!r}")
        b = self.station.battery
        s = float(soc_kwh)
        if not (math.isfinite(s) and b.soc_min_kwh - SOC_ROUNDING_TOL_KWH <= s <= b.soc_max_kwh + SOC_ROUNDING_TOL_KWH):
            raise ValueError(f"soc_kwh must lie in the SoC window [{b.soc_min_kwh}, {b.soc_max_kwh}] kWh, got {soc_kwh!r}")
        for name, x in (("pm10_ugm3", pm10_ugm3), ("w_kwh", w_kwh)):
            if not (math.isfinite(float(x)) and float(x) >= 0):
                raise ValueError(f"{name} must be finite and non-negative, got {x!r}")
        u, m = self.policy.decide(int(t), s, float(pm10_ugm3), float(w_kwh))
        return Decision(int(t), u, m, _MODES[m], self.station.ventilation.airflows_m3s[m], float(self.policy.last_value),
                        self.policy.name)


def _refuse(path: Path, why: str) -> PolicyFileError:
    return PolicyFileError(f"policy file {path}: {why}")


def load_policy(path: str | Path, *, station: Station | None = None, check_code: bool = True) -> ExportedPolicy:
    """Read a file written by :func:`export_policy` into the project's own policy objects.

    Parameters
    ----------
    station : Station or None
        The station the caller means to run: a file solved for another is refused.
    check_code : bool
        Refuse a file written by another code version.

    Raises
    ------
    PolicyFileError
        The file is damaged, changed, of another format or code, or for another station.
    """
    path = Path(path)
    header, arrays = _read(path)
    _check_header(path, header, arrays, check_code)
    st = _check_station(path, header, station)
    policy = _rebuild(path, header, arrays, st)
    stored = {k: arrays.get(f"stage__{k}") for k in STAGE_ARRAYS}
    if policy.data.fingerprint() != header.get("stage_fingerprint") or not all(
        v is not None and np.array_equal(v, getattr(policy.data, k)) for k, v in stored.items()
    ):
        raise _refuse(path, "the station's stage data computed here differ from the file's (another dynamics code?)")
    return ExportedPolicy(policy, st, header, path)


def _read(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The file's header (a dict) and its other arrays, or :class:`PolicyFileError`."""
    if not path.is_file():
        raise PolicyFileError(f"policy file not found: {path}")
    try:
        arrays = fingerprint.read_npz(path)
    except fingerprint.DamagedFile as e:
        raise _refuse(path, f"truncated or corrupted ({e.reason})") from e
    if "header" not in arrays:
        raise _refuse(path, f"not a policy file (arrays {sorted(arrays)[:5]})")
    try:
        header = json.loads(str(arrays.pop("header")))
    except json.JSONDecodeError as e:
        raise _refuse(path, f"truncated or corrupted (its header: {e})") from e
    if not isinstance(header, dict):
        raise _refuse(path, "not a policy file (its header is not a JSON object)")
    return header, arrays


def _check_header(path: Path, header: dict, arrays: dict, check_code: bool) -> None:
    """Refuse another format, a changed header or array, or (``check_code``) another code version."""
    if header.get("format") != FORMAT:
        raise _refuse(path, f"format {header.get('format')!r}, expected {FORMAT!r}")
    if header.get("format_version") != FORMAT_VERSION:
        raise _refuse(path, f"format version {header.get('format_version')!r}; this code reads version {FORMAT_VERSION} only")
    if header.get("header_sha256") != header_checksum(header):
        raise _refuse(path, "its header does not match its checksum header_sha256: the file was changed")
    if check_code and header.get("code_version") != code_version():
        raise _refuse(path, f"written by another code version ({str(header.get('code_version'))[:12]}..., ems_core "
                            f"{header.get('ems_core_version')}); this code is {code_version()[:12]}... (ems_core {__version__}). "
                            "Another online search may decide differently: export the policy again with this code, or "
                            "pass check_code=False (--allow-other-code) to use it anyway")
    for k, info in header.get("arrays", {}).items():
        a = arrays.get(k)
        if a is None or str(a.dtype) != info["dtype"] or list(a.shape) != info["shape"] or _sha(a) != info["sha256"]:
            raise _refuse(path, f"array {k!r} is missing or does not match its checksum: the file was changed")
    if set(arrays) != set(header.get("arrays", {})):
        raise _refuse(path, f"arrays {sorted(set(arrays) - set(header.get('arrays', {})))} are not in the header")


def _check_station(path: Path, header: dict, station: Station | None) -> Station:
    """The file's own station, refused if invalid, changed, or not ``station`` (when given)."""
    try:
        st = from_dict(header["station"])
    except StationError as e:
        raise _refuse(path, f"its station is not valid here: {e}") from None
    if station_digest(st) != header.get("station_sha256"):
        raise _refuse(path, "its station does not match its station_sha256: the header was changed")
    if station is not None and station_digest(station) != header["station_sha256"]:
        diff = _differences(header["station"], station.to_dict())
        raise _refuse(path, f"solved for another station ({st.name!r}, {header['station_sha256'][:12]}...), not "
                            f"{station.name!r} ({station_digest(station)[:12]}...): " + "; ".join(diff))
    return st


def _rebuild(path: Path, header: dict, arrays: dict, st: Station):
    """The :class:`SdpoPolicy` or :class:`SdpaPolicy` the header and arrays describe."""
    kind = header.get("kind")
    if kind not in _KINDS:
        raise _refuse(path, f"kind {kind!r}, expected one of {sorted(_KINDS)}")
    n_atoms = header.get("n_atoms")
    if n_atoms is not None and (isinstance(n_atoms, bool) or not isinstance(n_atoms, int) or n_atoms < 1):
        raise _refuse(path, f"n_atoms {n_atoms!r}, expected null or a whole number ≥ 1")
    try:
        g = {name: arrays.get(f"grid__{name}") for name in GRID_ARRAYS}
        grids = Grids(g["soc_kwh"], g["pm10_ugm3"], g["ub_kw"], g["ub_online_kw"], g["w_kwh"], header["grids"]["name"])
        values = policy_values.decode_values(arrays, tuple(header["values"]["shape"]))
        result = SdpResult(kind, grids, values, None, {"total_s": header.get("offline_time_s")}, key=header.get("result_key", ""))
        law_arrays = {name: arrays[f"law__{name}"] for name in LAW_ARRAYS}
        for a in law_arrays.values():
            a.setflags(write=False)
        law = LogAR1(**{k: header["law"][k] for k in LAW_SCALARS}, **law_arrays, source=header["law"]["source"])
        policy = _KINDS[kind](result, st, law, n_atoms=n_atoms)
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        raise _refuse(path, f"its header or arrays lack what the policy needs ({type(e).__name__}: {e})") from None
    if policy.name != header.get("strategy"):
        raise _refuse(path, f"kind {kind!r} makes {policy.name}, but the header says strategy {header.get('strategy')!r}")
    return policy


# -- the decision service ----------------------------------------------------------------

#: the fields of a request line of the decision service (docs/policy-format.md, "The decision service")
REQUEST_FIELDS = ("t", "soc_kwh", "pm10_ugm3", "w_kwh")


def _request(line: str) -> tuple[dict, Any]:
    """(the request's fields, its ``id`` or None) of one line, or ValueError saying what is wrong with it."""
    try:
        req = json.loads(line)
    except json.JSONDecodeError as e:
        raise ValueError(f"not JSON ({e})") from None
    if not isinstance(req, dict):
        raise ValueError(f"a request is a JSON object with {list(REQUEST_FIELDS)}, got {type(req).__name__}")
    rid = req.get("id")
    unknown = sorted(set(req) - set(REQUEST_FIELDS) - {"id"})
    missing = [k for k in REQUEST_FIELDS if k not in req]
    if unknown or missing:
        raise ValueError("; ".join(([f"unknown fields {unknown}"] if unknown else [])
                                   + ([f"missing fields {missing}"] if missing else [])))
    for k in REQUEST_FIELDS:
        if isinstance(req[k], bool) or not isinstance(req[k], (int, float)):
            raise ValueError(f"{k} must be a number, got {req[k]!r}")
    return req, rid


def answer(pol: ExportedPolicy, line: str) -> dict[str, Any]:
    """The reply to one request line: the decision's fields, or ``{"error": ...}``; ``id`` echoed when given."""
    rid = None
    try:
        req, rid = _request(line)
        d = pol.decide(req["t"], req["soc_kwh"], req["pm10_ugm3"], req["w_kwh"]).as_dict()
    except ValueError as e:
        d = {"error": str(e)}
    if not math.isfinite(d.get("expected_cost_to_go", 0.0)):
        d["expected_cost_to_go"] = None  # no mode allowed: JSON has no infinity
    return d if rid is None else {"id": rid, **d}


def serve(pol: ExportedPolicy, lines, write) -> int:
    """Answer each request of ``lines`` (JSON text lines) with one JSON line given to ``write``; the count answered.

    Blank lines are skipped; a bad line gets an error line and the service goes on.
    """
    n = 0
    for line in lines:
        if not line.strip():
            continue
        write(json.dumps(answer(pol, line), allow_nan=False) + "\n")
        n += 1
    return n
