"""Tracking a moving beacon: a grid filter with a motion model, a pose policy, lost-track detection (pure).

State: the sequential localizer's belief (`seres_hil.localize.sequential.Belief`: the 75 x 75 fine grid of
1.4° cells plus "no beacon in view"), predicted between readings and updated with each reading by the same
observation model (`seres_hil.localize.reading`).

Why a grid filter, and this motion model
    The belief is already a grid, the observation model is evaluated on it in one vectorized call (~1 ms),
    and the grid represents the multi-modal and ring-shaped beliefs of a broad detector lobe exactly, where
    a particle filter would need thousands of particles and resampling care to do as well. A full
    constant-velocity state (position x velocity) on a grid would be 5625 x V cells; instead the prediction
    is a *drift-diffusion*: the belief is shifted by the velocity estimated from the recent track (a
    least-squares slope of the estimates over `VELOCITY_WINDOW_S`), then blurred by a Gaussian whose width
    grows with the elapsed time: per axis ``sigma = hypot(speed_unc * dt, SIGMA_FLOOR_DEG)``, with
    ``speed_unc`` the speed the model allows beyond the drift (``speed_deg_s`` before a velocity is
    known, ``speed_deg_s / 2`` after). ``motion="diffusion"`` drops the drift (pure diffusion with
    ``sigma = speed_deg_s * dt / sqrt 2``). Both are measured in docs/TRACKING.md.
    ``dt`` is the real elapsed time between the module's time stamps (the READ reply's ``uptime_ms``).

Birth term and lost track
    Each prediction mixes ``1 - exp(-birth_per_s * dt)`` of the flat prior back in, so no cell is ever
    impossible. Lost track is detected by a CUSUM of the log predictive likelihood ratio of each reading
    under the predicted belief against the flat prior: ``S = max(0, S - log p(y | predicted) + log p(y |
    flat))``; past ``lost_nats`` the track is declared lost and the filter restarts from the flat prior
    (updated with the reading that gave it away).

Where to look next (`choose_pose`)
    * ``info``: the active localizer's expected information gain (`ActivePolicy.choose`) over the belief
      *predicted to the time of the next reading* (the last interval ahead).
    * ``random``: the paper's "weighted system of constant random sampling": a cell drawn from the
      predicted belief, the pose a random offset (uniform in a disc of `RANDOM_OFFSET_DEG`) from it,
      and with probability `RANDOM_EXPLORE` a pose drawn uniformly over the workspace.

Range (a `calibration.model_set.SensorModelSet`)
    With a model set the state is (range, cell), as `seres_hil.localize.ranged.RangedBelief`: the fine
    grid times `TRACK_RANGE_BINS` (13) range bins spaced evenly in ln(distance) over the same span as the
    localizer's (`range_axis`: the set's distances widened by 1.25; 16-75 cm for models at 20-60 cm, bins
    13.7 % apart: about half the localizer's 25 bins, for speed; the median of `range_summary`
    interpolates inside a bin). The reading model is `ranged_counts` (the localizer's, not a copy). The
    prediction applies the direction drift-diffusion above to every range slice, then a diffusion in
    ln(range): a random walk with ``sd = range_diffusion * sqrt(dt)`` (default `RANGE_DIFFUSION` = 0.05
    per sqrt(s): 5 % in 1 s, 16 % in 10 s without a reading; a beacon's distance changes slowly
    compared with its direction), as a 3-tap kernel with reflecting ends (a Gaussian when it is wider
    than a bin). Birth term (the flat prior over (range, cell)) and CUSUM as above, over the joint.
    ``info`` is `RangedPolicy.choose` on the predicted joint (the policy's range bins must be the
    tracker's, ``range_step=1``); ``random`` draws from the direction marginal. Each step's summary
    gains ``range_cm`` and ``range_interval_cm`` (`range_summary`; None with a plain model).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage
from scipy.special import logsumexp

from seres_hil.grid import Grid
from seres_hil.localize.active import ActivePolicy
from seres_hil.localize.ranged import RangedBelief, range_axis, range_summary, ranged_counts
from seres_hil.localize.reading import expected_counts, far_field_counts, log_likelihood, reading_variance
from seres_hil.localize.sequential import P_NONE_PRIOR, Belief, summarize, workspace_mask
from seres_hil.localize.validate import check_readings

__all__ = [
    "TrackConfig",
    "Tracker",
    "choose_pose",
    "run_track",
    "locked_from",
    "track_rms",
    "within_cells",
    "LOCK_CELLS",
    "PAPER_CELL_DEG",
    "TRACK_RANGE_BINS",
    "RANGE_DIFFUSION",
]

SIGMA_FLOOR_DEG = 0.15
VELOCITY_WINDOW_S = 1.5
RANDOM_OFFSET_DEG = 15.0
RANDOM_EXPLORE = 0.1
PAPER_CELL_DEG = 4.2
#: Lock: the 90 % region within this many paper cells (its bounding box, both axes).
LOCK_CELLS = 2
#: Range bins of the tracker's (range, cell) state with a model set (the localizer has 25).
TRACK_RANGE_BINS = 13
#: The ln(range) random walk, per sqrt(second): sd 0.05 * sqrt(dt).
RANGE_DIFFUSION = 0.05

ReadFn = Callable[[np.ndarray], tuple[np.ndarray, float, float]]


@dataclass
class TrackConfig:
    """Motion model and lost-track settings (see the module docstring). Speeds in deg/s, times in s."""

    speed_deg_s: float = 10.0
    motion: str = "drift"  # "drift" | "diffusion"
    birth_per_s: float = 0.02
    lost_nats: float = 5.0
    velocity_window_s: float = VELOCITY_WINDOW_S
    range_diffusion: float = RANGE_DIFFUSION  # ln(range) sd per sqrt(s) (a model set only)

    def __post_init__(self) -> None:
        if self.motion not in ("drift", "diffusion"):
            raise ValueError(f"motion {self.motion!r}: choose drift or diffusion")
        if not (self.speed_deg_s >= 0 and math.isfinite(self.speed_deg_s)):
            raise ValueError(f"speed_deg_s {self.speed_deg_s} must be a finite number >= 0")
        if not (self.range_diffusion >= 0 and math.isfinite(self.range_diffusion)):
            raise ValueError(f"range_diffusion {self.range_diffusion} must be a finite number >= 0")


class Tracker:
    """The tracking filter for one beacon. Times in module milliseconds, angles in degrees.

    Attributes:
        belief: the current `Belief` (after the last update), or `RangedBelief` with a model set.
        ranges: (R,) the range bins (cm) with a model set, else None.
        velocity: (2,) deg/s estimate or None.
        lost_events: how many times the track was declared lost.
    """

    def __init__(
        self,
        model: Any,
        samples: int = 8,
        grid: Grid | None = None,
        config: TrackConfig | None = None,
        ranges: np.ndarray | None = None,
    ):
        from calibration.model_set import is_model_set
        from seres_hil.localize.active import fine_grid

        self.model, self.samples = model, int(samples)
        self.grid = grid or fine_grid()
        self.config = config or TrackConfig()
        self._mask = workspace_mask(self.grid)
        self.belief: Belief | RangedBelief
        self._flat: Belief | RangedBelief
        if is_model_set(model):
            self.ranges: np.ndarray | None = (
                range_axis(model, TRACK_RANGE_BINS) if ranges is None else np.asarray(ranges, float)
            )
            self._flat = RangedBelief(self.grid, self.ranges)
            self.belief = RangedBelief(self.grid, self.ranges)
        else:
            self.ranges = None
            self._flat = Belief(self.grid)
            self.belief = Belief(self.grid)
        self.t_ms: float | None = None
        self.velocity: np.ndarray | None = None
        self.lost_events = 0
        self._cusum = 0.0
        self._history: list[tuple[float, float, float]] = []  # (t s, yaw, pitch) of confident estimates
        self._mn = far_field_counts(model)
        self._var_none = float(reading_variance(model, self._mn, self.samples))

    # -- prediction -------------------------------------------------------------------------------------
    def predicted(self, t_ms: float, birth: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(log_cells, log_none) of the belief predicted to module time ``t_ms`` (the belief is unchanged).
        ``birth=False`` leaves out the birth term (the pose policy's view: the flat floor would only make the
        gain look at thousands of cells of negligible mass)."""
        if self.t_ms is None:
            return self.belief.log_cells, self.belief.log_none
        dt = max(0.0, (float(t_ms) - self.t_ms) / 1000.0)
        if dt == 0.0:
            return self.belief.log_cells, self.belief.log_none
        cfg, g = self.config, self.grid
        p = np.exp(self.belief.log_cells)
        pn = float(np.exp(self.belief.log_none))
        v = self.velocity if cfg.motion == "drift" else None
        lead = (0.0,) if self.ranges is not None else ()  # a model set: per range slice
        if v is not None:
            p = ndimage.shift(p, lead + (v[0] * dt / g.cell_deg, v[1] * dt / g.cell_deg), order=1, mode="constant")
            unc = cfg.speed_deg_s / 2
        else:
            unc = cfg.speed_deg_s / (math.sqrt(2.0) if cfg.motion == "diffusion" else 1.0)
        sigma = math.hypot(unc * dt, SIGMA_FLOOR_DEG) / g.cell_deg
        p = ndimage.gaussian_filter(p, lead + (sigma, sigma), mode="constant", truncate=3.0) * self._mask
        if self.ranges is not None:
            p = self._range_diffusion(p, dt)
        s = p.sum()
        if s > 0:  # the blur spills no mass over the workspace's edge
            p = p * ((1.0 - pn) / s)
        eps = -math.expm1(-cfg.birth_per_s * dt) if birth else 0.0
        p = (1.0 - eps) * p + eps * np.exp(self._flat.log_cells)
        pn = (1.0 - eps) * pn + eps * P_NONE_PRIOR
        with np.errstate(divide="ignore"):
            return np.log(np.maximum(p, 0.0)), np.asarray(math.log(max(pn, 1e-300)))

    def _range_diffusion(self, p: np.ndarray, dt: float) -> np.ndarray:
        """(R, ny, np) mass after ``dt`` s of the ln(range) random walk (reflecting ends: no mass lost)."""
        assert self.ranges is not None
        R = len(self.ranges)
        if R < 2 or self.config.range_diffusion <= 0:
            return p
        step = math.log(self.ranges[-1] / self.ranges[0]) / (R - 1)
        s = self.config.range_diffusion * math.sqrt(dt) / step  # sd in bins
        if s <= 0.7:  # a 3-tap kernel of variance s^2: a share s^2 / 2 to each neighbour
            a = 0.5 * s * s
            return ndimage.convolve1d(p, [a, 1.0 - 2.0 * a, a], axis=0, mode="reflect")
        return ndimage.gaussian_filter1d(p, s, axis=0, mode="reflect", truncate=3.0)

    def cells(self, log_cells: np.ndarray) -> np.ndarray:
        """The direction marginal P(cell, beacon in view), (ny, np), of (log) cells of this tracker's state."""
        if self.ranges is None:
            return np.exp(log_cells)
        return np.exp(logsumexp(log_cells, axis=0))

    # -- update -----------------------------------------------------------------------------------------
    def update(self, pose_deg: np.ndarray, counts: float, t_ms: float) -> dict:
        """Predict to ``t_ms``, then update with a reading (mean of ``samples`` samples, counts) at the
        reported pose (degrees). Returns the step's summary (`summarize` plus ``lost``, ``velocity_deg_s``,
        ``predictive_llr_nats``, ``range_cm`` and ``range_interval_cm``: None with a plain model)."""
        c = float(check_readings(np.asarray([counts]))[0])
        lc, ln = self.predicted(t_ms)
        g = self.grid
        if self.ranges is not None:
            mu, var = ranged_counts(self.model, np.asarray(pose_deg, float), g, self.ranges, self.samples)
        else:
            mu, var = expected_counts(
                self.model, np.asarray(pose_deg, float), g.yaw_deg, g.pitch_deg, g.cell_deg, self.samples
            )
        amax = float(self.model.adc_max)
        ll = log_likelihood(c, mu, var, self.samples, amax)
        ll_none = float(log_likelihood(c, self._mn, self._var_none, self.samples, amax))
        pred = float(np.logaddexp(logsumexp(lc + ll), ln + ll_none))
        flat = float(np.logaddexp(logsumexp(self._flat.log_cells + ll), self._flat.log_none + ll_none))
        llr = pred - flat
        self._cusum = max(0.0, self._cusum - llr)
        lost = self._cusum > self.config.lost_nats
        if lost:  # restart from the flat prior, with this reading
            self.lost_events += 1
            self._cusum = 0.0
            self._history.clear()
            self.velocity = None
            lc, ln = self._flat.log_cells, self._flat.log_none
        post = lc + ll
        post_none = ln + ll_none
        tot = np.logaddexp(logsumexp(post), post_none)
        self.belief.log_cells, self.belief.log_none = post - tot, np.asarray(post_none - tot)
        self.t_ms = float(t_ms)
        res = summarize(self.cells(self.belief.log_cells), float(np.exp(self.belief.log_none)), g)
        res["range_cm"] = res["range_interval_cm"] = None
        if self.ranges is not None:
            rs = range_summary(np.exp(logsumexp(self.belief.log_cells, axis=(-2, -1))), self.ranges)
            res["range_cm"], res["range_interval_cm"] = rs["range_cm"], rs["range_interval_cm"]
        self._velocity(res)
        res["lost"] = bool(lost)
        res["predictive_llr_nats"] = round(llr, 3)
        res["velocity_deg_s"] = None if self.velocity is None else [round(float(x), 3) for x in self.velocity]
        return res

    def _velocity(self, res: dict) -> None:
        """Least-squares slope of the localized estimates over the last window (deg/s)."""
        assert self.t_ms is not None
        t = self.t_ms / 1000.0
        if res["status"] == "localized":  # one mode, at most 100 deg²: its mean is a usable position
            if self._history:  # a jump the motion model cannot explain: the old track says nothing now
                t1, y1, p1 = self._history[-1]
                reach = self.config.speed_deg_s * 1.5 * (t - t1) + 2 * PAPER_CELL_DEG
                if math.hypot(res["estimate_deg"][0] - y1, res["estimate_deg"][1] - p1) > reach:
                    self._history.clear()
                    self.velocity = None
            self._history.append((t, *res["estimate_deg"]))
        w = self.config.velocity_window_s
        self._history = [h for h in self._history if t - h[0] <= w]
        if len(self._history) < 4 or self._history[-1][0] - self._history[0][0] < w / 3:
            self.velocity = None if not self._history else self.velocity
            return
        a = np.asarray(self._history)
        tc = a[:, 0] - a[:, 0].mean()
        v = (tc[:, None] * (a[:, 1:] - a[:, 1:].mean(axis=0))).sum(axis=0) / (tc * tc).sum()
        top = 1.5 * self.config.speed_deg_s  # no faster than the motion model allows
        sp = float(np.hypot(*v))
        self.velocity = v if sp <= top else v * (top / sp)


def within_cells(res: dict, cells: int = LOCK_CELLS) -> bool:
    """True when the result names a place whose 90 % region is one part within ``cells`` paper cells
    (bounding box of its polygon, both axes)."""
    if res.get("estimate_deg") is None or res["credible90"]["parts"] != 1:
        return False
    poly = np.asarray(res["credible90"]["polygon"], float)
    span = poly.max(axis=0) - poly.min(axis=0)
    return bool((span <= cells * PAPER_CELL_DEG + 1e-9).all())


def choose_pose(
    tracker: Tracker, policy: ActivePolicy, kind: str, t_next_ms: float, rng: np.random.Generator
) -> tuple[np.ndarray, float | None]:
    """The next pose (degrees) and, for ``info``, its expected gain (nats), over the belief predicted to
    ``t_next_ms``. ``kind``: ``info`` | ``random`` (see the module docstring). With a model set, ``policy``
    is a `RangedPolicy` on the tracker's range bins (``range_step=1``)."""
    if kind not in ("info", "random"):
        raise ValueError(f"policy {kind!r}: choose info or random")
    lc, ln = tracker.predicted(t_next_ms, birth=False)
    if kind == "info":
        if tracker.ranges is not None:
            pr = getattr(policy, "ranges", None)
            if pr is None or len(pr) != len(tracker.ranges) or getattr(policy, "range_step", 0) != 1:
                raise ValueError("a ranged tracker needs a RangedPolicy on its range bins with range_step=1")
        c, gains = policy.choose(np.exp(lc), float(np.exp(ln)))
        return policy.candidates[c].copy(), float(gains[c])
    cells = tracker.cells(lc)
    lo, hi = policy.candidates.min(axis=0), policy.candidates.max(axis=0)
    if rng.random() < RANDOM_EXPLORE or cells.sum() <= 0:
        return rng.uniform(lo, hi), None
    flat = cells.ravel() / cells.sum()
    k = int(rng.choice(flat.size, p=flat))
    g = tracker.grid
    centre = np.array([g.yaw_deg.ravel()[k], g.pitch_deg.ravel()[k]])
    r, a = RANDOM_OFFSET_DEG * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
    return np.clip(centre + r * np.array([math.cos(a), math.sin(a)]), lo, hi), None


def run_track(
    tracker: Tracker,
    policy: ActivePolicy,
    read: ReadFn,
    *,
    kind: str = "info",
    duration_s: float | None = None,
    max_readings: int | None = None,
    rng: np.random.Generator | None = None,
    on_record: Callable[[dict], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> list[dict]:
    """The tracking loop: choose a pose, ``read(pose) -> (reported pose (2,) deg, mean counts, module time
    ms)``, update, emit a record; until ``duration_s`` of module time, ``max_readings`` or ``should_stop()``.
    Returns the records (``record: reading``)."""
    rng = rng or np.random.default_rng(0)
    recs: list[dict] = []
    t0: float | None = None
    gap = 100.0  # ms: the expected interval to the next reading (the last one seen)
    while True:
        if max_readings is not None and len(recs) >= max_readings:
            break
        if should_stop is not None and should_stop():
            break
        t_next = (tracker.t_ms + gap) if tracker.t_ms is not None else 0.0
        cmd, gain = choose_pose(tracker, policy, kind, t_next, rng)
        rep, counts, t_ms = read(cmd)
        if tracker.t_ms is not None and t_ms > tracker.t_ms:
            gap = float(t_ms - tracker.t_ms)
        t0 = t_ms if t0 is None else t0
        res = tracker.update(np.asarray(rep, float), counts, t_ms)
        rec = {
            "record": "reading",
            "reading": len(recs) + 1,
            "t_ms": int(t_ms),
            "t_s": round((t_ms - t0) / 1000.0, 4),
            "cmd": [round(float(x), 3) for x in cmd],
            "pose": [round(float(x), 3) for x in rep],
            "counts": round(float(counts), 4),
            "expected_gain_nats": None if gain is None else round(gain, 4),
            "status": res["status"],
            "estimate_deg": res["estimate_deg"],
            "peak_cell": res["peak_cell"],
            "p_none": res["p_none"],
            "credible90": {k: res["credible90"][k] for k in ("area_deg2", "parts", "polygon")},
            "within_2_cells": within_cells(res),
            "velocity_deg_s": res["velocity_deg_s"],
            "lost": res["lost"],
            "predictive_llr_nats": res["predictive_llr_nats"],
            "range_cm": res["range_cm"],
            "range_interval_cm": res["range_interval_cm"],
        }
        recs.append(rec)
        if on_record is not None:
            on_record(rec)
        if duration_s is not None and (t_ms - t0) / 1000.0 >= duration_s:
            break
    return recs


def locked_from(records: list[dict]) -> int | None:
    """Index of the lock: the first record after which every record's 90 % region stays within
    `LOCK_CELLS` cells (itself included); None if the last one is not."""
    k = None
    for i in range(len(records) - 1, -1, -1):
        if not records[i]["within_2_cells"]:
            break
        k = i
    return k


def track_rms(records: list[dict], truth_deg: np.ndarray) -> dict:
    """RMS error (degrees, yaw/pitch chart) of the estimates after the lock against truths (R, 2) at the
    readings' times; ``rms_deg`` None when never locked or nothing follows the lock."""
    k = locked_from(records)
    out: dict[str, Any] = {
        "lock_reading": None if k is None else k + 1,
        "rms_deg": None,
        "max_deg": None,
        "scored_readings": 0,
    }
    if k is None or k + 1 >= len(records):
        return out
    est = np.array([r["estimate_deg"] for r in records[k + 1 :]], float)
    err = np.hypot(*(est - np.asarray(truth_deg, float)[k + 1 :]).T)
    out.update(
        rms_deg=round(float(np.sqrt(np.mean(err**2))), 4),
        max_deg=round(float(err.max()), 4),
        scored_readings=int(err.size),
    )
    return out
