"""Bayes grid filter over the discretized source direction (paper, section 3.1).

The state is the source direction, one cell of a `Grid` (default 24 x 24 of 4.2 deg). Starting from a
uniform prior, every reading updates

    Bel'(s) = eta * P(o | s) * Bel(s),      eta = 1 / sum_s P(o | s) Bel(s)

with the identity action model (the paper: servo motions are exact at this cell size). Beliefs are
normalized after every reading, and every likelihood map has a positive floor, so nothing underflows.

Two observation models:

Both compute a cell's offset from the pose with the pan/tilt geometry (`calibration.geometry`), not as
the flat difference cell - pose, which is up to 8.8° wrong inside the detection range away from the
equator.

``ring`` (the paper's three regimes, `ring_likelihood`), from the reading B at pose (h, k):
    * B >= model.saturation_counts: the source is at offset 0: a Gaussian blob at the pose,
      std-dev `peak_sigma_deg` (default `sigma_deg`);
    * floor < B < saturation: an elliptical ring of semi-axes (a, b) = model.offsets(B) around the pose,
      Gaussian in the normalized radius rho = sqrt(((yaw-h)/a)^2 + ((pitch-k)/b)^2):
      exp(-(rho - 1)^2 / (2 sigma_n^2)), sigma_n = sigma_deg / ((a + b) / 2), i.e. `sigma_deg` is the
      ring's width in degrees at its mean radius (a brightness error scales both axes alike, so the
      uncertainty is naturally isotropic in rho). The paper's trial B-b used half the sigma of B-c;
    * B <= floor (out of range): the wide valley: `oor_low` inside the detection ellipse (semi-axes
      from model.offsets at that reading, or `oor_axes`) rising smoothly to 1 outside (a normal CDF
      in rho with the same sigma_n, evaluated as its logistic approximation 1/(1+exp(-1.702 x)),
      max error 0.01, which is 20x cheaper on fine grids), so "no light" removes mass near the pose
      and leaves the oblique regions with a nearly equal chance.
    Ring and blob maps are ``eps + (1 - eps) * g`` (robustness floor).

``forward`` (`forward_likelihood`): P(B | source in cell) from the sensor model itself: expected
    counts mu = model.brightness(cell - pose) and noise sigma = model.sigma(mu), widened by the spread
    of mu over the cell (the source is anywhere in it); Gaussian density for in-range readings,
    censored below for out-of-range readings (P(B <= floor) = Phi((floor - mu)/sigma)) and above at
    the ADC ceiling, mixed with a small uniform outlier probability.

Everything vectorizes over leading axes: a (T, 2) stack of poses and (T,) counts give (T, ny, np)
maps, and `bayes_batch` runs T trials at once. Grids with more than 2**14 cells compute the ring map
in float32 (beliefs stay float64), which halves the memory traffic of fine grids.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from calibration.geometry import detector_offsets
from seres_hil.grid import Grid
from seres_hil.localize.result import GridBatchResult, GridResult

__all__ = [
    "DEFAULT_SIGMA_DEG",
    "ring_likelihood",
    "forward_likelihood",
    "likelihood",
    "bayes_update",
    "peak_cell",
    "peak_ties",
    "TIE_RTOL",
    "saw_light",
    "posterior_mean",
    "credible_region",
    "bayes",
    "bayes_ring",
    "bayes_forward",
    "bayes_batch",
]

#: Default ring width (degrees): one cell of the paper's grid.
DEFAULT_SIGMA_DEG = 4.2
_PAPER_OOR_AXES = (45.0, 36.0)
_FLOAT32_CELLS = 1 << 14
_SQRT_HALF = math.sqrt(0.5)
_LOGISTIC = 1.702  # Phi(x) ~ 1 / (1 + exp(-1.702 x)), max error 0.0095


# ============================================================================ observation models
def _offsets(model: Any, c: np.ndarray, oor_axes):
    a, b, oor = model.offsets(c)
    a = np.array(np.broadcast_to(a, c.shape), dtype=float)
    b = np.array(np.broadcast_to(b, c.shape), dtype=float)
    np.abs(a, out=a)
    np.abs(b, out=b)
    oor = np.array(np.broadcast_to(oor, c.shape), dtype=bool)
    if oor_axes is not None:
        a[oor], b[oor] = oor_axes
    else:
        bad = oor & ~(np.isfinite(a) & np.isfinite(b))
        a[bad], b[bad] = _PAPER_OOR_AXES
    return a, b, oor


def _sigma_n(model: Any, c: np.ndarray, a: np.ndarray, b: np.ndarray, sigma_deg, min_sigma_deg):
    """Ring width in normalized radius. sigma_deg may be "model": derived from model.sigma and
    the slope of model.offsets (half the relative change of the axes over +-1 sigma of counts)."""
    mean_ax = np.maximum(0.5 * (a + b), 1e-9)
    if isinstance(sigma_deg, str):
        if sigma_deg != "model":
            raise ValueError("sigma_deg must be a number (degrees) or 'model'")
        sb = np.asarray(model.sigma(c), dtype=float)
        lo_a, lo_b, _ = model.offsets(c - sb)
        hi_a, hi_b, _ = model.offsets(c + sb)
        da = np.abs(np.asarray(lo_a) - np.asarray(hi_a))
        db = np.abs(np.asarray(lo_b) - np.asarray(hi_b))
        rel = 0.25 * (da + db)
        return np.maximum(rel, min_sigma_deg) / mean_ax
    return float(sigma_deg) / mean_ax


def ring_likelihood(
    grid: Grid,
    pose_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    sigma_deg: float | str = DEFAULT_SIGMA_DEG,
    peak_sigma_deg: float | None = None,
    oor_axes: tuple[float, float] | None = None,
    oor_low: float = 0.05,
    eps: float = 1e-6,
    dtype: Any = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The paper's three-regime observation model P(B | source in cell), up to a constant.

    Args:
        grid: cell grid.
        pose_deg: (..., 2) detector (yaw, pitch) at the reading, degrees.
        counts: (...) reading, ADC counts.
        model: SensorModel-like (offsets, floor_counts, saturation_counts; sigma for "model").
        sigma_deg: ring width in degrees at the ring's mean radius, or "model" (from model.sigma and
            the slope of model.offsets, at least half a cell).
        peak_sigma_deg: std-dev of the saturated-reading blob, degrees (default `sigma_deg`, or one
            cell for "model").
        oor_axes: detection-ellipse semi-axes for out-of-range readings; None: model.offsets.
        oor_low: valley floor inside the detection ellipse (0 < oor_low <= 1).
        eps: floor of ring and blob maps.
        dtype: float dtype of the map; default float64, float32 for grids > 2**14 cells.
        out: optional output array of shape (..., n_yaw, n_pitch) and that dtype.
    Returns:
        (..., n_yaw, n_pitch) map, values in (0, 1].
    """
    pose = np.asarray(pose_deg, dtype=float)
    c = np.asarray(counts, dtype=float)
    if pose.shape[-1] != 2 or pose.shape[:-1] != c.shape:
        raise ValueError(f"pose_deg shape {pose.shape} does not match counts shape {c.shape}")
    if dtype is None:
        dtype = np.float32 if grid.n_cells > _FLOAT32_CELLS else np.float64
    dtype = np.dtype(dtype).type
    if not 0.0 <= oor_low <= 1.0:
        raise ValueError("oor_low must lie in [0, 1]")
    min_sig = 0.5 * grid.cell_deg
    if peak_sigma_deg is None:
        peak_sigma_deg = grid.cell_deg if isinstance(sigma_deg, str) else float(sigma_deg)
    if c.ndim == 0:
        return _ring_scalar(
            grid,
            float(pose[0]),
            float(pose[1]),
            c,
            model,
            sigma_deg,
            float(peak_sigma_deg),
            oor_axes,
            oor_low,
            eps,
            dtype,
            min_sig,
            out,
        )
    a, b, oor = _offsets(model, c, oor_axes)
    sat = ~oor & ((c >= model.saturation_counts) | (np.maximum(a, b) <= 1e-9))
    sn = np.broadcast_to(_sigma_n(model, c, a, b, sigma_deg, min_sig), c.shape)
    # regime code: 0 ring, 1 blob, 2 valley
    reg = np.where(sat, 1, np.where(oor, 2, 0))
    sy = np.where(sat, peak_sigma_deg, a)
    sp = np.where(sat, peak_sigma_deg, b)
    # scale folded into the 1-D terms: blob q/2 ; ring rho / (sqrt2 sigma_n) ; valley rho / sigma_n
    fac = np.where(reg == 1, _SQRT_HALF, np.where(reg == 0, _SQRT_HALF / sn, _LOGISTIC / sn))
    ex = (...,) + (None, None)
    dy, dp = detector_offsets(pose[..., 0][ex], pose[..., 1][ex], grid.yaw_deg, grid.pitch_deg)
    if out is None:
        out = np.empty(c.shape + grid.shape, dtype=dtype)
    np.square(dy * (fac / sy)[ex], out=out, casting="unsafe")
    out += np.square(dp * (fac / sp)[ex]).astype(dtype, copy=False)
    flat_reg = reg.ravel()
    flat_fac = fac.ravel()
    o2 = out.reshape((-1,) + grid.shape)
    for r in (0, 1, 2):
        idx = np.nonzero(flat_reg == r)[0]
        if idx.size == 0:
            continue
        if idx.size == flat_reg.size:
            _regime_inplace(o2, r, flat_fac[:, None, None].astype(dtype), dtype, oor_low, eps)
        else:
            sub = o2[idx]
            _regime_inplace(sub, r, flat_fac[idx][:, None, None].astype(dtype), dtype, oor_low, eps)
            o2[idx] = sub
    return out


def _ring_scalar(grid, h, k, c, model, sigma_deg, peak_sigma, oor_axes, oor_low, eps, dtype, min_sig, out):
    """`ring_likelihood` for one reading (Python scalars; low overhead on small grids)."""
    a, b, oor = model.offsets(c)
    a, b, oor = abs(float(a)), abs(float(b)), bool(oor)
    if oor:
        if oor_axes is not None:
            a, b = oor_axes
        elif not (math.isfinite(a) and math.isfinite(b)):
            a, b = _PAPER_OOR_AXES
        reg = 2
    elif float(c) >= model.saturation_counts or max(a, b) <= 1e-9:
        reg = 1
    else:
        reg = 0
    if reg == 1:
        fy = fp = _SQRT_HALF / peak_sigma
        fac = _SQRT_HALF
    else:
        if isinstance(sigma_deg, str):
            sn = float(_sigma_n(model, c, np.asarray(a), np.asarray(b), sigma_deg, min_sig))
        else:
            sn = float(sigma_deg) / max(0.5 * (a + b), 1e-9)
        fac = _SQRT_HALF / sn if reg == 0 else _LOGISTIC / sn
        fy, fp = fac / a, fac / b
    dy, dp = detector_offsets(h, k, grid.yaw_deg, grid.pitch_deg)
    if out is None:
        out = np.empty(grid.shape, dtype=dtype)
    np.square(dy * fy, out=out, casting="unsafe")
    out += np.square(dp * fp).astype(dtype, copy=False)
    _regime_inplace(out, reg, fac, dtype, oor_low, eps)
    return out


def _exp_inplace(w: np.ndarray, dtype) -> None:
    """w = exp(w), in place, with arguments raised to at least log(smallest normal) + 8.

    An exp whose result is subnormal costs about 14 times a normal one on x86, and a ring map can have
    thousands of such cells. The callers add eps or a constant >= 1 next, against which results below
    the floor (e^-79 for float32, e^-700 for float64) vanish in rounding, so the map comes out the same;
    only with eps = 0 do such cells keep e^-79 instead of underflowing."""
    np.maximum(w, _exp_floor(dtype), out=w)
    np.exp(w, out=w)


@functools.cache
def _exp_floor(dtype):
    """The lowest argument `_exp_inplace` passes to exp for a float dtype."""
    return dtype(math.log(np.finfo(dtype).tiny) + 8.0)


def _regime_inplace(w: np.ndarray, reg: int, fac, dtype, oor_low: float, eps: float) -> None:
    """Turn the scaled quadratic form in w into the regime's likelihood, in place.

    Few full-array passes: constants are folded into the 1-D terms and the scalars below."""
    log1m = math.log1p(-eps) if eps < 1 else -math.inf
    if reg == 1:  # blob: eps + (1 - eps) exp(-q/2); w holds q/2
        np.subtract(dtype(log1m), w, out=w)
        _exp_inplace(w, dtype)
        if eps:
            w += dtype(eps)
        return
    np.sqrt(w, out=w)  # rho * fac
    if reg == 0:  # ring: eps + (1 - eps) exp(-((rho-1)/sigma_n)^2 / 2)
        np.subtract(w, fac, out=w)
        np.square(w, out=w)
        np.subtract(dtype(log1m), w, out=w)
        _exp_inplace(w, dtype)
        if eps:
            w += dtype(eps)
        return
    # valley: low + (1 - low) / (1 + exp(-x)), x = 1.702 (rho - 1) / sigma_n  (logistic ~ normal CDF)
    if oor_low >= 1.0:
        w.fill(1.0)
        return
    k = 1.0 / (1.0 - oor_low)
    np.subtract(fac + dtype(math.log(k)), w, out=w)  # -x + log k
    _exp_inplace(w, dtype)
    w += dtype(k)
    np.reciprocal(w, out=w)
    w += dtype(oor_low)


def forward_likelihood(
    grid: Grid,
    pose_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    samples: int = 1,
    outlier: float = 1e-3,
    cell_spread: bool = True,
    pose_sigma_deg: float | None = None,
) -> np.ndarray:
    """P(B | source in cell) from the forward sensor model: `seres_hil.localize.reading`'s distribution
    of a mean of ``samples`` readings (noise sigma / sqrt(n), the model error fitted at calibration,
    censored at the ADC rails), with the offsets from the pan/tilt geometry.

    Args:
        pose_deg: (..., 2) detector pose, degrees; counts: (...) readings (means of ``samples``), ADC counts.
        samples: ADC samples averaged into each reading.
        outlier: probability of a reading unrelated to the source (uniform over 0..adc_max).
        cell_spread: the source is anywhere in the cell, not at its centre: add the variance of the
            expected brightness over the cell (uniform position). Without it, a sharp model evaluated at
            cell centres makes the posterior collapse onto the wrong cell when the source is off-centre.
        pose_sigma_deg: std-dev of the detector's real pointing about the reported pose (servo slop),
            degrees; default the model's calibrated value, else `reading.DEFAULT_POSE_SIGMA_DEG`.
    Returns:
        (..., n_yaw, n_pitch) likelihood (density per count for in-range readings).
    """
    from seres_hil.localize.reading import expected_counts, log_likelihood
    from seres_hil.localize.validate import check_readings

    pose = np.asarray(pose_deg, dtype=float)
    c = check_readings(counts)
    if pose.shape[-1] != 2 or pose.shape[:-1] != c.shape:
        raise ValueError(f"pose_deg shape {pose.shape} does not match counts shape {c.shape}")
    mu, var = expected_counts(
        model, pose, grid.yaw_deg, grid.pitch_deg, grid.cell_deg, samples, pose_sigma_deg, cell_spread
    )
    ex = (...,) + (None, None)
    return np.exp(log_likelihood(c[ex], mu, var, samples, float(model.adc_max), outlier))


def likelihood(kind: str, grid: Grid, pose_deg: ArrayLike, counts: ArrayLike, model: Any, **opts: Any) -> np.ndarray:
    """Dispatch: kind "ring" -> `ring_likelihood`, "forward" -> `forward_likelihood`."""
    if kind == "ring":
        return ring_likelihood(grid, pose_deg, counts, model, **opts)
    if kind == "forward":
        return forward_likelihood(grid, pose_deg, counts, model, **opts)
    raise ValueError(f"unknown likelihood {kind!r} (ring, forward)")


# ============================================================================ belief operations
def bayes_update(belief: np.ndarray, lik: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Bel' = eta * lik * Bel, normalized over the last two axes (any leading axes).

    `out` may be `belief` itself (in place). A map whose evidence is zero or not finite (the reading
    contradicts every cell with mass; impossible with the floored likelihoods here) is reset to
    uniform."""
    out = np.multiply(belief, lik, out=out)
    if out.ndim == 2:
        s = float(out.sum())
        if s > 0.0 and math.isfinite(s):
            out *= 1.0 / s
        else:
            out.fill(1.0 / out.size)
        return out
    s = out.sum(axis=(-2, -1), keepdims=True)
    good = (s > 0) & np.isfinite(s)
    out *= np.where(good, 1.0 / np.where(good, s, 1.0), 1.0)
    if not good.all():
        n = out.shape[-1] * out.shape[-2]
        np.copyto(out, 1.0 / n, where=~good)
    return out


def peak_cell(belief: np.ndarray) -> np.ndarray:
    """Argmax cell(s): (..., 2) int (i_yaw, i_pitch); ties -> lowest flat index."""
    b = np.asarray(belief)
    ny, npt = b.shape[-2:]
    flat = b.reshape(b.shape[:-2] + (ny * npt,)).argmax(axis=-1)
    return np.stack([flat // npt, flat % npt], axis=-1)


#: Cells within this relative distance of the maximum count as tied at the peak.
TIE_RTOL = 1e-12


def peak_ties(p: np.ndarray) -> np.ndarray | int:
    """Number of cells tied at the peak of map(s) p (..., n_yaw, n_pitch): 1 = a unique peak."""
    b = np.asarray(p, dtype=float)
    flat = b.reshape(b.shape[:-2] + (-1,))
    mx = flat.max(axis=-1, keepdims=True)
    n = (flat >= mx - TIE_RTOL * np.abs(mx)).sum(axis=-1)
    return int(n) if b.ndim == 2 else n


def posterior_mean(belief: np.ndarray, grid: Grid) -> np.ndarray:
    """Mean direction (..., 2) (yaw, pitch) degrees of the map(s) normalized to unit mass."""
    b = np.asarray(belief, dtype=float)
    tot = b.sum(axis=(-2, -1))
    tot = np.where(tot > 0, tot, 1.0)
    my = (b.sum(axis=-1) @ grid.yaw_centres) / tot
    mp = (b.sum(axis=-2) @ grid.pitch_centres) / tot
    return np.stack([my, mp], axis=-1)


def credible_region(belief: np.ndarray, mass: float = 0.9):
    """Smallest set of cells holding `mass` of the (normalized) map.

    Returns:
        For a 2-D map: (mask (n_yaw, n_pitch) bool, n_cells int). For (..., ny, np): (masks, counts).
    """
    b = np.asarray(belief, dtype=float)
    lead = b.shape[:-2]
    flat = b.reshape(*lead, -1)
    order = np.argsort(-flat, axis=-1, kind="stable")
    srt = np.take_along_axis(flat, order, axis=-1)
    cum = np.cumsum(srt, axis=-1)
    tot = cum[..., -1:]
    n = (cum < mass * tot * (1.0 - 1e-12)).sum(axis=-1) + 1
    n = np.minimum(n, flat.shape[-1])
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(flat.shape[-1]), axis=-1)
    mask = (rank < n[..., None]).reshape(b.shape)
    if b.ndim == 2:
        return mask, int(n)
    return mask, n


# ============================================================================ filters
def _poses_counts(poses_deg, counts):
    poses = np.asarray(poses_deg, dtype=float).reshape(-1, 2)
    c = np.asarray(counts, dtype=float).ravel()
    if len(poses) != len(c):
        raise ValueError(f"{len(poses)} poses but {len(c)} readings")
    return poses, c


def saw_light(counts: ArrayLike, model: Any) -> np.ndarray | bool:
    """Whether any reading of a plan rose above the model's out-of-range floor: (..., R) -> (...).

    Without one, the map holds only exclusions ("not near these poses") and its peak is wherever the
    probing was thinnest; the grid methods then name no cell (status ``not-found``)."""
    c = np.asarray(counts, dtype=float)
    seen = np.asarray((c > float(model.floor_counts)).any(axis=-1))
    return bool(seen) if seen.ndim == 0 else seen


def _grid_result(
    method: str, grid: Grid, beliefs: np.ndarray, mass: float, info: dict, seen: bool = True
) -> GridResult:
    if len(beliefs) == 0:
        beliefs = np.full((1,) + grid.shape, 1.0 / grid.n_cells)
        status = "empty"
    else:
        status = "ok"
    peaks = peak_cell(beliefs)
    final = beliefs[-1]
    ties = peak_ties(final)
    info = {**info, "peak_ties": ties}
    if status == "ok" and not seen:
        status = "not-found"  # no reading saw light: the peak is only where probing was thinnest
    elif status == "ok" and ties > 1:
        status = "tied"  # no reading singled out a cell: naming the lowest index would be a guess
    mask, n = credible_region(final, mass)
    return GridResult(method, grid, beliefs, peaks, posterior_mean(final, grid), mask, n, mass, status, info)


def bayes(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    grid: Grid | None = None,
    likelihood: str = "ring",
    prior: np.ndarray | None = None,
    credible_mass: float = 0.9,
    **lik_opts: Any,
) -> GridResult:
    """Bayes grid filter over R readings.

    Args:
        poses_deg: (R, 2) detector (yaw, pitch) of each reading, degrees.
        counts: (R,) readings, ADC counts.
        model: SensorModel-like.
        grid: cell grid (default: the paper's 24 x 24 of 4.2 deg).
        likelihood: "ring" (paper's three regimes) or "forward" (model forward, censored).
        prior: (n_yaw, n_pitch) prior (normalized here); default uniform.
        credible_mass: mass of the reported credible region.
        **lik_opts: passed to `ring_likelihood` / `forward_likelihood` (e.g. sigma_deg).
    Returns:
        `GridResult` with the belief after every reading.
    """
    grid = grid or Grid()
    poses, c = _poses_counts(poses_deg, counts)
    if prior is None:
        bel = np.full(grid.shape, 1.0 / grid.n_cells)
    else:
        bel = np.array(prior, dtype=float)
        if bel.shape != grid.shape:
            raise ValueError(f"prior shape {bel.shape} != grid shape {grid.shape}")
        bel /= bel.sum()
    beliefs = np.empty((len(c),) + grid.shape)
    fn = ring_likelihood if likelihood == "ring" else forward_likelihood
    if likelihood not in ("ring", "forward"):
        raise ValueError(f"unknown likelihood {likelihood!r} (ring, forward)")
    for r in range(len(c)):
        lik = fn(grid, poses[r], c[r], model, **lik_opts)
        bel = bayes_update(bel, lik, out=beliefs[r])
    info = {"likelihood": likelihood, **{k: v for k, v in lik_opts.items() if np.isscalar(v)}}
    return _grid_result(f"bayes-{likelihood}", grid, beliefs, credible_mass, info, bool(saw_light(c, model)))


def bayes_ring(
    poses_deg: ArrayLike, counts: ArrayLike, model: Any, *, grid: Grid | None = None, **opts: Any
) -> GridResult:
    """`bayes` with the paper's ring/peak/valley likelihood."""
    return bayes(poses_deg, counts, model, grid=grid, likelihood="ring", **opts)


def bayes_forward(
    poses_deg: ArrayLike, counts: ArrayLike, model: Any, *, grid: Grid | None = None, **opts: Any
) -> GridResult:
    """`bayes` with the forward (brightness-model) likelihood."""
    return bayes(poses_deg, counts, model, grid=grid, likelihood="forward", **opts)


def bayes_batch(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    grid: Grid | None = None,
    likelihood: str = "ring",
    prior: np.ndarray | None = None,
    credible_mass: float = 0.9,
    **lik_opts: Any,
) -> GridBatchResult:
    """T independent Bayes filters at once (for Monte Carlo).

    Args:
        poses_deg: (T, R, 2) or (R, 2) (the same plan for every trial), degrees.
        counts: (T, R) readings, ADC counts.
        prior: (n_yaw, n_pitch) or (T, n_yaw, n_pitch); default uniform.
        Others as `bayes`.
    Returns:
        `GridBatchResult` (final beliefs, peak cell of every trial after every reading, ...).
    """
    grid = grid or Grid()
    c = np.asarray(counts, dtype=float)
    if c.ndim != 2:
        raise ValueError("counts must be (T, R)")
    T, R = c.shape
    poses = np.broadcast_to(np.asarray(poses_deg, dtype=float), (T, R, 2))
    if prior is None:
        bel = np.full((T,) + grid.shape, 1.0 / grid.n_cells)
    else:
        bel = np.array(np.broadcast_to(prior, (T,) + grid.shape), dtype=float)
        bel /= bel.sum(axis=(-2, -1), keepdims=True)
    if likelihood not in ("ring", "forward"):
        raise ValueError(f"unknown likelihood {likelihood!r} (ring, forward)")
    fn = ring_likelihood if likelihood == "ring" else forward_likelihood
    peaks = np.empty((T, R, 2), dtype=np.intp)
    for r in range(R):
        lik = fn(grid, poses[:, r], c[:, r], model, **lik_opts)
        bayes_update(bel, lik, out=bel)
        peaks[:, r] = peak_cell(bel)
    _, n = credible_region(bel, credible_mass)
    return GridBatchResult(
        grid, bel, peaks, posterior_mean(bel, grid), n, credible_mass, np.asarray(saw_light(c, model), dtype=bool)
    )
