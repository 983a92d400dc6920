"""The procedure: the done-when runs (PASS exit 0, impossible limit FAIL exit 1), pause and resume, prompts,
bad input (exit 2 before anything moves)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from seres_hil.catalog import Catalog
from seres_hil.limits import load_limits
from seres_hil.link import Module
from seres_hil.procedure import Declined, Options, execute, new_procedure_record
from seres_hil.procedure.cli import main as procedure_main, mock_hand
from seres_hil.records import read_record, record_path, write_record
from seres_hil.runs import main as runs_main

ROOT = Path(__file__).resolve().parents[1]
BENCH = "mock://?preset=bench&seed=1&time_scale=0"


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "seres_hil", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, stdin=subprocess.DEVNULL)


def test_done_when_bench_passes_and_is_catalogued(tmp_path: Path):
    d = tmp_path / "D"
    r = cli("procedure", "run", "--port", BENCH, "--yes", "--operator", "ada", "--station", "s1",
            "--data-dir", str(d), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads(r.stdout)
    assert rec["outcome"] == "PASS" and rec["status"] == "complete"
    assert rec["operator"] == "ada" and rec["station"] == "s1"
    assert rec["module"]["id"] == 1 and rec["module"]["firmware"] and rec["module"]["schema_hash"].startswith("0x")
    assert rec["model"]["sha256"] and len(rec["model"]["sha256"]) == 64
    roles = {f["role"] for f in rec["files"]}
    assert {"sweep-yaw", "sweep-pitch", "sweep-raster", "model", "trials"} <= roles
    names = {m["name"] for m in rec["measurements"]}
    assert {"fit_rms_over_sigma", "heldout_rms_over_sigma", "raster_cv_rms_counts", "oor_width_yaw_deg",
            "noise_floor_sigma_counts", "saturation_margin_counts", "peak_brightness_counts",
            "oblique_anomaly_1d_counts", "link_crc_error_rate", "link_retries", "verification_error_deg[3]",
            "verification_error_cells[1]"} <= names
    by = {m["name"]: m for m in rec["measurements"]}
    # a healthy module passes with margin: no measurement even MARGINAL; the oblique lobe is informational
    assert all(m["outcome"] in ("PASS", "INFO") for m in rec["measurements"]), [
        (m["name"], m["value"], m["outcome"]) for m in rec["measurements"] if m["outcome"] not in ("PASS", "INFO")]
    assert by["oblique_anomaly_1d_counts"]["outcome"] == "INFO" and by["oblique_anomaly_1d_counts"]["value"] > 10
    assert (d / "catalog.sqlite").is_file()
    r = cli("runs", "list", "--data-dir", str(d), "--json")
    assert r.returncode == 0
    rows = json.loads(r.stdout)["runs"]
    assert [x["id"] for x in rows] == [rec["id"]] and rows[0]["outcome"] == "PASS"


def test_impossible_fit_limit_fails_with_exit_1(tmp_path: Path, capsys):
    lim = tmp_path / "strict.toml"
    lim.write_text("[fit_rms_over_sigma]\nmax = 0.01\n")
    rc = procedure_main(["run", "--port", BENCH, "--yes", "--operator", "ada", "--station", "s1",
                         "--data-dir", str(tmp_path), "--limits", str(lim), "--json"])
    rec = json.loads(capsys.readouterr().out)
    assert rc == 1 and rec["outcome"] == "FAIL"
    fit = next(m for m in rec["measurements"] if m["name"] == "fit_rms_over_sigma")
    assert fit["outcome"] == "FAIL" and fit["limits"] == {"max": 0.01}
    with Catalog(tmp_path) as cat:
        assert [r["id"] for r in cat.runs(outcome="FAIL")] == [rec["id"]]


def test_declined_prompt_pauses_and_resume_finishes_from_the_first_unfinished_phase(tmp_path: Path, capsys):
    """The operator pauses at the second verification prompt; resume runs only the rest (trial 1 is kept)."""
    url, place, dev = mock_hand(BENCH, "test-resume")
    try:
        limits = load_limits()
        rec = new_procedure_record(tmp_path, limits, Options(raster=False, port=url), "ada", "s1")
        asked: list[tuple] = []

        def prompt(text: str, action: dict) -> None:
            asked.append(action["beacon"])
            if len(asked) == 3:  # sweeps (0, 0), trial 1, then: pause at trial 2
                raise Declined("operator paused")
            place(*action["beacon"])

        with Module(url) as mod:
            rec = execute(rec, tmp_path, mod, prompt, limits)
        assert rec["status"] == "paused"
        st = {p["name"]: p["status"] for p in rec["phases"]}
        assert st["fit"] == "done" and st["verify"] == "interrupted" and st["record"] == "pending"
        saved = read_record(record_path(tmp_path, rec["id"]))
        assert len(saved["phases"][-2]["outputs"]["trials"]) == 1
        capsys.readouterr()
        rc = procedure_main(["resume", str(record_path(tmp_path, rec["id"])), "--port", url, "--yes", "--json"])
        out = capsys.readouterr()
        done = json.loads(out.out)
        assert done["status"] == "complete", out.err
        # no raster here (for speed): the bench's oblique lobes may fail a trial, and the exit code says so
        assert rc == (1 if done["outcome"] == "FAIL" else 0)
        trials = next(p for p in done["phases"] if p["name"] == "verify")["outputs"]["trials"]
        assert [t["k"] for t in trials] == [1, 2, 3]
        assert [t["truth_deg"] for t in trials] == [list(p) for p in limits.positions]
        assert "resuming" in out.err and "at verify" in out.err
        assert "yaw sweep" not in out.err  # done phases are not run again
        assert sum(1 for m in done["measurements"] if m["name"].startswith("verification_error_cells")) == 3
    finally:
        dev.stop()


def test_ctrl_c_pauses_with_a_resume_hint_and_resume_completes(tmp_path: Path):
    d = tmp_path / "D"
    slow = "mock://?preset=bench&seed=1&time_scale=1"
    p = subprocess.Popen([sys.executable, "-m", "seres_hil", "procedure", "run", "--port", slow, "--yes",
                          "--no-raster", "--data-dir", str(d)], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    assert p.stderr is not None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:  # interrupt once the yaw sweep has 5 points
        files = list((d / "runs").glob("*/yaw.jsonl"))
        if files and files[0].read_text().count('"record":"point"') >= 5:
            break
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 1, err
    assert "paused at sweep_yaw" in err and "continue with: seres-hil procedure resume" in err
    rec_path = next((d / "records").glob("*.json"))
    yaw = next((d / "runs").glob("*/yaw.jsonl"))
    n_before = sum(1 for ln in yaw.read_text().splitlines() if '"record":"point"' in ln)
    assert 0 < n_before < 101
    r = cli("procedure", "resume", str(rec_path), "--port", BENCH, "--yes", "--json")
    rec = json.loads(r.stdout)
    assert rec["status"] == "complete", r.stderr[-2000:]
    assert r.returncode == (1 if rec["outcome"] == "FAIL" else 0)  # no raster: a trial may FAIL
    idx = [json.loads(ln)["index"] for ln in yaw.read_text().splitlines() if '"record":"point"' in ln]
    assert sorted(idx) == list(range(101))  # continued from the first missing point, no duplicates


def test_bad_limits_file_is_refused_before_anything_moves(tmp_path: Path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[fit_rms]\nmax = 1\n")
    rc = procedure_main(["run", "--port", BENCH, "--yes", "--data-dir", str(tmp_path / "D"), "--limits", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and str(bad) in err and "[fit_rms] is not a measurement" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "D").exists()


def test_prompts_need_a_terminal_or_yes(tmp_path: Path):
    r = cli("procedure", "run", "--port", BENCH, "--data-dir", str(tmp_path))
    assert r.returncode == 2 and "operator prompts need a terminal" in r.stderr


def test_printed_limits_are_a_file_limits_accepts(tmp_path: Path, capsys):
    assert procedure_main(["limits"]) == 0
    f = tmp_path / "l.toml"
    f.write_text(capsys.readouterr().out)
    assert load_limits(f).table == load_limits().table


def test_the_mock_hand_exists_only_on_the_mock_path():
    assert mock_hand("/dev/ttyUSB0", "x") == ("/dev/ttyUSB0", None, None)
    assert mock_hand("socket://localhost:1", "x")[1] is None
    url, place, dev = mock_hand("mock://?preset=bench&seed=3&time_scale=0", "hand-test")
    try:
        assert url == "mock://?instance=hand-test" and place is not None
        place(10.0, -5.0)
        assert dev.truth()["source_yaw_deg"] == 10.0  # the mock's own API, not the wire
    finally:
        dev.stop()
    with pytest.raises(ValueError, match="no in-process mock named 'nope'"):
        mock_hand("mock://?instance=nope", "x")


def test_runs_show_names_a_missing_run(tmp_path: Path, capsys):
    os.makedirs(tmp_path / "records")
    Catalog(tmp_path).close()
    assert runs_main(["show", "nonesuch", "--data-dir", str(tmp_path)]) == 2
    assert "no run 'nonesuch'" in capsys.readouterr().err


# -------------------------------------------------------------------------------------------- the browser
@pytest.mark.browser
def test_dashboard_procedure_and_runs_tabs(tmp_path: Path):
    """The Procedure tab runs the phases with badges as they come; the Runs tab lists, opens and exports it."""
    from test_ui import _open, _start_ui, _stop  # the helpers of test_ui
    from test_ui import CHROMIUM, CHROMIUM_FLAGS

    if not Path(CHROMIUM).exists():
        pytest.skip(f"Debian chromium is not installed at {CHROMIUM}")
    sync_api = pytest.importorskip("playwright.sync_api")
    proc, url = _start_ui(tmp_path)
    try:
        with sync_api.sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = _open(b, url)
            page.get_by_text("Procedure", exact=True).first.click()
            page.get_by_role("button", name="Run procedure").click()
            page.locator("#seres-measurements .seres-badge").first.wait_for(timeout=60000)  # badges as they come
            page.get_by_text("Outcome").first.wait_for(timeout=120000)
            badges = page.locator("#seres-measurements .seres-badge").all_inner_texts()
            assert len(badges) >= 19 and set(badges) <= {"PASS", "INFO"}
            page.get_by_text("Runs", exact=True).first.click()
            page.get_by_role("button", name="Refresh").click()
            page.locator("#seres-runs[data-rows='1']").wait_for(timeout=10000)
            rid = page.locator("#seres-runs .seres-run td").first.inner_text()
            page.locator("xpath=//*[normalize-space(text())='Run id']/following::input[1]").fill(rid)
            page.get_by_role("button", name="Export CSV (into the data directory)").click()
            page.get_by_text("Wrote 5 CSV files").first.wait_for(timeout=20000)
            b.close()
    finally:
        _stop(proc)
    out = tmp_path / "data" / "exports" / rid
    assert sorted(f.name.split(rid + "-")[1] for f in out.glob("*.csv")) == [
        "measurements.csv", "sweep-pitch.csv", "sweep-raster.csv", "sweep-yaw.csv", "trials.csv"]
    rec = json.loads(next((tmp_path / "data" / "records").glob("*procedure*.json")).read_text())
    assert rec["outcome"] == "PASS" and rec["id"] == rid


def test_progress_is_plain_lines_off_a_terminal():
    import io

    from seres_hil.progress import PlainBar, SweepProgress, bar

    buf = io.StringIO()
    b = bar(10, "job", buf, every_s=0.0)
    assert isinstance(b, PlainBar)  # a StringIO is no terminal: no tqdm bar, no carriage returns
    for _ in range(10):
        b.update()
    b.close()
    lines = buf.getvalue().splitlines()
    assert "\r" not in buf.getvalue() and lines[-1].startswith("job: 10/10 it (100%)") and "ETA" in lines[0]
    buf = io.StringIO()
    sp = SweepProgress(3, buf, every_s=60.0)
    sp({"record": "start", "axis": "yaw"})
    for i in range(3):
        sp({"record": "point", "index": i})
    sp({"record": "stop", "status": "complete", "points": 3, "n_points": 3})
    assert buf.getvalue().splitlines() == [buf.getvalue().splitlines()[0], "complete: 3/3 points"]
    assert buf.getvalue().startswith("yaw sweep: 3/3 pt (100%)")


def test_resume_without_any_port_is_one_line_and_exit_2(tmp_path: Path, capsys, monkeypatch):
    """A record that names no port, no --port and no SERES_PORT: refused with one line, record unchanged."""
    monkeypatch.delenv("SERES_PORT", raising=False)
    rec = new_procedure_record(tmp_path, load_limits(), Options(raster=False, port=""), "ada", "s1")
    write_record(rec, tmp_path)
    path = record_path(tmp_path, rec["id"])
    before = path.read_bytes()
    rc = procedure_main(["resume", rec["id"], "--data-dir", str(tmp_path), "--yes"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no port" in err[0] and "--port" in err[0]
    assert path.read_bytes() == before


def test_a_failed_phase_is_one_line_naming_the_kept_record(tmp_path: Path, capsys):
    limits = load_limits()
    rec = new_procedure_record(tmp_path, limits, Options(raster=False, port=BENCH), "ada", "s1")

    def decline(text: str, action: dict) -> None:
        raise Declined("not now")

    url, _, dev = mock_hand(BENCH, "test-fail")
    try:
        with Module(url) as mod:
            rec = execute(rec, tmp_path, mod, decline, limits)
        assert rec["status"] == "paused" and rec["phases"][1]["status"] == "interrupted"
        run_dir = Path(rec["procedure"]["run_dir"])
        (run_dir / "yaw.jsonl").write_text("not json\n")  # a damaged sweep file
        rc = procedure_main(["resume", rec["id"], "--data-dir", str(tmp_path), "--port", url, "--yes"])
    finally:
        dev.stop()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "yaw.jsonl:1" in err[-1] and "kept" in err[-1] and f"procedure resume {rec['id']}" in err[-1]
    saved = read_record(record_path(tmp_path, rec["id"]))
    assert saved["status"] == "error" and saved["phases"][1]["status"] == "error"
