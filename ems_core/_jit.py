"""The one jit decorator of ems_core, its options, and where Numba caches compiled code.

docs/architecture.md, "Kernels".
"""

from __future__ import annotations

import os

import hashlib
from pathlib import Path

# Threads that wait at the end of a parallel region sleep instead of spinning (docs/architecture.md,
# "Kernels"); libgomp reads this when numba first loads it, so it is set before numba is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_PACKAGE = Path(__file__).resolve().parent


def kernel_sources_digest(package: Path = _PACKAGE) -> str:
    """A SHA-256 (16 hex digits) of the source of every ems_core module that uses this decorator.

    It names the folder of Numba's cache, so that an edit of any kernel module compiles afresh.
    """
    h = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        text = path.read_bytes()
        if path.name == "_jit.py" or b"_jit import" in text or b"import _jit" in text:
            h.update(str(path.relative_to(package)).encode() + b"\x00" + text + b"\x00")
    return h.hexdigest()[:16]


if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = str(_PACKAGE.parent / "build" / "numba" / kernel_sources_digest())

import numba  # noqa: E402

if numba.config.CACHE_DIR != os.environ["NUMBA_CACHE_DIR"]:  # numba was imported before this module
    numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

JIT_OPTIONS = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)


def jit(func=None, *, parallel: bool = False, inline: bool = False):
    """``numba.njit`` with the project's options.

    Parameters
    ----------
    parallel : bool
        For ``prange`` kernels.
    inline : bool
        Inline into each jitted caller (a short step of a kernel: a call that passes arrays
        costs their reference counts, more than the step itself).
    """

    def wrap(f):
        return numba.njit(parallel=parallel, inline="always" if inline else "never", **JIT_OPTIONS)(f)

    return wrap(func) if func is not None else wrap
