"""``seres-hil model upload|info``: the calibrated model on the module (SPEC.md §9.1).

    seres-hil model upload --model M [--port P] [--baud B] [--json]
    seres-hil model info [--model M] [--port P] [--baud B] [--json]

``upload`` compresses the calibration file into the module's table format (`seres_hil.onboard.build_image`,
41 x 41 nodes at 2.5°, 1767 bytes), writes it in 48-byte chunks (each stored in EEPROM before the module
answers) and commits it; the module keeps it only if the whole image's CRC-32 matches. ``info`` reads back
the model in force (format, size, CRC-32 content hash, generation); with ``--model`` it builds the same image
from the file and says whether the hashes match (exit 1 if not). Exit codes: 0 ok, 1 mismatch, 2 error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from .argtypes import add_baud, baud_of
from .errors import guarded

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="seres-hil model",
        allow_abbrev=False,
        description="The calibrated sensor model on the module: upload it, or show what is in force.",
    )
    sub = ap.add_subparsers(dest="action", metavar="ACTION", required=True)
    for name, help_ in (
        ("upload", "compress a calibration file into the module's table and store it in its EEPROM"),
        ("info", "the model in force: format, size, content hash (CRC-32), generation"),
    ):
        sp = sub.add_parser(name, help=help_, description=help_, allow_abbrev=False)
        sp.add_argument("--model", required=name == "upload", help="calibration file (seres-hil calibrate -o ...)")
        sp.add_argument(
            "--port", default=os.environ.get("SERES_PORT"), help="device path or pyserial URL (default: $SERES_PORT)"
        )
        add_baud(sp)
        sp.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def main(argv: list[str]) -> int:
    a = _parser().parse_args(argv)
    return guarded(f"seres-hil model {a.action}", lambda: _run(a))


def _run(a: argparse.Namespace) -> int:
    from calibration import load_model

    from .link import Module
    from .onboard import build_image, image_info, info, upload

    if not a.port:
        raise ValueError("no port given: pass --port PATH|URL or set SERES_PORT")
    image = build_image(load_model(a.model)) if a.model else None
    with Module(a.port, baudrate=baud_of(a)) as mod:
        if not {0x15, 0x16, 0x17, 0x18} <= set(mod.capabilities()):
            raise ValueError(f"{a.port}: the module has no on-board model store (CAPABILITIES lacks 0x15-0x18)")
        say = (lambda t: None) if a.json else (lambda t: print(t, file=sys.stderr, flush=True))
        if a.action == "upload":
            assert image is not None
            out = upload(
                mod,
                image,
                on_progress=lambda done, n: say(f"  {done}/{n} bytes") if done == n or done % 480 == 0 else None,
            )
        else:
            out = info(mod)
    code = 0
    if image is not None:
        host = image_info(image)
        out["host"] = host
        out["match"] = bool(out["present"] and out["crc32"] == host["crc32"] and out["size"] == host["size"])
        code = 0 if out["match"] else 1
    if a.json:
        print(json.dumps(out))
    else:
        state = (
            "no model"
            if not out["present"]
            else (f"format {out['format']}, {out['size']} bytes, crc32 {out['crc32']}, generation {out['generation']}")
        )
        line = f"module model: {state}"
        if "upload_s" in out:
            line += f" (uploaded in {out['upload_s']:.1f} s)"
        if image is not None:
            line += f"; {a.model}: crc32 {out['host']['crc32']} -> {'MATCH' if out['match'] else 'DIFFERENT'}"
        print(line)
    return code
