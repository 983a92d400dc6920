"""Benchmark: fitting a sensor model (yaw + pitch sweeps + a 24 × 24 raster) must take <= 2 s.

Data come from the mock's ``bench`` physics (1° steps −50..50 per axis, 8 readings per point; raster on the
24 × 24 cell centres of 4.2°). Times ``calibration.calibrate`` (median of several runs), and for scale a
baseline of plain ``np.polyfit`` over the same points; also the save/load round trip, the report render and
the forward model's evaluation speed (not part of the limit).

    .venv/bin/python bench/calibration.py [--json] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# Run as a script, this file's directory comes first on sys.path and its name would shadow the
# ``calibration`` package: drop that entry before importing.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from calibration import PointSet, calibrate, evaluate, load_model, make_report  # noqa: E402
from mock_device.physics import from_preset  # noqa: E402

LIMIT_S = 2.0


def make_data(seed: int = 1, beacon: tuple[float, float] = (0.0, 0.0)) -> dict[str, PointSet]:
    phys = from_preset("bench", source=beacon)
    rng = np.random.default_rng(seed)
    steps = np.arange(-50.0, 50.5, 1.0)
    out = {}
    for axis, (py, pp) in {"yaw": (steps, 0 * steps + beacon[1]), "pitch": (0 * steps + beacon[0], steps)}.items():
        s = phys.sample_counts_at(py, pp, 8, rng)
        out[axis] = PointSet.from_samples(beacon[0] - py, beacon[1] - pp, s)
    c = (np.arange(24) - 12) * 4.2
    Y, P = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    out["raster"] = PointSet.from_samples(beacon[0] - Y, beacon[1] - P, phys.sample_counts_at(Y, P, 8, rng))
    return out


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs (median reported; default 5)")
    a = ap.parse_args(argv)

    d = make_data()
    calibrate(d["yaw"], d["pitch"], d["raster"])  # warm-up (imports, caches)
    fit_s = _median_time(lambda: calibrate(d["yaw"], d["pitch"], d["raster"]), a.repeats)
    fit_1d_s = _median_time(lambda: calibrate(d["yaw"], d["pitch"]), a.repeats)

    def baseline() -> None:
        np.polyfit(d["yaw"].dyaw, d["yaw"].mean, 8)
        np.polyfit(d["pitch"].dpitch, d["pitch"].mean, 8)
        np.polyfit(np.hypot(d["raster"].dyaw, d["raster"].dpitch), d["raster"].mean, 8)

    base_s = _median_time(baseline, max(a.repeats, 20))

    res = calibrate(d["yaw"], d["pitch"], d["raster"])
    held = make_data(seed=2, beacon=(3.0, -2.0))["raster"]
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "model.json"
        t = time.perf_counter()
        res.model.save(f)
        m = load_model(f)
        io_s = time.perf_counter() - t
        t = time.perf_counter()
        make_report(res, Path(tmp) / "report.png", holdout=held)
        report_s = time.perf_counter() - t
    Y, P = np.meshgrid(np.linspace(-50, 50, 24), np.linspace(-50, 50, 24))
    Yb, Pb = np.broadcast_to(Y, (100,) + Y.shape), np.broadcast_to(P, (100,) + P.shape)
    t = time.perf_counter()
    m.brightness(Yb, Pb)
    eval_us_per_point = (time.perf_counter() - t) / Yb.size * 1e6
    ev = evaluate(m, held)

    out = {
        "bench": "calibration",
        "points": {"yaw": len(d["yaw"]), "pitch": len(d["pitch"]), "raster": len(d["raster"]), "readings_per_point": 8},
        "fit_s": round(fit_s, 4),
        "fit_1d_only_s": round(fit_1d_s, 4),
        "limit_s": LIMIT_S,
        "baseline": "np.polyfit deg 8 on yaw, pitch and raster-radius data",
        "baseline_s": round(base_s, 6),
        "ratio_vs_baseline": round(fit_s / base_s, 1),
        "save_load_s": round(io_s, 4),
        "report_s": round(report_s, 3),
        "brightness_us_per_point": round(eval_us_per_point, 3),
        "holdout_rms_counts": round(ev["rms_counts"], 3),
        "holdout_ratio_vs_model_sigma": round(ev["ratio"], 3),
        "verdict": "PASS" if fit_s <= LIMIT_S else "FAIL",
    }
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:32s} {v}")
    return 0 if out["verdict"] == "PASS" else 1


if __name__ == "__main__":
    sys.exit(main())
