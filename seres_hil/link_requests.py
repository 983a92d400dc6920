"""Requests of ``Module`` (a mixin): one request and everything that gets it answered.

Each request gets the next sequence number and waits for the reply with the same number; idempotent
requests are re-sent after a timeout (each wait ``backoff`` times longer, at most ``MAX_WAIT_FACTOR`` times
the first), and at once after a reply that failed its CRC. A module reset is noticed here (an unsolicited
HELLO, another ``boot_count``, ``uptime_ms`` going backwards) and what it lost restored; a port that went
away or a link that fell silent is waited for (``reconnect_s``). Times in seconds. Used only by
``seres_hil.link``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

import serial

from protocol import messages as m

from .link_types import DeviceError, DeviceTimeout, Disconnected, Identity, LinkCounters, LinkError, PortError

if TYPE_CHECKING:
    import threading

    import protocol as p

MAX_WAIT_FACTOR = 8.0  # a re-send waits at most this many times ``timeout``
_WRAP_MS = 1 << 32  # uptime_ms is a uint32: it wraps after 49.7 days
_HOUR_MS = 3_600_000

T = TypeVar("T")
_REDONE_BY_CALLER = (m.Move, m.Read)  # after a reset, move() and read() re-establish the pose themselves


class RequestMixin:
    """``Module.request``, reset detection and recovery; the attributes it uses are ``Module``'s."""

    if TYPE_CHECKING:  # what the mixin uses of ``Module`` (seres_hil.link), declared for the type checker
        port: str
        timeout: float  # s
        retries: int
        backoff: float
        reconnect_s: float  # s
        port_provider: Callable[[str], str | None] | None
        counters: LinkCounters
        identity: Identity | None
        _lock: threading.RLock
        _reset_flag: bool
        _crc_seen: bool
        _pose_cdeg: tuple[int, int]
        _boot_count: int | None
        _last_uptime: int | None
        _epoch: int

        def close(self) -> None: ...
        def _notice(self, line: str) -> None: ...
        def _open_port(self) -> None: ...
        def _require_open(self) -> None: ...
        def _next_seq(self) -> int: ...
        def _send(self, msg: m.Message, seq: int) -> None: ...
        def _poll(self, until: float) -> p.Frame | None: ...
        def _hello_once(self, backoff: float | None = None, attempts: int | None = None) -> Identity: ...
        def _restore_config(self) -> None: ...

    # -- reset detection ------------------------------------------------------------------------------------
    def _saw_boot(self, boot_count: int) -> None:
        """An unsolicited HELLO (seq 0): the module booted. Before our first handshake it is just old news."""
        if self._boot_count is not None and boot_count != self._boot_count:
            self._on_reset(boot_count)

    def _note_uptime(self, msg: m.Message) -> None:
        """Check a reply's ``uptime_ms`` against the last one of this boot: going backwards means a reset."""
        u = getattr(msg, "uptime_ms", None)
        if u is None:
            return
        last = self._last_uptime
        wrapped = last is not None and last > _WRAP_MS - _HOUR_MS and u < _HOUR_MS
        if last is not None and u < last and not wrapped:
            self._on_reset(None)
        self._last_uptime = u

    def _on_reset(self, boot_count: int | None) -> None:
        """The module rebooted: its settings, its pose (homed to 0°, 0°) and any sweep are gone."""
        self.counters.resets_seen += 1
        self._epoch += 1
        self._reset_flag = True
        self._boot_count = boot_count  # None: seen in the uptime, the next HELLO tells the boot count
        self._last_uptime = None
        self._pose_cdeg = (0, 0)
        how = f"boot {boot_count}" if boot_count is not None else "its uptime went backwards"
        self._notice(f"{self.port}: the module reset ({how}); restoring its settings and pose, continuing")

    def _after_reset(self) -> None:
        """Handshake again if the boot count is unknown, and restore the settings we had made."""
        self._reset_flag = False
        if self._boot_count is None:
            self._call(lambda: self._hello_once())
        self._restore_config()

    def _boot_unchanged(self) -> bool:
        """Prove with a HELLO that the module has not rebooted since the current pose was reached."""
        self.counters.boot_checks += 1
        epoch = self._epoch
        self._call(lambda: self._hello_once())
        if self._reset_flag:
            self._after_reset()
        return self._epoch == epoch

    # -- requests -------------------------------------------------------------------------------------------
    def request(self, msg: m.Message, extra_s: float = 0.0, reply: tuple[type, ...] | None = None) -> m.Message:
        """Send one request and return its reply. Idempotent requests are retried; ERROR raises.

        Every failure of the port or the link comes out as a ``LinkError`` (never a raw pyserial error).
        """
        with self._lock:
            for _ in range(self.retries + 2):
                epoch = self._epoch
                out = self._call(lambda: self._request_once(msg, extra_s, reply))
                if isinstance(msg, m.HelloRequest):
                    return out
                if self._reset_flag:
                    self._after_reset()  # the module rebooted meanwhile: restore our settings
                if self._epoch == epoch or type(msg) in _REDONE_BY_CALLER or type(msg) not in m.IDEMPOTENT:
                    return out
                # the reply may come from the rebooted module before its settings were restored: ask again
            return out

    def _request_once(
        self,
        msg: m.Message,
        extra_s: float,
        reply: tuple[type, ...] | None,
        attempts: int | None = None,
        backoff: float | None = None,
    ) -> m.Message:
        """One request: send, wait, re-send after each timeout (waits growing by ``backoff``). A frame that
        fails its CRC while we wait may have been the reply: it is asked for again at once (at most
        ``retries`` times per request, besides the timed re-sends)."""
        self._require_open()
        seq = self._next_seq()
        if attempts is None:
            attempts = 1 + (self.retries if type(msg) in m.IDEMPOTENT else 0)
        factor = self.backoff if backoff is None else backoff
        name = type(msg).__name__
        wait, waited, timed_out, early = self.timeout, 0.0, 0, 0
        while True:
            self._send(msg, seq)
            t0 = time.monotonic()
            deadline = t0 + wait + extra_s
            while (frame := self._poll(deadline)) is not None:
                stream_frame = isinstance(frame.msg, (m.Sample, m.Done)) and not (reply and type(frame.msg) in reply)
                if frame.seq != seq or stream_frame:
                    self.counters.stale_frames += frame.seq != 0
                    continue
                if isinstance(frame.msg, m.Error):
                    raise self._device_error(frame.msg, name)
                if reply and not isinstance(frame.msg, reply):
                    self.counters.other_errors += 1
                    continue
                self._note_uptime(frame.msg)
                return frame.msg
            waited += time.monotonic() - t0
            if self._crc_seen and time.monotonic() < deadline and attempts > 1 and early < self.retries:
                early += 1  # a corrupted frame, perhaps the reply: ask again at once
            else:
                self.counters.timeouts += 1
                timed_out += 1
                if timed_out >= attempts:
                    break
                wait = min(wait * factor, self.timeout * MAX_WAIT_FACTOR)
            self.counters.retries += 1
        raise DeviceTimeout(
            f"{self.port}: no reply to {name} after {attempts} attempt{'s' * (attempts > 1)} ({waited:.2f} s in all)"
        )

    def _device_error(self, err: m.Error, name: str) -> DeviceError:
        try:
            code = m.ErrorCode(err.code).name
        except ValueError:
            code = f"code {err.code}"
        return DeviceError(f"{self.port}: module refused {name}: {code} (detail {err.detail})", err.code, err.detail)

    def _call(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` (one request with its re-sends). If the port goes away or the link stays silent, wait
        up to ``reconnect_s`` for it (once the handshake has been made) and run ``fn`` again, a few times
        at most. Raw pyserial and OS errors always come out as ``Disconnected``."""
        for _ in range(4):
            try:
                return fn()
            except (serial.SerialException, OSError) as e:
                if self.reconnect_s <= 0 or self.identity is None:
                    raise Disconnected(f"{self.port}: connection lost ({e})") from None
                self.reconnect()
            except DeviceTimeout as e:
                if self.reconnect_s <= 0 or self.identity is None:
                    raise
                self._ride_out_silence(str(e))
        try:
            return fn()
        except (serial.SerialException, OSError) as e:
            raise Disconnected(f"{self.port}: connection lost ({e})") from None

    def _ride_out_silence(self, reason: str) -> None:
        """The link is silent: probe with HELLO at growing intervals until the module answers (then restore
        what a reset lost) or ``reconnect_s`` passes (DeviceTimeout)."""
        self.counters.outages += 1
        what = reason.split(": ", 1)[-1]
        self._notice(f"{self.port}: {what}; waiting up to {self.reconnect_s:g} s for the module to answer")
        deadline = time.monotonic() + self.reconnect_s
        wait = self.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeout(
                    f"{self.port}: the link stayed silent ({what}, then nothing for "
                    f"{self.reconnect_s:g} s more; is the module powered and connected? "
                    "--reconnect-s waits longer)"
                )
            try:
                self._hello_once(attempts=1)  # the boot count tells whether the module reset meanwhile
                break
            except DeviceTimeout:
                wait = min(wait * self.backoff, self.timeout * MAX_WAIT_FACTOR)
                time.sleep(max(0.0, min(wait - self.timeout, deadline - time.monotonic())))
            except (serial.SerialException, OSError):
                self.reconnect()  # the port went away too: reconnect() handshakes and restores
                return
        if self._reset_flag:
            self._after_reset()
        self._notice(f"{self.port}: answering again, continuing")

    def reconnect(self) -> None:
        """Re-open the port (same path, or one from ``port_provider``) and handshake again.

        Waits up to ``reconnect_s``. Refuses a different module (another module id). A module that reset
        meanwhile (another boot count) gets its settings back, and its pose is re-established by the next
        ``read``.
        """
        old_id = self.identity.module_id if self.identity else None
        self.close()
        self._notice(f"{self.port}: connection lost; waiting up to {self.reconnect_s:g} s for it to come back")
        deadline = time.monotonic() + self.reconnect_s
        last = "not tried"
        while time.monotonic() < deadline:
            try:
                self._open_port()
                self._hello_once(backoff=1.0)
                break
            except (PortError, DeviceTimeout, serial.SerialException, OSError) as e:
                last = str(e)
                self.close()
                if self.port_provider is not None:
                    new = self.port_provider(self.port)
                    if new:
                        self.port = new
                time.sleep(0.05)
        else:
            raise Disconnected(f"{self.port}: connection lost and not back after {self.reconnect_s:.1f} s ({last})")
        self.counters.reconnects += 1
        if old_id is not None and self.identity and self.identity.module_id != old_id:
            raise LinkError(f"{self.port}: reconnected to module {self.identity.module_id}, expected {old_id}")
        self._reset_flag = False
        self._restore_config()
        self._notice(f"{self.port}: back, continuing")
