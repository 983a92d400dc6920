"""``RawClient``: a minimal protocol v1 client over pyserial that also decodes the optional messages
(``sim_messages``). For tests and benchmarks against the simulated firmware; timeouts in seconds."""

from __future__ import annotations

import time
from collections import deque

from protocol import codec as pc
from protocol import messages as pm

from .sim_messages import decode_any


class RawClient:
    """A minimal protocol v1 client over pyserial that also knows the optional messages.

    ``request(msg)`` sends with a fresh seq and returns the reply ``Frame`` (ERROR included: no raising).
    ``frames(timeout)`` yields whatever arrives. For tests and benchmarks; applications use seres_hil.link.
    """

    def __init__(self, port: str, timeout: float = 2.0):
        import serial

        self.ser = serial.serial_for_url(port, baudrate=38400, timeout=0.02)
        self.dec = pc.Decoder()
        self.timeout = timeout
        self.seq = 0
        self.backlog: list[pc.Frame] = []
        self.skipped: deque = deque(maxlen=1000)  # frames request() passed over (e.g. SAMPLEs meanwhile)

    def close(self) -> None:
        self.ser.close()

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def next_seq(self) -> int:
        self.seq = self.seq % 0xFFFF + 1
        return self.seq

    def send(self, msg: pm.Message, seq: int | None = None) -> int:
        seq = self.next_seq() if seq is None else seq
        self.ser.write(pc.encode(msg, seq))
        return seq

    def write(self, data: bytes) -> None:
        self.ser.write(data)

    def _feed(self, chunk: bytes) -> list[pc.Frame | pc.FrameError]:
        out: list[pc.Frame | pc.FrameError] = []
        for item in self.dec.feed(chunk):
            if isinstance(item, pc.FrameError) and item.reason == "unknown_type":
                fr = decode_any(item.raw)
                if fr is not None:
                    out.append(fr)
                    continue
            out.append(item)
        return out

    def receive(self, timeout: float | None = None) -> pc.Frame | pc.FrameError | None:
        """The next frame (or decode error) within ``timeout`` seconds, else None."""
        if self.backlog:
            return self.backlog.pop(0)
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while time.monotonic() < deadline:
            chunk = self.ser.read(max(1, self.ser.in_waiting))
            if chunk:
                items = self._feed(chunk)
                if items:
                    first, rest = items[0], items[1:]
                    self.backlog.extend(rest)  # type: ignore[arg-type]
                    return first
        return None

    def request(self, msg: pm.Message, timeout: float | None = None, seq: int | None = None) -> pc.Frame:
        """Send and wait for the frame that answers it (same seq, not a SAMPLE/DONE)."""
        seq = self.send(msg, seq)
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no reply to {type(msg).__name__} seq {seq}")
            item = self.receive(left)
            if isinstance(item, pc.Frame) and item.seq == seq and not isinstance(item.msg, (pm.Sample, pm.Done)):
                return item
            if item is not None:
                self.skipped.append(item)

    def wait_for(self, cls: type[pm.Message], timeout: float | None = None) -> pc.Frame:
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {cls.__name__} frame")
            item = self.receive(left)
            if isinstance(item, pc.Frame) and isinstance(item.msg, cls):
                return item
