"""The run catalog: an SQLite index (stdlib ``sqlite3``) of the records in a data directory.

``DATA_DIR/catalog.sqlite`` holds one row per record (``runs``) and one per measurement
(``measurements``). It is only an index: the JSON records are the source of truth, and
:meth:`Catalog.reindex` rebuilds it from them (``seres-hil runs reindex``).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

CATALOG_NAME = "catalog.sqlite"
CATALOG_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY, kind TEXT, status TEXT, outcome TEXT, started TEXT, finished TEXT,
    operator TEXT, station TEXT, module_id INTEGER, firmware TEXT, schema_hash TEXT, tool_version TEXT,
    model_sha256 TEXT, path TEXT, n_measurements INTEGER, n_fail INTEGER);
CREATE INDEX IF NOT EXISTS runs_started ON runs (started);
CREATE INDEX IF NOT EXISTS runs_module ON runs (module_id, started);
CREATE INDEX IF NOT EXISTS runs_outcome ON runs (outcome, started);
CREATE TABLE IF NOT EXISTS measurements (
    run_id TEXT, name TEXT, unit TEXT, value REAL, outcome TEXT, phase TEXT);
CREATE INDEX IF NOT EXISTS measurements_run ON measurements (run_id);
"""

COLUMNS = (
    "id",
    "kind",
    "status",
    "outcome",
    "started",
    "finished",
    "operator",
    "station",
    "module_id",
    "firmware",
    "schema_hash",
    "tool_version",
    "model_sha256",
    "path",
    "n_measurements",
    "n_fail",
)


class CatalogError(ValueError):
    """The catalog cannot be opened or read; the message names the file and says how to rebuild it."""


def _row(rec: dict[str, Any], path: Path | str) -> tuple:
    mod = rec.get("module") or {}
    ms = rec.get("measurements") or []
    model = rec.get("model") or {}
    return (
        rec["id"],
        rec.get("kind"),
        rec.get("status"),
        rec.get("outcome"),
        rec.get("started"),
        rec.get("finished"),
        rec.get("operator"),
        rec.get("station"),
        mod.get("id"),
        mod.get("firmware"),
        mod.get("schema_hash"),
        rec.get("tool_version"),
        model.get("sha256"),
        str(path),
        len(ms),
        sum(1 for m in ms if m.get("outcome") == "FAIL"),
    )


class Catalog:
    """An open catalog of a data directory (created on first use). Use as a context manager."""

    def __init__(self, ddir: str | Path, create: bool = True):
        self.dir = Path(ddir)
        self.path = self.dir / CATALOG_NAME
        if not create and not self.path.exists():
            raise CatalogError(
                f"{self.path}: no catalog (no runs recorded in {self.dir} yet; "
                "or rebuild it with `seres-hil runs reindex`)"
            )
        try:
            if create:
                self.dir.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(self.path, timeout=10.0)
            self.db.executescript(_SCHEMA)
            v = self.db.execute("SELECT value FROM meta WHERE key = 'version'").fetchone()
            if v is None:
                self.db.execute("INSERT INTO meta VALUES ('version', ?)", (str(CATALOG_VERSION),))
                self.db.commit()
            elif v[0] != str(CATALOG_VERSION):
                raise CatalogError(
                    f"{self.path}: catalog version {v[0]}, this tool writes {CATALOG_VERSION}; "
                    "rebuild it with `seres-hil runs reindex`"
                )
        except sqlite3.Error as e:
            raise CatalogError(f"{self.path}: {e}; rebuild it with `seres-hil runs reindex`") from None
        except OSError as e:
            raise CatalogError(f"{self.path}: {e.strerror or e}") from None

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Catalog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writing ------------------------------------------------------------------------------------------
    def _insert(self, rec: dict[str, Any], path: Path | str) -> None:
        self.db.execute(f"INSERT OR REPLACE INTO runs VALUES ({','.join('?' * len(COLUMNS))})", _row(rec, path))
        self.db.execute("DELETE FROM measurements WHERE run_id = ?", (rec["id"],))
        self.db.executemany(
            "INSERT INTO measurements VALUES (?,?,?,?,?,?)",
            [
                (rec["id"], m.get("name"), m.get("unit"), m.get("value"), m.get("outcome"), m.get("phase"))
                for m in rec.get("measurements") or []
            ],
        )

    def upsert(self, rec: dict[str, Any], path: Path | str) -> None:
        """Index (or re-index) one record read from ``path``."""
        try:
            with self.db:
                self._insert(rec, path)
        except sqlite3.Error as e:
            raise CatalogError(f"{self.path}: {e}") from None

    def reindex(self) -> tuple[int, list[str]]:
        """Rebuild the index from ``DATA_DIR/records/*.json``; returns (records indexed, problems skipped)."""
        from .records import RecordError, read_record

        problems: list[str] = []
        n = 0
        try:
            with self.db:
                self.db.execute("DELETE FROM runs")
                self.db.execute("DELETE FROM measurements")
                for p in sorted((self.dir / "records").glob("*.json")):
                    try:
                        rec = read_record(p)
                        self._insert(rec, p)
                        n += 1
                    except (RecordError, KeyError, TypeError) as e:
                        problems.append(str(e) if isinstance(e, RecordError) else f"{p}: malformed record ({e})")
        except sqlite3.Error as e:
            raise CatalogError(f"{self.path}: {e}") from None
        return n, problems

    # -- reading ------------------------------------------------------------------------------------------
    @staticmethod
    def _filter(
        module: int | None, outcome: str | None, since: str | None, kind: str | None, limit: int | None
    ) -> tuple[str, list]:
        where, args = [], []
        for col, val in (("module_id", module), ("outcome", outcome), ("kind", kind)):
            if val is not None:
                where.append(f"{col} = ?")
                args.append(val)
        if since:
            where.append("started >= ?")
            args.append(since)
        sql = (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY started DESC, id DESC"
        return sql + (f" LIMIT {int(limit)}" if limit else ""), args

    def _query(self, sql: str, args: list) -> list[tuple]:
        try:
            return self.db.execute(sql, args).fetchall()
        except sqlite3.Error as e:
            raise CatalogError(f"{self.path}: {e}; rebuild it with `seres-hil runs reindex`") from None

    def runs(
        self,
        module: int | None = None,
        outcome: str | None = None,
        since: str | None = None,
        kind: str | None = None,
        limit: int | None = None,
    ) -> list[dict[str, Any]]:
        """Catalog rows, newest first, filtered by module id, outcome, start date (ISO prefix) and kind."""
        tail, args = self._filter(module, outcome, since, kind, limit)
        return [
            dict(zip(COLUMNS, r, strict=True)) for r in self._query(f"SELECT {','.join(COLUMNS)} FROM runs{tail}", args)
        ]

    def lines(
        self,
        module: int | None = None,
        outcome: str | None = None,
        since: str | None = None,
        kind: str | None = None,
        limit: int | None = None,
    ) -> list[str]:
        """The same rows as :meth:`runs`, as the text lines of ``runs list`` (formatted by SQLite: fast)."""
        tail, args = self._filter(module, outcome, since, kind, limit)
        sql = (
            "SELECT printf('%-36s %-11s %-19s %6s %-10s %-10s %-9s %s', id, coalesce(kind, ''), "
            "substr(coalesce(started, ''), 1, 19), coalesce(module_id, ''), substr(coalesce(operator, ''), 1, 10), "
            "substr(coalesce(station, ''), 1, 10), coalesce(status, ''), coalesce(outcome, '—')) FROM runs" + tail
        )
        return [r[0] for r in self._query(sql, args)]

    def find(self, ref: str) -> dict[str, Any]:
        """The run whose id is ``ref`` or starts with it (unique prefix). :class:`CatalogError` otherwise."""
        rows = [
            dict(zip(COLUMNS, r, strict=True))
            for r in self.db.execute(
                f"SELECT {','.join(COLUMNS)} FROM runs WHERE id >= ? AND id < ? LIMIT 3", (ref, ref + "\uffff")
            )
        ]
        exact = [r for r in rows if r["id"] == ref]
        if exact:
            return exact[0]
        if not rows:
            raise CatalogError(f"no run {ref!r} in {self.path} (see `seres-hil runs list`)")
        if len(rows) > 1:
            raise CatalogError(f"run id {ref!r} is ambiguous: {', '.join(r['id'] for r in rows[:2])}, ...")
        return rows[0]

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.runs())


__all__ = ["CATALOG_NAME", "Catalog", "CatalogError"]
