"""The dashboard's Locate tab: the sequential active localizer run live, its explanations, and the page.

The session-level tests run `Locator` on an in-process mock; the browser test (``-m browser``) opens a real
``seres-hil ui`` in Debian's chromium (the printed ``?token=`` URL sets the token cookie), runs Locate and
reads the result, the verdict and the steps off the page.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from seres_hil.ui.locate_panel import Locator, explain_step, gain_image, paper_map
from seres_hil.ui.session import Session
from ui_browser import ARTIFACTS, launch_browser, open_page, start_ui, stop_ui

SOURCE = (17.0, 17.0)
MOCK_URL = f"mock://?preset=bench&source={SOURCE[0]:g},{SOURCE[1]:g}&seed=1&time_scale=0"


def _mock_session(source: tuple[float, float], name: str, data_dir: Path | None = None):
    from seres_hil.ui.mockpanel import _registry, build_mock

    dev = build_mock("bench", source, seed=1, time_scale=0.0)
    register, unregister, _ = _registry()
    url = register(name, dev)
    s = Session(auto_prompts=True, data_dir=data_dir)
    s.auto_operator = lambda act: dev.set_source(*(source if act.get("beacon") == "trial" else (0.0, 0.0)))

    def close() -> None:
        s.close()
        unregister(name)
        dev.stop()

    return s, url, close


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    """A model calibrated on the bench mock with yaw, pitch and raster sweeps (as the localizer expects)."""
    s, url, close = _mock_session((0.0, 0.0), f"test-locate-cal-{os.getpid()}")
    try:
        s.run_sync(lambda: s.connect(url))
        s.run_sync(lambda: s.calibrate(["yaw", "pitch", "raster"], 2.0, 8), timeout=300)
        assert s.model is not None and s.model.raster is not None
        path = tmp_path_factory.mktemp("model") / "model.json"
        s.model.save(path)
        return path
    finally:
        close()


@pytest.fixture
def located(model_file, tmp_path):
    """A finished Locate run on the mock with the beacon at SOURCE (truth entered), logged to tmp_path."""
    from calibration import load_model

    s, url, close = _mock_session(SOURCE, f"test-locate-{os.getpid()}", data_dir=tmp_path)
    seen: list[dict] = []
    loc = Locator(s, on_step=lambda live, rec: seen.append(rec))
    try:
        s.run_sync(lambda: s.connect(url))
        s.model = load_model(model_file)
        assert s.run_sync(lambda: loc.start(8, 12, 4.2, f"{SOURCE[0]}, {SOURCE[1]}")).startswith("locate: locate ")
        yield s, loc, seen, tmp_path
    finally:
        close()


def test_locate_runs_live_and_explains_every_pose(located):
    _, loc, seen, _ = located
    live = loc.live
    assert live.done and seen == live.steps and 1 <= len(live.steps) <= 12
    n_cand = len(live.candidates)
    assert n_cand == 441  # 21 x 21 candidates over the mock's ±50° limits
    assert "nothing measured yet" in live.steps[0]["why"]
    for st in live.steps:
        assert st["why"].startswith(f"pose ({st['cmd'][0]:+.0f}°, {st['cmd'][1]:+.0f}°): expected gain "
                                    f"{st['expected_gain_nats']:.2f} nats, the most of {n_cand} candidates")
        assert "gains_nats" not in st and "cells" not in st
    json.dumps(live.steps)  # the records stay JSON (the arrays go to the live view only)
    res = live.result
    assert res["status"] == "localized" and res["verdict"] == "PASS", res  # within one cell of (17°, 17°)
    assert res["readings_used"] == len(live.steps) and res["truth_deg"] == list(SOURCE)
    assert live.cells.shape == live.grid.shape and np.isclose(live.cells.sum(), 1 - res["p_none"], atol=1e-6)


def test_locate_joins_the_history_and_the_trials_log(located):
    from seres_hil.datafile import read_file

    s, loc, _, data = located
    rec = s.history[-1]
    assert rec["plan"] == "adaptive" and set(rec["methods"]) == {"adaptive"}
    assert rec["methods"]["adaptive"]["verdict"] == "PASS" and len(rec["readings"]) == loc.live.result["readings_used"]
    recs = read_file(data / "trials.jsonl", kind="trials")
    text = (data / "trials.jsonl").read_text()
    assert text.count('"record":"step"') == len(loc.live.steps) and text.count('"record":"trial"') == 1
    assert recs is not None


def test_run_adaptive_detail_gives_the_gains_that_chose_each_pose(located):
    """detail=True: each record's gains_nats (C,) has its maximum at the commanded candidate; without
    detail the records carry no arrays."""
    from seres_hil.localize.adaptive import run_adaptive
    from seres_hil.locate import adaptive_policy

    s = located[0]
    policy = adaptive_policy(s.model, 8)
    rng = np.random.default_rng(0)

    def read(_idx, poses):
        d = np.hypot(poses[:, 0] - 10.0, poses[:, 1] + 20.0)
        return poses, np.maximum(2.0 + 120.0 * np.exp(-(d / 20.0) ** 2) + rng.normal(0, 0.5, len(poses)), 0.0)

    recs: list[dict] = []
    run_adaptive(policy, read, 1, max_readings=5, on_step=lambda t, r: recs.append(r), detail=True)
    for r in recs:
        g = r["gains_nats"]
        assert g.shape == (len(policy.candidates),)
        assert np.allclose(policy.candidates[int(np.argmax(g))], r["cmd"])
        assert np.isclose(g.max(), r["expected_gain_nats"])
        assert r["cells"].shape == policy.grid.shape
    plain: list[dict] = []
    run_adaptive(policy, read, 1, max_readings=2, on_step=lambda t, r: plain.append(r))
    assert all("gains_nats" not in r and "cells" not in r for r in plain)
    json.dumps(plain)


def test_locate_without_a_raster_model_says_so(located):
    from seres_hil.ui.locate_panel import NO_RASTER_NOTE, result_text

    assert located[1].live.note == "" and "⚠" not in result_text(located[1].live)  # a raster model: no caveat
    s, url, close = _mock_session((-40.0, 35.0), f"test-locate-nr-{os.getpid()}")
    loc = Locator(s)
    try:
        s.run_sync(lambda: s.connect(url))
        s.run_sync(lambda: s.calibrate(["yaw", "pitch"], 2.0, 4))
        assert s.model.raster is None
        s.run_sync(lambda: loc.start(8, 12, 4.2, ""))
        assert loc.live.note == NO_RASTER_NOTE and "without a raster sweep" in result_text(loc.live)
        assert "Verdict: none (no truth entered in the Trial tab)" in result_text(loc.live)
    finally:
        close()


def test_locate_refusals_name_the_problem():
    s = Session()
    loc = Locator(s)
    assert loc.start(truth_text="60, 0").startswith("Truth (60°, 0°) refused")
    assert loc.start().startswith("Not connected")
    s.module = object()  # connected, as far as the check goes
    assert loc.start().startswith("No sensor model")
    s.model = object()
    assert "Samples per reading 0 refused" in loc.start(samples=0)
    assert "Max readings 0 refused" in loc.start(max_readings=0)
    assert "Stop at" in loc.start(stop_deg=float("nan"))
    assert not s.busy and loc.live is None  # nothing ran


def _post(area: float, parts: int = 1, modes: int = 1, status: str = "ambiguous", p_none: float = 0.05) -> dict:
    return {"status": status, "p_none": p_none, "modes": modes,
            "credible90": {"area_deg2": area, "parts": parts, "polygon": [], "cells": 1}}


def test_explain_step_says_why_in_each_situation():
    gains = np.array([0.1, 2.0, 0.5, 1.0])
    rec = {"cmd": [-35.0, 20.0], "expected_gain_nats": 2.0, "gains_nats": gains}
    first = explain_step(rec, None, 4, [], 4.2, 10444.8, 0.1)
    assert first.startswith("pose (-35°, +20°): expected gain 2.00 nats, the most of 4 candidates (median 0.75)")
    assert "uniform over 10445 deg²" in first
    dark = explain_step(rec, _post(5941, p_none=0.15), 4, [False], 4.2, 10444.8, 0.1)
    assert "no light seen in 1 reading(s) (P(no beacon) 0.15)" in dark and "5941 deg²" in dark
    two = explain_step(rec, _post(174, parts=2, modes=2), 4, [False, True], 4.2, 10444.8, 0.1)
    assert "the light seen at the last pose leaves 2 separate regions (174 deg² in all) that this pose tells apart" in two
    ring = explain_step(rec, _post(1880), 4, [True, False], 4.2, 10444.8, 0.1)
    assert "light seen so far leaves a ring or arc of 1880 deg²" in ring
    narrow = explain_step(rec, _post(61, status="localized"), 4, [True], 4.2, 10444.8, 0.1)
    assert "one region of 61 deg²" in narrow and "17.6 deg²" in narrow
    second = explain_step({**rec, "expected_gain_nats": 1.0}, None, 4, [], 4.2, 1.0, 0.1)
    assert "rank 2 of 4 candidates" in second


def test_gain_image_and_paper_map():
    from seres_hil.grid import Grid
    from seres_hil.localize.active import candidate_poses, fine_grid

    cand = candidate_poses()
    gains = np.zeros(len(cand))
    k = int(np.flatnonzero((cand[:, 0] == 15.0) & (cand[:, 1] == -35.0))[0])
    gains[k] = 3.0
    img = gain_image(cand, gains, (15.0, -35.0))
    assert img.shape == (21 * 8, 21 * 8, 3)
    row, col = (21 - 1 - 3) * 8, 13 * 8  # pitch -35° is the 4th row from the bottom; yaw 15° the 14th column
    assert (img[row + 3, col + 3] == (255, 255, 190)).all()  # the brightest colour at the best candidate
    assert (img[row, col:col + 8] == 255).all()  # framed in white
    fine = fine_grid()
    cells = np.random.default_rng(1).random(fine.shape)
    pm = paper_map(cells, fine, Grid())
    assert pm.shape == (24, 24) and np.isclose(pm.sum(), cells.sum())


# ------------------------------------------------------------------------------------------- the browser
@pytest.fixture(scope="module")
def browser():
    with launch_browser() as b:
        yield b


@pytest.mark.browser
def test_locate_in_the_page_shows_steps_result_and_verdict(browser, model_file, tmp_path):
    proc, url = start_ui(tmp_path, MOCK_URL, "--model", str(model_file))
    try:
        page = open_page(browser, url)  # once the mock module answered HELLO
        page.get_by_role("tab", name="Trial").click()
        truth = page.locator("xpath=//*[normalize-space(text())='Truth (yaw, pitch °)']/following::input[1]")
        truth.fill(f"{SOURCE[0]:g}, {SOURCE[1]:g}")
        truth.press("Enter")
        page.get_by_role("tab", name="Locate").click()
        toggle = page.get_by_text("Expected-gain map (candidate poses)", exact=True)
        toggle.wait_for(timeout=10000)  # the gain layer's switch
        page.get_by_text("No Locate run yet.").wait_for(timeout=10000)
        page.get_by_role("button", name="Locate", exact=True).click()
        page.wait_for_function("(document.querySelector('#seres-locate-result') || {innerText: ''})"
                               ".innerText.includes('Verdict against the truth')", timeout=60000)
        result = page.locator("#seres-locate-result").inner_text()
        assert result.startswith("localized: beacon at (") and "PASS" in result, result
        steps = page.locator("#seres-locate-steps li.seres-locate-step")
        n = steps.count()
        assert n >= 2 and f"{n} readings" in result
        first = steps.nth(0).inner_text()
        assert "expected gain" in first and "the most of 441 candidates" in first and "nothing measured yet" in first
        page.get_by_text("adaptive belief after reading", exact=False).wait_for(timeout=10000)  # the heat map
        page.wait_for_function("document.querySelector('#seres-results') && "
                               "document.querySelector('#seres-results').innerText.includes('adaptive')",
                               timeout=10000)  # the trials table (Trial tab) lists the run
        time.sleep(1.0)
        page.screenshot(path=str(ARTIFACTS / "ui-locate.png"))
        box = page.get_by_label("Expected-gain map (candidate poses)", exact=True)
        checked = box.is_checked()
        toggle.click()
        time.sleep(0.5)
        assert box.is_checked() != checked  # the layer switch works
        page.close()
    finally:
        stop_ui(proc)
