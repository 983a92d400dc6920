"""Issue 16 part 5: the frictions a new user hit (progress with an ETA, "wrote PATH", the dashboard's texts,
buttons and plots, the calibration report's legends).

The dashboard parts run a real viser server in-process (no browser: the GUI handles' state is what a browser
is sent); the browser check of the page is in tests/test_ui.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from seres_hil.cli import main

MOCK = "mock://?preset=ideal&seed=1&time_scale=0"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Yaw and pitch sweep files and a model fitted from them (the ideal mock, 5° steps: quick)."""
    d = tmp_path_factory.mktemp("frictions")
    for axis in ("yaw", "pitch"):
        assert main(["sweep", "--port", MOCK, "--axis", axis, "--step", "5", "--out", str(d / f"{axis}.jsonl"),
                     "--no-progress"]) == 0
    assert main(["calibrate", str(d / "yaw.jsonl"), str(d / "pitch.jsonl"), "-o", str(d / "model.json")]) == 0
    return d


# ------------------------------------------------------------------------------------- "wrote PATH" lines
def test_sweep_out_is_announced_at_the_end(tmp_path, capsys):
    out = tmp_path / "y.jsonl"
    code, _, err = run(capsys, "sweep", "--port", MOCK, "--axis", "yaw", "--step", "10", "--out", str(out),
                       "--no-progress")
    assert code == 0, err
    assert err.strip().splitlines()[-1] == f"wrote {out} (complete, 11/11 points)"


def test_trial_log_is_announced(made, tmp_path, capsys):
    log = tmp_path / "trials.jsonl"
    code, out, err = run(capsys, "trial", "--port", MOCK, "--model", str(made / "model.json"), "--method", "eim",
                         "--log", str(log))
    assert code in (0, 1), err
    assert f"wrote {log}" in err.splitlines() and log.exists()
    code, out, err = run(capsys, "trial", "--port", MOCK, "--model", str(made / "model.json"), "--method", "eim",
                         "--log", str(log), "--json")
    assert "wrote" not in err and json.loads(out)["methods"]  # --json: one object, no chatter


def test_calibrate_report_says_what_it_is_doing(made, tmp_path, capsys, monkeypatch):
    import re

    from seres_hil import calibrate as cal

    rep = tmp_path / "r.png"
    monkeypatch.setattr(cal, "SLOW_FIT_S", 0.0)  # as if the fit were slow: it is announced
    code, out, err = run(capsys, "calibrate", str(made / "yaw.jsonl"), str(made / "pitch.jsonl"),
                         "-o", str(tmp_path / "m.json"), "--report", str(rep))
    assert code == 0, err
    lines = err.splitlines()
    assert lines[0] == "seres-hil calibrate: fitting the model (yaw 21, pitch 21 points)..."
    assert re.fullmatch(rf"seres-hil calibrate: fitted in \d+\.\d s; drawing the report {re.escape(str(rep))}\.\.\.",
                        lines[1])
    assert re.fullmatch(r"seres-hil calibrate: report drawn in \d+\.\d s", lines[2])
    assert out.splitlines()[-1] == f"wrote {rep} (report)"
    # a fit refused at once stays a one-line error (the progress line waits SLOW_FIT_S)
    monkeypatch.setattr(cal, "SLOW_FIT_S", 30.0)
    short = tmp_path / "short.jsonl"
    short.write_text("\n".join((made / "yaw.jsonl").read_text().splitlines()[:4]) + "\n")
    code, out, err = run(capsys, "calibrate", str(short), str(made / "pitch.jsonl"), "-o", str(tmp_path / "n.json"),
                         "--report", str(tmp_path / "n.png"))
    assert code == 2 and len(err.strip().splitlines()) == 1 and "incomplete" in err, err


# --------------------------------------------------------------------------------- evaluate's progress
@pytest.fixture(scope="module")
def ideal_model(made):
    from calibration import load_model

    return load_model(made / "model.json")


def test_localize_all_in_chunks_gives_the_same_result_and_ticks_every_trial(ideal_model, monkeypatch):
    from mock_device.physics import from_preset
    from seres_hil import evaluate as ev
    from seres_hil.grid import Grid
    from seres_hil.trials import load_plan

    g = Grid()
    rng = np.random.default_rng(3)
    sim = ev.simulate(from_preset("ideal"), np.array(load_plan("paper", g), float),
                      rng.uniform(-50, 50, (130, 2)), 8, rng, 0.3, 0.1)
    whole = ev.localize_all(sim, ideal_model, ["eim", "bayes-ring"], g)
    monkeypatch.setattr(ev, "LOCALIZE_CHUNK", 50)
    ticks: list[tuple[str, int]] = []
    parts = ev.localize_all(sim, ideal_model, ["eim", "bayes-ring"], g, tick=lambda m, n: ticks.append((m, n)))
    assert ticks == [("eim", 50), ("eim", 50), ("eim", 30), ("bayes-ring", 50), ("bayes-ring", 50),
                     ("bayes-ring", 30)]
    for m in whole:
        for k in whole[m]:
            assert np.array_equal(whole[m][k], parts[m][k], equal_nan=True), (m, k)


def test_adaptive_reports_its_pose_choices_for_a_bar(ideal_model):
    from mock_device.physics import from_preset
    from seres_hil.evaluate_adaptive import run_adaptive_trials

    calls: list[tuple[int, int]] = []
    rng = np.random.default_rng(5)
    sources = rng.uniform(-40, 40, (6, 2))
    res = run_adaptive_trials(ideal_model, from_preset("ideal"), sources, 6, 8, rng, 0.3, 0.1, max_readings=5,
                              on_progress=lambda d, t: calls.append((d, t)))
    done = [d for d, _ in calls]
    bounds = [t for _, t in calls]
    assert calls[0][1] <= 6 * 5 and all(d <= t for d, t in calls)
    assert done == sorted(done) and bounds == sorted(bounds, reverse=True)  # progress up, the bound down
    assert calls[-1] == (int(np.sum(res["readings"])), int(np.sum(res["readings"])))  # ends full


def test_evaluate_shows_bars_with_an_eta_and_announces_the_plot(made, tmp_path, capsys):
    png = tmp_path / "e.png"
    code, out, err = run(capsys, "evaluate", "--preset", "ideal", "--trials", "40", "--methods", "eim,bayes-ring",
                         "--model", str(made / "model.json"), "--plot", str(png))
    assert code == 0, err
    assert "localize: 80/80 trial (100%)" in err  # one bar over every method's trials (plain lines: no tty)
    assert f"wrote {png} (error plot)" in err.splitlines() and png.read_bytes()[:4] == b"\x89PNG"
    assert "\r" not in err
    code, out, err = run(capsys, "evaluate", "--preset", "ideal", "--trials", "40", "--methods", "eim",
                         "--model", str(made / "model.json"), "-q")
    assert code == 0 and "localize" not in err and "evaluate:" not in err


# ------------------------------------------------------------------------- the calibration report's legends
def _boxes_overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


@pytest.mark.parametrize("raster", [False, True])
def test_report_legends_cover_no_tick_label_title_or_data(tmp_path, raster):
    import matplotlib.pyplot as plt

    from calibration import calibrate
    from calibration.report import report_figure
    from seres_hil.calibrate import read_sweep
    from seres_hil.session import calibrate_on_module
    from seres_hil.link import Module

    with Module("mock://?preset=bench&seed=3&time_scale=0") as mod:
        files = calibrate_on_module(mod, tmp_path, raster=raster, step_deg=2.0, samples=4).files
    pts = {ax: read_sweep(p).points for ax, p in files.items()}
    res = calibrate(pts["yaw"], pts["pitch"], pts.get("raster"))
    fig = report_figure(res, title="t")
    try:
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        texts = []  # every drawn tick label (inside its axis' view limits) and every title in the figure
        for ax in fig.axes:
            for axis, (lo, hi) in ((ax.xaxis, sorted(ax.get_xlim())), (ax.yaxis, sorted(ax.get_ylim()))):
                texts += [t.label1 for t in axis.get_major_ticks()
                          if lo <= t.get_loc() <= hi and t.label1.get_visible() and t.label1.get_text()]
            texts.append(ax.title)
        legends = [(ax, ax.get_legend()) for ax in fig.axes if ax.get_legend() is not None]
        assert len(legends) >= 5  # two sweeps, two residual panels, the noise model
        for ax, leg in legends:
            lb = leg.get_window_extent(r)
            for t in texts:
                assert not _boxes_overlap(lb, t.get_window_extent(r)), (ax.get_title(), t.get_text())
            if ax.get_title().endswith("residuals (measured − fit)") or " sweep (" in ax.get_title():
                # above the plot area: it hides no data either
                assert lb.y0 >= ax.get_window_extent(r).y1 - 1, ax.get_title()
    finally:
        plt.close(fig)


# ------------------------------------------------------------------------------------------- the dashboard
@pytest.fixture
def dash():
    """A Dashboard on a real (in-process, no browser) viser server, with its Session."""
    import contextlib
    import io

    import viser

    from seres_hil.ui.dashboard import Dashboard
    from seres_hil.ui.session import Session

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    s = Session(auto_prompts=True)
    d = Dashboard(server, s)
    yield d
    d.stop()
    s.close()
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


@pytest.fixture
def slow_url():
    """A registered in-process bench mock at real servo speed: a sweep takes seconds."""
    import os

    from seres_hil.ui.mockpanel import _registry, build_mock

    dev = build_mock("bench", (10.0, 5.0), seed=2, time_scale=1.0)
    register, unregister, _ = _registry()
    name = f"test-frictions-{os.getpid()}"
    yield register(name, dev)
    unregister(name)
    dev.stop()


def _wait(cond, timeout: float = 10.0) -> bool:
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def _enabled(d) -> dict[str, bool]:
    d.refresh(force=True)
    return {n: not getattr(d, f"{n}_btn").disabled for n in ("pause", "resume", "abort", "trial_abort")}


def test_pause_resume_abort_are_enabled_only_when_they_can_act(dash, slow_url):
    s = dash.session
    assert _enabled(dash) == {"pause": False, "resume": False, "abort": False, "trial_abort": False}
    assert s.run_sync(lambda: s.connect(slow_url)).endswith("connected")
    assert _enabled(dash) == {"pause": False, "resume": False, "abort": False, "trial_abort": False}
    assert s.calibrate(["yaw"], samples=2) is None
    assert _wait(lambda: len(s.cal_points["yaw"]) >= 2)
    assert _enabled(dash) == {"pause": True, "resume": False, "abort": True, "trial_abort": True}
    s.pause()
    assert _enabled(dash) == {"pause": False, "resume": True, "abort": True, "trial_abort": True}
    s.resume()
    assert _enabled(dash)["pause"] and not _enabled(dash)["resume"]
    s.abort()
    assert s.wait(10)
    assert _enabled(dash) == {"pause": False, "resume": False, "abort": False, "trial_abort": False}


def test_calibration_progress_counts_the_whole_job_and_the_step_is_the_clis(dash):
    from seres_hil.sweep import build_parser
    from seres_hil.ui.dashboard import DEFAULT_STEP_DEG

    assert dash.step_num.value == DEFAULT_STEP_DEG == build_parser().parse_args(["--out", "x"]).step == 1.0
    s = dash.session
    seen: list[tuple[int, int]] = []
    s.on(lambda ev, d: seen.append(s.progress) if ev == "record" and s.progress else None)
    s.run_sync(lambda: s.connect("mock://?preset=bench&seed=1&time_scale=0"))
    assert s.run_sync(lambda: s.calibrate(["yaw", "pitch"], step_deg=10.0, samples=2)) == \
        "calibrate yaw+pitch: complete"
    assert {t for _, t in seen} == {22}  # one job of 11 + 11 points, not 11 twice
    done = [d for d, _ in seen]
    assert done == sorted(done) and done[-1] == 22 and 12 in done


def test_status_texts_read_well(dash):
    from seres_hil.ui.dashboard import last_job_text, status_text

    assert last_job_text("trial: trial complete") == "trial complete"
    assert last_job_text("connect: connected") == "connected"
    assert last_job_text("calibrate yaw+pitch: complete") == "calibrate yaw+pitch, complete"
    idle = {"busy": False, "connected": True, "port": "mock://x", "last_status": "connect: connected"}
    assert status_text(idle) == "**Idle** · connected to `mock://x` · last job: connected"
    run = {"busy": True, "connected": False, "port": None, "job": "calibrate yaw", "progress": (40, 101),
           "eta_s": 12.3, "paused": False, "prompt": None, "elapsed_s": 4.0}
    assert status_text(run) == "**Running: calibrate yaw** — 40/101, about 12 s left · 4 s · not connected"
    dash.refresh(force=True)
    cap = dash.belief_seq_html.content
    assert "Heat map: none yet (no trial)" in cap and "#" not in cap.split("Heat map:")[1].split("<")[0]
    assert "seres-colorbar" not in cap  # no map, no colour bar
    dash.show_colors(np.zeros((576, 3), np.uint8), "bayes-ring after reading 1/4")
    cap = dash.belief_seq_html.content
    assert "Heat map: bayes-ring after reading 1/4 (log scale, 3 decades)" in cap
    assert 'id="seres-colorbar"' in cap and "≤ 10⁻³ × max" in cap and "rgb(253, 231, 37)" in cap


def test_live_plots_have_axis_labels_and_a_legend_without_values(dash):
    for axis, plot in dash.plots.items():
        labels = [a.get("label") for a in plot.axes]
        assert labels == [f"{axis} offset (°)", "brightness (ADC counts)"]
        assert plot.legend == {"show": True, "live": False}  # labels only: no "offset °: --" values


def test_workspace_ticks_every_10_degrees_on_the_flat_map(dash):
    from seres_hil.ui.dashboard import tick_degrees

    sc = dash.server.scene
    assert tick_degrees("sphere") == [-40, -20, 0, 20, 40]  # not at the ±50° corners, where labels crowded
    assert sc.get_handle_by_name("/workspace/labels/yaw-50") is None
    dash.view = "flat"
    dash._draw_static()
    assert tick_degrees("flat") == list(range(-50, 51, 10))
    for d in tick_degrees("flat"):
        assert sc.get_handle_by_name(f"/workspace/labels/yaw{d}") is not None
        assert sc.get_handle_by_name(f"/workspace/labels/pitch{d}") is not None
    dash.view = "sphere"
    dash._draw_static()
    assert sc.get_handle_by_name("/workspace/labels/yaw-50") is None  # the switch back drops the extra ticks
