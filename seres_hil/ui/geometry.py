"""Pure geometry and colour for the dashboard's workspace view (arrays in, arrays out; no viser, no I/O).

The orientation workspace (paper, Fig. 2b) is the 100° × 100° section of the sphere of directions around
the detector, mapped onto the 24 × 24 grid of 4.2° cells. A direction (yaw θ, pitch φ) in degrees is drawn

* ``"sphere"``: on the unit sphere, ``(cos φ cos θ, cos φ sin θ, sin φ)`` — the detector sits at the origin
  and looks along +x; +yaw (east) is +y, +pitch (up) is +z. The camera looks at the section from outside
  (from +x), so east is on the right and up is up, as on the flat map;
* ``"flat"``: on the plane x = 1 tangent at (0°, 0°), with y = θ and z = φ in radians (an equirectangular
  map of the same section).

``lift`` moves a drawing toward the viewer (radially on the sphere, along +x on the plane) so that grid
lines and markers sit above the heat map.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

View = Literal["sphere", "flat"]
RADIUS = 1.0

# matplotlib's viridis at 9 stops (0, 1/8, ..., 1), sRGB 0..255
_VIRIDIS = np.array([[68, 1, 84], [71, 45, 123], [59, 82, 139], [44, 114, 142], [33, 145, 140],
                     [40, 174, 128], [94, 201, 98], [173, 220, 48], [253, 231, 37]], dtype=float)


def project(yaw_deg: np.ndarray | float, pitch_deg: np.ndarray | float, view: View = "sphere",
            lift: float = 0.0) -> np.ndarray:
    """Scene coordinates (..., 3) of directions (degrees) in the given view."""
    y = np.radians(np.asarray(yaw_deg, dtype=float))
    p = np.radians(np.asarray(pitch_deg, dtype=float))
    y, p = np.broadcast_arrays(y, p)
    if view == "sphere":
        r = RADIUS + lift
        return np.stack([r * np.cos(p) * np.cos(y), r * np.cos(p) * np.sin(y), r * np.sin(p)], axis=-1)
    if view == "flat":
        return np.stack([np.full(y.shape, RADIUS + lift), RADIUS * y, RADIUS * p], axis=-1)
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


def grid_lines(values_deg: np.ndarray, span_deg: tuple[float, float], view: View, lift: float,
               step_deg: float = 1.0) -> np.ndarray:
    """Segments of the lines yaw = v and pitch = v for each v, drawn across ``span_deg`` (degrees)."""
    lo, hi = span_deg
    n = max(int(math.ceil((hi - lo) / step_deg)), 1) + 1
    t = np.linspace(lo, hi, n)
    segs = []
    for v in np.asarray(values_deg, dtype=float):
        segs.append(polyline_segments(project(np.full_like(t, v), t, view, lift)))  # constant yaw
        segs.append(polyline_segments(project(t, np.full_like(t, v), view, lift)))  # constant pitch
    return _concat(segs)


def ellipse_segments(ellipses: np.ndarray, view: View, lift: float, limit_deg: float,
                     n: int = 96) -> list[np.ndarray]:
    """Segments of each ellipse (h, k, a, b) in degrees, clipped to |yaw|, |pitch| <= ``limit_deg``.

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
        keep = (np.abs(th) <= limit_deg) & (np.abs(ph) <= limit_deg)
        out.append(polyline_segments(project(th, ph, view, lift), keep))
    return out


def cell_tiles(yaw_centres: np.ndarray, pitch_centres: np.ndarray, cell_deg: float, view: View,
               overlap: float = 1.03) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Instance transforms of one square tile per cell, in ``[i_yaw, i_pitch]`` order (row-major).

    The tile mesh is the unit square in the local y-z plane facing +x (see ``TILE_VERTICES``). Returns
    (wxyz (N, 4), positions (N, 3), scales (N, 3)) for ``scene.add_batched_meshes_simple``.
    """
    yy, pp = np.meshgrid(np.asarray(yaw_centres, float), np.asarray(pitch_centres, float), indexing="ij")
    yy, pp = yy.ravel(), pp.ravel()
    pos = project(yy, pp, view)
    w = math.radians(cell_deg) * RADIUS * overlap
    if view == "sphere":
        yr, pr = np.radians(yy), np.radians(pp)
        # R = Rz(yaw) · Ry(−pitch): local x -> the direction, local y -> east, local z -> up (north)
        cz, sz = np.cos(yr / 2), np.sin(yr / 2)
        cy, sy = np.cos(-pr / 2), np.sin(-pr / 2)
        wxyz = np.stack([cz * cy, -sz * sy, cz * sy, sz * cy], axis=1)
        scales = np.stack([np.ones_like(yy), w * np.cos(pr), np.full_like(yy, w)], axis=1)
    else:
        wxyz = np.tile([1.0, 0.0, 0.0, 0.0], (len(yy), 1))
        scales = np.stack([np.ones_like(yy), np.full_like(yy, w), np.full_like(yy, w)], axis=1)
    return wxyz, pos, scales


TILE_VERTICES = np.array([[0, -0.5, -0.5], [0, 0.5, -0.5], [0, 0.5, 0.5], [0, -0.5, 0.5]], dtype=np.float32)
TILE_FACES = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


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


def belief_display(belief: np.ndarray, normalized: bool) -> np.ndarray:
    """Values in [0, 1] to colour a map: a normalized posterior is scaled to its maximum; an Elfes map
    (probabilities per cell, not normalized) is shown as it is."""
    b = np.asarray(belief, dtype=float)
    if normalized:
        m = float(np.nanmax(b)) if b.size else 0.0
        return b / m if m > 0 else np.zeros_like(b)
    return np.clip(b, 0.0, 1.0)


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
