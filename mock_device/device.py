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

Where the parts live: ``state.py`` (identity, counters, the firmware's state), ``uart.py`` (receive ring,
decoding, transmit path), ``mainloop.py`` (boot, waits, dispatch), ``info_requests.py`` (HELLO_REQ, PING,
STATUS_REQ, CONFIG_*, CAPABILITIES_REQ), ``motion_requests.py`` (MOVE, READ, SWEEP, ABORT), ``onboard.py``
(MODEL_*, LOCATE). This module puts them together: construction, power, transports, and the truth. Every
name the firmware modules define is importable from here as before.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from protocol import PROTOCOL_VERSION, SCHEMA_HASH
from protocol.messages import (
    Abort,
    CapabilitiesRequest,
    ConfigGet,
    ConfigSet,
    HelloRequest,
    Move,
    Ping,
    Read,
    StatusRequest,
    Sweep,
)

from .clock import Clock
from .faults import FaultInjector, FaultSpec
from .info_requests import AVERAGING_RANGE, CAPABILITIES, CONFIG_RANGES, InfoRequests
from .mainloop import BUSY_OK, OPTIONAL_TYPES
from .motion_requests import ADC_CONVERSION_S, MAX_ABORTS, MAX_READ, MotionRequests
from .paths import parse_path
from .physics import LightPhysics, from_preset
from .servo import SERVO_PRESETS, ServoParams, Servos
from .state import ADC_BITS, DEFAULT_ADC_AVERAGING, DOCK_FACES, FACE_YAW_STEP_DEG, FW_VERSION, Counters, Link
from .state import _Cached as _Cached  # the private names too (onboard.py imports _SweepState from here)
from .state import _Reset as _Reset
from .state import _Stop as _Stop
from .state import _SweepState as _SweepState
from .uart import DROPPED, RX_BUFFER_BYTES, RX_IDLE_CAP_BYTES, TX_BUFFER_BYTES
from .wire import Wire

__all__ = [
    "ADC_BITS",
    "ADC_CONVERSION_S",
    "AVERAGING_RANGE",
    "BUSY_OK",
    "CAPABILITIES",
    "CONFIG_RANGES",
    "DEFAULT_ADC_AVERAGING",
    "DOCK_FACES",
    "DROPPED",
    "FACE_YAW_STEP_DEG",
    "FW_VERSION",
    "MAX_ABORTS",
    "MAX_READ",
    "OPTIONAL_TYPES",
    "RX_BUFFER_BYTES",
    "RX_IDLE_CAP_BYTES",
    "TX_BUFFER_BYTES",
    "Counters",
    "Link",
    "MockModule",
]


class MockModule(MotionRequests, InfoRequests):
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

        super().__init__()  # the firmware's state (state.py)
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
