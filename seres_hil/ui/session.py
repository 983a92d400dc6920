"""The dashboard's single session-wide run state: one module, one job at a time, behind one lock.

Everything a browser can ask for (connect, sweep, fit, trial, step, abort) goes through a ``Session``. A
request returns at once: the work runs on the session's worker thread, never on viser's callback threads,
and a second request while a job runs is refused with a message naming the running job — so two browsers
cannot start two sweeps on one module; both see the one run.

The session talks to the module only through ``seres_hil.link.Module`` (the wire) and knows nothing of a
mock's truth. Views subscribe with ``on(listener)`` and get ``(event, data)`` calls on the worker thread:

    "run"       the run state changed (``data``: the state dict, see ``run_state``)
    "connected" / "disconnected"
    "pose"      ``{"yaw", "pitch"}`` degrees, the reported pose
    "record"    a sweep record (start / point / stop), the same dicts the file writer gets
    "fit"       a new model was fitted (``{"stats": ...}``)
    "model"     a model was loaded or fitted
    "trial"     the live trial changed (a reading was taken; ``self.trial`` holds the readings and results)
    "trials"    a trial finished and joined ``self.history``
    "prompt"    an operator prompt is waiting (``{"text"}``) / "prompt-done"
    "message"   ``{"level": "info"|"warning"|"error", "text"}``
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..grid import Grid
from ..link import LinkError, Module
from ..plans import SweepPlan
from ..runner import RunSetup, SweepRunner, seed_from_port
from .policy import ConnectPolicy, Refused, confine, default_data_dir, unique_path

Listener = Callable[[str, dict], None]
WORKSPACE_LIMIT_DEG = 50.0
PLANS = {
    "paper": "paper: cells (12,12), (5,12), (14,6), (14,14)",
    "triangle": "EIM triangle only (3 cells)",
    "grid3x3": "3 × 3 cells across the workspace",
}


class Aborted(Exception):
    """The operator aborted the running job."""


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


class Session:
    """One module, one job at a time. Thread-safe; see the module docstring for events."""

    def __init__(
        self,
        grid: Grid | None = None,
        data_dir: str | Path | None = None,
        auto_prompts: bool = False,
        max_history: int = 200,
        baudrate: int = 115200,
        files_dir: str | Path | None = None,
        allow_remote_socket: bool = False,
    ):
        self.grid = grid or Grid()
        self.baudrate = baudrate  # for device paths the page connects to (ptys and URLs ignore it)
        self.data_dir = Path(data_dir) if data_dir else None
        if self.data_dir is not None:
            self.data_dir.mkdir(parents=True, exist_ok=True)  # --data-dir names a directory to log into
        # Every file the page names (Save/Load model, a mock's response_table) lies inside this directory:
        # the data directory, else $SERES_DATA, else ./seres-hil-data (see policy.py).
        self.files_dir = Path(files_dir) if files_dir else (self.data_dir or default_data_dir())
        self.policy = ConnectPolicy(self.files_dir, allow_remote_socket)  # what the page may Connect to
        # Where details that may quote a file's contents go: the dashboard's terminal, never a page.
        self.console: Callable[[str], None] = lambda line: print(line, file=sys.stderr, flush=True)
        self.auto_prompts = auto_prompts  # skip operator prompts (the mock needs nobody to move a beacon)
        # With auto_prompts, called with each prompt's action instead of asking a person, e.g.
        # {"beacon": (0.0, 0.0)} or {"beacon": "trial"}: the demo's / mock panel's stand-in for the operator.
        self.auto_operator: Callable[[dict], None] | None = None
        self.max_history = max_history
        self._lock = threading.RLock()
        self._listeners: list[Listener] = []
        self.module: Module | None = None
        self.port: str | None = None
        self.identity: dict | None = None
        self.pose: tuple[float, float] = (0.0, 0.0)
        # the run state
        self._thread: threading.Thread | None = None
        self.job: str = "idle"
        self.job_client: Any = None
        self.job_started: float = 0.0
        self.progress: tuple[int, int] | None = None
        self.eta_s: float | None = None
        self.last_status: str = ""
        self._abort = threading.Event()
        self._runner: SweepRunner | None = None
        self._paused = False
        # operator prompt
        self.prompt_text: str | None = None
        self._prompt_event = threading.Event()
        self._prompt_ok = False
        # calibration
        self.cal_points: dict[str, list[dict]] = {"yaw": [], "pitch": [], "raster": []}
        self.cal_axis: str | None = None  # axis of the sweep running now
        self._job_points: tuple[int, int] = (0, 0)  # (points of earlier sweeps in this job, the job's points)
        self._job_est = 0.0  # the job's expected duration, s
        self._sweep_t0, self._sweep_base, self._sweep_total, self._sweep_est = 0.0, 0, 0, 0.0
        self.calibration: Any = None  # calibration.CalibrationResult of the last fit
        self.model: Any = None
        self.model_source: str = ""
        # trials
        self.trial: LiveTrial | None = None
        self.history: list[dict] = []
        self._trial_count = 0

    # -- events ---------------------------------------------------------------------------------------------
    def on(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def emit(self, event: str, **data: Any) -> None:
        for fn in list(self._listeners):
            try:
                fn(event, data)
            except Exception:  # a broken view must not kill the worker; say so loudly
                traceback.print_exc()

    def message(self, text: str, level: str = "info") -> None:
        self.emit("message", level=level, text=text)

    # -- run state ------------------------------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive()

    def run_state(self) -> dict:
        with self._lock:
            return {
                "job": self.job if self.busy else "idle",
                "busy": self.busy,
                "client": self.job_client,
                "elapsed_s": time.monotonic() - self.job_started if self.busy else 0.0,
                "progress": self.progress,
                "eta_s": self.eta_s,
                "paused": self._paused,
                "can_pause": self.busy and self._runner is not None,
                "last_status": self.last_status,
                "port": self.port,
                "connected": self.module is not None,
                "prompt": self.prompt_text,
            }

    def _set_progress(self, done: int, total: int, eta_s: float | None) -> None:
        self.progress = (done, total)
        self.eta_s = eta_s
        self.emit("run", **self.run_state())

    def submit(self, name: str, fn: Callable[[], str | None], client: Any = None) -> str | None:
        """Start ``fn`` on the worker thread as job ``name``. Returns None, or why it was refused."""
        with self._lock:
            if self.busy:
                ago = time.monotonic() - self.job_started
                return f"Busy: {self.job} is running (started {ago:.0f} s ago); wait for it or press Abort."
            self._abort.clear()
            self.job, self.job_client, self.job_started = name, client, time.monotonic()
            self.progress, self.eta_s, self._paused = None, None, False
            self._thread = threading.Thread(target=self._run_job, args=(name, fn), name=f"seres-ui-{name}", daemon=True)
            self._thread.start()
        self.emit("run", **self.run_state())
        return None

    def _run_job(self, name: str, fn: Callable[[], str | None]) -> None:
        status = "done"
        try:
            status = fn() or "done"
        except Aborted:
            status = "aborted"
        except (LinkError, ValueError, OSError) as e:
            status = "error"
            self.message(f"{name}: {e}", "error")
        except Exception as e:  # never die silently
            status = "error"
            traceback.print_exc()
            self.message(f"{name}: internal error: {type(e).__name__}: {e}", "error")
        self._job_points = (0, 0)
        if status in ("aborted", "error"):
            if self.trial is not None and not self.trial.done:
                self.trial.abandoned = True
            if self.module is not None:
                self._park()
        with self._lock:
            self.last_status = f"{name}: {status}"
            self._runner = None
            self.prompt_text = None
            self._thread = None
        self.emit("run", **self.run_state())

    def _park(self) -> None:
        try:
            assert self.module is not None
            self.module.abort()
            self._set_pose(0.0, 0.0)
        except LinkError as e:
            self.message(f"could not park the servos: {e}", "error")

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the running job to end; True if idle."""
        t = self._thread
        if t is not None:
            t.join(timeout)
        return not self.busy

    def check_abort(self) -> None:
        if self._abort.is_set():
            raise Aborted()

    def abort(self) -> None:
        """Stop whatever runs and park the servos (now, if nothing runs). Thread-safe, returns at once."""
        self._abort.set()
        with self._lock:
            runner = self._runner
        if runner is not None:
            runner.abort()
        if self.module is not None:
            self.module.request_abort()
        self._prompt_ok = False
        self._prompt_event.set()
        if not self.busy and self.module is not None:

            def park() -> str:
                self._park()
                return "parked"

            self.submit("park", park)

    def pause(self) -> None:
        with self._lock:
            if self._runner is not None:
                self._runner.pause()
                self._paused = True
        self.emit("run", **self.run_state())

    def resume(self) -> None:
        with self._lock:
            if self._runner is not None:
                self._runner.resume()
            self._paused = False
        self.emit("run", **self.run_state())

    # -- operator prompts -------------------------------------------------------------------------------------
    def operator_prompt(self, text: str, action: dict | None = None) -> None:
        """Ask the operator to do something on the bench and wait for Continue (Cancel aborts the job).

        ``action`` says the same for a machine (``{"beacon": (yaw, pitch)}`` or ``{"beacon": "trial"}``); with
        ``auto_prompts`` it goes to ``auto_operator`` (the mock's stand-in for a person) instead.
        """
        if self.auto_prompts:
            if self.auto_operator is not None and action:
                self.auto_operator(action)
            return
        self._prompt_event.clear()
        self._prompt_ok = False
        with self._lock:
            self.prompt_text = text
        self.emit("prompt", text=text)
        self.emit("run", **self.run_state())
        try:
            while not self._prompt_event.wait(0.1):
                self.check_abort()
            self.check_abort()
            if not self._prompt_ok:
                raise Aborted()
            if self.auto_operator is not None and action:  # a mock: it does what the operator confirmed
                self.auto_operator(action)
        finally:
            with self._lock:
                self.prompt_text = None
            self.emit("prompt-done")

    def answer_prompt(self, ok: bool) -> None:
        self._prompt_ok = ok
        self._prompt_event.set()

    # -- connection -------------------------------------------------------------------------------------------
    def connect(self, port: str, client: Any = None) -> str | None:
        """Open ``port`` on the worker thread, if ``self.policy`` allows it. Returns None, or why refused."""
        port = (port or "").strip()
        if not port:
            return "Enter a port: a device path such as /dev/ttyUSB0 or a URL (socket://, mock://...)."
        try:
            target = self.policy.check(port)
        except Refused as e:
            return f"Connect refused: {e}"

        def job() -> str:
            self._close()
            mod = Module(target, baudrate=self.baudrate, reconnect_s=0.0)
            try:
                mod.open()
            except (LinkError, ValueError, OSError) as e:
                if "response_table=" not in target:
                    raise
                self.console(f"seres-hil ui: connect {target}: {e}")  # may quote the table: terminal only
                raise LinkError(
                    f"cannot open {port}: its response_table is missing or not a valid response "
                    "table (details in the dashboard's terminal)"
                ) from None
            with self._lock:
                self.module, self.port = mod, port
                self.identity = mod.identity.to_dict() if mod.identity else None
            self._set_pose(*self._status_pose())
            self.emit("connected", identity=self.identity, port=port)
            return "connected"

        return self.submit("connect", job, client)

    def _status_pose(self) -> tuple[float, float]:
        try:
            assert self.module is not None
            st = self.module.status()
            return float(st["yaw"]), float(st["pitch"])
        except (LinkError, KeyError):
            return self.pose

    def disconnect(self, client: Any = None) -> str | None:
        def job() -> str:
            self._close()
            return "disconnected"

        return self.submit("disconnect", job, client)

    def _close(self) -> None:
        with self._lock:
            mod, self.module, self.port, self.identity = self.module, None, None, None
        if mod is not None:
            try:
                mod.close()
            finally:
                self.emit("disconnected")

    def close(self) -> None:
        """Abort, wait, close the port (for shutdown)."""
        if self.busy:
            self.abort()
            self.wait(5.0)
        self._close()

    def _need_module(self) -> Module:
        if self.module is None:
            raise ValueError("not connected: choose a port in the Connection panel and press Connect")
        return self.module

    def _set_pose(self, yaw: float, pitch: float) -> None:
        self.pose = (float(yaw), float(pitch))
        self.emit("pose", yaw=self.pose[0], pitch=self.pose[1])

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
        with self._lock:
            self.history.append(rec)
            del self.history[: -self.max_history]
        if self.data_dir is not None:
            self._log_trial(rec, tr)
        self.emit("trials", record=rec)

    def _log_trial(self, rec: dict, tr: LiveTrial) -> None:
        from ..datafile import RecordWriter
        from ..trials import detail

        assert self.data_dir is not None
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
                details = {n: detail(n, r) for n, r in tr.results.items() if n in tr.methods}
                w.write({**rec, "details": details})
        except (OSError, ValueError) as e:
            self.message(f"could not log the trial to {log}: {e}", "warning")

    # -- headless helpers (the demo) --------------------------------------------------------------------------------
    def run_sync(self, start: Callable[[], str | None], timeout: float = 120.0) -> str:
        """Start a job and wait for it; raises RuntimeError if refused or still running after ``timeout``."""
        refused = start()
        if refused:
            raise RuntimeError(refused)
        if not self.wait(timeout):
            self.abort()
            raise RuntimeError(f"{self.job} still running after {timeout:.0f} s; aborted")
        return self.last_status
