"""Executing the phases: the record is saved before and after every phase, so a run can always be resumed.

``start`` makes a new record and run directory (``DATA_DIR/runs/ID/``) and runs every phase; ``resume``
reads a record and runs from its first unfinished phase. Both return the record; its ``status`` is
``complete`` (with an ``outcome``), ``paused`` (Ctrl-C or a declined prompt) or ``error``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..limits import Limits, Measurement, loads_limits, worst
from ..link import LinkError, Module
from ..records import finish, module_info, new_record, now_iso, write_record
from .phases import Context, Declined, Options, PhaseError, phases, pick_localizer

Prompt = Callable[[str, dict], None]
Events = Callable[[str, dict], None]


class ProcedureError(RuntimeError):
    """A phase failed (device, file or fit); the record says which, and the run can be resumed."""


def new_procedure_record(ddir: Path, limits: Limits, options: Options, operator: str, station: str) -> dict:
    rec = new_record("procedure", operator=operator, station=station)
    run_dir = ddir / "runs" / rec["id"]
    _, localizer = pick_localizer()
    rec["procedure"] = {
        "options": options.to_dict(),
        "limits_toml": limits.to_toml(),
        "limits_sources": limits.sources,
        "localizer": localizer,
        "run_dir": str(run_dir),
    }
    rec["phases"] = [
        {"name": p.name, "title": p.title, "status": "pending", "started": None, "finished": None, "outputs": {}}
        for p in phases(options.raster)
    ]
    return rec


def record_limits(rec: dict) -> Limits:
    """The limits a record was started with (a resume judges by the same ones)."""
    return loads_limits(rec["procedure"]["limits_toml"], f"record {rec['id']} limits")


def first_unfinished(rec: dict) -> str | None:
    return next((p["name"] for p in rec["phases"] if p["status"] != "done"), None)


def execute(
    rec: dict,
    ddir: Path,
    module: Module,
    prompt: Prompt,
    limits: Limits | None = None,
    emit: Events | None = None,
    out: Any = None,
) -> dict:
    """Run the record's unfinished phases on ``module``; see the module docstring. ``out``: where phase
    lines go (default stderr)."""
    out = out or sys.stderr
    emit = emit or (lambda _e, _d: None)
    limits = limits or record_limits(rec)
    options = Options.from_dict(rec["procedure"]["options"])
    run_dir = Path(rec["procedure"]["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    ident = module.identity
    recorded = rec["module"].get("id")
    if recorded is not None and ident is not None and ident.module_id != recorded:
        raise ProcedureError(
            f"record {rec['id']} was made on module {recorded}, but {module.port} is module "
            f"{ident.module_id}; resume on the same module"
        )
    rec["module"] = module_info(ident, module.port)
    localize, rec["procedure"]["localizer"] = pick_localizer()

    def save() -> None:
        write_record(rec, ddir)

    ctx = Context(module, limits, rec, run_dir, options, prompt, save, emit, localize)
    rec["status"] = "running"
    save()
    by_name = {p.name: p for p in phases(options.raster)}
    for st in rec["phases"]:
        if st["status"] == "done":
            continue
        ph = by_name[st["name"]]
        if not ph.incremental or st["status"] == "pending":
            rec["measurements"] = [m for m in rec["measurements"] if m.get("phase") != ph.name]
        st.update(status="running", started=st["started"] or now_iso(), error=None)
        save()
        emit("phase", {"name": ph.name, "title": ph.title, "status": "running"})
        print(f"procedure: {ph.title} ...", file=out, flush=True)
        try:
            ph.run(ctx, st)
        except (KeyboardInterrupt, Declined) as e:
            st["status"] = "interrupted"
            rec["status"] = "paused"
            rec["paused_at"] = now_iso()
            if isinstance(e, Declined):
                rec["pause_reason"] = str(e)
            _park(module)
            save()
            emit("phase", {"name": ph.name, "title": ph.title, "status": "interrupted"})
            return rec
        except (LinkError, PhaseError, ValueError, OSError) as e:
            st["status"], st["error"] = "error", str(e).splitlines()[0]
            rec["status"] = "error"
            rec["error"] = f"{ph.title}: {st['error']}"
            _park(module)
            save()
            emit("phase", {"name": ph.name, "title": ph.title, "status": "error"})
            raise ProcedureError(rec["error"]) from None
        except Exception as e:  # a bug: keep the record resumable, then show the traceback
            st["status"], st["error"] = "error", f"{type(e).__name__}: {e}"
            rec["status"], rec["error"] = "error", f"{ph.title}: {st['error']}"
            _park(module)
            save()
            raise
        st.update(status="done", finished=now_iso())
        ms = [Measurement.from_dict(m) for m in rec["measurements"] if m.get("phase") == ph.name]
        for m in ms:
            print(f"  {format_measurement(m.to_dict(), limits)}", file=out, flush=True)
        save()
        emit("phase", {"name": ph.name, "title": ph.title, "status": "done"})
    finish(rec, "complete", worst(m["outcome"] for m in rec["measurements"]))
    save()
    emit("done", {"outcome": rec["outcome"]})
    return rec


def _park(module: Module) -> None:
    try:
        module.abort()
    except (LinkError, OSError, KeyboardInterrupt):
        pass


def format_value(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_measurement(m: dict, limits: Limits | None = None) -> str:
    """``name  value unit  limits  OUTCOME`` on one line."""
    lim = ""
    if limits is not None and m.get("limit") in limits.table:
        lim = limits.table[m["limit"]].text()
    else:
        lim = ", ".join(f"{k} {v:g}" for k, v in (m.get("limits") or {}).items())
    note = f"  ({m['note']})" if m.get("note") else ""
    return f"{m['name']:30s} {format_value(m['value']):>10s} {m['unit']:6s} {lim:34s} {m['outcome']}{note}"


__all__ = [
    "ProcedureError",
    "execute",
    "first_unfinished",
    "format_measurement",
    "new_procedure_record",
    "record_limits",
]
