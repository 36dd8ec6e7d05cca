"""The numbers the notebooks' studies compute beside the core: each against a brute-force or
hand-made oracle (ems_core.studies; the figures that draw them are checked by running the
notebooks). Also the folder rule of the figures: a PNG goes where it is told, or nowhere."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ems_core.assess import METRICS, AssessmentResult
from ems_core.profiles import QUICK
from ems_core.report import win_counts
from ems_core.scenarios import ScenarioSet
from ems_core.studies import assessment, braking, sdp_study

#: correlations and means of a few hundred values, computed two ways (vectorised, loops):
#: they agree to rounding of sums of that many terms
SUM_RTOL = 1e-12


@pytest.fixture(scope="module")
def braking_set():
    """Synthetic braking with zeros (a quarter of steps off) and memory: log W an AR(1) where on."""
    rng = np.random.default_rng(11)
    n, T = 300, 12
    x = np.zeros((n, T + 1))
    for t in range(1, T + 1):
        x[:, t] = 0.6 * x[:, t - 1] + rng.normal(0.0, 0.5, n)
    w = np.exp(x + 0.7) * (rng.random((n, T + 1)) < 0.75)
    return ScenarioSet.from_array(w, "optimization", description="synthetic")


def test_log_autocorrelation_is_the_correlation_of_the_positive_pairs(braking_set):
    W = braking_set.braking_kwh
    acf = braking.log_autocorrelation(braking_set, max_lag=3)
    pos = W > 0
    step_mean = [np.log(W[pos[:, t], t]).mean() if pos[:, t].any() else 0.0 for t in range(W.shape[1])]
    for k in (1, 2, 3):
        xs, ys, xc, yc = [], [], [], []
        for i in range(W.shape[0]):
            for t in range(W.shape[1] - k):
                if W[i, t] > 0 and W[i, t + k] > 0:
                    xs.append(np.log(W[i, t]))
                    ys.append(np.log(W[i, t + k]))
                    xc.append(xs[-1] - step_mean[t])
                    yc.append(ys[-1] - step_mean[t + k])
        xs, ys, xc, yc = map(np.array, (xs, ys, xc, yc))
        raw = xs @ ys / np.sqrt((xs @ xs) * (ys @ ys))
        centred = xc @ yc / np.sqrt((xc @ xc) * (yc @ yc))
        assert acf["raw"][k - 1] == pytest.approx(raw, rel=SUM_RTOL)
        assert acf["centred"][k - 1] == pytest.approx(centred, rel=SUM_RTOL)
    assert acf["centred"][0] > acf["centred"][2] > 0.0  # the AR(1) memory of the synthetic set decays


def test_empirical_conditional_mean_bins_the_previous_step(braking_set):
    t, n_bins = 6, 4
    out = braking.empirical_conditional_mean(braking_set, t, n_bins=n_bins)
    prev, cur = braking_set.braking_kwh[:, t - 1], braking_set.braking_kwh[:, t]
    assert out["mean"][0] == pytest.approx(cur[prev == 0].mean(), rel=SUM_RTOL)  # the bin of a zero step
    # bin b of the positive values: (q_b, q_{b+1}] between quantiles q of the positive values (the first bin
    # closed on the left), value by value
    q = np.quantile(prev[prev > 0], np.linspace(0, 1, n_bins + 1))
    members = {b: [] for b in range(n_bins)}
    for x, y in zip(prev, cur):
        if x > 0:
            members[next(b for b in range(n_bins) if x <= q[b + 1])].append((x, y))
    for b in range(n_bins):
        xs, ys = np.array(members[b]).T
        assert out["w_prev"][b + 1] == pytest.approx(xs.mean(), rel=SUM_RTOL)
        assert out["mean"][b + 1] == pytest.approx(ys.mean(), rel=SUM_RTOL)
        assert out["se"][b + 1] == pytest.approx(ys.std(ddof=1) / np.sqrt(ys.size), rel=SUM_RTOL)


def _result(costs: dict[str, np.ndarray]) -> AssessmentResult:
    n = len(next(iter(costs.values())))
    metrics = {}
    for s, c in costs.items():
        m = {k: np.zeros(n) for k in METRICS}
        m["cost_eur"] = m["objective"] = np.asarray(c, dtype=float)
        metrics[s] = m
    controls = {s: (np.zeros((n, 1)), np.zeros((n, 1), dtype=np.int8)) for s in costs}
    return AssessmentResult("quick", list(costs), metrics, controls, {s: 0.0 for s in costs}, np.zeros((n, 2)),
                            np.arange(n))


def test_savings_gap_by_hand():
    res = _result({"reference": [100.0, 100.0], "sdpa": [60.0, 55.0], "mpc": [50.0, 60.0]})
    # savings S = cost - reference: sdpa (-40, -45), mpc (-50, -40); gap (S_a - S_b) / |S_b|
    np.testing.assert_allclose(assessment.savings_gap_pct(res, "sdpa", "mpc"), [10 / 50 * 100, -5 / 40 * 100])


def test_win_matrix_reads_the_win_counts_both_ways():
    res = _result({"reference": [9.0] * 4, "greedy": [5.0, 5.0, 5.0, 5.0], "mpc": [4.0, 6.0, 5.0, 3.0],
                   "sdpo": [1.0, 1.0, 1.0, 9.0]})
    names, m = assessment.win_matrix(win_counts(res), "cost_eur")
    assert names == ["Greedy", "MPC", "SDPO"]
    expected = np.array([[np.nan, 1 / 4, 1 / 4],  # greedy < mpc once; greedy < sdpo once
                         [2 / 4, np.nan, 1 / 4],  # mpc < greedy twice (a tie once); mpc < sdpo once
                         [3 / 4, 3 / 4, np.nan]])
    np.testing.assert_array_equal(m, expected)


def test_paper_offline_times_read_table_i():
    """Table I prints the offline times as 3h47 (SDPA), 0h06 (SDPO) and 0h00 (MPC): hours, then minutes."""
    assert sdp_study.paper_offline_s("SDPA") == 3 * 3600 + 47 * 60
    assert sdp_study.paper_offline_s("sdpo") == 6 * 60
    assert sdp_study.paper_offline_s("MPC") == 0.0


def test_refinement_grids_keep_zero_power_on_the_grid_and_reach_twice_the_profile():
    specs = sdp_study.refinement_specs(QUICK)
    g = QUICK.sdp
    assert [s.n_ub % 2 for s in specs] == [1] * len(specs)  # an odd count of powers: 0 is a grid point
    assert dataclasses.replace(specs[2], n_w=g.n_w) == g  # factor 1 is the profile's own grid
    assert specs[-1].n_soc - 1 == 2 * (g.n_soc - 1) and specs[-1].n_pm10 - 1 == 2 * (g.n_pm10 - 1)


def test_a_figure_goes_where_it_is_told_or_nowhere(tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ems_core.plots._style import save

    fig, _ = plt.subplots()
    assert save(fig, tmp_path, "x") == tmp_path / "x.png" and (tmp_path / "x.png").stat().st_size > 0
    with pytest.raises(FileNotFoundError, match="no folder"):
        save(fig, tmp_path / "missing", "x")
    plt.close(fig)


def test_the_scenario_shown_is_where_the_ventilation_differs_most():
    """The rule of the one-scenario figure, counted by hand on four scenarios of three steps."""
    res = _result({"reference": [9.0] * 4, "sdpa": [1.0] * 4, "mpc": [2.0] * 4})
    a = np.array([[0, 1, 1], [0, 0, 0], [1, 1, 1], [1, 0, 1]], dtype=np.int8)
    b = np.array([[0, 1, 0], [1, 1, 0], [0, 0, 0], [1, 0, 1]], dtype=np.int8)  # differ 1, 2, 3, 0 times
    res.controls["sdpa"] = (np.zeros(a.shape), a)
    res.controls["mpc"] = (np.zeros(b.shape), b)
    assert assessment.most_different_scenario(res, "sdpa", "mpc") == 2
    b[0] = [1, 0, 0]  # now scenario 0 differs 3 times too: the first of the tie
    assert assessment.most_different_scenario(res, "sdpa", "mpc") == 0
    res.controls["mpc"] = (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int8))
    with pytest.raises(ValueError, match="no scenario"):
        assessment.most_different_scenario(res, "sdpa", "mpc")


def test_discrete_quantiles_are_those_of_the_repeated_sample():
    """Each law with integer weights is a sample with repeats: NumPy's inverted-CDF quantile of it is the oracle."""
    rng = np.random.default_rng(5)
    levels = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)
    counts = rng.integers(0, 6, size=(40, 7))
    counts[:, 3] += 1  # every law has mass
    counts[0] = [0, 0, 0, 4, 0, 0, 4]  # a level (0.5) that the CDF reaches exactly
    atoms = np.sort(rng.gamma(2.0, 3.0, size=counts.shape), axis=1)
    atoms[:, 0] = 0.0
    probs = counts / counts.sum(axis=1, keepdims=True)
    got = braking.discrete_quantiles(atoms, probs, levels)
    for i in range(len(atoms)):
        sample = np.repeat(atoms[i], counts[i])
        np.testing.assert_array_equal(got[:, i], np.quantile(sample, levels, method="inverted_cdf"))
    np.testing.assert_array_equal(braking.zero_probability(atoms, probs), counts[:, 0] / counts.sum(axis=1))
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        braking.discrete_quantiles(atoms, probs, (0.5, 1.5))
