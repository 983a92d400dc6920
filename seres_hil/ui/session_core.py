"""The core of the dashboard's `Session`: its state, its events, and the worker that runs one job at a time.

`SessionCore` holds everything a `seres_hil.ui.session.Session` knows (the module, the pose, the run state,
the calibration points and model, the live trial and the history; set up in ``__init__``), delivers events
to listeners, runs each job on the worker thread (``submit``: a second request while one runs is refused),
aborts, pauses and resumes, and asks the operator (``operator_prompt``). The jobs themselves are mixins on
top of it, by kind: `connect_jobs.py`, `calibration_jobs.py`, `trial_jobs.py` (moved out of session.py as
they were). The events are listed in `seres_hil.ui.session`'s docstring.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..grid import Grid
from ..link import LinkError, Module
from ..runner import SweepRunner
from .policy import ConnectPolicy, default_data_dir

if TYPE_CHECKING:
    from .trial_jobs import LiveTrial

__all__ = ["Aborted", "Listener", "SessionCore"]

Listener = Callable[[str, dict], None]


class Aborted(Exception):
    """The operator aborted the running job."""


class SessionCore:
    """A `Session`'s state, events, worker and prompts: see the module docstring."""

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

    # -- the module and the pose ------------------------------------------------------------------------------
    def _need_module(self) -> Module:
        if self.module is None:
            raise ValueError("not connected: choose a port in the Connection panel and press Connect")
        return self.module

    def _set_pose(self, yaw: float, pitch: float) -> None:
        self.pose = (float(yaw), float(pitch))
        self.emit("pose", yaw=self.pose[0], pitch=self.pose[1])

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
