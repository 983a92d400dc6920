"""``seres-hil demo``: the whole tool in one command, on an in-process mock module.

    seres-hil demo [--source YAW,PITCH] [--seed N] [--max-readings N] [--headless] [--json] [--host H]
                   [--http-port N]

1. starts a mock SeReS module (bench preset; the beacon at ``--source`` or drawn from ``--seed``), registered
   as ``mock://?instance=demo-PID`` so the host side talks to it over the protocol only;
2. calibrates: a yaw and a pitch sweep through the same ``Session`` the dashboard uses, then the fit;
3. runs one trial on the paper's plan and applies every localization method to its readings;
4. then the adaptive trial on the same beacon: readings chosen one at a time by expected information gain
   (the dashboard's Locate, ``seres-hil locate``), until the 90 % credible region is one cell or
   ``--max-readings``;
5. serves the dashboard with both results and live controls (Locate tab, Mock panel: move the beacon,
   change the preset and noise), printing the URL, until Ctrl-C — or, with ``--headless``, prints the
   results and exits.

The seed defaults to `DEFAULT_SEED`, so a first run is reproducible; ``--seed`` changes the mock's noise and
the drawn beacon. The demo knows the mock's truth (it made the mock) and uses it as both trials' truth to
give each method and the adaptive trial a verdict (PASS within 1 cell, MARGINAL within 2, else FAIL); it
says so in its output. ``--headless --json`` prints one JSON object: per method estimate, error, status and
verdict (``methods``), the adaptive trial (``adaptive``, with its steps), ``verdicts``, the truth,
calibration statistics and timings. Exit codes: 0 ok, 2 error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import numpy as np

from .argtypes import seed as seed_arg
from .argtypes import workspace_pose

#: The seed of a run without ``--seed``: the mock's noise and the drawn beacon.
DEFAULT_SEED = 1


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="seres-hil demo",
        allow_abbrev=False,
        description="One command: a mock module, a calibration (yaw + pitch sweeps and the fit), a trial with "
        "every method, and the dashboard to watch and play with it.",
        epilog="Examples: seres-hil demo  (then open the printed URL);  seres-hil demo --headless --json "
        "--seed 3  (what CI runs).",
    )
    ap.add_argument(
        "--source",
        type=workspace_pose,
        help="beacon direction YAW,PITCH, degrees (default: drawn from --seed), e.g. --source -20,10",
    )
    ap.add_argument(
        "--seed",
        type=seed_arg,
        default=DEFAULT_SEED,
        help=f"seed of the mock's noise and of the drawn beacon (default {DEFAULT_SEED}: a first run is reproducible)",
    )
    ap.add_argument("--preset", default="bench", choices=("bench", "ideal"), help="mock preset (default bench)")
    ap.add_argument(
        "--noise",
        default="preset",
        choices=("preset", "none", "half", "double"),
        help="the preset's noise, scaled (default preset)",
    )
    ap.add_argument("--step", type=float, default=1.0, help="calibration sweep step, degrees (default 1)")
    ap.add_argument("--samples", type=int, default=8, help="ADC samples per point (default 8)")
    ap.add_argument("--max-readings", type=int, default=12, help="most readings of the adaptive trial (default 12)")
    ap.add_argument(
        "--raster",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also sweep the 24 × 24 raster (2D map) before the fit (default; --no-raster is faster, but "
        "the model then knows nothing of the detector's response off the two axes, such as the bench "
        "preset's side lobes, and the adaptive trial can be confidently wrong)",
    )
    ap.add_argument(
        "--time-scale",
        type=float,
        default=0.0,
        help="mock's real seconds per virtual second (default 0: instant; 1 = real servo speed)",
    )
    ap.add_argument("--headless", action="store_true", help="do not serve the dashboard; print results and exit")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON object")
    ap.add_argument("--host", default="127.0.0.1", help="dashboard bind address (default 127.0.0.1)")
    ap.add_argument("--http-port", type=int, default=8080, help="dashboard port (default 8080; 0 = any free)")
    ap.add_argument("--data-dir", default="", help="also log sweeps and trials as JSON Lines here (default: no files)")
    return ap


def calibration_summary(session: Any) -> dict:
    """Per-axis fit statistics of the session's calibration (JSON-ready)."""
    cal = session.calibration
    if cal is None:
        return {}
    s = cal.summary_dict()
    axes = {
        a: {
            "model": d["model"],
            "rms_counts": d["rms_counts"],
            "chi2_per_dof": d["chi2_per_dof"],
            "out_of_range_deg": d["out_of_range_deg"],
            "n_points": d["n_points"],
        }
        for a, d in s["axes"].items()
    }
    return {
        "axes": axes,
        "floor_counts": s["floor_counts"],
        "saturation_counts": s["saturation_counts"],
        "raster_points": (s.get("raster") or {}).get("n_points"),
        "fit_s": s.get("stats", {}).get("fit_s"),
        "points": {a: len(v) for a, v in session.cal_points.items() if v},
    }


def adaptive_summary(live: Any) -> dict:
    """The adaptive trial (a ``LiveLocate``) for the demo's output: the result and one line per step."""
    res = {k: v for k, v in live.result.items() if k != "steps"}
    res["note"] = live.note
    res["steps"] = [
        {
            "reading": st["reading"],
            "pose": [round(float(v), 2) for v in st["pose"]],
            "counts": round(float(st["counts"]), 2),
            "expected_gain_nats": round(st["expected_gain_nats"], 3),
            "status": st["posterior"]["status"],
            "area_deg2": st["posterior"]["credible90"]["area_deg2"],
            "p_none": st["posterior"]["p_none"],
            "why": st["why"],
        }
        for st in live.steps
    ]
    return res


def _deg(v: Any) -> str:
    return f"({v[0]:+.1f}°, {v[1]:+.1f}°)" if v else "—"


def _row(name: str, status: str, est: Any, d: dict) -> str:
    err = f"{d['error_deg']:.1f}°" if d.get("error_deg") is not None else ""
    ec = str(d["error_cells"]) if d.get("error_cells") is not None else ""
    return f"{name:14s} {status:12s} {_deg(est):>18s} {err:>8s} {ec:>5s}  {d.get('verdict') or ''}"


def _text(out: dict) -> str:
    t = out["truth"]
    lines = [
        f"mock's truth: beacon at ({t['yaw_deg']:+.1f}°, {t['pitch_deg']:+.1f}°) = cell {tuple(t['cell'])} "
        f"(seed {out['seed']})"
    ]
    for a, d in out["calibration"].get("axes", {}).items():
        lines.append(
            f"calibration {a:5s}: {d['model']}, rms {d['rms_counts']:.2f} counts, χ²/dof "
            f"{d['chi2_per_dof']:.2f}, out of range at {d['out_of_range_deg']:.1f}°"
        )
    header = f"{'method':14s} {'status':12s} {'estimate':>18s} {'error':>8s} {'cells':>5s}  verdict"
    lines.append(f"paper's plan: {len(out['plan'])} fixed readings at " + ", ".join(_deg(p) for p in out["plan"]))
    lines.append(header)
    for m, d in out["methods"].items():
        lines.append(_row(m, d["status"], d.get("estimate_deg"), d))
    ad = out["adaptive"]
    lines.append("adaptive plan: each pose chosen for its expected information gain, one reading at a time")
    for st in ad["steps"]:
        lines.append(
            f"  {st['reading']:2d}. pose {_deg(st['pose'])}: {st['counts']:7.2f} counts, expected gain "
            f"{st['expected_gain_nats']:.2f} nats -> {st['status']}, 90% region {st['area_deg2']:.0f} deg²"
        )
    lines.append(header)
    lines.append(
        _row("adaptive", ad["status"], ad.get("estimate_deg"), ad)
        + f"  ({ad['readings_used']} readings, 90% region {ad['credible90']['area_deg2']:.1f} deg²)"
    )
    paper = ", ".join(f"{m} {v}" for m, v in out["verdicts"]["paper"].items())
    lines.append(
        f"verdicts: paper's plan ({len(out['plan'])} readings): {paper}; adaptive "
        f"({ad['readings_used']} readings): {out['verdicts']['adaptive']}"
    )
    if ad.get("note"):
        lines.append(f"note: {ad['note']}")
    lines.append(f"took {out['timing_s']['total']:.2f} s")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    t_start = time.perf_counter()
    from .trials import METHOD_NAMES
    from .ui.locate_panel import Locator
    from .ui.mockpanel import _registry, build_mock
    from .ui.session import Session

    seed = a.seed
    if not 1 <= a.max_readings <= 100:
        print(f"seres-hil demo: --max-readings {a.max_readings} is outside 1..100", file=sys.stderr)
        return 2
    if a.source is not None:
        source = a.source
    else:
        rng = np.random.default_rng([seed, 0x5E5E5])
        source = tuple(float(v) for v in np.round(rng.uniform(-40.0, 40.0, 2), 1))
    try:
        device = build_mock(a.preset, source, seed, a.time_scale, a.noise)
    except ValueError as e:
        print(f"seres-hil demo: {e}", file=sys.stderr)
        return 2
    register_instance, unregister_instance, _ = _registry()
    instance = f"demo-{os.getpid()}"
    url = register_instance(instance, device)
    session = Session(data_dir=a.data_dir or None, auto_prompts=True)  # nobody needs to move a mock's beacon

    def operate(action: dict) -> None:  # the operator's part: beacon at 0°, 0° to calibrate, at the source to trial
        b = action.get("beacon")
        if b is not None:
            device.set_source(*(source if b == "trial" else b))

    session.auto_operator = operate

    server = dash = None
    if not a.headless:
        from .ui.app import make_server, url_of
        from .ui.dashboard import Dashboard
        from .ui.mockpanel import MockPanel

        try:
            server = make_server(a.host, a.http_port)
        except OSError as e:
            print(f"seres-hil demo: cannot serve on {a.host}:{a.http_port}: {e.strerror or e}", file=sys.stderr)
            return 2
        dash = Dashboard(server, session, port_hint=url)
        panel = MockPanel(server, dash, device, instance, preset=a.preset, seed=seed, time_scale=a.time_scale)
        # the ignore: viser defines .value's setter apart from its getter, so mypy reads it as read-only
        panel.noise.value = a.noise  # type: ignore[misc]
        if not a.json:
            print(f"seres-hil demo: dashboard at {url_of(server, a.host)}  (calibrating…)", flush=True)

    timing: dict[str, float] = {}
    try:
        t0 = time.perf_counter()
        session.run_sync(lambda: session.connect(url))
        timing["connect"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        axes = ["yaw", "pitch"] + (["raster"] if a.raster else [])
        status = session.run_sync(lambda: session.calibrate(axes, a.step, a.samples), timeout=600.0)
        timing["calibrate"] = time.perf_counter() - t0
        if session.model is None:
            raise RuntimeError(f"calibration gave no model ({status})")
        # The demo made the mock and placed its beacon, so it knows the truth and enters it as the operator would.
        truth_deg = (float(source[0]), float(source[1]))
        if dash is not None:
            dash.truth_text.value = f"{truth_deg[0]:g}, {truth_deg[1]:g}"  # type: ignore[misc]  # viser, as above
        t0 = time.perf_counter()
        session.run_sync(
            lambda: session.start_trial(
                list(METHOD_NAMES), "paper", min(a.samples, 28), f"{truth_deg[0]}, {truth_deg[1]}"
            )
        )
        timing["trial"] = time.perf_counter() - t0
        if not session.history:
            raise RuntimeError(f"the trial did not complete ({session.last_status})")
        rec = session.history[-1]  # the paper's plan (the adaptive trial joins the history after it)
        t0 = time.perf_counter()
        if dash is not None:  # the page's Locate tab runs it, so the page shows every step
            dash.locate.samples.value = min(a.samples, 28)
            dash.locate.max_readings.value = a.max_readings
            locator = dash.locate.locator
            session.run_sync(lambda: dash.locate.start())
        else:
            locator = Locator(session)
            session.run_sync(
                lambda: locator.start(min(a.samples, 28), a.max_readings, truth_text=f"{truth_deg[0]}, {truth_deg[1]}")
            )
        timing["adaptive"] = time.perf_counter() - t0
        if locator.live is None or locator.live.result is None:
            raise RuntimeError(f"the adaptive trial did not complete ({session.last_status})")
        t = device.truth()
        assert (t["source_yaw_deg"], t["source_pitch_deg"]) == truth_deg, "the beacon moved during the trials"
    except (RuntimeError, ValueError) as e:
        print(f"seres-hil demo: {e}", file=sys.stderr)
        session.close()
        device.stop()
        if server is not None:
            server.stop()
        return 2
    timing["total"] = time.perf_counter() - t_start
    out = {
        "ok": True,
        "seed": seed,
        "port": url,
        "preset": a.preset,
        "noise": a.noise,
        "truth": {
            "source": "mock's truth (the demo made the mock; the host never sees it)",
            "yaw_deg": truth_deg[0],
            "pitch_deg": truth_deg[1],
            "cell": rec["truth_cell"],
        },
        "calibration": calibration_summary(session),
        "plan": rec["plan"],
        "readings": [{"pose": r["pose"], "mean": r["mean"]} for r in rec["readings"]],
        "methods": rec["methods"],
        "adaptive": adaptive_summary(locator.live),
        "verdicts": {
            "paper": {m: d.get("verdict") for m, d in rec["methods"].items()},
            "adaptive": locator.live.result.get("verdict"),
        },
        "link": session.module.counters.to_dict() if session.module else None,
        "timing_s": {k: round(v, 3) for k, v in timing.items()},
    }
    if a.json:
        if server is not None:
            from .ui.app import url_of

            out["url"] = url_of(server, a.host)
        print(json.dumps(out, allow_nan=False, default=float), flush=True)
    else:
        print(_text(out), flush=True)
    if a.headless:
        session.close()
        device.stop()
        unregister_instance(instance)
        return 0
    from .ui.app import serve_forever, url_of

    if not a.json:
        print(f"seres-hil demo: serving {url_of(server, a.host)}  (Ctrl-C to stop)", flush=True)
    rc = serve_forever(server, session, dash)
    device.stop()
    return rc
