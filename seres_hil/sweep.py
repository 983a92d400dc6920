"""``seres-hil sweep`` and ``seres-hil export``: run a calibration sweep into a JSON Lines file, or convert one.

The file is written as the sweep runs, flushed after every point; Ctrl-C parks the servos and leaves a
valid file whose stop record says ``interrupted``; ``--resume`` continues it from the first missing point.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import shlex
import signal
import sys
from pathlib import Path

from .argtypes import add_baud, baud_of, pose, positive_float
from .datafile import DataFileError, RecordWriter, check_fields, read_file, read_records
from .errors import guarded
from .link import LinkError, Module, ModuleBusy
from .link_options import add_link_options, link_kwargs, policy_flags
from .outputs import atomic_open, check_capture, check_outputs, wrote
from .plans import SweepPlan
from .progress import SweepProgress as Progress  # tqdm on a terminal, plain lines elsewhere
from .runner import RunSetup, Subscriber, SweepRunner, seed_from_port
from .sweep_resume import completing_stop, missing_stop, recorded_points, torn_start


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="seres-hil sweep",
        allow_abbrev=False,
        description="Sweep the detector past the beacon and record raw ADC samples at every pose. "
        "1D sweeps (yaw or pitch) run on board and stream; a raster visits the 24 × 24 cell centres.",
        epilog="Example: seres-hil sweep --port mock://?preset=bench --axis yaw --out yaw.jsonl. "
        "Place the beacon at --beacon (default 0,0) and --distance (default 30 cm) first.",
    )
    ap.add_argument("--port", default=os.environ.get("SERES_PORT"), help="device path or URL (default $SERES_PORT)")
    add_baud(ap)
    ap.add_argument(
        "--axis",
        choices=("yaw", "pitch", "raster"),
        help="what to sweep (required, except with --resume: the file says)",
    )
    ap.add_argument("--out", help="JSON Lines file to write (required unless --resume FILE)")
    ap.add_argument("--beacon", type=pose, default=(0.0, 0.0), help="beacon reference direction YAW,PITCH, deg")
    ap.add_argument("--distance", type=positive_float, default=30.0, help="beacon distance, cm (default 30)")
    ap.add_argument(
        "--distances",
        metavar="D1,D2,...",
        help="guided plan: the sweep once per distance (cm), one file each (FILE-<d>cm.jsonl, or {d} in "
        "--out); prompts to move the beacon between them (a mock:// port moves it itself)",
    )
    ap.add_argument("--start", type=float, default=-50.0, help="1D sweep start, deg (default −50)")
    ap.add_argument("--stop", type=float, default=50.0, help="1D sweep stop, deg (default +50)")
    ap.add_argument("--step", type=float, default=1.0, help="1D sweep step, deg (default 1)")
    ap.add_argument("--cells", type=int, default=24, help="raster cells per axis (default 24)")
    ap.add_argument("--cell-deg", type=float, default=4.2, help="raster cell size, deg (default 4.2)")
    ap.add_argument("--samples", type=int, default=8, help="ADC samples per point, 1..24 (default 8)")
    ap.add_argument("--settle-ms", type=int, default=20, help="settle time per point, ms (default 20)")
    ap.add_argument("--repeats", type=int, default=1, help="whole passes (default 1)")
    ap.add_argument("--both-directions", action="store_true", help="add a backward pass (hysteresis)")
    ap.add_argument("--face", type=int, default=0, help="dock face (default 0)")
    ap.add_argument("--module-id", type=int, help="expected module id (checked against HELLO)")
    ap.add_argument("--operator", default=os.environ.get("USER", ""), help="your name, for the file header")
    ap.add_argument("--notes", default="", help="free text for the file header")
    ap.add_argument(
        "--resume",
        nargs="?",
        const=True,
        default=None,
        metavar="FILE",
        help="continue an interrupted sweep file (the --out file, or FILE) from its first missing point",
    )
    ap.add_argument("--dry-run", action="store_true", help="print points and expected duration; move nothing")
    ap.add_argument("--csv", action="store_true", help="also write FILE.csv for spreadsheets")
    ap.add_argument("--force", action="store_true", help="with --csv: replace an existing FILE.csv")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    ap.add_argument("--json", action="store_true", help="print one JSON summary object on stdout")
    ap.add_argument("--capture", metavar="FILE", help="append every byte received to FILE (seres-hil monitor FILE)")
    add_link_options(ap)
    return ap


def plan_from_args(a: argparse.Namespace) -> SweepPlan:
    return SweepPlan(
        axis=a.axis,
        start=a.start,
        stop=a.stop,
        step=a.step,
        reference=a.beacon,
        samples=a.samples,
        settle_ms=a.settle_ms,
        repeats=a.repeats,
        both_directions=a.both_directions,
        face=a.face,
        n_cells=a.cells,
        cell_deg=a.cell_deg,
    )


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    if a.distances:  # several distances, guided (seres_hil/calibrate_set.py)
        from .calibrate_set import guided_sweeps

        return guarded("seres-hil sweep", lambda: guided_sweeps(a, _run))
    return guarded("seres-hil sweep", lambda: _run(a))


#: options that shape the plan: (argparse dest, SweepPlan field)
_PLAN_OPTIONS = (
    ("start", "start"),
    ("stop", "stop"),
    ("step", "step"),
    ("cells", "n_cells"),
    ("cell_deg", "cell_deg"),
    ("samples", "samples"),
    ("settle_ms", "settle_ms"),
    ("repeats", "repeats"),
    ("both_directions", "both_directions"),
    ("face", "face"),
)


def _refuse_conflicts(a: argparse.Namespace, plan: SweepPlan, beacon: tuple, distance: float) -> None:
    """A resumed sweep keeps the file's plan and header: refuse such an option given with another value."""
    ap = build_parser()
    given = [(dest, getattr(a, dest), getattr(plan, field)) for dest, field in _PLAN_OPTIONS]
    given += [("beacon", tuple(a.beacon), tuple(beacon)), ("distance", a.distance, distance)]
    for dest, value, recorded in given:
        if value != ap.get_default(dest) and value != recorded:
            opt = "--" + dest.replace("_", "-")
            raise ValueError(
                f"{opt} {value} differs from the file being resumed ({recorded}): a resumed sweep "
                f"keeps its plan; drop {opt}, or start a new file with --out"
            )


def resume_hint(a: argparse.Namespace, out_path: Path) -> str:
    """The command that continues this sweep file with the same port and link policy."""
    baud = f" --baud {a.baud}" if a.baud is not None else ""
    return (
        f"continue with: seres-hil sweep --resume {shlex.quote(str(out_path))} --port {shlex.quote(a.port)}"
        f"{baud}{policy_flags(a)}"
    )


def _run(a: argparse.Namespace) -> int:
    out = a.out
    if isinstance(a.resume, str):
        if a.out and Path(a.out) != Path(a.resume):
            raise ValueError(f"--out {a.out} and --resume {a.resume} name different files; give one")
        out = a.resume
    if not out:
        raise ValueError("--out FILE is required")
    out_path = Path(out)
    done: set[int] = set()
    resume_note = None
    records: list[dict] = []
    torn = torn_start(out_path)
    if torn:
        print(
            f"{out_path}: holds only a torn start record (a run killed as it began; no data): starting it afresh",
            file=sys.stderr,
        )
    if a.resume and not torn:
        if not out_path.exists():
            raise ValueError(f"{out_path}: nothing to resume (file does not exist)")
        res = read_file(out_path, kind="sweep", tolerate_partial=True)
        records = res.records
        start = records[0]
        try:
            plan = SweepPlan.from_dict(start["plan"])
            beacon, distance = tuple(start["beacon"]), float(start["distance_cm"])
        except (KeyError, TypeError, ValueError) as e:
            raise DataFileError(f"{out_path}:1: start record has no usable plan, beacon or distance ({e})") from None
        if a.axis is None:
            a.axis = plan.axis
        elif plan.axis != a.axis:
            raise ValueError(f"{out_path}: is a {plan.axis} sweep, not {a.axis}")
        _refuse_conflicts(a, plan, beacon, distance)
        check_fields(out_path, records, "point", {"index": int, "samples": list})
        done, mismatched = recorded_points(records, plan)
        setup = RunSetup(
            beacon=beacon,
            distance_cm=distance,
            module_id=start.get("module_id"),
            operator=start.get("operator", ""),
            notes=start.get("notes", ""),
            seed=seed_from_port(a.port or ""),
        )
        resume_note = f"resuming {out_path}: {len(done)}/{plan.n_points} points recorded"
        if mismatched:
            resume_note += (
                f"; {len(mismatched)} point record(s) do not match the plan at their index (index "
                f"or pose corrupted, e.g. index {mismatched[0]}): those points are measured again"
            )
        if res.warnings:
            resume_note += f"; {res.warnings[0]}"
    else:
        if a.axis is None:
            if torn:
                raise ValueError(
                    f"{out_path}: its start record is torn, so the file does not say what sweep it "
                    "was; give --axis yaw|pitch|raster and the plan options"
                )
            raise ValueError("--axis yaw|pitch|raster is required (unless --resume FILE)")
        plan = plan_from_args(a)
        setup = RunSetup(
            beacon=a.beacon,
            distance_cm=a.distance,
            module_id=a.module_id,
            operator=a.operator,
            notes=a.notes,
            seed=seed_from_port(a.port or ""),
        )

    if a.dry_run:
        return _dry_run(a, plan)
    if not a.port:
        raise ValueError("no port given: pass --port PATH|URL or set SERES_PORT")
    if out_path.is_dir():
        raise ValueError(f"{out_path}: is a directory; give a file name with --out")
    if not a.resume and not torn and out_path.exists() and out_path.stat().st_size:
        raise ValueError(f"{out_path}: exists; pass --resume to continue it or choose another --out")
    check_outputs([("--csv", csv_path_for(out_path))] if a.csv else [], inputs=[out_path], force=a.force)
    check_capture(a.capture, [("--out", out_path)] + ([("--csv", csv_path_for(out_path))] if a.csv else []))
    if resume_note:
        print(resume_note, file=sys.stderr)
    if a.resume and not torn and len(done) >= plan.n_points:
        if missing_stop(records):
            with RecordWriter(out_path, append=True) as w:
                w.write(completing_stop(plan, len(done)))
            print(
                f"{out_path}: all {plan.n_points} points were recorded; added the missing stop record", file=sys.stderr
            )
        else:
            print(f"{out_path}: already complete ({plan.n_points} points)", file=sys.stderr)
        return 0
    appending = bool(a.resume) or torn

    def notice(line: str) -> None:
        print(f"\nseres-hil sweep: {line}", file=sys.stderr, flush=True)

    try:
        with Module(a.port, baudrate=baud_of(a), capture=a.capture, on_notice=notice, **link_kwargs(a)) as mod:
            if a.module_id is not None and mod.identity and mod.identity.module_id != a.module_id:
                raise ValueError(f"{a.port}: module id is {mod.identity.module_id}, expected {a.module_id}")
            if a.resume and setup.module_id is not None and mod.identity and mod.identity.module_id != setup.module_id:
                raise ValueError(
                    f"{out_path}: was recorded on module {setup.module_id}, but {a.port} is module "
                    f"{mod.identity.module_id}; resume on the same module"
                )
            ident = mod.identity
            assert ident is not None
            plan.check_limits(ident.yaw_limits, ident.pitch_limits)
            if not 0 <= plan.face < ident.dock_faces:
                raise ValueError(f"--face {plan.face} does not exist; this module has faces 0..{ident.dock_faces - 1}")
            with RecordWriter(out_path, append=appending) as writer:
                subs: list[Subscriber] = [writer.write]
                if not a.no_progress and not a.json:
                    subs.append(Progress(plan.n_points - len(done)))
                runner = SweepRunner(mod, plan, setup, subs, done_indices=set(done))
                old = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
                try:
                    status = runner.run(write_start=not a.resume or torn)
                except KeyboardInterrupt:
                    status = "interrupted"
                finally:
                    signal.signal(signal.SIGTERM, old)
            counters = mod.counters.to_dict()
    except LinkError as e:
        if a.resume and out_path.exists():  # nothing recorded this time: say how to try again
            take = " --take-over" if isinstance(e, ModuleBusy) else ""
            raise LinkError(
                f"{e}; {len(done)}/{plan.n_points} points kept in {out_path}; {resume_hint(a, out_path)}{take}"
            ) from None
        raise
    from .records import record_standalone  # the run's test record, in the data directory's catalog

    record_standalone(
        "sweep",
        files=[(out_path, f"sweep-{plan.axis}")],
        identity=ident,
        port=a.port,
        operator=setup.operator,
        status=status,
        extra={"points": len(runner.done_indices)},
    )
    if a.csv:
        export_csv(out_path, csv_path_for(out_path))
        wrote(csv_path_for(out_path))
    summary = {
        "file": str(out_path),
        "status": status,
        "points": len(runner.done_indices),
        "n_points": plan.n_points,
        "link": counters,
    }
    if status == "error":
        print(
            f"seres-hil sweep: {runner.error}; {len(runner.done_indices)}/{plan.n_points} points kept in "
            f"{out_path}; {resume_hint(a, out_path)}",
            file=sys.stderr,
        )
        if a.json:
            print(json.dumps(summary | {"error": runner.error, "resume": resume_hint(a, out_path)[15:]}))
        return 2
    if a.json:
        print(json.dumps(summary))
    elif status == "complete":
        wrote(out_path, f"complete, {len(runner.done_indices)}/{plan.n_points} points")
    else:
        wrote(out_path, f"{status}, {len(runner.done_indices)}/{plan.n_points} points")
        print(f"{out_path}: {status}; {resume_hint(a, out_path)}", file=sys.stderr)
    return 0 if status == "complete" else 1


def _dry_run(a: argparse.Namespace, plan: SweepPlan) -> int:
    speed, limits = 200.0, ((-50.0, 50.0), (-50.0, 50.0))
    source = "defaults (no --port)"
    if a.port:
        with Module(a.port, baudrate=baud_of(a), **link_kwargs(a, on_busy="ignore")) as mod:
            assert mod.identity is not None
            speed = mod.speed_cdeg_s / 100.0
            limits = (mod.identity.yaw_limits, mod.identity.pitch_limits)
            source = f"module on {a.port}"
    plan.check_limits(*limits)
    est = plan.estimate_s(speed)
    d = {
        "points": plan.n_points,
        "expected_s": round(est, 2),
        "servo_speed_deg_s": speed,
        "settle_ms": plan.settle_ms,
        "samples": plan.samples,
        "limits": [list(limits[0]), list(limits[1])],
        "config_from": source,
    }
    if a.json:
        print(json.dumps(d))
    else:
        print(
            f"{plan.axis} sweep: {plan.n_points} points, expected {est:.1f} s at {speed:.0f}°/s, "
            f"settle {plan.settle_ms} ms, {plan.samples} samples per point ({source}); all poses within limits"
        )
    return 0


CSV_COLUMNS = (
    "index",
    "repeat",
    "direction",
    "cmd_yaw",
    "cmd_pitch",
    "yaw",
    "pitch",
    "yaw_offset",
    "pitch_offset",
    "face",
    "n",
    "mean",
    "std",
    "samples",
    "host_time",
    "device_time_ms",
)


def csv_path_for(src: Path) -> Path:
    """The CSV beside a data file: FILE.jsonl -> FILE.csv, and never the data file itself."""
    return src.with_name(src.name + ".csv") if src.suffix == ".csv" else src.with_suffix(".csv")


def export_csv(src: Path, dst: Path | None) -> int:
    """Write the point records of a sweep file as CSV (samples space-separated) to ``dst``, or to stdout
    when ``dst`` is None. Returns the row count."""
    if dst is not None and dst.resolve() == src.resolve():
        raise ValueError(f"{dst}: is the data file itself; choose another CSV name")
    recs = read_records(src, kind="sweep", tolerate_partial=True)
    num = (int, float)
    check_fields(
        src,
        recs,
        "point",
        {
            "index": int,
            "samples": list,
            "cmd_yaw": num,
            "cmd_pitch": num,
            "yaw": num,
            "pitch": num,
            "yaw_offset": num,
            "pitch_offset": num,
            "face": int,
            "host_time": num,
            "device_time_ms": num,
        },
    )
    rows = 0
    with atomic_open(dst, newline="") if dst is not None else contextlib.nullcontext(sys.stdout) as fh:
        from .records import csv_header, sweep_csv_meta

        fh.write(csv_header(sweep_csv_meta(src, recs[0])))  # '#' lines: pandas reads it with comment="#"
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for r in recs:
            if r["record"] != "point":
                continue
            s = r["samples"]
            n = len(s)
            mean = sum(s) / n if n else float("nan")
            std = math.sqrt(sum((x - mean) ** 2 for x in s) / n) if n else float("nan")
            w.writerow(
                [
                    r["index"],
                    r.get("repeat", 0),
                    r.get("direction", 1),
                    r["cmd_yaw"],
                    r["cmd_pitch"],
                    r["yaw"],
                    r["pitch"],
                    r["yaw_offset"],
                    r["pitch_offset"],
                    r["face"],
                    n,
                    round(mean, 4),
                    round(std, 4),
                    " ".join(map(str, s)),
                    r["host_time"],
                    r["device_time_ms"],
                ]
            )
            rows += 1
    return rows


def export_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="seres-hil export", description="Convert a sweep JSONL file to CSV.", allow_abbrev=False
    )
    ap.add_argument("file", help="sweep JSON Lines file")
    ap.add_argument("-o", "--out", help="CSV file (default: FILE with .csv; - for standard output)")
    ap.add_argument("--json", action="store_true", help="print one JSON summary object")
    ap.add_argument("--force", action="store_true", help="replace an existing CSV file (never the input)")
    a = ap.parse_args(argv)
    src = Path(a.file)
    to_stdout = a.out == "-"
    dst = None if to_stdout else Path(a.out) if a.out else csv_path_for(src)
    if to_stdout and a.json:
        ap.error("--json: the CSV itself goes to standard output with -o -")

    def run() -> int:
        check_outputs([("-o", dst)] if dst is not None else [], inputs=[src], force=a.force)
        n = export_csv(src, dst)
        if not to_stdout:
            print(json.dumps({"csv": str(dst), "rows": n}) if a.json else f"wrote {n} rows to {dst}")
        return 0

    return guarded("seres-hil export", run)
