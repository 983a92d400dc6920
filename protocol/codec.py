"""Frame codec for SeReS protocol v1: ``encode(msg, seq)`` and a streaming ``Decoder``.

A frame on the wire is ``COBS(header ‖ body ‖ crc16_le) ‖ 0x00`` where the header is
``version:u8, type:u8, seq:u16le`` and the CRC is CRC-16/CCITT-FALSE (``binascii.crc_hqx(..., 0xFFFF)``)
over header and body. See ``SPEC.md``.

The decoder accepts bytes in chunks of any size, never raises on bad input, and reports every frame it
drops as a ``FrameError`` with a reason, so both ends can count them.
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

from cobs import cobs

from .messages import BY_TYPE, HEADER, MAX_PAYLOAD, PROTOCOL_VERSION, Message

CRC = struct.Struct("<H")
MAX_FRAME = HEADER.size + MAX_PAYLOAD + CRC.size  # 70 bytes before COBS
MAX_ENCODED = MAX_FRAME + MAX_FRAME // 254 + 1  # COBS worst case, without the 0x00 delimiter


class CodecError(ValueError):
    """A message cannot be encoded (field out of range, body too long)."""


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no xor-out."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode_body(msg: Message) -> bytes:
    """The body bytes of a message (no header, no CRC)."""
    cls = type(msg)
    values = [getattr(msg, name) for name, _ in cls.LAYOUT]
    try:
        body = cls.struct().pack(*values)
        if cls.TAIL:
            tail = tuple(getattr(msg, cls.TAIL))
            body += struct.pack(f"<{len(tail)}{cls.TAIL_CODE}", *tail)
    except struct.error as e:
        raise CodecError(f"{cls.__name__}: {e}") from None
    if len(body) > MAX_PAYLOAD:
        raise CodecError(f"{cls.__name__}: body of {len(body)} bytes exceeds the {MAX_PAYLOAD}-byte maximum")
    return body


def encode(msg: Message, seq: int, version: int = PROTOCOL_VERSION) -> bytes:
    """Encode one message as a complete wire frame, delimiter included. ``seq`` is 0..65535."""
    if not 0 <= seq <= 0xFFFF:
        raise CodecError(f"sequence number {seq} outside 0..65535")
    raw = HEADER.pack(version, type(msg).TYPE, seq) + encode_body(msg)
    raw += CRC.pack(binascii.crc_hqx(raw, 0xFFFF))  # crc16(), inlined: this runs for every frame
    return cobs.encode(raw) + b"\x00"


def decode_body(cls: type[Message], body: bytes) -> Message:
    """Parse a body for a known type. Raises ``ValueError`` if the length does not fit the layout."""
    st = cls.struct()
    if cls.TAIL:
        extra = len(body) - st.size
        item = struct.calcsize(cls.TAIL_CODE)
        if extra < 0 or extra % item:
            raise ValueError(f"{cls.__name__}: body length {len(body)} does not fit its layout")
        values = st.unpack_from(body)
        tail = struct.unpack_from(f"<{extra // item}{cls.TAIL_CODE}", body, st.size)
        kwargs = dict(zip((n for n, _ in cls.LAYOUT), values, strict=True))
        kwargs[cls.TAIL] = tuple(tail)
        return cls(**kwargs)
    if len(body) != st.size:
        raise ValueError(f"{cls.__name__}: body length {len(body)}, expected {st.size}")
    return cls(*st.unpack(body))


class Frame(NamedTuple):
    """A good frame: its sequence number and message. (A named tuple: one is made per frame received.)"""

    seq: int
    msg: Message


@dataclass(frozen=True)
class FrameError:
    """A dropped frame. ``reason`` is one of REASONS; type and seq are set when the header was readable."""

    reason: str
    detail: str
    raw: bytes = b""
    type: int | None = None
    seq: int | None = None


REASONS = ("cobs", "short", "oversize", "crc", "version", "unknown_type", "length")


class Decoder:
    """Streaming frame decoder. ``feed(chunk)`` yields ``Frame`` or ``FrameError`` items.

    Resynchronisation: every 0x00 ends a frame, so after garbage the next delimiter restarts parsing and
    the frame after it is read normally. A run of more than ``MAX_ENCODED`` bytes without a delimiter is
    dropped as ``oversize`` (its bytes are discarded until the next 0x00), so memory stays bounded.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = False
        self.last_size = 0  # bytes on the wire (delimiter included) of the item last yielded
        self.counts: dict[str, int] = {"frames": 0, **{r: 0 for r in REASONS}}

    @property
    def errors(self) -> int:
        """Frames dropped so far, all reasons."""
        return sum(self.counts[r] for r in REASONS)

    def feed(self, data: bytes) -> Iterator[Frame | FrameError]:
        """Yield what ``data`` completes; ``last_size`` is then the wire size of the item just yielded."""
        if type(data) is not bytes:
            data = bytes(data)  # frames are sliced from it: they must be immutable (hashable errors)
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                if start < len(data):
                    self._append(data[start:])
                return
            if 0 < end - start <= MAX_ENCODED and not self._buf and not self._overflow:  # a whole run: no copy
                self.last_size = end - start + 1
                yield self._parse(data[start:end])
                start = end + 1
                continue
            if end > start:
                self._append(data[start:end])
            if self._overflow:
                self._overflow = False
                self._buf.clear()
                self.last_size = 0  # its bytes were discarded as they came
                yield self._error("oversize", f"more than {MAX_ENCODED} bytes without a delimiter")
            elif self._buf:
                frame = bytes(self._buf)
                self._buf.clear()
                self.last_size = len(frame) + 1
                yield self._parse(frame)
            start = end + 1

    def _append(self, part: bytes) -> None:
        if self._overflow:
            return
        self._buf += part
        if len(self._buf) > MAX_ENCODED:
            self._overflow = True
            self._buf.clear()

    def _error(
        self, reason: str, detail: str, raw: bytes = b"", type_: int | None = None, seq: int | None = None
    ) -> FrameError:
        self.counts[reason] += 1
        return FrameError(reason, detail, raw, type_, seq)

    def _parse(self, encoded: bytes) -> Frame | FrameError:
        try:
            raw = cobs.decode(encoded)
        except cobs.DecodeError as e:
            return self._error("cobs", str(e), encoded)
        if len(raw) < HEADER.size + CRC.size:
            return self._error("short", f"{len(raw)} bytes is shorter than header and CRC", raw)
        (crc,) = CRC.unpack_from(raw, len(raw) - CRC.size)
        if binascii.crc_hqx(raw[: -CRC.size], 0xFFFF) != crc:  # crc16(), inlined
            return self._error("crc", f"CRC mismatch (got 0x{crc:04X})", raw)
        version, type_, seq = HEADER.unpack_from(raw)
        if version != PROTOCOL_VERSION:
            return self._error("version", f"protocol version {version}, expected {PROTOCOL_VERSION}", raw, type_, seq)
        cls = BY_TYPE.get(type_)
        if cls is None:
            return self._error("unknown_type", f"unknown message type 0x{type_:02X}", raw, type_, seq)
        try:
            msg = decode_body(cls, raw[HEADER.size : -CRC.size])
        except ValueError as e:
            return self._error("length", str(e), raw, type_, seq)
        self.counts["frames"] += 1
        return Frame(seq, msg)
