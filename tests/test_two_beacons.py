"""One beacon or two: locate --max-beacons 2, the model comparison, the gain hook, evaluate --beacons 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mock_device.physics import from_preset
from seres_hil.evaluate import calibrate_on_mock, servo_error_deg
from seres_hil.grid import Grid
from seres_hil.localize.active import ActivePolicy, expected_gain, gain_of_bins
from seres_hil.localize.multi import MultiBelief
from seres_hil.locate import locate_main
from seres_hil.track import two_beacon_trials


@pytest.fixture(scope="module")
def model():
    return calibrate_on_mock("bench", None, 1001, True)


@pytest.fixture(scope="module")
def model_file(model, tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("two") / "model.json"
    model.save(p)
    return p


@pytest.fixture(scope="module")
def policy(model):
    return ActivePolicy(model, 8)


def _cheb(a, b) -> int:
    return max(abs(a[0] - b[0]), abs(a[1] - b[1]))


def test_locate_max_beacons_2_finds_both_within_a_cell(model_file, capsys) -> None:
    port = "mock://?preset=bench&source=-25,10;20,-15&seed=2&time_scale=0"
    rc = locate_main(["--model", str(model_file), "--max-beacons", "2", "--port", port, "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["beacon_count"] == 2 and len(res["beacons"]) == 2
    assert res["readings_used"] <= 16
    g = Grid()
    truth = [g.deg_to_cell(-25, 10), g.deg_to_cell(20, -15)]
    got = [b["peak_cell"] for b in res["beacons"]]
    assert min(max(_cheb(got[0], truth[0]), _cheb(got[1], truth[1])),
               max(_cheb(got[0], truth[1]), _cheb(got[1], truth[0]))) <= 1
    for b in res["beacons"]:
        assert set(b) >= {"peak_cell", "estimate_deg", "credible90"} and b["credible90"]["polygon"]


def test_one_beacon_with_max_beacons_2_reports_one(model_file, capsys) -> None:
    port = "mock://?preset=bench&source=12,-20&seed=4&time_scale=0"
    rc = locate_main(["--model", str(model_file), "--max-beacons", "2", "--port", port, "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["beacon_count"] == 1 and len(res["beacons"]) == 1
    assert _cheb(res["beacons"][0]["peak_cell"], Grid().deg_to_cell(12, -20)) <= 1
    assert res["beacon_count_posterior"][2] < 0.05


def test_no_beacon_reports_none(model_file, capsys) -> None:
    rc = locate_main(["--model", str(model_file), "--max-beacons", "2", "--port",
                      "mock://?preset=bench&source=none&seed=1&time_scale=0", "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["beacon_count"] == 0 and res["beacons"] == [] and res["status"] == "not-found"


def test_evidence_prefers_two_only_when_two_shine(model, policy) -> None:
    rng = np.random.default_rng(0)
    poses = policy.candidates[rng.choice(len(policy.candidates), 16, replace=False)]
    for extra, want in (((( 25.0, 20.0),), 2), ((), 1)):
        ph = from_preset("bench", (-20.0, -10.0), extra_sources=extra)
        mb = MultiBelief(policy.grid)
        for p in poses:
            mb.update(model, p, float(ph.expected_counts_at(*p)) + rng.normal(0, 0.5), 8)
        assert int(np.argmax(mb.model_posterior())) == want


def test_gain_of_bins_is_expected_gain_for_cells(policy) -> None:
    b = np.zeros(policy.grid.shape)
    b[30:36, 40:44] = 1.0
    b *= 0.9 / b.sum()
    cells = np.flatnonzero(b.ravel())
    direct = gain_of_bins(policy, policy.bin_of[:, cells], b.ravel()[cells], 0.1)
    assert np.allclose(direct, expected_gain(policy, b, 0.1), atol=1e-5)


def test_two_beacon_trials_score(model) -> None:
    slop, quant = servo_error_deg("bench")
    res = two_beacon_trials(model, from_preset("bench"), 3, np.random.default_rng(1), slop, quant)
    assert res["trials"] == 3 and res["found"] >= 2 / 3 and res["false_second"] == 0.0


def test_evaluate_beacons_2_cli(model_file, capsys) -> None:
    from seres_hil.evaluate import main

    rc = main(["--beacons", "2", "--trials", "1", "--model", str(model_file), "--json", "-q"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["max_readings"] == 16
    assert 0.0 <= res["two_beacons_found_frac"] <= 1.0 and 0.0 <= res["one_beacon_false_second_frac"] <= 1.0
