"""A bare raw-frame client for testing and benchmarking the mock (not the host client, ``seres_hil.link``).

It writes frames made with ``protocol.encode`` and reads with ``protocol.Decoder`` over any pyserial port,
with no retries or cleverness, so tests see exactly what the mock does.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import serial
from cobs import cobs

from protocol import Decoder, Frame, FrameError, Message, crc16, encode


def raw_frame(version: int, type_: int, seq: int, body: bytes = b"", crc: int | None = None) -> bytes:
    """A frame with arbitrary header fields and body (and optionally a wrong CRC), delimiter included."""
    raw = bytes([version, type_]) + seq.to_bytes(2, "little") + body
    raw += (crc16(raw) if crc is None else crc).to_bytes(2, "little")
    return cobs.encode(raw) + b"\x00"


class FrameClient:
    """Send frames, collect decoded frames. Decoder errors are kept in ``errors``."""

    def __init__(self, port: serial.SerialBase) -> None:
        self.port = port
        self.port.timeout = 0.01
        self.decoder = Decoder()
        self.errors: list[FrameError] = []
        self._backlog: list[Frame] = []

    def send(self, msg: Message, seq: int) -> None:
        self.port.write(encode(msg, seq))

    def send_raw(self, data: bytes) -> None:
        self.port.write(data)

    def _read_some(self) -> None:
        # every pyserial port class defines in_waiting; SerialBase (serial_for_url's declared type) does not
        data = self.port.read(max(1, self.port.in_waiting))  # type: ignore[attr-defined]
        for item in self.decoder.feed(data):
            if isinstance(item, Frame):
                self._backlog.append(item)
            else:
                self.errors.append(item)

    def frames(
        self, n: int | None = None, timeout: float = 3.0, until: Callable[[Frame], bool] | None = None
    ) -> list[Frame]:
        """Frames received until ``n`` have arrived, or one satisfies ``until``, or ``timeout`` (real s)."""
        deadline = time.monotonic() + timeout
        while True:
            if n is not None and len(self._backlog) >= n:
                out, self._backlog = self._backlog[:n], self._backlog[n:]
                return out
            if until is not None:
                for i, f in enumerate(self._backlog):
                    if until(f):
                        out, self._backlog = self._backlog[: i + 1], self._backlog[i + 1 :]
                        return out
            if time.monotonic() > deadline:
                out, self._backlog = self._backlog, []
                return out
            self._read_some()

    def quiet(self, seconds: float = 0.15) -> list[Frame]:
        """Everything that arrives within ``seconds``."""
        return self.frames(timeout=seconds)

    def request(self, msg: Message, seq: int, timeout: float = 3.0) -> Message:
        """Send and return the message of the first frame carrying ``seq`` (other frames are dropped)."""
        self.send(msg, seq)
        got = self.frames(timeout=timeout, until=lambda f: f.seq == seq)
        if not got or got[-1].seq != seq:
            raise TimeoutError(f"no reply with seq {seq} to {type(msg).__name__} within {timeout} s")
        return got[-1].msg
