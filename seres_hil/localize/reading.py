"""The distribution of one reading: the mean of n ADC samples, given the beacon's direction.

This is the observation model of the sequential (active) localizer, from a calibrated `SensorModel`:

* **Mean.** ``mu = model.brightness(offsets)``, counts, with the offsets from the pan/tilt geometry
  (`calibration.geometry.detector_offsets`). The model was fitted to means of real readings, ADC
  clipping and rounding included, so ``mu`` is already the expected reading.
* **Spread of an n-sample mean.** ``var = sigma(mu)^2 / n + model_error(mu)^2 + blur``:
  the noise model's single-reading sigma shrinks with sqrt(n); the model error fitted at calibration
  (``model.model_error_sd(mu)``, `calibration.model_error`) does not; ``blur`` is the
  variance of ``mu`` over where the beacon may be relative to the detector: uniform over the cell
  (``cell_deg^2 / 12`` per axis) and the servo's pose uncertainty (``pose_sigma_deg``), propagated
  through the brightness gradient.
* **Shape.** A Student-t with `TAIL_DF` = 10 degrees of freedom and that spread, censored at the ADC
  rails: a mean of 0 (every sample at the ADC floor) has probability ``P(mean <= 0.5/n)``, a mean at
  ``adc_max`` ``P(mean >= adc_max - 0.5/n)``; mixed with a small uniform outlier probability, so one
  bad reading cannot zero a cell.

Why this is good enough: the noise of a mean of n >= 4 samples (the default is 8) is close to normal by
the central-limit theorem, and near the rails, where it is not, the censoring takes the mass beyond
them. The model error is not normal: it concentrates where the raster map interpolates the steep
oblique anomalies and the flanks of the lobe. Measured on the simulated ``bench`` module (adaptive
trials, 600-1000 per figure, standard error about 0.01), the 90 % regions covered the truth in
0.87-0.90 of trials with a Gaussian, 0.91-0.93 with this t and 0.94-0.96 with 6 degrees of freedom; with
an earlier, less accurate raster model a Gaussian also let one reading carry about 3 trials in 1000
away, confident and 3 or more cells off. ``bench/active.py`` measures the coverage. The policy's gain
(`seres_hil.localize.active`) keeps the Gaussian: it only ranks candidate poses.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import gammaln, log_ndtr, stdtr

from calibration.geometry import detector_offsets

__all__ = [
    "DEFAULT_POSE_SIGMA_DEG",
    "OUTLIER",
    "pose_sigma_of",
    "reading_variance",
    "expected_counts",
    "log_likelihood",
    "far_field_counts",
]

#: Default std-dev of where the detector really points relative to the reported pose, degrees
#: (servo slop and half the backlash of a hobby servo); a model file's ``pose_sigma_deg`` overrides it.
DEFAULT_POSE_SIGMA_DEG = 0.2
#: Probability that a reading has nothing to do with the beacon (uniform over the ADC range).
OUTLIER = 1e-3
#: Degrees of freedom of the Student-t the update uses in place of the Gaussian (see the module docstring).
TAIL_DF = 10.0


def pose_sigma_of(model: Any) -> float:
    """The model's calibrated pose uncertainty (degrees), else `DEFAULT_POSE_SIGMA_DEG`."""
    v = getattr(model, "pose_sigma_deg", None)
    return DEFAULT_POSE_SIGMA_DEG if v is None else float(v)


def far_field_counts(model: Any) -> float:
    """Expected reading (counts) with no beacon in view: the model's level far off the axis."""
    return float(model.brightness(179.0, 0.0))


def reading_variance(model: Any, mu: ArrayLike, n: int) -> np.ndarray:
    """Variance (counts^2) of the mean of ``n`` samples whose expected value is ``mu`` (counts),
    without the position blur: sigma(mu)^2 / n plus the model-error floor."""
    mu = np.asarray(mu, dtype=float)
    s = np.asarray(model.sigma(mu), dtype=float)
    me = model.model_error_sd(mu) if hasattr(model, "model_error_sd") else 0.0
    return s * s / max(int(n), 1) + np.asarray(me, dtype=float) ** 2


def expected_counts(
    model: Any,
    pose_deg: ArrayLike,
    yaw_deg: np.ndarray,
    pitch_deg: np.ndarray,
    cell_deg: float,
    n: int,
    pose_sigma_deg: float | None = None,
    cell_spread: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean (counts) and variance (counts^2) of a reading at ``pose_deg`` for beacons on a grid.

    Args:
        pose_deg: (..., 2) detector (yaw, pitch), degrees.
        yaw_deg, pitch_deg: (n_yaw, n_pitch) cell-centre directions, degrees (a regular grid).
        cell_deg: the grid's cell size, degrees.
        n: samples per reading.
        pose_sigma_deg: pose uncertainty, degrees (default: the model's, see `pose_sigma_of`).
        cell_spread: include the beacon's uniform position within its cell.
    Returns:
        (mu, var), each (..., n_yaw, n_pitch).
    """
    pose = np.asarray(pose_deg, dtype=float)
    ex = (...,) + (None, None)
    dy, dp = detector_offsets(pose[..., 0][ex], pose[..., 1][ex], yaw_deg, pitch_deg)
    mu = np.asarray(model.brightness(dy, dp), dtype=float)
    return mu, variance_on_grid(model, mu, cell_deg, n, pose_sigma_deg, cell_spread)


def variance_on_grid(
    model: Any, mu: np.ndarray, cell_deg: float, n: int, pose_sigma_deg: float | None = None, cell_spread: bool = True
) -> np.ndarray:
    """The variance (counts^2) of `expected_counts` from its expected counts ``mu`` (..., n_yaw, n_pitch)
    on a regular grid of ``cell_deg`` cells: noise and model error, plus the position blur."""
    var = reading_variance(model, mu, n)
    ps = pose_sigma_of(model) if pose_sigma_deg is None else float(pose_sigma_deg)
    w = (cell_deg * cell_deg / 12.0 if cell_spread else 0.0) + ps * ps  # deg^2 of position spread
    if mu.shape[-2] > 1:
        var = var + w * (np.gradient(mu, axis=-2) / cell_deg) ** 2
    if mu.shape[-1] > 1:
        var = var + w * (np.gradient(mu, axis=-1) / cell_deg) ** 2
    return var


def log_likelihood(
    counts: ArrayLike,
    mu: ArrayLike,
    var: ArrayLike,
    n: int,
    adc_max: float,
    outlier: float = OUTLIER,
    df: float | None = None,
) -> np.ndarray:
    """log P(reading | mu, var) for a mean of ``n`` samples (density per count; censored at the rails).

    ``counts`` broadcasts against ``mu`` and ``var`` (e.g. (T, 1, 1) readings against (T, ny, np)).
    ``df``: Student-t degrees of freedom instead of the Gaussian (default `TAIL_DF`; ``inf`` for the
    Gaussian itself).
    """
    c = np.asarray(counts, dtype=float)
    mu = np.asarray(mu, dtype=float)
    sd = np.sqrt(np.maximum(np.asarray(var, dtype=float), 1e-12))
    half = 0.5 / max(int(n), 1)
    z = (c - mu) / sd
    nu = TAIL_DF if df is None else float(df)

    def log_cdf(x: np.ndarray) -> np.ndarray:
        return log_ndtr(x) if math.isinf(nu) else np.log(np.maximum(stdtr(nu, x), 1e-300))

    if math.isinf(nu):
        logl = -0.5 * z * z - np.log(sd) - 0.5 * math.log(2.0 * math.pi)
    else:
        const = gammaln((nu + 1) / 2) - gammaln(nu / 2) - 0.5 * math.log(nu * math.pi)
        logl = const - np.log(sd) - 0.5 * (nu + 1) * np.log1p(z * z / nu)
    # the censored branches only where a reading sits on a rail (rare: most updates skip them)
    if np.any(c <= 0.0):
        logl = np.where(c <= 0.0, log_cdf((half - mu) / sd), logl)
    if np.any(c >= adc_max):
        logl = np.where(c >= adc_max, log_cdf((mu - adc_max + half) / sd), logl)
    if outlier:
        logl = np.logaddexp(logl + math.log1p(-outlier), math.log(outlier / (adc_max + 1.0)))
    return logl
