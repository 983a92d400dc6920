"""``evaluate --plan adaptive``: Monte Carlo of the sequential, information-driven localizer.

Every trial runs the same loop as ``seres-hil locate`` (`seres_hil.localize.adaptive.run_adaptive`), all
trials side by side: one batched belief update per reading for every trial still running, the pose
choices trial by trial (the first one cached, the second cached by reading). The readings are simulated
with the mock's light physics, as the fixed plans' are in `seres_hil.evaluate`: the servo lands within its
slop of the commanded pose, the detector sees the beacon from that true pose, the ADC adds noise and
rounding, the localizer gets the mean of n samples and the reported (quantized) pose.

Scores (per `score_adaptive`), over the trials with a beacon:
    median_deg, p90_deg     error of the fine estimate (posterior mean of the main mode), degrees
    median_cells, p90_cells Chebyshev distance of the peak cell (paper's 24 x 24 grid) to the truth's
    within_1_cell, within_2_cells
    readings_mean, readings_p90
    credible90_coverage     fraction of trials whose truth lies in the reported 90 % region
    status                  fraction localized / ambiguous / not-found
With no beacon (``--beacons 0``): ``not_found_rate``, the fraction of trials that end ``not-found``.
A not-found trial with a beacon counts as a miss in the error statistics (no cell named).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .grid import Grid

__all__ = ["simulated_reader", "run_adaptive_trials", "score_adaptive"]


def simulated_reader(
    physics: Any, sources: np.ndarray | None, samples: int, rng: np.random.Generator, slop_deg: float, quant_deg: float
) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """A ``read(trial_indices, poses)`` callback for `run_adaptive` that simulates the mock's physics.

    Args:
        physics: `mock_device.physics.LightPhysics` (its beacon position is ignored: ``sources`` rule).
        sources: (T, 2) beacon directions, degrees, or None for no beacon in any trial.
        samples: ADC samples per reading.
        slop_deg: std-dev of where the servo lands about the commanded pose, degrees.
        quant_deg: resolution of the reported pose, degrees.
    """
    from mock_device.physics import ADC_MAX, detector_frame_offsets

    def read(idx: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        true = poses + slop_deg * rng.standard_normal(poses.shape)
        rep = np.round(poses / quant_deg) * quant_deg  # the firmware reports the pulse, not the shaft
        if sources is None:
            frac = np.zeros(len(idx))
        else:
            dy, dp = detector_frame_offsets(true[:, 0], true[:, 1], sources[idx, 0], sources[idx, 1])
            frac = physics.fraction(dy, dp)
        mean = physics.ambient_counts + ADC_MAX * frac
        sig = physics.noise_sigma(mean - physics.ambient_counts)
        x = mean[:, None] + sig[:, None] * rng.standard_normal((len(idx), samples))
        return rep, np.clip(np.rint(x), 0, ADC_MAX).mean(axis=1)

    return read


def run_adaptive_trials(
    model: Any,
    physics: Any,
    sources: np.ndarray | None,
    trials: int,
    samples: int,
    rng: np.random.Generator,
    slop_deg: float,
    quant_deg: float,
    *,
    max_readings: int = 12,
    stop_deg: float = 4.2,
    on_progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run T adaptive trials on simulated readings. Returns per trial: ``estimate`` (T, 2) degrees (NaN
    when not-found), ``cell`` (T, 2), ``ok`` (T,) a cell was named, ``readings`` (T,), ``covered`` (T,) the
    truth's fine cell lies in the 90 % region, ``status`` (T,) strings, ``poses`` (T, R, 2) commanded.
    ``on_progress(done, at_most)`` counts pose choices (see `run_adaptive`), for a progress bar."""
    from .localize.active import ActivePolicy
    from .localize.adaptive import run_adaptive
    from .localize.bayes import credible_region

    # The simulated servo has no move history (its backlash is folded into the random error), so the
    # localizer must not apply the model's servo play either: it blurs by the model's pose_sigma_deg.
    policy = ActivePolicy(model, samples, servo_model=False)
    run = run_adaptive(
        policy,
        simulated_reader(physics, sources, samples, rng, slop_deg, quant_deg),
        trials,
        max_readings=max_readings,
        stop_deg=stop_deg,
        on_progress=on_progress,
    )
    status = np.array([r["status"] for r in run.results])
    ok = status != "not-found"
    est = np.array([r["estimate_deg"] if r["estimate_deg"] else [np.nan, np.nan] for r in run.results], float)
    cell = np.array([r["peak_cell"] if r["peak_cell"] else [-99, -99] for r in run.results], int)
    covered = np.zeros(trials, bool)
    if sources is not None:
        g = policy.grid
        fy, fp = g.deg_to_cell(sources[:, 0], sources[:, 1])
        cells = run.belief.cells
        masks, _ = credible_region(cells / cells.sum(axis=(-2, -1), keepdims=True), 0.9)
        covered = masks[np.arange(trials), fy, fp] & ok
    return {
        "estimate": est,
        "cell": cell,
        "ok": ok,
        "readings": run.readings_used,
        "covered": covered,
        "status": status,
        "poses": run.poses,
    }


def score_adaptive(res: dict[str, Any], sources: np.ndarray | None, grid: Grid) -> dict[str, Any]:
    """The summary statistics of `run_adaptive_trials` (see the module docstring)."""
    n = len(res["status"])
    st = res["status"]
    out: dict[str, Any] = {
        "trials": n,
        "readings_mean": float(np.mean(res["readings"])),
        "readings_p90": float(np.percentile(res["readings"], 90)),
        "status": {k: float(np.mean(st == k)) for k in ("localized", "ambiguous", "not-found")},
    }
    if sources is None:
        out["not_found_rate"] = float(np.mean(st == "not-found"))
        return out
    ok = res["ok"]
    err_deg = np.where(ok, np.hypot(*(res["estimate"] - sources).T), np.inf)
    tc = np.stack(grid.deg_to_cell(sources[:, 0], sources[:, 1]), axis=-1)
    err_cells = np.where(ok, np.abs(res["cell"] - tc).max(axis=-1), 10**6)
    res["err_deg"], res["err_cells"] = err_deg, err_cells

    def pct(x: np.ndarray, q: float) -> float | None:
        v = float(np.percentile(x, q))
        return v if np.isfinite(v) and v < 10**6 else None

    out.update(
        {
            "median_deg": pct(err_deg, 50),
            "p90_deg": pct(err_deg, 90),
            "median_cells": pct(err_cells, 50),
            "p90_cells": pct(err_cells, 90),
            "within_1_cell": float(np.mean(err_cells <= 1)),
            "within_2_cells": float(np.mean(err_cells <= 2)),
            "credible90_coverage": float(np.mean(res["covered"])),
            "insufficient": float(np.mean(~ok)),
        }
    )
    return out
