"""One progress display for every long job: a ``tqdm`` bar on a terminal, plain lines elsewhere.

``bar(total, desc)`` returns an object with ``update(n=1)``, ``set_postfix_str(text)`` and ``close()``; on
a stream that is not a terminal (a log file, a pipe, CI) it prints a plain ``desc: 40/101 (40%), ETA 3 s``
line at most every ``every_s`` seconds and at the end, and never a carriage return. ``SweepProgress`` is a
runner record subscriber built on it. Durations in seconds.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


class PlainBar:
    """Progress as plain lines (for a non-terminal): at most one line per ``every_s`` seconds, plus the last."""

    def __init__(self, total: int, desc: str, stream: TextIO, every_s: float = 2.0, unit: str = "it"):
        self.total, self.desc, self.stream, self.every_s, self.unit = total, desc, stream, every_s, unit
        self.n = 0
        self.t0 = time.monotonic()
        self._last = self.t0
        self.postfix = ""
        self._closed = False

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.every_s:
            self._last = now
            self._line(now)

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        self.postfix = text

    def _line(self, now: float) -> None:
        el = now - self.t0
        if self.total:
            frac = self.n / self.total
            eta = f", ETA {el / frac - el:.0f} s" if 0 < frac < 1 else ""
            msg = f"{self.desc}: {self.n}/{self.total} {self.unit} ({100 * frac:.0f}%){eta}, {el:.1f} s"
        else:
            msg = f"{self.desc}: {self.n} {self.unit}, {el:.1f} s"
        self.stream.write(msg + (f", {self.postfix}" if self.postfix else "") + "\n")
        self.stream.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._line(time.monotonic())

    def __enter__(self) -> PlainBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def bar(total: int, desc: str, stream: TextIO | None = None, unit: str = "it", every_s: float = 2.0) -> Any:
    """A progress bar for ``total`` steps on ``stream`` (default stderr): tqdm on a terminal, else plain lines."""
    stream = stream or sys.stderr
    if is_terminal(stream):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, file=stream, unit=unit, dynamic_ncols=True, leave=True)
    return PlainBar(total, desc, stream, every_s=every_s, unit=unit)


class SweepProgress:
    """A runner record subscriber: one bar per sweep (``point`` records), closed with the ``stop`` status."""

    def __init__(self, total: int, stream: TextIO | None = None, desc: str = "sweep", every_s: float = 2.0):
        self.total = total
        self.stream = stream or sys.stderr
        self.desc = desc
        self.every_s = every_s
        self._bar: Any = None

    def __call__(self, rec: dict) -> None:
        kind = rec.get("record")
        if kind == "start" and rec.get("axis"):
            self.desc = f"{rec['axis']} sweep"
        if kind == "point":
            if self._bar is None:
                self._bar = bar(self.total, self.desc, self.stream, unit="pt", every_s=self.every_s)
            self._bar.update(1)
        elif kind == "stop":
            if self._bar is not None:
                self._bar.close()
                self._bar = None
            self.stream.write(f"{rec['status']}: {rec['points']}/{rec['n_points']} points\n")
            self.stream.flush()


__all__ = ["PlainBar", "SweepProgress", "bar", "is_terminal"]
