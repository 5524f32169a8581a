"""Warnings that libraries print themselves, caught where they arise and reported once.

CasADi prints its warnings (e.g. ``CasADi - 2026-01-01 12:00:00 WARNING("S:nlp_jac_g failed:
NaN detected for output jac_g_x, at (row 3, col 2).") [.../oracle_function.cpp:411]``) through
Python's ``sys.stdout``, one line per occurrence: an IPOPT start that steps into a region where
the model's Jacobian is not finite prints hundreds.  `casadi_warnings` collects them instead:
every such line is counted under its message (the row/column and the time stamp left out),
everything else passes through unchanged; the solvers put the counts in their result
(``extra["casadi_warnings"]``), so they are reported once.
"""

from __future__ import annotations

import re
import sys
from collections import Counter
from contextlib import contextmanager

__all__ = ["casadi_warnings", "merge_counts"]

_LINE = re.compile(r'^CasADi - \S+ \S+ WARNING\("(?P<msg>.*)"\)( \[[^\]]*\])?\s*$')
_WHERE = re.compile(r",? at \(row \d+, col \d+\)")


class _Filter:
    """A text stream that counts CasADi warning lines and passes the rest to ``target``."""

    def __init__(self, target, counts: Counter):
        self.target, self.counts, self.buf = target, counts, ""

    def write(self, text):
        self.buf += text
        while "\n" in self.buf:
            line, self.buf = self.buf.split("\n", 1)
            m = _LINE.match(line)
            if m:
                self.counts[_WHERE.sub("", m.group("msg")).strip()] += 1
            else:
                self._out(line + "\n")
        return len(text)

    def _out(self, text):
        try:
            self.target.write(text)
        except (OSError, ValueError):
            pass

    def flush(self):
        if self.buf and not self.buf.startswith("CasADi - "):
            self._out(self.buf)
            self.buf = ""
        try:
            self.target.flush()
        except (OSError, ValueError):
            pass

    def close_out(self):
        if self.buf:
            m = _LINE.match(self.buf)
            if m:
                self.counts[_WHERE.sub("", m.group("msg")).strip()] += 1
            else:
                self._out(self.buf)
            self.buf = ""

    def __getattr__(self, name):  # encoding, isatty, fileno, ...
        return getattr(self.target, name)


@contextmanager
def casadi_warnings():
    """Count CasADi's warning lines printed inside the block (``sys.stdout`` and
    ``sys.stderr``); yields the `collections.Counter` ``{message: occurrences}``."""
    counts: Counter = Counter()
    out, err = sys.stdout, sys.stderr
    fo, fe = _Filter(out, counts), _Filter(err, counts)
    sys.stdout, sys.stderr = fo, fe
    try:
        yield counts
    finally:
        fo.close_out()
        fe.close_out()
        if sys.stdout is fo:
            sys.stdout = out
        if sys.stderr is fe:
            sys.stderr = err


def merge_counts(*dicts) -> dict:
    """Add up ``{message: count}`` dicts (None and {} allowed); {} when there is nothing."""
    total: Counter = Counter()
    for d in dicts:
        total.update(d or {})
    return dict(sorted(total.items(), key=lambda kv: -kv[1]))
