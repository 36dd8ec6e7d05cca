"""The paper's noise model as a generator, its calibration at a fixed a, and the reading of a* off the map.

The generator is checked against its closed forms: for a = 0 (independent steps) the on
share, the mean and variance of log W given W > 0 and E[W] per step; for a > 0 the lag-one
slope of the centred log W on positive pairs, which is a, and the marginal of log W, which
does not depend on a. The default generator is checked unchanged, and the inference of a*
on synthetic maps whose answer is known in closed form.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from ems_core import braking_calibration as bc, fingerprint, scenarios, tuning
from ems_core.beyond import oracle
from ems_core.profiles import QUICK, ScenarioSizes
from ems_core.station import default_station
from ems_core.studies import braking_memory as bm

#: statistical tolerance in standard errors (two-sided normal tail beyond 4.5 σ: 7e-6 per check)
N_SE = 4.5
#: scenarios drawn for the statistical checks: ~1e6 positive steps, standard errors of a few 1e-3
N_DRAWN = 2000
#: the default generator's braking section, pinned, so that a recalibration of the shipped station
#: does not move the checksum below (the project's first generator, examples/braking_uncalibrated.toml)
FIRST = {"braking__event_median_kwh": 1.5, "braking__event_sigma_log": 0.35,
         "braking__receptivity_ar": 0.9, "braking__receptivity_sd": 0.15}
#: SHA-256 of generate_braking(first generator, 3 scenarios, default_rng(2018)) rounded to 1e-6 kWh, as on
#: main before the second generator: rounding makes it independent of last-ulp differences of exp and log
#: between CPUs (a value would have to lie within 1e-15 relative of a rounding boundary to flip)
FIRST_CHECKSUM = "23c9b81c0e2f52db383e83c27b2eca7bd96278f3f05b073b0bce5ff4eab766a4"
#: a* on a synthetic piecewise-linear map: exact up to float rounding of the interpolation
CROSSING_ATOL = 1e-12


@pytest.fixture(scope="module")
def station():
    return default_station()


def _draw(station, gen, n=N_DRAWN, seed=7):
    law = gen.law(station)
    return law, oracle.draw_from_law(law, n, np.random.default_rng(seed))


def test_independent_steps_have_the_closed_form_moments(station):
    gen = oracle.LogAr1Braking(0.0, 1.2, 0.6)
    law, W = _draw(station, gen)
    p, m = law.p_on, oracle.level_log_kwh(station, gen.level_kwh)
    service = np.nonzero(p > 0)[0]
    on = W[:, service] > 0
    share_z = (on.mean(0) - p[service]) / np.sqrt(p[service] * (1 - p[service]) / W.shape[0])
    assert np.all(np.abs(share_z) < 6.0)  # ~600 steps: a 6 σ margin per step (tail 2e-9 each)
    x = np.where(on, np.log(np.where(on, W[:, service], 1.0)) - m[service], np.nan)  # log W − m_t, given on
    n_on = on.sum()
    assert abs(np.nanmean(x)) < N_SE * gen.spread_log / np.sqrt(n_on)
    # the atoms have variance exactly 1: Var(log W | on) = spread²; the SE of a variance is σ²√(2/n)
    assert abs(np.nanvar(x) - gen.spread_log**2) < N_SE * gen.spread_log**2 * np.sqrt(2 / n_on)
    atoms = oracle._standard_atoms(oracle.PARAMETRIC_ATOMS)
    t = service[len(service) // 2]
    ew = p[t] * np.exp(m[t] + gen.spread_log * atoms).mean()  # E[W_t] under the discrete law, closed form
    sd = np.sqrt(p[t] * (np.exp(2 * (m[t] + gen.spread_log * atoms))).mean() - ew**2)
    assert abs(W[:, t].mean() - ew) < N_SE * sd / np.sqrt(W.shape[0])
    pair = (W[:, :-1] > 0) & (W[:, 1:] > 0)
    xp, xc = _centred(W, m)
    r = float((xp[pair] * xc[pair]).sum() / (xp[pair] ** 2).sum())
    assert abs(r) < N_SE / np.sqrt(pair.sum())  # no memory


def _centred(W, m):
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.log(W) - m
    return x[:, :-1], x[:, 1:]


@pytest.mark.parametrize("a", [0.5, 0.9])
def test_the_lag_one_slope_of_log_w_on_positive_pairs_is_a(station, a):
    gen = oracle.LogAr1Braking(a, 1.0, 0.3)
    _, W = _draw(station, gen)
    m = oracle.level_log_kwh(station, gen.level_kwh)
    pair = (W[:, :-1] > 0) & (W[:, 1:] > 0)
    xp, xc = _centred(W, m)
    slope = float((xp[pair] * xc[pair]).sum() / (xp[pair] ** 2).sum())
    # least squares through the origin: SE = sd(residual) / (sd(x) √n) = √(1 − a²) / √n
    assert abs(slope - a) < N_SE * np.sqrt((1 - a * a) / pair.sum())
    x = np.log(W[W > 0]) - np.broadcast_to(m, W.shape)[W > 0]
    s = gen.marginal_sd_log
    # the marginal of log W given on is N(m_t, s²) whatever a; the pooled SE allows for the memory,
    # which shrinks the effective sample by at most (1 + a)/(1 − a)
    n_eff = x.size * (1 - a) / (1 + a)
    assert abs(x.mean()) < N_SE * s / np.sqrt(n_eff)
    assert abs(x.std() / s - 1) < N_SE * np.sqrt(2 / n_eff)


def test_the_law_is_what_sdpa_fits_back(station):
    """The optimizers' centred log-AR(1), fitted on a set drawn from the generator, recovers its a."""
    from ems_core import laws

    gen = oracle.LogAr1Braking(0.7, 1.0, 0.4)
    opt, _ = oracle.make_oracle_sets(gen.law(station), 400, 2, seed=3)
    fit = laws.fit_for_optimizers(opt)
    assert abs(fit.a - gen.a) < N_SE * fit.a_stderr


@pytest.mark.parametrize("bad, match", [((1.0, 1.0, 0.3), "memory a"), ((-0.1, 1.0, 0.3), "memory a"),
                                        ((0.5, 0.0, 0.3), "level_kwh"), ((0.5, 1.0, float("nan")), "spread_log")])
def test_bad_parameters_fail_in_one_line(bad, match):
    with pytest.raises(ValueError, match=match) as e:
        oracle.LogAr1Braking(*bad)
    assert "\n" not in str(e.value)


def test_the_default_generator_is_unchanged(station):
    st = station.replace(**FIRST)
    w = scenarios.generate_braking(st, 3, np.random.default_rng(2018))
    assert hashlib.sha256(np.round(w, 6).tobytes()).hexdigest() == FIRST_CHECKSUM
    assert scenarios.generator_parameters(st) == {
        "rule": "Poisson(n_k·Δ) events × lognormal energy × exp(AR(1) receptivity)", "version": 1,
        "event_median_kwh": 1.5, "event_sigma_log": 0.35, "receptivity_ar": 0.9, "receptivity_sd": 0.15,
        "dt_h": st.dt_h, "n_steps": st.n_steps, "trains_per_h": [float(x) for x in st.inputs.trains_per_h]}
    # the sets' key hashes the code of scenarios' import closure: the second generator is outside it
    closure = fingerprint.module_closure("ems_core.scenarios")
    assert "ems_core.scenarios" in closure
    assert not {"ems_core.beyond.oracle", "ems_core.braking_calibration", "ems_core.studies.braking_memory"} & set(closure)


def test_sets_drawn_from_a_law_feed_the_pipeline_and_are_drawn_once(station, tmp_path):
    law = oracle.LogAr1Braking(0.6, 1.0, 0.4).law(station)
    small = QUICK.__class__(**{**QUICK.__dict__, "scenarios": ScenarioSizes(n_optimization=30, n_assessment=5, n_atoms=4)})
    prof = oracle.profile_on_law(law, small, tmp_path)
    opt, ass = scenarios.load_or_make_sets(station, prof)
    assert (opt.n, ass.n, opt.role, ass.role) == (30, 5, "optimization", "assessment")
    assert opt.generator["law_sha256"] == oracle.law_digest(law)
    files = list(tmp_path.glob("oracle-*/optimization.npz"))
    assert len(files) == 1 and files[0].parent.name == opt.key  # the folder is named by the sets' key
    stamp = files[0].stat().st_mtime_ns
    assert oracle.profile_on_law(law, small, tmp_path) == prof and files[0].stat().st_mtime_ns == stamp
    ev = bc.evaluation_braking(station, small, 5, law=law)  # the third stream: none of the sets' days
    assert not np.intersect1d(ev.sum(1), np.concatenate([opt.daily_kwh(), ass.daily_kwh()])).size


def test_the_calibration_at_fixed_a_recovers_the_parameters_of_its_targets(station, monkeypatch):
    a, truth = 0.6, {"level_kwh": 0.9, "spread_log": 0.35}

    def synthetic(st, profile, n, *, braking, **kw):  # smooth in the parameters: common random numbers
        daily = braking[:, 1:].sum(1)
        return {"money_mean_eur": -0.07 * daily.mean(), "money_std_eur": 0.5 * daily.std(ddof=1),
                "energy_mean_kwh": -0.9 * daily.mean(), "energy_std_kwh": 6.0 * daily.std(ddof=1)}

    law = oracle.LogAr1Braking(a, **truth).law(station)
    tgt = synthetic(station, QUICK, 20, braking=bc.evaluation_braking(station, QUICK, 20, law=law))
    monkeypatch.setattr(bc, "targets", lambda: tgt)
    monkeypatch.setattr(bc, "sdpo_figures", synthetic)
    monkeypatch.setattr(oracle, "profile_on_law", lambda law, profile, folder: profile)
    monkeypatch.setattr(tuning, "tuned_station", lambda profile, station, **kw: (station, tuning.LambdaChoice(
        1e-3, 108.0, 109.0, "sdpo", 0, [])))
    res = bc.calibrate_log_ar1(station, QUICK, a, n_evaluation=20)
    assert res.parameters["a"] == a
    for k, v in truth.items():
        assert res.parameters[k] == pytest.approx(v, rel=1e-3)  # RECOVERY_RTOL of test_braking_calibration


def test_a_star_on_a_linear_map_is_the_closed_form():
    """mean −2a, interval ± 0.1, target −1: a* = 0.5, the interval's ends cross at 0.45 and 0.55."""
    a = np.array(bm.A_GRID)
    s = bm.consistent_memories(a, -2 * a, -2 * a - 0.1, -2 * a + 0.1, -1.0)
    assert s["a_star"] == pytest.approx(0.5, abs=CROSSING_ATOL)
    assert s["a_low"] == pytest.approx(0.45, abs=CROSSING_ATOL) and s["a_high"] == pytest.approx(0.55, abs=CROSSING_ATOL)
    assert s["connected"] and s["pieces"] == [pytest.approx([0.45, 0.55])] and not s["open_low"] and not s["open_high"]


def test_a_star_of_an_increasing_share_and_a_target_off_the_grid():
    a = np.array(bm.A_GRID)
    share = 0.5 + 0.4 * a  # 0.8221 at a = 0.80525
    s = bm.consistent_memories(a, share, share - 0.02, share + 0.02, 0.8221)
    assert s["a_star"] == pytest.approx((0.8221 - 0.5) / 0.4, abs=CROSSING_ATOL)
    assert s["a_low"] == pytest.approx((0.8021 - 0.5) / 0.4, abs=CROSSING_ATOL)
    assert s["a_high"] == pytest.approx((0.8421 - 0.5) / 0.4, abs=CROSSING_ATOL)
    off = bm.consistent_memories(a, share, share - 0.02, share + 0.02, 0.95)
    assert off["a_star"] is None and off["a_low"] is None and not off["connected"]
    edge = bm.consistent_memories(a, share, share - 0.02, share + 0.02, 0.87)  # the mean meets it at a = 0.925
    assert edge["a_star"] is None and edge["open_high"] and edge["a_high"] == 0.9
    assert edge["a_low"] == pytest.approx((0.87 - 0.52) / 0.4, abs=CROSSING_ATOL)  # the upper end's crossing


def test_a_set_of_two_intervals_is_found_with_its_ends_at_the_crossings():
    """A spike at a = 0.6 (the quick map's shape): the target is met on the way down and on the way up."""
    a = np.array([0.5, 0.6, 0.7])
    mean, half = np.array([-0.1, -1.6, -0.1]), 0.2
    s = bm.consistent_memories(a, mean, mean - half, mean + half, -1.0)
    # mean − 0.2 meets −1 where −0.3 − 15 (a − 0.5) = −1 on the way down, and symmetrically on the way up
    down_low, down_high = 0.5 + 0.7 / 15, 0.5 + 1.1 / 15
    assert s["a_star"] == pytest.approx(0.5 + 0.9 / 15, abs=CROSSING_ATOL)
    assert s["a_low"] == pytest.approx(down_low, abs=CROSSING_ATOL)
    assert s["a_high"] == pytest.approx(1.2 - down_low, abs=CROSSING_ATOL)
    assert not s["connected"] and not s["open_low"] and not s["open_high"]
    assert s["pieces"] == [pytest.approx([down_low, down_high]), pytest.approx([1.2 - down_high, 1.2 - down_low])]
    assert down_low <= s["a_star"] <= down_high


def test_a_star_refuses_a_grid_that_does_not_increase():
    with pytest.raises(ValueError, match="increase strictly"):
        bm.consistent_memories([0.0, 0.5, 0.5], [0, -1, -2], [0, -1, -2], [0, -1, -2], -1.0)


def test_the_map_reads_its_columns_from_the_metrics():
    """SDPA exactly 1 € below SDPO on every day: mean −1, a zero-width interval, every day a win."""
    rng = np.random.default_rng(0)
    base = 100 + rng.standard_normal(40)
    metrics = {s: {"cost_eur": base + shift, "objective": base + shift + 0.5, "energy_kwh": 1000 + 10 * (base + shift)}
               for s, shift in (("reference", 70.0), ("sdpo", 0.0), ("sdpa", -1.0), ("mpc", 2.0))}
    out = bm.differences(metrics, metrics["sdpa"]["objective"] + 0.25)
    assert out["sdpa_minus_sdpo_money_eur"] == pytest.approx(-1.0)
    assert out["sdpa_minus_sdpo_money_ci95_high_eur"] == pytest.approx(-1.0)
    assert (out["sdpa_wins_sdpo"], out["sdpo_wins_mpc"], out["sdpa_wins_mpc"]) == (40, 40, 40)
    assert out["sdpo_minus_mpc_criterion_eur"] == pytest.approx(-2.0)
    assert out["sdpa_money_saving_eur"] == pytest.approx(-71.0) and out["sdpa_money_saving_sd_eur"] == pytest.approx(0.0, abs=1e-12)
    assert out["sdpa_energy_saving_kwh"] == pytest.approx(-710.0)
    assert out["sdpa_forecast_minus_realized_eur"] == pytest.approx(0.25)
    assert out["sdpa_wins_sdpo_share_ci95_low"] < 1.0 == out["sdpa_wins_sdpo_share"]


def test_the_map_is_written_with_a_star_and_its_provenance(tmp_path):
    import json

    rows = [{"a": a, "sdpa_minus_sdpo_money_eur": -2 * a, "sdpa_minus_sdpo_money_ci95_low_eur": -2 * a - 0.1,
             "sdpa_minus_sdpo_money_ci95_high_eur": -2 * a + 0.1, "sdpa_wins_sdpo_share": 0.5 + 0.4 * a,
             "sdpa_wins_sdpo_share_ci95_low": 0.48 + 0.4 * a, "sdpa_wins_sdpo_share_ci95_high": 0.52 + 0.4 * a}
            for a in (0.0, 0.5, 0.9)]
    files = bm.write_map(rows, tmp_path, profile="quick", commit="abc1234", n_assessment=3)
    assert {p.name for p in files.values()} == {"braking_memory.csv", "braking_memory.md", "braking_memory.json"}
    record = json.loads(files["json"].read_text())
    assert record["meta"]["commit"] == "abc1234" and record["meta"]["profile"] == "quick"
    assert record["a_star"]["sdpa_minus_sdpo_money_eur"]["a_star"] == pytest.approx(0.5)
    assert record["paper"]["sdpa_wins_sdpo_share"] == pytest.approx(0.8221)
    assert "a* = 0.500" in files["md"].read_text()
