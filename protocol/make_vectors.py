"""Regenerate ``protocol/vectors.json`` from the codec: ``python -m protocol.make_vectors``.

Run it only when the protocol changes on purpose (and bump the version); the tests check the codec against
the committed file in both directions, so an accidental change to a layout fails them.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from . import messages as m
from .codec import encode

EXAMPLES: list[tuple[str, int, m.Message]] = [
    ("hello_req", 1, m.HelloRequest(1)),
    ("ping", 2, m.Ping(0xDEADBEEF)),
    ("move", 5, m.Move(1700, -300)),
    ("move_limits", 6, m.Move(-5000, 5000)),
    ("read_raw", 7, m.Read(0, 8)),
    ("read_stats", 8, m.Read(3, 1000)),
    ("sweep", 9, m.Sweep(m.Axis.YAW, 0, -5000, 5000, 100, 0, 4, 20, 0)),
    ("abort", 10, m.Abort()),
    ("status_req", 11, m.StatusRequest()),
    ("config_get", 12, m.ConfigGet(m.ConfigKey.SETTLE_MS)),
    ("config_set", 13, m.ConfigSet(m.ConfigKey.SERVO_SPEED, 30000)),
    ("hello", 1, m.Hello(1, m.SCHEMA_HASH, 0, 1, 0, 0x0042, 10, -5000, 5000, -5000, 5000, 4, 3)),
    ("hello_boot", 0, m.Hello(1, m.SCHEMA_HASH, 0, 1, 0, 0x0042, 10, -5000, 5000, -5000, 5000, 4, 4)),
    ("pong", 2, m.Pong(0xDEADBEEF, 123456)),
    ("moved", 5, m.Moved(1698, -305, 2040)),
    ("reading_raw", 7, m.ReadingRaw(0, 3000, (12, 13, 0, 1023, 255, 256, 511, 512))),
    ("reading_raw_max", 7, m.ReadingRaw(0, 3000, tuple(range(0, 1023, 37))[:28])),
    ("reading_stats", 8, m.ReadingStats(3, 4000, 1000, 51234, 2712345, 40, 61)),
    ("sample", 9, m.Sample(0, -5000, 2, 0, 5000, (3, 2, 4, 3))),
    ("sample_zeros", 9, m.Sample(256, 0, 0, 0, 0, (0,) * 24)),
    ("done", 9, m.Done(101, 101, m.SweepStatus.COMPLETE)),
    ("done_aborted", 9, m.Done(101, 40, m.SweepStatus.ABORTED)),
    ("ack", 10, m.Ack(0x06)),
    ("status", 11, m.Status(150, -20, 0, 99999, 120, 119, 2, 1, 0, 1)),
    ("config", 12, m.Config(m.ConfigKey.SETTLE_MS, 40)),
    ("error", 14, m.Error(m.ErrorCode.OUT_OF_RANGE, 0x03, 14, 0)),
    # optional (SPEC §9)
    ("capabilities_req", 15, m.CapabilitiesRequest()),
    ("capabilities", 15, m.Capabilities.of((1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 0x10, 0x11, 0x12, 0x13, 0x14))),
    ("model_begin", 16, m.ModelBegin(0x1234, 1767, 0xCAFEF00D, 1)),
    ("model_chunk", 17, m.ModelChunk(0x1234, 48, tuple(range(0, 240, 5)))),
    ("model_commit", 18, m.ModelCommit(0x1234)),
    ("model_info_req", 19, m.ModelInfoRequest()),
    ("model_info", 19, m.ModelInfo(1, 1, 1767, 0xCAFEF00D, 3)),
    ("locate", 20, m.Locate(12, 8, 58982)),
    ("locate_step", 20, m.LocateStep(1, 24, 0, 0, 993, 12, 12, 120, 6100, 1450, 2012345, 301234)),
    ("locate_result", 20, m.LocateResult(0, 7, 4, 19, 60000, 0, 0xCAFEF00D)),
]


def build() -> dict:
    frames = []
    good: dict[str, str] = {}  # example name -> its frame, hex
    for name, seq, msg in EXAMPLES:
        fields = {k: (list(v) if isinstance(v, tuple) else int(v)) for k, v in asdict(msg).items()}
        good[name] = encode(msg, seq).hex()
        frames.append({"name": name, "type": type(msg).__name__, "seq": seq, "fields": fields, "hex": good[name]})
    flipped = bytearray.fromhex(good["move"])
    flipped[5] ^= 0x10
    bad_version = encode(m.Ping(1), 3, version=2).hex()
    garbage = [
        {"name": "noise_then_frame", "hex": "ff13370a" + "00" + good["ping"], "expect": ["error:cobs", "Ping"]},
        {"name": "crc_flip_then_frame", "hex": flipped.hex() + good["pong"], "expect": ["error:crc", "Pong"]},
        {
            "name": "truncated_then_frame",
            "hex": good["status"][:20] + "00" + good["ack"],
            "expect": ["error:cobs", "Ack"],
        },
        {"name": "short_frame", "hex": "020100" + good["abort"], "expect": ["error:short", "Abort"]},
        {"name": "oversize_run", "hex": "01" * 200 + "00" + good["done"], "expect": ["error:oversize", "Done"]},
        {"name": "empty_runs_ignored", "hex": "000000" + good["moved"] + "00", "expect": ["Moved"]},
        {"name": "bad_version", "hex": bad_version, "expect": ["error:version"]},
        {"name": "unknown_type", "hex": "", "expect": ["error:unknown_type"]},
        {"name": "bad_length", "hex": "", "expect": ["error:length"]},
    ]
    # hand-built frames with a good CRC but an unknown type / a wrong body length
    from cobs import cobs

    from .codec import crc16

    for case, raw in (("unknown_type", bytes([1, 0x42, 7, 0])), ("bad_length", bytes([1, 0x03, 8, 0, 1, 2]))):
        raw += crc16(raw).to_bytes(2, "little")
        next(g for g in garbage if g["name"] == case)["hex"] = (cobs.encode(raw) + b"\x00").hex()
    return {
        "protocol_version": m.PROTOCOL_VERSION,
        "schema_hash": f"0x{m.SCHEMA_HASH:08X}",
        "schema_text": m.schema_text(),
        "crc_check": {"input_ascii": "123456789", "crc16_ccitt_false": "0x29B1"},
        "frames": frames,
        "garbage": garbage,
    }


if __name__ == "__main__":
    out = Path(__file__).with_name("vectors.json")
    out.write_text(json.dumps(build(), indent=1) + "\n")
    print(f"wrote {out}")
