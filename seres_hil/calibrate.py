"""``seres-hil calibrate`` and ``seres-hil calibration show``: sweep files in, calibration file + report out.

This is the I/O edge around the pure ``calibration`` package: it reads sweep data files (JSON Lines,
``seres_hil.datafile``), turns their point records into ``calibration.PointSet`` arrays, calls
``calibration.calibrate``, and writes the model JSON (with provenance: module, distance, date and every
sweep file's SHA-256) and the PNG report.

Exit codes: 0 ok; 2 bad input (one line on stderr naming the file and what is wrong).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibration import FAMILIES, CalibrationError, PointSet, calibrate, evaluate, load_model, oblique_mask

from . import __version__
from .datafile import DataFileError, read_file
from .outputs import OutputError, atomic_path, check_outputs, wrote

ADC_MAX = 1023


class InputError(ValueError):
    """Bad input to a calibration command; the message names the file."""


@dataclass
class Sweep:
    """One sweep file, read and checked. Offsets in degrees, readings in counts."""

    path: Path
    axis: str  # yaw | pitch | raster
    points: PointSet
    start: dict[str, Any]
    status: str  # stop record status, or "no stop record"
    sha256: str
    warnings: list[str] = field(default_factory=list)
    incomplete: str | None = None  # "incomplete: 19/101 points, no stop record" when it is

    def provenance(self) -> dict[str, Any]:
        prov = self.start.get("provenance") or {}
        return {
            "path": str(self.path),
            "sha256": self.sha256,
            "axis": self.axis,
            "points": len(self.points),
            "status": self.status,
            "beacon": self.start.get("beacon"),
            "date": prov.get("date"),
            "seed": prov.get("seed"),
            "firmware": prov.get("firmware"),
            "port": prov.get("port"),
        }


def _num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def read_sweep(path: str | Path) -> Sweep:
    """Read a sweep data file into a :class:`Sweep`; :class:`InputError` / ``DataFileError`` naming the file."""
    p = Path(path)
    res = read_file(p, kind="sweep", tolerate_partial=True)
    warnings = list(res.warnings)
    recs = res.records
    start = recs[0]
    axis = start.get("axis")
    if axis not in ("yaw", "pitch", "raster"):
        raise InputError(f"{p}:1: sweep axis is {axis!r}, expected 'yaw', 'pitch' or 'raster'")
    by_index: dict[Any, tuple[int, dict]] = {}
    stop = None
    for lineno, r in enumerate(recs, start=1):
        kind = r["record"]
        if kind == "stop":
            stop = r
            continue
        if kind != "point":
            continue
        for name in ("yaw_offset", "pitch_offset"):
            if not _num(r.get(name)):
                raise InputError(f"{p}:{lineno}: point record field {name!r} is {r.get(name)!r}, expected a number")
        s = r.get("samples")
        if not isinstance(s, list) or not s:
            raise InputError(f"{p}:{lineno}: point record has no samples")
        if not all(_num(v) and 0 <= v <= ADC_MAX for v in s):
            raise InputError(f"{p}:{lineno}: samples must be ADC counts 0..{ADC_MAX}")
        by_index[r.get("index", lineno)] = (lineno, r)  # a resumed file may repeat a point: the last one wins
    if not by_index:
        raise InputError(f"{p}: no point records")
    pts = [r for _, r in sorted(by_index.values(), key=lambda t: t[0])]
    status = stop.get("status", "?") if stop else "no stop record"
    incomplete = None
    n_plan = start.get("n_points")
    if status != "complete" or (isinstance(n_plan, int) and len(pts) < n_plan):
        ended = "no stop record" if stop is None else f"stop record says {status!r}"
        incomplete = f"incomplete: {len(pts)}{'/' + str(n_plan) if n_plan else ''} points, {ended}"
        warnings.append(f"{p}: {incomplete}; using the points it has")
    points = PointSet.from_samples(
        [r["yaw_offset"] for r in pts], [r["pitch_offset"] for r in pts], [r["samples"] for r in pts], ADC_MAX
    )
    sha = hashlib.sha256(p.read_bytes()).hexdigest()
    return Sweep(p, axis, points, start, status, sha, warnings, incomplete)


def _group(sweeps: list[Sweep]) -> dict[str, list[Sweep]]:
    out: dict[str, list[Sweep]] = {"yaw": [], "pitch": [], "raster": []}
    for s in sweeps:
        out[s.axis].append(s)
    return out


def _check_consistent(sweeps: list[Sweep]) -> list[str]:
    """Distance must agree (a model is for one distance); a module id mismatch is a warning."""
    dists = {s.start.get("distance_cm") for s in sweeps}
    if len(dists) > 1:
        detail = ", ".join(f"{s.path}: {s.start.get('distance_cm')} cm" for s in sweeps)
        raise InputError(f"sweeps were taken at different distances ({detail}); calibrate one distance at a time")
    mods = {s.start.get("module_id") for s in sweeps}
    if len(mods) > 1:
        return [f"sweeps come from different modules: {sorted(map(str, mods))}"]
    return []


def build_calibrate_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="seres-hil calibrate",
        allow_abbrev=False,
        description="Fit the detector's sensor model from sweep files: a yaw sweep and a pitch sweep (required) "
        "and optionally a 2D raster. Writes the calibration JSON and a PNG report.",
        epilog="Exit codes: 0 ok, 2 bad input. Example: seres-hil calibrate yaw.jsonl pitch.jsonl raster.jsonl "
        "-o model.json --report report.png",
    )
    ap.add_argument("sweeps", nargs="+", metavar="SWEEP", help="sweep data files (JSONL); the axis is read from each")
    ap.add_argument("-o", "--output", required=True, help="calibration file to write (JSON)")
    ap.add_argument("--report", help="PNG report to write")
    ap.add_argument(
        "--force", action="store_true", help="replace an existing -o/--report file (an input file is never replaced)"
    )
    ap.add_argument(
        "--holdout",
        action="append",
        default=[],
        metavar="SWEEP",
        help="held-out sweep(s) to score the model on (not used in the fit); repeatable",
    )
    ap.add_argument(
        "--family",
        action="append",
        choices=sorted(FAMILIES),
        default=None,
        help="curve families to try (repeatable; default all)",
    )
    ap.add_argument("--criterion", choices=("aic", "bic"), default="aic", help="model choice per axis (default aic)")
    ap.add_argument(
        "--floor-sigma",
        type=float,
        default=2.0,
        help="out-of-range threshold: noise σ above the fitted floor (default 2)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return ap


def calibrate_main(argv: list[str]) -> int:
    """``seres-hil calibrate SWEEP... -o model.json [--report report.png] [--holdout SWEEP] [--json]``."""
    a = build_calibrate_parser().parse_args(argv)
    try:
        out = _calibrate(a)
    except (InputError, DataFileError, CalibrationError, OutputError, OSError) as e:
        msg = str(e) if not isinstance(e, OSError) else f"{e.filename or a.output}: {e.strerror or e}"
        print(f"seres-hil calibrate: {msg}".splitlines()[0], file=sys.stderr)
        return 2
    for w in out.pop("_warnings_text"):
        print(f"warning: {w}", file=sys.stderr)
    written = out.pop("_wrote")
    if a.json:
        out.pop("_text")
        print(json.dumps(out, allow_nan=False))
    else:
        print(out.pop("_text"))
    for path, what in written:  # stdout with the text, stderr beside --json's one object
        wrote(path, what, stream=sys.stderr if a.json else sys.stdout)
    return 0


SLOW_FIT_S = 1.0  # a fit still running after this long is announced on stderr


def _say(text: str) -> float:
    """A progress line on stderr (``seres-hil calibrate: TEXT``); returns the time now (monotonic, s)."""
    print(f"seres-hil calibrate: {text}", file=sys.stderr, flush=True)
    return time.monotonic()


def _calibrate(a: argparse.Namespace) -> dict:
    check_outputs(
        [("-o", a.output)] + ([("--report", a.report)] if a.report else []),
        inputs=[*a.sweeps, *a.holdout],
        force=a.force,
    )
    sweeps = [read_sweep(p) for p in a.sweeps]
    holdouts = [read_sweep(p) for p in a.holdout]
    warnings = [w for s in sweeps + holdouts for w in s.warnings]
    if len({s.start.get("distance_cm") for s in sweeps}) > 1:  # several distances: a model set
        from .calibrate_set import calibrate_distances

        return calibrate_distances(a, sweeps, holdouts, warnings)
    warnings += _check_consistent(sweeps + holdouts)
    g = _group(sweeps)
    missing = [ax for ax in ("yaw", "pitch") if not g[ax]]
    if missing:
        have = ", ".join(f"{s.path} ({s.axis})" for s in sweeps)
        raise InputError(f"need a yaw sweep and a pitch sweep; missing {' and '.join(missing)} (got {have})")
    if a.floor_sigma < 0:
        raise InputError(f"--floor-sigma must be >= 0, got {a.floor_sigma}")
    first = sweeps[0].start
    prov = first.get("provenance") or {}
    provenance: dict[str, Any] = {
        "module_id": first.get("module_id"),
        "distance_cm": first.get("distance_cm"),
        "operator": first.get("operator"),
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "tool_version": __version__,
        "firmware": prov.get("firmware"),
        "protocol_version": prov.get("protocol_version"),
        "sweeps": [s.provenance() for s in sweeps],
        "holdout": [s.provenance() for s in holdouts],
    }
    pts = {ax: PointSet.concat([s.points for s in g[ax]]) for ax in ("yaw", "pitch")}
    raster = PointSet.concat([s.points for s in g["raster"]]) if g["raster"] else None
    n_pts = f"yaw {len(pts['yaw'].dyaw)}, pitch {len(pts['pitch'].dyaw)}" + (
        f", raster {len(raster.dyaw)}" if raster is not None else ""
    )
    # said only if the fit takes a while: a fit refused at once stays a one-line error
    slow = threading.Timer(SLOW_FIT_S, _say, [f"fitting the model ({n_pts} points)..."])
    slow.daemon = True
    t0 = time.monotonic()
    slow.start()
    try:
        res = calibrate(
            pts["yaw"],
            pts["pitch"],
            raster,
            families=a.family,
            criterion=a.criterion,
            floor_sigma_k=a.floor_sigma,
            provenance=provenance,
        )
    except CalibrationError as e:  # an incomplete file is the likelier cause: say that first
        first_cause = "; ".join(f"{s.path}: {s.incomplete}" for s in sweeps if s.incomplete)
        raise CalibrationError(
            (f"{first_cause}; then the fit: " if first_cause else "") + f"{', '.join(str(s.path) for s in sweeps)}: {e}"
        ) from None
    finally:
        slow.cancel()
    from .calibrate_set import pose_sigma_from_sweeps  # the pose uncertainty, from --both-directions sweeps

    fit_s = time.monotonic() - t0
    pose = pose_sigma_from_sweeps(sweeps, res.model)
    if pose is not None:
        res.model.pose_sigma_deg = pose["pose_sigma_deg"]
        res.stats["pose"] = pose
    hold: dict[str, Any] | None = None
    if holdouts:
        hp = PointSet.concat([s.points for s in holdouts])
        hold = {
            "files": [str(s.path) for s in holdouts],
            "model": evaluate(res.model, hp),
            "model_1d": evaluate(res.model_1d, hp),
        }
        obl = oblique_mask(hp.dyaw, hp.dpitch)
        if obl.any():
            hold["oblique"] = {
                "model": evaluate(res.model, hp.subset(obl)),
                "model_1d": evaluate(res.model_1d, hp.subset(obl)),
            }
        res.stats["holdout"] = hold
    else:
        hp = None
    with atomic_path(a.output) as tmp:
        res.model.save(tmp)
    if a.report:
        from calibration import make_report

        t0 = _say(f"fitted in {fit_s:.1f} s; drawing the report {a.report}...")
        with atomic_path(a.report) as tmp:
            make_report(
                res,
                tmp,
                holdout=hp,
                title=f"SeReS calibration: module {provenance['module_id']}, "
                f"{provenance['distance_cm']} cm, {provenance['date']}",
            )
        _say(f"report drawn in {time.monotonic() - t0:.1f} s")
    from .records import record_calibration

    record_calibration(res, sweeps + holdouts, a.output, a.report, provenance.get("operator"))
    summary = res.summary_dict()
    summary["holdout"] = hold
    out = {
        "ok": True,
        "output": str(a.output),
        "report": a.report,
        **summary,
        "sweeps": provenance["sweeps"],
        "warnings": warnings,
    }
    text = [res.model.summary()]
    if hold:
        m, m1 = hold["model"], hold["model_1d"]
        text.append(
            f"held-out: rms {m['rms_counts']:.3f} counts per reading ({m['ratio']:.2f} x model sigma); "
            f"1D-only {m1['rms_counts']:.3f}"
        )
    out["_text"] = "\n".join(text)
    out["_warnings_text"] = warnings
    out["_wrote"] = [(a.output, "calibration"), *([(a.report, "report")] if a.report else [])]
    return out


def build_show_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="seres-hil calibration show",
        allow_abbrev=False,
        description="Print a calibration file's summary.",
        epilog="Exit codes: 0 ok, 2 bad file.",
    )
    ap.add_argument("model", help="calibration file (JSON)")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return ap


def show_main(argv: list[str]) -> int:
    """``seres-hil calibration show model.json [--json]``."""
    a = build_show_parser().parse_args(argv)
    try:
        m = load_model(a.model)
    except ValueError as e:  # CalibrationFileError
        print(f"seres-hil calibration show: {e}".splitlines()[0], file=sys.stderr)
        return 2
    if a.json:
        doc = m.to_dict()
        if doc.get("raster"):
            r = doc["raster"]
            doc["raster"] = {k: r[k] for k in ("interpolation", "n_points", "extent_deg")}
        print(json.dumps({"file": str(a.model), **doc}, allow_nan=False))
    else:
        print(f"{a.model}:")
        print(m.summary())
    return 0


def calibration_main(argv: list[str]) -> int:
    """``seres-hil calibration SUBCOMMAND ...``; the only subcommand is ``show``."""
    if not argv or argv[0] in ("-h", "--help"):
        print(
            "usage: seres-hil calibration show MODEL.json [--json]\n\n"
            "Inspect a calibration file written by `seres-hil calibrate`.",
            file=sys.stdout if argv else sys.stderr,
        )
        return 0 if argv else 2
    if argv[0] != "show":
        print(f"seres-hil calibration: unknown subcommand {argv[0]!r} (expected 'show')", file=sys.stderr)
        return 2
    return show_main(argv[1:])
