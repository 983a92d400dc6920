"""Localizers of the IR source direction: pure math, arrays in, result dataclasses out.

Every method in `METHODS` has the signature

    method(poses_deg (N, 2), counts (N,), model, *, grid=None, **options) -> result

where ``model`` is SensorModel-like (duck-typed; see docs/HELPERS.md) and the result has
``estimate_deg`` ((yaw, pitch) degrees, or None for an EIM result whose status is "insufficient") and
``status``. Methods:

    "eim"            Elliptical Intersection Method, as in the paper (`eim.eim`; the ellipse
                     intersections in `ellipse`, the paper's Newton reference in `newton`)
    "eim-lsq"        least-squares point that best satisfies all sampling ellipses (`eim_lsq.eim_lsq`)
    "bayes-ring"     Bayes grid filter with the paper's ring/peak/valley likelihood (`bayes.bayes_ring`)
    "bayes-forward"  Bayes grid filter with the forward brightness-model likelihood (`bayes.bayes_forward`)
    "elfes"          Elfes' update P + R - P R, R the single-reading posterior (`elfes.elfes`)

Every localizer refuses NaN, infinite or negative readings (`validate.check_readings`).

The functions ``eim``, ``bayes`` and ``elfes`` share their names with their modules, so they are
not re-exported here (``seres_hil.localize.eim`` stays the module): import them from the modules,
e.g. ``from seres_hil.localize.eim import eim``, or use ``METHODS``.

Sampling plans, as data (cells of the paper's 24 x 24 grid):
    PAPER_PLAN_CELLS   the four cells of the discretized methods, in the paper's order.
    EIM_TRIANGLE_CELLS the EIM triangle: the last three, (5,12), (14,6), (14,14). Of the four triangles
        the plan allows it has by far the largest area (635 deg^2 against 370, 141 and 123 for those
        containing the centre cell), so its ellipses cut at wider angles over more of the workspace.
        (14,6) and (14,14) share the same yaw, so that pair is always the equal-yaw-centre case of
        the resultant (handled explicitly in `eim`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from seres_hil.grid import Grid
from seres_hil.localize.bayes import (
    bayes_batch,
    bayes_forward,
    bayes_ring,
    bayes_update,
    credible_region,
    forward_likelihood,
    peak_cell,
    posterior_mean,
    ring_likelihood,
)
from seres_hil.localize.eim import (
    EIM_OPTIONS,
    EXTREME_OOR_AXES,
    PAPER_OOR_AXES,
    cluster_intersections,
    eim_batch,
    eim_ellipses,
    ellipses_from_readings,
)
from seres_hil.localize.eim import eim as _eim
from seres_hil.localize.eim_lsq import eim_lsq, eim_lsq_batch, eim_lsq_ellipses
from seres_hil.localize.elfes import elfes as _elfes
from seres_hil.localize.elfes import elfes_batch, elfes_update, peak_ties, reading_probability
from seres_hil.localize.ellipse import intersect_ellipses, intersect_pairs, resultant_coefficients
from seres_hil.localize.result import EIMBatchResult, EIMLsqBatchResult, EIMResult, GridBatchResult, GridResult
from seres_hil.localize.validate import check_readings

PAPER_PLAN_CELLS: tuple[tuple[int, int], ...] = ((12, 12), (5, 12), (14, 6), (14, 14))
EIM_TRIANGLE_CELLS: tuple[tuple[int, int], ...] = ((5, 12), (14, 6), (14, 14))

METHODS: dict[str, Callable[..., Any]] = {
    "eim": _eim,
    "eim-lsq": eim_lsq,
    "bayes-ring": bayes_ring,
    "bayes-forward": bayes_forward,
    "elfes": _elfes,
}

#: The plan each method uses by default (EIM needs its triangle; the grid methods the four cells).
DEFAULT_PLAN: dict[str, tuple[tuple[int, int], ...]] = {
    "eim": EIM_TRIANGLE_CELLS,
    "eim-lsq": EIM_TRIANGLE_CELLS,
    "bayes-ring": PAPER_PLAN_CELLS,
    "bayes-forward": PAPER_PLAN_CELLS,
    "elfes": PAPER_PLAN_CELLS,
}


def plan_poses_deg(cells, grid: Grid | None = None) -> np.ndarray:
    """Cells -> (N, 2) detector poses (yaw, pitch) in degrees at the cell centres."""
    grid = grid or Grid()
    c = np.asarray(cells, dtype=float).reshape(-1, 2)
    y, p = grid.cell_to_deg(c[:, 0], c[:, 1])
    return np.stack([y, p], axis=1)


__all__ = [
    "METHODS",
    "DEFAULT_PLAN",
    "PAPER_PLAN_CELLS",
    "EIM_TRIANGLE_CELLS",
    "PAPER_OOR_AXES",
    "EXTREME_OOR_AXES",
    "plan_poses_deg",
    "EIMResult",
    "EIMBatchResult",
    "EIMLsqBatchResult",
    "EIM_OPTIONS",
    "check_readings",
    "GridResult",
    "GridBatchResult",
    "eim_ellipses",
    "eim_batch",
    "eim_lsq",
    "eim_lsq_ellipses",
    "eim_lsq_batch",
    "intersect_ellipses",
    "intersect_pairs",
    "resultant_coefficients",
    "cluster_intersections",
    "ellipses_from_readings",
    "bayes_ring",
    "bayes_forward",
    "bayes_batch",
    "bayes_update",
    "ring_likelihood",
    "forward_likelihood",
    "credible_region",
    "peak_cell",
    "posterior_mean",
    "elfes_batch",
    "elfes_update",
    "reading_probability",
    "peak_ties",
]
