"""Range-aware localization: the issue's done-when on the mock, the range summary, the policy counts
range information, and evaluate --distance-range."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from seres_hil.cli import main as cli_main
from seres_hil.grid import Grid


@pytest.fixture(scope="module")
def set_file(tmp_path_factory):
    """Models at 20, 30, 45 and 60 cm calibrated on the bench mock (sweeps both ways and a raster at each)."""
    from seres_hil.calibrate_set import calibrate_set_on_mock

    path = tmp_path_factory.mktemp("range") / "set.json"
    calibrate_set_on_mock("bench", [20, 30, 45, 60], 1003, raster=True).save(path)
    return path


@pytest.mark.parametrize("distance", [20, 60])
def test_locate_done_when_at_20_and_60_cm(set_file, capsys, distance):
    url = f"mock://?preset=bench&source=25,-10&distance={distance}&time_scale=0&seed=3"
    assert cli_main(["locate", "--model", str(set_file), "--port", url, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["status"] == "localized"
    tc = Grid().deg_to_cell(25.0, -10.0)
    assert max(abs(res["peak_cell"][0] - tc[0]), abs(res["peak_cell"][1] - tc[1])) <= 1
    assert abs(res["range_cm"] - distance) <= 0.10 * distance
    lo, hi = res["range_interval_cm"]
    assert lo < res["range_cm"] < hi and hi - lo < 0.5 * distance
    post = np.array(res["range_posterior"])
    assert post[:, 1].sum() == pytest.approx(1.0, abs=1e-4)


def test_range_summary_of_a_known_posterior():
    from seres_hil.localize.ranged import range_summary

    r = np.exp(np.linspace(math.log(16), math.log(75), 25))
    p = np.zeros(25)
    p[10] = 1.0
    s = range_summary(p, r)
    assert s["range_cm"] == pytest.approx(r[10], rel=1e-3)
    lo, hi = s["range_interval_cm"]
    step = math.log(r[1] / r[0])
    assert math.log(r[10] / lo) == pytest.approx(0.45 * step, rel=1e-2)
    assert math.log(hi / r[10]) == pytest.approx(0.45 * step, rel=1e-2)
    s = range_summary(np.ones(25), r)  # flat in ln(distance): the geometric middle
    assert s["range_cm"] == pytest.approx(math.sqrt(r[0] * r[-1]), rel=1e-3)


def test_policy_counts_range_information(set_file):
    """The direction is known; only the range is not: a pose that looks at the beacon gains, one that sees
    the dark does not. A direction-only gain would be zero for both."""
    from calibration import load_model
    from seres_hil.localize.ranged import RangedPolicy

    mset = load_model(set_file)
    pol = RangedPolicy(mset, 8, candidates=np.array([[25.0, -10.0], [-45.0, 45.0], [0.0, 0.0]]))
    b = np.zeros((len(pol.ranges),) + pol.grid.shape)
    iy, ip = pol.grid.deg_to_cell(25.0, -10.0)
    b[:, iy, ip] = 1.0 / len(pol.ranges)  # one cell, every range
    _, gains = pol.choose(b, 0.0)
    assert gains[0] > 1.0  # nats: the on-axis reading tells the ranges apart
    assert gains[1] < 0.05 and gains[0] > gains[2] > gains[1]


def test_ranged_belief_update_matches_the_set_and_refuses_bad_readings(set_file):
    from calibration import load_model
    from seres_hil.localize.active import fine_grid
    from seres_hil.localize.ranged import RangedBelief, range_axis, ranged_counts

    mset = load_model(set_file)
    g, r = fine_grid(), range_axis(mset)
    mu, var = ranged_counts(mset, np.array([10.0, 5.0]), g, r, 8)
    iy, ip = g.deg_to_cell(10.0, 5.0)
    assert mu[:, iy, ip] == pytest.approx(mset.brightness(g.yaw_deg[iy, ip] - 10.0, g.pitch_deg[iy, ip] - 5.0, r), rel=1e-2)
    assert np.all(np.diff(mu[:, iy, ip]) < 0) and np.all(var > 0)  # farther is darker
    b = RangedBelief(g, r)
    with pytest.raises(ValueError, match="reading"):
        b.update(mset, (0.0, 0.0), np.asarray(float("nan")), 8)


def test_evaluate_distance_range_reports_the_range_and_the_single_model_run(set_file, capsys):
    rc = cli_main(["evaluate", "--distance-range", "20,60", "--model", str(set_file), "--trials", "6",
                   "--json", "-q"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    m = res["methods"]
    assert set(m) == {"adaptive-range", "adaptive-30cm", "bayes-range", "eim-evidence"}
    for name in ("adaptive-range", "bayes-range", "eim-evidence"):
        assert {"range_median_rel_err", "range_p90_rel_err", "p90_cells"} <= set(m[name])
    assert "range_median_rel_err" not in m["adaptive-30cm"] and "p90_cells" in m["adaptive-30cm"]
    assert m["adaptive-range"]["range_median_rel_err"] <= 0.10
    assert cli_main(["evaluate", "--distance-range", "60,20", "--model", str(set_file), "--json"]) == 2
    assert "NEAR < FAR" in capsys.readouterr().err
