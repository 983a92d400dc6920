"""Test records: one JSON file per run (procedure, sweep, calibration, trial), the source of truth.

A record names who ran what on which module with which tool, the data files it read or wrote (with their
SHA-256), the model it made or used (its content hash), the timestamps, and every measurement with its
limits and outcome. Records live in ``DATA_DIR/records/ID.json``; the SQLite catalog
(``seres_hil.catalog``) indexes them and can always be rebuilt from them (``seres-hil runs reindex``).

The data directory is ``--data-dir``, else ``$SERES_DATA``, else ``./seres-hil-data`` (the dashboard's).
Timestamps are ISO 8601 UTC strings.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import secrets
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from . import __version__

KIND = "seres-hil.record"
SCHEMA = 1
DEFAULT_DATA_DIR = "seres-hil-data"


class RecordError(ValueError):
    """A record file is unreadable or not a record; the message names the file."""


def data_dir(arg: str | Path | None = None) -> Path:
    """The data directory: ``arg``, else ``$SERES_DATA``, else ``./seres-hil-data`` (not created here)."""
    if arg:
        return Path(arg)
    env = os.environ.get("SERES_DATA", "").strip()
    return Path(env) if env else Path(DEFAULT_DATA_DIR)


def now_iso() -> str:
    """The current time, ISO 8601 UTC to the millisecond."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds")


def new_id(kind: str) -> str:
    """A sortable, unique run id: ``20250102T030405Z-procedure-1a2b3c``."""
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return f"{stamp}-{kind}-{secrets.token_hex(3)}"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_entry(path: str | Path, role: str) -> dict[str, Any]:
    """A data file as a record names it: path, role (e.g. ``sweep-yaw``), size in bytes and SHA-256."""
    p = Path(path)
    return {"path": str(p), "role": role, "bytes": p.stat().st_size, "sha256": sha256_file(p)}


def module_info(identity: Any = None, port: str | None = None) -> dict[str, Any]:
    """The module as a record names it, from ``seres_hil.link.Identity`` (None: unknown)."""
    if identity is None:
        return {"id": None, "firmware": None, "schema_hash": None, "protocol_version": None, "port": port}
    return {
        "id": identity.module_id,
        "firmware": identity.firmware,
        "schema_hash": f"0x{identity.schema_hash:08X}",
        "protocol_version": identity.protocol_version,
        "port": port,
    }


def new_record(
    kind: str, *, operator: str = "", station: str = "", module: dict | None = None, record_id: str | None = None
) -> dict[str, Any]:
    """An empty record of ``kind`` (status ``running``, no outcome yet)."""
    return {
        "record": KIND,
        "schema": SCHEMA,
        "id": record_id or new_id(kind),
        "kind": kind,
        "status": "running",
        "outcome": None,
        "operator": operator,
        "station": station,
        "module": module or module_info(),
        "tool_version": __version__,
        "model": None,
        "files": [],
        "started": now_iso(),
        "finished": None,
        "measurements": [],
    }


def record_path(ddir: Path, record_id: str) -> Path:
    return ddir / "records" / f"{record_id}.json"


def write_record(rec: dict[str, Any], ddir: str | Path, catalog: bool = True) -> Path:
    """Write ``rec`` atomically to ``DATA_DIR/records/ID.json`` and (by default) index it in the catalog."""
    ddir = Path(ddir)
    path = record_path(ddir, rec["id"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(rec, indent=1, allow_nan=False, default=_json_default) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    if catalog:
        from .catalog import Catalog

        with Catalog(ddir) as cat:
            cat.upsert(rec, path)
    return path


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serializable")


def read_record(path: str | Path) -> dict[str, Any]:
    """Read a record file; :class:`RecordError` naming it if it is not one."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise RecordError(f"{p}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise RecordError(f"{p}: not a record: not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise RecordError(f"{p}: not a record: invalid JSON at line {e.lineno} ({e.msg})") from None
    if not isinstance(doc, dict) or doc.get("record") != KIND:
        what = doc.get("kind") if isinstance(doc, dict) else type(doc).__name__
        raise RecordError(
            f"{p}: not a seres-hil record (record={doc.get('record') if isinstance(doc, dict) else None!r}, "
            f"kind={what!r})"
        )
    if doc.get("schema") != SCHEMA:
        raise RecordError(f"{p}: record schema {doc.get('schema')!r}, this tool reads schema {SCHEMA}")
    return doc


def finish(rec: dict[str, Any], status: str, outcome: str | None) -> dict[str, Any]:
    rec["status"], rec["outcome"], rec["finished"] = status, outcome, now_iso()
    return rec


def record_standalone(
    kind: str,
    *,
    files: Iterable[tuple[str | Path, str]] = (),
    identity: Any = None,
    port: str | None = None,
    operator: str = "",
    model: str | Path | None = None,
    measurements: list[dict] | None = None,
    status: str = "complete",
    outcome: str | None = None,
    started: str | None = None,
    extra: dict | None = None,
    ddir: str | Path | None = None,
) -> Path | None:
    """The hook ``sweep``, ``calibrate`` and ``trial`` call when they are done: write their record into the
    data directory and the catalog. Never fails the command: a record that cannot be written is a warning
    on stderr (the command's own output files are already safe). Returns the record path, or None."""
    try:
        rec = new_record(
            kind, operator=operator, station=os.environ.get("SERES_STATION", ""), module=module_info(identity, port)
        )
        if started:
            rec["started"] = started
        rec["files"] = [file_entry(p, role) for p, role in files if Path(p).is_file()]
        if model is not None and Path(model).is_file():
            rec["model"] = {"path": str(model), "sha256": sha256_file(model)}
        rec["measurements"] = list(measurements or [])
        if extra:
            rec["extra"] = extra
        finish(rec, status, outcome)
        return write_record(rec, data_dir(ddir))
    except (OSError, ValueError, TypeError) as e:  # sqlite3.Error is caught by the catalog as OSError-like
        print(f"warning: no {kind} record written: {e}", file=sys.stderr)
        return None


def record_calibration(
    result: Any, sweeps: list[Any], output: str | Path, report: str | Path | None, operator: str | None
) -> Path | None:
    """``seres-hil calibrate``'s record: the sweep files read, the model and report written, and the fit's
    and model's measurements judged by the default limits."""
    from .limits import load_limits, worst
    from .procedure.phases import calibration_record_measurements

    ms = [m.to_dict() for m in calibration_record_measurements(result, load_limits())]
    first = sweeps[0].start if sweeps else {}
    prov = first.get("provenance") or {}
    ident = _Ident(first.get("module_id"), prov.get("firmware"), prov.get("schema_hash"), prov.get("protocol_version"))
    files = (
        [(s.path, f"sweep-{s.axis}") for s in sweeps] + [(output, "model")] + ([(report, "report")] if report else [])
    )
    return record_standalone(
        "calibration",
        files=files,
        identity=ident,
        port=prov.get("port"),
        operator=operator or "",
        model=output,
        measurements=ms,
        outcome=worst(m["outcome"] for m in ms),
    )


class _Ident:
    """A module identity as a sweep file's start record gives it (schema hash already a 0x string)."""

    def __init__(self, module_id: Any, firmware: Any, schema_hash: Any, protocol_version: Any):
        self.module_id, self.firmware, self.protocol_version = module_id, firmware, protocol_version
        self._hash = schema_hash

    @property
    def schema_hash(self) -> int:
        try:
            return int(str(self._hash), 0)
        except ValueError:
            return 0


def record_trial(
    out: dict, limits: Any, *, log: Path | None, identity: Any, port: str | None, model: str | Path, operator: str = ""
) -> Path | None:
    """``seres-hil trial``'s record: per method the error in cells judged by ``limits`` (when the truth
    was given); the outcome is the best method's verdict, as the exit code has it."""
    from .limits import FAIL, MARGINAL, PASS

    ms = []
    for name, d in (out.get("methods") or {}).items():
        if "verdict" in d:
            ms.append(
                limits.measure(
                    f"{name}_error_cells", d.get("error_cells"), limit="verification_error_cells", phase="trial"
                ).to_dict()
            )
    verdicts = [m["outcome"] for m in ms]
    outcome = next((v for v in (PASS, MARGINAL, FAIL) if v in verdicts), None)
    return record_standalone(
        "trial",
        files=[(log, "trials")] if log else [],
        identity=identity,
        port=port,
        operator=operator or os.environ.get("USER", ""),
        model=model,
        measurements=ms,
        outcome=outcome,
        extra={"truth_deg": out.get("truth_deg")},
    )


def csv_header(meta: dict[str, Any]) -> str:
    """A CSV's metadata header: ``# key: value`` lines (pandas skips them with ``comment="#"``).

    Values are one line each, with any ``#`` replaced (pandas would cut a data line at one)."""

    def one_line(v: Any) -> str:
        return (json.dumps(v) if isinstance(v, (dict, list)) else str(v)).replace("\n", " ").replace("#", "No.")

    return "".join(f"# {k}: {one_line(v)}\n" for k, v in meta.items() if v is not None)


def sweep_csv_meta(src: str | Path, start: dict[str, Any]) -> dict[str, Any]:
    """The metadata header of a sweep's CSV, from its file and its start record."""
    prov = start.get("provenance") or {}
    return {
        "seres-hil": f"sweep points ({start.get('axis')}); one row per point; samples space-separated ADC counts",
        "source": str(src),
        "source_sha256": sha256_file(src),
        "module_id": start.get("module_id"),
        "operator": start.get("operator") or None,
        "firmware": prov.get("firmware"),
        "schema_hash": prov.get("schema_hash"),
        "tool_version": prov.get("tool_version"),
        "date": prov.get("date"),
        "beacon_deg": start.get("beacon"),
        "distance_cm": start.get("distance_cm"),
        "units": "angles deg, counts 10-bit ADC, host_time s (Unix), device_time_ms ms",
    }


__all__ = [
    "KIND",
    "csv_header",
    "record_calibration",
    "record_trial",
    "sweep_csv_meta",
    "SCHEMA",
    "RecordError",
    "data_dir",
    "file_entry",
    "finish",
    "module_info",
    "new_id",
    "new_record",
    "now_iso",
    "read_record",
    "record_path",
    "record_standalone",
    "sha256_file",
    "write_record",
]
