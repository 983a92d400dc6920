"""The dashboard's Track tab: the tracker run as a session job on the connected module, its text and drawing,
and its drawing.

The session-level tests run `TrackRunner` on an in-process mock whose beacon moves (``path=circle:20,30``);
they check that the host side never reads the mock's truth. The browser test that runs Track in the page, and
checks that the estimated track and the mock's true path (labelled simulation only) appear, is
tests/test_ui_range.py's ``test_track_and_range_in_the_page``: one server and one browser for both tabs.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from seres_hil.ui.session import Session
from seres_hil.ui.track_panel import LiveTrack, TrackRunner, track_segments, track_text

PATH = "circle:20,30"


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    from seres_hil.evaluate import calibrate_on_mock

    p = tmp_path_factory.mktemp("ui-track") / "model.json"
    calibrate_on_mock("bench", None, 1001, True).save(p)
    return p


@pytest.fixture
def tracking(model_file, tmp_path):
    """A session connected to an in-process mock whose beacon moves on PATH, the model loaded; the mock's
    ``truth`` counts its callers (the host side must never be one)."""
    from calibration import load_model
    from seres_hil.ui.mockpanel import _registry, build_mock

    dev = build_mock("bench", (0.0, 0.0), seed=2, time_scale=0.0, path=PATH)
    truth_calls: list[int] = []
    real_truth = dev.truth
    dev.truth = lambda: (truth_calls.append(1), real_truth())[1]
    register, unregister, _ = _registry()
    name = f"test-ui-track-{os.getpid()}"
    url = register(name, dev)
    s = Session(auto_prompts=True, data_dir=tmp_path)
    try:
        s.run_sync(lambda: s.connect(url))
        s.model = load_model(model_file)
        yield s, dev, truth_calls, real_truth, tmp_path
    finally:
        s.close()
        unregister(name)
        dev.stop()


def test_track_job_streams_records_through_the_session_and_never_reads_the_truth(tracking):
    from seres_hil.datafile import read_file

    s, dev, truth_calls, real_truth, data = tracking
    seen: list[dict] = []
    events: list[dict] = []
    s.on(lambda ev, d: events.append(d) if ev == "track" else None)
    runner = TrackRunner(s, on_record=lambda live, rec: seen.append(rec))
    status = s.run_sync(lambda: runner.start("info", 6.0, 8, 10.0), timeout=120)
    live = runner.live
    assert live is not None and live.done and not live.stopped
    assert seen == live.records and len(seen) >= 20
    assert all(r["record"] == "reading" for r in seen)
    t = [r["t_s"] for r in seen]
    assert t == sorted(t) and t[-1] >= 6.0  # module time: the run stops at its duration
    sm = live.summary
    assert sm["readings"] == len(seen) and sm["rms_deg"] is None and sm["truth"] is None  # no truth on the host
    assert sm["lock_reading"] is not None, sm
    assert status == f"track: track done: {len(seen)} readings, lock at reading {sm['lock_reading']}"
    assert truth_calls == []  # the tracker, the session and the runner never asked the mock where it is
    # the estimate follows the moving beacon (the test may read the truth; the host code did not)
    tr = real_truth()
    e = seen[-1]["estimate_deg"]
    assert math.hypot(e[0] - tr["source_yaw_deg"], e[1] - tr["source_pitch_deg"]) < 6.0
    v = seen[-1]["velocity_deg_s"]  # circle:20,30 moves at 2 pi 20 / 30 = 4.2 deg/s
    assert v is not None and 2.0 < math.hypot(*v) < 7.0
    phases = [d["phase"] for d in events]
    assert phases[0] == "start" and phases[-1] == "done" and phases.count("reading") == len(seen)
    logs = sorted(data.glob("track-*.jsonl"))
    assert len(logs) == 1
    recs = [json.loads(x) for x in logs[0].read_text().splitlines()]
    assert [r["record"] for r in recs] == ["start"] + ["reading"] * len(seen) + ["summary"]
    assert read_file(logs[0], kind="track") is not None
    assert s.pose == tuple(seen[-1]["pose"])  # the dashboard's pose marker followed the readings


def test_stop_ends_the_run_with_its_summary_and_abort_keeps_the_readings(tracking):
    s = tracking[0]

    def stop_at(n: int, act):
        return lambda live, rec: act() if rec["reading"] == n else None

    runner = TrackRunner(s)
    runner.on_record = stop_at(5, runner.stop)
    status = s.run_sync(lambda: runner.start("random", 600.0, 4, 10.0))
    assert runner.live.stopped and runner.live.summary["readings"] == 5
    assert runner.live.summary["interrupted"] is True and status.startswith("track: track stopped: 5 readings")
    runner.on_record = stop_at(3, s.abort)
    assert s.run_sync(lambda: runner.start("info", 600.0, 4, 10.0)) == "track: aborted"
    assert runner.live.summary["readings"] == 3 and runner.live.summary["interrupted"] is True
    assert "Track #2 stopped" in track_text(runner.live)


def test_cancel_at_the_operator_prompt_reads_nothing(tracking):
    s = tracking[0]
    s.auto_prompts = False  # a bench: the operator is asked to set the beacon moving
    runner = TrackRunner(s)
    assert runner.start("info", 5.0) is None
    for _ in range(200):
        if s.prompt_text:
            break
        time.sleep(0.01)
    assert "Set the beacon moving" in s.prompt_text
    s.answer_prompt(False)
    assert s.wait(10) and s.last_status == "track: aborted"
    assert runner.live is None and not list(tracking[4].glob("track-*.jsonl"))  # nothing read, nothing logged


def test_track_refusals_name_the_problem():
    s = Session()
    r = TrackRunner(s)
    assert r.start().startswith("Not connected")
    s.module = object()
    assert r.start().startswith("No sensor model")
    s.model = object()
    assert "Policy 'greedy' refused" in r.start(policy="greedy")
    assert "Duration 0.0 s refused" in r.start(duration_s=0.0)
    assert "Duration nan s refused" in r.start(duration_s=float("nan"))
    assert "Samples per reading 40 refused" in r.start(samples=40)
    assert "Speed -1.0 °/s refused" in r.start(speed_deg_s=-1.0)
    assert not s.busy and r.live is None


def _rec(n, est, lost=False, within=True, v=None, status="localized"):
    poly = [] if est is None else [[est[0] - 2, est[1] - 2], [est[0] + 2, est[1] - 2], [est[0] + 2, est[1] + 2]]
    return {"reading": n, "t_s": 0.1 * n, "estimate_deg": est, "status": status, "p_none": 0.01,
            "credible90": {"area_deg2": 16.0, "parts": 1, "polygon": poly}, "velocity_deg_s": v,
            "lost": lost, "within_2_cells": within}


def test_track_text_says_velocity_lock_and_lost():
    assert "No Track run yet." in track_text(None)
    live = LiveTrack(1, "info", 30.0, 8, 10.0)
    live.records = [_rec(1, [1.0, 2.0], within=False), _rec(2, [2.0, 2.5]), _rec(3, [3.0, 3.0], v=[3.0, 4.0])]
    t = track_text(live)
    assert "Track #1 running</b> (info policy) — reading 3, 0.3 s of 30 s module time" in t
    assert "estimate (+3.0°, +3.0°) (localized), 90 % region 16 deg² in 1 part(s)" in t
    assert "velocity (+3.0, +4.0) °/s, speed 5.0 °/s" in t
    assert "lock: <b>locked</b> since reading 2" in t
    live.records.append(_rec(4, None, lost=True, within=False, status="ambiguous"))
    t = track_text(live)
    assert "lock: <b>not locked</b>" in t and "velocity: not estimated yet" in t
    assert "<b>LOST</b> at this reading" in t and "track lost 1 time(s)" in t and "estimate: none" in t


def test_track_segments_break_at_gaps_and_lost_readings():
    recs = [_rec(1, [0.0, 0.0]), _rec(2, [1.0, 0.0]), _rec(3, None), _rec(4, [2.0, 0.0]), _rec(5, [3.0, 0.0]),
            _rec(6, [-20.0, 5.0], lost=True), _rec(7, [-19.0, 5.0])]
    segs = track_segments(recs, "flat")
    assert segs.shape == (3, 2, 3)  # 1-2, 4-5, 6-7; none across the gap or into the lost reading
    from seres_hil.ui import geometry as geo

    assert np.allclose(segs[0], geo.project(np.array([0.0, 1.0]), np.array([0.0, 0.0]), "flat", 0.04))
    assert track_segments(recs[:1], "sphere").shape == (0, 2, 3)


# The page: tests/test_ui_range.py's test_track_and_range_in_the_page (one server and browser for both tabs).
