"""The dashboard: pure geometry, the session's single run state, and the page in a real headless chromium.

Browser tests (``-m browser``) drive Debian's /usr/bin/chromium through Playwright (no browser download) and
save screenshots under test-artifacts/.
"""

from __future__ import annotations

import io
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from seres_hil.ui import geometry as geo
from seres_hil.ui.session import Session, parse_truth
from ui_browser import ARTIFACTS, launch_browser, open_page, start_ui, stop_ui
from ui_browser import CHROMIUM as CHROMIUM, CHROMIUM_FLAGS as CHROMIUM_FLAGS  # for tests/test_procedure.py

# (tests/test_procedure.py uses _open, _start_ui and _stop too)
MOCK_URL = "mock://?preset=bench&source=17,17&seed=1&time_scale=0"


# ---------------------------------------------------------------------------------------------- pure parts
def test_parse_truth_accepts_the_workspace_and_refuses_the_rest():
    assert parse_truth("17, -3") == ((17.0, -3.0), None)
    assert parse_truth("  -50,50 ") == ((-50.0, 50.0), None)
    assert parse_truth("") == (None, None)
    t, err = parse_truth("60, 0")
    assert t is None and "outside the ±50° workspace" in err
    t, err = parse_truth("0, -50.5")
    assert t is None and "outside" in err
    t, err = parse_truth("north")
    assert t is None and "YAW, PITCH" in err
    assert parse_truth("nan, 0")[0] is None


def test_projection_puts_east_right_and_up_up():
    assert np.allclose(geo.project(0, 0, "sphere"), [1, 0, 0])
    assert np.allclose(geo.project(90, 0, "sphere"), [0, 1, 0])  # +yaw (east) is +y: right, seen from +x
    assert np.allclose(geo.project(0, 90, "sphere"), [0, 0, 1])
    assert np.allclose(np.linalg.norm(geo.project([10, -40], [20, 45], "sphere", 0.1), axis=-1), 1.1)
    assert np.allclose(geo.project(45, -30, "flat"), [1, geo.FLAT_SCALE * math.radians(45),
                                                      geo.FLAT_SCALE * math.radians(-30)])
    with pytest.raises(ValueError):
        geo.project(0, 0, "mercator")


def test_cell_points_cover_every_cell_in_grid_order():
    from seres_hil.grid import Grid

    g = Grid()
    pts, size = geo.cell_points(g.yaw_centres, g.pitch_centres, g.cell_deg, "flat", sub=4)
    assert pts.shape == (24 * 24 * 16, 3)
    # cell (i_yaw=16, i_pitch=16) owns points 16*24+16 .. (+16): their mean is the cell centre
    k = (16 * 24 + 16) * 16
    c = pts[k:k + 16].mean(axis=0)
    assert np.allclose(c[1:], geo.FLAT_SCALE * np.radians(g.cell_to_deg(16, 16)), atol=1e-9)
    assert size > geo.FLAT_SCALE * math.radians(4.2) / 4  # neighbouring points overlap: no gaps


def test_ellipse_segments_lie_on_the_ellipse_and_are_clipped():
    segs = geo.ellipse_segments(np.array([[0.0, 0.0, 20.0, 10.0], [40.0, 0.0, 30.0, 30.0], [0, 0, 0, 0]]),
                                "flat", 0.0, (-52.5, 48.3, -52.5, 48.3))
    pts = np.degrees(segs[0].reshape(-1, 3)[:, 1:] / geo.FLAT_SCALE)
    assert np.allclose((pts[:, 0] / 20.0) ** 2 + (pts[:, 1] / 10.0) ** 2, 1.0, atol=1e-9)
    far = np.degrees(segs[1].reshape(-1, 3)[:, 1:] / geo.FLAT_SCALE)
    assert len(far) and far[:, 0].max() <= 48.3  # the part beyond the workspace edge is dropped
    assert len(segs[2]) == 0


def test_belief_display_scales():
    b = np.array([[1e-6, 1e-3], [1e-2, 0.5]])
    lin = geo.belief_display(b, normalized=True)
    assert lin.max() == 1.0 and np.isclose(lin[1, 0], 0.02)
    log = geo.belief_display(b, normalized=True, scale="log", decades=3)
    assert log[1, 1] == 1.0 and log[0, 0] == 0.0 and 0 < log[0, 1] < log[1, 0] < 1
    elfes = geo.belief_display(np.array([0.2, 0.9]), normalized=False)
    assert np.allclose(elfes, [0.2, 0.9])  # an Elfes map is shown as it is, not rescaled
    c = geo.colormap(np.array([0.0, 1.0, np.nan]))
    assert c.dtype == np.uint8 and tuple(c[0]) == (68, 1, 84) and tuple(c[1]) == (253, 231, 37)


def test_decimate_caps_points_and_keeps_the_curve():
    x = np.random.default_rng(0).uniform(-50, 50, 20000)
    y = 100 * np.exp(-(x / 10) ** 2)
    xd, yd = geo.decimate_xy(x, y, 240)
    assert len(xd) == 240 and np.all(np.diff(xd) >= 0)
    assert np.max(np.abs(yd - 100 * np.exp(-(xd / 10) ** 2))) < 3.0
    xs, ys = geo.decimate_xy(x[:10], y[:10], 240)
    assert len(xs) == 10


# -------------------------------------------------------------------------------------------- the session
@pytest.fixture
def slow_mock():
    """An in-process bench mock at real servo speed (so a sweep takes seconds), registered by name."""
    from seres_hil.ui.mockpanel import _registry, build_mock

    dev = build_mock("bench", (10.0, 5.0), seed=2, time_scale=1.0)
    register, unregister, _ = _registry()
    url = register(f"test-slow-{os.getpid()}", dev)
    yield dev, url
    unregister(f"test-slow-{os.getpid()}")
    dev.stop()


def test_one_run_at_a_time_and_abort_parks_the_servos(slow_mock):
    dev, url = slow_mock
    s = Session(auto_prompts=True)
    assert s.run_sync(lambda: s.connect(url)) == "connect: connected"
    assert s.calibrate(["yaw"], step_deg=1.0, samples=4) is None
    deadline = time.monotonic() + 10
    while len(s.cal_points["yaw"]) < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert s.busy and len(s.cal_points["yaw"]) >= 3
    # a second request — from this or any other browser — sees the one run and is refused
    refused = s.calibrate(["pitch"])
    assert refused is not None and refused.startswith("Busy: calibrate yaw is running")
    assert s.connect(url).startswith("Busy:")
    s.pause()  # holds between points at the current pose...
    time.sleep(0.3)
    n = len(s.cal_points["yaw"])
    time.sleep(0.5)
    assert len(s.cal_points["yaw"]) == n and s.run_state()["paused"]
    s.resume()  # ...and continues from the next point
    deadline = time.monotonic() + 10
    while len(s.cal_points["yaw"]) <= n + 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert len(s.cal_points["yaw"]) > n + 1
    idx = [r["index"] for r in s.cal_points["yaw"]]
    assert idx == list(range(len(idx)))  # every point once, in order, across the pause
    s.abort()
    assert s.wait(10.0)
    assert s.last_status == "calibrate yaw: sweep yaw aborted"
    assert len(s.cal_points["yaw"]) < 101
    st = s.module.status()
    assert abs(st["yaw"]) < 1.0 and abs(st["pitch"]) < 1.0 and not st["busy"]  # parked (bench servos have slop)
    t = dev.truth()  # the test may look at the mock's truth: the servos really are parked
    assert abs(t["true_yaw_deg"]) < 1.0 and abs(t["true_pitch_deg"]) < 1.0
    s.close()


def test_operator_prompt_waits_for_continue_and_cancel_aborts():
    s = Session(auto_prompts=False)
    prompts = []
    s.on(lambda ev, d: prompts.append(d["text"]) if ev == "prompt" else None)
    done = []
    assert s.submit("job", lambda: (s.operator_prompt("Place the beacon at 0°, 0°", {"beacon": (0, 0)}),
                                    done.append(1), "ok")[-1]) is None
    deadline = time.monotonic() + 5
    while not prompts and time.monotonic() < deadline:
        time.sleep(0.01)
    assert prompts == ["Place the beacon at 0°, 0°"] and s.run_state()["prompt"] and not done
    s.answer_prompt(True)
    assert s.wait(5) and done == [1] and s.last_status == "job: ok"
    assert s.submit("job2", lambda: (s.operator_prompt("again"), done.append(2), "ok")[-1]) is None
    time.sleep(0.2)
    s.answer_prompt(False)  # Cancel
    assert s.wait(5) and done == [1] and s.last_status == "job2: aborted"
    acted = []
    s2 = Session(auto_prompts=True)  # on a mock: no person; the stand-in gets the action
    s2.auto_operator = acted.append
    s2.operator_prompt("Place the beacon at 0°, 0°", {"beacon": (0.0, 0.0)})
    assert acted == [{"beacon": (0.0, 0.0)}]


def test_trial_refusals_name_the_problem():
    s = Session(auto_prompts=True)
    assert "outside the ±50° workspace" in s.start_trial(["eim"], "paper", 8, "0, 70")
    assert s.start_trial(["eim"], "paper", 8, "0, 0").startswith("Not connected")
    assert not s.busy and s.history == []


def test_session_trial_step_by_step_updates_beliefs(tmp_path):
    from seres_hil.datafile import read_file
    from seres_hil.ui.mockpanel import _registry, build_mock

    dev = build_mock("bench", (17.0, 17.0), seed=1, time_scale=0.0)
    register, unregister, _ = _registry()
    url = register(f"test-step-{os.getpid()}", dev)
    seen = []
    s = Session(auto_prompts=True, data_dir=tmp_path)
    s.on(lambda ev, d: seen.append(ev))
    s.auto_operator = lambda act: dev.set_source(*((0.0, 0.0) if act.get("beacon") != "trial" else (17.0, 17.0)))
    try:
        s.run_sync(lambda: s.connect(url))
        s.run_sync(lambda: s.calibrate(["yaw", "pitch"], step_deg=2.0, samples=4))
        assert s.model is not None and "fit" in seen
        for k in (1, 2):
            s.run_sync(lambda: s.start_trial(["bayes-ring", "eim"], "paper", 8, "17, 17", step=True))
            assert len(s.trial.readings) == k and s.trial.results["bayes-ring"].beliefs.shape == (k, 24, 24)
        assert s.history == []  # not finished yet
        s.run_sync(lambda: s.start_trial(["bayes-ring", "eim"], "paper", 8, "17, 17"))  # runs the rest
        assert len(s.history) == 1 and set(s.history[0]["methods"]) == {"bayes-ring", "eim"}
        assert s.history[0]["truth_cell"] == [16, 16]
        assert s.history[0]["methods"]["bayes-ring"]["error_cells"] <= 3
        # the finished trial is logged once, after the log's start record, with each method's details
        text = (tmp_path / "trials.jsonl").read_text()
        assert text.count('"record":"start"') == 1 and text.count('"record":"trial"') == 1 and '"details"' in text
        assert read_file(tmp_path / "trials.jsonl", kind="trials") is not None
    finally:
        s.close()
        unregister(f"test-step-{os.getpid()}")
        dev.stop()


def test_dashboard_caps_what_it_pushes():
    """5000 sweep points become at most PLOT_MAX_POINTS per plot series; heat-map updates are numbered."""
    import contextlib

    import viser

    from seres_hil.ui import dashboard as dmod

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        s = Session()
        dash = dmod.Dashboard(server, s)
        x = np.linspace(-50, 50, 5000)
        s.cal_points["yaw"] = [{"yaw_offset": float(v), "pitch_offset": 0.0, "samples": [int(100 - abs(v))]}
                               for v in x]
        dash.refresh(force=True)
        data = dash.plots["yaw"].data
        assert len(data) == 3 and len(data[0]) <= dmod.PLOT_MAX_POINTS and len(data[0]) == len(data[1])
        a = dash.show_colors(np.zeros((576, 3), np.uint8), "test")
        b = dash.show_colors(np.full((576, 3), 200, np.uint8), "test")
        assert b == a + 1 and f'data-seq="{b}"' in dash.belief_seq_html.content
        assert dash.tiles.colors.shape == (576 * dmod.HEAT_SUB ** 2, 3)
        dash.stop()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


# -------------------------------------------------------------------------------------------- the browser
def _canvas_region(png: bytes) -> np.ndarray:
    from PIL import Image

    im = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    return im[:, : int(im.shape[1] * 0.66)]  # left of the control panel


def _start_ui(cwd: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    """``seres-hil ui`` on the bench mock at (17°, 17°) (tests/ui_browser.py's ``start_ui``)."""
    return start_ui(cwd, MOCK_URL, *extra)


_stop = stop_ui


@pytest.fixture(scope="module")
def ui_server(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("ui")
    proc, url = _start_ui(cwd)
    yield url, cwd
    _stop(proc)


@pytest.fixture(scope="module")
def browser():
    with launch_browser() as b:
        yield b


def _open(browser, url: str):
    return open_page(browser, url, hello=False)  # viser's panel title once the socket is up


def _input(page, label: str):
    return page.locator(f"xpath=//*[normalize-space(text())='{label}']/following::input[1]")


def _seq(page) -> int:
    return int(page.locator("#seres-belief-seq").get_attribute("data-seq"))


@pytest.mark.browser
def test_page_connects_and_draws_the_workspace(ui_server, browser):
    url, _ = ui_server
    page = _open(browser, url)
    page.get_by_text("module_id").wait_for(timeout=10000)  # the HELLO identity of the mock module
    page.wait_for_function("document.querySelector('#seres-belief-seq') !== null", timeout=10000)
    time.sleep(1.0)  # let WebGL draw a few frames
    png = page.screenshot(path=str(ARTIFACTS / "ui-connected.png"))
    region = _canvas_region(png)
    # a blank (all-white) canvas has std-dev ~0; the drawn workspace (dark map, white grid, labels) is far above
    assert region.std() > 30.0, f"canvas looks blank: std {region.std():.1f}"
    assert (region < 80).mean() > 0.10, "the dark heat map covers less than 10 % of the view"
    # issue 16: the panel is docked beside the canvas, not over it, and the whole workspace fits the canvas
    canvas = page.locator("canvas").first.bounding_box()
    panel = page.get_by_text("Connected", exact=True).first.bounding_box()
    assert canvas["x"] + canvas["width"] <= panel["x"], (canvas, panel)
    from PIL import Image

    im = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    right = int(canvas["x"] + canvas["width"])
    dark = (im[100:700, :right] < 120).any(axis=0)  # columns where the map (dark) is drawn
    assert dark.any() and np.flatnonzero(dark).max() < right - 20, "the workspace reaches the canvas' right edge"
    # Pause, Resume and Abort wait for a job
    page.get_by_role("tab", name="Calibration").click()
    for name in ("Pause", "Resume", "Abort"):
        assert page.get_by_role("button", name=name, exact=True).is_disabled(), name
    page.close()


@pytest.mark.browser
def test_calibrate_then_run_trial_changes_map_and_results(ui_server, browser):
    url, _ = ui_server
    page = _open(browser, url)
    page.get_by_role("tab", name="Calibration").click()
    page.get_by_role("button", name="Start sweep").click()
    page.get_by_text("Model: fitted in this session", exact=False).wait_for(timeout=30000)
    page.get_by_role("tab", name="Trial").click()
    rows_before = page.locator("#seres-results tbody tr").count()
    seq_before = _seq(page)
    before = page.screenshot(path=str(ARTIFACTS / "ui-before-trial.png"))
    truth = _input(page, "Truth (yaw, pitch °)")
    truth.fill("17, 17")
    truth.press("Enter")
    page.get_by_role("button", name="Run trial").click()
    page.wait_for_function("document.querySelectorAll('#seres-results tbody tr').length >= 5 && "
                           "document.querySelector('#seres-results').innerText.includes('bayes-ring')",
                           timeout=20000)
    page.get_by_text("after reading 4/4", exact=False).wait_for(timeout=10000)
    time.sleep(1.0)
    after = page.screenshot(path=str(ARTIFACTS / "ui-after-trial.png"))
    assert _seq(page) > seq_before  # heat-map updates were applied in this page
    table = page.locator("#seres-results").inner_text()
    assert "(+17.0°, +17.0°)" in table and "eim" in table
    assert page.locator("#seres-results tbody tr").count() > rows_before
    diff = np.abs(_canvas_region(after) - _canvas_region(before))
    assert (diff > 40).mean() > 0.01, f"the workspace barely changed: {(diff > 40).mean():.4f} of pixels"
    # a second browser sees the same session: the same results, the same idle state
    other = _open(browser, url)
    other.get_by_role("tab", name="Trial").click()
    other.wait_for_function("document.querySelectorAll('#seres-results tbody tr').length >= 5", timeout=10000)
    assert other.locator("#seres-results").inner_text() == table
    other.close()
    page.close()


@pytest.mark.browser
def test_invalid_truth_is_refused_with_a_visible_message(ui_server, browser):
    url, _ = ui_server
    page = _open(browser, url)
    page.get_by_role("tab", name="Trial").click()
    rows = page.locator("#seres-results tbody tr").count()
    truth = _input(page, "Truth (yaw, pitch °)")
    truth.fill("60, 0")
    truth.press("Enter")
    page.get_by_role("button", name="Run trial").click()
    msg = page.get_by_text("outside the ±50° workspace", exact=False).first
    msg.wait_for(timeout=10000)
    assert msg.is_visible()
    page.screenshot(path=str(ARTIFACTS / "ui-invalid-truth.png"))
    time.sleep(0.5)
    assert page.locator("#seres-results tbody tr").count() == rows  # nothing ran
    page.close()


@pytest.mark.browser
def test_operator_prompt_dialog_holds_the_sweep_until_continue(browser, tmp_path):
    proc, url = _start_ui(tmp_path, "--bench-prompts")  # prompts shown even on the mock
    try:
        page = _open(browser, url)
        page.get_by_role("tab", name="Calibration").click()
        page.get_by_role("button", name="Start sweep").click()
        prompt = page.get_by_text("Place the beacon at 0°, 0°", exact=False)
        prompt.wait_for(timeout=10000)
        page.get_by_text("waiting for the operator", exact=False).wait_for(timeout=5000)
        page.screenshot(path=str(ARTIFACTS / "ui-operator-prompt.png"))
        time.sleep(0.5)
        assert page.get_by_text("No sweep yet.").is_visible()  # nothing moved while the dialog is open
        page.get_by_role("button", name="Continue").click()
        page.get_by_text("Model: fitted in this session", exact=False).wait_for(timeout=30000)
        assert prompt.count() == 0  # the dialog closed
        page.close()
    finally:
        _stop(proc)
