"""The on-board sweep of ``Module`` (a mixin): stream SAMPLE frames, check them point by point, recover.

A gap (lost frame), a module reset, a disconnect or a silent link stops the stream, and the sweep is
re-issued from the first missing point, so the caller sees every point exactly once, in order, each with
the pose the module reported with its samples. Degrees in, degrees out. Used only by ``seres_hil.link``.
"""

from __future__ import annotations

import time
from collections.abc import Generator, Iterator
from typing import TYPE_CHECKING

import serial

from protocol import messages as m

from .link_types import (
    DeviceError,
    DeviceTimeout,
    Disconnected,
    Identity,
    LinkCounters,
    LinkError,
    SweepAborted,
    SweepPoint,
    cdeg_to_deg,
    deg_to_cdeg,
)

if TYPE_CHECKING:
    import threading

    import protocol as p


class SweepMixin:
    """``Module.sweep`` and its helpers; the attributes it uses are ``Module``'s."""

    if TYPE_CHECKING:  # what the mixin uses of ``Module`` (seres_hil.link), declared for the type checker
        port: str
        timeout: float  # s
        retries: int
        reconnect_s: float  # s
        speed_cdeg_s: int  # centidegrees per second
        counters: LinkCounters
        identity: Identity | None
        _lock: threading.RLock
        _abort_event: threading.Event
        _reset_flag: bool
        _needs_reconnect: bool
        _crc_seen: bool
        _pose_cdeg: tuple[int, int]

        @property
        def is_open(self) -> bool: ...
        def abort(self) -> None: ...
        def check_pose(self, yaw: float, pitch: float) -> None: ...
        def reconnect(self) -> None: ...
        def request(self, msg: m.Message, extra_s: float = 0.0, reply: tuple[type, ...] | None = None) -> m.Message: ...
        def _sampling_s(self, n: int) -> float: ...
        def _motion_s(self, yaw_cdeg: int, pitch_cdeg: int, settle_ms: float | None = None) -> float: ...
        def _after_reset(self) -> None: ...
        def _next_seq(self) -> int: ...
        def _send(self, msg: m.Message, seq: int) -> None: ...
        def _poll(self, until: float) -> p.Frame | None: ...
        def _note_uptime(self, msg: m.Message) -> None: ...
        def _device_error(self, err: m.Error, name: str) -> DeviceError: ...

    def sweep(
        self,
        axis: str,
        start: float,
        stop: float,
        step: float,
        other: float = 0.0,
        samples: int = 1,
        face: int = 0,
        settle_ms: int = 0,
        first_index: int = 0,
    ) -> Iterator[SweepPoint]:
        """Run an on-board sweep of ``axis`` ('yaw' | 'pitch') and yield every point once, in order.

        Angles in degrees; ``samples`` per point (1..24). Point ``i`` is ``start + i·step``; its index is
        ``first_index + i``. Lost, duplicated or stale frames, module resets and (with ``reconnect_s``)
        disconnects and silent links are recovered by re-issuing the sweep from the first missing point.
        Each point carries the pose the module reported with its samples.
        """
        ax = {"yaw": m.Axis.YAW, "pitch": m.Axis.PITCH}.get(axis)
        if ax is None:
            raise ValueError(f"axis {axis!r} is not 'yaw' or 'pitch'")
        if step == 0 or (stop - start) * step < 0:
            raise ValueError(f"step {step}° does not lead from {start}° to {stop}°")
        if not 1 <= samples <= m.MAX_SWEEP_SAMPLES:
            raise ValueError(f"samples per point {samples} is outside 1..{m.MAX_SWEEP_SAMPLES}")
        faces = self.identity.dock_faces if self.identity else 4
        if not 0 <= face < faces:
            raise ValueError(f"face {face} does not exist; this module has faces 0..{faces - 1}")
        s0, s1, st, oc = deg_to_cdeg(start), deg_to_cdeg(stop), deg_to_cdeg(step), deg_to_cdeg(other)
        if st == 0:
            raise ValueError(f"step {step}° is smaller than the protocol's 0.01° resolution")
        n_points = (s1 - s0) // st + 1
        for i in (0, n_points - 1):
            pos = s0 + i * st
            y, pt = (pos, oc) if ax == m.Axis.YAW else (oc, pos)
            self.check_pose(cdeg_to_deg(y), cdeg_to_deg(pt))
        per_point_s = (abs(st) / max(self.speed_cdeg_s, 1)) + settle_ms / 1000.0 + self._sampling_s(samples)
        done = 0  # points delivered so far
        stalls = 0
        finished = False
        try:
            while done < n_points:
                with self._lock:
                    got, status = yield from self._sweep_attempt(
                        ax, face, s0, st, oc, samples, settle_ms, first_index, done, n_points, per_point_s
                    )
                if got:
                    stalls = 0
                done += got
                if done >= n_points:
                    break
                if status in ("aborted", "abort-requested"):
                    finished = status == "aborted"
                    raise SweepAborted(f"{self.port}: sweep aborted at point {first_index + done}")
                stalls += 1
                if stalls > 2 * (self.retries + 1):
                    raise DeviceTimeout(
                        f"{self.port}: sweep stalled at point {first_index + done} after {stalls} restarts"
                    )
                self.counters.sweep_restarts += 1
                with self._lock:
                    self._recover_sweep()
            finished = True
        finally:
            if not finished and self.is_open:
                # the caller stopped early (break, Ctrl-C, an error): stop the module and park it
                try:
                    self.abort()
                except LinkError:
                    pass

    def request_abort(self) -> None:
        """Ask a running sweep (in another thread) to stop after the current point. Thread-safe.

        The request stays set until ``clear_abort()``, so one made just before a sweep starts still counts.
        """
        self._abort_event.set()

    def clear_abort(self) -> None:
        """Forget an earlier ``request_abort`` (a runner calls this as it starts or resumes)."""
        self._abort_event.clear()

    def _sweep_attempt(
        self,
        ax: int,
        face: int,
        s0: int,
        st: int,
        oc: int,
        samples: int,
        settle_ms: int,
        first_index: int,
        done: int,
        n_points: int,
        per_point_s: float,
    ) -> Generator[SweepPoint, None, tuple[int, str]]:
        """One SWEEP request covering points done..n_points-1. Returns (points delivered, end status)."""
        start_c = s0 + done * st
        stop_c = s0 + (n_points - 1) * st
        if self._reset_flag:
            self._after_reset()
        seq = self._next_seq()
        expected = done
        try:
            self._send(m.Sweep(ax, face, start_c, stop_c, st, oc, samples, settle_ms, first_index + done), seq)
            first_pose = (start_c, oc) if ax == m.Axis.YAW else (oc, start_c)
            first_wait = max(abs(first_pose[0] - self._pose_cdeg[0]), abs(first_pose[1] - self._pose_cdeg[1]))
            deadline = time.monotonic() + self.timeout + per_point_s + first_wait / max(self.speed_cdeg_s, 1)
            while True:
                frame = self._poll(deadline)
                if frame is None:
                    if self._crc_seen and time.monotonic() < deadline:
                        continue  # a corrupted frame: the gap check finds out whether it was a sample
                    self.counters.timeouts += 1
                    return expected - done, "timeout"
                if self._reset_flag:
                    return expected - done, "reset"
                if frame.seq != seq:
                    self.counters.stale_frames += frame.seq != 0
                    continue
                msg = frame.msg
                if isinstance(msg, m.Error):
                    if msg.code == m.ErrorCode.BUSY:
                        return expected - done, "busy"
                    raise self._device_error(msg, "SWEEP")
                if isinstance(msg, m.Sample):
                    idx = msg.index - first_index
                    if idx < expected:
                        self.counters.duplicate_samples += 1
                        continue
                    if idx > expected:
                        self.counters.lost_samples += idx - expected
                        return expected - done, "gap"
                    self._note_uptime(msg)
                    if self._reset_flag:  # this sample's uptime went backwards: not of our sweep
                        return expected - done, "reset"
                    pose = (msg.yaw_cdeg, msg.pitch_cdeg)
                    self._pose_cdeg = pose
                    yield SweepPoint(
                        msg.index,
                        cdeg_to_deg(pose[0]),
                        cdeg_to_deg(pose[1]),
                        msg.face,
                        tuple(msg.samples),
                        msg.uptime_ms,
                    )
                    expected += 1
                    if self._abort_event.is_set() and expected < n_points:
                        return expected - done, "abort-requested"
                    deadline = time.monotonic() + self.timeout + per_point_s
                elif isinstance(msg, m.Done):
                    status = "aborted" if msg.status == m.SweepStatus.ABORTED else "done"
                    return expected - done, status if expected < n_points else "done"
        except (serial.SerialException, OSError) as e:
            if self.reconnect_s <= 0:
                raise Disconnected(f"{self.port}: connection lost during sweep ({e})") from None
            self._needs_reconnect = True
            return expected - done, "disconnect"

    def _recover_sweep(self) -> None:
        """Bring the module back to idle after a broken stream: reconnect if needed, else ABORT."""
        park_s = self._motion_s(0, 0)
        self._pose_cdeg = (0, 0)  # an abort parks, a reset boots at the park pose
        if self._needs_reconnect:
            self._needs_reconnect = False
            self.reconnect()
            return
        if self._reset_flag:
            self._after_reset()
            return
        self.request(m.Abort(), extra_s=park_s + 0.5, reply=(m.Ack,))
