"""``seres-hil locate``: find the beacon with readings chosen one at a time by expected information gain.

The loop (`locate_on_module`): start from a uniform belief (with "no beacon in view" as a hypothesis of
its own), choose the candidate pose whose next reading is expected to tell the most about the beacon's
cell (`seres_hil.localize.active`), move there, read K samples, update the belief, and stop when the 90 %
credible region is one part of at most D² (``--stop-deg D``), when "no beacon" is near certain, or after
``--max-readings``. Every step is a record (pose, counts, expected gain, posterior summary) for ``--log``;
the result is one JSON object (``--json``):

    status          localized | ambiguous | not-found
    peak_cell       [i_yaw, i_pitch] on the paper's 24 x 24 grid (null when not-found)
    estimate_deg    [yaw, pitch] degrees, posterior mean of the main mode on the 1.4° belief (null when not-found)
    p_peak          posterior probability of the peak cell
    p_none          posterior probability that no beacon is in view
    readings_used   readings taken
    credible90      {area_deg2, polygon: [[yaw, pitch], ...], parts, cells}
    range_cm, range_interval_cm, range_posterior
                    with a model set (several calibration distances): the beacon's range, median and
                    90 % interval (cm), and the range posterior [[cm, P], ...] (`seres_hil.localize.ranged`)

``seres-hil trial --plan adaptive`` runs the same loop and logs it as a trial (method ``adaptive``), so
``trials table`` keeps working.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .argtypes import add_baud, baud_of, pose
from .datafile import RecordWriter, read_file
from .errors import guarded
from .grid import Grid
from .link import Module
from .link_options import add_link_options, link_kwargs

__all__ = ["locate_on_module", "locate_main", "adaptive_policy", "score_against_truth"]

_POLICIES: dict[tuple[int, int, tuple[float, ...]], Any] = {}


def adaptive_policy(
    model: Any,
    samples: int,
    yaw_limits: tuple[float, float] = (-50.0, 50.0),
    pitch_limits: tuple[float, float] = (-50.0, 50.0),
) -> Any:
    """The `ActivePolicy` for a model, sample count and servo limits (built once per process: ~1 s)."""
    from .localize.active import ActivePolicy, candidate_poses

    lim = (max(yaw_limits[0], -50.0), min(yaw_limits[1], 50.0), max(pitch_limits[0], -50.0), min(pitch_limits[1], 50.0))
    key = (getattr(model, "fingerprint", None) or id(model), int(samples), lim)  # a set: by content (~10 s to build)
    if key not in _POLICIES:
        _POLICIES.clear()
        if hasattr(model, "shapes"):  # a SensorModelSet: direction x range (localize/ranged.py)
            from .localize.ranged import RangedPolicy

            _POLICIES[key] = RangedPolicy(model, int(samples), candidate_poses(lim[:2], lim[2:]))
        else:
            _POLICIES[key] = ActivePolicy(model, int(samples), candidate_poses(lim[:2], lim[2:]))
    return _POLICIES[key]


def module_reader(
    module: Module,
    samples: int,
    taken: list[list[int]],
    before: Callable[[], None] | None = None,
    on_pose: Callable[[float, float], None] | None = None,
) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The `run_adaptive` read callback for one module: move to the pose (degrees), read ``samples`` ADC
    samples, append them to ``taken``, and return the pose the reading is proven to come from (re-established
    after a module reset) and the mean (counts). ``before`` runs first (an abort check, progress); ``on_pose``
    gets the pose the module reported after the move."""

    def read(_idx: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if before is not None:
            before()
        got = module.move(float(poses[0, 0]), float(poses[0, 1]))
        if on_pose is not None:
            on_pose(got.yaw, got.pitch)
        r = module.read(samples)
        assert r.samples is not None
        taken.append(list(r.samples))
        at = (got.yaw, got.pitch) if r.yaw is None or r.pitch is None else (r.yaw, r.pitch)
        return np.array([at]), np.array([float(np.mean(r.samples))])

    return read


def locate_on_module(
    module: Module,
    model: Any,
    *,
    samples: int = 8,
    max_readings: int = 12,
    stop_deg: float = 4.2,
    grid: Grid | None = None,
    on_step: Callable[[dict], None] | None = None,
    max_beacons: int = 1,
) -> dict:
    """Run the sequential localization on a module. Returns the result dict (see the module docstring)
    with ``steps``: the per-step records (commanded and reported pose, samples, counts, expected gain,
    posterior summary)."""
    from .localize.adaptive import run_adaptive

    ident = module.identity
    ylim = ident.yaw_limits if ident else (-50.0, 50.0)
    plim = ident.pitch_limits if ident else (-50.0, 50.0)
    policy = adaptive_policy(model, samples, ylim, plim)
    taken: list[list[int]] = []
    steps: list[dict] = []

    read = module_reader(module, samples, taken)

    def step(_t: int, rec: dict) -> None:
        rec = {"record": "step", **rec, "samples": taken[-1]}
        steps.append(rec)
        if on_step is not None:
            on_step(rec)

    if max_beacons > 1:  # one beacon or two, by evidence (seres_hil.localize.multi); result["beacons"]
        from .localize.multi import combined_result, run_multi

        mrun = run_multi(
            policy,
            lambda pose: tuple(x[0] for x in read(np.zeros(1, int), pose[None, :])),
            max_readings=max_readings,
            stop_deg=stop_deg,
            on_step=lambda rec: step(0, rec),
        )
        return {**combined_result(mrun.result), "steps": steps}
    run = run_adaptive(policy, read, 1, max_readings=max_readings, stop_deg=stop_deg, on_step=step)
    out = dict(run.results[0])
    out["steps"] = steps
    return out


def score_against_truth(
    result: dict, truth: tuple[float, float] | None, grid: Grid | None = None, limits: Any = None
) -> dict:
    """error_deg, error_cells (Chebyshev, peak cell) and verdict against an operator-measured truth, by
    ``limits`` (`seres_hil.limits`; default the shipped ones: PASS <= 1 cell, MARGINAL <= 2); a
    not-found result FAILs."""
    from .limits import load_limits

    limits = limits or load_limits(None)
    grid = grid or Grid()
    if truth is None:
        return {}
    tc = grid.deg_to_cell(*truth)
    if result.get("peak_cell") is None:
        return {"error_deg": None, "error_cells": None, "verdict": limits.trial_verdict(None)}
    e = result["estimate_deg"]
    ec = max(abs(result["peak_cell"][0] - tc[0]), abs(result["peak_cell"][1] - tc[1]))
    return {
        "error_deg": round(math.hypot(e[0] - truth[0], e[1] - truth[1]), 3),
        "error_cells": int(ec),
        "verdict": limits.trial_verdict(int(ec)),
    }


# --- CLI ------------------------------------------------------------------------------------------------
def locate_parser(prog: str = "seres-hil locate") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog,
        allow_abbrev=False,
        description="Localize the beacon with readings chosen one at a time by expected information gain. "
        "Prints the result (status, peak cell, estimate in degrees, 90 % credible region); --log keeps "
        "every step.",
        epilog="Example: seres-hil locate --model model.json --port 'mock://?preset=bench&source=-40,35&"
        "time_scale=0' --json. Exit codes: 0 done, 1 --truth given and the verdict is FAIL, 2 usage, port, "
        "file or device error.",
    )
    ap.add_argument(
        "--model",
        help="calibration file (seres-hil calibrate -o ...); optional with --onboard, where it checks the module's answer",
    )
    ap.add_argument(
        "--onboard",
        action="store_true",
        help="the module localizes by itself with its uploaded model (LOCATE, SPEC §9.2; seres_hil/onboard.py)",
    )
    ap.add_argument(
        "--port", default=os.environ.get("SERES_PORT"), help="device path or pyserial URL (default: $SERES_PORT)"
    )
    add_baud(ap)
    add_link_options(ap)
    ap.add_argument(
        "--max-readings", type=int, default=None, help="most readings (default 12; 16 with --max-beacons 2)"
    )
    ap.add_argument(
        "--max-beacons",
        type=int,
        default=1,
        choices=(1, 2),
        help="2: decide between one and two beacons by evidence; --json then lists each in 'beacons'",
    )
    ap.add_argument(
        "--stop-deg",
        type=float,
        default=4.2,
        help="stop when the 90%% credible region is one part of at most D² deg² (default 4.2: one cell)",
    )
    ap.add_argument("--samples", type=int, default=8, help="ADC samples per reading, 1..28 (default 8)")
    ap.add_argument("--truth", type=pose, help="beacon direction YAW,PITCH as measured on the bench, for a verdict")
    ap.add_argument(
        "--limits",
        metavar="FILE",
        help="TOML limits for the verdict: verification_error_cells "
        "(default PASS <= 1 cell, MARGINAL <= 2; see seres-hil procedure limits)",
    )
    ap.add_argument("--name", default="", help="trial name for the log and tables")
    ap.add_argument("--log", help="append the steps and the result to this JSON Lines trials log")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def locate_main(argv: list[str]) -> int:
    a = locate_parser().parse_args(argv)
    return guarded("seres-hil locate", lambda: run_locate_cli(a))


def run_locate_cli(a: argparse.Namespace) -> int:
    """``locate`` (and ``trial --plan adaptive``) once the arguments are parsed."""
    from calibration import load_model

    if getattr(a, "onboard", False):
        from .onboard import run_onboard_cli

        return run_onboard_cli(a)
    if not a.model:
        raise ValueError("--model is required (except with --onboard)")
    if not a.port:
        raise ValueError("no port given: pass --port PATH|URL or set SERES_PORT")
    if not 1 <= a.samples <= 28:
        raise ValueError(f"--samples {a.samples} is outside 1..28")
    if a.max_readings is None:
        a.max_readings = 16 if getattr(a, "max_beacons", 1) == 2 else 12
    if not 1 <= a.max_readings <= 100:
        raise ValueError(f"--max-readings {a.max_readings} is outside 1..100")
    if not (a.stop_deg > 0 and math.isfinite(a.stop_deg)):
        raise ValueError(f"--stop-deg {a.stop_deg} must be a positive number of degrees")
    if a.truth is not None and not all(-50.0 <= v <= 50.0 for v in a.truth):
        raise ValueError(f"--truth {a.truth[0]:g},{a.truth[1]:g} is outside the ±50° workspace")
    from .limits import load_limits

    limits = load_limits(getattr(a, "limits", None))  # a bad file is refused before anything moves
    model = load_model(a.model)
    if getattr(model, "raster", None) is None:
        print(
            f"seres-hil locate: warning: {a.model} has no raster: the model is checked only along the yaw "
            "and pitch axes, so at oblique angles it may be confidently wrong (sweep --axis raster, then "
            "calibrate with it)",
            file=sys.stderr,
        )
    log = Path(a.log) if a.log else None
    if log is not None and (log.is_dir() or not log.parent.is_dir()):
        raise ValueError(f"--log {log}: " + ("is a directory" if log.is_dir() else f"no such directory {log.parent}"))
    appending = log is not None and log.exists() and log.stat().st_size > 0
    if log is not None and appending:
        read_file(log, kind="trials", tolerate_partial=True)  # refuse a wrong file before moving
    writer = None
    t0 = time.time()
    with Module(a.port, baudrate=baud_of(a), **link_kwargs(a)) as mod:
        if log is not None:
            writer = RecordWriter(log, append=appending)
            if not appending:
                writer.write(
                    {"record": "start", "kind": "trials", "schema": 1, "model": str(a.model), "host_time": round(t0, 3)}
                )
        say = (lambda text: print(text, file=sys.stderr, flush=True)) if not a.json else (lambda _t: None)

        def on_step(rec: dict) -> None:
            if writer is not None:
                writer.write({**rec, "name": a.name})
            post = rec["posterior"]
            say(
                f"reading {rec['reading']}: pose ({rec['pose'][0]:+6.1f}°, {rec['pose'][1]:+6.1f}°) "
                f"mean {rec['counts']:7.2f} counts, expected gain {rec['expected_gain_nats']:.2f} nats -> "
                f"{post['status']}, 90% region {post['credible90']['area_deg2']:.0f} deg², P(none) {post['p_none']:.3f}"
            )

        try:
            res = locate_on_module(
                mod,
                model,
                samples=a.samples,
                max_readings=a.max_readings,
                stop_deg=a.stop_deg,
                on_step=on_step,
                max_beacons=getattr(a, "max_beacons", 1),
            )
            ident = mod.identity
        except BaseException:
            if writer is not None:
                writer.close()
            raise
    steps = res.pop("steps")
    res.update(score_against_truth(res, a.truth, limits=limits))
    res["truth_deg"] = list(a.truth) if a.truth else None
    if writer is not None:
        rec = {
            "record": "trial",
            "name": a.name,
            "host_time": round(time.time(), 3),
            "port": a.port,
            "model": str(a.model),
            "module_id": ident.module_id if ident else None,
            "plan": "adaptive",
            "samples": a.samples,
            "truth_deg": res["truth_deg"],
            "truth_cell": list(Grid().deg_to_cell(*a.truth)) if a.truth else None,
            "readings": [
                {"cmd": s["cmd"], "pose": s["pose"], "samples": s["samples"], "mean": s["counts"]} for s in steps
            ],
            "methods": {
                "adaptive": {
                    k: res.get(k)
                    for k in (
                        "status",
                        "estimate_deg",
                        "peak_cell",
                        "p_peak",
                        "credible90",
                        "readings_used",
                        "error_deg",
                        "error_cells",
                        "verdict",
                        *(("range_cm", "range_interval_cm") if "range_cm" in res else ()),
                    )
                }
            },
        }
        writer.write(rec)
        writer.close()
        if not a.json:
            print(f"wrote {log}", file=sys.stderr)
    from .records import record_trial

    record_trial(
        {"truth_deg": res["truth_deg"], "methods": {"adaptive": res}},
        limits,
        log=log,
        identity=ident,
        port=a.port,
        model=a.model,
    )
    if a.json:
        print(json.dumps(res))
    else:
        print(format_result(res))
    return 1 if res.get("verdict") == "FAIL" else 0


def format_result(res: dict) -> str:
    """The result in a few readable lines."""
    c = res["credible90"]
    if res["status"] == "not-found":
        head = f"not-found: no beacon in view (P = {res['p_none']:.3f}) after {res['readings_used']} readings"
    else:
        e = res["estimate_deg"]
        head = (
            f"{res['status']}: beacon at ({e[0]:+.1f}°, {e[1]:+.1f}°), peak cell {tuple(res['peak_cell'])} "
            f"(P = {res['p_peak']:.2f}), 90% region {c['area_deg2']:.1f} deg² in {c['parts']} part(s), "
            f"{res['readings_used']} readings"
        )
    if res.get("range_cm") is not None and res["status"] != "not-found":
        lo, hi = res["range_interval_cm"]
        head += f"\nrange {res['range_cm']:.1f} cm (90% interval {lo:.1f}..{hi:.1f} cm)"
    for i, b in enumerate(res.get("beacons") or [], 1):  # --max-beacons 2
        e = b["estimate_deg"]
        head += (
            f"\nbeacon {i} of {res['beacon_count']} (P = {res['beacon_count_posterior'][res['beacon_count']]:.2f}): "
            f"({e[0]:+.1f}°, {e[1]:+.1f}°), peak cell {tuple(b['peak_cell'])}, 90% region {b['credible90']['area_deg2']:.1f} deg²"
        )
    if res.get("verdict"):
        t = res["truth_deg"]
        err = "" if res.get("error_deg") is None else f": {res['error_deg']:.1f}°, {res['error_cells']} cell(s) off"
        head += f"\ntruth ({t[0]:g}, {t[1]:g}){err} -> {res['verdict']}"
    return head
