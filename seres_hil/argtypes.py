"""argparse value types shared by the commands."""

from __future__ import annotations

import argparse
import math


def pose(text: str) -> tuple[float, float]:
    """``YAW,PITCH`` in degrees, both finite. (Write ``--opt=-30,25`` for a negative first value.)"""
    try:
        y, p = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected YAW,PITCH in degrees, got {text!r}") from None
    if not (math.isfinite(y) and math.isfinite(p)):
        raise argparse.ArgumentTypeError(f"YAW,PITCH must be finite numbers of degrees, got {text!r}")
    return y, p


def workspace_pose(text: str) -> tuple[float, float]:
    """A ``pose`` inside the ±50° workspace."""
    y, p = pose(text)
    if abs(y) > 50 or abs(p) > 50:
        raise argparse.ArgumentTypeError(f"{text!r} is outside the ±50° workspace")
    return y, p
