"""The mock SeReS module over real transports: pty (pyserial), TCP, mock:// and its command line.

Raw frames are written with ``protocol.encode`` and read with ``protocol.Decoder`` (the host client is
tested elsewhere). Almost everything runs at ``time_scale=0``, where replies are deterministic.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from mock_device import MockModule, register_instance, unregister_instance
from mock_device.cli import main as cli_main
from mock_device.pty_server import PtyServer
from mock_device.tcp_server import TcpServer
from mock_device.testing import FrameClient, raw_frame
from protocol import SCHEMA_HASH, encode
from protocol.messages import (
    Abort, Ack, Capabilities, CapabilitiesRequest, Config, ConfigGet, ConfigKey, ConfigSet, Done, Error, ErrorCode, Hello, HelloRequest, Move,
    Moved, Ping, Pong, Read, ReadingRaw, ReadingStats, Sample, Status, StatusRequest, Sweep,
)  # fmt: skip

ROOT = Path(__file__).resolve().parents[1]
IDEAL_PEAK = round(1023 * 0.12)  # on-axis counts of the ideal preset at 30 cm, no noise

if "mock_device" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("mock_device")


@pytest.fixture
def serve():
    """serve(**MockModule kwargs) -> (module, pty path); defaults: ideal, seed 1, time_scale 0."""
    started: list[tuple[PtyServer, MockModule]] = []

    def _serve(**kw) -> tuple[MockModule, str]:
        kw.setdefault("preset", "ideal")
        kw.setdefault("seed", 1)
        kw.setdefault("time_scale", 0)
        dev = MockModule(**kw)
        srv = PtyServer(dev)
        path = srv.start()
        started.append((srv, dev))
        return dev, path

    yield _serve
    for srv, dev in started:
        srv.stop()
        dev.stop()


@pytest.fixture
def connect():
    """connect(path_or_url) -> FrameClient on a real pyserial port; closed afterwards."""
    ports: list[serial.SerialBase] = []

    def _connect(where: str) -> FrameClient:
        port = serial.serial_for_url(where, timeout=0.01) if "://" in where else serial.Serial(where, timeout=0.01)
        ports.append(port)
        return FrameClient(port)

    yield _connect
    for p in ports:
        p.close()


@pytest.fixture
def ideal(serve, connect):
    """(client, module) for the ideal preset, beacon at (0, 0)."""
    dev, path = serve()
    return connect(path), dev


def status(c: FrameClient, seq: int) -> Status:
    msg = c.request(StatusRequest(), seq)
    assert isinstance(msg, Status)
    return msg


def sweep_frames(c: FrameClient, seq: int, timeout: float = 5.0) -> list:
    return c.frames(timeout=timeout, until=lambda f: f.seq == seq and isinstance(f.msg, (Done, Error)))


# ---- requests -------------------------------------------------------------------------------------------
def test_handshake_reports_identity_and_limits(serve, connect):
    dev, path = serve(module_id=42)
    c = connect(path)
    hello = c.request(HelloRequest(), 1)
    assert hello == Hello(protocol_version=1, schema_hash=SCHEMA_HASH, fw_major=0, fw_minor=1, fw_patch=0,
                          module_id=42, adc_bits=10, yaw_min_cdeg=-5000, yaw_max_cdeg=5000,
                          pitch_min_cdeg=-5000, pitch_max_cdeg=5000, dock_faces=4, boot_count=1)  # fmt: skip
    assert c.errors == []


def test_hello_with_other_host_version_is_bad_version(ideal):
    c, _ = ideal
    assert c.request(HelloRequest(host_version=2), 1) == Error(ErrorCode.BAD_VERSION, 0x01, 1, 1)


def test_ping_echoes_token(ideal):
    c, _ = ideal
    assert c.request(Ping(token=0xDEADBEEF), 7) == Pong(token=0xDEADBEEF, uptime_ms=0)


def test_move_slews_then_settles_and_reports_pose(ideal):
    c, _ = ideal
    # 10° at 200°/s = 50 ms, plus 30 ms settle
    assert c.request(Move(1000, -500), 1) == Moved(1000, -500, 80)
    st = status(c, 2)
    assert (st.yaw_cdeg, st.pitch_cdeg, st.uptime_ms, st.busy) == (1000, -500, 80, 0)


def test_move_beyond_limits_is_refused_and_nothing_moves(ideal):
    c, _ = ideal
    assert c.request(Move(5001, 0), 1) == Error(ErrorCode.OUT_OF_RANGE, 0x03, 1, 0)
    assert c.request(Move(0, -5001), 2) == Error(ErrorCode.OUT_OF_RANGE, 0x03, 2, 1)
    assert c.request(Move(5000, -5000), 3) == Moved(5000, -5000, 280)  # the limits themselves are fine
    assert c.request(Move(-5001, 0), 4) == Error(ErrorCode.OUT_OF_RANGE, 0x03, 4, 0)
    st = status(c, 5)
    assert (st.yaw_cdeg, st.pitch_cdeg, st.uptime_ms) == (5000, -5000, 280)


def test_read_raw_stats_and_faces(ideal):
    c, _ = ideal
    raw = c.request(Read(face=0, n=28), 1)
    assert raw == ReadingRaw(face=0, uptime_ms=0, samples=(IDEAL_PEAK,) * 28)
    stats = c.request(Read(face=0, n=1000), 2)
    assert isinstance(stats, ReadingStats)
    assert (stats.count, stats.sum, stats.sum_sq, stats.min, stats.max) == (
        1000, 1000 * IDEAL_PEAK, 1000 * IDEAL_PEAK**2, IDEAL_PEAK, IDEAL_PEAK)  # fmt: skip
    assert stats.uptime_ms == 5  # 28 conversions of 0.2 ms before it
    assert c.request(Read(face=2, n=4), 3).samples == (0, 0, 0, 0)  # face 2 looks the other way
    assert status(c, 4).uptime_ms == 206  # (28 + 1000 + 4) × 0.2 ms


def test_read_bad_arguments(ideal):
    c, _ = ideal
    assert c.request(Read(face=0, n=0), 1) == Error(ErrorCode.BAD_ARGUMENT, 0x04, 1, 1)
    assert c.request(Read(face=0, n=4097), 2) == Error(ErrorCode.BAD_ARGUMENT, 0x04, 2, 1)
    assert c.request(Read(face=4, n=1), 3) == Error(ErrorCode.BAD_ARGUMENT, 0x04, 3, 0)
    assert isinstance(c.request(Read(face=3, n=4096), 4), ReadingStats)


def test_config_get_set_and_ranges(ideal):
    c, _ = ideal
    assert c.request(ConfigGet(ConfigKey.SERVO_SPEED), 1) == Config(ConfigKey.SERVO_SPEED, 20000)
    assert c.request(ConfigGet(ConfigKey.SETTLE_MS), 2) == Config(ConfigKey.SETTLE_MS, 30)
    assert c.request(ConfigGet(ConfigKey.ADC_AVERAGING), 3) == Config(ConfigKey.ADC_AVERAGING, 1)
    assert c.request(ConfigSet(ConfigKey.SERVO_SPEED, 10000), 4) == Config(ConfigKey.SERVO_SPEED, 10000)
    assert c.request(ConfigSet(ConfigKey.SETTLE_MS, 0), 5) == Config(ConfigKey.SETTLE_MS, 0)
    assert c.request(Move(1000, 0), 6) == Moved(1000, 0, 100)  # 10° at 100°/s, no settle
    assert c.request(ConfigSet(ConfigKey.SERVO_SPEED, 99), 7) == Error(ErrorCode.OUT_OF_RANGE, 0x09, 7, 1)
    assert c.request(ConfigSet(ConfigKey.SERVO_SPEED, 60001), 8) == Error(ErrorCode.OUT_OF_RANGE, 0x09, 8, 1)
    assert c.request(ConfigSet(ConfigKey.SETTLE_MS, 5001), 9) == Error(ErrorCode.OUT_OF_RANGE, 0x09, 9, 2)
    assert c.request(ConfigSet(ConfigKey.ADC_AVERAGING, 0), 10) == Error(ErrorCode.OUT_OF_RANGE, 0x09, 10, 3)
    assert c.request(ConfigSet(ConfigKey.ADC_AVERAGING, 64), 11) == Config(ConfigKey.ADC_AVERAGING, 64)
    assert c.request(ConfigSet(9, 1), 12) == Error(ErrorCode.BAD_ARGUMENT, 0x09, 12, 9)
    assert c.request(ConfigGet(0), 13) == Error(ErrorCode.BAD_ARGUMENT, 0x08, 13, 0)
    assert c.request(ConfigGet(ConfigKey.SERVO_SPEED), 14) == Config(ConfigKey.SERVO_SPEED, 10000)


def test_adc_averaging_reduces_noise(serve, connect):
    dev, path = serve(preset="bench", seed=3)
    c = connect(path)

    def std(seq: int) -> float:
        s = c.request(Read(face=0, n=2000), seq)
        return float(np.sqrt(s.sum_sq / s.count - (s.sum / s.count) ** 2))

    single = std(1)
    assert c.request(ConfigSet(ConfigKey.ADC_AVERAGING, 16), 2) == Config(ConfigKey.ADC_AVERAGING, 16)
    averaged = std(3)
    assert single > 1.0 and averaged < single / 2


def test_bad_frames_are_counted_and_answered_as_spec_says(ideal):
    c, _ = ideal
    c.send_raw(b"\x05\x01\x02\x00")  # COBS error (code byte says 4 data bytes follow, 2 do)
    c.send_raw(b"\x02\x01\x00")  # decodes to 1 byte: short
    c.send_raw(b"\x7f" * 100 + b"\x00")  # oversize run
    c.send_raw(raw_frame(1, 0x02, 1, b"\x00\x00\x00\x00", crc=0x1234))  # CRC mismatch: dropped silently
    c.send_raw(raw_frame(2, 0x02, 2, b"\x00\x00\x00\x00"))
    c.send_raw(raw_frame(1, 0x30, 3))
    c.send_raw(encode(Pong(1, 2), 4))  # a reply type sent to the module
    c.send_raw(raw_frame(1, 0x02, 5, b"\x00\x00\x00"))  # PING with 3 bytes
    c.send_raw(raw_frame(1, 0x10, 6))  # optional on-board computation
    got = [f.msg for f in c.frames(n=5)]
    assert got == [
        Error(ErrorCode.BAD_VERSION, 0x02, 2, 1),
        Error(ErrorCode.UNKNOWN_TYPE, 0x30, 3, 0),
        Error(ErrorCode.UNKNOWN_TYPE, 0x82, 4, 0),
        Error(ErrorCode.BAD_LENGTH, 0x02, 5, 4),
        Error(ErrorCode.NOT_SUPPORTED, 0x10, 6, 0),
    ]
    st = status(c, 7)
    assert (st.framing_errors, st.crc_errors, st.unknown_types, st.overruns) == (3, 1, 2, 0)
    assert st.frames_rx == 6  # 5 with a good CRC, and the STATUS_REQ
    assert st.frames_tx == 6  # the boot HELLO and the 5 errors


def test_garbage_then_a_good_frame_is_answered(ideal):
    c, _ = ideal
    rng = np.random.default_rng(0)
    junk = rng.integers(0, 256, 200, dtype=np.uint8).tobytes()  # contains 0x00 bytes
    c.send_raw(junk + b"\x00" + encode(Ping(token=5), 9))
    assert [f.msg for f in c.frames(n=1)] == [Pong(5, 0)]
    c.send_raw(b"\x13\x37\xff" * 5 + b"\x00" + encode(Ping(token=6), 10))  # junk run, delimiter, frame
    assert [f.msg for f in c.frames(n=1)] == [Pong(6, 0)]
    st = status(c, 11)
    assert st.framing_errors + st.crc_errors >= 2


# ---- sweeps ---------------------------------------------------------------------------------------------
def test_sweep_streams_indexed_samples_then_done(serve, connect):
    dev, path = serve(source=(20.0, 0.0))
    c = connect(path)
    c.send(Sweep(axis=0, face=0, start_cdeg=-5000, stop_cdeg=5000, step_cdeg=500, other_cdeg=0, samples=4,
                 settle_ms=10, first_index=100), 3)  # fmt: skip
    frames = sweep_frames(c, 3)
    samples, done = [f.msg for f in frames[:-1]], frames[-1].msg
    assert all(f.seq == 3 for f in frames) and all(isinstance(s, Sample) for s in samples)
    assert [s.index for s in samples] == list(range(100, 121))
    assert [s.yaw_cdeg for s in samples] == list(range(-5000, 5001, 500))
    assert {s.pitch_cdeg for s in samples} == {0} and {len(s.samples) for s in samples} == {4}
    assert done == Done(points=21, sent=21, status=0)
    peak = max(samples, key=lambda s: s.samples[0])
    assert peak.yaw_cdeg == 2000 and peak.samples == (IDEAL_PEAK,) * 4
    # first point: 50° slew (250 ms) + 10 ms settle; then 5° (25 ms) + 10 ms + 4 conversions (0.8 ms) each
    assert [s.uptime_ms for s in samples] == [int(260 + 35.8 * i + 1e-6) for i in range(21)]


def test_sweep_points_follow_the_formula_and_pitch_axis(ideal):
    c, _ = ideal
    c.send(Sweep(axis=1, start_cdeg=1000, stop_cdeg=-1000, step_cdeg=-300, other_cdeg=-700, samples=1), 4)
    frames = sweep_frames(c, 4)
    assert [(f.msg.yaw_cdeg, f.msg.pitch_cdeg) for f in frames[:-1]] == [(-700, p) for p in range(1000, -1001, -300)]
    assert frames[-1].msg == Done(points=7, sent=7, status=0)
    c.send(Sweep(axis=0, start_cdeg=100, stop_cdeg=100, step_cdeg=-5, samples=2), 5)  # one point
    assert len(sweep_frames(c, 5)) == 2


def test_sweep_bad_arguments(ideal):
    c, _ = ideal

    def err(seq: int, **kw) -> Error:
        return c.request(Sweep(**{"start_cdeg": -1000, "stop_cdeg": 1000, "step_cdeg": 100, **kw}), seq)

    assert err(1, step_cdeg=0) == Error(ErrorCode.BAD_ARGUMENT, 0x05, 1, 2)
    assert err(2, step_cdeg=-100) == Error(ErrorCode.BAD_ARGUMENT, 0x05, 2, 2)
    assert err(3, samples=0) == Error(ErrorCode.BAD_ARGUMENT, 0x05, 3, 6)
    assert err(4, samples=25) == Error(ErrorCode.BAD_ARGUMENT, 0x05, 4, 6)
    assert err(5, axis=2) == Error(ErrorCode.BAD_ARGUMENT, 0x05, 5, 0)
    assert err(6, face=4) == Error(ErrorCode.BAD_ARGUMENT, 0x05, 6, 1)
    assert err(7, stop_cdeg=5100) == Error(ErrorCode.OUT_OF_RANGE, 0x05, 7, 0)
    assert err(8, axis=1, start_cdeg=-5100) == Error(ErrorCode.OUT_OF_RANGE, 0x05, 8, 1)
    assert err(9, other_cdeg=6000) == Error(ErrorCode.OUT_OF_RANGE, 0x05, 9, 1)
    assert c.request(Ping(1), 10) == Pong(1, 0)  # nothing moved, nothing ran


def test_busy_during_sweep_serves_only_hello_ping_status_abort(serve, connect):
    dev, path = serve(time_scale=0.02)  # 100 ms settle per point -> 2 ms real
    c = connect(path)
    sweep = Sweep(start_cdeg=-5000, stop_cdeg=5000, step_cdeg=100, samples=1, settle_ms=100)
    c.send(sweep, 1)
    assert isinstance(c.frames(n=1)[0].msg, Sample)
    c.send(Move(0, 0), 2)
    c.send(ConfigGet(ConfigKey.SETTLE_MS), 3)
    c.send(sweep, 4)  # another sweep
    c.send(sweep, 1)  # a duplicate of the running one: ignored
    c.send(Ping(77), 5)
    c.send(StatusRequest(), 6)
    c.send(HelloRequest(), 7)
    frames = sweep_frames(c, 1)
    replies = {f.seq: f.msg for f in frames if f.seq != 1}
    assert replies[2] == Error(ErrorCode.BUSY, 0x03, 2, 0)
    assert replies[3] == Error(ErrorCode.BUSY, 0x08, 3, 0)
    assert replies[4] == Error(ErrorCode.BUSY, 0x05, 4, 0)
    assert isinstance(replies[5], Pong) and replies[5].token == 77
    assert replies[6].busy == 1
    assert isinstance(replies[7], Hello)
    stream = [f.msg for f in frames if f.seq == 1]
    assert [s.index for s in stream[:-1]] == list(range(1, 101))  # the first one was read above
    assert stream[-1] == Done(points=101, sent=101, status=0)
    assert status(c, 8).busy == 0
    assert c.quiet(0.1) == []  # the duplicate SWEEP started nothing


def test_abort_mid_sweep_sends_done_aborted_parks_and_acks(serve, connect):
    dev, path = serve(time_scale=0.02)
    c = connect(path)
    c.request(Move(2000, 1000), 1)
    c.send(Sweep(start_cdeg=-5000, stop_cdeg=5000, step_cdeg=100, samples=2, settle_ms=500, other_cdeg=1000), 2)
    first = c.frames(n=3)
    assert [f.msg.index for f in first] == [0, 1, 2]
    c.send(Abort(), 3)
    rest = c.frames(until=lambda f: isinstance(f.msg, Ack))
    samples = [f for f in rest if isinstance(f.msg, Sample)]
    done, ack = rest[-2], rest[-1]
    assert done.seq == 2 and done.msg == Done(points=101, sent=3 + len(samples), status=1)
    assert len(samples) <= 3  # stops after the current point (10 ms real each)
    assert ack.seq == 3 and ack.msg == Ack(acked_type=0x06)
    st = status(c, 4)
    assert (st.yaw_cdeg, st.pitch_cdeg, st.busy) == (0, 0, 0)
    assert c.request(Abort(), 5) == Ack(0x06)  # with no sweep: parks and ACKs
    assert c.request(Abort(), 5) == Ack(0x06)  # a re-sent ABORT gets the cached ACK


def test_abort_stops_the_sweep_at_once_not_after_the_settle(serve, connect):
    """SPEC §4.3: no SAMPLE after the ABORT, DONE within 10 ms (the mock finished a 1.5 s settle first)."""
    dev, path = serve(time_scale=1.0)
    c = connect(path)
    c.request(ConfigSet(ConfigKey.SERVO_SPEED, 60000), 1)
    c.send(Sweep(start_cdeg=0, stop_cdeg=2000, step_cdeg=500, samples=1, settle_ms=1500), 2)
    first = c.frames(n=1, timeout=3.0)
    assert first and isinstance(first[0].msg, Sample)  # now settling 1.5 s at the second point
    t0 = time.monotonic()
    c.send(Abort(), 3)
    got = c.frames(until=lambda f: isinstance(f.msg, Done), timeout=2.0)
    took = time.monotonic() - t0
    assert [type(f.msg) for f in got] == [Done], got  # the point being settled is dropped
    assert got[-1].msg == Done(points=5, sent=1, status=1)
    assert took < 0.5, f"DONE {took:.3f} s after the ABORT"  # was 1.5 s; generous for a loaded CI machine
    assert c.frames(until=lambda f: isinstance(f.msg, Ack), timeout=2.0)[-1] == (3, Ack(0x06))


def test_duplicate_abort_while_parking_is_ignored(serve, connect):
    """A duplicate ABORT that arrives between DONE and the ACK (the park) gets no second ACK."""
    dev, path = serve(time_scale=1.0)
    c = connect(path)
    c.send(Sweep(axis=1, start_cdeg=4000, stop_cdeg=5000, step_cdeg=500, samples=1, settle_ms=1000), 1)
    assert isinstance(c.frames(n=1, timeout=3.0)[0].msg, Sample)
    c.send(Abort(), 2)
    assert isinstance(c.frames(until=lambda f: isinstance(f.msg, Done), timeout=2.0)[-1].msg, Done)
    c.send(Abort(), 2)  # the park from 45° takes 225 ms: this arrives during it
    c.send(StatusRequest(), 3)  # still busy while parking
    got = c.frames(timeout=0.8)
    assert [(f.seq, type(f.msg)) for f in got] == [(3, Status), (2, Ack)], got
    assert got[0].msg.busy == 1
    assert c.request(Abort(), 2) == Ack(0x06)  # after the ACK, a duplicate gets the cached ACK


def test_sweep_resent_after_done_is_ignored_even_after_other_requests(ideal):
    c, _ = ideal
    frame = encode(Sweep(start_cdeg=0, stop_cdeg=300, step_cdeg=100), 9)
    c.send_raw(frame)
    c.send(Ping(5), 10)  # served during the sweep: the last executed request is now this PING
    frames = c.frames(until=lambda f: isinstance(f.msg, Done), timeout=1.0)
    assert frames[-1].msg == Done(4, 4, 0)
    assert c.request(ConfigGet(ConfigKey.SETTLE_MS), 11) == Config(ConfigKey.SETTLE_MS, 30)
    c.send_raw(frame)  # a late duplicate of the SWEEP: not run again
    assert c.quiet(0.15) == []
    assert c.request(Sweep(start_cdeg=0, stop_cdeg=100, step_cdeg=100), 9).index == 0  # another body: runs
    assert c.frames(until=lambda f: isinstance(f.msg, Done))[-1].msg == Done(2, 2, 0)


def test_a_single_write_over_256_bytes_to_an_idle_module_loses_nothing(serve, connect):
    dev, path = serve(time_scale=1.0)
    c = connect(path)
    c.send_raw(b"".join(encode(Ping(i), 100 + i) for i in range(40)))  # 480 bytes in one write
    got = c.frames(n=40, timeout=3.0)
    assert [f.seq for f in got] == list(range(100, 140))
    st = status(c, 200)
    assert (st.overruns, st.framing_errors, st.crc_errors) == (0, 0, 0)


def test_status_counts_what_came_before_it_not_what_is_behind_it(ideal):
    """SPEC §4.3: counters count what the main loop has taken in (the mock counted whole writes at once)."""
    c, _ = ideal
    c.send_raw(encode(Ping(1), 1) + encode(StatusRequest(), 2) + b"\x01" * 100 + b"\x00" + encode(Ping(3), 3))
    got = {f.seq: f.msg for f in c.frames(n=3)}
    assert (got[2].frames_rx, got[2].framing_errors, got[2].frames_tx) == (2, 0, 2)  # boot HELLO, PONG
    st = status(c, 4)
    assert (st.frames_rx, st.framing_errors) == (4, 1)


def test_capabilities_list_the_core_and_are_served_while_busy(serve, connect):
    dev, path = serve(time_scale=0.02)
    c = connect(path)
    caps = c.request(CapabilitiesRequest(), 1)
    assert caps == Capabilities(0x03E007FE, 0) and caps.types() == (*range(1, 11), *range(0x15, 0x1A))
    c.send(Sweep(start_cdeg=-5000, stop_cdeg=5000, step_cdeg=100, settle_ms=100), 2)
    assert c.request(CapabilitiesRequest(), 3) == caps
    assert status(c, 4).busy == 1


# ---- duplicate suppression ------------------------------------------------------------------------------
def test_duplicate_request_is_answered_from_cache_not_executed(ideal):
    c, _ = ideal
    frame = encode(Move(1000, 0), 5)
    c.send_raw(frame + frame)
    a, b = c.frames(n=2)
    assert a == b and a.msg == Moved(1000, 0, 80)  # the same uptime: not moved and settled twice
    assert status(c, 6).uptime_ms == 80
    assert c.request(Move(1000, 0), 7) == Moved(1000, 0, 110)  # a new seq is executed (settles again)
    assert c.request(Move(1000, 0), 7) == Moved(1000, 0, 110)


def test_duplicate_sweep_is_never_replayed(ideal):
    c, _ = ideal
    frame = encode(Sweep(start_cdeg=0, stop_cdeg=500, step_cdeg=100), 9)
    c.send_raw(frame + frame)
    frames = c.frames(timeout=0.5)
    assert len(frames) == 7 and frames[-1].msg == Done(6, 6, 0)
    c.send_raw(frame)  # even after it finished
    assert c.quiet(0.15) == []


# ---- servos and truth -----------------------------------------------------------------------------------
def test_bench_reported_pose_differs_from_commanded(serve, connect):
    dev, path = serve(preset="bench", seed=2)
    c = connect(path)
    from_below = c.request(Move(500, 500), 1)
    c.request(Move(1500, 1500), 2)
    from_above = c.request(Move(500, 500), 3)
    for m in (from_below, from_above):  # the firmware reports the pulse it sends (no position feedback)
        assert (m.yaw_cdeg, m.pitch_cdeg) == (500, 500)
    # the shaft does not: backlash 0.6°, approaching from above it ends ~0.3° high (slop 0.1° aside)
    truth = dev.truth()
    assert 0.1 < truth["true_yaw_deg"] - 5.0 < 0.6


def test_ideal_servo_reports_the_command(ideal):
    c, _ = ideal
    assert c.request(Move(-1234, 4321), 1) == Moved(-1234, 4321, 246)  # 43.21° at 200°/s + 30 ms
    reply = c.request(Move(777, -1), 2)
    assert (reply.yaw_cdeg, reply.pitch_cdeg) == (777, -1)
    st = status(c, 3)
    assert (st.yaw_cdeg, st.pitch_cdeg) == (777, -1)


def test_truth_stays_in_python_and_set_source_moves_the_beacon(serve, connect):
    dev, path = serve(source=(17.0, 17.0))
    c = connect(path)
    assert dev.truth()["source_yaw_deg"] == 17.0 and dev.describe()["beacon"]["pitch_deg"] == 17.0
    off = c.request(Read(0, 1), 1).samples[0]
    c.request(Move(1700, 1700), 2)
    on = c.request(Read(0, 1), 3).samples[0]
    dev.set_source(-30.0, 25.0)
    moved = c.request(Read(0, 1), 4).samples[0]
    assert on == IDEAL_PEAK and off < on and moved == 0
    assert dev.truth()["expected_counts"] == 0.0


def test_deterministic_with_a_seed(serve, connect):
    def run(seed: int) -> list:
        dev, path = serve(preset="bench", seed=seed)
        c = connect(path)
        out = [c.request(Move(1200, -800), 1), c.request(Read(0, 20), 2), c.request(Read(1, 500), 3)]
        c.send(Sweep(start_cdeg=-3000, stop_cdeg=3000, step_cdeg=600, samples=5), 4)
        return out + [f.msg for f in sweep_frames(c, 4)]

    a, b, other = run(7), run(7), run(8)
    assert a == b
    assert a != other


def test_python_reset_reboots_and_says_hello(connect):
    c = connect("mock://?preset=ideal&seed=1&time_scale=0")
    assert c.request(ConfigSet(ConfigKey.SETTLE_MS, 7), 1) == Config(ConfigKey.SETTLE_MS, 7)
    c.port.device.reset()
    hello = c.frames(n=1)[0]
    assert hello.seq == 0 and isinstance(hello.msg, Hello) and hello.msg.boot_count == 2
    assert c.request(ConfigGet(ConfigKey.SETTLE_MS), 1) == Config(ConfigKey.SETTLE_MS, 30)  # cache gone too


# ---- transports -----------------------------------------------------------------------------------------
def test_pty_firmware_wait_is_woken_by_reset_and_stop(serve, connect):
    """On a pty the firmware thread itself waits on the port (0.5 s at a time); reset() and stop() must cut
    that wait short rather than be noticed at its end (about 0.45 s after the sleeps below)."""
    dev, path = serve(time_scale=1.0)
    c = connect(path)
    assert c.request(Ping(1), 1).token == 1
    time.sleep(0.05)  # the firmware is back in its wait
    t0 = time.monotonic()
    dev.reset()
    hello = c.frames(n=1, timeout=2)[0]
    assert isinstance(hello.msg, Hello) and hello.msg.boot_count == 2
    assert time.monotonic() - t0 < 0.4
    time.sleep(0.05)
    t0 = time.monotonic()
    dev.stop()
    assert not dev.running and time.monotonic() - t0 < 0.4 and dev.watchdog_resets == 0


def test_two_successive_pty_clients(serve):
    dev, path = serve()
    for i in range(3):
        with serial.Serial(path, timeout=0.01) as port:
            c = FrameClient(port)
            assert c.request(Ping(i), 10 + i).token == i  # (served even if the last sweep still runs)
            c.send(Sweep(start_cdeg=0, stop_cdeg=5000, step_cdeg=100), 20 + i)  # left running at close
    with serial.Serial(path, timeout=0.01) as port:
        assert FrameClient(port).request(HelloRequest(), 30).boot_count == 1


def test_rx_overrun_is_counted(serve, connect):
    dev, path = serve(time_scale=1.0)
    c = connect(path)
    c.send(Move(-5000, 0), 1)  # 250 ms slew: the firmware is blocked
    time.sleep(0.05)  # the MOVE is executing (a write that reaches an idle module is taken in whole)
    c.send_raw(encode(Ping(1), 2) * 60)  # 720 bytes > 256-byte receive buffer
    c.frames(until=lambda f: isinstance(f.msg, Moved), timeout=2)
    c.send_raw(b"\x00")  # the overrun left half a frame in the receiver: flush it (SPEC §2)
    st = status(c, 3)
    assert st.overruns > 0 and st.frames_rx < 62


def test_tcp_transport_serves_successive_clients():
    dev = MockModule("ideal", seed=1, time_scale=0)
    srv = TcpServer(dev, port=0)
    url = srv.start()
    try:
        assert url.startswith("socket://127.0.0.1:") and int(url.rsplit(":", 1)[1]) > 0
        for i in range(2):
            port = serial.serial_for_url(url, timeout=0.01)
            try:
                c = FrameClient(port)
                assert c.request(HelloRequest(), 1 + i).module_id == 1
                assert c.request(Read(0, 3), 5 + i) == ReadingRaw(0, 0, (IDEAL_PEAK,) * 3)
            finally:
                port.close()
    finally:
        srv.stop()
        dev.stop()


def test_mock_url_handler_in_process(connect):
    c = connect("mock://?preset=ideal&source=17,17&seed=1&time_scale=0&module_id=9")
    assert c.request(HelloRequest(), 1).module_id == 9
    assert c.request(Move(1700, 1700), 2) == Moved(1700, 1700, 115)
    assert c.request(Read(0, 2), 3).samples == (IDEAL_PEAK, IDEAL_PEAK)
    dev = c.port.device
    assert dev.truth()["source_yaw_deg"] == 17.0
    c.port.close()
    assert not dev.running  # a module made from a URL lives as long as its port
    with pytest.raises(serial.SerialException, match="bogus"):
        serial.serial_for_url("mock://?bogus=1")
    with pytest.raises(serial.SerialException, match="preset"):
        serial.serial_for_url("mock://?preset=nope")
    with pytest.raises(serial.SerialException, match="source"):
        serial.serial_for_url("mock://?source=1")


def test_mock_url_attaches_to_a_registered_instance(connect):
    dev = MockModule("ideal", seed=1, time_scale=0).start()
    url = register_instance("bench-demo", dev)
    try:
        c = connect(url)
        assert c.request(Read(0, 1), 1).samples == (IDEAL_PEAK,)
        dev.set_source(40.0, 0.0)  # the demo's slider
        assert c.request(Read(0, 1), 2).samples[0] < IDEAL_PEAK / 2
        c.port.close()
        assert dev.running  # not ours to stop
        c2 = connect(url)
        assert c2.request(Read(0, 1), 3).samples[0] < IDEAL_PEAK / 2
        with pytest.raises(serial.SerialException, match="no mock module"):
            serial.serial_for_url("mock://?instance=missing")
    finally:
        unregister_instance("bench-demo")
        dev.stop()


# ---- command line ---------------------------------------------------------------------------------------
def _mock_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "mock_device", *args]


def test_describe_json_prints_truth_and_exits():
    out = subprocess.run(_mock_cmd("--describe", "--json", "--preset", "ideal", "--source", "-30,25",
                                   "--distance", "40", "--seed", "5"),  # fmt: skip
                         cwd=ROOT, capture_output=True, text=True, timeout=20)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["beacon"] == {"yaw_deg": -30.0, "pitch_deg": 25.0, "distance_cm": 40.0}
    assert d["physics"]["shape"] == "parabolic" and d["physics"]["width_yaw_deg"] == 45.0
    assert d["seed"] == 5 and d["servo"]["backlash_deg"] == 0.0


def test_cli_serves_a_pty_and_exits_cleanly_on_signals(tmp_path):
    for sig in (signal.SIGTERM, signal.SIGINT):
        proc = subprocess.Popen(_mock_cmd("--preset", "ideal", "--time-scale", "0", "--seed", "1"),
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        try:
            path = proc.stdout.readline().strip()
            assert path.startswith("/dev/pts/")
            with serial.Serial(path, timeout=0.01) as port:
                c = FrameClient(port)
                assert c.request(HelloRequest(), 1).boot_count == 1
                assert c.request(Read(0, 1), 2).samples == (IDEAL_PEAK,)
            proc.send_signal(sig)
            assert proc.wait(timeout=5) == 0
            assert proc.stderr.read() == ""
        finally:
            proc.kill() if proc.poll() is None else None


def test_cli_link_replaces_only_a_dangling_symlink(tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("keep me")
    taken = tmp_path / "taken"
    taken.symlink_to(notes)  # a link to something that exists (another mock's live pty, say)
    for link, why in ((notes, "is a file, not a symlink"), (tmp_path, "is a directory"),
                      (taken, "which exists"), (tmp_path / "no" / "x", "no such directory")):
        assert cli_main(["--time-scale", "0", "--link", str(link)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--link {link}: " in err and why in err
    assert notes.read_text() == "keep me" and os.readlink(taken) == str(notes)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "taken"]  # no temporary link left
    stale = tmp_path / "stale"
    stale.symlink_to("/dev/pts/nonexistent")  # a crashed mock's: taken over, then removed at exit
    proc = subprocess.Popen(_mock_cmd("--time-scale", "0", "--link", str(stale)), cwd=ROOT, stdout=subprocess.PIPE,
                            text=True)
    try:
        path = proc.stdout.readline().strip()
        assert os.readlink(stale) == path
        proc.terminate()
        assert proc.wait(timeout=5) == 0 and not os.path.lexists(stale)
    finally:
        proc.kill() if proc.poll() is None else None


def test_cli_tcp_prints_the_url(tmp_path):
    proc = subprocess.Popen(_mock_cmd("--tcp", "0", "--time-scale", "0"), cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("socket://127.0.0.1:")
        port = serial.serial_for_url(url, timeout=0.01)
        try:
            assert FrameClient(port).request(Ping(3), 1).token == 3
        finally:
            port.close()
        proc.terminate()
        assert proc.wait(timeout=5) == 0
    finally:
        proc.kill() if proc.poll() is None else None


@pytest.mark.parametrize(
    "args, culprit",
    [
        (["--preset", "moon"], "--preset"),
        (["--source", "17"], "--source"),
        (["--source", "a,b"], "--source"),
        (["--faults", "drop=2"], "drop"),
        (["--faults", "spill=0.1"], "spill"),
        (["--faults", "reset_after=0"], "reset_after"),
        (["--response-table", "/nonexistent/table.csv"], "/nonexistent/table.csv"),
        (["--distance", "-1"], "--distance"),
        (["--time-scale", "fast"], "--time-scale"),
        (["--module-id", "70000"], "--module-id"),
        (["--tcp", "0", "--link", "/tmp/x"], "--link"),
        (["--frobnicate"], "--frobnicate"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(args, culprit, capsys):
    assert cli_main(args) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and culprit in err


def test_cli_bad_response_table_content(tmp_path, capsys):
    table = tmp_path / "t.csv"
    table.write_text("yaw_offset_deg,pitch_offset_deg,brightness_fraction\n0,0,2\n")
    assert cli_main(["--response-table", str(table), "--describe"]) == 2
    assert str(table) in capsys.readouterr().err


def test_cli_response_table_is_used(tmp_path, capsys):
    table = tmp_path / "t.csv"
    rows = [f"{y},{p},{0.1 if (y, p) == (0, 0) else 0.0}" for y in (-10, 0, 10) for p in (-10, 0, 10)]
    table.write_text("yaw_offset_deg,pitch_offset_deg,brightness_fraction\n" + "\n".join(rows) + "\n")
    assert cli_main(["--response-table", str(table), "--describe", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["physics"]["shape"] == "table" and d["physics"]["response_table"] == str(table)
    dev = MockModule("ideal", response_table=table, time_scale=0)
    try:
        assert dev.physics.expected_counts_at(0.0, 0.0) == pytest.approx(102.3)
    finally:
        dev.stop()



def test_host_hello_shows_the_optional_request_types(capsys, monkeypatch):
    from seres_hil import link as L
    from seres_hil.cli import main as host_main

    assert host_main(["hello", "--port", "mock://?preset=ideal&time_scale=0", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["request_types"] == " ".join(f"0x{t:02X}" for t in (*range(1, 11), *range(0x15, 0x1A)))
    assert shown["schema_hash"] == f"0x{SCHEMA_HASH:08X}"  # HELLO as before
    # a module without CAPABILITIES_REQ answers UNKNOWN_TYPE: the v1 core only
    real = L.Module.request

    def old_module(self, msg, *a, **kw):
        if isinstance(msg, CapabilitiesRequest):
            raise L.DeviceError("refused: UNKNOWN_TYPE", ErrorCode.UNKNOWN_TYPE, 0)
        return real(self, msg, *a, **kw)

    monkeypatch.setattr(L.Module, "request", old_module)
    with L.Module("mock://?preset=ideal&time_scale=0") as mod:
        assert mod.capabilities() == tuple(range(1, 10))
