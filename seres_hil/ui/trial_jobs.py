"""The dashboard session's trial jobs: run or step a trial of a named plan, localize, log its result.

`TrialJobs` is a mixin of `seres_hil.ui.session.Session` (moved out of session.py as it was); `LiveTrial` is
a trial in progress, `parse_truth` reads the operator's truth entry and `plan_poses` a plan's poses.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..grid import Grid
from .session_core import SessionCore

__all__ = ["PLANS", "WORKSPACE_LIMIT_DEG", "LiveTrial", "TrialJobs", "parse_truth", "plan_poses"]

WORKSPACE_LIMIT_DEG = 50.0
PLANS = {
    "paper": "paper: cells (12,12), (5,12), (14,6), (14,14)",
    "triangle": "EIM triangle only (3 cells)",
    "grid3x3": "3 × 3 cells across the workspace",
}


@dataclass
class LiveTrial:
    """A trial in progress (or just finished): the plan and what has been measured so far."""

    number: int
    poses: list[tuple[float, float]]
    samples: int
    methods: list[str]
    truth: tuple[float, float] | None
    plan: str
    commanded: list[tuple[float, float]] = field(default_factory=list)
    reported: list[tuple[float, float]] = field(default_factory=list)
    readings: list[list[int]] = field(default_factory=list)
    results: dict[str, Any] = field(default_factory=dict)  # method -> EIMResult | GridResult (all methods)
    errors: dict[str, str] = field(default_factory=dict)  # method -> why it failed
    started: float = field(default_factory=time.time)
    abandoned: bool = False  # aborted or failed: the next Start begins a new trial

    @property
    def done(self) -> bool:
        return len(self.readings) >= len(self.poses)


def parse_truth(text: str) -> tuple[tuple[float, float] | None, str | None]:
    """The operator's truth entry ``"YAW, PITCH"`` (degrees) -> (truth or None, error message or None).

    Empty means "not measured". Outside the ±50° workspace, or not two numbers, is refused.
    """
    t = (text or "").strip()
    if not t:
        return None, None
    parts = [s for s in t.replace(";", ",").replace("°", "").split(",")]
    if len(parts) != 2:
        parts = t.replace("°", "").split()
    try:
        if len(parts) != 2:
            raise ValueError
        y, p = float(parts[0]), float(parts[1])
    except ValueError:
        return None, f"Truth {t!r} refused: enter YAW, PITCH in degrees, e.g. 17, -3."
    if not (math.isfinite(y) and math.isfinite(p)):
        return None, f"Truth {t!r} refused: angles must be finite numbers."
    if abs(y) > WORKSPACE_LIMIT_DEG or abs(p) > WORKSPACE_LIMIT_DEG:
        return None, (
            f"Truth ({y:g}°, {p:g}°) refused: outside the ±{WORKSPACE_LIMIT_DEG:g}° workspace. "
            "Measure the beacon direction again."
        )
    return (y, p), None


def plan_poses(name: str, grid: Grid) -> list[tuple[float, float]]:
    """Poses (degrees) of a named trial plan (see ``PLANS``)."""
    from ..trials import paper_plan

    if name == "paper":
        return paper_plan(grid)
    if name == "triangle":
        from ..localize import EIM_TRIANGLE_CELLS

        return [_pair(grid.cell_to_deg(i, j)) for i, j in EIM_TRIANGLE_CELLS]
    if name == "grid3x3":
        cells = [(i, j) for j in (5, 12, 19) for i in (5, 12, 19)]
        return [_pair(grid.cell_to_deg(i, j)) for i, j in cells]
    raise ValueError(f"unknown plan {name!r}; choose one of {', '.join(PLANS)}")


def _pair(v: Any) -> tuple[float, float]:
    """Two numbers as a (yaw, pitch) tuple of floats, degrees."""
    return float(v[0]), float(v[1])


class TrialJobs(SessionCore):
    """Run, step, localize, finish and log a trial: see the module docstring."""

    # -- trials ----------------------------------------------------------------------------------------------------
    def start_trial(
        self, methods: list[str], plan: str, samples: int, truth_text: str, step: bool = False, client: Any = None
    ) -> str | None:
        """Run (``step`` False) or take the next reading of (``step`` True) a trial. Returns a refusal or None."""
        truth, err = parse_truth(truth_text)
        if err:
            return err
        if self.module is None:
            return "Not connected: connect to a module first."
        if self.model is None:
            return "No sensor model: calibrate (or load a model) before a trial."
        if not 1 <= int(samples) <= 28:
            return f"Samples per point {samples} refused: choose 1..28."
        try:
            poses = plan_poses(plan, self.grid)
        except (ValueError, ImportError) as e:
            return str(e)
        prev = self.trial
        if (
            prev is not None
            and not prev.done
            and not prev.abandoned
            and prev.plan == plan
            and prev.samples == int(samples)
        ):
            live = prev  # resume it
            live.methods, live.truth = list(methods), truth
        else:
            self._trial_count += 1
            live = LiveTrial(self._trial_count, poses, int(samples), list(methods), truth, plan)

        def job() -> str:
            cur = live
            with self._lock:
                self.trial = cur
            self.emit("trial", trial=cur)
            if not cur.readings:
                self.operator_prompt(
                    "Place the beacon for this trial, measure its direction (yaw, pitch) and "
                    "enter it as the truth; then press Continue.",
                    {"beacon": "trial"},
                )
            while not cur.done:
                self.check_abort()
                self._trial_step(cur)
                if step:
                    break
            if cur.done:
                self._finish_trial(cur)
                return "trial complete"
            return f"reading {len(cur.readings)}/{len(cur.poses)}"

        return self.submit("trial" if not step else "trial step", job, client)

    def _trial_step(self, tr: LiveTrial) -> None:
        from ..trials import TrialReadings, measure

        mod = self._need_module()
        i = len(tr.readings)
        self._set_progress(i, len(tr.poses), None)
        r = measure(mod, [tr.poses[i]], tr.samples)
        tr.commanded.append(_pair(r.commanded[0]))
        tr.reported.append(_pair(r.reported[0]))
        tr.readings.append(list(r.samples[0]))
        self._set_pose(*tr.reported[-1])
        readings = TrialReadings(np.array(tr.commanded, float), np.array(tr.reported, float), list(tr.readings))
        tr.results, tr.errors = self._localize(readings)
        self.progress = (len(tr.readings), len(tr.poses))
        self.emit("trial", trial=tr)

    def _localize(self, readings: Any) -> tuple[dict[str, Any], dict[str, str]]:
        """Every method on the readings so far (the view shows any of them); failures are reported, not raised."""
        from ..trials import METHOD_NAMES, apply_methods

        results, errors = {}, {}
        for name in METHOD_NAMES:
            try:
                results.update(apply_methods(readings, self.model, [name], self.grid))
            except Exception as e:  # one broken method must not hide the others
                errors[name] = f"{type(e).__name__}: {e}"
        return results, errors

    def _finish_trial(self, tr: LiveTrial) -> None:
        from ..trials import TrialReadings, summarize

        readings = TrialReadings(np.array(tr.commanded, float), np.array(tr.reported, float), list(tr.readings))
        methods = {}
        for name in tr.methods:
            if name in tr.results:
                methods[name] = summarize(name, tr.results[name], self.grid, tr.truth)
            else:
                methods[name] = {
                    "status": "error",
                    "error": tr.errors.get(name, "not run"),
                    "estimate_deg": None,
                    "error_deg": None,
                    "error_cells": None,
                }
        rec = {
            "record": "trial",
            "name": f"#{tr.number}",
            "number": tr.number,
            "host_time": round(time.time(), 3),
            "port": self.port,
            "module_id": (self.identity or {}).get("module_id"),
            "plan_name": tr.plan,
            "plan": [list(p) for p in tr.poses],
            "samples": tr.samples,
            "truth_deg": list(tr.truth) if tr.truth else None,
            "truth_cell": [int(v) for v in self.grid.deg_to_cell(*tr.truth)] if tr.truth else None,
            "readings": readings.to_dict(),
            "methods": methods,
        }
        from ..trials import detail

        details = {n: detail(n, r) for n, r in tr.results.items() if n in tr.methods}
        self.add_trial(rec, [{**rec, "details": details}], "the trial")

    def add_trial(self, rec: dict, log_records: list[dict], what: str) -> None:
        """Put a finished trial's record in the history (the newest ``max_history``), append
        ``log_records`` to the data directory's ``trials.jsonl`` (its start record first when the file is
        new; a write that fails is a warning naming ``what``), and tell the listeners (event ``trials``)."""
        from ..datafile import RecordWriter

        with self._lock:
            self.history.append(rec)
            del self.history[: -self.max_history]
        if self.data_dir is not None:
            log = self.data_dir / "trials.jsonl"
            try:
                new = not log.exists() or log.stat().st_size == 0
                with RecordWriter(log, append=not new) as w:
                    if new:
                        w.write(
                            {
                                "record": "start",
                                "kind": "trials",
                                "schema": 1,
                                "model": self.model_source,
                                "host_time": round(time.time(), 3),
                            }
                        )
                    for r in log_records:
                        w.write(r)
            except (OSError, ValueError) as e:
                self.message(f"could not log {what} to {log}: {e}", "warning")
        self.emit("trials", record=rec)
