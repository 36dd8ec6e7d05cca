"""The README and docs/*.md quote their numbers from the files they cite, from the run those name.

Every ``<!-- BEGIN name -->`` ... ``<!-- END name -->`` section of a marked page
(``paths.marked_pages()``) is regenerated from ``figures/<name>.md`` with the generator that
fills it (``outputs.update_marked_pages``) and compared; every commit a section names must be
an ancestor of the checked-out commit (skipped outside a git checkout, or in a shallow one);
and the time and memory of ``make reproduce`` are regenerated from the run whose per-notebook
times ``figures/reproduce_benchmark.md`` shows. The README's layout (its size, its order) is
checked here too.
"""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess

import pytest

from ems_core import outputs, paths

README = paths.PROJECT_DIR / "README.md"
FIGURES = paths.PAPER_FIGURES_DIR
SECTION = re.compile(r"<!-- BEGIN (\S+) -->\n(.*?)<!-- END \1 -->", re.S)
#: a commit as the generated files name one: 7 to 40 hex digits, at least one a letter and one a digit
COMMIT = re.compile(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b")
#: the README's reading order (issue 20): what it is, the commands, the claims, Table I, where next
README_SECTIONS = ["Two commands", "The paper's claims, checked", "Table I", "Where to go next"]
README_MAX_CHARS = 10_000


def _sections():
    """(page, line, name, body) of every marked section of every marked page."""
    out = []
    for page in paths.marked_pages():
        text = page.read_text(encoding="utf-8")
        for m in SECTION.finditer(text):
            out.append((page, text.count("\n", 0, m.start()) + 1, m.group(1), m.group(2)))
    return out


def _where(page, line):
    return f"{page.relative_to(paths.PROJECT_DIR)}:{line}"


def test_the_readme_and_the_docs_have_marked_sections():
    names = {name for page, _, name, _ in _sections() if page == README}
    assert {"machine_needs_paper", "machine_needs_quick", "claims", "results"} <= names
    assert len(_sections()) == len({name for _, _, name, _ in _sections()}), "a section is marked twice"


def test_every_marked_section_is_regenerated_from_its_file():
    stale = []
    for page, line, name, body in _sections():
        source = FIGURES / f"{name}.md"
        assert source.is_file(), f"{_where(page, line)}: the section {name!r} has no figures/{name}.md"
        text = page.read_text(encoding="utf-8")
        # the generator's own filling (outputs.update_marked_pages), of this one section
        if outputs.fill_marked_sections(text, {name: source.read_text(encoding="utf-8")}) != text:
            stale.append(f"{_where(page, line)}: {name} differs from figures/{name}.md")
    assert not stale, "refill with outputs.update_marked_pages(paths.marked_pages(), 'figures'):\n" + "\n".join(stale)


def test_a_stale_section_is_seen(tmp_path):
    page = tmp_path / "README.md"
    (tmp_path / "t.md").write_text("| a |\n|---|\n| 2 |\n", encoding="utf-8")
    page.write_text("x\n<!-- BEGIN t -->\n| a |\n|---|\n| 1 |\n<!-- END t -->\n", encoding="utf-8")
    before = page.read_text(encoding="utf-8")
    outputs.update_marked_pages([page], tmp_path)
    assert page.read_text(encoding="utf-8") != before and "| 2 |" in page.read_text(encoding="utf-8")


def _git(*args):
    return subprocess.run(["git", *args], cwd=paths.PROJECT_DIR, capture_output=True, text=True)


def test_the_commits_the_sections_name_are_ancestors_of_head():
    if shutil.which("git") is None or _git("rev-parse", "--git-dir").returncode != 0:
        pytest.skip("not a git checkout")
    if _git("rev-parse", "--is-shallow-repository").stdout.strip() == "true":
        pytest.skip("a shallow clone does not hold the history the sections name")
    named = [(page, line, name, c) for page, line, name, body in _sections() for c in COMMIT.findall(body)]
    assert any(name == "machine_needs_paper" for _, _, name, _ in named), "the paper run's section names no commit"
    wrong = [f"{_where(page, line)}: {name} names {c}, not an ancestor of HEAD" for page, line, name, c in named
             if _git("merge-base", "--is-ancestor", c, "HEAD").returncode != 0]
    assert not wrong, "\n".join(wrong)


def test_the_commit_pattern_finds_commits_and_not_numbers():
    text = "a fresh clone of e52369f4e4 on 2 cores; 6.98e-05, 9,707 of 10,000, deadbeef, 1234567"
    assert COMMIT.findall(text) == ["e52369f4e4"]


def _bench_reproduce():
    spec = importlib.util.spec_from_file_location("bench_reproduce", paths.PROJECT_DIR / "benchmarks" / "bench_reproduce.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_paper_machine_needs_are_those_of_the_reproduce_benchmark_run(tmp_path):
    """figures/machine_needs_paper.md is what bench_reproduce.py writes from reproduce_benchmark.json."""
    run = json.loads((FIGURES / "reproduce_benchmark.json").read_text(encoding="utf-8"))
    assert run["commit"][:10] in (FIGURES / "reproduce_benchmark.md").read_text(encoding="utf-8")
    regenerated = _bench_reproduce().write_machine_needs("paper", run, tmp_path).read_text(encoding="utf-8")
    assert regenerated == (FIGURES / "machine_needs_paper.md").read_text(encoding="utf-8"), (
        "figures/machine_needs_paper.md is not from the run of figures/reproduce_benchmark.json: "
        "rerun benchmarks/bench_reproduce.py --profile paper --from-json figures/reproduce_benchmark.json")


def test_the_readme_leads_in_order_and_stays_short():
    text = README.read_text(encoding="utf-8")
    assert len(text) <= README_MAX_CHARS, f"README.md has {len(text):,} characters, more than {README_MAX_CHARS:,}"
    headings = re.findall(r"^## (.+)$", text, re.M)
    assert [h for h in headings if h in README_SECTIONS] == README_SECTIONS, headings
    assert headings[:len(README_SECTIONS)] == README_SECTIONS, "something stands before the README's four parts"
    # the commands' cost comes before any result, and Table I after the claims
    assert text.index("BEGIN machine_needs_paper") < text.index("BEGIN claims") < text.index("BEGIN results")
