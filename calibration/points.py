"""Measured points: per-pose sample statistics in (yaw offset, pitch offset) space.

A sweep point is one pose with ``n`` repeated ADC readings. Everything the fits need is the offset, the
sample mean, the sample variance (ddof=1) and ``n``; the sum of squared deviations of the samples from a
model value ``m`` is recovered exactly as ``(n-1)·var + n·(mean-m)²``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Variance (counts²) of rounding to integer counts: uniform on [-0.5, 0.5].
QUANTIZATION_VAR = 1.0 / 12.0


@dataclass(frozen=True)
class PointSet:
    """Per-point statistics. Offsets in degrees, brightness in ADC counts. All arrays have one entry per point."""

    dyaw: np.ndarray  # yaw offset, deg
    dpitch: np.ndarray  # pitch offset, deg
    mean: np.ndarray  # mean reading, counts
    var: np.ndarray  # sample variance of the readings (ddof=1; 0 when n == 1), counts²
    n: np.ndarray  # readings per point (int)
    rail: np.ndarray  # True where any reading sat on 0 or adc_max (clipped)

    def __post_init__(self) -> None:
        m = len(self.mean)
        for name in ("dyaw", "dpitch", "var", "n", "rail"):
            if len(getattr(self, name)) != m:
                raise ValueError(f"PointSet.{name} has {len(getattr(self, name))} entries, mean has {m}")

    def __len__(self) -> int:
        return len(self.mean)

    @classmethod
    def from_samples(
        cls,
        dyaw: Sequence[float] | np.ndarray,
        dpitch: Sequence[float] | np.ndarray,
        samples: Sequence[Sequence[float]] | np.ndarray,
        adc_max: int = 1023,
    ) -> PointSet:
        """Build from offsets (deg) and the readings (counts) of each point; rows may differ in length."""
        dyaw = np.asarray(dyaw, dtype=float).ravel()
        dpitch = np.asarray(dpitch, dtype=float).ravel()
        if isinstance(samples, np.ndarray) and samples.ndim == 2:
            s = samples.astype(float)
            n = np.full(len(s), s.shape[1], dtype=int)
            mean = s.mean(axis=1)
            var = s.var(axis=1, ddof=1) if s.shape[1] > 1 else np.zeros(len(s))
            rail = np.asarray(((s <= 0) | (s >= adc_max)).any(axis=1))
        else:
            rows = [np.asarray(r, dtype=float).ravel() for r in samples]
            if any(len(r) == 0 for r in rows):
                raise ValueError("a point has no samples")
            n = np.array([len(r) for r in rows], dtype=int)
            mean = np.array([r.mean() for r in rows])
            var = np.array([r.var(ddof=1) if len(r) > 1 else 0.0 for r in rows])
            rail = np.array([bool(((r <= 0) | (r >= adc_max)).any()) for r in rows])
        if not (len(dyaw) == len(dpitch) == len(mean)):
            raise ValueError(f"offsets ({len(dyaw)}, {len(dpitch)}) and samples ({len(mean)}) differ in length")
        return cls(dyaw, dpitch, mean, var, n, rail)

    @classmethod
    def concat(cls, sets: Sequence[PointSet]) -> PointSet:
        """Join several point sets (e.g. repeated sweeps of one axis)."""
        if len(sets) == 1:
            return sets[0]
        return cls(
            *(np.concatenate([getattr(s, f) for s in sets]) for f in ("dyaw", "dpitch", "mean", "var", "n", "rail"))
        )

    def subset(self, mask: np.ndarray) -> PointSet:
        """The points where ``mask`` is True (or at the given indices)."""
        return PointSet(
            self.dyaw[mask], self.dpitch[mask], self.mean[mask], self.var[mask], self.n[mask], self.rail[mask]
        )

    def sample_sse(self, predicted: np.ndarray) -> np.ndarray:
        """Per point, the sum over its readings of (reading - predicted)² (counts²)."""
        return (self.n - 1) * self.var + self.n * (self.mean - predicted) ** 2


def mean_sigma(sigma: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Std-dev (counts) of the mean of ``n`` quantized readings whose noise std-dev is ``sigma`` (counts).

    Averaging removes noise as 1/sqrt(n), but not the rounding error when the noise is too small to dither
    it: the deterministic part of the rounding error, ~sqrt(1/12)·exp(-2π²σ²), is added in quadrature.
    """
    sigma = np.asarray(sigma, dtype=float)
    n = np.asarray(n, dtype=float)
    bias_var = QUANTIZATION_VAR * np.exp(-4.0 * np.pi**2 * sigma**2)
    return np.sqrt(sigma**2 / n + bias_var)
