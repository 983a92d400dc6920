"""Active localization: choose the next pose by expected information gain (pure math, arrays in and out).

The gain of a candidate pose c is the mutual information between the beacon's cell S (or "no beacon in
view", an explicit hypothesis) and the next reading Y, a mean of n samples (`seres_hil.localize.reading`):

    I(S; Y | c) = H(Y | c) - sum_s P(s) H(Y | s, c)

Fox, Burgard and Thrun's active Markov localization chooses the same pose (least expected posterior
entropy). Y's distribution under a cell is Gaussian (mean ``mu[c, s]``, variance ``var(mu)``), so
P(Y | c) is a mixture over the belief's cells. Its entropy has no closed form; we compute it by
quadrature on reading bins:

* **Bins.** The reading axis is cut into bins half a noise std-dev wide (the std-dev of an n-sample mean
  at that brightness, model error included), from below the far-field level to above the brightest
  expected reading, the tails folded into the end bins. The same edges bin the expected readings: each
  (candidate, cell) pair is stored once as the index of its ``mu``'s bin (a uint16 table). Moving a
  component by at most a quarter of a std-dev changes the entropies by far less than the gap between
  the candidates the policy has to tell apart.
* **Mixture.** For the cells that hold the belief, the weights are summed per (candidate, bin) in one
  ``bincount``; the reading's distribution is the kernel matrix ``K[y, m] = P(Y in bin y | mu in bin m)``
  times those weights, and ``H(Y | s)`` is a precomputed entropy per bin.
* **Pruning.** Only the most probable cells enter, up to ``prune_mass`` of the belief left out. When
  they are more than ``max_cells`` (400), a systematic resample stands for them: 400 equal shares of
  their mass, placed along their cumulative distribution (deterministic for a given belief). That
  happens only while the belief is broad, when the candidates' gains differ by far more than the
  resampling error; after a few readings almost all the mass is in a few cells.
* **Not modelled** in the gain: the position blur (cell size, servo slop) the update adds to the
  variance, and the ADC rails (the readings of the ``bench`` detector stay far from both).

The first choice, from the uniform prior, is the same in every trial: `ActivePolicy.first_choice`
caches it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import ndtr

from calibration.geometry import detector_offsets
from seres_hil.grid import Grid
from seres_hil.localize.reading import far_field_counts, reading_variance

__all__ = ["candidate_poses", "ActivePolicy", "expected_gain", "gain_of_bins", "fine_grid"]

#: Fine belief grid of the sequential localizer: 1.4° cells, three per paper cell along each axis,
#: aligned with the paper's 24 x 24 grid (fine cell 3 i + 1 is the centre of paper cell i) and
#: spanning ±52.5° so that the whole ±50° workspace lies inside.
FINE_CELL_DEG = 1.4


def fine_grid() -> Grid:
    """75 x 75 cells of 1.4° centred on (0°, 0°): the sequential localizer's belief grid."""
    return Grid(n_yaw=75, n_pitch=75, cell_deg=FINE_CELL_DEG, centre_yaw=37, centre_pitch=37)


def candidate_poses(
    yaw_limits: tuple[float, float] = (-50.0, 50.0),
    pitch_limits: tuple[float, float] = (-50.0, 50.0),
    step_deg: float = 5.0,
) -> np.ndarray:
    """(C, 2) candidate poses (yaw, pitch) degrees: a regular grid over the servo limits (21 x 21 = 441
    at the default 5° over ±50°)."""

    def axis(lo: float, hi: float) -> np.ndarray:
        n = int(np.floor((hi - lo) / step_deg + 1e-9)) + 1
        return lo + (hi - lo - (n - 1) * step_deg) / 2 + step_deg * np.arange(n)

    y, p = np.meshgrid(axis(*yaw_limits), axis(*pitch_limits), indexing="ij")
    return np.stack([y.ravel(), p.ravel()], axis=1)


@dataclass
class ActivePolicy:
    """Precomputed tables for choosing poses with one model, sample count and candidate set.

    Attributes:
        model: SensorModel-like (brightness, sigma, floor_counts; optional model_error, pose_sigma_deg).
        samples: samples per reading (n).
        candidates: (C, 2) candidate poses, degrees.
        grid: belief grid (default `fine_grid`).
        prune_mass: belief mass the gain may leave out.
        max_cells: most cells the gain looks at.
        pose_sigma_deg: the pose blur of the belief updates, degrees (None: the servo play's or the model's).
        servo_model: apply the model's calibrated servo play (``model.servo_play``) to the reported poses
            (`seres_hil.localize.servo_play`); False takes the reported pose as where the detector points.
    """

    model: Any
    samples: int = 8
    candidates: np.ndarray = field(default_factory=candidate_poses)
    grid: Grid = field(default_factory=fine_grid)
    prune_mass: float = 1e-3
    max_cells: int = 400
    bin_sd: float = 0.5
    pose_sigma_deg: float | None = None
    servo_model: bool = True

    def __post_init__(self) -> None:
        self.candidates = np.asarray(self.candidates, dtype=float).reshape(-1, 2)
        g = self.grid
        dy, dp = detector_offsets(
            self.candidates[:, :1], self.candidates[:, 1:], g.yaw_deg.ravel()[None, :], g.pitch_deg.ravel()[None, :]
        )
        mu = np.asarray(self.model.brightness(dy, dp), dtype=float)
        self.mu: np.ndarray | None = mu  # (C, S) expected counts (a subclass may not keep it)
        self.mu_none = far_field_counts(self.model)
        self.edges, centres = _bin_edges(
            self.model, self.samples, min(mu.min(), self.mu_none), max(mu.max(), self.mu_none), self.bin_sd
        )
        M = len(centres)
        self.n_bins = M
        self.bin_of = np.clip(np.searchsorted(self.edges, mu) - 1, 0, M - 1).astype(np.uint16)
        self.bin_none = int(np.clip(np.searchsorted(self.edges, self.mu_none) - 1, 0, M - 1))
        sd = np.sqrt(reading_variance(self.model, centres, self.samples))
        cdf = ndtr((self.edges[None, :] - centres[:, None]) / sd[:, None])  # (M, M+1)
        cdf[:, 0], cdf[:, -1] = 0.0, 1.0
        kernel = np.diff(cdf, axis=1).T  # K[y, m]
        self.bin_entropy = _entropy(kernel, axis=0)  # H(Y | mu in bin m), nats
        self.kernel = np.ascontiguousarray(kernel, dtype=np.float32)  # float32: half the matmul's traffic

    @functools.cached_property
    def first_choice(self) -> tuple[int, np.ndarray]:
        """(candidate index, gains) under the uniform prior with the default not-found mass."""
        from seres_hil.localize.sequential import Belief

        b = Belief(self.grid)
        gains = expected_gain(self, np.exp(b.log_cells), float(b.p_none))
        return int(np.argmax(gains)), gains

    def choose(
        self,
        belief: ArrayLike,
        p_none: float,
        current_pose: ArrayLike | None = None,
        travel_weight: float = 0.0,
        slew_deg_per_s: float = 60.0,
    ) -> tuple[int, np.ndarray]:
        """The next pose: (candidate index, gains (C,) in nats).

        Args:
            belief: (n_yaw, n_pitch) or flat posterior mass of the direction cells (summing to 1 - p_none).
            p_none: posterior mass of "no beacon in view".
            current_pose: (yaw, pitch) degrees, for the travel penalty.
            travel_weight: nats lost per second of servo travel (0: no penalty).
            slew_deg_per_s: servo speed for the travel time, degrees per second.
        """
        gains = expected_gain(self, belief, p_none)
        score = gains
        if travel_weight and current_pose is not None:
            d = np.abs(self.candidates - np.asarray(current_pose, float)[None, :]).max(axis=1)
            score = gains - travel_weight * d / slew_deg_per_s
        return int(np.argmax(score)), gains


def expected_gain(policy: ActivePolicy, belief: ArrayLike, p_none: float) -> np.ndarray:
    """Mutual information (nats) between the cell and the next reading, for every candidate (C,)."""
    b = np.asarray(belief, dtype=float).ravel()
    keep, w = _significant(b, policy.prune_mass, policy.max_cells)
    return gain_of_bins(policy, policy.bin_of[:, keep], w, p_none)


def gain_of_bins(policy: ActivePolicy, bins: np.ndarray, w: np.ndarray, p_none: float) -> np.ndarray:
    """Mutual information (nats) per candidate (C,) between the hypothesis and the next reading, for
    hypotheses given by their expected reading's bin per candidate ``bins`` (C, K) (indices into the
    policy's reading bins, e.g. ``policy.bin_of[:, cells]``) with weights ``w`` (K,), plus "no beacon"
    with weight ``p_none``. `expected_gain` is this with the belief's cells; the two-beacon localizer
    (`seres_hil.localize.multi`) passes pairs of cells too."""
    C, M = len(policy.candidates), policy.n_bins
    w = np.asarray(w, dtype=float)
    total = w.sum() + p_none
    w = w / total
    pn = p_none / total
    idx = np.asarray(bins).astype(np.intp)
    idx += (np.arange(C) * M)[:, None]
    W = np.bincount(idx.ravel(), weights=np.broadcast_to(w, idx.shape).ravel(), minlength=C * M)
    W = W.reshape(C, M)
    W[:, policy.bin_none] += pn
    used = np.flatnonzero(W.any(axis=0))
    Wu = W[:, used]
    Ku = policy.kernel[:, used]
    rows = np.flatnonzero(Ku.max(axis=1) > 1e-9)
    P = Ku[rows] @ np.ascontiguousarray(Wu.T, dtype=np.float32)  # (G', C) reading distribution per candidate
    return _entropy(P, axis=0).astype(float) - Wu @ policy.bin_entropy[used]


def _significant(b: np.ndarray, prune_mass: float, max_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """(cells, weights) that stand for the belief b in the gain: the most probable cells holding all but
    ``prune_mass`` of it; if they are more than ``max_cells``, a systematic resample of them into
    ``max_cells`` equal shares (a cell holding k shares keeps weight k / max_cells of their mass), which
    is deterministic for a given belief."""
    live = np.flatnonzero(b > b.max() * 1e-12)  # sort only what can matter
    order = live[np.argsort(-b[live], kind="stable")]
    cum = np.cumsum(b[order])
    need = min(int(np.searchsorted(cum, (1.0 - prune_mass) * cum[-1])) + 1, len(order))
    top = order[:need]
    if need <= max_cells:
        return top, b[top]
    c = cum[:need]
    picks = np.searchsorted(c, (np.arange(max_cells) + 0.5) * (c[-1] / max_cells))
    cells, k = np.unique(np.minimum(picks, need - 1), return_counts=True)
    return top[cells], k * (c[-1] / max_cells)


def _entropy(p: np.ndarray, axis: int) -> np.ndarray:
    """Discrete entropy (nats) along an axis of non-negative probabilities."""
    q = np.where(p > np.finfo(p.dtype).tiny, p, 1.0)
    return -(p * np.log(q)).sum(axis=axis)


def _bin_edges(model: Any, n: int, lo: float, hi: float, width_sd: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Reading-bin edges ``width_sd`` n-sample std-devs wide from lo - 6 sd to hi + 6 sd (counts), and centres."""

    def sd(x: float) -> float:
        return float(np.sqrt(reading_variance(model, x, n)))

    edges = [lo - 6.0 * sd(lo)]
    stop = hi + 6.0 * sd(hi)
    while edges[-1] < stop:
        edges.append(edges[-1] + max(width_sd * sd(edges[-1]), 1e-3))
    e = np.array(edges)
    return e, 0.5 * (e[1:] + e[:-1])
