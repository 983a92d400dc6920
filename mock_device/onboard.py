"""The mock's on-board model store and LOCATE (SPEC.md §9.1, §9.2), as the reference firmware does them.

The model lives in an emulated EEPROM of two slots (the one in force and the spare an upload writes into),
each with a directory record (generation, size, CRC-32). MODEL_BEGIN invalidates the spare's record,
MODEL_CHUNK writes bytes into the spare slot, MODEL_COMMIT checks the whole image's CRC-32 and header and
only then writes the spare's record with the next generation: a torn upload (a reset, a lost chunk, a
wrong CRC) leaves the model in force untouched. EEPROM writes take `EE_WRITE_S` of virtual time per byte
that changes, as the ATmega128's do; the store survives ``reset()`` (EEPROM), the upload in progress does
not (RAM).

LOCATE runs `protocol.onboard` (the normative fixed-point algorithm) with this module's own readings; the
CPU cycle fields of LOCATE_STEP are 0 (the mock has no CPU to count).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from protocol import onboard as ob
from protocol.messages import (
    Ack,
    ErrorCode,
    Locate,
    LocateResult,
    LocateStep,
    ModelBegin,
    ModelChunk,
    ModelCommit,
    ModelInfo,
    ModelInfoRequest,
)

if TYPE_CHECKING:
    from .device import MockModule

REQUEST_TYPES = (ModelBegin.TYPE, ModelChunk.TYPE, ModelCommit.TYPE, ModelInfoRequest.TYPE, Locate.TYPE)
STREAMING_TYPE = Locate.TYPE  # like SWEEP: never replayed, a duplicate of the last one started is ignored
EE_WRITE_S = 0.0085  # one EEPROM byte written (ATmega128 datasheet: 8.5 ms)
MAX_CHUNK = 60
MAX_READINGS = 40
MAX_SAMPLES = 64


@dataclass
class _Upload:
    tag: int
    size: int
    crc: int
    slot: int
    boot: int  # the boot it belongs to: a reset ends it


class Onboard:
    """The MODEL_* and LOCATE handlers of one `MockModule` (``handlers()`` maps types to them)."""

    def __init__(self, dev: MockModule) -> None:
        self.dev = dev
        self.slots = [bytearray(b"\xff" * ob.MAX_IMAGE) for _ in range(2)]
        self.records: list[tuple[int, int, int] | None] = [None, None]  # (generation, size, crc32)
        self._upload: _Upload | None = None

    def handlers(self) -> dict[int, Callable[[int, Any], None]]:
        """By message TYPE: each handler takes (seq, its own message class), hence Any for the message."""
        return {
            ModelBegin.TYPE: self._on_begin,
            ModelChunk.TYPE: self._on_chunk,
            ModelCommit.TYPE: self._on_commit,
            ModelInfoRequest.TYPE: self._on_info,
            Locate.TYPE: self._on_locate,
        }

    # -- the store --------------------------------------------------------------------------------------
    def active(self) -> int | None:
        """The slot in force: the valid record with the highest generation, or None."""
        live = [(r[0], s) for s, r in enumerate(self.records) if r is not None]
        return max(live)[1] if live else None

    def image(self) -> ob.ModelImage | None:
        s = self.active()
        if s is None:
            return None
        _, size, _ = self.records[s]  # type: ignore[misc]
        return ob.ModelImage.from_bytes(bytes(self.slots[s][:size]))

    def _write(self, slot: int, offset: int, data: bytes) -> None:
        buf = self.slots[slot]
        changed = sum(1 for k, v in enumerate(data) if buf[offset + k] != v)
        buf[offset : offset + len(data)] = data
        self.dev._wait(changed * EE_WRITE_S, busy=False)

    def _upload_of(self, tag: int) -> _Upload | None:
        up = self._upload
        return up if up is not None and up.tag == tag and up.boot == self.dev.boot_count else None

    def _on_begin(self, seq: int, msg: ModelBegin) -> None:
        d = self.dev
        if msg.format != ob.FORMAT:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 3)
        if not ob.HEADER.size + 4 <= msg.size <= ob.MAX_IMAGE:
            return d._refuse(seq, msg.TYPE, ErrorCode.OUT_OF_RANGE, 1)
        spare = 1 if self.active() == 0 else 0
        if self.records[spare] is not None:
            self.records[spare] = None
            d._wait(EE_WRITE_S, busy=False)  # the record's magic byte
        self._upload = _Upload(msg.upload, msg.size, msg.crc32, spare, d.boot_count)
        d._reply(seq, msg.TYPE, Ack(acked_type=msg.TYPE))

    def _on_chunk(self, seq: int, msg: ModelChunk) -> None:
        d = self.dev
        up = self._upload_of(msg.upload)
        if up is None:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 0)
        if not 1 <= len(msg.data) <= MAX_CHUNK:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 2)
        if msg.offset + len(msg.data) > up.size:
            return d._refuse(seq, msg.TYPE, ErrorCode.OUT_OF_RANGE, 1)
        self._write(up.slot, msg.offset, bytes(msg.data))
        d._reply(seq, msg.TYPE, Ack(acked_type=msg.TYPE))

    def _on_commit(self, seq: int, msg: ModelCommit) -> None:
        d = self.dev
        up = self._upload_of(msg.upload)
        if up is None:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 0)
        data = bytes(self.slots[up.slot][: up.size])
        d._wait(up.size * 12e-6, busy=False)  # the CRC over the EEPROM
        if ob.crc32(data) != up.crc:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 1)
        try:
            ob.ModelImage.from_bytes(data)
        except ValueError:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 2)
        gen = max((r[0] for r in self.records if r is not None), default=0) + 1
        d._wait(12 * EE_WRITE_S, busy=False)  # the 12-byte directory record
        self.records[up.slot] = (gen & 0xFFFF, up.size, up.crc)
        self._upload = None
        d._reply(seq, msg.TYPE, Ack(acked_type=msg.TYPE))

    def _on_info(self, seq: int, msg: ModelInfoRequest) -> None:
        s = self.active()
        if s is None:
            info = ModelInfo()
        else:
            gen, size, crc = self.records[s]  # type: ignore[misc]
            info = ModelInfo(present=1, format=ob.FORMAT, size=size, crc32=crc, generation=gen)
        self.dev._reply(seq, msg.TYPE, info)

    # -- LOCATE -------------------------------------------------------------------------------------------
    def _on_locate(self, seq: int, msg: Locate) -> None:
        from .device import _SweepState

        d = self.dev
        if d._last_sweep == (seq, msg):
            return  # a duplicate of the last LOCATE started: ignored, as a SWEEP's
        if not 1 <= msg.max_readings <= MAX_READINGS:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 0)
        if not 1 <= msg.samples <= MAX_SAMPLES:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 1)
        if msg.threshold_q16 == 0:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 2)
        img = self.image()
        if img is None:
            return d._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, 3)
        sweep = d._sweep = _SweepState(seq=seq, points=msg.max_readings)
        d._cache = None
        d._last_sweep = (seq, msg)
        crc = self.records[self.active()][2]  # type: ignore[index]
        try:
            n = msg.samples
            vt = ob.vt_table(img, n)
            bel = ob.new_belief()
            readings = 0
            status = 2
            while readings < msg.max_readings:
                cand, scores = ob.choose(img, vt, bel)
                d._service(busy=True)
                if sweep.aborts:
                    break
                y, p = (int(v) for v in ob.CANDIDATES_CDEG[cand])
                d._move_to(y, p, d.servos.settle_ms, busy=True)
                if sweep.aborts:
                    break
                ry, rp = d.servos.reported_cdeg(d.clock.now())
                total = int(np.sum(d._sample(0, n, busy=True)))
                if sweep.aborts:
                    break
                bel = ob.update(img, vt, bel, ry, rp, ob.b16_of(total, n))
                readings += 1
                pi, pj, pq, nq = ob.summary(bel)
                d._send(
                    LocateStep(
                        reading=readings,
                        candidate=cand,
                        yaw_cdeg=ry,
                        pitch_cdeg=rp,
                        sum=total,
                        peak_i=pi,
                        peak_j=pj,
                        peak_q16=pq,
                        none_q16=nq,
                        gain_mnats=ob.gain_mnats(scores[cand]),
                    ),
                    seq,
                )
                sweep.sent += 1
                if nq >= ob.NONE_STOP_Q16 or pq >= msg.threshold_q16:
                    break
            pi, pj, pq, nq = ob.summary(bel)
            if sweep.aborts:
                status = 3
            elif nq > 32768:
                status = 1
            elif pq >= msg.threshold_q16:
                status = 0
            d._send(
                LocateResult(
                    status=status, readings=readings, peak_i=pi, peak_j=pj, peak_q16=pq, none_q16=nq, model_crc32=crc
                ),
                seq,
            )
            if sweep.aborts:
                sweep.stopping = True
                d._park_and_ack(sweep.aborts, busy=True)
        finally:
            d._sweep = None
