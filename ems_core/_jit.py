"""The one jit decorator of ems_core and its options.

Kernels are small private loops; they never read a station, a file or a
global, and never draw random numbers. Options live here, not on every
decorator: ``cache=True`` (compiled code is reused across processes),
``fastmath=False`` (bitwise agreement with the NumPy references matters more
than a few percent), ``error_model="numpy"`` (no Python-style zero-division
checks inside hot loops).
"""

from __future__ import annotations

import os

# Threads that wait at the end of a parallel region sleep instead of spinning.
# On a 2-core machine shared with other processes, spinning (libgomp's default)
# made 2 threads 5-20x slower than 1 (SDPO paper grid: 2-4 s against 0.2-0.4 s)
# because the spinning thread starves the one it waits for. libgomp reads this
# when numba first loads it, so it is set here, before numba is imported by any
# kernel module of ems_core (they all import this one).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402

JIT_OPTIONS = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)


def jit(func=None, *, parallel: bool = False):
    """``numba.njit`` with the project's options; ``parallel=True`` for prange kernels."""

    def wrap(f):
        return numba.njit(parallel=parallel, **JIT_OPTIONS)(f)

    return wrap(func) if func is not None else wrap
