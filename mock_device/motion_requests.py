"""The mock module's requests that move the servos and read the detector: MOVE, READ, SWEEP and ABORT.

MOVE and READ block the main loop for their virtual duration. A SWEEP streams SAMPLE frames and a DONE
while the module is busy; an ABORT during it stops it at once (no SAMPLE after it) and is ACKed after the
park; an idle ABORT parks and ACKs (SPEC §4.3). Units: centidegrees and milliseconds on the wire, virtual
seconds for waits, 10-bit ADC counts.
"""

from __future__ import annotations

import numpy as np

from protocol import Message
from protocol.messages import (
    MAX_RAW_READ,
    MAX_SWEEP_SAMPLES,
    Abort,
    Ack,
    Done,
    ErrorCode,
    Move,
    Moved,
    Read,
    ReadingRaw,
    ReadingStats,
    Sample,
    Sweep,
    SweepStatus,
)

from .mainloop import MainLoop
from .state import DOCK_FACES, FACE_YAW_STEP_DEG, _SweepState

ADC_CONVERSION_S = 0.0002  # one ADC conversion, virtual seconds (SPEC §7)
MAX_READ = 4096
MAX_ABORTS = 4  # different ABORTs noted during one sweep (SPEC §2.3)


class MotionRequests(MainLoop):
    """The handlers of ``MockModule`` for MOVE, READ, SWEEP and ABORT, and the moves and samples they make."""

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
                self._park_and_ack(sweep.aborts, busy=True)
        finally:
            self._sweep = None

    def _park_and_ack(self, abort_seqs: list[int], busy: bool = False) -> None:
        """Park the servos, then ACK each ABORT (by its seq). ``busy``: the end of a SWEEP or LOCATE, which
        stays busy while parking (the link is served, further ABORTs are noted in the same list)."""
        self._move_to(0, 0, 0, busy=busy)
        for s in abort_seqs:
            self._executing = Abort()
            self._reply(s, Abort.TYPE, Ack(acked_type=Abort.TYPE))

    def _on_abort(self, seq: int, msg: Abort) -> None:
        if self._sweep is not None:  # the sweep stops at once, then parks and ACKs (SPEC §4.3)
            if len(self._sweep.aborts) < MAX_ABORTS:
                self._sweep.aborts.append(seq)
        else:
            self._park_and_ack([seq])
