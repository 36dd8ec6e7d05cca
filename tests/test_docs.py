"""The documentation site: refused without executed notebooks, built with warnings as errors.

The slow test builds the whole site (every ``docs/*.md``, the API pages from every
public module's docstrings) from stand-in "executed" notebooks: the notebooks of
``notebooks/`` with papermill's metadata and no outputs, since the site never
executes them. ``make test`` builds it again from the real executed notebooks.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

from ems_core import paths
from ems_core.cli import notebooks_in_order

BUILD_SITE = paths.PROJECT_DIR / "docs" / "site" / "build_site.py"


def _build_site_module():
    spec = importlib.util.spec_from_file_location("build_site", BUILD_SITE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: a notebook's Markdown table output (``IPython.display.Markdown`` of a generated .md)
MARKDOWN_TABLE_OUTPUT = "| strategy | money (€) |\n|---|---|\n| SDPO | -73.1 ± 4.54 |\n"


def _stand_in_executed(executed_dir, *, profile="quick", exception=False):
    """The notebooks as a finished papermill run leaves them (its metadata, every code cell executed), without outputs."""
    executed_dir.mkdir(parents=True, exist_ok=True)
    for source in notebooks_in_order():
        nb = json.loads(source.read_text(encoding="utf-8"))
        nb["metadata"]["papermill"] = {"parameters": {"profile": profile}, "exception": exception,
                                       "start_time": "2026-01-01T00:00:00", "end_time": "2026-01-01T00:01:00"}
        code = [c for c in nb["cells"] if c["cell_type"] == "code"]
        for i, cell in enumerate(code, 1):
            cell["execution_count"] = i
            cell["metadata"]["papermill"] = {"status": "completed", "exception": False}
        code[-1]["outputs"] = [{"output_type": "display_data", "metadata": {},  # a table as the notebooks show theirs
                                "data": {"text/markdown": MARKDOWN_TABLE_OUTPUT}}]
        (executed_dir / source.name).write_text(json.dumps(nb), encoding="utf-8")


def _run(build_dir, *args):
    env = {**os.environ, "EMS_SUBWAY_BUILD_DIR": str(build_dir)}
    return subprocess.run([sys.executable, str(BUILD_SITE), *args], env=env, capture_output=True, text=True)


def test_without_executed_notebooks_it_says_what_to_run(tmp_path):
    r = _run(tmp_path)
    assert r.returncode == 2
    assert "run `make test` or `make reproduce`" in r.stderr
    assert notebooks_in_order()[0].name in r.stderr
    assert not (tmp_path / "docs").exists()


@pytest.mark.parametrize("kind", ["failed", "paper", "stale"])
def test_failed_other_profile_or_stale_copies_are_refused(tmp_path, kind):
    executed = tmp_path / "quick" / "notebooks"
    _stand_in_executed(executed, profile="paper" if kind == "paper" else "quick", exception=kind == "failed")
    if kind == "stale":
        first = executed / notebooks_in_order()[0].name
        old = notebooks_in_order()[0].stat().st_mtime - 60
        os.utime(first, (old, old))
    problems = _build_site_module().check_executed_notebooks(executed)
    assert len(problems) == (1 if kind == "stale" else len(notebooks_in_order())), problems


def _interrupted(nb):
    """As the probe found page 03's copy: papermill's metadata without an end time, no cell executed."""
    nb["metadata"]["papermill"]["end_time"] = None
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            cell["execution_count"] = None
            cell["metadata"]["papermill"] = {"status": "pending", "exception": None}


def _last_cell_running(nb):
    nb["metadata"]["papermill"]["end_time"] = None
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    code[-1]["execution_count"] = None
    code[-1]["metadata"]["papermill"]["status"] = "running"


def _one_cell_not_executed(nb):
    next(c for c in nb["cells"] if c["cell_type"] == "code")["execution_count"] = None


def _no_end_time(nb):
    del nb["metadata"]["papermill"]["end_time"]


@pytest.mark.parametrize("doctor, says", [
    (_interrupted, "no end time, 0 of"),
    (_last_cell_running, "no end time, "),
    (_one_cell_not_executed, "code cells executed"),
    (_no_end_time, "(no end time:"),
    (lambda nb: nb["metadata"]["papermill"].update(exception=True), "its last run failed"),
])
def test_a_copy_papermill_did_not_finish_is_refused_naming_it(tmp_path, doctor, says):
    executed = tmp_path / "quick" / "notebooks"
    _stand_in_executed(executed)
    module = _build_site_module()
    assert module.check_executed_notebooks(executed) == []  # a finished run passes
    page = next(p for p in notebooks_in_order() if p.name.startswith("03"))
    copy = executed / page.name
    nb = json.loads(copy.read_text(encoding="utf-8"))
    doctor(nb)
    copy.write_text(json.dumps(nb), encoding="utf-8")
    (problem,) = module.check_executed_notebooks(executed)
    assert problem.startswith(page.name) and says in problem, problem
    if "last run failed" not in problem:
        assert "rerun `make test` or `make reproduce`" in problem and "\n" not in problem
    r = _run(tmp_path)  # and make docs stops there, before Sphinx
    assert r.returncode == 2 and problem in r.stderr and not (tmp_path / "docs").exists()


def test_api_lists_every_public_module_and_no_private_one():
    modules = _build_site_module().public_modules()
    assert "ems_core" in modules and "ems_core.assess" in modules and "ems_core.sdp.build" in modules
    assert "ems_core.__main__" not in modules  # importing it would run the command line
    assert not [m for m in modules if any(p.startswith("_") for p in m.split("."))]


@pytest.mark.slow
def test_site_builds_with_warnings_as_errors(tmp_path):
    _stand_in_executed(tmp_path / "quick" / "notebooks")
    r = _run(tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    site = tmp_path / "docs"
    for source in notebooks_in_order():
        page = (site / "notebooks" / source.with_suffix(".html").name).read_text(encoding="utf-8")
        assert 'papermill: "quick" or "paper"' not in page  # the parameters cell is hidden
        assert "<h1>" in page
    for doc in sorted((paths.PROJECT_DIR / "docs").glob("*.md")):
        assert (site / "docs" / doc.with_suffix(".html").name).is_file()
        assert "<td><p>-73.1 ± 4.54</p></td>" in page  # the Markdown output is a table, not text
    assert _build_site_module().raw_pipe_tables(site) == []
    assert _build_site_module().absolute_paths(site, [paths.PROJECT_DIR, tmp_path]) == []
    # autodoc documented a function from its docstring (an anchor per documented object)
    assert 'id="ems_core.policies.run_day"' in (site / "api" / "ems_core.policies.html").read_text()


def test_a_table_left_as_raw_text_is_found(tmp_path):
    site = tmp_path / "site"
    (site / "notebooks").mkdir(parents=True)
    (site / "notebooks" / "05.html").write_text("<p>| a | b |\n|---|---|\n| 1 | 2 |</p>")
    (site / "notebooks" / "06.html").write_text("<table><tr><td>1</td></tr></table><pre>|---|---|</pre>")
    (site / "notebooks" / "07.html").write_text("<p>| a | b |\n|\u2014|\u2014|\n| 1 | 2 |</p>")  # the typographer's dashes
    (site / "index.html").write_text("<p>a | b, and a rule ---</p>")
    assert _build_site_module().raw_pipe_tables(site) == ["notebooks/05.html:1", "notebooks/07.html:1"]


def test_the_build_folders_absolute_path_is_found_with_its_line(tmp_path):
    site = tmp_path / "site"
    (site / "notebooks").mkdir(parents=True)
    root = tmp_path / "project"
    (site / "notebooks" / "05.html").write_text(f"<p>a</p>\n<pre>wrote {root}/figures/x.md</pre>\n")
    (site / "index.html").write_text("<p>wrote figures/x.md, /usr/lib and project/figures</p>")
    assert _build_site_module().absolute_paths(site, [root, root / "build"]) == ["notebooks/05.html:2"]


def _summary(lines):
    """The API index's one-line summary of a docstring, as the site's configuration extracts it."""
    from docutils.frontend import get_default_settings
    from docutils.parsers.rst import Parser

    spec = importlib.util.spec_from_file_location("site_conf", BUILD_SITE.parent / "conf.py")
    spec.loader.exec_module(importlib.util.module_from_spec(spec))  # it sets the sentence rule
    from sphinx.ext.autosummary import extract_summary

    return extract_summary(lines, get_default_settings(Parser))


@pytest.mark.parametrize("doc, summary", [
    (["The log-AR(1) fit (paper eq. 3), with a zero rule. More text."], "The log-AR(1) fit (paper eq. 3), with a zero rule."),
    (["As in Fig. 4 of the paper, cf. Table I. Then more."], "As in Fig. 4 of the paper, cf. Table I."),
    (["Savings, e.g. SDPA's, in €.", "Second line. Third."], "Savings, e.g. SDPA's, in €."),
    (["A first sentence", "on two lines. And a second one."], "A first sentence on two lines."),
    (["No period at all", "", "Another paragraph."], "No period at all"),
    (["Version 0.2. then lower case. End."], "Version 0.2. then lower case."),
])
def test_api_summaries_end_at_the_first_sentence(doc, summary):
    assert _summary(doc) == summary
