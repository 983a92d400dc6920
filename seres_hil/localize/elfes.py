"""Elfes' occupancy-style update (paper, section 3.2), applied to the source-direction grid.

Each reading gives a reading-probability map R in [0, 1], and every cell is updated by Eq. (7):

    P(cell) <- P(cell) + R(cell) - P(cell) * R(cell)        (= 1 - (1 - P)(1 - R))

so P only grows and, from a uniform prior p0, P_n = 1 - (1 - p0) * prod_i (1 - R_i). The prior
therefore changes the levels but not the ranking of cells (nor the peak) for any p0 < 1. The default
p0 = 0 makes P the probability that at least one reading "pointed at" the cell; 0.5 is the classic
occupancy-grid "unknown".

The reading probability (inverse sensor model)
----------------------------------------------
R is the probability that the source lies in the cell given this reading alone, from a uniform prior
over the grid: the paper's ring/peak/valley likelihood (`bayes.ring_likelihood`) normalized to unit
mass, R = L / sum(L). Its maximum is below 1 and says how informative the reading is: about 1 / (the
number of cells the reading allows), e.g. ~0.02 for a ring of 50 cells, ~0.002 for an out-of-range
valley, ~0.1 for a saturated blob. An earlier version divided L by its maximum instead, so every
reading put R = 1 on some cell: that pinned P = 1 there for good, the peak was tied in every trial
(146 cells at the median over the ±50° workspace) and the lowest flat index won: cell (0,0) in 70 % of
the trials. With unit-mass R the readings add up (for small R, P ~ sum_i R_i: a vote of the readings'
posteriors) and the peak is where the rings agree.

Ties are reported: ``info["peak_ties"]`` (and `peak_ties` for batches) is the number of cells whose P
equals the peak's to 1e-12 relative; 1 means the peak cell is unique. Out-of-range readings spread R
over large oblique regions, so the map concentrates slowly: the paper's trial E-a had not converged
after four readings.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from seres_hil.grid import Grid
from seres_hil.localize.bayes import (
    TIE_RTOL,
    _grid_result,
    _poses_counts,
    credible_region,
    peak_cell,
    peak_ties,
    posterior_mean,
    ring_likelihood,
    saw_light,
)
from seres_hil.localize.result import GridBatchResult, GridResult
from seres_hil.localize.validate import check_readings

__all__ = ["reading_probability", "elfes_update", "elfes", "elfes_batch", "peak_ties", "TIE_RTOL"]

#: Cells whose value is within this relative distance of the peak are tied with it.


def reading_probability(grid: Grid, pose_deg: ArrayLike, counts: ArrayLike, model: Any, **ring_opts: Any) -> np.ndarray:
    """P(source in cell | this reading alone), uniform prior: the ring likelihood at unit mass.

    Args:
        grid: cell grid; pose_deg: (..., 2) detector pose, degrees; counts: (...) readings, ADC counts.
        model: SensorModel-like; **ring_opts: passed to `ring_likelihood` (sigma_deg, oor_axes, ...).
    Returns:
        (..., n_yaw, n_pitch) map, each summing to 1 (so its maximum is below 1 unless a single cell
        holds all the likelihood).
    """
    lik = np.asarray(ring_likelihood(grid, pose_deg, check_readings(counts), model, **ring_opts), dtype=float)
    tot = lik.sum(axis=(-2, -1), keepdims=True)
    return lik / np.where(tot > 0, tot, 1.0)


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
        poses_deg: (R, 2) detector poses, degrees; counts: (R,) readings, ADC counts (finite, >= 0).
        model: SensorModel-like.
        grid: cell grid (default the paper's 24 x 24).
        prior: starting P(cell), a constant in [0, 1) or an (n_yaw, n_pitch) map (default 0).
        credible_mass: the credible region is computed on the final map normalized to unit mass.
        **ring_opts: passed to `ring_likelihood` (sigma_deg, oor_axes, ...).
    Returns:
        `GridResult` ("elfes"); ``beliefs`` holds P after every reading (not normalized),
        ``peak_cells`` the peak after every reading, ``info["peak_ties"]`` the number of cells tied
        at the final peak (1: unique).
    """
    grid = grid or Grid()
    poses, c = _poses_counts(poses_deg, check_readings(counts))
    p = np.array(np.broadcast_to(np.asarray(prior, dtype=float), grid.shape))
    if np.any((p < 0) | (p > 1)):
        raise ValueError("prior must lie in [0, 1]")
    maps = np.empty((len(c),) + grid.shape)
    for i in range(len(c)):
        r = reading_probability(grid, poses[i], c[i], model, **ring_opts)
        p = elfes_update(p, r, out=maps[i])
    info = {
        "prior": prior if np.isscalar(prior) else "map",
        **{k: v for k, v in ring_opts.items() if np.isscalar(v)},
        "peak_ties": peak_ties(maps[-1]) if len(c) else grid.n_cells,
    }
    return _grid_result("elfes", grid, maps, credible_mass, info, bool(saw_light(c, model)))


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
    """T independent Elfes runs: poses (T, R, 2) or (R, 2), counts (T, R). See `elfes`.

    The ties at each trial's final peak: ``peak_ties(result.belief)``."""
    grid = grid or Grid()
    c = check_readings(counts)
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
    return GridBatchResult(
        grid, p, peaks, posterior_mean(p, grid), n, credible_mass, np.asarray(saw_light(c, model), dtype=bool)
    )
