"""Progress bars: redrawn on a terminal, whole lines in a log or an executed notebook.

A stream that is not a terminal (a file, a pipe, the descriptor a Jupyter kernel captures)
gets one line each time the count passes another tenth of the total, and never a carriage
return; on a terminal the bar is tqdm's.
"""

from __future__ import annotations

import io
import re

import pytest

from ems_core import progress

LINE = re.compile(r"^\[\d\d:\d\d:\d\d\] (?P<desc>.+) — (?P<n>\d+) of (?P<total>\d+) (?P<unit>\w+)s \((?P<pct>\d+) %\), \d+ s$")


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _lines(total, updates, **kw):
    out = io.StringIO()
    b = progress.bar(total=total, desc="assessment", unit="chunk", file=out, **kw)
    for _ in range(updates):
        b.update()
    b.close()
    return out.getvalue()


@pytest.mark.parametrize("total", [1, 3, 10, 40, 1000])
def test_a_log_gets_one_line_per_tenth_and_no_carriage_return(total):
    text = _lines(total, total)
    assert "\r" not in text
    lines = text.splitlines()
    counts = [int(LINE.match(line)["n"]) for line in lines]
    # the brute-force rule: a line when the count reaches another tenth of the total
    expected = [n for n in range(1, total + 1) if n * 10 // total > (n - 1) * 10 // total]
    assert counts == expected and counts[-1] == total
    assert len(lines) == min(total, progress.LINE_STEPS)
    assert all(LINE.match(line)["unit"] == "chunk" and int(LINE.match(line)["total"]) == total for line in lines)
    assert int(LINE.match(lines[-1])["pct"]) == 100


def test_an_unfinished_bar_prints_its_last_count_once_on_close():
    text = _lines(40, 7)  # 4 is a tenth of 40; 5-7 are printed by close()
    assert [int(LINE.match(line)["n"]) for line in text.splitlines()] == [4, 7]


def test_the_description_in_force_names_the_line():
    out = io.StringIO()
    b = progress.bar(total=2, desc="a", unit="job", file=out)
    b.set_description_str("assessment: SDPA chunk 1/2")
    b.update()
    b.close()
    assert LINE.match(out.getvalue().strip())["desc"] == "assessment: SDPA chunk 1/2"


def test_a_disabled_bar_prints_nothing():
    assert _lines(10, 10, disable=True) == ""


def test_a_terminal_gets_tqdm():
    from tqdm import tqdm

    out = _Terminal()
    b = progress.bar(total=5, desc="x", file=out)
    assert isinstance(b, tqdm)
    b.update(5)
    b.close()
    assert "\r" in out.getvalue()


def test_the_default_stream_is_the_processes_own_stderr(monkeypatch):
    fake = io.StringIO()
    monkeypatch.setattr("sys.__stderr__", fake)
    assert progress.stream() is fake and not progress.interactive()
    assert isinstance(progress.bar(total=1), progress.LineBar)
