"""Servo slop: the mock reports the commanded pose (the pulse) while its physics uses the shaft, and the
calibration recovers the pose uncertainty from sweeps run in both directions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mock_device.device import MockModule
from mock_device.servo import SERVO_PRESETS, ServoParams, Servos


def test_servos_report_the_pulse_and_the_shaft_lags_by_half_the_backlash():
    sv = Servos(ServoParams(backlash_deg=0.6, quantum_deg=0.1, slop_deg=0.0), np.random.default_rng(0))
    t = sv.command(10.0, -5.0, 0.0)  # from 0: yaw approached from below, pitch from above
    assert sv.reported_cdeg(t + 1) == (1000, -500)
    ty, tp = sv.true_pose(t + 1)
    assert ty == pytest.approx(9.7) and tp == pytest.approx(-4.7)
    t = sv.command(5.0, -5.0, t + 1)  # yaw now from above
    assert sv.true_pose(t + 1)[0] == pytest.approx(5.3) and sv.reported_cdeg(t + 1)[0] == 500
    mid = sv.command(15.0, -5.0, t + 1)  # mid-slew the firmware reports the pulse it is sending
    assert sv.reported_cdeg(t + 1 + (mid - t - 1) / 2)[0] == 1000


def test_an_encoder_servo_reports_the_shaft_and_bad_reports_are_refused():
    sv = Servos(ServoParams(backlash_deg=0.6, quantum_deg=0.1, reports="shaft"), np.random.default_rng(0))
    t = sv.command(10.0, 0.0, 0.0)
    assert sv.reported_cdeg(t + 1)[0] == 970
    with pytest.raises(ValueError, match="reports"):
        ServoParams(reports="encoder")


def test_mock_describe_shows_the_bench_backlash_and_what_it_reports(capsys):
    from mock_device.cli import main

    assert main(["--preset", "bench", "--seed", "1", "--describe", "--json"]) == 0
    servo = json.loads(capsys.readouterr().out)["servo"]
    assert servo["backlash_deg"] == 0.6 and servo["reports"] == "commanded"
    assert SERVO_PRESETS["bench"].backlash_deg == 0.6


def test_move_reply_is_the_command_while_the_truth_is_the_shaft():
    from seres_hil.link import Module
    from mock_device.registry import register_instance, unregister_instance

    dev = MockModule(preset="bench", source=(0.0, 0.0), seed=3, time_scale=0).start()
    try:
        url = register_instance("slop-test", dev)
        with Module(url) as mod:
            got = mod.move(12.0, -7.0)
            assert (got.yaw, got.pitch) == (12.0, -7.0)
            tr = dev.truth()
            assert 0.05 < abs(tr["true_yaw_deg"] - 12.0) < 0.7  # half the backlash, slop aside
    finally:
        unregister_instance("slop-test")
        dev.stop()


@pytest.fixture(scope="module")
def both_ways_sweeps(tmp_path_factory):
    """Yaw and pitch sweeps in both directions on the bench mock, at 30 cm."""
    from seres_hil.calibrate import read_sweep
    from seres_hil.link import Module
    from seres_hil.plans import SweepPlan
    from seres_hil.runner import RunSetup
    from seres_hil.session import run_sweep

    d = tmp_path_factory.mktemp("slop")
    out = []
    with Module("mock://?preset=bench&seed=11&time_scale=0") as mod:
        for axis in ("yaw", "pitch"):
            p = d / f"{axis}.jsonl"
            assert run_sweep(mod, SweepPlan(axis=axis, settle_ms=0, both_directions=True), p, RunSetup()) == "complete"
            out.append(p)
    return [read_sweep(p) for p in out]


def test_pose_sigma_is_calibrated_from_both_directions(both_ways_sweeps):
    from calibration import calibrate
    from seres_hil.calibrate_set import pose_sigma_from_sweeps

    yaw, pitch = both_ways_sweeps
    model = calibrate(yaw.points, pitch.points).model
    got = pose_sigma_from_sweeps(both_ways_sweeps, model)
    assert got is not None
    assert got["backlash_deg"] == pytest.approx(0.6, abs=0.15)  # the bench servo's play
    assert got["slop_deg"] < 0.3
    assert got["pose_sigma_deg"] == pytest.approx(np.hypot(0.3, 0.1), abs=0.1)


def test_calibrate_cli_writes_the_pose_sigma_of_both_direction_sweeps(both_ways_sweeps, tmp_path, capsys):
    from calibration import load_model
    from seres_hil.cli import main as cli_main

    out = tmp_path / "model.json"
    assert cli_main(["calibrate", *(str(s.path) for s in both_ways_sweeps), "-o", str(out), "--json"]) == 0
    capsys.readouterr()
    m = load_model(out)
    assert m.pose_sigma_deg == pytest.approx(0.32, abs=0.1)

