"""The dashboard's mock panel: the one place in the UI that touches a mock module's truth.

It exists only when this process created the mock itself (``seres-hil demo``, or ``seres-hil ui`` given a
``mock://`` URL, which it turns into an in-process module registered as ``mock://?instance=NAME``). The host
side — ``Session`` and the link — still only talks to the module over the protocol; this panel moves the
beacon (``MockModule.set_source``) and draws ``MockModule.truth()`` labelled as *the mock's truth*.

While the Track tab runs (session events ``track``), the panel reads the truth after each reading and draws the
beacon's true path (a moving beacon: ``mock://?path=...``) beside the estimated track, labelled "the mock's
truth (simulation only)".
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any
from urllib.parse import parse_qs, urlparse

import numpy as np
import viser

from . import geometry as geo

NOISE_CHOICES = {"preset": 1.0, "none": 0.0, "half": 0.5, "double": 2.0}
TRUE_PATH_LABEL = "the mock's truth (simulation only)"
TRUE_PATH_COLOR = (255, 215, 0)  # the truth marker's gold
MAX_TRUE_PATH = 5000  # points kept of the true path
DRAW_PERIOD_S = 0.1


def _registry():
    from mock_device import get_instance, register_instance, unregister_instance

    return register_instance, unregister_instance, get_instance


def build_mock(
    preset: str = "bench",
    source: tuple[float, float] = (0.0, 0.0),
    seed: int | None = 1,
    time_scale: float = 0.0,
    noise: str = "preset",
    **kw: Any,
) -> Any:
    """A started ``MockModule`` with the noise of its preset scaled by ``NOISE_CHOICES[noise]``."""
    from mock_device.device import MockModule
    from mock_device.physics import from_preset

    physics = from_preset(preset, source, kw.pop("distance_cm", 30.0), kw.pop("response_table", None))
    f = NOISE_CHOICES[noise]
    if f != 1.0:
        physics = dataclasses.replace(
            physics, noise_floor_counts=physics.noise_floor_counts * f, noise_shot=physics.noise_shot * f
        )
    return MockModule(preset, seed=seed, time_scale=time_scale, physics=physics, **kw).start()


def mock_from_url(url: str, name: str) -> tuple[Any, str] | None:
    """For a ``mock://?preset=...`` URL (not ``instance=``): build that module in process, register it as
    ``name`` and return (module, ``mock://?instance=name``). None for any other port."""
    if not url.startswith("mock://"):
        return None
    q = {k: v[-1] for k, v in parse_qs(urlparse(url).query).items()}
    if "instance" in q:
        return None
    from mock_device.options import options_from_query

    opts = options_from_query(q)
    dev = opts.build().start()
    register_instance, _, _ = _registry()
    return dev, register_instance(name, dev)


class MockPanel:
    """GUI tab that controls an in-process mock and shows its truth (clearly labelled)."""

    def __init__(
        self,
        server: viser.ViserServer,
        dashboard: Any,
        device: Any,
        instance: str,
        preset: str = "bench",
        seed: int | None = 1,
        time_scale: float = 0.0,
        tab_group: Any = None,
    ):
        self.server = server
        self.dash = dashboard
        self.device = device
        self.instance = instance
        self.seed = seed
        self.time_scale = time_scale
        self._lock = threading.Lock()
        self.true_path: list[tuple[float, float]] = []  # the beacon's truth at each Track reading, degrees
        self._last_draw = 0.0
        gui = server.gui
        tabs = tab_group if tab_group is not None else dashboard.tabs
        t = device.truth()
        with tabs.add_tab("Mock", viser.Icon.FLASK):
            gui.add_markdown(
                "**The mock's truth** — simulation only. The host code (link, trials, localizers) "
                "never sees it; only this panel reads it from the mock's Python API."
            )
            self.show = gui.add_checkbox("Show the mock's truth in the workspace", True)
            self.yaw = gui.add_slider(
                "Beacon yaw (°)", min=-50.0, max=50.0, step=0.5, initial_value=float(t["source_yaw_deg"])
            )
            self.pitch = gui.add_slider(
                "Beacon pitch (°)", min=-50.0, max=50.0, step=0.5, initial_value=float(t["source_pitch_deg"])
            )
            self.preset = gui.add_dropdown("Preset", ("bench", "ideal"), initial_value=preset)
            self.noise = gui.add_dropdown(
                "Noise",
                tuple(NOISE_CHOICES),
                initial_value="preset",
                hint="the preset's ADC noise scaled: none, half, as is, double",
            )
            rebuild = gui.add_button("Rebuild mock with this preset and noise (reconnects)")
            copy = gui.add_button(
                "Use the mock's truth as the trial truth",
                hint="copies the beacon sliders into the Trial panel's truth field",
            )
            self.truth_md = gui.add_markdown("")

        @self.show.on_update
        def _(_e: viser.GuiEvent) -> None:
            self.update_truth()
            self.draw_true_path()

        def move(_e: viser.GuiEvent) -> None:
            self.trial_source = (float(self.yaw.value), float(self.pitch.value))
            if not self.dash.session.busy:  # mid-job the beacon stays put (a calibration wants it at 0°, 0°;
                self.device.set_source(*self.trial_source)  # a trial's readings must share one beacon): the
            # next trial's prompt places it where the sliders say
            self.update_truth()

        self.yaw.on_update(move)
        self.pitch.on_update(move)

        @copy.on_click
        def _(_e: viser.GuiEvent) -> None:
            y, p = self.trial_source  # where the beacon is during a trial
            self.dash.truth_text.value = f"{y:g}, {p:g}"

        @rebuild.on_click
        def _(e: viser.GuiEvent) -> None:
            threading.Thread(target=self.rebuild, args=(e,), daemon=True).start()

        self.trial_source = self.truth_deg()  # where the sliders put the beacon for trials
        dashboard.session.auto_operator = self.operate
        dashboard.session.on(self._on_session)
        dashboard.redraw_hooks.append(self.draw_true_path)
        self.update_truth()

    def _on_session(self, event: str, data: dict) -> None:
        """Track events: read the truth at each reading (this panel only) and draw the true path."""
        if event != "track":
            return
        phase = data.get("phase")
        if phase == "start":
            self.true_path = []
        elif phase == "reading":
            self.true_path.append(self.truth_deg())
            del self.true_path[:-MAX_TRUE_PATH]
        now = time.monotonic()
        if phase != "reading" or now - self._last_draw >= DRAW_PERIOD_S:
            self._last_draw = now
            self.update_truth()
            self.draw_true_path()

    def draw_true_path(self) -> None:
        """The true path of the last Track run, with its label, in the dashboard's projection."""
        sc = self.server.scene
        with self.dash._lock:
            pts = np.asarray(self.true_path, float).reshape(-1, 2)
            if len(pts) < 2 or not self.show.value:
                sc.remove_by_name("/mock/true_path")
                sc.remove_by_name("/mock/true_path_label")
                return
            xyz = geo.project(pts[:, 0], pts[:, 1], self.dash.view, 0.042)
            sc.add_line_segments(
                "/mock/true_path", geo.polyline_segments(xyz), TRUE_PATH_COLOR, thickness=2.0, thickness_units="screen"
            )
            sc.add_label("/mock/true_path_label", TRUE_PATH_LABEL, position=tuple(xyz[-1]), anchor="bottom-left")

    def operate(self, action: dict) -> None:
        """Do what a prompt asks the operator (the mock's stand-in for a person): place the beacon."""
        b = action.get("beacon")
        if b == "trial":
            self.device.set_source(*self.trial_source)
        elif b is not None:
            self.device.set_source(float(b[0]), float(b[1]))
        self.update_truth()

    def truth_deg(self) -> tuple[float, float]:
        t = self.device.truth()
        return float(t["source_yaw_deg"]), float(t["source_pitch_deg"])

    def update_truth(self) -> None:
        y, p = self.truth_deg()
        self.dash.truth_marker = (y, p) if self.show.value else None
        self.dash._draw_truth()
        cell = self.dash.grid.deg_to_cell(y, p)
        self.truth_md.content = (
            f"Mock's truth: beacon at ({y:+.1f}°, {p:+.1f}°) = cell {tuple(int(c) for c in cell)}"
            + (
                f"; true path of the last Track run: {len(self.true_path)} points (simulation only)"
                if self.true_path
                else ""
            )
        )
        self.dash.extra_status = f"Mock's truth (simulation only): ({y:+.1f}°, {p:+.1f}°)"
        self.dash._mark("status")

    def rebuild(self, e: viser.GuiEvent | None = None) -> None:
        session = self.dash.session
        if session.busy:
            self.dash._tell(e, f"Busy: {session.job} is running; abort it first.")
            return
        register_instance, _, _ = _registry()
        y, p = self.trial_source
        with self._lock:
            old = self.device
            self.device = build_mock(self.preset.value, (y, p), self.seed, self.time_scale, self.noise.value)
            url = register_instance(self.instance, self.device)
        self.dash._tell(e, session.connect(url))
        session.wait(10.0)
        old.stop()
        self.update_truth()
