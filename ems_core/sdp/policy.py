"""Online SDP policies on the :class:`ems_core.policies.Policy` interface (paper §IV-B).

At step t, in state (s_t, c_t) with last braking w_t, both policies solve by
exhaustive search (jitted, :func:`_kernels.online_decision`)::

    min_{u^b, m} Σ_k π_k [p_{t+1}(Δ(d_{t+1} + u^v_m + u^b) − a_k)^+ + λ c'] + V_{t+1}(s', c' [, a_k])

over the online power grid (``grids.ub_online_kw``) plus the two powers that
bring s' exactly onto an SoC bound, every candidate checked for SoC
feasibility exactly (s' in [s_min, s_max], not on a grid).

* :class:`SdpoPolicy`: (a_k, π_k) = μ_on(w_t), the conditional law of
  W_{t+1} given W_t = w_t with all residual samples
  (``law.conditional(t+1, [w_t], None)``); V_{t+1}(s, c) from SDPO offline.
* :class:`SdpaPolicy`: the same conditional law (optionally quantised,
  ``n_atoms``); V_{t+1}(s, c, w) from SDPA offline, interpolated in w at
  every atom.
"""

from __future__ import annotations

import numpy as np

from ems_core.policies import Policy
from ems_core.sdp import _kernels
from ems_core.sdp.grids import StageData, as_stage_data
from ems_core.sdp.solve import SdpResult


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
        self._wgrid = np.zeros(1) if g.w_kwh is None else np.ascontiguousarray(g.w_kwh, dtype=float)
        self._soc = (float(g.soc_kwh[0]), float(g.soc_kwh[1] - g.soc_kwh[0]))
        self._pm10 = (float(g.pm10_ugm3[0]), float(g.pm10_ugm3[1] - g.pm10_ugm3[0]))
        self._consts = (d.dt_h, d.charge_efficiency, d.discharge_efficiency, d.soc_min_kwh, d.soc_max_kwh,
                        d.power_min_kw, d.power_max_kw, d.pm10_price)
        self._out = np.empty(3)
        self._w1 = np.empty(1)
        self.last_value = np.nan  # the minimised expected cost-to-go of the last decision

    def decide(self, t, soc_kwh, pm10_ugm3, last_braking_kwh):
        d = self.data
        self._w1[0] = last_braking_kwh
        cond = self.law.conditional(t + 1, self._w1, self.n_atoms)
        atoms = np.asarray(cond.atoms_kwh, dtype=float)[0]
        probs = np.asarray(cond.probs, dtype=float)[0]
        _kernels.online_decision(
            float(soc_kwh), float(pm10_ugm3), self._ub, atoms, probs, self.result.values[t + 1], self._wgrid,
            self._soc[0], self._soc[1], self._pm10[0], self._pm10[1], d.pm10_a[t], d.pm10_b[t],
            d.price_eur_per_kwh[t], d.load_kwh[t], *self._consts, self._out,
        )
        self.last_value = self._out[2]
        return float(self._out[0]), int(self._out[1])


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
