"""The λ rule: bisection finds the smallest grid value that meets the PM10 target."""

import numpy as np
import pytest

from ems_core import assess, experiment
from ems_core.policies import Policy
from ems_core.profiles import QUICK
from ems_core.station import default_station


class _Threshold(Policy):
    """Low airflow all day while λ is below a threshold, high from it on: mean PM10 falls with λ."""

    def __init__(self, lam, threshold):
        super().__init__()
        self.mode = 0 if lam < threshold else 1

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        return 0.0, self.mode


@pytest.mark.parametrize("threshold", [3e-4, 2e-3, 0.0])
def test_bisection_returns_the_smallest_lambda_meeting_the_target(monkeypatch, tmp_path, threshold):
    st = default_station()
    monkeypatch.setitem(
        assess.STRATEGIES, "threshold", lambda s, p: _Threshold(s.objective.pm10_price_eur_m3_per_ug, threshold)
    )
    w = np.zeros((3, st.n_steps + 1))
    choice = experiment.choose_pm10_price(st, QUICK, w, strategy="threshold", executor="serial", cache_root=tmp_path)
    assert choice.pm10_price == min(x for x in experiment.LAMBDA_GRID if x >= threshold)
    # the chosen point meets the target, the one below it (if evaluated) does not
    rows = {r["pm10_price"]: r for r in choice.sweep}
    assert rows[choice.pm10_price]["mean_pm10_ugm3"] <= choice.target_mean_pm10_ugm3
    assert choice.target_mean_pm10_ugm3 == pytest.approx(choice.reference_mean_pm10_ugm3 + experiment.PM10_TOLERANCE_UGM3)
    assert len(choice.sweep) <= 2 + int(np.ceil(np.log2(len(experiment.LAMBDA_GRID))))


def test_no_lambda_meeting_the_target_is_a_clear_error(monkeypatch, tmp_path):
    st = default_station()
    monkeypatch.setitem(assess.STRATEGIES, "never", lambda s, p: _Threshold(0.0, np.inf))
    with pytest.raises(RuntimeError, match="extend LAMBDA_GRID"):
        experiment.choose_pm10_price(st, QUICK, np.zeros((2, st.n_steps + 1)), strategy="never", executor="serial", cache_root=tmp_path)


def test_tuned_station_says_how_lambda_was_chosen():
    st = experiment.with_pm10_price(default_station(), 7e-4)
    assert st.objective.pm10_price_eur_m3_per_ug == 7e-4
    assert "smallest λ" in st.provenance["objective.pm10_price_eur_m3_per_ug"].source
