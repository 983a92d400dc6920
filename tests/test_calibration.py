"""Calibration: fits judged against the mock's light physics (the truth), the file format, and the CLI.

Data are made directly from ``mock_device.physics`` with seeded generators, the way the runner records
them: poses at 1° steps −50..50 (1D) or at the 24 × 24 cell centres of 4.2° (raster), 8 readings each,
offset = the beacon in the detector's pan/tilt frame (calibration.geometry.detector_offsets).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from calibration import (
    AxisCurve,
    CalibrationError,
    CalibrationFileError,
    PointSet,
    ResponseMap,
    SensorModel,
    calibrate,
    evaluate,
    fit_axis,
    fit_noise,
    load_model,
    oblique_mask,
)
from calibration.points import mean_sigma
from mock_device.physics import from_preset

N_SAMPLES = 8
CELL = 4.2
HOLDOUT_BEACON = (3.0, -2.0)


# -- data generation (the runner's view: offsets from the commanded/measured pose and the beacon) ------
def sweep_poses(axis: str, beacon=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    steps = np.arange(-50.0, 50.0 + 0.5, 1.0)
    if axis == "yaw":
        return steps, np.full_like(steps, beacon[1])
    return np.full_like(steps, beacon[0]), steps


def raster_poses() -> tuple[np.ndarray, np.ndarray]:
    c = (np.arange(24) - 12) * CELL  # cell = round(deg/4.2) + 12 -> centre (i - 12)·4.2
    Y, P = np.meshgrid(c, c, indexing="ij")
    return Y.ravel(), P.ravel()


def measure(phys, poses, rng, beacon=(0.0, 0.0)) -> tuple[PointSet, np.ndarray]:
    """Readings at poses -> (PointSet, raw samples)."""
    from calibration.geometry import detector_offsets

    py, pp = poses
    s = phys.sample_counts_at(py, pp, N_SAMPLES, rng)
    dy, dp = detector_offsets(py, pp, beacon[0], beacon[1])  # as the runner records them (pan/tilt frame)
    return PointSet.from_samples(dy, dp, s), s


def fit_preset(preset: str, seed: int, raster: bool, table: Path | None = None):
    phys = from_preset(preset, response_table=table)
    rng = np.random.default_rng(seed)
    y, _ = measure(phys, sweep_poses("yaw"), rng)
    p, _ = measure(phys, sweep_poses("pitch"), rng)
    r = measure(phys, raster_poses(), rng)[0] if raster else None
    return calibrate(y, p, r), phys


def holdout(preset: str, seed: int, table: Path | None = None):
    """A raster with another seed and another beacon placement: truly held out. -> (points, physics, poses)."""
    phys = from_preset(preset, source=HOLDOUT_BEACON, response_table=table)
    poses = raster_poses()
    pts, _ = measure(phys, poses, np.random.default_rng(seed), beacon=HOLDOUT_BEACON)
    return pts, phys, poses


def noise_rms(phys, poses) -> float:
    """RMS over the points of the mock's own noise σ: the best any forward model can do per reading."""
    sig = phys.noise_sigma(phys.expected_counts_at(*poses) - phys.ambient_counts)
    return float(np.sqrt(np.mean(sig**2)))


@pytest.fixture(scope="module")
def ideal():
    return fit_preset("ideal", seed=11, raster=False)


@pytest.fixture(scope="module")
def bench():
    return fit_preset("bench", seed=1, raster=True)


@pytest.fixture(scope="module")
def bench_holdout():
    return holdout("bench", seed=2)


# -- ideal preset: the paper's model exactly --------------------------------------------------------------
def test_ideal_out_of_range_widths_within_1deg(ideal):
    res, _ = ideal
    a, b = res.model.out_of_range_deg
    assert abs(a - 45.0) <= 1.0, a
    assert abs(b - 36.0) <= 1.0, b
    a2, b2, oor = res.model.offsets(np.array([0.0]))
    assert oor[0] and a2[0] == pytest.approx(a) and b2[0] == pytest.approx(b)


def test_ideal_forward_rms_and_choice(ideal):
    res, phys = ideal
    for axis in ("yaw", "pitch"):
        af = res.axes[axis]
        assert af.chosen == "paper"  # the truth is the paper's parabola; AIC must find it
        assert af.best.rms_counts <= 0.5
        # against the noise-free truth along the axis, at offsets between the sweep points too
        x = np.linspace(-50, 50, 1001)
        dy, dp = (x, 0 * x) if axis == "yaw" else (0 * x, x)
        truth = phys.expected_counts_at(-dy, -dp)
        err = res.model.brightness(dy, dp) - truth
        assert np.sqrt(np.mean(err**2)) <= 0.5
        # the fitted parabola width is the truth's zero crossing
        w = dict(yaw=45.0, pitch=36.0)[axis]
        assert af.curve.to_dict()["params"]["width_deg"] == pytest.approx(w, abs=0.5)


def test_ideal_inverse_recovers_offsets(ideal):
    res, phys = ideal
    m = res.model
    x = np.array([2.0, 5.0, 10.0, 20.0, 30.0, 40.0])
    a, _, oor = m.offsets(phys.expected_counts_at(-x, 0 * x))
    assert not oor.any()
    np.testing.assert_allclose(a, x, atol=0.6)
    _, b, _ = m.offsets(phys.expected_counts_at(0 * x[:5], -x[:5]))
    np.testing.assert_allclose(b, x[:5], atol=0.6)
    # at or above saturation: offset 0 on both axes
    a0, b0, oor0 = m.offsets(np.array([m.saturation_counts, m.adc_max]))
    assert (a0 == 0).all() and (b0 == 0).all() and not oor0.any()


# -- bench preset: soft tails, noise, oblique anomalies ----------------------------------------------------
def test_bench_picks_smooth_family_and_noise_model(bench):
    res, phys = bench
    for axis in ("yaw", "pitch"):
        af = res.axes[axis]
        assert af.chosen == "gengauss"
        assert af.best.aic < af.candidates["paper"].aic - 100  # the parabola cannot follow soft tails
        assert af.curve.to_dict()["params"]["beta"] == pytest.approx(1.6, abs=0.15)
        assert af.curve.floor == pytest.approx(phys.ambient_counts, abs=0.4)
    n = res.noise
    assert n.s0_counts == pytest.approx(np.sqrt(1.5**2 + 1 / 12), abs=0.15)
    assert n.k_counts == pytest.approx(0.02, abs=0.007)
    c = np.array([2.0, 30.0, 120.0])
    np.testing.assert_allclose(res.model.sigma(c), phys.noise_sigma(c - 2.0), rtol=0.12)


def test_bench_raster_holdout_within_noise(bench, bench_holdout):
    res, _ = bench
    pts, phys, poses = bench_holdout
    ev = evaluate(res.model, pts)
    limit = 1.2 * noise_rms(phys, poses)
    assert ev["rms_counts"] <= limit, (ev, limit)
    # and the model knows its own noise: it predicts readings about as well as its σ says
    assert 0.85 <= ev["ratio"] <= 1.2


def test_bench_1d_only_worse_at_oblique_angles(bench, bench_holdout):
    res, _ = bench
    pts, phys, poses = bench_holdout
    obl = oblique_mask(pts.dyaw, pts.dpitch)
    assert obl.sum() > 100
    o = pts.subset(obl)
    rms2 = evaluate(res.model, o)["rms_mean_counts"]
    rms1 = evaluate(res.model_1d, o)["rms_mean_counts"]
    assert rms1 > 3.0 * rms2, (rms1, rms2)
    # near the above-east anomaly the 1D model misses ~20 counts
    near = (np.hypot(pts.dyaw - 24, pts.dpitch - 28) < 4)
    miss = pts.mean[near] - res.model_1d.brightness(pts.dyaw[near], pts.dpitch[near])
    assert miss.mean() > 10.0
    # while on the axes the two agree (the map only adds what the axis curves miss)
    on_axis = (np.abs(pts.dpitch) < 3) & (np.abs(pts.dyaw) < 40)
    d = res.model.brightness(pts.dyaw[on_axis], pts.dpitch[on_axis]) - res.model_1d.brightness(pts.dyaw[on_axis], pts.dpitch[on_axis])
    assert np.sqrt(np.mean(d**2)) < 1.5


def test_outside_raster_falls_back_to_1d(bench):
    res, _ = bench
    m = res.model
    assert m.raster is not None and m.raster.interpolation == "bilinear"
    dy, dp = np.array([55.0, -49.0, 0.0]), np.array([0.0, 55.0, -60.0])
    assert not m.raster.inside(dy, dp).any()
    np.testing.assert_array_equal(m.brightness(dy, dp), m.brightness_1d(dy, dp))


def _write_table(path: Path) -> None:
    """A measured-looking response: the bench lobe, 10 % brighter east than west, and an anomaly moved."""
    base = from_preset("bench")
    g = np.arange(-70.0, 70.0 + 1e-9, 2.0)
    Y, P = np.meshgrid(g, g, indexing="ij")
    lobe = base.peak_fraction * np.exp(-np.log(1000) * (((Y / 47) ** 2 + (P / 40) ** 2) ** 0.8))
    frac = lobe * (1 + 0.1 * np.tanh(Y / 15.0))
    frac += 0.02 * np.exp(-0.5 * ((Y + 20) ** 2 + (P - 25) ** 2) / 6.0**2)
    frac += 0.015 * np.exp(-0.5 * ((Y - 30) ** 2 + (P + 15) ** 2) / 8.0**2)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["yaw_offset_deg", "pitch_offset_deg", "brightness_fraction"])
        for a, b, f in zip(Y.ravel(), P.ravel(), np.clip(frac, 0, 1).ravel()):
            w.writerow([f"{a:.1f}", f"{b:.1f}", f"{f:.6f}"])


def test_response_table_holdout_within_noise(tmp_path):
    table = tmp_path / "response.csv"
    _write_table(table)
    res, _ = fit_preset("bench", seed=5, raster=True, table=table)
    pts, phys, poses = holdout("bench", seed=6, table=table)
    ev = evaluate(res.model, pts)
    limit = 1.2 * noise_rms(phys, poses)
    assert ev["rms_counts"] <= limit, (ev, limit)
    ev1 = evaluate(res.model_1d, pts)
    assert ev1["rms_counts"] > 1.5 * ev["rms_counts"]


# -- the paper's model with a real saturation plateau: thresholds are fitted, not assumed -----------------
def test_paper_model_fits_plateau_and_width():
    rng = np.random.default_rng(3)
    x = np.arange(-50.0, 51.0)
    truth = AxisCurve("paper", (1.5, 3.0, 200.0, 40.0, 120.0))
    mean = truth(x)[:, None] + rng.normal(0, 1.0, (len(x), N_SAMPLES))
    pts = PointSet.from_samples(x, 0 * x, np.rint(mean))
    af = fit_axis(pts.dyaw, pts.mean, mean_sigma(np.full(len(x), 1.0), pts.n), axis="yaw")
    assert af.chosen == "paper"
    p = af.curve.to_dict()["params"]
    assert p["plateau_counts"] == pytest.approx(120.0, abs=2.0)
    assert p["width_deg"] == pytest.approx(40.0, abs=0.7)
    assert p["center_deg"] == pytest.approx(1.5, abs=0.3)
    assert af.curve.saturation_counts == pytest.approx(123.0, abs=2.0)
    # inverse: on the plateau -> 0; on the parabola -> the offset from the centre
    assert af.curve.distance(np.array([124.0]))[0] == 0.0
    assert af.curve.distance(truth(np.array([31.5])))[0] == pytest.approx(30.0, abs=0.5)


def test_no_light_is_a_clear_error():
    rng = np.random.default_rng(0)
    x = np.arange(-50.0, 51.0)
    s = np.rint(2 + rng.normal(0, 1.5, (len(x), N_SAMPLES))).clip(0)
    pts = PointSet.from_samples(x, 0 * x, s)
    with pytest.raises(CalibrationError, match="no light"):
        calibrate(pts, PointSet.from_samples(0 * x, x, s))


def test_noise_model_without_noise_is_rounding_only():
    x = np.arange(0.0, 100.0)
    pts = PointSet.from_samples(x, x, np.tile(np.arange(100.0)[:, None], (1, 8)))
    n = fit_noise(pts, floor_counts=0.0)
    assert n.s0_counts == 0.0 and n.k_counts == 0.0
    assert float(n.sigma(50.0)) == pytest.approx(np.sqrt(1 / 12))


# -- the 1D combination and the raster map ----------------------------------------------------------------
def test_elliptical_combination_reproduces_axis_curves(bench):
    res, _ = bench
    m = res.model_1d
    x = np.linspace(-50, 50, 201)
    np.testing.assert_allclose(m.brightness(x, m.pitch.center_deg), m.yaw(x), atol=1e-9)
    np.testing.assert_allclose(m.brightness(m.yaw.center_deg, x), m.pitch(x), atol=1e-9)
    # monotone along any ray from the boresight
    r = np.linspace(0, 60, 200)
    for ang in np.radians([15, 45, 75, 135, 225, 300]):
        b = m.brightness(r * np.cos(ang), r * np.sin(ang))
        assert (np.diff(b) <= 1e-9).all()


def test_scattered_raster_uses_triangles_and_is_exact_for_planes():
    """Linear on triangles of the raster's pose grid coordinates (`raster_coords`), so exact for a plane there."""
    from calibration.geometry import raster_coords

    rng = np.random.default_rng(4)
    dy, dp = rng.uniform(-40, 40, 300), rng.uniform(-40, 40, 300)

    def plane(y, p):
        gy, gp = raster_coords(y, p)
        return 0.3 * gy - 0.2 * gp + 5.0

    rm = ResponseMap(dy, dp, plane(dy, dp))
    assert rm.interpolation == "delaunay"
    qy, qp = rng.uniform(-20, 20, 50), rng.uniform(-20, 20, 50)
    np.testing.assert_allclose(rm(qy, qp), plane(qy, qp), atol=1e-9)
    assert rm(80.0, 0.0) == 0.0 and not rm.inside(80.0, 0.0)


def test_jittered_grid_is_still_a_grid():
    from calibration.geometry import detector_offsets

    Y, P = raster_poses()
    rng = np.random.default_rng(5)
    dy, dp = detector_offsets(-Y + rng.normal(0, 0.1, Y.shape), -P + rng.normal(0, 0.1, P.shape), 0.0, 0.0)
    rm = ResponseMap(dy, dp, np.ones_like(Y))  # a raster of jittered poses, as the runner records it
    assert rm.interpolation == "bilinear"
    assert rm(0.0, 0.0) == pytest.approx(1.0)


# -- calibration file ----------------------------------------------------------------------------------
def test_save_load_roundtrip(bench, tmp_path):
    res, _ = bench
    f = tmp_path / "model.json"
    res.model.save(f)
    doc = json.loads(f.read_text())
    assert doc["schema_version"] == 1 and doc["kind"] == "seres-hil.calibration"
    assert doc["units"]["brightness"].startswith("10-bit ADC counts")
    assert doc["axes"]["yaw"]["model"] == "gengauss" and "aic" in doc["axes"]["yaw"]["fit"]
    assert set(doc["axes"]["pitch"]["candidates"]) == {"paper", "gengauss", "lambert"}
    m = load_model(f)
    assert isinstance(m, SensorModel)
    Y, P = np.meshgrid(np.linspace(-55, 55, 37), np.linspace(-55, 55, 37))
    np.testing.assert_array_equal(m.brightness(Y, P), res.model.brightness(Y, P))
    c = np.linspace(0, 200, 41)
    for got, want in zip(m.offsets(c), res.model.offsets(c)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(m.sigma(c), res.model.sigma(c))
    assert (m.floor_counts, m.saturation_counts, m.adc_max) == (res.model.floor_counts, res.model.saturation_counts, 1023)


@pytest.mark.parametrize(
    "content, problem",
    [
        ('{"kind": "seres-hil.calibration", "schema_version": 1, "axes": {', "corrupt calibration file: invalid JSON at line 1"),
        ("", "corrupt calibration file: empty"),
        ('{"kind": "seres-hil.calibration", "schema_version": 7}', "unsupported calibration schema_version 7"),
        ('{"kind": "trial-log", "schema_version": 1}', "not a calibration file: kind is 'trial-log'"),
        ("[1, 2, 3]", "not a calibration file: top level is a JSON list"),
        ('{"record":"start","kind":"sweep","schema":1}\n{"record":"point"}\n', "it is a JSON Lines data file"),
        ('{"kind": "seres-hil.calibration", "schema_version": 1, "axes": {"yaw": {}}}', "field axes.yaw"),
    ],
)
def test_bad_calibration_files_name_file_and_problem(tmp_path, content, problem):
    f = tmp_path / "bad.json"
    f.write_text(content)
    with pytest.raises(CalibrationFileError) as ei:
        load_model(f)
    assert isinstance(ei.value, ValueError)
    assert str(ei.value).startswith(f"{f}: ")
    assert problem in str(ei.value)


def test_bad_parameter_values_in_file(bench, tmp_path):
    res, _ = bench
    doc = res.model.to_dict()
    doc["axes"]["yaw"]["model"] = "spline"
    f = tmp_path / "m.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(CalibrationFileError, match="unknown curve family 'spline'"):
        load_model(f)
    doc = res.model.to_dict()
    doc["axes"]["pitch"]["params"]["beta"] = "steep"
    f.write_text(json.dumps(doc))
    with pytest.raises(CalibrationFileError, match="bad field axes.pitch"):
        load_model(f)


# -- CLI edge ---------------------------------------------------------------------------------------------
def _write_sweep(path: Path, axis: str, phys, rng, beacon=(0.0, 0.0), status="complete") -> None:
    poses = raster_poses() if axis == "raster" else sweep_poses(axis, beacon)
    s = phys.sample_counts_at(*poses, N_SAMPLES, rng)
    lines = [{"record": "start", "kind": "sweep", "schema": 1, "axis": axis, "beacon": list(beacon), "distance_cm": 30,
              "module_id": 7, "operator": "test", "notes": "", "plan": {}, "n_points": len(poses[0]),
              "provenance": {"tool_version": "0.1.0", "protocol_version": 1, "firmware": "0.1.0", "port": "mock://",
                             "date": "2025-01-01T00:00:00+00:00", "seed": 1}}]
    from calibration.geometry import detector_offsets

    for i, (y, p, row) in enumerate(zip(*poses, s)):
        dy, dp = detector_offsets(y, p, beacon[0], beacon[1])
        lines.append({"record": "point", "index": i, "repeat": 0, "direction": 1, "cmd_yaw": float(y), "cmd_pitch": float(p),
                      "yaw": float(y), "pitch": float(p), "yaw_offset": round(float(dy), 4),
                      "pitch_offset": round(float(dp), 4), "face": 0, "samples": [int(v) for v in row],
                      "host_time": 0.0, "device_time_ms": 0})
    lines.append({"record": "stop", "status": status, "points": len(poses[0])})
    path.write_text("".join(json.dumps(r) + "\n" for r in lines))


@pytest.fixture(scope="module")
def sweep_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweeps")
    phys = from_preset("bench")
    rng = np.random.default_rng(21)
    for axis in ("yaw", "pitch", "raster"):
        _write_sweep(d / f"{axis}.jsonl", axis, phys, rng)
    _write_sweep(d / "held.jsonl", "raster", from_preset("bench", source=HOLDOUT_BEACON), np.random.default_rng(22),
                 beacon=HOLDOUT_BEACON)
    return d


def test_cli_calibrate_and_show(sweep_files, tmp_path, capsys):
    from seres_hil.calibrate import calibration_main, calibrate_main, show_main

    d = sweep_files
    out, rep = tmp_path / "model.json", tmp_path / "report.png"
    rc = calibrate_main([str(d / "yaw.jsonl"), str(d / "pitch.jsonl"), str(d / "raster.jsonl"), "-o", str(out),
                         "--report", str(rep), "--holdout", str(d / "held.jsonl"), "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    j = json.loads(cap.out)
    assert j["axes"]["yaw"]["model"] == "gengauss" and set(j["axes"]["yaw"]["candidates"]) == {"paper", "gengauss", "lambert"}
    for key in ("rms_counts", "aic", "bic", "params", "out_of_range_deg"):
        assert key in j["axes"]["pitch"]
    assert j["noise"]["s0_counts"] > 1.0
    assert j["holdout"]["model"]["ratio"] < 1.2 < j["holdout"]["model_1d"]["ratio"]
    assert j["holdout"]["oblique"]["model_1d"]["rms_counts"] > 2 * j["holdout"]["oblique"]["model"]["rms_counts"]
    assert rep.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and rep.stat().st_size > 20_000
    doc = json.loads(out.read_text())
    prov = doc["provenance"]
    assert prov["module_id"] == 7 and prov["distance_cm"] == 30 and prov["date"]
    import hashlib

    assert [s["sha256"] for s in prov["sweeps"]] == [
        hashlib.sha256((d / f"{a}.jsonl").read_bytes()).hexdigest() for a in ("yaw", "pitch", "raster")
    ]
    assert doc["stats"]["holdout"]["model"]["rms_counts"] == pytest.approx(j["holdout"]["model"]["rms_counts"])

    assert show_main([str(out)]) == 0
    text = capsys.readouterr().out
    assert "gengauss" in text and "out of range beyond" in text and "raster map: 576 points" in text
    assert calibration_main(["show", str(out), "--json"]) == 0
    sj = json.loads(capsys.readouterr().out)
    assert sj["axes"]["yaw"]["model"] == "gengauss" and sj["raster"]["n_points"] == 576


def test_cli_bad_inputs_exit_2_naming_the_file(sweep_files, tmp_path, capsys):
    from seres_hil.calibrate import calibrate_main, show_main

    d = sweep_files
    out = tmp_path / "m.json"
    # no pitch sweep
    assert calibrate_main([str(d / "yaw.jsonl"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "missing pitch" in err and err.count("\n") == 1
    # a corrupt line in a sweep file
    bad = tmp_path / "bad.jsonl"
    lines = (d / "pitch.jsonl").read_text().splitlines()
    lines[3] = lines[3][:20]
    bad.write_text("\n".join(lines) + "\n")
    assert calibrate_main([str(d / "yaw.jsonl"), str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:4:" in err and err.count("\n") == 1
    # out-of-range samples
    rec = [json.loads(x) for x in (d / "pitch.jsonl").read_text().splitlines()]
    rec[2]["samples"] = [5000]
    bad.write_text("".join(json.dumps(r) + "\n" for r in rec))
    assert calibrate_main([str(d / "yaw.jsonl"), str(bad), "-o", str(out)]) == 2
    assert f"{bad}:3: samples must be ADC counts" in capsys.readouterr().err
    # a calibration file is not a sweep
    cal = tmp_path / "c.json"
    cal.write_text('{"kind": "seres-hil.calibration", "schema_version": 1}\n')
    assert calibrate_main([str(d / "yaw.jsonl"), str(cal), "-o", str(out)]) == 2
    assert str(cal) in capsys.readouterr().err
    assert not out.exists()
    # an output directory that does not exist: fails before fitting, naming the path
    assert calibrate_main([str(d / "yaw.jsonl"), str(d / "pitch.jsonl"), "-o", str(tmp_path / "no" / "m.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    # show on a corrupt model
    assert show_main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "not a calibration file" in err


def test_cli_warns_on_aborted_sweep_but_fits(sweep_files, tmp_path, capsys):
    from seres_hil.calibrate import calibrate_main

    ab = tmp_path / "yaw_aborted.jsonl"
    _write_sweep(ab, "yaw", from_preset("bench"), np.random.default_rng(9), status="aborted")
    out = tmp_path / "m.json"
    assert calibrate_main([str(ab), str(sweep_files / "pitch.jsonl"), "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "aborted" in cap.err and "wrote" in cap.out
    assert load_model(out).raster is None
