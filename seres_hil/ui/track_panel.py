"""The dashboard's Track tab: follow a moving beacon live on the connected module.

`TrackRunner` (no viser) runs ``seres-hil track``'s loop (`seres_hil.track.track_on_module`, the one loop the
command and this tab share) as a ``Session`` job, on the session's module and with the session's model (with a
model set the tracker follows the range too, and the text says it). Settings: the pose policy
(``info``: expected information gain over the predicted belief; ``random``: the paper's weighted random
sampling), the duration in *module* seconds (the READ replies' time stamps, as ``track --duration``), samples per
reading and the motion model's expected speed. Each reading record goes to the tab, to the session's
listeners (event ``track``, ``phase`` = ``start`` | ``reading`` | ``done``) and, with a data directory, to
``track-<time>-<n>.jsonl`` there (a start record, the readings, the summary: the ``track --log`` layout).
*Stop tracking* ends the run after the current reading with its summary; the dashboard's Abort does too,
then parks the servos.

Nothing here reads a mock's truth: the summary's ``rms_deg`` is null, as on a real port. On an in-process mock
the Mock tab (`seres_hil.ui.mockpanel`) draws the true path from the mock's own API, labelled as simulation.

`TrackPanel` draws the estimated track (a polyline of the estimates on the workspace view the Locate tab uses),
the current 90 % region's outline and the current estimate, and says the velocity estimate and the lock state
in text (``#seres-track-status``).
"""

from __future__ import annotations

import html
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import geometry as geo

if TYPE_CHECKING:
    import viser

    from .session import Session

__all__ = ["LiveTrack", "TrackPanel", "TrackRunner", "track_text", "track_segments"]

POLICIES = ("info", "random")
MAX_DURATION_S = 3600.0
DRAW_PERIOD_S = 0.1  # at most 10 redraws per second while readings stream in (and one at the end)
TRACK_COLOR = (40, 200, 90)
REGION_COLOR = (255, 255, 255)
NO_TRUTH_NOTE = "not scored: nothing on the host knows where the beacon is"


@dataclass
class LiveTrack:
    """One Track run: settings, the reading records so far, the summary when done."""

    number: int
    policy: str
    duration_s: float
    samples: int
    speed_deg_s: float
    records: list[dict] = field(default_factory=list)
    summary: dict | None = None  # seres_hil.track.summarize_track's record (without "records")
    stopped: bool = False  # ended by Stop tracking or Abort before its duration
    note: str = ""  # a warning shown under the status text
    started: float = field(default_factory=time.time)

    @property
    def done(self) -> bool:
        return self.summary is not None


class TrackRunner:
    """Runs Track as a job of ``session``. ``on_record(live, rec)`` and ``on_done(live)`` are called on the
    session's worker thread."""

    def __init__(
        self,
        session: Session,
        on_record: Callable[[LiveTrack, dict], None] | None = None,
        on_done: Callable[[LiveTrack], None] | None = None,
    ):
        self.session = session
        self.on_record = on_record
        self.on_done = on_done
        self.live: LiveTrack | None = None
        self._count = 0
        self._stop = threading.Event()

    def start(
        self,
        policy: str = "info",
        duration_s: float = 30.0,
        samples: int = 8,
        speed_deg_s: float = 10.0,
        client: Any = None,
    ) -> str | None:
        """Start a Track run. Returns None, or why it was refused (one line)."""
        s = self.session
        if s.module is None:
            return "Not connected: connect to a module first."
        if s.model is None:
            return "No sensor model: calibrate (or load a model) before Track."
        if policy not in POLICIES:
            return f"Policy {policy!r} refused: choose info or random."
        if not (math.isfinite(float(duration_s)) and 0 < float(duration_s) <= MAX_DURATION_S):
            return f"Duration {duration_s} s refused: choose 0..{MAX_DURATION_S:g} s of module time."
        if not 1 <= int(samples) <= 28:
            return f"Samples per reading {samples} refused: choose 1..28."
        if not (math.isfinite(float(speed_deg_s)) and float(speed_deg_s) >= 0):
            return f"Speed {speed_deg_s} °/s refused: a finite number of degrees per second, 0 or more."
        self._count += 1
        live = LiveTrack(self._count, policy, float(duration_s), int(samples), float(speed_deg_s))
        self._stop.clear()
        return s.submit("track", lambda: self._job(live), client)

    def stop(self) -> None:
        """End the running Track after the current reading (with its summary). Thread-safe."""
        self._stop.set()

    def _should_stop(self) -> bool:
        """Between readings: Stop tracking ends the loop; the session's Abort raises `Aborted`."""
        if self._stop.is_set():
            return True
        self.session.check_abort()
        return False

    def _job(self, live: LiveTrack) -> str:
        from ..link import LinkError
        from ..localize.track import TrackConfig
        from ..track import summarize_track, track_on_module
        from .session import Aborted

        s = self.session
        mod, model = s.module, s.model
        if mod is None or model is None:
            raise ValueError("not connected or no model")
        s.operator_prompt("Set the beacon moving (or place it) for tracking; then press Continue.")
        self.live = live  # shown from here on (a Cancel at the prompt leaves the last run on show)
        s.emit("track", phase="start", number=live.number)
        writer = self._open_log(live)

        def on_record(rec: dict) -> None:
            live.records.append(rec)
            if writer is not None:
                writer.write(rec)
            s._set_pose(*rec["pose"])
            s._set_progress(min(int(rec["t_s"]), int(live.duration_s)), int(live.duration_s), None)
            s.emit("track", phase="reading", record=rec)
            if self.on_record is not None:
                self.on_record(live, rec)

        failed: BaseException | None = None
        try:
            try:
                res = track_on_module(
                    mod,
                    model,
                    samples=live.samples,
                    policy=live.policy,
                    duration_s=live.duration_s,
                    seed=live.number,
                    on_record=on_record,
                    should_stop=self._should_stop,
                    config=TrackConfig(speed_deg_s=live.speed_deg_s),
                )
                res.pop("records", None)
                live.stopped = self._stop.is_set()
                res["interrupted"] = live.stopped
            except (Aborted, LinkError, ValueError, OSError) as e:  # keep what was read: its summary
                failed, live.stopped = e, True
                lost = sum(1 for r in live.records if r["lost"])
                res = summarize_track(live.records, None, lost, live.policy, interrupted=True)
                res.pop("records")
            live.summary = res
            if writer is not None:
                writer.write(res)
        finally:
            if writer is not None:
                writer.close()
        s.emit("track", phase="done", summary=res)
        if self.on_done is not None:
            self.on_done(live)
        if failed is not None:
            raise failed
        n, k = res["readings"], res["lock_reading"]
        return f"track {'stopped' if live.stopped else 'done'}: {n} readings, " + (
            f"lock at reading {k}" if k is not None else "no lock"
        )

    def _open_log(self, live: LiveTrack) -> Any:
        """A `RecordWriter` on ``track-<time>-<n>.jsonl`` in the data directory with its start record, or None."""
        s = self.session
        if s.data_dir is None:
            return None
        from ..datafile import RecordWriter

        path = s.data_dir / f"track-{time.strftime('%Y%m%d-%H%M%S')}-{live.number}.jsonl"
        try:
            w = RecordWriter(path)
            w.write(
                {
                    "record": "start",
                    "kind": "track",
                    "schema": 1,
                    "model": s.model_source,
                    "port": s.port,
                    "policy": live.policy,
                    "samples": live.samples,
                    "speed_deg_s": live.speed_deg_s,
                    "duration_s": live.duration_s,
                }
            )
            return w
        except (OSError, ValueError) as e:
            s.message(f"could not log the Track run to {path}: {e}", "warning")
            return None


def _deg(v: Any) -> str:
    return f"({v[0]:+.1f}°, {v[1]:+.1f}°)"


def track_text(live: LiveTrack | None) -> str:
    """The run's state as HTML (``#seres-track-status``): the reading and module time, the estimate and its
    region, the velocity estimate, the lock state, lost events; the summary when done."""
    from ..localize.track import LOCK_CELLS, locked_from

    if live is None:
        return '<div id="seres-track-status" style="font-size:0.85em">No Track run yet.</div>'
    recs = live.records
    lines = []
    if live.summary is None:
        head = f"<b>Track #{live.number} running</b> ({html.escape(live.policy)} policy)"
        if recs:
            head += f" — reading {len(recs)}, {recs[-1]['t_s']:.1f} s of {live.duration_s:g} s module time"
        lines.append(head)
    else:
        sm = live.summary
        lines.append(
            f"<b>Track #{live.number} {'stopped' if live.stopped else 'done'}</b> ({html.escape(live.policy)} "
            f"policy): {sm['readings']} readings in {sm['duration_s']:.1f} s of module time"
            + ("" if sm["interval_s_mean"] is None else f", one every {sm['interval_s_mean'] * 1000:.0f} ms")
        )
    if recs:
        r = recs[-1]
        c = r["credible90"]
        if r["estimate_deg"] is None:
            lines.append(f"estimate: none ({html.escape(r['status'])}, P(no beacon) {r['p_none']:.2f})")
        else:
            lines.append(
                f"estimate {_deg(r['estimate_deg'])} ({html.escape(r['status'])}), 90 % region "
                f"{c['area_deg2']:.0f} deg² in {c['parts']} part(s)"
            )
        if r.get("range_cm") is not None:
            lo, hi = r["range_interval_cm"]
            lines.append(f"range {r['range_cm']:.1f} cm (90 %: {lo:.1f}–{hi:.1f} cm)")
        v = r["velocity_deg_s"]
        lines.append(
            "velocity: not estimated yet (needs a run of localized readings)"
            if v is None
            else f"velocity ({v[0]:+.1f}, {v[1]:+.1f}) °/s, speed {math.hypot(v[0], v[1]):.1f} °/s"
        )
        k = locked_from(recs)
        lines.append(
            f"lock: <b>locked</b> since reading {k + 1} (90 % region within {LOCK_CELLS} cells)"
            if k is not None
            else f"lock: <b>not locked</b> (the 90 % region spans more than {LOCK_CELLS} cells)"
        )
        lost = sum(1 for x in recs if x["lost"])
        if r["lost"]:
            lines.append("<b>LOST</b> at this reading: reacquiring from a flat prior")
        if lost:
            lines.append(f"track lost {lost} time(s)")
    if live.summary is not None:
        lines.append(f"score: {NO_TRUTH_NOTE}")
    if live.note:
        lines.append(f"<span style='color:#b60'>⚠ {html.escape(live.note)}</span>")
    return '<div id="seres-track-status" style="font-size:0.85em">' + "<br>".join(lines) + "</div>"


def track_segments(records: list[dict], view: geo.View, lift: float = 0.04) -> np.ndarray:
    """(N, 2, 3) scene segments of the estimated track: consecutive estimates joined, broken where a reading
    has no estimate or the track was declared lost (a reacquired track starts afresh)."""
    pts, keep = [], []
    for r in records:
        e = r["estimate_deg"]
        pts.append(e if e is not None else (0.0, 0.0))
        keep.append(e is not None)
    if len(pts) < 2:
        return np.zeros((0, 2, 3))
    a = np.asarray(pts, float)
    seg = geo.polyline_segments(geo.project(a[:, 0], a[:, 1], view, lift))
    k = np.asarray(keep, bool)
    lost = np.array([r["lost"] for r in records[1:]], bool)
    return seg[k[:-1] & k[1:] & ~lost]


class TrackPanel:
    """The Track tab of a ``Dashboard`` (built inside the tab group by the dashboard)."""

    def __init__(self, dash: Any):
        import viser

        self.dash = dash
        self.server: viser.ViserServer = dash.server
        self.runner = TrackRunner(dash.session, on_record=self._on_record, on_done=self._on_done)
        self._last_draw = 0.0
        gui = self.server.gui
        gui.add_markdown(
            "Follow a moving beacon, one reading at a time (the loop of `seres-hil track`). Needs a connected "
            "module and a model. Duration counts module time. Workspace: "
            "<span style='color:#28c85a'>—</span> estimated track, white outline: current 90 % region, "
            "<span style='color:#28c85a'>◆</span> current estimate. Stop tracking ends the run with its "
            "summary."
        )
        self.policy = gui.add_dropdown(
            "Policy",
            POLICIES,
            initial_value="info",
            hint="info: expected information gain over the predicted belief; random: the paper's weighted "
            "random sampling",
        )
        self.duration = gui.add_number("Duration (module s)", 30.0, min=1.0, max=MAX_DURATION_S, step=1.0)
        self.samples = gui.add_number("Samples per reading", 8, min=1, max=28, step=1)
        self.speed = gui.add_number(
            "Expected speed (°/s)", 10.0, min=0.0, max=100.0, step=1.0, hint="the motion model's beacon speed"
        )
        run = gui.add_button("Track", icon=viser.Icon.RADAR, color="green")
        stop = gui.add_button("Stop tracking", icon=viser.Icon.PLAYER_STOP, color="red")
        self.show_track = gui.add_checkbox("Estimated track and estimate", True)
        self.show_region = gui.add_checkbox("Current 90 % region outline", True)
        self.status_html = gui.add_html(track_text(None))

        @run.on_click
        def _(e: viser.GuiEvent) -> None:
            self.dash._tell(e, self.start(client=e.client_id))

        @stop.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.runner.stop()

        for cb in (self.show_track, self.show_region):
            cb.on_update(lambda _e: self.redraw())
        dash.redraw_hooks.append(self.redraw)  # a projection switch redraws the track

    def start(self, client: Any = None) -> str | None:
        """Start Track with the tab's settings."""
        return self.runner.start(
            str(self.policy.value),
            float(self.duration.value),
            int(self.samples.value),
            float(self.speed.value),
            client,
        )

    def _on_record(self, live: LiveTrack, _rec: dict) -> None:
        now = time.monotonic()
        if now - self._last_draw < DRAW_PERIOD_S:
            return  # readings arrive faster than a browser wants frames: the next one (or the end) draws
        self._last_draw = now
        self.status_html.content = track_text(live)
        self.redraw()

    def _on_done(self, live: LiveTrack) -> None:
        self.status_html.content = track_text(live)
        self.redraw()

    def redraw(self) -> None:
        """(Re)draw the Track layers in the dashboard's current projection."""
        with self.dash._lock:
            self._redraw_unlocked()

    def _redraw_unlocked(self) -> None:
        from .locate_panel import outline_segments

        sc, v = self.server.scene, self.dash.view
        live = self.runner.live
        recs = list(live.records) if live is not None else []
        if not recs:
            for n in ("path", "region", "estimate", "estimate_label"):
                sc.remove_by_name(f"/track/{n}")
            return
        with self.server.atomic():
            segs = track_segments(recs, v)
            if len(segs):
                sc.add_line_segments(
                    "/track/path",
                    segs,
                    TRACK_COLOR,
                    thickness=2.4,
                    thickness_units="screen",
                    visible=self.show_track.value,
                )
            else:
                sc.remove_by_name("/track/path")
            r = recs[-1]
            poly = np.asarray(r["credible90"]["polygon"], float)
            region = outline_segments(poly, v, 0.035) if r["estimate_deg"] is not None else np.zeros((0, 2, 3))
            if len(region):
                sc.add_line_segments(
                    "/track/region",
                    region,
                    REGION_COLOR,
                    thickness=2.0,
                    thickness_units="screen",
                    visible=self.show_region.value,
                )
            else:
                sc.remove_by_name("/track/region")
            e = r["estimate_deg"]
            if e is None:
                sc.remove_by_name("/track/estimate")
                sc.remove_by_name("/track/estimate_label")
                return
            p = geo.project(e[0], e[1], v, 0.045)
            sc.add_point_cloud(
                "/track/estimate",
                p[None, :].astype(np.float32),
                np.array([TRACK_COLOR], np.uint8),
                point_size=0.04,
                point_shape="diamond",
                point_shading="flat",
                visible=self.show_track.value,
            )
            vel = r["velocity_deg_s"]
            speed = "" if vel is None else f", {math.hypot(vel[0], vel[1]):.1f} °/s"
            sc.add_label(
                "/track/estimate_label",
                f"track: {r['status']}{speed}",
                position=tuple(p),
                anchor="bottom-right",
                visible=self.show_track.value,
            )
