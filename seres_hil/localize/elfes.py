"""Elfes' occupancy-style update (paper, section 3.2), applied to the source-direction grid.

Each reading gives a reading-probability map R in [0, 1]: the paper's ring/peak/valley map
(`bayes.ring_likelihood`) divided by its maximum. Every cell is then updated by Eq. (7):

    P(cell) <- P(cell) + R(cell) - P(cell) * R(cell)        (= 1 - (1 - P)(1 - R))

so P only grows and, from a uniform prior p0, P_n = 1 - (1 - p0) * prod_i (1 - R_i). The prior
therefore changes the levels but not the ranking of cells (nor the peak) for any p0 < 1. The default
p0 = 0 makes P the probability that at least one reading "pointed at" the cell; 0.5 is the classic
occupancy-grid "unknown". Out-of-range readings have R ~ 1 far from the pose, so they raise large
oblique regions together, and the map concentrates slowly: the paper's trial E-a had not converged
after four readings.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from seres_hil.grid import Grid
from seres_hil.localize.bayes import (
    _grid_result,
    _poses_counts,
    credible_region,
    peak_cell,
    posterior_mean,
    ring_likelihood,
)
from seres_hil.localize.result import GridBatchResult, GridResult

__all__ = ["reading_probability", "elfes_update", "elfes", "elfes_batch"]


def reading_probability(grid: Grid, pose_deg: ArrayLike, counts: ArrayLike, model: Any,
                        **ring_opts: Any) -> np.ndarray:
    """The ring-likelihood map of a reading scaled to [0, 1] (max 1), shape (..., ny, np)."""
    lik = np.asarray(ring_likelihood(grid, pose_deg, counts, model, **ring_opts), dtype=float)
    mx = lik.max(axis=(-2, -1), keepdims=True)
    return lik / np.where(mx > 0, mx, 1.0)


def elfes_update(p: np.ndarray, r: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Eq. (7): P + R - P * R, elementwise (values in [0, 1]); `out` may be `p` (in place).

    Evaluated as 1 - (1 - P)(1 - R), which is the same number and safe in place."""
    q = np.subtract(1.0, p, out=out)
    q *= 1.0 - np.asarray(r)
    np.subtract(1.0, q, out=q)
    return q


def elfes(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    grid: Grid | None = None,
    prior: float | np.ndarray = 0.0,
    credible_mass: float = 0.9,
    **ring_opts: Any,
) -> GridResult:
    """Elfes' method over R readings.

    Args:
        poses_deg: (R, 2) detector poses, degrees; counts: (R,) readings, ADC counts.
        model: SensorModel-like.
        grid: cell grid (default the paper's 24 x 24).
        prior: starting P(cell), a constant in [0, 1) or an (n_yaw, n_pitch) map (default 0).
        credible_mass: the credible region is computed on the final map normalized to unit mass.
        **ring_opts: passed to `ring_likelihood` (sigma_deg, oor_axes, ...).
    Returns:
        `GridResult` ("elfes"); ``beliefs`` holds P after every reading (not normalized),
        ``peak_cells`` the peak after every reading.
    """
    grid = grid or Grid()
    poses, c = _poses_counts(poses_deg, counts)
    p = np.array(np.broadcast_to(np.asarray(prior, dtype=float), grid.shape))
    if np.any((p < 0) | (p > 1)):
        raise ValueError("prior must lie in [0, 1]")
    maps = np.empty((len(c),) + grid.shape)
    for i in range(len(c)):
        r = reading_probability(grid, poses[i], c[i], model, **ring_opts)
        p = elfes_update(p, r, out=maps[i])
    info = {"prior": prior if np.isscalar(prior) else "map",
            **{k: v for k, v in ring_opts.items() if np.isscalar(v)}}
    return _grid_result("elfes", grid, maps, credible_mass, info)


def elfes_batch(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    grid: Grid | None = None,
    prior: float = 0.0,
    credible_mass: float = 0.9,
    **ring_opts: Any,
) -> GridBatchResult:
    """T independent Elfes runs: poses (T, R, 2) or (R, 2), counts (T, R). See `elfes`."""
    grid = grid or Grid()
    c = np.asarray(counts, dtype=float)
    if c.ndim != 2:
        raise ValueError("counts must be (T, R)")
    T, R = c.shape
    poses = np.broadcast_to(np.asarray(poses_deg, dtype=float), (T, R, 2))
    p = np.full((T,) + grid.shape, float(prior))
    peaks = np.empty((T, R, 2), dtype=np.intp)
    for i in range(R):
        r = reading_probability(grid, poses[:, i], c[:, i], model, **ring_opts)
        elfes_update(p, r, out=p)
        peaks[:, i] = peak_cell(p)
    _, n = credible_region(p, credible_mass)
    return GridBatchResult(grid, p, peaks, posterior_mean(p, grid), n, credible_mass)
