"""The adaptive plan: choose a pose, read, update, repeat, for one trial or for T trials at once.

`run_adaptive` is the loop of ``seres-hil locate`` and of ``evaluate --plan adaptive``. It owns no I/O:
readings come from a callback, ``read(trial_indices, poses) -> (reported_poses, counts)``, which moves a
module (or simulates T of them) to the commanded poses and returns the mean of n samples per trial.

A trial stops when its 90 % credible region is one connected part whose area is at most ``stop_deg²``
(and P(no beacon) is below `FOUND_P_NONE`), when P(no beacon) reaches `NOT_FOUND_P_NONE`, or after ``max_readings``.

Where the detector points: with a model whose calibration fitted the servo's play (``model.servo_play``,
from sweeps in both directions), each update uses the commanded poses through that play
(`seres_hil.localize.servo_play`: the shaft lags half the backlash on the side it came from) and blurs by
the slop only; the step records carry it as ``shaft_deg``. ``policy.servo_model = False`` takes the
reported pose as where the detector points.

Choosing the second pose of many trials at once: the belief after the first reading is a function of
that reading alone (the first pose is the same in every trial), so the choice is cached by the
reading rounded to 1/n count (computed once from the commanded pose); every later choice is computed
from the trial's own belief.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from seres_hil.grid import Grid
from seres_hil.localize.active import ActivePolicy
from seres_hil.localize.bayes import credible_region
from seres_hil.localize.sequential import Belief, summarize
from seres_hil.localize.servo_play import ShaftEstimate

__all__ = ["FOUND_P_NONE", "NOT_FOUND_P_NONE", "AdaptiveRun", "run_adaptive", "region_area_deg2"]

FOUND_P_NONE = 0.01
NOT_FOUND_P_NONE = 0.99

ReadFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class AdaptiveRun:
    """What `run_adaptive` did, per trial.

    Attributes:
        poses: (T, R, 2) commanded poses, degrees (NaN after a trial stopped).
        reported: (T, R, 2) reported poses, degrees.
        counts: (T, R) readings (mean counts).
        gains: (T, R) expected gain of each chosen pose, nats.
        readings_used: (T,) readings per trial.
        belief: the final `Belief` of all trials.
        results: per trial, the `summarize` dict.
    """

    poses: np.ndarray
    reported: np.ndarray
    counts: np.ndarray
    gains: np.ndarray
    readings_used: np.ndarray
    belief: Belief
    results: list[dict] = field(default_factory=list)


def region_area_deg2(cells: np.ndarray, grid: Grid, mass: float = 0.9) -> np.ndarray:
    """Area (deg²) of the smallest region holding ``mass`` of each map (..., n_yaw, n_pitch)."""
    b = np.asarray(cells, float)
    tot = b.sum(axis=(-2, -1), keepdims=True)
    _, n = credible_region(b / np.where(tot > 0, tot, 1.0), mass)
    return np.asarray(n) * grid.cell_deg**2


def run_adaptive(
    policy: ActivePolicy,
    read: ReadFn,
    trials: int = 1,
    *,
    max_readings: int = 12,
    stop_deg: float = 4.2,
    on_step: Callable[[int, dict], None] | None = None,
    detail: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> AdaptiveRun:
    """Run T sequential trials with one policy (see the module docstring).

    Args:
        policy: the tables for the model, sample count and candidate poses.
        read: ``read(trial_indices (k,), poses (k, 2) deg) -> (reported (k, 2) deg, counts (k,))``.
        trials: number of trials T run side by side.
        max_readings: most readings per trial.
        stop_deg: stop when the 90 % region's area is at most stop_deg² (deg²).
        on_step: called as ``on_step(trial, record)`` after every reading with the step's record
            (pose, reported pose, counts, expected gain, posterior summary).
        detail: also put two arrays (not JSON) in each record, for a live view: ``gains_nats`` (C,), the
            expected gain of every candidate when this pose was chosen, and ``cells`` (n_yaw, n_pitch), the
            posterior P(cell, beacon in view) after the reading.
        on_progress: called as ``on_progress(done, at_most)`` after every pose choice and every reading
            round (cheap: for a progress bar): poses chosen so far over all trials, and the most there can
            be (T x max_readings at first; it shrinks as trials stop).
    """
    T, R = int(trials), int(max_readings)
    grid, n = policy.grid, policy.samples
    bel = _new_belief(policy, T)
    poses = np.full((T, R, 2), np.nan)
    reported = np.full((T, R, 2), np.nan)
    counts = np.full((T, R), np.nan)
    gains = np.full((T, R), np.nan)
    used = np.zeros(T, dtype=int)
    active = np.ones(T, dtype=bool)
    second: dict[int, tuple[int, float, np.ndarray]] = {}
    play = ShaftEstimate.for_model(policy.model, T) if getattr(policy, "servo_model", True) else None
    first_idx, first_gains = policy.first_choice
    chosen = 0  # poses chosen so far, over all trials (for on_progress)
    for r in range(R):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        bound = chosen + idx.size * (R - r)
        choice = np.empty(idx.size, dtype=int)
        gain = np.empty(idx.size)
        gmap: list[np.ndarray] = [first_gains] * idx.size  # every candidate's gain at this choice
        for j, t in enumerate(idx):
            if r == 0:
                choice[j], gain[j] = first_idx, first_gains[first_idx]
                continue
            if r == 1:
                key = int(round(counts[t, 0] * n))
                if key not in second:
                    second[key] = _second_choice(policy, first_idx, key / n)
                choice[j], gain[j], gmap[j] = second[key]
                continue
            c, g = policy.choose(np.exp(bel.log_cells[t]), float(np.exp(bel.log_none[t])))
            choice[j], gain[j], gmap[j] = c, g[c], g
            if on_progress is not None:
                on_progress(chosen + j + 1, bound)
        chosen += idx.size
        cmd = policy.candidates[choice]
        rep, cnt = read(idx, cmd)
        rep = np.asarray(rep, float).reshape(-1, 2)
        cnt = np.asarray(cnt, float).ravel()
        at, sd = (rep, None) if play is None else play.move(idx, rep)
        sub = _new_belief(policy, idx.size)
        sub.log_cells, sub.log_none = bel.log_cells[idx], bel.log_none[idx]
        if sub.pose_sigma_deg is None:  # no fixed blur given to the policy: the play's, else the model's
            sub.pose_sigma_deg = sd
        table = None
        tabulated = getattr(policy, "mu", None)  # a range-aware policy keeps no direction-only table
        if tabulated is not None and np.all(np.abs(at - cmd) < 1e-9):  # read at the commanded candidates
            table = tabulated[choice].reshape((idx.size,) + grid.shape)
        if table is None:
            sub.update(policy.model, at, cnt, n)
        else:
            sub.update(policy.model, at, cnt, n, mu=table)
        bel.log_cells[idx], bel.log_none[idx] = sub.log_cells, sub.log_none
        poses[idx, r], reported[idx, r], counts[idx, r], gains[idx, r] = cmd, rep, cnt, gain
        used[idx] += 1
        cells = sub.cells  # the direction (marginal, for a belief with a range axis)
        area = region_area_deg2(cells, grid)
        pn = np.exp(sub.log_none)
        done = (area <= stop_deg**2) & (pn < FOUND_P_NONE)
        for q in np.flatnonzero(done):
            done[q] = single_mode(cells[q], grid)
        done |= pn >= NOT_FOUND_P_NONE
        if on_step is not None:
            for j, t in enumerate(idx):
                rec = {
                    "reading": r + 1,
                    "cmd": cmd[j].tolist(),
                    "pose": rep[j].tolist(),
                    **({} if play is None else {"shaft_deg": [round(float(v), 3) for v in at[j]]}),
                    "counts": float(cnt[j]),
                    "expected_gain_nats": float(gain[j]),
                    "posterior": summarize(cells[j], float(pn[j]), grid),
                }
                if hasattr(policy, "extra_summary"):  # e.g. the range estimate (localize/ranged.py)
                    rec["posterior"].update(policy.extra_summary(sub, j))
                if detail:
                    rec["gains_nats"], rec["cells"] = gmap[j], cells[j]
                on_step(int(t), rec)
        active[idx[done]] = False
        if on_progress is not None:
            on_progress(chosen, chosen + int(active.sum()) * (R - r - 1))
    final = bel.cells
    results = [summarize(final[t], float(np.exp(bel.log_none[t])), grid) for t in range(T)]
    if hasattr(policy, "extra_summary"):
        for k, res in enumerate(results):
            res.update(policy.extra_summary(bel, k))
    for k, res in enumerate(results):
        res["readings_used"] = int(used[k])
    return AdaptiveRun(poses, reported, counts, gains, used, bel, results)


def _new_belief(policy: ActivePolicy, trials: int | None) -> Belief:
    """The policy's own belief if it has one (``new_belief``: e.g. direction x range), else a `Belief`."""
    make = getattr(policy, "new_belief", None)
    if make is not None:
        return make(trials)
    return Belief(policy.grid, trials, pose_sigma_deg=getattr(policy, "pose_sigma_deg", None))


def single_mode(cells: np.ndarray, grid: Grid, mass: float = 0.9) -> bool:
    """True when the ``mass`` credible region of a map is one connected part (8-neighbours)."""
    from scipy import ndimage

    b = np.asarray(cells, float)
    mask, _ = credible_region(b / b.sum(), mass)
    return ndimage.label(mask, structure=np.ones((3, 3), bool))[1] == 1


def _second_choice(policy: ActivePolicy, first_idx: int, reading: float) -> tuple[int, float, np.ndarray]:
    """(candidate, its gain, every candidate's gain (C,)) of the second pose after ``reading`` (counts) at
    the first pose."""
    b = _new_belief(policy, None)
    b.update(policy.model, policy.candidates[first_idx], np.asarray(reading), policy.samples)
    c, g = policy.choose(np.exp(b.log_cells), float(np.exp(b.log_none)))
    return c, float(g[c]), g
