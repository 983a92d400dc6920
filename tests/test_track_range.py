"""Tracking with a model set: the (range, cell) state, its prediction in ln(range), the range in the records,
and a plain model's records without one.

The set is calibrated on the bench mock at 20, 30 and 60 cm (yaw and pitch sweeps, no raster: ~2 s); its
reference model (the one nearest 30 cm) is 30 cm, so beacons at 20 and 55 cm are far from it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mock_device.physics import from_preset
from seres_hil.localize.track import TRACK_RANGE_BINS, Tracker, choose_pose
from seres_hil.track import track_main, tracking_policy


@pytest.fixture(scope="module")
def model_set():
    from seres_hil.calibrate_set import calibrate_set_on_mock

    return calibrate_set_on_mock("bench", [20, 30, 60], 1003, raster=False)


@pytest.fixture(scope="module")
def files(model_set, tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("track-range")
    model_set.save(d / "set.json")
    model_set.reference.save(d / "ref.json")
    return d / "set.json", d / "ref.json"


@pytest.fixture(scope="module")
def policy(model_set):
    return tracking_policy(model_set, 8, (-50.0, 50.0), (-50.0, 50.0))


def _run(model_file: Path, distance: float, seconds: float, capsys) -> tuple[dict, list[dict]]:
    port = f"mock://?preset=bench&path=circle:20,30&distance={distance:g}&seed=2&time_scale=0"
    rc = track_main(["--model", str(model_file), "--port", port, "--duration", f"{seconds:g}", "--json"])
    lines = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert rc == 0
    return lines[-1], lines[:-1]


@pytest.mark.parametrize("distance", [20.0, 55.0])
def test_a_set_tracks_a_moving_beacon_far_from_its_reference_and_its_range(files, capsys, distance) -> None:
    summary, recs = _run(files[0], distance, 8.0, capsys)
    # locked within 15 readings: the 90 % region within 2 cells from there on, but for a rare reading whose
    # region splits in two (a near-and-off-axis ghost of a far beacon: the strict lock of `locked_from`
    # restarts at each such reading, so the summary's lock_reading can be later)
    held = [r["within_2_cells"] for r in recs[15:]]
    assert len(held) >= 40 and np.mean(held) >= 0.9, np.mean(held)
    assert summary["lock_reading"] is not None and summary["rms_deg"] is not None and summary["rms_deg"] <= 3.0
    assert abs(summary["range_cm"] - distance) <= 0.15 * distance, summary["range_cm"]
    lo, hi = summary["range_interval_cm"]
    assert lo <= summary["range_cm"] <= hi
    after = recs[summary["lock_reading"] :]  # every reading after the lock reports a range near the truth
    assert all(r["range_cm"] is not None and len(r["range_interval_cm"]) == 2 for r in recs)
    err = np.array([abs(r["range_cm"] - distance) / distance for r in after])
    assert np.median(err) <= 0.15


def test_a_plain_model_records_no_range(files, capsys) -> None:
    summary, recs = _run(files[1], 30.0, 1.5, capsys)
    assert recs and all(r["range_cm"] is None and r["range_interval_cm"] is None for r in recs)
    assert summary["range_cm"] is None and summary["range_interval_cm"] is None


def _moments(tr: Tracker, log_cells: np.ndarray) -> tuple[float, float, float]:
    """(total mass, mean ln range, sd of ln range) of a (R, ny, np) log belief."""
    pr = np.exp(log_cells).sum(axis=(1, 2))
    lr = np.log(tr.ranges)
    m = float((pr * lr).sum() / pr.sum())
    return float(pr.sum()), m, math.sqrt(float((pr * (lr - m) ** 2).sum() / pr.sum()))


def test_the_prediction_diffuses_ln_range_with_the_module_time(model_set, policy) -> None:
    tr = Tracker(model_set, 8, policy.grid, None, policy.ranges)
    assert tr.ranges is not None and len(tr.ranges) == TRACK_RANGE_BINS
    assert tr.belief.log_cells.shape == (TRACK_RANGE_BINS,) + policy.grid.shape
    ph = dataclasses.replace(from_preset("bench", (10.0, 5.0)), distance_cm=40.0)
    t = 0.0
    for pose in [(10, 5), (0, 5), (20, 5), (10, -5), (10, 15), (5, 0), (15, 10)] * 2:
        tr.update(np.array(pose, float), float(ph.expected_counts_at(*pose)), t)
        t += 50.0
    pn = float(np.exp(tr.belief.log_none))
    got = [_moments(tr, tr.predicted(tr.t_ms + dt, birth=False)[0]) for dt in (0.0, 1000.0, 20000.0)]
    for mass, _, _ in got:  # the reflecting ends and the workspace renormalization keep the mass
        assert mass == pytest.approx(1.0 - pn, rel=1e-6)
    assert got[0][2] < got[1][2] < got[2][2]
    assert abs(got[2][1] - got[0][1]) < 0.05  # a random walk: wider, not moved
    # the direction marginal is blurred per range slice as with a plain model: its mass stays in place
    cells = tr.cells(tr.predicted(tr.t_ms + 1000.0, birth=False)[0])
    g = tr.grid
    assert (cells * g.yaw_deg).sum() / cells.sum() == pytest.approx(10.0, abs=2.0)


def test_the_policies_with_a_set(model_set, policy) -> None:
    tr = Tracker(model_set, 8, policy.grid, None, policy.ranges)
    rng = np.random.default_rng(0)
    pose, gain = choose_pose(tr, policy, "info", 0.0, rng)
    assert gain is not None and gain > 0 and np.abs(pose).max() <= 50.0
    poses = np.array([choose_pose(tr, policy, "random", 0.0, rng)[0] for _ in range(50)])
    assert (np.abs(poses) <= 50.0).all() and poses.std(axis=0).min() > 10.0
    from seres_hil.localize.ranged import RangedPolicy

    coarse = RangedPolicy.__new__(RangedPolicy)  # a policy over other range bins is refused, not misread
    coarse.ranges, coarse.range_step = np.linspace(16, 75, 25), 2
    with pytest.raises(ValueError, match="range bins"):
        choose_pose(tr, coarse, "info", 0.0, rng)
