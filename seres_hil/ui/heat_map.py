"""The dashboard's heat map: one belief (or raster) map shown flat in the panel and on the 3D workspace.

`HeatMap` is a mixin of `seres_hil.ui.dashboard.Dashboard` (moved out of dashboard.py as it was):
``show_colors`` pushes each map at once to the flat image in the panel, with its sequence number and colour
bar, and to the 3D tiles at most ``MAX_3D_MAPS_PER_S`` times a second, always ending on the newest.
"""

from __future__ import annotations

import html
import threading
import time

import numpy as np

from . import geometry as geo
from .dashboard_state import DashboardState
from .locate_panel import ADAPTIVE_MAP

__all__ = ["EMPTY_TILE", "FLAT_PX", "HEAT_SUB", "MAX_3D_MAPS_PER_S", "RASTER_MAP", "HeatMap"]

RASTER_MAP = "raster: measured counts"
EMPTY_TILE = (70, 72, 84)
MAX_3D_MAPS_PER_S = 5.0  # 3D heat-map redraws per second at most (the flat map in the panel takes every one)
FLAT_PX = 4  # pixels per cell edge of the flat map image
HEAT_SUB = 4  # heat-map points per cell edge (the map is a square-point cloud: exact, unlit colours)


class HeatMap(DashboardState):
    """The heat map: the flat image in the panel, its caption and colour bar, and the 3D tiles' colours."""

    # ==================================================================================== heat map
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
