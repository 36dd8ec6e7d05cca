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

The cache files themselves are read and written through two helpers, so that
every cache treats damage and interruptions alike: :func:`read_npz` returns an
``.npz``'s arrays as written or raises :class:`DamagedFile` (whatever the
damage), so that the caller recomputes; :func:`write_atomic` writes a file whole
or not at all, through a temporary that names its host and process, after
removing the temporaries that dead processes left in the folder
(:func:`clean_stale_temporaries`).
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import re
import socket
import time
from functools import lru_cache
from pathlib import Path
from typing import Callable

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


# -- cache files: read whole or reported damaged, written whole or not at all ----------------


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


#: a temporary not modified for this long is stale whoever wrote it (a write takes seconds to
#: minutes; a day-old temporary was left by a process that died, or whose PID was reused since)
STALE_AFTER_S = 24 * 3600.0
#: this host, as temporaries name it (letters, digits and dashes only)
HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"
_TEMPORARY = re.compile(r"\.tmp-(?P<host>[A-Za-z0-9-]+)-(?P<pid>\d+)(\.[A-Za-z0-9]+)?$")
#: the temporaries of earlier versions, which named the process only (always this host's)
_OLD_TEMPORARIES = (re.compile(r"\.(?P<pid>\d+)\.tmp\.(npz|json)$"), re.compile(r"\.npz\.tmp(?P<pid>\d+)$"),
                    re.compile(r"\.json\.(?P<pid>\d+)\.tmp$"))


def temporary_path(path: str | Path) -> Path:
    """``NAME.tmp-HOST-PID.SUFFIX`` beside ``path``: this process's temporary for it (same suffix)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.tmp-{HOST}-{os.getpid()}{path.suffix}")


def _alive(pid: int) -> bool:
    if os.name != "posix":  # os.kill(pid, 0) would end the process on Windows: trust the age alone
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return pid > 0  # another user's live process, or not a PID at all
    return True


def _writer_of(name: str) -> tuple[str, int] | None:
    m = _TEMPORARY.search(name)
    if m:
        return m["host"], int(m["pid"])
    for old in _OLD_TEMPORARIES:
        m = old.search(name)
        if m:
            return HOST, int(m["pid"])
    return None


def clean_stale_temporaries(folder: str | Path, *, max_age_s: float = STALE_AFTER_S) -> list[Path]:
    """Remove the temporaries of dead processes from ``folder``; the files removed.

    A temporary (named by :func:`temporary_path`, or by an earlier version) is stale when it
    was written on this host by a process that is no longer alive, or when nothing has
    written it for ``max_age_s`` seconds. A temporary of a live process (this one included),
    or of another host's process (whose life cannot be seen from here) younger than that, is
    never touched.
    """
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    now = time.time()
    for p in entries:
        writer = _writer_of(p.name)
        if writer is None:
            continue
        host, pid = writer
        try:
            old = now - p.stat().st_mtime > max_age_s
            if old or (host == HOST and pid != os.getpid() and not _alive(pid)):
                p.unlink()
                removed.append(p)
        except (FileNotFoundError, IsADirectoryError, PermissionError):
            continue  # renamed or removed by its writer meanwhile, or not ours to remove
    return removed


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Write ``path`` whole or not at all: ``write(tmp)`` fills this process's temporary, then a rename.

    Several processes may write the same file at once (each has its own temporary, the last
    rename wins). First the folder's stale temporaries are removed
    (:func:`clean_stale_temporaries`); if ``write`` fails, its temporary is removed and ``path``
    is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temporaries(path.parent)
    tmp = temporary_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
