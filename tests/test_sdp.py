"""SDPO / SDPA: kernels against oracles (pure-NumPy references, brute force, closed forms).

Tiny problems are built by hand as StageData and stand-in laws with the
interface of ems_core.laws (duck typing), so these tests do not depend on the
scenario generator. One integration test at the end plays both policies with
the real laws on the quick profile.
"""

from __future__ import annotations

import dataclasses
import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from _reference_sdp import reference_online_value, reference_values
from ems_core.dynamics import StageData
from ems_core.sdp import _kernels, cache as sdp_cache
from ems_core.sdp import CacheCorruptedError, Grids, SdpaPolicy, SdpoPolicy, solve_cached, solve_sdpa, solve_sdpo
from ems_core.sdp.grids import Pm10Step, interpolate, power_grid, soc_shifts

#: kernel vs reference: same formulas, different summation order (binned
#: shortfall x·P − S, matrix product for E_z V); values are O(1–10) €, so
#: float64 rounding accumulated over T steps stays near 1e-15 relative.
KERNEL_RTOL = 1e-12
#: an expected shortfall Σ p (x − a)^+ of 50 atoms by the kernel (binned) and directly: O(1)
#: values, rounding ~1e-15 relative; the absolute floor covers results that cancel to ~0
SHORTFALL_RTOL, SHORTFALL_ATOL = 1e-12, 1e-15
#: a row of interpolation weights sums to 1 up to the rounding of a few additions
WEIGHT_SUM_RTOL = 1e-14
#: Σ_q M[l, q] w_q against E[clamp(atom)]: 30 products of O(1) values, two summation orders
WEIGHTED_MEAN_RTOL = 1e-13
#: trilinear interpolation of a multilinear function is exact up to rounding: 8 corners of O(10) values
INTERP_RTOL = 1e-12
#: a midpoint's interpolated value against the mean of its two neighbours: one addition and a halving
MIDPOINT_RTOL = 1e-14
#: SoC bounds (kWh): s + Δs(u) landing exactly on a bound is off by a few ulps of ~30 kWh (~1e-14);
#: 1e-9 accepts rounding and nothing a model error would produce
SOC_FEAS_TOL_KWH = 1e-9
#: the w-grid test's Monte Carlo standard error must be a small share of its tolerance, so that
#: the comparison tests the recursion and not the noise
MC_SE_SHARE_OF_TOL = 0.25


# -- stand-in laws with the ems_core.laws interface -------------------------------------


@dataclasses.dataclass
class StandinDiscrete:  # μ_of: row t = law of W_t
    atoms_kwh: np.ndarray
    probs: np.ndarray


class StandinMarkov:
    """W_t = w_prev^a e^{z} w.p. 1 - p0, 0 w.p. p0 (an atom at 0); e^{z} from fixed samples per t."""

    def __init__(self, z: np.ndarray, a: float, p0: float = 0.2):
        self.z, self.a, self.p0 = z, a, p0

    def conditional(self, t, w_prev_kwh, n_atoms=None):
        w = np.atleast_1d(np.asarray(w_prev_kwh, float))
        base = np.where(w > 0, w, 1.0) ** self.a
        z = self.z[t]
        atoms = np.concatenate([np.zeros((w.size, 1)), base[:, None] * np.exp(z)[None, :]], axis=1)
        probs = np.concatenate([np.full((w.size, 1), self.p0), np.full((w.size, z.size), (1 - self.p0) / z.size)], axis=1)
        return SimpleNamespace(atoms_kwh=atoms, probs=probs)


class IndependentMarkov:
    """A 'conditional' law that ignores w_prev: the same atoms as a DiscreteLaw at every w."""

    def __init__(self, law: StandinDiscrete):
        self.law = law

    def conditional(self, t, w_prev_kwh, n_atoms=None):
        n = np.atleast_1d(w_prev_kwh).size
        return SimpleNamespace(atoms_kwh=np.repeat(self.law.atoms_kwh[t][None], n, 0),
                               probs=np.repeat(self.law.probs[t][None], n, 0))


def tiny_data(T=4, seed=0, **changes) -> StageData:
    rng = np.random.default_rng(seed)
    d = StageData(
        pm10_a=rng.uniform(0.4, 0.9, (T, 2)),
        pm10_b=rng.uniform(5.0, 40.0, (T, 2)),
        price_eur_per_kwh=rng.uniform(0.05, 0.09, T),
        load_kwh=np.sort(rng.uniform(1.5, 3.0, (T, 2)), axis=1),
        dt_h=1 / 30,
        charge_efficiency=0.95,
        discharge_efficiency=0.9,
        soc_min_kwh=24.0,
        soc_max_kwh=30.0,
        power_min_kw=-100.0,
        power_max_kw=100.0,
        pm10_price=5e-3,
        soc0_kwh=24.0,
        pm10_0_ugm3=60.0,
    )
    return dataclasses.replace(d, **changes)


def tiny_grids(n_s=6, n_c=5, n_u=5, n_w=4) -> Grids:
    return Grids(
        soc_kwh=np.linspace(24.0, 30.0, n_s),
        pm10_ugm3=np.linspace(20.0, 120.0, n_c),
        ub_kw=power_grid(-100.0, 100.0, n_u),
        ub_online_kw=power_grid(-100.0, 100.0, 2 * n_u + 1),
        w_kwh=np.array([0.0, 0.5, 1.5, 4.0])[:n_w] if n_w == 4 else np.linspace(0, 4, n_w),
        name="tiny",
    )


def tiny_laws(T=4, K=3, seed=1):
    rng = np.random.default_rng(seed)
    atoms = np.sort(rng.uniform(0.0, 4.0, (T + 1, K)), axis=1)
    probs = rng.dirichlet(np.ones(K), T + 1)
    return StandinDiscrete(atoms, probs), StandinMarkov(rng.normal(0.0, 0.6, (T + 1, 6)), a=0.6)


# -- kernels against the textbook loop ---------------------------------------------------------


def test_sdpo_kernel_equals_reference():
    data, grids = tiny_data(), tiny_grids()
    law_of, _ = tiny_laws()
    res = solve_sdpo(data, grids, law_of)
    ref = reference_values(data, grids, law_of, "sdpo")
    assert res.values.shape == ref.shape == (5, 1, 5, 6)
    np.testing.assert_allclose(res.values, ref, rtol=KERNEL_RTOL, atol=0)


def test_sdpa_kernel_equals_reference():
    data, grids = tiny_data(), tiny_grids()
    _, law = tiny_laws()
    res = solve_sdpa(data, grids, law)
    ref = reference_values(data, grids, law, "sdpa")
    assert res.values.shape == ref.shape == (5, 4, 5, 6)
    np.testing.assert_allclose(res.values, ref, rtol=KERNEL_RTOL, atol=0)


def test_expected_shortfall_kernel_matches_direct_sum():
    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(-1, 5, (7, 13)), axis=1)
    atoms = rng.uniform(0, 4, (7, 50))
    atoms[:, :5] = x[:, :5]  # ties with x: (x − a)^+ = 0 either side
    probs = rng.dirichlet(np.ones(50), 7)
    out = np.empty_like(x)
    _kernels.expected_shortfall(x, atoms, probs, out)
    direct = (probs[:, None, :] * np.maximum(x[:, :, None] - atoms[:, None, :], 0)).sum(-1)
    np.testing.assert_allclose(out, direct, rtol=SHORTFALL_RTOL, atol=SHORTFALL_ATOL)


def _random_step(rng, nw=3, nc=7, ns=9, nu=5):
    """Random inputs of one Bellman step on a tiny grid: (E V (1, n_w, n_c, n_s), money, PM10 step, SoC shifts)."""
    ev = rng.uniform(0, 10, (1, nw, nc, ns))
    money = rng.uniform(0, 1, (nw, 2, nu))
    pm10 = Pm10Step(rng.integers(0, nc - 1, (nc, 2)), rng.uniform(0, 1, (nc, 2)), rng.uniform(0, 1, (nc, 2)))
    return ev, money, pm10, soc_shifts(tiny_data(), tiny_grids(n_s=ns, n_u=nu))


def test_the_bellman_step_and_its_serial_twin_agree():
    """The solvers pick the serial twin of the Bellman step on small grids: both give the same numbers."""
    rng = np.random.default_rng(8)
    ev, money, pm10, sh = _random_step(rng)
    outs = []
    for k in (_kernels.bellman_step, _kernels.bellman_step_serial):
        v, a = np.empty(ev.shape), np.empty(ev.shape, np.int16)
        k(ev, money, pm10, sh, np.ones((1, 2), np.bool_), v, a, True)
        outs.append((v, a))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    assert _kernels.bellman_for(_kernels.PARALLEL_MIN_WORK) is _kernels.bellman_step
    assert _kernels.bellman_for(_kernels.PARALLEL_MIN_WORK - 1) is _kernels.bellman_step_serial


def test_w_transition_interpolates_each_atom_linearly():
    rng = np.random.default_rng(8)
    atoms, probs = rng.uniform(0, 5, (4, 30)), rng.dirichlet(np.ones(30), 4)
    wg = np.array([0.0, 1.0, 2.5, 4.0])
    m1, m2 = np.empty((4, 4)), np.empty((4, 4))
    _kernels.w_transition(wg, _kernels.w_lookup(wg, 3), atoms, probs, m1)
    _kernels.w_transition(wg, _kernels.w_lookup(wg), atoms, probs, m2)
    np.testing.assert_array_equal(m1, m2)  # the lookup table's size changes nothing
    np.testing.assert_allclose(m1.sum(axis=1), 1.0, rtol=WEIGHT_SUM_RTOL)
    # each atom's weights interpolate it linearly: Σ_q M[l, q] w_q = E[clamp(atom)]
    np.testing.assert_allclose(m1 @ wg, (probs * np.clip(atoms, 0, 4)).sum(1), rtol=WEIGHTED_MEAN_RTOL)


# -- SDPO is the exact DP of the discrete problem --------------------------------------------


def test_sdpo_equals_brute_force_over_policies():
    """Grid-aligned problem: SoC steps of exactly one grid step, PM10 moving by ±one grid step.

    The physical state does not depend on the noise, and the noise is
    stagewise independent, so the best non-anticipative policy is the best
    open-loop sequence of controls: enumerating all (u, m)^T sequences is the
    brute force over all policies of the discrete problem. Every visited state
    is a grid point, so interpolation plays no role and the DP must be exact.
    """
    T, hc, c0 = 4, 10.0, 60.0
    rng = np.random.default_rng(7)
    data = tiny_data(
        T=T,
        pm10_a=np.ones((T, 2)),
        pm10_b=np.tile([hc, -hc], (T, 1)),  # low mode: dirtier by one grid step; high: cleaner
        dt_h=1.0, charge_efficiency=1.0, discharge_efficiency=1.0,
        soc_min_kwh=0.0, soc_max_kwh=3.0, power_min_kw=-1.0, power_max_kw=1.0,
        pm10_price=rng.uniform(0.001, 0.01),
        load_kwh=np.sort(rng.uniform(0.5, 2.0, (T, 2)), axis=1),
    )
    grids = Grids(soc_kwh=np.linspace(0, 3, 4), pm10_ugm3=c0 + hc * np.arange(-T, T + 1),
                  ub_kw=np.array([-1.0, 0.0, 1.0]), ub_online_kw=np.array([-1.0, 0.0, 1.0]))
    law_of, _ = tiny_laws(T=T, K=4, seed=5)
    res = solve_sdpo(data, grids, law_of)

    def stage_cost(t, u, m):
        x = data.load_kwh[t, m] + data.dt_h * u
        a, p = law_of.atoms_kwh[t + 1], law_of.probs[t + 1]
        return data.price_eur_per_kwh[t] * np.sum(p * np.maximum(x - a, 0.0))

    controls = [(u, m) for m in (0, 1) for u in grids.ub_kw]
    j0 = T  # c0 is grid point T; reachable PM10 stays within c0 ± T hc
    for i, s0 in enumerate(grids.soc_kwh):
        best = np.inf
        for seq in itertools.product(controls, repeat=T):
            s, c, total = s0, c0, 0.0
            for t, (u, m) in enumerate(seq):
                s, c = s + u, c + (hc if m == 0 else -hc)
                if s < 0.0 or s > 3.0:
                    break
                total += stage_cost(t, u, m) + data.pm10_price * c
            else:
                best = min(best, total)
        assert res.values[0, 0, j0, i] == pytest.approx(best, rel=KERNEL_RTOL)


def test_sdpa_equals_sdpo_without_memory():
    data, grids = tiny_data(), tiny_grids()
    law_of, _ = tiny_laws()
    vo = solve_sdpo(data, grids, law_of).values
    va = solve_sdpa(data, grids, IndependentMarkov(law_of)).values
    for l in range(grids.w_kwh.size):
        np.testing.assert_allclose(va[:, l], vo[:, 0], rtol=KERNEL_RTOL, atol=0)


# -- interpolation and feasibility ------------------------------------------------------------


def test_interpolation_exact_on_multilinear_functions():
    grids = tiny_grids()
    S, C, W = np.meshgrid(grids.soc_kwh, grids.pm10_ugm3, grids.w_kwh, indexing="ij")

    def f(s, c, w):
        return 1.5 + 0.3 * s - 0.02 * c + 0.7 * w + 0.01 * s * c - 0.05 * s * w + 0.002 * c * w + 1e-3 * s * c * w

    V = f(S, C, W).transpose(2, 1, 0)  # (n_w, n_c, n_s)
    rng = np.random.default_rng(11)
    s = rng.uniform(24, 30, 200)
    c = rng.uniform(20, 120, 200)
    w = np.concatenate([rng.uniform(0, 4, 199), [4.0]])
    np.testing.assert_allclose(interpolate(grids, V, s, c, w), f(s, c, w), rtol=INTERP_RTOL)
    # trilinear, not floor/nearest: a midpoint gets the mean of its neighbours
    mid = interpolate(grids, V, 0.5 * (grids.soc_kwh[0] + grids.soc_kwh[1]), grids.pm10_ugm3[0], 0.0)
    assert mid == pytest.approx(0.5 * (V[0, 0, 0] + V[0, 0, 1]), rel=MIDPOINT_RTOL)


def test_soc_shift_feasibility_is_exact():
    data, grids = tiny_data(), tiny_grids(n_s=13, n_u=9)
    sh = soc_shifts(data, grids)
    for u_idx, u in enumerate(grids.ub_kw):
        s1 = grids.soc_kwh + float(data.soc_increment_kwh(u))
        feasible = (s1 >= data.soc_min_kwh - SOC_FEAS_TOL_KWH) & (s1 <= data.soc_max_kwh + SOC_FEAS_TOL_KWH)
        idx = np.arange(grids.soc_kwh.size)
        np.testing.assert_array_equal(feasible, (idx >= sh.lo[u_idx]) & (idx <= sh.hi[u_idx]))


def test_infeasible_controls_never_chosen_offline_and_online():
    data, grids = tiny_data(), tiny_grids()
    law_of, law = tiny_laws()
    for res in (solve_sdpo(data, grids, law_of, store_policy=True), solve_sdpa(data, grids, law, store_policy=True)):
        assert res.policy.min() >= 0
        ub, _ = res.decode(res.policy)
        s1 = grids.soc_kwh[None, None, None, :] + data.soc_increment_kwh(ub)
        assert s1.min() >= data.soc_min_kwh - SOC_FEAS_TOL_KWH and s1.max() <= data.soc_max_kwh + SOC_FEAS_TOL_KWH
        # and the constraint binds: some state would have preferred to leave the bounds
        assert np.any(np.isclose(ub, grids.ub_kw[0])) or np.any(np.isclose(ub, grids.ub_kw[-1]))
    pol = SdpoPolicy(solve_sdpo(data, grids, law_of), data, law)
    rng = np.random.default_rng(2)
    for s in np.concatenate([[24.0, 30.0, 24.0 + 1e-13, 30.0 - 1e-13], rng.uniform(24, 30, 50)]):
        for t in range(data.n_steps):
            u, m = pol.decide(t, s, 70.0, 1.0)
            s1 = s + float(data.soc_increment_kwh(u))
            assert data.soc_min_kwh - SOC_FEAS_TOL_KWH <= s1 <= data.soc_max_kwh + SOC_FEAS_TOL_KWH
            assert data.power_min_kw <= u <= data.power_max_kw and m in (0, 1)


@pytest.mark.parametrize("kind", ["sdpo", "sdpa"])
def test_online_decision_attains_reference_minimum(kind):
    data, grids = tiny_data(), tiny_grids()
    law_of, law = tiny_laws()
    res = solve_sdpo(data, grids, law_of) if kind == "sdpo" else solve_sdpa(data, grids, law)
    pol = (SdpoPolicy if kind == "sdpo" else SdpaPolicy)(res, data, law)
    rng = np.random.default_rng(4)
    for _ in range(30):
        t = int(rng.integers(0, data.n_steps))
        s, c, w = rng.uniform(24, 30), rng.uniform(10, 130), float(rng.choice([0.0, rng.uniform(0, 5)]))
        u, m = pol.decide(t, s, c, w)
        cond = law.conditional(t + 1, [w])
        ref = reference_online_value(data, res.grids, res.values[t + 1], t, s, c, cond.atoms_kwh[0], cond.probs[0])
        assert pol.last_value == pytest.approx(ref, rel=KERNEL_RTOL)  # by value: ties may pick another index


def test_sdpa_online_at_grid_state_matches_offline_value():
    """At a grid state, with the offline control grid online, SDPA's online value is V_t (+ bound powers ≤)."""
    data, grids = tiny_data(), tiny_grids()
    _, law = tiny_laws()
    grids = dataclasses.replace(grids, ub_online_kw=grids.ub_kw)
    res = solve_sdpa(data, grids, law)
    pol = SdpaPolicy(res, data, law)
    for t, l, j, i in [(0, 1, 2, 3), (2, 3, 4, 0), (3, 0, 1, 5)]:
        pol.decide(t, grids.soc_kwh[i], grids.pm10_ugm3[j], grids.w_kwh[l])
        assert pol.last_value <= res.values[t, l, j, i] * (1 + KERNEL_RTOL)


# -- the cache ---------------------------------------------------------------------------------


def test_cache_hit_invalidation_and_corruption(tmp_path, capfd):
    data, grids = tiny_data(), tiny_grids()
    law_of, law = tiny_laws()
    first = solve_cached(data, grids, law, "sdpa", cache_dir=tmp_path)
    assert not first.from_cache
    again = solve_cached(data, grids, law, "sdpa", cache_dir=tmp_path)
    assert again.from_cache and again.key == first.key
    np.testing.assert_array_equal(again.values, first.values)
    # a changed input (λ, a law, a grid) changes the key and recomputes
    for d2, g2, l2 in [
        (dataclasses.replace(data, pm10_price=2 * data.pm10_price), grids, law),
        (data, grids, StandinMarkov(law.z + 0.01, law.a)),
        (data, dataclasses.replace(grids, pm10_ugm3=np.linspace(20, 130, 5)), law),
    ]:
        r = solve_cached(d2, g2, l2, "sdpa", cache_dir=tmp_path)
        assert not r.from_cache and r.key != first.key
    # SDPO and SDPA never share a file
    assert not solve_cached(data, grids, law_of, "sdpo", cache_dir=tmp_path).from_cache
    assert solve_cached(data, grids, law_of, "sdpo", cache_dir=tmp_path).from_cache

    npz, _ = sdp_cache.paths_for(tmp_path, "sdpo", grids.without_w())
    raw = npz.read_bytes()
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF
    npz.write_bytes(bytes(flipped))
    good = solve_cached(data, grids, law_of, "sdpo").values  # no cache: the values themselves
    # a damaged file is never used: it is recomputed, said so, and repaired on disk
    for damaged, says in ((bytes(flipped), "corrupted"), (raw[: len(raw) // 2], "truncated")):
        npz.write_bytes(damaged)
        with pytest.raises(CacheCorruptedError, match=says):
            sdp_cache.load(npz, sdp_cache.read_sidecar(npz.with_suffix(".json")))
        again = solve_cached(data, grids, law_of, "sdpo", cache_dir=tmp_path)
        assert not again.from_cache
        np.testing.assert_array_equal(again.values, good)
        assert "recomputing the sdpo value functions" in capfd.readouterr().err
        assert solve_cached(data, grids, law_of, "sdpo", cache_dir=tmp_path).from_cache


def test_bad_inputs_are_refused():
    data, grids = tiny_data(), tiny_grids()
    law_of, _ = tiny_laws()
    with pytest.raises(ValueError, match="T\\+1"):
        solve_sdpo(data, grids, StandinDiscrete(law_of.atoms_kwh[1:], law_of.probs[1:]))
    with pytest.raises(ValueError, match="sum to 1"):
        solve_sdpo(data, grids, StandinDiscrete(law_of.atoms_kwh, 2 * law_of.probs))
    with pytest.raises(ValueError, match="contain 0"):
        dataclasses.replace(grids, ub_kw=np.array([-100.0, 50.0, 100.0]))
    with pytest.raises(ValueError, match="w grid"):
        solve_sdpa(data, grids.without_w(), IndependentMarkov(law_of))


# -- the real laws, on the assessment interface ------------------------------------------------


def test_policies_run_a_day_with_the_real_laws(tmp_path):
    """Quick profile, fitted laws: both policies play a day through policies.run_day (which re-checks bounds)."""
    from ems_core import laws
    from ems_core.policies import GreedyPolicy, run_day
    from ems_core.profiles import QUICK
    from ems_core.scenarios import load_or_make_sets
    from ems_core.dynamics import stage_data
    from ems_core.sdp import make_grids
    from ems_core.station import default_station

    st = default_station()
    opt, ass = load_or_make_sets(st, QUICK)
    small = dataclasses.replace(QUICK.sdp, n_soc=11, n_pm10=11, n_w=5, n_ub=11, n_ub_online=21)
    law_of = laws.kmeans_law(opt, 4)
    law = laws.fit_for_optimizers(opt)
    grids = make_grids(st, small, braking_samples_kwh=opt.braking_kwh, name="test")
    po = SdpoPolicy(solve_cached(st, grids, law_of, "sdpo", cache_dir=tmp_path), st, law)
    pa = SdpaPolicy(solve_cached(st, grids, law, "sdpa", cache_dir=tmp_path), st, law)
    for pol in (po, pa):  # solved now (a fresh cache): the policy reports the solve's own timings
        t = pol.result.timings
        assert not pol.result.from_cache
        assert pol.offline_time_s == t["total_s"] >= t["tabulate_s"] + t["bellman_s"]
    greedy = run_day(st, GreedyPolicy(st), ass.braking_kwh[0]).trajectory.objective
    rng = np.random.default_rng(9)
    data = stage_data(st)
    for pol in (po, pa):
        assert pol.uses_fw_tables  # LogAR1 offers z_law/f_w: decisions skip law.conditional
        for _ in range(5):  # the fast path decides as the reference does with law.conditional
            t = int(rng.integers(0, st.n_steps))
            s, c, w = rng.uniform(24, 72), rng.uniform(20, 200), float(ass.braking_kwh[1, t])
            pol.decide(t, s, c, w)
            cond = law.conditional(t + 1, [w])
            ref = reference_online_value(data, pol.result.grids, pol.result.values[t + 1], t, s, c,
                                         cond.atoms_kwh[0], cond.probs[0])
            assert pol.last_value == pytest.approx(ref, rel=KERNEL_RTOL)
    for pol in (po, pa):
        day = run_day(st, pol, ass.braking_kwh[0])
        assert day.failures == 0 and day.decision_times_s.shape == (st.n_steps,)
        assert day.trajectory.objective < greedy  # both optimizers beat the rule of thumb on this day


#: the stage model and the simulator compute the same day by two codes: float64 rounding of
#: sums of 720 steps of O(1) € and kWh
STAGE_VS_SIMULATOR_RTOL, STAGE_VS_SIMULATOR_ATOL = 1e-12, 1e-12


def test_stage_data_reproduces_the_simulated_day():
    """Oracle: the simulator (dynamics.simulate, the paper's f_t and L_t). A day of the greedy
    rule's controls (charging and discharging with braking) replayed through StageData's
    pieces gives the simulator's SoC, PM10, money and discomfort step by step."""
    from ems_core import dynamics
    from ems_core.policies import GreedyPolicy, run_day
    from ems_core.dynamics import stage_data
    from ems_core.station import default_station

    st = default_station()
    T = st.n_steps
    w = np.random.default_rng(5).gamma(2.0, 1.5, T + 1) * (st.inputs.trains_per_h > 0)
    tr = run_day(st, GreedyPolicy(st), w).trajectory
    assert np.any(tr.battery_kw > 0) and np.any(tr.battery_kw < 0)  # both branches of f^s are exercised
    sim = dynamics.simulate(st, tr.battery_kw, tr.mode, w)
    d = stage_data(st)
    assert d.n_steps == T
    s, c = d.soc0_kwh, d.pm10_0_ugm3
    soc, pm10, money, discomfort = [s], [c], [], []
    for t in range(T):
        u, m = tr.battery_kw[t], tr.mode[t]
        c = d.pm10_a[t, m] * c + d.pm10_b[t, m]
        s = s + float(d.soc_increment_kwh(u))
        money.append(d.price_eur_per_kwh[t] * max(d.load_kwh[t, m] + d.dt_h * u - w[t + 1], 0.0))
        discomfort.append(d.pm10_price * c)
        soc.append(s)
        pm10.append(c)
    tol = dict(rtol=STAGE_VS_SIMULATOR_RTOL, atol=STAGE_VS_SIMULATOR_ATOL)
    np.testing.assert_allclose(soc, sim.soc_kwh, **tol)
    np.testing.assert_allclose(pm10, sim.pm10_ugm3, **tol)
    np.testing.assert_allclose(money, sim.money_eur, **tol)
    np.testing.assert_allclose(discomfort, sim.discomfort, **tol)
    assert (d.soc_min_kwh, d.soc_max_kwh, d.power_min_kw, d.power_max_kw) == (
        st.battery.soc_min_kwh, st.battery.soc_max_kwh, st.battery.power_min_kw, st.battery.power_max_kw)


# -- the w grid: what linear interpolation in w does to a persistent braking law ----------------

#: Relative error allowed on the day's expected usable braking carried by the w grid. The grid
#: is coarse (n_w = 8, the quick profile's); with the sample's minimum and maximum as grid points
#: the recursion lost 12 % of it (a 2-minute step at the minimum positive value is a long drought
#: under this law, and linear interpolation sent every small braking value part-way into it);
#: with bin medians the error is within the Monte Carlo noise (about 0.5 %, below).
W_GRID_USABLE_RTOL = 0.03
#: Monte Carlo paths per grid point for the exact expectation (standard error about 0.5 %).
W_GRID_MC_PATHS = 2000


def test_w_grid_carries_the_usable_braking_of_a_persistent_law():
    """Regression (docs/sdpa_oracle.md): the w grid must carry E[Σ_k min(W_k, cap) | W_t0 = w].

    The SDPA recursion sees the future braking only through E_z V_{t+1}, V linear in w between
    grid points (w_transition). Run that recursion on the functional "usable braking to the end
    of the day" (cap: one step's load plus what the battery can take in a step; braking beyond
    is wasted whatever the policy does), and compare with paths simulated from the same law.
    """
    from ems_core import laws
    from ems_core.profiles import QUICK, ScenarioSizes
    from ems_core.scenarios import make_sets
    from ems_core.dynamics import stage_data
    from ems_core.sdp import make_grids
    from ems_core.station import default_station

    # strongly persistent braking (a ≈ 0.75): the first generator (examples/braking_uncalibrated.toml)
    # with receptivity AR 0.99, pinned so that recalibrating the default station leaves the test alone
    st = default_station().replace(braking__event_median_kwh=1.5, braking__event_sigma_log=0.35,
                                   braking__receptivity_ar=0.99, braking__receptivity_sd=0.15)
    opt, _ = make_sets(st, ScenarioSizes(n_optimization=300, n_assessment=1, n_atoms=8))
    law = laws.fit_for_optimizers(opt)
    g = make_grids(st, QUICK.sdp, braking_samples_kwh=opt.braking_kwh).w_kwh
    data = stage_data(st)
    cap_kwh = float(data.load_kwh.max() + data.dt_h * data.power_max_kw)
    T, t0 = law.n_steps, 400
    f = np.zeros(g.size)  # F_t(w_l) = E[Σ_{k>t} min(W_k, cap) | W_t = w_l], interpolated in w
    M = np.empty((g.size, g.size))
    lut = _kernels.w_lookup(g)
    for t in range(T - 1, t0 - 1, -1):
        cond = law.conditional(t + 1, g)
        atoms, probs = np.ascontiguousarray(cond.atoms_kwh), np.ascontiguousarray(cond.probs)
        _kernels.w_transition(g, lut, atoms, probs, M)
        f = (probs * np.minimum(atoms, cap_kwh)).sum(axis=1) + M @ f
    paths = law.simulate_paths(t0, g[1:], T - t0, W_GRID_MC_PATHS, np.random.default_rng(3))
    usable = np.minimum(paths, cap_kwh).sum(axis=2)  # (n_w - 1, paths)
    exact = usable.mean(axis=1)
    assert np.all(usable.std(axis=1) / np.sqrt(W_GRID_MC_PATHS) < MC_SE_SHARE_OF_TOL * W_GRID_USABLE_RTOL * exact)
    np.testing.assert_allclose(f[1:], exact, rtol=W_GRID_USABLE_RTOL)
