"""Range-aware sequential localization: a belief over direction × range, and a policy that counts both.

With a `calibration.model_set.SensorModelSet` (models at several distances) the beacon's distance is a
state variable beside its direction. The belief (`RangedBelief`) is the fine direction grid
(`seres_hil.localize.active.fine_grid`, 75 × 75 cells of 1.4°) times a range axis: `RANGE_BINS` (25)
distances spaced evenly in ln(distance) from the set's nearest calibration distance / `RANGE_MARGIN` to
its farthest × `RANGE_MARGIN` (16–75 cm for models at 20–60 cm, bins 6.6 % apart), with a prior uniform in
ln(distance) and uniform over the workspace in direction, plus the "no beacon in view" hypothesis.

* **Reading model.** The one of `seres_hil.localize.reading` with the set's brightness at each range:
  ``mu[r, s] = level(r) + A(r) * shape(offsets(s); r)`` (`SensorModelSet.weights`, the K shapes
  evaluated once per pose and mixed per range), the variance of an n-sample mean from the reference
  model, plus ``(amp_rel_sd * signal)^2`` (how well the peak-vs-distance fit holds) and the position blur
  (cell size and ``pose_sigma_deg``), as in `expected_counts`.
* **Policy.** `RangedPolicy` is an `ActivePolicy` whose states are (range, cell) pairs: the table of
  binned expected readings is (candidates, ranges, cells), with the range axis at half the belief's
  resolution (`POLICY_RANGE_STEP` = 2: 13 ranges 13 % apart, each taking the mass of the belief's two
  bins; uint16, 441 × 13 × 5625 = 64 MB). `seres_hil.localize.active.expected_gain` then gives the mutual
  information between the next reading and the joint (direction, range) state: a pose that tells 20 cm
  from 30 cm counts as much as one that tells two cells apart. Same bins, kernel, pruning (400 shares)
  and first-choice cache as the direction-only policy; before the gain's sort, the least probable states
  holding at most a tenth of the pruned mass (1e-4) are dropped in one histogram pass (`_drop_dust`:
  after two readings 69 000 live states become about 3 600; the gains move by at most 0.03 nats).
* **Summary** (`range_summary`): the range posterior given a beacon, P(r) = sum over cells, as a density
  piecewise constant over each bin in ln(distance): ``range_cm`` its median, ``range_interval_cm`` its
  central 90 % interval (5 % and 95 % quantiles), ``range_posterior`` the bins' (cm, P) for a plot. The
  direction summary is `seres_hil.localize.sequential.summarize` of the direction marginal.

`run_adaptive` runs it unchanged: it asks the policy for its belief (``new_belief``) and for the extra
summary (``extra_summary``).
"""

from __future__ import annotations

import functools
import math
from types import EllipsisType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import logsumexp, ndtr

from calibration.geometry import detector_offsets
from seres_hil.grid import Grid
from seres_hil.localize.active import ActivePolicy, _bin_edges, _entropy, candidate_poses, expected_gain, fine_grid
from seres_hil.localize.reading import far_field_counts, log_likelihood, pose_sigma_of, reading_variance
from seres_hil.localize.sequential import P_NONE_PRIOR, workspace_mask
from seres_hil.localize.validate import check_readings

__all__ = [
    "RANGE_BINS",
    "RANGE_MARGIN",
    "POLICY_RANGE_STEP",
    "range_axis",
    "ranged_counts",
    "RangedBelief",
    "RangedPolicy",
    "range_summary",
]

RANGE_BINS = 25
RANGE_MARGIN = 1.25
POLICY_RANGE_STEP = 2
_CHUNK = 16  # trials per batch in an update (bounds the temporaries: 16 x 25 x 75 x 75 floats)


def range_axis(model_set: Any, bins: int = RANGE_BINS, margin: float = RANGE_MARGIN) -> np.ndarray:
    """(R,) range-bin centres, cm: evenly spaced in ln(distance) over the set's distances widened by margin."""
    lo, hi = model_set.range_cm
    return np.exp(np.linspace(math.log(lo / margin), math.log(hi * margin), int(bins)))


def ranged_counts(
    model_set: Any,
    pose_deg: ArrayLike,
    grid: Grid,
    ranges: np.ndarray,
    n: int,
    pose_sigma_deg: float | None = None,
    cell_spread: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean (counts) and variance (counts²) of a reading at poses for beacons at every (range, cell).

    Args:
        pose_deg: (..., 2) detector (yaw, pitch), degrees.
        grid: the direction grid; ranges: (R,) cm; n: samples per reading.
    Returns:
        (mu, var), each (..., R, n_yaw, n_pitch).
    """
    pose = np.asarray(pose_deg, float)
    ex = (...,) + (None, None)
    dy, dp = detector_offsets(pose[..., 0][ex], pose[..., 1][ex], grid.yaw_deg, grid.pitch_deg)
    S = model_set.shapes(dy, dp)  # (K, ..., ny, np)
    W, level, A = model_set.weights(ranges)  # (R, K), (R,), (R,)
    shape = np.tensordot(W, S, axes=(1, 0))  # (R, ..., ny, np)
    shape = np.moveaxis(shape, 0, -3)  # (..., R, ny, np)
    sig = A[:, None, None] * shape
    mu = np.clip(level[:, None, None] + sig, 0.0, model_set.adc_max)
    var = reading_variance(model_set, mu, n) + (model_set.amp_rel_sd * sig) ** 2
    ps = pose_sigma_of(model_set) if pose_sigma_deg is None else float(pose_sigma_deg)
    w = (grid.cell_deg**2 / 12.0 if cell_spread else 0.0) + ps * ps
    var = var + w * ((np.gradient(mu, axis=-2) / grid.cell_deg) ** 2 + (np.gradient(mu, axis=-1) / grid.cell_deg) ** 2)
    return mu, var


class RangedBelief:
    """Log-posterior over (range, cell) and "no beacon", for T trials (T = () for one).

    Attributes:
        grid, ranges: the direction grid and the range-bin centres (cm).
        log_cells: (*T, R, n_yaw, n_pitch) log P(range, cell, beacon in view).
        log_none: (*T,) log P(no beacon in view).
        pose_sigma_deg: the pose blur of the update (None: the model's).
    """

    def __init__(
        self,
        grid: Grid,
        ranges: np.ndarray,
        trials: int | None = None,
        p_none: float = P_NONE_PRIOR,
        pose_sigma_deg: float | None = None,
    ):
        lead = () if trials is None else (int(trials),)
        self.grid, self.ranges = grid, np.asarray(ranges, float)
        self.pose_sigma_deg = pose_sigma_deg
        inside = workspace_mask(grid)
        R = len(self.ranges)
        prior = np.where(inside, math.log((1.0 - p_none) / (inside.sum() * R)), -np.inf)
        self.log_cells = np.array(np.broadcast_to(prior, lead + (R,) + grid.shape))
        self.log_none = np.full(lead, math.log(p_none))

    @property
    def p_none(self) -> np.ndarray:
        return np.exp(self.log_none)

    @property
    def joint(self) -> np.ndarray:
        """P(range, cell, beacon in view), (*T, R, n_yaw, n_pitch)."""
        return np.exp(self.log_cells)

    @property
    def cells(self) -> np.ndarray:
        """The direction marginal P(cell, beacon in view), (*T, n_yaw, n_pitch)."""
        return np.exp(logsumexp(self.log_cells, axis=-3))

    def range_mass(self) -> np.ndarray:
        """P(range, beacon in view), (*T, R)."""
        return np.exp(logsumexp(self.log_cells, axis=(-2, -1)))

    def update(self, model: Any, pose_deg: ArrayLike, counts: ArrayLike, samples: int) -> None:
        """Bayes update with readings (mean of ``samples`` samples, counts) at poses (degrees); ``pose_deg``
        (*T, 2), ``counts`` (*T,). ValueError for a NaN, infinite or negative reading."""
        c = check_readings(counts)
        pose = np.asarray(pose_deg, float)
        adc_max = float(model.adc_max)
        ex = (...,) + (None, None, None)
        chunks: list[tuple[slice] | tuple[EllipsisType]]
        if self.log_cells.ndim == 3:
            chunks = [(Ellipsis,)]
        else:
            T = self.log_cells.shape[0]
            chunks = [(slice(i, min(i + _CHUNK, T)),) for i in range(0, T, _CHUNK)]
        for sl in chunks:
            mu, var = ranged_counts(model, pose[sl], self.grid, self.ranges, samples, self.pose_sigma_deg)
            self.log_cells[sl] = self.log_cells[sl] + log_likelihood(c[sl][ex], mu, var, samples, adc_max)
        mn = far_field_counts(model)
        self.log_none = self.log_none + log_likelihood(c, mn, reading_variance(model, mn, samples), samples, adc_max)
        tot = np.logaddexp(logsumexp(self.log_cells, axis=(-3, -2, -1)), self.log_none)
        self.log_cells = self.log_cells - np.asarray(tot)[ex]
        self.log_none = self.log_none - tot


def range_summary(range_mass: ArrayLike, ranges: np.ndarray, mass: float = 0.9) -> dict:
    """``range_cm`` (median), ``range_interval_cm`` (central ``mass`` interval) and ``range_posterior``
    ([[cm, P], ...]) of a range posterior (R,) over bins evenly spaced in ln(distance)."""
    p = np.asarray(range_mass, float)
    tot = p.sum()
    p = p / tot if tot > 0 else np.full(p.shape, 1.0 / p.size)
    lr = np.log(np.asarray(ranges, float))
    h = (lr[-1] - lr[0]) / (len(lr) - 1) / 2 if len(lr) > 1 else 0.05
    edges = np.concatenate([[lr[0] - h], 0.5 * (lr[1:] + lr[:-1]), [lr[-1] + h]])
    cdf = np.concatenate([[0.0], np.cumsum(p)])

    def q(x: float) -> float:
        return float(np.exp(np.interp(x, cdf, edges)))

    lo = (1.0 - mass) / 2
    return {
        "range_cm": round(q(0.5), 2),
        "range_interval_cm": [round(q(lo), 2), round(q(1.0 - lo), 2)],
        "range_posterior": [[round(float(r), 2), round(float(v), 6)] for r, v in zip(ranges, p, strict=True)],
    }


class RangedPolicy(ActivePolicy):
    """`ActivePolicy` over (range, cell) states for a `SensorModelSet` (see the module docstring).

    Extra attributes: ``ranges`` (R,) the belief's range bins, cm; ``policy_ranges`` the table's (R',).
    """

    def __init__(
        self,
        model: Any,
        samples: int = 8,
        candidates: np.ndarray | None = None,
        grid: Grid | None = None,
        prune_mass: float = 1e-3,
        max_cells: int = 400,
        ranges: np.ndarray | None = None,
        range_step: int = POLICY_RANGE_STEP,
        pose_sigma_deg: float | None = None,
        servo_model: bool = True,
    ):
        self.model, self.samples = model, int(samples)
        self.servo_model = bool(servo_model)
        self.candidates = np.asarray(candidate_poses() if candidates is None else candidates, float).reshape(-1, 2)
        self.grid = grid or fine_grid()
        self.prune_mass, self.max_cells = prune_mass, max_cells
        self.ranges = range_axis(model) if ranges is None else np.asarray(ranges, float)
        self.pose_sigma_deg = pose_sigma_deg
        R = len(self.ranges)
        self.range_step = int(range_step)
        self.groups = [np.arange(i, min(i + self.range_step, R)) for i in range(0, R, self.range_step)]
        self.policy_ranges = np.array([float(np.exp(np.log(self.ranges[g]).mean())) for g in self.groups])
        g = self.grid
        C, S, Rp = len(self.candidates), g.n_yaw * g.n_pitch, len(self.policy_ranges)
        dy, dp = detector_offsets(
            self.candidates[:, 0, None, None], self.candidates[:, 1, None, None], g.yaw_deg, g.pitch_deg
        )
        shapes = model.shapes(dy, dp).reshape(len(model.models), C, S).astype(np.float32)
        W, level, A = model.weights(self.policy_ranges)
        self.mu_none = far_field_counts(model)
        lo = min(float(level.min()), self.mu_none)
        hi = max(float((level + A).max()), self.mu_none)
        self.edges, centres = _bin_edges(model, self.samples, lo, hi)
        M = len(centres)
        self.n_bins = M
        self.bin_of = np.empty((C, Rp * S), np.uint16)
        for r in range(Rp):
            mu = np.clip(
                level[r] + A[r] * np.tensordot(W[r].astype(np.float32), shapes, axes=(0, 0)), 0.0, model.adc_max
            )
            self.bin_of[:, r * S : (r + 1) * S] = np.clip(np.searchsorted(self.edges, mu) - 1, 0, M - 1)
        self.mu = None  # the direction-only policy's float table is not kept (C x R' x S floats)
        self.bin_none = int(np.clip(np.searchsorted(self.edges, self.mu_none) - 1, 0, M - 1))
        sd = np.sqrt(reading_variance(model, centres, self.samples))
        cdf = ndtr((self.edges[None, :] - centres[:, None]) / sd[:, None])
        cdf[:, 0], cdf[:, -1] = 0.0, 1.0
        kernel = np.diff(cdf, axis=1).T
        self.bin_entropy = _entropy(kernel, axis=0)
        self.kernel = np.ascontiguousarray(kernel, dtype=np.float32)

    # -- the hooks run_adaptive uses ------------------------------------------------------------------------
    def new_belief(self, trials: int | None = None) -> RangedBelief:
        """A uniform `RangedBelief` on the policy's grid and ranges."""
        return RangedBelief(self.grid, self.ranges, trials, pose_sigma_deg=self.pose_sigma_deg)

    def extra_summary(self, belief: RangedBelief, t: int | None = None) -> dict:
        """The range summary of trial ``t`` (or of a single belief)."""
        lc = belief.log_cells if t is None else belief.log_cells[t]
        return range_summary(np.exp(logsumexp(lc, axis=(-2, -1))), self.ranges)

    def joint_for_policy(self, joint: np.ndarray) -> np.ndarray:
        """(R, ny, np) belief -> flat (R' * S,) mass on the table's coarser range axis."""
        j = np.asarray(joint, float).reshape(len(self.ranges), -1)
        return np.concatenate([j[g].sum(axis=0) for g in self.groups])

    @functools.cached_property
    def first_choice(self) -> tuple[int, np.ndarray]:
        b = self.new_belief()
        gains = expected_gain(self, self.joint_for_policy(np.exp(b.log_cells)), float(b.p_none))
        return int(np.argmax(gains)), gains

    def choose(
        self,
        belief: ArrayLike,
        p_none: float,
        current_pose: ArrayLike | None = None,
        travel_weight: float = 0.0,
        slew_deg_per_s: float = 60.0,
    ) -> tuple[int, np.ndarray]:
        """The next pose from the joint belief (R, n_yaw, n_pitch): (candidate index, gains (C,) nats)."""
        b = np.asarray(belief, float)
        if b.ndim == 3 or b.size == len(self.ranges) * self.grid.n_yaw * self.grid.n_pitch:
            b = self.joint_for_policy(b)
        return super().choose(_drop_dust(b, self.prune_mass / 10), p_none, current_pose, travel_weight, slew_deg_per_s)


def _drop_dust(b: np.ndarray, mass: float) -> np.ndarray:
    """``b`` with its least probable states zeroed, at most ``mass`` of the total: found in one pass on
    a histogram of log10 b (0.25 decades a bin), so that the gain's sort sees only the states that matter
    (the joint has 73 000 of them, most of them dust after two readings)."""
    tot = b.sum()
    top = b.max()
    if tot <= 0 or top <= 0:
        return b
    with np.errstate(divide="ignore"):
        lb = np.log10(b / top)
    edges = np.arange(-16.0, 0.25, 0.25)
    idx = np.clip(np.searchsorted(edges, lb), 0, len(edges))
    cum = np.cumsum(np.bincount(idx, weights=b, minlength=len(edges) + 1))
    k = int(np.searchsorted(cum, mass * tot, side="right"))  # bins 0..k-1 hold at most `mass`
    if k == 0:
        return b
    return np.where(idx < k, 0.0, b)
