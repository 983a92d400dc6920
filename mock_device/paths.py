"""Moving beacons: where the mock's beacon is at a given virtual time (part of the mock's truth).

A path is a pure function of the mock's virtual clock (``clock.py``, seconds since the module was built),
so a run at ``time_scale=0`` — where virtual time advances only by the durations the mock models — is
deterministic for a given seed and request sequence. The module asks its path where the beacon is at the
start of every ADC conversion burst (``MockModule._sample``); nothing about the path crosses the protocol.

Paths (``mock://?path=...``, ``seres-hil mock --path ...``); angles in degrees, times in virtual seconds:

* ``circle:RADIUS,PERIOD[,CENTRE_YAW,CENTRE_PITCH]``: counter-clockwise in the (yaw, pitch) chart from
  (centre_yaw + radius, centre_pitch) at t = 0; angular speed ``2 pi radius / period`` deg/s.
* ``line:YAW0,PITCH0,YAW1,PITCH1,DURATION``: from the first point to the second at constant speed, then
  resting at the second.
* ``walk:DEG_PER_S``: a random walk at constant speed whose heading diffuses (1 rad/sqrt(s)), reflected at
  the ±45° edges so it stays inside the workspace; seeded by the module's seed (the same seed, the same walk).
* ``jump:YAW0,PITCH0,YAW1,PITCH1,AT``: still at the first point, at the second from ``AT`` on.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BeaconPath", "CirclePath", "LinePath", "WalkPath", "JumpPath", "parse_path", "PATH_KINDS"]

PATH_KINDS = ("circle", "line", "walk", "jump")
#: The walk stays inside ±this many degrees in yaw and pitch.
WALK_LIMIT_DEG = 45.0
#: The walk's knots are this far apart in time (virtual s); between them it moves in a straight line.
WALK_STEP_S = 0.05
#: Heading diffusion of the walk, radians per sqrt(second).
WALK_TURN = 1.0


class BeaconPath:
    """Where the beacon is: ``position(t)`` -> (yaw, pitch) degrees at virtual time ``t`` seconds."""

    spec: str = ""

    def position(self, t: float) -> tuple[float, float]:
        raise NotImplementedError

    def describe(self) -> dict:
        """JSON-ready description: the spec it was parsed from and its kind."""
        return {"spec": self.spec, "kind": self.spec.split(":", 1)[0]}


@dataclass
class CirclePath(BeaconPath):
    radius_deg: float
    period_s: float
    centre_yaw: float = 0.0
    centre_pitch: float = 0.0
    spec: str = ""

    def position(self, t: float) -> tuple[float, float]:
        a = 2.0 * math.pi * t / self.period_s
        return self.centre_yaw + self.radius_deg * math.cos(a), self.centre_pitch + self.radius_deg * math.sin(a)

    def describe(self) -> dict:
        return {**super().describe(), "speed_deg_s": 2.0 * math.pi * self.radius_deg / self.period_s}


@dataclass
class LinePath(BeaconPath):
    yaw0: float
    pitch0: float
    yaw1: float
    pitch1: float
    duration_s: float
    spec: str = ""

    def position(self, t: float) -> tuple[float, float]:
        f = min(max(t / self.duration_s, 0.0), 1.0)
        return self.yaw0 + f * (self.yaw1 - self.yaw0), self.pitch0 + f * (self.pitch1 - self.pitch0)

    def describe(self) -> dict:
        d = math.hypot(self.yaw1 - self.yaw0, self.pitch1 - self.pitch0)
        return {**super().describe(), "speed_deg_s": d / self.duration_s}


@dataclass
class JumpPath(BeaconPath):
    yaw0: float
    pitch0: float
    yaw1: float
    pitch1: float
    at_s: float
    spec: str = ""

    def position(self, t: float) -> tuple[float, float]:
        return (self.yaw0, self.pitch0) if t < self.at_s else (self.yaw1, self.pitch1)


@dataclass
class WalkPath(BeaconPath):
    speed_deg_s: float
    seed: int = 0
    spec: str = ""
    _knots: list = field(default_factory=list, repr=False)
    _heading: float = 0.0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(np.random.SeedSequence([int(self.seed), 0x57A1C]))
        self._heading = float(self._rng.uniform(0.0, 2.0 * math.pi))
        self._knots = [(0.0, 0.0)]
        self._lock = threading.Lock()  # the firmware thread and a truth() caller may both extend the walk

    def _extend(self, k: int) -> None:
        step = self.speed_deg_s * WALK_STEP_S
        while len(self._knots) <= k:
            self._heading += WALK_TURN * math.sqrt(WALK_STEP_S) * float(self._rng.standard_normal())
            y, p = self._knots[-1]
            y, p = y + step * math.cos(self._heading), p + step * math.sin(self._heading)
            if abs(y) > WALK_LIMIT_DEG:  # reflect off the edge
                y = math.copysign(2 * WALK_LIMIT_DEG, y) - y
                self._heading = math.pi - self._heading
            if abs(p) > WALK_LIMIT_DEG:
                p = math.copysign(2 * WALK_LIMIT_DEG, p) - p
                self._heading = -self._heading
            self._knots.append((y, p))

    def position(self, t: float) -> tuple[float, float]:
        u = max(t, 0.0) / WALK_STEP_S
        k = int(u)
        with self._lock:
            self._extend(k + 1)
            (y0, p0), (y1, p1) = self._knots[k], self._knots[k + 1]
        f = u - k
        return y0 + f * (y1 - y0), p0 + f * (p1 - p0)

    def describe(self) -> dict:
        return {**super().describe(), "speed_deg_s": self.speed_deg_s, "seed": self.seed}


def parse_path(text: str, seed: int = 0, name: str = "path") -> BeaconPath:
    """``KIND:ARGS`` (see the module docstring) -> a path. ``seed`` seeds the walk.

    Raises ValueError naming ``name`` and the value at fault, in one line."""
    kind, _, rest = text.strip().partition(":")
    nargs = {"circle": (2, 4), "line": (5, 5), "walk": (1, 1), "jump": (5, 5)}
    forms = {
        "circle": "circle:RADIUS_DEG,PERIOD_S[,CENTRE_YAW,CENTRE_PITCH]",
        "line": "line:YAW0,PITCH0,YAW1,PITCH1,DURATION_S",
        "walk": "walk:DEG_PER_S",
        "jump": "jump:YAW0,PITCH0,YAW1,PITCH1,AT_S",
    }
    if kind not in nargs:
        raise ValueError(f"{name}: unknown path {text!r}; expected one of {'; '.join(forms.values())}")
    try:
        vals = [float(v) for v in rest.split(",")] if rest.strip() else []
    except ValueError:
        raise ValueError(f"{name}: expected numbers in {forms[kind]}, got {text!r}") from None
    lo, hi = nargs[kind]
    if not lo <= len(vals) <= hi or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name}: expected {forms[kind]} (finite numbers), got {text!r}")
    spec = text.strip()
    if kind == "circle":
        if vals[0] < 0 or vals[1] <= 0:
            raise ValueError(f"{name}: circle needs RADIUS_DEG >= 0 and PERIOD_S > 0, got {text!r}")
        cy, cp = (vals[2:] + [0.0, 0.0])[:2]  # the centre defaults to (0, 0)
        return CirclePath(vals[0], vals[1], cy, cp, spec=spec)
    if kind == "line":
        if vals[4] <= 0:
            raise ValueError(f"{name}: line needs DURATION_S > 0, got {text!r}")
        return LinePath(vals[0], vals[1], vals[2], vals[3], vals[4], spec=spec)
    if kind == "walk":
        if vals[0] < 0:
            raise ValueError(f"{name}: walk needs DEG_PER_S >= 0, got {text!r}")
        return WalkPath(vals[0], seed=int(seed), spec=spec)
    if vals[4] < 0:
        raise ValueError(f"{name}: jump needs AT_S >= 0, got {text!r}")
    return JumpPath(vals[0], vals[1], vals[2], vals[3], vals[4], spec=spec)
