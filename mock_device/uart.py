"""The mock module's UART as its firmware uses it: the receive ring, decoding, and the transmit path.

Received bytes wait in a ring of ``RX_BUFFER_BYTES`` − 1 usable bytes while the main loop executes MOVE,
READ or a park; beyond it they are lost (``overruns``, SPEC §5 "Receive buffer"). Each delimited run meets
fault injection before the decoder; decoded frames queue in arrival order for the main loop
(``mainloop.py``), which counts them when it takes them. Frames sent pass fault injection and go out on the
``Wire`` (``wire.py``); a reply is remembered for duplicate suppression (SPEC §2.3).
"""

from __future__ import annotations

from protocol import Frame, FrameError, Message, encode
from protocol.codec import MAX_ENCODED
from protocol.messages import Error, ErrorCode

from .state import ModuleState, _Cached

RX_BUFFER_BYTES = 256  # UART receive ring of the emulated firmware (one slot stays free: 255 usable)
RX_IDLE_CAP_BYTES = 1 << 16  # taken in at once while idle; beyond this a flood is lost (bounded memory)
TX_BUFFER_BYTES = 256  # UART transmit buffer (see wire.py)
DROPPED = frozenset({"cobs", "short", "oversize", "crc"})  # decoder errors dropped silently (SPEC §5)


class Uart(ModuleState):
    """Receive path (ring, decoder, fault injection on the way in) and transmit path of ``MockModule``."""

    # ---- receive path -----------------------------------------------------------------------------------
    def _accept(self, data: bytes) -> None:
        """Put received bytes in the receive buffer, losing what does not fit. Called holding ``_lock``.

        While the firmware executes MOVE, READ or a park it does not empty its 256-byte ring: what waits
        (frames not yet executed, bytes not yet decoded) and what arrives must fit in 255 bytes. Otherwise
        it takes bytes as they come (SPEC §5), so a write of any length is taken in whole."""
        cap = RX_BUFFER_BYTES - 1 if self._rx_limited else RX_IDLE_CAP_BYTES
        room = cap - len(self._rx) - self._pending_bytes - self._held_bytes
        if len(data) > room:
            self.counters.overruns += len(data) - max(room, 0)
            data = data[: max(room, 0)]
        self._rx += data

    def _pump(self) -> None:
        """Decode what has arrived (counting and fault injection happen here, as in the firmware's ISR).
        While the ring is not being read (``_rx_limited``) the bytes that queued no frame stay counted."""
        with self._lock:
            if not self._rx:
                return
            data = bytes(self._rx)
            self._rx.clear()
            limited, queued_before = self._rx_limited, self._pending_bytes
        try:
            self._decode(data)
        finally:
            if limited:
                with self._lock:
                    self._held_bytes += max(0, len(data) - (self._pending_bytes - queued_before))

    def _decode(self, data: bytes) -> None:
        split, decoder, faults = self._split, self._decoder, self.faults
        if not (faults.corrupting or split):  # the usual case: the decoder splits the runs itself
            for item in decoder.feed(data):
                self._receive(item, decoder.last_size)
            return
        split += data  # with faults, each delimited run meets them before the decoder sees it
        while (end := split.find(0)) >= 0:
            run = bytes(split[: end + 1])
            del split[: end + 1]
            for r in faults.on_rx(run):
                for item in decoder.feed(r):
                    self._receive(item, len(r))
        if len(split) > MAX_ENCODED:  # no delimiter in sight: let the decoder drop it as oversize
            for item in decoder.feed(bytes(split)):
                self._receive(item, 0)
            split.clear()

    def _receive(self, item: Frame | FrameError, nbytes: int) -> None:
        """Queue a decoded item in arrival order.

        The STATUS counters count what the main loop has taken in, as the firmware's do (SPEC §4.3): a
        dropped run when the main loop reaches it, a frame when it is taken for execution. So a STATUS
        counts the frames before it and itself, never those behind it in the same write."""
        if isinstance(item, FrameError) and item.reason in DROPPED:
            if not self._pending:
                self._count_dropped(item)
                return
            with self._lock:
                self._pending_bytes += nbytes
            self._pending.append((item, nbytes))  # counted when the main loop gets to it
            return
        with self._lock:
            self._pending_bytes += nbytes
        self._pending.append((item, nbytes))
        if events := self.faults.on_frame_received():
            self._on_events(events)

    def _count_dropped(self, item: FrameError) -> None:
        if item.reason == "crc":
            self.counters.crc_errors += 1
        else:
            self.counters.framing_errors += 1

    def _on_events(self, events: list[str]) -> None:
        for event in events:
            if event == "reset":
                with self._lock:
                    self._reset_armed = True
            elif event == "disconnect":
                link = self._link
                if link is not None:
                    link.disconnect()

    def _pop_pending(self) -> Frame | FrameError:
        item, nbytes = self._pending.popleft()
        with self._lock:
            self._pending_bytes = max(0, self._pending_bytes - nbytes)
        return item

    # ---- transmit path ----------------------------------------------------------------------------------
    def _deliver(self, data: bytes) -> None:
        link = self._link
        if link is None:
            self.bytes_lost += len(data)
            return
        link.write(data)

    def _transmit(self, frame: bytes) -> None:
        events = self.faults.on_frame_sent()
        if events:
            self._on_events(events)
            return  # the frame dies with the reset or the link
        self.counters.frames_tx += 1
        data = self.faults.on_tx(frame)
        if data:
            self._wire.send(data, self.faults.latency_s())

    def _send(self, msg: Message, seq: int) -> bytes:
        frame = encode(msg, seq)
        self._transmit(frame)
        return frame

    def _reply(self, seq: int, req_type: int, msg: Message) -> None:
        """Send the reply to an executed request and remember it for duplicate suppression."""
        self._cache = _Cached(seq, req_type, self._send(msg, seq), self._executing)

    def _refuse(self, seq: int, req_type: int, code: ErrorCode, detail: int = 0) -> None:
        """Answer an executed request with ERROR (cached like any reply)."""
        self._reply(seq, req_type, Error(code=code, ref_type=req_type, ref_seq=seq, detail=detail))

    def _error(self, code: ErrorCode, ref_type: int, ref_seq: int, detail: int = 0) -> None:
        """ERROR for a frame that was not executed (not cached)."""
        self._send(Error(code=code, ref_type=ref_type, ref_seq=ref_seq, detail=detail), ref_seq)
