"""What the parts of the dashboard share: the attributes `Dashboard` sets, declared for the type checker.

`seres_hil.ui.dashboard.Dashboard` is assembled from one mixin per part of the page: the 3D workspace
(`workspace_scene.py`) and its heat map (`heat_map.py`), and the Connection, Calibration and Trial tabs
(`connection_panel.py`, `calibration_panel.py`, `trial_panel.py`). Each derives from `DashboardState`, which
declares (without values) the attributes `Dashboard.__init__` and `Dashboard._setup_gui` set and that more
than one part reads, and holds `_tell`: how any part answers the browser that asked.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import viser

from . import geometry as geo

if TYPE_CHECKING:
    from ..grid import Grid
    from .locate_panel import LocatePanel
    from .session import Session

__all__ = ["DashboardState"]


class DashboardState:
    """The state the parts of a `Dashboard` share (set by `Dashboard`, see the module docstring)."""

    server: viser.ViserServer
    session: Session
    grid: Grid
    view: geo.View
    map_method: str
    map_scale: str
    extent_deg: tuple[float, float, float, float]
    _lock: threading.RLock
    _belief_seq: int
    _last_3d: float
    _pending_3d: threading.Timer | None
    _belief_label: str
    truth_marker: tuple[float, float] | None
    redraw_hooks: list[Callable[[], None]]
    locate: LocatePanel
    flat_map: viser.GuiImageHandle
    belief_seq_html: viser.GuiHtmlHandle
    tiles: viser.PointCloudHandle
    _cell_colors: np.ndarray

    # ==================================================================================== events
    def _tell(self, e: viser.GuiEvent | None, msg: str | None, info: bool = False) -> None:
        """Show a refusal (or, with ``info``, a result) to the browser that asked."""
        if not msg or e is None or e.client is None:
            return
        refused = not info or msg.startswith(("No ", "Could not"))
        e.client.add_notification(
            "Refused" if refused else "Done", msg, auto_close_seconds=8.0, color="red" if refused else "green"
        )
