"""Stochastic dynamic programming: SDPO and SDPA (paper §IV-B, §V-C).

:func:`build_sdpo_policy` and :func:`build_sdpa_policy` give a profile's policies, solved
offline through the cache; :func:`solve_sdpo` and :func:`solve_sdpa` run the backward
induction on given grids (:func:`make_grids`) and laws. The method as implemented:
docs/sdp.md.
"""

from ems_core.sdp.build import (
    build_sdpa_policy,
    build_sdpo_policy,
    fit_laws,
    sdpa_grids,
    solve_cached,
)
from ems_core.sdp.cache import CacheCorruptedError
from ems_core.sdp.grids import Grids, make_grids, profile_grids
from ems_core.sdp.policy import SdpaPolicy, SdpoPolicy
from ems_core.sdp.solve import SdpResult, policy_at, solve_sdpa, solve_sdpo

__all__ = [
    "CacheCorruptedError",
    "Grids",
    "SdpResult",
    "SdpaPolicy",
    "SdpoPolicy",
    "build_sdpa_policy",
    "build_sdpo_policy",
    "fit_laws",
    "make_grids",
    "policy_at",
    "profile_grids",
    "sdpa_grids",
    "solve_cached",
    "solve_sdpa",
    "solve_sdpo",
]
