"""Virtual time of the mock.

The firmware logic of the mock measures every duration (servo slew, settle, ADC conversions, uptime) in
*virtual* seconds. ``time_scale`` says how many real seconds one virtual second takes:

* ``1.0``: real time (the default; what a bench user sees);
* ``0.1``: ten times faster than real time;
* ``0``: instant. Virtual time then advances **only** by the durations the mock models (a MOVE advances
  uptime by its slew and settle time, a READ by its conversions), so replies and ``uptime_ms`` are fully
  deterministic for a given seed and request sequence. Idle time between requests does not count.

Wire time of output bytes (``baud``) is *not* virtual: it is always real time, see ``wire.py``.
"""

from __future__ import annotations

import time


class Clock:
    """Virtual seconds since the clock was created, scaled from real time (or not, when instant)."""

    def __init__(self, time_scale: float = 1.0) -> None:
        if not time_scale >= 0.0:  # also rejects NaN
            raise ValueError(f"time_scale must be >= 0, got {time_scale}")
        self.time_scale = float(time_scale)
        self._t0 = time.monotonic()
        self._virtual = 0.0  # used when instant

    @property
    def instant(self) -> bool:
        """True when no real time passes (``time_scale == 0``)."""
        return self.time_scale == 0.0

    def now(self) -> float:
        """Virtual time, seconds."""
        if self.instant:
            return self._virtual
        return (time.monotonic() - self._t0) / self.time_scale

    def real_seconds(self, virtual_s: float) -> float:
        """Real seconds that a virtual duration takes (0 when instant)."""
        return max(0.0, virtual_s) * self.time_scale

    def advance(self, virtual_s: float) -> None:
        """Let a modelled duration pass at once. Only meaningful when instant; a no-op otherwise."""
        if self.instant and virtual_s > 0:
            self._virtual += virtual_s
