"""The log-AR(1) fit of the paper, log W_{t+1} = a log W_t + Z_{t+1}, with a zero rule.

:func:`estimate_log_ar1` returns an :class:`Ar1Estimate`; the law built on it is
:class:`~ems_core.laws.fitted.LogAR1`. The zero rule and the centred form: docs/laws.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ems_core.scenarios import ScenarioSet, require_optimization

#: Pseudo-counts shrinking the on/off probabilities towards the step's marginal share.
PRIOR_COUNT = 5.0
#: Fewer positive pairs than this at a step: the residual law falls back to "no memory".
MIN_PAIRS = 10


@dataclass(frozen=True, eq=False)
class Ar1Estimate:
    """What :func:`estimate_log_ar1` finds; index t is W_t, and entry 0 of the per-step arrays is unused (NaN)."""

    a: float  # the AR coefficient of log W
    centred: bool  # True: a fitted on log W centred on its per-step mean (within-step estimator)
    a_stderr: float  # least-squares standard error of a
    n_pairs: int  # pairs of consecutive positive values a was fitted on
    n_scenarios: int  # scenarios of the optimization set
    p_on_after_on: np.ndarray  # (T+1,) P(W_t > 0 | W_{t-1} > 0)
    p_on_after_off: np.ndarray  # (T+1,) P(W_t > 0 | W_{t-1} = 0)
    p_on: np.ndarray  # (T+1,) marginal P(W_t > 0)
    mean_log: np.ndarray  # (T+1,) mean of log W_t over its positive values (NaN if none)
    residual_values: np.ndarray  # flat residual samples z_t = log W_t − a log W_{t-1}, grouped by t
    residual_offsets: np.ndarray  # (T+2,) z_t samples are residual_values[off[t]:off[t+1]]
    residual_fallback: np.ndarray  # (T+1,) bool: step t had < min_pairs pairs, z_t = log y − a·μ̄
    positive_values: np.ndarray  # flat positive values of W_t (kWh), grouped by t
    positive_offsets: np.ndarray  # (T+2,)
    mean_log_all: float  # μ̄: mean of log W over all positive values
    source: dict = field(default_factory=dict)  # what it was fitted on (set metadata, options)

    @property
    def n_steps(self) -> int:
        """T."""
        return self.p_on.size - 1

    def residuals(self, t: int) -> np.ndarray:
        """The residual samples z_t, t = 1..T: the law of Z_t given on after on."""
        o = self.residual_offsets
        return self.residual_values[o[t] : o[t + 1]]

    def positives(self, t: int) -> np.ndarray:
        """The positive values (kWh) of W_t, t = 0..T, in the optimization set: the law of W_t given on after off."""
        o = self.positive_offsets
        return self.positive_values[o[t] : o[t + 1]]


def _csr(values_by_row: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values of a (n, T+1) array where mask, grouped by column t: (flat values, offsets of length T+2)."""
    cols, rows = np.nonzero(mask.T)
    flat = values_by_row[rows, cols]
    offsets = np.zeros(mask.shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=mask.shape[1]), out=offsets[1:])
    return flat, offsets


def estimate_log_ar1(opt_set: ScenarioSet, centred: bool = False, *, prior_count: float = PRIOR_COUNT,
                     min_pairs: int = MIN_PAIRS) -> Ar1Estimate:
    """Fit the log-AR(1) with its zero rule (docs/laws.md) on the optimization set.

    Parameters
    ----------
    centred : bool
        False: least squares through the origin, as the paper writes the equation; True: on
        log W centred on its per-step mean.
    prior_count : float
        Pseudo-counts shrinking the on/off probabilities towards the step's marginal share.
    min_pairs : int
        Fewer positive pairs at a step: its residuals forget w.

    Raises
    ------
    SealedSetError
        ``opt_set`` is the assessment set.
    ValueError
        No braking, too few pairs, or log W that does not vary.
    """
    require_optimization(opt_set)
    if prior_count < 0 or min_pairs < 1:
        raise ValueError("prior_count must be ≥ 0 and min_pairs ≥ 1")
    W = opt_set.braking_kwh
    n = W.shape[0]
    pos = W > 0
    with np.errstate(divide="ignore"):
        logW = np.where(pos, np.log(np.where(pos, W, 1.0)), np.nan)
    cnt = pos.sum(axis=0)
    sum_log = np.where(pos, logW, 0.0).sum(axis=0)
    mean_log = np.where(cnt > 0, sum_log / np.maximum(cnt, 1), np.nan)
    if cnt.sum() == 0:
        raise ValueError("the optimization set has no braking at all: nothing to fit")
    mean_log_all = float(sum_log.sum() / cnt.sum())

    p_pp, p_zp, p_on = _on_off_chain(pos, prior_count)
    pair = pos[:, :-1] & pos[:, 1:]
    a, a_se, n_pairs = _fit_a(logW, pair, mean_log, centred)
    res_vals, res_off, fallback = _residual_samples(logW, pos, pair, cnt, a, mean_log_all, min_pairs)
    pos_vals, pos_off = _csr(W, pos)
    # no residuals where p_on_after_on > 0 cannot happen: positives exist wherever p > 0
    source = {"role": opt_set.role, "n": opt_set.n, "seed_entropy": opt_set.seed_entropy,
              "spawn_key": list(opt_set.spawn_key), "key": opt_set.key, "prior_count": prior_count,
              "min_pairs": min_pairs}
    for arr in (p_pp, p_zp, p_on, mean_log, res_vals, res_off, fallback, pos_vals, pos_off):
        arr.setflags(write=False)
    return Ar1Estimate(a, bool(centred), a_se, n_pairs, n, p_pp, p_zp, p_on, mean_log, res_vals, res_off, fallback,
                       pos_vals, pos_off, mean_log_all, source)


def _on_off_chain(pos: np.ndarray, prior_count: float):
    """(P(on | on), P(on | off), P(on)) per step, each (T+1,), the conditionals shrunk towards the marginal."""
    prev, cur = pos[:, :-1], pos[:, 1:]
    pair = prev & cur
    p_marg = cur.mean(axis=0)
    n_on, n_off = prev.sum(axis=0), (~prev).sum(axis=0)
    k_pp, k_zp = pair.sum(axis=0), (~prev & cur).sum(axis=0)
    nan1 = np.array([np.nan])
    p_pp = np.concatenate([nan1, (k_pp + prior_count * p_marg) / np.maximum(n_on + prior_count, 1e-300)])
    p_zp = np.concatenate([nan1, (k_zp + prior_count * p_marg) / np.maximum(n_off + prior_count, 1e-300)])
    # a state never seen with prior_count = 0: the marginal share
    p_pp[1:] = np.where(n_on + prior_count > 0, p_pp[1:], p_marg)
    p_zp[1:] = np.where(n_off + prior_count > 0, p_zp[1:], p_marg)
    p_on = np.concatenate([[pos[:, 0].mean()], p_marg])
    return p_pp, p_zp, p_on


def _fit_a(logW: np.ndarray, pair: np.ndarray, mean_log: np.ndarray, centred: bool) -> tuple[float, float, int]:
    """(a, its standard error, the pairs): least squares on the pairs of consecutive positive values."""
    n_pairs = int(pair.sum())
    if n_pairs < 2:
        raise ValueError(f"only {n_pairs} pairs of consecutive positive braking values: cannot fit a")
    xp, xc = logW[:, :-1][pair], logW[:, 1:][pair]
    if centred:
        tt = np.nonzero(pair)[1]
        yp, yc = xp - mean_log[:-1][tt], xc - mean_log[1:][tt]
        dof = n_pairs - 1 - np.unique(tt).size
    else:
        yp, yc = xp, xc
        dof = n_pairs - 1
    sxx = float(yp @ yp)
    if sxx <= 0:
        raise ValueError("log W does not vary over the pairs: a is not identified")
    a = float(yp @ yc) / sxx
    e = yc - a * yp
    return a, float(np.sqrt((e @ e) / max(dof, 1) / sxx)), n_pairs


def _residual_samples(logW, pos, pair, cnt, a: float, mean_log_all: float, min_pairs: int):
    """(flat residuals z_t, their offsets, the fallback steps), per step (row t: W_t).

    A step with fewer than ``min_pairs`` pairs falls back to z_t = log y − a·μ̄.
    """
    n, T1 = logW.shape
    zfull = np.full((n, T1), np.nan)
    zfull[:, 1:] = logW[:, 1:] - a * logW[:, :-1]
    pair_full = np.zeros((n, T1), dtype=bool)
    pair_full[:, 1:] = pair
    fallback = np.zeros(T1, dtype=bool)
    fallback[1:] = (pair.sum(axis=0) < min_pairs) & (cnt[1:] > 0)
    zfull[:, fallback] = logW[:, fallback] - a * mean_log_all
    zmask = pair_full.copy()
    zmask[:, fallback] = pos[:, fallback]
    zmask[:, 0] = False
    res_vals, res_off = _csr(zfull, zmask)
    return res_vals, res_off, fallback
