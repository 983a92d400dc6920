"""Light at any range: the range-aware adaptive localizer on the simulated bench module.

    python bench/range.py            human-readable lines with the targets
    python bench/range.py --json     one JSON object
    python bench/range.py --quick    fewer trials (a smoke run)

A model set is calibrated on the simulated ``bench`` module at 20, 30, 45 and 60 cm (yaw and pitch sweeps
in both directions and the 24 x 24 raster at each, the beacon moved by the mock's ``set_distance``; the
pose uncertainty calibrated from the two directions). Beacons uniform over ±50° in direction and 20-60 cm
in range; adaptive, <= 12 readings of 8 samples; the mock's servo (reported pose = the command,
quantized; the shaft through 0.6° of backlash plus 0.1° slop).

Keys and targets:
    range_p90_cells         p90 Chebyshev distance, peak cell to truth cell (paper grid)        <= 1
    range_median_rel_err    median |range - truth| / truth                                      <= 0.10
    range_p90_rel_err       p90 of the same                                                      <= 0.25
    single_model_p90_cells  the same beacons with the 30 cm model only (no target)             reported
    slop_gain_median_deg    median error of the fine estimate without the servo term (the reported
                            pose taken as exact: no play, no blur) minus with it (the calibrated
                            play applied to the commanded poses, `seres_hil.localize.servo_play`,
                            and the slop's blur); same beacons, same readings' seeds              >= 0
    locate_step_ms          one policy choice with the range axis: 441 candidates x 13 table
                            ranges x 5625 cells, at most 400 (range, cell) states after pruning
                            1e-3 of the mass; median over the beliefs of real trials after 1-6
                            readings                                                              <= 50
Figures (no target): direction_only_step_ms (the direction-only policy's step, measured at the same
time: the yardstick on a busy host), range_coverage90, readings_mean, policy_setup_s, calibration_s, pose_sigma_deg,
update_ms (one belief update, 25 ranges x 5625 cells), and with --compare the paper plan's
bayes-range and eim-evidence rows (docs/RESULTS.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

TARGETS = {"range_p90_cells": ("<=", 1), "range_median_rel_err": ("<=", 0.10), "range_p90_rel_err": ("<=", 0.25),
           "slop_gain_median_deg": (">=", 0.0), "locate_step_ms": ("<=", 50.0)}


def step_ms(mset, seed: int) -> tuple[float, float, float]:
    """(median choose ms, median update ms, policy setup s) over beliefs of real trials."""
    from mock_device.physics import from_preset
    from seres_hil.evaluate_range import ServoSim, ranged_reader
    from seres_hil.localize.ranged import RangedPolicy

    t0 = time.perf_counter()
    pol = RangedPolicy(mset, 8)
    setup = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    src = rng.uniform(-50, 50, size=(4, 2))
    dist = rng.uniform(20, 60, size=4)
    read = ranged_reader(from_preset("bench"), src, dist, 8, rng, ServoSim(4, 0.6, 0.1, 0.1, rng))
    choose, update = [], []
    for t in range(4):
        b = pol.new_belief()
        c = pol.first_choice[0]
        for _ in range(6):
            rep, cnt = read(np.array([t]), pol.candidates[c][None])
            t1 = time.perf_counter()
            b.update(mset, rep[0], cnt[0], 8)
            update.append(time.perf_counter() - t1)
            t1 = time.perf_counter()
            c, _ = pol.choose(np.exp(b.log_cells), float(b.p_none))
            choose.append(time.perf_counter() - t1)
    return float(np.median(choose) * 1e3), float(np.median(update) * 1e3), setup


def direction_only_step_ms(mset, seed: int) -> float:
    """The same step of the direction-only policy with the set's 30 cm model, measured now (a yardstick
    for a busy host: bench/active.py's next_pose_ms, target 20 ms on a quiet one)."""
    from seres_hil.localize.active import ActivePolicy
    from seres_hil.localize.sequential import Belief

    pol = ActivePolicy(mset.reference, 8)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(4):
        b = Belief(pol.grid)
        c = pol.first_choice[0]
        for _ in range(6):
            b.update(mset.reference, pol.candidates[c], np.asarray(float(rng.uniform(2, 120))), 8)
            t1 = time.perf_counter()
            c, _ = pol.choose(np.exp(b.log_cells), float(b.p_none))
            out.append(time.perf_counter() - t1)
    return float(np.median(out) * 1e3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quick", action="store_true", help="fewer trials (smoke run)")
    ap.add_argument("--trials", type=int, default=None, help="trials (default 100; --quick 30)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--compare", action="store_true", help="add the paper plan's bayes-range and eim-evidence rows")
    ap.add_argument("--model", help="a model set file to use instead of calibrating one")
    a = ap.parse_args()
    trials = a.trials or (30 if a.quick else 100)
    from calibration import load_model
    from seres_hil.calibrate_set import calibrate_set_on_mock
    from seres_hil.evaluate_range import evaluate_range
    from seres_hil.localize.ranged import RangedPolicy

    say = (lambda t: print(t, file=sys.stderr, flush=True)) if not a.json else (lambda t: None)
    t0 = time.perf_counter()
    mset = load_model(a.model) if a.model else calibrate_set_on_mock("bench", [20, 30, 45, 60], 1000 + a.seed, raster=True,
                                                                      progress=say)
    cal_s = time.perf_counter() - t0
    methods = ("adaptive-range", "adaptive-30cm") + (("bayes-range", "eim-evidence") if a.compare else ())
    res = evaluate_range(mset, trials=trials, seed=a.seed, methods=methods, progress=say)
    m = res["methods"]
    ar, single = m["adaptive-range"], m["adaptive-30cm"]
    say("slop: the same trials with pose_sigma_deg = 0")
    from seres_hil.evaluate_range import _adaptive
    from mock_device.physics import from_preset

    rng = np.random.default_rng(a.seed)  # the beacons evaluate_range drew
    src = rng.uniform(-50, 50, size=(trials, 2))
    dist = rng.uniform(20, 60, size=trials)
    noslop, _ = _adaptive(RangedPolicy(mset, 8, pose_sigma_deg=0.0, servo_model=False), from_preset("bench"), src, dist, 8, a.seed + 1,
                          (0.6, 0.1, 0.1), 12, 4.2)
    say("timing one policy step")
    ch, up, setup = step_ms(mset, a.seed)
    ref = direction_only_step_ms(mset, a.seed)
    out = {"trials": trials, "seed": a.seed, "models_at_cm": [20, 30, 45, 60], "distance_range_cm": [20, 60],
           "range_p90_cells": ar["p90_cells"], "range_median_rel_err": ar["range_median_rel_err"],
           "range_p90_rel_err": ar["range_p90_rel_err"], "range_coverage90": ar.get("range_coverage90"),
           "range_median_deg": ar["median_deg"], "readings_mean": ar["readings_mean"],
           "single_model_p90_cells": single["p90_cells"], "single_model_median_deg": single["median_deg"],
           "slop_gain_median_deg": round(noslop["median_deg"] - ar["median_deg"], 4),
           "no_slop_median_deg": noslop["median_deg"], "pose_sigma_deg": mset.pose_sigma_deg,
           "locate_step_ms": round(ch, 2), "direction_only_step_ms": round(ref, 2), "update_ms": round(up, 2), "policy_setup_s": round(setup, 2),
           "calibration_s": round(cal_s, 1), "methods": m}
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            if k == "methods":
                continue
            t = TARGETS.get(k)
            mark = ""
            if t is not None and v is not None:
                ok = v <= t[1] if t[0] == "<=" else v >= t[1]
                mark = f"   target {t[0]} {t[1]}: {'PASS' if ok else 'FAIL'}"
            print(f"{k:26s} {v}{mark}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
