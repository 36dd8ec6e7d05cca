"""docs/architecture.md's module map and its layers of the core are checked facts, read from the source.

The map's third column ("imports from (in `ems_core`)") must be exactly the modules of ``ems_core``
that the row's modules import, found with :mod:`ast` in their source: module-level and
function-level imports alike, relative imports resolved, ``from a import b`` counted as the
module ``a.b`` when ``b`` is one and as ``a`` otherwise. Imports are collapsed to the map's
granularity:

* a subpackage of the core (``laws/``, ``sdp/``, ``mpc/``) is one row: an import of any of its
  modules counts as the package, and its imports of its own modules do not count;
* ``plots`` and ``studies`` have a row per module (``plots.station``, ``studies.runner``);
* a row naming several modules (``paths``, ``fingerprint``, ...) stands for all of them: its column is
  what they import, less the row's own modules.

Every module of ``ems_core`` must have a row, so a new module cannot be left out of the map; the
two ``__init__.py`` of ``plots`` and ``studies`` are named by the map's section headers instead and
must import nothing. The diagram's layers of the core must name every core module once, and a
module may import only from the layers below its own.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import pytest
from _imports import import_targets

from ems_core import paths

DOC = paths.PROJECT_DIR / "docs" / "architecture.md"
PACKAGE = "ems_core"
#: subpackages with one row a module; every other subpackage is one row
PER_MODULE = ("plots", "studies", "beyond")
#: outside the core (as in tests/test_architecture.py), hence outside the diagram's layers
OUTSIDE_CORE = ("plots", "studies", "cli", "__main__")
#: an imports column that lists nothing
NOTHING = ("–", "-")
TABLE_HEADER = "| module | its one job | imports from (in `ems_core`) |"
LAYERS_INTRO = "each layer imports only the layers below it:"
_NAMES = re.compile(r"`[^`]+`(, `[^`]+`)*")


# --- the imports, from the source -----------------------------------------------------------------

def _dotted(path: Path, root: Path) -> str:
    """``root/ems_core/sdp/solve.py`` -> ``ems_core.sdp.solve`` (a package is its ``__init__.py``)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(dotted: str, root: Path) -> bool:
    where = root.joinpath(*dotted.split("."))
    return where.with_suffix(".py").is_file() or (where / "__init__.py").is_file()


def unit_of(dotted: str) -> str:
    """The map's name for a module: ``ems_core.sdp.solve`` -> ``sdp``, ``ems_core.plots.sdp`` ->
    ``plots.sdp``, ``ems_core`` (its ``__init__.py``) -> ``ems_core``."""
    parts = dotted.split(".")[1:]
    if not parts:
        return PACKAGE
    return ".".join(parts[:2]) if parts[0] in PER_MODULE else parts[0]


def imported_modules(path: Path, root: Path) -> set[str]:
    """The dotted names of the modules of ``ems_core`` that ``path`` imports, anywhere in the file."""
    here = _dotted(path, root)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found = set()
    for base, imported in import_targets(path, package):
        if not imported:
            found.add(base)
        for name in imported:
            candidate = f"{base}.{name}"
            found.add(candidate if _is_module(candidate, root) else base)
    return {name for name in found if name.split(".")[0] == PACKAGE}


def import_map(package_dir: Path) -> dict[str, set[str]]:
    """Each module of the package, by its map name, and the map names of what it imports (not itself)."""
    root = package_dir.parent
    graph: dict[str, set[str]] = {}
    for path in sorted(package_dir.rglob("*.py")):
        unit = unit_of(_dotted(path, root))
        graph.setdefault(unit, set()).update(unit_of(name) for name in imported_modules(path, root))
    for unit, imports in graph.items():
        imports.discard(unit)
    return graph


# --- the map, from the document -------------------------------------------------------------------

@dataclass(frozen=True)
class Row:
    modules: tuple[str, ...]
    listed: frozenset[str]
    line: int

    @property
    def name(self) -> str:
        return ", ".join(self.modules)


def _names(cell: str, line: int) -> list[str]:
    if not _NAMES.fullmatch(cell):
        raise ValueError(f"docs/architecture.md:{line}: {cell!r} is not a comma-separated list of `names`")
    return [name.rstrip("/") for name in re.findall(r"`([^`]+)`", cell)]


def parse_module_map(text: str) -> list[Row]:
    """The rows of the table under ``## Module map`` (its section headers, in bold, left out)."""
    lines = text.splitlines()
    start = lines.index("## Module map")
    table = []
    for number, line in enumerate(lines[start + 1:], start=start + 2):
        if line.startswith("## "):
            break
        if line.startswith("|"):
            table.append((number, line))
    if not table or table[0][1].strip() != TABLE_HEADER:
        raise ValueError(f"docs/architecture.md: the module map's header is not {TABLE_HEADER!r}")
    rows = []
    for number, line in table[2:]:
        cells = [cell.strip() for cell in line.strip()[1:-1].split("|")]
        if len(cells) != 3:
            raise ValueError(f"docs/architecture.md:{number}: a row of the module map has 3 cells, not {len(cells)}")
        if cells[0].startswith("**"):
            continue
        listed = frozenset() if cells[2] in NOTHING else frozenset(_names(cells[2], number))
        rows.append(Row(tuple(_names(cells[0], number)), listed, number))
    return rows


def row_imports(row: Row, graph: dict[str, set[str]]) -> set[str]:
    """What the row's modules import, less the row's own modules."""
    return set().union(*(graph[m] for m in row.modules if m in graph)) - set(row.modules)


def stale_rows(rows: list[Row], graph: dict[str, set[str]]) -> list[str]:
    """One line per row whose column is not what its modules import."""
    problems = []
    for row in rows:
        unknown = [m for m in row.modules if m not in graph]
        if unknown:
            problems.append(f"line {row.line}, `{row.name}`: names no module of ems_core: {unknown}")
            continue
        actual = row_imports(row, graph)
        missing, extra = sorted(actual - row.listed), sorted(row.listed - actual)
        if missing or extra:
            problems.append(f"line {row.line}, `{row.name}`: missing {missing} (imported, not listed), "
                            f"extra {extra} (listed, not imported)")
    return problems


def parse_layers(text: str) -> list[list[str]]:
    """The layers of the core in the diagram, top first: the indented lines after ``LAYERS_INTRO``,
    each ``name, name/, ...`` then two or more spaces and what the layer is."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.rstrip().endswith(LAYERS_INTRO))
    indent = len(lines[start]) - len(lines[start].lstrip())
    layers = []
    for line in lines[start + 1:]:
        if len(line) - len(line.lstrip()) <= indent:
            break
        names = re.split(r"\s{2,}", line.strip())[0]
        layers.append([name.strip().rstrip("/") for name in names.split(",")])
    return layers


def upward_imports(layers: list[list[str]], graph: dict[str, set[str]]) -> list[str]:
    """Every import of a module from its own layer or one above it."""
    depth = {name: i for i, layer in enumerate(layers) for name in layer}
    return [f"`{name}` (layer {depth[name] + 1}) imports `{other}` (layer {depth[other] + 1})"
            for name in sorted(depth) for other in sorted(graph.get(name, ()))
            if other in depth and depth[other] <= depth[name]]


# --- the checks of the checks ---------------------------------------------------------------------

_FAKE = {
    "__init__.py": "__version__ = '0'\n",
    "a.py": "import numpy\nimport ems_core\n",
    "b.py": "from ems_core import a\ndef f():\n    from . import c\n",
    "c.py": "from ems_core.a import thing\nfrom os import path\n",
    "pkg/__init__.py": "from .inner import x\n",
    "pkg/inner.py": "from .. import b\nimport ems_core.pkg.other\n",
    "pkg/other.py": "def g():\n    from ems_core.plots import fig\n",
    "plots/__init__.py": "",
    "plots/_style.py": "",
    "plots/fig.py": "from ems_core.pkg.inner import x\nfrom ems_core.plots import _style\nfrom ..studies import s\n",
    "studies/__init__.py": "",
    "studies/s.py": "if True:\n    import ems_core.pkg as p\n",
}
_FAKE_MAP = {
    "ems_core": set(), "a": {"ems_core"}, "b": {"a", "c"}, "c": {"a"}, "pkg": {"b", "plots.fig"},
    "plots": set(), "plots._style": set(), "plots.fig": {"pkg", "plots._style", "studies.s"},
    "studies": set(), "studies.s": {"pkg"},
}


@pytest.fixture
def fake_package(tmp_path):
    for name, source in _FAKE.items():
        path = tmp_path / PACKAGE / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source, encoding="utf-8")
    return tmp_path / PACKAGE


def test_the_import_reader_sees_every_form_at_the_maps_granularity(fake_package):
    """Absolute, relative (both levels), function-level and conditional imports; an attribute import
    counts as its module; a package's imports of itself do not count; other packages are left out."""
    assert import_map(fake_package) == _FAKE_MAP


def test_a_stale_row_is_reported_with_what_is_missing_and_what_is_extra():
    doc = "\n".join([
        "## Module map", "", TABLE_HEADER, "|---|---|---|", "| **core** | | |",
        "| `a`, `c` | two modules | `ems_core` |",       # a's ems_core; c's a is the row's own
        "| `b` | stale | `a`, `x` |",                      # c missing, x extra
        "| `pkg/` | a package | `b`, `plots.fig` |",
        "| `nope` | no such module | – |",
        "", "## Next",
    ])
    problems = stale_rows(parse_module_map(doc), _FAKE_MAP)
    assert problems == ["line 7, `b`: missing ['c'] (imported, not listed), extra ['x'] (listed, not imported)",
                        "line 9, `nope`: names no module of ems_core: ['nope']"]


@pytest.mark.parametrize("cell", ["the core", "`a` and the core", "`a`,`b`", ""])
def test_the_imports_column_holds_names_only(cell):
    doc = "\n".join(["## Module map", TABLE_HEADER, "|---|---|---|", f"| `a` | job | {cell} |"])
    with pytest.raises(ValueError, match="docs/architecture.md:4"):
        parse_module_map(doc)


def test_an_import_from_the_same_layer_or_above_is_reported():
    layers = parse_layers("\n".join([
        "```", "   core; " + LAYERS_INTRO, "     b, pkg/      top", "     a, c         middle",
        "     ems_core     leaf", "   after", "```",
    ]))
    assert layers == [["b", "pkg"], ["a", "c"], ["ems_core"]]
    assert upward_imports(layers, _FAKE_MAP) == ["`c` (layer 2) imports `a` (layer 2)",
                                                 "`pkg` (layer 1) imports `b` (layer 1)"]


# --- the document against the source --------------------------------------------------------------

@pytest.fixture(scope="module")
def graph():
    return import_map(paths.PACKAGE_DIR)


@pytest.fixture(scope="module")
def doc():
    return DOC.read_text(encoding="utf-8")


def test_the_module_map_lists_what_each_module_imports(doc, graph):
    problems = stale_rows(parse_module_map(doc), graph)
    assert not problems, "docs/architecture.md's module map is stale:\n" + "\n".join(problems)


def test_every_module_of_ems_core_has_one_row(doc, graph):
    named = [m for row in parse_module_map(doc) for m in row.modules]
    twice = sorted({m for m in named if named.count(m) > 1})
    headers = set(PER_MODULE)  # their __init__.py, named by the map's section headers
    left_out = sorted(set(graph) - set(named) - headers)
    assert not left_out and not twice, f"docs/architecture.md's module map: no row for {left_out}, " \
                                       f"more than one row for {twice}"
    assert all(not graph[h] for h in headers), {h: graph[h] for h in headers}


def test_the_diagrams_layers_name_the_core_and_import_only_downwards(doc, graph):
    layers = parse_layers(doc)
    named = [m for layer in layers for m in layer]
    core = {m for m in graph if m.split(".")[0] not in OUTSIDE_CORE and m not in PER_MODULE}  # less beyond/__init__
    assert sorted(named) == sorted(core), (f"the diagram's layers: not named {sorted(core - set(named))}, "
                                           f"not core modules {sorted(set(named) - core)}, "
                                           f"named twice {sorted({m for m in named if named.count(m) > 1})}")
    upward = upward_imports(layers, graph)
    assert not upward, "docs/architecture.md's diagram: imports that do not go down:\n" + "\n".join(upward)


#: the paper's machinery (docs/architecture.md, "The paper and beyond")
PAPER = ("station", "dynamics", "scenarios", "laws", "sdp", "mpc", "policies", "assess", "report")


def test_the_papers_machinery_never_imports_what_goes_beyond_it(graph):
    beyond = {m: sorted(i for i in graph[m] if i.split(".")[0] == "beyond") for m in PAPER}
    assert not any(beyond.values()), f"the paper's machinery imports ems_core.beyond: {beyond}"
    assert any(m.startswith("beyond.") for m in graph)  # the package the check guards exists
