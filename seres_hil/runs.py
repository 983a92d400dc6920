"""``seres-hil runs list | show | compare | export | reindex``: the run catalog of a data directory.

Every command takes ``--data-dir`` (default ``$SERES_DATA``, else ``./seres-hil-data``). The catalog
(``DATA_DIR/catalog.sqlite``) indexes the JSON records; ``reindex`` rebuilds it from them. Exit codes: 0 ok,
2 a bad argument, a missing run or an unreadable file (one line on stderr).
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import sys
from pathlib import Path
from typing import Any

from .catalog import Catalog, CatalogError
from .records import RecordError, csv_header, data_dir, read_record

PROG = "seres-hil runs"


def _date(text: str) -> str:
    try:
        d = dt.datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a date such as 2025-01-31 or 2025-01-31T12:00, got {text!r}"
        ) from None
    if d.tzinfo is None:
        d = d.replace(tzinfo=dt.UTC)
    return d.astimezone(dt.UTC).isoformat(timespec="milliseconds")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=PROG,
        allow_abbrev=False,
        description="Browse the run catalog (records of procedures, sweeps, calibrations and trials).",
        epilog="Exit codes: 0 ok, 2 error.",
    )
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="list|show|compare|export|reindex")

    def add(name: str, help_: str) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_, allow_abbrev=False)
        sp.add_argument("--data-dir", help="data directory (default $SERES_DATA, else ./seres-hil-data)")
        sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        return sp

    li = add("list", "list runs, newest first")
    li.add_argument("--module", type=int, help="only this module id")
    li.add_argument("--outcome", choices=("PASS", "MARGINAL", "FAIL"), help="only runs with this outcome")
    li.add_argument("--since", type=_date, help="only runs started at or after this date (UTC unless given)")
    li.add_argument("--kind", choices=("procedure", "sweep", "calibration", "trial"), help="only this kind")
    li.add_argument("--limit", type=int, help="at most this many rows")
    sh = add("show", "print one run's record")
    sh.add_argument("id", help="run id (or a unique prefix)")
    co = add("compare", "two runs' models and measurements side by side (text and PNG)")
    co.add_argument("id1")
    co.add_argument("id2")
    co.add_argument("--png", help="the PNG to write (default DATA_DIR/compare-ID1-ID2.png)")
    ex = add("export", "write a run's measurements (and its sweeps, trials) as CSV files")
    ex.add_argument("id")
    ex.add_argument("--csv", required=True, metavar="DIR", help="directory to write the CSV files into")
    add("reindex", "rebuild the catalog from the records")
    return ap


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    try:
        return {"list": _list, "show": _show, "compare": _compare, "export": _export, "reindex": _reindex}[a.cmd](a)
    except (CatalogError, RecordError, ValueError) as e:
        print(f"{PROG} {a.cmd}: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{PROG} {a.cmd}: {e.filename + ': ' if e.filename else ''}{e.strerror or e}", file=sys.stderr)
        return 2


def _list(a: argparse.Namespace) -> int:
    ddir = data_dir(a.data_dir)
    filters = {"module": a.module, "outcome": a.outcome, "since": a.since, "kind": a.kind, "limit": a.limit}
    with Catalog(ddir, create=False) as cat:
        if a.json:
            print(json.dumps({"data_dir": str(ddir), "runs": cat.runs(**filters)}))
            return 0
        lines = cat.lines(**filters)
    head = (
        f"{'id':36s} {'kind':11s} {'started (UTC)':19s} {'module':>6s} {'operator':10s} {'station':10s} "
        f"{'status':9s} outcome"
    )
    tail = f"{len(lines)} run{'s' if len(lines) != 1 else ''} in {ddir / 'catalog.sqlite'}"
    sys.stdout.write("\n".join([head, *lines, tail]) + "\n")
    return 0


def _load(ddir: Path, ref: str) -> tuple[dict, Path]:
    with Catalog(ddir, create=False) as cat:
        row = cat.find(ref)
    p = Path(row["path"])
    return read_record(p), p


def format_record(rec: dict) -> str:
    from .procedure.engine import format_measurement

    mod = rec.get("module") or {}
    lines = [
        f"run {rec['id']}: {rec['kind']}, {rec['status']}, outcome {rec.get('outcome') or '—'}",
        f"operator {rec.get('operator') or '—'}, station {rec.get('station') or '—'}; module {mod.get('id')} "
        f"firmware {mod.get('firmware')} schema {mod.get('schema_hash')} on {mod.get('port')}",
        f"tool {rec.get('tool_version')}; started {rec.get('started')}, finished {rec.get('finished') or '—'}",
    ]
    if rec.get("model"):
        lines.append(f"model {rec['model']['path']} sha256 {rec['model']['sha256'][:16]}…")
    for ph in rec.get("phases") or []:
        lines.append(f"  phase {ph['title']:22s} {ph['status']}" + (f": {ph['error']}" if ph.get("error") else ""))
    for f in rec.get("files") or []:
        lines.append(f"  file {f['role']:14s} {f['path']} ({f['bytes']} B, sha256 {f['sha256'][:16]}…)")
    for m in rec.get("measurements") or []:
        lines.append("  " + format_measurement(m))
    return "\n".join(lines)


def _show(a: argparse.Namespace) -> int:
    rec, p = _load(data_dir(a.data_dir), a.id)
    print(json.dumps(rec) if a.json else format_record(rec) + f"\nrecord {p}")
    return 0


def _model_of(rec: dict) -> Any:
    from calibration import load_model

    m = rec.get("model")
    if not m:
        raise ValueError(f"run {rec['id']} has no model (a {rec['kind']} record with status {rec['status']})")
    from .records import sha256_file

    if Path(m["path"]).exists() and sha256_file(m["path"]) != m["sha256"]:
        raise ValueError(f"{m['path']}: the model file changed since run {rec['id']} recorded it (sha256 differs)")
    return load_model(m["path"])


def compare(rec1: dict, rec2: dict, png: Path) -> dict:
    """Both runs' models and measurements side by side; writes the two models' curves to ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    m1, m2 = _model_of(rec1), _model_of(rec2)
    x = np.linspace(-50, 50, 401)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, name in zip(axes, ("yaw", "pitch"), strict=True):
        for m, rec, style in ((m1, rec1, "-"), (m2, rec2, "--")):
            y = m.brightness_1d(x, 0 * x) if name == "yaw" else m.brightness_1d(0 * x, x)
            c = m.axis(name)
            ax.plot(
                x,
                y,
                style,
                label=f"{rec['id'][-20:]}: {c.family}, out of range {m.out_of_range_deg[0 if name == 'yaw' else 1]:.1f}°",
            )
        ax.set_xlabel(f"{name} offset (deg)")
        ax.set_ylabel("brightness (ADC counts)")
        ax.set_title(f"{name} curve")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8, bbox_to_anchor=(0.0, -0.18))
    fig.savefig(png, dpi=110)
    plt.close(fig)
    ms1 = {m["name"]: m for m in rec1.get("measurements") or []}
    ms2 = {m["name"]: m for m in rec2.get("measurements") or []}
    names = list(dict.fromkeys([*ms1, *ms2]))
    rows = [
        {
            "name": n,
            "unit": (ms1[n] if n in ms1 else ms2[n])["unit"],
            "value1": ms1[n]["value"] if n in ms1 else None,
            "outcome1": ms1[n]["outcome"] if n in ms1 else None,
            "value2": ms2[n]["value"] if n in ms2 else None,
            "outcome2": ms2[n]["outcome"] if n in ms2 else None,
        }
        for n in names
    ]
    models: dict[str, dict[str, Any]] = {}
    for key, m in (("model1", m1), ("model2", m2)):
        models[key] = {
            ax: {"family": m.axis(ax).family, "params": m.axis(ax).to_dict()["params"]} for ax in ("yaw", "pitch")
        }
        models[key]["out_of_range_deg"] = list(m.out_of_range_deg)
        models[key]["floor_counts"] = m.floor_counts
    return {"id1": rec1["id"], "id2": rec2["id"], "png": str(png), **models, "measurements": rows}


def _compare(a: argparse.Namespace) -> int:
    from .procedure.engine import format_value

    ddir = data_dir(a.data_dir)
    (r1, _), (r2, _) = _load(ddir, a.id1), _load(ddir, a.id2)
    png = Path(a.png) if a.png else ddir / f"compare-{r1['id']}-{r2['id']}.png"
    if not png.parent.is_dir():
        raise ValueError(f"--png {png}: directory {png.parent} does not exist")
    d = compare(r1, r2, png)
    if a.json:
        print(json.dumps(d))
        return 0
    lines = [f"{'':30s} {'1: ' + r1['id'][-24:]:>30s} {'2: ' + r2['id'][-24:]:>30s}"]
    for ax in ("yaw", "pitch"):
        lines.append(f"{ax + ' curve':30s} {d['model1'][ax]['family']:>30s} {d['model2'][ax]['family']:>30s}")
        for k in d["model1"][ax]["params"]:
            v1 = d["model1"][ax]["params"].get(k)
            v2 = d["model2"][ax]["params"].get(k)
            lines.append(f"  {k:28s} {format_value(v1):>30s} {format_value(v2):>30s}")
    for row in d["measurements"]:
        c1 = f"{format_value(row['value1'])} {row['outcome1'] or ''}"
        c2 = f"{format_value(row['value2'])} {row['outcome2'] or ''}"
        lines.append(f"{row['name'][:30]:30s} {c1:>30s} {c2:>30s}  {row['unit']}")
    lines.append(f"wrote {png}")
    print("\n".join(lines))
    return 0


def export(rec: dict, out_dir: Path) -> list[Path]:
    """Write the run's measurements, verification trials and sweeps as CSV files (each with a ``#``
    metadata header) into ``out_dir``; returns the files written."""
    from .datafile import read_records

    out_dir.mkdir(parents=True, exist_ok=True)
    mod = rec.get("module") or {}
    meta = {
        "seres-hil": f"run {rec['id']}",
        "kind": rec["kind"],
        "outcome": rec.get("outcome"),
        "operator": rec.get("operator"),
        "station": rec.get("station"),
        "module_id": mod.get("id"),
        "firmware": mod.get("firmware"),
        "schema_hash": mod.get("schema_hash"),
        "tool_version": rec.get("tool_version"),
        "started": rec.get("started"),
        "finished": rec.get("finished"),
        "model_sha256": (rec.get("model") or {}).get("sha256"),
    }
    written = []
    p = out_dir / f"{rec['id']}-measurements.csv"
    with open(p, "w", newline="", encoding="utf-8") as fh:
        fh.write(csv_header(meta | {"table": "measurements: one row each; limits in the measurement's unit"}))
        w = csv.writer(fh)
        w.writerow(["name", "unit", "value", "outcome", "min", "max", "marginal_min", "marginal_max", "phase", "note"])
        for m in rec.get("measurements") or []:
            lim = m.get("limits") or {}
            w.writerow(
                [
                    m["name"],
                    m["unit"],
                    m["value"],
                    m["outcome"],
                    *(lim.get(k) for k in ("min", "max", "marginal_min", "marginal_max")),
                    m.get("phase", ""),
                    m.get("note", ""),
                ]
            )
    written.append(p)
    for f in rec.get("files") or []:
        src = Path(f["path"])
        if not src.exists():
            continue
        if f["role"].startswith("sweep"):
            from .sweep import export_csv

            dst = out_dir / f"{rec['id']}-{f['role']}.csv"
            export_csv(src, dst)
            written.append(dst)
        elif f["role"] == "trials":
            dst = out_dir / f"{rec['id']}-trials.csv"
            recs = [r for r in read_records(src, kind="trials", tolerate_partial=True) if r["record"] == "trial"]
            with open(dst, "w", newline="", encoding="utf-8") as fh:
                fh.write(
                    csv_header(
                        meta
                        | {"table": "verification trials; angles deg", "source": str(src), "source_sha256": f["sha256"]}
                    )
                )
                w = csv.writer(fh)
                cols = [
                    "k",
                    "truth_yaw",
                    "truth_pitch",
                    "est_yaw",
                    "est_pitch",
                    "peak_cell_yaw",
                    "peak_cell_pitch",
                    "error_deg",
                    "error_cells",
                    "verdict",
                    "readings_used",
                    "p_peak",
                    "credible90",
                ]
                w.writerow(cols)
                for r in recs:
                    est = r.get("estimate_deg") or [None, None]
                    pc = r.get("peak_cell") or [None, None]
                    w.writerow(
                        [
                            r.get("k"),
                            *r.get("truth_deg", [None, None]),
                            *est,
                            *pc,
                            r.get("error_deg"),
                            r.get("error_cells"),
                            r.get("verdict"),
                            r.get("readings_used"),
                            r.get("p_peak"),
                            r.get("credible90"),
                        ]
                    )
            written.append(dst)
    return written


def _export(a: argparse.Namespace) -> int:
    rec, _ = _load(data_dir(a.data_dir), a.id)
    out = Path(a.csv)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--csv {out}: is a file; give a directory")
    files = export(rec, out)
    if a.json:
        print(json.dumps({"id": rec["id"], "files": [str(f) for f in files]}))
    else:
        print("\n".join(f"wrote {f}" for f in files))
    return 0


def _reindex(a: argparse.Namespace) -> int:
    ddir = data_dir(a.data_dir)
    if not (ddir / "records").is_dir():
        raise ValueError(f"{ddir}: no records directory to index (is --data-dir right?)")
    with Catalog(ddir) as cat:
        n, problems = cat.reindex()
    for p in problems:
        print(f"warning: skipped {p}", file=sys.stderr)
    print(
        json.dumps({"indexed": n, "skipped": len(problems), "catalog": str(cat.path)})
        if a.json
        else f"indexed {n} records into {cat.path}" + (f"; skipped {len(problems)}" if problems else "")
    )
    return 0
