"""argparse value types shared by the commands."""

from __future__ import annotations

import argparse
import math
import re

_NEGATIVE_PAIR = re.compile(r"^-(\d+\.?\d*|\.\d+)(,[-+]?(\d+\.?\d*|\.\d+))+$")


def join_negative_pairs(argv: list[str]) -> list[str]:
    """Let ``--truth -30,25`` mean ``--truth=-30,25``.

    argparse takes ``-30,25`` for an option (it only recognises plain negative numbers), so a pose with a
    negative yaw would need the ``=`` form. A token like ``-30,25`` can never be an option name, so it is
    joined to the option before it. Single numbers (``move -30 20``) already work and are left alone.
    """
    out: list[str] = []
    for tok in argv:
        if out and _NEGATIVE_PAIR.match(tok) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def pose(text: str) -> tuple[float, float]:
    """``YAW,PITCH`` in degrees, both finite."""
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
