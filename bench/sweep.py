"""Sweep speed on the mock: ``python bench/sweep.py [--json]``.

Times a default yaw sweep and a default pitch sweep (−50°..50° by 1°, 8 samples a point, 101 points each)
on the in-process mock at time scale 0, through the full path: Module, SweepRunner, JSON Lines writer with
fsync. Target: both together ≤ 3 s. Also reports the same two sweeps over a real pty (mock subprocess),
and the ratio of the pty run to the in-process run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from seres_hil.link import Module  # noqa: E402
from seres_hil.plans import SweepPlan  # noqa: E402
from seres_hil.runner import RunSetup  # noqa: E402
from seres_hil.session import run_sweep  # noqa: E402


def two_sweeps(port: str, out: Path) -> float:
    t0 = time.perf_counter()
    with Module(port) as mod:
        for axis in ("yaw", "pitch"):
            status = run_sweep(mod, SweepPlan(axis=axis, samples=8, settle_ms=20), out / f"{axis}.jsonl", RunSetup())
            assert status == "complete", status
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        for sub in ("a", "b"):
            (Path(d) / sub).mkdir()
        inproc = two_sweeps("mock://?preset=bench&seed=1&time_scale=0", Path(d) / "a")
        proc = subprocess.Popen([sys.executable, "-m", "mock_device", "--preset", "bench", "--time-scale", "0"],
                                stdout=subprocess.PIPE, text=True, cwd=ROOT)
        try:
            port = proc.stdout.readline().strip()
            pty = two_sweeps(port, Path(d) / "b")
        finally:
            proc.terminate()
            proc.wait(5)
    res = {"yaw_pitch_sweeps_s": round(inproc, 3), "yaw_pitch_sweeps_pty_s": round(pty, 3),
           "pty_to_inprocess_ratio": round(pty / inproc, 2), "points": 202, "target_s": 3.0,
           "verdict": "PASS" if max(inproc, pty) <= 3.0 else "FAIL"}
    print(json.dumps(res) if a.json else "\n".join(f"{k:26s} {v}" for k, v in res.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
