"""The two scales of every run: ``quick`` (tests, CI) and ``paper`` (``figures/``).

A profile fixes scenario counts, grids and solver settings; every generated file records
it (:meth:`Profile.describe`). docs/assessment.md, "Profiles".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: the MPC's horizon solvers (``mpc.solver``): ``enum-dp``, the exact solver without a MILP solver
#: (:mod:`ems_core.mpc.enumdp`), and the paper's MILP in PuLP with HiGHS (``pulp-highs``) or CBC
#: (``cbc``). :func:`ems_core.mpc.controller.make_solver` dispatches on it and ``--set`` checks it.
MPC_SOLVERS = ("enum-dp", "pulp-highs", "cbc")
#: the solver of both profiles and of a bare :class:`ems_core.mpc.MpcPolicy`: what the assessment runs
DEFAULT_MPC_SOLVER = "enum-dp"


@dataclass(frozen=True)
class ScenarioSizes:
    """The scenario counts, the atoms of the k-means law, the seed, and the imported sets if any."""
    n_optimization: int  # scenarios the optimizers may see (paper: 5,000)
    n_assessment: int  # sealed scenarios for the out-of-sample assessment (paper: 10,000)
    n_atoms: int  # K, k-means atoms per step of μ_of
    seed: int = 20_180_601  # root of SeedSequence.spawn for both sets
    #: a folder written by ``scenarios import`` (optimization.npz, assessment.npz) whose sets replace the
    #: generated ones; "" for the generator. Set it with :func:`with_imported_sets`, which also records
    #: the sets' checksum, so that every cache keyed on this section is keyed on their contents.
    imported_dir: str = ""
    imported_sha256: str = ""


@dataclass(frozen=True)
class SdpGrid:
    """The SDP's grids: SoC, PM10, last braking, and the battery powers offline and online."""
    n_soc: int  # SoC grid points within [soc_min, soc_max]
    n_pm10: int  # PM10 grid points
    n_w: int  # grid of the last braking value w (SDPA)
    n_ub: int  # battery power grid, offline
    n_ub_online: int  # battery power grid, online (may be finer)


@dataclass(frozen=True)
class MpcSettings:
    """The MPC's horizon, re-planning period, solver, limits and ventilation blocks."""
    horizon_steps: int  # h: MILP horizon (steps of Δ)
    replan_steps: int  # N_mpc: re-solve every N_mpc steps
    solver: str = DEFAULT_MPC_SOLVER  # one of MPC_SOLVERS
    time_limit_s: float = 5.0  # per MILP solve; past it the controller falls back (enum-dp needs none)
    mip_gap: float = 1e-3  # relative optimality gap a MILP solve accepts (enum-dp reaches 0)
    ventilation_block_steps: int = 10  # ventilation held over blocks of this many steps


@dataclass(frozen=True)
class AssessSettings:
    """How the assessment cuts the scenarios into cached chunks."""
    chunk_size: int  # scenarios per cached chunk (chunk boundaries are multiples of it)


@dataclass(frozen=True)
class Profile:
    """A scale of the whole pipeline: its scenario counts, SDP grids, MPC settings and assessment chunks."""
    name: str
    scenarios: ScenarioSizes
    sdp: SdpGrid
    mpc: MpcSettings
    assess: AssessSettings
    notes: str = field(default="", compare=False)

    def describe(self) -> dict:
        """What every generated file records about the run that made it."""
        return asdict(self)


QUICK = Profile(
    name="quick",
    scenarios=ScenarioSizes(n_optimization=500, n_assessment=100, n_atoms=8),
    sdp=SdpGrid(n_soc=21, n_pm10=21, n_w=8, n_ub=11, n_ub_online=21),
    mpc=MpcSettings(horizon_steps=30, replan_steps=5),
    assess=AssessSettings(chunk_size=25),
    notes="small counts and coarse grids: for tests and CI, never for conclusions",
)

PAPER = Profile(
    name="paper",
    scenarios=ScenarioSizes(n_optimization=5_000, n_assessment=10_000, n_atoms=20),
    sdp=SdpGrid(n_soc=101, n_pm10=81, n_w=30, n_ub=41, n_ub_online=81),
    mpc=MpcSettings(horizon_steps=30, replan_steps=5),  # h = 30: bench_mpc.py measures what a longer one buys
    assess=AssessSettings(chunk_size=250),
    notes="the paper's counts (5,000 / 10,000) and the SDP design's grids",
)

PROFILES = {p.name: p for p in (QUICK, PAPER)}


def get_profile(name: str) -> Profile:
    """The profile of a name, ``"quick"`` or ``"paper"``.

    Raises
    ------
    ValueError
        An unknown name.
    """
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}: expected one of {sorted(PROFILES)}") from None


def with_imported_sets(profile: Profile, folder: str | Path) -> Profile:
    """The profile whose two scenario sets are those that ``scenarios import`` wrote into ``folder``.

    The counts become the imported ones; the section records the folder and both sets' checksums.

    Raises
    ------
    ValueError
        Not a folder, unreadable sets, or sets that are not the two sides of one split.
    """
    from ems_core.scenarios import ROLES, ScenarioFileError, ScenarioSet, check_one_split

    folder = Path(folder).resolve()
    if not folder.is_dir():
        raise ValueError(f"imported scenarios: {folder} is not a folder (write one with `python -m ems_core scenarios import`)")
    try:
        sets = {r: ScenarioSet.load(folder / f"{r}.npz", role=r) for r in ROLES}
        check_one_split(sets["optimization"], sets["assessment"], folder)
    except ScenarioFileError as e:
        raise ValueError(f"imported scenarios: {e}") from None
    sha = "-".join(sets[r].sha256 for r in ROLES)
    sizes = dataclasses.replace(profile.scenarios, n_optimization=sets["optimization"].n,
                                n_assessment=sets["assessment"].n, imported_dir=str(folder), imported_sha256=sha)
    return dataclasses.replace(profile, scenarios=sizes)


def _whole(low: int):
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= low, f"a whole number ≥ {low}"


#: what each setting may be: (test, what is allowed), the test on the value alone; the settings that
#: bound one another (n_atoms ≤ n_optimization, replan_steps ≤ horizon_steps) are in :func:`profile_problems`
RULES: dict[str, tuple] = {
    "scenarios.n_optimization": _whole(1),
    "scenarios.n_assessment": _whole(1),
    "scenarios.n_atoms": _whole(1),
    "scenarios.seed": _whole(0),  # numpy's SeedSequence takes non-negative integers
    "sdp.n_soc": _whole(2),  # a grid of at least 2 points, its ends the SoC window's
    "sdp.n_pm10": _whole(2),
    "sdp.n_w": _whole(2),  # 0 and at least one quantile of the positive braking values
    "sdp.n_ub": _whole(2),
    "sdp.n_ub_online": _whole(2),
    "mpc.horizon_steps": _whole(1),
    "mpc.replan_steps": _whole(1),
    "mpc.solver": (lambda v: v in MPC_SOLVERS, "one of " + ", ".join(MPC_SOLVERS)),
    "mpc.time_limit_s": (lambda v: isinstance(v, (int, float)) and math.isfinite(v) and v > 0, "a finite number > 0 (seconds)"),
    "mpc.mip_gap": (lambda v: isinstance(v, (int, float)) and 0 <= v < 1, "a number in [0, 1)"),
    "mpc.ventilation_block_steps": _whole(1),
    "assess.chunk_size": _whole(1),
}
#: settings that ``--set`` cannot change: with_imported_sets sets them, with the sets' checksums
NOT_SET_HERE = {"scenarios.imported_dir": "--scenarios DIR", "scenarios.imported_sha256": "--scenarios DIR"}


def profile_problems(profile: Profile) -> list[str]:
    """Every setting of ``profile`` outside what it may be (:data:`RULES`, and the settings that bound one another).

    Returns
    -------
    list of str
        One sentence per setting, naming its value and what is allowed; empty for a valid profile.
    """
    out = []
    for name, (ok, allowed) in RULES.items():
        section, fname = name.split(".")
        value = getattr(getattr(profile, section), fname)
        if not ok(value):
            out.append(f"{name} must be {allowed}, got {value!r}")
    sc, mpc = profile.scenarios, profile.mpc
    if not out and sc.n_atoms > sc.n_optimization:
        out.append(f"scenarios.n_atoms = {sc.n_atoms} must be ≤ scenarios.n_optimization = {sc.n_optimization} "
                   "(each of the K atoms of a step is the mean of a non-empty cluster of its values)")
    if not out and mpc.replan_steps > mpc.horizon_steps:
        out.append(f"mpc.replan_steps = {mpc.replan_steps} must be ≤ mpc.horizon_steps = {mpc.horizon_steps} "
                   "(a plan is followed for at most its horizon)")
    return out


def validate_profile(profile: Profile) -> Profile:
    """The profile itself if every setting is allowed.

    Raises
    ------
    ValueError
        One line naming every setting that is not.
    """
    problems = profile_problems(profile)
    if problems:
        raise ValueError(f"profile {profile.name!r}: " + "; ".join(problems))
    return profile


def with_overrides(profile: Profile, overrides: list[str] | tuple[str, ...] = ()) -> Profile:
    """The profile with settings changed by ``"section.field=value"`` strings (the command line's ``--set``).

    Raises
    ------
    ValueError
        An unknown section or field, a value of the wrong kind, or one outside what the setting allows.
    """
    given = {}
    for item in overrides:
        name, sep, text = item.partition("=")
        section, dot, fname = name.strip().partition(".")
        sections = {f.name: f for f in dataclasses.fields(Profile) if f.name not in ("name", "notes")}
        if not sep or not dot or section not in sections:
            raise ValueError(f"--set expects SECTION.FIELD=VALUE with SECTION in {sorted(sections)}, got {item!r}")
        current = getattr(profile, section)
        fields = {f.name: f for f in dataclasses.fields(current)}
        if fname not in fields:
            raise ValueError(f"{section} has no setting {fname!r}; it has {sorted(fields)}")
        if f"{section}.{fname}" in NOT_SET_HERE:
            raise ValueError(f"{section}.{fname} is set by {NOT_SET_HERE[f'{section}.{fname}']} "
                             "(with the sets' checksums), not by --set")
        old = getattr(current, fname)
        try:
            value = type(old)(text.strip()) if old is not None else float(text)
        except ValueError:
            raise ValueError(f"{section}.{fname} expects a {type(old).__name__}, got {text.strip()!r}") from None
        profile = dataclasses.replace(profile, **{section: dataclasses.replace(current, **{fname: value})})
        given[f"{section}.{fname}"] = text.strip()
    problems = profile_problems(profile)
    if problems:
        named = ", ".join(f"{k}={v}" for k, v in given.items())
        raise ValueError(f"--set {named}: " + "; ".join(problems))
    return profile
