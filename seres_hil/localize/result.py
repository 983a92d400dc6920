"""Result containers of the localizers (plain data; no behaviour beyond small conveniences)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from seres_hil.grid import Grid

__all__ = ["EIMResult", "EIMBatchResult", "EIMLsqBatchResult", "GridResult", "GridBatchResult"]


@dataclass(frozen=True)
class EIMResult:
    """Outcome of one elliptical-intersection (or least-squares ellipse) localization.

    Attributes:
        method: "eim" or "eim-lsq".
        ellipses: (N, 4) rows (h, k, a, b), degrees: centre yaw/pitch (the pose) and semi-axes.
        out_of_range: (N,) bool, the reading was <= model.floor_counts (substitute axes used).
        intersections: (M, 2) (yaw, pitch) of all verified pairwise intersections, degrees.
        pair_index: (M, 2) int, the two sample indices whose ellipses produced each intersection.
        cluster: (K, 2) the intersections kept by the clustering step, degrees.
        estimate_deg: (2,) estimated source direction (yaw, pitch), degrees, or None.
        status: "ok" or "insufficient" (fewer than 3 intersections / not enough usable samples).
        info: extra diagnostics (solver, degenerate pairs, optimizer cost, ...).
    """

    method: str
    ellipses: np.ndarray
    out_of_range: np.ndarray
    intersections: np.ndarray
    pair_index: np.ndarray
    cluster: np.ndarray
    estimate_deg: np.ndarray | None
    status: str
    info: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True)
class EIMBatchResult:
    """Vectorized EIM over T independent sample sets.

    Attributes:
        estimate_deg: (T, 2) degrees; NaN where status is insufficient.
        ok: (T,) bool.
        n_intersections: (T,) int.
        intersections: (T, M, 2) degrees, NaN-padded (M = 4 * number of pairs).
        valid: (T, M) bool, which slots of `intersections` hold a real intersection.
        kept: (T, M) bool, slots kept by the clustering step.
    """

    estimate_deg: np.ndarray
    ok: np.ndarray
    n_intersections: np.ndarray
    intersections: np.ndarray
    valid: np.ndarray
    kept: np.ndarray


@dataclass(frozen=True)
class EIMLsqBatchResult:
    """Least-squares EIM over T independent sample sets (`eim_lsq.eim_lsq_batch`).

    Attributes:
        estimate_deg: (T, 2) degrees; NaN where not ok.
        ok: (T,) bool (enough usable readings).
        cost: (T,) half the sum of squared residuals, deg^2.
        residuals_deg: (T, N) signed distance of the estimate to each ellipse, degrees.
        rms_deg: (T,) their rms, degrees.
        iterations: (T,) Levenberg-Marquardt iterations over all starts.
    """

    estimate_deg: np.ndarray
    ok: np.ndarray
    cost: np.ndarray
    residuals_deg: np.ndarray
    rms_deg: np.ndarray
    iterations: np.ndarray


@dataclass(frozen=True)
class GridResult:
    """Outcome of a grid localizer (Bayes or Elfes) over R readings.

    Attributes:
        method: "bayes-ring", "bayes-forward" or "elfes".
        grid: the cell grid.
        beliefs: (R, n_yaw, n_pitch) the map after every reading. For Bayes a normalized posterior;
            for Elfes the occupancy-style map P(cell) in [0, 1] (not normalized).
        peak_cells: (R, 2) int, argmax cell after every reading.
        mean_deg: (2,) mean (yaw, pitch) of the final map normalized to unit mass, degrees.
        credible_mask: (n_yaw, n_pitch) bool, smallest set of cells holding `credible_mass` of the
            final (normalized) map.
        credible_cells: number of cells in that set.
        credible_mass: the mass level, e.g. 0.9.
        status: "ok"; "not-found" when no reading rose above the model's out-of-range floor (the map
            holds only exclusions, its peak is where the probing was thinnest); "tied" when the final map's peak is shared by several cells (no reading singled
            one out, e.g. none saw the beacon: `peak_cell` is then the lowest index, a guess, and
            `trials`/`evaluate` name no cell); "empty" if no reading was given.
    """

    method: str
    grid: Grid
    beliefs: np.ndarray
    peak_cells: np.ndarray
    mean_deg: np.ndarray
    credible_mask: np.ndarray
    credible_cells: int
    credible_mass: float
    status: str = "ok"
    info: dict = field(default_factory=dict)

    @property
    def belief(self) -> np.ndarray:
        """The final map, (n_yaw, n_pitch)."""
        return self.beliefs[-1]

    @property
    def peak_cell(self) -> tuple[int, int]:
        """Argmax cell of the final map."""
        return int(self.peak_cells[-1, 0]), int(self.peak_cells[-1, 1])

    @property
    def estimate_deg(self) -> np.ndarray:
        """Centre of the peak cell, (yaw, pitch) degrees (the paper reports the peak cell)."""
        return np.array(self.grid.cell_to_deg(*self.peak_cell))

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True)
class GridBatchResult:
    """Grid localizer run over T trials at once.

    Attributes:
        belief: (T, n_yaw, n_pitch) final maps.
        peak_cells: (T, R, 2) int, argmax cell of every trial after every reading.
        mean_deg: (T, 2) degrees, mean of the final (normalized) maps.
        credible_cells: (T,) int, cells in the smallest `credible_mass` region of the final maps.
        seen: (T,) bool, some reading of the trial rose above the model's out-of-range floor; a trial
            without one names no cell (`evaluate` counts it as not found).
    """

    grid: Grid
    belief: np.ndarray
    peak_cells: np.ndarray
    mean_deg: np.ndarray
    credible_cells: np.ndarray
    credible_mass: float
    seen: np.ndarray | None = None  # (T,) bool: some reading rose above the floor (None: not recorded)

    @property
    def peak_cell(self) -> np.ndarray:
        """(T, 2) final peak cells."""
        return self.peak_cells[:, -1, :]
