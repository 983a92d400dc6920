"""The dashboard's View tab: the projection, the heat map's method and scale, the layer switches, the legend.

`build_view_tab(dash)` builds it inside the current tab of a `seres_hil.ui.dashboard.Dashboard` (moved out of
dashboard.py as it was). It sets ``dash.view``, ``dash.map_method`` and ``dash.map_scale`` and redraws.
"""

from __future__ import annotations

from typing import Any

import viser

__all__ = ["build_view_tab"]


def build_view_tab(dash: Any) -> None:
    """The View tab's controls, wired to ``dash`` (a `Dashboard`)."""
    from .dashboard import CAMERA_LOOK_AT, CAMERA_POSITION, GRID_METHODS, METHOD_COLORS, RASTER_MAP
    from .locate_panel import ADAPTIVE_MAP

    gui = dash.server.gui
    proj = gui.add_dropdown("Projection", ("spherical section", "flat"), initial_value="spherical section")
    heat = dash.heat_dd = gui.add_dropdown(
        "Heat map",
        (*GRID_METHODS, RASTER_MAP, ADAPTIVE_MAP),
        initial_value=dash.map_method,
        hint="Bayes maps are scaled to their maximum; the Elfes map shows "
        "P(cell) as is; the raster map shows the mean counts of the last raster "
        "sweep at each cell; adaptive shows the Locate tab's belief",
    )
    scale = gui.add_dropdown("Heat-map scale", ("log (3 decades)", "linear"), initial_value="log (3 decades)")
    layers = {
        name: gui.add_checkbox(label, True)
        for name, label in (
            ("/workspace/degree", "Degree grid (10°)"),
            ("/workspace/cells", "Cell grid (4.2°)"),
            ("/trial/eim", "EIM ellipses, intersections, cluster"),
            ("/trial/estimates", "Estimates"),
            ("/trial/samples", "Sample points"),
            ("/trial/labels", "Sample labels"),
        )
    }
    gui.add_markdown(
        "Legend: <span style='color:#ff2828'>●</span> pose · ○ samples (mean counts) · "
        "<span style='color:#ff7838'>—</span> EIM ellipses · <span style='color:#ffbe46'>●</span> intersections · "
        "<span style='color:#e61e1e'>●</span> kept cluster · ◆ estimates: "
        + ", ".join(f"<span style='color:rgb{c}'>{m}</span>" for m, c in METHOD_COLORS.items())
        + " · ● black: operator's truth. Cell (0,0) lower west, (23,23) upper east."
    )

    @proj.on_update
    def _(_e: viser.GuiEvent) -> None:
        with dash._lock:
            dash.view = "sphere" if proj.value.startswith("spher") else "flat"
        dash._draw_static()
        pos = CAMERA_POSITION[dash.view]  # the flat map is seen head-on
        dash.server.initial_camera.position = pos
        for c in dash.server.get_clients().values():
            c.camera.position = pos
            c.camera.look_at = CAMERA_LOOK_AT

    @heat.on_update
    def _(_e: viser.GuiEvent) -> None:
        dash.map_method = heat.value
        dash._draw_trial(dash.session.trial)

    @scale.on_update
    def _(_e: viser.GuiEvent) -> None:
        dash.map_scale = "log" if scale.value.startswith("log") else "linear"
        dash._draw_trial(dash.session.trial)

    for name, cb in layers.items():

        def toggle(_e: viser.GuiEvent, name: str = name, cb: Any = cb) -> None:
            h = dash.server.scene.get_handle_by_name(name)
            if h is not None:
                h.visible = cb.value

        cb.on_update(toggle)
