"""The sequential localizer's belief: update it reading by reading and summarize it (pure math).

The state is the beacon's direction on the fine grid (`active.fine_grid`, 1.4° cells) plus one more
hypothesis, *no beacon in view*, with prior mass `P_NONE_PRIOR`. Under that hypothesis every reading
is the model's far-field level. Without it, readings that see nothing would push the posterior onto
the least-probed cells; with it, they raise P(none) instead, and a run that never sees light ends
``not-found`` without naming a cell.

Beliefs are kept as log-probabilities, batched over leading axes (T trials at once), so a Monte Carlo
run updates every trial in one call.

Summary (`summarize`), of the direction posterior given a beacon in view:
    * ``peak_cell``: the most probable cell of the paper's 24 x 24 grid (fine cells summed 3 x 3);
    * ``estimate_deg``: the posterior mean over the connected part of the 90 % region that holds the
      most probable fine cell;
    * ``credible90``: the smallest set of fine cells holding 90 % of the mass, its area (deg² in the
      yaw/pitch chart) and the convex hull of its main part's cell corners;
    * ``status``: ``not-found`` when P(none) > 0.5; ``ambiguous`` when the 90 % region falls into two
      or more parts each holding at least `MODE_MASS` of the mass (more than one mode), or is wider
      than `AMBIGUOUS_AREA_DEG2` (a ring or a smear names no place yet); else ``localized``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import ndimage
from scipy.special import logsumexp

from seres_hil.grid import Grid
from seres_hil.localize.bayes import credible_region
from seres_hil.localize.reading import (
    expected_counts,
    far_field_counts,
    log_likelihood,
    reading_variance,
    variance_on_grid,
)
from seres_hil.localize.validate import check_readings

__all__ = [
    "P_NONE_PRIOR",
    "MODE_MASS",
    "WORKSPACE_DEG",
    "Belief",
    "summarize",
    "paper_cells",
    "workspace_mask",
    "region_polygon",
]

#: Prior probability that no beacon is in view.
P_NONE_PRIOR = 0.1
#: Half width of the workspace, degrees: the prior puts the beacon inside it.
WORKSPACE_DEG = 50.0
#: A 90 % region wider than this (deg², about six paper cells) names no place: ``ambiguous``.
AMBIGUOUS_AREA_DEG2 = 100.0
#: A part of the 90 % region counts as a mode when it holds at least this much of the mass.
MODE_MASS = 0.05
_EIGHT = np.ones((3, 3), dtype=bool)


class Belief:
    """Log-posterior over the fine grid's cells and "no beacon", for T trials (T = () for one).

    Attributes:
        grid: the direction grid.
        log_cells: (*T, n_yaw, n_pitch) log P(cell, beacon in view).
        log_none: (*T,) log P(no beacon in view).
        pose_sigma_deg: the pose blur of the update, degrees (None: the model's, see
            `seres_hil.localize.reading.pose_sigma_of`).
    """

    def __init__(
        self, grid: Grid, trials: int | None = None, p_none: float = P_NONE_PRIOR, pose_sigma_deg: float | None = None
    ):
        lead = () if trials is None else (int(trials),)
        self.grid = grid
        self.pose_sigma_deg = pose_sigma_deg
        inside = workspace_mask(grid)
        prior = np.where(inside, math.log((1.0 - p_none) / inside.sum()), -np.inf)
        self.log_cells = np.array(np.broadcast_to(prior, lead + grid.shape))
        self.log_none = np.full(lead, math.log(p_none))

    @property
    def p_none(self) -> np.ndarray:
        """P(no beacon in view), (*T,)."""
        return np.exp(self.log_none)

    @property
    def cells(self) -> np.ndarray:
        """P(cell, beacon in view), (*T, n_yaw, n_pitch): sums to 1 - p_none."""
        return np.exp(self.log_cells)

    def update(
        self, model: Any, pose_deg: ArrayLike, counts: ArrayLike, samples: int, mu: np.ndarray | None = None
    ) -> None:
        """Bayes update with readings (mean of ``samples`` ADC samples, counts) at poses (degrees).

        ``pose_deg`` is (*T, 2) and ``counts`` (*T,): one reading per trial. ``mu``: the expected counts
        at those poses on the grid (*T, n_yaw, n_pitch) when the caller has them (a pose of the policy's
        table), else computed. Raises ValueError for a NaN, infinite or negative reading.
        """
        c = check_readings(counts)
        g = self.grid
        if mu is None:
            mu, var = expected_counts(
                model, pose_deg, g.yaw_deg, g.pitch_deg, g.cell_deg, samples, pose_sigma_deg=self.pose_sigma_deg
            )
        else:
            var = variance_on_grid(model, mu, g.cell_deg, samples, self.pose_sigma_deg)
        ex = (...,) + (None, None)
        adc_max = float(model.adc_max)
        self.log_cells = self.log_cells + log_likelihood(c[ex], mu, var, samples, adc_max)
        mn = far_field_counts(model)
        self.log_none = self.log_none + log_likelihood(c, mn, reading_variance(model, mn, samples), samples, adc_max)
        tot = np.logaddexp(logsumexp(self.log_cells, axis=(-2, -1)), self.log_none)
        self.log_cells = self.log_cells - np.asarray(tot)[ex]
        self.log_none = self.log_none - tot


def workspace_mask(grid: Grid, limit_deg: float = WORKSPACE_DEG) -> np.ndarray:
    """(n_yaw, n_pitch) bool: the cells whose centre lies in the ±limit workspace (with half a cell to
    spare); the prior gives the others no mass."""
    lim = limit_deg + grid.cell_deg / 2
    return (np.abs(grid.yaw_deg) <= lim) & (np.abs(grid.pitch_deg) <= lim)


def paper_cells(fine: Grid, paper: Grid | None = None) -> np.ndarray:
    """(n_yaw, n_pitch, 2) the paper-grid cell of every fine cell's centre (clipped to the paper grid)."""
    paper = paper or Grid()
    iy, ip = paper.deg_to_cell(fine.yaw_deg, fine.pitch_deg)
    return np.stack([iy, ip], axis=-1)


def summarize(cells: np.ndarray, p_none: float, grid: Grid, paper: Grid | None = None, mass: float = 0.9) -> dict:
    """The result of one sequential trial from its final belief (see the module docstring).

    Args:
        cells: (n_yaw, n_pitch) P(cell, beacon in view) on ``grid``.
        p_none: P(no beacon in view).
        grid: the fine grid; paper: the grid of ``peak_cell`` (default the paper's 24 x 24).
    Returns:
        JSON-ready dict: status, peak_cell, estimate_deg, p_peak, p_none, credible90 {area_deg2,
        polygon, parts, cells}, modes.
    """
    paper = paper or Grid()
    b = np.asarray(cells, dtype=float)
    inview = float(b.sum())
    cond = b / inview if inview > 0 else np.full(b.shape, 1.0 / b.size)
    mask, n = credible_region(cond, mass)
    labels, nparts = ndimage.label(mask, structure=_EIGHT)
    part_mass = ndimage.sum(cond, labels, index=np.arange(1, nparts + 1)) if nparts else np.zeros(0)
    modes = int((part_mass >= MODE_MASS).sum())
    fine_peak = np.unravel_index(int(np.argmax(cond)), cond.shape)
    main = labels == labels[fine_peak]
    w = cond * main
    est = np.array([(w * grid.yaw_deg).sum(), (w * grid.pitch_deg).sum()]) / w.sum()
    pc = paper_cells(grid, paper)
    pmap = np.zeros(paper.shape)
    np.add.at(pmap, (pc[..., 0].ravel(), pc[..., 1].ravel()), b.ravel())
    flat = int(np.argmax(pmap))
    peak = (flat // paper.n_pitch, flat % paper.n_pitch)
    ties = int((pmap >= pmap.max() * (1 - 1e-9)).sum())
    if p_none > 0.5:
        status = "not-found"
    elif modes >= 2 or n * grid.cell_deg**2 > AMBIGUOUS_AREA_DEG2:
        status = "ambiguous"
    else:
        status = "localized"
    found = status != "not-found"
    return {
        "status": status,
        "peak_cell": [int(peak[0]), int(peak[1])] if found else None,
        "estimate_deg": [round(float(est[0]), 3), round(float(est[1]), 3)] if found else None,
        "p_peak": round(float(pmap[peak]), 6) if found else None,
        "p_none": round(float(p_none), 6),
        "peak_ties": ties,
        "modes": modes,
        "credible90": {
            "area_deg2": round(float(n * grid.cell_deg**2), 3),
            "polygon": region_polygon(main, grid),
            "parts": int(nparts),
            "cells": int(n),
        },
    }


def region_polygon(mask: np.ndarray, grid: Grid) -> list[list[float]]:
    """Convex hull (counter-clockwise [yaw, pitch] degrees) of the corners of the cells in mask."""
    from scipy.spatial import ConvexHull, QhullError

    iy, ip = np.nonzero(mask)
    h = grid.cell_deg / 2
    y = grid.yaw_centres[iy]
    p = grid.pitch_centres[ip]
    pts = np.concatenate([np.stack([y + sy * h, p + sp * h], axis=1) for sy in (-1, 1) for sp in (-1, 1)])
    pts = np.unique(np.round(pts, 6), axis=0)
    try:
        verts = pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):
        verts = pts
    return [[round(float(a), 3), round(float(b), 3)] for a, b in verts]
