"""``seres-hil sweep --resume``: by index and pose, a missing stop record, a torn start record, and SIGKILL
at random points, many times over."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time

from seres_hil.datafile import DataFileError, read_records

from pose_check import worst_z

MOCK = "mock://?preset=bench&seed=8&time_scale=0"
STEP10 = ["--axis", "yaw", "--step", "10", "--samples", "4"]


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "seres_hil", "sweep", *args], capture_output=True, text=True,
                          timeout=timeout)


def points(path) -> list[dict]:
    return [r for r in read_records(path, tolerate_partial=True) if r["record"] == "point"]


def lines(path) -> list[dict]:
    return [json.loads(s) for s in path.read_text().splitlines()]


def write(path, recs: list[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))


def test_resume_matches_by_index_and_pose_so_a_corrupted_index_hides_no_point(tmp_path):
    out = tmp_path / "y.jsonl"
    assert cli("--port", MOCK, *STEP10, "--out", str(out)).returncode == 0
    recs = lines(out)
    # point 3 (at -20°) was written with index 5 (whose pose is 0°), and the run never finished
    recs[1 + 3]["index"] = 5
    write(out, recs[:-1])
    r = cli("--port", MOCK, "--resume", str(out))
    assert r.returncode == 0, r.stderr
    assert "10/11 points recorded" in r.stderr and "do not match the plan at their index" in r.stderr
    final = points(out)
    at_pose = {p["index"]: p for p in final if abs(p["cmd_yaw"] - (-50 + 10 * p["index"])) < 1e-9}
    assert sorted(at_pose) == list(range(11))  # every index recorded at its own pose
    assert at_pose[3]["cmd_yaw"] == -20.0 and abs(at_pose[3]["yaw"] + 20.0) < 1.5
    assert read_records(out)[-1]["status"] == "complete"


def test_a_file_killed_just_before_its_stop_record_gets_one_on_resume(tmp_path):
    out = tmp_path / "y.jsonl"
    assert cli("--port", MOCK, *STEP10, "--out", str(out)).returncode == 0
    recs = lines(out)
    write(out, recs[:-1])  # every point, no stop record
    r = cli("--port", MOCK, "--resume", str(out))
    assert r.returncode == 0 and "added the missing stop record" in r.stderr, r.stderr
    after = lines(out)
    assert after[:-1] == recs[:-1] and after[-1]["record"] == "stop" and after[-1]["status"] == "complete"
    assert after[-1]["points"] == 11
    r = cli("--port", MOCK, "--resume", str(out))
    assert r.returncode == 0 and "already complete" in r.stderr and lines(out) == after


def test_a_torn_start_record_blocks_neither_resume_nor_a_fresh_out(tmp_path):
    torn = '{"record":"start","kind":"sweep","schema":1,"axis":"yaw","beac'
    out = tmp_path / "y.jsonl"
    out.write_text(torn)
    r = cli("--port", MOCK, "--resume", str(out))  # the file cannot say what sweep it was
    assert r.returncode == 2 and "start record is torn" in r.stderr and "--axis" in r.stderr
    assert out.read_text() == torn
    r = cli("--port", MOCK, "--resume", str(out), *STEP10)
    assert r.returncode == 0 and "torn start record" in r.stderr, r.stderr
    assert [p["index"] for p in points(out)] == list(range(11)) and read_records(out)[-1]["status"] == "complete"
    other = tmp_path / "p.jsonl"
    other.write_text(torn)
    r = cli("--port", MOCK, "--out", str(other), *STEP10)
    assert r.returncode == 0, r.stderr
    assert read_records(other)[0]["record"] == "start" and len(points(other)) == 11


def _count(path) -> int:
    try:
        return len(points(path))
    except (DataFileError, FileNotFoundError):
        return 0


def test_sigkill_at_random_points_many_times_then_resume_completes_exactly_once(tmp_path, mock_factory):
    # a real-time mock on a pty, so that kills land anywhere: at start, mid-point, mid-write, near the end
    mock = mock_factory("--preset", "bench", "--seed", "9", "--time-scale", "1")
    out = tmp_path / "y.jsonl"
    plan = ["--axis", "yaw", "--step", "2", "--samples", "2", "--settle-ms", "25"]  # 51 points, ~1.5 s
    rng = random.Random(17)
    kills = 0
    for _ in range(8):
        started = out.exists() and out.stat().st_size > 0
        args = ["--resume", str(out)] if started else ["--out", str(out)]
        proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "sweep", "--port", mock.port, *args, *plan,
                                 "--take-over", "--no-progress"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            before = _count(out)
            deadline = time.monotonic() + 30  # wait for the run to get going (python starts slowly here)
            while proc.poll() is None and time.monotonic() < deadline and _count(out) <= before and not (
                    not started and out.exists()):
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.6))
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
                kills += 1
            proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if proc.returncode not in (0, -signal.SIGKILL):
            raise AssertionError(proc.stderr.read() if proc.stderr else proc.returncode)
        if proc.stderr:
            proc.stderr.close()
    assert kills >= 4
    r = cli("--port", mock.port, "--resume", str(out), *plan, "--take-over", timeout=120)
    assert r.returncode == 0, r.stderr
    pts = points(out)
    assert [p["index"] for p in pts] == list(range(51))  # none lost, none twice, in order
    assert [p["cmd_yaw"] for p in pts] == [float(v) for v in range(-50, 51, 2)]
    assert worst_z(pts)[0] <= 6  # and each measured at its own pose
    assert read_records(out)[-1]["status"] == "complete"
