"""The yaw and pitch servos of the mock: limits, slew speed, settle time, backlash, slop and quantization.

Each axis is a hobby servo driving the detector through a gear train with play:

* The servo's *input* (the commanded position) slews linearly at ``speed_cdeg_s`` from where it is to the
  target. Both axes start together; each arrives after ``|Δ| / speed``.
* The *true* position of the detector follows the input through a backlash (play) operator of total width
  ``backlash_deg``: it only moves when the input pushes it, so after a move it lags the command by up to
  half the backlash, on the side it came from.
* ``slop_deg`` adds a random positioning error (normal, std-dev in degrees) drawn once per move.
* The firmware *reports* the pose it commands: a hobby servo has no position feedback, so the reference
  firmware knows only the pulse it sends, which has a resolution of ``quantum_deg`` (``reports =
  "commanded"``, the default). ``reports = "shaft"`` models a servo with an encoder instead: the true
  position measured with that resolution.

The true (shaft) pose drives the light physics and never goes on the wire; the reported pose does. After
a move on the ``bench`` preset the shaft lags the reported pose by up to half the 0.6° backlash, on the
side it came from, plus the slop: the host's pose uncertainty, which `calibration` estimates from sweeps
taken in both directions.
Time is virtual seconds (see ``clock.py``). Angles are degrees unless a name says ``cdeg``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

DEFAULT_SPEED_CDEG_S = 20000  # 200 °/s
DEFAULT_SETTLE_MS = 30
SPEED_RANGE_CDEG_S = (100, 60000)
SETTLE_RANGE_MS = (0, 5000)


@dataclass(frozen=True)
class ServoParams:
    """Mechanical parameters shared by both axes. Degrees."""

    min_deg: float = -50.0
    max_deg: float = 50.0
    backlash_deg: float = 0.0  # total play of the gear train
    quantum_deg: float = 0.01  # resolution of the reported position (0.01° = one wire unit)
    slop_deg: float = 0.0  # std-dev of the random positioning error of each move
    reports: str = "commanded"  # what the firmware reports: "commanded" (the pulse) or "shaft" (an encoder)

    def __post_init__(self) -> None:
        if self.reports not in ("commanded", "shaft"):
            raise ValueError(f"servo reports must be 'commanded' or 'shaft', got {self.reports!r}")

    def describe(self) -> dict:
        return asdict(self)


SERVO_PRESETS: dict[str, ServoParams] = {
    "ideal": ServoParams(),
    "bench": ServoParams(backlash_deg=0.6, quantum_deg=0.1, slop_deg=0.1),
}


class ServoAxis:
    """One axis: a linear slew of the input, a play operator, and a per-move slop error."""

    def __init__(self, params: ServoParams) -> None:
        self.params = params
        self._x0 = self._x1 = 0.0  # input at the start and end of the current motion, degrees
        self._t0 = self._t1 = 0.0  # virtual seconds
        self._out0 = 0.0  # true position (without slop) at the start of the current motion
        self._e0 = self._e1 = 0.0  # slop error at the start and end of the current motion

    def _fraction(self, t: float) -> float:
        if t >= self._t1 or self._t1 <= self._t0:
            return 1.0
        return max(0.0, (t - self._t0) / (self._t1 - self._t0))

    def input_at(self, t: float) -> float:
        """Commanded (input) position at virtual time ``t``, degrees."""
        return self._x0 + (self._x1 - self._x0) * self._fraction(t)

    def _play_at(self, t: float) -> float:
        """True position without slop: the play operator applied to the (monotonic) input slew."""
        x = self.input_at(t)
        half = self.params.backlash_deg / 2.0
        return min(max(self._out0, x - half), x + half)

    def _error_at(self, t: float) -> float:
        return self._e0 + (self._e1 - self._e0) * self._fraction(t)

    def true_at(self, t: float) -> float:
        """True detector position at virtual time ``t``, degrees."""
        return self._play_at(t) + self._error_at(t)

    @property
    def target(self) -> float:
        """The position last commanded, degrees."""
        return self._x1

    def command(self, target_deg: float, t: float, speed_deg_s: float, error_deg: float) -> float:
        """Start slewing to ``target_deg`` at time ``t`` (from wherever the axis is, even mid-slew).

        ``error_deg`` is the slop error the axis will have on arrival. Returns the arrival time (virtual s).
        """
        x, out, err = self.input_at(t), self._play_at(t), self._error_at(t)
        self._x0, self._x1 = x, float(target_deg)
        self._out0, self._e0 = out, err
        self._e1 = error_deg if self._x1 != self._x0 else err
        self._t0 = t
        self._t1 = t + abs(self._x1 - self._x0) / speed_deg_s
        return self._t1


class Servos:
    """Both axes plus the firmware settings that drive them (speed, settle time)."""

    def __init__(self, params: ServoParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self.yaw = ServoAxis(params)
        self.pitch = ServoAxis(params)
        self.speed_cdeg_s = DEFAULT_SPEED_CDEG_S
        self.settle_ms = DEFAULT_SETTLE_MS

    def reset_settings(self) -> None:
        """Back to the power-up settings (the physical position is not affected)."""
        self.speed_cdeg_s = DEFAULT_SPEED_CDEG_S
        self.settle_ms = DEFAULT_SETTLE_MS

    @property
    def limits_cdeg(self) -> tuple[int, int]:
        """(min, max) servo limits in centidegrees, the same for both axes."""
        return round(self.params.min_deg * 100), round(self.params.max_deg * 100)

    def out_of_range(self, yaw_cdeg: int, pitch_cdeg: int) -> int | None:
        """``0`` if yaw is outside the limits, else ``1`` if pitch is, else ``None``."""
        lo, hi = self.limits_cdeg
        if not lo <= yaw_cdeg <= hi:
            return 0
        if not lo <= pitch_cdeg <= hi:
            return 1
        return None

    def command(self, yaw_deg: float, pitch_deg: float, t: float) -> float:
        """Command a pose at virtual time ``t``; returns when both axes arrive (virtual seconds)."""
        speed = self.speed_cdeg_s / 100.0
        arrive = t
        for axis, target in ((self.yaw, yaw_deg), (self.pitch, pitch_deg)):
            err = 0.0
            if self.params.slop_deg > 0 and target != axis.target:
                err = float(self._rng.normal(0.0, self.params.slop_deg))
            arrive = max(arrive, axis.command(target, t, speed, err))
        return arrive

    def true_pose(self, t: float) -> tuple[float, float]:
        """True (yaw, pitch) of the detector at virtual time ``t``, degrees. Drives the light physics."""
        return self.yaw.true_at(t), self.pitch.true_at(t)

    def commanded_pose(self, t: float) -> tuple[float, float]:
        """The (yaw, pitch) the firmware drives the servos to at time ``t`` (the pulse, mid-slew too), degrees."""
        return self.yaw.input_at(t), self.pitch.input_at(t)

    def reported_cdeg(self, t: float) -> tuple[int, int]:
        """The pose the firmware reports at time ``t``, quantized, in centidegrees (what goes on the wire):
        the commanded pose (``reports="commanded"``), or the shaft's (``"shaft"``)."""
        pose = self.commanded_pose(t) if self.params.reports == "commanded" else self.true_pose(t)
        return tuple(self._quantize_cdeg(v) for v in pose)  # type: ignore[return-value]

    def _quantize_cdeg(self, deg: float) -> int:
        q = max(self.params.quantum_deg, 0.01)
        cdeg = round(round(deg / q) * q * 100.0)
        return max(-32768, min(32767, cdeg))

    def describe(self, t: float) -> dict:
        ty, tp = self.true_pose(t)
        return {
            **self.params.describe(),
            "speed_cdeg_s": self.speed_cdeg_s,
            "settle_ms": self.settle_ms,
            "commanded_deg": [self.yaw.target, self.pitch.target],
            "true_deg": [ty, tp],
            "reported_cdeg": list(self.reported_cdeg(t)),
        }
