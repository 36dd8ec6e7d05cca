"""Progress of long runs on the terminal the user is watching, never in a notebook's stream.

docs/architecture.md, "Progress".
"""

from __future__ import annotations

import sys
import time


def stream():
    """The terminal's stream: ``sys.__stderr__``, which a Jupyter kernel does not capture."""
    return sys.__stderr__ or sys.stderr


def bar(**kwargs):
    """A tqdm bar on the terminal; ``disable=True`` among tqdm's ``kwargs`` gives a silent bar with the same methods."""
    from tqdm import tqdm

    out = stream()
    interactive = hasattr(out, "isatty") and out.isatty()
    kwargs.setdefault("mininterval", 0.5 if interactive else 10.0)
    kwargs.setdefault("dynamic_ncols", interactive)
    return tqdm(file=out, **kwargs)


def note(message: str) -> None:
    """One line on the terminal, with the clock time."""
    print(f"[{time.strftime('%H:%M:%S')}] {message}", file=stream(), flush=True)
