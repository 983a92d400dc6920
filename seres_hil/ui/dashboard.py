"""The browser dashboard (viser): workspace view, connection, calibration and trial panels.

``Dashboard(server, session)`` builds one GUI shared by every browser (viser's ``server.gui`` and
``server.scene`` are broadcast), so two browsers see one run. Callbacks only hand requests to the
``Session`` (which runs them on its worker thread) and return; views are refreshed by the session's events
and by a refresh thread that caps how often plots, progress and counters are pushed.

Nothing here reads a mock's truth: that is ``seres_hil.ui.mockpanel``'s job, and only when the demo or
``seres-hil ui`` created the mock itself.
"""

from __future__ import annotations

import html
import math
import threading
import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import viser

from ..link import available_ports
from . import geometry as geo
from .locate_panel import ADAPTIVE_MAP, LocatePanel
from .session import PLANS, LiveTrial, Session, parse_truth

GRID_METHODS = ("bayes-ring", "bayes-forward", "elfes")
RASTER_MAP = "raster: measured counts"
METHOD_COLORS = {  # RGB of each method's estimate marker
    "eim": (230, 60, 40),
    "eim-lsq": (245, 140, 30),
    "bayes-ring": (40, 120, 230),
    "bayes-forward": (150, 70, 210),
    "elfes": (20, 170, 120),
}
EMPTY_TILE = (70, 72, 84)
MAX_3D_MAPS_PER_S = 5.0  # 3D heat-map redraws per second at most (the flat map in the panel takes every one)
FLAT_PX = 4  # pixels per cell edge of the flat map image
HEAT_SUB = 4  # heat-map points per cell edge (the map is a square-point cloud: exact, unlit colours)
PLOT_MAX_POINTS = 240  # per series; sweeps of any length are decimated to this many points
PLOT_PERIOD_S = 0.2  # at most 5 plot pushes per second
STATUS_PERIOD_S = 0.1
COUNTERS_PERIOD_S = 0.5
MOCK_URL_HINT = "mock://?preset=bench&source=17,17&seed=1&time_scale=0"
# the camera looks at the section's middle (labels included: a little west and below (0°, 0°))
CAMERA_LOOK_AT = (0.8, -0.04, -0.04)
CAMERA_POSITION = {"sphere": (3.6, -0.04, 0.3), "flat": (3.6, -0.04, -0.04)}
DEFAULT_STEP_DEG = 1.0  # the calibration sweeps' step, as seres-hil sweep's --step
LINE_TH = {"degree": 1.6, "cell": 0.8, "ellipse": 2.4, "ray": 2.0}  # screen pixels


def _fmt_deg(v: Any) -> str:
    return "—" if v is None else f"({v[0]:+.1f}°, {v[1]:+.1f}°)"


def tick_degrees(view: geo.View) -> list[int]:
    """Where the workspace view labels its axes, degrees: every 10° on the flat map, every 20° on the sphere
    (whose labels crowd toward its edges)."""
    return list(range(-50, 51, 10)) if view == "flat" else [-40, -20, 0, 20, 40]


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


class Dashboard:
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

    # ==================================================================================== scene
    def _setup_scene(self) -> None:
        sc = self.server.scene
        sc.configure_environment_map(hdri=None)  # no HDRI download/parse: avoids a multi-second freeze
        sc.configure_default_lights(enabled=False)
        sc.add_light_ambient("/light", intensity=math.pi)
        sc.set_up_direction("+z")
        cam = self.server.initial_camera
        cam.position = CAMERA_POSITION["sphere"]  # the panel is beside the canvas (fixed layout), not over it
        cam.look_at = CAMERA_LOOK_AT
        cam.up = (0.0, 0.0, 1.0)
        cam.fov = math.radians(40.0)
        for group in (
            "/workspace",
            "/workspace/labels",
            "/workspace/degree",
            "/workspace/cells",
            "/trial",
            "/trial/samples",
            "/trial/eim",
            "/trial/estimates",
            "/trial/labels",
            "/mock",
        ):
            sc.add_frame(group, show_axes=False)
        g = self.grid
        pts, size = geo.cell_points(g.yaw_centres, g.pitch_centres, g.cell_deg, self.view, HEAT_SUB)
        self._cell_colors = np.tile(np.array(EMPTY_TILE, np.uint8), (g.n_cells, 1))
        self.tiles = sc.add_point_cloud(
            "/workspace/tiles",
            pts.astype(np.float32),
            np.repeat(self._cell_colors, HEAT_SUB * HEAT_SUB, axis=0),
            point_size=size,
            point_shape="square",
            point_shading="flat",
            precision="float32",
        )
        self._draw_static()

    # Scene drawing happens on the worker, refresh and callback threads: one at a time.
    def _draw_static(self) -> None:
        with self._lock:
            self._draw_static_unlocked()

    def _draw_pose(self) -> None:
        with self._lock:
            self._draw_pose_unlocked()

    def _draw_truth(self) -> None:
        with self._lock:
            self._draw_truth_unlocked()

    def _draw_trial(self, tr: LiveTrial | None) -> None:
        with self._lock:
            self._draw_trial_unlocked(tr)

    def _draw_static_unlocked(self) -> None:
        """Grids, labels, detector: everything that depends on the projection only."""
        sc, g, v = self.server.scene, self.grid, self.view
        lo, hi = self.extent_deg[0], self.extent_deg[1]  # the grid is square: the same span on both axes
        pts, _ = geo.cell_points(g.yaw_centres, g.pitch_centres, g.cell_deg, v, HEAT_SUB)
        self.tiles.points = pts.astype(np.float32)
        edges = (np.arange(g.n_yaw + 1) - g.centre_yaw - 0.5) * g.cell_deg
        # few, long chords (within ~2 px of the true circles): every segment costs frame time in a software-GL
        # browser; on the flat map the lines are straight, one segment each
        cells = geo.grid_lines(edges, (lo, hi), v, 0.012, step_deg=g.cell_deg if v == "sphere" else hi - lo)
        sc.add_line_segments(
            "/workspace/cells/lines", cells, (150, 152, 165), thickness=LINE_TH["cell"], thickness_units="screen"
        )
        degs = np.arange(-50.0, 50.1, 10.0)
        deg_lines = geo.grid_lines(degs, (-50.0, 50.0), v, 0.014, step_deg=5.0 if v == "sphere" else 100.0)
        sc.add_line_segments(
            "/workspace/degree/lines", deg_lines, (250, 250, 250), thickness=LINE_TH["degree"], thickness_units="screen"
        )
        # few labels: each costs start-up time in the browser (text rendering). The ticks stop short of the
        # ±50° corners, where the sphere's perspective would stack the yaw, pitch and cell labels
        ticks = tick_degrees(v)
        for d in range(-50, 51, 10):  # a projection switch changes the set
            if d not in ticks:
                sc.remove_by_name(f"/workspace/labels/yaw{d}")
                sc.remove_by_name(f"/workspace/labels/pitch{d}")
        for d in ticks:
            yname = "0°" if d == 0 else f"{d:+d}°".replace("-", "−")
            pname = "pitch φ, up ↑  0°" if d == 0 else f"{d:+d}°".replace("-", "−")
            sc.add_label(
                f"/workspace/labels/yaw{d}",
                yname,
                position=tuple(geo.project(d, lo - 3.0, v, 0.01)),
                anchor="top-center",
            )
            sc.add_label(
                f"/workspace/labels/pitch{d}",
                pname,
                position=tuple(geo.project(lo - 2.0, d, v, 0.01)),
                anchor="center-right",
            )
        # the yaw axis' name: below the ticks on the flat map; on the sphere, whose bottom edge is foreshortened,
        # beside the last tick
        at = (0.0, lo - 8.0) if v == "flat" else (hi + 5.0, lo - 2.0)
        anchor: Literal["top-center", "top-left"] = "top-center" if v == "flat" else "top-left"
        sc.add_label(
            "/workspace/labels/yaw_title",
            "yaw θ, east →",
            position=tuple(geo.project(at[0], at[1], v, 0.01)),
            anchor=anchor,
        )
        # the corner cells' indices, inside their cells (outside, they met the corner ticks)
        y0, p0 = g.cell_to_deg(0, 0)
        y1, p1 = g.cell_to_deg(g.n_yaw - 1, g.n_pitch - 1)
        c0 = tuple(geo.project(y0, p0, v, 0.012))
        c1 = tuple(geo.project(y1, p1, v, 0.012))
        sc.add_label("/workspace/labels/c00", "cell (0,0)", position=c0, anchor="bottom-left")
        sc.add_label(
            "/workspace/labels/c2323", f"cell ({g.n_yaw - 1},{g.n_pitch - 1})", position=c1, anchor="top-right"
        )
        if v == "sphere":
            sc.add_icosphere("/workspace/detector", radius=0.035, color=(40, 40, 40), position=(0.0, 0.0, 0.0))
        else:
            sc.remove_by_name("/workspace/detector")
        self._draw_pose()
        self._draw_trial(self.session.trial)
        self._draw_truth()
        if getattr(self, "locate", None) is not None:
            self.locate.redraw()
        for redraw in self.redraw_hooks:  # the Track tab, the mock panel's true path
            redraw()

    def _draw_pose_unlocked(self) -> None:
        sc, v = self.server.scene, self.view
        yaw, pitch = self.session.pose
        p = geo.project(yaw, pitch, v, 0.03)
        sc.add_point_cloud(
            "/workspace/pose",
            p[None, :].astype(np.float32),
            np.array([[255, 40, 40]], np.uint8),
            point_size=0.032,
            point_shape="circle",
            point_shading="flat",
        )
        if v == "sphere":
            sc.add_line_segments(
                "/workspace/boresight",
                np.array([[[0.0, 0.0, 0.0], p]]),
                (255, 40, 40),
                thickness=LINE_TH["ray"],
                thickness_units="screen",
            )
        else:
            sc.remove_by_name("/workspace/boresight")
        sc.add_label(
            "/workspace/pose_label", f"pose {yaw:+.1f}°, {pitch:+.1f}°", position=tuple(p), anchor="bottom-left"
        )

    def _draw_truth_unlocked(self) -> None:
        sc = self.server.scene
        t = self.truth_marker
        if t is None:
            sc.remove_by_name("/mock/truth")
            sc.remove_by_name("/mock/truth_label")
            return
        p = geo.project(t[0], t[1], self.view, 0.045)
        sc.add_point_cloud(
            "/mock/truth",
            p[None, :].astype(np.float32),
            np.array([[255, 215, 0]], np.uint8),
            point_size=0.045,
            point_shape="sparkle",
            point_shading="flat",
        )
        sc.add_label("/mock/truth_label", "mock's truth", position=tuple(p), anchor="top-left")

    def _points(
        self,
        name: str,
        deg: np.ndarray,
        color: tuple[int, int, int],
        size: float,
        lift: float,
        shape: Literal["square", "diamond", "circle", "rounded", "sparkle"] = "circle",
    ) -> None:
        sc = self.server.scene
        deg = np.asarray(deg, dtype=float).reshape(-1, 2)
        deg = deg[np.isfinite(deg).all(axis=1)]
        if len(deg) == 0:
            sc.remove_by_name(name)
            return
        pts = geo.project(deg[:, 0], deg[:, 1], self.view, lift).astype(np.float32)
        sc.add_point_cloud(
            name,
            pts,
            np.tile(np.array(color, np.uint8), (len(pts), 1)),
            point_size=size,
            point_shape=shape,
            point_shading="flat",
        )

    def _draw_trial_unlocked(self, tr: LiveTrial | None) -> None:
        """Sample points, belief map, EIM ellipses/intersections/cluster and every method's estimate."""
        sc, v = self.server.scene, self.view
        with self.server.atomic():
            if tr is None or not tr.readings:
                self._points("/trial/samples/points", np.zeros((0, 2)), (0, 0, 0), 0.04, 0.01)
                self._clear_trial_children()
                if self.map_method == RASTER_MAP:
                    self._show_raster()
                else:
                    self._show_map(None, "none yet (no trial)")
                return
            rep = np.array(tr.reported, float)
            self._points("/trial/samples/points", rep, (255, 255, 255), 0.03, 0.03)
            for i, (y, p) in enumerate(rep):
                counts = float(np.mean(tr.readings[i]))
                sc.add_label(
                    f"/trial/labels/s{i}",
                    f"{i + 1}: {counts:.0f}",
                    position=tuple(geo.project(y, p, v, 0.03)),
                    anchor="bottom-right",
                )
            for i in range(len(rep), 64):
                sc.remove_by_name(f"/trial/labels/s{i}")
            res = tr.results.get(self.map_method)
            n = len(tr.readings)
            if self.map_method == RASTER_MAP:
                self._show_raster()
            elif res is not None:
                self._show_map(
                    res.beliefs[-1],
                    f"{self.map_method} after reading {n}/{len(tr.poses)}",
                    normalized=self.map_method != "elfes",
                )
            else:
                self._show_map(None, f"{self.map_method}: {tr.errors.get(self.map_method, 'no map')}")
            eim = tr.results.get("eim")
            if eim is not None:
                segs = geo.ellipse_segments(eim.ellipses, v, 0.02, self.extent_deg)
                allseg = [s for s in segs if len(s)]
                if allseg:
                    sc.add_line_segments(
                        "/trial/eim/ellipses",
                        np.concatenate(allseg),
                        (255, 120, 60),
                        thickness=LINE_TH["ellipse"],
                        thickness_units="screen",
                    )
                else:
                    sc.remove_by_name("/trial/eim/ellipses")
                self._points("/trial/eim/intersections", eim.intersections, (255, 190, 70), 0.022, 0.025)
                self._points("/trial/eim/cluster", eim.cluster, (230, 30, 30), 0.026, 0.027)
            else:
                for part in ("ellipses", "intersections", "cluster"):
                    sc.remove_by_name(f"/trial/eim/{part}")
            for name in METHOD_COLORS:
                if name not in tr.results:
                    sc.remove_by_name(f"/trial/estimates/{name}")
                    sc.remove_by_name(f"/trial/estimates/{name}_label")
            at: dict[tuple[float, float], list[str]] = {}  # one label for methods that agree
            for name, r in tr.results.items():
                est = r.estimate_deg
                ok = est is not None and r.status == "ok"
                sc.remove_by_name(f"/trial/estimates/{name}_label")
                if not ok:
                    sc.remove_by_name(f"/trial/estimates/{name}")
                    continue
                self._points(
                    f"/trial/estimates/{name}",
                    np.asarray(est)[None, :],
                    METHOD_COLORS.get(name, (0, 0, 0)),
                    0.04,
                    0.035,
                    shape="diamond",
                )
                at.setdefault((round(float(est[0]), 1), round(float(est[1]), 1)), []).append(name)
            for (ey, ep), names in at.items():
                sc.add_label(
                    f"/trial/estimates/{names[0]}_label",
                    ", ".join(names),
                    position=tuple(geo.project(ey, ep, v, 0.035)),
                    anchor="top-left",
                )
            if tr.truth is not None:
                self._points("/trial/truth", np.asarray(tr.truth)[None, :], (0, 0, 0), 0.022, 0.04, shape="circle")
            else:
                sc.remove_by_name("/trial/truth")

    def _clear_trial_children(self) -> None:
        sc = self.server.scene
        for n in ("ellipses", "intersections", "cluster"):
            sc.remove_by_name(f"/trial/eim/{n}")
        for m in METHOD_COLORS:
            sc.remove_by_name(f"/trial/estimates/{m}")
            sc.remove_by_name(f"/trial/estimates/{m}_label")
        for i in range(64):
            sc.remove_by_name(f"/trial/labels/s{i}")
        sc.remove_by_name("/trial/truth")

    def _show_raster(self) -> None:
        """The last raster sweep's mean counts per cell (scaled to the brightest cell; log scale as chosen)."""
        recs = list(self.session.cal_points.get("raster", ()))
        if not recs:
            self._show_map(None, "none yet (no raster sweep)")
            return
        g = self.grid
        img = np.full(g.shape, np.nan)
        for r in recs:
            i, j = g.deg_to_cell(r["cmd_yaw"], r["cmd_pitch"])
            img[i, j] = float(np.mean(r["samples"]))
        top = np.nanmax(img)
        vals = np.where(np.isfinite(img), img, 0.0)
        disp = geo.belief_display(vals, True, self.map_scale) if top > 0 else np.zeros(g.shape)
        colors = geo.colormap(np.where(np.isfinite(img), disp, np.nan)).reshape(-1, 3)
        lo = f"≤ {top / 1000:.2g}" if self.map_scale == "log" else "0"
        self.show_colors(
            colors,
            f"raster: {len(recs)} cells, brightest {top:.0f} counts",
            bar=(lo, f"{top:.0f} counts"),
            empty=not top > 0,
        )

    def _show_map(self, belief: np.ndarray | None, label: str, normalized: bool = True) -> None:
        if self.map_method == ADAPTIVE_MAP:  # the Locate tab's belief instead of a trial method's
            return self.locate.show_belief()
        if belief is None:
            colors = np.tile(np.array(EMPTY_TILE, np.uint8), (self.grid.n_cells, 1))
        else:
            colors = geo.colormap(geo.belief_display(belief, normalized, self.map_scale)).reshape(-1, 3)
        self.show_colors(colors, label, empty=belief is None)

    def show_colors(
        self, colors: np.ndarray, label: str, bar: tuple[str, str] | None = None, empty: bool = False
    ) -> int:
        """Push one heat-map update (``colors`` (n_cells, 3) uint8, ``[i_yaw, i_pitch]`` row-major) and its
        sequence number. Returns the sequence number. ``bar``: the colour bar's end labels (default: those
        of the chosen method and scale); ``empty``: no map (no colour bar).

        Every update goes at once to the flat map in the panel (an image: cheap for any browser) with its
        sequence number, in one message window. The 3D workspace is redrawn at most ``MAX_3D_MAPS_PER_S``
        times a second — a software-rendered browser needs 100–200 ms per 3D frame — and always ends on the
        newest map (a trailing update)."""
        with self._lock:
            self._belief_seq += 1
            seq = self._belief_seq
            self._belief_label = label
            self._cell_colors = colors
        with self.server.atomic():
            self.flat_map.image = self._flat_image(colors)
            ends = None if empty else (bar or self._bar_ends())
            scale = "log scale, 3 decades" if self.map_scale == "log" else "linear scale"
            self.belief_seq_html.content = self._seq_html(seq, label, ends, scale)
        self._push_3d()
        return seq

    def _flat_image(self, colors: np.ndarray) -> np.ndarray:
        """The map as an image: yaw to the right, pitch up, each cell FLAT_PX pixels square."""
        g = self.grid
        img = colors.reshape(g.n_yaw, g.n_pitch, 3).transpose(1, 0, 2)[::-1]
        return np.repeat(np.repeat(img, FLAT_PX, axis=0), FLAT_PX, axis=1)

    def _push_3d(self) -> None:
        """Send the newest map to the 3D tiles now, or once the rate limit allows (one pending timer)."""
        with self._lock:
            wait = self._last_3d + 1.0 / MAX_3D_MAPS_PER_S - time.monotonic()
            if wait > 0:
                if self._pending_3d is None:
                    self._pending_3d = threading.Timer(wait, self._flush_3d)
                    self._pending_3d.daemon = True
                    self._pending_3d.start()
                return
            self._last_3d = time.monotonic()
            colors = self._cell_colors
        self.tiles.colors = np.repeat(colors, HEAT_SUB * HEAT_SUB, axis=0)

    def _flush_3d(self) -> None:
        with self._lock:
            self._pending_3d = None
        self._push_3d()

    def _bar_ends(self) -> tuple[str, str]:
        """The colour bar's end labels for the map shown now (its method and scale)."""
        log = self.map_scale == "log"
        if self.map_method == "elfes":  # P(cell) as it is
            return ("P ≤ 0.001" if log else "P = 0", "P = 1")
        return ("≤ 10⁻³ × max" if log else "0", "max")

    @staticmethod
    def _seq_html(seq: int, label: str, ends: tuple[str, str] | None = None, scale: str = "") -> str:
        """The heat map's caption and colour bar (none for an empty map); the update count is in
        ``#seres-belief-seq``'s ``data-seq`` (for tests and bench/ui.py), not in the text."""
        more = f" ({html.escape(scale)})" if ends and scale else ""
        box = "box-sizing:border-box;width:100%;padding:0 1.5em 0 0.75em;"
        cap = (
            f'<div style="{box}font-size:0.8em;color:#555">Heat map: {html.escape(label)}{more}'
            f'<span id="seres-belief-seq" data-seq="{seq}"></span></div>'
        )
        if not ends:
            return cap
        stops = ", ".join(f"rgb{tuple(int(v) for v in c)}" for c in geo.colormap(np.linspace(0.0, 1.0, 9)))
        return cap + (
            f'<div id="seres-colorbar" style="{box}display:flex;align-items:center;gap:6px;'
            f'font-size:0.72em;color:#555"><span>{html.escape(ends[0])}</span><div style="flex:1;height:10px;'
            f'border:1px solid #999;background:linear-gradient(to right, {stops})"></div>'
            f"<span>{html.escape(ends[1])}</span></div>"
        )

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

    # -- connection ------------------------------------------------------------------------------------
    def _port_options(self, hint: str | None) -> list[str]:
        opts = list(dict.fromkeys([*(p for p in [hint] if p), *available_ports(), MOCK_URL_HINT]))
        return opts

    def _gui_connection(self, port_hint: str | None) -> None:
        gui = self.server.gui
        opts = self._port_options(port_hint)
        self.port_dd = gui.add_dropdown(
            "Ports",
            tuple(opts),
            initial_value=opts[0],
            hint="serial ports that exist (ptys are not listed) and a mock URL",
        )
        self.port_text = gui.add_text("Port or URL", initial_value=opts[0])
        refresh = gui.add_button("Refresh ports", icon=viser.Icon.REFRESH)
        self.connect_btn = gui.add_button("Connect", icon=viser.Icon.PLUG_CONNECTED, color="green")
        self.disconnect_btn = gui.add_button("Disconnect", icon=viser.Icon.PLUG_X)
        self.identity_md = gui.add_markdown("Not connected.")
        self.counters_md = gui.add_markdown("")

        @self.port_dd.on_update
        def _(_e: viser.GuiEvent) -> None:
            self.port_text.value = self.port_dd.value  # type: ignore[misc]  # viser 1.1.1 types this setter read-only

        @refresh.on_click
        def _(_e: viser.GuiEvent) -> None:
            o = self._port_options(self.session.port or port_hint)
            self.port_dd.options = tuple(o)

        @self.connect_btn.on_click
        def _(e: viser.GuiEvent) -> None:
            self._tell(e, self.session.connect(self.port_text.value, client=e.client_id))

        @self.disconnect_btn.on_click
        def _(e: viser.GuiEvent) -> None:
            self._tell(e, self.session.disconnect(client=e.client_id))

    # -- calibration -----------------------------------------------------------------------------------
    def _gui_calibration(self, model_path: str) -> None:
        gui = self.server.gui
        self.sweep_dd = gui.add_dropdown(
            "Sweep", ("yaw + pitch", "yaw", "pitch", "raster", "yaw + pitch + raster"), initial_value="yaw + pitch"
        )
        self.step_num = gui.add_number(
            "Step (°)", DEFAULT_STEP_DEG, min=0.25, max=10.0, step=0.25, hint="as seres-hil sweep's --step (default 1°)"
        )
        self.cal_samples = gui.add_number("Samples per point", 8, min=1, max=24, step=1)
        start = gui.add_button("Start sweep", icon=viser.Icon.PLAYER_PLAY, color="green")
        # three buttons (a button group has one enabled state): each enabled only when it can act
        self.pause_btn = gui.add_button(
            "Pause", icon=viser.Icon.PLAYER_PAUSE, disabled=True, hint="hold a running sweep between points"
        )
        self.resume_btn = gui.add_button("Resume", icon=viser.Icon.PLAYER_PLAY, disabled=True)
        self.abort_btn = gui.add_button(
            "Abort",
            icon=viser.Icon.PLAYER_STOP,
            color="red",
            disabled=True,
            hint="stop the running job and park the servos",
        )
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.progress_md = gui.add_markdown("No sweep yet.")
        x0 = np.array([-50.0, 50.0])
        series = (
            viser.uplot.Series(label="offset (°)"),
            viser.uplot.Series(
                label="measured", stroke="#1f77b4", width=0, points={"show": True, "size": 5, "fill": "#1f77b4"}
            ),
            viser.uplot.Series(label="model", stroke="#d62728", width=2, points={"show": False}),
        )
        scales: dict[str, viser.uplot.Scale] = {
            "x": {"time": False, "auto": False, "range": (-50.0, 50.0)},
            "y": {"auto": True},
        }
        self.plots = {}
        for axis in ("yaw", "pitch"):
            axes = (
                viser.uplot.Axis(label=f"{axis} offset (°)", labelSize=18),
                viser.uplot.Axis(label="brightness (ADC counts)", labelSize=18, size=48),
            )
            self.plots[axis] = gui.add_uplot(
                (x0, np.zeros(2), np.zeros(2)),
                series,
                scales=scales,
                axes=axes,
                legend={"show": True, "live": False},
                title=f"{axis} sweep",
                aspect=1.4,
            )
        self.fit_md = gui.add_markdown("No fit yet.")
        self.model_text = gui.add_text("Model file", initial_value=model_path)
        fit_bg = gui.add_button_group("Model", ("Fit now", "Save model", "Load model"))
        self.model_md = gui.add_markdown("No model.")

        @start.on_click
        def _(e: viser.GuiEvent) -> None:
            axes = [a.strip() for a in self.sweep_dd.value.split("+")]
            self._tell(
                e,
                self.session.calibrate(
                    axes, float(self.step_num.value), int(self.cal_samples.value), client=e.client_id
                ),
            )

        @self.pause_btn.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.session.pause()

        @self.resume_btn.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.session.resume()

        @self.abort_btn.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.session.abort()

        @fit_bg.on_click
        def _(e: viser.GuiEvent) -> None:
            if fit_bg.value == "Fit now":
                self._tell(e, self.session.fit(client=e.client_id))
            elif fit_bg.value == "Save model":
                self._tell(e, self.session.save_model(self.model_text.value), info=True)
            else:
                self._tell(e, self.session.load_model(self.model_text.value), info=True)

    # -- trial -------------------------------------------------------------------------------------------
    def _gui_trial(self) -> None:
        gui = self.server.gui
        from ..trials import METHOD_NAMES

        self.method_dd = gui.add_dropdown("Method", ("all", *METHOD_NAMES), initial_value="all")
        self.plan_dd = gui.add_dropdown("Plan", tuple(PLANS), initial_value="paper", hint="; ".join(PLANS.values()))
        self.trial_samples = gui.add_number("Samples per point", 8, min=1, max=28, step=1)
        self.truth_text = gui.add_text(
            "Truth (yaw, pitch °)",
            initial_value="",
            hint="the beacon direction you measured on the bench; empty = unknown",
        )
        self.truth_md = gui.add_markdown("")
        run = gui.add_button("Run trial", icon=viser.Icon.PLAYER_PLAY, color="green")
        step = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
        abort = self.trial_abort_btn = gui.add_button("Abort", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True)
        self.trial_md = gui.add_markdown("No trial yet.")
        self.results_html = gui.add_html(self._results_html([]))

        def go(e: viser.GuiEvent, stepping: bool) -> None:
            _, err = parse_truth(self.truth_text.value)
            if err:
                self.truth_md.content = f"<span style='color:#c00'>⚠ {html.escape(err)}</span>"
                self._tell(e, err)
                return
            self.truth_md.content = ""
            from ..trials import METHOD_NAMES as ALL

            methods = list(ALL) if self.method_dd.value == "all" else [self.method_dd.value]
            self._tell(
                e,
                self.session.start_trial(
                    methods,
                    self.plan_dd.value,
                    int(self.trial_samples.value),
                    self.truth_text.value,
                    step=stepping,
                    client=e.client_id,
                ),
            )

        @run.on_click
        def _(e: viser.GuiEvent) -> None:
            go(e, False)

        @step.on_click
        def _(e: viser.GuiEvent) -> None:
            go(e, True)

        @abort.on_click
        def _(e: viser.GuiEvent) -> None:
            self.session.abort()

        @self.truth_text.on_update
        def _(_e: viser.GuiEvent) -> None:
            _, err = parse_truth(self.truth_text.value)
            self.truth_md.content = f"<span style='color:#c00'>⚠ {html.escape(err)}</span>" if err else ""

    def _results_html(self, history: list[dict]) -> str:
        rows = []
        for tr in reversed(history[-20:]):
            truth = tr.get("truth_deg")
            for m, d in tr["methods"].items():
                err = "" if d.get("error_deg") is None else f"{d['error_deg']:.1f}° / {d['error_cells']} c"
                est = _fmt_deg(d.get("estimate_deg")) if d.get("estimate_deg") else html.escape(d.get("status", ""))
                rows.append(
                    f"<tr><td>{html.escape(tr['name'])}</td><td>{html.escape(m)}</td>"
                    f"<td>{_fmt_deg(truth)}</td><td>{est}</td><td>{err}</td></tr>"
                )
        head = "<tr><th>trial</th><th>method</th><th>truth</th><th>estimate</th><th>error</th></tr>"
        body = "".join(rows) if rows else "<tr><td colspan=5><i>no trials yet</i></td></tr>"
        return (
            '<table id="seres-results" style="font-size:0.75em;border-collapse:collapse;width:100%">'
            f"<thead>{head}</thead><tbody>{body}</tbody></table>"
            f'<div style="font-size:0.7em;color:#666">{len(history)} trial(s); errors in degrees / cells '
            "(Chebyshev); newest first, last 20 shown</div>"
        )

    # ==================================================================================== events
    def _tell(self, e: viser.GuiEvent | None, msg: str | None, info: bool = False) -> None:
        """Show a refusal (or, with ``info``, a result) to the browser that asked."""
        if not msg or e is None or e.client is None:
            return
        refused = not info or msg.startswith(("No ", "Could not"))
        e.client.add_notification(
            "Refused" if refused else "Done", msg, auto_close_seconds=8.0, color="red" if refused else "green"
        )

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

    def _render_identity(self) -> None:
        ident = self.session.identity
        if not ident:
            self.identity_md.content = "Not connected."
            return
        rows = "".join(f"| {k} | {v} |\n" for k, v in ident.items())
        self.identity_md.content = f"**Module on** `{self.session.port}`\n\n| HELLO | |\n|---|---|\n{rows}"

    def _render_counters(self) -> None:
        mod = self.session.module
        if mod is None:
            self.counters_md.content = ""
            return
        c = mod.counters
        self.counters_md.content = (
            "| link | count |\n|---|---|\n"
            f"| frames tx / rx | {c.frames_tx} / {c.frames_rx} |\n| CRC errors | {c.crc_errors} |\n"
            f"| framing errors | {c.framing_errors} |\n| retries | {c.retries} |\n| timeouts | {c.timeouts} |\n"
            f"| lost samples | {c.lost_samples} |\n| sweep restarts | {c.sweep_restarts} |\n"
            f"| resets seen | {c.resets_seen} |"
        )

    def _render_plots(self) -> None:
        model = self.session.model
        for axis, plot in self.plots.items():
            recs = list(self.session.cal_points.get(axis, ()))
            if not recs:
                continue
            off = np.array([r["yaw_offset" if axis == "yaw" else "pitch_offset"] for r in recs], float)
            other = np.array([r["pitch_offset" if axis == "yaw" else "yaw_offset"] for r in recs], float)
            mean = np.array([float(np.mean(r["samples"])) for r in recs])
            x, y = geo.decimate_xy(off, mean, PLOT_MAX_POINTS)
            if model is not None:
                _, o = geo.decimate_xy(off, other, PLOT_MAX_POINTS)
                fit = model.brightness(x, o) if axis == "yaw" else model.brightness(o, x)
            else:
                fit = np.full_like(x, np.nan)
            if len(x) < 2:
                x, y, fit = np.r_[x, x + 1e-6], np.r_[y, y], np.r_[fit, fit]
            plot.data = (x, y, np.asarray(fit, float))

    def _render_fit(self) -> None:
        cal = self.session.calibration
        model = self.session.model
        if model is None:
            self.model_md.content = "No model."
            return
        self.model_md.content = (
            f"Model: {html.escape(self.session.model_source)}; floor {model.floor_counts:.1f}, "
            f"saturation {model.saturation_counts:.1f} counts; out of range at "
            f"{model.out_of_range_deg[0]:.1f}° yaw, {model.out_of_range_deg[1]:.1f}° pitch"
        )
        if cal is None:
            return
        s = cal.summary_dict()
        lines = ["| axis | model | RMS (counts) | χ²/dof | out of range (°) |", "|---|---|---|---|---|"]
        for a, d in s["axes"].items():
            lines.append(
                f"| {a} | {d['model']} | {d['rms_counts']:.2f} | {d['chi2_per_dof']:.2f} | "
                f"{d['out_of_range_deg']:.1f} |"
            )
        st = s.get("stats", {})
        extra = f"  \nfit took {st['fit_s'] * 1000:.0f} ms" if "fit_s" in st else ""
        self.fit_md.content = "\n".join(lines) + extra

    def _render_trial_md(self) -> None:
        tr = self.session.trial
        if tr is None:
            self.trial_md.content = "No trial yet."
            return
        head = (
            f"**Trial #{tr.number}** ({tr.plan}, {tr.samples} samples/point): reading "
            f"{len(tr.readings)}/{len(tr.poses)}" + (" — complete" if tr.done else "")
        )
        rows = ["| method | status | estimate |", "|---|---|---|"]
        for m in tr.methods:
            r = tr.results.get(m)
            if r is None:
                rows.append(f"| {m} | error | {html.escape(tr.errors.get(m, ''))[:60]} |")
                continue
            est = r.estimate_deg if r.status == "ok" else None
            rows.append(f"| {m} | {r.status} | {_fmt_deg(est)} |")
        self.trial_md.content = head + "\n\n" + "\n".join(rows)

    def stop(self) -> None:
        self._stop.set()
        with self._lock:
            if self._pending_3d is not None:
                self._pending_3d.cancel()
