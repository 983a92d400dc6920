"""``seres-hil track``: follow a moving beacon, one reading at a time, and stream the track.

Every reading is a record (one JSON line with ``--json``, and in ``--log``): the module time, the
commanded and reported pose, the counts, the estimate and its 90 % region, the velocity estimate, and
whether the track was just declared lost. Ctrl-C or ``--duration S`` (module time: the READ replies'
time stamps, so a run at ``time_scale=0`` is deterministic) ends the run with a summary record:

    readings, duration_s, interval_s_mean, lock_reading (the first reading after which the 90 % region
    stays within 2 paper cells), lost_events, rms_deg, truth

On an in-process ``mock://`` port the summary scores the track against the mock's truth, read through
the mock's own Python API after each reading (``MockModule.truth()``; simulation only, labelled so):
``rms_deg`` over the readings after the lock. On any other port ``rms_deg`` is null: nothing on a real
module knows where the beacon is. The filter and policies are `seres_hil.localize.track`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

import numpy as np

from .argtypes import add_baud, baud_of
from .datafile import RecordWriter
from .errors import guarded
from .link import Module

__all__ = ["track_on_module", "track_main", "in_process_mock"]

SIM_LABEL = "mock's truth via its Python API (simulation only; a real port has none)"


def in_process_mock(url: str) -> tuple[Any, str, Callable[[], None]] | None:
    """For a ``mock://`` URL, the in-process module behind it: (module, URL to open, cleanup). A
    ``mock://?preset=...`` URL is built here and registered as an instance (as the demo does) so that its
    truth can be read through the module's own API; ``mock://?instance=NAME`` is looked up. None for any
    other port."""
    if not url.startswith("mock://"):
        return None
    from mock_device.options import options_from_query
    from mock_device.registry import get_instance, register_instance, unregister_instance

    q = {k: v[-1] for k, v in parse_qs(urlparse(url).query, keep_blank_values=True).items()}
    if "instance" in q:
        return get_instance(q["instance"]), url, lambda: None
    dev = options_from_query(q).build().start()
    name = f"track-{uuid.uuid4().hex[:8]}"
    opened = register_instance(name, dev)

    def cleanup() -> None:
        unregister_instance(name)
        dev.stop()

    return dev, opened, cleanup


def track_on_module(
    module: Module,
    model: Any,
    *,
    samples: int = 8,
    policy: str = "info",
    duration_s: float | None = 60.0,
    max_readings: int | None = None,
    seed: int = 0,
    truth: Callable[[], dict] | None = None,
    on_record: Callable[[dict], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    config: Any = None,
) -> dict:
    """Track the beacon on a module. Returns the summary record with ``records`` (every reading).

    ``truth``: the in-process mock's ``truth`` method, for the simulation-only score (None on a real port).
    ``model``: a `SensorModel` (direction only), or a `SensorModelSet`: the tracker's state is then (range,
    cell) and the records carry ``range_cm`` and ``range_interval_cm``.
    """
    from .localize.track import Tracker, run_track

    ident = module.identity
    pol = tracking_policy(
        model, samples, ident.yaw_limits if ident else (-50.0, 50.0), ident.pitch_limits if ident else (-50.0, 50.0)
    )
    tracker = Tracker(model, samples, pol.grid, config, getattr(pol, "ranges", None))
    truths: list[list[float]] = []

    def read(pose: np.ndarray) -> tuple[np.ndarray, float, float]:
        got = module.move(float(pose[0]), float(pose[1]))
        r = module.read(samples)
        if truth is not None:
            t = truth()
            truths.append([t["source_yaw_deg"], t["source_pitch_deg"]])
        return np.array([got.yaw, got.pitch]), float(r.mean), float(r.device_time_ms)

    recs = run_track(
        tracker,
        pol,
        read,
        kind=policy,
        duration_s=duration_s,
        max_readings=max_readings,
        rng=np.random.default_rng(seed),
        on_record=on_record,
        should_stop=should_stop,
    )
    return summarize_track(recs, truths if truth is not None else None, tracker.lost_events, policy)


_RANGED: dict[tuple, Any] = {}


def tracking_policy(model: Any, samples: int, yaw_limits: tuple, pitch_limits: tuple) -> Any:
    """The pose policy for tracking: a plain model's `ActivePolicy` (`locate.adaptive_policy`), or for a model
    set a `RangedPolicy` on the tracker's `TRACK_RANGE_BINS` range bins, one range a bin (built once per set,
    samples and limits: a few seconds)."""
    from calibration.model_set import is_model_set

    from .locate import adaptive_policy

    if not is_model_set(model):
        return adaptive_policy(model, samples, yaw_limits, pitch_limits)
    from .localize.active import candidate_poses
    from .localize.ranged import RangedPolicy, range_axis
    from .localize.track import TRACK_RANGE_BINS

    lim = (max(yaw_limits[0], -50.0), min(yaw_limits[1], 50.0), max(pitch_limits[0], -50.0), min(pitch_limits[1], 50.0))
    key = (model.fingerprint, int(samples), lim)
    if key not in _RANGED:
        _RANGED.clear()
        r = range_axis(model, TRACK_RANGE_BINS)
        _RANGED[key] = RangedPolicy(model, int(samples), candidate_poses(lim[:2], lim[2:]), ranges=r, range_step=1)
    return _RANGED[key]


def summarize_track(
    recs: list[dict], truths: list[list[float]] | None, lost_events: int, policy: str, interrupted: bool = False
) -> dict:
    """The summary record of a run (see the module docstring)."""
    from .localize.track import locked_from, track_rms

    dur = (recs[-1]["t_ms"] - recs[0]["t_ms"]) / 1000.0 if recs else 0.0
    out: dict[str, Any] = {
        "record": "summary",
        "policy": policy,
        "readings": len(recs),
        "duration_s": round(dur, 3),
        "interval_s_mean": round(dur / (len(recs) - 1), 4) if len(recs) > 1 else None,
        "lost_events": int(lost_events),
        "interrupted": interrupted,
        "final": (
            {k: recs[-1][k] for k in ("status", "estimate_deg", "credible90", "velocity_deg_s")} if recs else None
        ),
        "range_cm": recs[-1].get("range_cm") if recs else None,
        "range_interval_cm": recs[-1].get("range_interval_cm") if recs else None,
    }
    k = locked_from(recs)
    out["lock_reading"] = None if k is None else k + 1
    if truths is not None and len(truths) == len(recs):
        sc = track_rms(recs, np.asarray(truths, float)) if recs else {"rms_deg": None}
        out.update(
            rms_deg=sc["rms_deg"],
            max_deg=sc.get("max_deg"),
            scored_readings=sc.get("scored_readings", 0),
            truth=SIM_LABEL,
        )
    else:
        out.update(rms_deg=None, truth=None)
    out["records"] = recs
    return out


# --- CLI ------------------------------------------------------------------------------------------------
def track_parser(prog: str = "seres-hil track") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog,
        allow_abbrev=False,
        description="Track a moving beacon: one reading at a time, each a record (time, pose, counts, estimate, "
        "90%% region, velocity); Ctrl-C or --duration (module time) ends with a summary record.",
        epilog="Example: seres-hil track --model model.json --port 'mock://?preset=bench&path=circle:20,30&seed=2&"
        "time_scale=0' --duration 60 --json. On an in-process mock:// port the summary scores the track "
        "against the mock's truth (simulation only). Exit codes: 0 done (or stopped with Ctrl-C), 2 usage, "
        "port, file or device error.",
    )
    ap.add_argument("--model", required=True, help="calibration file (seres-hil calibrate -o ...)")
    ap.add_argument(
        "--port", default=os.environ.get("SERES_PORT"), help="device path or pyserial URL (default: $SERES_PORT)"
    )
    add_baud(ap)
    ap.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds of module time (default: until Ctrl-C)",
    )
    ap.add_argument(
        "--policy",
        default="info",
        choices=("info", "random"),
        help="where to look next: info (expected information gain over the predicted belief, default) "
        "or random (the paper's weighted random sampling)",
    )
    ap.add_argument("--samples", type=int, default=8, help="ADC samples per reading, 1..28 (default 8)")
    ap.add_argument(
        "--speed",
        type=float,
        default=10.0,
        metavar="DEG_S",
        help="motion model: the beacon's expected angular speed, deg/s (default 10)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the random policy (default 0)")
    ap.add_argument("--log", help="write every record and the summary to this JSON Lines file")
    ap.add_argument("--json", action="store_true", help="one JSON object per line on stdout")
    return ap


def track_main(argv: list[str]) -> int:
    a = track_parser().parse_args(argv)
    return guarded("seres-hil track", lambda: run_track_cli(a))


def run_track_cli(a: argparse.Namespace) -> int:
    from calibration import load_model

    from .localize.track import TrackConfig

    if not a.port:
        raise ValueError("no port given: pass --port PATH|URL or set SERES_PORT")
    if not 1 <= a.samples <= 28:
        raise ValueError(f"--samples {a.samples} is outside 1..28")
    if a.duration is not None and not (a.duration > 0 and math.isfinite(a.duration)):
        raise ValueError(f"--duration {a.duration} must be a positive number of seconds")
    if not (a.speed >= 0 and math.isfinite(a.speed)):
        raise ValueError(f"--speed {a.speed} must be a finite number of deg/s >= 0")
    model = load_model(a.model)
    log = Path(a.log) if a.log else None
    if log is not None and (log.is_dir() or not log.parent.is_dir()):
        raise ValueError(f"--log {log}: " + ("is a directory" if log.is_dir() else f"no such directory {log.parent}"))
    mock = in_process_mock(a.port)
    port = mock[1] if mock else a.port
    truth = mock[0].truth if mock else None
    writer = RecordWriter(log) if log is not None else None
    recs: list[dict] = []
    if writer is not None:
        writer.write(
            {
                "record": "start",
                "kind": "track",
                "schema": 1,
                "model": str(a.model),
                "port": a.port,
                "policy": a.policy,
                "samples": a.samples,
                "speed_deg_s": a.speed,
            }
        )

    def on_record(rec: dict) -> None:
        recs.append(rec)
        if writer is not None:
            writer.write(rec)
        if a.json:
            print(json.dumps(rec), flush=True)
        else:
            e = rec["estimate_deg"]
            where = f"({e[0]:+6.1f}°, {e[1]:+6.1f}°)" if e else "no beacon"
            v = rec["velocity_deg_s"]
            print(
                f"t {rec['t_s']:7.2f} s  pose ({rec['pose'][0]:+6.1f}°, {rec['pose'][1]:+6.1f}°)  "
                f"{rec['counts']:7.2f} counts -> {rec['status']} {where}, 90% {rec['credible90']['area_deg2']:.0f} deg²"
                + (f", v ({v[0]:+.1f}, {v[1]:+.1f}) deg/s" if v else "")
                + (f", range {rec['range_cm']:.1f} cm" if rec.get("range_cm") is not None else "")
                + ("  LOST, reacquiring" if rec["lost"] else ""),
                flush=True,
            )

    truths: list[list[float]] = []
    lost = [0]

    def read_truth() -> dict:
        t = truth()  # type: ignore[misc]
        truths.append([t["source_yaw_deg"], t["source_pitch_deg"]])
        return t

    interrupted = False
    try:
        with Module(port, baudrate=baud_of(a)) as mod:
            try:
                res = track_on_module(
                    mod,
                    model,
                    samples=a.samples,
                    policy=a.policy,
                    duration_s=a.duration,
                    seed=a.seed,
                    truth=read_truth if truth else None,
                    on_record=on_record,
                    config=TrackConfig(speed_deg_s=a.speed),
                )
                lost[0] = res["lost_events"]
            except KeyboardInterrupt:
                interrupted = True
                lost[0] = sum(1 for r in recs if r["lost"])
    finally:
        if mock:
            mock[2]()
    n = len(recs)
    summary = summarize_track(recs, truths[:n] if truth else None, lost[0], a.policy, interrupted)
    summary.pop("records")
    if writer is not None:
        writer.write(summary)
        writer.close()
    if a.json:
        print(json.dumps(summary), flush=True)
    else:
        rms = "" if summary["rms_deg"] is None else f", RMS {summary['rms_deg']:.2f}° after lock (simulation only)"
        print(
            f"{'stopped' if interrupted else 'done'}: {n} readings in {summary['duration_s']:.1f} s of module time, "
            f"lock at reading {summary['lock_reading']}, {summary['lost_events']} lost{rms}",
            flush=True,
        )
    return 0


# --- simulation (evaluate --beacons 2, bench/track.py) -------------------------------------------------
def simulated_module(
    physics: Any,
    path: Any,
    samples: int,
    rng: np.random.Generator,
    slop_deg: float,
    quant_deg: float,
    *,
    speed_deg_s: float = 200.0,
    settle_s: float = 0.03,
    extra_wait_s: float = 0.0,
    t0_s: float = 0.0,
) -> tuple[Callable, Callable[[], tuple[float, float]]]:
    """A ``read(pose) -> (reported pose, mean counts, module ms)`` callback for `run_track` from the mock's
    physics and a beacon path (`mock_device.paths`), with the mock's timing: the slew of the longer axis
    at ``speed_deg_s``, the settle time, 0.2 ms per ADC conversion, plus ``extra_wait_s`` (a slower
    sampling rate). Returns (read, truth) where ``truth()`` is the beacon at the last reading (degrees)."""
    import dataclasses

    from mock_device.physics import ADC_MAX

    state = {"t": float(t0_s), "pose": np.zeros(2), "truth": path.position(t0_s)}

    def read(pose: np.ndarray) -> tuple[np.ndarray, float, float]:
        pose = np.asarray(pose, float)
        state["t"] += float(np.abs(pose - state["pose"]).max()) / speed_deg_s + settle_s + extra_wait_s
        state["pose"] = pose
        t = state["t"]
        y, p = path.position(t)
        state["truth"] = (y, p)
        true = pose + slop_deg * rng.standard_normal(2)
        ph = dataclasses.replace(physics, source_yaw=y, source_pitch=p)
        mean = float(ph.expected_counts_at(true[0], true[1]))
        sig = float(ph.noise_sigma(mean - ph.ambient_counts))
        x = np.clip(np.rint(mean + sig * rng.standard_normal(samples)), 0, ADC_MAX).mean()
        state["t"] += samples * 0.0002
        return np.round(true / quant_deg) * quant_deg, float(x), t * 1000.0

    return read, lambda: state["truth"]


def two_beacon_trials(
    model: Any,
    physics: Any,
    trials: int,
    rng: np.random.Generator,
    slop_deg: float,
    quant_deg: float,
    *,
    beacons: int = 2,
    samples: int = 8,
    max_readings: int = 16,
    min_apart_deg: float = 25.0,
    source_range: float = 45.0,
) -> dict:
    """Monte Carlo of `localize.multi.run_multi` on simulated readings: ``beacons`` (1 or 2) beacons drawn
    uniformly in ±``source_range`` (two at least ``min_apart_deg`` apart). Returns the fractions
    ``found`` (the right count and every beacon's peak cell within 1 cell of a distinct true one),
    ``count_right``, ``false_second`` (one beacon, two reported), ``readings_mean``, and per trial."""
    import dataclasses

    from mock_device.physics import ADC_MAX

    from .grid import Grid
    from .localize.active import ActivePolicy
    from .localize.multi import run_multi

    policy = ActivePolicy(model, samples)
    paper = Grid()
    found, right, second, used = [], [], [], []
    for _ in range(int(trials)):
        while True:
            src = rng.uniform(-source_range, source_range, (beacons, 2))
            if beacons == 1 or np.hypot(*(src[0] - src[1])) >= min_apart_deg:
                break
        ph = dataclasses.replace(
            physics,
            source_yaw=float(src[0, 0]),
            source_pitch=float(src[0, 1]),
            extra_sources=tuple(map(tuple, src[1:].tolist())),
            beacon_present=True,
        )

        def read(pose: np.ndarray, ph: Any = ph) -> tuple[np.ndarray, float]:
            true = np.asarray(pose, float) + slop_deg * rng.standard_normal(2)
            mean = float(ph.expected_counts_at(true[0], true[1]))
            sig = float(ph.noise_sigma(mean - ph.ambient_counts))
            return (
                np.round(true / quant_deg) * quant_deg,
                float(np.clip(np.rint(mean + sig * rng.standard_normal(samples)), 0, ADC_MAX).mean()),
            )

        res = run_multi(policy, read, max_readings=max_readings).result
        tc = np.array([paper.deg_to_cell(*s) for s in src])
        got = [b["peak_cell"] for b in res["beacons"]]
        ok = res["beacon_count"] == beacons
        if ok:
            if beacons == 1:
                ok = max(abs(got[0][0] - tc[0][0]), abs(got[0][1] - tc[0][1])) <= 1
            else:
                d = lambda a, b: max(abs(a[0] - b[0]), abs(a[1] - b[1]))  # noqa: E731
                ok = min(max(d(got[0], tc[0]), d(got[1], tc[1])), max(d(got[0], tc[1]), d(got[1], tc[0]))) <= 1
        found.append(ok)
        right.append(res["beacon_count"] == beacons)
        second.append(beacons == 1 and res["beacon_count"] == 2)
        used.append(res["readings_used"])
    return {
        "trials": int(trials),
        "beacons": beacons,
        "found": float(np.mean(found)),
        "count_right": float(np.mean(right)),
        "false_second": float(np.mean(second)),
        "readings_mean": float(np.mean(used)),
        "readings_p90": float(np.percentile(used, 90)),
    }


def evaluate_two_beacons_cli(a: argparse.Namespace) -> int:
    """``seres-hil evaluate --beacons 2``: the one-or-two localizer on ``--trials`` scenes with two beacons
    and as many with one (simulated readings of the mock's physics). Prints ``two_beacons_found_frac``
    (the count right and both peak cells within 1 cell), ``one_beacon_false_second_frac`` and the rest."""
    from mock_device.physics import from_preset

    from .evaluate import calibrate_on_mock, servo_error_deg

    physics = from_preset(a.preset, response_table=a.response_table)
    if a.model:
        from calibration import load_model

        model = load_model(a.model)
    else:
        if not a.quiet:
            print(f"evaluate: calibrating on a simulated {a.preset} module", file=sys.stderr, flush=True)
        model = calibrate_on_mock(a.preset, a.response_table, a.seed + 1000, a.raster)
    readings = 16 if a.max_readings == 12 else a.max_readings  # 12 is evaluate's default: 16 for two beacons
    rng = np.random.default_rng(a.seed)
    slop, quant = servo_error_deg(a.preset)
    rng_range = min(a.source_range, 45.0)
    two = two_beacon_trials(
        model,
        physics,
        a.trials,
        rng,
        slop,
        quant,
        beacons=2,
        samples=a.samples,
        max_readings=readings,
        source_range=rng_range,
    )
    one = two_beacon_trials(
        model,
        physics,
        a.trials,
        rng,
        slop,
        quant,
        beacons=1,
        samples=a.samples,
        max_readings=readings,
        source_range=rng_range,
    )
    res = {
        "preset": a.preset,
        "trials": a.trials,
        "seed": a.seed,
        "beacons": 2,
        "max_readings": readings,
        "two_beacons_found_frac": two["found"],
        "two_beacons_count_right": two["count_right"],
        "one_beacon_false_second_frac": one["false_second"],
        "one_beacon_found_frac": one["found"],
        "two": two,
        "one": one,
    }
    if a.json:
        print(json.dumps(res))
    else:
        print(
            f"two beacons (>= 25 deg apart, {readings} readings at most): both within 1 cell in "
            f"{two['found']:.0%} of {a.trials}, count right in {two['count_right']:.0%}, "
            f"{two['readings_mean']:.1f} readings on average\n"
            f"one beacon: a second one reported in {one['false_second']:.0%}, found within 1 cell in {one['found']:.0%}"
        )
    return 0
