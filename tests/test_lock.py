"""environment-lock.txt pins every dependency of pyproject.toml, at a version it accepts."""

import tomllib

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from ems_core import paths


def _lock() -> dict[str, str]:
    pins = {}
    for line in (paths.PROJECT_DIR / "environment-lock.txt").read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            assert version, f"lock line is not an exact pin: {line!r}"
            pins[canonicalize_name(name)] = version
    return pins


def test_every_dependency_is_pinned_at_an_accepted_version():
    project = tomllib.loads((paths.PROJECT_DIR / "pyproject.toml").read_text())["project"]
    reqs = [*project["dependencies"], *project["optional-dependencies"]["test"]]
    pins = _lock()
    problems = []
    for r in map(Requirement, reqs):
        v = pins.get(canonicalize_name(r.name))
        if v is None:
            problems.append(f"{r.name} is not in the lock")
        elif not r.specifier.contains(v, prereleases=True):
            problems.append(f"{r.name}=={v} does not satisfy {r.specifier}")
        for extra in r.extras:  # dask[distributed]
            if extra == "distributed" and "distributed" not in pins:
                problems.append("distributed (dask[distributed]) is not in the lock")
    assert problems == [], "regenerate with `make lock`: " + "; ".join(problems)
