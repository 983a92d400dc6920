"""The host client over real pseudo-terminals: handshake, every request, sweeps, garbage, timeouts, errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import protocol as p
from protocol import messages as m
from seres_hil.link import DeviceError, DeviceTimeout, HandshakeError, Module, PortError

GOOD_HELLO = m.Hello(1, p.SCHEMA_HASH, 0, 1, 0, 7, 10, -5000, 5000, -5000, 5000, 4, 1)


def hello_only(frame):
    """The minimum a module must answer for the host to connect: HELLO and its CONFIG queries."""
    if isinstance(frame.msg, m.HelloRequest):
        return [(GOOD_HELLO, frame.seq)]
    if isinstance(frame.msg, m.ConfigGet):
        return [(m.Config(frame.msg.key, {1: 20000, 2: 30, 3: 1}[frame.msg.key]), frame.seq)]
    if isinstance(frame.msg, m.StatusRequest):
        return [(m.Status(), frame.seq)]
    return []


# --- scripted fake devices: the host's side of the rules ---------------------------------------------------
def test_protocol_version_mismatch_is_a_clear_error(fake_device):
    dev = fake_device(lambda f: [(m.Hello(2, p.SCHEMA_HASH), f.seq)] if isinstance(f.msg, m.HelloRequest) else [])
    with pytest.raises(HandshakeError, match="protocol v2, this host speaks v1"):
        Module(dev.path).open()


def test_schema_hash_mismatch_is_a_clear_error(fake_device):
    dev = fake_device(lambda f: [(m.Hello(1, 0x12345678), f.seq)] if isinstance(f.msg, m.HelloRequest) else [])
    with pytest.raises(HandshakeError, match="schema hash 0x12345678 differs"):
        Module(dev.path).open()


def test_silent_device_times_out_naming_port_and_command(fake_device):
    dev = fake_device(lambda f: [])
    with pytest.raises(DeviceTimeout, match=rf"{dev.path}: no reply to HelloRequest after 3 attempts"):
        Module(dev.path, timeout=0.05, retries=2).open(handshake=True)
    # every attempt re-sent the same sequence number
    seqs = {f.seq for f in dev.received}
    assert len(dev.received) == 3 and len(seqs) == 1


def test_garbage_before_reply_is_skipped_and_counted(fake_device):
    def respond(f):
        if isinstance(f.msg, (m.HelloRequest, m.ConfigGet, m.StatusRequest)):
            return hello_only(f)
        if isinstance(f.msg, m.Ping):
            return [(b"\x13\x37garbage\x00\xff\xff\x00", 0), (m.Pong(f.msg.token, 5), f.seq)]
        return []

    dev = fake_device(respond)
    with Module(dev.path) as mod:
        mod.ping()
        assert mod.counters.framing_errors >= 1


def test_stale_reply_with_other_seq_is_ignored(fake_device):
    def respond(f):
        if isinstance(f.msg, (m.HelloRequest, m.ConfigGet)):
            return hello_only(f)
        if isinstance(f.msg, m.StatusRequest):
            return [(m.Status(yaw_cdeg=999), (f.seq + 100) % 65535), (m.Status(yaw_cdeg=150), f.seq)]
        return []

    dev = fake_device(respond)
    with Module(dev.path) as mod:
        before = mod.counters.stale_frames  # the handshake's own STATUS got one too
        assert mod.status()["yaw"] == 1.5
        assert mod.counters.stale_frames == before + 1


def test_error_reply_raises_device_error(fake_device):
    def respond(f):
        if isinstance(f.msg, (m.HelloRequest, m.ConfigGet, m.StatusRequest)):
            return hello_only(f)
        return [(m.Error(m.ErrorCode.BUSY, type(f.msg).TYPE, f.seq, 0), f.seq)]

    dev = fake_device(respond)
    with Module(dev.path) as mod:
        with pytest.raises(DeviceError, match="refused Read: BUSY"):
            mod.read(4)


def test_missing_port_lists_ports():
    with pytest.raises(PortError, match=r"cannot open port /dev/does-not-exist: no such device; ports that exist"):
        Module("/dev/does-not-exist").open()


def test_out_of_range_move_is_refused_before_sending(fake_device):
    dev = fake_device(hello_only)
    with Module(dev.path) as mod:
        n = len(dev.received)
        with pytest.raises(ValueError, match=r"yaw 60\.0° is outside the servo limits \[-50\.0°, 50\.0°\]"):
            mod.move(60.0, 0.0)
        assert len(dev.received) == n


# --- against the mock on a pty -------------------------------------------------------------------------------
def test_handshake_and_every_request_on_mock(mock_port):
    with Module(mock_port) as mod:
        ident = mod.identity
        assert ident.protocol_version == 1 and ident.schema_hash == p.SCHEMA_HASH
        assert ident.yaw_limits == (-50.0, 50.0) and ident.dock_faces == 4 and ident.adc_bits == 10
        assert mod.ping() > 0
        pose = mod.move(17.0, 17.0)
        assert abs(pose.yaw - 17.0) < 1.5 and abs(pose.pitch - 17.0) < 1.5
        r = mod.read(16)
        assert r.count == 16 and len(r.samples) == 16 and r.mean > 50  # facing the beacon
        big = mod.read(1000)
        assert big.samples is None and big.count == 1000 and abs(big.mean - r.mean) < 10
        st = mod.status()
        assert not st["busy"] and st["frames_rx"] >= 5 and abs(st["yaw"] - pose.yaw) < 0.01
        assert mod.config_set(m.ConfigKey.SETTLE_MS, 40) == 40
        assert mod.config_get(m.ConfigKey.SETTLE_MS) == 40
        mod.abort()
        assert mod.status()["yaw"] == pytest.approx(0.0, abs=1.0)


def test_full_sweep_stream_on_mock(mock_port):
    with Module(mock_port) as mod:
        pts = list(mod.sweep("yaw", -50, 50, 1, other=17.0, samples=4))
        assert [pt.index for pt in pts] == list(range(101))
        assert all(len(pt.samples) == 4 for pt in pts)
        assert all(abs(pt.pitch - 17.0) < 1.5 for pt in pts)
        assert abs(pts[0].yaw + 50) < 1.5 and abs(pts[-1].yaw - 50) < 1.5
        brightest = max(pts, key=lambda pt: sum(pt.samples))
        assert abs(brightest.yaw - 17.0) < 6  # the beacon is at yaw 17°
        assert mod.counters.lost_samples == 0 and mod.counters.duplicate_samples == 0


def test_mock_refuses_out_of_range_move_sent_anyway(mock_port):
    with Module(mock_port) as mod:
        with pytest.raises(DeviceError, match="OUT_OF_RANGE"):
            mod.request(m.Move(6000, 0), reply=(m.Moved,))


def test_garbage_on_the_wire_then_good_frames(mock_port):
    with Module(mock_port) as mod:
        mod._ser.write(b"\x01\x02\x03junk\x00\xff" * 5 + b"\x00")
        assert mod.ping() > 0
        assert mod.status()["framing_errors"] >= 1


def test_cli_exit_codes_and_json(mock_port):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "seres_hil", *args], capture_output=True, text=True, timeout=60)

    r = run("hello", "--port", mock_port, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["protocol_version"] == 1
    r = run("move", "70", "0", "--port", mock_port)
    assert r.returncode == 2 and "outside the servo limits" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("ping", "--port", "/dev/nonexistent-port", "-c", "3")
    assert r.returncode == 2 and "cannot open port /dev/nonexistent-port" in r.stderr
    r = run("read", "-n", "4", "--port", mock_port, "--json")
    assert r.returncode == 0 and len(json.loads(r.stdout)["samples"]) == 4
    r = run("ping", "-c", "20", "--port", mock_port, "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["count"] == 20


def test_capture_and_monitor_replay(tmp_path):
    cap = tmp_path / "rx.bin"
    out = tmp_path / "yaw.jsonl"
    r = subprocess.run([sys.executable, "-m", "seres_hil", "sweep", "--port", "mock://?preset=ideal&time_scale=0",
                        "--axis", "yaw", "--step", "2", "--out", str(out), "--capture", str(cap), "--no-progress"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    with open(cap, "ab") as fh:
        fh.write(b"\x13\x37 line noise \x00")  # replay must count it and carry on
    r = subprocess.run([sys.executable, "-m", "seres_hil", "monitor", str(cap), "--json"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    samples = [f for f in d["frames"] if f.get("type") == "Sample"]
    assert [f["fields"]["index"] for f in samples] == list(range(51))
    assert any(f.get("type") == "Done" for f in d["frames"]) and d["counts"]["cobs"] + d["counts"]["short"] >= 1
    text = subprocess.run([sys.executable, "-m", "seres_hil", "monitor", str(cap)], capture_output=True, text=True,
                          timeout=60).stdout
    assert "Sample" in text and "index=50" in text


def test_monitor_names_a_file_that_is_not_a_capture(tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("yaw sweep at 30 cm, beacon centred\n" * 5)
    r = subprocess.run([sys.executable, "-m", "seres_hil", "monitor", str(notes)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert f"{notes}: holds no good frame in 175 bytes" in r.stderr.splitlines()[-1]


def test_busy_port_is_named_in_one_line(mock_port):
    with Module(mock_port):
        r = subprocess.run([sys.executable, "-m", "seres_hil", "hello", "--port", mock_port], capture_output=True,
                           text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"cannot open port {mock_port}: busy" in lines[0] and "ports that exist" in lines[0]


def test_baud_rate_reaches_the_port_and_is_checked(mock_port, tmp_path, monkeypatch, capsys):
    import serial

    from seres_hil.cli import main
    from seres_hil.sweep import main as sweep_main

    opened = []
    real = serial.serial_for_url

    def recording(url, *args, **kw):
        opened.append(kw.get("baudrate"))
        return real(url, *args, **kw)

    monkeypatch.setattr(serial, "serial_for_url", recording)  # a pty ignores the rate: look where it is set
    monkeypatch.delenv("SERES_BAUD", raising=False)
    assert main(["hello", "--port", mock_port, "--baud", "38400"]) == 0  # the reference firmware's rate
    monkeypatch.setenv("SERES_BAUD", "57600")
    assert main(["ping", "-c", "2", "--port", mock_port]) == 0
    assert sweep_main(["--port", mock_port, "--axis", "yaw", "--step", "50", "--out", str(tmp_path / "y.jsonl"),
                       "--no-progress", "--baud", "9600"]) == 0
    monkeypatch.setenv("SERES_BAUD", "")  # empty = unset
    assert main(["status", "--port", mock_port]) == 0
    assert opened == [38400, 57600, 9600, 115200]
    capsys.readouterr()
    monkeypatch.setenv("SERES_BAUD", "fast")
    assert main(["hello", "--port", mock_port]) == 2
    assert "$SERES_BAUD: expected a baud rate" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["hello", "--port", mock_port, "--baud", "12"])
    assert exit_.value.code == 2 and "--baud: must be 50..4000000" in capsys.readouterr().err
