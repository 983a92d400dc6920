"""2D response map from a raster: what the 1D axis model misses, over (yaw offset, pitch offset).

The map stores, at each measured raster point, the residual ``measured mean - 1D model`` (counts) at its
detector-frame offsets, and interpolates it over the raster's own pose grid (`geometry.raster_coords`
maps detector offsets back to it: a raster of poses is a grid there, not in detector offsets):
bilinearly when the poses form a full rectangular grid (each row/column snapped to its
mean offset, tolerating measured-pose jitter up to a quarter step), otherwise piecewise-linearly over a
Delaunay triangulation of the scattered points. (A Delaunay split of a square grid is ambiguous: either
diagonal is valid, so grids get the unique, symmetric bilinear rule.) Adding it to the 1D model reproduces the measured
raster, oblique anomalies included, and leaves the smooth main lobe to the fitted curves (which
interpolate a lobe's sharp peak better than any 4.2° grid could). Outside the convex hull of the raster
the residual is 0: the model falls back to the 1D separable/elliptical model.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import LinearNDInterpolator, RegularGridInterpolator
from scipy.spatial import Delaunay, QhullError, cKDTree

from .geometry import raster_coords


class ResponseMap:
    """Residual brightness map (counts) over detector offsets (degrees), zero outside the measured region."""

    def __init__(
        self,
        dyaw: np.ndarray,
        dpitch: np.ndarray,
        residual: np.ndarray,
        mean: np.ndarray | None = None,
        n: np.ndarray | None = None,
    ):
        dyaw = np.asarray(dyaw, float).ravel()
        dpitch = np.asarray(dpitch, float).ravel()
        residual = np.asarray(residual, float).ravel()
        mean = np.full(len(residual), np.nan) if mean is None else np.asarray(mean, float).ravel()
        n = np.ones(len(residual), dtype=int) if n is None else np.asarray(n, int).ravel()
        if not (len(dyaw) == len(dpitch) == len(residual) == len(mean) == len(n)):
            raise ValueError("raster map arrays differ in length")
        if not np.isfinite(np.concatenate([dyaw, dpitch, residual])).all():
            raise ValueError("raster map has non-finite offsets or residuals")
        # Merge repeated visits of the same pose (within 0.01°), weighting by the readings behind each.
        key = np.round(np.stack([dyaw, dpitch], axis=1) / 0.01).astype(np.int64)
        _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.ravel()
        if len(first) < len(key):
            w = np.bincount(inv, weights=n)

            def avg(v: np.ndarray) -> np.ndarray:
                return np.bincount(inv, weights=v * n) / w

            dyaw, dpitch, residual, mean = avg(dyaw), avg(dpitch), avg(residual), avg(np.nan_to_num(mean, nan=0.0))
            n = w.astype(int)
        self.dyaw, self.dpitch, self.residual, self.mean, self.n = dyaw, dpitch, residual, mean, n
        if len(self.dyaw) < 3:
            raise ValueError(f"raster map needs at least 3 distinct poses, got {len(self.dyaw)}")
        gy, gp = raster_coords(self.dyaw, self.dpitch)  # where the raster's poses form a grid
        self._grid = _as_grid(gy, gp, self.residual)
        self._interp: RegularGridInterpolator | LinearNDInterpolator
        self._tri: Delaunay | None
        if self._grid is not None:
            ay, ap, g = self._grid
            self._interp = RegularGridInterpolator((ay, ap), g, method="linear", bounds_error=False, fill_value=np.nan)
            self._tri = None
        else:
            try:
                self._tri = Delaunay(np.stack([gy, gp], axis=1))
            except QhullError as e:
                raise ValueError(
                    f"raster poses do not span an area (all on a line?): {str(e).splitlines()[0]}"
                ) from None
            self._interp = LinearNDInterpolator(self._tri, self.residual, fill_value=np.nan)

    @property
    def interpolation(self) -> str:
        """``bilinear`` (poses form a full rectangular grid, snapped to its row/column means) or ``delaunay``."""
        return "bilinear" if self._grid is not None else "delaunay"

    def __len__(self) -> int:
        return len(self.dyaw)

    def inside(self, dyaw: np.ndarray | float, dpitch: np.ndarray | float) -> np.ndarray:
        """True where an offset (degrees) lies inside the measured region (convex hull of the raster)."""
        dy, dp = np.broadcast_arrays(*raster_coords(dyaw, dpitch))
        if self._grid is not None:
            ay, ap, _ = self._grid
            return (dy >= ay[0]) & (dy <= ay[-1]) & (dp >= ap[0]) & (dp <= ap[-1])
        assert self._tri is not None  # triangulated whenever the poses are not a grid
        return (self._tri.find_simplex(np.stack([dy.ravel(), dp.ravel()], axis=1)) >= 0).reshape(dy.shape)

    def __call__(self, dyaw: np.ndarray | float, dpitch: np.ndarray | float) -> np.ndarray:
        """Interpolated residual (counts) at offsets (degrees); 0 outside the measured region."""
        dy, dp = np.broadcast_arrays(*raster_coords(dyaw, dpitch))
        r = self._interp(np.stack([dy.ravel(), dp.ravel()], axis=1)).reshape(dy.shape)
        return np.nan_to_num(r, nan=0.0)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(yaw_min, yaw_max, pitch_min, pitch_max) of the measured offsets, degrees."""
        return (float(self.dyaw.min()), float(self.dyaw.max()), float(self.dpitch.min()), float(self.dpitch.max()))

    def to_dict(self) -> dict:
        r = lambda a: [float(v) for v in a]  # noqa: E731
        how = {
            "bilinear": "bilinear on the raster grid (poses snapped to row/column means); residual 0 outside it",
            "delaunay": "linear on Delaunay triangles of the measured offsets; residual 0 outside their hull",
        }[self.interpolation]
        return {
            "interpolation": how,
            "value": "residual_counts = measured mean - 1D model",
            "n_points": len(self),
            "extent_deg": list(self.extent),
            "yaw_offset_deg": r(self.dyaw),
            "pitch_offset_deg": r(self.dpitch),
            "mean_counts": r(self.mean),
            "residual_counts": r(self.residual),
            "n_samples": [int(v) for v in self.n],
        }

    @classmethod
    def from_dict(cls, d: dict) -> ResponseMap:
        return cls(
            d["yaw_offset_deg"], d["pitch_offset_deg"], d["residual_counts"], d.get("mean_counts"), d.get("n_samples")
        )


def checkerboard_errors(dyaw: np.ndarray, dpitch: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """2-fold checkerboard cross-validation of a residual map: per point, residual minus its prediction
    from the other half (counts); NaN where a point lies outside the other half's hull.

    The grid step is the median nearest-neighbour distance. Each held-out point is interpolated from
    neighbours one diagonal (√2 steps) away instead of at most one step, so this overestimates the full
    map's error between points: a conservative figure. It includes the measured means' own noise.
    """
    dyaw, dpitch = np.asarray(dyaw, float), np.asarray(dpitch, float)
    xy = np.stack(raster_coords(dyaw, dpitch), axis=1)  # the parity of the raster's pose grid
    residual = np.asarray(residual, float)
    out = np.full(len(xy), np.nan)
    if len(xy) < 8:
        return out
    d = np.asarray(cKDTree(xy).query(xy, k=2)[0])  # (N, 2): each point itself, then its nearest neighbour
    step = float(np.median(d[:, 1]))
    if not step > 0:
        return out
    parity = (np.round(xy[:, 0] / step).astype(int) + np.round(xy[:, 1] / step).astype(int)) % 2 == 0
    for half in (parity, ~parity):
        test = ~half
        if half.sum() < 3 or not test.any():
            continue
        try:
            m = ResponseMap(dyaw[half], dpitch[half], residual[half])
        except ValueError:
            continue
        pred = np.where(m.inside(dyaw[test], dpitch[test]), m(dyaw[test], dpitch[test]), np.nan)
        out[test] = residual[test] - pred
    return out


def _cluster_axis(v: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Group 1D coordinates into rows separated by ~``step``: (row index per value, row means) or None."""
    order = np.argsort(v)
    vs = v[order]
    breaks = np.diff(vs) > 0.5 * step
    idx_sorted = np.concatenate([[0], np.cumsum(breaks)])
    idx = np.empty(len(v), dtype=int)
    idx[order] = idx_sorted
    means = np.bincount(idx, weights=v) / np.bincount(idx)
    spread = np.max(np.abs(v - means[idx]))
    if spread > 0.25 * step:
        return None
    return idx, means


def _as_grid(dy: np.ndarray, dp: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """If the points fill a rectangular grid exactly once per node, return (yaw axis, pitch axis, grid)."""
    if len(dy) < 4:
        return None
    pts = np.stack([dy, dp], axis=1)
    d = np.asarray(cKDTree(pts).query(pts, k=2)[0])  # (N, 2): each point itself, then its nearest neighbour
    step = float(np.median(d[:, 1]))
    if not step > 0:
        return None
    cy, cp = _cluster_axis(dy, step), _cluster_axis(dp, step)
    if cy is None or cp is None:
        return None
    (iy, ay), (ip, ap) = cy, cp
    if len(ay) < 2 or len(ap) < 2 or len(ay) * len(ap) != len(dy):
        return None
    grid = np.full((len(ay), len(ap)), np.nan)
    grid[iy, ip] = values
    if np.isnan(grid).any():
        return None
    return ay, ap, grid
