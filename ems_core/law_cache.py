"""The fitted laws on disk: μ_of and the log-AR(1) of an optimization set, fitted once for every process.

Each law is an ``.npz`` (no pickle) and a JSON sidecar, keyed on the set, K and the fitting
code, checked on read and written atomically; docs/laws.md, "The law cache".
"""

from __future__ import annotations

import hashlib
import json
import time
from contextlib import contextmanager
from dataclasses import fields
from pathlib import Path

import numpy as np

from ems_core import fingerprint, laws, outputs, paths, progress

FORMAT = "ems-subway/fitted-law/1"
#: the log-AR(1)'s scalar fields (in the sidecar) and array fields (in the npz)
AR1_SCALARS = ("a", "centred", "a_stderr", "n_pairs", "n_scenarios", "mean_log_all")
AR1_ARRAYS = tuple(f.name for f in fields(laws.Ar1Estimate) if f.name not in AR1_SCALARS + ("source",))
KMEANS_ARRAYS = ("atoms_kwh", "probs")


def folder(profile) -> Path:
    """The law cache folder of a profile (a Profile or its name)."""
    return paths.cache_dir(profile if isinstance(profile, str) else profile.name, "laws")


def code_version() -> str:
    """The hashed source of the laws package and of this module (how a law is fitted and stored)."""
    own = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()
    return fingerprint.digest(fingerprint.code_digest("ems_core.laws"), own, length=64)


def law_key(kind: str, opt_set, n_atoms: int | None = None) -> str:
    """The key of one fitted law: the format, ``kind``, the set's checksum and seal, K and the code.

    The laws read nothing of the station but the set: λ and the other settings never enter.
    """
    set_id = {"sha256": opt_set.sha256, "shape": list(opt_set.braking_kwh.shape), "role": opt_set.role,
              "seed_entropy": opt_set.seed_entropy, "spawn_key": list(opt_set.spawn_key), "key": opt_set.key}
    return fingerprint.digest(FORMAT, kind, set_id, n_atoms, code_version(), length=40)


def _paths(cache_dir: Path, kind: str, key: str) -> tuple[Path, Path]:
    stem = Path(cache_dir) / f"{kind}_{key}"
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def _save(cache_dir: Path, kind: str, key: str, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write the arrays, then the sidecar with their checksums: a crash leaves no valid pair."""
    npz, side = _paths(cache_dir, kind, key)
    with outputs.atomic_file(npz, "wb") as f:
        np.savez(f, **arrays)
    info = {"format": FORMAT, "key": key, "kind": kind, "bytes": npz.stat().st_size, **meta,
            "arrays": {k: {"dtype": str(v.dtype), "shape": list(v.shape), "sha256": _sha(v)} for k, v in arrays.items()}}
    info = json.loads(json.dumps(info, allow_nan=True))  # checksummed as a reader parses it
    info["sidecar_sha256"] = _checksum(info)
    outputs.write_text(side, json.dumps(info, indent=2, sort_keys=True, allow_nan=True))


def _checksum(info: dict) -> str:
    return fingerprint.digest({k: v for k, v in info.items() if k != "sidecar_sha256"}, length=64)


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _load(cache_dir: Path, kind: str, key: str) -> tuple[dict, dict[str, np.ndarray]] | None:
    """(sidecar, arrays) of a hit whose every array matches its checksum, or None (a miss)."""
    npz, side = _paths(cache_dir, kind, key)
    if not side.is_file():
        return None
    try:
        info = json.loads(side.read_text())
        if info.get("sidecar_sha256") != _checksum(info):
            raise ValueError("its sidecar does not match its checksum")
        if info.get("format") != FORMAT or info.get("key") != key or npz.stat().st_size != info.get("bytes"):
            raise ValueError("its sidecar does not describe it")
        arrays = fingerprint.read_npz(npz)
        spec = info["arrays"]
        if set(arrays) != set(spec) or any(
                str(a.dtype) != spec[k]["dtype"] or list(a.shape) != spec[k]["shape"] or _sha(a) != spec[k]["sha256"]
                for k, a in arrays.items()):
            raise ValueError("an array does not match its checksum")
    except (ValueError, OSError, KeyError, TypeError, AttributeError) as e:  # damaged: refit over it
        progress.note(f"refitting the {kind} law: its cache file {npz.name} is damaged ({e})")
        return None
    return info, arrays


@contextmanager
def _one_fitter(cache_dir: Path, kind: str, key: str):
    """Hold a lock on the key, so that processes starting together fit it once (POSIX; elsewhere no lock)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover -- not POSIX: each process may fit
        yield
        return
    with open(Path(cache_dir) / f"{kind}_{key}.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _cached(cache_dir: Path, kind: str, key: str, fit, to_arrays, from_arrays, what: str):
    """The law of ``key`` from the cache, or fitted by ``fit()`` (saying ``what``) and stored."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    with _one_fitter(cache_dir, kind, key):
        hit = _load(cache_dir, kind, key)
        if hit is not None:
            return from_arrays(*hit)
        progress.note(what)
        t0 = time.perf_counter()
        law = fit()
        arrays, meta = to_arrays(law)
        _save(cache_dir, kind, key, arrays, {**meta, "fit_s": time.perf_counter() - t0})
        return law


def kmeans_law(opt_set, n_atoms: int, cache_dir: Path):
    """:func:`ems_core.laws.kmeans_law` of the set with K = ``n_atoms``, from the cache when it holds it."""
    def from_arrays(info, a):
        return laws.DiscreteLaw(a["atoms_kwh"], a["probs"])

    return _cached(cache_dir, "kmeans", law_key("kmeans", opt_set, n_atoms), lambda: laws.kmeans_law(opt_set, n_atoms),
                   lambda law: ({k: getattr(law, k) for k in KMEANS_ARRAYS}, {"n_atoms": n_atoms}), from_arrays,
                   f"fitting the braking laws on {opt_set.n:,} optimization scenarios (k-means, K = {n_atoms})")


def log_ar1(opt_set, cache_dir: Path):
    """:func:`ems_core.laws.fit_for_optimizers` of the set, from the cache when it holds it."""
    def to_arrays(law):
        return {k: getattr(law, k) for k in AR1_ARRAYS}, {"scalars": {k: getattr(law, k) for k in AR1_SCALARS},
                                                          "source": law.source}

    def from_arrays(info, a):
        for v in a.values():
            v.setflags(write=False)
        return laws.LogAR1(**info["scalars"], **{k: a[k] for k in AR1_ARRAYS}, source=info["source"])

    return _cached(cache_dir, "ar1", law_key("ar1", opt_set), lambda: laws.fit_for_optimizers(opt_set), to_arrays,
                   from_arrays, f"fitting the log-AR(1) braking law on {opt_set.n:,} optimization scenarios")
