"""The ``seres-hil`` command line.

Every command has ``--help`` and ``--json`` (one JSON object on stdout). ``--port`` takes a device path or
any pyserial URL (``socket://``, ``rfc2217://``, ``loop://``, ``mock://?preset=bench``); the environment
variable ``SERES_PORT`` sets its default. Exit codes: 0 success, 1 a failed verdict or an interrupted run,
2 a usage, port, file or device error (one line on stderr naming what is at fault).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from . import __version__
from .argtypes import add_baud, baud_of, join_negative_pairs, non_negative_float
from .outputs import check_capture, wrote

if TYPE_CHECKING:
    from .link import Module

# seres_hil.link (and with it numpy and pyserial) is imported only by the commands that open a port, so
# delegated commands such as `runs list` start without it.

EXIT_OK, EXIT_FAIL, EXIT_ERROR = 0, 1, 2


class CliError(Exception):
    """A user-facing error: printed as one line, exit 2."""


def _emit(args: argparse.Namespace, obj: dict, text: str | Callable[[], str]) -> None:
    if getattr(args, "json", False):
        print(json.dumps(obj, default=str))
    else:
        print(text() if callable(text) else text)


def _port(args: argparse.Namespace) -> str:
    port = args.port or os.environ.get("SERES_PORT")
    if not port:
        raise CliError("no port given: pass --port PATH|URL or set SERES_PORT (see `seres-hil ports`)")
    return port


def _open(args: argparse.Namespace) -> Module:
    from .link import Module
    from .link_options import link_kwargs

    check_capture(args.capture)
    # hello, status and abort work on a module still running a stale sweep (abort is how to end one)
    on_busy = "ignore" if args.command in ("hello", "status", "abort") and not args.take_over else None
    return Module(
        _port(args),
        baudrate=baud_of(args),
        capture=args.capture,
        **link_kwargs(args, on_busy),
        on_notice=lambda line: print(f"seres-hil {args.command}: {line}", file=sys.stderr),
    ).open()


# --- commands -----------------------------------------------------------------------------------------
def cmd_ports(args: argparse.Namespace) -> int:
    from .link import available_ports

    ports = available_ports()
    _emit(
        args,
        {"ports": ports},
        lambda: (
            "\n".join(ports)
            if ports
            else "no serial ports found (pseudo-terminals such as the mock's /dev/pts/N are not listed)"
        ),
    )
    return EXIT_OK


def cmd_hello(args: argparse.Namespace) -> int:
    with _open(args) as mod:
        ident = mod.identity
        assert ident is not None
        types = mod.capabilities()  # optional request types too (SPEC §9); HELLO itself is unchanged
        d = ident.to_dict() | {"request_types": " ".join(f"0x{t:02X}" for t in types), "port": mod.port}
        _emit(args, d, lambda: "\n".join(f"{k:17s} {v}" for k, v in d.items()))
    return EXIT_OK


def cmd_ping(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise CliError(f"--count {args.count} must be at least 1")
    with _open(args) as mod:
        rtts = [mod.ping() * 1e6 for _ in range(args.count)]
        rtts.sort()
        stats = {
            "count": len(rtts),
            "rtt_min_us": rtts[0],
            "rtt_median_us": statistics.median(rtts),
            "rtt_p99_us": rtts[min(len(rtts) - 1, int(0.99 * len(rtts)))],
            "rtt_max_us": rtts[-1],
            "retries": mod.counters.retries,
            "port": mod.port,
        }
        _emit(
            args,
            stats,
            lambda: (
                f"{stats['count']} pings to {mod.port}: min {stats['rtt_min_us']:.0f} µs, median "
                f"{stats['rtt_median_us']:.0f} µs, p99 {stats['rtt_p99_us']:.0f} µs, max {stats['rtt_max_us']:.0f} µs"
            ),
        )
    return EXIT_OK


def cmd_move(args: argparse.Namespace) -> int:
    with _open(args) as mod:
        try:
            mod.check_pose(args.yaw, args.pitch)
        except ValueError as e:
            raise CliError(str(e)) from None
        pose = mod.move(args.yaw, args.pitch)
        d = {"commanded": [args.yaw, args.pitch], "reported": [pose.yaw, pose.pitch]}
        _emit(
            args,
            d,
            f"moved to yaw {pose.yaw:+.2f}°, pitch {pose.pitch:+.2f}° (commanded {args.yaw:+.2f}°, {args.pitch:+.2f}°)",
        )
    return EXIT_OK


def cmd_read(args: argparse.Namespace) -> int:
    with _open(args) as mod:
        try:
            r = mod.read(args.n, face=args.face)
        except ValueError as e:
            raise CliError(str(e)) from None
        d = {
            "face": r.face,
            "count": r.count,
            "mean": r.mean,
            "std": r.std,
            "min": r.min,
            "max": r.max,
            "device_time_ms": r.device_time_ms,
            "samples": list(r.samples) if r.samples else None,
        }
        _emit(
            args,
            d,
            lambda: (
                f"face {r.face}: {r.count} samples, mean {r.mean:.2f} counts, std {r.std:.2f}, "
                f"min {r.min}, max {r.max}" + (f"\n{list(r.samples)}" if r.samples else "")
            ),
        )
    return EXIT_OK


def cmd_status(args: argparse.Namespace) -> int:
    with _open(args) as mod:
        d = mod.status()
        _emit(args, d, lambda: "\n".join(f"{k:15s} {v}" for k, v in d.items()))
    return EXIT_OK


def cmd_abort(args: argparse.Namespace) -> int:
    with _open(args) as mod:
        mod.abort()
        _emit(args, {"aborted": True}, "aborted; servos parked at 0°, 0°")
    return EXIT_OK


def cmd_monitor(args: argparse.Namespace) -> int:
    from .monitor import monitor

    return monitor(args)


# Commands whose argument parsing lives in their own module: name -> (module, function, help). The
# function takes the raw argv after the command name and returns the exit code.
DELEGATED: dict[str, tuple[str, str, str]] = {
    "mock": (
        "mock_device.cli",
        "seres_hil_main",
        "run the mock SeReS module on a pty or TCP (see `seres-hil mock --help`)",
    ),
    "sweep": ("seres_hil.sweep", "main", "run a calibration sweep (1D yaw/pitch or a 2D raster)"),
    "calibrate": ("seres_hil.calibrate", "calibrate_main", "fit a sensor model from sweep files"),
    "calibration": ("seres_hil.calibrate", "calibration_main", "inspect a calibration file (show)"),
    "export": ("seres_hil.sweep", "export_main", "convert a JSONL data file to CSV"),
    "trial": ("seres_hil.trials", "trial_main", "run a localization trial on a module"),
    "locate": ("seres_hil.locate", "locate_main", "find the beacon with readings chosen by expected information gain"),
    "track": (
        "seres_hil.track",
        "track_main",
        "follow a moving beacon, one reading at a time (see `seres-hil track --help`)",
    ),
    "trials": ("seres_hil.trials", "trials_main", "tables of logged trials (trials table LOG)"),
    "evaluate": ("seres_hil.evaluate", "main", "Monte Carlo evaluation of the localizers"),
    "ui": ("seres_hil.ui.app", "ui_main", "serve the browser dashboard"),
    "demo": ("seres_hil.demo", "main", "the one-command demo on the mock device"),
    "sim": ("seres_hil.sim", "main", "run the reference firmware on a simulated ATmega128"),
    "model": ("seres_hil.model_cmd", "main", "the calibrated model on the module: model upload|info (SPEC §9.1)"),
    "procedure": (
        "seres_hil.procedure.cli",
        "main",
        "the bench session as one procedure with limits and a test record",
    ),
    "runs": ("seres_hil.runs", "main", "browse the run catalog: runs list|show|compare|export|reindex"),
}


def run_delegated(name: str, rest: list[str]) -> int:
    """Import the command's module only when it is run, and hand it the rest of the argv."""
    import importlib

    module, func, _ = DELEGATED[name]
    return getattr(importlib.import_module(module), func)(rest)


def build_parser() -> argparse.ArgumentParser:
    from .link_options import add_link_options

    parser = argparse.ArgumentParser(
        prog="seres-hil",
        allow_abbrev=False,
        description="Hardware-in-the-loop tool for the SeReS module's IR docking detector: talk to a module "
        "(real or mock), sweep and calibrate its sensor model, localize a beacon, and watch it all in a browser.",
        epilog="Start with `seres-hil demo`. Ports: a device path (/dev/ttyUSB0) or a URL: socket://HOST:PORT, "
        "rfc2217://HOST:PORT, loop://, mock://?preset=bench&source=17,17&seed=1&time_scale=0. "
        "SERES_PORT sets the default port. Exit codes: 0 ok, 1 failed verdict or interrupted, 2 error.",
    )
    parser.add_argument("--version", action="version", version=f"seres-hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, func: Callable, help_: str, port: bool = True) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_, allow_abbrev=False)
        sp.set_defaults(func=func)
        sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        if port:
            sp.add_argument("--port", help="device path or pyserial URL (default: $SERES_PORT)")
            add_baud(sp)
            add_link_options(sp)
            sp.add_argument("--capture", metavar="FILE", help="append every byte received to FILE (see monitor)")
        return sp

    add("ports", cmd_ports, "list the serial ports that exist", port=False)
    add("hello", cmd_hello, "handshake and print the module's identity")
    sp = add("ping", cmd_ping, "round-trip time statistics")
    sp.add_argument("-c", "--count", type=int, default=100, help="number of pings (default 100)")
    sp = add("move", cmd_move, "move the servos to YAW PITCH (degrees)")
    sp.add_argument("yaw", type=float, help="yaw, degrees (−50..50 on SeReS)")
    sp.add_argument("pitch", type=float, help="pitch, degrees (−50..50 on SeReS)")
    sp = add("read", cmd_read, "read ADC samples from a dock face")
    sp.add_argument("-n", type=int, default=8, help="samples (1..4096; raw values for n ≤ 28; default 8)")
    sp.add_argument("--face", type=int, default=0, help="dock face 0..3 (default 0)")
    add("status", cmd_status, "pose, busy flag and the module's link counters")
    add("abort", cmd_abort, "stop any sweep and park the servos")
    sp = add("monitor", cmd_monitor, "decode and print frames from a capture file or a live port")
    sp.add_argument("capture", nargs="?", help="capture file of raw bytes (omit to listen on --port)")
    sp.add_argument(
        "--duration", type=non_negative_float, default=0.0, help="stop listening after S seconds (0 = until Ctrl-C)"
    )
    sp.add_argument("--send-hello", action="store_true", help="send HELLO_REQ first so a live port says something")
    for name, (_, _, help_) in DELEGATED.items():
        sub.add_parser(name, help=help_, add_help=False, allow_abbrev=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return _main(argv)
    except BrokenPipeError:  # `seres-hil ... | head`: the reader left; not an error of ours
        sys.stderr.close()
        return EXIT_OK


def _main(argv: Sequence[str] | None) -> int:
    argv = join_negative_pairs(list(sys.argv[1:] if argv is None else argv))
    if argv and argv[0] in DELEGATED:
        try:
            return run_delegated(argv[0], argv[1:])
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return EXIT_FAIL
        except RecursionError:  # a backstop: the readers name the file where they can
            print(f"seres-hil {argv[0]}: an input is nested too deeply to read (deeply nested JSON?)", file=sys.stderr)
            return EXIT_ERROR
    from .link import LinkError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_ERROR
    try:
        code = args.func(args)
        if getattr(args, "capture", None) and args.command != "monitor" and os.path.exists(args.capture):
            wrote(args.capture, "capture, appended")
        return code
    except (CliError, LinkError, ValueError) as e:
        print(f"seres-hil {args.command}: {e}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_FAIL


if __name__ == "__main__":
    raise SystemExit(main())
