"""Elliptical Intersection Method (EIM) of Payne et al.: sampling ellipses, their intersections, clustering.

Each sample taken at detector pose (h, k) (yaw, pitch, degrees) with brightness B gives an ellipse of
candidate source directions

    (theta - h)^2 / a^2 + (phi - k)^2 / b^2 - 1 = 0,        (a, b) = model.offsets(B)

with axes parallel to yaw and pitch. Every pair of ellipses is intersected (`ellipse.intersect_pairs`:
the resultant quartic, closed form, vectorized; the paper's erratum is documented there), and the
source is the centre of mass of the intersections after one outlier-rejection pass (paper, section 2).

Clustering (paper): centre of mass of all intersections, drop those farther from it than the mean
distance, recompute. Fewer than `min_intersections` (3) intersections -> status "insufficient" and
``estimate_deg is None``; no estimate is made up. Near a triangle pose this is the common case: a
saturated (zero-size) or tiny ellipse meets no other, so a beacon within about 6° of a pose is
"insufficient" 99-100 % of the time on the bench mock; `evaluate` therefore also scores EIM over all
trials, an insufficient trial counted as a miss.

One implementation: `eim_batch` works on T sample sets at once; `eim` and `eim_ellipses` call it with
T = 1. `eim_lsq.eim_lsq` finds the direction that best satisfies all ellipses instead, and works when
they do not meet.

What the closed form assumes: flat offsets
------------------------------------------
The ellipse above is written in flat offsets, (theta - h, phi - k) = beacon - pose. The detector is on a
pan/tilt mount and sees the beacon in its own rotated frame (`calibration.geometry.detector_offsets`):
a yaw difference at pitch phi is worth about cos(phi) of it, so the true iso-brightness curve of a
reading, drawn in (yaw, pitch), is not an axis-parallel ellipse away from the equator. The closed-form
intersection needs the axis-parallel ellipse (the resultant is a quartic only for conics), so EIM
keeps the paper's flat offsets. The cost, measured on exact readings of an ideal lobe (a / b = 45 / 36) as
the detector sees them, beacons anywhere in the ±50° workspace that all three triangle poses see
(``python bench/localize.py``, keys ``eim_flat_geometry_*``; clustering iterated, which is exact on flat
ellipses): the flat intersections miss the beacon by a median of 1.1°, p90 10.4°, at worst 15° (where the
ellipses cut at shallow angles, a few degrees of offset error move the intersection far). `eim_lsq`
evaluates each ellipse in the detector frame (``geometry="detector"``, its default) and recovers those
beacons exactly (p90 3e-14°; with ``geometry="flat"`` median 0.34°, p90 1.3°). On the bench mock's
Monte Carlo (2000 trials, seed 1, paper's plan) the change is small beside the model's own errors:
eim-lsq median 12.9° -> 12.8° for beacons within ±25°, p90 62.2° -> 60.9° over ±50°; on the ideal
preset within ±15° its median halves, 0.26° -> 0.12°.
"""

from __future__ import annotations

from itertools import combinations
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from seres_hil.localize.ellipse import check_solver, intersect_pairs
from seres_hil.localize.result import EIMBatchResult, EIMResult
from seres_hil.localize.validate import check_readings

__all__ = [
    "PAPER_OOR_AXES",
    "EXTREME_OOR_AXES",
    "EIM_OPTIONS",
    "ellipses_from_readings",
    "cluster_intersections",
    "eim",
    "eim_ellipses",
    "eim_batch",
]

#: Out-of-range substitute semi-axes (yaw, pitch), degrees: "bare minimum" offset of the model.
PAPER_OOR_AXES: tuple[float, float] = (45.0, 36.0)
#: The paper's alternative: the absolute extreme offset measured at 0 % intensity.
EXTREME_OOR_AXES: tuple[float, float] = (50.0, 50.0)
#: The options of `eim` (and `eim_batch`, which takes all but oor_axes), with their defaults.
EIM_OPTIONS: dict[str, Any] = {
    "oor_axes": None,
    "solver": "closed",
    "min_intersections": 3,
    "rounds": 1,
    "point_tol": 1e-6,
    "n_starts": 8,
    "deflate": False,
    "max_iter": 200,
}


# ============================================================================ ellipses from data
def ellipses_from_readings(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    oor_axes: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sampling ellipses (h, k, a, b) in degrees and the out-of-range mask, any leading shape.

    Args:
        poses_deg: (..., 2) detector (yaw, pitch) at each sample, degrees.
        counts: (...) brightness, ADC counts.
        model: SensorModel-like; ``model.offsets(counts) -> (a_deg, b_deg, out_of_range)``.
        oor_axes: semi-axes (yaw, pitch) in degrees substituted for out-of-range readings, e.g.
            `PAPER_OOR_AXES` (45, 36) or `EXTREME_OOR_AXES` (50, 50). None: keep what the model
            returns, falling back to `PAPER_OOR_AXES` where that is not finite.
    """
    poses = np.asarray(poses_deg, dtype=float)
    c = check_readings(counts)
    if poses.shape[-1] != 2 or poses.shape[:-1] != c.shape:
        raise ValueError(f"poses_deg shape {poses.shape} does not match counts shape {c.shape}")
    a, b, oor = model.offsets(c)
    a = np.abs(np.asarray(a, dtype=float))
    b = np.abs(np.asarray(b, dtype=float))
    oor = np.asarray(oor, dtype=bool)
    if a.shape != c.shape or b.shape != c.shape or oor.shape != c.shape:
        a, b, oor = (np.array(np.broadcast_to(v, c.shape)) for v in (a, b, oor))
    if oor.any():
        if oor_axes is not None:
            sub_a = sub_b = oor
            ya, yb = oor_axes
        else:
            sub_a = sub_b = oor & ~(np.isfinite(a) & np.isfinite(b))
            ya, yb = PAPER_OOR_AXES
        a = np.where(sub_a, abs(float(ya)), a)
        b = np.where(sub_b, abs(float(yb)), b)
    return poses[..., 0].copy(), poses[..., 1].copy(), a, b, oor


# ============================================================================ clustering
def cluster_intersections(points: ArrayLike, min_intersections: int = 3, rounds: int | None = 1):
    """The paper's clustering: centre of mass, drop points farther than the mean distance, recompute.

    Args:
        points: (M, 2) intersections, degrees.
        min_intersections: fewer points -> no estimate.
        rounds: outlier-rejection passes; 1 is the paper. None repeats until the kept set stops
            changing, never going below `min_intersections` points (an improvement: secondary
            intersections near the source otherwise bias the estimate).
    Returns:
        (kept_mask (M,) bool, estimate (2,) degrees or None).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    est, kept, cnt = _cluster_batch(
        np.zeros(len(pts), dtype=np.intp), pts[:, 0], pts[:, 1], 1, min_intersections, rounds
    )
    return kept, (None if np.isnan(est[0]).any() else est[0])


def _cluster_batch(trial: np.ndarray, x: np.ndarray, y: np.ndarray, T: int, min_intersections: int, rounds: int | None):
    """Vectorized `cluster_intersections` over trials: (estimate (T,2), kept (n,), count (T,))."""
    cnt = np.bincount(trial, minlength=T)
    keep = np.ones(len(trial), dtype=bool)
    limit = 1 if rounds == 1 else (max(int(cnt.max(initial=1)), 1) if rounds is None else rounds)
    active = cnt >= max(min_intersections, 1)
    for _ in range(limit):
        t, w = trial, keep.astype(float)
        nk = np.bincount(t, weights=w, minlength=T)
        nks = np.maximum(nk, 1.0)
        cx = np.bincount(t, weights=x * w, minlength=T) / nks
        cy = np.bincount(t, weights=y * w, minlength=T) / nks
        d = np.hypot(x - cx[t], y - cy[t])
        dm = np.bincount(t, weights=d * w, minlength=T) / nks
        new = keep & (d <= dm[t] * (1.0 + 1e-9) + 1e-12)
        if rounds is None:
            nnew = np.bincount(t, weights=new.astype(float), minlength=T)
            ok_t = (nnew >= min_intersections) & active
            new = np.where(ok_t[t], new, keep)
            if np.array_equal(new, keep):
                break
        keep = new
    w = keep.astype(float)
    nk = np.maximum(np.bincount(trial, weights=w, minlength=T), 1.0)
    est = np.stack(
        [np.bincount(trial, weights=x * w, minlength=T) / nk, np.bincount(trial, weights=y * w, minlength=T) / nk],
        axis=1,
    )
    est[~active] = np.nan
    return est, keep & active[trial], cnt


# ============================================================================ EIM
def _eim_arrays(
    h: np.ndarray,
    k: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    solver: str,
    min_intersections: int,
    rounds: int | None,
    point_tol: float,
    n_starts: int,
    deflate: bool,
    max_iter: int,
) -> SimpleNamespace:
    """The intersections and clusters of T sample sets (h, k, a, b each (T, N), degrees), compressed."""
    check_solver(solver)
    if h.ndim != 2 or not (h.shape == k.shape == a.shape == b.shape):
        raise ValueError("expected four arrays of the same shape (T, N)")
    T, n = h.shape
    pairs = np.array(list(combinations(range(n), 2)), dtype=int).reshape(-1, 2)
    npair = len(pairs)
    i, j = pairs[:, 0], pairs[:, 1]
    a, b = np.abs(a), np.abs(b)
    own, x, y, co, dg = intersect_pairs(
        h[:, i].ravel(),
        k[:, i].ravel(),
        a[:, i].ravel(),
        b[:, i].ravel(),
        h[:, j].ravel(),
        k[:, j].ravel(),
        a[:, j].ravel(),
        b[:, j].ravel(),
        solver=solver,
        point_tol=point_tol,
        n_starts=n_starts,
        deflate=deflate,
        max_iter=max_iter,
    )
    trial = own // max(npair, 1)
    est, kept, cnt = _cluster_batch(trial, x, y, T, min_intersections, rounds)
    return SimpleNamespace(
        T=T,
        pairs=pairs,
        trial=trial,
        pair=own % max(npair, 1),
        x=x,
        y=y,
        kept=kept,
        estimate=est,
        count=cnt,
        ok=cnt >= max(min_intersections, 1),
        coincident=co.reshape(T, npair),
        degenerate=dg.reshape(T, npair),
    )


def eim_batch(
    h: ArrayLike,
    k: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    *,
    solver: str = "closed",
    min_intersections: int = 3,
    rounds: int | None = 1,
    point_tol: float = 1e-6,
    n_starts: int = 8,
    deflate: bool = False,
    max_iter: int = 200,
) -> EIMBatchResult:
    """EIM for T independent sample sets at once (numpy-vectorized; for Monte Carlo).

    Args:
        h, k, a, b: (T, N) ellipse centres and semi-axes, degrees (N = 3 for a triangle).
        solver, min_intersections, rounds, point_tol, n_starts, deflate, max_iter: as `eim`.
    Returns:
        `EIMBatchResult`; per trial the same intersections and estimate as `eim_ellipses`.
    """
    h, k, a, b = (np.asarray(v, dtype=float) for v in (h, k, a, b))
    r = _eim_arrays(h, k, a, b, solver, min_intersections, rounds, point_tol, n_starts, deflate, max_iter)
    T, trial = r.T, r.trial
    M = 4 * len(r.pairs)
    start = np.cumsum(r.count) - r.count
    slot = np.arange(len(trial)) - start[trial]
    inside = slot < M
    lin = (trial * M + slot)[inside]
    inter = np.full((T * M, 2), np.nan)
    inter[lin, 0] = r.x[inside]
    inter[lin, 1] = r.y[inside]
    valid = np.zeros(T * M, dtype=bool)
    valid[lin] = True
    keptm = np.zeros(T * M, dtype=bool)
    keptm[lin] = r.kept[inside]
    return EIMBatchResult(r.estimate, r.ok, r.count, inter.reshape(T, M, 2), valid.reshape(T, M), keptm.reshape(T, M))


def eim_ellipses(
    h: ArrayLike,
    k: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    *,
    out_of_range: ArrayLike | None = None,
    solver: str = "closed",
    min_intersections: int = 3,
    rounds: int | None = 1,
    point_tol: float = 1e-6,
    n_starts: int = 8,
    deflate: bool = False,
    max_iter: int = 200,
) -> EIMResult:
    """EIM on given ellipses (h, k, a, b), each (N,), degrees (`eim_batch` with T = 1). See `eim`."""
    hh, kk, aa, bb = (np.asarray(v, dtype=float).ravel() for v in (h, k, a, b))
    if not (len(hh) == len(kk) == len(aa) == len(bb)):
        raise ValueError("h, k, a, b must have the same length")
    ell = np.stack([hh, kk, np.abs(aa), np.abs(bb)], axis=1)
    oor = np.zeros(len(hh), dtype=bool) if out_of_range is None else np.asarray(out_of_range, dtype=bool)
    r = _eim_arrays(
        hh[None],
        kk[None],
        aa[None],
        bb[None],
        solver,
        min_intersections,
        rounds,
        point_tol,
        n_starts,
        deflate,
        max_iter,
    )
    info: dict = {"solver": solver, "rounds": rounds}
    if r.coincident.any():
        info["coincident_pairs"] = [tuple(int(v) for v in r.pairs[p]) for p in np.nonzero(r.coincident[0])[0]]
    if r.degenerate.any():
        info["degenerate_pairs"] = [tuple(int(v) for v in r.pairs[p]) for p in np.nonzero(r.degenerate[0])[0]]
    inter = np.stack([r.x, r.y], axis=1).reshape(-1, 2)
    pair_index = r.pairs[r.pair].reshape(-1, 2)
    if not r.ok[0]:
        return EIMResult("eim", ell, oor, inter, pair_index, inter[r.kept], None, "insufficient", info)
    return EIMResult("eim", ell, oor, inter, pair_index, inter[r.kept], r.estimate[0].copy(), "ok", info)


def eim(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    grid: Any = None,
    oor_axes: tuple[float, float] | None = None,
    solver: str = "closed",
    min_intersections: int = 3,
    rounds: int | None = 1,
    point_tol: float = 1e-6,
    n_starts: int = 8,
    deflate: bool = False,
    max_iter: int = 200,
) -> EIMResult:
    """Elliptical Intersection Method on N >= 2 readings (the paper uses a triangle of 3).

    Args:
        poses_deg: (N, 2) detector (yaw, pitch) at each reading, degrees.
        counts: (N,) brightness readings, ADC counts (finite, >= 0).
        model: SensorModel-like (duck-typed ``offsets``).
        grid: unused (accepted for a uniform localizer signature).
        oor_axes: substitute semi-axes for out-of-range readings (see `ellipses_from_readings`).
        solver: "closed" (default), "companion" or "newton" (the paper's Newton-Raphson, a reference).
        min_intersections: fewer intersections than this -> status "insufficient".
        rounds: clustering passes, 1 = paper; None = until stable (see `cluster_intersections`).
        point_tol: tolerance for a zero-size (saturated) ellipse to lie on another ellipse.
        n_starts, deflate, max_iter: Newton solver only: starting guesses per pair, deflation of found
            roots, and iterations per start before giving up.
    Returns:
        `EIMResult` (estimate_deg is None unless status == "ok").
    """
    poses = np.asarray(poses_deg, dtype=float).reshape(-1, 2)
    h, k, a, b, oor = ellipses_from_readings(poses, np.ravel(counts), model, oor_axes=oor_axes)
    return eim_ellipses(
        h,
        k,
        a,
        b,
        out_of_range=oor,
        solver=solver,
        min_intersections=min_intersections,
        rounds=rounds,
        point_tol=point_tol,
        n_starts=n_starts,
        deflate=deflate,
        max_iter=max_iter,
    )
