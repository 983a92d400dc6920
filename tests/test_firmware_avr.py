"""The reference firmware (firmware/) on a simulated ATmega128 under simavr, processor in the loop: the
protocol core (boot, handshake, golden vectors, MOVE / READ / CONFIG, SWEEP / ABORT, link robustness).

Every test here runs the real AVR binary: the golden vectors go in over the pty byte for byte, and the
firmware's frames must decode. Built once per session; one simulator per module (real-time pacing). Skipped
only when the AVR toolchain or simavr is not installed (firmware/install-deps.sh installs them). The on-board
compute and LOCATE are in test_firmware_onboard.py; the host client, the test image and the EEPROM file in
test_firmware_system.py; the fixtures in avr_fixtures.py.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from avr_fixtures import (  # noqa: F401  (fixtures: found by name)
    GARBAGE,
    GOLDEN,
    SOURCE,
    VECTORS,
    built_fixture,
    client_fixture,
    frames_until,
    set_config,
    sim_fixture,
    status,
)

from protocol import codec as pc
from protocol import messages as m

pytestmark = pytest.mark.avr


# --- boot, handshake, golden vectors -------------------------------------------------------------------
def test_boot_hello_has_seq_0_and_the_schema_hash(sim):
    assert isinstance(sim.boot, pc.Frame), sim.boot
    assert sim.boot.seq == 0
    h = sim.boot.msg
    assert isinstance(h, m.Hello)
    assert h.schema_hash == int(VECTORS["schema_hash"], 16) == m.SCHEMA_HASH
    assert h.protocol_version == 1 and h.adc_bits == 10 and h.dock_faces == 4
    assert (h.yaw_min_cdeg, h.yaw_max_cdeg, h.pitch_min_cdeg, h.pitch_max_cdeg) == (-5000, 5000, -5000, 5000)
    assert h.boot_count >= 1


def test_hello_reply_is_byte_identical_to_the_golden_frame(client):
    client.request(m.Ping(1), seq=60001)  # clear the duplicate cache
    client.write(bytes.fromhex(GOLDEN["hello_req"]["hex"]))
    raw = b""
    deadline = time.monotonic() + 2
    while not raw.endswith(b"\x00") and time.monotonic() < deadline:
        raw += client.ser.read(64)
    frame = next(iter(pc.Decoder().feed(raw)))
    assert isinstance(frame, pc.Frame) and frame.seq == 1
    # the golden HELLO has boot_count 3; with the firmware's own count the bytes must match exactly
    fields = dict(GOLDEN["hello"]["fields"], boot_count=frame.msg.boot_count)
    assert raw == pc.encode(m.Hello(**fields), 1)


def test_golden_request_vectors_get_the_right_replies(sim, client):
    client.request(m.Ping(2), seq=60002)
    set_config(client, m.ConfigKey.SERVO_SPEED, 60000)
    def send_golden(name: str, cls, timeout: float = 3.0) -> list:
        client.write(bytes.fromhex(GOLDEN[name]["hex"]))
        got = frames_until(client, cls, timeout)
        assert all(f.seq == GOLDEN[name]["seq"] for f in got), got
        return got

    pong = send_golden("ping", m.Pong)[-1].msg
    assert pong.token == 0xDEADBEEF
    moved = send_golden("move", m.Moved)[-1].msg
    assert (moved.yaw_cdeg, moved.pitch_cdeg) == (1700, -300)
    moved = send_golden("move_limits", m.Moved)[-1].msg
    assert (moved.yaw_cdeg, moved.pitch_cdeg) == (-5000, 5000)
    raw = send_golden("read_raw", m.ReadingRaw)[-1].msg
    assert raw.face == 0 and len(raw.samples) == 8
    stats = send_golden("read_stats", m.ReadingStats)[-1].msg
    assert stats.face == 3 and stats.count == 1000 and stats.min <= stats.sum / 1000 <= stats.max
    assert stats.sum_sq >= stats.sum**2 / 1000 - 1e-6
    frames = send_golden("sweep", m.Done, timeout=15.0)
    samples = [f.msg for f in frames if isinstance(f.msg, m.Sample)]
    assert [s.index for s in samples] == list(range(101))
    assert [s.yaw_cdeg for s in samples] == list(range(-5000, 5001, 100))
    assert all(s.pitch_cdeg == 0 and len(s.samples) == 4 and s.face == 0 for s in samples)
    assert frames[-1].msg == m.Done(101, 101, m.SweepStatus.COMPLETE)
    assert send_golden("abort", m.Ack)[-1].msg == m.Ack(0x06)
    st = send_golden("status_req", m.Status)[-1].msg
    assert (st.yaw_cdeg, st.pitch_cdeg, st.busy) == (0, 0, 0)  # ABORT parked the servos
    assert send_golden("config_get", m.Config)[-1].msg == m.Config(m.ConfigKey.SETTLE_MS, 30)
    assert send_golden("config_set", m.Config)[-1].msg == m.Config(m.ConfigKey.SERVO_SPEED, 30000)


def test_every_firmware_frame_decodes_cleanly(client):
    errors_before = client.dec.errors
    for msg in (m.HelloRequest(1), m.Ping(7), m.Read(1, 3), m.StatusRequest(), m.ConfigGet(3)):
        assert isinstance(client.request(msg), pc.Frame)
    assert client.dec.errors == errors_before


# --- motion and sampling ---------------------------------------------------------------------------------
def test_move_reports_the_quantized_pose_and_read_sees_the_beacon(sim, client):
    set_config(client, m.ConfigKey.SERVO_SPEED, 60000)
    set_config(client, m.ConfigKey.ADC_AVERAGING, 1)
    moved = client.request(m.Move(1234, -456)).msg
    assert isinstance(moved, m.Moved)
    assert abs(moved.yaw_cdeg - 1234) <= 10 and abs(moved.pitch_cdeg + 456) <= 10  # 2 us = 0.2° steps
    st = status(client)
    assert (st.yaw_cdeg, st.pitch_cdeg) == (moved.yaw_cdeg, moved.pitch_cdeg)
    # on the beacon (ideal preset: noise-free): 12 % of full scale
    client.request(m.Move(int(SOURCE[0] * 100), int(SOURCE[1] * 100)))
    r = client.request(m.Read(0, 6)).msg
    assert isinstance(r, m.ReadingRaw) and r.samples == (123,) * 6
    # 20° off in yaw: the parabola 0.12·(1 − (20/45)²) of 1023, from the pose the harness measured
    client.request(m.Move(int(SOURCE[0] * 100) - 2000, int(SOURCE[1] * 100)))
    r = client.request(m.Read(0, 4)).msg
    expect = float(sim.physics.expected_counts_at(SOURCE[0] - 20, SOURCE[1]))
    assert all(abs(s - expect) <= 1.5 for s in r.samples), (r.samples, expect)
    # face 2 looks the other way: dark
    assert client.request(m.Read(2, 3)).msg.samples == (0, 0, 0)


def test_read_stats_and_averaging(client):
    set_config(client, m.ConfigKey.ADC_AVERAGING, 8)
    client.request(m.Move(int(SOURCE[0] * 100), int(SOURCE[1] * 100)))
    r = client.request(m.Read(0, 200)).msg
    assert isinstance(r, m.ReadingStats)
    assert (r.count, r.sum, r.sum_sq, r.min, r.max) == (200, 200 * 123, 200 * 123**2, 123, 123)
    set_config(client, m.ConfigKey.ADC_AVERAGING, 1)


def test_bad_read_arguments(client):
    for msg, detail in ((m.Read(0, 0), 1), (m.Read(0, 4097), 1), (m.Read(4, 1), 0)):
        e = client.request(msg).msg
        assert isinstance(e, m.Error) and e.code == m.ErrorCode.BAD_ARGUMENT and e.detail == detail


def test_out_of_range_moves_are_refused_and_nothing_moves(client):
    client.request(m.Move(500, 500))
    before = status(client)
    for msg, detail in ((m.Move(5001, 0), 0), (m.Move(-5001, 0), 0), (m.Move(0, 5001), 1), (m.Move(0, -32768), 1)):
        seq = client.send(msg)
        e = None
        while e is None:
            item = client.receive(2.0)
            assert item is not None
            if isinstance(item, pc.Frame) and item.seq == seq:
                e = item.msg
        assert isinstance(e, m.Error), e
        assert (e.code, e.ref_type, e.ref_seq, e.detail) == (m.ErrorCode.OUT_OF_RANGE, m.Move.TYPE, seq, detail)
    after = status(client)
    assert (after.yaw_cdeg, after.pitch_cdeg) == (before.yaw_cdeg, before.pitch_cdeg) == (500, 500)


def test_duplicate_request_is_answered_from_the_cache(client):
    seq = client.next_seq()
    first = client.request(m.Move(-700, 300), seq=seq)
    time.sleep(0.05)
    again = client.request(m.Move(-700, 300), seq=seq)
    assert again.msg == first.msg  # same uptime_ms: the move was not executed twice
    # a different type with the same seq is a new request
    assert isinstance(client.request(m.Ping(5), seq=seq).msg, m.Pong)


def test_config_keys_and_ranges(client):
    assert client.request(m.ConfigSet(m.ConfigKey.SETTLE_MS, 12)).msg == m.Config(2, 12)
    assert client.request(m.ConfigGet(m.ConfigKey.SETTLE_MS)).msg == m.Config(2, 12)
    for key, value in ((1, 99), (1, 60001), (2, 5001), (3, 0), (3, 65)):
        e = client.request(m.ConfigSet(key, value)).msg
        assert isinstance(e, m.Error) and (e.code, e.detail) == (m.ErrorCode.OUT_OF_RANGE, key)
    e = client.request(m.ConfigGet(9)).msg
    assert isinstance(e, m.Error) and (e.code, e.detail) == (m.ErrorCode.BAD_ARGUMENT, 9)
    assert client.request(m.ConfigSet(m.ConfigKey.SETTLE_MS, 30)).msg == m.Config(2, 30)


# --- sweeps --------------------------------------------------------------------------------------------------
def test_sweep_streams_samples_then_done(sim, client):
    set_config(client, m.ConfigKey.SERVO_SPEED, 60000)
    # settle (40 ms) longer than the 20 ms PWM period, so the harness has measured the new pose before sampling
    seq = client.send(m.Sweep(m.Axis.YAW, 0, -1000, 2000, 500, 500, 3, 40, 7))
    frames = frames_until(client, m.Done, 10.0)
    assert all(f.seq == seq for f in frames)
    samples = [f.msg for f in frames if isinstance(f.msg, m.Sample)]
    assert [s.index for s in samples] == [7, 8, 9, 10, 11, 12, 13]
    assert [s.yaw_cdeg for s in samples] == list(range(-1000, 2001, 500))
    assert all(s.pitch_cdeg == 500 and len(s.samples) == 3 for s in samples)
    uptimes = [s.uptime_ms for s in samples]
    assert uptimes == sorted(uptimes)
    # the brightest point is the one nearest the beacon (yaw 10°)
    means = [np.mean(s.samples) for s in samples]
    assert samples[int(np.argmax(means))].yaw_cdeg == 1000
    assert frames[-1].msg == m.Done(7, 7, m.SweepStatus.COMPLETE)


def test_bad_sweeps_are_refused(client):
    cases = [
        (m.Sweep(m.Axis.YAW, 0, 0, 1000, -100, 0, 1, 0, 0), m.ErrorCode.BAD_ARGUMENT, 2),
        (m.Sweep(m.Axis.YAW, 0, 0, 1000, 0, 0, 1, 0, 0), m.ErrorCode.BAD_ARGUMENT, 2),
        (m.Sweep(m.Axis.PITCH, 0, 0, 1000, 100, 0, 25, 0, 0), m.ErrorCode.BAD_ARGUMENT, 6),
        (m.Sweep(m.Axis.YAW, 0, -6000, 0, 100, 0, 1, 0, 0), m.ErrorCode.OUT_OF_RANGE, 0),
        (m.Sweep(m.Axis.PITCH, 0, 0, 1000, 100, 9000, 1, 0, 0), m.ErrorCode.OUT_OF_RANGE, 0),
    ]
    for msg, code, detail in cases:
        e = client.request(msg).msg
        assert isinstance(e, m.Error) and (e.code, e.detail) == (code, detail), (msg, e)


def test_abort_mid_sweep_stops_parks_and_acks(client):
    set_config(client, m.ConfigKey.SERVO_SPEED, 60000)
    sweep = m.Sweep(m.Axis.PITCH, 0, -4000, 4000, 200, 1000, 2, 60, 0)  # 41 points, ~3 s
    seq = client.send(sweep)
    got = []
    while len(got) < 3:
        f = client.receive(3.0)
        assert isinstance(f, pc.Frame)
        client.skipped.append(f)
        if isinstance(f.msg, m.Sample):
            got.append(f.msg)
    client.send(sweep, seq=seq)  # a duplicate of the running sweep: ignored, no BUSY
    # busy: MOVE refused, PING and STATUS served
    e = client.request(m.Move(0, 0)).msg
    assert isinstance(e, m.Error) and e.code == m.ErrorCode.BUSY
    assert isinstance(client.request(m.Ping(9)).msg, m.Pong)
    assert status(client).busy == 1
    got = [f.msg for f in client.skipped if isinstance(f, pc.Frame) and isinstance(f.msg, m.Sample)]
    aseq = client.send(m.Abort())
    done = ack = None
    deadline = time.monotonic() + 3
    while ack is None and time.monotonic() < deadline:
        f = client.receive(1.0)
        if not isinstance(f, pc.Frame):
            continue
        client.skipped.append(f)
        if isinstance(f.msg, m.Sample):
            got.append(f.msg)
        elif isinstance(f.msg, m.Done):
            assert f.seq == seq
            done = f.msg
        elif isinstance(f.msg, m.Ack):
            assert f.seq == aseq and done is not None  # DONE comes first
            ack = f.msg
    assert ack == m.Ack(0x06)
    assert done.status == m.SweepStatus.ABORTED and done.points == 41 and done.sent == len(got) < 41
    assert [g.index for g in got] == list(range(len(got)))
    seen = list(client.skipped)
    assert not any(isinstance(f, pc.Frame) and isinstance(f.msg, m.Error) and f.msg.ref_seq == seq for f in seen)
    st = status(client)
    assert (st.yaw_cdeg, st.pitch_cdeg, st.busy) == (0, 0, 0)


def test_abort_drops_the_point_and_a_duplicate_abort_while_parking_gets_no_second_ack(client):
    """SPEC §4.3: no SAMPLE after an ABORT; the park serves the link, so a duplicate ABORT is ignored."""
    set_config(client, m.ConfigKey.SERVO_SPEED, 20000)
    seq = client.send(m.Sweep(m.Axis.PITCH, 0, 4000, 5000, 500, 0, 1, 1500, 0))
    assert isinstance(frames_until(client, m.Sample, 5.0)[-1].msg, m.Sample)
    aseq = client.next_seq()
    t0 = time.monotonic()
    client.write(pc.encode(m.Abort(), aseq))
    done = frames_until(client, m.Done, 2.0)
    took = time.monotonic() - t0
    assert [type(f.msg) for f in done] == [m.Done] and done[-1].msg == m.Done(3, 1, m.SweepStatus.ABORTED)
    assert took < 0.3, took  # taken in within 10 ms (+ wire and pty time), not after the 1.5 s settle
    client.write(pc.encode(m.Abort(), aseq))  # during the 225 ms park from 45°
    sseq = client.send(m.StatusRequest())
    got = []
    deadline = time.monotonic() + 0.8
    while time.monotonic() < deadline:
        item = client.receive(0.05)
        if isinstance(item, pc.Frame):
            got.append(item)
    assert [(f.seq, type(f.msg)) for f in got] == [(sseq, m.Status), (aseq, m.Ack)], got
    assert got[0].msg.busy == 1 and seq != aseq


def test_sweep_resent_after_done_is_ignored(client):
    sweep = pc.encode(m.Sweep(m.Axis.YAW, 0, 0, 200, 100, 0, 1, 5, 0), 40000)
    client.write(sweep)
    assert frames_until(client, m.Done, 3.0)[-1].msg == m.Done(3, 3, m.SweepStatus.COMPLETE)
    assert isinstance(client.request(m.Ping(3)).msg, m.Pong)  # another request executed in between
    client.write(sweep)  # a late duplicate: not run again (the firmware used to run it)
    assert client.receive(0.5) is None


def test_host_hello_shows_the_firmware_capabilities(sim, capsys):
    from seres_hil.cli import main as host_main

    assert host_main(["hello", "--port", sim.port, "--baud", "38400", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["request_types"].split() == [f"0x{t:02X}" for t in (*range(1, 11), *range(0x10, 0x1A))]


# --- link robustness ------------------------------------------------------------------------------------------
def _garbage_then_ping(client, prefix: bytes) -> pc.Frame:
    seq = client.next_seq()
    client.write(prefix + pc.encode(m.Ping(0xC0FFEE), seq))
    while True:
        f = client.receive(2.0)
        assert f is not None, "no PONG after the garbage"
        if isinstance(f, pc.Frame) and f.seq == seq:
            return f


def test_resync_after_garbage_and_counters(client):
    s0 = status(client)
    f = _garbage_then_ping(client, bytes.fromhex("ff13370a00"))  # the vectors' noise run
    assert f.msg.token == 0xC0FFEE
    flipped = bytearray.fromhex(GOLDEN["move"]["hex"])
    flipped[5] ^= 0x10
    _garbage_then_ping(client, bytes(flipped))  # CRC error, then a good frame
    _garbage_then_ping(client, b"\x01" * 200 + b"\x00")  # oversize run
    _garbage_then_ping(client, bytes.fromhex("020100"))  # short frame
    _garbage_then_ping(client, b"\x00\x00\x00")  # empty runs are ignored
    s1 = status(client)
    assert s1.crc_errors - s0.crc_errors == 1
    assert s1.framing_errors - s0.framing_errors == 3
    assert s1.overruns == s0.overruns == 0


def test_protocol_errors(client):
    s0 = status(client)
    # unknown type and wrong length, hand-built in vectors.json with good CRCs
    client.write(bytes.fromhex(GARBAGE["unknown_type"]["hex"]))
    e = frames_until(client, m.Error, 2)[-1]
    assert (e.msg.code, e.msg.ref_type, e.seq) == (m.ErrorCode.UNKNOWN_TYPE, 0x42, 7)
    client.write(bytes.fromhex(GARBAGE["bad_length"]["hex"]))
    e = frames_until(client, m.Error, 2)[-1].msg
    assert (e.code, e.ref_type, e.detail) == (m.ErrorCode.BAD_LENGTH, 0x03, 4)
    client.write(bytes.fromhex(GARBAGE["bad_version"]["hex"]))
    e = frames_until(client, m.Error, 2)[-1].msg
    assert (e.code, e.ref_type, e.ref_seq, e.detail) == (m.ErrorCode.BAD_VERSION, 0x02, 3, 1)
    # a reply type sent to the module
    e = client.request(m.Pong(1, 2)).msg
    assert e.code == m.ErrorCode.UNKNOWN_TYPE
    # an optional type this firmware does not implement
    raw = bytes([1, 0x1A, 0x55, 0x00])
    client.write(pc.cobs.encode(raw + pc.crc16(raw).to_bytes(2, "little")) + b"\x00")
    e = frames_until(client, m.Error, 2)[-1].msg
    assert e.code == m.ErrorCode.NOT_SUPPORTED and e.ref_type == 0x1A
    # HELLO_REQ with another host version
    e = client.request(m.HelloRequest(2)).msg
    assert (e.code, e.detail) == (m.ErrorCode.BAD_VERSION, 1)
    s1 = status(client)
    assert s1.unknown_types - s0.unknown_types == 2
    assert s1.frames_rx > s0.frames_rx and s1.frames_tx > s0.frames_tx


def test_receive_ring_overrun_is_counted(client):
    """A long READ keeps the main loop from draining the 256-byte ring; the excess is counted, not fatal."""
    set_config(client, m.ConfigKey.ADC_AVERAGING, 16)
    s0 = status(client)
    seq = client.send(m.Read(0, 1000))  # 16 000 conversions: ~1.7 s
    time.sleep(0.1)
    client.write(b"\x00" * 400)  # delimiters only: harmless, but they fill the ring
    deadline = time.monotonic() + 5
    got = None
    while got is None and time.monotonic() < deadline:
        f = client.receive(1.0)
        if isinstance(f, pc.Frame) and f.seq == seq:
            got = f.msg
    assert isinstance(got, m.ReadingStats) and got.count == 1000
    s1 = status(client)
    assert s1.overruns - s0.overruns == 400 - 255, (s0.overruns, s1.overruns)
    assert s1.framing_errors == s0.framing_errors
    set_config(client, m.ConfigKey.ADC_AVERAGING, 1)
