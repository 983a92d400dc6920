"""The mock SeReS module's SWEEP and ABORT over a real pty: streaming, busy handling, duplicates, counters.

Raw frames are written with ``protocol.encode`` and read with ``protocol.Decoder`` (the host client is
tested elsewhere). Almost everything runs at ``time_scale=0``, where replies are deterministic.
"""

from __future__ import annotations

import time

from mock_fixtures import IDEAL_PEAK, connect_fixture, ideal_fixture, serve_fixture, status, sweep_frames  # noqa: F401  (fixtures: found by name)

from protocol import encode
from protocol.messages import (
    Abort,
    Ack,
    Capabilities,
    CapabilitiesRequest,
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
    Ping,
    Pong,
    Sample,
    Status,
    StatusRequest,
    Sweep,
)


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
