"""The dashboard's Procedure and Runs tabs.

Procedure: the same phases as ``seres-hil procedure run`` (``seres_hil.procedure``), run as a ``Session``
job on the connected module. Its operator prompts are the session's modal prompts (on an in-process mock
the Mock panel places the beacon where they say); the measurements appear with PASS / MARGINAL / FAIL badges
as they come; the record goes to the session's data directory and its catalog. A run that was cancelled at a
prompt or aborted is paused and can be resumed from the tab.

Runs: the data directory's catalog, newest first, filtered by outcome, kind and module. A run can be opened
(its record shown, its model loaded into the views), compared with another (both models' curves as an image,
written into the data directory) and exported as CSV files (into ``DATA_DIR/exports/ID/`` only).
"""

from __future__ import annotations

import html
import io
import os
import re
import socket
import threading
from pathlib import Path
from typing import Any

import viser

BADGE = {"PASS": "#2e7d32", "MARGINAL": "#b26a00", "FAIL": "#c62828", "INFO": "#616161"}
MAX_ROWS = 1000
SAFE_ID = re.compile(r"[A-Za-z0-9_.-]+")


def _inside(path: Path, root: Path) -> bool:
    try:
        path.resolve().relative_to(root.resolve())
        return True
    except ValueError:
        return False


def badge(outcome: str | None) -> str:
    o = outcome or "—"
    return (
        f'<span class="seres-badge" data-outcome="{html.escape(o)}" style="background:{BADGE.get(o, "#9e9e9e")};'
        f'color:white;border-radius:4px;padding:0 5px;font-size:0.8em">{html.escape(o)}</span>'
    )


def measurements_html(ms: list[dict]) -> str:
    from ..procedure.engine import format_value

    rows = "".join(
        f"<tr><td>{html.escape(m['name'])}</td><td style='text-align:right'>{format_value(m['value'])}"
        f" {html.escape(m['unit'])}</td><td>{badge(m['outcome'])}</td></tr>"
        for m in ms
    )
    return (
        f"<table id='seres-measurements' style='font-size:0.8em;width:100%'>{rows}</table>"
        if ms
        else "<p style='font-size:0.85em'>No measurements yet.</p>"
    )


def runs_html(rows: list[dict]) -> str:
    body = "".join(
        f"<tr class='seres-run'><td style='font-family:monospace'>{html.escape(r['id'])}</td>"
        f"<td>{html.escape(r['kind'] or '')}</td><td>{'' if r['module_id'] is None else r['module_id']}</td>"
        f"<td>{badge(r['outcome'])}</td></tr>"
        for r in rows
    )
    return (
        f"<div style='max-height:360px;overflow-y:auto'><table id='seres-runs' data-rows='{len(rows)}' "
        f"style='font-size:0.75em;width:100%'>{body}</table></div>"
    )


class ProcedurePanel:
    """The Procedure tab (build it inside ``tabs.add_tab``). ``dash`` is the ``Dashboard``."""

    def __init__(self, dash: Any):
        self.dash = dash
        self.session = dash.session
        self.record: dict | None = None
        self.live: list[dict] = []
        self._lock = threading.Lock()
        gui = dash.server.gui
        gui.add_markdown(
            "The whole bench session: link check, sweeps (with the raster), fit, model checks, "
            "verification trials after operator prompts, and a test record (docs/PROCEDURE.md)."
        )
        self.operator = gui.add_text("Operator", os.environ.get("USER", ""))
        self.station = gui.add_text("Station", os.environ.get("SERES_STATION") or socket.gethostname())
        self.raster = gui.add_checkbox("Raster sweep", True)
        run = gui.add_button("Run procedure", color="green")
        self.resume_btn = gui.add_button("Resume paused run", disabled=True)
        self.phase_md = gui.add_markdown("No procedure yet.")
        self.table = gui.add_html(measurements_html([]))

        @run.on_click
        def _(e: viser.GuiEvent) -> None:
            self.dash._tell(e, self.start(client=e.client))

        @self.resume_btn.on_click
        def _(e: viser.GuiEvent) -> None:
            self.dash._tell(e, self.start(resume=True, client=e.client))

    def _prompt(self, text: str, action: dict) -> None:
        from ..procedure.phases import Declined
        from .session import Aborted

        try:
            self.session.operator_prompt(f"**Procedure.** {text[0].upper() + text[1:]}.", action)
        except Aborted:
            raise Declined("cancelled in the dashboard") from None

    def _event(self, event: str, data: dict) -> None:
        if event == "measurement":
            with self._lock:
                self.live.append(data)
                self.table.content = measurements_html(self.live)
        elif event == "phase":
            self.phase_md.content = f"**{data['title']}**: {data['status']}"

    def start(self, resume: bool = False, client: Any = None) -> str | None:
        """Start (or resume) the procedure as a session job. None, or why it was refused (one line)."""
        from ..limits import load_limits
        from ..procedure import Options, execute, new_procedure_record
        from ..records import write_record

        s = self.session
        if s.module is None:
            return "Not connected: connect to a module first."
        if s.data_dir is None:
            return "No data directory (seres-hil ui --data-dir DIR): the procedure needs one for its record."
        if resume and (self.record is None or self.record["status"] == "complete"):
            return "Nothing to resume."
        ddir = Path(s.data_dir)

        def job() -> str:
            if resume:
                rec = self.record
            else:
                rec = new_procedure_record(
                    ddir,
                    load_limits(),
                    Options(raster=bool(self.raster.value), port=s.port or ""),
                    self.operator.value,
                    self.station.value,
                )
                write_record(rec, ddir)
                with self._lock:
                    self.live = []
                    self.table.content = measurements_html([])
            assert rec is not None and s.module is not None
            self.record = rec
            try:
                rec = execute(rec, ddir, s.module, self._prompt, emit=self._event, out=io.StringIO())
            finally:
                self.resume_btn.disabled = self.record is None or self.record["status"] == "complete"
            self.record = rec
            with self._lock:
                self.live = list(rec["measurements"])
                self.table.content = measurements_html(self.live)
            self.resume_btn.disabled = rec["status"] == "complete"
            if rec["status"] == "complete":
                self.phase_md.content = f"**Outcome** {badge(rec['outcome'])} — record `{rec['id']}`"
                if rec.get("model"):
                    s.load_model(rec["model"]["path"], confined=False)
                runs = getattr(self.dash, "runs_panel", None)
                if runs is not None:
                    runs.refresh()
                return f"procedure {rec['outcome']}"
            where = next((p["title"] for p in rec["phases"] if p["status"] == "interrupted"), None)
            self.phase_md.content = f"**Paused** at {where}: press Resume" if where else f"**{rec['status']}**"
            return f"procedure {rec['status']}"

        return s.submit("procedure", job, client)


class RunsPanel:
    """The Runs tab: browse the catalog, open, compare and export runs (build it inside ``tabs.add_tab``)."""

    def __init__(self, dash: Any):
        self.dash = dash
        self.session = dash.session
        gui = dash.server.gui
        self.outcome = gui.add_dropdown("Outcome", ("all", "PASS", "MARGINAL", "FAIL"), initial_value="all")
        self.kind = gui.add_dropdown("Kind", ("all", "procedure", "sweep", "calibration", "trial"), initial_value="all")
        self.module = gui.add_text("Module id", "", hint="empty: every module")
        refresh = gui.add_button("Refresh")
        self.count_md = gui.add_markdown("")
        self.table = gui.add_html(runs_html([]))
        self.run_id = gui.add_text("Run id", "", hint="an id from the list (a unique prefix will do)")
        self.other_id = gui.add_text("Compare with", "", hint="a second run id")
        with gui.add_folder("Run actions"):
            open_ = gui.add_button("Open run")
            compare = gui.add_button("Compare the two runs")
            export = gui.add_button("Export CSV (into the data directory)")
        self.detail = gui.add_html("")
        import numpy as np

        self.image = gui.add_image(np.full((8, 16, 3), 255, np.uint8), label="run comparison", format="png")
        for h in (self.outcome, self.kind):
            h.on_update(lambda _e: self.refresh())

        @refresh.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.refresh()

        @open_.on_click
        def _(e: viser.GuiEvent) -> None:
            self.dash._tell(e, self.open(self.run_id.value), info=True)

        @compare.on_click
        def _(e: viser.GuiEvent) -> None:
            self.dash._tell(e, self.compare(self.run_id.value, self.other_id.value), info=True)

        @export.on_click
        def _(e: viser.GuiEvent) -> None:
            self.dash._tell(e, self.export(self.run_id.value), info=True)

        self.refresh()

    def _catalog(self) -> Any:
        from ..catalog import Catalog

        if self.session.data_dir is None:
            raise ValueError("no data directory (seres-hil ui --data-dir DIR)")
        return Catalog(self.session.data_dir)

    def refresh(self) -> str:
        """Re-read the catalog with the filters; returns a one-line summary."""
        try:
            mod = self.module.value.strip()
            with self._catalog() as cat:
                rows = cat.runs(
                    module=int(mod) if mod else None,
                    outcome=None if self.outcome.value == "all" else self.outcome.value,
                    kind=None if self.kind.value == "all" else self.kind.value,
                    limit=MAX_ROWS,
                )
        except ValueError as e:
            self.count_md.content = f"Runs: {e}"
            return str(e)
        self.table.content = runs_html(rows)
        self.count_md.content = f"{len(rows)} run{'s' if len(rows) != 1 else ''}" + (
            f" (the newest {MAX_ROWS})" if len(rows) == MAX_ROWS else ""
        )
        return self.count_md.content

    def _record(self, ref: str) -> dict:
        """The record of run ``ref``; refused unless its id is a plain name and its files lie in the data
        directory (the page names runs, never paths)."""
        from ..records import read_record

        if not ref.strip():
            raise ValueError("enter a run id first")
        with self._catalog() as cat:
            rec = read_record(cat.find(ref.strip())["path"])
        if not SAFE_ID.fullmatch(str(rec.get("id", ""))):
            raise ValueError(f"run id {rec.get('id')!r} is not a plain name")
        model = (rec.get("model") or {}).get("path")
        if model and not _inside(Path(model), Path(self.session.data_dir)):
            rec["model"] = None  # a model outside the data directory is not opened from the page
        return rec

    def open(self, ref: str) -> str:
        from ..runs import format_record

        try:
            rec = self._record(ref)
        except ValueError as e:
            return f"Open: {e}"
        self.detail.content = (
            f"<pre style='font-size:0.7em;white-space:pre-wrap'>{html.escape(format_record(rec))}</pre>"
            + measurements_html(rec.get("measurements") or [])
        )
        if rec.get("model"):
            return f"Opened {rec['id']}; " + self.session.load_model(rec["model"]["path"], confined=False)
        return f"Opened {rec['id']} (no model)"

    def compare(self, a: str, b: str) -> str:
        from ..runs import compare

        try:
            r1, r2 = self._record(a), self._record(b)
            png = Path(self.session.data_dir) / f"compare-{r1['id']}-{r2['id']}.png"
            compare(r1, r2, png)
        except ValueError as e:
            return f"Compare: {e}"
        import numpy as np
        from PIL import Image

        self.image.image = np.asarray(Image.open(png).convert("RGB"))
        return f"Compared {r1['id']} and {r2['id']}: wrote {png}"

    def export(self, ref: str) -> str:
        from ..runs import export

        try:
            rec = self._record(ref)
            files = export(rec, Path(self.session.data_dir) / "exports" / rec["id"])
        except ValueError as e:
            return f"Export: {e}"
        return f"Wrote {len(files)} CSV files into {files[0].parent}"
