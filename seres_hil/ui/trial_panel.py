"""The dashboard's Trial tab: method, plan, samples and truth; Run / Step / Abort; the live trial and results.

`TrialTab` is a mixin of `seres_hil.ui.dashboard.Dashboard` (moved out of dashboard.py as it was): its
buttons hand requests to the ``Session``; ``_render_trial_md`` and ``_results_html`` (the trial history,
newest first) run on the refresh.
"""

from __future__ import annotations

import html
from typing import Any

import viser

from .dashboard_state import DashboardState
from .session import PLANS, parse_truth

__all__ = ["TrialTab"]


def _fmt_deg(v: Any) -> str:
    return "—" if v is None else f"({v[0]:+.1f}°, {v[1]:+.1f}°)"


class TrialTab(DashboardState):
    """The Trial tab of a `Dashboard`: see the module docstring."""

    # -- trial -------------------------------------------------------------------------------------------
    def _gui_trial(self) -> None:
        gui = self.server.gui
        from ..trials import METHOD_NAMES

        self.method_dd = gui.add_dropdown("Method", ("all", *METHOD_NAMES), initial_value="all")
        self.plan_dd = gui.add_dropdown("Plan", tuple(PLANS), initial_value="paper", hint="; ".join(PLANS.values()))
        self.trial_samples = gui.add_number("Samples per point", 8, min=1, max=28, step=1)
        self.truth_text = gui.add_text(
            "Truth (yaw, pitch °)",
            initial_value="",
            hint="the beacon direction you measured on the bench; empty = unknown",
        )
        self.truth_md = gui.add_markdown("")
        run = gui.add_button("Run trial", icon=viser.Icon.PLAYER_PLAY, color="green")
        step = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
        abort = self.trial_abort_btn = gui.add_button("Abort", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True)
        self.trial_md = gui.add_markdown("No trial yet.")
        self.results_html = gui.add_html(self._results_html([]))

        def go(e: viser.GuiEvent, stepping: bool) -> None:
            _, err = parse_truth(self.truth_text.value)
            if err:
                self.truth_md.content = f"<span style='color:#c00'>⚠ {html.escape(err)}</span>"
                self._tell(e, err)
                return
            self.truth_md.content = ""
            from ..trials import METHOD_NAMES as ALL

            methods = list(ALL) if self.method_dd.value == "all" else [self.method_dd.value]
            self._tell(
                e,
                self.session.start_trial(
                    methods,
                    self.plan_dd.value,
                    int(self.trial_samples.value),
                    self.truth_text.value,
                    step=stepping,
                    client=e.client_id,
                ),
            )

        @run.on_click
        def _(e: viser.GuiEvent) -> None:
            go(e, False)

        @step.on_click
        def _(e: viser.GuiEvent) -> None:
            go(e, True)

        @abort.on_click
        def _(e: viser.GuiEvent) -> None:
            self.session.abort()

        @self.truth_text.on_update
        def _(_e: viser.GuiEvent) -> None:
            _, err = parse_truth(self.truth_text.value)
            self.truth_md.content = f"<span style='color:#c00'>⚠ {html.escape(err)}</span>" if err else ""

    def _results_html(self, history: list[dict]) -> str:
        rows = []
        for tr in reversed(history[-20:]):
            truth = tr.get("truth_deg")
            for m, d in tr["methods"].items():
                err = "" if d.get("error_deg") is None else f"{d['error_deg']:.1f}° / {d['error_cells']} c"
                est = _fmt_deg(d.get("estimate_deg")) if d.get("estimate_deg") else html.escape(d.get("status", ""))
                rows.append(
                    f"<tr><td>{html.escape(tr['name'])}</td><td>{html.escape(m)}</td>"
                    f"<td>{_fmt_deg(truth)}</td><td>{est}</td><td>{err}</td></tr>"
                )
        head = "<tr><th>trial</th><th>method</th><th>truth</th><th>estimate</th><th>error</th></tr>"
        body = "".join(rows) if rows else "<tr><td colspan=5><i>no trials yet</i></td></tr>"
        return (
            '<table id="seres-results" style="font-size:0.75em;border-collapse:collapse;width:100%">'
            f"<thead>{head}</thead><tbody>{body}</tbody></table>"
            f'<div style="font-size:0.7em;color:#666">{len(history)} trial(s); errors in degrees / cells '
            "(Chebyshev); newest first, last 20 shown</div>"
        )

    def _render_trial_md(self) -> None:
        tr = self.session.trial
        if tr is None:
            self.trial_md.content = "No trial yet."
            return
        head = (
            f"**Trial #{tr.number}** ({tr.plan}, {tr.samples} samples/point): reading "
            f"{len(tr.readings)}/{len(tr.poses)}" + (" — complete" if tr.done else "")
        )
        rows = ["| method | status | estimate |", "|---|---|---|"]
        for m in tr.methods:
            r = tr.results.get(m)
            if r is None:
                rows.append(f"| {m} | error | {html.escape(tr.errors.get(m, ''))[:60]} |")
                continue
            est = r.estimate_deg if r.status == "ok" else None
            rows.append(f"| {m} | {r.status} | {_fmt_deg(est)} |")
        self.trial_md.content = head + "\n\n" + "\n".join(rows)
