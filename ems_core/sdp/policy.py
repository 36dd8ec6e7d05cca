"""Online SDP policies on the :class:`ems_core.policies.Policy` interface (paper §IV-B).

At step t, in state (s_t, c_t) with last braking w_t, both policies solve by
exhaustive search (jitted, :func:`_kernels.online_decision`)::

    min_{u^b, m} Σ_k π_k [p_{t+1}(Δ(d_{t+1} + u^v_m + u^b) − a_k)^+ + λ c'] + V_{t+1}(s', c' [, a_k])

over the online power grid (``grids.ub_online_kw``) plus the two powers that
bring s' exactly onto an SoC bound, every candidate checked for SoC
feasibility exactly (s' in [s_min, s_max], not on a grid).

With switching costs or a minimum dwell (the station's operating costs), the
value functions carry the mode state k = m·d + r (:mod:`ems_core.sdp.solve`):
the policy reads the previous mode and how long it was held
(:meth:`ems_core.policies.Policy.observe_mode`), searches only the modes the
dwell allows, charges the switching cost to the other mode, and looks up
V_{t+1} at the mode state each choice leads to. The battery's wear cost is
charged on every candidate power.

* :class:`SdpoPolicy`: (a_k, π_k) = μ_on(w_t), the conditional law of
  W_{t+1} given W_t = w_t with all residual samples
  (``law.conditional(t+1, [w_t], None)``); V_{t+1}(s, c) from SDPO offline.
* :class:`SdpaPolicy`: the same conditional law (optionally quantised,
  ``n_atoms``); V_{t+1}(s, c, w) from SDPA offline, interpolated in w at
  every atom.

Fast path: calling ``law.conditional`` at every decision costs more than the
whole search (it builds the law from every residual sample, thousands on the
paper profile). A law that also offers the SDPA interface (``z_law(t, n_atoms)``,
``f_w``, and the coefficient ``a``, as :class:`ems_core.laws.LogAR1` does)
is therefore tabulated once at construction: per step, e^{Z⁺}, e^{Z⁰} and
their probabilities, so that online W_{t+1} = w^a e^{Z⁺} (w > 0) or e^{Z⁰}
(w = 0) is one multiplication per atom. The tabulation is checked against
``conditional`` at construction (means and expected shortfalls at a few w
and t, :data:`FAST_LAW_RTOL`); any other law goes through ``conditional``.
"""

from __future__ import annotations

import numpy as np

from ems_core.policies import DECISION_TIE_RTOL, Policy
from ems_core.sdp import _kernels
from ems_core.sdp.grids import StageData, as_stage_data
from ems_core.sdp.solve import SdpResult

#: relative agreement required between the tabulated f^w law and law.conditional
FAST_LAW_RTOL = 1e-9


def _merge_equal(values: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One atom per distinct value (probabilities summed): a coupled column repeats values."""
    order = np.argsort(values, kind="stable")
    v, p = values[order], probs[order]
    if v.size == 0:
        return v, p
    starts = np.concatenate([[0], np.flatnonzero(np.diff(v) != 0) + 1])
    return v[starts], np.add.reduceat(p, starts)


class _FwTables:
    """Per step t = 1..T: the law of e^{Z⁺} (used after w > 0) and of e^{Z⁰} (after w = 0), flat with offsets."""

    def __init__(self, law, T: int, n_atoms: int | None):
        self.a = float(law.a)
        cols = {0: ([], [], [0, 0]), 1: ([], [], [0, 0])}
        for t in range(1, T + 1):
            z, pr = law.z_law(t, n_atoms)
            z = np.asarray(z, dtype=float).reshape(-1, 2)
            pr = np.asarray(pr, dtype=float)
            for c, (vals, prs, off) in cols.items():
                with np.errstate(under="ignore"):
                    v, p = _merge_equal(np.exp(z[:, c]), pr)
                vals.append(v)
                prs.append(p)
                off.append(off[-1] + v.size)
        self.ez_plus, self.p_plus, self.off_plus = (np.concatenate(cols[0][0]), np.concatenate(cols[0][1]),
                                                    np.asarray(cols[0][2]))
        self.ez_zero, self.p_zero, self.off_zero = (np.concatenate(cols[1][0]), np.concatenate(cols[1][1]),
                                                    np.asarray(cols[1][2]))

    def law(self, t: int, w: float) -> tuple[np.ndarray, np.ndarray]:
        if w > 0:
            lo, hi = self.off_plus[t], self.off_plus[t + 1]
            return (w ** self.a) * self.ez_plus[lo:hi], self.p_plus[lo:hi]
        lo, hi = self.off_zero[t], self.off_zero[t + 1]
        return self.ez_zero[lo:hi], self.p_zero[lo:hi]


def _same_law(a1, p1, a2, p2, rtol: float) -> bool:
    m1, m2 = float(np.dot(p1, a1)), float(np.dot(p2, a2))
    if not np.isclose(p1.sum(), p2.sum(), rtol=rtol) or not np.isclose(m1, m2, rtol=rtol, atol=1e-12):
        return False
    for x in np.quantile(np.concatenate([a1, a2]), [0.25, 0.5, 0.9]):
        s1 = float(np.dot(p1, np.maximum(x - a1, 0)))
        s2 = float(np.dot(p2, np.maximum(x - a2, 0)))
        if not np.isclose(s1, s2, rtol=rtol, atol=1e-12):
            return False
    return True


def fw_tables(law, T: int, n_atoms: int | None) -> _FwTables | None:
    """The fast-path tables of a law with z_law/f_w/a, checked against conditional; None otherwise."""
    if not all(hasattr(law, k) for k in ("z_law", "f_w", "a", "conditional")):
        return None
    try:
        tab = _FwTables(law, T, n_atoms)
    except Exception:  # noqa: BLE001 - any failure: use conditional
        return None
    for t in sorted({1, T // 3, T // 2, (3 * T) // 4, T}):
        for w in (0.0, 0.3, 2.0, 7.0):
            cond = law.conditional(t, np.array([w]), n_atoms)
            a2, p2 = np.asarray(cond.atoms_kwh, float)[0], np.asarray(cond.probs, float)[0]
            a1, p1 = tab.law(t, w)
            if not _same_law(a1, p1, a2, p2, FAST_LAW_RTOL):
                return None
    return tab


class _SdpPolicy(Policy):
    def __init__(self, result: SdpResult, problem, law, *, n_atoms: int | None = None, name: str | None = None):
        super().__init__()
        if not hasattr(law, "conditional"):
            raise TypeError("the online law needs a conditional(t, w_prev, n_atoms) method (laws.LogAR1)")
        self.result = result
        self.data: StageData = as_stage_data(problem)
        if self.data.n_steps != result.n_steps:
            raise ValueError(f"value functions have T = {result.n_steps}, the station T = {self.data.n_steps}")
        self.law = law
        self.n_atoms = n_atoms
        if name:
            self.name = name
        self.offline_time_s = result.offline_time_s
        g = result.grids
        d = self.data
        self._ub = np.ascontiguousarray(g.ub_online_kw, dtype=float)
        steps = np.diff(self._ub)
        self._ub_step = float(steps[0]) if np.allclose(steps, steps[0], rtol=1e-12, atol=0) else 0.0
        self._wgrid = np.zeros(2) if g.w_kwh is None else np.ascontiguousarray(g.w_kwh, dtype=float)
        self._wlut = _kernels.w_lookup(self._wgrid) if g.w_kwh is not None else np.zeros(1, dtype=np.int64)
        self._fw = fw_tables(law, self.data.n_steps, n_atoms)
        self._soc = (float(g.soc_kwh[0]), float(g.soc_kwh[1] - g.soc_kwh[0]))
        self._pm10 = (float(g.pm10_ugm3[0]), float(g.pm10_ugm3[1] - g.pm10_ugm3[0]))
        self._consts = (d.dt_h, d.charge_efficiency, d.discharge_efficiency, d.soc_min_kwh, d.soc_max_kwh,
                        d.power_min_kw, d.power_max_kw, d.pm10_price)
        self._out = np.empty(3)
        self._w1 = np.empty(1)
        self._wear_dt = d.wear_cost_eur_per_kwh * d.dt_h
        self._cost2 = np.zeros(2)  # per mode: the switching cost of choosing it now
        self._ok2 = np.ones(2, dtype=np.bool_)  # per mode: allowed by the minimum dwell now
        self._modes = d.n_mode_states > 0
        if self._modes != (result.values.ndim == 5):
            raise ValueError("the value functions and the station disagree on the mode in the state "
                             f"(values {result.values.shape}, station {'with' if self._modes else 'without'} switching costs)")
        self.last_value = np.nan  # the minimised expected cost-to-go of the last decision

    def _next_values(self, t: int):
        """(V_{t+1} after mode 0, after mode 1): with the mode in the state, set the costs and allowed modes too."""
        V = self.result.values[t + 1]
        if not self._modes:
            return V, V
        d, cost, ok = self.data.min_dwell_steps, self._cost2, self._ok2
        p, held = self.prev_mode, self.steps_in_mode
        cost[:] = 0.0
        ok[:] = True
        if p is None:  # step 0: no switch to pay, and the first mode counts as already held
            return V[0], V[d]
        r = max(0, d - held)  # steps the previous mode is still imposed, this one included
        if r > 0:
            ok[1 - p] = False
            keep = V[p * d + r - 1]
            return (keep, keep)
        cost[1 - p] = self.data.switch_cost_eur
        keep, switch = V[p * d], V[(1 - p) * d + d - 1]
        return (keep, switch) if p == 0 else (switch, keep)

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        d = self.data
        if self._fw is not None:
            atoms, probs = self._fw.law(t + 1, float(last_braking_kwh))
        else:
            self._w1[0] = last_braking_kwh
            cond = self.law.conditional(t + 1, self._w1, self.n_atoms)
            atoms = np.asarray(cond.atoms_kwh, dtype=float)[0]
            probs = np.asarray(cond.probs, dtype=float)[0]
        v0, v1 = self._next_values(t)
        _kernels.online_decision(
            float(soc_kwh), float(pm10_ugm3), self._ub, self._ub_step, atoms, probs, v0, v1, self._cost2, self._ok2,
            self._wgrid, self._wlut,
            self._soc[0], self._soc[1], self._pm10[0], self._pm10[1], d.pm10_a[t], d.pm10_b[t],
            d.price_eur_per_kwh[t], d.load_kwh[t], *self._consts, self._wear_dt, DECISION_TIE_RTOL, self._out,
        )
        self.last_value = self._out[2]
        return float(self._out[0]), int(self._out[1])

    @property
    def uses_fw_tables(self) -> bool:
        """True when decisions use the tabulated f^w law instead of calling law.conditional."""
        return self._fw is not None


class SdpoPolicy(_SdpPolicy):
    """SDPO online: V_{t+1}(s, c) of the offline solve, μ_on(w_t) with all residual samples."""

    name = "SDPO"

    def __init__(self, result: SdpResult, problem, law_on, *, n_atoms: int | None = None, name: str | None = None):
        if result.kind != "sdpo":
            raise ValueError("SdpoPolicy needs an SDPO result")
        super().__init__(result, problem, law_on, n_atoms=n_atoms, name=name)


class SdpaPolicy(_SdpPolicy):
    """SDPA online: V_{t+1}(s, c, w) of the offline solve at the atoms of W_{t+1} | w_t."""

    name = "SDPA"

    def __init__(self, result: SdpResult, problem, law, *, n_atoms: int | None = None, name: str | None = None):
        if result.kind != "sdpa":
            raise ValueError("SdpaPolicy needs an SDPA result")
        super().__init__(result, problem, law, n_atoms=n_atoms, name=name)
