"""The main loop of the mock module's firmware: boot, wait, receive, and dispatch one request at a time.

One firmware thread runs ``_run``: it boots (settings, counters, pose and sweep forgotten, servos homed,
HELLO with seq 0 once a link is attached), then answers what arrives, oldest first. ``_wait`` lets virtual
time pass while a request executes: during a sweep it serves the link (only ``BUSY_OK`` requests are
executed, anything else gets ERROR BUSY); during MOVE, READ or a park bytes wait in the receive ring.
``_dispatch`` applies duplicate suppression (SPEC §2.3) and answers bad frames (SPEC §5) before it hands a
request to its handler (``info_requests.py``, ``motion_requests.py``, ``onboard.py``).
"""

from __future__ import annotations

import sys
import traceback

from protocol import BY_TYPE, PROTOCOL_VERSION, Decoder, Frame, FrameError
from protocol.messages import Abort, CapabilitiesRequest, ErrorCode, HelloRequest, Ping, StatusRequest, Sweep

from .onboard import STREAMING_TYPE as LOCATE_TYPE
from .state import DEFAULT_ADC_AVERAGING, Counters, _Reset, _Stop
from .uart import DROPPED, Uart

BUSY_OK = frozenset({HelloRequest.TYPE, Ping.TYPE, StatusRequest.TYPE, Abort.TYPE, CapabilitiesRequest.TYPE})
OPTIONAL_TYPES = range(0x10, 0x20)  # on-board computation, SPEC §9: NOT_SUPPORTED here


class MainLoop(Uart):
    """The firmware thread of ``MockModule``: boot, the idle loop, the waits, and dispatch."""

    # ---- firmware main loop -----------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            try:
                self._boot()
                while True:
                    self._idle_step()
            except _Reset:
                continue
            except _Stop:
                return
            except Exception:  # noqa: BLE001 - a watchdog reboot, never a silently dead thread
                self.watchdog_resets += 1
                print("mock_device: internal error, rebooting:\n" + traceback.format_exc(), file=sys.stderr)

    def _boot(self) -> None:
        self.boot_count = (self.boot_count + 1) & 0xFFFF
        self._boot_at = self.clock.now()
        self.counters = Counters()
        self.averaging = DEFAULT_ADC_AVERAGING
        self.servos.reset_settings()
        self._cache = None
        self._sweep = None
        self._last_sweep = None
        self._wire.clear()
        now = self.clock.now()
        self._sleep(self.servos.command(0.0, 0.0, now) - now)  # home the servos; the UART is not up yet
        receive = getattr(self._link, "receive", None)
        if receive is not None:  # what a polled link got while booting is lost: the UART was off
            for _ in range(64):  # bounded, should a host never pause
                if not receive(0.0):
                    break
        with self._lock:
            self._rx.clear()
            self._pending_bytes = 0
            self._reset_armed = False
            self._rx_limited = False
            self._held_bytes = 0
        self._decoder = Decoder()
        self._split.clear()
        self._pending.clear()
        self._hello_pending = True
        self._hello_sent.clear()

    def _idle_step(self) -> None:
        """Answer one thing that has arrived; if nothing has, wait for input and answer what it brings."""
        if not self._answer_one():
            self._block(0.5)
            self._answer_one()

    def _answer_one(self) -> bool:
        """Take in what has arrived (the receive happens in the wait) and answer one thing: the boot HELLO
        first, then the oldest pending request. False if there was nothing to answer."""
        self._service(busy=False, receive=False)
        if self._hello_pending and self._link is not None:
            self._hello_pending = False
            self._send(self._hello(), 0)
            self._hello_sent.set()
            return True
        if self._pending:
            self._dispatch(self._pop_pending(), busy=False)
            return True
        return False

    def _block(self, timeout: float) -> None:
        """Wait up to ``timeout`` real seconds for input, a stop, a reset or a new link; a polled link's
        bytes are received here."""
        with self._lock:
            if self._rx or self._stopping or self._reset_armed:
                return
            if not hasattr(self._link, "receive"):
                self._cond.wait(timeout)
                return
        self._poll_link(timeout)  # stop(), reset() and attach() wake it

    def _poll_link(self, timeout: float) -> None:
        """Receive from a polled link, waiting at most ``timeout`` real seconds (nothing for a pushing one)."""
        receive = getattr(self._link, "receive", None)
        if receive is not None and (data := receive(timeout)):
            with self._lock:  # only this thread waits on _cond: no notify, no wake
                self._accept(data)

    def _service(self, busy: bool, receive: bool = True) -> None:
        """Receive what has arrived; while busy, also answer it. Unwinds on stop or reset."""
        if receive:
            self._poll_link(0.0)
        self._pump()
        with self._lock:
            if self._stopping:
                raise _Stop
            if self._reset_armed:
                self._reset_armed = False
                raise _Reset
        if busy:
            while self._pending:
                self._dispatch(self._pop_pending(), busy=True)

    def _wait(self, seconds: float, busy: bool) -> None:
        """Let ``seconds`` of virtual time pass. Busy (a sweep): serve frames meanwhile, and return early
        when an ABORT stops the sweep. Not busy (MOVE, READ, park): bytes wait in the receive buffer."""
        self._service(busy)
        if seconds <= 0 or self._aborting():
            return
        if not busy:
            with self._lock:
                self._rx_limited = True
        try:
            if self.clock.instant:
                self.clock.advance(seconds)
                self._service(busy)
                return
            end = self.clock.now() + seconds
            while (remaining := end - self.clock.now()) > 0:
                self._block(self.clock.real_seconds(remaining))
                self._service(busy, receive=False)
                if self._aborting():
                    return
        finally:
            if not busy:
                with self._lock:
                    self._rx_limited = False
                    self._held_bytes = 0  # the main loop empties the ring as soon as it reads it again

    def _aborting(self) -> bool:
        """A running sweep has been told to stop (and is not yet parking)."""
        sweep = self._sweep
        return sweep is not None and bool(sweep.aborts) and not sweep.stopping

    def _sleep(self, seconds: float) -> None:
        """Let virtual time pass without receiving anything (the UART is off). Unwinds only on stop."""
        if seconds <= 0:
            return
        if self.clock.instant:
            self.clock.advance(seconds)
            return
        end = self.clock.now() + seconds
        while (remaining := end - self.clock.now()) > 0:
            with self._lock:
                if self._stopping:
                    raise _Stop
                self._cond.wait(self.clock.real_seconds(remaining))

    # ---- dispatch ---------------------------------------------------------------------------------------
    def _dispatch(self, item: Frame | FrameError, busy: bool) -> None:
        if isinstance(item, FrameError):
            if item.reason in DROPPED:
                self._count_dropped(item)
                return
            self.counters.frames_rx += 1
            self._answer_bad_frame(item)
            return
        self.counters.frames_rx += 1
        seq, msg = item.seq, item.msg
        t = msg.TYPE
        if t >= 0x80:
            self.counters.unknown_types += 1
            self._error(ErrorCode.UNKNOWN_TYPE, t, seq)
            return
        if t in (Sweep.TYPE, LOCATE_TYPE) and self._last_sweep == (seq, msg):
            return  # a duplicate of the last SWEEP started, running or done: ignored (SPEC §2.3)
        sweep = self._sweep
        if sweep is not None and t == Abort.TYPE and seq in sweep.aborts:
            return  # a duplicate of an ABORT already noted: its ACK follows the park
        cached = self._cache
        if cached is not None and cached.seq == seq and cached.type == t and cached.request in (None, msg):
            if cached.reply is not None:
                self._transmit(cached.reply)
            return
        if busy and t not in BUSY_OK:
            self._error(ErrorCode.BUSY, t, seq)
            return
        self._executing = msg
        self._handlers[t](seq, msg)

    def _answer_bad_frame(self, e: FrameError) -> None:
        t, seq = e.type or 0, e.seq or 0
        if e.reason == "version":
            self._error(ErrorCode.BAD_VERSION, t, seq, PROTOCOL_VERSION)
        elif e.reason == "unknown_type" and t in OPTIONAL_TYPES:
            self._error(ErrorCode.NOT_SUPPORTED, t, seq)
        elif e.reason == "unknown_type" or (e.reason == "length" and t >= 0x80):
            self.counters.unknown_types += 1
            self._error(ErrorCode.UNKNOWN_TYPE, t, seq)
        elif e.reason == "length":
            self._error(ErrorCode.BAD_LENGTH, t, seq, BY_TYPE[t].struct().size)
