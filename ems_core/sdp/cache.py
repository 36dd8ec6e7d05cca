"""The value-function cache: an ``.npz`` (no pickle) and a JSON sidecar keyed by every input.

What the key covers, and why a damaged file is recomputed: docs/sdp.md ("The value cache").
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

from ems_core import fingerprint, outputs
from ems_core.sdp.grids import Grids

FORMAT_VERSION = 1


class CacheCorruptedError(RuntimeError):
    """A cached value-function file exists but is truncated or does not match its sidecar."""


def code_version() -> str:
    """The hashed source of every module the Bellman solver can run."""
    return fingerprint.code_digest("ems_core.sdp.solve", "ems_core.sdp.grids")


def input_key(*, station_dict: dict | None, stage_fingerprint: str, grids: Grids, law_digest: str,
              kind: str, options: dict) -> str:
    """SHA-256 (hex) over the format, kind, station, stage arrays, grids, law, options and code.

    Parameters
    ----------
    station_dict : dict or None
        The station's TOML dict (None for hand-built stage data).
    stage_fingerprint, law_digest : str
        :meth:`ems_core.dynamics.StageData.fingerprint`, :attr:`ems_core.sdp.solve.SdpTables.law_digest`.
    options : dict
        The solver's options, JSON-serialisable.
    """
    payload = {
        "format": FORMAT_VERSION,
        "kind": kind,
        "station": station_dict,
        "stage": stage_fingerprint,
        "grids": grids.fingerprint(),
        "law": law_digest,
        "options": options,
        "code": code_version(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def paths_for(cache_dir: Path, kind: str, grids: Grids) -> tuple[Path, Path]:
    """The (values ``.npz``, sidecar ``.json``) paths of a kind and grid name."""
    stem = Path(cache_dir) / f"{kind}_{grids.name}"
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def save(npz: Path, sidecar: Path, *, key: str, values: np.ndarray, timings: dict, meta: dict) -> None:
    """Write the values, then the sidecar: a crash leaves no valid pair."""
    # per-process temporaries, then atomic renames (outputs.atomic_file): several
    # assessment workers may solve and write the same key at once
    with outputs.atomic_file(npz, "wb") as f:
        np.savez(f, values=values)
    info = {
        "key": key,
        "format": FORMAT_VERSION,
        "file": npz.name,
        "bytes": npz.stat().st_size,
        "values_shape": list(values.shape),
        "values_dtype": str(values.dtype),
        "timings": timings,
        **meta,
    }
    text = json.dumps(info, indent=2, sort_keys=True, default=str)
    outputs.write_text(sidecar, text)


def read_sidecar(sidecar: Path) -> dict | None:
    """The sidecar's entries, or None if it is missing or unreadable (a miss)."""
    if not sidecar.is_file():
        return None
    try:
        info = json.loads(sidecar.read_text())
    except (ValueError, OSError):  # not JSON, not UTF-8 (a flipped bit), unreadable
        return None  # an unreadable sidecar is a miss: recompute
    return info if isinstance(info, dict) else None


def load(npz: Path, info: dict) -> tuple[np.ndarray, float]:
    """The values (€) of a hit and the seconds to read them, checked against the sidecar ``info``.

    Raises
    ------
    CacheCorruptedError
        The file is missing, or its size, CRC-32, shape or dtype differ from the sidecar's.
    """
    t0 = time.perf_counter()
    if not npz.is_file():
        raise CacheCorruptedError(f"sidecar present but value file missing: {npz}; delete {npz.with_suffix('.json')} to recompute")
    size = npz.stat().st_size
    if size != info.get("bytes"):
        raise CacheCorruptedError(
            f"{npz} has {size} bytes, its sidecar says {info.get('bytes')}: truncated or overwritten. "
            f"Delete it (and {npz.with_suffix('.json').name}) to recompute."
        )
    try:
        values = fingerprint.read_npz(npz)["values"]  # zipfile checks the CRC-32 of the whole member on read
    except (fingerprint.DamagedFile, KeyError) as e:
        raise CacheCorruptedError(f"{npz} is corrupted ({e}). Delete it to recompute.") from e
    if list(values.shape) != info.get("values_shape") or str(values.dtype) != info.get("values_dtype"):
        raise CacheCorruptedError(f"{npz}: array {values.shape} {values.dtype} does not match its sidecar")
    return values, time.perf_counter() - t0
