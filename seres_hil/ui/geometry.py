"""Pure geometry and colour for the dashboard's workspace view (arrays in, arrays out; no viser, no I/O).

The orientation workspace (paper, Fig. 2b) is the 100° × 100° section of the sphere of directions around
the detector, mapped onto the 24 × 24 grid of 4.2° cells. A direction (yaw θ, pitch φ) in degrees is drawn

* ``"sphere"``: on the unit sphere, ``(cos φ cos θ, cos φ sin θ, sin φ)`` — the detector sits at the origin
  and looks along +x; +yaw (east) is +y, +pitch (up) is +z. The camera looks at the section from outside
  (from +x), so east is on the right and up is up, as on the flat map;
* ``"flat"``: on the plane x = 1 tangent at (0°, 0°), with y = s·θ and z = s·φ, θ and φ in radians and
  s = ``FLAT_SCALE`` (an equirectangular map of the same section, scaled to fit the same camera view).

``lift`` moves a drawing toward the viewer (radially on the sphere, along +x on the plane) so that grid
lines and markers sit above the heat map.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

View = Literal["sphere", "flat"]
RADIUS = 1.0
FLAT_SCALE = 0.8

# matplotlib's viridis at 9 stops (0, 1/8, ..., 1), sRGB 0..255
_VIRIDIS = np.array(
    [
        [68, 1, 84],
        [71, 45, 123],
        [59, 82, 139],
        [44, 114, 142],
        [33, 145, 140],
        [40, 174, 128],
        [94, 201, 98],
        [173, 220, 48],
        [253, 231, 37],
    ],
    dtype=float,
)


def project(
    yaw_deg: np.ndarray | float, pitch_deg: np.ndarray | float, view: View = "sphere", lift: float = 0.0
) -> np.ndarray:
    """Scene coordinates (..., 3) of directions (degrees) in the given view."""
    y = np.radians(np.asarray(yaw_deg, dtype=float))
    p = np.radians(np.asarray(pitch_deg, dtype=float))
    y, p = np.broadcast_arrays(y, p)
    if view == "sphere":
        r = RADIUS + lift
        return np.stack([r * np.cos(p) * np.cos(y), r * np.cos(p) * np.sin(y), r * np.sin(p)], axis=-1)
    if view == "flat":
        return np.stack([np.full(y.shape, RADIUS + lift), FLAT_SCALE * y, FLAT_SCALE * p], axis=-1)
    raise ValueError(f"view {view!r} is not 'sphere' or 'flat'")


def polyline_segments(points: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) polyline -> (N-1, 2, 3) segments; with ``keep`` (N,) only segments whose both ends are kept."""
    pts = np.asarray(points, dtype=float)
    seg = np.stack([pts[:-1], pts[1:]], axis=1)
    if keep is not None:
        k = np.asarray(keep, dtype=bool)
        seg = seg[k[:-1] & k[1:]]
    return seg


def _concat(segs: list[np.ndarray]) -> np.ndarray:
    segs = [s for s in segs if len(s)]
    return np.concatenate(segs, axis=0) if segs else np.zeros((0, 2, 3))


def grid_lines(
    values_deg: np.ndarray, span_deg: tuple[float, float], view: View, lift: float, step_deg: float = 1.0
) -> np.ndarray:
    """Segments of the lines yaw = v and pitch = v for each v, drawn across ``span_deg`` (degrees)."""
    lo, hi = span_deg
    n = max(int(math.ceil((hi - lo) / step_deg)), 1) + 1
    t = np.linspace(lo, hi, n)
    segs = []
    for v in np.asarray(values_deg, dtype=float):
        segs.append(polyline_segments(project(np.full_like(t, v), t, view, lift)))  # constant yaw
        segs.append(polyline_segments(project(t, np.full_like(t, v), view, lift)))  # constant pitch
    return _concat(segs)


def ellipse_segments(
    ellipses: np.ndarray, view: View, lift: float, extent_deg: tuple[float, float, float, float], n: int = 96
) -> list[np.ndarray]:
    """Segments of each ellipse (h, k, a, b) in degrees, clipped to ``extent_deg``
    (yaw_min, yaw_max, pitch_min, pitch_max, degrees: ``Grid.extent_deg``).

    Returns one (M_i, 2, 3) array per ellipse (empty for a degenerate ellipse with a = b = 0).
    """
    t = np.linspace(0.0, 2.0 * np.pi, n + 1)
    out = []
    for h, k, a, b in np.asarray(ellipses, dtype=float).reshape(-1, 4):
        if not (np.isfinite([h, k, a, b]).all()) or (a <= 0 and b <= 0):
            out.append(np.zeros((0, 2, 3)))
            continue
        th = h + a * np.cos(t)
        ph = k + b * np.sin(t)
        y0, y1, p0, p1 = extent_deg
        keep = (th >= y0) & (th <= y1) & (ph >= p0) & (ph <= p1)
        out.append(polyline_segments(project(th, ph, view, lift), keep))
    return out


def cell_points(
    yaw_centres: np.ndarray, pitch_centres: np.ndarray, cell_deg: float, view: View, sub: int = 4, lift: float = 0.0
) -> tuple[np.ndarray, float]:
    """A heat map as a square-point cloud: ``sub`` × ``sub`` points per cell, cell-major in ``[i_yaw, i_pitch]``
    order (so ``np.repeat(cell_colors, sub * sub, axis=0)`` colours it). Returns (points (N, 3), point size).

    Points are drawn unlit and without tone mapping by viser, so their colours are the map's colours.
    """
    yy, pp = np.meshgrid(np.asarray(yaw_centres, float), np.asarray(pitch_centres, float), indexing="ij")
    f = (np.arange(sub) + 0.5) / sub - 0.5
    fy, fp = np.meshgrid(f, f, indexing="ij")
    ys = (yy.ravel()[:, None] + cell_deg * fy.ravel()[None, :]).ravel()
    ps = (pp.ravel()[:, None] + cell_deg * fp.ravel()[None, :]).ravel()
    size = math.radians(cell_deg) * (RADIUS if view == "sphere" else FLAT_SCALE) / sub * 1.15
    return project(ys, ps, view, lift), size


def colormap(values: np.ndarray) -> np.ndarray:
    """Viridis colours (uint8 (..., 3)) of values in [0, 1] (clipped; NaN -> dark grey)."""
    v = np.asarray(values, dtype=float)
    nan = ~np.isfinite(v)
    x = np.clip(np.where(nan, 0.0, v), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i = np.minimum(x.astype(int), len(_VIRIDIS) - 2)
    f = (x - i)[..., None]
    rgb = _VIRIDIS[i] * (1 - f) + _VIRIDIS[i + 1] * f
    rgb[nan] = (60, 60, 60)
    return np.round(rgb).astype(np.uint8)


def belief_display(belief: np.ndarray, normalized: bool, scale: str = "linear", decades: float = 3.0) -> np.ndarray:
    """Values in [0, 1] to colour a map.

    A normalized posterior (Bayes) is scaled to its maximum; an Elfes map (a probability per cell, not
    normalized) is shown as it is. ``scale="log"`` shows ``decades`` decades below the maximum (or below 1 for
    an unnormalized map), so the rings of a sharply peaked posterior stay visible.
    """
    b = np.asarray(belief, dtype=float)
    top = (float(np.nanmax(b)) if b.size else 0.0) if normalized else 1.0
    if top <= 0:
        return np.zeros_like(b)
    v = np.clip(b / top, 0.0, 1.0)
    if scale == "log":
        with np.errstate(divide="ignore"):
            v = np.clip(1.0 + np.log10(np.maximum(v, 1e-300)) / decades, 0.0, 1.0)
    elif scale != "linear":
        raise ValueError(f"scale {scale!r} is not 'linear' or 'log'")
    return v


def decimate_xy(x: np.ndarray, y: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` (x, y) points for a plot: sorted by x, then averaged in equal-count bins.

    Keeps what a plot of brightness against offset shows (the mean curve) at a bounded cost, however many
    samples a long sweep produced.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    order = np.argsort(x, kind="stable")
    x, y = x[order], y[order]
    if len(x) <= max_points:
        return x, y
    edges = np.linspace(0, len(x), max_points + 1).astype(int)
    sums_x = np.add.reduceat(x, edges[:-1])
    sums_y = np.add.reduceat(y, edges[:-1])
    counts = np.diff(edges)
    return sums_x / counts, sums_y / counts
