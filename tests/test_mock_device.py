"""The mock SeReS module over a real pty: core requests, bad frames, duplicate suppression, servos and truth.

Raw frames are written with ``protocol.encode`` and read with ``protocol.Decoder`` (the host client is
tested elsewhere). Almost everything runs at ``time_scale=0``, where replies are deterministic.
"""

from __future__ import annotations

import numpy as np
from mock_fixtures import IDEAL_PEAK, connect_fixture, ideal_fixture, serve_fixture, status, sweep_frames  # noqa: F401  (fixtures: found by name)

from mock_device.testing import raw_frame
from protocol import SCHEMA_HASH, encode
from protocol.messages import (
    Config,
    ConfigGet,
    ConfigKey,
    ConfigSet,
    Done,
    Error,
    ErrorCode,
    Hello,
    HelloRequest,
    Move,
    Moved,
    Ping,
    Pong,
    Read,
    ReadingRaw,
    ReadingStats,
    Sweep,
)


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
