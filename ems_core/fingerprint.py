"""Keys of cached results: a digest of the inputs and of the code that computed them, and the reading of cache files.

docs/architecture.md, "Caches".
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
    """A SHA-256 of JSON-able parts and arrays (their bytes, dtype and shape), in order, cut to ``length`` hex digits."""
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
    """Every ``ems_core`` module that importing and running module ``name`` can execute, parent packages included, sorted.

    Raises
    ------
    ModuleNotFoundError
        A module of the package that has no file.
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
    """A SHA-256 of the source of every module in the closures of the dotted module ``names``."""
    h = hashlib.sha256()
    for m in sorted(set().union(*(module_closure(n) for n in names))):
        h.update(m.encode() + b"\x00" + _module_file(m).read_bytes() + b"\x00")
    return h.hexdigest()


# -- cache files: read whole, or reported damaged -------------------------------------------


class DamagedFile(ValueError):
    """A cache file that exists but cannot be read back as it was written (``path``, and the ``reason``)."""

    def __init__(self, path: Path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = Path(path), reason


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, read in full without pickle (every member's CRC-32 checked).

    Raises
    ------
    DamagedFile
        Whatever the read raised, but ``MemoryError``: any failure to parse is damage.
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
