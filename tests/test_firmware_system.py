"""The reference firmware on simavr as a whole system: the host client (seres_hil.link) against it end to
end, the test hook 0x1F STALL (only in the test image) and the watchdog reset, and the EEPROM file kept across
runs. Skipped only when the AVR toolchain or simavr is not installed; the fixtures are in avr_fixtures.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from avr_fixtures import (  # noqa: F401  (fixtures: found by name)
    SOURCE,
    built_fixture,
    client_fixture,
    frames_until,
    set_config,
    sim_fixture,
    status,
)

from protocol import messages as m
from seres_hil import sim as S
from seres_hil.link import Module

pytestmark = pytest.mark.avr


# --- through the host client, when it is there -------------------------------------------------------------------
def test_host_link_module_against_the_firmware(sim):
    link = pytest.importorskip("seres_hil.link")
    with link.Module(sim.port) as mod:
        ident = mod.hello()
        assert ident is not None
        mod.config_set(m.ConfigKey.SERVO_SPEED, 60000)
        pose = mod.move(SOURCE[0], SOURCE[1])
        assert abs(pose.yaw - SOURCE[0]) <= 0.1 and abs(pose.pitch - SOURCE[1]) <= 0.1
        r = mod.read(4, face=0)
        assert r.mean == pytest.approx(123, abs=0.5)
        pts = list(mod.sweep("yaw", -10.0, 30.0, 5.0, other=SOURCE[1], samples=2, settle_ms=5))
        assert len(pts) == 9
        st = mod.status()
        assert st is not None
        mod.abort()
        assert mod.ping() < 1.0


def test_calibration_sweep_and_paper_bayes_trial_on_the_bench_preset(built):
    """Processor in the loop end to end: calibrate from on-board sweeps, then localize from 4 readings."""
    link = pytest.importorskip("seres_hil.link")
    fit = pytest.importorskip("calibration.fit")
    points = pytest.importorskip("calibration.points")
    trials = pytest.importorskip("seres_hil.trials")
    grid_mod = pytest.importorskip("seres_hil.grid")
    # calibration: the beacon on the axis, 100° sweeps in yaw and pitch (offset = source - pose = -pose)
    with S.Simulator(preset="bench", source=(0.0, 0.0), seed=21, speed=1.0, do_build=False) as s0:
        with link.Module(s0.port) as mod:
            mod.config_set(m.ConfigKey.SERVO_SPEED, 60000)
            sets = {}
            for axis in ("yaw", "pitch"):
                pts = list(mod.sweep(axis, -50.0, 50.0, 2.5, samples=4, settle_ms=5))
                assert len(pts) == 41
                pose = np.array([(p.yaw, p.pitch) for p in pts])
                sets[axis] = points.PointSet.from_samples(-pose[:, 0], -pose[:, 1], [list(p.samples) for p in pts])
    model = fit.calibrate(sets["yaw"], sets["pitch"]).model
    assert 100 < float(model.brightness(0.0, 0.0)) < 150  # 12 % of full scale on axis
    # the paper's trial B-a: beacon at cell (16, 16), samples at (12,12), (5,12), (14,6), (14,14)
    grid = grid_mod.Grid()
    truth = tuple(float(v) for v in grid.cell_to_deg(16, 16))
    with S.Simulator(preset="bench", source=truth, seed=22, speed=1.0, do_build=False) as s1:
        with link.Module(s1.port) as mod:
            mod.config_set(m.ConfigKey.SERVO_SPEED, 60000)
            readings = trials.measure(mod, trials.paper_plan(grid), samples=4)
    res = trials.apply_methods(readings, model, ["bayes-forward"], grid)["bayes-forward"]
    summary = trials.summarize("bayes-forward", res, grid, truth)
    assert summary["error_cells"] is not None and summary["error_cells"] <= 3, summary


# --- the test hook 0x1F STALL: only in the test image ------------------------------------------------------------
def test_release_image_has_no_stall_hook_and_lists_its_capabilities(client):
    e = client.request(S.Stall()).msg
    assert isinstance(e, m.Error) and (e.code, e.ref_type) == (m.ErrorCode.NOT_SUPPORTED, 0x1F)
    caps = client.request(m.CapabilitiesRequest()).msg
    assert caps == m.Capabilities(0x03FF07FE, 0)
    assert 0x1F not in caps.types() and set(caps.types()) == {*range(1, 11), *range(0x10, 0x1A)}
    assert status(client).busy == 0  # still running: no reset


def test_watchdog_resets_a_stalled_main_loop_in_the_test_image(built):
    with S.Simulator(preset="ideal", seed=3, do_build=False, image="test") as tsim:
        with S.RawClient(tsim.port, timeout=3.0) as client:
            assert client.receive(3.0).msg.boot_count >= 1  # the boot HELLO
            assert client.request(m.CapabilitiesRequest()).msg == m.Capabilities(0x83FF07FE, 0)
            set_config(client, m.ConfigKey.SETTLE_MS, 12)
            boots = status(client)
            h0 = client.request(m.HelloRequest(1)).msg
            assert client.request(S.Stall()).msg == m.Ack(0x1F)
            hello = frames_until(client, m.Hello, 3.0)[-1]
            assert hello.seq == 0 and hello.msg.boot_count == h0.boot_count + 1
            st = status(client)
            assert st.uptime_ms < boots.uptime_ms and st.frames_rx == 1  # RAM state is gone
            assert client.request(m.ConfigGet(m.ConfigKey.SETTLE_MS)).msg == m.Config(2, 30)
        assert tsim.resets, "the harness saw no restart"


def test_eeprom_file_keeps_the_boot_count_across_runs(built, tmp_path):
    ee = tmp_path / "module.eeprom"
    counts = []
    for _ in range(2):
        s = S.Simulator(preset="ideal", seed=1, eeprom=ee, do_build=False)
        s.start()
        with Module(s.port, timeout=2.0) as mod:
            counts.append(mod.identity.boot_count)
        assert s.stop() == 0, s.stderr_tail
        assert ee.stat().st_size == 4096  # the ATmega128's whole EEPROM, saved on exit
    assert counts[1] == counts[0] + 1
