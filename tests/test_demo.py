"""``seres-hil demo``: the one-command demo, headless, as CI runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
METHODS = {"eim", "eim-lsq", "bayes-ring", "bayes-forward", "elfes"}


def run_demo(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "seres_hil", "demo", "--headless", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def demo_b_a() -> dict:
    """The paper's trial B-a: the beacon at (17°, 17°), cell (16, 16)."""
    r = run_demo("--json", "--seed", "1", "--source", "17,17")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, f"--json must print exactly one line, got {r.stdout!r}"
    return json.loads(lines[0])


def test_demo_json_has_every_method_and_the_truth(demo_b_a):
    d = demo_b_a
    assert d["ok"] is True and d["seed"] == 1
    assert d["truth"]["yaw_deg"] == 17.0 and d["truth"]["pitch_deg"] == 17.0 and d["truth"]["cell"] == [16, 16]
    assert "mock's truth" in d["truth"]["source"]
    assert set(d["methods"]) == METHODS
    for name, m in d["methods"].items():
        assert m["status"] in ("ok", "insufficient"), (name, m)
        if m["status"] == "ok":
            assert len(m["estimate_deg"]) == 2 and all(abs(v) <= 51 for v in m["estimate_deg"])
            assert m["error_deg"] is not None and m["error_cells"] is not None
    assert len(d["readings"]) == 4  # the paper's four sample cells


def test_demo_bayes_finds_the_beacon_within_a_few_cells(demo_b_a):
    bayes = demo_b_a["methods"]["bayes-ring"]
    assert bayes["status"] == "ok"
    assert bayes["error_cells"] <= 3, bayes  # the paper: within about 2 cells


def test_demo_calibration_is_sane(demo_b_a):
    cal = demo_b_a["calibration"]
    assert set(cal["axes"]) == {"yaw", "pitch"}
    for axis, a in cal["axes"].items():
        assert a["n_points"] == 101, axis  # −50°..+50° by 1°
        assert 0.3 < a["chi2_per_dof"] < 3.0, (axis, a)  # the fit explains the data down to the noise
        assert 15.0 < a["out_of_range_deg"] < 60.0, (axis, a)
    assert cal["saturation_counts"] > cal["floor_counts"] > 0
    link = demo_b_a["link"]
    assert link["crc_errors"] == 0 and link["lost_samples"] == 0


def test_demo_draws_a_reproducible_beacon_from_the_seed():
    a = json.loads(run_demo("--json", "--seed", "5").stdout)
    b = json.loads(run_demo("--json", "--seed", "5").stdout)
    assert a["truth"] == b["truth"] and a["methods"] == b["methods"]
    assert all(abs(a["truth"][k]) <= 40.0 for k in ("yaw_deg", "pitch_deg"))


def test_demo_text_output_and_usage_errors():
    r = run_demo("--seed", "2", "--source=-20,10")  # a leading minus needs the = form
    assert r.returncode == 0, r.stderr
    assert "mock's truth: beacon at (-20.0°, +10.0°)" in r.stdout and "bayes-ring" in r.stdout
    bad = run_demo("--source", "70,0")
    assert bad.returncode == 2 and "workspace" in bad.stderr
