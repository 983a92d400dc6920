"""The messages of SeReS protocol v1, as typed dataclasses.

Each message class carries its wire ``TYPE`` code and a ``LAYOUT``: the ordered ``(field, struct-code)``
pairs of its fixed part, little-endian. Classes with a ``TAIL`` end in a variable-length array of uint16
(raw ADC samples). ``protocol/SPEC.md`` is the normative description; this table is the same thing in code,
and ``SCHEMA_HASH`` is computed from it, so any change to a layout changes the hash.

Units on the wire: angles in centidegrees (int16), times in milliseconds (uint32), brightness in raw ADC
counts (uint16, 10-bit). The dataclasses keep the wire units; the client converts to degrees.
"""

from __future__ import annotations

import binascii
import functools
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import ClassVar

PROTOCOL_VERSION = 1
MAX_PAYLOAD = 64  # bytes of body, excluding the 4-byte header and the 2-byte CRC
HEADER = struct.Struct("<BBH")  # version, type, seq
MAX_RAW_READ = 28  # samples that fit in one READING_RAW body
MAX_SWEEP_SAMPLES = 24  # samples per point that fit in one SAMPLE body


class Axis(IntEnum):
    YAW = 0
    PITCH = 1


class ErrorCode(IntEnum):
    """Codes carried by ERROR. See SPEC.md §6."""

    BAD_VERSION = 1  # header version is not 1
    UNKNOWN_TYPE = 2  # message type not known to this firmware
    BAD_LENGTH = 3  # body length does not match the type's layout
    OUT_OF_RANGE = 4  # an argument is outside its range (e.g. MOVE beyond the servo limits)
    BUSY = 5  # a sweep is running; only PING, STATUS, ABORT, HELLO are served
    BAD_ARGUMENT = 6  # an argument is malformed (zero step, n = 0, unknown face, unknown key)
    NOT_SUPPORTED = 7  # a known, optional command this firmware does not implement
    INTERNAL = 8  # firmware fault


class ConfigKey(IntEnum):
    SERVO_SPEED = 1  # centidegrees per second, 100..60000
    SETTLE_MS = 2  # milliseconds after motion ends before the reply / first sample, 0..5000
    ADC_AVERAGING = 3  # ADC conversions averaged into each reported sample, 1..64


class SweepStatus(IntEnum):
    COMPLETE = 0
    ABORTED = 1
    ERROR = 2


@dataclass(frozen=True)
class Message:
    TYPE: ClassVar[int]
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = ()
    TAIL: ClassVar[str | None] = None  # name of a trailing array field (uint16, or TAIL_CODE)
    TAIL_CODE: ClassVar[str] = "H"  # struct code of the trailing array's items: "H" (core), "B" (MODEL_CHUNK)

    @classmethod
    def struct(cls) -> struct.Struct:
        """The fixed part of the body (little-endian), compiled once per layout."""
        return _layout_struct(cls.LAYOUT)


@functools.cache
def _layout_struct(layout: tuple[tuple[str, str], ...]) -> struct.Struct:
    return struct.Struct("<" + "".join(code for _, code in layout))


# --- requests (host -> module), types 0x01..0x3F ----------------------------------------------------------
@dataclass(frozen=True)
class HelloRequest(Message):
    TYPE: ClassVar[int] = 0x01
    LAYOUT: ClassVar = (("host_version", "B"),)
    host_version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class Ping(Message):
    TYPE: ClassVar[int] = 0x02
    LAYOUT: ClassVar = (("token", "I"),)
    token: int = 0


@dataclass(frozen=True)
class Move(Message):
    TYPE: ClassVar[int] = 0x03
    LAYOUT: ClassVar = (("yaw_cdeg", "h"), ("pitch_cdeg", "h"))
    yaw_cdeg: int = 0
    pitch_cdeg: int = 0


@dataclass(frozen=True)
class Read(Message):
    TYPE: ClassVar[int] = 0x04
    LAYOUT: ClassVar = (("face", "B"), ("n", "H"))
    face: int = 0
    n: int = 1


@dataclass(frozen=True)
class Sweep(Message):
    TYPE: ClassVar[int] = 0x05
    LAYOUT: ClassVar = (
        ("axis", "B"),
        ("face", "B"),
        ("start_cdeg", "h"),
        ("stop_cdeg", "h"),
        ("step_cdeg", "h"),
        ("other_cdeg", "h"),
        ("samples", "B"),
        ("settle_ms", "H"),
        ("first_index", "H"),
    )
    axis: int = Axis.YAW
    face: int = 0
    start_cdeg: int = -5000
    stop_cdeg: int = 5000
    step_cdeg: int = 100
    other_cdeg: int = 0
    samples: int = 1
    settle_ms: int = 0
    first_index: int = 0


@dataclass(frozen=True)
class Abort(Message):
    TYPE: ClassVar[int] = 0x06


@dataclass(frozen=True)
class StatusRequest(Message):
    TYPE: ClassVar[int] = 0x07


@dataclass(frozen=True)
class ConfigGet(Message):
    TYPE: ClassVar[int] = 0x08
    LAYOUT: ClassVar = (("key", "B"),)
    key: int = ConfigKey.SERVO_SPEED


@dataclass(frozen=True)
class ConfigSet(Message):
    TYPE: ClassVar[int] = 0x09
    LAYOUT: ClassVar = (("key", "B"), ("value", "i"))
    key: int = ConfigKey.SERVO_SPEED
    value: int = 0


# --- replies and stream frames (module -> host), types 0x80..0xFF -----------------------------------------
@dataclass(frozen=True)
class Hello(Message):
    TYPE: ClassVar[int] = 0x81
    LAYOUT: ClassVar = (
        ("protocol_version", "B"),
        ("schema_hash", "I"),
        ("fw_major", "B"),
        ("fw_minor", "B"),
        ("fw_patch", "B"),
        ("module_id", "H"),
        ("adc_bits", "B"),
        ("yaw_min_cdeg", "h"),
        ("yaw_max_cdeg", "h"),
        ("pitch_min_cdeg", "h"),
        ("pitch_max_cdeg", "h"),
        ("dock_faces", "B"),
        ("boot_count", "H"),
    )
    protocol_version: int = PROTOCOL_VERSION
    schema_hash: int = 0
    fw_major: int = 0
    fw_minor: int = 0
    fw_patch: int = 0
    module_id: int = 0
    adc_bits: int = 10
    yaw_min_cdeg: int = -5000
    yaw_max_cdeg: int = 5000
    pitch_min_cdeg: int = -5000
    pitch_max_cdeg: int = 5000
    dock_faces: int = 4
    boot_count: int = 0


@dataclass(frozen=True)
class Pong(Message):
    TYPE: ClassVar[int] = 0x82
    LAYOUT: ClassVar = (("token", "I"), ("uptime_ms", "I"))
    token: int = 0
    uptime_ms: int = 0


@dataclass(frozen=True)
class Moved(Message):
    TYPE: ClassVar[int] = 0x83
    LAYOUT: ClassVar = (("yaw_cdeg", "h"), ("pitch_cdeg", "h"), ("uptime_ms", "I"))
    yaw_cdeg: int = 0
    pitch_cdeg: int = 0
    uptime_ms: int = 0


@dataclass(frozen=True)
class ReadingRaw(Message):
    TYPE: ClassVar[int] = 0x84
    LAYOUT: ClassVar = (("face", "B"), ("uptime_ms", "I"))
    TAIL: ClassVar = "samples"
    face: int = 0
    uptime_ms: int = 0
    samples: tuple[int, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class ReadingStats(Message):
    TYPE: ClassVar[int] = 0x85
    LAYOUT: ClassVar = (
        ("face", "B"),
        ("uptime_ms", "I"),
        ("count", "H"),
        ("sum", "I"),
        ("sum_sq", "I"),
        ("min", "H"),
        ("max", "H"),
    )
    face: int = 0
    uptime_ms: int = 0
    count: int = 0
    sum: int = 0
    sum_sq: int = 0
    min: int = 0
    max: int = 0


@dataclass(frozen=True)
class Sample(Message):
    TYPE: ClassVar[int] = 0x86
    LAYOUT: ClassVar = (
        ("index", "H"),
        ("yaw_cdeg", "h"),
        ("pitch_cdeg", "h"),
        ("face", "B"),
        ("uptime_ms", "I"),
    )
    TAIL: ClassVar = "samples"
    index: int = 0
    yaw_cdeg: int = 0
    pitch_cdeg: int = 0
    face: int = 0
    uptime_ms: int = 0
    samples: tuple[int, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class Done(Message):
    TYPE: ClassVar[int] = 0x87
    LAYOUT: ClassVar = (("points", "H"), ("sent", "H"), ("status", "B"))
    points: int = 0
    sent: int = 0
    status: int = SweepStatus.COMPLETE


@dataclass(frozen=True)
class Ack(Message):
    TYPE: ClassVar[int] = 0x88
    LAYOUT: ClassVar = (("acked_type", "B"),)
    acked_type: int = 0


@dataclass(frozen=True)
class Status(Message):
    TYPE: ClassVar[int] = 0x89
    LAYOUT: ClassVar = (
        ("yaw_cdeg", "h"),
        ("pitch_cdeg", "h"),
        ("busy", "B"),
        ("uptime_ms", "I"),
        ("frames_rx", "I"),
        ("frames_tx", "I"),
        ("crc_errors", "I"),
        ("framing_errors", "I"),
        ("overruns", "I"),
        ("unknown_types", "I"),
    )
    yaw_cdeg: int = 0
    pitch_cdeg: int = 0
    busy: int = 0
    uptime_ms: int = 0
    frames_rx: int = 0
    frames_tx: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    overruns: int = 0
    unknown_types: int = 0


@dataclass(frozen=True)
class Config(Message):
    TYPE: ClassVar[int] = 0x8A
    LAYOUT: ClassVar = (("key", "B"), ("value", "i"))
    key: int = ConfigKey.SERVO_SPEED
    value: int = 0


@dataclass(frozen=True)
class Error(Message):
    TYPE: ClassVar[int] = 0xFF
    LAYOUT: ClassVar = (("code", "B"), ("ref_type", "B"), ("ref_seq", "H"), ("detail", "h"))
    code: int = ErrorCode.INTERNAL
    ref_type: int = 0
    ref_seq: int = 0
    detail: int = 0


# --- optional messages (SPEC.md §9): outside the schema hash, discovered with CAPABILITIES -------------------
@dataclass(frozen=True)
class CapabilitiesRequest(Message):
    """0x0A: which request types does this module implement? Optional: a module without it answers
    ERROR UNKNOWN_TYPE, which means "the v1 core (0x01-0x09) and nothing else"."""

    TYPE: ClassVar[int] = 0x0A


@dataclass(frozen=True)
class Capabilities(Message):
    """0x8B: bit t of ``request_types_lo`` set = request type t (0x00-0x1F) implemented; bit t-32 of
    ``request_types_hi`` the same for 0x20-0x3F."""

    TYPE: ClassVar[int] = 0x8B
    LAYOUT: ClassVar = (("request_types_lo", "I"), ("request_types_hi", "I"))
    request_types_lo: int = 0
    request_types_hi: int = 0

    @classmethod
    def of(cls, types: Iterable[int]) -> Capabilities:
        """The reply that lists request ``types`` (each 0x00..0x3F)."""
        lo = hi = 0
        for t in types:
            if not 0 <= t <= 0x3F:
                raise ValueError(f"request type 0x{t:02X} is outside 0x00..0x3F")
            if t < 32:
                lo |= 1 << t
            else:
                hi |= 1 << (t - 32)
        return cls(lo, hi)

    def types(self) -> tuple[int, ...]:
        """The request types listed, ascending."""
        bits = self.request_types_lo | (self.request_types_hi << 32)
        return tuple(t for t in range(64) if bits >> t & 1)


# On-board model and localization (SPEC.md §9.1, §9.2; the algorithm is protocol/onboard.py).
@dataclass(frozen=True)
class ModelBegin(Message):
    """0x15: start an upload of a model image of ``size`` bytes whose CRC-32 is ``crc32`` into the module's
    spare EEPROM slot. ``upload`` tags the chunks and the commit. Reply ACK (0x15) or ERROR."""

    TYPE: ClassVar[int] = 0x15
    LAYOUT: ClassVar = (("upload", "H"), ("size", "H"), ("crc32", "I"), ("format", "B"))
    upload: int = 0
    size: int = 0
    crc32: int = 0
    format: int = 1


@dataclass(frozen=True)
class ModelChunk(Message):
    """0x16: bytes ``data`` (1..48) of the image at ``offset``, written to EEPROM before the reply (ACK 0x16:
    about 8.5 ms per changed byte)."""

    TYPE: ClassVar[int] = 0x16
    LAYOUT: ClassVar = (("upload", "H"), ("offset", "H"))
    TAIL: ClassVar = "data"
    TAIL_CODE: ClassVar = "B"
    upload: int = 0
    offset: int = 0
    data: tuple[int, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class ModelCommit(Message):
    """0x17: check the uploaded image's CRC-32 and, if it matches, make it the model in force (ACK 0x17);
    a mismatch is ERROR BAD_ARGUMENT and the previous model stays."""

    TYPE: ClassVar[int] = 0x17
    LAYOUT: ClassVar = (("upload", "H"),)
    upload: int = 0


@dataclass(frozen=True)
class ModelInfoRequest(Message):
    """0x18: which model is in force?"""

    TYPE: ClassVar[int] = 0x18


@dataclass(frozen=True)
class ModelInfo(Message):
    """0x98: ``present`` 1 if a model is in force; its format, size (bytes), CRC-32 and generation (commits)."""

    TYPE: ClassVar[int] = 0x98
    LAYOUT: ClassVar = (("present", "B"), ("format", "B"), ("size", "H"), ("crc32", "I"), ("generation", "H"))
    present: int = 0
    format: int = 0
    size: int = 0
    crc32: int = 0
    generation: int = 0


@dataclass(frozen=True)
class Locate(Message):
    """0x19: localize the beacon on board: at most ``max_readings`` readings of ``samples`` samples, stop when
    P(peak cell) >= ``threshold_q16`` / 65536. Streams LOCATE_STEP per reading, then LOCATE_RESULT."""

    TYPE: ClassVar[int] = 0x19
    LAYOUT: ClassVar = (("max_readings", "B"), ("samples", "B"), ("threshold_q16", "H"))
    max_readings: int = 12
    samples: int = 8
    threshold_q16: int = 58982


@dataclass(frozen=True)
class LocateStep(Message):
    """0x99: one reading of a LOCATE: its number, the candidate chosen and the reported pose, the samples'
    sum, the belief's peak cell and P(peak), P(none) (Q16), the policy's gain (millinats) and the CPU cycles
    of the choice and of the update."""

    TYPE: ClassVar[int] = 0x99
    LAYOUT: ClassVar = (("reading", "B"), ("candidate", "B"), ("yaw_cdeg", "h"), ("pitch_cdeg", "h"),
                        ("sum", "H"), ("peak_i", "B"), ("peak_j", "B"), ("peak_q16", "H"), ("none_q16", "H"),
                        ("gain_mnats", "H"), ("policy_cycles", "I"), ("update_cycles", "I"))  # fmt: skip
    reading: int = 0
    candidate: int = 0
    yaw_cdeg: int = 0
    pitch_cdeg: int = 0
    sum: int = 0
    peak_i: int = 0
    peak_j: int = 0
    peak_q16: int = 0
    none_q16: int = 0
    gain_mnats: int = 0
    policy_cycles: int = 0
    update_cycles: int = 0


LOCATE_STATUS = {0: "localized", 1: "not-found", 2: "ambiguous", 3: "aborted"}


@dataclass(frozen=True)
class LocateResult(Message):
    """0x9A (0x1A is no request): the end of a LOCATE: status (`LOCATE_STATUS`), readings used, peak cell,
    P(peak) and P(none) (Q16), and the CRC-32 of the model it used."""

    TYPE: ClassVar[int] = 0x9A
    LAYOUT: ClassVar = (("status", "B"), ("readings", "B"), ("peak_i", "B"), ("peak_j", "B"),
                        ("peak_q16", "H"), ("none_q16", "H"), ("model_crc32", "I"))  # fmt: skip
    status: int = 0
    readings: int = 0
    peak_i: int = 0
    peak_j: int = 0
    peak_q16: int = 0
    none_q16: int = 0
    model_crc32: int = 0


# The v1 core: what the schema hash covers and every module implements.
MESSAGES: tuple[type[Message], ...] = (
    HelloRequest, Ping, Move, Read, Sweep, Abort, StatusRequest, ConfigGet, ConfigSet,
    Hello, Pong, Moved, ReadingRaw, ReadingStats, Sample, Done, Ack, Status, Config, Error,
)  # fmt: skip
# Optional messages this package can encode and decode (SPEC.md §9). Not in the schema hash: adding one
# does not change the handshake, and a host learns whether a module has them from CAPABILITIES.
OPTIONAL_MESSAGES: tuple[type[Message], ...] = (
    CapabilitiesRequest,
    Capabilities,
    ModelBegin,
    ModelChunk,
    ModelCommit,
    ModelInfoRequest,
    ModelInfo,
    Locate,
    LocateStep,
    LocateResult,
)
BY_TYPE: dict[int, type[Message]] = {m.TYPE: m for m in MESSAGES + OPTIONAL_MESSAGES}
CORE_REQUEST_TYPES: tuple[int, ...] = tuple(m.TYPE for m in MESSAGES if m.TYPE < 0x80)

# Requests that may be re-sent after a timeout without changing the outcome (SPEC.md §7).
IDEMPOTENT: frozenset[type[Message]] = frozenset(
    {
        HelloRequest,
        Ping,
        Move,
        Read,
        StatusRequest,
        ConfigGet,
        ConfigSet,
        Abort,
        CapabilitiesRequest,
        ModelBegin,
        ModelChunk,
        ModelCommit,
        ModelInfoRequest,
    }
)


def schema_text() -> str:
    """The canonical text the schema hash is computed over (SPEC.md §8 gives it in full): a first line
    ``seres-protocol v1``, then one line per core message in type order, ``TT Name fields[;tail]``, each line
    ending in a newline (the last one too). A field-less message's line ends in a space after its name."""
    lines = []
    for m in sorted(MESSAGES, key=lambda m: m.TYPE):
        body = ",".join(f"{name}:{code}" for name, code in m.LAYOUT)
        tail = f";{m.TAIL}:H*" if m.TAIL else ""
        lines.append(f"{m.TYPE:02X} {m.__name__} {body}{tail}")
    return f"seres-protocol v{PROTOCOL_VERSION}\n" + "\n".join(lines) + "\n"


SCHEMA_HASH: int = binascii.crc32(schema_text().encode("ascii")) & 0xFFFFFFFF
