"""Assessment runner: executors agree, resumption is exact, exports re-simulate."""

import numpy as np
import pytest

from ems_core import assess, dynamics, report
from ems_core.policies import Policy
from ems_core.profiles import QUICK
from ems_core.station import default_station

#: costs are sums of 720 float64 products; re-simulation repeats the same operations
RESIM_RTOL = 1e-12
#: the savings split: three parts (each a difference of two daily sums of ~100 €, rounded to
#: ~1e-13 €) against the total saving, itself tens of euros: 1e-10 relative is rounding with room
SPLIT_RTOL = 1e-10


@pytest.fixture(scope="module")
def station():
    return default_station()


@pytest.fixture(scope="module")
def braking(station):
    rng = np.random.default_rng(7)
    return rng.gamma(2.0, 1.5, (12, station.n_steps + 1)) * (station.inputs.trains_per_h > 0)


def _run(station, braking, tmp_path, executor, **kw):
    return assess.assess(
        station, QUICK, braking, ["reference", "greedy"], executor=executor, chunk_size=4,
        cache_root=tmp_path / executor, progress=False, **kw,
    )


def test_reference_case_equals_its_closed_form(station, braking, tmp_path):
    res = _run(station, braking, tmp_path, "serial")
    closed = dynamics.reference_case(station)
    np.testing.assert_allclose(res.metrics["reference"]["cost_eur"], closed.cost_eur, rtol=RESIM_RTOL)
    np.testing.assert_allclose(res.metrics["reference"]["energy_kwh"], closed.energy_kwh, rtol=RESIM_RTOL)


def test_savings_split_adds_up_to_the_savings(station, braking, tmp_path):
    res = _run(station, braking, tmp_path, "serial")
    m = res.metrics["greedy"]
    saved = res.metrics["reference"]["cost_eur"] - m["cost_eur"]
    parts = m["saving_braking_eur"] + m["saving_ventilation_eur"] + m["saving_battery_shift_eur"]
    np.testing.assert_allclose(parts, saved, rtol=SPLIT_RTOL)


@pytest.mark.parametrize("executor", ["process", "dask"])
def test_executors_give_identical_results(station, braking, tmp_path, executor):
    serial = _run(station, braking, tmp_path, "serial")
    other = _run(station, braking, tmp_path, executor, n_workers=2)
    for s in serial.strategies:
        for k in assess.METRICS:
            if not k.startswith("decision"):
                np.testing.assert_array_equal(serial.metrics[s][k], other.metrics[s][k])
        np.testing.assert_array_equal(serial.controls[s][0], other.controls[s][0])


def test_interrupted_run_resumes_to_the_same_results(station, braking, tmp_path):
    one = _run(station, braking, tmp_path / "one", "serial")
    with pytest.raises(InterruptedError, match="rerun to resume"):
        _run(station, braking, tmp_path / "two", "serial", max_chunks=2)
    resumed = _run(station, braking, tmp_path / "two", "serial")
    for s in one.strategies:
        np.testing.assert_array_equal(one.metrics[s]["cost_eur"], resumed.metrics[s]["cost_eur"])


def test_exported_controls_resimulate_to_the_exported_costs(station, braking, tmp_path):
    res = _run(station, braking, tmp_path, "serial")
    meta = {"profile": "quick", "n_assessment": len(braking), "seed": 7, "pm10_price": 5e-4}
    report.write_all(station, res, tmp_path, meta)
    z = np.load(tmp_path / "controls.npz")
    from ems_core.station import load_station

    st = load_station(tmp_path / "station_used.toml")
    for s in ("reference", "greedy"):
        w = z["braking_kwh"] if s != "reference" else np.zeros_like(z["braking_kwh"])
        tr = dynamics.simulate(st, z[f"{s}__ub_kw"], z[f"{s}__mode"], w)
        np.testing.assert_allclose(tr.cost_eur, z[f"{s}__cost_eur"], rtol=RESIM_RTOL)


class _Reckless(Policy):
    name = "reckless"

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        return -100.0, 1  # discharges below the floor


def test_a_policy_that_breaks_the_soc_window_is_caught(station, braking, monkeypatch, tmp_path):
    monkeypatch.setitem(assess.STRATEGIES, "reckless", lambda st, pr: _Reckless())
    with pytest.raises(dynamics.InfeasibleControl, match="SoC leaves"):
        assess.assess(station, QUICK, braking, ["reckless"], executor="serial", cache_root=tmp_path, progress=False)


def test_bad_inputs_are_refused(station, braking, tmp_path):
    with pytest.raises(ValueError, match="unknown strategies"):
        assess.assess(station, QUICK, braking, ["nope"], cache_root=tmp_path)
    with pytest.raises(ValueError, match="executor must be"):
        assess.assess(station, QUICK, braking, ["greedy"], executor="mpi", cache_root=tmp_path)
    with pytest.raises(ValueError, match="shape"):
        assess.assess(station, QUICK, braking[:, :10], ["greedy"], cache_root=tmp_path)


#: The bracket's upper is dynamics.simulate's Σ L_t of its plan, which the assessment's simulator plays
#: again: the same sums of ≤ 720 terms of ≤ 1 €, equal to ~1e-13 €.
RESIMULATED_TOL_EUR = 1e-9


@pytest.mark.slow  # SDPO's value functions and two clairvoyant brackets; the bound is also checked on a short day in test_mpc_controller
def test_perfect_foresight_is_below_every_strategy_on_each_scenario(station, tmp_path):
    """The clairvoyant bracket, scenario by scenario: its lower bound is below every non-anticipative
    strategy (a theorem: each plays a feasible plan of the clairvoyant problem), and so is the
    bracket's own plan here (not a theorem: on these days its margin to the best strategy is
    several euros, far more than the bracket's width)."""
    from ems_core.scenarios import load_or_make_sets

    _, sealed = load_or_make_sets(station, QUICK)
    w = sealed.braking_kwh[:2]
    res = assess.assess(
        station, QUICK, w, ["greedy", "mpc", "sdpo", "perfect_foresight"], executor="serial",
        cache_root=tmp_path, progress=False,
    )
    pf = res.metrics["perfect_foresight"]
    assert np.all(pf["lower_eur"] <= pf["upper_eur"])
    np.testing.assert_allclose(pf["upper_eur"], pf["objective"], rtol=0, atol=RESIMULATED_TOL_EUR)  # the plan it played
    for s in ("greedy", "mpc", "sdpo"):
        assert np.all(pf["lower_eur"] < res.metrics[s]["objective"]), s
        assert np.all(pf["objective"] < res.metrics[s]["objective"]), s
