"""Fitting: axis curves, model comparison, noise, raster map -> ``SensorModel``. Arrays in, model out.

Pipeline (:func:`calibrate`)
    1. A first floor guess (10th percentile of the axis-sweep means) and a first noise model from the
       repeats of every point.
    2. Each axis: weighted least squares (``scipy.optimize.least_squares``, trust-region with bounds,
       several starts) of every curve family on (offset, mean counts), with per-point σ of the mean from
       the repeats (shrunk toward the noise model, plus undithered rounding error).
    3. Model choice per axis by AIC (``chi² + 2k``; BIC ``chi² + k·ln n`` reported too).
    4. The floor is re-estimated from the chosen curves, the noise model refitted, and the fits repeated.
    5. Out-of-range threshold ``floor_counts = floor + k·σ(floor)`` (k = 2 by default): readings
       indistinguishable from no light. The out-of-range widths are where each curve reaches it.
    6. With a raster: the residual map (measured - 1D model), and a checkerboard 2-fold cross-validation
       of it (a conservative estimate of its error between raster points).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from .curves import FAMILIES, AxisCurve, get_family
from .model import ADC_MAX, SensorModel
from .model_error import fit_model_error
from .noise import NoiseModel, fit_noise, shrunk_sigma
from .points import PointSet, mean_sigma
from .raster import ResponseMap, checkerboard_errors


class CalibrationError(ValueError):
    """The data cannot be fitted (no signal, too few points, nothing converged)."""


@dataclass
class CandidateFit:
    """One family fitted to one axis. Counts and degrees."""

    curve: AxisCurve
    rms_counts: float  # RMS of (mean reading - curve), unweighted
    chi2: float  # sum(((mean - curve)/sigma_mean)^2)
    aic: float  # chi2 + 2k
    bic: float  # chi2 + k ln n
    n_points: int
    n_params: int
    param_errors: dict[str, float | None]
    success: bool
    message: str

    def to_dict(self) -> dict:
        return {
            "params": self.curve.to_dict()["params"],
            "param_errors": self.param_errors,
            "rms_counts": self.rms_counts,
            "chi2": self.chi2,
            "chi2_per_dof": self.chi2 / max(self.n_points - self.n_params, 1),
            "aic": self.aic,
            "bic": self.bic,
            "n_points": self.n_points,
            "n_params": self.n_params,
            "converged": self.success,
        }


@dataclass
class AxisFit:
    """All candidate fits of one axis and the chosen one."""

    axis: str
    candidates: dict[str, CandidateFit]
    chosen: str
    criterion: str
    x: np.ndarray  # offsets used, deg
    y: np.ndarray  # mean readings, counts
    sigma: np.ndarray  # σ of each mean, counts

    @property
    def best(self) -> CandidateFit:
        return self.candidates[self.chosen]

    @property
    def curve(self) -> AxisCurve:
        return self.best.curve

    def fit_dict(self) -> dict:
        b = self.best
        return {
            "criterion": self.criterion,
            "rms_counts": b.rms_counts,
            "chi2_per_dof": b.chi2 / max(b.n_points - b.n_params, 1),
            "aic": b.aic,
            "bic": b.bic,
            "n_points": b.n_points,
            "param_errors": b.param_errors,
        }


def rough_features(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    """(center_deg, floor_counts, peak_counts above floor, hwhm_deg) from raw data, for starting points."""
    order = np.argsort(x)
    xs, ys = x[order], y[order]
    if len(ys) >= 3:
        sm = np.median(np.stack([np.r_[ys[0], ys[:-1]], ys, np.r_[ys[1:], ys[-1]]]), axis=0)
    else:
        sm = ys
    floor = float(np.percentile(sm, 10))
    peak = float(sm.max() - floor)
    half = sm >= floor + 0.5 * peak
    if half.sum() >= 1:
        w = sm[half] - floor
        center = float(np.sum(xs[half] * w) / np.sum(w))
        hwhm = float(max((xs[half].max() - xs[half].min()) / 2.0, 0.5))
    else:  # pragma: no cover - peak == 0 is rejected before
        center, hwhm = float(xs[np.argmax(sm)]), 10.0
    return center, floor, peak, hwhm


def fit_curve(family: str, x: np.ndarray, y: np.ndarray, sigma: np.ndarray, adc_max: float = ADC_MAX) -> CandidateFit:
    """Weighted least-squares fit of one family (several starts; the best chi² wins)."""
    fam = get_family(family)
    center, floor, peak, hwhm = rough_features(x, y)
    lo, hi = fam.bounds(float(x.min()), float(x.max()), adc_max)
    k = len(fam.param_names)

    def resid(p: np.ndarray) -> np.ndarray:
        return (floor_plus(p) - y) / sigma

    def floor_plus(p: np.ndarray) -> np.ndarray:
        return p[1] + fam.signal(p, np.abs(x - p[0]))

    best = None
    for p0 in fam.guesses(center, floor, peak, hwhm):
        p0 = np.clip(p0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
        try:
            r = least_squares(resid, p0, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=400 * k)
        except (ValueError, FloatingPointError):  # pragma: no cover - defensive
            continue
        if not np.all(np.isfinite(r.fun)):
            continue
        if best is None or r.cost < best.cost:
            best = r
    if best is None:
        raise CalibrationError(f"{family} fit failed from every starting point")
    p = best.x
    res = floor_plus(p) - y
    chi2 = float(np.sum((res / sigma) ** 2))
    n = len(x)
    errors: dict[str, float | None] = {}
    try:
        J = np.asarray(best.jac, dtype=float)  # dense: no jac_sparsity was given
        cov = np.linalg.pinv(J.T @ J) * max(chi2 / max(n - k, 1), 1.0)
        for name, v in zip(fam.param_names, np.sqrt(np.clip(np.diag(cov), 0, None)), strict=True):
            errors[name] = float(v) if np.isfinite(v) else None
    except (np.linalg.LinAlgError, ValueError):  # pragma: no cover - defensive
        errors = {name: None for name in fam.param_names}
    return CandidateFit(
        curve=AxisCurve(family, tuple(float(v) for v in p)),
        rms_counts=float(np.sqrt(np.mean(res**2))),
        chi2=chi2,
        aic=chi2 + 2.0 * k,
        bic=chi2 + k * math.log(n),
        n_points=n,
        n_params=k,
        param_errors=errors,
        success=bool(best.success),
        message=str(best.message),
    )


def fit_axis(
    x: np.ndarray,
    y: np.ndarray,
    sigma: np.ndarray,
    families: Sequence[str] | None = None,
    criterion: str = "aic",
    axis: str = "",
    adc_max: float = ADC_MAX,
) -> AxisFit:
    """Fit every family to one axis (offset deg, mean counts, σ of the mean) and choose by AIC or BIC."""
    x, y, sigma = (np.asarray(a, dtype=float).ravel() for a in (x, y, sigma))
    if criterion not in ("aic", "bic"):
        raise ValueError(f"criterion must be 'aic' or 'bic', got {criterion!r}")
    families = list(families or FAMILIES)
    good = np.isfinite(x) & np.isfinite(y) & np.isfinite(sigma) & (sigma > 0)
    x, y, sigma = x[good], y[good], sigma[good]
    need = max(len(get_family(f).param_names) for f in families) + 2
    if len(x) < need:
        raise CalibrationError(f"{axis or 'axis'} sweep has {len(x)} usable points; need at least {need}")
    _, _, peak, _ = rough_features(x, y)
    if peak < max(3.0, 10.0 * float(np.median(sigma))):
        raise CalibrationError(
            f"{axis or 'axis'} sweep sees no light: peak {peak:.1f} counts above the floor (is the beacon on and in range?)"
        )
    cands: dict[str, CandidateFit] = {}
    errors = []
    for f in families:
        try:
            cands[f] = fit_curve(f, x, y, sigma, adc_max)
        except CalibrationError as e:
            errors.append(str(e))
    if not cands:
        raise CalibrationError(f"{axis or 'axis'}: " + "; ".join(errors))
    chosen = min(cands, key=lambda f: getattr(cands[f], criterion))
    return AxisFit(axis, cands, chosen, criterion, x, y, sigma)


@dataclass
class CalibrationResult:
    """Everything a fit produced: the model, the per-axis fits, the data used, and statistics."""

    model: SensorModel
    axes: dict[str, AxisFit]
    noise: NoiseModel
    points: dict[str, PointSet]
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def model_1d(self) -> SensorModel:
        return self.model.without_raster()

    def summary_dict(self) -> dict:
        """JSON-ready summary: per-axis model choice, params, RMS, AIC/BIC, noise, widths, stats."""
        m = self.model
        axes = {}
        for name, af in self.axes.items():
            axes[name] = {
                "model": af.chosen,
                "params": af.curve.to_dict()["params"],
                **af.fit_dict(),
                "out_of_range_deg": m.out_of_range_deg[0 if name == "yaw" else 1],
                "saturation_counts": af.curve.saturation_counts,
                "candidates": {
                    f: {k: c.to_dict()[k] for k in ("rms_counts", "aic", "bic", "chi2_per_dof")}
                    for f, c in af.candidates.items()
                },
            }
        return {
            "axes": axes,
            "noise": self.noise.to_dict(),
            "floor_counts": m.floor_counts,
            "saturation_counts": m.saturation_counts,
            "out_of_range_deg": {"yaw": m.out_of_range_deg[0], "pitch": m.out_of_range_deg[1]},
            "raster": None if m.raster is None else {"n_points": len(m.raster), "extent_deg": list(m.raster.extent)},
            "stats": self.stats,
        }


def _axis_points(pts: PointSet, axis: str) -> np.ndarray:
    return pts.dyaw if axis == "yaw" else pts.dpitch


def calibrate(
    yaw: PointSet,
    pitch: PointSet,
    raster: PointSet | None = None,
    *,
    families: Sequence[str] | None = None,
    criterion: str = "aic",
    floor_sigma_k: float = 2.0,
    adc_max: int = ADC_MAX,
    provenance: dict[str, Any] | None = None,
) -> CalibrationResult:
    """Fit a :class:`SensorModel` from a yaw sweep, a pitch sweep and optionally a raster (see module doc).

    ``yaw`` is fitted on its ``dyaw`` offsets and ``pitch`` on its ``dpitch`` offsets (degrees); the raster
    uses both. ``floor_sigma_k`` sets the out-of-range threshold in noise σ above the fitted floor.
    """
    t0 = time.perf_counter()
    sets = {"yaw": yaw, "pitch": pitch}
    for name, s in sets.items():
        if len(s) == 0:
            raise CalibrationError(f"{name} sweep has no points")
    everything = PointSet.concat([yaw, pitch] + ([raster] if raster is not None and len(raster) else []))
    floor = float(np.percentile(np.concatenate([yaw.mean, pitch.mean]), 10))
    try:
        noise = fit_noise(everything, floor, adc_max)
    except ValueError as e:
        raise CalibrationError(str(e)) from None
    fits: dict[str, AxisFit] = {}
    for _ in range(2):
        for name, s in sets.items():
            sig = mean_sigma(shrunk_sigma(s, noise), s.n)
            fits[name] = fit_axis(_axis_points(s, name), s.mean, sig, families, criterion, name, adc_max)
        floor = float(np.mean([fits[a].curve.floor for a in sets]))
        noise = fit_noise(everything, floor, adc_max)
    floor_counts = floor + floor_sigma_k * float(noise.sigma(floor))
    yc, pc = fits["yaw"].curve, fits["pitch"].curve
    stats: dict[str, Any] = {}
    meta: dict[str, Any] = {
        "axes": {
            a: {"fit": fits[a].fit_dict(), "candidates": {f: c.to_dict() for f, c in fits[a].candidates.items()}}
            for a in sets
        },
        "fit_settings": {
            "criterion": criterion,
            "floor_sigma_k": floor_sigma_k,
            "families": list(families or FAMILIES),
        },
        "stats": stats,
        "provenance": dict(provenance or {}),
    }
    try:
        model = SensorModel(yc, pc, noise, floor_counts, None, adc_max, meta)
    except ValueError as e:
        raise CalibrationError(str(e)) from None
    for name, s in sets.items():
        cross = s.dpitch if name == "yaw" else s.dyaw
        stats[f"{name}_cross_offset_max_deg"] = float(np.max(np.abs(cross))) if len(cross) else 0.0
    if raster is not None and len(raster):
        base = model.brightness_1d(raster.dyaw, raster.dpitch)
        resid = raster.mean - base
        try:
            rmap = ResponseMap(raster.dyaw, raster.dpitch, resid, raster.mean, raster.n)
        except ValueError as e:
            raise CalibrationError(f"raster: {e}") from None
        stats["raster_points"] = len(rmap)
        stats["raster_1d_rms_counts"] = float(np.sqrt(np.mean(resid**2)))
        stats["raster_1d_max_abs_counts"] = float(np.max(np.abs(resid)))
        stats["raster_cv_rms_counts"] = _checkerboard_cv(raster, resid)
        model = SensorModel(yc, pc, noise, floor_counts, rmap, adc_max, meta)
        held_out = raster
        errors = checkerboard_errors(raster.dyaw, raster.dpitch, resid)
    else:
        held_out = PointSet.concat([yaw, pitch])
        errors = held_out.mean - model.brightness(held_out.dyaw, held_out.dpitch)
    merr = fit_model_error(held_out.mean, held_out.n, errors, model.sigma(held_out.mean), noise.floor_counts)
    model = SensorModel(yc, pc, noise, floor_counts, model.raster, adc_max, meta, merr)
    stats["model_error_max_counts"] = float(max(merr.sd_counts))
    stats["fit_s"] = time.perf_counter() - t0
    pts = dict(sets)
    if raster is not None:
        pts["raster"] = raster
    return CalibrationResult(model, fits, noise, pts, stats)


def _checkerboard_cv(raster: PointSet, resid: np.ndarray) -> float | None:
    """RMS (counts) of :func:`calibration.raster.checkerboard_errors` (None if nothing was predictable)."""
    e = checkerboard_errors(raster.dyaw, raster.dpitch, resid)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e**2))) if len(e) else None


def oblique_mask(dyaw: np.ndarray, dpitch: np.ndarray, min_deg: float = 10.0) -> np.ndarray:
    """True where both offsets are at least ``min_deg`` degrees off the axes (what 1D sweeps never see)."""
    return (np.abs(dyaw) >= min_deg) & (np.abs(dpitch) >= min_deg)


def evaluate(model: SensorModel, points: PointSet) -> dict[str, float]:
    """Forward-model accuracy on (held-out) points. Counts.

    ``rms_counts``: RMS over every reading of (reading - model brightness), the prediction error of a single
    reading (at best the noise σ). ``rms_mean_counts``: RMS of (point mean - model). ``model_sigma_rms_counts``:
    RMS of the model's own σ at the predictions, and ``ratio`` = rms_counts / model_sigma_rms_counts (≈1 when
    the model is as good as the noise allows).
    """
    pred = model.brightness(points.dyaw, points.dpitch)
    sse = points.sample_sse(pred)
    n = points.n.sum()
    rms = float(np.sqrt(sse.sum() / n))
    sig = model.sigma(pred)
    sig_rms = float(np.sqrt(np.sum(points.n * sig**2) / n))
    return {
        "n_points": int(len(points)),
        "n_readings": int(n),
        "rms_counts": rms,
        "rms_mean_counts": float(np.sqrt(np.mean((points.mean - pred) ** 2))),
        "max_abs_mean_counts": float(np.max(np.abs(points.mean - pred))),
        "model_sigma_rms_counts": sig_rms,
        "ratio": rms / sig_rms if sig_rms > 0 else float("inf"),
    }
