"""The one jit decorator of ems_core and its options.

Kernels are small private loops; they never read a station, a file or a
global, and never draw random numbers. Options live here, not on every
decorator: ``cache=True`` (compiled code is reused across processes),
``fastmath=False`` (bitwise agreement with the NumPy references matters more
than a few percent), ``error_model="numpy"`` (no Python-style zero-division
checks inside hot loops).
"""

from __future__ import annotations

import numba

JIT_OPTIONS = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)


def jit(func=None, *, parallel: bool = False):
    """``numba.njit`` with the project's options; ``parallel=True`` for prange kernels."""

    def wrap(f):
        return numba.njit(parallel=parallel, **JIT_OPTIONS)(f)

    return wrap(func) if func is not None else wrap
