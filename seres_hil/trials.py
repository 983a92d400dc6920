"""Localization trials: sample a plan of poses on a module, apply the localizers, log and tabulate.

``seres-hil trial`` runs one trial; ``seres-hil trials table LOG`` prints a trials log in the form of the
paper's Table 1 (EIM: actual position, cluster centre, out-of-range offsets) and Table 2 (grid methods:
actual cell, peak cell). The truth, when given, comes from the operator (``--truth``), never from the wire.

Errors: ``error_deg`` is the Euclidean distance in (yaw, pitch) degrees between estimate and truth;
``error_cells`` is the Chebyshev distance between the estimate's cell and the truth's cell (so "within
2 cells" means both indices within 2).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .argtypes import add_baud, baud_of, pose, semi_axes
from .datafile import DataFileError, RecordWriter, read_file
from .errors import guarded
from .grid import Grid
from .link import Module
from .link_options import add_link_options, link_kwargs

METHOD_NAMES = ("eim", "eim-lsq", "bayes-ring", "bayes-forward", "elfes")
GRID_METHODS = ("bayes-ring", "bayes-forward", "elfes")
EIM_METHODS = ("eim", "eim-lsq")


@dataclass(frozen=True)
class TrialReadings:
    """What a trial measured: per pose the commanded and reported pose (degrees) and the samples (counts)."""

    commanded: np.ndarray  # (R, 2) degrees
    reported: np.ndarray  # (R, 2) degrees
    samples: list[list[int]]  # R lists of raw ADC counts

    @property
    def counts(self) -> np.ndarray:
        """Mean reading per pose, ADC counts."""
        return np.array([float(np.mean(s)) for s in self.samples])

    def to_dict(self) -> list[dict]:
        return [
            {
                "cmd": [float(c[0]), float(c[1])],
                "pose": [float(r[0]), float(r[1])],
                "samples": list(s),
                "mean": float(np.mean(s)),
            }
            for c, r, s in zip(self.commanded, self.reported, self.samples, strict=True)
        ]


def paper_plan(grid: Grid) -> list[tuple[float, float]]:
    """The paper's four sample cells (12,12), (5,12), (14,6), (14,14), as poses in degrees."""
    from .localize import PAPER_PLAN_CELLS, plan_poses_deg

    return [(float(y), float(p)) for y, p in plan_poses_deg(PAPER_PLAN_CELLS, grid)]


def eim_subset(poses: np.ndarray, grid: Grid) -> np.ndarray:
    """Indices of the readings EIM uses: the paper's triangle when the plan contains it, else all."""
    from .localize import EIM_TRIANGLE_CELLS, plan_poses_deg

    idx = []
    for t in plan_poses_deg(EIM_TRIANGLE_CELLS, grid):
        d = np.hypot(poses[:, 0] - t[0], poses[:, 1] - t[1])
        if d.min() > 1e-6:
            return np.arange(len(poses))
        idx.append(int(d.argmin()))
    return np.array(idx)


def load_plan(spec: str, grid: Grid) -> list[tuple[float, float]]:
    """``paper`` or a JSON file: a list of [yaw, pitch] degrees, or {"poses": [...]} (or {"cells": [...]})."""
    if spec == "paper":
        return paper_plan(grid)
    p = Path(spec)
    try:
        d = json.loads(p.read_text())
    except OSError as e:
        raise ValueError(f"{p}: cannot read plan: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}:{e.lineno}: plan is not valid JSON ({e.msg})") from None
    except RecursionError:
        raise ValueError(f"{p}: plan is JSON nested too deeply to be a plan") from None
    try:
        if isinstance(d, dict) and "cells" in d:
            poses = [grid.cell_to_deg(int(c[0]), int(c[1])) for c in d["cells"]]
        else:
            poses = d["poses"] if isinstance(d, dict) else d
        out = [(float(a), float(b)) for a, b in poses]
    except (TypeError, ValueError, KeyError, IndexError):
        raise ValueError(
            f'{p}: plan must be a list of [yaw, pitch] pairs in degrees, {{"poses": [...]}} '
            'or {"cells": [[i_yaw, i_pitch], ...]}'
        ) from None
    if not out:
        raise ValueError(f"{p}: plan has no poses")
    return out


def measure(
    module: Module,
    poses: list[tuple[float, float]],
    samples: int,
    face: int = 0,
    on_reading: Callable[[int, dict], None] | None = None,
) -> TrialReadings:
    """Visit each pose (degrees), take ``samples`` ADC samples, return what was measured."""
    for y, p in poses:
        module.check_pose(y, p)  # refuse the whole plan before anything moves
    cmd, rep, smp = [], [], []
    for i, (y, p) in enumerate(poses):
        pose = module.move(y, p)
        r = module.read(samples, face=face)
        assert r.samples is not None
        # the pose the reading is proven to come from (re-established after a module reset)
        at = (pose.yaw, pose.pitch) if r.yaw is None or r.pitch is None else (r.yaw, r.pitch)
        cmd.append((y, p))
        rep.append(at)
        smp.append(list(r.samples))
        if on_reading:
            on_reading(i, {"cmd": [y, p], "pose": list(at), "samples": list(r.samples)})
    return TrialReadings(np.array(cmd, float), np.array(rep, float), smp)


def apply_methods(
    readings: TrialReadings, model: Any, methods: list[str], grid: Grid, options: dict[str, dict] | None = None
) -> dict[str, Any]:
    """Run each named localizer on the same readings. Returns {name: result}."""
    from .localize import METHODS

    options = options or {}
    poses = readings.reported
    counts = readings.counts
    out: dict[str, Any] = {}
    for name in methods:
        fn = METHODS[name]
        if name in EIM_METHODS:
            idx = eim_subset(readings.commanded, grid)
            out[name] = fn(poses[idx], counts[idx], model, grid=grid, **options.get(name, {}))
        else:
            opts = dict(options.get(name, {}))
            if name == "bayes-forward":
                opts.setdefault("samples", min(len(s) for s in readings.samples))  # a mean of n samples
            out[name] = fn(poses, counts, model, grid=grid, **opts)
    return out


def summarize(name: str, result: Any, grid: Grid, truth: tuple[float, float] | None) -> dict:
    """The per-method JSON summary: estimate_deg, peak_cell, error_deg, error_cells, status."""
    d: dict[str, Any] = {"status": result.status}
    est = result.estimate_deg
    d["estimate_deg"] = (
        None if est is None or result.status != "ok" else [round(float(est[0]), 3), round(float(est[1]), 3)]
    )
    if name in GRID_METHODS:
        d["peak_cell"] = list(result.peak_cell)
        d["peak_cells"] = [[int(a), int(b)] for a, b in result.peak_cells]
        d["credible_cells"] = int(result.credible_cells)
        d["mean_deg"] = [round(float(v), 3) for v in result.mean_deg]
    d["error_deg"] = d["error_cells"] = None
    if truth is not None and d["estimate_deg"] is not None:
        e = d["estimate_deg"]
        d["error_deg"] = round(math.hypot(e[0] - truth[0], e[1] - truth[1]), 3)
        tc = grid.deg_to_cell(*truth)  # the truth lies in the workspace: clip as the paper does (±50° -> 0, 23)
        ec = (
            d["peak_cell"] if name in GRID_METHODS else grid.deg_to_cell(e[0], e[1], clip=False)
        )  # an EIM estimate may leave it
        d["error_cells"] = int(max(abs(int(ec[0]) - int(tc[0])), abs(int(ec[1]) - int(tc[1]))))
    if truth is not None:
        d["verdict"] = verdict(d["error_cells"])
    return d


def verdict(error_cells: int | None, pass_cells: int = 1, marginal_cells: int = 2) -> str:
    """PASS within ``pass_cells`` of the truth, MARGINAL within ``marginal_cells``, else FAIL (or no estimate)."""
    if error_cells is None:
        return "FAIL"
    return "PASS" if error_cells <= pass_cells else "MARGINAL" if error_cells <= marginal_cells else "FAIL"


def detail(name: str, result: Any) -> dict:
    """What the trials log keeps beyond the summary: beliefs after each reading, ellipses, intersections."""
    if name in GRID_METHODS:
        return {"beliefs": np.round(result.beliefs, 6).tolist()}
    return {
        "ellipses": np.round(result.ellipses, 4).tolist(),
        "out_of_range": [bool(v) for v in result.out_of_range],
        "intersections": np.round(result.intersections, 4).tolist(),
        "cluster": np.round(result.cluster, 4).tolist(),
    }


def expand_methods(spec: str) -> list[str]:
    names: list[str] = []
    for part in spec.split(","):
        part = part.strip()
        if part == "all":
            names.extend(METHOD_NAMES)
        elif part in METHOD_NAMES:
            names.append(part)
        else:
            raise ValueError(f"unknown method {part!r}; choose from {', '.join(METHOD_NAMES)} or all")
    return list(dict.fromkeys(names))


# --- CLI ------------------------------------------------------------------------------------------------
def trial_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="seres-hil trial",
        allow_abbrev=False,
        description="Sample a plan of poses on the module and localize the beacon with each method.",
        epilog="Example: seres-hil trial --port mock://?preset=bench&source=17,17 --model model.json "
        "--method all --truth 17,17. The truth is what the operator measured on the bench. Exit codes: 0 done, "
        "1 the truth was given and every method's verdict is FAIL, 2 usage, port, file or device error.",
    )
    ap.add_argument("--port", default=__import__("os").environ.get("SERES_PORT"), help="device path or URL")
    add_baud(ap)
    add_link_options(ap)
    ap.add_argument("--model", required=True, help="calibration file (seres-hil calibrate -o ...)")
    ap.add_argument("--method", default="all", help=f"{', '.join(METHOD_NAMES)}, all, or a comma list")
    ap.add_argument(
        "--plan",
        default="paper",
        help="paper (cells (12,12),(5,12),(14,6),(14,14)), a JSON file, or "
        "adaptive (poses chosen by expected information gain: the same as seres-hil locate)",
    )
    ap.add_argument("--max-readings", type=int, default=12, help="--plan adaptive: most readings (default 12)")
    ap.add_argument("--stop-deg", type=float, default=4.2, help="--plan adaptive: stop at a 90%% region of D² deg²")
    ap.add_argument("--samples", type=int, default=8, help="ADC samples per pose, 1..28 (default 8)")
    ap.add_argument(
        "--truth", type=pose, help="beacon direction YAW,PITCH (degrees) as measured on the bench, e.g. --truth -30,25"
    )
    ap.add_argument("--sigma-deg", type=float, default=None, help="ring likelihood σ, degrees (bayes-ring, elfes)")
    ap.add_argument(
        "--oor",
        type=semi_axes,
        default=None,
        metavar="A,B",
        help="EIM out-of-range semi-axes, degrees (paper: 45,36 or 50,50; default: the model's)",
    )
    ap.add_argument("--name", default="", help="trial name for the log and tables (e.g. B-a)")
    ap.add_argument("--log", help="append the trial to this JSON Lines trials log")
    ap.add_argument(
        "--limits",
        metavar="FILE",
        help="TOML limits for the verdict: verification_error_cells "
        "(default PASS <= 1 cell, MARGINAL <= 2; see seres-hil procedure limits)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def method_options(a: argparse.Namespace) -> dict[str, dict]:
    opts: dict[str, dict] = {}
    if a.sigma_deg is not None:
        opts["bayes-ring"] = {"sigma_deg": a.sigma_deg}
        opts["elfes"] = {"sigma_deg": a.sigma_deg}
    if a.oor is not None:
        opts["eim"] = {"oor_axes": a.oor}
        opts["eim-lsq"] = {"oor_axes": a.oor}
    return opts


def trial_main(argv: list[str]) -> int:
    a = trial_parser().parse_args(argv)
    return guarded("seres-hil trial", lambda: _trial(a))


def _trial(a: argparse.Namespace) -> int:
    from calibration import load_model

    if a.plan == "adaptive":
        from .locate import run_locate_cli

        return run_locate_cli(a)

    if not a.port:
        raise ValueError("no port given: pass --port PATH|URL or set SERES_PORT")
    if not 1 <= a.samples <= 28:
        raise ValueError(f"--samples {a.samples} is outside 1..28")
    if a.sigma_deg is not None and not a.sigma_deg > 0:
        raise ValueError(f"--sigma-deg {a.sigma_deg} must be a positive number of degrees")
    methods = expand_methods(a.method)
    from .limits import load_limits

    limits = load_limits(a.limits)  # a bad file is refused before anything moves
    model = load_model(a.model)
    grid = Grid()
    if a.truth is not None:
        if not all(-50.0 <= v <= 50.0 for v in a.truth):
            raise ValueError(f"--truth {a.truth[0]:g},{a.truth[1]:g} is outside the ±50° workspace")
    poses = load_plan(a.plan, grid)
    log = Path(a.log) if a.log else None
    if log is not None and (log.is_dir() or not log.parent.is_dir()):  # refuse before moving, not after
        raise ValueError(f"--log {log}: " + ("is a directory" if log.is_dir() else f"no such directory {log.parent}"))
    appending = log is not None and log.exists() and log.stat().st_size > 0
    if log is not None and appending:
        read_file(log, kind="trials", tolerate_partial=True)  # refuse a wrong file before moving
    with Module(
        a.port,
        baudrate=baud_of(a),
        **link_kwargs(a),
        on_notice=lambda line: print(f"seres-hil trial: {line}", file=sys.stderr),
    ) as mod:
        readings = measure(mod, poses, a.samples)
        ident = mod.identity
    results = apply_methods(readings, model, methods, grid, method_options(a))
    out: dict[str, Any] = {
        "truth_deg": list(a.truth) if a.truth else None,
        "truth_cell": list(grid.deg_to_cell(*a.truth)) if a.truth else None,
        "readings": readings.to_dict(),
        "methods": {n: summarize(n, r, grid, a.truth) for n, r in results.items()},
    }
    out["truth_cell"] = [int(v) for v in out["truth_cell"]] if out["truth_cell"] else None
    for d in out["methods"].values():  # the verdict by the limits in force (--limits, else the defaults)
        if "verdict" in d:
            d["verdict"] = limits.trial_verdict(d["error_cells"])
    if log is not None:  # opened only now: a port that fails leaves no half-made log behind
        rec = {
            "record": "trial",
            "name": a.name,
            "host_time": round(time.time(), 3),
            "port": a.port,
            "model": str(a.model),
            "module_id": ident.module_id if ident else None,
            "plan": [list(p) for p in poses],
            "samples": a.samples,
            **out,
            "details": {n: detail(n, r) for n, r in results.items()},
        }
        writer = RecordWriter(log, append=appending)
        try:
            if not appending:
                writer.write(
                    {
                        "record": "start",
                        "kind": "trials",
                        "schema": 1,
                        "model": str(a.model),
                        "host_time": round(time.time(), 3),
                    }
                )
            writer.write(rec)
        finally:
            writer.close()
        if not a.json:
            print(f"wrote {log}", file=sys.stderr)
    from .records import record_trial

    record_trial(out, limits, log=log, identity=ident, port=a.port, model=a.model)
    if a.json:
        print(json.dumps(out))
    else:
        print(format_trial(out))
    verdicts = [d.get("verdict") for d in out["methods"].values()]
    return 1 if verdicts and all(v == "FAIL" for v in verdicts) else 0


def format_trial(out: dict) -> str:
    lines = []
    if out["truth_deg"]:
        lines.append(
            f"truth: ({out['truth_deg'][0]:+.1f}°, {out['truth_deg'][1]:+.1f}°) = cell {tuple(out['truth_cell'])}"
        )
    for r in out["readings"]:
        lines.append(f"  pose ({r['pose'][0]:+6.1f}°, {r['pose'][1]:+6.1f}°): mean {r['mean']:7.2f} counts")
    lines.append(
        f"{'method':14s} {'status':12s} {'estimate (deg)':>18s} {'peak cell':>10s} {'err deg':>8s} "
        f"{'err cells':>9s} {'verdict':>8s}"
    )
    for n, d in out["methods"].items():
        est = f"({d['estimate_deg'][0]:+.1f}, {d['estimate_deg'][1]:+.1f})" if d["estimate_deg"] else "—"
        pc = f"{tuple(d['peak_cell'])}" if "peak_cell" in d else ""
        ed = f"{d['error_deg']:.1f}" if d["error_deg"] is not None else ""
        ec = f"{d['error_cells']}" if d["error_cells"] is not None else ""
        lines.append(f"{n:14s} {d['status']:12s} {est:>18s} {pc:>10s} {ed:>8s} {ec:>9s} {d.get('verdict', ''):>8s}")
    return "\n".join(lines)


def trials_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="seres-hil trials", description="Work with trials logs.", allow_abbrev=False)
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="table", title="commands")
    t = sub.add_parser(
        "table", allow_abbrev=False, help="print the trials as the paper's Table 1 (EIM) and Table 2 (grid methods)"
    )
    t.add_argument("log", help="trials log (JSON Lines) written by seres-hil trial --log")
    t.add_argument("--json", action="store_true", help="print the tables as JSON")
    a = ap.parse_args(argv)
    try:
        res = read_file(a.log, kind="trials", tolerate_partial=True)
    except DataFileError as e:
        print(f"seres-hil trials: {e}", file=sys.stderr)
        return 2
    trials = []
    for lineno, r in enumerate(res.records, start=1):
        if r["record"] != "trial":
            continue
        if not isinstance(r.get("methods"), dict) or not all(isinstance(v, dict) for v in r["methods"].values()):
            print(
                f"seres-hil trials: {a.log}:{lineno}: trial record field 'methods' is not an object of "
                "per-method results",
                file=sys.stderr,
            )
            return 2
        trials.append((lineno, r))
    try:
        t1, t2 = tables([r for _, r in trials])
    except (KeyError, TypeError, ValueError, IndexError) as e:
        print(
            f"seres-hil trials: {a.log}: a trial record has a malformed field ({type(e).__name__}: {e})",
            file=sys.stderr,
        )
        return 2
    if a.json:
        print(json.dumps({"table1": t1, "table2": t2}))
    else:
        print(format_tables(t1, t2))
    return 0


def tables(trials: list[dict]) -> tuple[list[dict], list[dict]]:
    """Rows of Table 1 (EIM) and Table 2 (grid methods) from trial records."""
    t1, t2 = [], []
    for i, tr in enumerate(trials, start=1):
        name = tr.get("name") or f"#{i}"
        for m, d in tr["methods"].items():
            if m in EIM_METHODS:
                ell = tr.get("details", {}).get(m, {})
                oor = [e[2:] for e, o in zip(ell.get("ellipses", []), ell.get("out_of_range", []), strict=False) if o]
                t1.append(
                    {
                        "trial": name,
                        "method": m,
                        "actual_deg": tr.get("truth_deg"),
                        "actual_cell": tr.get("truth_cell"),
                        "cluster_deg": d["estimate_deg"],
                        "status": d["status"],
                        "oor_axes": oor[0] if oor else None,
                        "error_deg": d["error_deg"],
                    }
                )
            else:
                t2.append(
                    {
                        "trial": name,
                        "method": m,
                        "actual_cell": tr.get("truth_cell"),
                        "peak_cell": d.get("peak_cell"),
                        "error_cells": d["error_cells"],
                    }
                )
    return t1, t2


def format_tables(t1: list[dict], t2: list[dict]) -> str:
    def deg(v):  # rounded first, then + 0.0: no "-0°" for a value that rounds to zero
        return f"({round(v[0]) + 0.0:.0f}°, {round(v[1]) + 0.0:.0f}°)" if v else "—"

    lines = [
        "Table 1. Elliptical Intersection trials.",
        f"{'Trial':12s} {'Method':8s} {'Actual position (θ, φ)':30s} {'Cluster center (θ, φ)':22s} {'Out-of-range offsets':20s}",
    ]
    for r in t1:
        actual = f"{deg(r['actual_deg'])} = cell {tuple(r['actual_cell'])}" if r["actual_cell"] else "—"
        cc = deg(r["cluster_deg"]) if r["status"] == "ok" else "insufficient"
        oor = f"a = {r['oor_axes'][0]:.0f}°, b = {r['oor_axes'][1]:.0f}°" if r["oor_axes"] else "none"
        lines.append(f"{r['trial']:12s} {r['method']:8s} {actual:30s} {cc:22s} {oor:20s}")
    lines += [
        "",
        "Table 2. Bayesian and Elfes trials.",
        f"{'Trial':10s} {'Method':14s} {'Actual cell (θ, φ)':20s} {'Peak cell (θ, φ)':18s}",
    ]
    for r in t2:
        ac = str(tuple(r["actual_cell"])) if r["actual_cell"] else "—"
        lines.append(f"{r['trial']:10s} {r['method']:14s} {ac:20s} {str(tuple(r['peak_cell'])):18s}")
    return "\n".join(lines)
