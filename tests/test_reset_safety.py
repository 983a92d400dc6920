"""Every stored sample comes from the pose it is stored under, whatever the link and the module do.

Under drop, flip and dup a MOVE + READ run equals the fault-free run of the same seed bit for bit (the
mock's ADC stream allows that). After a module reset the servos come back from another side, so bit
identity cannot hold: there every sample is checked against the mock's physics at its reported pose
(|z| <= 6 with the mock's noise σ). The physics is the mock's own (test code, not the host), built from
the same preset, beacon and distance as the URL (``pose_check``). All at the library's default timeout and
retries.
"""

from __future__ import annotations

import random

import numpy as np
import pytest

from protocol.messages import ConfigKey
from seres_hil.link import Module
from seres_hil.plans import SweepPlan
from seres_hil.runner import RunSetup, SweepRunner

from pose_check import worst_z, z_scores


def run_raster(url: str, plan: SweepPlan) -> tuple[list[dict], dict]:
    """Run ``plan`` on ``url`` in process; returns the point records and the link counters."""
    recs: list[dict] = []
    with Module(url) as mod:
        status = SweepRunner(mod, plan, RunSetup(), [recs.append]).run()
        counters = mod.counters.to_dict()
    assert status == "complete", recs[-1]
    pts = [r for r in recs if r["record"] == "point"]
    assert [p["index"] for p in pts] == list(range(plan.n_points))
    return pts, counters


def test_issue_repro_reset_on_a_read_keeps_every_sample_at_its_pose():
    # issue 17: point 146 at (-42.2, -25.3) read [126, 121, 124, 124], the on-axis value, where 2-7 are due
    plan = SweepPlan(axis="raster", samples=4, settle_ms=20)
    pts, link = run_raster("mock://?preset=bench&seed=31&time_scale=0&reset_after=300", plan)
    z, p = worst_z(pts)
    assert z <= 6, p
    assert max(pts[146]["samples"]) < 20
    assert link["resets_seen"] == 1 and link["reposes"] >= 1


def test_resets_at_random_request_positions_never_store_a_wrong_sample():
    plan = SweepPlan(axis="raster", n_cells=8, cell_deg=12.0, samples=4, settle_ms=0)
    rng = random.Random(7)
    for n in rng.sample(range(8, 2 * plan.n_points + 6), 6):
        for fault in ("reset_after", "reset_after_tx"):
            pts, link = run_raster(f"mock://?preset=bench&seed={n}&time_scale=0&{fault}={n}", plan)
            assert link["resets_seen"] == 1, (fault, n, link)
            z, p = worst_z(pts)
            assert z <= 6, (fault, n, p)


def test_drop_flip_dup_move_read_run_is_bit_identical_to_the_fault_free_run():
    plan = SweepPlan(axis="raster", n_cells=8, cell_deg=12.0, samples=6, settle_ms=0)
    clean, _ = run_raster("mock://?preset=bench&seed=21&time_scale=0", plan)
    faulty, link = run_raster("mock://?preset=bench&seed=21&time_scale=0&drop=0.05&flip=0.05&dup=0.05", plan)
    assert link["retries"] > 0 and link["crc_errors"] > 0 and link["stale_frames"] > 0  # the faults happened
    keys = ("index", "cmd_yaw", "cmd_pitch", "yaw", "pitch", "face", "samples", "device_time_ms")
    assert [[p[k] for k in keys] for p in faulty] == [[p[k] for k in keys] for p in clean]


# --- a reset at every request kind ------------------------------------------------------------------------
class LoggingModule(Module):
    """A Module that logs the type of every frame it sends and receives (to place a reset on a kind)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.sent: list[str] = []
        self.received: list[str] = []

    def _send(self, msg, seq):
        super()._send(msg, seq)
        self.sent.append(type(msg).__name__)

    def _poll(self, until):
        frame = super()._poll(until)
        if frame is not None:
            self.received.append(type(frame.msg).__name__)
        return frame


def script(mod: Module) -> list[tuple[float, float, tuple[int, ...]]]:
    """Every request kind once or more; returns (reported yaw, pitch, samples) of every reading taken."""
    got = []
    mod.config_set(ConfigKey.SETTLE_MS, 5)
    mod.ping()
    mod.hello()  # a handshake once the boot is known
    mod.status()
    for y, p in ((-30.0, 20.0), (25.0, -15.0)):
        got.append(_move_read(mod, y, p))
    for sp in mod.sweep("yaw", -10.0, 10.0, 5.0, other=8.0, samples=4):
        got.append((sp.yaw, sp.pitch, sp.samples))
    mod.abort()
    assert mod.config_get(ConfigKey.SETTLE_MS) == 5  # a reset's lost settings were restored
    got.append(_move_read(mod, 40.0, 40.0))
    return got


def _move_read(mod: Module, yaw: float, pitch: float) -> tuple[float, float, tuple[int, ...]]:
    """MOVE then READ as a caller does; the pose stored is the one the reading carries (else the MOVE's)."""
    pose = mod.move(yaw, pitch)
    r = mod.read(6)
    got_yaw, got_pitch = getattr(r, "yaw", None), getattr(r, "pitch", None)
    return (pose.yaw if got_yaw is None else got_yaw, pose.pitch if got_pitch is None else got_pitch, r.samples)


URL = "mock://?preset=bench&seed=5&time_scale=0"


def _logs() -> tuple[list[str], list[str]]:
    with LoggingModule(URL) as mod:
        script(mod)
        return mod.sent, mod.received


REQUESTS = ["HelloRequest", "StatusRequest", "ConfigGet", "ConfigSet", "Ping", "Move", "Read", "Sweep", "Abort"]
REPLIES = ["Hello", "Status", "Config", "Pong", "Moved", "ReadingRaw", "Sample", "Done", "Ack"]


@pytest.mark.parametrize("kind", REQUESTS + [f"tx:{r}" for r in REPLIES])
def test_a_reset_at_every_request_kind_keeps_every_reading_at_its_pose(kind):
    sent, received = _logs()
    if kind.startswith("tx:"):  # the module resets as it sends this reply (the boot HELLO was its frame 1)
        fault, log, name = "reset_after_tx", received, kind[3:]
        n = 2 + log.index(name, 5)  # past the handshake (HELLO, STATUS, 3 CONFIG)
    else:  # the module resets as this request arrives (and loses it)
        fault, log, name = "reset_after", sent, kind
        n = 1 + log.index(name, 5)
    with Module(f"{URL}&{fault}={n}") as mod:
        readings = script(mod)
        assert mod.counters.resets_seen == 1, mod.counters
    assert len(readings) == 2 + 5 + 1
    for yaw, pitch, samples in readings:
        assert np.max(np.abs(z_scores(yaw, pitch, samples))) <= 6, (kind, yaw, pitch, samples)
