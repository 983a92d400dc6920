"""Command line of the mock: ``python -m mock_device ARGS`` and ``seres-hil mock ARGS`` both call ``main``.

By default the mock serves a pseudo-terminal: the first line on stdout is the slave path (``/dev/pts/N``),
flushed, and every later line is a new path (after an injected disconnect). With ``--tcp PORT`` the first
line is ``socket://127.0.0.1:PORT``. It serves until SIGINT or SIGTERM, then exits 0.

A seed drawn at random (no ``--seed``) is reported in one line on stderr.

``--describe`` prints the simulated truth (physics parameters, beacon, servos) and exits; with ``--json``
as one JSON object.

Bad input (unknown preset, malformed ``--source``, bad ``--faults``, unreadable response table, ...) is one
line on stderr naming the option at fault, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import NoReturn

from .faults import FAULT_NAMES
from .options import (
    MockOptions,
    OptionError,
    parse_faults,
    parse_float,
    parse_int,
    parse_path_option,
    parse_preset,
    parse_sources,
)
from .physics import PRESETS

PROG = "mock_device"


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, no usage block
        raise _UsageError(message)


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    p = _Parser(
        prog=prog,
        allow_abbrev=False,
        description="Emulated CONRO SeReS module speaking protocol v1 on a pty, a TCP port or mock://.",
    )
    p.add_argument("--preset", default="bench", help=f"physics and servo preset: {', '.join(PRESETS)} (default bench)")
    p.add_argument(
        "--source",
        default="0,0",
        metavar="YAW,PITCH",
        help="beacon direction, degrees (default 0,0); "
        "Y1,P1;Y2,P2 for two beacons (their light adds); none for no beacon",
    )
    p.add_argument(
        "--path",
        metavar="KIND:ARGS",
        help="move the beacon on the virtual clock: circle:R,PERIOD[,CY,CP] | "
        "line:Y0,P0,Y1,P1,DURATION | walk:DEG_PER_S | jump:Y0,P0,Y1,P1,AT (degrees, seconds)",
    )
    p.add_argument("--distance", default="30", metavar="CM", help="beacon distance, cm (default 30)")
    p.add_argument(
        "--response-table",
        metavar="FILE.csv",
        help="measured response: columns yaw_offset_deg,pitch_offset_deg,brightness_fraction",
    )
    p.add_argument("--seed", metavar="N", help="seed for noise, servo slop and faults (default random, reported)")
    p.add_argument("--module-id", default="1", metavar="N", help="module id reported in HELLO, 0..65535")
    p.add_argument(
        "--time-scale",
        default="1",
        metavar="X",
        help="real seconds per simulated second: 1 real time, 0.1 ten times faster, 0 instant",
    )
    p.add_argument(
        "--baud",
        default="0",
        metavar="N",
        help="emulate the output wire time at N baud, 10 bits per byte, real time (0 = off)",
    )
    p.add_argument(
        "--faults",
        default="",
        metavar="SPEC",
        help=f"fault injection, e.g. drop=0.05,garbage=0.1,delay=20; names: {', '.join(FAULT_NAMES)}",
    )
    p.add_argument("--tcp", metavar="PORT", help="serve on 127.0.0.1:PORT instead of a pty (0 = any free port)")
    p.add_argument("--link", metavar="PATH", help="keep a symlink PATH -> the current pty (survives disconnects)")
    p.add_argument("--describe", action="store_true", help="print the simulated truth and exit")
    p.add_argument("--json", action="store_true", help="with --describe: one JSON object")
    return p


def options_from_args(args: argparse.Namespace) -> MockOptions:
    """Checked options from parsed arguments; ``OptionError`` names the flag at fault."""
    opts = MockOptions(
        preset=parse_preset(args.preset, "--preset"),
        source=(srcs := parse_sources(args.source, "--source"))[0],
        extra_sources=srcs[1],
        path=None if args.path is None else parse_path_option(args.path, "--path"),
        distance_cm=parse_float(args.distance, "--distance", 0.0, exclusive=True),
        seed=None if args.seed is None else parse_int(args.seed, "--seed", 0),
        time_scale=parse_float(args.time_scale, "--time-scale", 0.0),
        baud=parse_int(args.baud, "--baud", 0),
        module_id=parse_int(args.module_id, "--module-id", 0, 0xFFFF),
        response_table=args.response_table,
        faults=parse_faults(args.faults, "--faults"),
    )
    if args.tcp is not None:
        parse_int(args.tcp, "--tcp", 0, 65535)
        if args.link is not None:
            raise OptionError("--link: only meaningful for the pty transport, not with --tcp")
    if args.json and not args.describe:
        raise OptionError("--json: only meaningful with --describe")
    return opts


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Run the mock. Returns the exit status (0 after SIGINT/SIGTERM, 2 on bad input)."""
    argv = _join_negative_values(sys.argv[1:] if argv is None else list(argv))
    try:
        args = build_parser(prog).parse_args(argv)
        opts = options_from_args(args)
        device = opts.build()
    except SystemExit as e:  # --help
        return int(e.code or 0)
    except (_UsageError, OptionError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2

    if args.describe:
        d = device.describe()
        device.stop()
        try:
            if args.json:
                print(json.dumps(d, sort_keys=True), flush=True)
            else:
                _print_tree(d)
                sys.stdout.flush()
        except BrokenPipeError:  # e.g. piped into `head`
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return _serve(device, args, prog)


def seres_hil_main(argv: list[str] | None = None) -> int:
    """``seres-hil mock ARGS``: the same as ``python -m mock_device ARGS``, under that name."""
    return main(argv, prog="seres-hil mock")


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--source -30,25`` -> ``--source=-30,25`` (argparse would take ``-30,25`` for an option)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in ("--source",) and i + 1 < len(argv) and argv[i + 1].startswith("-"):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _print_tree(d: dict, indent: str = "") -> None:
    for k, v in d.items():
        if isinstance(v, dict):
            print(f"{indent}{k}:")
            _print_tree(v, indent + "  ")
        else:
            print(f"{indent}{k}: {v}")


def _serve(device, args: argparse.Namespace, prog: str) -> int:
    from .pty_server import LinkPathError, PtyServer
    from .tcp_server import TcpServer

    # set from a signal handler: a list append takes no lock, so a second signal arriving while the first is
    # handled cannot deadlock (threading.Event.set can: its lock is not reentrant)
    stopping: list[int] = []
    out_lock = threading.Lock()

    def say(line: str) -> None:
        with out_lock:
            try:
                print(line, flush=True)
            except (BrokenPipeError, ValueError):
                pass

    restore = _install_signal_handlers(lambda: stopping.append(1))  # before the port is announced
    server: PtyServer | TcpServer | None = None
    try:
        if args.tcp is not None:
            server = TcpServer(device, port=int(args.tcp))
            say(server.start())
        else:
            server = PtyServer(device, link_path=args.link, on_path=say)
            server.start()
    except (OSError, LinkPathError) as e:
        if server is not None:
            server.stop()
        device.stop()
        restore()
        what = "--link " if isinstance(e, LinkPathError) else "cannot serve: "
        print(f"{prog}: error: {what}{e.strerror if isinstance(e, OSError) and e.strerror else e}", file=sys.stderr)
        return 2
    if args.seed is None:  # drawn at random: say which, so the run can be repeated (stdout carries the port)
        print(
            f"{prog}: random seed {device.seed} (pass --seed {device.seed} to repeat this run)",
            file=sys.stderr,
            flush=True,
        )
    try:
        while not stopping:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        device.stop()
        restore()  # only now: a second Ctrl-C during shutdown must not interrupt it
    return 0


def _install_signal_handlers(handler: Callable[[], None]) -> Callable[[], None]:
    """SIGINT and SIGTERM call ``handler``; returns a function restoring the previous handlers."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {sig: signal.signal(sig, lambda *_: handler()) for sig in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore
