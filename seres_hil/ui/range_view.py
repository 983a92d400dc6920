"""The Locate tab's range view: the beacon's range readout with its 90 % interval, and the range posterior.

With a `calibration.model_set.SensorModelSet` (models at several calibration distances) the Locate tab runs
the range-aware policy (`seres_hil.localize.ranged.RangedPolicy`, picked by `seres_hil.locate.adaptive_policy`)
and every step's posterior summary carries ``range_cm`` (the median, cm), ``range_interval_cm`` (the central
90 % interval, cm) and ``range_posterior`` ([[cm, P], ...], one pair per range bin: P given a beacon in view).
This module turns them into a one-line readout (``#seres-locate-range``: "range 31.2 cm (90 %: 28.4–34.6 cm)")
and a uPlot of P against cm with the interval shaded. With a single-distance model nothing is estimated and
the readout says so, rather than show a number the model cannot give.

`range_text`, `range_html`, `model_range_info` and `posterior_series` are pure (no viser); `RangeView` draws.
"""

from __future__ import annotations

import html
from typing import Any

import numpy as np

__all__ = ["RangeView", "model_range_info", "posterior_series", "range_html", "range_text"]

NO_RUN = "range: no Locate run yet"


def model_range_info(model: Any) -> tuple[bool, float | None]:
    """(whether ``model`` estimates range (a model set), the calibration distance of a single model in cm if
    its provenance records one, else None)."""
    from calibration.model_set import is_model_set

    if is_model_set(model):
        return True, None
    prov = (getattr(model, "meta", None) or {}).get("provenance") or {}
    d = prov.get("distance_cm") if isinstance(prov, dict) else None
    try:
        return False, None if d is None else float(d)
    except (TypeError, ValueError):
        return False, None


def range_text(post: dict | None, ranged: bool | None, distance_cm: float | None = None) -> str:
    """The readout, plain text.

    Args:
        post: the latest step's posterior summary (``status``, and with a set ``range_cm``,
            ``range_interval_cm``), or None before the first reading.
        ranged: whether the run's model is a set (None: no run yet).
        distance_cm: a single model's calibration distance (cm), if known.
    """
    if ranged is None:
        return NO_RUN
    if not ranged:
        at = f" ({distance_cm:g} cm)" if distance_cm is not None else ""
        return (
            f"range not estimated: the model has one calibration distance{at}; calibrate at several "
            "distances (seres-hil sweep --distances 20,30,45,60) for a range"
        )
    if post is None:
        return "range: no reading yet"
    if post.get("status") == "not-found":
        return f"range: no beacon in view (P = {post['p_none']:.2f}), so no range"
    if post.get("range_cm") is None:
        return "range: not in this step's summary"
    lo, hi = post["range_interval_cm"]
    return f"range {post['range_cm']:.1f} cm (90 %: {lo:.1f}–{hi:.1f} cm)"


def range_html(post: dict | None, ranged: bool | None, distance_cm: float | None = None) -> str:
    """`range_text` as HTML (``#seres-locate-range``)."""
    t = range_text(post, ranged, distance_cm)
    body = f"<b>{html.escape(t)}</b>" if t.startswith("range ") and "cm (90 %" in t else html.escape(t)
    return f'<div id="seres-locate-range" style="font-size:0.85em">{body}</div>'


def posterior_series(
    range_posterior: list[list[float]], interval_cm: list[float] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plot's data from ``range_posterior`` ([[cm, P], ...]): (cm (R,), P (R,), P inside the 90 %
    interval, 0 outside (R,)). A bin is inside when its centre lies in ``interval_cm`` [lo, hi] (cm)."""
    a = np.asarray(range_posterior, float).reshape(-1, 2)
    if len(a) < 2:
        raise ValueError(f"a range posterior needs at least two bins, got {len(a)}")
    cm, p = a[:, 0], a[:, 1]
    inside = (
        np.zeros_like(p) if interval_cm is None else np.where((cm >= interval_cm[0]) & (cm <= interval_cm[1]), p, 0.0)
    )
    return cm, p, inside


class RangeView:
    """The readout and the posterior plot, built in the current GUI container (the Locate tab)."""

    def __init__(self, server: Any):
        import viser

        gui = server.gui
        self.readout = gui.add_html(range_html(None, None))
        series = (
            viser.uplot.Series(label="range (cm)"),
            viser.uplot.Series(
                label="P(range)", stroke="#1f77b4", width=2, points={"show": True, "size": 4, "fill": "#1f77b4"}
            ),
            viser.uplot.Series(label="90 % interval", stroke="#1f77b4", width=0, fill="rgba(31,119,180,0.25)"),
        )
        axes = (
            viser.uplot.Axis(label="range (cm)", labelSize=18),
            viser.uplot.Axis(label="P (per bin)", labelSize=18, size=48),
        )
        self.plot = gui.add_uplot(
            (np.array([10.0, 100.0]), np.zeros(2), np.zeros(2)),
            series,
            scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
            axes=axes,
            legend={"show": True, "live": False},
            title="range posterior",
            aspect=1.6,
            visible=False,  # shown once a run with a model set has a posterior
        )

    def update(self, post: dict | None, ranged: bool | None, distance_cm: float | None = None) -> None:
        """Show the latest posterior summary (see `range_text`)."""
        self.readout.content = range_html(post, ranged, distance_cm)
        rp = (post or {}).get("range_posterior") if ranged else None
        if not rp:
            if self.plot.visible and not ranged:
                self.plot.visible = False
            return
        self.plot.data = posterior_series(rp, post.get("range_interval_cm") if post else None)
        if not self.plot.visible:
            self.plot.visible = True
