"""Keys of cached results: a digest of the inputs and of the code that computed them.

Every cache of the project (scenario sets, value functions, assessment chunks,
the λ choice) is keyed on everything its result depends on. The data part is
:func:`digest` of the inputs themselves (station dict, settings, arrays). The
code part is :func:`code_digest`: the source of every ``ems_core`` module the
computation can execute, found by reading the import statements of the entry
module, at any depth and inside functions too (:func:`module_closure`). A
change to any line of that code changes the key, so a cached number is never
served for code that would now compute another one; a change to a module the
computation cannot reach (a figure, the command line) leaves it valid.

The cache files are read through one helper, so that every cache treats damage
alike: :func:`read_npz` returns an ``.npz``'s arrays as written or raises
:class:`DamagedFile` (whatever the damage), so that the caller recomputes. They
are written, like every other file, by :func:`ems_core.outputs.atomic_file`:
whole or not at all.
"""

from __future__ import annotations

import ast
import hashlib
import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from ems_core import paths

PACKAGE = "ems_core"


def digest(*parts, length: int = 16) -> str:
    """SHA-256 (hex, ``length`` characters) of JSON-able parts and arrays, in order."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(np.ascontiguousarray(p).tobytes())
            h.update(f"{p.dtype}{p.shape}".encode())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\x00")
    return h.hexdigest()[:length]


def _module_file(name: str) -> Path | None:
    rel = Path(*name.split("."))
    for candidate in (paths.PROJECT_DIR / rel.with_suffix(".py"), paths.PROJECT_DIR / rel / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imports_of(file: Path, name: str) -> set[str]:
    """``ems_core`` modules named by the import statements of one file (relative ones resolved)."""
    tree = ast.parse(file.read_text(), filename=str(file))
    package = name if file.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)  # `from pkg import module`
    return {m for m in found if (m == PACKAGE or m.startswith(PACKAGE + ".")) and _module_file(m)}


@lru_cache(maxsize=None)
def module_closure(name: str) -> tuple[str, ...]:
    """Every ``ems_core`` module that importing and running ``name`` can execute.

    Importing ``a.b.c`` runs ``a/__init__.py`` and ``a/b/__init__.py`` too, so
    parent packages are included with their own imports.
    """
    seen: set[str] = set()
    todo = [name]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        file = _module_file(m)
        if file is None:
            raise ModuleNotFoundError(f"{m} is not a module of {PACKAGE} under {paths.PROJECT_DIR}")
        seen.add(m)
        parts = m.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))
        todo.extend(_imports_of(file, m))
    return tuple(sorted(seen))


def code_digest(*names: str) -> str:
    """SHA-256 of the source of every module in the closures of ``names``."""
    h = hashlib.sha256()
    for m in sorted(set().union(*(module_closure(n) for n in names))):
        h.update(m.encode() + b"\x00" + _module_file(m).read_bytes() + b"\x00")
    return h.hexdigest()


# -- cache files: read whole, or reported damaged -------------------------------------------


class DamagedFile(ValueError):
    """A cache file that exists but cannot be read back as it was written."""

    def __init__(self, path: Path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = Path(path), reason


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, read in full without pickle, or :class:`DamagedFile`.

    Reading every member to its end makes :mod:`zipfile` check each member's CRC-32, so an
    array that is returned is the array written. A damaged file (cut short, a flipped bit,
    overwritten) fails in the zip reader, in zlib or in NumPy's header parser, each with its
    own exceptions: a bit-flip test of a chunk file met ``zipfile.BadZipFile``, ``zlib.error``,
    ``NotImplementedError`` (a flipped compression method), ``RuntimeError`` (a flipped
    "encrypted" flag) and ``tokenize.TokenError`` (a flipped array header), beside ``OSError``,
    ``EOFError``, ``ValueError`` and ``KeyError``. A list would miss the next one, so every
    ``Exception`` of the read is :class:`DamagedFile`, naming the file and the error. Only
    ``MemoryError`` passes: it says nothing about the file.
    """
    path = Path(path)
    try:
        # the file opened here, not by np.load: np.load leaks its handle when the zip cannot be opened
        with path.open("rb") as f, np.load(f, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except MemoryError:
        raise
    except Exception as e:  # noqa: BLE001 -- see the docstring: any failure to parse is damage
        raise DamagedFile(path, f"unreadable ({type(e).__name__}: {e})") from e
