"""Replicating the paper's findings on the simulated module (issue: Localization, "Replicate the paper").

The Monte Carlo runs calibrate on the mock through the real sweep path, then batch the trials; Trial B-a
and B-b/B-c run through the real trial path (Module, measure, apply_methods) on ``mock://``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from seres_hil.evaluate import evaluate
from seres_hil.grid import Grid
from seres_hil.link import Module
from seres_hil.runner import RunSetup
from seres_hil.session import calibrate_on_module
from seres_hil.trials import apply_methods, measure, paper_plan

GRID = Grid()


def test_ideal_eim_is_within_2_degrees_in_range():
    # the paper's simulation: regular curves, perfect measurements, the beacon where the triangle sees it
    res = evaluate("ideal", trials=300, seed=1, methods=["eim", "eim-lsq"], source_range=15.0)
    assert res["methods"]["eim"]["median_deg"] <= 2.0
    assert res["methods"]["eim"]["insufficient"] < 0.05
    assert res["methods"]["eim-lsq"]["median_deg"] <= 2.0


def test_bench_pattern_eim_erratic_bayes_and_elfes_close():
    res = evaluate("bench", trials=400, seed=2, methods=["eim", "bayes-ring", "bayes-forward", "elfes"])
    sim, est, m = res["_sim"], res["_est"], res["methods"]
    # EIM is erratic on the bench: "usually greater than ±10°", with trials tens of degrees off
    assert m["eim"]["median_deg"] > 10.0 and m["eim"]["p90_deg"] > 30.0
    # Bayes lands within 2 cells for beacons inside the region the plan samples
    ys, ps = zip(*paper_plan(GRID))
    inside = ((sim.sources[:, 0] >= min(ys)) & (sim.sources[:, 0] <= max(ys))
              & (sim.sources[:, 1] >= min(ps)) & (sim.sources[:, 1] <= max(ps)))
    assert inside.sum() > 30
    for name in ("bayes-ring", "bayes-forward"):
        within2 = (est[name]["err_cells"][inside] <= 2).mean()
        assert within2 >= 0.7, (name, within2)
    # Elfes, its reading probability the single-reading posterior (issue 13; scaled to a maximum of 1 it
    # tied the peak in every trial and looked "unconverged"), lands about as often as Bayes
    elfes_within2 = (est["elfes"]["err_cells"][inside] <= 2).mean()
    assert elfes_within2 >= 0.6


@pytest.fixture(scope="module")
def far_model():
    """A model calibrated on the bench mock at 60 cm, where the paper's Trial B-a situation arises."""
    with Module("mock://?preset=bench&seed=21&time_scale=0&distance=60") as mod, tempfile.TemporaryDirectory() as d:
        return calibrate_on_module(mod, Path(d), RunSetup(distance_cm=60.0)).result.model


def test_trial_b_a_converges_on_the_fourth_reading(far_model):
    src = GRID.cell_to_deg(16, 16)
    with Module(f"mock://?preset=bench&seed=22&time_scale=0&distance=60&source={src[0]},{src[1]}") as mod:
        readings = measure(mod, paper_plan(GRID), samples=8)
    counts = readings.counts
    assert (counts[:3] <= far_model.floor_counts).all(), counts  # the first three readings see nothing
    assert counts[3] > far_model.floor_counts
    res = apply_methods(readings, far_model, ["bayes-ring", "bayes-forward"], GRID)
    for name, r in res.items():
        peak = np.array(r.peak_cells[-1])
        assert np.abs(peak - (16, 16)).max() <= 2, (name, peak)
        # and not before: the fourth reading is what concentrates the belief (its peak rises several-fold)
        assert r.beliefs[3].max() > 3 * r.beliefs[2].max(), (name, r.beliefs[2].max(), r.beliefs[3].max())


def test_halving_ring_sigma_sharpens_the_peak(far_model):
    with Module("mock://?preset=bench&seed=23&time_scale=0&distance=60&source=0,0") as mod:
        readings = measure(mod, paper_plan(GRID), samples=8)
    sig = 6.0
    wide = apply_methods(readings, far_model, ["bayes-ring"], GRID, {"bayes-ring": {"sigma_deg": sig}})["bayes-ring"]
    sharp = apply_methods(readings, far_model, ["bayes-ring"], GRID, {"bayes-ring": {"sigma_deg": sig / 2}})["bayes-ring"]
    assert sharp.belief.max() > wide.belief.max()  # B-b (half σ) is higher and tighter than B-c
    assert sharp.credible_cells < wide.credible_cells


def test_evaluate_cli_json(tmp_path):
    r = subprocess.run([sys.executable, "-m", "seres_hil", "evaluate", "--preset", "ideal", "--trials", "50",
                        "--methods", "eim,bayes-ring", "--plot", str(tmp_path / "e.png"), "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert set(d["methods"]) == {"eim", "bayes-ring"}
    for v in d["methods"].values():
        assert set(v) >= {"median_deg", "p90_deg", "median_cells", "within_1_cell", "within_2_cells", "insufficient"}
    assert (tmp_path / "e.png").stat().st_size > 10_000
    r = subprocess.run([sys.executable, "-m", "seres_hil", "evaluate", "--methods", "magic"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "unknown method 'magic'" in r.stderr


def test_evaluate_bad_input_names_the_thing_at_fault(tmp_path):
    def ev(*args):
        return subprocess.run([sys.executable, "-m", "seres_hil", "evaluate", "--trials", "5", *args],
                              capture_output=True, text=True, timeout=60)

    r = ev("--seed", "-1")
    assert r.returncode == 2 and "argument --seed: must be ≥ 0" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "model.json"
    bad.write_text("{}\n")
    r = ev("--response-table", str(bad))
    assert r.returncode == 2 and f"{bad}: response table needs columns" in r.stderr and "port" not in r.stderr
