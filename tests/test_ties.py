"""The tie rule (:data:`ems_core.policies.DECISION_TIE_RTOL`): decisions that rounding cannot move.

Another CPU may compute a candidate's value a few ulps away (``ems_core.ulps``). A search
that keeps the strict minimum then flips between candidates that tie up to rounding; the
rule keeps the first candidate within the tolerance of the minimum, in the search's own
order, so those decisions are the same on every machine.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ems_core import policies
from ems_core.policies import DECISION_TIE_RTOL, first_within_tolerance
from ems_core.sdp.policy import SdpaPolicy, SdpoPolicy
from ems_core.sdp.solve import solve_sdpa, solve_sdpo
from test_sdp import tiny_data, tiny_grids, tiny_laws

#: relative perturbation of the value functions standing for another machine's rounding:
#: a few ulps, as ``benchmarks/cross_cpu.py`` sees between builds
ROUNDING_RTOL = 8 * np.finfo(float).eps


def test_first_within_tolerance_closed_cases():
    eps = np.finfo(float).eps
    assert first_within_tolerance(np.array([3.0, 1.0, 2.0]), DECISION_TIE_RTOL) == 1  # a clear minimum
    assert first_within_tolerance(np.array([3.0, 1.0 + 4 * eps, 1.0]), DECISION_TIE_RTOL) == 1  # rounding: the first
    assert first_within_tolerance(np.array([1.0 + 1e-6, 1.0]), DECISION_TIE_RTOL) == 1  # far above rounding: the minimum
    assert first_within_tolerance(np.array([1.0 + 1e-6, 1.0]), 1e-5) == 0
    assert first_within_tolerance(np.array([-2.0, -2.0 * (1 - 4 * eps)]), DECISION_TIE_RTOL) == 0  # negative values
    assert first_within_tolerance(np.array([np.inf, np.nan, 5.0]), DECISION_TIE_RTOL) == 2  # skipped: not a value
    assert first_within_tolerance(np.array([np.inf, np.inf]), DECISION_TIE_RTOL) == -1
    assert first_within_tolerance(np.empty(0), DECISION_TIE_RTOL) == -1
    assert first_within_tolerance(np.array([0.0, 0.0]), DECISION_TIE_RTOL) == 0  # λ = 0 days: an exact zero ties


def _perturbed(res, seed):
    rng = np.random.default_rng(seed)
    return dataclasses.replace(res, values=res.values * (1.0 + ROUNDING_RTOL * rng.uniform(-1, 1, res.values.shape)))


def _decisions(policy_cls, res, data, law, states):
    pol = policy_cls(res, data, law)
    return [pol.decide(t, s, c, w) for t, s, c, w in states]


def _states(data, n=300, seed=5):
    rng = np.random.default_rng(seed)
    return [(int(rng.integers(0, data.n_steps)), float(rng.uniform(24, 30)), float(rng.uniform(10, 130)),
             float(rng.choice([0.0, rng.uniform(0, 5)]))) for _ in range(n)]


@pytest.mark.parametrize("kind", ["sdpo", "sdpa"])
def test_online_decisions_do_not_move_when_the_values_move_by_rounding(kind):
    data, grids = tiny_data(), tiny_grids()
    law_of, law = tiny_laws()
    res = solve_sdpo(data, grids, law_of) if kind == "sdpo" else solve_sdpa(data, grids, law)
    cls = SdpoPolicy if kind == "sdpo" else SdpaPolicy
    states = _states(data)
    base = _decisions(cls, res, data, law, states)
    for seed in range(3):
        assert _decisions(cls, _perturbed(res, seed), data, law, states) == base


def test_the_strict_minimum_would_flip_on_the_same_states(monkeypatch):
    """The test above has teeth: with a zero tolerance (the strict minimum) rounding moves some decisions."""
    import ems_core.sdp.policy as sdp_policy

    monkeypatch.setattr(sdp_policy, "DECISION_TIE_RTOL", 0.0)
    data, grids = tiny_data(), tiny_grids()
    law_of, law = tiny_laws()
    res = solve_sdpo(data, grids, law_of)
    states = _states(data)
    base = _decisions(SdpoPolicy, res, data, law, states)
    flips = sum(a != b for seed in range(3) for a, b in zip(_decisions(SdpoPolicy, _perturbed(res, seed), data, law, states), base))
    assert flips > 0


def test_enum_dp_gives_a_tie_between_schedules_to_the_first_code():
    """Schedules whose totals differ by far less than the tolerance: the first code (all low) wins.

    With the ventilation's energy set to zero and λ = 1e-18, every schedule buys the same energy
    and their totals differ only in λ Σ c, a few ulps: the strict minimum would take the
    schedule of lowest PM10 (all high), the rule takes code 0.
    """
    from ems_core.mpc import milp
    from ems_core.mpc.enumdp import EnumDpSolver
    from ems_core.station import default_station

    st = default_station()
    d = milp.horizon_data(st, 400, 30, 40.0, 90.0, np.full(30, 1.0), block_steps=10)
    d = dataclasses.replace(d, vent_extra_kwh=0.0, stage=dataclasses.replace(d.stage, pm10_price=1e-18))
    solver = EnumDpSolver()
    plan = solver.solve(d)
    totals = solver.last_totals
    assert np.ptp(totals) > 0 and np.ptp(totals) < DECISION_TIE_RTOL * abs(totals.min())  # a tie, not an equality
    assert int(np.argmin(totals)) != 0  # the strict minimum is another schedule
    assert np.all(plan.mode == 0)


def test_greedy_power_is_continuous_where_its_two_branches_meet():
    """The greedy rule has no tie to break: at no surplus and no shortfall both branches give 0 kW."""
    from ems_core.station import default_station

    st = default_station()
    pol = policies.GreedyPolicy(st)
    t, soc = 500, 50.0
    w_even = float(pol._load_kwh[t])  # braking equal to the load: no surplus, no shortfall
    eps = np.finfo(float).eps
    for w in (w_even * (1 - 4 * eps), w_even, w_even * (1 + 4 * eps)):
        u, m = pol.decide(t, soc, 100.0, w)
        assert abs(u) <= 8 * eps * w_even / st.dt_h and m == 1


# -- the cross-machine comparison itself (ems_core.ulps) -------------------------------------------


def test_ulps_apart_and_disagreement_closed_cases():
    from ems_core.ulps import CROSS_MACHINE_ULPS, disagreement, ulps_apart

    x = 3.134224019297517
    assert ulps_apart(np.nextafter(x, 4.0), x) == 1.0
    assert ulps_apart([1.0, np.nan, 0.0], [1.0, np.nan, 0.0]).tolist() == [0.0, 0.0, 0.0]
    assert ulps_apart(6e-13, 0.0, scale=2274.0) == pytest.approx(6e-13 / np.spacing(2274.0))  # near zero: the scale's ulps
    far = x + (CROSS_MACHINE_ULPS + 1) * np.spacing(x)
    assert disagreement([x], [x + CROSS_MACHINE_ULPS * np.spacing(x)]) is None
    assert "1 of 1 values more than" in disagreement([far], [x])
    assert disagreement(np.array([0, 1], np.int8), np.array([0, 1], np.int8), exact=True) is None
    assert "must be exact" in disagreement(np.array([0, 1]), np.array([1, 1]), exact=True)
    assert "shape" in disagreement(np.zeros(2), np.zeros(3))
