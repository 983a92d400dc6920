"""``evaluate --distance-range 20,60 --models-at 20,30,45,60``: localization with the beacon at any range.

Each trial's beacon is drawn uniformly over the workspace in direction and uniformly over
``--distance-range`` in distance (cm). The readings are simulated with the mock's own physics at that
trial's distance and its servo as the mock has it: the firmware reports the commanded pose (quantized)
while the shaft lands through the backlash (the play operator, from the previous pose of the same trial;
the servos start homed at 0°) plus the slop (`ServoSim`). The truth is drawn here, never asked of a mock.

Methods, on the same beacons:
    adaptive-range   the sequential localizer with the model set (direction × range, `localize/ranged.py`)
    adaptive-30cm    the same loop with the set's single 30 cm model (what the tool did before): the gain
    bayes-range      the paper plan's fixed readings, the range-aware belief updated with all of them
    eim-evidence     the paper's evidence rule on the EIM triangle of the same readings: for each
                     calibration distance, EIM with that distance's model; the range is the distance whose
                     ellipses meet best (most intersections kept, then the smallest mean distance of the
                     kept intersections to their centre); the direction is that model's EIM estimate
Scores: the direction scores of `score_adaptive` (median/p90 cells and degrees...), and with a range
estimate ``range_median_rel_err``, ``range_p90_rel_err`` (|estimate - truth| / truth), and for the
Bayes methods ``range_coverage90`` (truth inside the 90 % interval).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .grid import Grid

if TYPE_CHECKING:
    from calibration import SensorModel
    from calibration.model_set import SensorModelSet

__all__ = ["ServoSim", "ranged_reader", "evaluate_range", "eim_evidence"]


class ServoSim:
    """Per-trial servo state of the mock (`mock_device.servo`): the shaft follows the command through a
    play of ``backlash_deg`` and lands with a normal ``slop_deg`` error; the reported pose is the command
    quantized to ``quantum_deg``. Degrees."""

    def __init__(self, trials: int, backlash_deg: float, slop_deg: float, quantum_deg: float, rng: np.random.Generator):
        self.out = np.zeros((trials, 2))  # shaft position without slop
        self.prev = np.zeros((trials, 2))  # last command
        self.b, self.s, self.q, self.rng = backlash_deg, slop_deg, quantum_deg, rng

    def move(self, idx: np.ndarray, cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Move trials ``idx`` to ``cmd`` (k, 2): (reported (k, 2), true shaft pose (k, 2))."""
        half = self.b / 2
        out = np.minimum(np.maximum(self.out[idx], cmd - half), cmd + half)
        moved = cmd != self.prev[idx]
        self.out[idx], self.prev[idx] = out, cmd
        true = out + np.where(moved, self.s * self.rng.standard_normal(cmd.shape), 0.0)
        return np.round(cmd / self.q) * self.q, true


def ranged_reader(
    physics: Any, sources: np.ndarray, distances: np.ndarray, samples: int, rng: np.random.Generator, servo: ServoSim
) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """A ``read(trial_indices, poses)`` callback for `run_adaptive`: the mock's physics at each trial's
    beacon direction and distance (cm), its servo from `ServoSim`."""
    from mock_device.physics import ADC_MAX, detector_frame_offsets

    def read(idx: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rep, true = servo.move(idx, np.asarray(poses, float))
        dy, dp = detector_frame_offsets(true[:, 0], true[:, 1], sources[idx, 0], sources[idx, 1])
        frac = np.array(
            [
                float(dataclasses.replace(physics, distance_cm=float(distances[t])).fraction(a, b))
                for t, a, b in zip(idx, dy, dp, strict=True)
            ]
        )
        mean = physics.ambient_counts + ADC_MAX * frac
        sig = physics.noise_sigma(mean - physics.ambient_counts)
        x = mean[:, None] + sig[:, None] * rng.standard_normal((len(idx), samples))
        return rep, np.clip(np.rint(x), 0, ADC_MAX).mean(axis=1)

    return read


def _direction_scores(est: np.ndarray, cell: np.ndarray, ok: np.ndarray, sources: np.ndarray, grid: Grid) -> dict:
    from .evaluate_adaptive import score_adaptive

    n = len(sources)
    res = {
        "estimate": est,
        "cell": cell,
        "ok": ok,
        "readings": np.zeros(n),
        "covered": np.zeros(n, bool),
        "status": np.where(ok, "localized", "not-found"),
    }
    out = score_adaptive(res, sources, grid)
    for k in ("readings_mean", "readings_p90", "status", "credible90_coverage"):
        out.pop(k, None)
    return out


def _range_scores(rng_est: np.ndarray, distances: np.ndarray, interval: np.ndarray | None = None) -> dict:
    rel = np.where(np.isfinite(rng_est), np.abs(rng_est - distances) / distances, np.inf)
    out = {"range_median_rel_err": float(np.median(rel)), "range_p90_rel_err": float(np.percentile(rel, 90))}
    if interval is not None:
        out["range_coverage90"] = float(np.mean((interval[:, 0] <= distances) & (distances <= interval[:, 1])))
    return {k: (round(v, 4) if np.isfinite(v) else None) for k, v in out.items()}


def _adaptive(
    policy: Any,
    physics: Any,
    sources: np.ndarray,
    distances: np.ndarray,
    samples: int,
    seed: int,
    servo: tuple[float, float, float],
    max_readings: int,
    stop_deg: float,
) -> tuple[dict, Any]:
    from .evaluate_adaptive import score_adaptive
    from .localize.adaptive import run_adaptive

    rng = np.random.default_rng(seed)
    T = len(sources)
    read = ranged_reader(physics, sources, distances, samples, rng, ServoSim(T, *servo, rng))
    run = run_adaptive(policy, read, T, max_readings=max_readings, stop_deg=stop_deg)
    st = np.array([r["status"] for r in run.results])
    ok = st != "not-found"
    est = np.array([r["estimate_deg"] or [np.nan, np.nan] for r in run.results], float)
    cell = np.array([r["peak_cell"] or [-99, -99] for r in run.results], int)
    res = {
        "estimate": est,
        "cell": cell,
        "ok": ok,
        "readings": run.readings_used,
        "covered": np.zeros(T, bool),
        "status": st,
    }
    out = score_adaptive(res, sources, Grid())
    out.pop("credible90_coverage")
    if "range_cm" in run.results[0]:
        r = np.array([x["range_cm"] if o else np.nan for x, o in zip(run.results, ok, strict=True)], float)
        iv = np.array([x["range_interval_cm"] for x in run.results], float)
        out.update(_range_scores(r, distances, iv))
    return out, run


def eim_evidence(poses: np.ndarray, counts: np.ndarray, model_set: Any) -> dict[str, np.ndarray]:
    """The paper's evidence rule: per trial the calibration distance whose EIM ellipses meet best.

    Args:
        poses: (T, N, 2) reported poses of the triangle's readings, degrees; counts: (T, N) mean counts.
    Returns: ``range_cm`` (T,) the chosen distance (NaN when no model's ellipses meet), ``estimate``
    (T, 2) that model's EIM direction, ``ok`` (T,), ``spread_deg`` (T, K) per model (inf: insufficient).
    """
    from .localize import eim_batch, ellipses_from_readings

    T, K = len(counts), len(model_set.models)
    spread = np.full((T, K), np.inf)
    kept_n = np.zeros((T, K))
    ests = np.full((T, K, 2), np.nan)
    for k, m in enumerate(model_set.models):
        h, kk, a, b, _ = ellipses_from_readings(poses, counts, m)
        r = eim_batch(h, kk, a, b)
        ests[:, k] = r.estimate_deg
        pts = np.where(r.kept[..., None], r.intersections, np.nan)
        d = np.hypot(pts[..., 0] - r.estimate_deg[:, None, 0], pts[..., 1] - r.estimate_deg[:, None, 1])
        nk = r.kept.sum(axis=1)
        sp = np.where(nk > 0, np.where(r.kept, np.nan_to_num(d), 0.0).sum(axis=1) / np.maximum(nk, 1), np.nan)
        spread[:, k] = np.where(r.ok & np.isfinite(sp), sp, np.inf)
        kept_n[:, k] = np.where(r.ok, r.kept.sum(axis=1), 0)
    score = np.where(np.isfinite(spread), -kept_n * 1e3 + spread, np.inf)  # most kept, then tightest
    best = np.argmin(score, axis=1)
    ok = np.isfinite(score[np.arange(T), best])
    rng_cm = np.where(ok, model_set.distances_cm[best], np.nan)
    return {"range_cm": rng_cm, "estimate": ests[np.arange(T), best], "ok": ok, "spread_deg": spread}


def evaluate_range(
    model_set: Any,
    preset: str = "bench",
    trials: int = 200,
    seed: int = 0,
    distance_range: tuple[float, float] = (20.0, 60.0),
    samples: int = 8,
    source_range: float = 50.0,
    max_readings: int = 12,
    stop_deg: float = 4.2,
    methods: tuple[str, ...] = ("adaptive-range", "adaptive-30cm", "bayes-range", "eim-evidence"),
    single_model: Any = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Programmatic ``evaluate --distance-range``: JSON-ready results per method (see the module docstring).
    ``single_model``: the single-distance model of ``adaptive-30cm`` (default the set's model nearest 30 cm)."""
    from mock_device.physics import from_preset
    from mock_device.servo import SERVO_PRESETS

    from .localize.active import fine_grid
    from .localize.ranged import RangedBelief, RangedPolicy, range_axis
    from .locate import adaptive_policy
    from .trials import eim_subset, load_plan

    say = progress or (lambda _t: None)
    lo, hi = distance_range
    grid = Grid()
    physics = from_preset(preset)
    sp = SERVO_PRESETS.get(preset, SERVO_PRESETS["bench"])
    servo = (sp.backlash_deg, sp.slop_deg, sp.quantum_deg)
    rng = np.random.default_rng(seed)
    sources = rng.uniform(-source_range, source_range, size=(trials, 2))
    distances = rng.uniform(lo, hi, size=trials)
    out: dict[str, Any] = {}
    if "adaptive-range" in methods:
        say(f"adaptive-range: {trials} trials, models at {', '.join(f'{d:g}' for d in model_set.distances_cm)} cm")
        out["adaptive-range"], _ = _adaptive(
            RangedPolicy(model_set, samples),
            physics,
            sources,
            distances,
            samples,
            seed + 1,
            servo,
            max_readings,
            stop_deg,
        )
    if "adaptive-30cm" in methods:
        single = single_model or model_set.model_at(30.0)
        say("adaptive-30cm: the same beacons with one model")
        out["adaptive-30cm"], _ = _adaptive(
            adaptive_policy(single, samples),
            physics,
            sources,
            distances,
            samples,
            seed + 1,
            servo,
            max_readings,
            stop_deg,
        )
    if "bayes-range" in methods or "eim-evidence" in methods:
        poses = np.array(load_plan("paper", grid), float)
        prng = np.random.default_rng(seed + 2)
        sv = ServoSim(trials, *servo, prng)
        idx = np.arange(trials)
        rep = np.empty((trials, len(poses), 2))
        counts = np.empty((trials, len(poses)))
        for j, p in enumerate(poses):  # the plan's readings, each from the previous pose
            read = ranged_reader(physics, sources, distances, samples, prng, sv)
            rep[:, j], counts[:, j] = read(idx, np.broadcast_to(p, (trials, 2)).copy())
        if "bayes-range" in methods:
            say("bayes-range: the paper plan's readings, direction x range")
            fine = fine_grid()
            bel = RangedBelief(fine, range_axis(model_set), trials)
            for j in range(len(poses)):
                bel.update(model_set, rep[:, j], counts[:, j], samples)
            from .localize.ranged import range_summary
            from .localize.sequential import summarize

            cells = bel.cells
            rm = bel.range_mass()
            res = [
                summarize(cells[t], float(bel.p_none[t]), fine) | range_summary(rm[t], bel.ranges)
                for t in range(trials)
            ]
            est = np.array([r["estimate_deg"] or [np.nan, np.nan] for r in res], float)
            cell = np.array([r["peak_cell"] or [-99, -99] for r in res], int)
            ok = np.array([r["status"] != "not-found" for r in res])
            o = _direction_scores(est, cell, ok, sources, grid)
            o.update(
                _range_scores(
                    np.array([r["range_cm"] for r in res], float),
                    distances,
                    np.array([r["range_interval_cm"] for r in res], float),
                )
            )
            out["bayes-range"] = o | {"plan": "paper", "readings": len(poses)}
        if "eim-evidence" in methods:
            say("eim-evidence: the triangle's ellipses with every distance's model")
            tri = eim_subset(poses, grid)
            ev = eim_evidence(rep[:, tri], counts[:, tri], model_set)
            est = ev["estimate"]
            cell = np.stack(grid.deg_to_cell(np.nan_to_num(est[:, 0]), np.nan_to_num(est[:, 1]), clip=False), axis=-1)
            o = _direction_scores(np.where(ev["ok"][:, None], est, np.nan), cell, ev["ok"], sources, grid)
            o.update(_range_scores(ev["range_cm"], distances))
            o["range_chosen_fraction"] = {f"{d:g}": float(np.mean(ev["range_cm"] == d)) for d in model_set.distances_cm}
            out["eim-evidence"] = o | {"plan": "paper triangle", "readings": len(tri)}
    return {
        "preset": preset,
        "trials": trials,
        "seed": seed,
        "distance_range_cm": [lo, hi],
        "models_at_cm": model_set.distances_cm.tolist(),
        "source_range_deg": source_range,
        "max_readings": max_readings,
        "methods": out,
    }


def evaluate_range_cli(a: Any) -> int:
    """``seres-hil evaluate --distance-range NEAR,FAR [--models-at ...]`` once the arguments are parsed."""
    import json
    import sys

    from .calibrate_set import distances_arg

    try:
        lo, hi = (float(v) for v in a.distance_range.split(","))
    except ValueError:
        raise ValueError(f"--distance-range {a.distance_range!r}: expected NEAR,FAR in cm, e.g. 20,60") from None
    if not 0 < lo < hi or not np.isfinite(hi):
        raise ValueError(f"--distance-range {a.distance_range!r}: need 0 < NEAR < FAR cm")
    say = None if a.quiet else (lambda text: print(f"evaluate: {text}", file=sys.stderr, flush=True))
    model: SensorModel | SensorModelSet | None = None
    if a.model:
        from calibration import load_model
        from calibration.model_set import is_model_set

        model = load_model(a.model)
        if not is_model_set(model):
            raise ValueError(f"--model {a.model}: --distance-range needs a model set (calibrated at several distances)")
    else:
        from .calibrate_set import calibrate_set_on_mock

        dists = distances_arg(a.models_at)
        if len(dists) < 2:
            raise ValueError(f"--models-at {a.models_at!r}: a model set needs at least two distances")
        model = calibrate_set_on_mock(a.preset, dists, a.seed + 1000, raster=a.raster, progress=say)
    methods = ("adaptive-range", "adaptive-30cm", "bayes-range", "eim-evidence")
    res = evaluate_range(
        model,
        a.preset,
        a.trials,
        a.seed,
        (lo, hi),
        a.samples,
        a.source_range,
        a.max_readings,
        a.stop_deg,
        methods,
        progress=say,
    )
    if a.json:
        print(json.dumps(res))
    else:
        print(
            f"{res['preset']}: {res['trials']} beacons over ±{res['source_range_deg']:g}° and {lo:g}-{hi:g} cm, "
            f"models at {', '.join(f'{d:g}' for d in res['models_at_cm'])} cm"
        )
        for name, s in res["methods"].items():
            rr = (
                ""
                if "range_median_rel_err" not in s
                else (f", range rel. err median {s['range_median_rel_err']}, p90 {s['range_p90_rel_err']}")
            )
            print(
                f"{name:15s} median {s['median_deg']}°, p90 {s['p90_cells']} cells, <=1 cell "
                f"{s['within_1_cell']:.2f}{rr}"
            )
    return 0
