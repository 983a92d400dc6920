"""The dashboard session's calibration jobs: sweeps (yaw, pitch, raster) and the fit; model files.

`CalibrationJobs` is a mixin of `seres_hil.ui.session.Session` (moved out of session.py as it was);
`fit_sweeps` fits a sensor model from the sweeps' point records.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from ..plans import SweepPlan
from ..runner import RunSetup, SweepRunner, seed_from_port
from .policy import Refused, confine, unique_path
from .session_core import SessionCore

__all__ = ["CalibrationJobs", "fit_sweeps"]


def fit_sweeps(points: dict[str, list[dict]], provenance: dict | None = None) -> Any:
    """Fit a ``SensorModel`` from sweep point records per axis (``yaw``, ``pitch``, optional ``raster``).

    Returns ``calibration.CalibrationResult``. Point records are the runner's (``yaw_offset``,
    ``pitch_offset`` degrees, ``samples`` counts), the same the sweep files hold.
    """
    from calibration import PointSet, calibrate

    def ps(recs: list[dict]) -> PointSet:
        return PointSet.from_samples(
            [r["yaw_offset"] for r in recs], [r["pitch_offset"] for r in recs], [r["samples"] for r in recs]
        )

    missing = [a for a in ("yaw", "pitch") if not points.get(a)]
    if missing:
        raise ValueError(f"need a yaw and a pitch sweep to fit; missing {' and '.join(missing)}")
    raster = ps(points["raster"]) if points.get("raster") else None
    return calibrate(ps(points["yaw"]), ps(points["pitch"]), raster, provenance=provenance or {})


class CalibrationJobs(SessionCore):
    """Sweeps, fit, save and load a model: see the module docstring."""

    # -- calibration --------------------------------------------------------------------------------------------
    def calibrate(
        self,
        axes: list[str],
        step_deg: float = 1.0,
        samples: int = 8,
        settle_ms: int = 20,
        fit: bool = True,
        client: Any = None,
    ) -> str | None:
        """Sweep each axis in ``axes`` (``yaw``, ``pitch``, ``raster``) past the beacon at (0°, 0°), then fit.

        The progress (``run_state()["progress"]``) counts the points of the whole job, every sweep in it."""
        if self.module is None:
            return "Not connected: connect to a module first."
        try:
            known: dict[str, Literal["yaw", "pitch", "raster"]] = {"yaw": "yaw", "pitch": "pitch", "raster": "raster"}
            names: list[Literal["yaw", "pitch", "raster"]] = []
            for a in axes:
                if a not in known:
                    raise ValueError(f"unknown sweep axis {a!r} (yaw, pitch, raster)")
                names.append(known[a])
            plans = [
                SweepPlan(
                    axis=a,
                    start=-50.0,
                    stop=50.0,
                    step=step_deg,
                    samples=samples,
                    settle_ms=settle_ms,
                    n_cells=self.grid.n_yaw,
                    cell_deg=self.grid.cell_deg,
                )
                for a in names
            ]
        except ValueError as e:
            return f"Sweep refused: {e}"

        def job() -> str:
            self.operator_prompt(
                "Place the beacon at 0°, 0° (straight ahead of the detector) at 30 cm, then press Continue.",
                {"beacon": (0.0, 0.0), "distance_cm": 30.0},
            )
            status = "complete"
            self._job_points = (0, sum(p.n_points for p in plans))
            speed = max(self._need_module().speed_cdeg_s, 1) / 100.0
            self._job_est = sum(p.estimate_s(speed) for p in plans)
            for plan in plans:
                self.check_abort()
                status = self._run_sweep(plan)
                self._job_points = (self._job_points[0] + plan.n_points, self._job_points[1])
                if status != "complete":
                    return f"sweep {plan.axis} {status}"
            if fit and self.cal_points["yaw"] and self.cal_points["pitch"]:
                self._fit()
            return status

        return self.submit("calibrate " + "+".join(axes), job, client)

    def _run_sweep(self, plan: SweepPlan) -> str:
        mod = self._need_module()
        setup = RunSetup(beacon=(0.0, 0.0), distance_cm=30.0, seed=seed_from_port(self.port or ""))
        self.cal_points[plan.axis] = []
        self.cal_axis = plan.axis
        subscribers: list[Callable[[dict], None]] = [self._on_record]
        writer = None
        if self.data_dir is not None:
            from ..datafile import RecordWriter

            stamp = time.strftime("%Y%m%d-%H%M%S")
            writer = RecordWriter(unique_path(self.data_dir / f"sweep-{plan.axis}-{stamp}.jsonl"))
            subscribers.insert(0, writer.write)
        runner = SweepRunner(mod, plan, setup, subscribers)
        with self._lock:
            self._runner = runner
        t0 = time.monotonic()
        est = plan.estimate_s(max(mod.speed_cdeg_s, 1) / 100.0)
        base, total = self._job_points if self._job_points[1] else (0, plan.n_points)
        if base == 0:
            self._sweep_t0 = t0  # the job's first sweep: the rate (for the ETA) is over the whole job
        self._sweep_base, self._sweep_total = base, total
        self._sweep_est = self._job_est if self._job_points[1] else est
        self._set_progress(base, total, self._sweep_est if base == 0 else self.eta_s)
        try:
            status = runner.run()
        finally:
            if writer is not None:
                writer.close()
            with self._lock:
                self._runner = None
            self.cal_axis = None
        if writer is not None:
            self.message(f"sweep {plan.axis}: {status}; data in {writer.path}")
        return status

    def _on_record(self, rec: dict) -> None:
        kind = rec.get("record")
        if kind == "point":
            axis = self.cal_axis or "yaw"
            self.cal_points[axis].append(rec)
            n = self._sweep_base + len(self.cal_points[axis])  # points of the whole job so far
            el = time.monotonic() - self._sweep_t0
            eta = el / n * (self._sweep_total - n) if n else self._sweep_est
            self.progress, self.eta_s = (n, self._sweep_total), eta
            self.pose = (float(rec["yaw"]), float(rec["pitch"]))
        self.emit("record", record=rec, axis=self.cal_axis)

    def fit(self, client: Any = None) -> str | None:
        if not (self.cal_points["yaw"] and self.cal_points["pitch"]):
            return "Nothing to fit yet: run a yaw and a pitch sweep first."

        def fit_job() -> str:
            self._fit()
            return "fitted"

        return self.submit("fit", fit_job, client)

    def _fit(self) -> None:
        prov = {
            "port": self.port,
            "module_id": (self.identity or {}).get("module_id"),
            "distance_cm": 30.0,
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "source": "seres-hil ui",
        }
        res = fit_sweeps(self.cal_points, prov)
        with self._lock:
            self.calibration = res
            self.model = res.model
            self.model_source = "fitted in this session"
        self.emit("fit", stats=res.summary_dict())
        self.emit("model", source=self.model_source)

    def save_model(self, path: str) -> str:
        """Write the current model (JSON) as ``path`` inside ``files_dir``. Returns a message for the operator.

        Never replaces a file: if the name is taken, the model goes to the first free ``NAME-2.json``,
        ``NAME-3.json``, ... and the message says so. Written to a temporary file in the same directory,
        then linked into place (a link never replaces an existing name, even one created meanwhile).
        """
        if self.model is None:
            return "No model to save: calibrate first."
        try:
            wanted = confine(self.files_dir, path, "model file")
        except Refused as e:
            return f"Could not save: {e}"
        final = unique_path(wanted)
        try:
            final.parent.mkdir(parents=True, exist_ok=True)  # inside files_dir (confine checked it)
            fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
            os.close(fd)
            try:
                self.model.save(tmp)
                for _ in range(100):
                    try:
                        os.link(tmp, final)
                        break
                    except FileExistsError:  # taken since unique_path looked: the next free name
                        final = unique_path(final)
            finally:
                os.unlink(tmp)
        except OSError as e:
            return f"Could not save {final}: {e.strerror or e}"
        if not final.exists():
            return f"Could not save {wanted}: no free name beside it"
        note = f" ({wanted.name} exists and was left as it is)" if final != wanted else ""
        return f"Saved the model to {final}{note}"

    def load_model(self, path: str, confined: bool = True) -> str:
        """Load a calibration file; ``confined`` (the page's request) means a name inside ``files_dir``.

        With ``confined``, an unreadable file is reported without the reason (it may quote the file); the
        reason goes to ``console``. ``confined=False`` is for a path the operator gave on the command line.
        """
        from calibration import load_model

        if confined:
            try:
                p = confine(self.files_dir, path, "model file")
            except Refused as e:
                return f"Could not load: {e}"
        else:
            p = Path(path).expanduser()
        try:
            m = load_model(p)
        except (OSError, ValueError) as e:
            if not confined:
                return f"Could not load {path}: {e}"
            self.console(f"seres-hil ui: load model {p}: {e}")
            return f"Could not load {p}: not a readable calibration file (details in the dashboard's terminal)"
        with self._lock:
            self.model, self.calibration, self.model_source = m, None, str(path)
        self.emit("model", source=self.model_source)
        return f"Loaded the model from {p}"
