"""Model error: how far the fitted brightness may be from the truth, as a function of brightness (counts).

Noise averages away over the n samples of a reading; the model's own error does not. Its sources are
the raster's own measurement noise baked into the residual map, the interpolation between raster points
(largest on the steep flanks of the lobe and around the oblique anomalies) and, without a raster, what
the 1D curves cannot describe. A likelihood that ignores it is over-confident: its credible regions
miss the truth more often than they claim.

It is estimated from held-out predictions: for each point, the error ``e`` of the model's prediction
made without that point (the raster's checkerboard cross-validation; the 1D fit's residuals when there
is no raster), minus the variance of the point's own mean, ``sigma(mean)^2 / n``:

    sd_model(mu)^2 = mean(e^2 - sigma^2 / n)     over the points in a brightness bin

Bins hold at least `MIN_POINTS` points (neighbouring bins are merged), the estimate is floored at
zero, and ``sd(mu)`` is interpolated linearly between bin centres and held flat beyond them. The
checkerboard predicts each point from neighbours one diagonal away, so this errs on the large side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["ModelError", "fit_model_error", "MIN_POINTS"]

MIN_POINTS = 20
_EDGES = (0.0, 3.0, 6.0, 10.0, 15.0, 25.0, 40.0, 60.0, 90.0, 140.0, 250.0, 500.0, 1024.0)


@dataclass(frozen=True)
class ModelError:
    """Std-dev (counts) of the model's expected brightness, tabulated against brightness (counts above
    the floor level)."""

    mu_counts: tuple[float, ...]
    sd_counts: tuple[float, ...]

    def sd(self, mu: ArrayLike, floor: float = 0.0) -> np.ndarray:
        """Model-error std-dev (counts) at expected brightness ``mu`` (counts)."""
        x = np.asarray(mu, dtype=float) - floor
        return np.interp(x, self.mu_counts, self.sd_counts)

    def to_dict(self) -> dict:
        return {
            "formula": "sd interpolated linearly over brightness above the floor level, flat beyond",
            "mu_above_floor_counts": list(self.mu_counts),
            "sd_counts": list(self.sd_counts),
        }

    @classmethod
    def from_dict(cls, d: dict) -> ModelError:
        mu = tuple(float(v) for v in d["mu_above_floor_counts"])
        sd = tuple(float(v) for v in d["sd_counts"])
        if not mu or len(mu) != len(sd):
            raise ValueError("model_error needs as many sd_counts as mu_above_floor_counts (at least one)")
        if not all(np.isfinite(mu)) or not all(np.isfinite(sd)) or min(sd) < 0 or list(mu) != sorted(mu):
            raise ValueError("model_error values must be finite, sd_counts >= 0 and mu increasing")
        return cls(mu, sd)


def fit_model_error(mean: ArrayLike, n: ArrayLike, errors: ArrayLike, sigma: ArrayLike, floor: float) -> ModelError:
    """Fit `ModelError` from held-out prediction errors (see the module docstring).

    Args:
        mean: (P,) measured point means, counts.
        n: (P,) samples per point.
        errors: (P,) held-out prediction errors, counts (NaN where there is none).
        sigma: (P,) the noise model's single-reading std-dev at each point, counts.
        floor: the model's floor level, counts (bins are over brightness above it).
    """
    mean = np.asarray(mean, float)
    e = np.asarray(errors, float)
    ok = np.isfinite(e) & np.isfinite(mean)
    x = mean[ok] - floor
    excess = e[ok] ** 2 - np.asarray(sigma, float)[ok] ** 2 / np.maximum(np.asarray(n, float)[ok], 1.0)
    if x.size < MIN_POINTS:
        return ModelError((0.0,), (0.0,))
    bins = np.digitize(x, _EDGES[1:-1])
    groups: list[np.ndarray] = []
    cur: list[int] = []
    for b in range(len(_EDGES) - 1):
        cur.extend(np.flatnonzero(bins == b).tolist())
        if len(cur) >= MIN_POINTS:
            groups.append(np.array(cur))
            cur = []
    if cur:
        if groups:
            groups[-1] = np.concatenate([groups[-1], np.array(cur)])
        else:
            groups.append(np.array(cur))
    mu = tuple(float(np.mean(x[g])) for g in groups)
    sd = tuple(float(np.sqrt(max(np.mean(excess[g]), 0.0))) for g in groups)
    return ModelError(mu, sd)
