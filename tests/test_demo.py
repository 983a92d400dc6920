"""``seres-hil demo``: the one-command demo, headless, as CI runs it: the paper's plan, then the adaptive trial
on the same beacon, both with verdicts; the default seed is fixed, so a first run is reproducible."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
METHODS = {"eim", "eim-lsq", "bayes-ring", "bayes-forward", "elfes"}
DEFAULT_SEED = 1
DEFAULT_TRUTH = (17.3, -6.1)  # the beacon drawn from the default seed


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


def test_demo_runs_the_adaptive_trial_on_the_same_beacon_with_verdicts(demo_b_a):
    d = demo_b_a
    ad = d["adaptive"]
    assert ad["status"] == "localized" and ad["verdict"] == "PASS", ad  # the issue: within one cell
    assert ad["truth_deg"] == [17.0, 17.0] and ad["error_cells"] <= 1 and ad["error_deg"] < 4.2
    assert 1 <= ad["readings_used"] == len(ad["steps"]) <= 12
    assert ad["credible90"]["area_deg2"] <= 4.2 ** 2 and ad["credible90"]["polygon"]
    assert "nothing measured yet" in ad["steps"][0]["why"]
    assert all(st["why"].startswith("pose (") and "expected gain" in st["why"] for st in ad["steps"])
    assert d["verdicts"]["adaptive"] == "PASS"
    assert d["verdicts"]["paper"] == {m: v["verdict"] for m, v in d["methods"].items()}
    assert set(d["verdicts"]["paper"].values()) <= {"PASS", "MARGINAL", "FAIL"}
    assert d["calibration"]["raster_points"] == 576  # the model the adaptive plan needs (see --no-raster)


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
    a = json.loads(run_demo("--json", "--seed", "5", "--no-raster").stdout)
    b = json.loads(run_demo("--json", "--seed", "5", "--no-raster").stdout)
    assert a["truth"] == b["truth"] and a["methods"] == b["methods"] and a["adaptive"] == b["adaptive"]
    assert all(abs(a["truth"][k]) <= 40.0 for k in ("yaw_deg", "pitch_deg"))
    assert a["truth"]["yaw_deg"] != DEFAULT_TRUTH[0] or a["truth"]["pitch_deg"] != DEFAULT_TRUTH[1]


def _lines(r: subprocess.CompletedProcess) -> list[str]:
    assert r.returncode == 0, r.stderr
    return [ln for ln in r.stdout.splitlines() if not ln.startswith("took ")]


def test_demo_default_seed_is_fixed_and_shows_both_plans_with_verdicts():
    first, second = _lines(run_demo()), _lines(run_demo())
    assert first == second  # a first run is reproducible: same beacon, readings, estimates and verdicts
    out = "\n".join(first)
    assert out.startswith(f"mock's truth: beacon at ({DEFAULT_TRUTH[0]:+.1f}°, {DEFAULT_TRUTH[1]:+.1f}°)")
    assert f"(seed {DEFAULT_SEED})" in first[0]
    assert "paper's plan: 4 fixed readings at (+0.0°, +0.0°)" in out and "adaptive plan:" in out
    rows = {ln.split()[0]: ln.split() for ln in first if ln.split() and ln.split()[0] in METHODS | {"adaptive"}}
    assert set(rows) == METHODS | {"adaptive"}
    assert all(r[-1] in ("PASS", "MARGINAL", "FAIL") for m, r in rows.items() if m != "adaptive")
    assert rows["adaptive"][1] == "localized" and "PASS" in rows["adaptive"]
    verdicts = [ln for ln in first if ln.startswith("verdicts: ")]
    assert len(verdicts) == 1 and "paper's plan (4 readings): eim " in verdicts[0] and "adaptive (" in verdicts[0]
    steps = [ln for ln in first if re.match(r"\s+\d+\. pose \(", ln) and "expected gain" in ln]
    assert len(steps) >= 2


def test_demo_text_output_and_usage_errors():
    r = run_demo("--seed", "2", "--source=-20,10", "--no-raster")  # a leading minus needs the = form
    assert r.returncode == 0, r.stderr
    assert "mock's truth: beacon at (-20.0°, +10.0°)" in r.stdout and "bayes-ring" in r.stdout
    assert "adaptive plan:" in r.stdout and "verdicts: paper's plan" in r.stdout
    bad = run_demo("--source", "70,0")
    assert bad.returncode == 2 and "workspace" in bad.stderr
    bad = run_demo("--max-readings", "0")
    assert bad.returncode == 2 and "--max-readings 0 is outside 1..100" in bad.stderr
