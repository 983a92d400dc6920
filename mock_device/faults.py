"""Fault injection: a lossy, noisy, slow, unreliable link and module, driven by a seeded generator.

A spec is written ``drop=P,flip=P,dup=P,garbage=P,delay=MS,jitter=MS,reset_after=N,disconnect_after=N``
(any subset, in any order); the same names are the ``mock://`` query parameters.

Per frame, in both directions (received frames are the runs the mock reads up to each 0x00):

* ``drop``    probability that a frame is lost (a lost request is never seen by the firmware);
* ``flip``    probability that one random bit of a frame is inverted (the receiver sees a CRC or COBS error);
* ``dup``     probability that a frame is delivered twice (exercises duplicate suppression on both ends).

Output only:

* ``garbage`` probability that a burst of 1..32 random bytes (which may contain 0x00) is sent before a
              frame. The burst ends with a 0x00, so the frame after it is intact: the receiver must count the
              junk and still read the frame (SPEC.md §2 resynchronisation);
* ``delay``   latency added to every output frame, real milliseconds;
* ``jitter``  extra latency per output frame, uniform in 0..jitter real milliseconds (order is kept).

Events, each once:

* ``reset_after=N``       the module resets as its Nth frame (with a good CRC) arrives, whatever it is doing
                          (mid-sweep, mid-move, idle); that frame is lost in the reset;
* ``disconnect_after=N``  the link goes away as the Nth frame arrives (a pty is replaced by a new one, a TCP
                          client is dropped, a ``mock://`` port raises until reopened). The module keeps
                          running and executes that frame; its reply is lost with the link.

* ``reset_after_tx=N``, ``disconnect_after_tx=N``  the same, as the module *sends* its Nth frame (the frame
                          is lost): this breaks a SAMPLE stream mid-sweep, where the host sends nothing.

Injected faults are counted in ``FaultInjector.counts`` (exposed by ``MockModule.describe()``), never on
the wire.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields

import numpy as np

PROBABILITIES = ("drop", "flip", "dup", "garbage")
DURATIONS_MS = ("delay", "jitter")
EVENTS = ("reset_after", "disconnect_after", "reset_after_tx", "disconnect_after_tx")
FAULT_NAMES: tuple[str, ...] = PROBABILITIES + DURATIONS_MS + EVENTS

GARBAGE_MAX_BYTES = 32


class FaultSpecError(ValueError):
    """A fault spec that cannot be parsed; the message names the offending item."""


@dataclass(frozen=True)
class FaultSpec:
    """Which faults to inject. Probabilities in [0, 1], durations in real milliseconds, events in frames."""

    drop: float = 0.0
    flip: float = 0.0
    dup: float = 0.0
    garbage: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    reset_after: int | None = None
    disconnect_after: int | None = None
    reset_after_tx: int | None = None
    disconnect_after_tx: int | None = None

    @classmethod
    def parse(cls, spec: str) -> FaultSpec:
        """Parse ``name=value,name=value``. An empty string is no faults."""
        items: dict[str, str] = {}
        for part in spec.split(","):
            part = part.strip()
            if not part:
                continue
            name, sep, value = part.partition("=")
            if not sep:
                raise FaultSpecError(f"fault {part!r} needs a value (name=value)")
            items[name.strip()] = value.strip()
        return cls.from_mapping(items)

    @classmethod
    def from_mapping(cls, items: Mapping[str, str | float | int]) -> FaultSpec:
        """Build from name -> value (strings or numbers), checking each value."""
        kw: dict[str, float | int] = {}
        for name, raw in items.items():
            if name not in FAULT_NAMES:
                raise FaultSpecError(f"unknown fault {name!r}; known faults: {', '.join(FAULT_NAMES)}")
            kw[name] = _check_value(name, raw)
        return cls(**kw)  # type: ignore[arg-type]

    @property
    def active(self) -> bool:
        """True if any fault is configured."""
        return self != FaultSpec()

    def __str__(self) -> str:
        parts = []
        for f in fields(self):
            v = getattr(self, f.name)
            if v not in (None, 0, 0.0):
                parts.append(f"{f.name}={v:g}" if isinstance(v, float) else f"{f.name}={v}")
        return ",".join(parts)

    def describe(self) -> dict:
        return asdict(self)


def _check_value(name: str, raw: str | float | int) -> float | int:
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise FaultSpecError(f"fault {name}: {raw!r} is not a number") from None
    if math.isnan(value) or math.isinf(value):
        raise FaultSpecError(f"fault {name}: {raw!r} is not a finite number")
    if name in PROBABILITIES:
        if not 0.0 <= value <= 1.0:
            raise FaultSpecError(f"fault {name}: probability must lie in [0, 1], got {raw!r}")
        return value
    if name in DURATIONS_MS:
        if value < 0:
            raise FaultSpecError(f"fault {name}: milliseconds must be >= 0, got {raw!r}")
        return value
    if value != int(value) or value < 1:
        raise FaultSpecError(f"fault {name}: needs a whole number of frames >= 1, got {raw!r}")
    return int(value)


class FaultInjector:
    """Applies a ``FaultSpec`` to frames going in and out.

    Received frames, sent frames and latencies each draw from their own generator (spawned from ``rng``), so
    the faults hitting each direction depend only on that direction's sequence of frames, never on how the
    bytes happened to be batched in time: a seed gives the same faults on every run.
    """

    def __init__(self, spec: FaultSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self._rx_rng, self._tx_rng, self._lat_rng = rng.spawn(3)
        self.frames_received = 0
        self.frames_sent = 0
        # fast paths for the usual case, no faults: nothing to draw, no event to count down to.
        # `corrupting`: on_rx and on_tx may change frames (when False the module need not call them)
        self.corrupting = spec.drop > 0 or spec.flip > 0 or spec.dup > 0 or spec.garbage > 0
        self._counting = any(
            v is not None
            for v in (spec.reset_after, spec.disconnect_after, spec.reset_after_tx, spec.disconnect_after_tx)
        )
        self.counts: dict[str, int] = {
            "drop_rx": 0, "drop_tx": 0, "flip_rx": 0, "flip_tx": 0, "dup_rx": 0, "dup_tx": 0,
            "garbage": 0, "delayed": 0, "resets": 0, "disconnects": 0,
        }  # fmt: skip

    @staticmethod
    def _hit(rng: np.random.Generator, p: float) -> bool:
        return p > 0.0 and float(rng.random()) < p

    @staticmethod
    def _flip(rng: np.random.Generator, frame: bytes) -> bytes:
        """Invert one random bit, never in the trailing delimiter."""
        body = bytearray(frame)
        n = len(body) - 1 if body.endswith(b"\x00") else len(body)
        if n <= 0:
            return frame
        i = int(rng.integers(n))
        body[i] ^= 1 << int(rng.integers(8))
        return bytes(body)

    def on_rx(self, frame: bytes) -> list[bytes]:
        """A delimited run as received from the host -> what the firmware actually gets (0, 1 or 2 runs)."""
        if not self.corrupting:
            return [frame]
        rng = self._rx_rng
        if self._hit(rng, self.spec.drop):
            self.counts["drop_rx"] += 1
            return []
        if self._hit(rng, self.spec.flip):
            self.counts["flip_rx"] += 1
            frame = self._flip(rng, frame)
        if self._hit(rng, self.spec.dup):
            self.counts["dup_rx"] += 1
            return [frame, frame]
        return [frame]

    def on_tx(self, frame: bytes) -> bytes:
        """An encoded frame the firmware sends -> the bytes that go on the wire (may be empty)."""
        if not self.corrupting:
            return frame
        rng = self._tx_rng
        if self._hit(rng, self.spec.drop):
            self.counts["drop_tx"] += 1
            return b""
        out = b""
        if self._hit(rng, self.spec.garbage):
            self.counts["garbage"] += 1
            n = int(rng.integers(1, GARBAGE_MAX_BYTES + 1))
            out += rng.integers(0, 256, n, dtype=np.uint8).tobytes() + b"\x00"
        if self._hit(rng, self.spec.flip):
            self.counts["flip_tx"] += 1
            frame = self._flip(rng, frame)
        out += frame
        if self._hit(rng, self.spec.dup):
            self.counts["dup_tx"] += 1
            out += frame
        return out

    def latency_s(self) -> float:
        """Latency of the next output frame, real seconds (delay plus uniform jitter)."""
        if self.spec.delay <= 0 and self.spec.jitter <= 0:
            return 0.0
        self.counts["delayed"] += 1
        jitter = float(self._lat_rng.uniform(0.0, self.spec.jitter)) if self.spec.jitter > 0 else 0.0
        return (self.spec.delay + jitter) / 1000.0

    def on_frame_received(self) -> list[str]:
        """Count one good frame received; returns the events that fire now (``"reset"``, ``"disconnect"``)."""
        self.frames_received += 1
        if not self._counting:
            return []
        events = []
        if self.spec.reset_after is not None and self.frames_received == self.spec.reset_after:
            self.counts["resets"] += 1
            events.append("reset")
        if self.spec.disconnect_after is not None and self.frames_received == self.spec.disconnect_after:
            self.counts["disconnects"] += 1
            events.append("disconnect")
        return events

    def on_frame_sent(self) -> list[str]:
        """Count one frame sent; returns the events that fire now (the frame is then not sent)."""
        self.frames_sent += 1
        if not self._counting:
            return []
        events = []
        if self.spec.reset_after_tx is not None and self.frames_sent == self.spec.reset_after_tx:
            self.counts["resets"] += 1
            events.append("reset")
        if self.spec.disconnect_after_tx is not None and self.frames_sent == self.spec.disconnect_after_tx:
            self.counts["disconnects"] += 1
            events.append("disconnect")
        return events

    def describe(self) -> dict:
        return {"spec": str(self.spec), **self.spec.describe(), "injected": dict(self.counts),
                "frames_received": self.frames_received}  # fmt: skip
