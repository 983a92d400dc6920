"""Accuracy, honesty and speed of the active (information-gain) localizer, on the simulated bench module.

    python bench/active.py            human-readable lines with the targets
    python bench/active.py --json     one JSON object
    python bench/active.py --quick    fewer trials (a smoke run; the coverage figure is then too noisy)

The model is calibrated on the simulated module's sweeps with a raster (as `evaluate --raster` does:
real yaw, pitch and raster sweeps through the client and the fits), 8 samples per reading. Beacons are
uniform over the whole ±50° workspace of the ``bench`` preset.

Keys and targets:
    adaptive_p90_cells_8       p90 Chebyshev distance, peak cell to truth cell, <= 8 readings       <= 1
    adaptive_median_deg_8      median error of the fine estimate, <= 8 readings, degrees           <= 1.0
    adaptive_p90_deg_12        p90 error of the fine estimate, <= 12 readings, degrees             <= 3.0
    credible90_coverage        truth inside the reported 90 % region, 12-reading trials (>= 1000)  0.87-0.93
    not_found_rate_no_source   trials with no beacon in view that end not-found                    >= 0.99
    next_pose_ms               one policy choice among the 441 candidates (21 x 21 at 5°), at the
                               belief resolution it uses (1.4° cells, at most 1500 cells, 1e-3 of the
                               mass pruned) and its quadrature on half-sigma reading bins; median over
                               the beliefs of real trials after 2-6 readings                          <= 20
    adaptive_trials_per_s      simulated trials of <= 8 readings per second, one process            >= 50
    evaluate_all_2000_s        wall time of `seres-hil evaluate --trials 2000 --methods all`,
                               calibration included (a subprocess)                                   <= 15
Figures (no target): readings_mean_8, readings_p90_8, status fractions, policy_setup_s (building the
tables for one model: about one second, once per process). BLAS runs on one thread (set here).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

# "one core": BLAS threads would only contend with the process's own work on a 2-core host
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from mock_device.physics import from_preset  # noqa: E402
from seres_hil.evaluate import calibrate_on_mock, servo_error_deg  # noqa: E402
from seres_hil.evaluate_adaptive import run_adaptive_trials, score_adaptive  # noqa: E402
from seres_hil.grid import Grid  # noqa: E402
from seres_hil.localize.active import ActivePolicy  # noqa: E402
from seres_hil.localize.adaptive import run_adaptive  # noqa: E402
from seres_hil.evaluate_adaptive import simulated_reader  # noqa: E402

TARGETS = {
    "adaptive_p90_cells_8": ("<=", 1),
    "adaptive_median_deg_8": ("<=", 1.0),
    "adaptive_p90_deg_12": ("<=", 3.0),
    "credible90_coverage": ("in", (0.87, 0.93)),
    "not_found_rate_no_source": (">=", 0.99),
    "next_pose_ms": ("<=", 20.0),
    "adaptive_trials_per_s": (">=", 50.0),
    "evaluate_all_2000_s": ("<=", 15.0),
}


def met(key: str, value: float | None) -> bool | None:
    if value is None:
        return None
    op, t = TARGETS[key]
    if op == "<=":
        return value <= t
    if op == ">=":
        return value >= t
    return t[0] <= value <= t[1]


def next_pose_ms(policy: ActivePolicy, model: object, rng: np.random.Generator) -> float:
    """Median time of one `ActivePolicy.choose` on the beliefs of real trials after 2..6 readings."""
    phys = from_preset("bench")
    sources = rng.uniform(-50, 50, (20, 2))
    beliefs: list[tuple[np.ndarray, float]] = []

    def keep(_t: int, _rec: dict) -> None:
        pass

    for r in (2, 3, 4, 5, 6):
        run = run_adaptive(policy, simulated_reader(phys, sources, policy.samples, rng, *servo_error_deg("bench")),
                           len(sources), max_readings=r, stop_deg=0.0, on_step=keep)
        for t in range(len(sources)):
            beliefs.append((np.exp(run.belief.log_cells[t]), float(np.exp(run.belief.log_none[t]))))
    times = []
    for b, pn in beliefs:
        t0 = time.perf_counter()
        policy.choose(b, pn)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def evaluate_all_2000_s() -> float | None:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "seres_hil", "evaluate", "--trials", "2000", "--methods", "all",
                        "--json", "-q"], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        print(f"bench/active: evaluate failed: {r.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return None
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quick", action="store_true", help="fewer trials (smoke run)")
    ap.add_argument("--trials", type=int, default=None, help="trials per accuracy run (default 1000; --quick 150)")
    ap.add_argument("--no-evaluate", action="store_true", help="skip the evaluate_all_2000_s subprocess")
    a = ap.parse_args()
    T = a.trials or (150 if a.quick else 1000)
    grid = Grid()
    model = calibrate_on_mock("bench", None, 1001, True)
    phys = from_preset("bench")
    slop, quant = servo_error_deg("bench")
    out: dict[str, object] = {"trials": T}
    t0 = time.perf_counter()
    policy = ActivePolicy(model, 8, servo_model=False)  # the simulated servo has no move history
    _ = policy.first_choice
    out["policy_setup_s"] = round(time.perf_counter() - t0, 3)

    rng = np.random.default_rng(11)
    src = rng.uniform(-50, 50, (T, 2))
    t0 = time.perf_counter()
    r8 = run_adaptive_trials(model, phys, src, T, 8, rng, slop, quant, max_readings=8)
    dt8 = time.perf_counter() - t0
    s8 = score_adaptive(r8, src, grid)
    out["adaptive_trials_per_s"] = round(T / dt8, 1)
    out["adaptive_p90_cells_8"] = s8["p90_cells"]
    out["adaptive_median_deg_8"] = round(s8["median_deg"], 3) if s8["median_deg"] is not None else None
    out["readings_mean_8"] = round(s8["readings_mean"], 2)
    out["readings_p90_8"] = s8["readings_p90"]
    out["coverage_8"] = round(s8["credible90_coverage"], 3)

    rng = np.random.default_rng(12)
    src = rng.uniform(-50, 50, (T, 2))
    r12 = run_adaptive_trials(model, phys, src, T, 8, rng, slop, quant, max_readings=12)
    s12 = score_adaptive(r12, src, grid)
    out["adaptive_p90_deg_12"] = round(s12["p90_deg"], 3) if s12["p90_deg"] is not None else None
    out["credible90_coverage"] = round(s12["credible90_coverage"], 3)
    out["coverage_se"] = round(float(np.sqrt(0.9 * 0.1 / T)), 3)
    out["status_12"] = s12["status"]

    rng = np.random.default_rng(13)
    n0 = max(T // 5, 100)
    r0 = run_adaptive_trials(model, phys, None, n0, 8, rng, slop, quant, max_readings=12)
    out["not_found_rate_no_source"] = round(score_adaptive(r0, None, grid)["not_found_rate"], 4)
    out["no_source_trials"] = n0

    out["next_pose_ms"] = round(next_pose_ms(policy, model, np.random.default_rng(14)), 2)
    out["evaluate_all_2000_s"] = None if a.no_evaluate else round(evaluate_all_2000_s() or float("nan"), 2)
    out["met"] = {k: met(k, out.get(k)) for k in TARGETS}  # type: ignore[arg-type]
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            if k == "met":
                continue
            verdict = ""
            if k in TARGETS:
                m = out["met"][k]  # type: ignore[index]
                verdict = f"   target {TARGETS[k][0]} {TARGETS[k][1]}: " + ("ok" if m else "MISSED" if m is False else "n/a")
            print(f"{k:28s} {v}{verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
