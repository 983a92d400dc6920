"""Records and the run catalog: filters, reindex from the JSON records, the command hooks (sweep, calibrate,
trial), runs show / compare / export, and the '#' metadata header of every CSV written."""

from __future__ import annotations

import csv
import io
import json
import sqlite3
from pathlib import Path

import pytest

from seres_hil.catalog import Catalog, CatalogError
from seres_hil.procedure.cli import main as procedure_main
from seres_hil.records import new_record, read_record, record_path, write_record
from seres_hil.runs import main as runs_main

BENCH = "mock://?preset=bench&seed={seed}&time_scale=0"


def _rec(kind: str, module: int, outcome: str | None, started: str) -> dict:
    r = new_record(kind, operator="ada", station="s1")
    r["module"]["id"] = module
    r["started"] = started
    r["outcome"] = outcome
    r["status"] = "complete"
    r["measurements"] = [{"name": "fit_rms_over_sigma", "unit": "1", "value": 1.0, "outcome": outcome or "PASS",
                          "limits": {"max": 2.0}, "limit": "fit_rms_over_sigma", "phase": "fit"}]
    return r


def _read_csv(path: Path) -> list[dict]:
    """As pandas.read_csv(path, comment="#") reads it: lines starting with '#' skipped."""
    text = path.read_text()
    assert text.startswith("# "), f"{path} has no '#' metadata header"
    return list(csv.DictReader(io.StringIO("".join(ln for ln in text.splitlines(True) if not ln.startswith("#")))))


def test_list_filters_and_reindex_rebuilds_from_the_records(tmp_path: Path, capsys):
    recs = [_rec("procedure", 1, "PASS", "2025-01-01T10:00:00.000+00:00"),
            _rec("procedure", 2, "FAIL", "2025-02-01T10:00:00.000+00:00"),
            _rec("sweep", 1, None, "2025-03-01T10:00:00.000+00:00")]
    for r in recs:
        write_record(r, tmp_path)
    with Catalog(tmp_path) as cat:
        assert [r["id"] for r in cat.runs()] == [recs[2]["id"], recs[1]["id"], recs[0]["id"]]  # newest first
        assert [r["id"] for r in cat.runs(module=1)] == [recs[2]["id"], recs[0]["id"]]
        assert [r["id"] for r in cat.runs(outcome="FAIL")] == [recs[1]["id"]]
        assert [r["id"] for r in cat.runs(kind="procedure", since="2025-01-15")] == [recs[1]["id"]]
        assert cat.find(recs[0]["id"][:-2])["id"] == recs[0]["id"]  # a unique prefix
    assert runs_main(["list", "--data-dir", str(tmp_path), "--outcome", "FAIL", "--json"]) == 0
    assert [r["id"] for r in json.loads(capsys.readouterr().out)["runs"]] == [recs[1]["id"]]
    assert runs_main(["list", "--data-dir", str(tmp_path), "--since", "2025-02-15"]) == 0
    out = capsys.readouterr().out
    assert recs[2]["id"] in out and recs[0]["id"] not in out and "1 run in" in out

    (tmp_path / "catalog.sqlite").unlink()
    (tmp_path / "records" / "junk.json").write_text("{not json")
    assert runs_main(["reindex", "--data-dir", str(tmp_path)]) == 0
    io_ = capsys.readouterr()
    assert "indexed 3 records" in io_.out and "junk.json" in io_.err and "skipped" in io_.err
    with Catalog(tmp_path) as cat:
        assert len(cat.runs()) == 3 and cat.runs(outcome="FAIL")[0]["n_fail"] == 1


def test_bad_since_and_missing_catalog_are_one_line_errors(tmp_path: Path, capsys):
    with pytest.raises(SystemExit) as e:
        runs_main(["list", "--since", "yesterday", "--data-dir", str(tmp_path)])
    assert e.value.code == 2 and "expected a date" in capsys.readouterr().err
    assert runs_main(["list", "--data-dir", str(tmp_path / "none")]) == 2
    assert "no catalog" in capsys.readouterr().err


def test_a_catalog_of_another_version_says_reindex(tmp_path: Path):
    Catalog(tmp_path).close()
    db = sqlite3.connect(tmp_path / "catalog.sqlite")
    db.execute("UPDATE meta SET value = '99' WHERE key = 'version'")
    db.commit()
    db.close()
    with pytest.raises(CatalogError, match="runs reindex"):
        Catalog(tmp_path)


def test_a_record_file_that_is_not_one_is_named(tmp_path: Path):
    p = tmp_path / "model.json"
    p.write_text(json.dumps({"kind": "seres-hil.calibration"}))
    with pytest.raises(ValueError, match="model.json: not a seres-hil record"):
        read_record(p)


def test_sweep_calibrate_and_trial_write_records(tmp_path: Path, monkeypatch):
    from seres_hil.calibrate import calibrate_main
    from seres_hil.sweep import main as sweep_main
    from seres_hil.trials import trial_main

    ddir = tmp_path / "data"
    monkeypatch.setenv("SERES_DATA", str(ddir))
    url = BENCH.format(seed=4)
    for axis in ("yaw", "pitch"):
        assert sweep_main(["--port", url, "--axis", axis, "--step", "2", "--out", str(tmp_path / f"{axis}.jsonl"),
                           "--no-progress"]) == 0
    assert calibrate_main([str(tmp_path / "yaw.jsonl"), str(tmp_path / "pitch.jsonl"), "-o",
                           str(tmp_path / "m.json")]) == 0
    lim = tmp_path / "lim.toml"
    lim.write_text("[verification_error_cells]\nmax = 0\n")  # anything but the exact cell FAILs
    rc = trial_main(["--port", "mock://?preset=bench&seed=4&time_scale=0&source=17,17", "--model",
                     str(tmp_path / "m.json"), "--method", "bayes-forward", "--truth=-30,25", "--limits", str(lim),
                     "--json"])
    assert rc == 1  # the truth is far from the beacon: every verdict FAILs
    with Catalog(ddir) as cat:
        rows = cat.runs()
    assert sorted(r["kind"] for r in rows) == ["calibration", "sweep", "sweep", "trial"]
    sweep_rec = read_record(next(r["path"] for r in rows if r["kind"] == "sweep"))
    assert sweep_rec["module"]["firmware"] and sweep_rec["module"]["schema_hash"].startswith("0x")
    assert sweep_rec["files"][0]["sha256"] and sweep_rec["status"] == "complete"
    cal = read_record(next(r["path"] for r in rows if r["kind"] == "calibration"))
    assert cal["model"]["path"].endswith("m.json") and {"sweep-yaw", "sweep-pitch", "model"} <= {f["role"] for f in cal["files"]}
    assert any(m["name"] == "fit_rms_over_sigma" for m in cal["measurements"]) and cal["outcome"] in ("PASS", "MARGINAL")
    tr = read_record(next(r["path"] for r in rows if r["kind"] == "trial"))
    assert tr["outcome"] == "FAIL" and tr["measurements"][0]["limits"] == {"max": 0.0}
    assert tr["model"]["sha256"] == cal["model"]["sha256"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict]]:
    d = tmp_path_factory.mktemp("runs")
    recs = []
    for seed in (1, 2):
        buf = io.StringIO()
        import contextlib

        with contextlib.redirect_stdout(buf):
            rc = procedure_main(["run", "--port", BENCH.format(seed=seed), "--yes", "--no-raster", "--operator", "ada",
                                 "--station", "s1", "--data-dir", str(d), "--json"])
        assert rc in (0, 1)  # without the raster the oblique lobes may fail a trial: the outcome is not tested here
        recs.append(json.loads(buf.getvalue()))
    return d, recs


def test_show_compare_and_export(two_runs, tmp_path: Path, capsys):
    d, (r1, r2) = two_runs
    assert runs_main(["show", r1["id"], "--data-dir", str(d)]) == 0
    out = capsys.readouterr().out
    assert r1["id"] in out and "fit_rms_over_sigma" in out and "operator ada" in out
    png = tmp_path / "cmp.png"
    assert runs_main(["compare", r1["id"], r2["id"], "--data-dir", str(d), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"wrote {png}" in out and "yaw curve" in out
    assert runs_main(["compare", r1["id"], r2["id"], "--data-dir", str(d), "--png", str(png), "--json"]) == 0
    cmp = json.loads(capsys.readouterr().out)
    row = next(m for m in cmp["measurements"] if m["name"] == "fit_rms_over_sigma")
    assert row["value1"] != row["value2"] and cmp["model1"]["yaw"]["params"] != cmp["model2"]["yaw"]["params"]

    out_dir = tmp_path / "csv"
    assert runs_main(["export", r1["id"], "--csv", str(out_dir), "--data-dir", str(d)]) == 0
    files = sorted(out_dir.glob("*.csv"))
    assert {f.name.split(r1["id"] + "-")[1] for f in files} == {"measurements.csv", "sweep-yaw.csv",
                                                                  "sweep-pitch.csv", "trials.csv"}
    ms = _read_csv(out_dir / f"{r1['id']}-measurements.csv")
    assert len(ms) == len(r1["measurements"]) and ms[0]["name"] == r1["measurements"][0]["name"]
    assert len(_read_csv(out_dir / f"{r1['id']}-sweep-yaw.csv")) == 101
    trials = _read_csv(out_dir / f"{r1['id']}-trials.csv")
    assert [t["k"] for t in trials] == ["1", "2", "3"]
    head = (out_dir / f"{r1['id']}-sweep-yaw.csv").read_text().splitlines()[:12]
    assert any(ln.startswith("# source_sha256: ") for ln in head) and any(ln.startswith("# module_id: 1") for ln in head)


def test_record_path_and_resume_by_id(two_runs):
    d, (r1, _) = two_runs
    assert record_path(d, r1["id"]).is_file()
    rc = procedure_main(["resume", r1["id"], "--data-dir", str(d), "--yes"])  # complete: nothing to run again
    assert rc == (1 if r1["outcome"] == "FAIL" else 0)  # the exit code is still the outcome's
