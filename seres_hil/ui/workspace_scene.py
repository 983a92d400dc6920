"""The dashboard's 3D workspace: grids, labels, the detector and pose, the live trial's layers, the mock's truth.

`WorkspaceScene` is a mixin of `seres_hil.ui.dashboard.Dashboard` (moved out of dashboard.py as it was). It
draws in the projection ``self.view`` (``"sphere"`` or ``"flat"``, `seres_hil.ui.geometry`); a projection
switch redraws everything (``_draw_static``), and its heat map is `seres_hil.ui.heat_map.HeatMap`'s.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from . import geometry as geo
from .heat_map import EMPTY_TILE, HEAT_SUB, RASTER_MAP, HeatMap
from .session import LiveTrial

__all__ = ["CAMERA_LOOK_AT", "CAMERA_POSITION", "LINE_TH", "METHOD_COLORS", "WorkspaceScene", "tick_degrees"]

METHOD_COLORS = {  # RGB of each method's estimate marker
    "eim": (230, 60, 40),
    "eim-lsq": (245, 140, 30),
    "bayes-ring": (40, 120, 230),
    "bayes-forward": (150, 70, 210),
    "elfes": (20, 170, 120),
}
# the camera looks at the section's middle (labels included: a little west and below (0°, 0°))
CAMERA_LOOK_AT = (0.8, -0.04, -0.04)
CAMERA_POSITION = {"sphere": (3.6, -0.04, 0.3), "flat": (3.6, -0.04, -0.04)}
LINE_TH = {"degree": 1.6, "cell": 0.8, "ellipse": 2.4, "ray": 2.0}  # screen pixels


def tick_degrees(view: geo.View) -> list[int]:
    """Where the workspace view labels its axes, degrees: every 10° on the flat map, every 20° on the sphere
    (whose labels crowd toward its edges)."""
    return list(range(-50, 51, 10)) if view == "flat" else [-40, -20, 0, 20, 40]


class WorkspaceScene(HeatMap):
    """The 3D workspace of a `Dashboard`: see the module docstring."""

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
