"""Sweep plans: data that says which poses to visit and how to sample them.

A plan expands into *segments*, each executed by the runner with one protocol request pattern:

* ``LineSegment`` — a run of equally spaced poses along one axis, executed on board with one SWEEP
  (the module streams SAMPLE frames);
* ``PointSegment`` — one pose, executed as MOVE then READ (used for 2D rasters, whose cell centres at the
  workspace edge are clipped to the servo limits and so are not equally spaced).

Every point has a global ``index`` (0..n−1), so a file, a resume and a fault-recovery all speak of the same
point. Angles in degrees, settle times in milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Literal

Axis = Literal["yaw", "pitch", "raster"]

#: the most points one plan may have. A 24 × 24 raster is 576, a 1° yaw sweep 101; 100 000 points take the
#: better part of an hour even on the mock. Checked by arithmetic before any point is made, so a plan of
#: 4·10¹⁰ points (``--cells 200000``) or ``--repeats 100000000`` is refused instead of filling the memory.
MAX_POINTS = 100_000


@dataclass(frozen=True)
class PlannedPoint:
    index: int
    repeat: int
    direction: int  # +1 forward, −1 backward (hysteresis pass)
    cmd_yaw: float
    cmd_pitch: float


@dataclass(frozen=True)
class LineSegment:
    axis: Literal["yaw", "pitch"]
    points: tuple[PlannedPoint, ...]
    start: float
    step: float
    other: float

    @property
    def first_index(self) -> int:
        return self.points[0].index


@dataclass(frozen=True)
class PointSegment:
    points: tuple[PlannedPoint, ...]  # exactly one


@dataclass(frozen=True)
class SweepPlan:
    """A calibration sweep. ``axis`` 'yaw' or 'pitch' for a 1D sweep, 'raster' for a 2D grid.

    1D: ``start``..``stop`` by ``step`` degrees on the axis, the other axis at the beacon reference.
    Raster: the cell centres of an ``n_cells``×``n_cells`` grid of ``cell_deg`` cells (paper: 24 × 24 of 4.2°),
    centred on (0°, 0°), clipped to the servo limits. ``samples`` per point (1..24), ``settle_ms`` per point,
    ``repeats`` whole passes, ``both_directions`` adds a backward pass to each repeat (hysteresis).
    """

    axis: Axis = "yaw"
    start: float = -50.0
    stop: float = 50.0
    step: float = 1.0
    reference: tuple[float, float] = (0.0, 0.0)  # beacon direction (yaw, pitch), degrees
    samples: int = 8
    settle_ms: int = 20
    repeats: int = 1
    both_directions: bool = False
    face: int = 0
    n_cells: int = 24
    cell_deg: float = 4.2
    limits: tuple[float, float] = (-50.0, 50.0)

    def __post_init__(self) -> None:
        if self.axis not in ("yaw", "pitch", "raster"):
            raise ValueError(f"axis {self.axis!r} is not yaw, pitch or raster")
        if not 1 <= self.samples <= 24:
            raise ValueError(f"samples per point {self.samples} is outside 1..24")
        if self.repeats < 1:
            raise ValueError(f"repeats {self.repeats} must be at least 1")
        if self.settle_ms < 0 or self.settle_ms > 5000:
            raise ValueError(f"settle time {self.settle_ms} ms is outside 0..5000")
        if self.axis != "raster":
            for name, v in (("start", self.start), ("stop", self.stop), ("step", self.step)):
                if not math.isfinite(v):
                    raise ValueError(f"{name} {v}° is not a finite number of degrees")
                if abs(v * 100 - round(v * 100)) > 1e-6:
                    raise ValueError(f"{name} {v}° is not a whole number of centidegrees (the protocol's 0.01°)")
            if self.step < 0.01:
                raise ValueError(f"step {self.step}° must be at least 0.01°")
            if self.stop < self.start:
                raise ValueError(
                    f"stop {self.stop}° lies before start {self.start}° (sweep low to high; "
                    "--both-directions adds the way back)"
                )
        else:
            if self.n_cells < 1:
                raise ValueError(f"raster of {self.n_cells} cells: need at least 1")
            if not (math.isfinite(self.cell_deg) and self.cell_deg > 0):
                raise ValueError(f"cell size {self.cell_deg}° must be a positive number of degrees")
            if self.cell_deg < 0.01:
                raise ValueError(f"cell size {self.cell_deg:g}° is finer than the protocol's 0.01° resolution")
            c = self.n_cells // 2
            lo_c, hi_c = -c * self.cell_deg, (self.n_cells - 1 - c) * self.cell_deg  # outer cell centres
            lo, hi = self.limits
            if lo_c < lo - self.cell_deg / 2 or hi_c > hi + self.cell_deg / 2:  # more than the edge cell clipped
                raise ValueError(
                    f"raster of {self.n_cells} cells of {self.cell_deg:g}° reaches "
                    f"{lo_c:g}°..{hi_c:g}°, beyond the servo limits {lo:g}°..{hi:g}° by more than "
                    "half a cell; use fewer or smaller cells"
                )
        for v in self.reference:
            if not math.isfinite(v):
                raise ValueError(f"reference {list(self.reference)} is not finite")
        n = self.n_points
        if n > MAX_POINTS:
            raise ValueError(
                f"plan has {n} points, more than the {MAX_POINTS} a sweep may have; use fewer "
                "repeats or cells, or a larger step"
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["reference"] = list(self.reference)
        d["limits"] = list(self.limits)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SweepPlan:
        d = dict(d)
        d["reference"] = tuple(d["reference"])
        d["limits"] = tuple(d["limits"])
        return cls(**d)

    # -- expansion ------------------------------------------------------------------------------------
    def axis_values(self) -> list[float]:
        """The poses along the swept axis for a forward pass, degrees."""
        if self.axis == "raster":
            c = self.n_cells // 2
            lo, hi = self.limits
            return [min(max((i - c) * self.cell_deg, lo), hi) for i in range(self.n_cells)]
        return [round(self.start + i * self.step, 2) for i in range(self._n_axis())]

    def segments(self) -> list[LineSegment | PointSegment]:
        out: list[LineSegment | PointSegment] = []
        index = 0
        values = self.axis_values()
        for rep in range(self.repeats):
            for direction in (1, -1) if self.both_directions else (1,):
                vals = values if direction == 1 else values[::-1]
                if self.axis == "raster":
                    rows = vals
                    for pi, pitch in enumerate(rows):
                        row = values if (pi % 2 == 0) == (direction == 1) else values[::-1]  # serpentine
                        for yaw in row:
                            out.append(PointSegment((PlannedPoint(index, rep, direction, yaw, pitch),)))
                            index += 1
                    continue
                other = self.reference[1] if self.axis == "yaw" else self.reference[0]
                pts = []
                for v in vals:
                    y, p = (v, other) if self.axis == "yaw" else (other, v)
                    pts.append(PlannedPoint(index, rep, direction, y, p))
                    index += 1
                out.append(LineSegment(self.axis, tuple(pts), vals[0], self.step * direction, other))
        return out

    def points(self) -> Iterator[PlannedPoint]:
        for seg in self.segments():
            yield from seg.points

    def _n_axis(self) -> int:
        """Poses on the swept axis per pass (per row for a raster), by arithmetic."""
        if self.axis == "raster":
            return self.n_cells
        return int(math.floor((self.stop - self.start) / self.step + 1e-9)) + 1

    @property
    def n_points(self) -> int:
        """Points in the whole plan, computed without expanding it (equals ``len(list(self.points()))``)."""
        per_pass = self._n_axis() ** 2 if self.axis == "raster" else self._n_axis()
        return per_pass * self.repeats * (2 if self.both_directions else 1)

    def check_limits(self, yaw_limits: tuple[float, float], pitch_limits: tuple[float, float]) -> None:
        """Raise ValueError naming the first pose outside the servo limits (degrees)."""
        for pt in self.points():
            if not (yaw_limits[0] <= pt.cmd_yaw <= yaw_limits[1]):
                raise ValueError(f"point {pt.index}: yaw {pt.cmd_yaw}° is outside the servo limits {list(yaw_limits)}")
            if not (pitch_limits[0] <= pt.cmd_pitch <= pitch_limits[1]):
                raise ValueError(
                    f"point {pt.index}: pitch {pt.cmd_pitch}° is outside the servo limits {list(pitch_limits)}"
                )

    def estimate_s(
        self,
        speed_deg_s: float,
        settle_ms: float | None = None,
        sample_ms: float = 0.5,
        wire_bytes_per_s: float | None = None,
    ) -> float:
        """Expected duration in seconds at a servo speed (deg/s), from the park pose (0°, 0°)."""
        settle = (self.settle_ms if settle_ms is None else settle_ms) / 1000.0
        t, pose = 0.0, (0.0, 0.0)
        for pt in self.points():
            travel = max(abs(pt.cmd_yaw - pose[0]), abs(pt.cmd_pitch - pose[1]))
            t += travel / speed_deg_s + settle + self.samples * sample_ms / 1000.0
            if wire_bytes_per_s:
                t += (12 + 2 * self.samples) / wire_bytes_per_s
            pose = (pt.cmd_yaw, pt.cmd_pitch)
        return t
