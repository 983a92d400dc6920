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


# --- issue 16 part 5: say what is wrong first --------------------------------------------------------------
def test_truncated_sweep_says_incomplete_first(sweeps, tmp_path):
    lines = (sweeps / "yaw.jsonl").read_text().splitlines()
    n = json.loads(lines[0])["n_points"]
    short = tmp_path / "short.jsonl"
    short.write_text("\n".join(lines[:4]) + "\n")  # start + 3 points, no stop record: too few to fit
    r = cli("calibrate", str(short), str(sweeps / "pitch.jsonl"), "-o", str(tmp_path / "m.json"))
    one_line_error(r, f"{short}: incomplete: 3/{n} points, no stop record; then the fit")
    assert r.stderr.startswith(f"seres-hil calibrate: {short}: incomplete")
    half = tmp_path / "half.jsonl"
    half.write_text("\n".join(lines[:12]) + "\n")  # enough to fit: a warning, first thing on stderr
    r = cli("calibrate", str(half), str(sweeps / "pitch.jsonl"), "-o", str(tmp_path / "m.json"))
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines()[0] == f"warning: {half}: incomplete: 11/{n} points, no stop record; using the points it has"


def test_a_model_or_image_passed_as_a_sweep_is_named(sweeps, tmp_path):
    model, png = tmp_path / "model.json", tmp_path / "r.png"
    assert cli("calibrate", str(sweeps / "yaw.jsonl"), str(sweeps / "pitch.jsonl"), "-o", str(model), "--report",
               str(png)).returncode == 0
    one_line_error(cli("calibrate", str(model), str(sweeps / "pitch.jsonl"), "-o", str(tmp_path / "m2.json")),
                   f"{model}: is a calibration file", "not a JSON Lines data file")
    one_line_error(cli("export", str(png), "-o", "-"), f"{png}: is a PNG image")
    csv = tmp_path / "yaw.csv"
    assert cli("export", str(sweeps / "yaw.jsonl"), "-o", str(csv)).returncode == 0
    one_line_error(cli("calibrate", str(csv), str(sweeps / "pitch.jsonl"), "-o", str(tmp_path / "m3.json")),
                   f"{csv}: is a CSV")


def test_corrupt_last_line_resume_says_how_to_recover(tmp_path):
    out = tmp_path / "yaw.jsonl"
    port = "mock://?preset=ideal&seed=1&time_scale=0"
    r = cli("sweep", "--port", port, "--axis", "yaw", "--step", "5", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    out.write_text("\n".join(lines[:8] + ['{"record": "point", "index": 7, "samp\x00\x00\x00']) + "\n")  # torn, then a newline
    r = cli("sweep", "--port", port, "--resume", str(out), "--no-progress")
    one_line_error(r, f"{out}:9", "invalid JSON", f"sed -i '9d' {out}", "--resume")
    subprocess.run(["sed", "-i", "9d", str(out)], check=True)  # what the hint says
    r = cli("sweep", "--port", port, "--resume", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    recs = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["index"] for x in recs if x["record"] == "point"] == list(range(21)) and recs[-1]["status"] == "complete"
