"""Tracking a moving beacon: the filter's prediction on module time, lost track, and `seres-hil track`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mock_device.paths import CirclePath, JumpPath
from mock_device.physics import from_preset
from seres_hil.evaluate import calibrate_on_mock, servo_error_deg
from seres_hil.localize.active import ActivePolicy
from seres_hil.localize.track import TrackConfig, Tracker, choose_pose, run_track, track_rms
from seres_hil.track import simulated_module, track_main


@pytest.fixture(scope="module")
def model():
    return calibrate_on_mock("bench", None, 1001, True)


@pytest.fixture(scope="module")
def model_file(model, tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("track") / "model.json"
    model.save(p)
    return p


@pytest.fixture(scope="module")
def policy(model):
    return ActivePolicy(model, 8)


def _run(model, policy, path, readings, seed=0, kind="info"):
    rng = np.random.default_rng(seed)
    read, truth = simulated_module(from_preset("bench"), path, 8, rng, *servo_error_deg("bench"))
    truths = []

    def rd(pose):
        out = read(pose)
        truths.append(truth())
        return out

    tr = Tracker(model, 8, policy.grid)
    recs = run_track(tr, policy, rd, kind=kind, max_readings=readings, rng=np.random.default_rng(seed))
    return tr, recs, np.array(truths)


def test_tracks_a_circle_at_5_deg_per_s(model, policy) -> None:
    path = CirclePath(20.0, 2 * math.pi * 20 / 5.0, 5.0, -5.0)
    tr, recs, truths = _run(model, policy, path, 70)
    sc = track_rms(recs, truths)
    assert sc["lock_reading"] is not None and sc["lock_reading"] <= 15
    assert sc["rms_deg"] < 3.0
    v = recs[-1]["velocity_deg_s"]  # the velocity estimate: about 5 deg/s along the circle
    assert v is not None and 3.0 < math.hypot(*v) < 7.5


def test_prediction_widens_with_the_elapsed_module_time(model, policy) -> None:
    tr = Tracker(model, 8, policy.grid, TrackConfig(speed_deg_s=10.0))
    ph = from_preset("bench", (10.0, 5.0))
    t = 0.0
    for pose in [(10, 5), (0, 5), (20, 5), (10, -5), (10, 15), (5, 0), (15, 10)] * 2:
        tr.update(np.array(pose, float), float(ph.expected_counts_at(*pose)), t)
        t += 50.0
    spread = []
    for dt_ms in (0.0, 100.0, 1000.0):
        p = np.exp(tr.predicted(tr.t_ms + dt_ms)[0])
        g = tr.grid
        m = (p * g.yaw_deg).sum() / p.sum()
        spread.append(math.sqrt((p * (g.yaw_deg - m) ** 2).sum() / p.sum()))
    assert spread[0] < spread[1] < spread[2]
    assert spread[2] > 3 * spread[0]  # 1 s at 10 deg/s: several degrees wider


def test_a_jump_is_detected_and_the_track_reacquired(model, policy) -> None:
    path = JumpPath(-20.0, 10.0, 20.0, -10.0, at_s=3.0)
    tr, recs, truths = _run(model, policy, path, 75, seed=3)
    assert tr.lost_events >= 1
    t = np.array([r["t_ms"] for r in recs]) / 1000.0
    j = int(np.searchsorted(t, 3.0))
    after = [r for r in recs[j:j + 12] if r["within_2_cells"]
             and math.hypot(r["estimate_deg"][0] - 20.0, r["estimate_deg"][1] + 10.0) < 4.2]
    assert after, "not reacquired within 12 readings of the jump"
    assert any(r["lost"] for r in recs[j:j + 12])


def test_random_policy_stays_inside_the_limits(model, policy) -> None:
    tr = Tracker(model, 8, policy.grid)
    rng = np.random.default_rng(0)
    poses = np.array([choose_pose(tr, policy, "random", 0.0, rng)[0] for _ in range(200)])
    assert (np.abs(poses) <= 50.0).all() and poses.std(axis=0).min() > 10.0
    with pytest.raises(ValueError, match="policy"):
        choose_pose(tr, policy, "greedy", 0.0, rng)


def test_track_cli_on_the_mock_scores_against_its_truth(model_file, tmp_path, capsys) -> None:
    port = "mock://?preset=bench&path=circle:20,30&seed=2&time_scale=0"
    log = tmp_path / "track.jsonl"
    rc = track_main(["--model", str(model_file), "--port", port, "--duration", "6", "--json", "--log", str(log)])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0
    recs = [json.loads(line) for line in out]
    summary, readings = recs[-1], recs[:-1]
    assert summary["record"] == "summary" and all(r["record"] == "reading" for r in readings)
    assert summary["readings"] == len(readings) and summary["duration_s"] >= 6.0
    assert summary["rms_deg"] is not None and summary["rms_deg"] <= 3.0
    assert "simulation only" in summary["truth"]
    r = readings[-1]
    for k in ("t_ms", "pose", "counts", "estimate_deg", "credible90", "velocity_deg_s"):
        assert k in r
    assert [json.loads(x)["record"] for x in log.read_text().splitlines()] == ["start"] + ["reading"] * len(readings) + ["summary"]
    # module time: the same run again gives the same track
    track_main(["--model", str(model_file), "--port", port, "--duration", "6", "--json"])
    again = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert [x.get("estimate_deg") for x in again] == [x.get("estimate_deg") for x in recs]


def test_track_cli_on_a_real_port_has_no_score(model_file, capsys) -> None:
    from mock_device.device import MockModule
    from mock_device.tcp_server import TcpServer

    dev = MockModule("bench", source=(10.0, 5.0), seed=1, time_scale=0).start()
    srv = TcpServer(dev, port=0)
    url = srv.start()
    try:
        rc = track_main(["--model", str(model_file), "--port", url, "--duration", "1", "--json"])
    finally:
        srv.stop()
        dev.stop()
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and summary["rms_deg"] is None and summary["truth"] is None


@pytest.mark.parametrize("args, what", [(["--duration", "-1"], "--duration"), (["--samples", "40"], "--samples"),
                                        (["--speed", "nan"], "--speed")])
def test_track_bad_input_is_one_line_and_exit_2(model_file, capsys, args, what) -> None:
    rc = track_main(["--model", str(model_file), "--port", "mock://?time_scale=0", *args])
    err = capsys.readouterr().err
    assert rc == 2 and what in err and err.count("\n") == 1
