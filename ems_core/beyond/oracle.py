"""The value-of-information oracle: braking drawn from exactly the law SDPA models.

On these scenarios SDPA's model is exact up to its grids, so SDPA must do at least as
well as SDPO. The chain, its draw order and the comparison: docs/sdpa_oracle.md.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from ems_core.laws import LogAR1
from ems_core.scenarios import ROLES, ScenarioSet

#: Bumped whenever the draw order or the rule of draw_from_law changes: part of the sets' key.
ORACLE_VERSION = 1


def law_digest(law: LogAR1) -> str:
    """A SHA-256 of every array and number of the :class:`~ems_core.laws.fitted.LogAR1` ``law`` that the draws read."""
    h = hashlib.sha256()
    h.update(np.array([law.a], dtype=float).tobytes())
    for arr in (law.p_on, law.p_on_after_on, law.p_on_after_off, law.residual_values, law.positive_values):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
        h.update(b"|")
    for arr in (law.residual_offsets, law.positive_offsets):
        h.update(np.ascontiguousarray(arr, dtype=np.int64).tobytes())
        h.update(b"|")
    return h.hexdigest()


def law_parameters(law: LogAR1) -> dict[str, Any]:
    """The provenance of oracle sets: which law generated them, as plain JSON values."""
    return {
        "rule": "oracle: Markov chain in W from the fitted log-AR(1) with its zero rule (ems_core.beyond.oracle)",
        "version": ORACLE_VERSION,
        "law_a": float(law.a),
        "law_centred": bool(law.centred),
        "law_n_scenarios": int(law.n_scenarios),
        "law_source": dict(law.source),
        "law_sha256": law_digest(law),
        "n_steps": int(law.n_steps),
    }


def _check_law(law: LogAR1) -> None:
    if not isinstance(law, LogAR1):
        raise TypeError(f"law must be an ems_core.laws.LogAR1, got {type(law).__name__}")
    for t in range(1, law.n_steps + 1):
        if law.p_on_after_on[t] > 0 and law.residuals(t).size == 0:
            raise ValueError(f"step {t}: P(on | on) = {law.p_on_after_on[t]} but no residual sample to draw from")
        if law.p_on_after_off[t] > 0 and law.positives(t).size == 0:
            raise ValueError(f"step {t}: P(on | off) = {law.p_on_after_off[t]} but no positive value to draw from")
    if law.p_on[0] > 0 and law.positives(0).size == 0:
        raise ValueError("step 0: P(W_0 > 0) > 0 but no positive value to draw from")


def draw_from_law(law: LogAR1, n_scenarios: int, rng: np.random.Generator) -> np.ndarray:
    """Braking scenarios (n_scenarios, T+1), kWh per step, drawn from ``law`` as a Markov chain in W (docs/sdpa_oracle.md).

    Raises
    ------
    ValueError
        A step whose law has probability to draw from an empty sample.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if isinstance(n_scenarios, bool) or int(n_scenarios) != n_scenarios or n_scenarios < 1:
        raise ValueError(f"n_scenarios must be a positive integer, got {n_scenarios!r}")
    _check_law(law)
    n, T = int(n_scenarios), law.n_steps
    out = np.zeros((n, T + 1))
    y0 = law.positives(0)
    on0 = rng.random(n) < law.p_on[0]
    k0 = rng.integers(max(y0.size, 1), size=n)
    if y0.size:
        out[on0, 0] = y0[k0[on0]]
    for t in range(1, T + 1):
        prev = out[:, t - 1]
        pos = prev > 0
        u = rng.random(n)
        z, y = law.residuals(t), law.positives(t)
        kz = rng.integers(max(z.size, 1), size=n)
        ky = rng.integers(max(y.size, 1), size=n)
        on = u < np.where(pos, law.p_on_after_on[t], law.p_on_after_off[t])
        m = on & pos
        if m.any():
            out[m, t] = prev[m] ** law.a * np.exp(z[kz[m]])
        m = on & ~pos
        if m.any():
            out[m, t] = y[ky[m]]
    return out


# -- the paper's noise model as a generator: a law from its parameters ---------------------

#: Atoms of each step's standardized normal law: equal-probability quantiles, rescaled to mean 0, variance 1.
PARAMETRIC_ATOMS = 256
#: The memories a the parametric generator accepts: a stationary log-AR(1) needs |a| < 1; a < 0 is not braking.
A_RANGE = (0.0, 1.0)


@dataclass(frozen=True)
class LogAr1Braking:
    """The paper's noise model as a braking generator (docs/braking_memory.md).

    ``a`` is the memory of log W, ``level_kwh`` the median energy of one braking event and
    ``spread_log`` the standard deviation of the residual Z.
    """

    a: float
    level_kwh: float
    spread_log: float

    def __post_init__(self):
        if not (A_RANGE[0] <= self.a < A_RANGE[1]):
            raise ValueError(f"the memory a must lie in [{A_RANGE[0]}, {A_RANGE[1]}), got {self.a!r}")
        if not (self.level_kwh > 0 and np.isfinite(self.level_kwh)):
            raise ValueError(f"level_kwh must be a positive number of kWh, got {self.level_kwh!r}")
        if not (self.spread_log > 0 and np.isfinite(self.spread_log)):
            raise ValueError(f"spread_log must be a positive number, got {self.spread_log!r}")

    @property
    def marginal_sd_log(self) -> float:
        """The standard deviation of log W given W > 0, spread_log / √(1 − a²)."""
        return self.spread_log / float(np.sqrt(1.0 - self.a**2))

    def law(self, station) -> LogAR1:
        """The law on ``station``'s timetable: what :func:`draw_from_law` draws."""
        return parametric_law(station, self)


def _standard_atoms(n_atoms: int) -> np.ndarray:
    from scipy import stats

    q = stats.norm.ppf((np.arange(n_atoms) + 0.5) / n_atoms)
    return (q - q.mean()) / q.std()


def _flat(rows: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Samples grouped by step: (flat values, offsets of length T+2)."""
    off = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum([r.size for r in rows], out=off[1:])
    return np.concatenate(rows), off


def level_log_kwh(station, level_kwh: float) -> np.ndarray:
    """m_t, the mean of log W_t given W_t > 0 (NaN where no train runs): the level times E[events | at least one]."""
    lam = np.asarray(station.inputs.trains_per_h, dtype=float) * station.dt_h
    on = lam > 0
    safe = np.where(on, lam, 1.0)
    return np.where(on, np.log(level_kwh * safe / -np.expm1(-safe)), np.nan)


def parametric_law(station, gen: LogAr1Braking, n_atoms: int = PARAMETRIC_ATOMS) -> LogAR1:
    """The log-AR(1) with the Poisson zero rule of ``station``'s timetable, from the generator's parameters.

    W_t > 0 with probability 1 − exp(−n_t Δ) whatever came before; after a positive value
    log W_t = a log W_{t−1} + Z_t with Z_t ~ N(m_t − a m_{t−1}, spread²), after a zero
    log W_t ~ N(m_t, spread² / (1 − a²)), both on ``n_atoms`` equal-probability atoms.
    """
    lam = np.asarray(station.inputs.trains_per_h, dtype=float) * station.dt_h
    p = -np.expm1(-lam)
    m = level_log_kwh(station, gen.level_kwh)
    q = _standard_atoms(int(n_atoms))
    on = lam > 0
    empty = np.empty(0)
    pos = [np.exp(m[t] + gen.marginal_sd_log * q) if on[t] else empty for t in range(lam.size)]
    res = [empty] + [m[t] - gen.a * m[t - 1] + gen.spread_log * q if on[t] and on[t - 1] else empty
                     for t in range(1, lam.size)]
    p_pp = np.concatenate([[np.nan], np.where(on[:-1], p[1:], 0.0)])
    p_zp = np.concatenate([[np.nan], p[1:]])
    res_vals, res_off = _flat(res)
    pos_vals, pos_off = _flat(pos)
    source = {"rule": "parametric: the paper's log-AR(1), Poisson zero rule of the timetable (ems_core.beyond.oracle)",
              "a": float(gen.a), "level_kwh": float(gen.level_kwh), "spread_log": float(gen.spread_log),
              "n_atoms": int(n_atoms), "station": getattr(station, "name", "")}
    arrays = [p_pp, p_zp, p, m, res_vals, res_off, np.zeros(lam.size, dtype=bool), pos_vals, pos_off]
    for arr in arrays:
        arr.setflags(write=False)
    return LogAR1(float(gen.a), True, 0.0, 0, 0, *arrays[:7], *arrays[7:], float(np.nanmean(m)), source)


def oracle_key(law: LogAR1, n_optimization: int, n_assessment: int, seed: int) -> str:
    """A hash of everything the oracle sets depend on: the law's arrays, the counts, the seed, the version."""
    payload = {"law_sha256": law_digest(law), "n_optimization": int(n_optimization),
               "n_assessment": int(n_assessment), "seed": int(seed), "version": ORACLE_VERSION}
    return "oracle-" + hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20]


def make_oracle_sets(law: LogAR1, n_optimization: int, n_assessment: int, seed: int, *,
                     station_name: str = "") -> tuple[ScenarioSet, ScenarioSet]:
    """The (optimization, assessment) sets drawn from ``law``, from two independent children of one ``SeedSequence``.

    They are sealed as generated sets are (the laws refuse to fit on the assessment set).
    """
    root = np.random.SeedSequence(int(seed))
    children = root.spawn(2)
    gen = law_parameters(law)
    key = oracle_key(law, n_optimization, n_assessment, seed)
    out = []
    for role, n, child in zip(ROLES, (n_optimization, n_assessment), children):
        w = draw_from_law(law, n, np.random.default_rng(child))
        out.append(ScenarioSet(w, role, int(root.entropy), tuple(child.spawn_key), gen, station_name, key))
    return out[0], out[1]


def profile_on_law(law: LogAR1, profile, root) -> Any:
    """``profile`` whose two sets are drawn from ``law`` (its counts and seed) and kept in ``root``/<their key>.

    The sets are written where :func:`ems_core.profiles.with_imported_sets` reads them, and
    drawn again only when the files there are not those of this law, counts and seed.
    """
    from pathlib import Path

    from ems_core.profiles import with_imported_sets
    from ems_core.scenarios import ScenarioFileError

    sizes = profile.scenarios
    key = oracle_key(law, sizes.n_optimization, sizes.n_assessment, sizes.seed)
    folder = Path(root) / key
    try:
        for role in ROLES:
            ScenarioSet.load(folder / f"{role}.npz", role=role, key=key)
    except ScenarioFileError:
        sets = make_oracle_sets(law, sizes.n_optimization, sizes.n_assessment, sizes.seed,
                                station_name=str(law.source.get("station", "")))
        for sset in sets:
            sset.save(folder / f"{sset.role}.npz")
    return with_imported_sets(profile, folder)


# -- the comparison: SDPA against SDPO on a set of scenarios -----------------------------

#: Root seed of the oracle sets, distinct from the profiles' scenario seed (ems_core.profiles).
ORACLE_SEED = 20_180_602
#: Two-sided level of the paired Student interval.
CI_LEVEL = 0.95


@dataclass(frozen=True)
class PairedDifference:
    """A paired comparison of two strategies on the same scenarios, ``a − b`` per scenario."""

    n: int
    mean_a: float
    mean_b: float
    mean_diff: float  # mean of a − b
    ci_low: float  # Student interval of the mean difference at CI_LEVEL
    ci_high: float
    a_wins: int  # scenarios where a < b (lower cost is better)
    b_wins: int
    ties: int

    @property
    def excludes_zero(self) -> bool:
        """True when the interval of the mean difference excludes zero."""
        return self.ci_high < 0 or self.ci_low > 0


def paired_difference(a, b, level: float = CI_LEVEL) -> PairedDifference:
    """The mean of ``a − b`` with its paired Student interval, and the win counts (lower wins).

    ``a`` and ``b`` are (n,) with n ≥ 2; ``level`` is the interval's two-sided level.
    """
    from scipy import stats

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or a.size < 2:
        raise ValueError(f"two 1-D arrays of the same length ≥ 2 expected, got shapes {a.shape} and {b.shape}")
    if not (0 < level < 1):
        raise ValueError(f"level must lie in (0, 1), got {level}")
    d = a - b
    half = float(stats.t.ppf(0.5 + level / 2, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size))
    m = float(d.mean())
    return PairedDifference(int(d.size), float(a.mean()), float(b.mean()), m, m - half, m + half,
                            int((d < 0).sum()), int((d > 0).sum()), int((d == 0).sum()))


def play(station, policy, sset: ScenarioSet, n: int | None = None) -> dict[str, np.ndarray]:
    """Run ``policy`` in closed loop on the first ``n`` scenarios of ``sset``.

    Returns
    -------
    dict of str to ndarray
        Per scenario: ``objective_eur`` (the daily criterion), ``cost_eur``,
        ``wasted_braking_kwh`` and ``battery_shift_eur`` (:func:`ems_core.assess.savings_split`).
    """
    from ems_core.assess import savings_split
    from ems_core.policies import run_day

    n = sset.n if n is None else min(int(n), sset.n)
    out = {k: np.empty(n) for k in ("objective_eur", "cost_eur", "wasted_braking_kwh", "battery_shift_eur")}
    for i in range(n):
        tr = run_day(station, policy, sset.braking_kwh[i]).trajectory
        out["objective_eur"][i] = tr.objective
        out["cost_eur"][i] = tr.cost_eur
        out["wasted_braking_kwh"][i] = tr.wasted_braking_kwh.sum()
        out["battery_shift_eur"][i] = savings_split(station, tr)["saving_battery_shift_eur"]
    return out


def compare_sdpa_sdpo(station, profile, opt_set: ScenarioSet, assessment_set: ScenarioSet,
                      n: int | None = None, *, cache: bool = True) -> dict[str, Any]:
    """SDPO and SDPA built on ``opt_set`` (the profile's grids), played on ``assessment_set``.

    Parameters
    ----------
    n : int, optional
        Scenarios played; default all.
    cache : bool
        Use the value-function cache.

    Returns
    -------
    dict
        The paired differences SDPA − SDPO of the criterion (negative: SDPA better), of the
        wasted braking and of the battery-shift saving, and SDPA's forecast V_0 minus the
        realized criterion (near zero when its law is the scenarios').
    """
    from ems_core.laws import fit_for_optimizers
    from ems_core.sdp import build_sdpa_policy, build_sdpo_policy

    if assessment_set.role != "assessment":
        raise ValueError(f"play the policies on an assessment set, got the {assessment_set.role!r} set")
    law = fit_for_optimizers(opt_set)
    sdpo = build_sdpo_policy(station, profile, opt_set, cache=cache)
    sdpa = build_sdpa_policy(station, profile, opt_set, cache=cache)
    ro, ra = play(station, sdpo, assessment_set, n), play(station, sdpa, assessment_set, n)
    k = ro["objective_eur"].size
    v0 = sdpa_forecast_eur(station, sdpa, assessment_set.braking_kwh[:k, 0])
    return _comparison_row(law, sdpa, ro, ra, v0, assessment_set.braking_kwh[:k, 1:].sum(axis=1))


def sdpa_forecast_eur(station, sdpa, w0_kwh: np.ndarray) -> np.ndarray:
    """SDPA's forecast of its own daily criterion, V_0(s_0, c_0, w_0), at each day's first braking ``w0_kwh``."""
    k = np.asarray(w0_kwh).size
    return sdpa.result.value_at(0, np.full(k, station.battery.initial_soc_kwh),
                                np.full(k, station.air.initial_pm10_ugm3), np.asarray(w0_kwh, dtype=float))


def _comparison_row(law: LogAR1, sdpa, ro: dict, ra: dict, v0: np.ndarray, daily: np.ndarray) -> dict[str, Any]:
    """The row of :func:`compare_sdpa_sdpo` from SDPO's and SDPA's plays (``ro``, ``ra``) and SDPA's V_0."""
    k = ro["objective_eur"].size
    diff = paired_difference(ra["objective_eur"], ro["objective_eur"])
    waste = paired_difference(ra["wasted_braking_kwh"], ro["wasted_braking_kwh"])
    shift = paired_difference(ra["battery_shift_eur"], ro["battery_shift_eur"])
    model = paired_difference(v0, ra["objective_eur"])
    return {
        "fitted_a": law.a,
        "n": k,
        "daily_braking_kwh": float(daily.mean()),
        "daily_braking_sd_kwh": float(daily.std(ddof=1)),
        "sdpo_objective_eur": diff.mean_b,
        "sdpa_objective_eur": diff.mean_a,
        "sdpa_minus_sdpo_eur": diff.mean_diff,
        "ci95_low_eur": diff.ci_low,
        "ci95_high_eur": diff.ci_high,
        "sdpa_wins": diff.a_wins,
        "sdpo_wins": diff.b_wins,
        "sdpa_minus_sdpo_wasted_kwh": waste.mean_diff,
        "sdpa_minus_sdpo_battery_shift_eur": shift.mean_diff,
        "sdpa_v0_minus_realized_eur": model.mean_diff,
        "sdpa_v0_minus_realized_ci95_eur": [model.ci_low, model.ci_high],
        "n_w": int(sdpa.result.grids.w_kwh.size),
        "grid": sdpa.result.grids.name,
    }


def generator_sets(station, profile, n_assessment: int) -> tuple[ScenarioSet, ScenarioSet]:
    """The station generator's sets with the profile's seed and optimization count, and ``n_assessment`` sealed ones.

    The optimization set is the profile's own: the two are drawn from independent streams.
    """
    import dataclasses

    from ems_core.scenarios import make_sets, sets_key

    sizes = dataclasses.replace(profile.scenarios, n_assessment=int(n_assessment))
    return make_sets(station, sizes, key=sets_key(station, sizes))


def fitted_oracle_sets(station, profile, n_assessment: int, *, seed: int = ORACLE_SEED,
                       fit_set: ScenarioSet | None = None) -> tuple[LogAR1, ScenarioSet, ScenarioSet]:
    """The optimizers' log-AR(1) fitted on ``fit_set``, and the oracle sets drawn from it: (law, optimization, assessment).

    ``fit_set`` defaults to the profile's own optimization set (:func:`generator_sets`); the
    oracle optimization set has the profile's size.
    """
    from ems_core.laws import fit_for_optimizers

    if fit_set is None:
        fit_set = generator_sets(station, profile, 1)[0]
    law = fit_for_optimizers(fit_set)
    opt, ass = make_oracle_sets(law, profile.scenarios.n_optimization, n_assessment, seed,
                                station_name=getattr(station, "name", ""))
    return law, opt, ass


def conditional_means(law: LogAR1, sets: dict[str, ScenarioSet], leads=(1, 5, 15),
                      levels=((0.0, 0.1), (0.45, 0.55), (0.9, 1.0))) -> list[dict[str, Any]]:
    """E[W_{t+k} | W_t in a band] (kWh) under ``law`` (closed form) and in each set (empirical), one row each.

    A band is a range of quantile levels of the positive values the law was fitted on; the
    law's column is averaged over the same cells as the first set.

    Parameters
    ----------
    leads : sequence of int
        k, in steps.
    levels : sequence of (float, float)
        The bands' quantile levels.
    """
    T = law.n_steps
    rows = []
    names = list(sets)
    for lo_q, hi_q in levels:
        lo, hi = np.quantile(law.positive_values, [lo_q, hi_q])
        for k in leads:
            row: dict[str, Any] = {"band_levels": f"{lo_q:g}–{hi_q:g}", "w_low_kwh": float(lo), "w_high_kwh": float(hi),
                                   "lead_steps": int(k)}
            for j, name in enumerate(names):
                W = sets[name].braking_kwh
                i, t = np.nonzero((W[:, : T + 1 - k] >= lo) & (W[:, : T + 1 - k] <= hi) & (W[:, : T + 1 - k] > 0))
                row[f"n_cells_{name}"] = int(i.size)
                row[f"empirical_{name}_kwh"] = float(W[i, t + k].mean()) if i.size else float("nan")
                if j == 0:
                    fc = [law.forecast(int(tt), float(W[ii, tt]), k)[-1] for ii, tt in zip(i, t)]
                    row["law_kwh"] = float(np.mean(fc)) if fc else float("nan")
            rows.append(row)
    return rows
