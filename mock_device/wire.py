"""The mock's output path: a small UART transmit buffer, wire time at a baud rate, and added latency.

    firmware --send()--> TX buffer (bounded) --UART at `baud`--> latency line (delay/jitter) --> sink

* **TX buffer.** ``send()`` blocks while the bytes waiting to be transmitted exceed ``buffer_bytes``, as a
  firmware blocks on a full UART buffer. This back-pressure keeps a sweep in step with the wire, so an
  ABORT lands within a point or two even at ``time_scale=0``.
* **Wire time.** With ``baud > 0`` each byte takes 10 bits of *real* time (8N1), independent of the
  mock's ``time_scale``. A chunk reaches the sink when its last byte would have arrived. Transmission is
  scheduled back to back from the end of the previous chunk, so a stream with frames waiting has no gaps
  and reaches the full wire rate. ``baud = 0`` means no wire time.
* **Latency.** Each chunk may carry extra latency (real seconds); it is added after transmission and
  never reorders chunks.

One thread (started when first needed) runs the UART and the latency line and calls the sink. With no baud
rate and no latency, and nothing in flight, ``send`` calls the sink directly instead (one thread hop less).
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable

BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit


class Wire:
    """Paced, delayed delivery of output bytes to ``sink``. Thread-safe ``send``; ``close`` to stop."""

    def __init__(self, sink: Callable[[bytes], None], baud: int = 0, buffer_bytes: int = 256) -> None:
        if baud < 0:
            raise ValueError(f"baud must be >= 0, got {baud}")
        self._sink = sink
        self.baud = int(baud)
        self.buffer_bytes = int(buffer_bytes)
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)  # waits and notifies; `with self._lock` to hold it
        self._tx: deque[tuple[bytes, float, float]] = deque()  # waiting for the UART: (data, latency_s, queued_at)
        self._tx_bytes = 0
        self._line: deque[tuple[float, bytes]] = deque()  # transmitted, in flight: (release_time, data)
        self._uart: tuple[bytes, float, float] | None = None  # (data, latency_s, done_time)
        self._last_done = 0.0
        self._last_release = 0.0
        self._delivering = False  # the wire thread is handing a chunk to the sink (outside the lock)
        self._closed = False
        self.bytes_sent = 0
        self.bytes_failed = 0  # bytes the sink raised on (lost)
        self._sink_failed = False
        self._thread: threading.Thread | None = None  # started by the first send

    def byte_seconds(self, n: int) -> float:
        """Wire time of ``n`` bytes, real seconds (0 without a baud rate)."""
        return n * BITS_PER_BYTE / self.baud if self.baud > 0 else 0.0

    def send(self, data: bytes, latency_s: float = 0.0) -> None:
        """Queue bytes for transmission; blocks while the TX buffer is full. Dropped after ``close``."""
        if not data:
            return
        with self._lock:
            direct = (self.baud == 0 and latency_s <= 0 and not self._closed and not self._delivering
                      and not self._tx and self._uart is None and not self._line)  # fmt: skip
        if direct:  # nothing to emulate and nothing in flight: skip the thread hop (order is kept)
            self._deliver(bytes(data))
            return
        with self._lock:
            while not self._closed and self._tx_bytes > 0 and self._tx_bytes + len(data) > self.buffer_bytes:
                self._cond.wait(0.1)
            if self._closed:
                return
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="mock-wire", daemon=True)
                self._thread.start()
            self._tx.append((bytes(data), latency_s, time.monotonic()))
            self._tx_bytes += len(data)
            self._cond.notify_all()

    def clear(self) -> None:
        """Forget everything not yet delivered (a module reset empties its UART buffer)."""
        with self._lock:
            self._tx.clear()
            self._tx_bytes = 0
            self._cond.notify_all()

    def idle(self) -> bool:
        """True when nothing is queued, on the wire or in flight."""
        with self._lock:
            return not self._tx and self._uart is None and not self._line and not self._delivering

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while True:
            deliver: bytes | None = None
            with self._lock:
                self._delivering = False
                if self._closed:
                    return
                now = time.monotonic()
                if self._uart is None and self._tx:
                    data, latency, queued_at = self._tx.popleft()
                    self._tx_bytes -= len(data)
                    start = max(queued_at, self._last_done)  # back to back if it was waiting (no wake-up gap)
                    self._uart = (data, latency, start + self.byte_seconds(len(data)))
                    self._cond.notify_all()  # room in the TX buffer
                if self._uart is not None and self._uart[2] <= now:
                    data, latency, done = self._uart
                    self._uart = None
                    self._last_done = done
                    release = max(done + latency, self._last_release)
                    self._last_release = release
                    self._line.append((release, data))
                    continue
                if self._line and self._line[0][0] <= now:
                    deliver = self._line.popleft()[1]
                    self._delivering = True  # until the next turn: send() must not overtake it
                else:
                    wake = [t for t in (self._uart[2] if self._uart else None,
                                        self._line[0][0] if self._line else None) if t is not None]  # fmt: skip
                    self._cond.wait(min(wake) - now if wake else None)
                    continue
            self._deliver(deliver)

    def _deliver(self, data: bytes) -> None:
        try:
            self._sink(data)
            self.bytes_sent += len(data)
        except Exception as e:  # noqa: BLE001 - a broken sink must not kill the wire; count and say so once
            self.bytes_failed += len(data)
            if not self._sink_failed:
                self._sink_failed = True
                print(f"mock_device: output lost, the transport failed: {e!r}", file=sys.stderr)
