"""``seres-hil monitor``: decode and print the frames of a capture file or a live port."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import serial

import protocol as p
from protocol import messages as m

from .argtypes import baud_of
from .link import port_error


def describe(item: p.Frame | p.FrameError) -> dict:
    """One decoded frame or error as a JSON-ready dict."""
    if isinstance(item, p.FrameError):
        return {"error": item.reason, "detail": item.detail, "raw": item.raw.hex(), "type": item.type, "seq": item.seq}
    return {"seq": item.seq, "type": type(item.msg).__name__, "fields": asdict(item.msg)}


def _line(d: dict) -> str:
    if "error" in d:
        return f"!! {d['error']:12s} {d['detail']}"
    fields = " ".join(f"{k}={v}" for k, v in d["fields"].items())
    return f"#{d['seq']:<5d} {d['type']:13s} {fields}"


def monitor(args: argparse.Namespace) -> int:
    dec = p.Decoder()
    out: list[dict] = []

    def show(chunk: bytes) -> None:
        for item in dec.feed(chunk):
            d = describe(item)
            if args.json:
                out.append(d)
            else:
                print(_line(d), flush=True)

    if args.capture:
        try:
            data = Path(args.capture).read_bytes()
        except OSError as e:
            raise ValueError(f"{args.capture}: cannot read capture: {e.strerror}") from None
        show(data + b"\x00")  # a capture may end without a delimiter
    else:
        port = args.port or os.environ.get("SERES_PORT")
        if not port:
            raise ValueError("monitor needs a capture file or --port")
        try:
            ser = serial.serial_for_url(port, baudrate=baud_of(args), timeout=0.1)
        except (serial.SerialException, ValueError) as e:
            raise port_error(port, str(e)) from None
        with ser:
            if args.send_hello:
                ser.write(p.encode(m.HelloRequest(), 1))
            end = time.monotonic() + args.duration if args.duration else float("inf")
            try:
                while time.monotonic() < end:
                    show(ser.read(ser.in_waiting or 1))
            except KeyboardInterrupt:
                pass
    if args.json:
        print(json.dumps({"frames": out, "counts": dec.counts}))
    else:
        print(f"-- {dec.counts['frames']} frames, {dec.errors} dropped "
              + ", ".join(f"{k} {v}" for k, v in dec.counts.items() if k != "frames" and v), file=sys.stderr)
    if args.capture and not dec.counts["frames"]:  # everything is printed above; now say what is wrong
        what = "is empty" if not data else f"holds no good frame in {len(data)} bytes"
        print(f"seres-hil monitor: {args.capture}: {what}; a capture file holds the raw bytes a command "
              f"received with --capture FILE", file=sys.stderr)
        return 2
    return 0
