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


def seed(text: str) -> int:
    """A random seed: an integer ≥ 0 (numpy's generators take no negative seed)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer ≥ 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be ≥ 0, got {v}")
    return v


def tcp_port(text: str) -> int:
    """A TCP port number, 0..65535 (0 = any free port)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number 0..65535, got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be 0..65535, got {v}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def non_negative_float(text: str) -> float:
    """A finite number ≥ 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number ≥ 0, got {text!r}")
    return v


def semi_axes(text: str) -> tuple[float, float]:
    """``A,B``: two semi-axes in degrees, both > 0."""
    a, b = pose(text)
    if not (a > 0 and b > 0):
        raise argparse.ArgumentTypeError(f"semi-axes A,B must both be > 0 degrees, got {text!r}")
    return a, b
