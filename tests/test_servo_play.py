"""The servo's play in the likelihood: the calibrated backlash applied to the commanded poses (issue 14)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lobe_model import LobeModel

from calibration import ServoPlay, servo_play_of
from mock_device.servo import ServoAxis, ServoParams
from seres_hil.localize.active import ActivePolicy
from seres_hil.localize.adaptive import run_adaptive
from seres_hil.localize.servo_play import ShaftEstimate


def test_the_shaft_estimate_is_the_mocks_play_operator_once_the_side_is_known():
    """The host's estimate, from the commands alone, lands where the mock's shaft (its own implementation
    of the gear play, slop off) really is, after the first move that takes the play up."""
    rng = np.random.default_rng(4)
    axis = ServoAxis(ServoParams(backlash_deg=0.6))
    est = ShaftEstimate(1, 0.6, 0.0)
    t = 0.0
    targets = [0.0, *rng.choice([-45.0, -10.0, -9.8, 0.0, 0.3, 5.0, 5.2, 20.0, 40.0], 40)]
    errs = []
    for k, x in enumerate(targets):
        t = axis.command(float(x), t, 200.0, 0.0) + 0.1
        got, sd = est.move([0], [[x, x]])
        if k >= 2:
            errs.append(abs(got[0, 0] - axis.true_at(t)))
    assert max(errs) < 1e-9
    assert sd == 0.0  # known on both axes: only the slop is left


def test_the_blur_is_a_random_side_until_the_play_is_taken_up():
    est = ShaftEstimate(2, 0.6, 0.1)
    _, sd0 = est.move([0, 1], [[10.0, 10.0], [0.0, 0.0]])
    assert sd0 == pytest.approx(math.hypot(0.3, 0.1))
    _, sd1 = est.move([0], [[15.0, 15.0]])  # both axes moved by more than the backlash
    assert sd1 == pytest.approx(0.1)
    _, sd2 = est.move([1], [[0.2, 20.0]])  # trial 1's yaw moved by less: its side is still unknown
    assert sd2 == pytest.approx(math.hypot(0.3, 0.1))
    got, _ = est.move([0], [[5.0, 25.0]])
    assert got[0].tolist() == pytest.approx([5.3, 24.7])  # lags half the play, on the side it came from


def test_servo_play_comes_from_the_calibrations_pose_stats_and_bad_values_give_none():
    assert servo_play_of({"stats": {"pose": {"backlash_deg": 0.6, "slop_deg": 0.1}}}) == ServoPlay(0.6, 0.1)
    assert servo_play_of({}) is None  # an older file: no sweeps in both directions
    assert servo_play_of({"stats": {"pose": {"backlash_deg": -1, "slop_deg": 0.1}}}) is None
    assert servo_play_of({"stats": {"pose": {"backlash_deg": float("nan"), "slop_deg": 0.1}}}) is None
    assert servo_play_of({"stats": "x"}) is None


class PlayLobe(LobeModel):
    servo_play = ServoPlay(0.6, 0.1)


def test_the_adaptive_loop_updates_at_the_shaft_estimate_and_records_it():
    """With a model that has a servo play, each step's update uses the play applied to the reported poses
    (recorded as shaft_deg beside the reported pose); ``servo_model=False`` takes the reported pose."""
    model = PlayLobe(ay=30.0, ap=25.0, peak=120.0)
    truth = np.array([12.0, -7.0])

    def read(idx, poses):
        d = poses - truth
        return poses, model.brightness(d[:, 0], d[:, 1])

    for servo_model in (True, False):
        steps: list[dict] = []
        run_adaptive(
            ActivePolicy(model, 8, servo_model=servo_model), read, 1, max_readings=4, on_step=lambda t, r: steps.append(r)
        )
        assert len(steps) >= 2
        if not servo_model:
            assert all("shaft_deg" not in s for s in steps)
            continue
        est = ShaftEstimate(1, 0.6, 0.1)
        for s in steps:
            want, _ = est.move([0], [s["pose"]])
            assert s["shaft_deg"] == pytest.approx(want[0].tolist(), abs=1e-3)
        assert any(s["shaft_deg"] != pytest.approx(s["pose"]) for s in steps[1:])  # the play moved something
