"""The Locate tab's range readout and range posterior plot (a model set), Track with a model set, and the page.

The session-level tests run `Locator` and `TrackRunner` on an in-process mock with a model set calibrated at
20 and 30 cm (yaw and pitch sweeps each, no raster: fast). The browser test (``-m browser``) opens one real
``seres-hil ui`` on a mock whose beacon moves, runs Track (the estimated track and the mock's true path must
appear in the rendered workspace) and then Locate (the range readout and the posterior plot must appear).
"""

from __future__ import annotations

import io
import math
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from seres_hil.ui.range_view import model_range_info, posterior_series, range_html, range_text
from seres_hil.ui.session import Session

SOURCE = (17.0, 17.0)
READOUT = re.compile(r"^range (\d+\.\d) cm \(90 %: (\d+\.\d)–(\d+\.\d) cm\)$")


@pytest.fixture(scope="module")
def set_file(tmp_path_factory) -> Path:
    """Models at 20 and 30 cm calibrated on the bench mock; the mock's beacon is at 30 cm, the distance of
    the set's reference model (the one Track uses)."""
    from seres_hil.calibrate_set import calibrate_set_on_mock

    path = tmp_path_factory.mktemp("ui-range") / "set.json"
    calibrate_set_on_mock("bench", [20, 30], 1003, raster=False).save(path)
    return path


def _session(name: str, source: tuple[float, float], **kw):
    from seres_hil.ui.mockpanel import _registry, build_mock

    dev = build_mock("bench", source, seed=1, time_scale=0.0, **kw)
    register, unregister, _ = _registry()
    url = register(name, dev)
    s = Session(auto_prompts=True)
    s.auto_operator = lambda act: dev.set_source(*source) if act.get("beacon") == "trial" else None

    def close() -> None:
        s.close()
        unregister(name)
        dev.stop()

    return s, url, close


def test_range_readout_text():
    post = {"status": "localized", "p_none": 0.01, "range_cm": 31.234, "range_interval_cm": [28.41, 34.56]}
    assert range_text(post, True) == "range 31.2 cm (90 %: 28.4–34.6 cm)"
    assert "<b>range 31.2 cm (90 %: 28.4–34.6 cm)</b>" in range_html(post, True)
    assert 'id="seres-locate-range"' in range_html(post, True)
    single = range_text(post, False, 30.0)  # a single-distance model: no number, whatever the summary says
    assert single.startswith("range not estimated: the model has one calibration distance (30 cm)")
    assert "31.2" not in single and "31.2" not in range_html(post, False, 30.0)
    assert range_text(None, False).startswith("range not estimated: the model has one calibration distance;")
    assert range_text(None, None) == "range: no Locate run yet"
    assert range_text(None, True) == "range: no reading yet"
    assert range_text({**post, "status": "not-found", "p_none": 0.97}, True).startswith("range: no beacon in view")


def test_posterior_plot_data_marks_the_interval():
    from seres_hil.localize.ranged import range_summary

    r = np.exp(np.linspace(math.log(16), math.log(56), 25))
    p = np.exp(-0.5 * ((np.log(r) - math.log(30)) / 0.08) ** 2)
    s = range_summary(p, r)
    cm, prob, inside = posterior_series(s["range_posterior"], s["range_interval_cm"])
    assert cm.shape == prob.shape == inside.shape == (25,)
    assert np.allclose(cm, r, atol=0.01) and prob.sum() == pytest.approx(1.0, abs=1e-4)
    lo, hi = s["range_interval_cm"]
    assert lo < 30 < hi
    k = (cm >= lo) & (cm <= hi)
    assert np.array_equal(inside[k], prob[k]) and (inside[~k] == 0).all() and k.sum() >= 3
    assert inside.sum() == pytest.approx(0.9, abs=0.12)  # whole bins inside the 90 % interval
    assert (posterior_series(s["range_posterior"])[2] == 0).all()
    with pytest.raises(ValueError, match="two bins"):
        posterior_series([[30.0, 1.0]])


def test_model_range_info(set_file):
    from calibration import load_model

    mset = load_model(set_file)
    assert model_range_info(mset) == (True, None)
    assert model_range_info(mset.reference) == (False, float(mset.distances_cm[mset.models.index(mset.reference)]))
    assert model_range_info(object()) == (False, None)


def test_locate_with_a_model_set_reads_out_the_range_live(set_file):
    from calibration import load_model
    from seres_hil.ui.locate_panel import Locator

    s, url, close = _session(f"test-ui-range-{os.getpid()}", SOURCE)
    seen: list[dict] = []
    loc = Locator(s, on_step=lambda live, rec: seen.append(rec))
    try:
        s.run_sync(lambda: s.connect(url))
        s.model = load_model(set_file)
        s.run_sync(lambda: loc.start(8, 12, 4.2, ""), timeout=120)
        live = loc.live
        assert live.ranged is True and live.done and seen
        texts = [range_text(st["posterior"], live.ranged) for st in seen]
        assert all(READOUT.match(t) for t in texts), texts  # every step has its range and interval
        res = live.result
        m = READOUT.match(range_text(res, True))
        assert m and float(m.group(1)) == pytest.approx(res["range_cm"], abs=0.05)
        assert res["status"] == "localized" and abs(res["range_cm"] - 30.0) <= 0.2 * 30.0, res
        lo, hi = res["range_interval_cm"]
        assert lo < res["range_cm"] < hi
        cm, p, inside = posterior_series(res["range_posterior"], res["range_interval_cm"])
        assert p.sum() == pytest.approx(1.0, abs=1e-4) and inside.max() == p.max()
        rec = s.history[-1]["methods"]["adaptive"]  # the trial history keeps the range
        assert rec["range_cm"] == res["range_cm"] and rec["range_interval_cm"] == res["range_interval_cm"]
    finally:
        close()


def test_track_with_a_model_set_follows_the_direction_and_the_range(set_file):
    """With a set the tracker's state is (range, cell) (seres_hil/localize/track.py): the records carry the
    range and the status text shows it (before, `seres-hil track --model SET` failed with a numpy shape error)."""
    from calibration import load_model
    from seres_hil.ui.track_panel import TrackRunner, track_text

    s, url, close = _session(f"test-ui-range-track-{os.getpid()}", (0.0, 0.0), path="circle:20,30")
    try:
        s.run_sync(lambda: s.connect(url))
        s.model = load_model(set_file)
        runner = TrackRunner(s)
        status = s.run_sync(lambda: runner.start("info", 3.0, 8, 10.0), timeout=120)
        assert status.startswith("track: track done: "), status
        live = runner.live
        assert live.summary["readings"] == len(live.records) >= 10 and live.records[-1]["t_s"] >= 3.0
        assert live.records[-1]["range_cm"] is not None and "range " in track_text(live) and " cm (90 %: " in track_text(live)
    finally:
        close()


# ------------------------------------------------------------------------------------------- the browser
def _colour_pixels(page, kind: str) -> tuple[int, int]:
    """(how many pixels, their extent in pixels: the larger of the two axes' spans) of the workspace canvas
    (left of the panel, the top-left notification left out) in the Track drawing's green or the mock truth's
    gold, as rendered (blended, so by hue rather than exact value). A marker is compact; a path is long."""
    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)[:, :860]
    a[:200, :330] = 0
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    if kind == "green":
        m = (g > r + 50) & (g > b + 40)
    else:
        m = (r > 150) & (g > 140) & (b < 110) & (r - b > 70) & (np.abs(r - g) < 40)
    ys, xs = np.nonzero(m)
    return int(m.sum()), int(max(np.ptp(ys), np.ptp(xs))) if len(ys) else 0


@pytest.mark.browser
def test_track_and_range_in_the_page(set_file, tmp_path):
    """One page for both features (one server, one browser: the fewest seconds): Track first, while the
    beacon moves on its path (Locate's prompt then places the beacon, which ends the path)."""
    from ui_browser import ARTIFACTS, browser_page, start_ui, stop_ui

    proc, url = start_ui(tmp_path, "mock://?preset=bench&path=circle:20,30&seed=2&time_scale=0",
                         "--model", str(set_file))
    try:
        with browser_page(url) as page:
            # -- Track: the estimated track and the true path appear, with the lock and velocity in text
            page.get_by_role("tab", name="Track").click()
            page.get_by_text("No Track run yet.").wait_for(timeout=10000)
            time.sleep(0.5)
            green0, gold0 = _colour_pixels(page, "green"), _colour_pixels(page, "gold")
            dur = page.locator("xpath=//*[normalize-space(text())='Duration (module s)']/following::input[1]")
            dur.fill("5")
            dur.press("Enter")
            page.get_by_role("button", name="Track", exact=True).click()
            page.wait_for_function("(document.querySelector('#seres-track-status') || {innerText: ''})"
                                   ".innerText.includes('Track #1 done')", timeout=60000)
            status = page.locator("#seres-track-status").inner_text()
            assert "lock: locked since reading" in status and "velocity (" in status, status
            assert re.search(r"range \d+\.\d cm \(90 %: ", status), status  # a set: the range is tracked too
            time.sleep(1.0)
            page.screenshot(path=str(ARTIFACTS / "ui-track.png"))
            green1, gold1 = _colour_pixels(page, "green"), _colour_pixels(page, "gold")
            assert green0[0] == 0 and green1[0] > 300 and green1[1] > 100, (green0, green1)  # the estimated track
            assert gold0[1] < 50 and gold1[1] > 80, (gold0, gold1)  # the truth marker alone; then its true path
            page.get_by_role("tab", name="Mock").click()
            page.get_by_text("true path of the last Track run", exact=False).wait_for(timeout=10000)
            assert "(simulation only)" in page.get_by_text("true path of the last Track run", exact=False).inner_text()
            # -- Locate with the set: the range readout and the posterior plot
            page.get_by_role("tab", name="Locate").click()
            readout = page.locator("#seres-locate-range")
            readout.wait_for(timeout=10000)
            assert readout.inner_text() == "range: no Locate run yet"
            assert not page.get_by_text("range posterior", exact=True).is_visible()
            page.get_by_role("button", name="Locate", exact=True).click()
            page.wait_for_function("(document.querySelector('#seres-locate-result') || {innerText: ''})"
                                   ".innerText.includes('Verdict')", timeout=60000)
            text = readout.inner_text()
            m = READOUT.match(text)
            assert m and 24.0 <= float(m.group(1)) <= 36.0, text
            page.get_by_text("range posterior", exact=True).wait_for(timeout=10000)  # the plot, shown
            page.get_by_text("P(range)", exact=True).wait_for(timeout=10000)  # its legend
            page.get_by_text("range posterior", exact=True).scroll_into_view_if_needed()
            time.sleep(0.5)
            page.screenshot(path=str(ARTIFACTS / "ui-range.png"))
    finally:
        stop_ui(proc)
