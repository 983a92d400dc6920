"""`seres-hil sweep` end to end on the mock: files written as they go, dry runs, Ctrl-C, SIGKILL and --resume."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time

import pytest

from seres_hil.datafile import DataFileError, read_file, read_records

MOCK_URL = "mock://?preset=bench&source=0,0&seed=3&time_scale=0"


def sweep(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "seres_hil", "sweep", *args], capture_output=True, text=True,
                          timeout=timeout)


def points(path):
    return [r for r in read_records(path, tolerate_partial=True) if r["record"] == "point"]


def points_so_far(path) -> int:
    """Points in a file another process is writing: 0 until its start record is complete."""
    try:
        return len(points(path))
    except (DataFileError, FileNotFoundError):
        return 0


def test_yaw_sweep_file_and_csv(tmp_path):
    out = tmp_path / "yaw.jsonl"
    r = sweep("--port", MOCK_URL, "--axis", "yaw", "--out", str(out), "--samples", "4", "--csv", "--json",
              "--operator", "ada", "--notes", "bench 3")
    assert r.returncode == 0, r.stderr
    recs = read_records(out, kind="sweep")
    start, stop = recs[0], recs[-1]
    assert start["operator"] == "ada" and start["notes"] == "bench 3" and start["distance_cm"] == 30.0
    prov = start["provenance"]
    assert prov["protocol_version"] == 1 and prov["seed"] == 3 and prov["port"] == MOCK_URL and prov["date"]
    assert stop["record"] == "stop" and stop["status"] == "complete" and stop["points"] == 101
    pts = [r for r in recs if r["record"] == "point"]
    assert [p["index"] for p in pts] == list(range(101))
    for p in pts:
        assert len(p["samples"]) == 4 and p["face"] == 0
        assert p["yaw_offset"] == pytest.approx(0.0 - p["yaw"], abs=1e-3)
        assert abs(p["yaw"] - p["cmd_yaw"]) < 1.5
    peak = max(pts, key=lambda p: sum(p["samples"]))
    assert abs(peak["yaw_offset"]) < 4
    rows = list(csv.DictReader(ln for ln in open(out.with_suffix(".csv")) if not ln.startswith("#")))
    assert len(rows) == 101 and rows[50]["index"] == "50" and len(rows[50]["samples"].split()) == 4


def test_dry_run_counts_and_refuses_out_of_limits(tmp_path):
    r = sweep("--axis", "raster", "--out", str(tmp_path / "r.jsonl"), "--dry-run", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["points"] == 576 and d["expected_s"] > 0
    assert not (tmp_path / "r.jsonl").exists()
    r = sweep("--axis", "yaw", "--start", "-70", "--out", str(tmp_path / "y.jsonl"), "--dry-run")
    assert r.returncode == 2 and "outside the servo limits" in r.stderr
    slow = json.loads(sweep("--axis", "yaw", "--out", "x", "--dry-run", "--json", "--settle-ms", "200").stdout)
    fast = json.loads(sweep("--axis", "yaw", "--out", "x", "--dry-run", "--json", "--settle-ms", "0").stdout)
    assert slow["expected_s"] > fast["expected_s"] + 101 * 0.19


def test_refuses_to_overwrite_and_bad_port(tmp_path):
    out = tmp_path / "y.jsonl"
    out.write_text("keep me\n")
    r = sweep("--port", MOCK_URL, "--axis", "yaw", "--out", str(out))
    assert r.returncode == 2 and "exists" in r.stderr and out.read_text() == "keep me\n"
    r = sweep("--port", "/dev/ttyNOPE", "--axis", "yaw", "--out", str(tmp_path / "z.jsonl"))
    assert r.returncode == 2 and "cannot open port /dev/ttyNOPE" in r.stderr


def test_refuses_bad_files_and_plans_before_moving(tmp_path):
    r = sweep("--port", MOCK_URL, "--axis", "yaw", "--out", str(tmp_path))
    assert r.returncode == 2 and "is a directory" in r.stderr
    r = sweep("--port", MOCK_URL, "--axis", "yaw", "--out", str(tmp_path / "typo" / "y.jsonl"))
    assert r.returncode == 2 and "no such directory" in r.stderr and not (tmp_path / "typo").exists()
    r = sweep("--axis", "raster", "--cells", "30", "--out", str(tmp_path / "r.jsonl"), "--dry-run")
    assert r.returncode == 2 and "beyond the servo limits" in r.stderr  # not silently clamped onto ±50°
    r = sweep("--port", MOCK_URL, "--axis", "yaw", "--distance", "-3", "--out", str(tmp_path / "d.jsonl"))
    assert r.returncode == 2 and "--distance" in r.stderr and not (tmp_path / "d.jsonl").exists()


def test_resume_keeps_the_files_plan_and_export_to_stdout(tmp_path):
    out = tmp_path / "y.jsonl"
    r = sweep("--port", MOCK_URL, "--axis", "yaw", "--out", str(out), "--step", "10", "--no-progress")
    assert r.returncode == 0 and "complete, 11/11 points" in r.stderr
    before = out.read_text()
    r = sweep("--port", MOCK_URL, "--axis", "yaw", "--resume", str(out), "--samples", "2")
    assert r.returncode == 2 and "--samples 2 differs from the file being resumed (8)" in r.stderr
    r = sweep("--port", MOCK_URL, "--axis", "yaw", "--resume", str(out), "--step", "10")  # the same: fine
    assert r.returncode == 0 and out.read_text() == before
    r = sweep("--port", MOCK_URL, "--resume", str(out))  # the axis is in the file
    assert r.returncode == 0 and "already complete (11 points)" in r.stderr
    r = sweep("--port", MOCK_URL, "--out", str(tmp_path / "n.jsonl"))
    assert r.returncode == 2 and "--axis yaw|pitch|raster is required" in r.stderr
    r = subprocess.run([sys.executable, "-m", "seres_hil", "export", str(out), "-o", "-"], capture_output=True,
                       text=True, timeout=60)
    rows = list(csv.DictReader(ln for ln in r.stdout.splitlines() if not ln.startswith("#")))
    assert r.returncode == 0 and len(rows) == 11 and not (tmp_path / "-").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "sigkill"])
def test_interrupt_then_resume_completes_without_duplicates(tmp_path, mock_factory, sig):
    mock = mock_factory("--preset", "bench", "--seed", "5", "--time-scale", "1")  # real time: ~50 ms a point
    out = tmp_path / "pitch.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "sweep", "--port", mock.port, "--axis", "pitch",
                             "--out", str(out), "--samples", "2", "--settle-ms", "40", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and proc.poll() is None and points_so_far(out) < 10:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()[1]  # still sweeping
        proc.send_signal(sig)
        proc.wait(20)
    finally:
        if proc.poll() is None:  # never leave a client holding the pty (a new mock may get its number)
            proc.kill()
            proc.wait()
    got = points(out)
    assert 10 <= len(got) < 101
    assert [p["index"] for p in got] == list(range(len(got)))
    res = read_file(out, tolerate_partial=True)
    if sig == signal.SIGINT:
        assert proc.returncode == 1
        assert res.records[-1]["record"] == "stop" and res.records[-1]["status"] == "interrupted"
        assert res.partial_line is None
    resume = [sys.executable, "-m", "seres_hil", "sweep", "--port", mock.port, "--axis", "pitch", "--resume", str(out),
              "--json"]
    if sig == signal.SIGKILL:
        # the killed host left the module streaming: the handshake sees it, changes nothing and says so
        before = out.read_bytes()
        r = subprocess.run(resume, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "still running a sweep" in r.stderr and "--take-over" in r.stderr
        assert out.read_bytes() == before
        resume.append("--take-over")
    r = subprocess.run(resume, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    if sig == signal.SIGINT:
        assert "aborting it" not in r.stderr  # Ctrl-C parked the module: nothing left to take over
    final = points(out)
    assert [p["index"] for p in final] == list(range(101))  # none lost, none duplicated, in order
    assert read_records(out)[-1]["status"] == "complete"
    cmd = [p["cmd_pitch"] for p in final]
    assert cmd == [float(v) for v in range(-50, 51)]  # each index at its own planned pose ...
    assert all(abs(p["pitch"] - p["cmd_pitch"]) < 1.5 for p in final)  # ... and really measured there
