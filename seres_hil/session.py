"""A bench session in code: sweep a module and fit its sensor model, the same path the CLI takes.

``calibrate_on_module`` runs the yaw and pitch sweeps (and optionally the 24 × 24 raster) through the
``SweepRunner`` into JSON Lines files, reads them back with ``seres_hil.calibrate.read_sweep`` and fits them
with ``calibration.calibrate``. The demo, the dashboard and ``seres-hil evaluate`` use it, so a model made
there is made exactly as one made by hand with ``seres-hil sweep`` + ``seres-hil calibrate``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from calibration import CalibrationResult, calibrate

from .calibrate import read_sweep
from .datafile import RecordWriter
from .link import Module
from .plans import Axis, SweepPlan
from .runner import RunSetup, SweepRunner

Subscriber = Callable[[dict], None]


@dataclass
class SessionCalibration:
    result: CalibrationResult
    files: dict[str, Path]  # axis -> sweep file


def run_sweep(
    module: Module, plan: SweepPlan, out: Path, setup: RunSetup, subscribers: list[Subscriber] | None = None
) -> str:
    """Run one plan into a new file; returns the runner's exit status."""
    with RecordWriter(out) as w:
        runner = SweepRunner(module, plan, setup, [w.write, *(subscribers or [])])
        return runner.run()


def calibrate_on_module(
    module: Module,
    out_dir: Path,
    setup: RunSetup | None = None,
    raster: bool = False,
    samples: int = 8,
    step_deg: float = 1.0,
    settle_ms: int = 0,
    subscribers: list[Subscriber] | None = None,
) -> SessionCalibration:
    """Sweep yaw and pitch (and the raster if asked) and fit a sensor model. Files go to ``out_dir``."""
    setup = setup or RunSetup()
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    axes: list[Axis] = ["yaw", "pitch", "raster"] if raster else ["yaw", "pitch"]
    for axis in axes:
        plan = SweepPlan(axis=axis, step=step_deg, reference=setup.beacon, samples=samples, settle_ms=settle_ms)
        path = out_dir / f"{axis}.jsonl"
        if path.exists():
            path.unlink()
        status = run_sweep(module, plan, path, setup, subscribers)
        if status != "complete":
            raise RuntimeError(f"{path}: {axis} sweep ended {status}")
        files[axis] = path
    sweeps = {ax: read_sweep(p) for ax, p in files.items()}
    prov = {
        "module_id": module.identity.module_id if module.identity else None,
        "distance_cm": setup.distance_cm,
        "sweeps": [s.provenance() for s in sweeps.values()],
    }
    res = calibrate(
        sweeps["yaw"].points, sweeps["pitch"].points, sweeps["raster"].points if raster else None, provenance=prov
    )
    return SessionCalibration(res, files)


__all__ = ["SessionCalibration", "calibrate_on_module", "run_sweep"]
