"""Noise model: std-dev of one ADC reading (counts) as a function of brightness (counts).

    var(counts) = s0² + k·max(counts - floor, 0)        (read noise + shot-like term)

fitted to the sample variances of repeated readings at each pose. Rounding to integer counts is part of
the measured variance when the noise dithers it; when the noise is far below one count it is not, so
``sigma`` adds the undithered rounding error ~sqrt(1/12)·exp(-2π²σ²) in quadrature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from .points import QUANTIZATION_VAR, PointSet


@dataclass(frozen=True)
class NoiseModel:
    """σ² = s0² + k·max(counts - floor, 0) (counts²), plus undithered rounding error."""

    s0_counts: float  # read noise at the floor, counts
    k_counts: float  # variance per count of signal above the floor, counts
    floor_counts: float  # brightness with no light (ambient), counts
    n_points: int = 0  # points the fit used
    dof: int = 0  # readings' degrees of freedom behind the fit: sum(n - 1)

    def raw_sigma(self, counts: np.ndarray | float) -> np.ndarray:
        """Fitted noise std-dev (counts) before the rounding term."""
        c = np.asarray(counts, dtype=float)
        return np.sqrt(self.s0_counts**2 + self.k_counts * np.clip(c - self.floor_counts, 0.0, None))

    def sigma(self, counts: np.ndarray | float) -> np.ndarray:
        """Std-dev (counts) of one reading whose expected value is ``counts``."""
        s = self.raw_sigma(counts)
        return np.sqrt(s**2 + QUANTIZATION_VAR * np.exp(-4.0 * np.pi**2 * s**2))

    def to_dict(self) -> dict:
        return {
            "formula": "sigma^2 = s0^2 + k*max(counts - floor, 0) [+ 1/12*exp(-4*pi^2*sigma^2) rounding]",
            "s0_counts": float(self.s0_counts),
            "k_counts": float(self.k_counts),
            "floor_counts": float(self.floor_counts),
            "n_points": int(self.n_points),
            "dof": int(self.dof),
        }

    @classmethod
    def from_dict(cls, d: dict) -> NoiseModel:
        return cls(
            float(d["s0_counts"]),
            float(d["k_counts"]),
            float(d["floor_counts"]),
            int(d.get("n_points", 0)),
            int(d.get("dof", 0)),
        )


def fit_noise(points: PointSet, floor_counts: float, adc_max: int = 1023, iterations: int = 4) -> NoiseModel:
    """Fit the noise model to repeated readings (points with n >= 2). Units: counts.

    Weighted least squares on the sample variances (weights (n-1)/(2·var_model²), the variance of a sample
    variance), iterated, with s0², k >= 0. Points whose mean lies within 3σ of the ADC rails are dropped
    on a second pass because clipping shrinks their variance.
    """
    use = points.n >= 2
    if use.sum() < 2:
        raise ValueError("noise model needs at least 2 points with repeated readings")
    sig = np.clip(points.mean - floor_counts, 0.0, None)

    def solve(mask: np.ndarray) -> tuple[float, float]:
        A = np.stack([np.ones(mask.sum()), sig[mask]], axis=1)
        v = points.var[mask]
        dof = points.n[mask] - 1.0
        pred = np.full(mask.sum(), max(float(np.mean(v)), QUANTIZATION_VAR))
        coef = np.array([pred[0], 0.0])
        for _ in range(iterations):
            w = np.sqrt(dof / (2.0 * np.maximum(pred, QUANTIZATION_VAR) ** 2))
            coef, _ = nnls(A * w[:, None], v * w)
            pred = A @ coef
        return float(coef[0]), float(coef[1])

    s0sq, k = solve(use)
    sd = np.sqrt(s0sq + k * sig)
    clean = use & (points.mean - 3.0 * sd > 0.0) & (points.mean + 3.0 * sd < adc_max) & ~points.rail
    if clean.sum() >= 5:
        s0sq, k = solve(clean)
        use = clean
    return NoiseModel(
        float(np.sqrt(s0sq)), float(k), float(floor_counts), int(use.sum()), int((points.n[use] - 1).sum())
    )


def shrunk_sigma(points: PointSet, noise: NoiseModel, prior_dof: float = 8.0) -> np.ndarray:
    """Per-point noise std-dev (counts): the repeats' sample variance shrunk toward the noise model.

    ``σ_i² = (ν_i s_i² + ν0 σ_model²) / (ν_i + ν0)`` with ν_i = n_i - 1 and ν0 = ``prior_dof``, so a point with
    few repeats (or an unlucky sample variance of 0) cannot dominate a weighted fit.
    """
    model_var = noise.raw_sigma(points.mean) ** 2
    nu = np.clip(points.n - 1.0, 0.0, None)
    return np.sqrt((nu * points.var + prior_dof * model_var) / (nu + prior_dof))
