"""The two scales of every run: ``quick`` (tests, CI) and ``paper`` (figures/).

A profile fixes scenario counts, grids and solver settings. The paper profile
is what ``figures/`` and the README's numbers come from; the quick profile
keeps ``make test`` inside minutes and writes to ``build/quick/`` only.
Every generated file records the profile that made it (``Profile.describe``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class ScenarioSizes:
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
    n_soc: int  # SoC grid points within [soc_min, soc_max]
    n_pm10: int  # PM10 grid points
    n_w: int  # grid of the last braking value w (SDPA)
    n_ub: int  # battery power grid, offline
    n_ub_online: int  # battery power grid, online (may be finer)


@dataclass(frozen=True)
class MpcSettings:
    horizon_steps: int  # h: MILP horizon (steps of Δ)
    replan_steps: int  # N_mpc: re-solve every N_mpc steps
    # "enum-dp" (every ventilation schedule of the blocks, the battery by exact DP, no MILP
    # solver: gap 0, cannot time out; the fastest, figures/mpc_benchmark.md), "highs-enum" (the
    # same schedules, one LP each), "highs" (the MILP built once in highspy), "pulp-highs"
    # (PuLP's HiGHS interface) or "cbc" (PuLP's bundled CBC, the reference formulation)
    solver: str = "enum-dp"
    time_limit_s: float = 5.0  # per solve; past it the controller falls back
    mip_gap: float = 1e-3  # relative optimality gap accepted
    ventilation_block_steps: int = 10  # ventilation held over blocks of this many steps


@dataclass(frozen=True)
class AssessSettings:
    chunk_size: int  # scenarios per cached chunk (chunk boundaries are multiples of it)


@dataclass(frozen=True)
class Profile:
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
    mpc=MpcSettings(horizon_steps=30, replan_steps=5, solver="enum-dp"),
    assess=AssessSettings(chunk_size=25),
    notes="small counts and coarse grids: for tests and CI, never for conclusions",
)

PAPER = Profile(
    name="paper",
    scenarios=ScenarioSizes(n_optimization=5_000, n_assessment=10_000, n_atoms=20),
    sdp=SdpGrid(n_soc=101, n_pm10=81, n_w=30, n_ub=41, n_ub_online=81),
    mpc=MpcSettings(horizon_steps=30, replan_steps=5, solver="enum-dp"),  # h = 30: bench_mpc.py measures what a longer one buys
    assess=AssessSettings(chunk_size=250),
    notes="the paper's counts (5,000 / 10,000) and the SDP design's grids",
)

PROFILES = {p.name: p for p in (QUICK, PAPER)}


def get_profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}: expected one of {sorted(PROFILES)}") from None


def with_imported_sets(profile: Profile, folder: str | Path) -> Profile:
    """``profile`` whose two scenario sets are the ones ``scenarios import`` wrote into ``folder``.

    The counts become the imported ones and the section records the folder and the
    checksums of both sets; :func:`ems_core.scenarios.load_or_make_sets` then reads them
    (and refuses them if they changed since). Two sets that are not the two sides of one split
    (:func:`ems_core.scenarios.check_one_split`) are refused. Raises ``ValueError`` naming what is wrong.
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


def with_overrides(profile: Profile, overrides: list[str] | tuple[str, ...] = ()) -> Profile:
    """``profile`` with settings changed by ``"section.field=value"`` strings (the CLI's ``--set``).

    Values are converted to the field's type; an unknown section or field, or a
    value of the wrong kind, is a ``ValueError`` that names it.
    """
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
        old = getattr(current, fname)
        try:
            value = type(old)(text.strip()) if old is not None else float(text)
        except ValueError:
            raise ValueError(f"{section}.{fname} expects a {type(old).__name__}, got {text.strip()!r}") from None
        profile = dataclasses.replace(profile, **{section: dataclasses.replace(current, **{fname: value})})
    return profile
