"""What ``seres-hil sweep --resume`` trusts in a file left by an interrupted run.

* A point counts as recorded only if its record matches the plan point of its index: the same commanded
  pose, pass and direction, the plan's number of samples, and a reported pose near the commanded one. A
  record whose index was corrupted therefore does not hide the point it claims: that point is measured
  again (and the mismatching record is reported).
* A file whose points are all recorded but which has no final ``complete`` stop record (the run was killed
  just before writing it) gets one.
* A file holding only a torn start record (killed while writing its first line) holds no data: a fresh
  ``--out`` may replace it, and ``--resume`` starts it afresh from the options given.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable
from pathlib import Path

from .plans import SweepPlan

#: how far a recorded pose may lie from its commanded pose and still be that point's, degrees
POSE_TOLERANCE_DEG = 5.0
_CMD_TOLERANCE_DEG = 1e-6


def torn_start(path: Path) -> bool:
    """True if the file is not empty but its first line never ended and is not whole JSON (a torn start
    record: nothing was recorded in it)."""
    try:
        data = path.read_bytes()
    except OSError:
        return False
    if not data.strip() or b"\n" in data:
        return False
    try:
        json.loads(data)
    except ValueError:
        return True
    return False


def _num(v: object) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def recorded_points(records: Iterable[dict], plan: SweepPlan) -> tuple[set[int], list[int]]:
    """(indices recorded at their own plan pose, indices of point records that do not match the plan)."""
    planned = {pt.index: pt for pt in plan.points()}
    done: set[int] = set()
    mismatched: list[int] = []
    for r in records:
        if r.get("record") != "point":
            continue
        idx = r.get("index")
        pt = planned.get(idx) if isinstance(idx, int) and not isinstance(idx, bool) else None
        ok = pt is not None
        if pt is not None:
            cy, cp, y, p = (_num(r.get(k)) for k in ("cmd_yaw", "cmd_pitch", "yaw", "pitch"))
            samples = r.get("samples")
            ok = (
                cy is not None
                and cp is not None
                and y is not None
                and p is not None
                and abs(cy - pt.cmd_yaw) <= _CMD_TOLERANCE_DEG
                and abs(cp - pt.cmd_pitch) <= _CMD_TOLERANCE_DEG
                and abs(y - pt.cmd_yaw) <= POSE_TOLERANCE_DEG
                and abs(p - pt.cmd_pitch) <= POSE_TOLERANCE_DEG
                and r.get("repeat", 0) == pt.repeat
                and r.get("direction", 1) == pt.direction
                and isinstance(samples, list)
                and len(samples) == plan.samples
            )
        if ok:
            done.add(idx)  # type: ignore[arg-type]
        else:
            mismatched.append(idx if isinstance(idx, int) else -1)
    return done, mismatched


def missing_stop(records: list[dict]) -> bool:
    """True if the file does not end with a ``complete`` stop record."""
    last = records[-1] if records else {}
    return not (last.get("record") == "stop" and last.get("status") == "complete")


def completing_stop(plan: SweepPlan, points: int) -> dict:
    """The stop record added on resume to a file whose points are all recorded."""
    return {
        "record": "stop",
        "status": "complete",
        "points": points,
        "n_points": plan.n_points,
        "link": {},
        "host_time": round(time.time(), 4),
        "note": "added by --resume: every point was recorded, but the run ended before its stop record",
    }
