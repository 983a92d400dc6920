"""The dashboard's Locate tab: the sequential active localizer run live on the connected module.

`Locator` (no viser) runs the loop of ``seres-hil locate`` as a ``Session`` job, on the module the session
has connected and with the session's model: start from a uniform belief, choose the candidate pose of most
expected information gain, move, read K samples, update, until the 90 % credible region is one part of at
most D² or ``max_readings`` (``seres_hil.localize.adaptive.run_adaptive`` with ``detail=True``, so each step
also carries every candidate's gain and the posterior map). Each step gets a sentence saying why its pose was
chosen (`explain_step`); the finished run joins the session's trial history (method ``adaptive``), is
logged to the data directory's ``trials.jsonl`` like ``seres-hil locate --log``, and gets a verdict against
the truth entered in the Trial tab. The demo uses `Locator` headless.

`LocatePanel` draws it: the chosen poses, the expected-gain map over the candidate poses (a layer that can be
switched off; also a small image in the tab), the belief (the heat map's ``adaptive (Locate)`` choice, summed
onto the paper's 24 x 24 grid), the 90 % credible region's outline and the estimate.
"""

from __future__ import annotations

import html
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import geometry as geo
from .range_view import RangeView, model_range_info

if TYPE_CHECKING:
    import viser

    from .session import Session

__all__ = [
    "ADAPTIVE_MAP",
    "LiveLocate",
    "Locator",
    "LocatePanel",
    "explain_step",
    "paper_map",
    "light_threshold",
    "outline_segments",
]

ADAPTIVE_MAP = "adaptive (Locate)"  # the heat-map choice that shows the Locate belief
PRIOR_NOTE = "nothing measured yet"
STEP_KEYS_OMITTED = ("gains_nats", "cells")  # arrays of a live step, not kept in records
NO_RASTER_NOTE = (
    "the model was fitted without a raster sweep, so it knows nothing of the response off the two "
    "axes (side lobes): Locate can then be confidently wrong. Sweep yaw + pitch + raster first."
)


@dataclass
class LiveLocate:
    """One Locate run: settings, the steps so far (with their explanations) and the result when done."""

    number: int
    samples: int
    max_readings: int
    stop_deg: float
    truth: tuple[float, float] | None
    candidates: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    steps: list[dict] = field(default_factory=list)  # JSON-ready step records, each with "why"
    gains: np.ndarray | None = None  # (C,) gains of the latest choice, nats
    cells: np.ndarray | None = None  # (n_yaw, n_pitch) fine posterior after the latest reading
    grid: Any = None  # the fine belief grid
    result: dict | None = None  # locate's result dict (+ error_deg, error_cells, verdict with a truth)
    note: str = ""  # a caveat about the model, shown with the result
    ranged: bool | None = None  # the model is a set: the policy estimates range too (range_view.py)
    model_distance_cm: float | None = None  # a single model's calibration distance, if recorded
    started: float = field(default_factory=time.time)

    @property
    def done(self) -> bool:
        return self.result is not None


def light_threshold(model: Any, samples: int) -> float:
    """Counts above which a reading of ``samples`` samples saw light: far field + 3 standard deviations."""
    from ..localize.reading import far_field_counts, reading_variance

    mn = far_field_counts(model)
    return float(mn + 3.0 * np.sqrt(reading_variance(model, mn, samples)))


def explain_step(
    rec: dict,
    prev: dict | None,
    candidates: int,
    lit_before: list[bool],
    stop_deg: float,
    prior_area_deg2: float,
    p_none_prior: float,
) -> str:
    """Why the pose of step ``rec`` was chosen, in one or two sentences.

    Args:
        rec: the step record (``cmd`` deg, ``expected_gain_nats``, optional ``gains_nats`` (C,)).
        prev: the posterior summary before this reading (None for the first).
        candidates: number of candidate poses.
        lit_before: for each earlier reading, whether it saw light (`light_threshold`).
        stop_deg: the stop rule's D (deg): the run stops at one part of at most D² deg².
        prior_area_deg2: area of the uniform prior's 90 % region (deg²); p_none_prior: P(no beacon) prior.
    """
    y, p = rec["cmd"]
    g = float(rec["expected_gain_nats"])
    gains = rec.get("gains_nats")
    rank = ""
    if gains is not None:
        gains = np.asarray(gains, float)
        above = int((gains > g + 1e-12).sum())
        rank = (
            f", the most of {candidates} candidates" if above == 0 else f", rank {above + 1} of {candidates} candidates"
        ) + f" (median {float(np.median(gains)):.2f})"
    head = f"pose ({y:+.0f}°, {p:+.0f}°): expected gain {g:.2f} nats{rank}"
    if prev is None:
        return (
            f"{head}; {PRIOR_NOTE}: the belief is uniform over {prior_area_deg2:.0f} deg² with P(no beacon) "
            f"{p_none_prior:.2f}, and this reading splits it the most."
        )
    c = prev["credible90"]
    area, parts, modes, pn = c["area_deg2"], c["parts"], prev.get("modes", 1), prev["p_none"]
    if not any(lit_before):
        return (
            f"{head}; no light seen in {len(lit_before)} reading(s) (P(no beacon) {pn:.2f}): the beacon is "
            f"away from the poses read so far, and the belief, still spread over {area:.0f} deg², is there."
        )
    last = "at the last pose" if lit_before[-1] else "so far"
    if modes >= 2 or parts >= 2:
        return (
            f"{head}; the light seen {last} leaves {max(modes, parts)} separate regions ({area:.0f} deg² in "
            f"all) that this pose tells apart."
        )
    if prev["status"] == "ambiguous":
        return f"{head}; the light seen {last} leaves a ring or arc of {area:.0f} deg²: this pose cuts across it."
    return (
        f"{head}; the belief is one region of {area:.0f} deg²; this pose narrows it toward the stop at "
        f"{stop_deg**2:.1f} deg²."
    )


def paper_map(cells: np.ndarray, fine: Any, paper: Any) -> np.ndarray:
    """The fine posterior (n_yaw, n_pitch) summed onto the paper grid's cells (24, 24)."""
    from ..localize.sequential import paper_cells

    pc = paper_cells(fine, paper)
    out = np.zeros(paper.shape)
    np.add.at(out, (pc[..., 0].ravel(), pc[..., 1].ravel()), np.asarray(cells, float).ravel())
    return out


class Locator:
    """Runs Locate as a job of ``session`` (one at a time, like every job). See the module docstring.

    ``on_step(live, rec)`` and ``on_done(live)`` are called on the session's worker thread.
    """

    def __init__(
        self,
        session: Session,
        on_step: Callable[[LiveLocate, dict], None] | None = None,
        on_done: Callable[[LiveLocate], None] | None = None,
    ):
        self.session = session
        self.on_step = on_step
        self.on_done = on_done
        self.live: LiveLocate | None = None
        self._count = 0

    def start(
        self, samples: int = 8, max_readings: int = 12, stop_deg: float = 4.2, truth_text: str = "", client: Any = None
    ) -> str | None:
        """Start a Locate run. Returns None, or why it was refused (one line)."""
        from .session import parse_truth

        s = self.session
        truth, err = parse_truth(truth_text)
        if err:
            return err
        if s.module is None:
            return "Not connected: connect to a module first."
        if s.model is None:
            return "No sensor model: calibrate (or load a model) before Locate."
        if not 1 <= int(samples) <= 28:
            return f"Samples per reading {samples} refused: choose 1..28."
        if not 1 <= int(max_readings) <= 100:
            return f"Max readings {max_readings} refused: choose 1..100."
        if not (float(stop_deg) > 0 and np.isfinite(float(stop_deg))):
            return f"Stop at {stop_deg}° refused: a positive number of degrees."
        self._count += 1
        live = LiveLocate(self._count, int(samples), int(max_readings), float(stop_deg), truth)
        return s.submit("locate", lambda: self._job(live), client)

    def _job(self, live: LiveLocate) -> str:
        from ..localize.adaptive import run_adaptive
        from ..localize.sequential import P_NONE_PRIOR, Belief
        from ..locate import adaptive_policy, module_reader, score_against_truth

        s = self.session
        mod, model = s.module, s.model
        if mod is None or model is None:
            raise ValueError("not connected or no model")
        self.live = live
        live.ranged, live.model_distance_cm = model_range_info(model)
        if getattr(model, "raster", None) is None:
            live.note = NO_RASTER_NOTE
        s.operator_prompt(
            "Place the beacon for this Locate run, measure its direction (yaw, pitch) and enter it "
            "as the truth in the Trial tab; then press Continue.",
            {"beacon": "trial"},
        )
        ident = mod.identity
        policy = adaptive_policy(
            model,
            live.samples,
            ident.yaw_limits if ident else (-50.0, 50.0),
            ident.pitch_limits if ident else (-50.0, 50.0),
        )
        live.candidates, live.grid = policy.candidates, policy.grid
        prior = Belief(policy.grid)
        prior_area = float((np.isfinite(prior.log_cells)).sum() * policy.grid.cell_deg**2)
        lit_at = light_threshold(model, live.samples)
        lit: list[bool] = []
        taken: list[list[int]] = []

        def before() -> None:
            s.check_abort()
            s._set_progress(len(taken), live.max_readings, None)

        read = module_reader(mod, live.samples, taken, before=before, on_pose=s._set_pose)

        def step(_t: int, rec: dict) -> None:
            prev = live.steps[-1]["posterior"] if live.steps else None
            why = explain_step(rec, prev, len(policy.candidates), lit, live.stop_deg, prior_area, P_NONE_PRIOR)
            lit.append(rec["counts"] > lit_at)
            clean = {
                "record": "step",
                **{k: v for k, v in rec.items() if k not in STEP_KEYS_OMITTED},
                "samples": taken[-1],
                "why": why,
                "saw_light": lit[-1],
            }
            live.steps.append(clean)
            live.gains, live.cells = np.asarray(rec["gains_nats"]), np.asarray(rec["cells"])
            if self.on_step is not None:
                self.on_step(live, clean)

        run = run_adaptive(
            policy, read, 1, max_readings=live.max_readings, stop_deg=live.stop_deg, on_step=step, detail=True
        )
        res = dict(run.results[0])
        res.update(score_against_truth(res, live.truth))
        res["truth_deg"] = list(live.truth) if live.truth else None
        live.result = res
        self._record(live)
        if self.on_done is not None:
            self.on_done(live)
        return f"locate {res['status']}" + (f", {res['verdict']}" if res.get("verdict") else "")

    def _record(self, live: LiveLocate) -> None:
        """Join the session's trial history (method ``adaptive``) and log to its data directory."""
        s, res = self.session, live.result
        assert res is not None
        keys = (
            "status",
            "estimate_deg",
            "peak_cell",
            "p_peak",
            "p_none",
            "credible90",
            "readings_used",
            "error_deg",
            "error_cells",
            "verdict",
            *(("range_cm", "range_interval_cm") if live.ranged else ()),
        )
        rec = {
            "record": "trial",
            "name": f"locate #{live.number}",
            "host_time": round(time.time(), 3),
            "port": s.port,
            "module_id": (s.identity or {}).get("module_id"),
            "plan": "adaptive",
            "samples": live.samples,
            "truth_deg": res["truth_deg"],
            "truth_cell": [int(v) for v in s.grid.deg_to_cell(*live.truth)] if live.truth else None,
            "readings": [
                {"cmd": st["cmd"], "pose": st["pose"], "samples": st["samples"], "mean": st["counts"]}
                for st in live.steps
            ],
            "methods": {"adaptive": {k: res.get(k) for k in keys}},
        }
        s.add_trial(rec, [*({**st, "name": rec["name"]} for st in live.steps), rec], "the Locate run")


def result_text(live: LiveLocate | None) -> str:
    """The run's status and verdict as HTML (``#seres-locate-result``)."""
    if live is None:
        body = "No Locate run yet."
    elif live.result is None:
        n = len(live.steps)
        last = live.steps[-1]["posterior"] if n else None
        now = (
            ""
            if last is None
            else (
                f": {html.escape(last['status'])}, 90 % region "
                f"{last['credible90']['area_deg2']:.0f} deg², P(no beacon) {last['p_none']:.2f}"
            )
        )
        body = f"<b>Locate #{live.number} running</b> — reading {n}/{live.max_readings}{now}"
    else:
        r = live.result
        c = r["credible90"]
        if r["status"] == "not-found":
            body = (
                f"<b>not-found</b>: no beacon in view (P = {r['p_none']:.3f}) after {r['readings_used']} "
                "readings; no cell is named"
            )
        else:
            e = r["estimate_deg"]
            body = (
                f"<b>{html.escape(r['status'])}</b>: beacon at ({e[0]:+.1f}°, {e[1]:+.1f}°), peak cell "
                f"{tuple(r['peak_cell'])} (P = {r['p_peak']:.2f}), 90 % region {c['area_deg2']:.1f} deg² in "
                f"{c['parts']} part(s), {r['readings_used']} readings"
            )
        if r.get("verdict"):
            t = r["truth_deg"]
            err = "" if r.get("error_deg") is None else f": {r['error_deg']:.1f}°, {r['error_cells']} cell(s) off"
            body += f"<br>Verdict against the truth ({t[0]:g}°, {t[1]:g}°){err} → <b>{r['verdict']}</b>"
        else:
            body += "<br>Verdict: none (no truth entered in the Trial tab)"
    if live is not None and live.note:
        body += f"<br><span style='color:#b60'>⚠ {html.escape(live.note)}</span>"
    return f'<div id="seres-locate-result" style="font-size:0.85em">{body}</div>'


def steps_html(live: LiveLocate | None) -> str:
    """Every step with its reading and why its pose was chosen (``#seres-locate-steps``), newest last."""
    rows = []
    for st in live.steps if live else []:
        post = st["posterior"]
        rows.append(
            f'<li class="seres-locate-step">{st["counts"]:.1f} counts '
            f"{'(light)' if st['saw_light'] else '(dark)'} → {html.escape(post['status'])}, "
            f"{post['credible90']['area_deg2']:.0f} deg²<br><i>{html.escape(st['why'])}</i></li>"
        )
    body = "".join(rows) if rows else "<i>no steps yet</i>"
    return f'<ol id="seres-locate-steps" style="font-size:0.72em;padding-left:1.4em">{body}</ol>'


GAIN_PX = 8  # pixels per candidate in the panel's gain image
POSE_COLOR = (0, 200, 230)
ESTIMATE_COLOR = (230, 0, 200)
REGION_COLOR = (255, 255, 255)


def gain_colors(gains: np.ndarray) -> np.ndarray:
    """(C, 3) uint8: dark blue-grey (no gain) through red to pale yellow (the most), scaled to the maximum."""
    g = np.asarray(gains, float)
    top = float(g.max()) if g.size and g.max() > 0 else 1.0
    t = np.clip(g / top, 0.0, 1.0)[:, None]
    stops = np.array([[40, 44, 70], [200, 40, 30], [255, 160, 0], [255, 255, 190]], float)
    x = t * (len(stops) - 1)
    i = np.minimum(x.astype(int), len(stops) - 2)
    f = x - i
    return np.round(stops[i[:, 0]] * (1 - f) + stops[i[:, 0] + 1] * f).astype(np.uint8)


def gain_image(candidates: np.ndarray, gains: np.ndarray, chosen: tuple[float, float] | None) -> np.ndarray:
    """The candidates' gains as an image (yaw right, pitch up), the chosen pose framed in white."""
    ys, ps = np.unique(candidates[:, 0]), np.unique(candidates[:, 1])
    img = np.zeros((len(ps), len(ys), 3), np.uint8)
    iy, ip = np.searchsorted(ys, candidates[:, 0]), np.searchsorted(ps, candidates[:, 1])
    img[len(ps) - 1 - ip, iy] = gain_colors(gains)
    big = np.repeat(np.repeat(img, GAIN_PX, axis=0), GAIN_PX, axis=1)
    if chosen is not None:
        r = len(ps) - 1 - int(np.argmin(np.abs(ps - chosen[1])))
        c = int(np.argmin(np.abs(ys - chosen[0])))
        y0, x0 = r * GAIN_PX, c * GAIN_PX
        big[y0 : y0 + GAIN_PX, [x0, x0 + GAIN_PX - 1]] = 255
        big[[y0, y0 + GAIN_PX - 1], x0 : x0 + GAIN_PX] = 255
    return big


class LocatePanel:
    """The Locate tab of a ``Dashboard`` (built inside the tab group by the dashboard)."""

    def __init__(self, dash: Any):
        import viser

        self.dash = dash
        self.server: viser.ViserServer = dash.server
        self.locator = Locator(dash.session, on_step=self._on_step, on_done=self._on_done)
        gui = self.server.gui
        gui.add_markdown(
            "Find the beacon with readings chosen one at a time: each pose is the candidate whose "
            "next reading is expected to tell the most about the beacon's cell. Needs a connected "
            "module and a model; the verdict uses the Trial tab's truth. Workspace: "
            "<span style='color:#00c8e6'>●</span> Locate poses, circles dark → red → yellow: expected "
            "gain of each candidate pose, white outline: 90 % credible region, "
            "<span style='color:#e600c8'>◆</span> estimate; heat map: *adaptive (Locate)*."
        )
        self.samples = gui.add_number("Samples per reading", 8, min=1, max=28, step=1)
        self.max_readings = gui.add_number("Max readings", 12, min=1, max=100, step=1)
        self.stop_deg = gui.add_number(
            "Stop at region ≤ D² (D °)",
            4.2,
            min=0.5,
            max=50.0,
            step=0.1,
            hint="stop when the 90 % credible region is one part of at most D² deg²",
        )
        run = gui.add_button("Locate", icon=viser.Icon.FOCUS_CENTERED, color="green")
        abort = gui.add_button("Abort Locate", icon=viser.Icon.PLAYER_STOP, color="red")
        self.show_gain = gui.add_checkbox(
            "Expected-gain map (candidate poses)",
            True,
            hint="the gain of every candidate pose when the latest pose was chosen",
        )
        self.show_region = gui.add_checkbox("90 % credible region outline", True)
        self.show_poses = gui.add_checkbox("Locate poses and estimate", True)
        self.result_html = gui.add_html(result_text(None))
        self.range_view = RangeView(self.server)  # the range readout and posterior (a model set)
        self.gain_img = gui.add_image(
            np.full((21 * GAIN_PX, 21 * GAIN_PX, 3), 40, np.uint8),
            label="expected gain per candidate pose (white: chosen)",
            format="png",
        )
        self.steps_html = gui.add_html(steps_html(None))

        @run.on_click
        def _(e: viser.GuiEvent) -> None:
            self.dash._tell(e, self.start(client=e.client_id))

        @abort.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.dash.session.abort()

        for cb in (self.show_gain, self.show_region, self.show_poses):
            cb.on_update(lambda _e: self.redraw())

    def start(self, client: Any = None) -> str | None:
        """Start Locate with the tab's settings; shows the Locate belief in the heat map."""
        refused = self.locator.start(
            int(self.samples.value),
            int(self.max_readings.value),
            float(self.stop_deg.value),
            self.dash.truth_text.value,
            client,
        )
        if refused is None:
            heat = getattr(self.dash, "heat_dd", None)
            if heat is not None:
                heat.value = ADAPTIVE_MAP
            self.dash.map_method = ADAPTIVE_MAP
        return refused

    # -- drawing ----------------------------------------------------------------------------------------
    def _on_step(self, live: LiveLocate, rec: dict) -> None:
        self.result_html.content = result_text(live)
        self.steps_html.content = steps_html(live)
        self.range_view.update(rec["posterior"], live.ranged, live.model_distance_cm)
        if live.gains is not None:
            self.gain_img.image = gain_image(live.candidates, live.gains, tuple(rec["cmd"]))
        self.redraw()
        if self.dash.map_method == ADAPTIVE_MAP:
            self.show_belief()

    def _on_done(self, live: LiveLocate) -> None:
        self.result_html.content = result_text(live)
        self.range_view.update(live.result, live.ranged, live.model_distance_cm)
        self.redraw()

    def show_belief(self) -> None:
        """Push the Locate belief (summed onto the paper grid) to the heat map, or an empty map."""
        live = self.locator.live
        d = self.dash
        if live is None or live.cells is None:
            d.show_colors(np.tile(np.array((70, 72, 84), np.uint8), (d.grid.n_cells, 1)), "no Locate run yet")
            return
        pm = paper_map(live.cells, live.grid, d.grid)
        colors = geo.colormap(geo.belief_display(pm, True, d.map_scale)).reshape(-1, 3)
        d.show_colors(colors, f"adaptive belief after reading {len(live.steps)}")

    def redraw(self) -> None:
        """(Re)draw the Locate layers in the dashboard's current projection."""
        with self.dash._lock:
            self._redraw_unlocked()

    def _redraw_unlocked(self) -> None:
        sc, v = self.server.scene, self.dash.view
        live = self.locator.live
        if live is None or not live.steps:
            for n in ("gain", "region", "poses", "estimate", "estimate_label"):
                sc.remove_by_name(f"/locate/{n}")
            return
        with self.server.atomic():
            if live.gains is not None and len(live.candidates):
                pts = geo.project(live.candidates[:, 0], live.candidates[:, 1], v, 0.02).astype(np.float32)
                sc.add_point_cloud(
                    "/locate/gain",
                    pts,
                    gain_colors(live.gains),
                    point_size=0.018,
                    point_shape="circle",
                    point_shading="flat",
                    visible=self.show_gain.value,
                )
            poly = np.asarray(live.steps[-1]["posterior"]["credible90"]["polygon"], float)
            segs = outline_segments(poly, v, 0.035)
            if len(segs):
                sc.add_line_segments(
                    "/locate/region",
                    segs,
                    REGION_COLOR,
                    thickness=2.4,
                    thickness_units="screen",
                    visible=self.show_region.value,
                )
            else:
                sc.remove_by_name("/locate/region")
            poses = np.array([st["pose"] for st in live.steps], float)
            pp = geo.project(poses[:, 0], poses[:, 1], v, 0.04).astype(np.float32)
            sc.add_point_cloud(
                "/locate/poses",
                pp,
                np.tile(np.array(POSE_COLOR, np.uint8), (len(pp), 1)),
                point_size=0.03,
                point_shape="circle",
                point_shading="flat",
                visible=self.show_poses.value,
            )
            res = live.result
            if res is not None and res.get("estimate_deg"):
                e = res["estimate_deg"]
                p = geo.project(e[0], e[1], v, 0.045)
                sc.add_point_cloud(
                    "/locate/estimate",
                    p[None, :].astype(np.float32),
                    np.array([ESTIMATE_COLOR], np.uint8),
                    point_size=0.045,
                    point_shape="diamond",
                    point_shading="flat",
                    visible=self.show_poses.value,
                )
                sc.add_label(
                    "/locate/estimate_label",
                    f"adaptive: {res['status']}",
                    position=tuple(p),
                    anchor="top-right",
                    visible=self.show_poses.value,
                )
            else:
                sc.remove_by_name("/locate/estimate")
                sc.remove_by_name("/locate/estimate_label")


def outline_segments(poly: np.ndarray, view: Any, lift: float, step_deg: float = 1.0) -> np.ndarray:
    """Closed outline of a [yaw, pitch] polygon (degrees) as (N, 2, 3) segments, edges cut into ≤ 1° pieces."""
    if len(poly) < 2:
        return np.zeros((0, 2, 3))
    ring = np.vstack([poly, poly[:1]])
    pts = [ring[:1]]
    for a, b in zip(ring[:-1], ring[1:], strict=True):
        n = max(1, int(np.ceil(np.abs(b - a).max() / step_deg)))
        pts.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    d = np.vstack(pts)
    return geo.polyline_segments(geo.project(d[:, 0], d[:, 1], view, lift))
