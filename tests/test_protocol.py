"""The codec against the golden vectors, both ways, and the decoder's behaviour on garbage."""

from __future__ import annotations

import binascii
import json
from pathlib import Path

import pytest

import protocol as p
from protocol import messages as m

VECTORS = json.loads((Path(p.__file__).parent / "vectors.json").read_text())


def test_crc_is_ccitt_false():
    assert p.crc16(b"123456789") == 0x29B1 == int(VECTORS["crc_check"]["crc16_ccitt_false"], 16)


def test_schema_hash_matches_vectors():
    assert VECTORS["schema_text"] == m.schema_text()
    assert int(VECTORS["schema_hash"], 16) == p.SCHEMA_HASH == binascii.crc32(m.schema_text().encode())


def test_every_message_has_a_vector():
    covered = {f["type"] for f in VECTORS["frames"]}
    assert covered == {cls.__name__ for cls in m.MESSAGES + m.OPTIONAL_MESSAGES}


@pytest.mark.parametrize("vec", VECTORS["frames"], ids=lambda v: v["name"])
def test_encode_matches_golden(vec):
    cls = getattr(m, vec["type"])
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in vec["fields"].items()}
    assert p.encode(cls(**fields), vec["seq"]).hex() == vec["hex"]


@pytest.mark.parametrize("vec", VECTORS["frames"], ids=lambda v: v["name"])
def test_decode_matches_golden(vec):
    frames = list(p.Decoder().feed(bytes.fromhex(vec["hex"])))
    assert len(frames) == 1 and isinstance(frames[0], p.Frame)
    f = frames[0]
    assert f.seq == vec["seq"] and type(f.msg).__name__ == vec["type"]
    for k, v in vec["fields"].items():
        got = getattr(f.msg, k)
        assert (list(got) if isinstance(got, tuple) else got) == v


@pytest.mark.parametrize("case", VECTORS["garbage"], ids=lambda c: c["name"])
def test_garbage_cases(case):
    dec = p.Decoder()
    got = []
    for item in dec.feed(bytes.fromhex(case["hex"])):
        got.append(f"error:{item.reason}" if isinstance(item, p.FrameError) else type(item.msg).__name__)
    assert got == case["expect"]


def test_decoder_any_chunking():
    stream = b"".join(bytes.fromhex(v["hex"]) for v in VECTORS["frames"])
    whole = [f.msg for f in p.Decoder().feed(stream)]
    for size in (1, 2, 3, 7, 64):
        dec = p.Decoder()
        parts = []
        for i in range(0, len(stream), size):
            parts.extend(f.msg for f in dec.feed(stream[i : i + size]))
        assert parts == whole
    assert len(whole) == len(VECTORS["frames"])


def test_example_in_spec_is_exact():
    assert p.encode(m.Move(1700, -300), 5).hex(" ") == "04 01 03 05 07 a4 06 d4 fe 7b a8 00"
    assert "04 01 03 05 07 a4 06 d4 fe 7b a8 00" in (Path(p.__file__).parent / "SPEC.md").read_text()


def test_encode_rejects_out_of_range_fields():
    with pytest.raises(p.CodecError, match="Move"):
        p.encode(m.Move(40000, 0), 1)
    with pytest.raises(p.CodecError, match="exceeds"):
        p.encode(m.ReadingRaw(0, 0, tuple(range(40))), 1)
    with pytest.raises(p.CodecError, match="sequence"):
        p.encode(m.Ping(1), 70000)


def test_largest_frames_fit_the_limit():
    for msg in (m.ReadingRaw(0, 0, (1023,) * m.MAX_RAW_READ), m.Sample(1, 2, 3, 0, 4, (1023,) * m.MAX_SWEEP_SAMPLES)):
        assert len(p.encode_body(msg)) <= m.MAX_PAYLOAD
        assert len(p.encode(msg, 0xFFFF)) <= p.MAX_ENCODED + 1


def test_counts_account_for_every_frame():
    good = p.encode(m.Ping(7), 3)
    flipped = bytearray(good)
    flipped[4] ^= 0x01
    dec = p.Decoder()
    items = list(dec.feed(good + bytes(flipped) + b"\x55" * 100 + b"\x00" + good))
    assert dec.counts["frames"] == 2 and dec.errors == 2 and len(items) == 4


def test_decoder_takes_bytearray_and_memoryview_chunks():
    """Any bytes-like chunk decodes as bytes would; dropped frames keep hashable ``bytes`` raw data."""
    from protocol import Decoder, FrameError, encode
    from protocol.messages import Ping

    good = encode(Ping(7), 3)
    bad = b"\x05\x01\x00"  # a COBS code that runs past the end of its run
    for kind in (bytes, bytearray, memoryview):
        items = list(Decoder().feed(kind(bad + good)))
        assert [type(i).__name__ for i in items] == ["FrameError", "Frame"]
        assert items[0].reason == "cobs" and type(items[0].raw) is bytes
        hash(items[0])
        assert items[1].msg == Ping(7) and items[1].seq == 3


def _spec_schema_text() -> str:
    """The canonical schema text as SPEC.md §8 gives it: the ```text block after 'canonical schema text'."""
    spec = (Path(p.__file__).parent / "SPEC.md").read_text(encoding="utf-8")
    section = spec[spec.index("## 8. Version negotiation and schema hash"):]
    start = section.index("```text\n") + len("```text\n")
    return section[start:section.index("```", start)]


def test_schema_hash_is_computable_from_the_spec_alone():
    """A client written from SPEC.md alone gets the hash: CRC-32 of the text between the fences."""
    text = _spec_schema_text()
    assert binascii.crc32(text.encode("ascii")) == p.SCHEMA_HASH == int(VECTORS["schema_hash"], 16)
    assert text == m.schema_text()
    spec = (Path(p.__file__).parent / "SPEC.md").read_text(encoding="utf-8")
    assert f"Its length is {len(text)} bytes" in spec and f"**0x{p.SCHEMA_HASH:08X}**" in spec


def test_optional_messages_are_outside_the_schema_hash_and_in_the_spec():
    spec = (Path(p.__file__).parent / "SPEC.md").read_text(encoding="utf-8")
    for cls in m.OPTIONAL_MESSAGES:
        assert cls not in m.MESSAGES and f"{cls.TYPE:02X} " not in m.schema_text()
        assert f"| 0x{cls.TYPE:02X} |" in spec.split("## 9. Optional messages")[1]
    caps = m.Capabilities.of((1, 2, 0x0A, 0x1F, 0x20, 0x3F))
    assert (caps.request_types_lo, caps.request_types_hi) == (0x80000406, 0x80000001)
    assert caps.types() == (1, 2, 0x0A, 0x1F, 0x20, 0x3F)
    with pytest.raises(ValueError, match="0x40"):
        m.Capabilities.of((0x40,))
