"""The firmware of the mock SeReS module: protocol v1 exactly as ``protocol/SPEC.md`` describes it.

``MockModule`` receives the bytes a host sends and writes its frames to whatever transport is attached
(``attach(link)``; a link has ``write(bytes)`` and ``disconnect()``). A transport either pushes what it
receives with ``feed`` from its own thread (TCP, ``mock://``), or is *polled*: it has ``receive(timeout)``
and ``wake()``, and the firmware thread reads it itself whenever it waits (the pty, which saves a thread
hand-off per request). One firmware thread runs the main loop of a real module:

* bytes are split into delimited runs, passed through fault injection and decoded as they arrive while the
  module is idle or sweeping (as the firmware's main loop takes them from its UART ring), and counted when
  the main loop reaches them, in order. While it executes MOVE, READ or an idle ABORT's park the bytes stay
  in a receive buffer of ``RX_BUFFER_BYTES`` − 1 usable bytes together with the frames not yet executed, and
  bytes beyond it are lost (``overruns``), as in the firmware's 256-byte ring (SPEC §5, "Receive buffer");
* requests are executed one at a time. MOVE and READ block the main loop for their (virtual) duration, so
  requests sent meanwhile are answered afterwards, in order;
* a SWEEP streams SAMPLE frames and a DONE. While it runs the module is *busy*: between and during points it
  serves HELLO_REQ, PING, STATUS_REQ and ABORT and answers anything else with ERROR BUSY;
* duplicate suppression (SPEC §2.3): a request with the seq, type and body of the last one executed is
  answered with the cached reply and not executed again; a SWEEP with the seq and body of the last one
  started is ignored, during and after it; an ABORT during a sweep stops it at once (no SAMPLE after it),
  and is ACKed after the park, which serves the link (a duplicate ABORT meanwhile is ignored);
* at boot (power-up, ``reset()``, fault ``reset_after``) settings, counters, pose and sweep are forgotten,
  ``boot_count`` goes up, the servos are homed, and HELLO with seq 0 is sent once a link is attached.

The truth (beacon, true servo pose, physics parameters) is never put on the wire; read it with ``truth()``
and ``describe()``, and move the beacon with ``set_source()``.

Units: angles in degrees in Python and centidegrees on the wire, times in virtual seconds (``clock.py``)
and milliseconds on the wire, brightness in 10-bit ADC counts.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from protocol import (
    BY_TYPE,
    CORE_REQUEST_TYPES,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    Decoder,
    Frame,
    FrameError,
    Message,
    encode,
)
from protocol.codec import MAX_ENCODED
from protocol.messages import (
    MAX_RAW_READ,
    MAX_SWEEP_SAMPLES,
    Abort,
    Ack,
    Capabilities,
    CapabilitiesRequest,
    Config,
    ConfigGet,
    ConfigKey,
    ConfigSet,
    Done,
    Error,
    ErrorCode,
    Hello,
    HelloRequest,
    Move,
    Moved,
    Ping,
    Pong,
    Read,
    ReadingRaw,
    ReadingStats,
    Sample,
    Status,
    StatusRequest,
    Sweep,
    SweepStatus,
)

from .clock import Clock
from .faults import FaultInjector, FaultSpec
from .onboard import REQUEST_TYPES as ONBOARD_TYPES
from .onboard import STREAMING_TYPE as LOCATE_TYPE
from .paths import parse_path
from .physics import LightPhysics, from_preset
from .servo import SERVO_PRESETS, SETTLE_RANGE_MS, SPEED_RANGE_CDEG_S, ServoParams, Servos
from .wire import Wire

FW_VERSION = (0, 1, 0)  # the mock's "firmware" version, reported in HELLO
ADC_BITS = 10
DOCK_FACES = 4
FACE_YAW_STEP_DEG = 90.0  # dock face k looks along yaw + 90°·k; face 0 is the docking detector
ADC_CONVERSION_S = 0.0002  # one ADC conversion, virtual seconds (SPEC §7)
MAX_READ = 4096
DEFAULT_ADC_AVERAGING = 1
AVERAGING_RANGE = (1, 64)
RX_BUFFER_BYTES = 256  # UART receive ring of the emulated firmware (one slot stays free: 255 usable)
RX_IDLE_CAP_BYTES = 1 << 16  # taken in at once while idle; beyond this a flood is lost (bounded memory)
TX_BUFFER_BYTES = 256  # UART transmit buffer (see wire.py)
MAX_ABORTS = 4  # different ABORTs noted during one sweep (SPEC §2.3)
DROPPED = frozenset({"cobs", "short", "oversize", "crc"})  # decoder errors dropped silently (SPEC §5)
BUSY_OK = frozenset({HelloRequest.TYPE, Ping.TYPE, StatusRequest.TYPE, Abort.TYPE, CapabilitiesRequest.TYPE})
CAPABILITIES = Capabilities.of(
    (*CORE_REQUEST_TYPES, CapabilitiesRequest.TYPE, *ONBOARD_TYPES)
)  # what this mock implements
OPTIONAL_TYPES = range(0x10, 0x20)  # on-board computation, SPEC §9: NOT_SUPPORTED here


class Link(Protocol):
    """A transport the module writes to. ``disconnect`` is the fault 'the cable goes away'.

    A polled link also has ``receive(timeout_s: float) -> bytes`` (what the host sent, waiting at most
    ``timeout_s`` real seconds; ``b""`` if nothing came or it was woken) and ``wake()`` (make a pending or
    the next ``receive`` return at once). The firmware thread calls ``receive`` whenever it waits.
    """

    def write(self, data: bytes) -> None: ...

    def disconnect(self) -> None: ...


class _Reset(Exception):
    """Unwinds the firmware loop to boot."""


class _Stop(Exception):
    """Unwinds the firmware loop to exit."""


@dataclass
class Counters:
    """The link counters of STATUS, since boot."""

    frames_rx: int = 0  # frames with a good CRC
    frames_tx: int = 0
    crc_errors: int = 0
    framing_errors: int = 0  # COBS errors, short and oversize runs
    overruns: int = 0  # bytes lost because the receive buffer was full
    unknown_types: int = 0


@dataclass
class _Cached:
    seq: int
    type: int
    reply: bytes | None  # None: a SWEEP, never replayed
    request: Message | None = None  # a duplicate must match in body too (a new host may reuse a seq)


@dataclass
class _SweepState:
    seq: int
    points: int
    sent: int = 0
    aborts: list[int] = field(default_factory=list)  # seqs of ABORTs received while running or stopping
    stopping: bool = False  # DONE sent, parking: still busy, ABORTs still noted


CONFIG_RANGES: dict[int, tuple[int, int]] = {
    ConfigKey.SERVO_SPEED: SPEED_RANGE_CDEG_S,
    ConfigKey.SETTLE_MS: SETTLE_RANGE_MS,
    ConfigKey.ADC_AVERAGING: AVERAGING_RANGE,
}


class MockModule:
    """An emulated SeReS module speaking protocol v1. Start it, attach a transport, feed it bytes."""

    def __init__(
        self,
        preset: str = "bench",
        *,
        source: tuple[float, float] | None = (0.0, 0.0),
        distance_cm: float = 30.0,
        response_table: str | Path | None = None,
        seed: int | None = None,
        time_scale: float = 1.0,
        baud: int = 0,
        module_id: int = 1,
        faults: FaultSpec | str | None = None,
        physics: LightPhysics | None = None,
        servo: ServoParams | None = None,
        extra_sources: tuple[tuple[float, float], ...] = (),
        path: str | None = None,
    ) -> None:
        """Build a module from a preset (``ideal`` | ``bench``); ``physics``/``servo`` override the preset.

        ``source`` is the beacon (yaw, pitch) in degrees, ``distance_cm`` its distance. ``seed`` makes noise,
        servo slop and faults reproducible (a random seed is drawn and reported when None). ``time_scale``:
        real seconds per virtual second (0 = instant). ``baud``: emulated output wire rate, real time
        (0 = none). ``module_id``: 0..65535, reported in HELLO. ``extra_sources``: more beacons (light adds).
        ``path``: a moving beacon on the virtual clock, e.g. ``circle:20,30`` (``mock_device.paths``).
        """
        if servo is None and preset not in SERVO_PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(SERVO_PRESETS)}")
        if not 0 <= module_id <= 0xFFFF:
            raise ValueError(f"module id must be 0..65535, got {module_id}")
        self.preset = preset
        self.module_id = int(module_id)
        self._physics = physics or from_preset(preset, source, distance_cm, response_table, extra_sources)
        self.seed = int(np.random.SeedSequence().generate_state(1)[0]) if seed is None else int(seed)  # 32 bits
        self._path = None if path is None else parse_path(path, self.seed)
        adc_ss, servo_ss, fault_ss = np.random.SeedSequence(self.seed).spawn(3)
        self._adc_rng = np.random.default_rng(adc_ss)
        self.clock = Clock(time_scale)
        self.servos = Servos(servo or SERVO_PRESETS[preset], np.random.default_rng(servo_ss))
        if isinstance(faults, str):
            faults = FaultSpec.parse(faults)
        self.faults = FaultInjector(faults or FaultSpec(), np.random.default_rng(fault_ss))
        self._wire = Wire(self._deliver, baud=baud, buffer_bytes=TX_BUFFER_BYTES)

        self._lock = threading.Lock()  # guards _rx, _link, _pending_bytes, _stopping, _reset_armed
        self._cond = threading.Condition(self._lock)  # the firmware's waits; `with self._lock` to hold it
        self._rx = bytearray()
        self._pending_bytes = 0
        self._link: Link | None = None
        self._stopping = False
        self._reset_armed = False
        self._rx_limited = False  # executing MOVE/READ/park: the main loop does not empty the receive ring
        self._held_bytes = 0  # bytes decoded meanwhile that queued no frame (garbage, delimiters): still in the ring
        self._thread: threading.Thread | None = None
        self._hello_sent = threading.Event()  # set when the boot HELLO of the current boot has been sent

        # firmware state (firmware thread only; read by describe())
        self.boot_count = 0
        self._boot_at = 0.0
        self.counters = Counters()
        self.averaging = DEFAULT_ADC_AVERAGING
        self._decoder = Decoder()
        self._split = bytearray()
        self._pending: deque[tuple[Frame | FrameError, int]] = deque()
        self._cache: _Cached | None = None
        self._executing: Message | None = None  # the request being executed (for the duplicate cache)
        self._sweep: _SweepState | None = None
        self._last_sweep: tuple[int, Message] | None = None  # (seq, request) of the last SWEEP or LOCATE started
        self._hello_pending = False
        self.bytes_lost = 0  # output bytes written while no link was attached
        self.watchdog_resets = 0  # internal errors (the firmware thread rebooted instead of dying)
        # by message TYPE; each handler takes (seq, its own message class), hence Any for the message
        self._handlers: dict[int, Callable[[int, Any], None]] = {
            HelloRequest.TYPE: self._on_hello_req,
            Ping.TYPE: self._on_ping,
            Move.TYPE: self._on_move,
            Read.TYPE: self._on_read,
            Sweep.TYPE: self._on_sweep,
            Abort.TYPE: self._on_abort,
            StatusRequest.TYPE: self._on_status,
            ConfigGet.TYPE: self._on_config_get,
            ConfigSet.TYPE: self._on_config_set,
            CapabilitiesRequest.TYPE: self._on_capabilities,
        }
        from .onboard import Onboard  # MODEL_* and LOCATE (SPEC §9.1, §9.2): mock_device/onboard.py

        self.onboard = Onboard(self)
        self._handlers.update(self.onboard.handlers())

    # ---- lifecycle --------------------------------------------------------------------------------------
    def start(self) -> MockModule:
        """Power up: start the firmware thread (boots, then serves). Idempotent."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mock-firmware", daemon=True)
            self._thread.start()
        return self

    def wait_ready(self, timeout: float = 2.0) -> bool:
        """Wait until the boot HELLO has been sent and has left the wire (real seconds). True if so."""
        deadline = time.monotonic() + timeout
        if not self._hello_sent.wait(timeout):
            return False
        while not self._wire.idle():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.001)
        return True

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        """Power down: stop the firmware and the wire threads."""
        with self._lock:
            self._stopping = True
            self._cond.notify_all()
        self._wake_link(self._link)
        self._wire.close()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def __enter__(self) -> MockModule:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def attach(self, link: Link) -> None:
        """Connect a transport: the module's output goes to ``link.write`` from now on."""
        with self._lock:
            old, self._link = self._link, link
            self._cond.notify_all()
        self._wake_link(old)  # the firmware may be waiting in the old link's receive

    def detach(self, link: Link | None = None) -> None:
        """Disconnect ``link`` (or whatever is attached); output is lost until the next ``attach``."""
        with self._lock:
            old = self._link
            if link is None or old is link:
                self._link = None
                self._cond.notify_all()
            else:
                old = None
        self._wake_link(old)

    @staticmethod
    def _wake_link(link: Link | None) -> None:
        """Interrupt the firmware thread's wait in a polled link's ``receive``."""
        wake = getattr(link, "wake", None)
        if wake is not None:
            wake()

    def feed(self, data: bytes) -> None:
        """Bytes received from the host (from a pushing transport's thread, or from a polled link by the
        firmware thread). Beyond the receive buffer they are lost (``overruns``)."""
        if not data:
            return
        with self._lock:
            self._accept(data)
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._wake_link(self._link)  # the firmware may be waiting in a polled link's receive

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

    @property
    def rx_waiting(self) -> int:
        """Bytes in the receive buffer not yet taken by the firmware (received, or decoded and queued)."""
        with self._lock:
            return len(self._rx) + self._pending_bytes

    def reset(self) -> None:
        """Press the reset button: the module reboots as soon as the firmware notices (within a wait)."""
        with self._lock:
            self._reset_armed = True
            self._cond.notify_all()
        self._wake_link(self._link)

    # ---- truth (Python only, never on the wire) ----------------------------------------------------------
    @property
    def physics(self) -> LightPhysics:
        return self._physics

    def set_source(self, yaw_deg: float, pitch_deg: float) -> None:
        """Move the beacon to (yaw, pitch), degrees (it stops following its path, if any). Takes effect for
        the next ADC conversion."""
        self._path = None
        self._physics = dataclasses.replace(
            self._physics, source_yaw=float(yaw_deg), source_pitch=float(pitch_deg), beacon_present=True
        )

    def set_distance(self, distance_cm: float) -> None:
        """Move the beacon to ``distance_cm`` (cm, > 0) along its direction: the operator's hand between the
        distances of a guided sweep. Takes effect for the next ADC conversion."""
        if not (distance_cm > 0 and math.isfinite(distance_cm)):
            raise ValueError(f"distance must be a positive number of cm, got {distance_cm}")
        self._physics = dataclasses.replace(self._physics, distance_cm=float(distance_cm))

    def truth(self) -> dict:
        """The simulated truth: beacon direction and distance, true detector pose, expected brightness."""
        now = self.clock.now()
        ph = self._follow_path(now)
        ty, tp = self.servos.true_pose(now)
        return {  # the beacon(s) at virtual time time_s (uptime_ms on the module's own clock)
            "time_s": now,
            "uptime_ms": self._uptime_ms() if self.boot_count else 0,
            "sources_deg": [[ph.source_yaw, ph.source_pitch], *map(list, ph.extra_sources)]
            if ph.beacon_present
            else [],
            "path": self._path.describe() if self._path is not None else None,
            "source_yaw_deg": ph.source_yaw,
            "source_pitch_deg": ph.source_pitch,
            "distance_cm": ph.distance_cm,
            "true_yaw_deg": ty,
            "true_pitch_deg": tp,
            "expected_counts": float(ph.expected_counts_at(ty, tp)),
        }

    def _follow_path(self, now: float) -> LightPhysics:
        """Put the beacon where its path has it at virtual time ``now`` (s); returns the physics."""
        if self._path is not None:
            y, p = self._path.position(now)
            self._physics = dataclasses.replace(self._physics, source_yaw=y, source_pitch=p)
        return self._physics

    def describe(self) -> dict:
        """Everything about the mock, JSON-ready: physics, beacon, servos, settings, counters, faults."""
        ph = self._follow_path(self.clock.now())
        return {
            "module_id": self.module_id,
            "preset": self.preset,
            "seed": self.seed,
            "time_scale": self.clock.time_scale,
            "baud": self._wire.baud,
            "firmware": ".".join(map(str, FW_VERSION)),
            "protocol_version": PROTOCOL_VERSION,
            "schema_hash": f"0x{SCHEMA_HASH:08X}",
            "dock_faces": DOCK_FACES,
            "face_yaw_step_deg": FACE_YAW_STEP_DEG,
            "beacon": {"yaw_deg": ph.source_yaw, "pitch_deg": ph.source_pitch, "distance_cm": ph.distance_cm},
            "physics": ph.describe(),
            "servo": self.servos.describe(self.clock.now()),
            "config": {k.name: v for k, v in self._config_values().items()},
            "boot_count": self.boot_count,
            "uptime_ms": self._uptime_ms() if self.boot_count else 0,
            "busy": self._sweep is not None,
            "counters": asdict(self.counters),
            "bytes_lost": self.bytes_lost + self._wire.bytes_failed,  # no link attached, or the link failed
            "watchdog_resets": self.watchdog_resets,
            "faults": self.faults.describe(),
            "truth": self.truth(),
        }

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

    # ---- receive path -----------------------------------------------------------------------------------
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

    # ---- requests ---------------------------------------------------------------------------------------
    def _uptime_ms(self) -> int:
        return int((self.clock.now() - self._boot_at) * 1000.0 + 1e-6) & 0xFFFFFFFF

    def _hello(self) -> Hello:
        lo, hi = self.servos.limits_cdeg
        major, minor, patch = FW_VERSION
        return Hello(
            protocol_version=PROTOCOL_VERSION, schema_hash=SCHEMA_HASH,
            fw_major=major, fw_minor=minor, fw_patch=patch, module_id=self.module_id, adc_bits=ADC_BITS,
            yaw_min_cdeg=lo, yaw_max_cdeg=hi, pitch_min_cdeg=lo, pitch_max_cdeg=hi,
            dock_faces=DOCK_FACES, boot_count=self.boot_count,
        )  # fmt: skip

    def _on_hello_req(self, seq: int, msg: HelloRequest) -> None:
        if msg.host_version != PROTOCOL_VERSION:
            self._refuse(seq, msg.TYPE, ErrorCode.BAD_VERSION, PROTOCOL_VERSION)
        else:
            self._reply(seq, msg.TYPE, self._hello())

    def _on_ping(self, seq: int, msg: Ping) -> None:
        self._reply(seq, msg.TYPE, Pong(token=msg.token, uptime_ms=self._uptime_ms()))

    def _move_to(self, yaw_cdeg: int, pitch_cdeg: int, settle_ms: int, busy: bool) -> None:
        now = self.clock.now()
        arrive = self.servos.command(yaw_cdeg / 100.0, pitch_cdeg / 100.0, now)
        self._wait(arrive - now + settle_ms / 1000.0, busy)

    def _on_move(self, seq: int, msg: Move) -> None:
        axis = self.servos.out_of_range(msg.yaw_cdeg, msg.pitch_cdeg)
        if axis is not None:
            self._refuse(seq, msg.TYPE, ErrorCode.OUT_OF_RANGE, axis)
            return
        self._move_to(msg.yaw_cdeg, msg.pitch_cdeg, self.servos.settle_ms, busy=False)
        yaw, pitch = self.servos.reported_cdeg(self.clock.now())
        self._reply(seq, msg.TYPE, Moved(yaw_cdeg=yaw, pitch_cdeg=pitch, uptime_ms=self._uptime_ms()))

    def _sample(self, face: int, n: int, busy: bool) -> list[int]:
        """``n`` samples from a dock face, each the rounded mean of ``averaging`` conversions (counts)."""
        k = self.averaging
        self._follow_path(self.clock.now())
        yaw, pitch = self.servos.true_pose(self.clock.now())
        raw = self._physics.sample_counts_at(yaw + FACE_YAW_STEP_DEG * face, pitch, n * k, self._adc_rng)
        values = (raw.reshape(n, k).sum(axis=1) + k // 2) // k
        self._wait(n * k * ADC_CONVERSION_S, busy)
        return [int(v) for v in values]

    def _on_read(self, seq: int, msg: Read) -> None:
        if msg.face >= DOCK_FACES:
            self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 0)
            return
        if not 1 <= msg.n <= MAX_READ:
            self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 1)
            return
        t_ms = self._uptime_ms()
        s = self._sample(msg.face, msg.n, busy=False)
        if msg.n <= MAX_RAW_READ:
            reply: Message = ReadingRaw(face=msg.face, uptime_ms=t_ms, samples=tuple(s))
        else:
            a = np.asarray(s, dtype=np.int64)
            reply = ReadingStats(
                face=msg.face, uptime_ms=t_ms, count=len(s), sum=int(a.sum()), sum_sq=int((a * a).sum()),
                min=int(a.min()), max=int(a.max()),
            )  # fmt: skip
        self._reply(seq, msg.TYPE, reply)

    def _on_sweep(self, seq: int, msg: Sweep) -> None:
        span = msg.stop_cdeg - msg.start_cdeg
        if msg.axis not in (0, 1):
            return self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 0)
        if msg.face >= DOCK_FACES:
            return self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 1)
        if msg.step_cdeg == 0 or (span != 0 and (span > 0) != (msg.step_cdeg > 0)):
            return self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 2)
        if not 1 <= msg.samples <= MAX_SWEEP_SAMPLES:
            return self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 6)
        points = span // msg.step_cdeg + 1
        last = msg.start_cdeg + (points - 1) * msg.step_cdeg
        for pos in (msg.start_cdeg, last):
            pose = (pos, msg.other_cdeg) if msg.axis == 0 else (msg.other_cdeg, pos)
            axis = self.servos.out_of_range(*pose)
            if axis is not None:
                return self._refuse(seq, msg.TYPE, ErrorCode.OUT_OF_RANGE, axis)
        self._run_sweep(seq, msg, points)

    def _run_sweep(self, seq: int, msg: Sweep, points: int) -> None:
        sweep = self._sweep = _SweepState(seq=seq, points=points)
        self._cache = None  # the SWEEP is the last executed request; it has no reply to re-send
        self._last_sweep = (seq, msg)
        try:
            for i in range(points):
                pos = msg.start_cdeg + i * msg.step_cdeg
                yaw, pitch = (pos, msg.other_cdeg) if msg.axis == 0 else (msg.other_cdeg, pos)
                self._move_to(yaw, pitch, msg.settle_ms, busy=True)
                if sweep.aborts:
                    break  # ABORT while moving or settling: the point is dropped
                now = self.clock.now()
                t_ms = self._uptime_ms()
                rep_yaw, rep_pitch = self.servos.reported_cdeg(now)
                s = self._sample(msg.face, msg.samples, busy=True)
                if sweep.aborts:
                    break  # ABORT while sampling: dropped too, no SAMPLE after an ABORT (SPEC §4.3)
                self._send(Sample(index=(msg.first_index + i) & 0xFFFF, yaw_cdeg=rep_yaw, pitch_cdeg=rep_pitch,
                                  face=msg.face, uptime_ms=t_ms, samples=tuple(s)), seq)  # fmt: skip
                sweep.sent += 1
                self._service(busy=True)
                if sweep.aborts:
                    break
            status = SweepStatus.ABORTED if sweep.sent < points else SweepStatus.COMPLETE
            self._send(Done(points=points, sent=sweep.sent, status=status), seq)
            if sweep.aborts:
                sweep.stopping = True  # parking, still busy: the link is served, ABORTs are still noted
                self._move_to(0, 0, 0, busy=True)
                for s_ in sweep.aborts:
                    self._executing = Abort()
                    self._reply(s_, Abort.TYPE, Ack(acked_type=Abort.TYPE))
        finally:
            self._sweep = None

    def _park_and_ack(self, abort_seqs: list[int]) -> None:
        self._move_to(0, 0, 0, busy=False)
        for s in abort_seqs:
            self._executing = Abort()
            self._reply(s, Abort.TYPE, Ack(acked_type=Abort.TYPE))

    def _on_abort(self, seq: int, msg: Abort) -> None:
        if self._sweep is not None:  # the sweep stops at once, then parks and ACKs (SPEC §4.3)
            if len(self._sweep.aborts) < MAX_ABORTS:
                self._sweep.aborts.append(seq)
        else:
            self._park_and_ack([seq])

    def _on_capabilities(self, seq: int, msg: CapabilitiesRequest) -> None:
        self._reply(seq, msg.TYPE, CAPABILITIES)

    def _on_status(self, seq: int, msg: StatusRequest) -> None:
        yaw, pitch = self.servos.reported_cdeg(self.clock.now())
        c = self.counters
        self._reply(seq, msg.TYPE, Status(
            yaw_cdeg=yaw, pitch_cdeg=pitch, busy=int(self._sweep is not None), uptime_ms=self._uptime_ms(),
            frames_rx=c.frames_rx, frames_tx=c.frames_tx, crc_errors=c.crc_errors,
            framing_errors=c.framing_errors, overruns=c.overruns, unknown_types=c.unknown_types,
        ))  # fmt: skip

    def _config_values(self) -> dict[ConfigKey, int]:
        return {
            ConfigKey.SERVO_SPEED: self.servos.speed_cdeg_s,
            ConfigKey.SETTLE_MS: self.servos.settle_ms,
            ConfigKey.ADC_AVERAGING: self.averaging,
        }

    def _on_config_get(self, seq: int, msg: ConfigGet) -> None:
        values = self._config_values()
        if msg.key not in values:
            return self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, msg.key)
        self._reply(seq, msg.TYPE, Config(key=msg.key, value=values[ConfigKey(msg.key)]))

    def _on_config_set(self, seq: int, msg: ConfigSet) -> None:
        if msg.key not in CONFIG_RANGES:
            return self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, msg.key)
        lo, hi = CONFIG_RANGES[msg.key]
        if not lo <= msg.value <= hi:
            return self._refuse(seq, msg.TYPE, ErrorCode.OUT_OF_RANGE, msg.key)
        if msg.key == ConfigKey.SERVO_SPEED:
            self.servos.speed_cdeg_s = msg.value
        elif msg.key == ConfigKey.SETTLE_MS:
            self.servos.settle_ms = msg.value
        else:
            self.averaging = msg.value
        self._reply(seq, msg.TYPE, Config(key=msg.key, value=self._config_values()[ConfigKey(msg.key)]))
