"""Replicate the paper's Tables 1 and 2 on the mock, with the same commands a bench user types.

    python bench/replicate.py [--out DIR] [--preset bench] [--distance 30]

1. ``seres-hil sweep`` yaw and pitch on the mock, ``seres-hil calibrate`` -> model.json (the paper's model
   came from 1D sweeps only, so no raster here);
2. one ``seres-hil trial --log`` per trial of the paper, the beacon placed where the paper placed it (the
   mock's ``source=``; the operator's ``--truth`` says the same), EIM trials with both out-of-range
   substitutes (50°/50° and 45°/36°), B-b with half the ring σ of B-c;
3. ``seres-hil trials table`` prints both tables; ``seres-hil evaluate`` gives the Monte Carlo rows of
   the bench preset over the whole workspace (the other rows of docs/RESULTS.md: the commands there);
4. the paper's own root finding as a reference: every EIM trial's logged ellipses intersected again with
   the paper-literal Newton-Raphson (``solver="newton"``, `seres_hil.localize.newton`) beside the closed
   form the tool uses, to show that the replication does not depend on the solver (``newton_reference.txt``).
Everything lands in ``--out`` (default ``replicate-out/``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Run as a script, this file's directory comes first on sys.path, and bench/calibration.py would shadow the
# ``calibration`` package that seres_hil.localize imports (newton_reference): drop that entry.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]

TRIAL_DONE = (0, 1)  # `trial` exits 1 when every method's verdict is FAIL: a result, logged like any other
EIM_TRIALS = [("I-a", (17, 17)), ("I-b", (0, 0)), ("I-c", (-50, -50)), ("I-d", (-30, 25))]
CELL = 4.2
GRID_TRIALS = [  # name, beacon cell, method, ring sigma (deg)
    ("B-a", (16, 16), "bayes-ring", 8.4),
    ("B-b", (12, 12), "bayes-ring", 4.2),
    ("B-c", (12, 12), "bayes-ring", 8.4),
    ("B-d", (16, 16), "bayes-ring", 8.4),
    ("E-a", (12, 12), "elfes", 8.4),
    ("E-b", (0, 0), "elfes", 8.4),
]


def run(*args: str, ok: tuple[int, ...] = (0,)) -> str:
    r = subprocess.run([sys.executable, "-m", "seres_hil", *args], capture_output=True, text=True, cwd=ROOT)
    if r.returncode not in ok:
        raise SystemExit(f"seres-hil {' '.join(args)} failed (exit {r.returncode}):\n{r.stdout}{r.stderr}")
    return r.stdout


def newton_reference(log: Path) -> str:
    """EIM of every logged EIM trial again, closed form against the paper's Newton: a small table."""
    import json

    import numpy as np

    from seres_hil.localize import eim_ellipses

    lines = ["Trial               closed form           paper's Newton        |difference|"]
    for text in log.read_text().splitlines():
        r = json.loads(text)
        det = r.get("details", {}).get("eim") if r.get("record") == "trial" else None
        if not det:
            continue
        e = np.array(det["ellipses"], float)
        res = [eim_ellipses(*e.T, out_of_range=det["out_of_range"], solver=s) for s in ("closed", "newton")]

        def fmt(x):
            return "insufficient" if x.estimate_deg is None else f"({x.estimate_deg[0]:6.2f}, {x.estimate_deg[1]:6.2f})"
        diff = ("—" if any(x.estimate_deg is None for x in res)
                else f"{np.hypot(*(res[0].estimate_deg - res[1].estimate_deg)):.1e}°")
        lines.append(f"{r.get('name', ''):19s} {fmt(res[0]):21s} {fmt(res[1]):21s} {diff}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="replicate-out")
    ap.add_argument("--preset", default="bench")
    ap.add_argument("--distance", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    out = (ROOT / a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    base = f"mock://?preset={a.preset}&time_scale=0&distance={a.distance}"
    for axis in ("yaw", "pitch"):
        f = out / f"{axis}.jsonl"
        f.unlink(missing_ok=True)
        run("sweep", "--port", f"{base}&seed={a.seed}", "--axis", axis, "--out", str(f), "--distance",
            str(a.distance), "--no-progress")
    model = out / "model.json"
    run("calibrate", str(out / "yaw.jsonl"), str(out / "pitch.jsonl"), "-o", str(model), "--force")  # a re-run replaces it
    log = out / "trials.jsonl"
    log.unlink(missing_ok=True)
    seed = a.seed + 100
    for name, (y, p) in EIM_TRIALS:
        for oor in ("50,50", "45,36"):
            seed += 1
            run("trial", "--port", f"{base}&seed={seed}&source={y},{p}", "--model", str(model), "--method", "eim",
                f"--truth={y},{p}", "--oor", oor, "--name", f"{name} ({oor.replace(',', '/')})", "--log", str(log),
                ok=TRIAL_DONE)
    for name, (i, j), method, sigma in GRID_TRIALS:
        y, p = round((i - 12) * CELL, 2), round((j - 12) * CELL, 2)
        y, p = max(min(y, 50.0), -50.0), max(min(p, 50.0), -50.0)
        seed += 1
        run("trial", "--port", f"{base}&seed={seed}&source={y},{p}", "--model", str(model), "--method", method,
            f"--truth={y},{p}", "--sigma-deg", str(sigma), "--name", name, "--log", str(log), ok=TRIAL_DONE)
    tables = run("trials", "table", str(log))
    (out / "tables.txt").write_text(tables)
    print(tables)
    ref = newton_reference(log)
    (out / "newton_reference.txt").write_text(ref + "\n")
    print(ref)
    mc = run("evaluate", "--preset", a.preset, "--trials", "1000", "--seed", str(a.seed), "--model", str(model),
             "--plot", str(out / "errors.png"))
    (out / "montecarlo.txt").write_text(mc)
    print(mc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
