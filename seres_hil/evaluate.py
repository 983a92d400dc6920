"""``seres-hil evaluate``: Monte Carlo evaluation of the localizers against the simulated truth.

1. **Model.** Calibrate on the simulated module first — real yaw and pitch sweeps (and, with ``--raster``,
   the 24 × 24 raster) through the client, the runner and the fits, on an in-process ``mock://`` — or take
   ``--model``.
2. **Trials.** Draw N beacon directions uniformly over the workspace (``--source-range``, default ±50°).
   For each, simulate the plan's readings with the mock's own light physics, vectorized over all trials at
   once: the servo lands within its slop of the commanded pose, the detector sees the beacon at that true
   pose, the ADC adds noise and quantization, and the localizer sees the mean of ``--samples`` samples and
   the reported pose: the commanded one, quantized (a hobby servo has no position feedback). The beacon directions are drawn here, so the truth is known without
   asking a mock: evaluation uses the mock's physics functions, never a module's ``truth()``.
3. **Localize.** Every method runs batched over all trials (``eim_batch``, ``eim_lsq_batch``, ``bayes_batch``,
   ``elfes_batch``). Every option of ``eim`` and ``eim-lsq`` passes through (``--eim-option KEY=VALUE``,
   ``--eim-lsq-option KEY=VALUE``, ``--oor A,B``).
4. **Report.** Per method: median and p90 error in degrees and in cells, the fractions within 1 and 2 cells
   and the fraction "insufficient" (EIM). Errors of EIM are over its ``ok`` trials; the ``*_all`` keys
   (``median_deg_all``, ``p90_deg_all``, ``median_cells_all``, ``p90_cells_all``, ``within_1_cell_all``,
   ``within_2_cells_all``) are over all trials, an insufficient trial counted as a miss (an infinite error:
   a quantile that falls on a miss is null). Near a triangle pose EIM is insufficient almost always, so the
   two differ most there. The grid methods report ties: ``peak_ties_median`` (cells tied at the peak) and
   ``tied_fraction`` (trials whose peak is not unique); a tied trial names no cell (``insufficient``),
   since its lowest-index cell would be a guess that biases the errors low-west, and neither does a trial
   in which no reading rose above the model's out-of-range floor (``not_found``: its map holds only
   exclusions). Cells: Chebyshev distance of cell indices; grid
   methods are scored at their peak cell (as the paper reports them).

The parts, one file each: ``evaluate_readings`` (step 2's simulated readings), ``evaluate_report`` (step 4:
the statistics, the table, the plot) and ``evaluate_options`` (the ``--eim-option`` values); this module holds
the pipeline (``evaluate``), the batched localization of step 3 and the command. ``evaluate_adaptive`` and
``evaluate_range`` are the adaptive and any-range variants.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .argtypes import seed as seed_arg
from .argtypes import semi_axes
from .errors import guarded
from .evaluate_options import OPTION_KINDS, parse_options
from .evaluate_readings import Simulation, servo_error_deg, simulate
from .evaluate_report import format_table, plot, score, score_no_beacon
from .grid import Grid
from .trials import EIM_METHODS, METHOD_NAMES, eim_subset, expand_methods, load_plan

LOCALIZE_CHUNK = 250  # trials per batched call when a progress tick is asked for (same results, any size)


def localize_all(
    sim: Simulation,
    model: Any,
    methods: list[str],
    grid: Grid,
    options: dict[str, dict] | None = None,
    progress: Callable[[str], None] | None = None,
    tick: Callable[[str, int], None] | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """Run each method over every trial. Returns per method: estimate (T,2) deg, cell (T,2), ok (T,).

    ``progress`` gets a short line per method; ``tick(method, n)`` (for a progress bar) is called after each
    chunk of ``n`` trials: with it, the trials go to each method ``LOCALIZE_CHUNK`` at a time."""
    say = progress or (lambda _text: None)
    options = options or {}
    out: dict[str, dict[str, np.ndarray]] = {}
    T = len(sim.sources)
    step = LOCALIZE_CHUNK if tick is not None else max(T, 1)
    for name in methods:
        parts = []
        for lo in range(0, max(T, 1), step):
            sl = slice(lo, min(lo + step, T))
            part = Simulation(sim.sources[sl], sim.poses_cmd, sim.poses_rep[sl], sim.counts[sl], sim.samples)
            parts.append(_localize_one(name, part, model, grid, options.get(name, {})))
            if tick is not None:
                tick(name, sl.stop - sl.start)
        out[name] = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        say(f"{name}: done")
    return out


def _localize_one(name: str, sim: Simulation, model: Any, grid: Grid, opts: dict) -> dict[str, np.ndarray]:
    """One method over the trials of ``sim`` (see `localize_all`)."""
    from .localize import bayes_batch, eim_batch, eim_lsq_batch, elfes_batch, ellipses_from_readings, peak_ties

    if name in EIM_METHODS:
        idx = eim_subset(sim.poses_cmd, grid)
        poses, counts = sim.poses_rep[:, idx], sim.counts[:, idx]
        opts = dict(opts)
        h, k, a, b, oor = ellipses_from_readings(poses, counts, model, oor_axes=opts.pop("oor_axes", None))
        if name == "eim":
            eres = eim_batch(h, k, a, b, **opts)
            est, ok = eres.estimate_deg, eres.ok
        else:
            lres = eim_lsq_batch(h, k, a, b, out_of_range=oor, **opts)
            est, ok = lres.estimate_deg, lres.ok
        cell = np.stack(grid.deg_to_cell(np.nan_to_num(est[:, 0]), np.nan_to_num(est[:, 1]), clip=False), axis=-1)
    else:
        fn = elfes_batch if name == "elfes" else bayes_batch
        kw: dict[str, Any] = {} if name == "elfes" else {"likelihood": name.split("-")[1]}
        if name == "bayes-forward":
            kw["samples"] = sim.samples  # the likelihood of a mean of n samples
        gres = fn(sim.poses_rep, sim.counts, model, grid=grid, **kw, **opts)
        cell = gres.peak_cell
        est = np.stack(grid.cell_to_deg(cell[:, 0], cell[:, 1]), axis=-1)
        ties = peak_ties(gres.belief)
        seen = True if gres.seen is None else gres.seen  # None: not recorded (every trial counts as lit)
        ok = np.asarray((ties == 1) & seen)  # a tied peak, or a map no reading lit, names no cell
    one: dict[str, Any] = {"estimate": np.asarray(est, float), "cell": np.asarray(cell), "ok": ok}
    if name not in EIM_METHODS:
        one["ties"] = ties
    return one


def calibrate_on_mock(
    preset: str,
    response_table: str | None,
    seed: int,
    raster: bool,
    subscribers: list[Callable[[dict], None]] | None = None,
) -> Any:
    """Sweep the in-process mock and fit a model, exactly as a bench user would (``subscribers`` get every
    sweep record, e.g. a progress display)."""
    from .link import Module
    from .session import calibrate_on_module

    url = f"mock://?preset={preset}&seed={seed}&time_scale=0"
    if response_table:
        url += f"&response_table={response_table}"
    with Module(url) as mod, tempfile.TemporaryDirectory() as d:
        return calibrate_on_module(mod, Path(d), raster=raster, subscribers=subscribers).result.model


def evaluate(
    preset: str = "bench",
    trials: int = 500,
    seed: int = 0,
    methods: list[str] | None = None,
    plan: str = "paper",
    samples: int = 8,
    model: Any = None,
    response_table: str | None = None,
    raster: bool = False,
    source_range: float = 50.0,
    options: dict[str, dict] | None = None,
    plot_path: str | None = None,
    progress: Callable[[str], None] | None = None,
    adaptive: bool = False,
    max_readings: int = 12,
    stop_deg: float = 4.2,
    beacons: int = 1,
    bars: bool = False,
) -> dict:
    """Programmatic ``seres-hil evaluate``. Returns the JSON-ready result (see ``--json``).

    ``adaptive`` adds the sequential localizer (``locate``) on the same beacons; ``beacons=0`` simulates
    a scene with no beacon in view (every method should then name no cell). ``bars`` shows progress with
    an ETA on stderr (`seres_hil.progress`: the calibration sweeps, the trials of every method, the
    adaptive trials' pose choices)."""
    from mock_device.physics import from_preset

    methods = list(METHOD_NAMES) if methods is None else methods
    grid = Grid()
    physics = from_preset(preset, response_table=response_table)  # first: a bad table is named at once
    if beacons == 0:
        physics = from_preset(preset, source=None, response_table=response_table)
    say = progress or (lambda _text: None)
    if model is None:
        say(
            f"calibrating on a simulated {preset} module (yaw and pitch sweeps{', raster' if raster else ''}, "
            "then the fit)"
        )
        t0 = time.monotonic()
        model = calibrate_on_mock(preset, response_table, seed + 1000, raster, [_SweepBars()] if bars else None)
        say(f"model calibrated in {time.monotonic() - t0:.1f} s")
    say(f"simulating {trials} trials")
    rng = np.random.default_rng(seed)
    sources = rng.uniform(-source_range, source_range, size=(trials, 2))
    poses = np.array(load_plan(plan, grid), float)
    sim = simulate(physics, poses, sources, samples, rng, *servo_error_deg(preset))
    loc_bar = _bar(len(methods) * trials, "localize", "trial") if bars and methods else None
    est = localize_all(
        sim, model, methods, grid, options, None if loc_bar else progress, tick=_tick(loc_bar) if loc_bar else None
    )
    if loc_bar is not None:
        loc_bar.set_postfix_str(", ".join(methods))
        loc_bar.close()
    stats = score(sim, est, grid) if beacons else score_no_beacon(est)
    for name in stats:
        stats[name]["plan"] = plan
        stats[name]["readings_mean"] = stats[name]["readings_p90"] = float(len(poses))
    if adaptive:
        from .evaluate_adaptive import run_adaptive_trials, score_adaptive

        say(f"adaptive: {trials} sequential trials, at most {max_readings} readings each")
        ad_bar = _bar(trials * max_readings, "adaptive", "pose") if bars else None
        res = run_adaptive_trials(
            model,
            physics,
            sources if beacons else None,
            trials,
            samples,
            rng,
            *servo_error_deg(preset),
            max_readings=max_readings,
            stop_deg=stop_deg,
            on_progress=_moving_total(ad_bar) if ad_bar else None,
        )
        if ad_bar is not None:
            ad_bar.close()
        stats["adaptive"] = {
            **score_adaptive(res, sources if beacons else None, grid),
            "plan": "adaptive",
            "max_readings": max_readings,
            "stop_deg": stop_deg,
        }
        res["poses_shown"] = res["poses"][:1, 0]
        res["plan_label"] = f"adaptive, <= {max_readings} readings"
        est["adaptive"] = res
        say("adaptive: done")
    if plot_path and beacons:
        plot(
            sim,
            est,
            plot_path,
            f"{preset}: {trials} beacons uniform over ±{source_range:g}°, {samples} samples per reading",
        )
    return {
        "preset": preset,
        "trials": trials,
        "seed": seed,
        "plan": plan,
        "samples": samples,
        "beacons": beacons,
        "source_range_deg": source_range,
        "methods": stats,
        "_sim": sim,
        "_est": est,
    }


def _bar(total: int, desc: str, unit: str) -> Any:
    from .progress import bar

    return bar(total, desc, unit=unit)


def _tick(b: Any) -> Callable[[str, int], None]:
    """A `localize_all` tick that moves bar ``b`` and names the method in its postfix."""

    def tick(name: str, n: int) -> None:
        b.set_postfix_str(name, refresh=False)
        b.update(n)

    return tick


def _moving_total(b: Any) -> Callable[[int, int], None]:
    """An ``on_progress(done, at_most)`` that drives bar ``b`` whose total shrinks as trials stop."""
    last = [0]

    def on_progress(done: int, at_most: int) -> None:
        b.total = at_most
        b.update(done - last[0])
        last[0] = done

    return on_progress


class _SweepBars:
    """A sweep record subscriber: one `SweepProgress` bar per sweep (its length from the start record)."""

    def __init__(self) -> None:
        self.cur: Any = None

    def __call__(self, rec: dict) -> None:
        from .progress import SweepProgress

        if rec.get("record") == "start":
            self.cur = SweepProgress(int(rec.get("n_points") or 0), desc=f"calibration {rec.get('axis')} sweep")
        if self.cur is not None:
            self.cur(rec)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="seres-hil evaluate",
        allow_abbrev=False,
        description="Monte Carlo evaluation of the localizers on the simulated module: calibrate, then run N "
        "trials with random beacon directions, batched.",
        epilog="Example: seres-hil evaluate --preset bench --trials 1000 --plot errors.png --json",
    )
    ap.add_argument("--preset", default="bench", choices=("ideal", "bench"), help="mock physics (default bench)")
    ap.add_argument("--response-table", help="measured response table CSV for the mock")
    ap.add_argument("--model", help="calibration file to use instead of calibrating on the mock")
    ap.add_argument("--raster", action="store_true", help="calibrate with the 24 × 24 raster too")
    ap.add_argument("--trials", type=int, default=500, help="number of trials (default 500)")
    ap.add_argument("--seed", type=seed_arg, default=0, help="random seed (default 0)")
    ap.add_argument("--methods", default="all", help="comma list of methods, or all")
    ap.add_argument(
        "--plan",
        default="paper",
        help="paper, a JSON plan file, or adaptive: the sequential localizer of `seres-hil locate` "
        "(with the paper plan's bayes-forward beside it, unless --methods names others)",
    )
    ap.add_argument("--max-readings", type=int, default=12, help="adaptive: most readings per trial (default 12)")
    ap.add_argument(
        "--stop-deg", type=float, default=4.2, help="adaptive: stop at a 90%% region of D² deg² (default 4.2)"
    )
    ap.add_argument(
        "--beacons",
        type=int,
        default=1,
        choices=(0, 1, 2),
        help="beacons in view: 1 (default) or 0 (nothing to find: every method should say so); 2: two "
        "beacons at least 25 deg apart for the one-or-two localizer (locate --max-beacons 2), beside one",
    )
    ap.add_argument("--samples", type=int, default=8, help="samples per pose (default 8)")
    ap.add_argument("--source-range", type=float, default=50.0, help="beacons uniform in ±DEG (default 50)")
    ap.add_argument(
        "--oor",
        type=semi_axes,
        default=None,
        metavar="A,B",
        help="EIM out-of-range semi-axes, degrees, for eim and eim-lsq (default: the model's)",
    )
    ap.add_argument(
        "--eim-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of eim, repeatable: " + ", ".join(OPTION_KINDS["eim"]),
    )
    ap.add_argument(
        "--eim-lsq-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of eim-lsq, repeatable: " + ", ".join(OPTION_KINDS["eim-lsq"]),
    )
    ap.add_argument("--plot", help="write the error-vs-position plot to this PNG")
    ap.add_argument(
        "--distance-range",
        metavar="NEAR,FAR",
        help="beacons at any range: each trial's distance uniform over NEAR..FAR cm; runs the range-aware "
        "adaptive localizer beside the 30 cm model on the same beacons (seres_hil/evaluate_range.py)",
    )
    ap.add_argument(
        "--models-at",
        default="20,30,45,60",
        metavar="D1,D2,...",
        help="with --distance-range: the calibration distances of the model set, cm (default 20,30,45,60; "
        "--model SET instead uses a set file)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    a = ap.parse_args(argv)
    return guarded("seres-hil evaluate", lambda: _evaluate_cli(a))


def _evaluate_cli(a: argparse.Namespace) -> int:
    if a.trials < 1:
        raise ValueError(f"--trials {a.trials} must be at least 1")
    if not 1 <= a.samples <= 28:
        raise ValueError(f"--samples {a.samples} is outside 1..28")
    if a.response_table and not Path(a.response_table).is_file():
        raise ValueError(f"{a.response_table}: no such response table")
    if a.plot and not Path(a.plot).resolve().parent.is_dir():
        raise ValueError(f"{a.plot}: cannot write the plot: its directory does not exist")
    if not 0 < a.source_range <= 50:
        raise ValueError(f"--source-range {a.source_range} must lie in (0, 50] degrees")
    if a.distance_range:
        from .evaluate_range import evaluate_range_cli

        return evaluate_range_cli(a)
    if a.beacons == 2:
        from .track import evaluate_two_beacons_cli

        return evaluate_two_beacons_cli(a)
    options = {"eim": parse_options("eim", a.eim_option), "eim-lsq": parse_options("eim-lsq", a.eim_lsq_option)}
    if a.oor is not None:
        for o in options.values():
            o.setdefault("oor_axes", a.oor)
    model = None
    if a.model:
        from calibration import load_model

        model = load_model(a.model)
    if not 1 <= a.max_readings <= 100:
        raise ValueError(f"--max-readings {a.max_readings} is outside 1..100")
    names = [m.strip() for m in a.methods.split(",")]
    adaptive = a.plan == "adaptive" or "adaptive" in names
    fixed = [m for m in names if m != "adaptive"]
    if a.plan == "adaptive" and a.methods == "all":
        fixed = ["bayes-forward"]  # the paper plan's best fixed method, for comparison
    methods = expand_methods(",".join(fixed)) if fixed else []
    plan = "paper" if a.plan == "adaptive" else a.plan
    res = evaluate(
        a.preset,
        a.trials,
        a.seed,
        methods,
        plan,
        a.samples,
        model,
        a.response_table,
        a.raster,
        a.source_range,
        options=options,
        plot_path=a.plot,
        progress=None if a.quiet else lambda text: print(f"evaluate: {text}", file=sys.stderr, flush=True),
        adaptive=adaptive,
        max_readings=a.max_readings,
        stop_deg=a.stop_deg,
        beacons=a.beacons,
        bars=not a.quiet,
    )
    if a.plot and a.beacons:
        from .outputs import wrote

        wrote(a.plot, "error plot")
    if a.plan == "adaptive":
        res["plan"] = "adaptive"
    res = {k: v for k, v in res.items() if not k.startswith("_")}
    if a.json:
        print(json.dumps(res))
    else:
        print(format_table(res))
    return 0
