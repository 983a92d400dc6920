"""Fault injection of the mock: every fault does something measurable, with exact bookkeeping where possible.

Most tests use the in-process ``mock://`` port at ``time_scale=0``; disconnects are also tested over a real
pty (through the command line, with ``--link``) and TCP.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import pytest
import serial

from mock_device import FaultSpec, MockModule
from mock_device.faults import FaultSpecError
from mock_device.protocol_mock import forget_parked
from mock_device.tcp_server import TcpServer
from mock_device.testing import FrameClient
from protocol.messages import (
    Config, ConfigGet, ConfigKey, ConfigSet, Done, Hello, HelloRequest, Move, Moved, Ping, Pong, Read,
    ReadingRaw, Sample, Status, StatusRequest, Sweep,
)  # fmt: skip

ROOT = Path(__file__).resolve().parents[1]

if "mock_device" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("mock_device")


def url(**params) -> str:
    return "mock://?" + urllib.parse.urlencode({"preset": "ideal", "seed": 1, "time_scale": 0, **params})


@pytest.fixture
def connect():
    ports: list[serial.SerialBase] = []

    def _connect(where: str) -> FrameClient:
        port = serial.serial_for_url(where, timeout=0.01)
        ports.append(port)
        return FrameClient(port)

    yield _connect
    for p in ports:
        p.close()
    forget_parked()


def pings(c: FrameClient, n: int) -> list:
    """Send PINGs with seq 1..n in bursts of 10 (120 bytes, within the 256-byte receive buffer), each once
    the module has taken the last; returns everything that came back."""
    dev = c.port.device
    for start in range(1, n + 1, 10):
        for seq in range(start, min(start + 10, n + 1)):
            c.send(Ping(token=seq), seq)
        deadline = time.monotonic() + 2.0
        while dev.rx_waiting and time.monotonic() < deadline:
            time.sleep(0.001)
    got = c.frames(timeout=0.3)
    assert counters(c)["overruns"] == 0
    return got


def injected(c: FrameClient, since: dict | None = None) -> dict:
    """Injected-fault counts, minus a baseline (the boot HELLO goes through the faults before open)."""
    now = c.port.device.describe()["faults"]["injected"]
    return {k: v - (since or {}).get(k, 0) for k, v in now.items()}


def counters(c: FrameClient) -> dict:
    return c.port.device.describe()["counters"]


# ---- the spec -------------------------------------------------------------------------------------------
def test_fault_spec_parses_and_checks():
    spec = FaultSpec.parse("drop=0.1, dup=0.2,delay=5,jitter=2.5,reset_after=3,disconnect_after=7")
    assert spec == FaultSpec(drop=0.1, dup=0.2, delay=5.0, jitter=2.5, reset_after=3, disconnect_after=7)
    assert FaultSpec.parse(str(spec)) == spec
    assert FaultSpec.parse("") == FaultSpec() and not FaultSpec().active and spec.active
    for bad, culprit in [("drop", "drop"), ("drop=x", "drop"), ("flip=1.5", "flip"), ("reset_after=2.5", "reset_after"),
                         ("delay=-1", "delay"), ("spill=0.1", "spill"), ("disconnect_after=0", "disconnect_after")]:  # fmt: skip
        with pytest.raises(FaultSpecError, match=culprit):
            FaultSpec.parse(bad)


def test_faults_as_one_url_parameter(connect):
    c = connect(url(faults="drop=1"))
    c.send(Ping(1), 1)
    assert c.quiet(0.1) == []
    assert c.port.device.faults.spec == FaultSpec(drop=1.0)


# ---- per-frame faults -----------------------------------------------------------------------------------
def test_drop_loses_requests_and_replies(connect):
    c = connect(url(drop=0.3))
    base = injected(c)
    got = pings(c, 200)
    n = injected(c, base)
    assert n["drop_rx"] > 20 and n["drop_tx"] > 20
    assert counters(c)["frames_rx"] == 200 - n["drop_rx"]  # a dropped request never reached the firmware
    assert len(got) == 200 - n["drop_rx"] - n["drop_tx"]  # every request that arrived was answered once
    assert counters(c)["overruns"] == 0 and c.errors == []


def test_flip_corrupts_frames_both_ways(connect):
    c = connect(url(flip=0.3))
    base = injected(c)
    got = pings(c, 200)
    n = injected(c, base)
    assert n["flip_rx"] > 20 and n["flip_tx"] > 20
    cnt = counters(c)
    assert cnt["frames_rx"] == 200 - n["flip_rx"]  # no flipped request passed as good
    assert cnt["crc_errors"] + cnt["framing_errors"] >= n["flip_rx"]  # (a flip may split a frame in two)
    assert len(got) == 200 - n["flip_rx"] - n["flip_tx"] and len(c.errors) >= n["flip_tx"]
    assert {e.reason for e in c.errors} <= {"crc", "cobs", "short"}
    assert all(isinstance(f.msg, Pong) and f.msg.token == f.seq for f in got)  # what got through is intact


def test_dup_delivers_twice_but_executes_once(connect):
    c = connect(url(dup=1))
    base = injected(c)
    c.send(Move(1000, 0), 1)
    frames = c.frames(n=4, timeout=1)
    assert [f.msg for f in frames] == [Moved(1000, 0, 80)] * 4  # request twice (cached reply), each reply twice
    c.send(StatusRequest(), 2)
    st = c.frames(n=4, timeout=1)
    assert len({f.msg for f in st}) == 1 and st[0].msg.uptime_ms == 80  # the MOVE was executed once
    n = injected(c, base)
    assert n["dup_rx"] == 2 and n["dup_tx"] == 4  # 2 requests arrived twice; 4 replies were sent twice


def test_garbage_bursts_never_swallow_the_next_frame(connect):
    c = connect(url(garbage=1))
    base = injected(c)
    got = pings(c, 50)
    assert sorted(f.seq for f in got) == list(range(1, 51))  # nothing lost
    assert injected(c, base)["garbage"] == 50
    assert len(c.errors) >= 25  # most bursts decode as at least one bad run


def test_delay_adds_latency(connect):
    c = connect(url(delay=60))
    t = time.monotonic()
    assert c.request(Ping(1), 1) == Pong(1, 0)
    assert time.monotonic() - t >= 0.06
    assert injected(c)["delayed"] >= 1


def test_jitter_varies_latency(connect):
    c = connect(url(jitter=40))
    rtts = []
    for seq in range(1, 16):
        t = time.monotonic()
        c.request(Ping(seq), seq)
        rtts.append(time.monotonic() - t)
    assert max(rtts) - min(rtts) >= 0.01 and max(rtts) >= 0.02


def test_baud_emulates_wire_time_even_at_time_scale_0(connect):
    c = connect(url(baud=9600))
    t = time.monotonic()
    reply = c.request(Read(0, 28), 1)
    assert isinstance(reply, ReadingRaw) and len(reply.samples) == 28
    assert time.monotonic() - t >= 69 * 10 / 9600  # 69 bytes on the wire at 9600 baud


# ---- events ---------------------------------------------------------------------------------------------
def test_reset_after_n_frames_mid_sweep(connect):
    c = connect(url(reset_after=4, time_scale=0.02))
    assert c.request(HelloRequest(), 1).boot_count == 1
    assert c.request(ConfigSet(ConfigKey.SERVO_SPEED, 30000), 2) == Config(ConfigKey.SERVO_SPEED, 30000)
    c.send(Sweep(start_cdeg=-5000, stop_cdeg=5000, step_cdeg=100, settle_ms=200), 3)
    assert [type(f.msg) for f in c.frames(n=2)] == [Sample, Sample]
    c.send(Ping(4), 4)  # the 4th frame: the module resets as it arrives
    frames = c.frames(until=lambda f: isinstance(f.msg, Hello), timeout=2)
    hello = frames[-1]
    assert hello.seq == 0 and hello.msg.boot_count == 2
    assert not any(isinstance(f.msg, (Done, Pong)) for f in frames)
    assert c.quiet(0.2) == []  # the sweep is gone
    assert c.request(ConfigGet(ConfigKey.SERVO_SPEED), 5) == Config(ConfigKey.SERVO_SPEED, 20000)  # forgotten
    st = c.request(StatusRequest(), 6)
    assert isinstance(st, Status) and (st.busy, st.yaw_cdeg, st.pitch_cdeg, st.frames_rx) == (0, 0, 0, 2)
    assert c.request(HelloRequest(), 7).boot_count == 2  # once only
    assert injected(c)["resets"] == 1


def test_reset_after_n_frames_mid_move():
    with serial.serial_for_url(url(reset_after=2, time_scale=1), timeout=0.01) as port:
        c = FrameClient(port)
        c.send(Move(5000, 5000), 1)  # 250 ms slew
        time.sleep(0.05)
        c.send(Ping(2), 2)
        frames = c.frames(until=lambda f: isinstance(f.msg, Hello), timeout=2)
        assert [type(f.msg) for f in frames] == [Hello] and frames[0].seq == 0  # no MOVED, no PONG
        truth = port.device.truth()
        assert abs(truth["true_yaw_deg"]) < 1e-9  # homed at boot, from wherever the reset caught it


def test_disconnect_after_n_frames_on_mock_url(connect):
    c = connect(url(disconnect_after=2))
    port = c.port
    assert c.request(HelloRequest(), 1).boot_count == 1
    c.send(ConfigSet(ConfigKey.ADC_AVERAGING, 4), 2)  # the 2nd frame: the cable goes away
    with pytest.raises(serial.SerialException):
        c.frames(timeout=1)
    with pytest.raises(serial.SerialException):
        port.write(b"\x00")
    with pytest.raises(serial.SerialException):
        port.in_waiting  # noqa: B018
    port.close()
    port.open()  # the same module again, state kept
    c = FrameClient(port)
    assert c.request(HelloRequest(), 3).boot_count == 1
    assert c.request(ConfigGet(ConfigKey.ADC_AVERAGING), 4) == Config(ConfigKey.ADC_AVERAGING, 4)
    assert injected(c)["disconnects"] == 1


def test_disconnect_after_n_frames_on_tcp():
    dev = MockModule("ideal", seed=1, time_scale=0, faults="disconnect_after=2")
    srv = TcpServer(dev)
    srv.start()
    try:
        port = serial.serial_for_url(srv.url, timeout=0.01)
        c = FrameClient(port)
        assert c.request(Ping(1), 1) == Pong(1, 0)
        c.send(Ping(2), 2)
        with pytest.raises(OSError):  # SerialException is an OSError
            c.frames(timeout=1)
        port.close()
        port = serial.serial_for_url(srv.url, timeout=0.01)
        assert FrameClient(port).request(Ping(3), 3) == Pong(3, 0)
        port.close()
    finally:
        srv.stop()
        dev.stop()


def test_disconnect_after_n_frames_on_a_pty_comes_back_on_a_new_pty_behind_the_link(tmp_path):
    link = tmp_path / "seres0"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mock_device", "--preset", "ideal", "--time-scale", "0", "--seed", "1",
         "--faults", "disconnect_after=3", "--link", str(link)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        first = proc.stdout.readline().strip()
        assert first.startswith("/dev/pts/") and os.readlink(link) == first
        with serial.Serial(str(link), timeout=0.01) as port:
            c = FrameClient(port)
            assert c.request(HelloRequest(), 1).boot_count == 1
            assert c.request(ConfigSet(ConfigKey.SETTLE_MS, 0), 2) == Config(ConfigKey.SETTLE_MS, 0)
            c.send(Ping(3), 3)  # the 3rd frame: the port goes away
            with pytest.raises(OSError):  # read(): SerialException; in_waiting: OSError(EIO)
                c.frames(timeout=2)
        second = proc.stdout.readline().strip()
        assert second.startswith("/dev/pts/") and second != first
        assert os.readlink(link) == second
        with serial.Serial(str(link), timeout=0.01) as port:  # reconnect by the same name
            c = FrameClient(port)
            assert c.request(HelloRequest(), 4).boot_count == 1  # no reset: the module kept running
            assert c.request(ConfigGet(ConfigKey.SETTLE_MS), 5) == Config(ConfigKey.SETTLE_MS, 0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        assert not link.exists() and not link.is_symlink()
    finally:
        if proc.poll() is None:
            proc.kill()


# ---- reproducibility ------------------------------------------------------------------------------------
def test_faults_are_reproducible_with_a_seed(connect):
    def run(seed: int) -> tuple[list, list]:
        c = connect(url(seed=seed, drop=0.2, flip=0.2, dup=0.2, garbage=0.2))
        got = pings(c, 60)
        return [(f.seq, f.msg) for f in got], [e.reason for e in c.errors]

    a, b, other = run(11), run(11), run(12)
    assert a == b
    assert a != other
