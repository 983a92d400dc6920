"""Input checks shared by every localizer: readings must be finite, non-negative ADC counts."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["check_readings"]


def check_readings(counts: ArrayLike, name: str = "reading") -> np.ndarray:
    """The readings as a float array, or ValueError naming the first bad one.

    Args:
        counts: brightness readings, ADC counts, any shape.
        name: what a reading is called in the message (e.g. "reading", "counts").
    Returns:
        ``np.asarray(counts, dtype=float)``.
    Raises:
        ValueError: a reading is NaN, infinite or negative, e.g.
            ``reading 2 is nan: readings must be finite ADC counts >= 0``.
    """
    c = np.asarray(counts, dtype=float)
    bad = ~np.isfinite(c) | (c < 0)
    if bad.any():
        idx = np.argwhere(bad)[0]
        where = int(idx[0]) if c.ndim == 1 else tuple(int(i) for i in idx) if c.ndim else None
        label = f"{name} {where}" if where is not None else name
        raise ValueError(f"{label} is {c[tuple(idx)]:g}: readings must be finite ADC counts >= 0")
    return c
