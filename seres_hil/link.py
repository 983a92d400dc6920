"""The host side of the link: open a port, handshake, and drive the module (``Module``).

``Module`` opens anything pyserial opens — a device path (``/dev/ttyUSB0``), ``socket://host:port``,
``rfc2217://``, ``loop://`` and our in-process ``mock://`` — and talks protocol v1 (``protocol/SPEC.md``):

* every request gets the next sequence number and waits for the reply with the same number;
* the retry policy: idempotent requests are re-sent with the same seq after a timeout (``timeout``
  seconds, then each wait ``backoff`` times longer, at most ``MAX_WAIT_FACTOR`` times the first), up to
  ``retries`` times; a reply that arrives corrupted (CRC error) is asked for again at once. The module
  suppresses duplicates, so a re-sent MOVE moves once;
* when a port goes away, or the link falls silent (no reply to any re-send), it waits up to
  ``reconnect_s`` seconds for it to come back (probing with HELLO, at growing intervals), then carries on;
* a module reset is noticed by the unsolicited HELLO it sends at boot, by a HELLO with another
  ``boot_count``, or by ``uptime_ms`` going backwards in a reply; its settings are then restored;
* a reading is *proven* to come from the pose it is reported with (``Module.read``): it is accepted only if
  no reset was seen since that pose's MOVE and, when anything went wrong on the link in between, a HELLO
  shows the same ``boot_count`` as before the MOVE. Otherwise the MOVE and the READ are done again;
* a sweep's SAMPLE stream is checked point by point against the plan: a gap (lost frame), a module reset or
  a disconnect stops the stream, and the sweep is re-issued from the first missing point, so the caller sees
  every point exactly once, in order, each with the pose the module reported for it.

Degrees in, degrees out; ADC counts as integers. The host never learns anything the wire does not carry.
"""

from __future__ import annotations

import math
import os
import random
import select
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import BinaryIO, TypeVar

import numpy as np
import serial

import protocol as p
from protocol import messages as m

from .link_sweep import SweepMixin
from .link_types import (
    DeviceError,
    DeviceTimeout,
    Disconnected,
    HandshakeError,
    Identity,
    LinkCounters,
    LinkError,
    ModuleBusy,
    PortError,
    Pose,
    Reading,
    ResetStorm,
    SweepAborted,
    SweepPoint,
    available_ports,
    cdeg_to_deg,
    deg_to_cdeg,
    port_error,
)

__all__ = [
    "DeviceError", "DeviceTimeout", "Disconnected", "HandshakeError", "Identity", "LinkCounters", "LinkError",
    "Module", "ModuleBusy", "Pose", "PortError", "Reading", "ResetStorm", "SweepAborted", "SweepPoint",
    "available_ports", "cdeg_to_deg", "deg_to_cdeg", "port_error",
]  # fmt: skip

DEFAULT_TIMEOUT_S = 0.25
DEFAULT_RETRIES = 5
DEFAULT_BACKOFF = 1.5
MAX_WAIT_FACTOR = 8.0  # a re-send waits at most this many times ``timeout``
DEFAULT_RECONNECT_S = 10.0  # the commands' default (the library's is 0: fail at once)
ON_BUSY = ("refuse", "abort", "ignore")
DEFAULT_SPEED_CDEG_S = 20000
DEFAULT_SETTLE_MS = 30
POLL_S = 0.02  # longest a read blocks before the deadline is checked again
POLL_MS = round(POLL_S * 1000)
_WRAP_MS = 1 << 32  # uptime_ms is a uint32: it wraps after 49.7 days
_HOUR_MS = 3_600_000

T = TypeVar("T")
_REDONE_BY_CALLER = (m.Move, m.Read)  # after a reset, move() and read() re-establish the pose themselves

if "mock_device" not in serial.protocol_handler_packages:
    # lets serial_for_url open mock:// URLs; pyserial imports mock_device.protocol_mock only when asked.
    serial.protocol_handler_packages.append("mock_device")


# --- the module -----------------------------------------------------------------------------------------
class Module(SweepMixin):
    """A SeReS module on a port. Use as a context manager: it opens the port and handshakes.

    ``port``: a path or pyserial URL (``SERES_PORT`` is the CLI's default). The retry policy: ``timeout``,
    the first wait for a reply in seconds (motion and sampling time are added per request); ``retries``,
    re-sends of idempotent requests; ``backoff``, how much longer each re-send waits than the one before;
    ``reconnect_s``, how long a port that went away or a link that fell silent may take to come back
    (0 = fail at once). ``port_provider``: called with the old port when the port stays away, may return a
    new path. ``capture``: a file to which every received byte is appended, for ``seres-hil monitor``.
    ``on_busy``: what the handshake does when the module is still running a sweep nobody reads (a host was
    killed mid-sweep): ``refuse`` (raise ``ModuleBusy``, which says how to take it over), ``abort`` (abort
    it, park the servos and say so through ``on_notice``) or ``ignore`` (for status and abort commands).
    ``on_notice``: called with a one-line message when the link is lost or silent and a wait begins, when it
    is back, when the module reset, and when a stale sweep is aborted (the default says nothing).
    """

    def __init__(
        self,
        port: str,
        timeout: float = DEFAULT_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
        baudrate: int = 115200,
        reconnect_s: float = 0.0,
        port_provider: Callable[[str], str | None] | None = None,
        capture: str | None = None,
        backoff: float = DEFAULT_BACKOFF,
        on_busy: str = "refuse",
        on_notice: Callable[[str], None] | None = None,
    ):
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout {timeout} s must be a finite number > 0")
        if not 0 <= retries <= 100:
            raise ValueError(f"retries {retries} must be 0..100")
        if not (math.isfinite(backoff) and 1.0 <= backoff <= 10.0):
            raise ValueError(f"backoff {backoff} must be 1..10")
        if not (math.isfinite(reconnect_s) and reconnect_s >= 0):
            raise ValueError(f"reconnect_s {reconnect_s} s must be a finite number >= 0")
        if on_busy not in ON_BUSY:
            raise ValueError(f"on_busy {on_busy!r} is not one of {', '.join(ON_BUSY)}")
        self.port = port
        self.timeout = timeout
        self.retries = retries
        self.backoff = backoff
        self.baudrate = baudrate
        self.reconnect_s = reconnect_s
        self.port_provider = port_provider
        self.capture = capture  # append every received byte to this file (replay with `seres-hil monitor`)
        self.on_busy = on_busy
        self.on_notice = on_notice
        self._capture_fh: BinaryIO | None = None
        self.counters = LinkCounters()
        self.identity: Identity | None = None
        self.stale_sweep = False  # the handshake found the module running a sweep (and, with abort, ended it)
        self.speed_cdeg_s = DEFAULT_SPEED_CDEG_S
        self.settle_ms = DEFAULT_SETTLE_MS
        self.adc_averaging = 1
        self._ser: serial.SerialBase | None = None
        self._fd: int | None = None  # a local tty's descriptor, read and written directly
        self._poller: select.poll | None = None  # waits for self._fd to be readable
        self._dec = p.Decoder()
        # start the numbering at random, so a new host process does not replay a dead one's sequence numbers
        self._seq = int.from_bytes(os.urandom(2), "little") % 0xFFFF
        self._pose_cdeg: tuple[int, int] = (0, 0)  # the last reported pose
        self._commanded: tuple[int, int] | None = None  # the pose the caller asked for (cdeg)
        self._lock = threading.RLock()  # one request at a time, whoever calls
        self._pending: list[p.Frame] = []
        self._config_applied: dict[int, int] = {}
        self._abort_event = threading.Event()
        self._reset_flag = False  # a reset was seen; settings not yet restored
        self._needs_reconnect = False
        self._crc_seen = False
        # reset detection: the boot we talk to (None = not known yet), the last uptime of that boot, and an
        # epoch counting the resets seen; a pose belongs to the epoch of its MOVE
        self._boot_count: int | None = None
        self._last_uptime: int | None = None
        self._epoch = 0
        self._pose_epoch = 0
        self._clean_since = 0  # counters.anomalies() when the pose's MOVE began (or its boot was last proven)

    # -- lifecycle --------------------------------------------------------------------------------------
    def open(self, handshake: bool = True) -> Module:
        """Open the port and (by default) handshake; on any failure the port is closed again."""
        self._open_port()
        try:
            if handshake:
                with self._lock:
                    self._call(lambda: self._hello_once(backoff=1.0))
                    self._read_config()
        except Disconnected as e:
            self.close()
            raise port_error(
                self.port,
                f"busy? the connection closed during the handshake "
                f"({str(e).rsplit('(', 1)[-1].rstrip(')')}); a module serves one host at a time, "
                "is another one connected?",
            ) from None
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        if self._capture_fh is not None:
            self._capture_fh.close()
            self._capture_fh = None
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass  # a port that already went away
            finally:
                self._ser = None

    def __enter__(self) -> Module:
        return self if self.is_open else self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._ser is not None and self._ser.is_open

    def _notice(self, line: str) -> None:
        if self.on_notice is not None:
            self.on_notice(line)

    def _open_port(self) -> None:
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=POLL_S, exclusive=True)
        except ValueError as e:  # bad URL or parameters
            raise port_error(self.port, str(e)) from None
        except (serial.SerialException, OSError) as e:
            reason = str(e)
            en = getattr(e, "errno", None) or (e.args[0] if e.args and isinstance(e.args[0], int) else None)
            if "No such file" in reason or en == 2:
                reason = "no such device"
            elif "Permission denied" in reason or en == 13:
                reason = "permission denied (is your user in the dialout group?)"
            elif "busy" in reason.lower() or "lock" in reason.lower():
                reason = f"busy (another program has it open: {reason})"
            raise port_error(self.port, reason) from None
        self._dec = p.Decoder()
        self._pending.clear()
        if self.capture and self._capture_fh is None:
            try:
                self._capture_fh = open(self.capture, "ab", buffering=0)
            except OSError as e:
                self._ser.close()
                self._ser = None
                raise PortError(f"{self.capture}: cannot write the capture file: {e.strerror}") from None
        fd = getattr(self._ser, "fd", None)
        self._fd = fd if type(self._ser) is serial.Serial and isinstance(fd, int) else None
        if self._fd is not None:
            self._poller = select.poll()
            self._poller.register(self._fd, select.POLLIN)

    # -- framing ------------------------------------------------------------------------------------------
    def _require_open(self) -> None:
        """Raise LinkError if the port is closed (e.g. closed by another thread at shutdown)."""
        if self._ser is None:
            raise LinkError(f"{self.port}: port is not open")

    def _next_seq(self) -> int:
        self._seq = self._seq % 0xFFFF + 1  # 1..65535, never 0
        return self._seq

    def _send(self, msg: m.Message, seq: int) -> None:
        self._require_open()
        assert self._ser is not None
        # a leading delimiter ends any half frame left in the module's receiver (noise, an overrun), so it
        # can never swallow this request (SPEC §2: empty runs are ignored)
        data = b"\x00" + p.encode(msg, seq)
        if self._fd is not None:  # a local tty: write directly (pyserial adds a select per write)
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(self._fd, view) :]
            except BlockingIOError:
                self._ser.write(bytes(view))
            except OSError as e:
                raise serial.SerialException(f"write failed: {e}") from None
        else:
            self._ser.write(data)
        self.counters.frames_tx += 1

    def _poll(self, until: float) -> p.Frame | None:
        """The next good frame received before the monotonic deadline ``until``, or None. Also None as soon
        as a frame fails its CRC (``_crc_seen`` says so): that may have been the reply, so ask again."""
        if self._pending:
            return self._pending.pop(0)
        self._require_open()
        self._crc_seen = False
        while True:
            if time.monotonic() >= until:
                return None
            # the port's read timeout stays at POLL_S: setting it per call would reconfigure the tty each time
            chunk = self._read_chunk()
            if not chunk:
                continue
            if self._capture_fh is not None:
                self._capture_fh.write(chunk)
            for item in self._dec.feed(chunk):
                if isinstance(item, p.FrameError):
                    if item.reason == "crc":
                        self.counters.crc_errors += 1
                        self._crc_seen = True
                    elif item.reason in ("cobs", "short", "oversize"):
                        self.counters.framing_errors += 1
                    else:
                        self.counters.other_errors += 1
                    continue
                self.counters.frames_rx += 1
                if item.seq == 0 and isinstance(item.msg, m.Hello):
                    self._saw_boot(item.msg.boot_count)
                self._pending.append(item)
            if self._pending:
                return self._pending.pop(0)
            if self._crc_seen:
                return None

    def _read_chunk(self) -> bytes:
        """Whatever has arrived, waiting at most POLL_S. Raises SerialException if the port went away."""
        if self._fd is not None:  # a local tty: one poll and one read, no per-byte syscalls
            assert self._poller is not None
            if not self._poller.poll(POLL_MS):
                return b""
            try:
                data = os.read(self._fd, 4096)
            except OSError as e:
                raise serial.SerialException(f"read failed: {e}") from None
            if not data:
                raise serial.SerialException("device disconnected (read returned nothing)")
            return data
        self._require_open()
        assert self._ser is not None
        # every pyserial port class defines in_waiting; SerialBase (serial_for_url's declared type) does not
        waiting = self._ser.in_waiting  # type: ignore[attr-defined]
        return self._ser.read(waiting if waiting else 1)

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

    # -- API ---------------------------------------------------------------------------------------------------
    def hello(self) -> Identity:
        """Handshake: check protocol version and schema hash; return the module's identity."""
        with self._lock:
            return self._call(lambda: self._hello_once())

    def _hello_once(self, backoff: float | None = None, attempts: int | None = None) -> Identity:
        h = self._request_once(m.HelloRequest(p.PROTOCOL_VERSION), 0.0, (m.Hello,), attempts, backoff)
        assert isinstance(h, m.Hello)
        if h.protocol_version != p.PROTOCOL_VERSION:
            raise HandshakeError(
                f"{self.port}: module speaks protocol v{h.protocol_version}, this host speaks v{p.PROTOCOL_VERSION}"
            )
        if h.schema_hash != p.SCHEMA_HASH:
            raise HandshakeError(
                f"{self.port}: module schema hash 0x{h.schema_hash:08X} differs from the host's 0x{p.SCHEMA_HASH:08X}"
                " (firmware and host built from different protocol definitions)"
            )
        self.identity = Identity(
            protocol_version=h.protocol_version,
            schema_hash=h.schema_hash,
            firmware=f"{h.fw_major}.{h.fw_minor}.{h.fw_patch}",
            module_id=h.module_id,
            adc_bits=h.adc_bits,
            yaw_limits=(cdeg_to_deg(h.yaw_min_cdeg), cdeg_to_deg(h.yaw_max_cdeg)),
            pitch_limits=(cdeg_to_deg(h.pitch_min_cdeg), cdeg_to_deg(h.pitch_max_cdeg)),
            dock_faces=h.dock_faces,
            boot_count=h.boot_count,
        )
        if self._boot_count is None:
            self._boot_count = h.boot_count
        elif h.boot_count != self._boot_count:
            self._on_reset(h.boot_count)
        return self.identity

    def _read_config(self) -> None:
        """Learn the pose and what the timeouts depend on (servo speed, settle time, ADC averaging); deal
        with a sweep left running (``on_busy``)."""
        st = self.request(m.StatusRequest(), reply=(m.Status,))
        assert isinstance(st, m.Status)
        self._pose_cdeg = (st.yaw_cdeg, st.pitch_cdeg)
        if st.busy:
            self.stale_sweep = True
            if self.on_busy == "refuse":
                raise ModuleBusy(
                    f"{self.port}: the module is still running a sweep that no host is reading (one was killed "
                    "or stopped mid-sweep); nothing was changed. Add --take-over to abort that sweep and go on, "
                    f"or run: seres-hil abort --port {self.port}"
                )
            if self.on_busy == "ignore":
                self._notice(
                    f"{self.port}: the module is still running a sweep that no host reads (a killed "
                    "host's?); `seres-hil abort` or --take-over ends it"
                )
                return
            self._notice(
                f"{self.port}: the module was still running a sweep left by an earlier host; "
                "aborting it and parking the servos (--take-over)"
            )
            self.abort()
            st = self.request(m.StatusRequest(), reply=(m.Status,))
            assert isinstance(st, m.Status)
            self._pose_cdeg = (st.yaw_cdeg, st.pitch_cdeg)
        try:
            self.speed_cdeg_s = self.config_get(m.ConfigKey.SERVO_SPEED)
            self.settle_ms = self.config_get(m.ConfigKey.SETTLE_MS)
            self.adc_averaging = self.config_get(m.ConfigKey.ADC_AVERAGING)
        except DeviceError:
            pass
        self._commanded = self._pose_cdeg
        self._pose_epoch, self._clean_since = self._epoch, self.counters.anomalies()

    def _restore_config(self) -> None:
        for key, value in self._config_applied.items():
            self.request(m.ConfigSet(key, value), reply=(m.Config,))

    def ping(self) -> float:
        """One PING round trip; returns the RTT in seconds."""
        token = random.getrandbits(32)  # matched in the PONG; no need for a system call
        t0 = time.perf_counter()
        r = self.request(m.Ping(token), reply=(m.Pong,))
        rtt = time.perf_counter() - t0
        if r.token != token:  # type: ignore[attr-defined]
            raise LinkError(f"{self.port}: PONG token mismatch")
        return rtt

    def _sampling_s(self, n: int) -> float:
        """Time the module needs to take ``n`` samples (SPEC §7: n × averaging × 0.2 ms), with a 2.5× margin."""
        return 2.5 * n * max(self.adc_averaging, 1) * 0.0002

    def check_pose(self, yaw: float, pitch: float) -> None:
        """Raise ValueError if a pose (degrees) is outside the module's servo limits."""
        ylo, yhi = self.identity.yaw_limits if self.identity else (-50.0, 50.0)
        plo, phi = self.identity.pitch_limits if self.identity else (-50.0, 50.0)
        for name, v in (("yaw", yaw), ("pitch", pitch)):
            if not math.isfinite(v):
                raise ValueError(f"{name} {v} is not a finite angle in degrees")
        if not ylo <= yaw <= yhi:
            raise ValueError(f"yaw {yaw}° is outside the servo limits [{ylo}°, {yhi}°]")
        if not plo <= pitch <= phi:
            raise ValueError(f"pitch {pitch}° is outside the servo limits [{plo}°, {phi}°]")

    def _motion_s(self, yaw_cdeg: int, pitch_cdeg: int, settle_ms: float | None = None) -> float:
        d = max(abs(yaw_cdeg - self._pose_cdeg[0]), abs(pitch_cdeg - self._pose_cdeg[1]))
        settle = self.settle_ms if settle_ms is None else settle_ms
        return d / max(self.speed_cdeg_s, 1) + settle / 1000.0

    @property
    def pose(self) -> Pose:
        """The last pose the module reported (degrees)."""
        return Pose(cdeg_to_deg(self._pose_cdeg[0]), cdeg_to_deg(self._pose_cdeg[1]))

    def move(self, yaw: float, pitch: float) -> Pose:
        """Move to (yaw, pitch) degrees; returns the reported pose once the servos have settled.

        If the module resets during the MOVE, it is sent again once the settings are restored."""
        self.check_pose(yaw, pitch)
        with self._lock:
            self._commanded = (deg_to_cdeg(yaw), deg_to_cdeg(pitch))
            return self._establish_pose()

    def _establish_pose(self) -> Pose:
        """MOVE to ``_commanded`` within one boot of the module; remember that boot (epoch) for ``read``."""
        assert self._commanded is not None
        yc, pc = self._commanded
        for _ in range(self.retries + 2):
            epoch, mark = self._epoch, self.counters.anomalies()
            r = self.request(m.Move(yc, pc), extra_s=self._motion_s(yc, pc), reply=(m.Moved,))
            assert isinstance(r, m.Moved)
            if self._epoch != epoch:  # the module reset meanwhile: move again with its settings restored
                self.counters.reposes += 1
                continue
            self._pose_cdeg = (r.yaw_cdeg, r.pitch_cdeg)
            self._pose_epoch, self._clean_since = epoch, mark
            return self.pose
        raise ResetStorm(
            f"{self.port}: the module kept resetting; could not move to yaw {cdeg_to_deg(yc)}°, "
            f"pitch {cdeg_to_deg(pc)}°"
        )

    def read(self, n: int = 1, face: int = 0) -> Reading:
        """Take ``n`` samples (1..4096) from dock face ``face``; raw samples come back for n ≤ 28.

        The reading is proven to come from the current pose (the last ``move``, else the pose found at the
        handshake), whose reported value it carries in ``yaw``/``pitch``: it is accepted only if no reset
        was seen since that pose's MOVE and, if anything went wrong on the link since (a re-send, a lost or
        corrupted frame), a HELLO shows that the module has not rebooted. Else the MOVE is made again and
        the READ re-sent: a module that resets homes its servos, and would otherwise read at 0°, 0°.
        """
        if not 1 <= n <= 4096:
            raise ValueError(f"n = {n} samples is outside 1..4096")
        faces = self.identity.dock_faces if self.identity else 4
        if not 0 <= face < faces:
            raise ValueError(f"face {face} does not exist; this module has faces 0..{faces - 1}")
        with self._lock:
            for _ in range(self.retries + 2):
                if self._pose_epoch != self._epoch:  # the pose was lost in a reset: reach it again
                    if self._commanded is not None:
                        self.counters.reposes += 1
                        self._establish_pose()
                    else:
                        self._pose_epoch, self._clean_since = self._epoch, self.counters.anomalies()
                r = self.request(m.Read(face, n), extra_s=self._sampling_s(n), reply=(m.ReadingRaw, m.ReadingStats))
                if self._pose_epoch != self._epoch:
                    continue
                if self.counters.anomalies() != self._clean_since and not self._boot_unchanged():
                    continue
                self._clean_since = self.counters.anomalies()
                return self._reading(r)
        where = f" at yaw {self.pose.yaw}°, pitch {self.pose.pitch}°" if self._commanded is not None else ""
        raise ResetStorm(
            f"{self.port}: the module kept resetting; no reading{where} could be proven to come from that pose"
        )

    def _reading(self, r: m.Message) -> Reading:
        y, pt = self.pose.yaw, self.pose.pitch
        if isinstance(r, m.ReadingRaw):
            s = np.asarray(r.samples, dtype=float)
            return Reading(
                r.face,
                len(r.samples),
                float(s.mean()),
                float(s.std()),
                int(s.min()),
                int(s.max()),
                r.uptime_ms,
                tuple(r.samples),
                y,
                pt,
            )
        assert isinstance(r, m.ReadingStats)
        mean = r.sum / r.count
        var = max(r.sum_sq / r.count - mean * mean, 0.0)
        return Reading(r.face, r.count, mean, math.sqrt(var), r.min, r.max, r.uptime_ms, None, y, pt)

    def capabilities(self) -> tuple[int, ...]:
        """The request types the module implements (SPEC §9, the optional CAPABILITIES_REQ). A module
        without it answers UNKNOWN_TYPE: it has the v1 core (0x01-0x09) and nothing else."""
        try:
            r = self.request(m.CapabilitiesRequest(), reply=(m.Capabilities,))
        except DeviceError as e:
            if e.code == m.ErrorCode.UNKNOWN_TYPE:
                return m.CORE_REQUEST_TYPES
            raise
        return r.types()  # type: ignore[attr-defined]

    def status(self) -> dict:
        """STATUS in host units: pose (degrees), busy, uptime and the module's link counters."""
        r = self.request(m.StatusRequest(), reply=(m.Status,))
        d = asdict(r)
        d["yaw"] = cdeg_to_deg(d.pop("yaw_cdeg"))
        d["pitch"] = cdeg_to_deg(d.pop("pitch_cdeg"))
        d["busy"] = bool(d["busy"])
        return d

    def config_get(self, key: int) -> int:
        r = self.request(m.ConfigGet(int(key)), reply=(m.Config,))
        return r.value  # type: ignore[attr-defined]

    def config_set(self, key: int, value: int) -> int:
        """Set a CONFIG key; returns the value in force. Remembered and re-applied after a module reset."""
        r = self.request(m.ConfigSet(int(key), int(value)), reply=(m.Config,))
        v = r.value  # type: ignore[attr-defined]
        self._config_applied[int(key)] = v
        if key == m.ConfigKey.SERVO_SPEED:
            self.speed_cdeg_s = v
        elif key == m.ConfigKey.SETTLE_MS:
            self.settle_ms = v
        elif key == m.ConfigKey.ADC_AVERAGING:
            self.adc_averaging = v
        return v

    def abort(self) -> None:
        """Stop any sweep and park the servos at (0°, 0°)."""
        with self._lock:
            self.request(m.Abort(), extra_s=self._motion_s(0, 0) + 0.5, reply=(m.Ack,))
            self._pose_cdeg = self._commanded = (0, 0)
            self._pose_epoch = self._epoch
