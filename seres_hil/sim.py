"""The reference firmware on a simulated ATmega128 (simavr): ``seres-hil sim``, processor in the loop.

``firmware/`` holds the C firmware and ``firmware/sim/harness.c``, a simavr harness that bridges UART0 to
a pty and asks this module, over a line protocol on its stdin/stdout, for the voltage of each ADC
conversion given the servo pose it measured on the PWM pins. The beacon (``mock_device.physics``) stays
here, outside the firmware, as on a bench: the firmware only ever sees ADC counts.

Python API::

    with Simulator(preset="bench", source=(17, 17), seed=1) as sim:
        port = sim.port                      # /dev/pts/N, speak protocol v1 to it
        ...
        sim.marker_spans()                   # CPU cycles of each firmware compute (EIM / Bayes) marker

CLI: ``seres-hil sim [--preset ideal|bench] [--source YAW,PITCH] [--seed N] [--response-table CSV]``
builds the firmware if needed, prints the pty path as the first line and serves until SIGINT/SIGTERM.

Also here: the host side of the firmware's optional on-board computation messages (types 0x10-0x1F,
documented in ``firmware/README.md``): dataclasses, a small raw client, and numpy references (the EIM in
float64 and the fixed-point Bayes update bit for bit) that the tests compare with.
"""

from __future__ import annotations

import argparse
import math
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from protocol import codec as pc
from protocol import messages as pm

from .argtypes import seed as seed_arg

ROOT = Path(__file__).resolve().parent.parent
FIRMWARE_DIR = ROOT / "firmware"
ELF = FIRMWARE_DIR / "build" / "seres.elf"  # the release image: what `make flash` writes
TEST_ELF = FIRMWARE_DIR / "build" / "test" / "seres-test.elf"  # release + test hooks (0x1F STALL); simulator only
IMAGES: dict[str, Path] = {"release": ELF, "test": TEST_ELF}
HARNESS = FIRMWARE_DIR / "sim" / "build" / "seres-sim"
F_CPU = 4_000_000
ADC_MAX = 1023
VREF_MV = 5000
FACE_YAW_STEP_DEG = 90.0  # dock face k looks along yaw + 90°·k (as mock_device); face 0 is the detector
MARK_PIN = 7  # PORTC pin the firmware raises while it computes


class SimError(RuntimeError):
    """The firmware or the harness cannot be built or started."""


# --- toolchain --------------------------------------------------------------------------------------------
def missing_tools() -> list[str]:
    """Names of the tools needed to build and run the simulated firmware that are not installed."""
    missing = [t for t in ("make", "avr-gcc", "cc", "pkg-config") if shutil.which(t) is None]
    if "pkg-config" not in missing:
        r = subprocess.run(["pkg-config", "--exists", "simavr", "simavrparts"], capture_output=True)
        if r.returncode != 0:
            missing.append("libsimavr-dev (pkg-config simavr)")
    if not Path("/usr/include/simavr/sim_avr.h").exists() and "libsimavr-dev (pkg-config simavr)" not in missing:
        missing.append("libsimavr-dev headers")
    return missing


def build(quiet: bool = True) -> tuple[Path, Path]:
    """``make -C firmware all test-image sim`` (a no-op when up to date): the release image, the test image
    and the harness. Returns (release firmware ELF, harness binary); the test image is ``TEST_ELF``."""
    missing = missing_tools()
    if missing:
        raise SimError(f"cannot build the firmware: missing {', '.join(missing)} (run firmware/install-deps.sh)")
    r = subprocess.run(["make", "-C", str(FIRMWARE_DIR), "all", "test-image", "sim"], capture_output=True, text=True)
    if r.returncode != 0:
        raise SimError(f"firmware build failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    if not quiet:
        sys.stderr.write(r.stdout)
    return ELF, HARNESS


def firmware_size(elf: Path = ELF) -> dict[str, int]:
    """Flash and SRAM use of a built firmware image (bytes; the release image by default), from avr-size."""
    r = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True)
    sec = {}
    for line in r.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sec[parts[0]] = int(parts[1])
    flash = sec.get(".text", 0) + sec.get(".data", 0)
    sram = sec.get(".data", 0) + sec.get(".bss", 0) + sec.get(".noinit", 0)
    return {"flash_bytes": flash, "sram_bytes": sram, "sram_total": 4096, "stack_margin_bytes": 4096 - sram}


def counts_to_mv(counts: int) -> int:
    """Millivolts that simavr's ADC (mV·1023/Vref, truncated) reads back as exactly ``counts``."""
    c = min(max(int(counts), 0), ADC_MAX)
    return -(-c * VREF_MV // ADC_MAX)


# --- physics server -----------------------------------------------------------------------------------------
class PhysicsServer:
    """Answers "pose, channel -> millivolts" for the harness from ``mock_device.physics``.

    One conversion = one noisy, quantized reading of the light physics at the face's direction (face k
    looks 90°·k further in yaw, as in the mock). The noise comes from a seeded numpy generator.
    """

    def __init__(self, physics, seed: int | None = 0):
        self.physics = physics
        self.rng = np.random.default_rng(seed)
        self._cache: dict[tuple[int, int, int], tuple[float, float]] = {}
        self.conversions = 0

    def counts(self, channel: int, yaw_deg: float, pitch_deg: float) -> int:
        key = (channel, round(yaw_deg * 100), round(pitch_deg * 100))
        hit = self._cache.get(key)
        if hit is None:
            if len(self._cache) > 100_000:
                self._cache.clear()
            y = yaw_deg + FACE_YAW_STEP_DEG * channel
            mean = float(self.physics.expected_counts_at(y, pitch_deg))
            sigma = float(self.physics.noise_sigma(mean - self.physics.ambient_counts))
            hit = self._cache[key] = (mean, sigma)
        mean, sigma = hit
        self.conversions += 1
        x = mean + sigma * self.rng.standard_normal() if sigma > 0 else mean
        return int(min(max(round(x), 0), ADC_MAX))

    def millivolts(self, channel: int, yaw_deg: float, pitch_deg: float) -> int:
        return counts_to_mv(self.counts(channel, yaw_deg, pitch_deg))


# --- the simulator --------------------------------------------------------------------------------------------
class Simulator:
    """The firmware under simavr with the light physics attached. A context manager; ``port`` is the pty.

    ``speed``: simulated time per wall-clock time (1.0 = real time, 0 = as fast as possible).
    ``hold``: keep the CPU in reset until a client opens the pty, so the boot HELLO reaches it.
    ``eeprom``: file that keeps the EEPROM (boot counter, calibration) across runs.
    ``image``: ``"release"`` (default; the image a real module is flashed with) or ``"test"`` (the same
    firmware plus test hooks such as the 0x1F STALL watchdog test; never on a real module).
    """

    def __init__(
        self,
        preset: str = "bench",
        source: tuple[float, float] = (0.0, 0.0),
        seed: int | None = 0,
        response_table: str | Path | None = None,
        distance_cm: float = 30.0,
        speed: float = 1.0,
        hold: bool = True,
        eeprom: str | Path | None = None,
        verbose: bool = False,
        do_build: bool = True,
        image: str = "release",
    ):
        from mock_device.physics import from_preset  # the truth lives outside the firmware

        if image not in IMAGES:
            raise ValueError(f"image {image!r}: choose one of {', '.join(IMAGES)}")
        self.image = image
        self.elf = IMAGES[image]
        self.physics = from_preset(preset, source=source, distance_cm=distance_cm, response_table=response_table)
        self.server = PhysicsServer(self.physics, seed)
        self.speed = speed
        self.hold = hold
        self.eeprom = eeprom
        self.verbose = verbose
        self.do_build = do_build
        self.port: str = ""
        self.markers: list[tuple[int, int, int]] = []  # (pin, level, cycle)
        self.resets: list[int] = []  # cycles at which the firmware restarted
        self.stack_peak_bytes: int | None = None  # deepest stack seen, bytes (reported when the run ends)
        self._proc: subprocess.Popen | None = None
        self._threads: list[threading.Thread] = []
        self._stderr_tail: deque[str] = deque(maxlen=50)
        self._lock = threading.Lock()

    # -- lifecycle -------------------------------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> str:
        if self.do_build:
            build()
        if not HARNESS.exists() or not self.elf.exists():
            raise SimError(f"{HARNESS} or {self.elf} missing: run make -C firmware all test-image sim")
        cmd = [str(HARNESS), "--elf", str(self.elf), "--physics", "--speed", repr(float(self.speed))]
        if not self.hold:
            cmd.append("--no-hold")
        if self.eeprom:
            cmd += ["--eeprom", str(self.eeprom)]
        if self.verbose:
            cmd.append("--verbose")
        self._proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0
        )
        assert self._proc.stdout is not None and self._proc.stderr is not None
        t = threading.Thread(target=self._drain_stderr, name="seres-sim-stderr", daemon=True)
        t.start()
        self._threads.append(t)
        first = self._readline(self._proc.stdout, timeout)
        if not first or not first.startswith("/dev/"):
            self.stop()
            raise SimError(f"harness did not report its pty (got {first!r}): {' | '.join(self._stderr_tail)}")
        self.port = first
        t = threading.Thread(target=self._serve, name="seres-sim-physics", daemon=True)
        t.start()
        self._threads.append(t)
        return self.port

    @staticmethod
    def _readline(stream, timeout: float) -> str:
        out: list[str] = []

        def rd() -> None:
            out.append(stream.readline().decode("ascii", "replace").strip())

        t = threading.Thread(target=rd, daemon=True)
        t.start()
        t.join(timeout)
        return out[0] if out else ""

    def _drain_stderr(self) -> None:
        assert self._proc is not None and self._proc.stderr is not None
        for raw in self._proc.stderr:
            line = raw.decode("utf-8", "replace").rstrip()
            self._stderr_tail.append(line)
            if self.verbose:
                sys.stderr.write(f"[seres-sim] {line}\n")

    def _serve(self) -> None:
        """Answer the harness's ADC queries; record markers and resets."""
        proc = self._proc
        assert proc is not None and proc.stdout is not None and proc.stdin is not None
        for raw in proc.stdout:
            parts = raw.split()
            if not parts:
                continue
            kind = parts[0]
            if kind == b"A":
                mv = self.server.millivolts(int(parts[1]), float(parts[2]), float(parts[3]))
                try:
                    proc.stdin.write(b"%d\n" % mv)
                except (BrokenPipeError, ValueError, OSError):
                    return
            elif kind == b"M":
                with self._lock:
                    self.markers.append((int(parts[1]), int(parts[2]), int(parts[3])))
            elif kind == b"R":
                with self._lock:
                    self.resets.append(int(parts[1]))
            elif kind == b"S":
                self.stack_peak_bytes = int(parts[2])

    def stop(self) -> int | None:
        """End the harness (closing its stdin ends it cleanly). Returns its exit code."""
        proc, self._proc = self._proc, None
        if proc is None:
            return None
        try:
            if proc.stdin:
                proc.stdin.close()
        except OSError:
            pass
        try:
            rc = proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                rc = proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait()
        for t in self._threads:
            t.join(timeout=1)
        self._threads.clear()
        return rc

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def __enter__(self) -> Simulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def stderr_tail(self) -> list[str]:
        return list(self._stderr_tail)

    # -- measurements --------------------------------------------------------------------------------------
    def marker_spans(self, pin: int = MARK_PIN) -> list[int]:
        """CPU cycles between each rise and fall of a PORTC marker pin (the firmware's compute spans)."""
        with self._lock:
            ev = [(lvl, cyc) for p, lvl, cyc in self.markers if p == pin]
        spans, start = [], None
        for lvl, cyc in ev:
            if lvl and start is None:
                start = cyc
            elif not lvl and start is not None:
                spans.append(cyc - start)
                start = None
        return spans


# --- optional on-board computation messages (firmware/README.md, "Optional messages") -----------------------
@dataclass(frozen=True)
class Eim(pm.Message):
    """0x10 EIM: three readings, each the pose (h, k) and the sensor model's semi-axes (a, b), cdeg."""

    TYPE: ClassVar[int] = 0x10
    LAYOUT: ClassVar = tuple((f"{n}{i}", "h") for i in (1, 2, 3) for n in ("h", "k", "a", "b"))
    h1: int = 0
    k1: int = 0
    a1: int = 1
    b1: int = 1
    h2: int = 0
    k2: int = 0
    a2: int = 1
    b2: int = 1
    h3: int = 0
    k3: int = 0
    a3: int = 1
    b3: int = 1

    @classmethod
    def from_readings(cls, readings: Sequence[Sequence[float]]) -> Eim:
        """``readings``: three (h_deg, k_deg, a_deg, b_deg)."""
        vals = [int(round(v * 100)) for r in readings for v in r]
        return cls(*vals)

    def readings_cdeg(self) -> list[tuple[int, int, int, int]]:
        v = [getattr(self, n) for n, _ in self.LAYOUT]
        return [tuple(v[4 * i : 4 * i + 4]) for i in range(3)]


@dataclass(frozen=True)
class EimResult(pm.Message):
    """0x90: cluster centre (cdeg), intersections found, kept after clustering, status, CPU cycles."""

    TYPE: ClassVar[int] = 0x90
    LAYOUT: ClassVar = (("yaw_cdeg", "h"), ("pitch_cdeg", "h"), ("points", "B"), ("kept", "B"),
                        ("status", "B"), ("cycles", "I"))  # fmt: skip
    yaw_cdeg: int = 0
    pitch_cdeg: int = 0
    points: int = 0
    kept: int = 0
    status: int = 0
    cycles: int = 0


@dataclass(frozen=True)
class BayesReset(pm.Message):
    """0x11: uniform prior. Reply ACK (acked_type 0x11)."""

    TYPE: ClassVar[int] = 0x11


BAYES_TABLE = 17  # expected counts ×16 at r² = 0, 1/8, …, 2


@dataclass(frozen=True)
class BayesModel(pm.Message):
    """0x12: the on-board sensor model. Reply ACK (acked_type 0x12) or ERROR OUT_OF_RANGE."""

    TYPE: ClassVar[int] = 0x12
    LAYOUT: ClassVar = (("width_yaw_cdeg", "H"), ("width_pitch_cdeg", "H"), ("var0_q8", "H"), ("var1_q8", "H"))
    TAIL: ClassVar = "table_q4"
    width_yaw_cdeg: int = 4500
    width_pitch_cdeg: int = 3600
    var0_q8: int = 576
    var1_q8: int = 5
    table_q4: tuple[int, ...] = field(
        default_factory=lambda: tuple((1964 * (8 - k)) // 8 if k <= 8 else 0 for k in range(17))
    )

    @classmethod
    def from_response(
        cls, response, width_yaw_deg: float, width_pitch_deg: float, noise_floor_counts: float, noise_shot: float
    ) -> BayesModel:
        """``response(r2)``: expected counts at elliptical radius² r2 (r² = (dyaw/wy)² + (dpitch/wp)²)."""
        r2 = np.arange(BAYES_TABLE) / 8.0
        t = np.clip(np.rint(np.asarray(response(r2), dtype=float) * 16), 0, 1023 * 16).astype(int)
        return cls(
            int(round(width_yaw_deg * 100)),
            int(round(width_pitch_deg * 100)),
            int(round(noise_floor_counts**2 * 256)),
            int(round(noise_shot * 256)),
            tuple(int(v) for v in t),
        )


@dataclass(frozen=True)
class BayesUpdate(pm.Message):
    """0x13: one reading (raw counts) taken at a pose (cdeg)."""

    TYPE: ClassVar[int] = 0x13
    LAYOUT: ClassVar = (("yaw_cdeg", "h"), ("pitch_cdeg", "h"), ("counts", "H"))
    yaw_cdeg: int = 0
    pitch_cdeg: int = 0
    counts: int = 0


@dataclass(frozen=True)
class BayesResult(pm.Message):
    """0x93: most probable cell, its probability (Q0.16), updates so far, status, CPU cycles."""

    TYPE: ClassVar[int] = 0x93
    LAYOUT: ClassVar = (("peak_i", "B"), ("peak_j", "B"), ("peak_q16", "H"), ("updates", "H"),
                        ("status", "B"), ("cycles", "I"))  # fmt: skip
    peak_i: int = 0
    peak_j: int = 0
    peak_q16: int = 0
    updates: int = 0
    status: int = 0
    cycles: int = 0


@dataclass(frozen=True)
class BayesGet(pm.Message):
    """0x14: read one row (i_yaw) of the belief grid."""

    TYPE: ClassVar[int] = 0x14
    LAYOUT: ClassVar = (("row", "B"),)
    row: int = 0


@dataclass(frozen=True)
class BayesRow(pm.Message):
    """0x94: row i_yaw of the belief, 24 cells (j = i_pitch 0..23), scaled so the peak is in [2^15, 2^16)."""

    TYPE: ClassVar[int] = 0x94
    LAYOUT: ClassVar = (("row", "B"),)
    TAIL: ClassVar = "cells"
    row: int = 0
    cells: tuple[int, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class Stall(pm.Message):
    """0x1F (test hook, test image only): the firmware ACKs, then stops its main loop so the watchdog resets
    it. The release image answers NOT_SUPPORTED."""

    TYPE: ClassVar[int] = 0x1F


OPTIONAL: tuple[type[pm.Message], ...] = (Eim, EimResult, BayesReset, BayesModel, BayesUpdate, BayesResult,
                                         BayesGet, BayesRow, Stall)  # fmt: skip
OPTIONAL_BY_TYPE: dict[int, type[pm.Message]] = {c.TYPE: c for c in OPTIONAL}


def decode_any(raw: bytes) -> pc.Frame | None:
    """Decode a raw (COBS-decoded, CRC-checked) frame whose type is an optional message; None otherwise."""
    if len(raw) < 6 or raw[0] != pm.PROTOCOL_VERSION:
        return None
    cls = OPTIONAL_BY_TYPE.get(raw[1])
    if cls is None:
        return None
    try:
        return pc.Frame(struct.unpack_from("<H", raw, 2)[0], pc.decode_body(cls, raw[4:-2]))
    except ValueError:
        return None


class RawClient:
    """A minimal protocol v1 client over pyserial that also knows the optional messages.

    ``request(msg)`` sends with a fresh seq and returns the reply ``Frame`` (ERROR included: no raising).
    ``frames(timeout)`` yields whatever arrives. For tests and benchmarks; applications use seres_hil.link.
    """

    def __init__(self, port: str, timeout: float = 2.0):
        import serial

        self.ser = serial.serial_for_url(port, baudrate=38400, timeout=0.02)
        self.dec = pc.Decoder()
        self.timeout = timeout
        self.seq = 0
        self.backlog: list[pc.Frame] = []
        self.skipped: deque = deque(maxlen=1000)  # frames request() passed over (e.g. SAMPLEs meanwhile)

    def close(self) -> None:
        self.ser.close()

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def next_seq(self) -> int:
        self.seq = self.seq % 0xFFFF + 1
        return self.seq

    def send(self, msg: pm.Message, seq: int | None = None) -> int:
        seq = self.next_seq() if seq is None else seq
        self.ser.write(pc.encode(msg, seq))
        return seq

    def write(self, data: bytes) -> None:
        self.ser.write(data)

    def _feed(self, chunk: bytes) -> list[pc.Frame | pc.FrameError]:
        out: list[pc.Frame | pc.FrameError] = []
        for item in self.dec.feed(chunk):
            if isinstance(item, pc.FrameError) and item.reason == "unknown_type":
                fr = decode_any(item.raw)
                if fr is not None:
                    out.append(fr)
                    continue
            out.append(item)
        return out

    def receive(self, timeout: float | None = None) -> pc.Frame | pc.FrameError | None:
        """The next frame (or decode error) within ``timeout`` seconds, else None."""
        if self.backlog:
            return self.backlog.pop(0)
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while time.monotonic() < deadline:
            chunk = self.ser.read(max(1, self.ser.in_waiting))
            if chunk:
                items = self._feed(chunk)
                if items:
                    first, rest = items[0], items[1:]
                    self.backlog.extend(rest)  # type: ignore[arg-type]
                    return first
        return None

    def request(self, msg: pm.Message, timeout: float | None = None, seq: int | None = None) -> pc.Frame:
        """Send and wait for the frame that answers it (same seq, not a SAMPLE/DONE)."""
        seq = self.send(msg, seq)
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no reply to {type(msg).__name__} seq {seq}")
            item = self.receive(left)
            if isinstance(item, pc.Frame) and item.seq == seq and not isinstance(item.msg, (pm.Sample, pm.Done)):
                return item
            if item is not None:
                self.skipped.append(item)

    def wait_for(self, cls: type[pm.Message], timeout: float | None = None) -> pc.Frame:
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {cls.__name__} frame")
            item = self.receive(left)
            if isinstance(item, pc.Frame) and isinstance(item.msg, cls):
                return item


# --- numpy references for the optional messages ------------------------------------------------------------
def eim_reference(readings_cdeg: Sequence[Sequence[int]]) -> dict:
    """The firmware's EIM in float64 (np.roots on each pair's resultant quartic).

    ``readings_cdeg``: three (h, k, a, b) in centidegrees. Returns yaw_cdeg, pitch_cdeg, points, kept,
    status, and the intersection points (degrees).
    """
    e = [tuple(v / 5000.0 for v in r) for r in readings_cdeg]  # 1.0 = 50°
    pts: list[tuple[float, float]] = []
    for i in range(3):
        for j in range(i + 1, 3):
            pair = _intersections64(e[i], e[j])
            pts.extend(pair)
    n = len(pts)
    out = {
        "points": n,
        "kept": n,
        "status": 0 if n >= 3 else 1,
        "yaw_cdeg": 0,
        "pitch_cdeg": 0,
        "intersections_deg": [(x * 50.0, y * 50.0) for x, y in pts],
    }
    if n == 0:
        return out
    a = np.array(pts)
    c = a.mean(axis=0)
    d = np.hypot(*(a - c).T)
    keep = d <= d.mean() * 1.000001 + 1e-12
    c2 = a[keep].mean(axis=0)
    out.update(kept=int(keep.sum()), yaw_cdeg=int(np.round(c2[0] * 5000)), pitch_cdeg=int(np.round(c2[1] * 5000)))
    return out


def _intersections64(e1: tuple, e2: tuple) -> list[tuple[float, float]]:
    h1, k1, a1, b1 = e1
    h2, k2, a2, b2 = e2
    A1, A2 = 1 / a1**2, 1 / a2**2
    B1, B2 = -2 * h1 * A1, -2 * h2 * A2
    c1 = np.array([h1**2 / a1**2 + k1**2 / b1**2 - 1, -2 * k1 / b1**2, 1 / b1**2])
    c2 = np.array([h2**2 / a2**2 + k2**2 / b2**2 - 1, -2 * k2 / b2**2, 1 / b2**2])
    P = A1 * c2 - A2 * c1
    R = B1 * c2 - B2 * c1
    Q = A1 * B2 - A2 * B1
    lo, hi = max(k1 - b1, k2 - b2), min(k1 + b1, k2 + b2)
    if lo > hi:
        return []
    if abs(Q) <= 1e-9 * (abs(A1 * B2) + abs(A2 * B1) + 1e-30):
        poly = P[::-1]
    else:
        q = np.zeros(5)
        q[4] = P[2] ** 2
        q[3] = 2 * P[2] * P[1]
        q[2] = P[1] ** 2 + 2 * P[2] * P[0] - Q * R[2]
        q[1] = 2 * P[1] * P[0] - Q * R[1]
        q[0] = P[0] ** 2 - Q * R[0]
        poly = q[::-1]
    roots = np.roots(np.trim_zeros(poly, "f")) if np.any(poly) else np.array([])
    ys = sorted({round(float(r.real), 9) for r in roots if abs(r.imag) < 1e-6 and lo - 1e-9 <= r.real <= hi + 1e-9})
    out: list[tuple[float, float]] = []
    for y in ys:
        t = 1 - ((y - k1) / b1) ** 2
        if t < -1e-3:
            continue
        s = a1 * math.sqrt(max(t, 0.0))
        for x in (h1 + s, h1 - s) if s > 0 else (h1,):
            r = ((x - h2) / a2) ** 2 + ((y - k2) / b2) ** 2 - 1
            if abs(r) < 2e-3 and not any(abs(x - px) < 2e-4 and abs(y - py) < 2e-4 for px, py in out):
                out.append((x, y))
    return out


EXP_Q16 = np.array([int(math.floor(65535 * math.exp(-k / 16) + 0.5)) for k in range(257)], dtype=np.int64)
BAYES_N = 24
BAYES_CELL_CDEG = 420
VAR_MIN_Q8 = 256  # the firmware floors the noise variance at 1 count²
VAR_MAX_Q8 = 8_000_000


def _axis_r2(d: np.ndarray, w: int) -> np.ndarray:
    q = np.minimum((np.abs(d) * ((1 << 28) // w)) >> 16, 8192)
    return np.minimum((q * q) >> 12, 8192)


def bayes_fixed_reference(
    bel: np.ndarray, model: BayesModel, yaw_cdeg: int, pitch_cdeg: int, counts: int
) -> tuple[np.ndarray, dict]:
    """The firmware's fixed-point Bayes update, bit for bit. ``bel``: (24, 24) uint16 [i_yaw, i_pitch].

    Returns the new belief and a dict like BayesResult (peak_i, peak_j, peak_q16, status).
    """
    centre = (np.arange(BAYES_N, dtype=np.int64) - 12) * BAYES_CELL_CDEG
    U = _axis_r2(centre - yaw_cdeg, model.width_yaw_cdeg)
    V = _axis_r2(centre - pitch_cdeg, model.width_pitch_cdeg)
    r2 = np.minimum(U[:, None] + V[None, :], 8192)
    t = np.asarray(model.table_q4, dtype=np.int64)
    seg = r2 >> 9
    segc = np.minimum(seg, 15)
    e = np.where(seg >= 16, t[16], t[segc] + (((t[segc + 1] - t[segc]) * (r2 & 511)) >> 9))
    var = min(max(model.var0_q8 + model.var1_q8 * counts, VAR_MIN_Q8), VAR_MAX_Q8)
    s_q8 = math.isqrt(var * 512)  # sqrt(2 var), Q8
    recip = (1 << 24) // s_q8  # 2^16 / sqrt(2 var)
    d = np.abs(counts * 16 - e)
    z = (d * recip) >> 8  # |B - E| / sqrt(2 var), Q12
    zc = np.minimum(z, 16383)
    x = (zc * zc) >> 16  # (B - E)^2 / (2 var), Q8
    kk = x >> 4
    a, b = EXP_Q16[kk], EXP_Q16[kk + 1]
    L = np.where(z >= 16384, 0, a - (((a - b) * (x & 15)) >> 4))
    p = bel.astype(np.int64) * L
    pmax = int(p.max())
    status = 0
    new = bel.astype(np.int64).copy()
    if pmax == 0:
        status = 1
    else:
        down = up = 0  # right / left shifts (the name t above is the model's table)
        qm = pmax
        while qm >= 65536:
            qm >>= 1
            down += 1
        while qm < 32768:
            qm <<= 1
            up += 1
        v = (p >> down) if down else (p << up)  # a power-of-two rescale: the peak lands in [2^15, 2^16)
        new = np.where(v == 0, 1, v)
    flat = new.ravel()
    c = int(np.argmax(flat))
    pq = min((int(flat[c]) << 16) // int(flat.sum()), 65535)
    return new.astype(np.uint16), {"peak_i": c // BAYES_N, "peak_j": c % BAYES_N, "peak_q16": pq, "status": status}


def bayes_float_reference(
    prior: np.ndarray, model: BayesModel, yaw_cdeg: int, pitch_cdeg: int, counts: int
) -> np.ndarray:
    """The same update in float64 (normalized to sum 1): Gaussian P(B|cell) with σ² = var0 + var1·B."""
    centre = (np.arange(BAYES_N) - 12) * BAYES_CELL_CDEG / 100.0
    dy = (centre - yaw_cdeg / 100.0)[:, None] / (model.width_yaw_cdeg / 100.0)
    dp = (centre - pitch_cdeg / 100.0)[None, :] / (model.width_pitch_cdeg / 100.0)
    r2 = np.minimum(dy**2 + dp**2, 2.0)
    e = np.interp(r2, np.arange(BAYES_TABLE) / 8.0, np.asarray(model.table_q4) / 16.0)
    var = min(max(model.var0_q8 + model.var1_q8 * counts, VAR_MIN_Q8), VAR_MAX_Q8) / 256.0
    like = np.exp(-0.5 * (counts - e) ** 2 / var)
    post = prior * like
    s = post.sum()
    return prior / prior.sum() if s == 0 else post / s


# --- CLI ------------------------------------------------------------------------------------------------------
def _parse_source(text: str) -> tuple[float, float]:
    try:
        y, p = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--source wants YAW,PITCH in degrees, got {text!r}") from None
    return y, p


def main(argv: Sequence[str] | None = None) -> int:
    """``seres-hil sim``: build the firmware if needed, run it under simavr, print the pty, serve."""
    ap = argparse.ArgumentParser(
        prog="seres-hil sim",
        allow_abbrev=False,
        description=(
            "Run the SeReS reference firmware on a simulated ATmega128 (simavr) with the mock's light physics. "
            "Prints the pty path first, then serves until SIGINT/SIGTERM."
        ),
    )
    ap.add_argument("--preset", choices=("ideal", "bench"), default="bench", help="light physics preset")
    ap.add_argument(
        "--source",
        type=_parse_source,
        default=(0.0, 0.0),
        metavar="YAW,PITCH",
        help="beacon direction in degrees (default 0,0)",
    )
    ap.add_argument("--seed", type=seed_arg, default=0, help="noise seed (default 0)")
    ap.add_argument("--response-table", metavar="CSV", help="measured response table (mock format)")
    ap.add_argument("--distance-cm", type=float, default=30.0, help="beacon distance (default 30 cm)")
    ap.add_argument(
        "--speed", type=float, default=1.0, help="simulated time per wall-clock time (1 = real time, 0 = unthrottled)"
    )
    ap.add_argument(
        "--no-hold", action="store_true", help="start the CPU at once instead of when a client opens the pty"
    )
    ap.add_argument("--eeprom", metavar="FILE", help="keep the module's EEPROM in FILE across runs")
    ap.add_argument(
        "--image",
        choices=tuple(IMAGES),
        default="release",
        help="firmware image: release (default, as flashed) or test (adds test hooks such as 0x1F STALL)",
    )
    ap.add_argument("-v", "--verbose", action="store_true", help="show the harness's log on stderr")
    ap.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (port, preset, source, seed) instead of the bare pty path",
    )
    args = ap.parse_args(argv)
    if args.speed < 0:
        ap.error("--speed must be >= 0")
    if args.response_table and not Path(args.response_table).is_file():
        ap.error(f"--response-table {args.response_table}: no such file")
    if args.eeprom and not Path(args.eeprom).resolve().parent.is_dir():
        ap.error(f"--eeprom {args.eeprom}: no such directory {Path(args.eeprom).parent}")
    try:
        sim = Simulator(
            preset=args.preset,
            source=args.source,
            seed=args.seed,
            response_table=args.response_table,
            distance_cm=args.distance_cm,
            speed=args.speed,
            hold=not args.no_hold,
            eeprom=args.eeprom,
            verbose=args.verbose,
            image=args.image,
        )
    except ValueError as e:
        print(f"seres-hil sim: {e}", file=sys.stderr)
        return 2
    stopping: list[int] = []  # a list append takes no lock: safe however often a signal comes (not Event.set)

    def on_signal(signum, frame):  # noqa: ARG001
        stopping.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            port = sim.start()
        except SimError as e:
            print(f"seres-hil sim: {e}", file=sys.stderr)
            return 2
        if args.json:
            import json

            print(
                json.dumps(
                    {
                        "port": port,
                        "preset": args.preset,
                        "source": list(args.source),
                        "seed": args.seed,
                        "distance_cm": args.distance_cm,
                    }
                ),
                flush=True,
            )
        else:
            print(port, flush=True)
        print(
            f"seres-hil sim: firmware on simulated ATmega128 at {port} (preset {args.preset}, "
            f"source {args.source[0]:g},{args.source[1]:g}, seed {args.seed}); Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        while not stopping and sim.running:
            time.sleep(0.2)
        if not sim.running and not stopping:
            print("seres-hil sim: the harness ended: " + " | ".join(sim.stderr_tail[-5:]), file=sys.stderr)
            return 1
        return 0
    finally:
        sim.stop()
        for s, h in old.items():
            signal.signal(s, h)


if __name__ == "__main__":
    raise SystemExit(main())
