"""Where the detector really points: the servo's play applied to the poses the module reports.

A hobby servo has no position feedback, so the module reports the pose it commands (the pulse). The shaft
follows the command through the gear train's play: it only moves when the command pushes it, so after a
move it lags the command by half the backlash ``b``, on the side it came from, plus a random slop ``s``
(`calibration.ServoPlay`, fitted from sweeps in both directions). The lag is not random: it follows from
the sequence of commands, which the host knows. `ShaftEstimate` runs the same play operator on them,

    shaft = clip(previous shaft, command - b/2, command + b/2)     (per axis)

and the likelihood then blurs only over what is left, the slop. Before the first move of an axis by at
least ``b`` the side is unknown (a module found wherever it was left): that axis counts as the command,
with the blur of a random side, ``hypot(b/2, s)``. Pure arrays; degrees.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["ShaftEstimate"]


class ShaftEstimate:
    """The expected shaft pose of T modules from their reported (commanded) poses, one call per move.

    Attributes:
        backlash_deg, slop_deg: the servo's play (degrees).
        shaft: (T, 2) the expected shaft pose after the last move (NaN before the first), degrees.
        known: (T, 2) whether the axis has moved by at least the backlash since the start.
    """

    def __init__(self, trials: int, backlash_deg: float, slop_deg: float):
        self.backlash_deg, self.slop_deg = float(backlash_deg), float(slop_deg)
        self.shaft = np.full((int(trials), 2), np.nan)
        self.known = np.zeros((int(trials), 2), bool)

    @classmethod
    def for_model(cls, model: Any, trials: int) -> ShaftEstimate | None:
        """One for the model's calibrated play (``model.servo_play``), or None when it has none."""
        play = getattr(model, "servo_play", None)
        return None if play is None else cls(trials, play.backlash_deg, play.slop_deg)

    def move(self, idx: ArrayLike, reported_deg: ArrayLike) -> tuple[np.ndarray, float]:
        """Trials ``idx`` (k,) moved to ``reported_deg`` (k, 2): (expected shaft poses (k, 2) degrees, the
        std-dev of the shaft about them, degrees: the slop, or ``hypot(b/2, slop)`` while any of these
        trials has an axis whose side is still unknown)."""
        i = np.asarray(idx, dtype=np.intp).ravel()
        x = np.asarray(reported_deg, float).reshape(-1, 2)
        half = self.backlash_deg / 2.0
        prev = self.shaft[i]
        first = np.isnan(prev)
        moved_far = ~first & (np.abs(x - prev) >= self.backlash_deg)  # the play taken up from either side
        out = np.where(first, x, np.clip(np.where(first, x, prev), x - half, x + half))
        self.shaft[i] = out
        self.known[i] |= moved_far
        sd = self.slop_deg if bool(self.known[i].all()) else math.hypot(half, self.slop_deg)
        return out, sd
