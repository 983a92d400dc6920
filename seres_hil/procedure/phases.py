"""The procedure's phases, as data: each is a name, a title and a function of the run's :class:`Context`.

A phase reads what earlier phases left in the run directory (sweep files, ``model.json``), adds its
measurements to the record and names its outputs, so a resumed run starts any phase from the files alone.
Angles in degrees, brightness in ADC counts.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..grid import Grid
from ..limits import FAIL, Limits, Measurement
from ..link import Module
from ..records import file_entry, sha256_file

# --- the verification localizer ---------------------------------------------------------------------------
Localizer = Callable[..., dict]


def paper_plan_locate(
    module: Module, model: Any, *, samples: int = 8, grid: Grid | None = None, **_ignored: Any
) -> dict:
    """The paper's plan (cells (12,12), (5,12), (14,6), (14,14)) localized with bayes-forward, returning what
    ``seres_hil.locate.locate_on_module`` returns: status (localized | not-found), peak_cell, estimate_deg
    (degrees), p_peak, readings_used, credible90 ({"cells": cells in the 90 % credible region})."""
    from ..trials import apply_methods, measure, paper_plan

    grid = grid or Grid()
    readings = measure(module, paper_plan(grid), samples)
    r = apply_methods(readings, model, ["bayes-forward"], grid)["bayes-forward"]
    est = r.estimate_deg
    return {
        "status": "localized" if r.status == "ok" else "not-found",
        "peak_cell": [int(v) for v in r.peak_cell],
        "estimate_deg": None if est is None else [float(est[0]), float(est[1])],
        "p_peak": float(np.max(r.belief)),
        "readings_used": len(readings.samples),
        "credible90": {"cells": int(r.credible_cells)},
    }


def pick_localizer() -> tuple[Localizer, str]:
    """``seres_hil.locate.locate_on_module`` once it exists, else the paper's plan with bayes-forward."""
    try:
        from .. import locate
    except ImportError:
        return paper_plan_locate, "paper plan, bayes-forward"
    fn = getattr(locate, "locate_on_module", None)
    return (fn, "locate (sequential active)") if callable(fn) else (paper_plan_locate, "paper plan, bayes-forward")


# --- run context --------------------------------------------------------------------------------------------
@dataclass
class Options:
    """How the procedure runs: sweeps (degrees, samples per point, ms) and the verification readings."""

    raster: bool = True
    step_deg: float = 1.0
    samples: int = 8
    settle_ms: int = 20
    distance_cm: float = 30.0
    link_pings: int = 50
    trial_samples: int = 8
    port: str = ""
    baud: int | None = None

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Options:
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


class Declined(Exception):
    """The operator declined a prompt (the run pauses, as on Ctrl-C)."""


@dataclass
class Context:
    """What the phases share: the module, the limits, the record (a dict, saved by ``save``) and its files."""

    module: Module
    limits: Limits
    record: dict
    run_dir: Path
    options: Options
    prompt: Callable[[str, dict], None]  # the operator: returns when done, raises Declined or KeyboardInterrupt
    save: Callable[[], None]
    emit: Callable[[str, dict], None] = lambda _e, _d: None
    localize: Localizer = paper_plan_locate
    beacon: tuple[float, float] | None = None  # where the operator placed the beacon in this process
    grid: Grid = field(default_factory=Grid)

    def add(self, m: Measurement) -> Measurement:
        self.record["measurements"].append(m.to_dict())
        self.emit("measurement", m.to_dict())
        return m

    def add_file(self, path: Path, role: str) -> None:
        files = [f for f in self.record["files"] if f["role"] != role]
        self.record["files"] = files + [file_entry(path, role)]

    def place_beacon(self, pos: tuple[float, float], why: str) -> None:
        """Ask the operator to put the beacon at ``pos`` (yaw, pitch degrees) unless it is there already."""
        pos = (float(pos[0]), float(pos[1]))
        if self.beacon == pos:
            return
        self.prompt(
            f"place the beacon at (θ, φ) = ({pos[0]:+.1f}°, {pos[1]:+.1f}°), "
            f"{self.options.distance_cm:g} cm from the detector, {why}",
            {"beacon": pos},
        )
        self.beacon = pos


class PhaseError(RuntimeError):
    """A phase cannot go on (a sweep ended in error, a file is missing); the message says why."""


@dataclass(frozen=True)
class Phase:
    name: str
    title: str
    run: Callable[[Context, dict], None]
    incremental: bool = False  # keeps its earlier measurements on resume (verification trials)


# --- phases ---------------------------------------------------------------------------------------------------
def link_check(ctx: Context, st: dict) -> None:
    """Ping the module; CRC error rate and retries over the check."""
    mod = ctx.module
    before = mod.counters.to_dict()
    rtts = sorted(mod.ping() * 1e3 for _ in range(ctx.options.link_pings))
    mod.status()
    c = {k: v - before[k] for k, v in mod.counters.to_dict().items()}
    ctx.add(
        ctx.limits.measure(
            "link_crc_error_rate", c["crc_errors"] / max(c["frames_rx"] + c["crc_errors"], 1), phase=st["name"]
        )
    )
    ctx.add(ctx.limits.measure("link_retries", c["retries"], phase=st["name"]))
    st["outputs"] = {
        "pings": len(rtts),
        "rtt_median_ms": round(rtts[len(rtts) // 2], 3),
        "rtt_max_ms": round(rtts[-1], 3),
        "counters": c,
    }


def sweep_phase(axis: str) -> Callable[[Context, dict], None]:
    def run(ctx: Context, st: dict) -> None:
        from ..datafile import RecordWriter, read_file
        from ..plans import SweepPlan
        from ..progress import SweepProgress
        from ..runner import RunSetup, SweepRunner, seed_from_port

        o = ctx.options
        ctx.place_beacon((0.0, 0.0), "for the sweeps")
        plan = SweepPlan(axis=axis, step=o.step_deg, samples=o.samples, settle_ms=o.settle_ms)  # type: ignore[arg-type]
        path = ctx.run_dir / f"{axis}.jsonl"
        done: set[int] = set()
        resuming = path.exists() and path.stat().st_size > 0
        if resuming:  # an interrupted sweep continues from its first missing point
            recs = read_file(path, kind="sweep", tolerate_partial=True).records
            done = {r["index"] for r in recs if r["record"] == "point"}
        setup = RunSetup(
            distance_cm=o.distance_cm,
            operator=ctx.record["operator"],
            seed=seed_from_port(o.port),
            notes=f"procedure {ctx.record['id']}",
        )
        # every record is flushed (a killed process loses none); one fsync per sweep, not per point, keeps
        # the procedure fast: only an OS crash mid-sweep could lose points, and resume re-takes them
        try:
            with RecordWriter(path, append=resuming, fsync=False) as w:
                runner = SweepRunner(
                    ctx.module, plan, setup, [w.write, SweepProgress(plan.n_points - len(done))], done_indices=set(done)
                )
                status = runner.run(write_start=not resuming)  # Ctrl-C: stop record "interrupted", then raises
        finally:
            _fsync(path)
        ctx.add_file(path, f"sweep-{axis}")
        if status == "aborted":  # the dashboard's Abort: the run pauses, and resume continues this file
            raise Declined(f"the {axis} sweep was aborted")
        if status != "complete":
            raise PhaseError(f"{path}: {axis} sweep ended {status}" + (f" ({runner.error})" if runner.error else ""))
        st["outputs"] = {"file": str(path), "points": len(runner.done_indices), "resumed_at": len(done) or None}

    return run


def _fsync(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def _sweeps(ctx: Context) -> dict:
    from ..calibrate import read_sweep

    axes = ["yaw", "pitch"] + (["raster"] if ctx.options.raster else [])
    out = {}
    for ax in axes:
        p = ctx.run_dir / f"{ax}.jsonl"
        if not p.exists():
            raise PhaseError(f"{p}: the {ax} sweep file is missing; the sweep phases must run first")
        out[ax] = read_sweep(p)
    return out


def fit(ctx: Context, st: dict) -> None:
    """Fit the sensor model; ``fit_rms_over_sigma`` = worst axis sqrt(χ²/dof)."""
    from calibration import calibrate

    sw = _sweeps(ctx)
    prov = {
        "module_id": ctx.record["module"]["id"],
        "distance_cm": ctx.options.distance_cm,
        "operator": ctx.record["operator"],
        "procedure": ctx.record["id"],
        "tool_version": ctx.record["tool_version"],
        "firmware": ctx.record["module"]["firmware"],
        "sweeps": [s.provenance() for s in sw.values()],
    }
    res = calibrate(
        sw["yaw"].points, sw["pitch"].points, sw["raster"].points if "raster" in sw else None, provenance=prov
    )
    path = ctx.run_dir / "model.json"
    res.model.save(path)
    ctx.record["model"] = {"path": str(path), "sha256": sha256_file(path)}
    ctx.add_file(path, "model")
    ctx.add(fit_rms_over_sigma(res, ctx.limits, st["name"]))
    per_axis = {ax: math.sqrt(af.fit_dict()["chi2_per_dof"]) for ax, af in res.axes.items()}
    st["outputs"] = {
        "model": str(path),
        "axes": {
            ax: {"model": af.chosen, "rms_counts": af.best.rms_counts, "rms_over_sigma": per_axis[ax]}
            for ax, af in res.axes.items()
        },
        "fit_s": round(res.stats["fit_s"], 3),
    }


def _heldout_ratio(yaw: Any, pitch: Any, families: list[str] | None = None) -> float:
    """2-fold cross-validation of the 1D fit: fit on every other point, score on the rest (worse fold).
    ``families``: the curve families to fit (the full fit's choices; default all)."""
    from calibration import PointSet, calibrate, evaluate

    ratios = []
    for fold in (0, 1):
        my = np.arange(len(yaw)) % 2 == fold
        mp = np.arange(len(pitch)) % 2 == fold
        r = calibrate(yaw.subset(my), pitch.subset(mp), families=families)
        ratios.append(evaluate(r.model_1d, PointSet.concat([yaw.subset(~my), pitch.subset(~mp)]))["ratio"])
    return float(max(ratios))


def model_measurements(model: Any, brightest_counts: float, lim: Limits, phase: str) -> list[Measurement]:
    """What a fitted model says of the module: out-of-range widths (deg), noise floor, saturation margin
    (ADC full scale - ``brightest_counts``, the brightest point mean seen) and peak brightness (counts)."""
    wy, wp = model.out_of_range_deg
    return [
        lim.measure("oor_width_yaw_deg", wy, phase=phase),
        lim.measure("oor_width_pitch_deg", wp, phase=phase),
        lim.measure("noise_floor_sigma_counts", model.noise.s0_counts, phase=phase),
        lim.measure("saturation_margin_counts", model.adc_max - brightest_counts, phase=phase),
        lim.measure("peak_brightness_counts", min(model.yaw.peak_signal, model.pitch.peak_signal), phase=phase),
    ]


def fit_rms_over_sigma(result: Any, lim: Limits, phase: str) -> Measurement:
    """``fit_rms_over_sigma`` of a ``calibration.CalibrationResult``: the worst axis's sqrt(χ²/dof)."""
    per_axis = {ax: math.sqrt(af.fit_dict()["chi2_per_dof"]) for ax, af in result.axes.items()}
    worst_ax = max(per_axis, key=per_axis.get)  # type: ignore[arg-type]
    return lim.measure("fit_rms_over_sigma", per_axis[worst_ax], phase=phase, note=f"worst axis {worst_ax}")


def calibration_record_measurements(result: Any, lim: Limits) -> list[Measurement]:
    """The measurements ``seres-hil calibrate`` records: the fit's and the model's (not the held-out ones)."""
    brightest = max(float(np.max(p.mean)) for p in result.points.values())
    return [
        fit_rms_over_sigma(result, lim, "calibrate"),
        *model_measurements(result.model, brightest, lim, "calibrate"),
    ]


def model_checks(ctx: Context, st: dict) -> None:
    """Held-out accuracy, widths, noise floor, saturation margin, peak brightness, oblique leftover."""
    from calibration import load_model, oblique_mask

    sw = _sweeps(ctx)
    mpath = ctx.run_dir / "model.json"
    if not mpath.exists():
        raise PhaseError(f"{mpath}: no model; the fit phase must run first")
    model = load_model(mpath)
    lim, ph = ctx.limits, st["name"]
    chosen = sorted({model.yaw.family, model.pitch.family})  # cross-validate the model the fit chose
    ctx.add(
        lim.measure(
            "heldout_rms_over_sigma",
            _heldout_ratio(sw["yaw"].points, sw["pitch"].points, chosen),
            phase=ph,
            note=f"2-fold, {'/'.join(chosen)}",
        )
    )
    cv = None
    if "raster" in sw:
        cv = ctx.add(
            lim.measure("raster_cv_rms_counts", model.meta.get("stats", {}).get("raster_cv_rms_counts"), phase=ph)
        )
    brightest = max(float(np.max(s.points.mean)) for s in sw.values())
    for m in model_measurements(model, brightest, lim, ph):
        ctx.add(m)
    if "raster" in sw:
        r = sw["raster"].points
        mask = oblique_mask(r.dyaw, r.dpitch)
        left = np.abs(r.mean - model.brightness_1d(r.dyaw, r.dpitch))[mask]
        absorbed = cv is not None and cv.outcome != FAIL
        ctx.add(
            lim.measure(
                "oblique_anomaly_1d_counts",
                float(left.max()) if len(left) else None,
                phase=ph,
                informational=absorbed,
                note="the raster model absorbs it (raster_cv_rms_counts within limits)"
                if absorbed
                else "the raster model does not absorb it",
            )
        )
    else:
        ctx.add(
            lim.measure(
                "oblique_anomaly_1d_counts",
                None,
                phase=ph,
                informational=True,
                note="not measured: no raster swept (--no-raster)",
            )
        )
    st["outputs"] = {"brightest_mean_counts": brightest, "raster": "raster" in sw}


def verify(ctx: Context, st: dict) -> None:
    """K trials, each after the operator placed the beacon at the next limits-file position."""
    from calibration import load_model

    from ..datafile import RecordWriter

    mpath = ctx.run_dir / "model.json"
    if not mpath.exists():
        raise PhaseError(f"{mpath}: no model; the fit phase must run first")
    model = load_model(mpath)
    out = st.setdefault("outputs", {})
    trials: list[dict] = out.setdefault("trials", [])
    log = ctx.run_dir / "trials.jsonl"
    grid = ctx.grid
    positions = ctx.limits.positions
    out["positions"] = [list(p) for p in positions]
    for k in range(len(trials), len(positions)):
        pos = positions[k]
        ctx.place_beacon(pos, f"for verification trial {k + 1} of {len(positions)}")
        t0 = time.perf_counter()
        res = ctx.localize(ctx.module, model, samples=ctx.options.trial_samples, grid=grid)
        tc = [int(v) for v in grid.deg_to_cell(*pos)]
        est, pc = res.get("estimate_deg"), res.get("peak_cell")
        err_deg: float | None = None
        err_cells: int | None = None
        if res.get("status") != "not-found" and est is not None and pc is not None:  # ambiguous: judged by error
            err_deg = math.hypot(est[0] - pos[0], est[1] - pos[1])
            err_cells = int(max(abs(int(pc[0]) - tc[0]), abs(int(pc[1]) - tc[1])))
        trial = {
            "k": k + 1,
            "truth_deg": list(pos),
            "truth_cell": tc,
            **res,
            "error_deg": err_deg,
            "error_cells": err_cells,
            "verdict": ctx.limits.trial_verdict(err_cells, err_deg),
            "seconds": round(time.perf_counter() - t0, 3),
        }
        with RecordWriter(log, append=log.exists()) as w:
            if not log.stat().st_size:
                w.write(
                    {
                        "record": "start",
                        "kind": "trials",
                        "schema": 1,
                        "model": str(mpath),
                        "procedure": ctx.record["id"],
                    }
                )
            w.write({"record": "trial", "name": f"verify-{k + 1}", "host_time": round(time.time(), 3), **trial})
        ctx.add(
            ctx.limits.measure(
                f"verification_error_deg[{k + 1}]", err_deg, limit="verification_error_deg", phase=st["name"]
            )
        )
        ctx.add(
            ctx.limits.measure(
                f"verification_error_cells[{k + 1}]", err_cells, limit="verification_error_cells", phase=st["name"]
            )
        )
        trials.append({k2: v for k2, v in trial.items() if k2 != "steps"})  # the steps stay in trials.jsonl
        ctx.add_file(log, "trials")
        ctx.save()  # a trial done is never run again on resume


def record_phase(ctx: Context, st: dict) -> None:
    """The link over the whole session (this process's part of it), then the record is complete."""
    c = ctx.module.counters.to_dict()
    ctx.add(
        ctx.limits.measure(
            "session_crc_error_rate",
            c["crc_errors"] / max(c["frames_rx"] + c["crc_errors"], 1),
            limit="link_crc_error_rate",
            phase=st["name"],
        )
    )
    ctx.add(ctx.limits.measure("session_retries", c["retries"], limit="link_retries", phase=st["name"]))
    st["outputs"] = {"link": c}


def phases(raster: bool = True) -> list[Phase]:
    """The procedure's phases in order (the raster sweep only with ``raster``)."""
    out = [
        Phase("link", "link check", link_check),
        Phase("sweep_yaw", "yaw sweep", sweep_phase("yaw")),
        Phase("sweep_pitch", "pitch sweep", sweep_phase("pitch")),
    ]
    if raster:
        out.append(Phase("sweep_raster", "raster sweep", sweep_phase("raster")))
    out += [
        Phase("fit", "fit", fit),
        Phase("checks", "model checks", model_checks),
        Phase("verify", "verification trials", verify, incremental=True),
        Phase("record", "record", record_phase),
    ]
    return out


__all__ = ["Context", "Declined", "Options", "Phase", "PhaseError", "paper_plan_locate", "phases", "pick_localizer"]
