"""``Simulator``: the reference firmware under simavr (``firmware/sim/harness.c``) with the light physics
attached.

The harness bridges UART0 to a pty and, over a line protocol on its stdin/stdout, asks for the millivolts
of each ADC conversion (answered by ``PhysicsServer``); it also reports marker-pin edges (CPU cycles),
resets and the stack's peak. A context manager; ``port`` is the pty.
"""

from __future__ import annotations

import subprocess
import sys
import threading
from collections import deque
from pathlib import Path

from .sim_build import HARNESS, IMAGES, SimError, build
from .sim_physics import PhysicsServer

MARK_PIN = 7  # PORTC pin the firmware raises while it computes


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
