"""Truncated or corrupt sweep, trial and calibration files: one clear line naming the file and the line, exit 2.

The one exception is a partial last line (a crash mid-write), which ``--resume`` and the readers tolerate
and report.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def cli(*args):
    return subprocess.run([sys.executable, "-m", "seres_hil", *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    d = tmp_path_factory.mktemp("sw")
    for axis in ("yaw", "pitch"):
        r = cli("sweep", "--port", "mock://?preset=ideal&seed=1&time_scale=0", "--axis", axis, "--step", "5",
                "--out", str(d / f"{axis}.jsonl"), "--no-progress")
        assert r.returncode == 0, r.stderr
    return d


def one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_sweep_file_with_wrong_type_value(sweeps, tmp_path):
    bad = tmp_path / "yaw.jsonl"
    lines = (sweeps / "yaw.jsonl").read_text().splitlines()
    rec = json.loads(lines[3])
    rec["yaw_offset"] = "twelve"
    lines[3] = json.dumps(rec)
    bad.write_text("\n".join(lines) + "\n")
    one_line_error(cli("calibrate", str(bad), str(sweeps / "pitch.jsonl"), "-o", str(tmp_path / "m.json")),
                   f"{bad}:4", "yaw_offset")


def test_sweep_file_with_wrong_header(sweeps, tmp_path):
    bad = tmp_path / "pitch.jsonl"
    lines = (sweeps / "pitch.jsonl").read_text().splitlines()
    bad.write_text("\n".join(lines[1:]) + "\n")  # the start record is gone
    one_line_error(cli("calibrate", str(sweeps / "yaw.jsonl"), str(bad), "-o", str(tmp_path / "m.json")),
                   f"{bad}:1", "start")


def test_sweep_file_corrupt_middle_line(sweeps, tmp_path):
    bad = tmp_path / "yaw.jsonl"
    lines = (sweeps / "yaw.jsonl").read_text().splitlines()
    lines[5] = lines[5][:20]
    bad.write_text("\n".join(lines) + "\n")
    one_line_error(cli("calibrate", str(bad), str(sweeps / "pitch.jsonl"), "-o", str(tmp_path / "m.json")),
                   f"{bad}:6", "invalid JSON")


def test_partial_last_line_is_tolerated_and_reported(sweeps, tmp_path):
    part = tmp_path / "yaw.jsonl"
    text = (sweeps / "yaw.jsonl").read_text()
    part.write_text(text[: text.rstrip("\n").rfind("\n") + 1] + text.rstrip("\n").splitlines()[-1][:15])
    r = cli("calibrate", str(part), str(sweeps / "pitch.jsonl"), "-o", str(tmp_path / "m.json"), "--json")
    assert r.returncode == 0, r.stderr
    assert any("partial" in w for w in json.loads(r.stdout)["warnings"])


def test_calibration_file_errors(sweeps, tmp_path):
    good = tmp_path / "model.json"
    assert cli("calibrate", str(sweeps / "yaw.jsonl"), str(sweeps / "pitch.jsonl"), "-o", str(good)).returncode == 0
    d = json.loads(good.read_text())
    cases = {
        "truncated.json": good.read_text()[:200],
        "schema.json": json.dumps({**d, "schema_version": 99}),
        "kind.json": json.dumps({**d, "kind": "something-else"}),
    }
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        one_line_error(cli("calibration", "show", str(tmp_path / name)), str(tmp_path / name))
    one_line_error(cli("calibration", "show", str(sweeps / "yaw.jsonl")), str(sweeps / "yaw.jsonl"))


def test_trials_log_errors(tmp_path):
    log = tmp_path / "trials.jsonl"
    log.write_text('{"record": "start", "kind": "trials", "schema": 1}\n{"record": "trial", "methods": {}}\n{oops\n'
                   '{"record": "trial", "methods": {}}\n')
    one_line_error(cli("trials", "table", str(log)), f"{log}:3", "invalid JSON")
    log.write_text('{"record": "start", "kind": "sweep", "schema": 1}\n')
    one_line_error(cli("trials", "table", str(log)), f"{log}:1", "expected a 'trials' file")


def test_trials_log_hand_edited_wrong_type(tmp_path):
    log = tmp_path / "trials.jsonl"
    log.write_text('{"record": "start", "kind": "trials", "schema": 1}\n{"record": "trial", "methods": "eim"}\n')
    one_line_error(cli("trials", "table", str(log)), f"{log}:2", "methods")
