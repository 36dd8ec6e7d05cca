"""The value-of-information oracle: braking drawn from exactly SDPA's law, and SDPA beating SDPO on it.

The generator's tests check each draw against the law it claims to follow:
the support exactly (every positive-after-positive value is ``w^a e^z`` for a
residual sample ``z`` of its step, every positive-after-zero value one of the
step's positive values), the on/off frequencies and the multi-step
conditional mean statistically. The last test is the oracle itself, on the
quick grid: on scenarios from its own law, SDPA must beat SDPO.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from ems_core import laws
from ems_core.beyond import oracle
from ems_core.profiles import QUICK, ScenarioSizes
from ems_core.scenarios import SealedSetError, make_sets
from ems_core.station import default_station

#: Statistical tolerance in standard errors (two-sided normal tail beyond 4.5 σ: 7e-6).
N_SE = 4.5
#: log W_t − a log W_{t-1} recomputed from the drawn W: float64 rounding of a power, an exp and a log
#: of values of order 1–100, ~1e-15 relative; 1e-9 absolute leaves room and is far below the spacing
#: of distinct residual samples (measured: 4.7e-7 at the closest on this law; recomputation error 9e-16).
LOG_TOL = 1e-9
#: A strongly persistent braking law: the generator's receptivity AR coefficient raised to 0.99
#: makes the fitted (centred) a about 0.75, so that w_t carries information for several steps.
#: The other braking parameters are pinned to the project's first generator
#: (examples/braking_uncalibrated.toml), so that recalibrating the default station does not move
#: the measured values the tolerances below are derived from.
PERSISTENT = {"braking__event_median_kwh": 1.5, "braking__event_sigma_log": 0.35,
              "braking__receptivity_ar": 0.99, "braking__receptivity_sd": 0.15}


def fitted_law(n_opt=300, **changes):
    st = default_station().replace(**changes)
    opt, _ = make_sets(st, ScenarioSizes(n_optimization=n_opt, n_assessment=1, n_atoms=8))
    return laws.fit_for_optimizers(opt)


@pytest.fixture(scope="module")
def law():
    return fitted_law(**PERSISTENT)


@pytest.fixture(scope="module")
def drawn(law):
    return oracle.draw_from_law(law, 400, np.random.default_rng(11))


# -- the draws follow the law ----------------------------------------------------------------------


def _is_in(x: np.ndarray, samples: np.ndarray, atol: float) -> np.ndarray:
    s = np.sort(samples)
    j = np.clip(np.searchsorted(s, x), 1, s.size - 1)
    return np.minimum(np.abs(x - s[j - 1]), np.abs(x - s[j])) <= atol


def test_every_draw_lies_in_the_support_of_the_law(law, drawn):
    W = drawn
    assert W.shape == (400, law.n_steps + 1) and np.all(W >= 0) and np.all(np.isfinite(W))
    assert np.all(_is_in(W[W[:, 0] > 0, 0], law.positives(0), 0.0))  # W_0: the fitted set's own positives
    n_pp = n_zp = 0
    for t in range(1, law.n_steps + 1):
        prev, cur = W[:, t - 1], W[:, t]
        if law.p_on_after_on[t] == 0 and law.p_on_after_off[t] == 0:
            assert np.all(cur == 0)  # night: no train, no braking, whatever w was
        pp = (prev > 0) & (cur > 0)
        if pp.any():
            z = np.log(cur[pp]) - law.a * np.log(prev[pp])
            assert np.all(_is_in(z, law.residuals(t), LOG_TOL)), t
        zp = (prev == 0) & (cur > 0)
        if zp.any():
            assert np.all(_is_in(cur[zp], law.positives(t), 0.0)), t
        n_pp, n_zp = n_pp + pp.sum(), n_zp + zp.sum()
    assert n_pp > 10_000 and n_zp > 1_000  # both branches of the zero rule were exercised


@pytest.mark.parametrize("after", ["on", "off"])
def test_on_off_frequencies_follow_the_zero_rule(law, drawn, after):
    """Σ 1[W_t > 0] over the cells whose W_{t-1} is on (off) against Σ p_on_after_on (off)[t]."""
    W = drawn
    prev = W[:, :-1] > 0 if after == "on" else W[:, :-1] == 0
    p = (law.p_on_after_on if after == "on" else law.p_on_after_off)[1:]
    pc = np.where(prev, p[None, :], 0.0)
    observed = float(((W[:, 1:] > 0) & prev).sum())
    expected, var = float(pc.sum()), float((pc * (1 - pc)).sum())
    assert abs(observed - expected) <= N_SE * np.sqrt(var)


@pytest.mark.parametrize("lead", [1, 5, 15])
def test_conditional_mean_at_several_leads_is_the_laws(law, drawn, lead):
    """E[W_{t+k} − forecast_k(t, W_t)] = 0, the forecast being the law's exact k-step conditional mean.

    Errors are averaged per scenario first (the cells of one day are dependent, scenarios are not),
    over origins t every 7 steps while the station runs.
    """
    W = drawn
    T = law.n_steps
    origins = [t for t in range(0, T - lead + 1, 7) if law.p_on[t + lead] > 0]
    err = np.empty((W.shape[0], len(origins)))
    for j, t in enumerate(origins):
        fc = np.array([law.forecast(t, w, lead)[-1] for w in W[:, t]])
        err[:, j] = W[:, t + lead] - fc
    per_day = err.mean(axis=1)
    assert abs(per_day.mean()) <= N_SE * per_day.std(ddof=1) / np.sqrt(per_day.size)


# -- sealed sets -----------------------------------------------------------------------------------


def test_oracle_sets_are_sealed_reproducible_and_say_which_law_made_them(law):
    opt, ass = oracle.make_oracle_sets(law, 30, 20, 5, station_name="x")
    opt2, ass2 = oracle.make_oracle_sets(law, 30, 20, 5, station_name="x")
    assert np.array_equal(opt.braking_kwh, opt2.braking_kwh) and np.array_equal(ass.braking_kwh, ass2.braking_kwh)
    assert (opt.role, ass.role, opt.n, ass.n) == ("optimization", "assessment", 30, 20)
    assert opt.generator["law_sha256"] == oracle.law_digest(law) and "oracle" in opt.generator["rule"]
    assert opt.key == ass.key == oracle.oracle_key(law, 30, 20, 5) != oracle.oracle_key(law, 30, 20, 6)
    assert not np.array_equal(opt.braking_kwh[:20], ass.braking_kwh)  # independent streams
    opt3, _ = oracle.make_oracle_sets(law, 30, 50, 5)
    assert np.array_equal(opt.braking_kwh, opt3.braking_kwh)  # the assessment count leaves the other set alone
    with pytest.raises(SealedSetError):
        laws.fit_for_optimizers(ass)
    laws.fit_for_optimizers(opt)  # the optimization set may be fitted on


def test_bad_inputs_are_refused(law):
    rng = np.random.default_rng(0)
    with pytest.raises(TypeError):
        oracle.draw_from_law(law, 3, np.random.RandomState(0))
    with pytest.raises(TypeError):
        oracle.draw_from_law("not a law", 3, rng)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError):
            oracle.draw_from_law(law, bad, rng)


def test_paired_difference_by_hand():
    """a − b = (1, 2, 3, 4): mean 2.5, s = √(5/3), t_{0.975, 3} = 3.182446305284263 (tables)."""
    r = oracle.paired_difference([1.0, 2.0, 3.0, 5.0], [0.0, 0.0, 0.0, 1.0])
    half = 3.182446305284263 * np.sqrt(5 / 3) / 2
    assert r.mean_diff == pytest.approx(2.5, rel=1e-15)
    assert (r.ci_low, r.ci_high) == pytest.approx((2.5 - half, 2.5 + half), rel=1e-12)
    assert (r.a_wins, r.b_wins, r.ties, r.n) == (0, 4, 0, 4) and r.excludes_zero
    r = oracle.paired_difference([1.0, 0.0, 2.0], [0.0, 1.0, 2.0])
    assert (r.a_wins, r.b_wins, r.ties) == (1, 1, 1) and not r.excludes_zero
    assert stats.t.ppf(0.975, 3) == pytest.approx(3.182446305284263, rel=1e-12)


# -- the oracle: SDPA must beat SDPO on its own law ------------------------------------------------

#: Assessment scenarios of the oracle test: measured SDPA − SDPO ≈ −1.1 € a day with a paired
#: standard deviation ≈ 0.9 €, so 100 scenarios put the interval's upper end near −0.95 €.
N_ORACLE = 100
#: |mean(V_0(s_0, c_0, w_0)) − realized criterion| allowed, in €: SDPA's forecast of its own cost must
#: hold when its law is the scenarios' law. Measured +0.16 € with a 95 % half-width of 0.75 € at 100
#: scenarios (sampling, plus the quick grid's discretization); with the former w grid (the sample's
#: minimum and maximum as points) it was +7 €.
MODEL_TOL_EUR = 1.5


@pytest.mark.slow
def test_sdpa_beats_sdpo_on_scenarios_from_its_own_law():
    """Quick grid, persistent braking: on the oracle's sealed assessment set, SDPA − SDPO < 0 (95 %)."""
    st = default_station().replace(**PERSISTENT)
    gen_opt, _ = oracle.generator_sets(st, QUICK, 1)
    law, opt, ass = oracle.fitted_oracle_sets(st, QUICK, N_ORACLE, fit_set=gen_opt)
    assert opt.role == "optimization" and ass.role == "assessment" and law.a > 0.5
    row = oracle.compare_sdpa_sdpo(st, QUICK, opt, ass)
    assert row["n"] == N_ORACLE
    assert row["ci95_high_eur"] < 0, row  # SDPA better, interval excluding zero
    assert abs(row["sdpa_v0_minus_realized_eur"]) < MODEL_TOL_EUR, row  # SDPA's model is the scenarios' law
