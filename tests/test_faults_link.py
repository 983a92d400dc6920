"""The host survives a flaky link: drops, bit flips, duplicates, garbage, a module reset and a disconnect.

Every test checks the guarantee the runner gives: each plan point recorded exactly once, in order, at the
pose the plan gave it (the mock's reported pose is within servo slop of the commanded one).
"""

from __future__ import annotations

import json

import pytest

from seres_hil.datafile import read_records
from seres_hil.link import Module
from seres_hil.plans import SweepPlan
from seres_hil.session import run_sweep
from seres_hil.runner import RunSetup


def check_complete(path, plan):
    recs = read_records(path, kind="sweep")
    pts = [r for r in recs if r["record"] == "point"]
    assert recs[-1]["record"] == "stop" and recs[-1]["status"] == "complete"
    assert [p["index"] for p in pts] == list(range(plan.n_points))  # 0 lost, 0 duplicated
    for p, planned in zip(pts, plan.points()):
        assert (p["cmd_yaw"], p["cmd_pitch"]) == (planned.cmd_yaw, planned.cmd_pitch)
        assert abs(p["yaw"] - planned.cmd_yaw) < 1.5 and abs(p["pitch"] - planned.cmd_pitch) < 1.5
        assert len(p["samples"]) == plan.samples
    return recs[-1]["link"]


@pytest.mark.slow
def test_full_raster_with_drop_flip_dup(tmp_path):
    plan = SweepPlan(axis="raster", samples=4, settle_ms=0)
    url = "mock://?preset=bench&seed=11&time_scale=0&drop=0.01&flip=0.01&dup=0.01"
    with Module(url, timeout=0.05, retries=6) as mod:
        status = run_sweep(mod, plan, tmp_path / "raster.jsonl", RunSetup())
    assert status == "complete"
    link = check_complete(tmp_path / "raster.jsonl", plan)
    # the faults really happened and were recovered
    assert link["retries"] > 0 and link["crc_errors"] + link["timeouts"] > 0
    (tmp_path / "figures.json").write_text(json.dumps(link))


@pytest.mark.parametrize("faults", ["drop=0.02,flip=0.02,dup=0.02", "garbage=0.05"])
def test_streamed_sweeps_with_faults(tmp_path, faults):
    plan = SweepPlan(axis="yaw", samples=6, settle_ms=0, repeats=2, both_directions=True)
    url = f"mock://?preset=bench&seed=12&time_scale=0&{faults.replace(',', '&')}"
    with Module(url, timeout=0.05, retries=6) as mod:
        assert run_sweep(mod, plan, tmp_path / "yaw.jsonl", RunSetup()) == "complete"
    link = check_complete(tmp_path / "yaw.jsonl", plan)
    assert link["sweep_restarts"] + link["duplicate_samples"] + link["framing_errors"] + link["crc_errors"] > 0


def test_module_reset_mid_raster(tmp_path):
    plan = SweepPlan(axis="raster", n_cells=8, cell_deg=12.0, samples=4, settle_ms=0)
    url = "mock://?preset=bench&seed=13&time_scale=0&reset_after=40"
    with Module(url, timeout=0.1) as mod:
        assert run_sweep(mod, plan, tmp_path / "p.jsonl", RunSetup()) == "complete"
        assert mod.counters.resets_seen >= 1
    check_complete(tmp_path / "p.jsonl", plan)


def test_disconnect_mid_raster_reconnects_on_same_path(tmp_path, mock_factory):
    link_path = tmp_path / "seres0"
    mock = mock_factory("--preset", "bench", "--seed", "14", "--time-scale", "0", "--link", str(link_path),
                        "--faults", "disconnect_after=30")
    plan = SweepPlan(axis="raster", n_cells=8, cell_deg=12.0, samples=4, settle_ms=0)
    notices: list[str] = []
    with Module(str(link_path), timeout=0.1, reconnect_s=10) as mod:
        mod.on_notice = notices.append
        assert run_sweep(mod, plan, tmp_path / "r.jsonl", RunSetup()) == "complete"
        assert mod.counters.reconnects >= 1
    assert "connection lost; waiting up to 10 s" in notices[0] and notices[1].endswith("back, continuing")
    check_complete(tmp_path / "r.jsonl", plan)
    assert mock.readline().startswith("/dev/pts/")  # the mock announced its new pty


def test_module_reset_mid_stream(tmp_path):
    # the module resets as it sends its 40th frame: in the middle of the yaw sweep's SAMPLE stream
    plan = SweepPlan(axis="yaw", samples=4, settle_ms=0)
    with Module("mock://?preset=bench&seed=15&time_scale=0&reset_after_tx=40", timeout=0.1) as mod:
        assert run_sweep(mod, plan, tmp_path / "y.jsonl", RunSetup()) == "complete"
        assert mod.counters.resets_seen + mod.counters.sweep_restarts >= 1
    check_complete(tmp_path / "y.jsonl", plan)


def test_disconnect_mid_stream_reconnects(tmp_path, mock_factory):
    link_path = tmp_path / "seres1"
    mock_factory("--preset", "bench", "--seed", "16", "--time-scale", "0", "--link", str(link_path),
                 "--faults", "disconnect_after_tx=40")
    plan = SweepPlan(axis="pitch", samples=4, settle_ms=0)
    with Module(str(link_path), timeout=0.1, reconnect_s=10) as mod:
        assert run_sweep(mod, plan, tmp_path / "p.jsonl", RunSetup()) == "complete"
        assert mod.counters.reconnects >= 1
    check_complete(tmp_path / "p.jsonl", plan)
