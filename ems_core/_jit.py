"""The one jit decorator of ems_core and its options.

Kernels are small private loops; they never read a station, a file or a
global, and never draw random numbers. Options live here, not on every
decorator: ``cache=True`` (compiled code is reused across processes; see
:func:`kernel_sources_digest` for where, and why it is keyed on code),
``fastmath=False`` (bitwise agreement with the NumPy references matters more
than a few percent), ``error_model="numpy"`` (no Python-style zero-division
checks inside hot loops).
"""

from __future__ import annotations

import os

import hashlib
from pathlib import Path

# Threads that wait at the end of a parallel region sleep instead of spinning.
# On a 2-core machine shared with other processes, spinning (libgomp's default)
# starves the thread it waits for, and two threads then ran far slower than one
# (benchmarks/bench_sdp.py measures both). libgomp reads this when numba first
# loads it, so it is set here, before numba is imported by any kernel module of
# ems_core (they all import this one).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_PACKAGE = Path(__file__).resolve().parent


def kernel_sources_digest(package: Path = _PACKAGE) -> str:
    """SHA-256 (16 hex) of the source of every ems_core module that uses this decorator.

    Numba's on-disk cache checks only the file that defines a kernel: a kernel that
    calls a jitted function of another module (the SDP kernels call the battery's
    formulas in ``dynamics``) would keep the old machine code after that module
    changed. So the compiled code goes to a folder named after this digest,
    ``build/numba/<digest>/`` (``NUMBA_CACHE_DIR``, unless the user set it): any edit of
    a kernel module compiles afresh, and a checkout never reads another's code.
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
    """``numba.njit`` with the project's options; ``parallel=True`` for prange kernels.

    ``inline=True`` (a small step of a kernel) has Numba inline the function into each jitted
    caller: a call that passes arrays costs their reference counts, more than a short step itself.
    """

    def wrap(f):
        return numba.njit(parallel=parallel, inline="always" if inline else "never", **JIT_OPTIONS)(f)

    return wrap(func) if func is not None else wrap
