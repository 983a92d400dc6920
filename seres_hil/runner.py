"""The sweep runner: executes a ``SweepPlan`` on a ``Module`` and emits one stream of records.

Records are plain dicts (JSON-ready): ``start`` (metadata and provenance), ``point`` (one per plan point,
in index order, exactly once), ``stop`` (exit status). Every consumer — the file writer, the progress bar,
the dashboard — subscribes to the same stream, so they cannot disagree.

Control: ``pause()`` / ``resume()`` hold between points at the current pose; ``abort()`` stops after the
current point and parks the servos; Ctrl-C does the same and the stop record says ``interrupted``.
"""

from __future__ import annotations

import datetime as dt
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from calibration.geometry import detector_offsets
from protocol.messages import ConfigKey

from . import __version__
from .link import LinkError, Module, SweepAborted
from .plans import LineSegment, PlannedPoint, PointSegment, SweepPlan

Subscriber = Callable[[dict], None]


@dataclass
class RunSetup:
    """What the operator tells us about the bench (goes into the start record)."""

    beacon: tuple[float, float] = (0.0, 0.0)  # reference direction of the beacon, degrees
    distance_cm: float = 30.0
    module_id: int | None = None
    operator: str = ""
    notes: str = ""
    seed: int | None = None  # the mock's seed, when known from the URL


def provenance(mod: Module, setup: RunSetup) -> dict:
    ident = mod.identity
    return {
        "tool_version": __version__,
        "protocol_version": ident.protocol_version if ident else None,
        "schema_hash": f"0x{ident.schema_hash:08X}" if ident else None,
        "firmware": ident.firmware if ident else None,
        "module_id": ident.module_id if ident else setup.module_id,
        "port": mod.port,
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "seed": setup.seed,
    }


def seed_from_port(port: str) -> int | None:
    """The mock's seed if the port is a ``mock://`` URL that names one."""
    from urllib.parse import parse_qs, urlparse

    if not port.startswith("mock://"):
        return None
    q = parse_qs(urlparse(port).query)
    try:
        return int(q["seed"][0])
    except (KeyError, ValueError):
        return None


@dataclass
class SweepRunner:
    module: Module
    plan: SweepPlan
    setup: RunSetup = field(default_factory=RunSetup)
    subscribers: list[Subscriber] = field(default_factory=list)
    done_indices: set[int] = field(default_factory=set)  # points already recorded (resume)

    def __post_init__(self) -> None:
        self._pause = threading.Event()
        self._pause.set()  # set = running
        self._abort = threading.Event()
        self.status = "idle"
        self.error: str | None = None  # the link error that ended the run, if one did

    # -- control (thread-safe) -----------------------------------------------------------------------------
    def pause(self) -> None:
        self._pause.clear()

    def resume(self) -> None:
        self._pause.set()

    def abort(self) -> None:
        self._abort.set()
        self._pause.set()
        self.module.request_abort()

    # -- records ------------------------------------------------------------------------------------------
    def _emit(self, rec: dict) -> None:
        for sub in self.subscribers:
            sub(rec)

    def start_record(self) -> dict:
        return {
            "record": "start",
            "kind": "sweep",
            "schema": 1,
            "axis": self.plan.axis,
            "beacon": list(self.setup.beacon),
            "distance_cm": self.setup.distance_cm,
            "module_id": self.module.identity.module_id if self.module.identity else self.setup.module_id,
            "operator": self.setup.operator,
            "notes": self.setup.notes,
            "plan": self.plan.to_dict(),
            "n_points": self.plan.n_points,
            "provenance": provenance(self.module, self.setup),
        }

    def _point_record(
        self, pt: PlannedPoint, yaw: float, pitch: float, face: int, samples: Iterable[int], device_ms: int
    ) -> dict:
        by, bp = self.setup.beacon
        dy, dp = detector_offsets(yaw, pitch, by, bp)  # the beacon in the detector's frame (pan/tilt)
        return {
            "record": "point",
            "index": pt.index,
            "repeat": pt.repeat,
            "direction": pt.direction,
            "cmd_yaw": pt.cmd_yaw,
            "cmd_pitch": pt.cmd_pitch,
            "yaw": yaw,
            "pitch": pitch,
            "yaw_offset": round(float(dy), 4),
            "pitch_offset": round(float(dp), 4),
            "face": face,
            "samples": list(samples),
            "host_time": round(time.time(), 4),
            "device_time_ms": device_ms,
        }

    # -- execution ----------------------------------------------------------------------------------------
    def run(self, write_start: bool = True) -> str:
        """Execute the plan; returns the exit status: complete | aborted | interrupted | error."""
        self.plan.check_limits(*self._limits())
        faces = self.module.identity.dock_faces if self.module.identity else 4
        if not 0 <= self.plan.face < faces:
            raise ValueError(f"face {self.plan.face} does not exist; this module has faces 0..{faces - 1}")
        if write_start:
            self._emit(self.start_record())
        self.status = "running"
        if not self._abort.is_set():
            self.module.clear_abort()
        status, error = "complete", None
        settle_restore = None
        try:
            settle_restore = self._apply_point_settle()
            for seg in self.plan.segments():
                todo = [p for p in seg.points if p.index not in self.done_indices]
                if not todo:
                    continue
                self._pause.wait()
                if self._abort.is_set():
                    status = "aborted"
                    break
                if isinstance(seg, LineSegment):
                    self._run_line(seg, todo)
                else:
                    self._run_point(seg.points[0])
        except SweepAborted:
            status = "aborted"
        except KeyboardInterrupt:
            status = "interrupted"
        except LinkError as e:
            status, error = "error", str(e)
        except Exception as e:  # noqa: BLE001 - whatever ends the run, the file gets its stop record
            status, error = "error", f"{type(e).__name__}: {e}"
        parked = self._park() if status != "complete" else True
        if settle_restore is not None and parked:  # (a link that cannot park cannot take a setting either)
            try:
                self.module.config_set(ConfigKey.SETTLE_MS, settle_restore)
            except Exception:  # noqa: BLE001 - the stop record matters more than the setting
                pass
        stop = {
            "record": "stop",
            "status": status,
            "points": len(self.done_indices),
            "n_points": self.plan.n_points,
            "link": self.module.counters.to_dict(),
            "host_time": round(time.time(), 4),
        }
        if error:
            stop["error"] = error
        self._emit(stop)
        self.status = status
        self.error = error
        if status == "interrupted":
            raise KeyboardInterrupt
        return status

    def _park(self) -> bool:
        """Stop the module and park the servos; False if the link is gone (the stop record says why)."""
        try:
            self.module.abort()
            return True
        except Exception:  # noqa: BLE001
            return False

    def _apply_point_settle(self) -> int | None:
        """MOVE + READ points settle for the module's SETTLE_MS: set it to the plan's; return the old value."""
        if not any(isinstance(s, PointSegment) for s in self.plan.segments()):
            return None
        old = self.module.settle_ms
        if old == self.plan.settle_ms:
            return None
        self.module.config_set(ConfigKey.SETTLE_MS, self.plan.settle_ms)
        return old

    def _limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        ident = self.module.identity
        if ident is None:
            return (-50.0, 50.0), (-50.0, 50.0)
        return ident.yaw_limits, ident.pitch_limits

    def _run_line(self, seg: LineSegment, todo: list[PlannedPoint]) -> None:
        """On-board SWEEPs over the points of ``seg`` not yet recorded: one per run of consecutive points
        (usually a suffix; a resumed file may miss a point in the middle).

        Pausing mid-line stops the on-board sweep (the module parks); resuming re-issues it from the next
        point, so the data continue at the same pose.
        """
        while todo:
            first = todo[0]
            offset = last = seg.points.index(first)
            while last + 1 < len(seg.points) and seg.points[last + 1].index not in self.done_indices:
                last += 1
            start = seg.start + offset * seg.step
            stop = seg.start + last * seg.step
            by_index = {p.index: p for p in todo}
            stream = self.module.sweep(
                seg.axis,
                start,
                stop,
                seg.step,
                other=seg.other,
                samples=self.plan.samples,
                face=self.plan.face,
                settle_ms=self.plan.settle_ms,
                first_index=first.index,
            )
            try:
                for sp in stream:
                    pt = by_index.get(sp.index)
                    if pt is None:
                        raise LinkError(
                            f"{self.module.port}: module sent point {sp.index}, not in this segment of the plan"
                        )
                    self._record(self._point_record(pt, sp.yaw, sp.pitch, sp.face, sp.samples, sp.device_time_ms))
                    if not self._pause.is_set():
                        self.module.request_abort()
            except SweepAborted:
                if self._abort.is_set():
                    raise
                self._pause.wait()
                if self._abort.is_set():
                    raise
                self.module.clear_abort()  # the pause's own abort request is spent
            todo = [p for p in todo if p.index not in self.done_indices]

    def _run_point(self, pt: PlannedPoint) -> None:
        pose = self.module.move(pt.cmd_yaw, pt.cmd_pitch)
        reading = self.module.read(self.plan.samples, face=self.plan.face)
        assert reading.samples is not None
        # the pose the reading is proven to come from (after a module reset, a MOVE made again)
        yaw = pose.yaw if reading.yaw is None else reading.yaw
        pitch = pose.pitch if reading.pitch is None else reading.pitch
        self._record(self._point_record(pt, yaw, pitch, reading.face, reading.samples, reading.device_time_ms))

    def _record(self, rec: dict) -> None:
        if rec["index"] in self.done_indices:
            raise LinkError(f"{self.module.port}: point {rec['index']} arrived twice")
        self.done_indices.add(rec["index"])
        self._emit(rec)
