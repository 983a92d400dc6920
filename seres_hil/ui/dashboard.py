"""The browser dashboard (viser): workspace view, connection, calibration and trial panels.

``Dashboard(server, session)`` builds one GUI shared by every browser (viser's ``server.gui`` and
``server.scene`` are broadcast), so two browsers see one run. Callbacks only hand requests to the
``Session`` (which runs them on its worker thread) and return; views are refreshed by the session's events
and by a refresh thread that caps how often plots, progress and counters are pushed.

Nothing here reads a mock's truth: that is ``seres_hil.ui.mockpanel``'s job, and only when the demo or
``seres-hil ui`` created the mock itself.

`Dashboard` is assembled from one mixin per part (see `seres_hil.ui.dashboard_state`): the workspace
(`workspace_scene.py`, `heat_map.py`) and the Connection, Calibration and Trial tabs (`connection_panel.py`,
`calibration_panel.py`, `trial_panel.py`); the other tabs are panel objects (`locate_panel.py`,
`track_panel.py`, `view_panel.py`, `procedure_panel.py`). This module keeps the page's layout, the session's
events, the refresh and the status line; the parts' constants are importable from here as before.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import viser

from . import geometry as geo
from .calibration_panel import DEFAULT_STEP_DEG, PLOT_MAX_POINTS, CalibrationTab
from .connection_panel import MOCK_URL_HINT, ConnectionTab
from .heat_map import EMPTY_TILE, FLAT_PX, HEAT_SUB, MAX_3D_MAPS_PER_S, RASTER_MAP
from .locate_panel import LocatePanel
from .session import Session
from .trial_panel import TrialTab
from .workspace_scene import CAMERA_LOOK_AT, CAMERA_POSITION, LINE_TH, METHOD_COLORS, WorkspaceScene, tick_degrees

__all__ = [
    "CAMERA_LOOK_AT",
    "CAMERA_POSITION",
    "COUNTERS_PERIOD_S",
    "DEFAULT_STEP_DEG",
    "EMPTY_TILE",
    "FLAT_PX",
    "GRID_METHODS",
    "HEAT_SUB",
    "LINE_TH",
    "MAX_3D_MAPS_PER_S",
    "METHOD_COLORS",
    "MOCK_URL_HINT",
    "PLOT_MAX_POINTS",
    "PLOT_PERIOD_S",
    "RASTER_MAP",
    "STATUS_PERIOD_S",
    "Dashboard",
    "last_job_text",
    "status_text",
    "tick_degrees",
]

GRID_METHODS = ("bayes-ring", "bayes-forward", "elfes")
PLOT_PERIOD_S = 0.2  # at most 5 plot pushes per second
STATUS_PERIOD_S = 0.1
COUNTERS_PERIOD_S = 0.5


def last_job_text(last_status: str) -> str:
    """``Session.last_status`` (``"JOB: OUTCOME"``) as a phrase: ``"trial: trial complete"`` -> ``"trial
    complete"``, ``"connect: connected"`` -> ``"connected"``, ``"calibrate yaw: complete"`` -> ``"calibrate
    yaw, complete"``."""
    job, sep, outcome = last_status.partition(": ")
    if not sep:
        return last_status
    if outcome.split(" ", 1)[0][:5] == job.split(" ", 1)[0][:5]:  # the outcome names the job already
        return outcome
    return f"{job}, {outcome}"


def status_text(st: dict) -> str:
    """The status line (markdown) of a ``Session.run_state()``."""
    conn = f"connected to `{st['port']}`" if st["connected"] else "not connected"
    if st["busy"]:
        prog = ""
        if st["progress"]:
            d, n = st["progress"]
            prog = f" — {d}/{n}"
            if st["eta_s"] is not None and d < n:
                prog += f", about {st['eta_s']:.0f} s left"
        paused = " (paused)" if st["paused"] else ""
        prompt = " — **waiting for the operator**" if st["prompt"] else ""
        return f"**Running: {st['job']}**{paused}{prog} · {st['elapsed_s']:.0f} s{prompt} · {conn}"
    last = f" · last job: {last_job_text(st['last_status'])}" if st["last_status"] else ""
    return f"**Idle** · {conn}{last}"


class Dashboard(ConnectionTab, CalibrationTab, TrialTab, WorkspaceScene):
    """The viser page of one ``Session``. See the module docstring."""

    def __init__(
        self,
        server: viser.ViserServer,
        session: Session,
        *,
        port_hint: str | None = None,
        model_path: str = "model.json",
        title: str = "seres-hil",
    ):
        self.server = server
        self.session = session
        self.grid = session.grid
        self.view: geo.View = "sphere"
        self.map_method: str = "bayes-ring"
        self.map_scale: str = "log"
        self.extent_deg = self.grid.extent_deg  # outer cell edges: -52.5..48.3 deg on the paper's grid
        self._lock = threading.RLock()
        self._dirty: set[str] = set()
        self._belief_seq = 0
        self._last_3d = 0.0  # monotonic time of the last 3D heat-map push
        self._pending_3d: threading.Timer | None = None
        self._belief_label = "no map yet"
        self._last_plot = 0.0
        self._last_counters = 0.0
        self._stop = threading.Event()
        self._prompt_modal: Any = None
        self.extra_status = ""  # e.g. the mock panel's note
        self.truth_marker: tuple[float, float] | None = None  # the mock panel's truth (labelled as such)
        self.redraw_hooks: list[Callable[[], None]] = []  # panels' layers, redrawn on a projection switch
        self._setup_gui(port_hint, model_path, title)
        self._setup_scene()
        session.on(self._on_event)
        self._refresh_thread = threading.Thread(target=self._refresh_loop, name="seres-ui-refresh", daemon=True)
        self._refresh_thread.start()

    # ==================================================================================== GUI
    def _setup_gui(self, port_hint: str | None, model_path: str, title: str) -> None:
        gui = self.server.gui
        gui.configure_theme(dark_mode=False, show_logo=False, show_share_button=False)
        # docked: the panel takes its own column beside the canvas, so no part of the workspace hides behind it
        gui.main_panel.dock_right()
        gui.main_panel.set_width(400)
        self.status_md = gui.add_markdown("**Idle.** Connect to a module to begin.")
        g = self.grid
        self.flat_map = gui.add_image(
            self._flat_image(np.tile(np.array(EMPTY_TILE, np.uint8), (g.n_cells, 1))), label="flat map", format="png"
        )
        self.belief_seq_html = gui.add_html(self._seq_html(0, "none yet"))
        tabs = gui.add_tab_group()
        with tabs.add_tab("Connection", viser.Icon.PLUG):
            self._gui_connection(port_hint)
        with tabs.add_tab("Calibration", viser.Icon.CHART_LINE):
            self._gui_calibration(model_path)
        with tabs.add_tab("Trial", viser.Icon.TARGET):
            self._gui_trial()
        with tabs.add_tab("Locate", viser.Icon.CURRENT_LOCATION):
            self.locate = LocatePanel(self)
        from .track_panel import TrackPanel

        with tabs.add_tab("Track", viser.Icon.RADAR):
            self.track = TrackPanel(self)
        from .view_panel import build_view_tab

        with tabs.add_tab("View", viser.Icon.EYE):
            build_view_tab(self)
        from .procedure_panel import ProcedurePanel, RunsPanel  # the procedure and the run catalog

        with tabs.add_tab("Procedure", viser.Icon.LIST_CHECK):
            self.procedure = ProcedurePanel(self)
        with tabs.add_tab("Runs", viser.Icon.DATABASE):
            self.runs_panel = RunsPanel(self)
        self.tabs = tabs

    # ==================================================================================== events
    def _on_event(self, event: str, data: dict) -> None:
        if event in ("run", "record"):
            self._mark("status")
            if event == "record":
                self._mark("plots")
                if data["record"].get("record") == "point":
                    self._mark("pose")
                elif data["record"].get("record") == "stop":
                    self._mark("pose")
        elif event == "pose":
            self._mark("pose")
        elif event in ("connected", "disconnected"):
            self._mark("identity", "status", "counters")
        elif event == "trial":
            self._draw_trial(data["trial"])
            self._mark("trial_md")
        elif event == "trials":
            self._mark("results", "trial_md")
        elif event in ("fit", "model"):
            self._mark("fit", "plots")
        elif event == "prompt":
            self._open_prompt(data["text"])
        elif event == "prompt-done":
            self._close_prompt()
        elif event == "message":
            self._broadcast(data["text"], data.get("level", "info"))

    def _mark(self, *names: str) -> None:
        with self._lock:
            self._dirty.update(names)

    def _broadcast(self, text: str, level: str) -> None:
        color: Literal["red", "yellow", "blue"] = (
            "red" if level == "error" else "yellow" if level == "warning" else "blue"
        )
        for c in self.server.get_clients().values():
            c.add_notification(level.capitalize(), text, auto_close_seconds=10.0, color=color)

    def _open_prompt(self, text: str) -> None:
        self._close_prompt()
        modal = self.server.gui.add_modal("Operator")
        with modal:
            self.server.gui.add_markdown(text)
            ok = self.server.gui.add_button("Continue", color="green")
            cancel = self.server.gui.add_button("Cancel")

        @ok.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.session.answer_prompt(True)

        @cancel.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.session.answer_prompt(False)

        self._prompt_modal = modal

    def _close_prompt(self) -> None:
        m, self._prompt_modal = self._prompt_modal, None
        if m is not None and not m.closed:
            m.close()

    # ==================================================================================== refresh
    def _refresh_loop(self) -> None:
        while not self._stop.wait(STATUS_PERIOD_S):
            try:
                self.refresh()
            except Exception:  # keep refreshing; report once per kind
                import traceback

                traceback.print_exc()

    def refresh(self, force: bool = False) -> None:
        now = time.monotonic()
        with self._lock:
            dirty = set(self._dirty)
            if "plots" in dirty and not force and now - self._last_plot < PLOT_PERIOD_S:
                dirty.discard("plots")  # later
            self._dirty -= dirty
        if self.session.busy:
            dirty.add("status")
        if force or now - self._last_counters >= COUNTERS_PERIOD_S:
            self._last_counters = now
            dirty.add("counters")
        if force:
            dirty |= {"status", "identity", "plots", "fit", "results", "trial_md", "pose", "counters"}
        if "status" in dirty:
            self._render_status()
        if "identity" in dirty:
            self._render_identity()
        if "counters" in dirty:
            self._render_counters()
        if "plots" in dirty:
            self._last_plot = now
            self._render_plots()
            if self.map_method == RASTER_MAP:
                self._show_raster()
        if "fit" in dirty:
            self._render_fit()
        if "results" in dirty:
            self.results_html.content = self._results_html(self.session.history)
        if "trial_md" in dirty:
            self._render_trial_md()
        if "pose" in dirty:
            self._draw_pose()

    def _render_status(self) -> None:
        st = self.session.run_state()
        self.status_md.content = status_text(st) + (f"  \n{self.extra_status}" if self.extra_status else "")
        self._set_enabled(st)
        # the calibration progress bar: the whole job (every sweep in it), not one axis
        if st["busy"] and st["job"].startswith("calibrate") and st["progress"]:
            d, n = st["progress"]
            self.progress.value = min(100.0, 100.0 * d / max(n, 1))  # type: ignore[misc]  # viser 1.1.1 types the progress bar's setter read-only
            eta = f", about {st['eta_s']:.0f} s left" if st["eta_s"] is not None and d < n else ""
            axis = self.session.cal_axis
            now = f" ({axis} sweep)" if axis else (" (fitting)" if d >= n else "")
            self.progress_md.content = f"{st['job']}: {d}/{n} points{now}{eta}"
        elif not st["busy"] and st["last_status"].startswith("calibrate"):
            self.progress_md.content = st["last_status"]
            if st["last_status"].endswith("complete"):
                self.progress.value = 100.0  # type: ignore[misc]  # (as above)

    def _set_enabled(self, st: dict) -> None:
        """Pause only while a sweep runs unpaused, Resume only while paused, Abort only while a job runs."""
        want = (
            (self.pause_btn, st["can_pause"] and not st["paused"]),
            (self.resume_btn, st["can_pause"] and st["paused"]),
            (self.abort_btn, st["busy"]),
            (self.trial_abort_btn, st["busy"]),
        )
        for btn, on in want:
            if btn.disabled == on:  # assigned only on a change: every assignment is a message to each browser
                btn.disabled = not on

    def stop(self) -> None:
        self._stop.set()
        with self._lock:
            if self._pending_3d is not None:
                self._pending_3d.cancel()
