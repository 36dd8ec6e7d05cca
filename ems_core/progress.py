"""Progress of long runs on the terminal the user is watching, never in a notebook's stream.

docs/architecture.md, "Progress".
"""

from __future__ import annotations

import sys
import time

#: a bar written to a stream that is not a terminal prints a line each time its count passes
#: another tenth of its total (and at the end): at most about ten lines, never a redrawn frame
LINE_STEPS = 10


def stream():
    """The terminal's stream: ``sys.__stderr__``, which a Jupyter kernel does not capture."""
    return sys.__stderr__ or sys.stderr


def interactive(out=None) -> bool:
    """Whether ``out`` (default: :func:`stream`) is a terminal, where a bar may redraw itself."""
    out = stream() if out is None else out
    try:
        return bool(out.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed file
        return False


def bar(**kwargs):
    """A progress bar: tqdm on a terminal, one line per tenth of the total elsewhere.

    Parameters
    ----------
    **kwargs
        tqdm's: ``total``, ``desc`` and ``unit`` are read by both kinds; ``disable=True`` gives
        a silent bar with the same methods.
    """
    out = kwargs.pop("file", None) or stream()
    if not interactive(out):
        return LineBar(out=out, **kwargs)
    from tqdm import tqdm

    kwargs.setdefault("mininterval", 0.5)
    kwargs.setdefault("dynamic_ncols", True)
    return tqdm(file=out, **kwargs)


class LineBar:
    """A progress bar for logs: whole lines, each when the count passes another tenth of the total.

    It has the methods of tqdm that the project calls (``update``, ``set_description_str``,
    ``close``, and use as a context manager); a line reads
    ``[12:00:00] desc — 4 of 40 chunks (10 %), 12 s``.
    """

    def __init__(self, total: int | None = None, desc: str = "", unit: str = "it", disable: bool = False,
                 out=None, **_ignored):
        self.total, self.desc, self.unit, self.disable = total, desc, unit, disable
        self.out = stream() if out is None else out
        self.n, self._shown, self._t0 = 0, 0, time.monotonic()

    def _step(self, n: int) -> int:
        """Which tenth of the total ``n`` has reached (``n`` itself without a total)."""
        return n if not self.total else n * LINE_STEPS // self.total

    def update(self, n: int = 1) -> None:
        """Count ``n`` more finished items; print a line if the count passed another tenth."""
        self.n += n
        if not self.disable and self.n > self._shown and self._step(self.n) > self._step(self._shown):
            self._print()

    def set_description_str(self, desc: str, refresh: bool = True) -> None:
        """Name what the next line is about."""
        self.desc = desc

    def _print(self) -> None:
        self._shown = self.n
        count = f"{self.n} of {self.total} {self.unit}s ({100 * self.n / self.total:.0f} %)" if self.total \
            else f"{self.n} {self.unit}{'' if self.n == 1 else 's'}"
        print(f"[{time.strftime('%H:%M:%S')}] {self.desc} — {count}, {time.monotonic() - self._t0:.0f} s",
              file=self.out, flush=True)

    def close(self) -> None:
        """Print the last count, unless it was just printed."""
        if not self.disable and self.n > self._shown:
            self._print()
        self.disable = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def note(message: str) -> None:
    """One line on the terminal, with the clock time."""
    print(f"[{time.strftime('%H:%M:%S')}] {message}", file=stream(), flush=True)
