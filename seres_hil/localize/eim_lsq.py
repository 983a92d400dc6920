"""Least-squares EIM: the direction that best satisfies all sampling ellipses, batched over trials.

For a candidate direction x and reading i (ellipse centre (h_i, k_i) = the pose, semi-axes (a_i, b_i) =
model.offsets(B_i), degrees) the residual is the signed distance in degrees from x to the ellipse along
the ray from its centre, positive outside:

    d_i(x) = r - r / rho,    r = |o|,  rho = |(o_yaw / a_i, o_pitch / b_i)|,  o = offset of x from pose i

With ``geometry="detector"`` (the default) the offset o is the beacon's position in the detector's own
frame at that pose (`calibration.geometry.detector_offsets`): the ellipse is the reading's iso-brightness
curve as the pan/tilt detector sees it, and r is the true angle between axis and beacon. With
``geometry="flat"`` it is the paper's o = x - pose. Out-of-range readings either count as ellipses with
the substitute axes (``oor_mode="ellipse"``, the paper) or only penalize being inside their detection
ellipse (``"outside"``: d_i = min(d_i, 0)).

The sum of squared residuals is minimized by Levenberg-Marquardt, vectorized over all trials and
starts at once in numpy (central-difference Jacobian, Marquardt's diagonal scaling, projected onto
``bounds_deg`` if given), from the best `n_best` (by cost) of: the EIM cluster estimate, the pairwise
intersections, eight points on each two-sided ellipse and the centroid of the poses. `eim_lsq_batch` is
the one implementation; `eim_lsq` and `eim_lsq_ellipses` call it with T = 1. Until issue 13 this was one
`scipy.optimize.least_squares` fit per trial (86 % of `evaluate --methods all`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from calibration.geometry import detector_offsets
from seres_hil.localize.eim import eim_batch, eim_ellipses, ellipses_from_readings
from seres_hil.localize.result import EIMLsqBatchResult, EIMResult

__all__ = ["GEOMETRIES", "OOR_MODES", "EIM_LSQ_OPTIONS", "eim_lsq", "eim_lsq_ellipses", "eim_lsq_batch"]

GEOMETRIES = ("detector", "flat")
OOR_MODES = ("ellipse", "outside")
#: The options of `eim_lsq` with their defaults.
EIM_LSQ_OPTIONS: dict[str, Any] = {
    "oor_axes": None,
    "oor_mode": "ellipse",
    "x0": None,
    "bounds_deg": None,
    "min_samples": 3,
    "geometry": "detector",
    "n_best": 3,
    "max_iter": 100,
}
_ANGLES = np.linspace(0, 2 * np.pi, 8, endpoint=False)
_FD = 1e-6  # deg, central-difference step of the Jacobian


# per-problem ellipse arrays (h, k, a, b, one_sided), each (P, N): centres and semi-axes in degrees
_Ellipses = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _residuals(x: np.ndarray, h, k, a, b, one_sided, geometry: str) -> np.ndarray:
    """d_i at directions x (..., 2) for ellipses (..., N): (..., N) degrees (see the module docstring)."""
    if geometry == "detector":
        dx, dy = detector_offsets(h, k, x[..., :1], x[..., 1:])
    else:
        dx, dy = x[..., :1] - h, x[..., 1:] - k
    r = np.hypot(dx, dy)
    rho = np.hypot(dx / a, dy / b)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(rho > 1e-12, r - r / rho, -np.minimum(a, b))
    return np.where(one_sided, np.minimum(d, 0.0), d)


def _starts(est: np.ndarray, ok: np.ndarray, h, k, ea, eb, inter: np.ndarray, one_sided) -> np.ndarray:
    """Candidate starts (T, S, 2), NaN where a slot holds none: EIM estimate, centroid, intersections,
    points on the two-sided ellipses."""
    T, N = h.shape
    cen = np.stack([h.mean(axis=1), k.mean(axis=1)], axis=1)[:, None]
    e = np.where(ok[:, None], est, np.nan)[:, None]
    ring = np.stack(
        [h[..., None] + ea[..., None] * np.cos(_ANGLES), k[..., None] + eb[..., None] * np.sin(_ANGLES)], axis=-1
    )  # (T, N, 8, 2)
    ring = np.where(one_sided[..., None, None], np.nan, ring).reshape(T, N * len(_ANGLES), 2)
    return np.concatenate([e, cen, inter, ring], axis=1)


def _lm(
    x: np.ndarray, args: _Ellipses, geometry: str, lo, hi, max_iter: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on P problems at once: x (P, 2), ellipse arrays (P, N). (x, f (P, N), iterations)."""
    P = len(x)
    f = _residuals(x, *args, geometry)
    cost = np.einsum("pn,pn->p", f, f)
    lam = np.full(P, 1e-3)
    iters = np.zeros(P, dtype=int)
    act = np.arange(P)
    eye = np.eye(2)
    for _ in range(max_iter):
        if not act.size:
            break
        sub: _Ellipses = (args[0][act], args[1][act], args[2][act], args[3][act], args[4][act])
        xa, fa = x[act], f[act]
        J = np.empty(fa.shape + (2,))
        for c in (0, 1):
            dxv = eye[c] * _FD
            J[..., c] = (_residuals(xa + dxv, *sub, geometry) - _residuals(xa - dxv, *sub, geometry)) / (2 * _FD)
        g = np.einsum("pnc,pn->pc", J, fa)
        A = np.einsum("pnc,pnd->pcd", J, J)
        dg = np.maximum(np.stack([A[:, 0, 0], A[:, 1, 1]], axis=1), 1e-12)
        la = lam[act][:, None]
        a11, a22, a12 = A[:, 0, 0] + la[:, 0] * dg[:, 0], A[:, 1, 1] + la[:, 0] * dg[:, 1], A[:, 0, 1]
        det = a11 * a22 - a12 * a12
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        step = -np.stack([a22 * g[:, 0] - a12 * g[:, 1], a11 * g[:, 1] - a12 * g[:, 0]], axis=1) / det[:, None]
        xn = xa + step
        if lo is not None:
            xn = np.clip(xn, lo, hi)
        fn = _residuals(xn, *sub, geometry)
        cn = np.einsum("pn,pn->p", fn, fn)
        better = cn <= cost[act]
        moved = np.abs(xn - xa).max(axis=1)
        iters[act] += 1
        acc = act[better]
        gain = cost[acc] - cn[better]
        x[acc], f[acc], cost[acc] = xn[better], fn[better], cn[better]
        lam[acc] = np.maximum(lam[acc] / 3.0, 1e-12)
        lam[act[~better]] *= 4.0
        done = np.zeros(len(act), dtype=bool)
        done[better] = (moved[better] <= 1e-10 * (1.0 + np.abs(xn[better]).max(axis=1))) | (
            gain <= 1e-15 * (1.0 + cost[acc])
        )
        done |= ~better & (lam[act] > 1e12)  # no descent left: a minimum to rounding level
        act = act[~done]
    return x, f, iters


def eim_lsq_batch(
    h: ArrayLike,
    k: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    *,
    out_of_range: ArrayLike | None = None,
    oor_mode: str = "ellipse",
    x0: ArrayLike | None = None,
    bounds_deg: tuple[float, float, float, float] | None = None,
    min_samples: int = 3,
    geometry: str = "detector",
    n_best: int = 3,
    max_iter: int = 100,
    _base: tuple | None = None,
) -> EIMLsqBatchResult:
    """Least-squares ellipse localization of T sample sets at once.

    Args:
        h, k, a, b: (T, N) ellipse centres (the poses) and semi-axes, degrees.
        out_of_range: (T, N) bool, readings at or below the model's floor.
        oor_mode: "ellipse" (the paper's substitute ellipse) or "outside" (only penalize being inside).
        x0: one start (2,) or one per trial (T, 2), degrees, instead of the automatic ones.
        bounds_deg: (yaw_min, yaw_max, pitch_min, pitch_max) to confine the search, degrees.
        min_samples: fewer readings -> insufficient (two ellipses leave a mirror ambiguity).
        geometry: "detector" (offsets in the detector's frame, default) or "flat" (beacon - pose).
        n_best: how many of the automatic starts (the lowest cost) are optimized.
        max_iter: Levenberg-Marquardt iterations per start.
    Returns:
        `EIMLsqBatchResult` (estimate NaN where not ok).
    """
    h, k, a, b = (np.asarray(v, dtype=float) for v in (h, k, a, b))
    if h.ndim != 2 or not (h.shape == k.shape == a.shape == b.shape):
        raise ValueError("eim_lsq_batch expects four arrays of the same shape (T, N)")
    if oor_mode not in OOR_MODES:
        raise ValueError(f"oor_mode {oor_mode!r} must be one of {OOR_MODES}")
    if geometry not in GEOMETRIES:
        raise ValueError(f"geometry {geometry!r} must be one of {GEOMETRIES}")
    T, N = h.shape
    oor = (
        np.zeros((T, N), dtype=bool)
        if out_of_range is None
        else np.broadcast_to(np.asarray(out_of_range, dtype=bool), (T, N))
    )
    one_sided = oor & (oor_mode == "outside")
    ea, eb = np.maximum(np.abs(a), 1e-6), np.maximum(np.abs(b), 1e-6)
    ok = np.full(T, N >= min_samples) & ((~one_sided).sum(axis=1) >= 1)
    lo = hi = None
    if bounds_deg is not None:
        y0, y1, p0, p1 = bounds_deg
        lo, hi = np.array([y0, p0], float), np.array([y1, p1], float)
    if x0 is not None:
        X = np.broadcast_to(np.asarray(x0, dtype=float), (T, 2))[:, None].copy()
    else:
        if _base is None:
            base = eim_batch(h, k, ea, eb)
            _base = (base.estimate_deg, base.ok, np.where(base.valid[..., None], base.intersections, np.nan))
        S = _starts(_base[0], _base[1], h, k, ea, eb, _base[2], one_sided)
        if lo is not None:
            S = np.clip(S, lo, hi)
        R = _residuals(S, h[:, None], k[:, None], ea[:, None], eb[:, None], one_sided[:, None], geometry)
        c = np.einsum("tsn,tsn->ts", R, R)
        c = np.where(np.isnan(c), np.inf, c)
        best = np.argsort(c, axis=1, kind="stable")[:, :n_best]
        X = np.take_along_axis(S, best[..., None], axis=1)
        X = np.where(np.isfinite(X), X, S[:, 1:2])  # fewer usable starts than n_best: the centroid
    B = X.shape[1]
    rep: _Ellipses = (
        np.repeat(h, B, axis=0),
        np.repeat(k, B, axis=0),
        np.repeat(ea, B, axis=0),
        np.repeat(eb, B, axis=0),
        np.repeat(one_sided, B, axis=0),
    )
    x, f, iters = _lm(X.reshape(-1, 2).copy(), rep, geometry, lo, hi, max_iter)
    cost = np.einsum("pn,pn->p", f, f).reshape(T, B)
    pick = np.argmin(cost, axis=1)
    est = x.reshape(T, B, 2)[np.arange(T), pick]
    res = f.reshape(T, B, N)[np.arange(T), pick]
    est[~ok] = np.nan
    return EIMLsqBatchResult(
        est, ok, 0.5 * cost[np.arange(T), pick], res, np.sqrt(np.mean(res**2, axis=1)), iters.reshape(T, B).sum(axis=1)
    )


def eim_lsq_ellipses(
    h: ArrayLike,
    k: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    *,
    out_of_range: ArrayLike | None = None,
    oor_mode: str = "ellipse",
    x0: ArrayLike | None = None,
    bounds_deg: tuple[float, float, float, float] | None = None,
    min_samples: int = 3,
    geometry: str = "detector",
    n_best: int = 3,
    max_iter: int = 100,
) -> EIMResult:
    """Least-squares ellipse localization on given ellipses (N,), degrees (`eim_lsq_batch`, T = 1)."""
    h, k, a, b = (np.atleast_1d(np.asarray(v, dtype=float)).ravel() for v in (h, k, a, b))
    n = h.shape[0]
    oor = np.zeros(n, dtype=bool) if out_of_range is None else np.asarray(out_of_range, dtype=bool).ravel()
    ea, eb = np.maximum(np.abs(a), 1e-6), np.maximum(np.abs(b), 1e-6)
    base = eim_ellipses(h, k, ea, eb, out_of_range=oor)
    ell = np.stack([h, k, np.abs(a), np.abs(b)], axis=1)
    est0 = np.full((1, 2), np.nan) if base.estimate_deg is None else base.estimate_deg[None]
    r = eim_lsq_batch(
        h[None],
        k[None],
        a[None],
        b[None],
        out_of_range=oor[None],
        oor_mode=oor_mode,
        x0=x0,
        bounds_deg=bounds_deg,
        min_samples=min_samples,
        geometry=geometry,
        n_best=n_best,
        max_iter=max_iter,
        _base=(est0, np.array([base.ok]), base.intersections[None]),
    )
    info: dict = {"oor_mode": oor_mode, "geometry": geometry}
    if not r.ok[0]:
        return EIMResult(
            "eim-lsq", ell, oor, base.intersections, base.pair_index, np.zeros((0, 2)), None, "insufficient", info
        )
    est = r.estimate_deg[0].copy()
    info.update(
        cost=float(r.cost[0]),
        residuals_deg=r.residuals_deg[0],
        rms_deg=float(r.rms_deg[0]),
        iterations=int(r.iterations[0]),
    )
    return EIMResult("eim-lsq", ell, oor, base.intersections, base.pair_index, est[None, :], est, "ok", info)


def eim_lsq(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    grid: Any = None,
    oor_axes: tuple[float, float] | None = None,
    **options: Any,
) -> EIMResult:
    """Improved EIM: the direction that best satisfies all sampling ellipses (see the module docstring).

    Args:
        poses_deg: (N, 2) detector poses, degrees; counts: (N,) readings, ADC counts (finite, >= 0).
        model: SensorModel-like; oor_axes: as `eim.eim`.
        grid: unused; pass ``bounds_deg=grid.extent_deg`` to confine the search to the grid.
        **options: oor_mode, x0, bounds_deg, min_samples, geometry, n_best, max_iter (`eim_lsq_batch`).
    Returns:
        `EIMResult` with method "eim-lsq"; ``cluster`` holds the single estimate; ``info`` the cost,
        per-ellipse residuals (degrees), their rms, the iterations and the geometry.
    """
    h, k, a, b, oor = ellipses_from_readings(np.reshape(poses_deg, (-1, 2)), np.ravel(counts), model, oor_axes=oor_axes)
    return eim_lsq_ellipses(h, k, a, b, out_of_range=oor, **options)
