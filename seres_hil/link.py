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

``Module`` is put together from parts, one file each: ``link_port`` (the port, its frames and the decoder),
``link_requests`` (a request, its re-sends, reset detection and recovery), ``link_handshake`` (HELLO and the
settings) and ``link_sweep`` (the on-board sweep); what it hands out (errors, results, counters) is in
``link_types``. This module holds ``Module`` itself: its construction, lifecycle and the rest of its API.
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
from typing import BinaryIO

import numpy as np
import serial

import protocol as p
from protocol import messages as m

from .link_handshake import HandshakeMixin
from .link_port import POLL_MS as POLL_MS
from .link_port import POLL_S as POLL_S
from .link_port import PortMixin
from .link_requests import MAX_WAIT_FACTOR as MAX_WAIT_FACTOR
from .link_requests import RequestMixin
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
DEFAULT_RECONNECT_S = 10.0  # the commands' default (the library's is 0: fail at once)
ON_BUSY = ("refuse", "abort", "ignore")
DEFAULT_SPEED_CDEG_S = 20000
DEFAULT_SETTLE_MS = 30


# --- the module -----------------------------------------------------------------------------------------
class Module(PortMixin, RequestMixin, HandshakeMixin, SweepMixin):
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

    # -- API ---------------------------------------------------------------------------------------------------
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
