"""Calibration at several beacon distances: the I/O around `calibration.model_set`.

* ``seres-hil calibrate`` given sweeps whose start records carry different ``distance_cm`` fits one model
  per distance (each needs a yaw and a pitch sweep; a raster is optional) and writes a
  `SensorModelSet` file (`calibrate_distances`); one distance still gives a plain `SensorModel`.
* The pose uncertainty (``pose_sigma_deg``) is calibrated from the sweeps run with ``--both-directions``
  (`pose_sigma_from_sweeps`, `calibration.model_set.fit_pose_sigma`), for a plain model and a set alike.
* ``seres-hil sweep --distances 20,30,45,60`` (`guided_sweeps`): one sweep file per distance, prompting
  the operator to move the beacon between them; on an in-process ``mock://`` port the mock's own Python
  API (``MockModule.set_distance``, the operator's hand) moves it, never the wire.
* `calibrate_set_on_mock`: the whole bench session on an in-process mock, for ``evaluate`` and the bench.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

import numpy as np

from calibration import CalibrationError, PointSet, calibrate
from calibration.model_set import SensorModelSet, fit_pose_sigma
from calibration.noise import shrunk_sigma
from calibration.points import mean_sigma

from . import __version__
from .datafile import read_records

__all__ = [
    "pose_sigma_from_sweeps",
    "calibrate_distances",
    "calibrate_set_on_mock",
    "guided_sweeps",
    "distances_arg",
    "out_for_distance",
]


def distances_arg(text: str) -> list[float]:
    """``20,30,45,60`` -> [20.0, 30.0, 45.0, 60.0] cm: positive, distinct; ValueError naming the bad item."""
    out: list[float] = []
    for item in text.split(","):
        try:
            v = float(item)
        except ValueError:
            raise ValueError(f"--distances {text!r}: {item!r} is not a number of cm") from None
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"--distances {text!r}: {item!r} must be a positive number of cm")
        if v in out:
            raise ValueError(f"--distances {text!r}: {item!r} is given twice")
        out.append(v)
    return out


def pose_sigma_from_sweeps(sweeps: Sequence[Any], model: Any) -> dict[str, Any] | None:
    """The pose uncertainty from the yaw and pitch sweeps run in both directions (None if there are none):
    each axis fitted with `fit_pose_sigma` against the model's curve, combined as the mean backlash and the
    root-mean-square slop. ``sweeps`` are `seres_hil.calibrate.Sweep` objects."""
    per_axis = []
    for sw in sweeps:
        if sw.axis not in ("yaw", "pitch"):
            continue
        recs = [r for r in read_records(sw.path, kind="sweep", tolerate_partial=True) if r.get("record") == "point"]
        if not recs or not any(r.get("direction", 1) < 0 for r in recs):
            continue
        pts = PointSet.from_samples(
            [r["yaw_offset"] for r in recs],
            [r["pitch_offset"] for r in recs],
            [r["samples"] for r in recs],
            model.adc_max,
        )
        x = pts.dyaw if sw.axis == "yaw" else pts.dpitch
        sig = mean_sigma(shrunk_sigma(pts, model.noise), pts.n)
        got = fit_pose_sigma(x, pts.mean, sig, [r.get("direction", 1) for r in recs], model.axis(sw.axis))
        if got is not None:
            per_axis.append({"axis": sw.axis, "file": str(sw.path), **got})
    if not per_axis:
        return None
    b = float(np.mean([p["backlash_deg"] for p in per_axis]))
    s = float(np.sqrt(np.mean([p["slop_deg"] ** 2 for p in per_axis])))
    return {"backlash_deg": b, "slop_deg": s, "pose_sigma_deg": math.hypot(b / 2, s), "axes": per_axis}


def calibrate_distances(a: argparse.Namespace, sweeps: list[Any], holdouts: list[Any], warnings: list[str]) -> dict:
    """``seres-hil calibrate`` over sweeps at several distances: one model per distance, a set file out.
    Returns the same dict `seres_hil.calibrate._calibrate` does (``_text``, ``_warnings_text``, ``_wrote``)."""
    from .calibrate import InputError, _group
    from .outputs import atomic_path

    by_d: dict[float, list[Any]] = {}
    for s in sweeps:
        d = s.start.get("distance_cm")
        if not isinstance(d, (int, float)) or isinstance(d, bool) or not d > 0:
            raise InputError(f"{s.path}:1: start record has no usable distance_cm ({d!r})")
        by_d.setdefault(float(d), []).append(s)
    if holdouts:
        warnings = warnings + ["--holdout is not scored for a set of distances (ignored)"]
    models, stats, results = [], {}, {}
    for d in sorted(by_d):
        g = _group(by_d[d])
        missing = [ax for ax in ("yaw", "pitch") if not g[ax]]
        if missing:
            have = ", ".join(f"{s.path} ({s.axis})" for s in by_d[d])
            raise InputError(
                f"at {d:g} cm: need a yaw sweep and a pitch sweep; missing {' and '.join(missing)} (got {have})"
            )
        res = _fit_one(d, g, a.family, a.criterion, a.floor_sigma)
        results[d] = res
        models.append(res.model)
        stats[f"{d:g}"] = res.summary_dict()
    first = sweeps[0].start
    prov = {
        "module_id": first.get("module_id"),
        "operator": first.get("operator"),
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "tool_version": __version__,
        "sweeps": [s.provenance() | {"distance_cm": s.start.get("distance_cm")} for s in sweeps],
    }
    pose = _combined_pose(models)
    mset = SensorModelSet(
        sorted(by_d), models, pose["pose_sigma_deg"] if pose else None, {"provenance": prov, "stats": {"pose": pose}}
    )
    with atomic_path(a.output) as tmp:
        mset.save(tmp)
    if a.report:
        from calibration.report_set import make_set_report

        with atomic_path(a.report) as tmp:
            make_set_report(
                mset,
                results,
                tmp,
                title=f"SeReS calibration set: module {prov['module_id']}, "
                f"{', '.join(f'{d:g}' for d in mset.distances_cm)} cm, {prov['date']}",
            )
    doc = mset.to_dict()
    out = {
        "ok": True,
        "output": str(a.output),
        "report": a.report,
        "kind": doc["kind"],
        "distances_cm": doc["distances_cm"],
        "amplitude_fit": doc["amplitude_fit"],
        "pose_sigma_deg": mset.pose_sigma_deg,
        "pose": pose,
        "per_distance": stats,
        "sweeps": prov["sweeps"],
        "warnings": warnings,
    }
    out["_text"] = mset.summary()
    out["_warnings_text"] = warnings
    out["_wrote"] = [(a.output, "calibration set"), *([(a.report, "report")] if a.report else [])]
    return out


def _fit_one(
    d: float, g: dict[str, list[Any]], families: Any = None, criterion: str = "aic", floor_sigma: float = 2.0
) -> Any:
    pts = {ax: PointSet.concat([s.points for s in g[ax]]) for ax in ("yaw", "pitch")}
    raster = PointSet.concat([s.points for s in g["raster"]]) if g["raster"] else None
    try:
        res = calibrate(
            pts["yaw"],
            pts["pitch"],
            raster,
            families=families,
            criterion=criterion,
            floor_sigma_k=floor_sigma,
            provenance={"distance_cm": d},
        )
    except CalibrationError as e:
        raise CalibrationError(f"at {d:g} cm ({', '.join(str(s.path) for v in g.values() for s in v)}): {e}") from None
    pose = pose_sigma_from_sweeps([s for v in g.values() for s in v], res.model)
    if pose is not None:
        res.model.pose_sigma_deg = pose["pose_sigma_deg"]
        res.model.meta.setdefault("stats", {})["pose"] = pose
    return res


def _combined_pose(models: Sequence[Any]) -> dict[str, Any] | None:
    """The pose uncertainty over every distance's estimate (each fitted with its own model): the mean
    backlash and the root-mean-square slop."""
    per = [m.meta.get("stats", {}).get("pose") for m in models]
    per = [p for p in per if p]
    if not per:
        return None
    b = float(np.mean([p["backlash_deg"] for p in per]))
    s = float(np.sqrt(np.mean([p["slop_deg"] ** 2 for p in per])))
    return {"backlash_deg": b, "slop_deg": s, "pose_sigma_deg": math.hypot(b / 2, s), "distances": len(per)}


# -- the guided plan ----------------------------------------------------------------------------------------
def out_for_distance(out: str, distance_cm: float) -> str:
    """The sweep file for one distance: ``{d}`` in the name is replaced, else ``-<d>cm`` goes before the
    suffix (``yaw.jsonl`` -> ``yaw-20cm.jsonl``)."""
    if "{d}" in out:
        return out.replace("{d}", f"{distance_cm:g}")
    p = Path(out)
    return str(p.with_name(f"{p.stem}-{distance_cm:g}cm{p.suffix}"))


def mock_distance_hand(port: str) -> tuple[str, Callable[[float], None] | None, Any]:
    """For a ``mock://`` port: (the URL the host opens, the mock's ``set_distance``, the device started here
    or None). A ``mock://?preset=...`` URL is built once and registered, so every distance is swept on one
    module. Any other port: (port, None, None)."""
    if not port.startswith("mock://"):
        return port, None, None
    from mock_device.registry import get_instance, register_instance

    q = {k: v[-1] for k, v in parse_qs(urlparse(port).query).items()}
    if "instance" in q:
        try:
            return port, get_instance(q["instance"]).set_distance, None
        except KeyError:
            raise ValueError(f"{port}: no in-process mock named {q['instance']!r}") from None
    from mock_device.options import options_from_query

    dev = options_from_query(q).build().start()
    return register_instance(f"sweep-distances-{id(dev)}", dev), dev.set_distance, dev


def guided_sweeps(
    a: argparse.Namespace, run_one: Callable[[argparse.Namespace], int], ask: Callable[[str], str] | None = None
) -> int:
    """``seres-hil sweep --distances D1,D2,...``: the sweep once per distance into its own file.

    Before each distance the operator is asked to move the beacon there (Enter to go on, ``q`` to stop);
    on a mock the mock moves it. Returns the first non-zero exit code, else 0."""
    dists = distances_arg(a.distances)
    if not a.out:
        raise ValueError("--out FILE is required (one file per distance: FILE-<d>cm.jsonl, or {d} in FILE)")
    if a.resume:
        raise ValueError("--distances cannot --resume: resume each distance's file on its own")
    outs = [out_for_distance(a.out, d) for d in dists]
    for o in outs:
        if Path(o).exists() and Path(o).stat().st_size:
            raise ValueError(f"{o}: exists; choose another --out (nothing was swept)")
    port, hand, dev = mock_distance_hand(a.port or "")
    ask = ask or input
    rc = 0
    try:
        for d, o in zip(dists, outs, strict=True):
            if hand is not None:
                hand(d)
                print(f"seres-hil sweep: the mock moved the beacon to {d:g} cm", file=sys.stderr)
            else:
                b = a.beacon
                try:
                    got = ask(
                        f"Move the beacon to {d:g} cm along ({b[0]:g}°, {b[1]:g}°), then press Enter (q to stop): "
                    )
                except EOFError:
                    raise ValueError(
                        f"no operator answer before the {d:g} cm sweep (stdin closed); "
                        f"{', '.join(outs[: dists.index(d)]) or 'no file'} kept"
                    ) from None
                if got.strip().lower() == "q":
                    print("seres-hil sweep: stopped by the operator", file=sys.stderr)
                    return 1
            one = argparse.Namespace(**{**vars(a), "distance": d, "out": o, "port": port, "distances": None})
            rc = run_one(one)
            if rc != 0:
                return rc
    finally:
        if dev is not None:
            from mock_device.registry import unregister_instance

            unregister_instance(port.split("instance=")[-1])
            dev.stop()
    return rc


# -- the bench session on a mock -------------------------------------------------------------------------------
def calibrate_set_on_mock(
    preset: str,
    distances: Sequence[float],
    seed: int,
    raster: bool = False,
    both_directions: bool = True,
    samples: int = 8,
    progress: Callable[[str], None] | None = None,
) -> SensorModelSet:
    """Sweep an in-process mock at every distance (yaw and pitch, both directions; the raster if asked),
    moving its beacon with ``set_distance``, and fit the set, as `calibrate_distances` does from files."""
    from .calibrate import _group, read_sweep
    from .link import Module
    from .plans import Axis, SweepPlan
    from .runner import RunSetup
    from .session import run_sweep

    say = progress or (lambda _t: None)
    url, hand, dev = mock_distance_hand(f"mock://?preset={preset}&seed={seed}&time_scale=0")
    assert hand is not None
    models, all_sweeps = [], []
    try:
        with Module(url) as mod, tempfile.TemporaryDirectory() as tmp:
            for d in distances:
                hand(float(d))
                say(f"calibrating at {d:g} cm")
                setup = RunSetup(distance_cm=float(d))
                files = []
                axes: list[Axis] = ["yaw", "pitch", "raster"] if raster else ["yaw", "pitch"]
                for axis in axes:
                    plan = SweepPlan(
                        axis=axis, samples=samples, settle_ms=0, both_directions=both_directions and axis != "raster"
                    )
                    path = Path(tmp) / f"{axis}-{d:g}.jsonl"
                    status = run_sweep(mod, plan, path, setup)
                    if status != "complete":
                        raise RuntimeError(f"{path}: {axis} sweep at {d:g} cm ended {status}")
                    files.append(read_sweep(path))
                models.append(_fit_one(float(d), _group(files)).model)
                all_sweeps += files
            pose = _combined_pose(models)
    finally:
        from mock_device.registry import unregister_instance

        unregister_instance(url.split("instance=")[-1])
        if dev is not None:
            dev.stop()
    return SensorModelSet(
        list(distances),
        models,
        pose["pose_sigma_deg"] if pose else None,
        {"stats": {"pose": pose}, "provenance": {"mock": preset, "seed": seed}},
    )
