"""The active localizer: geometry, model error, the information-gain policy, the sequential belief, and
``seres-hil locate`` / ``trial --plan adaptive`` on the mock."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from lobe_model import LobeModel

from calibration.geometry import detector_offsets, flat_offsets
from calibration.model_error import ModelError, fit_model_error
from seres_hil.cli import main as cli_main
from seres_hil.grid import Grid
from seres_hil.localize.active import ActivePolicy, candidate_poses, expected_gain, fine_grid
from seres_hil.localize.sequential import Belief, summarize


# ---------------------------------------------------------------- geometry
def test_detector_offsets_are_the_true_angle_and_flat_near_the_axis():
    rng = np.random.default_rng(0)
    py, pp, by, bp = rng.uniform(-50, 50, (4, 500))
    dy, dp = detector_offsets(py, pp, by, bp)
    # the offset's length is the great-circle angle between the detector axis and the beacon
    r = np.radians
    cosang = np.sin(r(pp)) * np.sin(r(bp)) + np.cos(r(pp)) * np.cos(r(bp)) * np.cos(r(by - py))
    assert np.allclose(np.hypot(dy, dp), np.degrees(np.arccos(np.clip(cosang, -1, 1))), atol=1e-9)
    # near the axis it is the flat difference
    sy, sp = detector_offsets(10.0, 0.0, 10.5, 0.4)
    assert abs(sy - 0.5) < 1e-3 and abs(sp - 0.4) < 1e-3


def test_flat_offsets_are_wrong_away_from_the_equator():
    """The audit's case: at pose (8.4°, -25.2°) the flat offsets are degrees off inside the detection range."""
    fy, fp = flat_offsets(8.4, -25.2, 8.4 + 20.0, -25.2 - 10.0)
    dy, dp = detector_offsets(8.4, -25.2, 8.4 + 20.0, -25.2 - 10.0)
    assert math.hypot(dy - fy, dp - fp) > 3.0
    assert abs(dy) < abs(fy)  # yaw differences shrink about as cos(pitch)


# ---------------------------------------------------------------- model error
def test_model_error_fit_recovers_a_known_error():
    rng = np.random.default_rng(1)
    mean = rng.uniform(2, 120, 4000)
    n = np.full(mean.shape, 8)
    sigma = np.full(mean.shape, 2.0)
    true_sd = np.where(mean > 40, 1.5, 0.5)
    err = rng.normal(0, np.sqrt(true_sd**2 + sigma**2 / n))
    me = fit_model_error(mean, n, err, sigma, floor=2.0)
    assert me.sd(10.0, 2.0) == pytest.approx(0.5, abs=0.15)
    assert me.sd(100.0, 2.0) == pytest.approx(1.5, abs=0.2)
    again = ModelError.from_dict(me.to_dict())
    assert again == me
    with pytest.raises(ValueError):
        ModelError.from_dict({"mu_above_floor_counts": [0, 1], "sd_counts": [-1, 0]})


# ---------------------------------------------------------------- policy
@pytest.fixture(scope="module")
def lobe_policy():
    return ActivePolicy(LobeModel(ay=30.0, ap=25.0, peak=120.0), samples=8)


def test_candidates_cover_the_limits():
    c = candidate_poses()
    assert c.shape == (441, 2) and c.min() == -50 and c.max() == 50


def test_gain_tells_two_cells_apart_only_where_they_look_different(lobe_policy):
    pol = lobe_policy
    g = pol.grid
    b = np.zeros(g.shape)
    a_cell, b_cell = g.deg_to_cell(-30.0, 0.0), g.deg_to_cell(30.0, 0.0)
    b[a_cell], b[b_cell] = 0.5, 0.5
    gains = expected_gain(pol, b, 0.0)
    assert np.all(gains > -1e-5) and np.all(gains <= math.log(2) + 1e-5)  # float32 quadrature
    best = pol.candidates[int(np.argmax(gains))]
    assert gains.max() == pytest.approx(math.log(2), abs=0.02)  # one bit: which of the two
    # the best pose sees one beacon and not the other; a pose far from both learns nothing
    assert min(np.hypot(*(best - (-30.0, 0.0))), np.hypot(*(best - (30.0, 0.0)))) < 30
    far = int(np.argmin(np.hypot(pol.candidates[:, 0], pol.candidates[:, 1] - 50.0) + 1e3 * (pol.candidates[:, 1] < 50)))
    assert gains[far] < 0.05


def test_first_choice_is_the_uniform_prior_choice_and_deterministic(lobe_policy):
    pol = lobe_policy
    i1, g1 = pol.first_choice
    i2, g2 = pol.choose(np.exp(Belief(pol.grid).log_cells), float(Belief(pol.grid).p_none))
    assert i1 == i2 and np.allclose(g1, g2)


# ---------------------------------------------------------------- belief
def test_dark_readings_raise_no_beacon_and_name_no_cell():
    m = LobeModel(ay=30.0, ap=25.0, peak=120.0)
    bel = Belief(fine_grid())
    for pose in candidate_poses(step_deg=25.0):
        bel.update(m, pose, np.asarray(m.base), 8)  # nothing seen anywhere
    res = summarize(bel.cells, float(bel.p_none), bel.grid)
    assert res["status"] == "not-found" and res["peak_cell"] is None and res["estimate_deg"] is None


def test_bright_readings_localize_with_a_small_region():
    m = LobeModel(ay=30.0, ap=25.0, peak=120.0)
    src = (12.0, -7.0)
    bel = Belief(fine_grid())
    for pose in ((0.0, 0.0), (20.0, -20.0), (20.0, 10.0), (0.0, -20.0)):
        dy, dp = detector_offsets(pose[0], pose[1], *src)
        bel.update(m, pose, np.asarray(m.brightness(dy, dp)), 8)
    res = summarize(bel.cells, float(bel.p_none), bel.grid)
    assert res["status"] == "localized"
    assert np.hypot(*(np.array(res["estimate_deg"]) - src)) < 1.5
    assert tuple(res["peak_cell"]) == Grid().deg_to_cell(*src)
    assert res["credible90"]["area_deg2"] < 20 and len(res["credible90"]["polygon"]) >= 3


def test_belief_refuses_bad_readings():
    bel = Belief(fine_grid())
    with pytest.raises(ValueError, match="reading"):
        bel.update(LobeModel(), (0.0, 0.0), np.asarray(float("nan")), 8)


# ---------------------------------------------------------------- CLI on the mock
@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    from seres_hil.evaluate import calibrate_on_mock

    path = tmp_path_factory.mktemp("active") / "model.json"
    calibrate_on_mock("bench", None, 1001, True).save(path)
    return path


def test_locate_done_when(model_file, capsys):
    url = "mock://?preset=bench&source=-40,35&seed=4&time_scale=0"
    assert cli_main(["locate", "--model", str(model_file), "--port", url, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in ("status", "peak_cell", "estimate_deg", "p_peak", "readings_used", "credible90"):
        assert key in res
    assert res["status"] == "localized"
    tc = Grid().deg_to_cell(-40.0, 35.0)
    assert max(abs(res["peak_cell"][0] - tc[0]), abs(res["peak_cell"][1] - tc[1])) <= 1
    assert res["credible90"]["area_deg2"] > 0 and len(res["credible90"]["polygon"]) >= 3
    assert res["readings_used"] <= 12


def test_locate_without_a_beacon_is_not_found(model_file, capsys):
    url = "mock://?preset=bench&source=none&seed=4&time_scale=0"
    assert cli_main(["locate", "--model", str(model_file), "--port", url, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["status"] == "not-found" and res["peak_cell"] is None and res["estimate_deg"] is None


def test_trial_plan_adaptive_logs_a_trial_the_tables_read(model_file, tmp_path, capsys):
    log = tmp_path / "trials.jsonl"
    url = "mock://?preset=bench&source=17,17&seed=2&time_scale=0"
    rc = cli_main(["trial", "--plan", "adaptive", "--model", str(model_file), "--port", url, "--truth", "17,17",
                   "--log", str(log), "--name", "A-1", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["verdict"] == "PASS"
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    steps = [r for r in recs if r["record"] == "step"]
    assert len(steps) == res["readings_used"]
    assert all({"cmd", "pose", "counts", "samples", "expected_gain_nats", "posterior"} <= set(s) for s in steps)
    assert cli_main(["trials", "table", str(log), "--json"]) == 0
    t2 = json.loads(capsys.readouterr().out)["table2"]
    assert t2 and t2[0]["method"] == "adaptive" and t2[0]["peak_cell"] == [16, 16]


# ---------------------------------------------------------------- evaluate
def test_evaluate_adaptive_and_no_beacon(model_file, tmp_path, capsys):
    png = tmp_path / "errors.png"
    rc = cli_main(["evaluate", "--plan", "adaptive", "--trials", "40", "--model", str(model_file), "--max-readings",
                   "8", "--plot", str(png), "--json", "-q"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    ad = res["methods"]["adaptive"]
    for key in ("p90_cells", "readings_mean", "readings_p90", "credible90_coverage", "median_deg", "p90_deg"):
        assert key in ad
    assert ad["p90_cells"] <= 1 and ad["readings_p90"] <= 8
    assert res["methods"]["bayes-forward"]["plan"] == "paper"  # the paper plan beside it
    assert png.stat().st_size > 10_000
    rc = cli_main(["evaluate", "--plan", "adaptive", "--beacons", "0", "--trials", "20", "--model", str(model_file),
                   "--json", "-q"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["methods"]["adaptive"]["not_found_rate"] == 1.0
    assert res["methods"]["bayes-forward"]["not_found_rate"] == 1.0  # no reading lit its map: no cell named
