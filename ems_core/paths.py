"""Where things live, derived from the package's own location, never from the working directory.

docs/architecture.md, "Where files go".
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
PROJECT_DIR = PACKAGE_DIR.parent
DATA_DIR = PACKAGE_DIR / "data"
NOTEBOOKS_DIR = PROJECT_DIR / "notebooks"
#: caches, quick-profile figures and executed notebooks: ``build/``, unless ``EMS_SUBWAY_BUILD_DIR``
#: moves them (the tests point it at a temporary folder, and worker processes inherit it)
#:
#: :meta hide-value:
BUILD_DIR = Path(os.environ.get("EMS_SUBWAY_BUILD_DIR") or PROJECT_DIR / "build").resolve()
PAPER_FIGURES_DIR = PROJECT_DIR / "figures"
DEFAULT_STATION_TOML = DATA_DIR / "default_station.toml"


def _checked(profile: str) -> str:
    if profile not in ("quick", "paper"):
        raise ValueError(f"unknown profile {profile!r}: expected 'quick' or 'paper'")
    return profile


def run_dir(profile: str, run_tag: str | None) -> Path:
    """The base folder ``build/<profile>/runs/<run_tag>/`` of the outputs of a station other than the shipped one.

    Parameters
    ----------
    profile : {"quick", "paper"}
    run_tag : str
        :attr:`ems_core.station.Station.run_tag`.
    """
    if not run_tag or "/" in run_tag or run_tag.startswith("."):
        raise ValueError(f"run_dir: expected a station's run tag such as 'small-1a2b3c4d', got {run_tag!r}")
    return BUILD_DIR / _checked(profile) / "runs" / run_tag


def figures_dir(profile: str, run_tag: str | None = None) -> Path:
    """The output folder of one profile's tables and figures, created on demand.

    Parameters
    ----------
    profile : {"quick", "paper"}
    run_tag : str, optional
        None for the shipped station: ``figures/`` (paper) or ``build/quick/figures/``; else
        ``build/<profile>/runs/<run_tag>/figures/``.
    """
    if run_tag is not None:
        d = run_dir(profile, run_tag) / "figures"
    else:
        d = PAPER_FIGURES_DIR if _checked(profile) == "paper" else BUILD_DIR / profile / "figures"
    d.mkdir(parents=True, exist_ok=True)
    return d


def cache_dir(profile: str, kind: str = "") -> Path:
    """The cache folder of one profile and kind (value functions, assessments), created on demand.

    ``profile`` is ``"quick"`` or ``"paper"``.
    """
    d = BUILD_DIR / "cache" / _checked(profile) / kind
    d.mkdir(parents=True, exist_ok=True)
    return d


def executed_notebooks_dir(profile: str, run_tag: str | None = None) -> Path:
    """The folder of the executed copies of the notebooks of a profile and run tag, kept out of git."""
    d = (run_dir(profile, run_tag) if run_tag is not None else BUILD_DIR / _checked(profile)) / "notebooks"
    d.mkdir(parents=True, exist_ok=True)
    return d


def marked_pages() -> list[Path]:
    """``README.md`` and ``docs/*.md``: the pages whose ``<!-- BEGIN name -->`` sections a paper run fills from figures/."""
    return [PROJECT_DIR / "README.md", *sorted((PROJECT_DIR / "docs").glob("*.md"))]


def relative_to_project(path: str | Path) -> str:
    """``path`` relative to the project when it lies inside it (what generated files record), else as given."""
    try:
        return str(Path(path).resolve().relative_to(PROJECT_DIR))
    except ValueError:
        return str(path)


@contextmanager
def temporary_build_dir(path: str | Path):
    """Within the block, every cache and output of this process and its workers goes under ``path`` (yielded)."""
    global BUILD_DIR
    old_dir, old_env = BUILD_DIR, os.environ.get("EMS_SUBWAY_BUILD_DIR")
    BUILD_DIR = Path(path).resolve()
    os.environ["EMS_SUBWAY_BUILD_DIR"] = str(BUILD_DIR)
    try:
        yield BUILD_DIR
    finally:
        BUILD_DIR = old_dir
        if old_env is None:
            os.environ.pop("EMS_SUBWAY_BUILD_DIR", None)
        else:
            os.environ["EMS_SUBWAY_BUILD_DIR"] = old_env
