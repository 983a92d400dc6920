"""`seres-hil trial` and `seres-hil trials table` end to end on the mock."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from seres_hil.datafile import read_records


def cli(*args):
    return subprocess.run([sys.executable, "-m", "seres_hil", *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    for axis in ("yaw", "pitch"):
        r = cli("sweep", "--port", "mock://?preset=bench&seed=4&time_scale=0", "--axis", axis,
                "--out", str(d / f"{axis}.jsonl"), "--no-progress")
        assert r.returncode == 0, r.stderr
    r = cli("calibrate", str(d / "yaw.jsonl"), str(d / "pitch.jsonl"), "-o", str(d / "model.json"))
    assert r.returncode == 0, r.stderr
    return d / "model.json"


def test_trial_all_methods_json_and_log(model, tmp_path):
    log = tmp_path / "trials.jsonl"
    url = "mock://?preset=bench&seed=5&time_scale=0&source=8.4,8.4"
    r = cli("trial", "--port", url, "--model", str(model), "--method", "all", "--truth", "8.4,8.4",
            "--log", str(log), "--name", "T-1", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["truth_cell"] == [14, 14]
    assert set(d["methods"]) == {"eim", "eim-lsq", "bayes-ring", "bayes-forward", "elfes"}
    for name in ("bayes-ring", "bayes-forward"):
        m = d["methods"][name]
        assert m["status"] == "ok" and m["error_cells"] <= 2 and len(m["peak_cell"]) == 2
        assert m["verdict"] == ("PASS" if m["error_cells"] <= 1 else "MARGINAL")
    eim = d["methods"]["eim"]
    assert eim["status"] in ("ok", "insufficient")
    assert (eim["estimate_deg"] is None) == (eim["status"] == "insufficient")
    recs = read_records(log, kind="trials")
    trial = recs[-1]
    assert trial["name"] == "T-1" and len(trial["readings"]) == 4
    assert len(trial["details"]["bayes-ring"]["beliefs"]) == 4  # the belief after every reading
    assert len(trial["details"]["eim"]["ellipses"]) == 3
    # a second trial appends to the same log; the table shows both
    r = cli("trial", "--port", "mock://?preset=bench&seed=6&time_scale=0&source=-8.4,0", "--model", str(model),
            "--method", "bayes-ring,eim", "--truth", "-8.4,0", "--log", str(log), "--name", "T-2")
    assert r.returncode == 0, r.stderr  # a negative yaw needs no "--truth=" form
    assert read_records(log, kind="trials")[-1]["truth_deg"] == [-8.4, 0.0]
    t = cli("trials", "table", str(log), "--json")
    tables = json.loads(t.stdout)
    assert [row["trial"] for row in tables["table2"] if row["method"] == "bayes-ring"] == ["T-1", "T-2"]
    text = cli("trials", "table", str(log)).stdout
    assert "Table 1" in text and "Table 2" in text and "T-2" in text


def test_negative_pose_values_join_their_option():
    from seres_hil.argtypes import join_negative_pairs

    assert join_negative_pairs(["trial", "--truth", "-30,25", "--json"]) == ["trial", "--truth=-30,25", "--json"]
    assert join_negative_pairs(["--source", "-.5,-2.5e"]) == ["--source", "-.5,-2.5e"]  # not a pose: left alone
    assert join_negative_pairs(["move", "-30", "20"]) == ["move", "-30", "20"]
    assert join_negative_pairs(["--truth=-30,25"]) == ["--truth=-30,25"]


def test_trial_exit_code_says_every_verdict_failed(model, tmp_path):
    url = "mock://?preset=bench&seed=5&time_scale=0&source=8.4,8.4"
    r = cli("trial", "--port", url, "--model", str(model), "--method", "bayes-ring", "--truth", "-40,-40")
    assert r.returncode == 1 and "FAIL" in r.stdout  # the truth the operator gave is far from the beacon
    r = cli("trial", "--port", url, "--model", str(model), "--method", "bayes-ring", "--truth", "8.4,8.4")
    assert r.returncode == 0, r.stderr
    r = cli("trial", "--port", url, "--model", str(model), "--log", str(tmp_path / "no" / "t.jsonl"))
    assert r.returncode == 2 and "no such directory" in r.stderr
    r = cli("trial", "--port", url, "--model", str(model), "--oor", "0,10")
    assert r.returncode == 2 and "--oor" in r.stderr


def test_trial_bad_input(model, tmp_path):
    r = cli("trial", "--port", "mock://?preset=bench&time_scale=0", "--model", str(model), "--method", "magic")
    assert r.returncode == 2 and "unknown method 'magic'" in r.stderr
    r = cli("trial", "--port", "mock://?preset=bench&time_scale=0", "--model", str(model), "--truth", "70,0")
    assert r.returncode == 2 and "outside the ±50° workspace" in r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    r = cli("trial", "--port", "mock://?preset=bench&time_scale=0", "--model", str(bad))
    assert r.returncode == 2 and str(bad) in r.stderr
    log = tmp_path / "notalog.jsonl"
    log.write_text('{"record": "start", "kind": "sweep", "schema": 1}\n')
    r = cli("trial", "--port", "mock://?preset=bench&time_scale=0", "--model", str(model), "--log", str(log))
    assert r.returncode == 2 and "expected a 'trials' file" in r.stderr
    assert log.read_text().count("\n") == 1  # nothing appended to the wrong file
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"poses": [[0, 0], [80, 0]]}))
    r = cli("trial", "--port", "mock://?preset=bench&time_scale=0", "--model", str(model), "--plan", str(plan))
    assert r.returncode == 2 and "outside the servo limits" in r.stderr
