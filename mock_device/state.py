"""What the mock SeReS module is and holds: its identity (HELLO), its link counters, the state of its firmware.

``ModuleState`` is the base of ``MockModule`` (``device.py``): it creates the firmware's state (the receive
buffer and its lock, the decoder, the pending frames, the duplicate cache, the running sweep) and declares
the parts ``MockModule`` builds (clock, servos, physics, faults, wire). The other parts of the firmware
(``uart.py``, ``mainloop.py``, ``info_requests.py``, ``motion_requests.py``) are mixins over it.

Units: angles in degrees in Python and centidegrees on the wire, times in virtual seconds (``clock.py``)
and milliseconds on the wire.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from protocol import PROTOCOL_VERSION, SCHEMA_HASH, Decoder, Frame, FrameError, Message
from protocol.messages import Hello

from .clock import Clock
from .faults import FaultInjector
from .paths import BeaconPath
from .physics import LightPhysics
from .servo import Servos
from .wire import Wire

FW_VERSION = (0, 1, 0)  # the mock's "firmware" version, reported in HELLO
ADC_BITS = 10
DOCK_FACES = 4
FACE_YAW_STEP_DEG = 90.0  # dock face k looks along yaw + 90°·k; face 0 is the docking detector
DEFAULT_ADC_AVERAGING = 1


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


class ModuleState:
    """The state of one emulated module, and what follows from it alone (uptime, HELLO, the beacon's place)."""

    # built by MockModule.__init__ before ModuleState.__init__ runs
    preset: str
    module_id: int
    seed: int
    clock: Clock
    servos: Servos
    faults: FaultInjector
    _physics: LightPhysics
    _path: BeaconPath | None
    _adc_rng: np.random.Generator
    _wire: Wire
    # by message TYPE; each handler takes (seq, its own message class), hence Any for the message
    _handlers: dict[int, Callable[[int, Any], None]]

    def __init__(self) -> None:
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

    def _follow_path(self, now: float) -> LightPhysics:
        """Put the beacon where its path has it at virtual time ``now`` (s); returns the physics."""
        if self._path is not None:
            y, p = self._path.position(now)
            self._physics = dataclasses.replace(self._physics, source_yaw=y, source_pitch=p)
        return self._physics
