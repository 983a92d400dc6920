"""One beacon or two: model comparison, pose choice over both models, and each beacon's region (pure math).

Hypotheses (priors in `MODEL_PRIOR`):
    * none: no beacon in view (every reading is the far-field level);
    * one beacon, in one cell;
    * two beacons (as bright as each other; their light adds at the detector: the expected reading is
      ``mu(a) + mu(b) - far_field``), an unordered pair of cells at least `MIN_SEPARATION_DEG` apart
      (closer pairs look like one brighter beacon and are left to the one-beacon model).
The number of beacons is chosen by evidence: the marginal likelihood of the readings under each model,
on the same grid (the paper's 24 x 24 grid of 4.2° cells; its 165 k pairs are cheap to update and the
reading model's cell spread makes the coarse cells tolerant of a beacon between centres). Occam's factor
is built in: the two-beacon prior spreads over every pair.

Where to look next: the expected information gain of the active localizer (`active.gain_of_bins`) over
the mixture of all hypotheses — none, single cells, pairs — the most probable 400 standing for the rest.

Each beacon's region (`beacon_summaries`), on the 1.4° fine grid: with one beacon, the sequential belief
(`Belief`); with two, the posterior of each beacon's direction given the other at its estimate (two rounds
of alternating conditionals from the most probable pair), summarized as the one-beacon case
(`sequential.summarize`: peak_cell, estimate_deg, credible90).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import logsumexp

from seres_hil.grid import Grid
from seres_hil.localize.active import ActivePolicy, _significant, gain_of_bins
from seres_hil.localize.reading import expected_counts, far_field_counts, log_likelihood, reading_variance
from seres_hil.localize.sequential import Belief, summarize
from seres_hil.localize.validate import check_readings

__all__ = ["MODEL_PRIOR", "MIN_SEPARATION_DEG", "MultiBelief", "run_multi", "beacon_summaries", "combined_result"]

#: Prior of (no beacon, one beacon, two beacons).
MODEL_PRIOR = (0.1, 0.6, 0.3)
#: Two beacons closer than this (degrees, in the yaw/pitch chart) are not a two-beacon hypothesis.
MIN_SEPARATION_DEG = 12.0
#: A pair this many nats below the most probable hypothesis is dropped for good (its mass is < e^-40).
PRUNE_NATS = 40.0
#: Stop early when the chosen model has this posterior and every beacon's region is small enough.
DECIDED = 0.99


class MultiBelief:
    """Posterior over none / one cell / a pair of cells (coarse grid) and the fine one-beacon belief.

    Attributes:
        l0: log P(none, readings); l1: (S,) log P(one, cell); l2: (Q,) log P(two, pair), jointly normalized.
        pairs: (Q, 2) coarse cell indices of every pair (flat).
        fine: the one-beacon `Belief` on the fine grid.
        readings: [(pose (2,), counts)] so far.
    """

    def __init__(
        self,
        fine: Grid,
        coarse: Grid | None = None,
        prior: tuple[float, float, float] = MODEL_PRIOR,
        min_sep_deg: float = MIN_SEPARATION_DEG,
    ):
        self.coarse = coarse or Grid()
        self.fine = Belief(fine)
        y, p = self.coarse.yaw_deg.ravel(), self.coarse.pitch_deg.ravel()
        ia, ib = np.triu_indices(y.size, k=1)
        keep = np.hypot(y[ia] - y[ib], p[ia] - p[ib]) >= min_sep_deg
        self.pairs = np.stack([ia[keep], ib[keep]], axis=1)
        self.l0 = math.log(prior[0])
        self.l1 = np.full(y.size, math.log(prior[1] / y.size))
        self.l2 = np.full(len(self.pairs), math.log(prior[2] / len(self.pairs)))
        self.readings: list[tuple[np.ndarray, float]] = []
        self._fine_mv: list[tuple[np.ndarray, np.ndarray]] = []  # fine-grid (mu, var) per reading, for the regions

    def update(self, model: Any, pose_deg: np.ndarray, counts: float, samples: int) -> None:
        """Bayes update of every model with one reading (mean of ``samples`` samples, counts) at a pose."""
        c = float(check_readings(np.asarray([counts]))[0])
        pose = np.asarray(pose_deg, float)
        self.fine.update(model, pose, np.asarray(c), samples)
        g = self.coarse
        mu, var = expected_counts(model, pose, g.yaw_deg, g.pitch_deg, g.cell_deg, samples)
        mu, var = mu.ravel(), var.ravel()
        blur = var - reading_variance(model, mu, samples)
        ff = far_field_counts(model)
        amax = float(model.adc_max)
        live = np.flatnonzero(self.l2 > -np.inf)  # pairs PRUNE_NATS below the best hypothesis stay out
        a, b = self.pairs[live, 0], self.pairs[live, 1]
        mu2 = mu[a] + mu[b] - ff
        var2 = reading_variance(model, mu2, samples) + blur[a] + blur[b]
        self.l0 += float(log_likelihood(c, ff, reading_variance(model, ff, samples), samples, amax))
        self.l1 = self.l1 + log_likelihood(c, mu, var, samples, amax)
        self.l2[live] += log_likelihood(c, mu2, var2, samples, amax)
        tot = logsumexp([self.l0, logsumexp(self.l1), logsumexp(self.l2[live])])
        self.l0, self.l1, self.l2 = self.l0 - tot, self.l1 - tot, self.l2 - tot
        top = max(self.l0, self.l1.max(), self.l2[live].max())
        self.l2[self.l2 < top - PRUNE_NATS] = -np.inf
        self.readings.append((pose, c))

    def model_posterior(self) -> np.ndarray:
        """(3,) P(no beacon), P(one), P(two) given the readings."""
        return np.exp([self.l0, logsumexp(self.l1), logsumexp(self.l2)])

    def gain(self, policy: ActivePolicy) -> np.ndarray:
        """Expected information gain (nats) of every candidate pose about the hypothesis (C,)."""
        fine_of = _fine_index(self.coarse, policy.grid)  # coarse cell -> fine cell at its centre
        live = np.flatnonzero(self.l2 > -np.inf)
        w_all = np.exp(np.concatenate([self.l1, self.l2[live]]))
        keep, w = _significant(w_all, policy.prune_mass, policy.max_cells)
        S = self.l1.size
        singles, pairs = keep[keep < S], self.pairs[live[keep[keep >= S] - S]]
        mu = policy.mu  # (C, fine cells)
        if mu is None:
            raise ValueError("the two-beacon localizer needs a direction policy that keeps its expected counts")
        ff = policy.mu_none
        mu_h = np.concatenate(
            [mu[:, fine_of[singles]], mu[:, fine_of[pairs[:, 0]]] + mu[:, fine_of[pairs[:, 1]]] - ff], axis=1
        )
        order = np.concatenate([np.flatnonzero(keep < S), np.flatnonzero(keep >= S)])
        bins = np.clip(np.searchsorted(policy.edges, mu_h) - 1, 0, policy.n_bins - 1)
        return gain_of_bins(policy, bins, w[order], float(np.exp(self.l0)))

    def best_pair_deg(self) -> np.ndarray:
        """(2, 2) the most probable pair's cell centres, degrees."""
        q = self.pairs[int(np.argmax(self.l2))]
        y, p = self.coarse.yaw_deg.ravel(), self.coarse.pitch_deg.ravel()
        return np.array([[y[q[0]], p[q[0]]], [y[q[1]], p[q[1]]]])


def _fine_index(coarse: Grid, fine: Grid) -> np.ndarray:
    """(S,) flat fine-grid index of every coarse cell's centre."""
    iy, ip = fine.deg_to_cell(coarse.yaw_deg.ravel(), coarse.pitch_deg.ravel())
    return np.asarray(iy) * fine.n_pitch + np.asarray(ip)


def _conditional(model: Any, mb: MultiBelief, other_deg: np.ndarray, samples: int) -> np.ndarray:
    """P(beacon A's fine cell | readings, beacon B at ``other_deg``) (n_yaw, n_pitch), uniform prior over
    the workspace."""
    from calibration.geometry import detector_offsets

    ff = far_field_counts(model)
    amax = float(model.adc_max)
    fine = mb.fine.grid
    ll = Belief(fine).log_cells  # the workspace prior (uniform inside, -inf outside)
    for i, (pose, c) in enumerate(mb.readings):
        if i == len(mb._fine_mv):
            mb._fine_mv.append(expected_counts(model, pose, fine.yaw_deg, fine.pitch_deg, fine.cell_deg, samples))
        mu, var = mb._fine_mv[i]
        blur = var - reading_variance(model, mu, samples)
        m_other = float(model.brightness(*detector_offsets(pose[0], pose[1], other_deg[0], other_deg[1])))
        tot = mu + m_other - ff
        ll = ll + log_likelihood(c, tot, reading_variance(model, tot, samples) + blur, samples, amax)
    p = np.exp(ll - logsumexp(ll))
    return p


def beacon_summaries(mb: MultiBelief, model: Any, samples: int, n: int) -> list[dict]:
    """Each beacon's summary (`summarize` on the fine grid) for ``n`` = 1 or 2 beacons (see the module
    docstring); an empty list for 0."""
    fine = mb.fine.grid
    if n == 0:
        return []
    if n == 1:
        return [summarize(mb.fine.cells, 0.0, fine)]
    est = mb.best_pair_deg()
    cells: dict[int, np.ndarray] = {}  # beacon -> its conditional map, refined twice in turn
    for _ in range(2):
        for i in (0, 1):
            cells[i] = _conditional(model, mb, est[1 - i], samples)
            s = summarize(cells[i], 0.0, fine)
            est[i] = s["estimate_deg"]
    return [summarize(cells[i], 0.0, fine) for i in (0, 1)]


@dataclass
class MultiRun:
    """What `run_multi` did: poses (R, 2), reported (R, 2), counts (R,), the final belief and result."""

    poses: np.ndarray
    reported: np.ndarray
    counts: np.ndarray
    belief: MultiBelief
    result: dict = field(default_factory=dict)


def run_multi(
    policy: ActivePolicy,
    read: Callable[[np.ndarray], tuple[np.ndarray, float]],
    *,
    max_readings: int = 16,
    stop_deg: float = 4.2,
    max_beacons: int = 2,
    on_step: Callable[[dict], None] | None = None,
) -> MultiRun:
    """Localize one or two beacons with readings chosen by expected gain over both models.

    ``read(pose (2,) deg) -> (reported pose (2,) deg, mean counts)``. Stops after ``max_readings``, or
    earlier when the chosen number of beacons has posterior `DECIDED` and every beacon's 90 % region is
    one part of at most ``stop_deg²``. The result: ``beacon_count`` (0, 1, 2), ``beacon_count_posterior``,
    ``beacons`` (each {peak_cell, estimate_deg, credible90, status}), ``readings_used``.
    """
    if max_beacons not in (1, 2):
        raise ValueError(f"max_beacons {max_beacons}: 1 or 2")
    prior = MODEL_PRIOR if max_beacons == 2 else (MODEL_PRIOR[0], 1 - MODEL_PRIOR[0], 1e-300)
    mb = MultiBelief(policy.grid, prior=prior)
    n = policy.samples
    poses, reported, counts = [], [], []
    result: dict = {}
    for r in range(int(max_readings)):
        g = mb.gain(policy)
        c = int(np.argmax(g))
        cmd = policy.candidates[c]
        rep, cnt = read(cmd)
        mb.update(policy.model, np.asarray(rep, float), float(cnt), n)
        poses.append(cmd)
        reported.append(np.asarray(rep, float))
        counts.append(float(cnt))
        post = mb.model_posterior()
        k = int(np.argmax(post))
        done = False
        if post[k] >= DECIDED:
            beacons = beacon_summaries(mb, policy.model, n, k) if k else []
            done = all(b["credible90"]["parts"] == 1 and b["credible90"]["area_deg2"] <= stop_deg**2 for b in beacons)
        if on_step is not None:
            one = summarize(mb.fine.cells, float(mb.fine.p_none), mb.fine.grid)  # the one-beacon view
            on_step(
                {
                    "reading": r + 1,
                    "cmd": cmd.tolist(),
                    "pose": list(map(float, rep)),
                    "counts": float(cnt),
                    "expected_gain_nats": float(g[c]),
                    "posterior": {**one, "p_none": round(float(post[0]), 6)},
                    "beacon_count_posterior": [round(float(x), 6) for x in post],
                }
            )
        if done:
            break
    post = mb.model_posterior()
    k = int(np.argmax(post))
    beacons = beacon_summaries(mb, policy.model, n, k)
    keys = ("status", "peak_cell", "estimate_deg", "p_peak", "credible90")
    result = {
        "beacon_count": k,
        "beacon_count_posterior": [round(float(x), 6) for x in post],
        "beacons": [{key: b[key] for key in keys} for b in beacons],
        "readings_used": len(counts),
    }
    return MultiRun(np.array(poses), np.array(reported), np.array(counts), mb, result)


def combined_result(res: dict) -> dict:
    """The `run_multi` result in the one-beacon result's shape (``locate``'s fields from the first beacon,
    status ``localized`` only when every beacon is), plus ``beacon_count``, ``beacon_count_posterior`` and
    ``beacons``."""
    bs = res["beacons"]
    out = {
        "status": "not-found",
        "peak_cell": None,
        "estimate_deg": None,
        "p_peak": None,
        "p_none": res["beacon_count_posterior"][0],
        "credible90": {"area_deg2": 0.0, "polygon": [], "parts": 0, "cells": 0},
    }
    if bs:
        out.update({k: bs[0][k] for k in ("peak_cell", "estimate_deg", "p_peak", "credible90")})
        out["status"] = "localized" if all(b["status"] == "localized" for b in bs) else "ambiguous"
    return {
        **out,
        "readings_used": res["readings_used"],
        "beacon_count": res["beacon_count"],
        "beacon_count_posterior": res["beacon_count_posterior"],
        "beacons": bs,
    }
