"""k-means quantization of a 1-D sample: the atoms of every discrete law in :mod:`ems_core.laws`.

k-means as scikit-learn's ``KMeans`` does it, written for 1-D and deterministic for a given
``random_state``; docs/laws.md, "Quantization".
"""

from __future__ import annotations

import numpy as np

#: k-means restarts, everywhere (fixed, with a fixed random_state: deterministic laws).
N_INIT = 4


def _lloyd_1d(xs: np.ndarray, csum: np.ndarray, centres: np.ndarray, max_iter: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Lloyd's iterations on sorted 1-D data, to a fixed point: (centres, counts, inertia).

    In 1-D the nearest-centre cells are intervals between the midpoints of sorted centres, so one
    iteration is a ``searchsorted`` and cumulative sums: O(K log n) after the sort, exact.
    """
    n = xs.size
    c = np.sort(centres)
    for _ in range(max_iter):
        cuts = np.searchsorted(xs, 0.5 * (c[1:] + c[:-1]), side="right")
        b = np.concatenate([[0], cuts, [n]])
        cnt = np.diff(b)
        new = np.where(cnt > 0, (csum[b[1:]] - csum[b[:-1]]) / np.maximum(cnt, 1), c)
        if np.array_equal(new, c):
            break
        c = new
    b = np.concatenate([[0], np.searchsorted(xs, 0.5 * (c[1:] + c[:-1]), side="right"), [n]])
    cnt = np.diff(b)
    c = np.where(cnt > 0, (csum[b[1:]] - csum[b[:-1]]) / np.maximum(cnt, 1), c)  # exact cell means
    inertia = float(((xs - np.repeat(c, cnt)) ** 2).sum())
    return c, cnt, inertia


def _kmeans_plusplus_1d(xs: np.ndarray, n_atoms: int, rs: np.random.RandomState) -> np.ndarray:
    """Greedy k-means++ seeding (Arthur & Vassilvitskii 2007, with scikit-learn's 2 + ⌊ln K⌋ local trials)."""
    n = xs.size
    n_trials = 2 + int(np.log(n_atoms))
    centres = np.empty(n_atoms)
    centres[0] = xs[rs.randint(n)]
    closest = (xs - centres[0]) ** 2
    pot = closest.sum()
    for i in range(1, n_atoms):
        ids = np.searchsorted(np.cumsum(closest), rs.uniform(size=n_trials) * pot)
        ids = np.minimum(ids, n - 1)
        d = np.minimum(closest[None, :], (xs[None, :] - xs[ids][:, None]) ** 2)
        pots = d.sum(axis=1)
        best = int(np.argmin(pots))
        centres[i], closest, pot = xs[ids[best]], d[best], pots[best]
    return centres


def quantize_1d(x: np.ndarray, n_atoms: int, random_state: int = 0, n_init: int = N_INIT,
                max_iter: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """The k-means quantization of a 1-D sample into at most ``n_atoms`` atoms, each the mean of its cluster.

    Parameters
    ----------
    random_state : int
        Seeds the k-means++ seedings.
    n_init : int
        Seedings tried; the lowest inertia is kept.
    max_iter : int
        Lloyd's iterations at most.

    Returns
    -------
    atoms : ndarray
        Ascending; a sample with at most ``n_atoms`` distinct values gives its empirical law.
    probs : ndarray

    Raises
    ------
    ValueError
        An empty sample.
    """
    x = np.asarray(x, dtype=float).ravel()
    if x.size == 0:
        raise ValueError("cannot quantize an empty sample")
    values, counts = np.unique(x, return_counts=True)
    if values.size <= n_atoms:
        return values, counts / x.size
    xs = np.sort(x)
    csum = np.concatenate([[0.0], np.cumsum(xs)])
    rs = np.random.RandomState(random_state)
    best = None
    for _ in range(n_init):
        c, cnt, inertia = _lloyd_1d(xs, csum, _kmeans_plusplus_1d(xs, n_atoms, rs), max_iter)
        if best is None or inertia < best[2]:
            best = (c, cnt, inertia)
    c, cnt, _ = best
    keep = cnt > 0
    return c[keep], cnt[keep] / x.size
