"""What the same inputs give on another machine: decisions exact, floats to :data:`CROSS_MACHINE_ULPS` ulps.

docs/architecture.md, "The same numbers on every machine".
"""

from __future__ import annotations

import numpy as np

#: Two machines' float64 results agree when at most this many ulps apart. Four times the
#: largest difference seen between two builds (an AVX-512 machine's golden files against an
#: AVX2 one, and NumPy's dispatch, Numba's target and OpenBLAS's kernels changed on one
#: machine, ``benchmarks/cross_cpu.py``): differences there are rounding, not drift.
CROSS_MACHINE_ULPS = 16


def ulps_apart(a, b, scale: float = 0.0) -> np.ndarray:
    """The distance of ``a`` and ``b`` in ulps of the largest of their magnitudes and ``scale``, elementwise.

    Equal values are 0 apart, NaN against NaN included.

    Parameters
    ----------
    scale : float
        The quantity's natural scale, where it may cancel to near zero.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    spacing = np.spacing(np.maximum(np.maximum(np.abs(a), np.abs(b)), abs(scale)))
    with np.errstate(invalid="ignore"):
        return np.where(same, 0.0, np.abs(a - b) / np.where(spacing > 0, spacing, np.finfo(float).smallest_subnormal))


def power_scale_kw(station) -> float:
    """The natural scale of a battery power (kW): the SoC window's top over one step and the lower efficiency."""
    b = station.battery
    return float(b.soc_max_kwh / station.dt_h / min(b.charge_efficiency, b.discharge_efficiency))


def disagreement(actual, desired, *, scale: float = 0.0, ulps: float = CROSS_MACHINE_ULPS, exact: bool = False) -> str | None:
    """What differs between ``actual`` and ``desired``, in one line, or None when they agree.

    Parameters
    ----------
    scale, ulps : float
        As in :func:`ulps_apart`, and the ulps allowed.
    exact : bool
        Require equality (decisions, counts).
    """
    actual, desired = np.asarray(actual), np.asarray(desired)
    if actual.shape != desired.shape:
        return f"shape {actual.shape} against {desired.shape}"
    if exact:
        bad = np.flatnonzero(actual.ravel() != desired.ravel())
        return None if bad.size == 0 else (f"{bad.size} of {actual.size} values differ (must be exact), first at "
                                           f"{bad[0]}: {actual.ravel()[bad[0]]!r} against {desired.ravel()[bad[0]]!r}")
    u = ulps_apart(actual, desired, scale).ravel()
    worst = int(np.argmax(u)) if u.size else 0
    if u.size == 0 or u[worst] <= ulps:
        return None
    return (f"{int(np.sum(u > ulps))} of {u.size} values more than {ulps} ulps apart, worst {u[worst]:.3g} ulps at "
            f"{worst}: {actual.ravel()[worst]!r} against {desired.ravel()[worst]!r}")
