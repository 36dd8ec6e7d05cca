"""μ_of, the offline law of SDPO (paper §V-B1): a discrete law of each W_t, independent across t.

docs/laws.md, "μ_of".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ems_core.laws.quantize import N_INIT, quantize_1d
from ems_core.scenarios import ScenarioSet, require_optimization

#: Probabilities must sum to one within this (float64 sums of ≤ 10⁴ terms).
PROB_SUM_TOL = 1e-9


def _check_law_arrays(atoms, probs, what: str) -> tuple[np.ndarray, np.ndarray]:
    atoms = np.asarray(atoms, dtype=float)
    probs = np.asarray(probs, dtype=float)
    if atoms.ndim != 2 or atoms.shape != probs.shape:
        raise ValueError(f"{what}: atoms and probs must be 2-D of the same shape, got {atoms.shape} and {probs.shape}")
    if not (np.all(np.isfinite(atoms)) and np.all(np.isfinite(probs))):
        raise ValueError(f"{what}: atoms and probs must be finite")
    if np.any(probs < 0) or np.any(np.abs(probs.sum(axis=1) - 1.0) > PROB_SUM_TOL):
        raise ValueError(f"{what}: each row of probs must be non-negative and sum to 1")
    if np.any(atoms < 0):
        raise ValueError(f"{what}: braking atoms must be non-negative")
    atoms.setflags(write=False)
    probs.setflags(write=False)
    return atoms, probs


@dataclass(frozen=True, eq=False)
class DiscreteLaw:
    """μ_of: the law of each W_t, t = 0..T, independent across t (row t: W_t)."""

    atoms_kwh: np.ndarray  # (T+1, K) atoms of W_t (kWh per step), ascending; unused atoms have prob 0
    probs: np.ndarray  # (T+1, K) their probabilities; each row sums to 1

    def __post_init__(self):
        a, p = _check_law_arrays(self.atoms_kwh, self.probs, "DiscreteLaw")
        object.__setattr__(self, "atoms_kwh", a)
        object.__setattr__(self, "probs", p)

    @property
    def n_atoms(self) -> int:
        """K, the atoms of each row."""
        return self.atoms_kwh.shape[1]

    def mean(self) -> np.ndarray:
        """E[W_t] for t = 0..T (kWh)."""
        return (self.atoms_kwh * self.probs).sum(axis=1)


@dataclass(frozen=True, eq=False)
class ConditionalLaw:
    """n conditional laws of W_t, one per conditioning value (row i: given w_prev[i])."""

    atoms_kwh: np.ndarray  # (n, K) atoms (kWh per step); unused atoms have prob 0
    probs: np.ndarray  # (n, K) their probabilities; each row sums to 1

    def __post_init__(self):
        a, p = _check_law_arrays(self.atoms_kwh, self.probs, "ConditionalLaw")
        object.__setattr__(self, "atoms_kwh", a)
        object.__setattr__(self, "probs", p)

    def mean(self) -> np.ndarray:
        """E[W_t | W_{t−1} = w_prev[i]] for each row (kWh)."""
        return (self.atoms_kwh * self.probs).sum(axis=1)


def _check_n_atoms(n_atoms, n_samples: int, what: str) -> int:
    if isinstance(n_atoms, bool) or int(n_atoms) != n_atoms or n_atoms < 1:
        raise ValueError(f"{what}: the number of atoms must be a positive integer, got {n_atoms!r}")
    if n_atoms > n_samples:
        raise ValueError(f"{what}: K = {n_atoms} atoms is more than the {n_samples} samples available")
    return int(n_atoms)


def kmeans_law(opt_set: ScenarioSet, n_atoms: int, random_state: int = 0, n_init: int = N_INIT) -> DiscreteLaw:
    """μ_of: the per-step k-means quantization of the optimization set (docs/laws.md, "μ_of").

    ``random_state`` and ``n_init`` are :func:`~ems_core.laws.quantize.quantize_1d`'s.

    Raises
    ------
    SealedSetError
        ``opt_set`` is the assessment set.
    ValueError
        More atoms than scenarios.
    """
    require_optimization(opt_set)
    W = opt_set.braking_kwh
    K = _check_n_atoms(n_atoms, opt_set.n, "kmeans_law")
    T1 = W.shape[1]
    atoms = np.zeros((T1, K))
    probs = np.zeros((T1, K))
    for t in range(T1):
        x = W[:, t]
        zero = x == 0
        if zero.all():
            probs[t, 0] = 1.0
            continue
        n_distinct = np.unique(x).size
        if n_distinct <= K or not zero.any() or K == 1:
            v, p = quantize_1d(x, K, random_state, n_init)
        else:
            v, p = quantize_1d(x[~zero], K - 1, random_state, n_init)
            v = np.concatenate([[0.0], v])
            p = np.concatenate([[zero.mean()], p * (1.0 - zero.mean())])
        atoms[t, : v.size] = v
        probs[t, : p.size] = p
    return DiscreteLaw(atoms, probs)
