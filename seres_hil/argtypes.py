"""argparse value types shared by the commands."""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable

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


def _number(
    convert: Callable[[str], float], ok: Callable[[float], bool], expected: str, must: str, doc: str
) -> Callable[[str], float]:
    """An argparse type: ``convert`` the text, then require ``ok`` (messages: "expected ..." / "must be ...")."""

    def parse(text: str) -> float:
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {must}, got {text!r}")
        return v

    parse.__doc__ = doc
    return parse


seed = _number(
    int,
    lambda v: v >= 0,
    "an integer ≥ 0",
    "≥ 0",
    "A random seed: an integer ≥ 0 (numpy's generators take no negative seed).",
)
tcp_port = _number(
    int,
    lambda v: 0 <= v <= 65535,
    "a port number 0..65535",
    "0..65535",
    "A TCP port number, 0..65535 (0 = any free port).",
)
positive_float = _number(
    float, lambda v: math.isfinite(v) and v > 0, "a number", "a finite number > 0", "A finite number > 0."
)
non_negative_float = _number(
    float, lambda v: math.isfinite(v) and v >= 0, "a number", "a finite number ≥ 0", "A finite number ≥ 0."
)


baud_rate = _number(
    int,
    lambda v: 50 <= v <= 4_000_000,
    "a baud rate such as 38400",
    "50..4000000",
    "A serial baud rate, 50..4000000 (ignored by ptys, sockets and mock://).",
)


DEFAULT_BAUD = 115200


def add_baud(ap: argparse.ArgumentParser) -> None:
    """``--baud`` for a command that opens a port; read it with :func:`baud_of`."""
    ap.add_argument(
        "--baud",
        type=baud_rate,
        default=None,
        help=f"serial baud rate (default $SERES_BAUD, else {DEFAULT_BAUD}; the reference firmware "
        "talks at 38400; ptys and URLs ignore it)",
    )


def baud_of(args: argparse.Namespace) -> int:
    """The baud rate to open a port at: ``--baud``, else ``$SERES_BAUD`` (empty = unset), else 115200.

    Checked only when a port is opened, so a bad ``$SERES_BAUD`` is a ValueError that names it."""
    if getattr(args, "baud", None) is not None:
        return args.baud
    env = os.environ.get("SERES_BAUD", "").strip()
    if not env:
        return DEFAULT_BAUD
    try:
        return int(baud_rate(env))
    except argparse.ArgumentTypeError as e:
        raise ValueError(f"$SERES_BAUD: {e}") from None


def semi_axes(text: str) -> tuple[float, float]:
    """``A,B``: two semi-axes in degrees, both > 0."""
    a, b = pose(text)
    if not (a > 0 and b > 0):
        raise argparse.ArgumentTypeError(f"semi-axes A,B must both be > 0 degrees, got {text!r}")
    return a, b
