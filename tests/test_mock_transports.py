"""The mock SeReS module's transports (pty, TCP, mock://) and its command line.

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

import pytest
import serial
from mock_fixtures import IDEAL_PEAK, ROOT, connect_fixture, serve_fixture, status  # noqa: F401  (fixtures: found by name)

from mock_device import MockModule, register_instance, unregister_instance
from mock_device.cli import main as cli_main
from mock_device.tcp_server import TcpServer
from mock_device.testing import FrameClient
from protocol import SCHEMA_HASH, encode
from protocol.messages import (
    CapabilitiesRequest,
    ErrorCode,
    Hello,
    HelloRequest,
    Move,
    Moved,
    Ping,
    Read,
    ReadingRaw,
    Sweep,
)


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
