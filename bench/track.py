"""Tracking a moving beacon and finding two: accuracy and speed on the simulated bench module.

    python bench/track.py                 human-readable lines with the targets
    python bench/track.py --json          one JSON object
    python bench/track.py --quick         fewer runs (a smoke run)
    python bench/track.py --write-docs    also rewrite the measured block of docs/TRACKING.md and its plot

The model is calibrated on the simulated module's sweeps with a raster (``evaluate --raster``), 8 samples
per reading, the mock's settle time. OpenBLAS is held to one thread: on a busy 2-core host its threads
make the policy's small matrix product 20-40x slower (measured: 0.5 ms vs 21 ms).

Keys and targets:
    track_rms_deg_5dps            RMS error after lock, circle of 20° radius at 5°/s, on the in-process
                                  mock through `seres-hil track`'s code path (module time stamps)     <= 3
    track_rms_deg_10dps           the same at 10°/s                                                   <= 4.2
    acquire_readings_p90          readings from a flat prior to a 90 % region of <= 1 cell (17.6 deg²,
                                  one part), beacon on a 5°/s circle (simulated readings)            <= 10
    lost_track_recovered_frac     the beacon jumps 40° mid-run: runs whose peak cell is within 1 cell of
                                  the new place, region within 2 cells, in <= 12 readings             >= 0.95
    two_beacons_found_frac        two beacons >= 25° apart, <= 16 readings, both within 1 cell        >= 0.9
    one_beacon_false_second_frac  one beacon, a second one reported                                   <= 0.05
    track_step_ms                 one filter step + one policy choice (median)                        <= 20
Figures: the error curve against speed x reading interval (speeds 2.5-20°/s, extra waits 0-1 s per
reading; the motion model's speed (`track --speed`) set to the beacon's; the RMS over every reading
after the first whose 90 % region is within 2 cells, and the
fraction of those readings whose region is), the info policy against the paper's weighted random
sampling.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: see the module docstring

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from mock_device.paths import CirclePath, JumpPath  # noqa: E402
from mock_device.physics import from_preset  # noqa: E402
from seres_hil.evaluate import calibrate_on_mock, servo_error_deg  # noqa: E402
from seres_hil.grid import Grid  # noqa: E402
from seres_hil.link import Module  # noqa: E402
from seres_hil.localize.active import ActivePolicy  # noqa: E402
from seres_hil.localize.track import TrackConfig, Tracker, choose_pose, run_track  # noqa: E402
from seres_hil.track import in_process_mock, simulated_module, track_on_module, two_beacon_trials  # noqa: E402

TARGETS = {
    "track_rms_deg_5dps": ("<=", 3.0),
    "track_rms_deg_10dps": ("<=", 4.2),
    "acquire_readings_p90": ("<=", 10),
    "lost_track_recovered_frac": (">=", 0.95),
    "two_beacons_found_frac": (">=", 0.9),
    "one_beacon_false_second_frac": ("<=", 0.05),
    "track_step_ms": ("<=", 20.0),
}
ONE_CELL_DEG2 = 4.2 ** 2
DOCS = _HERE.parent / "docs" / "TRACKING.md"
PLOT = _HERE.parent / "docs" / "tracking_error.png"


def circle_at(speed: float, rng: np.random.Generator, radius: float = 20.0) -> CirclePath:
    """A 20° circle at ``speed`` deg/s, its centre uniform in ±15° (so it stays in the ±45° workspace)."""
    c = rng.uniform(-15, 15, 2)
    return CirclePath(radius, 2 * math.pi * radius / speed, float(c[0]), float(c[1]), spec="circle")


def mock_rms(model, speed: float, runs: int, duration: float, seed: int) -> dict:
    """Pooled RMS after lock over runs of `track_on_module` on the in-process mock (module time)."""
    rng = np.random.default_rng(seed)
    sq, n, locks = 0.0, 0, []
    for k in range(runs):
        c = rng.uniform(-15, 15, 2)
        period = 2 * math.pi * 20 / speed
        url = f"mock://?preset=bench&path=circle:20,{period:.4f},{c[0]:.2f},{c[1]:.2f}&seed={seed + k}&time_scale=0"
        dev, port, cleanup = in_process_mock(url)
        try:
            with Module(port) as mod:
                res = track_on_module(mod, model, duration_s=duration, truth=dev.truth)
        finally:
            cleanup()
        if res["rms_deg"] is None:
            return {"rms_deg": None, "runs": runs, "unlocked_runs": 1}
        sq += res["rms_deg"] ** 2 * res["scored_readings"]
        n += res["scored_readings"]
        locks.append(res["lock_reading"])
    return {"rms_deg": round(math.sqrt(sq / n), 3), "runs": runs, "lock_reading_max": int(max(locks)),
            "readings": n}


def sim_run(model, policy, path, *, readings: int | None = None, duration: float | None = None, kind: str = "info",
            wait: float = 0.0, seed: int = 0, speed_cfg: float = 10.0, t0: float = 0.0, times: list | None = None):
    """One simulated tracking run; returns (records, truths (R, 2))."""
    rng = np.random.default_rng(seed)
    read, truth = simulated_module(from_preset("bench"), path, 8, rng, *servo_error_deg("bench"),
                                   extra_wait_s=wait, t0_s=t0)
    tr = Tracker(model, 8, policy.grid, TrackConfig(speed_deg_s=speed_cfg))
    truths: list = []

    def rd(pose):
        out = read(pose)
        truths.append(truth())
        return out

    if times is not None:  # time one filter step + one policy choice
        t_next, pose = 0.0, None
        for _ in range(readings or 40):
            a = time.perf_counter()
            pose, _ = choose_pose(tr, policy, kind, t_next, rng)
            rep, c, t_ms = rd(pose)
            tr.update(rep, c, t_ms)
            times.append(time.perf_counter() - a)
            t_next = t_ms + 90.0
        return [], np.array(truths)
    recs = run_track(tr, policy, rd, kind=kind, duration_s=duration, max_readings=readings,
                     rng=np.random.default_rng(seed + 1))
    return recs, np.array(truths)


def acquire(model, policy, runs: int, seed: int) -> dict:
    got = []
    for k in range(runs):
        rng = np.random.default_rng(seed + k)
        path = circle_at(5.0, rng)
        recs, _ = sim_run(model, policy, path, readings=40, seed=seed + k, t0=float(rng.uniform(0, 25)))
        hit = [i + 1 for i, r in enumerate(recs)
               if r["estimate_deg"] and r["credible90"]["parts"] == 1 and r["credible90"]["area_deg2"] <= ONE_CELL_DEG2]
        got.append(hit[0] if hit else 41)
    return {"acquire_readings_p90": float(np.percentile(got, 90)), "acquire_readings_median": float(np.median(got)),
            "acquire_runs": runs}


def lost(model, policy, runs: int, seed: int) -> dict:
    grid, ok, after = Grid(), [], []
    for k in range(runs):
        rng = np.random.default_rng(seed + k)
        while True:
            a = rng.uniform(-40, 40, 2)
            th = rng.uniform(0, 2 * math.pi)
            b = a + 40 * np.array([math.cos(th), math.sin(th)])
            if np.abs(b).max() <= 45:
                break
        path = JumpPath(*a, *b, at_s=4.0, spec="jump")
        recs, truths = sim_run(model, policy, path, duration=7.0, seed=seed + k)
        t = np.array([r["t_ms"] for r in recs]) / 1000.0
        j = int(np.searchsorted(t, 4.0))  # the first reading after the jump
        tc = grid.deg_to_cell(*b)
        rec_at = None
        for i in range(j, min(j + 12, len(recs))):
            r = recs[i]
            if r["peak_cell"] and max(abs(r["peak_cell"][0] - tc[0]), abs(r["peak_cell"][1] - tc[1])) <= 1 \
                    and r["within_2_cells"]:
                rec_at = i - j + 1
                break
        ok.append(rec_at is not None)
        after.append(rec_at if rec_at else 13)
    return {"lost_track_recovered_frac": float(np.mean(ok)), "lost_readings_to_recover_p90": float(np.percentile(after, 90)),
            "lost_runs": runs}


def curve(model, policy, speeds, waits, runs: int, duration: float, seed: int, kinds=("info", "random")) -> list[dict]:
    rows = []
    for kind in kinds:
        for v in speeds:
            for w in waits:
                sq, n, intervals, unlocked, inside = 0.0, 0, [], 0, []
                for k in range(runs):
                    rng = np.random.default_rng(seed + 97 * k)
                    recs, truths = sim_run(model, policy, circle_at(v, rng), duration=duration, kind=kind, wait=w,
                                           seed=seed + 97 * k, speed_cfg=v)
                    intervals.append((recs[-1]["t_ms"] - recs[0]["t_ms"]) / 1000.0 / (len(recs) - 1))
                    first = next((i for i, r in enumerate(recs) if r["within_2_cells"]), None)
                    if first is None:
                        unlocked += 1
                        continue
                    est = np.array([r["estimate_deg"] if r["estimate_deg"] else [np.nan] * 2 for r in recs[first + 1:]])
                    err = np.hypot(*(est - truths[first + 1:]).T)
                    err = np.where(np.isfinite(err), err, 90.0)  # a reading that names no place: a miss
                    sq += float((err ** 2).sum())
                    n += err.size
                    inside.extend(r["within_2_cells"] for r in recs[first + 1:])
                dt = float(np.mean(intervals))
                rows.append({"policy": kind, "speed_deg_s": v, "extra_wait_s": w, "interval_s": round(dt, 4),
                             "speed_x_interval_deg": round(v * dt, 3),
                             "rms_deg": round(math.sqrt(sq / n), 3) if n else None, "unlocked_runs": unlocked,
                             "within_2_cells_frac": round(float(np.mean(inside)), 3) if inside else None,
                             "runs": runs})
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for kind, mk in (("info", "o-"), ("random", "s--")):
        for v in sorted({r["speed_deg_s"] for r in rows}):
            pts = [(r["speed_x_interval_deg"], r["rms_deg"]) for r in rows
                   if r["policy"] == kind and r["speed_deg_s"] == v and r["rms_deg"] is not None]
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, mk, label=f"{kind}, {v:g}°/s", alpha=0.85)
    ax.axhline(4.2, color="grey", lw=0.8, ls=":")
    ax.text(0.02, 4.3, "one paper cell (4.2°)", color="grey", fontsize=8, transform=ax.get_yaxis_transform())
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("speed × reading interval (degrees moved between readings)")
    ax.set_ylabel("RMS error after acquisition (degrees)")
    ax.set_title("Tracking error on the simulated bench module (20° circles, 8 samples)", fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_docs(rows: list[dict], out: dict) -> None:
    lines = ["| policy | speed °/s | extra wait s | interval s | speed × interval ° | RMS after acquisition ° | "
             "region ≤ 2 cells | runs never acquired |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rms = "—" if r["rms_deg"] is None else f"{r['rms_deg']:.2f}"
        lines.append(f"| {r['policy']} | {r['speed_deg_s']:g} | {r['extra_wait_s']:g} | {r['interval_s']:.3f} | "
                     f"{r['speed_x_interval_deg']:.2f} | {rms} | {r['within_2_cells_frac']} | {r['unlocked_runs']}/{r['runs']} |")
    keys = "\n".join(f"| `{k}` | {out.get(k)} | {TARGETS[k][0]} {TARGETS[k][1]} |" for k in TARGETS)
    block = ("<!-- measured:start (bench/track.py --write-docs) -->\n"
             f"Measured with `python bench/track.py --write-docs{' --quick' if out.get('quick') else ''}` "
             f"({out['host_note']}).\n\n| key | measured | target |\n|---|---|---|\n{keys}\n\n"
             + "\n".join(lines) + "\n\n![tracking error](tracking_error.png)\n<!-- measured:end -->")
    text = DOCS.read_text()
    a, b = text.index("<!-- measured:start"), text.index("<!-- measured:end -->") + len("<!-- measured:end -->")
    DOCS.write_text(text[:a] + block + text[b:])


def verdicts(out: dict) -> dict:
    res = {}
    for k, (op, lim) in TARGETS.items():
        v = out.get(k)
        res[k] = v is not None and (v <= lim if op == "<=" else v >= lim)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--model", help="calibration file instead of calibrating on the mock")
    ap.add_argument("--write-docs", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    say = (lambda t: print(f"bench/track: {t}", file=sys.stderr, flush=True))
    t_all = time.time()
    if a.model:
        from calibration import load_model

        model = load_model(a.model)
    else:
        say("calibrating on the simulated bench module (raster)")
        model = calibrate_on_mock("bench", None, 1001, True)
    policy = ActivePolicy(model, 8)
    q = a.quick
    out: dict = {"quick": q}
    for v in (5.0, 10.0):
        say(f"tracking on the in-process mock at {v:g} deg/s")
        r = mock_rms(model, v, 2 if q else 4, 15.0 if q else 30.0, a.seed + int(v))
        out[f"track_rms_deg_{int(v)}dps"] = r["rms_deg"]
        out[f"track_{int(v)}dps"] = r
    say("acquisition from a flat prior")
    out.update(acquire(model, policy, 10 if q else 40, a.seed + 100))
    say("lost track: a 40 degree jump")
    out.update(lost(model, policy, 8 if q else 40, a.seed + 200))
    say("two beacons and one")
    slop, quant = servo_error_deg("bench")
    two = two_beacon_trials(model, from_preset("bench"), 10 if q else 40, np.random.default_rng(a.seed + 300), slop, quant)
    one = two_beacon_trials(model, from_preset("bench"), 10 if q else 40, np.random.default_rng(a.seed + 400), slop,
                            quant, beacons=1)
    out.update(two_beacons_found_frac=two["found"], one_beacon_false_second_frac=one["false_second"],
               two_beacons_trials=two["trials"], two_beacons_readings_mean=two["readings_mean"],
               one_beacon_found_frac=one["found"])
    times: list = []
    sim_run(model, policy, circle_at(5.0, np.random.default_rng(7)), readings=60, times=times)
    out["track_step_ms"] = round(float(np.median(times[5:])) * 1000.0, 2)
    say("the error curve")
    rows = curve(model, policy, (2.5, 5.0, 10.0, 20.0), (0.0, 0.15, 0.4, 1.0), 1 if q else 2, 12.0 if q else 20.0,
                 a.seed + 500, kinds=("info", "random"))
    out["curve"] = rows
    out["seconds"] = round(time.time() - t_all, 1)
    out["host_note"] = f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end"
    out["targets_met"] = verdicts(out)
    if a.write_docs:
        plot(rows, PLOT)
        write_docs(rows, out)
    if a.json:
        print(json.dumps(out))
    else:
        for k, (op, lim) in TARGETS.items():
            print(f"{k:32s} {out[k]!s:>10}  target {op} {lim}  {'ok' if out['targets_met'][k] else 'MISSED'}")
        for r in rows:
            print(f"  {r['policy']:6s} {r['speed_deg_s']:5.1f} deg/s wait {r['extra_wait_s']:4.2f} s: "
                  f"v*dt {r['speed_x_interval_deg']:6.2f} deg -> RMS {r['rms_deg']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
