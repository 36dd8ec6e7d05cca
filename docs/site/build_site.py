"""Build the documentation site into ``build/docs/`` (what ``make docs`` runs).

The site is made of this folder's pages, every ``docs/*.md`` and the quick profile's
executed notebooks (``build/quick/notebooks/``, written by ``make test`` or
``make reproduce``), shown with the outputs they were executed with. The sources are
staged under ``build/docs-src/`` (so that Sphinx's generated API stubs never land in
the repository), then Sphinx builds them with warnings as errors.

Exit status: 0 when the site is built, 1 when Sphinx warned or failed, a page shows a
Markdown table as raw text (:func:`raw_pipe_tables`) or holds the absolute path of the
project or of its build folder (:func:`absolute_paths`), 2 when the
executed notebooks are missing, failed, unfinished (an interrupted run leaves a copy
with no end time and cells never executed) or older than their source.
"""

from __future__ import annotations

import argparse
import json
import pkgutil
import re
import shutil
import sys
from pathlib import Path

import ems_core
from ems_core import paths
from ems_core.cli import notebooks_in_order

SITE_DIR = Path(__file__).resolve().parent
DOCS_DIR = SITE_DIR.parent
NEEDS_A_RUN = "run `make test` or `make reproduce` (the quick profile) first"
#: the notebook's default parameters and the cell papermill injected with the run's values;
#: the site hides both (the executed copies under build/quick/notebooks/ keep them)
PARAMETER_TAGS = {"parameters", "injected-parameters"}


def public_modules() -> list[str]:
    """Every module of ``ems_core`` whose dotted name has no part starting with ``_``.

    This leaves out ``ems_core.__main__`` (importing it runs the command line) and the
    private kernels; subpackages are walked (imported) to find their modules.
    """
    names = [ems_core.__name__]
    for info in pkgutil.walk_packages(ems_core.__path__, prefix=f"{ems_core.__name__}."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def unfinished(nb: dict) -> str:
    """Why papermill did not finish this executed notebook ("" if it did).

    An interrupted ``reproduce`` leaves the copy papermill writes as it goes: no ``end_time``
    in its metadata, and code cells never executed (no ``execution_count``, a papermill status
    "pending" or "running"). Blank code cells are never executed by anyone and do not count.
    """
    meta = nb.get("metadata", {}).get("papermill", {})
    code = [c for c in nb.get("cells", []) if c.get("cell_type") == "code" and "".join(c.get("source", "")).strip()]
    executed = [c for c in code if c.get("execution_count") is not None
                and c.get("metadata", {}).get("papermill", {}).get("status", "completed") == "completed"]
    why = [] if meta.get("end_time") else ["no end time"]
    if len(executed) < len(code):
        why.append(f"{len(executed)} of {len(code)} code cells executed")
    return ", ".join(why)


def check_executed_notebooks(executed_dir: Path) -> list[str]:
    """What is wrong with the executed copies of ``notebooks/NN_*.ipynb`` (empty if nothing)."""
    problems = []
    for source in notebooks_in_order():
        copy = executed_dir / source.name
        if not copy.is_file():
            problems.append(f"{source.name}: no executed copy in {executed_dir}")
            continue
        try:
            nb = json.loads(copy.read_text(encoding="utf-8"))
        except ValueError as e:  # cut short, not UTF-8
            problems.append(f"{source.name}: {copy} is not a notebook ({type(e).__name__}); rerun `make test` or `make reproduce`")
            continue
        meta = nb.get("metadata", {}).get("papermill", {}) if isinstance(nb, dict) else {}
        if not meta:
            problems.append(f"{source.name}: {copy} was not written by papermill")
        elif meta.get("exception"):
            problems.append(f"{source.name}: its last run failed (see {copy})")
        elif why := unfinished(nb):
            problems.append(f"{source.name}: papermill did not finish {copy} ({why}: an interrupted run?); "
                            "rerun `make test` or `make reproduce`")
        elif meta.get("parameters", {}).get("profile") != "quick":
            problems.append(f"{source.name}: {copy} ran profile {meta.get('parameters', {}).get('profile')!r}, not 'quick'")
        elif copy.stat().st_mtime < source.stat().st_mtime:
            problems.append(f"{source.name}: the executed copy is older than notebooks/{source.name}")
    return problems


def stage(src: Path, executed_dir: Path) -> None:
    """Lay out the site's sources under ``src``: pages, docs/*.md, notebooks, api.md."""
    if src.exists():
        shutil.rmtree(src)
    (src / "docs").mkdir(parents=True)
    (src / "notebooks").mkdir()
    for page in sorted(SITE_DIR.glob("*.md")):
        shutil.copy2(page, src / page.name)
    for doc in sorted(DOCS_DIR.glob("*.md")):
        shutil.copy2(doc, src / "docs" / doc.name)
    for source in notebooks_in_order():
        nb = json.loads((executed_dir / source.name).read_text(encoding="utf-8"))
        for cell in nb["cells"]:  # the page opens on its title, not on papermill's parameters
            tags = cell.setdefault("metadata", {}).setdefault("tags", [])
            if PARAMETER_TAGS & set(tags):
                tags.append("remove-cell")
        (src / "notebooks" / source.name).write_text(json.dumps(nb), encoding="utf-8")
    modules = "\n".join(f"   {name}" for name in public_modules())
    (src / "api.md").write_text(
        "# API reference\n\n"
        "One page per public module of `ems_core`, generated from its docstrings.\n\n"
        "```{eval-rst}\n"
        ".. autosummary::\n"
        "   :toctree: api\n\n"
        f"{modules}\n"
        "```\n",
        encoding="utf-8",
    )


#: a Markdown table's separator row (``|---|:--:|``, its dashes perhaps turned into em or en dashes by
#: the typographer) left as text in a paragraph: a table that did not render
_RAW_PIPE_TABLE = re.compile(r"<p>(?:(?!</p>).)*?\|\s*:?(?:-{3,}|[\u2014\u2013]+):?\s*\|", re.S)


def _lines_matching(site: Path, pattern: re.Pattern) -> list[str]:
    """``page:line`` (paths relative to ``site``) of every match of ``pattern`` in the built pages."""
    found = []
    for page in sorted(site.rglob("*.html")):
        text = page.read_text(encoding="utf-8")
        found += [f"{page.relative_to(site)}:{text.count(chr(10), 0, m.start()) + 1}" for m in pattern.finditer(text)]
    return found


def raw_pipe_tables(site: Path) -> list[str]:
    """Where (``page:line``) a built page shows a Markdown table as raw text instead of a table."""
    return _lines_matching(site, _RAW_PIPE_TABLE)


def absolute_paths(site: Path, roots: list[Path]) -> list[str]:
    """Where (``page:line``) a built page holds one of ``roots``, the build's absolute folders."""
    pattern = re.compile("|".join(re.escape(str(r)) for r in sorted(set(roots), key=lambda r: -len(str(r)))))
    return _lines_matching(site, pattern)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="HTML output folder (default: build/docs)")
    args = parser.parse_args(argv)

    executed_dir = paths.BUILD_DIR / "quick" / "notebooks"
    problems = check_executed_notebooks(executed_dir)
    if problems:
        print("make docs: the site is built from the quick profile's executed notebooks, and\n  "
              + "\n  ".join(problems) + f"\n{NEEDS_A_RUN}.", file=sys.stderr)
        return 2

    src = paths.BUILD_DIR / "docs-src"
    out = args.out or paths.BUILD_DIR / "docs"
    stage(src, executed_dir)
    if out.exists():
        shutil.rmtree(out)  # a fresh build, so that every warning is seen again

    from sphinx.cmd.build import build_main

    status = build_main(["-W", "--keep-going", "-E", "-q", "-b", "html", "-c", str(SITE_DIR),
                         "-d", str(src / ".doctrees"), str(src), str(out)])
    if status:
        return 1
    raw = raw_pipe_tables(out)
    if raw:
        print("make docs: these pages show a Markdown table as raw `| a | b |` text: " + ", ".join(raw), file=sys.stderr)
        return 1
    absolute = absolute_paths(out, [paths.PROJECT_DIR, paths.BUILD_DIR])
    if absolute:
        print(f"make docs: these pages show the absolute path of the build ({paths.PROJECT_DIR}) where a path "
              "relative to the project belongs: " + ", ".join(absolute), file=sys.stderr)
        return 1
    print(f"documentation site: {out / 'index.html'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
