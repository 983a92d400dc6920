"""The dashboard's Calibration tab: sweeps (start, pause, resume, abort, progress), their plots, fit and model file.

`CalibrationTab` is a mixin of `seres_hil.ui.dashboard.Dashboard` (moved out of dashboard.py as it was): its
buttons hand requests to the ``Session``; ``_render_plots`` (measured counts and the model, decimated to
``PLOT_MAX_POINTS``) and ``_render_fit`` run on the refresh.
"""

from __future__ import annotations

import html

import numpy as np
import viser

from . import geometry as geo
from .dashboard_state import DashboardState

__all__ = ["DEFAULT_STEP_DEG", "PLOT_MAX_POINTS", "CalibrationTab"]

PLOT_MAX_POINTS = 240  # per series; sweeps of any length are decimated to this many points
DEFAULT_STEP_DEG = 1.0  # the calibration sweeps' step, as seres-hil sweep's --step


class CalibrationTab(DashboardState):
    """The Calibration tab of a `Dashboard`: see the module docstring."""

    # -- calibration -----------------------------------------------------------------------------------
    def _gui_calibration(self, model_path: str) -> None:
        gui = self.server.gui
        self.sweep_dd = gui.add_dropdown(
            "Sweep", ("yaw + pitch", "yaw", "pitch", "raster", "yaw + pitch + raster"), initial_value="yaw + pitch"
        )
        self.step_num = gui.add_number(
            "Step (°)", DEFAULT_STEP_DEG, min=0.25, max=10.0, step=0.25, hint="as seres-hil sweep's --step (default 1°)"
        )
        self.cal_samples = gui.add_number("Samples per point", 8, min=1, max=24, step=1)
        start = gui.add_button("Start sweep", icon=viser.Icon.PLAYER_PLAY, color="green")
        # three buttons (a button group has one enabled state): each enabled only when it can act
        self.pause_btn = gui.add_button(
            "Pause", icon=viser.Icon.PLAYER_PAUSE, disabled=True, hint="hold a running sweep between points"
        )
        self.resume_btn = gui.add_button("Resume", icon=viser.Icon.PLAYER_PLAY, disabled=True)
        self.abort_btn = gui.add_button(
            "Abort",
            icon=viser.Icon.PLAYER_STOP,
            color="red",
            disabled=True,
            hint="stop the running job and park the servos",
        )
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.progress_md = gui.add_markdown("No sweep yet.")
        x0 = np.array([-50.0, 50.0])
        series = (
            viser.uplot.Series(label="offset (°)"),
            viser.uplot.Series(
                label="measured", stroke="#1f77b4", width=0, points={"show": True, "size": 5, "fill": "#1f77b4"}
            ),
            viser.uplot.Series(label="model", stroke="#d62728", width=2, points={"show": False}),
        )
        scales: dict[str, viser.uplot.Scale] = {
            "x": {"time": False, "auto": False, "range": (-50.0, 50.0)},
            "y": {"auto": True},
        }
        self.plots = {}
        for axis in ("yaw", "pitch"):
            axes = (
                viser.uplot.Axis(label=f"{axis} offset (°)", labelSize=18),
                viser.uplot.Axis(label="brightness (ADC counts)", labelSize=18, size=48),
            )
            self.plots[axis] = gui.add_uplot(
                (x0, np.zeros(2), np.zeros(2)),
                series,
                scales=scales,
                axes=axes,
                legend={"show": True, "live": False},
                title=f"{axis} sweep",
                aspect=1.4,
            )
        self.fit_md = gui.add_markdown("No fit yet.")
        self.model_text = gui.add_text("Model file", initial_value=model_path)
        fit_bg = gui.add_button_group("Model", ("Fit now", "Save model", "Load model"))
        self.model_md = gui.add_markdown("No model.")

        @start.on_click
        def _(e: viser.GuiEvent) -> None:
            axes = [a.strip() for a in self.sweep_dd.value.split("+")]
            self._tell(
                e,
                self.session.calibrate(
                    axes, float(self.step_num.value), int(self.cal_samples.value), client=e.client_id
                ),
            )

        @self.pause_btn.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.session.pause()

        @self.resume_btn.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.session.resume()

        @self.abort_btn.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.session.abort()

        @fit_bg.on_click
        def _(e: viser.GuiEvent) -> None:
            if fit_bg.value == "Fit now":
                self._tell(e, self.session.fit(client=e.client_id))
            elif fit_bg.value == "Save model":
                self._tell(e, self.session.save_model(self.model_text.value), info=True)
            else:
                self._tell(e, self.session.load_model(self.model_text.value), info=True)

    def _render_plots(self) -> None:
        model = self.session.model
        for axis, plot in self.plots.items():
            recs = list(self.session.cal_points.get(axis, ()))
            if not recs:
                continue
            off = np.array([r["yaw_offset" if axis == "yaw" else "pitch_offset"] for r in recs], float)
            other = np.array([r["pitch_offset" if axis == "yaw" else "yaw_offset"] for r in recs], float)
            mean = np.array([float(np.mean(r["samples"])) for r in recs])
            x, y = geo.decimate_xy(off, mean, PLOT_MAX_POINTS)
            if model is not None:
                _, o = geo.decimate_xy(off, other, PLOT_MAX_POINTS)
                fit = model.brightness(x, o) if axis == "yaw" else model.brightness(o, x)
            else:
                fit = np.full_like(x, np.nan)
            if len(x) < 2:
                x, y, fit = np.r_[x, x + 1e-6], np.r_[y, y], np.r_[fit, fit]
            plot.data = (x, y, np.asarray(fit, float))

    def _render_fit(self) -> None:
        cal = self.session.calibration
        model = self.session.model
        if model is None:
            self.model_md.content = "No model."
            return
        self.model_md.content = (
            f"Model: {html.escape(self.session.model_source)}; floor {model.floor_counts:.1f}, "
            f"saturation {model.saturation_counts:.1f} counts; out of range at "
            f"{model.out_of_range_deg[0]:.1f}° yaw, {model.out_of_range_deg[1]:.1f}° pitch"
        )
        if cal is None:
            return
        s = cal.summary_dict()
        lines = ["| axis | model | RMS (counts) | χ²/dof | out of range (°) |", "|---|---|---|---|---|"]
        for a, d in s["axes"].items():
            lines.append(
                f"| {a} | {d['model']} | {d['rms_counts']:.2f} | {d['chi2_per_dof']:.2f} | "
                f"{d['out_of_range_deg']:.1f} |"
            )
        st = s.get("stats", {})
        extra = f"  \nfit took {st['fit_s'] * 1000:.0f} ms" if "fit_s" in st else ""
        self.fit_md.content = "\n".join(lines) + extra
