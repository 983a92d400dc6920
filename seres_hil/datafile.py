"""JSON Lines data files: append-only, flushed per record, readable by pandas (``pd.read_json(lines=True)``).

A file is a ``start`` record (metadata and provenance), then body records (``point`` for sweeps, ``trial``
for trial logs), then a ``stop`` record with an exit status. ``RecordWriter`` flushes and fsyncs after every
record, so a crash or SIGKILL loses at most the record being written; ``read_records`` reports a partial last
line precisely, and ``tolerate_partial=True`` (used by ``--resume``) drops it and says so.
"""

from __future__ import annotations

import json
import os
import shlex
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .outputs import describe_file

SCHEMA = 1


class DataFileError(ValueError):
    """A data file is unreadable or malformed. The message names the file and, where known, the line."""


@dataclass
class ReadResult:
    records: list[dict]
    partial_line: int | None = None  # line number of a dropped partial last line
    warnings: list[str] = field(default_factory=list)


def read_records(path: str | Path, kind: str | None = None, tolerate_partial: bool = False) -> list[dict]:
    """Read every record of a JSON Lines data file. See ``read_file`` for the checks."""
    return read_file(path, kind, tolerate_partial).records


def read_file(path: str | Path, kind: str | None = None, tolerate_partial: bool = False) -> ReadResult:
    """Read and check a data file.

    Checks: the file exists and is UTF-8; every line is a JSON object with a ``record`` field; the first
    record is ``start`` with a known ``schema`` (and, if ``kind`` is given, that kind). A partial last line
    (no trailing newline, not valid JSON: a crash mid-write) raises unless ``tolerate_partial``.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise DataFileError(f"{p}: cannot read: {e.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        what = describe_file(p)
        raise DataFileError(
            f"{p}: is {what}, not a JSON Lines data file" if what else f"{p}: not UTF-8 text (byte {e.start})"
        ) from None
    lines = text.split("\n")
    ends_clean = lines[-1] == ""
    if ends_clean:
        lines.pop()
    out = ReadResult(records=[])
    for i, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        last = i == len(lines)
        try:
            rec = json.loads(line)
        except RecursionError:
            raise DataFileError(f"{p}:{i}: JSON nested too deeply to be a record") from None
        except json.JSONDecodeError as e:
            if last and not ends_clean and tolerate_partial:
                out.partial_line = i
                out.warnings.append(f"{p}:{i}: dropped a partial last line ({len(line)} bytes)")
                break
            if not out.records:
                _refuse_other_kind(p, text)
            what = "partial last line (interrupted write?)" if last and not ends_clean else f"invalid JSON ({e.msg})"
            raise DataFileError(f"{p}:{i}: {what}{_recover_hint(p, i, len(lines))}") from None
        if not isinstance(rec, dict) or not isinstance(rec.get("record"), str):
            if not out.records:
                _refuse_other_kind(p, text)
            raise DataFileError(
                f"{p}:{i}: not a record (a JSON object with a 'record' field){_recover_hint(p, i, len(lines))}"
            )
        out.records.append(rec)
    if not out.records:
        raise DataFileError(f"{p}: empty file, no start record")
    first = out.records[0]
    if first["record"] != "start":
        raise DataFileError(f"{p}:1: first record is {first['record']!r}, expected 'start' (wrong header)")
    if first.get("schema") != SCHEMA:
        raise DataFileError(f"{p}:1: schema {first.get('schema')!r}, this tool reads schema {SCHEMA}")
    if kind is not None and first.get("kind") != kind:
        raise DataFileError(f"{p}:1: a {first.get('kind')!r} file, expected a {kind!r} file")
    return out


def _refuse_other_kind(p: Path, text: str) -> None:
    """The first line is no record: if the file is plainly something else (a model, a CSV), say so."""
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        doc = None
    if isinstance(doc, dict) and isinstance(doc.get("kind"), str):
        if doc["kind"] == "seres-hil.calibration":
            raise DataFileError(
                f"{p}: is a calibration file (a model written by `seres-hil calibrate -o`), not a JSON Lines data file"
            )
        raise DataFileError(f"{p}: is a {doc['kind']!r} JSON document, not a JSON Lines data file")
    what = describe_file(p)
    if what and "JSON Lines" not in what and what != "a text file":
        raise DataFileError(f"{p}: is {what}, not a JSON Lines data file")


def _recover_hint(p: Path, lineno: int, n_lines: int) -> str:
    """For a damaged *last* line: how to get the file going again (the rest of it is intact)."""
    if lineno != n_lines or lineno == 1:
        return ""
    return (
        f"; the lines before it are intact: delete line {lineno} (sed -i '{lineno}d' {shlex.quote(str(p))}) "
        "and run again; `seres-hil sweep --resume` measures that point anew"
    )


def check_fields(path: str | Path, records: Iterable[dict], record: str, types: dict[str, type | tuple]) -> None:
    """Check that every ``record`` of a kind has fields of the given types; errors name the file and line.

    Line numbers assume one record per line with no blank lines, as ``RecordWriter`` writes them.
    """
    for lineno, rec in enumerate(records, start=1):
        if rec.get("record") != record:
            continue
        for name, typ in types.items():
            if name not in rec:
                raise DataFileError(f"{path}:{lineno}: {record} record lacks field {name!r}")
            val = rec[name]
            if isinstance(val, bool) or not isinstance(val, typ):
                want = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
                raise DataFileError(f"{path}:{lineno}: field {name!r} is {val!r}, expected {want}")


class RecordWriter:
    """Append records to a JSON Lines file, one line each, flushed and fsynced as they go.

    Opening an existing file (``append=True``) first truncates a partial last line, so a resumed run never
    glues a new record onto half of an old one.
    """

    def __init__(self, path: str | Path, append: bool = False, fsync: bool = True):
        self.path = Path(path)
        self._fsync = fsync
        if append and self.path.exists():
            _truncate_partial_line(self.path)
            self._fh = open(self.path, "a", encoding="utf-8")
        else:
            if self.path.is_dir():
                raise DataFileError(f"{self.path}: is a directory; give a file name")
            if not append and self.path.exists() and self.path.stat().st_size > 0:
                raise DataFileError(f"{self.path}: exists; pass --resume to continue it or choose another --out")
            if not self.path.parent.is_dir():  # a typo must not create a directory tree
                raise DataFileError(f"{self.path.parent}: no such directory")
            self._fh = open(self.path, "w", encoding="utf-8")

    def write(self, record: dict[str, Any]) -> None:
        self._fh.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        self._fh.flush()
        if self._fsync:
            os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _truncate_partial_line(path: Path) -> None:
    """Make the file end at a line boundary: drop a partial last line, or end a complete one with a newline.

    (A last record that is whole JSON but lacks its newline was read as a record, so it must be kept.)
    """
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return
    cut = data.rfind(b"\n") + 1
    try:
        json.loads(data[cut:])
        complete = True
    except ValueError:
        complete = False
    with open(path, "r+b") as fh:
        if complete:
            fh.seek(0, os.SEEK_END)
            fh.write(b"\n")
        else:
            fh.truncate(cut)
