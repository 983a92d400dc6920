"""The firmware's optional on-board computation messages (types 0x10-0x1F; firmware/README.md, "Optional
messages"): protocol v1 message dataclasses for the EIM, the fixed-point Bayes grid and the STALL test hook,
and ``decode_any`` for frames the standard codec does not know. Angles in centidegrees (cdeg)."""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from protocol import codec as pc
from protocol import messages as pm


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
