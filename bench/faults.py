"""Faults, resets and outages against issue 17's targets: ``python bench/faults.py [--json] [--full]``.

* ``wrong_samples_resets`` (target 0): rasters on the mock (time scale 0), each with one module reset at a
  random request position (half as a request arrives, half as the module sends its reply), through
  ``Module`` + ``SweepRunner``. Every sample is checked against the mock's physics at the pose it is stored
  under (|z| > 6 with the mock's noise σ counts as wrong); the figure is the number of points with a wrong
  sample. 100 positions; 12 × 12 rasters by default, the full 24 × 24 with ``--full``.
* ``complete_5pct_defaults`` (target 576/576, identical to fault-free): ``seres-hil sweep --axis raster``
  at the CLI's defaults with 5 % drop, flip and dup, compared with the fault-free run of the same seed
  (``identical_5pct_defaults``).
* ``complete_10pct_policy`` (target 576/576 in one run): 10 % of each, with the documented retry option
  ``--retries 10``.
* ``outage_5s_survived`` (target true): the raster over ``socket://`` to a mock whose link is silent for
  5 s in every 10 s (time scale 0.5, so the run spans several outages), with the documented reconnect
  option ``--reconnect-s 10`` (the sweep's default). True if it completes with every point in order and
  at its pose.
* ``foreign_origin_refused``, ``no_token_refused`` from ``bench/_faults_ui.py`` and ``overwrite_refusals``
  from ``bench/_faults_files.py`` (other parts of the issue), merged when those files are present.

The three CLI runs are subprocesses started together (they mostly wait on timeouts); takes 2-5 minutes.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mock_device.device import MockModule  # noqa: E402
from mock_device.physics import from_preset  # noqa: E402
from mock_device.tcp_server import TcpServer  # noqa: E402
from seres_hil.datafile import read_records  # noqa: E402
from seres_hil.link import Module  # noqa: E402
from seres_hil.plans import SweepPlan  # noqa: E402
from seres_hil.runner import RunSetup, SweepRunner  # noqa: E402

PHYS = from_preset("bench", (0.0, 0.0), 30.0)  # the physics of every mock below (preset bench, beacon 0,0)
FACE_YAW_STEP_DEG = 90.0
Z_LIMIT = 6.0


def wrong_points(points: list[dict]) -> int:
    """Points with a sample more than Z_LIMIT σ from the mock's physics at the stored pose."""
    bad = 0
    for p in points:
        mu = float(PHYS.expected_counts_at(p["yaw"] + FACE_YAW_STEP_DEG * p["face"], p["pitch"]))
        sigma = max(float(PHYS.noise_sigma(mu - PHYS.ambient_counts)), 0.5)
        bad += any(abs(s - mu) / sigma > Z_LIMIT for s in p["samples"])
    return bad


def resets(positions: int, cells: int, seed: int) -> dict[str, Any]:
    plan = SweepPlan(axis="raster", n_cells=cells, cell_deg=4.2 * 24 / cells, samples=4, settle_ms=0)
    rng = random.Random(seed)
    requests = 2 * plan.n_points + 6  # MOVE + READ a point, the handshake and the settle change
    wrong = incomplete = seen = checked = 0
    t0 = time.perf_counter()
    for k in range(positions):
        fault = "reset_after" if k % 2 == 0 else "reset_after_tx"
        n = rng.randrange(2, requests)
        recs: list[dict] = []
        url = f"mock://?preset=bench&seed={seed + k}&time_scale=0&{fault}={n}"
        with Module(url) as mod:
            status = SweepRunner(mod, plan, RunSetup(), [recs.append]).run()
            seen += mod.counters.resets_seen
        pts = [r for r in recs if r["record"] == "point"]
        incomplete += status != "complete" or [p["index"] for p in pts] != list(range(plan.n_points))
        wrong += wrong_points(pts)
        checked += len(pts)
    return {"wrong_samples_resets": wrong, "reset_runs": positions, "reset_runs_incomplete": incomplete,
            "resets_seen": seen, "reset_points_checked": checked, "reset_raster_cells": cells,
            "reset_seconds": round(time.perf_counter() - t0, 1)}


RASTER = ["--axis", "raster", "--samples", "4", "--json", "--no-progress"]


def start_sweep(port: str, out: Path, *extra: str) -> tuple[subprocess.Popen, float]:
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "sweep", "--port", port, "--out", str(out), *RASTER,
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    return proc, time.perf_counter()


def wait_all(runs: dict[str, tuple[subprocess.Popen, float]]) -> dict[str, float]:
    """Wait for every run; returns each one's duration, seconds (their outputs are a few lines: no pipe fills)."""
    ends: dict[str, float] = {}
    deadline = time.perf_counter() + 1800
    while len(ends) < len(runs) and time.perf_counter() < deadline:
        for k, (proc, t0) in runs.items():
            if k not in ends and proc.poll() is not None:
                ends[k] = round(time.perf_counter() - t0, 1)
        time.sleep(0.05)
    return ends


def finish(proc: subprocess.Popen, secs: float | None, out: Path) -> dict[str, Any]:
    stdout, stderr = proc.communicate(timeout=60)
    try:
        summary = json.loads(stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        summary = {"status": "no summary", "error": stderr.strip().splitlines()[-1:] or [""]}
    try:
        pts = [r for r in read_records(out, tolerate_partial=True) if r["record"] == "point"]
    except (ValueError, OSError):
        pts = []
    return {"summary": summary, "points": pts, "seconds": secs, "exit": proc.returncode}


def in_order(res: dict[str, Any], n: int) -> bool:
    return [p["index"] for p in res["points"]] == list(range(n))


def optional(name: str) -> tuple[dict[str, Any] | None, str | None]:
    """``measure()`` of ``bench/NAME.py`` if that file exists (another part of the issue), else a note."""
    path = Path(__file__).with_name(f"{name}.py")
    if not path.exists():
        return None, f"bench/{name}.py not present"
    try:
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return dict(mod.measure()), None
    except Exception as e:  # noqa: BLE001 - a failing sibling bench is reported, not fatal
        return None, f"bench/{name}.py failed: {type(e).__name__}: {e}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--full", action="store_true", help="reset runs on the full 24 x 24 raster (slower)")
    ap.add_argument("--positions", type=int, default=100, help="reset positions (default 100)")
    a = ap.parse_args()
    n = 576
    with tempfile.TemporaryDirectory(prefix="seres-faults-") as tmp:
        d = Path(tmp)
        base = "mock://?preset=bench&seed=61&time_scale=0"
        dev = MockModule("bench", seed=62, time_scale=0.5)
        srv = TcpServer(dev, outages=(10.0, 5.0))
        srv.start()
        try:
            runs = {
                "clean": start_sweep(base, d / "clean.jsonl"),
                "5pct": start_sweep(base + "&drop=0.05&flip=0.05&dup=0.05", d / "5pct.jsonl"),
                "10pct": start_sweep("mock://?preset=bench&seed=63&time_scale=0&drop=0.1&flip=0.1&dup=0.1",
                                     d / "10pct.jsonl", "--retries", "10"),
                "outage": start_sweep(srv.url, d / "outage.jsonl", "--reconnect-s", "10"),
            }
            out: dict[str, Any] = resets(a.positions, 24 if a.full else 12, seed=1000)
            ends = wait_all(runs)
            res = {k: finish(p, ends.get(k), d / f"{k}.jsonl") for k, (p, _) in runs.items()}
        finally:
            srv.stop()
            dev.stop()
    keys = ("index", "yaw", "pitch", "samples", "device_time_ms")

    def rows(k: str) -> list[list]:
        return [[p[f] for f in keys] for p in res[k]["points"]]

    out["complete_5pct_defaults"] = f"{len(res['5pct']['points'])}/{n}"
    out["identical_5pct_defaults"] = in_order(res["5pct"], n) and rows("5pct") == rows("clean")
    out["complete_10pct_policy"] = f"{len(res['10pct']['points'])}/{n}" + ("" if in_order(res["10pct"], n) else
                                                                          " (not in order)")
    out["outage_5s_survived"] = (res["outage"]["exit"] == 0 and in_order(res["outage"], n)
                                 and wrong_points(res["outage"]["points"]) == 0)
    out["outage_silenced_bytes"] = srv.bytes_silenced
    for k in ("5pct", "10pct", "outage"):
        s = res[k]["summary"]
        out[f"{k}_seconds"] = res[k]["seconds"]
        out[f"{k}_link"] = {c: s.get("link", {}).get(c) for c in ("retries", "timeouts", "crc_errors", "outages",
                                                                   "boot_checks")}
        if s.get("status") != "complete":
            out[f"{k}_error"] = s.get("error")
    out["policy_5pct"] = "CLI defaults (--timeout 0.25 --retries 5 --backoff 1.5 --reconnect-s 10)"
    out["policy_10pct"] = "--retries 10"
    out["policy_outage"] = "--reconnect-s 10"
    notes = []
    for name, keys_ in (("_faults_ui", ("foreign_origin_refused", "no_token_refused")),
                        ("_faults_files", ("overwrite_refusals",))):
        got, note = optional(name)
        for k in keys_:
            out[k] = got.get(k) if got else None
        if got:
            out.update({k: v for k, v in got.items() if k not in out})
        if note:
            notes.append(note)
    if notes:
        out["notes"] = notes
    if a.json:
        print(json.dumps(out))
    else:
        targets = {"wrong_samples_resets": 0, "complete_5pct_defaults": f"{n}/{n}", "identical_5pct_defaults": True,
                   "complete_10pct_policy": f"{n}/{n}", "outage_5s_survived": True,
                   "foreign_origin_refused": True, "no_token_refused": True}
        for k, v in out.items():
            mark = "" if k not in targets else ("  (met)" if v == targets[k] else f"  MISSED (target {targets[k]})")
            print(f"{k:28s} {v}{mark}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
