"""Braking-energy scenarios and the two sealed sets, optimization and assessment (paper §V-A, §V-D).

A scenario is an array of T + 1 braking energies in kWh per step (entry k on
[(k−1)Δ, kΔ)). The generator, its draw order and the seal: docs/braking.md.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ems_core import fingerprint, outputs, paths
from ems_core.station import Station

log = logging.getLogger(__name__)

Role = Literal["optimization", "assessment"]
ROLES: tuple[str, str] = ("optimization", "assessment")

#: Bumped whenever the generator's draw order or formula changes: part of the cache key.
GENERATOR_VERSION = 1
#: Scenarios generated per block: bounds the memory of the event arrays (≈ 40 MB a block).
_BLOCK = 2048
#: Format tag written into every .npz, checked on load.
_FORMAT = "ems-subway/scenario-set/1"


class SealedSetError(ValueError):
    """A fitting function was handed the sealed assessment set."""


class ScenarioFileError(ValueError):
    """A scenario file is missing, truncated, corrupted or not the one expected."""


# -- the generator -------------------------------------------------------------------


def generator_parameters(station: Station) -> dict[str, Any]:
    """Everything :func:`generate_braking` reads from the station, as plain JSON values."""
    br = station.braking
    return {
        "rule": "Poisson(n_k·Δ) events × lognormal energy × exp(AR(1) receptivity)",
        "version": GENERATOR_VERSION,
        "event_median_kwh": br.event_median_kwh,
        "event_sigma_log": br.event_sigma_log,
        "receptivity_ar": br.receptivity_ar,
        "receptivity_sd": br.receptivity_sd,
        "dt_h": station.dt_h,
        "n_steps": station.n_steps,
        "trains_per_h": [float(x) for x in station.inputs.trains_per_h],
    }


def generate_braking(station: Station, n_scenarios: int, rng: np.random.Generator) -> np.ndarray:
    """Draw braking scenarios, shape (n_scenarios, T+1) in kWh per step, from the station's generator.

    The rule: docs/braking.md, "The rule".
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if int(n_scenarios) != n_scenarios or n_scenarios < 1:
        raise ValueError(f"n_scenarios must be a positive integer, got {n_scenarios!r}")
    n_scenarios = int(n_scenarios)
    br = station.braking
    lam = np.asarray(station.inputs.trains_per_h, dtype=float) * station.dt_h  # mean events per step
    T1 = lam.size
    mu_log = np.log(br.event_median_kwh)
    ar, sd = br.receptivity_ar, br.receptivity_sd
    sd0 = sd / np.sqrt(1.0 - ar * ar)  # stationary standard deviation of X
    out = np.empty((n_scenarios, T1))
    for start in range(0, n_scenarios, _BLOCK):
        m = min(_BLOCK, n_scenarios - start)
        counts = rng.poisson(lam, size=(m, T1))
        n_events = int(counts.sum())
        energy = rng.lognormal(mu_log, br.event_sigma_log, size=n_events)
        cell = np.repeat(np.arange(m * T1), counts.ravel())
        totals = np.bincount(cell, weights=energy, minlength=m * T1).reshape(m, T1)
        eps = rng.standard_normal((m, T1))
        x = np.empty((m, T1))
        x[:, 0] = sd0 * eps[:, 0]
        for k in range(1, T1):
            x[:, k] = ar * x[:, k - 1] + sd * eps[:, k]
        out[start : start + m] = totals * np.exp(x)
    return out


def check_braking_array(braking_kwh: np.ndarray, n_steps: int | None = None) -> np.ndarray:
    """Check a braking array (kWh per step): 2-D, real, finite, non-negative, and T+1 columns if ``n_steps`` is given.

    Returns
    -------
    ndarray of float64

    Raises
    ------
    ValueError
        Naming the first bad value.
    """
    w = np.asarray(braking_kwh)
    if w.ndim != 2:
        raise ValueError(f"braking scenarios must be a 2-D array (n_scenarios, T+1), got shape {w.shape}")
    if w.shape[0] < 1 or w.shape[1] < 2:
        raise ValueError(f"braking scenarios need at least 1 scenario and 2 steps, got shape {w.shape}")
    if n_steps is not None and w.shape[1] != n_steps + 1:
        raise ValueError(f"braking scenarios must have T+1={n_steps + 1} columns, got shape {w.shape}")
    if not np.issubdtype(w.dtype, np.number) or np.iscomplexobj(w):
        raise ValueError(f"braking scenarios must be real numbers, got dtype {w.dtype}")
    w = w.astype(np.float64, copy=False)
    if not np.all(np.isfinite(w)):
        bad = np.argwhere(~np.isfinite(w))[0]
        raise ValueError(f"braking energy must be finite: NaN or inf at scenario {bad[0]}, step {bad[1]}")
    if np.any(w < 0):
        bad = np.argwhere(w < 0)[0]
        raise ValueError(f"braking energy must be non-negative: {w[bad[0], bad[1]]} kWh at scenario {bad[0]}, step {bad[1]}")
    return w


# -- sealed sets ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ScenarioSet:
    """A sealed set of braking scenarios with its role, its seed and the generator's parameters."""

    braking_kwh: np.ndarray  # (n, T+1) kWh per step; entry k on [(k-1)Δ, kΔ); read-only
    role: Role  # "optimization" (the optimizers may see it) | "assessment" (sealed)
    seed_entropy: int | None  # root entropy of the SeedSequence (None: not generated here)
    spawn_key: tuple[int, ...]  # spawn key of this set's child SeedSequence
    generator: dict[str, Any] = field(default_factory=dict)  # generator_parameters(station), or a description
    station_name: str = ""
    key: str = ""  # hash of the generating inputs (load_or_make_sets), "" if none

    def __post_init__(self):
        if self.role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {self.role!r}")
        w = check_braking_array(self.braking_kwh).copy()
        w.setflags(write=False)
        object.__setattr__(self, "braking_kwh", w)
        object.__setattr__(self, "spawn_key", tuple(int(k) for k in self.spawn_key))

    @property
    def n(self) -> int:
        """Number of scenarios."""
        return self.braking_kwh.shape[0]

    @property
    def sha256(self) -> str:
        """Checksum of the scenarios (the one :meth:`save` records and :meth:`load` checks)."""
        return hashlib.sha256(np.ascontiguousarray(self.braking_kwh, dtype=np.float64).tobytes()).hexdigest()

    @property
    def seed(self) -> dict[str, Any]:
        """The seed this set was drawn from: root entropy and spawn key of its child SeedSequence."""
        return {"entropy": self.seed_entropy, "spawn_key": list(self.spawn_key)}

    @property
    def n_steps(self) -> int:
        """T (the arrays have T+1 entries)."""
        return self.braking_kwh.shape[1] - 1

    @classmethod
    def from_array(cls, braking_kwh, role: Role = "optimization", *, description: str = "user array") -> "ScenarioSet":
        """Wrap an array (a synthetic series, a test's) as a set.

        Parameters
        ----------
        braking_kwh : array_like, (n, T+1), kWh per step
        role : {"optimization", "assessment"}
            Default "optimization": wrapping an array is a deliberate act, and the seal protects sets.
        description : str
            Recorded as the generator's rule.
        """
        return cls(np.asarray(braking_kwh), role, None, (), {"rule": description}, "")

    def subset(self, rows) -> "ScenarioSet":
        """Some scenarios (``rows``, a slice or indices) of this set, with its role and provenance (for a hold-out split)."""
        idx = np.arange(self.n)[rows]
        gen = dict(self.generator, subset_of_n=self.n, subset_rows=f"{idx[:1].tolist()}..{idx[-1:].tolist()} ({idx.size})")
        return ScenarioSet(self.braking_kwh[idx], self.role, self.seed_entropy, self.spawn_key, gen, self.station_name, "")

    def daily_kwh(self) -> np.ndarray:
        """The braking energy of each scenario's day, Σ_{k=1}^{T} W_k (kWh)."""
        return self.braking_kwh[:, 1:].sum(axis=1)

    def describe(self) -> dict[str, Any]:
        """The metadata stored beside the array (and in every generated file that uses the set)."""
        return {
            "format": _FORMAT,
            "role": self.role,
            "n": self.n,
            "n_steps": self.n_steps,
            "seed_entropy": self.seed_entropy,
            "spawn_key": list(self.spawn_key),
            "generator": self.generator,
            "station_name": self.station_name,
            "key": self.key,
            "sha256": hashlib.sha256(self.braking_kwh.tobytes()).hexdigest(),
        }

    def save(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` without pickle, whole or not at all: the array and a JSON record."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with outputs.atomic_file(path, "wb") as f:
            np.savez_compressed(f, braking_kwh=self.braking_kwh, meta=np.array(json.dumps(self.describe())))
        return path

    @classmethod
    def load(cls, path: str | Path, *, role: Role | None = None, key: str | None = None) -> "ScenarioSet":
        """Read a set written by :meth:`save`, checking its format, shape and checksum.

        The ``role`` and ``key`` expected are checked too, if given.

        Raises
        ------
        ScenarioFileError
            Missing, truncated or corrupted, another format, a checksum mismatch, or not the role or key expected.
        """
        path = Path(path)
        if not path.is_file():
            raise ScenarioFileError(f"scenario file not found: {path}")
        try:
            arrays = fingerprint.read_npz(path)
        except fingerprint.DamagedFile as e:
            raise ScenarioFileError(f"{path}: truncated or corrupted scenario file ({e.reason})") from e
        if "braking_kwh" not in arrays or "meta" not in arrays:
            raise ScenarioFileError(f"{path}: not a scenario set (arrays {sorted(arrays)})")
        w = arrays["braking_kwh"]
        try:
            meta = json.loads(str(arrays["meta"]))
        except json.JSONDecodeError as e:
            raise ScenarioFileError(f"{path}: truncated or corrupted scenario file (its record: {e})") from e
        if not isinstance(meta, dict):
            raise ScenarioFileError(f"{path}: not a scenario set (its record is not a JSON object)")
        if meta.get("format") != _FORMAT:
            raise ScenarioFileError(f"{path}: format {meta.get('format')!r}, expected {_FORMAT!r}")
        if w.ndim != 2 or w.shape != (meta.get("n"), meta.get("n_steps", -2) + 1):
            raise ScenarioFileError(f"{path}: array of shape {w.shape} does not match its metadata (n={meta.get('n')}, T={meta.get('n_steps')})")
        if hashlib.sha256(np.ascontiguousarray(w, dtype=np.float64).tobytes()).hexdigest() != meta.get("sha256"):
            raise ScenarioFileError(f"{path}: checksum mismatch, the scenarios are not the ones saved")
        if role is not None and meta["role"] != role:
            raise ScenarioFileError(f"{path}: holds the {meta['role']!r} set, expected {role!r}")
        if key is not None and meta.get("key") != key:
            raise ScenarioFileError(f"{path}: made from other inputs (key {meta.get('key')!r}, expected {key!r})")
        return cls(w, meta["role"], meta["seed_entropy"], tuple(meta["spawn_key"]), meta["generator"], meta["station_name"], meta.get("key", ""))


def check_one_split(optimization: ScenarioSet, assessment: ScenarioSet, where: str | Path) -> None:
    """Check that two sets are the two sides of one split: the same key, and no day in both.

    Raises
    ------
    ScenarioFileError
        Naming ``where``.
    """
    if not optimization.key or optimization.key != assessment.key:
        raise ScenarioFileError(
            f"{where}: the optimization set (split {optimization.key or 'not recorded'}) and the assessment set "
            f"(split {assessment.key or 'not recorded'}) are not the two sides of one split: write both with one "
            "`python -m ems_core scenarios import`")
    days = [set(map(str, s.generator.get("days", ()))) for s in (optimization, assessment)]
    shared = sorted(days[0] & days[1])
    if shared:
        raise ScenarioFileError(f"{where}: {len(shared)} of the {assessment.n} assessment days are optimization days too "
                                f"({', '.join(shared[:3])}{', ...' if len(shared) > 3 else ''}): the sets must share no day")


def require_optimization(sset: ScenarioSet) -> ScenarioSet:
    """The set itself if it is an optimization set: every fitting function's seal.

    Raises
    ------
    SealedSetError
        ``sset`` is the assessment set.
    TypeError
        ``sset`` is not a ScenarioSet.
    """
    if not isinstance(sset, ScenarioSet):
        raise TypeError(f"expected a ScenarioSet (wrap arrays with ScenarioSet.from_array), got {type(sset).__name__}")
    if sset.role != "optimization":
        raise SealedSetError(
            f"the {sset.role!r} set is sealed: laws and forecasts are fitted on the optimization set only (paper §V-D)"
        )
    return sset


def make_sets(station: Station, sizes, *, key: str = "") -> tuple[ScenarioSet, ScenarioSet]:
    """The optimization and assessment sets, drawn from two independent children of one ``SeedSequence``.

    ``sizes`` is a :class:`~ems_core.profiles.ScenarioSizes`; ``key`` is recorded in both sets.
    """
    root = np.random.SeedSequence(sizes.seed)
    children = root.spawn(2)
    gen = generator_parameters(station)
    out = []
    for role, n, child in zip(ROLES, (sizes.n_optimization, sizes.n_assessment), children):
        w = generate_braking(station, n, np.random.default_rng(child))
        out.append(ScenarioSet(w, role, int(root.entropy), tuple(child.spawn_key), gen, station.name, key))
    return out[0], out[1]


def sets_key(station: Station, sizes) -> str:
    """A hash of everything the sets depend on: the generator's parameters and code, the ``sizes``, the seed."""
    from ems_core.fingerprint import code_digest

    payload = {"generator": generator_parameters(station), "n_optimization": sizes.n_optimization,
               "n_assessment": sizes.n_assessment, "seed": sizes.seed, "code": code_digest("ems_core.scenarios")}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20]


def load_or_make_sets(station: Station, profile) -> tuple[ScenarioSet, ScenarioSet]:
    """The profile's (optimization, assessment) sets, from the cache or freshly made (a damaged file is made again)."""
    sizes = profile.scenarios
    if sizes.imported_dir:
        return _load_imported(station, sizes)
    key = sets_key(station, sizes)
    d = paths.cache_dir(profile.name, "scenarios")
    files = {role: d / f"{role}_{key}.npz" for role in ROLES}
    from ems_core import progress

    try:
        return tuple(ScenarioSet.load(files[r], role=r, key=key) for r in ROLES)  # type: ignore[return-value]
    except ScenarioFileError as e:
        log.info("generating scenario sets (%s)", e)
        if any(f.is_file() for f in files.values()):  # not a first run: a damaged file, say which
            progress.note(f"recomputing the scenario sets: {e}")
    progress.note(f"generating {sizes.n_optimization:,} optimization and {sizes.n_assessment:,} assessment scenarios")
    opt, ass = make_sets(station, sizes, key=key)
    opt.save(files["optimization"])
    ass.save(files["assessment"])
    return opt, ass


def _load_imported(station: Station, sizes) -> tuple[ScenarioSet, ScenarioSet]:
    """The sets of ``sizes.imported_dir`` (``profiles.with_imported_sets``), checked unchanged and of the station's T."""
    folder = Path(sizes.imported_dir)
    sets = tuple(ScenarioSet.load(folder / f"{r}.npz", role=r) for r in ROLES)
    sha = "-".join(s.sha256 for s in sets)
    if sha != sizes.imported_sha256:
        raise ScenarioFileError(f"{folder}: the imported scenario sets changed since the run was set up; start it again")
    for sset in sets:
        if sset.braking_kwh.shape[1] != station.n_steps + 1:
            raise ScenarioFileError(f"{folder}: the {sset.role} set has {sset.braking_kwh.shape[1] - 1} steps a day, "
                                    f"the station {station.name!r} has T = {station.n_steps}")
    return sets  # type: ignore[return-value]


def summary(sset: ScenarioSet, trains_per_h: np.ndarray | None = None) -> dict[str, Any]:
    """The daily braking's mean and standard deviation, and the share of steps without braking.

    Parameters
    ----------
    trains_per_h : ndarray, (T+1,), optional
        Also gives the share among service steps.
    """
    w = sset.braking_kwh[:, 1:]
    daily = w.sum(axis=1)
    out: dict[str, Any] = {"n": sset.n, "role": sset.role, "daily_kwh_mean": float(daily.mean()),
                           "daily_kwh_std": float(daily.std(ddof=1)) if sset.n > 1 else 0.0,
                           "zero_share_all_steps": float(np.mean(w == 0))}
    if trains_per_h is not None:
        service = np.asarray(trains_per_h)[1:] > 0
        out["zero_share_service_steps"] = float(np.mean(w[:, service] == 0))
    return out
