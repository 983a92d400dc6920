"""SensorModelSet: models per distance, the fitted peak-vs-distance, the versioned set file, old files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from calibration import AxisCurve, CalibrationFileError, NoiseModel, SensorModel, load_model
from calibration.model_set import SET_KIND, SensorModelSet, fit_pose_sigma


def lobe(peak: float, floor: float = 2.0, scale: float = 14.0) -> SensorModel:
    noise = NoiseModel(1.5, 0.02, floor)
    return SensorModel(AxisCurve("gengauss", (0.0, floor, peak, scale, 1.6)),
                       AxisCurve("gengauss", (0.0, floor, peak, scale * 0.85, 1.6)), noise, floor + 3.0)


@pytest.fixture(scope="module")
def power15():
    """A family whose peak falls as distance^-1.5 (not the inverse square)."""
    d = [20.0, 30.0, 45.0, 60.0]
    return SensorModelSet(d, [lobe(200.0 * (30.0 / x) ** 1.5) for x in d])


def test_the_dependence_on_distance_is_fitted_not_assumed(power15):
    assert power15.exponent() == pytest.approx(-1.5, abs=1e-6)
    assert power15.amplitude(37.0) == pytest.approx(200.0 * (30 / 37.0) ** 1.5, rel=1e-6)
    on_axis = power15.brightness(0.0, 0.0, [20.0, 37.0, 60.0])
    assert on_axis == pytest.approx(2.0 + 200.0 * (30.0 / np.array([20.0, 37.0, 60.0])) ** 1.5, rel=1e-6)
    # off the axis the lobe keeps its shape: half the on-axis signal where the 30 cm lobe has half
    u = 14.0 * math.log(2.0) ** (1 / 1.6)
    assert power15.brightness(u, 0.0, 45.0) - 2.0 == pytest.approx((power15.brightness(0, 0, 45.0) - 2.0) / 2, rel=1e-6)


def test_without_a_distance_a_set_is_its_reference_model(power15):
    ref = power15.reference
    assert power15.distances_cm[power15.models.index(ref)] == 30.0
    assert power15.brightness(5.0, -3.0) == pytest.approx(ref.brightness(5.0, -3.0))
    assert power15.sigma(50.0) == pytest.approx(ref.sigma(50.0))
    a, b, oor = power15.offsets(np.array([50.0]))
    assert a == pytest.approx(ref.offsets(np.array([50.0]))[0])
    assert power15.adc_max == 1023


def test_shapes_blend_between_distances():
    near, far = lobe(300.0, scale=10.0), lobe(40.0, scale=20.0)
    s = SensorModelSet([20.0, 60.0], [near, far])
    mid = math.sqrt(20.0 * 60.0)  # halfway in ln(distance)
    sh = s.shapes(np.array([15.0]), np.array([0.0]))[:, 0]
    W, level, A = s.weights([mid, 10.0, 100.0])
    assert W[0] == pytest.approx([0.5, 0.5]) and W[1] == pytest.approx([1, 0]) and W[2] == pytest.approx([0, 1])
    assert s.brightness(15.0, 0.0, mid) == pytest.approx(level[0] + A[0] * sh.mean(), rel=1e-9)


def test_set_file_round_trip_and_old_files_still_load(power15, tmp_path):
    p = tmp_path / "set.json"
    power15.pose_sigma_deg = 0.31
    power15.save(p)
    doc = json.loads(p.read_text())
    assert doc["kind"] == SET_KIND and doc["schema_version"] == 1 and doc["distances_cm"] == [20, 30, 45, 60]
    got = load_model(p)
    assert isinstance(got, SensorModelSet) and got.pose_sigma_deg == 0.31
    assert got.brightness(3.0, 4.0, 33.0) == pytest.approx(power15.brightness(3.0, 4.0, 33.0))
    old = tmp_path / "old.json"
    lobe(120.0).save(old)  # a single-distance file, as every earlier version wrote
    assert type(load_model(old)) is SensorModel
    doc["schema_version"] = 7
    p.write_text(json.dumps(doc))
    with pytest.raises(CalibrationFileError, match="schema_version 7"):
        load_model(p)
    doc["schema_version"] = 1
    doc["models"][1]["axes"] = "broken"
    p.write_text(json.dumps(doc))
    with pytest.raises(CalibrationFileError, match=r"models\[1\]"):
        load_model(p)


def test_a_set_needs_two_distinct_distances():
    with pytest.raises(ValueError, match="at least two"):
        SensorModelSet([30.0], [lobe(100.0)])
    with pytest.raises(ValueError, match="differ"):
        SensorModelSet([30.0, 30.0], [lobe(100.0), lobe(90.0)])


def test_fit_pose_sigma_recovers_a_known_backlash():
    m = lobe(200.0)
    x = np.arange(-40.0, 40.5, 1.0)
    rng = np.random.default_rng(0)
    b, slop = 0.8, 0.15
    fw = m.yaw(x + b / 2 + slop * rng.standard_normal(x.size)) + 0.3 * rng.standard_normal(x.size)
    bw = m.yaw(x - b / 2 + slop * rng.standard_normal(x.size)) + 0.3 * rng.standard_normal(x.size)
    got = fit_pose_sigma(np.r_[x, x], np.r_[fw, bw], np.full(2 * x.size, 0.3), np.r_[np.ones(x.size), -np.ones(x.size)], m.yaw)
    assert got["backlash_deg"] == pytest.approx(b, abs=0.05)
    assert got["slop_deg"] == pytest.approx(slop, abs=0.07)
    assert fit_pose_sigma(x, fw, np.full(x.size, 0.3), np.ones(x.size), m.yaw) is None  # one direction only


def test_calibrate_cli_at_two_distances_writes_a_set_with_its_report(tmp_path, capsys):
    from seres_hil.cli import main as cli_main

    port = "mock://?preset=bench&seed=5&time_scale=0"
    for axis in ("yaw", "pitch"):
        assert cli_main(["sweep", "--axis", axis, "--distances", "20,60", "--step", "2", "--port", port,
                         "--out", str(tmp_path / f"{axis}.jsonl"), "--no-progress"]) == 0
    capsys.readouterr()
    files = [str(tmp_path / f"{a}-{d}cm.jsonl") for a in ("yaw", "pitch") for d in (20, 60)]
    assert json.loads(open(files[1]).readline())["distance_cm"] == 60.0
    out, png = tmp_path / "set.json", tmp_path / "set.png"
    assert cli_main(["calibrate", *files, "-o", str(out), "--report", str(png), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["kind"] == SET_KIND and res["distances_cm"] == [20.0, 60.0]
    assert res["amplitude_fit"]["exponent_at_reference"] == pytest.approx(-2.0, abs=0.1)  # the mock's beacon
    assert png.stat().st_size > 20_000
    assert isinstance(load_model(out), SensorModelSet)
    assert cli_main(["calibration", "show", str(out)]) == 0
    assert "model set: 2 distances" in capsys.readouterr().out
    assert cli_main(["calibrate", files[0], files[1], files[2], "-o", str(tmp_path / "x.json")]) == 2
    assert "at 60 cm: need a yaw sweep and a pitch sweep" in capsys.readouterr().err
