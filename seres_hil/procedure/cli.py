"""``seres-hil procedure run | resume | limits``: the bench session as one guided procedure.

Exit codes: 0 the run PASSed or is MARGINAL; 1 it FAILed, or was paused (Ctrl-C, a declined prompt: the
hint says how to resume); 2 a usage, port, file or device error (one line on stderr; the record is kept).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import socket
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

from ..argtypes import add_baud, baud_of, positive_float
from ..limits import FAIL, Limits, load_limits
from ..link import LinkError, Module
from ..records import RecordError, data_dir, read_record, record_path, write_record
from .engine import ProcedureError, execute, first_unfinished, format_measurement, new_procedure_record, record_limits
from .phases import Declined, Options

PROG = "seres-hil procedure"


# --- the operator ----------------------------------------------------------------------------------------
def terminal_prompt(text: str, action: dict) -> None:
    """Ask on the terminal; Enter = done, ``p`` (or end of input) = pause the run."""
    try:
        ans = input(f"\n>>> {text}\n    press Enter when done, or p then Enter to pause: ")
    except EOFError:
        raise Declined("no answer to the prompt (end of input)") from None
    if ans.strip().lower() in ("p", "pause", "q"):
        raise Declined("the operator paused at a prompt")


def auto_prompt(place: Callable[[float, float], None] | None, out: Any = None) -> Callable[[str, dict], None]:
    """``--yes``: every prompt is answered; on an in-process mock, ``place`` puts the beacon where it says."""

    def prompt(text: str, action: dict) -> None:
        b = action.get("beacon")
        if place is not None and b is not None:
            place(float(b[0]), float(b[1]))
        print(
            f"prompt: {text} (--yes{': the mock placed it' if place and b is not None else ''})",
            file=out or sys.stderr,
            flush=True,
        )

    return prompt


def mock_hand(port: str, name: str) -> tuple[str, Callable[[float, float], None] | None, Any]:
    """The mock's path only: for a ``mock://`` port, the in-process module's ``set_source`` (the stand-in
    for the operator's hand) and the URL the host opens. A ``mock://?preset=...`` URL is built here and
    registered as ``mock://?instance=NAME``; any other port is returned as is, with no hand.
    Returns (url, place or None, device this call started or None)."""
    if not port.startswith("mock://"):
        return port, None, None
    from mock_device.registry import get_instance, register_instance

    q = {k: v[-1] for k, v in parse_qs(urlparse(port).query).items()}
    if "instance" in q:
        try:
            return port, get_instance(q["instance"]).set_source, None
        except KeyError:
            raise ValueError(f"{port}: no in-process mock named {q['instance']!r}") from None
    from mock_device.options import options_from_query

    dev = options_from_query(q).build().start()
    return register_instance(name, dev), dev.set_source, dev


# --- commands ----------------------------------------------------------------------------------------------
def _common(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--port", help="device path or pyserial URL (default: $SERES_PORT; resume: the record's)")
    add_baud(sp)
    sp.add_argument("--data-dir", help="records, runs and catalog.sqlite (default $SERES_DATA, else ./seres-hil-data)")
    sp.add_argument(
        "--yes",
        action="store_true",
        help="answer every operator prompt (on a mock:// port the mock places the beacon as asked)",
    )
    sp.add_argument("--json", action="store_true", help="print the record as one JSON object on stdout")
    sp.add_argument("--timeout", type=positive_float, default=0.25, help="base reply timeout, s (default 0.25)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=PROG,
        allow_abbrev=False,
        description="The bench session as one procedure: link check, yaw/pitch/raster sweeps, fit, "
        "model checks, verification trials with the beacon placed by the operator, and a test record.",
        epilog="Example: seres-hil procedure run --port 'mock://?preset=bench&seed=1&time_scale=0' --yes "
        "--operator ada --station s1. Exit codes: 0 PASS or MARGINAL, 1 FAIL or paused, 2 error. "
        "See docs/PROCEDURE.md.",
    )
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="run|resume|limits")
    r = sub.add_parser(
        "run", allow_abbrev=False, help="run the whole procedure", description="Run the whole procedure."
    )
    _common(r)
    r.add_argument("--limits", metavar="FILE", help="TOML limits overriding the defaults (see `procedure limits`)")
    r.add_argument("--operator", default=os.environ.get("USER", ""), help="your name, for the record")
    r.add_argument(
        "--station",
        default=os.environ.get("SERES_STATION") or socket.gethostname(),
        help="the bench station, for the record (default $SERES_STATION, else the host name)",
    )
    r.add_argument("--no-raster", action="store_true", help="skip the 24 × 24 raster (the oblique checks go)")
    r.add_argument("--step", type=positive_float, default=1.0, help="1D sweep step, deg (default 1)")
    r.add_argument("--samples", type=int, default=8, help="ADC samples per sweep point, 1..24 (default 8)")
    r.add_argument("--settle-ms", type=int, default=20, help="settle time per sweep point, ms (default 20)")
    r.add_argument("--distance", type=positive_float, default=30.0, help="beacon distance, cm (default 30)")
    s = sub.add_parser(
        "resume",
        allow_abbrev=False,
        help="continue a paused or failed run from its first unfinished phase",
        description="Continue a paused or failed run from its first unfinished phase.",
    )
    s.add_argument("record", metavar="RECORD", help="the run's record file, or its run id")
    _common(s)
    s.add_argument("--limits", metavar="FILE", help="judge by these limits instead of the record's")
    li = sub.add_parser(
        "limits",
        allow_abbrev=False,
        help="print the limits in force as a file --limits accepts",
        description="Print the default limits (or FILE merged over them) as TOML.",
    )
    li.add_argument("--limits", metavar="FILE", help="a partial limits file to merge over the defaults")
    li.add_argument("--json", action="store_true", help="print them as JSON")
    return ap


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    try:
        if a.cmd == "limits":
            return _limits(a)
        return _run(a)
    except (ValueError, LinkError, RecordError, ProcedureError) as e:
        print(f"{PROG} {a.cmd}: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{PROG} {a.cmd}: {e.filename + ': ' if e.filename else ''}{e.strerror or e}", file=sys.stderr)
        return 2


def _limits(a: argparse.Namespace) -> int:
    lim = load_limits(a.limits)
    if a.json:
        print(
            json.dumps(
                {
                    "positions": [list(p) for p in lim.positions],
                    "limits": {
                        n: {"unit": x.unit, **x.bounds(), "description": x.description} for n, x in lim.table.items()
                    },
                    "sources": lim.sources,
                }
            )
        )
    else:
        sys.stdout.write(lim.to_toml())
    return 0


def _find_record(ref: str, ddir: Path) -> Path:
    p = Path(ref)
    if p.suffix == ".json" or p.exists():
        return p
    rp = record_path(ddir, ref)
    if rp.exists():
        return rp
    from ..catalog import Catalog

    with Catalog(ddir, create=False) as cat:
        return Path(cat.find(ref)["path"])


def _run(a: argparse.Namespace) -> int:
    ddir = data_dir(a.data_dir)
    limits: Limits | None = load_limits(a.limits) if a.limits else None  # refuse a bad file before moving
    if a.cmd == "run":
        if not 1 <= a.samples <= 24:
            raise ValueError(f"--samples {a.samples} is outside 1..24")
        port = a.port or os.environ.get("SERES_PORT")
        if not port:
            raise ValueError("no port given: pass --port PATH|URL or set SERES_PORT (see `seres-hil ports`)")
        limits = limits or load_limits()
        opts = Options(
            raster=not a.no_raster,
            step_deg=a.step,
            samples=a.samples,
            settle_ms=a.settle_ms,
            distance_cm=a.distance,
            port=port,
            baud=a.baud,
        )
        rec = new_procedure_record(ddir, limits, opts, a.operator, a.station)
        write_record(rec, ddir)  # a run interrupted while the port opens can still be resumed
    else:
        path = _find_record(a.record, ddir)
        rec = read_record(path)
        if rec.get("kind") != "procedure":
            raise RecordError(f"{path}: a {rec.get('kind')!r} record, not a procedure; nothing to resume")
        if rec["status"] == "complete":
            print(f"{path}: already complete, outcome {rec['outcome']}", file=sys.stderr)
            return _report(a, rec, path, ddir)
        ddir = path.parent.parent if not a.data_dir else ddir
        limits = limits or record_limits(rec)
        port = a.port or rec["procedure"]["options"].get("port") or os.environ.get("SERES_PORT")
        if not port:
            raise ValueError(f"{rec['id']}: the record names no port: pass --port PATH|URL or set SERES_PORT")
        if a.baud is None:
            a.baud = rec["procedure"]["options"].get("baud")
        print(f"resuming {rec['id']} at {first_unfinished(rec)}", file=sys.stderr)
    if not a.yes and not sys.stdin.isatty():
        raise ValueError("operator prompts need a terminal: run it from one, or pass --yes")
    url, place, dev = mock_hand(port, f"procedure-{os.getpid()}") if a.yes else (port, None, None)
    prompt = auto_prompt(place) if a.yes else terminal_prompt
    old = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        with Module(url, timeout=a.timeout, baudrate=baud_of(a)) as mod:
            try:
                rec = execute(rec, ddir, mod, prompt, limits)
            except KeyboardInterrupt:  # between phases, or while opening
                rec["status"] = "paused"
            except ProcedureError as e:  # the record says which phase; it can be resumed once fixed
                raise ProcedureError(
                    f"{e}; record {record_path(ddir, rec['id'])} kept: fix it, then "
                    f"seres-hil procedure resume {shlex.quote(rec['id'])} --data-dir "
                    f"{shlex.quote(str(ddir))}"
                ) from None
    except KeyboardInterrupt:
        rec["status"] = "paused"
    finally:
        signal.signal(signal.SIGTERM, old)
        if dev is not None:
            dev.stop()
    return _report(a, rec, record_path(ddir, rec["id"]), ddir, port)


def _report(a: argparse.Namespace, rec: dict, path: Path, ddir: Path, port: str | None = None) -> int:
    if rec["status"] == "paused":
        hint = f"seres-hil procedure resume {shlex.quote(str(path))}"
        if port:
            hint += f" --port {shlex.quote(port)}"
        if a.yes:
            hint += " --yes"
        print(f"paused at {first_unfinished(rec)}; record {path}\ncontinue with: {hint}", file=sys.stderr)
    if a.json:
        print(json.dumps(rec, allow_nan=False))
    elif rec["status"] == "complete":
        lim = None
        for m in rec["measurements"]:
            print(format_measurement(m, lim))
        print(f"outcome: {rec['outcome']}")
    print(
        f"wrote {path}" + (f" (catalog {ddir / 'catalog.sqlite'})" if rec["status"] == "complete" else ""),
        file=sys.stderr,
    )
    if rec["status"] != "complete":
        return 1
    return 1 if rec["outcome"] == FAIL else 0
