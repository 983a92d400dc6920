"""``seres-hil monitor``: decode and print the frames of a capture file or a live port.

A capture file is read in chunks, so its size bounds neither memory nor (in text mode) anything else; with
``--json`` the frames are gathered into one object, so a capture over ``MAX_JSON_CAPTURE_BYTES`` is refused.
Only regular files are read (``/dev/zero`` or a FIFO never ends).

On a live ``--port`` the monitor is a passive reader: it sends nothing (unless ``--send-hello``) and opens
the port exclusively, as every host command does. A port another host holds is refused with one line, and
while the monitor listens no host can open the port, so it never steals a frame from a running command.
"""

from __future__ import annotations

import argparse
import json
import os
import stat
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import serial

import protocol as p
from protocol import messages as m

from .argtypes import baud_of
from .link import port_error

CHUNK_BYTES = 64 * 1024
MAX_JSON_CAPTURE_BYTES = 64 * 1024 * 1024
HEX_FIELDS = ("schema_hash",)  # printed as 0x........, as the protocol spec writes them


def describe(item: p.Frame | p.FrameError) -> dict:
    """One decoded frame or error as a JSON-ready dict."""
    if isinstance(item, p.FrameError):
        return {"error": item.reason, "detail": item.detail, "raw": item.raw.hex(), "type": item.type, "seq": item.seq}
    return {"seq": item.seq, "type": type(item.msg).__name__, "fields": asdict(item.msg)}


def _value(name: str, v: Any) -> str:
    return f"0x{v:08X}" if name in HEX_FIELDS and isinstance(v, int) else str(v)


def _line(d: dict) -> str:
    if "error" in d:
        return f"!! {d['error']:12s} {d['detail']}"
    fields = " ".join(f"{k}={_value(k, v)}" for k, v in d["fields"].items())
    return f"#{d['seq']:<5d} {d['type']:13s} {fields}"


def _read_capture(path: str, show: Callable[[bytes], None], as_json: bool) -> int:
    """Feed a capture file to ``show`` chunk by chunk; returns its size in bytes. ValueError if unusable."""
    try:
        fh = open(path, "rb")
    except OSError as e:
        raise ValueError(f"{path}: cannot read capture: {e.strerror}") from None
    with fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(
                f"{path}: not a regular file; a capture is a file written with --capture FILE "
                "(to watch a live port use --port)"
            )
        if as_json and st.st_size > MAX_JSON_CAPTURE_BYTES:
            raise ValueError(
                f"{path}: {st.st_size} bytes is too large for --json (at most "
                f"{MAX_JSON_CAPTURE_BYTES // 2**20} MiB); drop --json to stream it as text"
            )
        size = 0
        while chunk := fh.read(CHUNK_BYTES):
            size += len(chunk)
            show(chunk)
    show(b"\x00")  # a capture may end without a delimiter
    return size


def _open_live(port: str, args: argparse.Namespace) -> serial.SerialBase:
    """Open ``port`` exclusively for reading; a port in use is refused with one line."""
    try:
        return serial.serial_for_url(port, baudrate=baud_of(args), timeout=0.1, exclusive=True)
    except ValueError as e:
        raise port_error(port, str(e)) from None
    except serial.SerialException as e:
        reason = str(e)
        if "lock" in reason.lower() or "busy" in reason.lower():
            raise ValueError(
                f"{port}: in use by another program; monitor does not share a live port (it "
                "would take frames from it): stop that program first, or record with "
                "--capture FILE on its command and run `seres-hil monitor FILE`"
            ) from None
        raise port_error(port, reason) from None


def _listen(port: str, args: argparse.Namespace, show: Callable[[bytes], None]) -> None:
    ser = _open_live(port, args)
    print(
        f"monitor: listening on {port} (passive: sends nothing"
        + (" but one HELLO_REQ" if args.send_hello else "")
        + "; holds the port, so no other host can open it meanwhile); Ctrl-C stops",
        file=sys.stderr,
    )
    with ser:
        end = time.monotonic() + args.duration if args.duration else float("inf")
        try:
            if args.send_hello:
                ser.write(p.encode(m.HelloRequest(), 1))
            while time.monotonic() < end:
                # every pyserial port class defines in_waiting; SerialBase (serial_for_url's type) does not
                show(ser.read(min(ser.in_waiting or 1, CHUNK_BYTES)))  # type: ignore[attr-defined]
        except KeyboardInterrupt:
            pass
        except (serial.SerialException, OSError) as e:
            raise ValueError(
                f"{port}: the port failed while listening ({e}); frames shown above are all that arrived"
            ) from None


def monitor(args: argparse.Namespace) -> int:
    """Run ``seres-hil monitor``; returns the exit code (2 for a capture with no good frame)."""
    dec = p.Decoder()
    out: list[dict] = []

    def show(chunk: bytes) -> None:
        for item in dec.feed(chunk):
            d = describe(item)
            if args.json:
                out.append(d)
            else:
                print(_line(d), flush=True)

    size = 0
    if args.capture:
        size = _read_capture(args.capture, show, args.json)
    else:
        port = args.port or os.environ.get("SERES_PORT")
        if not port:
            raise ValueError("monitor needs a capture file or --port")
        _listen(port, args, show)
    if args.json:
        print(json.dumps({"frames": out, "counts": dec.counts}))
    else:
        print(
            f"-- {dec.counts['frames']} frames, {dec.errors} dropped "
            + ", ".join(f"{k} {v}" for k, v in dec.counts.items() if k != "frames" and v),
            file=sys.stderr,
        )
    if args.capture and not dec.counts["frames"]:  # everything is printed above; now say what is wrong
        what = "is empty" if not size else f"holds no good frame in {size} bytes"
        print(
            f"seres-hil monitor: {args.capture}: {what}; a capture file holds the raw bytes a command "
            f"received with --capture FILE",
            file=sys.stderr,
        )
        return 2
    return 0
