"""Faults as users get them: the ``seres-hil`` commands at their default timeouts and retries.

Drop, flip and dup; a silent link (outages); a port taken by a second host; a link that raises raw
pyserial errors; a stale sweep left by a killed host; and every give-up message names the resume command.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
import serial

from mock_device.device import MockModule
from mock_device.tcp_server import TcpServer
from seres_hil.datafile import read_records
from seres_hil.link import Disconnected, LinkError, Module
from seres_hil.plans import SweepPlan
from seres_hil.runner import RunSetup, SweepRunner

from pose_check import worst_z

RASTER = ["--axis", "raster", "--cells", "8", "--cell-deg", "12", "--samples", "4", "--settle-ms", "0"]


def cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "seres_hil", *args], capture_output=True, text=True,
                          timeout=timeout)


def points(path) -> list[dict]:
    return [r for r in read_records(path, tolerate_partial=True) if r["record"] == "point"]


def test_5pct_drop_flip_dup_at_cli_defaults_is_complete_and_identical_to_fault_free(tmp_path):
    base = "mock://?preset=bench&seed=41&time_scale=0"
    r0 = cli("sweep", "--port", base, "--out", str(tmp_path / "clean.jsonl"), *RASTER, "--json")
    r1 = cli("sweep", "--port", base + "&drop=0.05&flip=0.05&dup=0.05", "--out", str(tmp_path / "faulty.jsonl"),
             *RASTER, "--json")
    assert r0.returncode == 0 and r1.returncode == 0, r1.stderr
    link = json.loads(r1.stdout)["link"]
    assert link["retries"] > 0 and link["crc_errors"] > 0
    keys = ("index", "yaw", "pitch", "samples", "device_time_ms")
    clean, faulty = points(tmp_path / "clean.jsonl"), points(tmp_path / "faulty.jsonl")
    assert len(faulty) == 64 and [[p[k] for k in keys] for p in faulty] == [[p[k] for k in keys] for p in clean]


def test_5pct_faults_on_a_streamed_sweep_at_cli_defaults(tmp_path):
    out = tmp_path / "yaw.jsonl"
    r = cli("sweep", "--port", "mock://?preset=bench&seed=42&time_scale=0&drop=0.05&flip=0.05&dup=0.05",
            "--axis", "yaw", "--samples", "4", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    pts = points(out)
    assert [p["index"] for p in pts] == list(range(101))
    assert worst_z(pts)[0] <= 6


def test_10pct_faults_complete_with_the_documented_retry_option(tmp_path):
    out = tmp_path / "r.jsonl"
    r = cli("sweep", "--port", "mock://?preset=bench&seed=43&time_scale=0&drop=0.1&flip=0.1&dup=0.1",
            "--axis", "raster", "--cells", "6", "--cell-deg", "16", "--samples", "4", "--settle-ms", "0",
            "--retries", "10", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["points"] == 36
    assert worst_z(points(out))[0] <= 6


@pytest.fixture
def tcp_mock():
    made = []

    def make(time_scale: float = 0.0, outages=None, seed: int = 44) -> TcpServer:
        dev = MockModule("bench", seed=seed, time_scale=time_scale)
        srv = TcpServer(dev, outages=outages)
        srv.start()
        made.append((srv, dev))
        return srv

    yield make
    for srv, dev in made:
        srv.stop()
        dev.stop()


def test_silent_outages_longer_than_the_old_limit_are_survived_at_defaults(tmp_path, tcp_mock):
    # 2.5 s of silence every 4 s: the old client gave up after about 1.2 s; the re-sends now wait longer.
    # Real time (time_scale 1): the raster lasts about 10 s, so it meets at least two outages on any host
    srv = tcp_mock(time_scale=1.0, outages=(4.0, 2.5))
    out = tmp_path / "r.jsonl"
    r = cli("sweep", "--port", srv.url, *RASTER, "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["link"]["timeouts"] >= 3 and srv.bytes_silenced > 0
    pts = points(out)
    assert [p["index"] for p in pts] == list(range(64)) and worst_z(pts)[0] <= 6


def test_a_silence_longer_than_the_retries_is_ridden_out_within_reconnect_s(tmp_path, tcp_mock):
    srv = tcp_mock(time_scale=1.0, outages=(4.0, 2.5))  # a raster of about 10 s meets an outage on any host
    out = tmp_path / "r.jsonl"
    r = cli("sweep", "--port", srv.url, *RASTER, "--out", str(out), "--json", "--retries", "1")
    assert r.returncode == 0, r.stderr
    assert "waiting up to 10 s for the module to answer" in r.stderr and "answering again" in r.stderr
    assert json.loads(r.stdout)["link"]["outages"] >= 1
    pts = points(out)
    assert [p["index"] for p in pts] == list(range(64)) and worst_z(pts)[0] <= 6


def test_a_link_that_stays_silent_gives_up_with_the_resume_command(tmp_path, tcp_mock):
    srv = tcp_mock(time_scale=1.0, outages=(1000.0, 998.5))  # 1.5 s of link (a raster takes 4 s), then silence
    out = tmp_path / "r.jsonl"
    r = cli("sweep", "--port", srv.url, *RASTER, "--out", str(out), "--reconnect-s", "1", "--retries", "2")
    assert r.returncode == 2
    line = [ln for ln in r.stderr.splitlines() if ln.startswith("seres-hil sweep:") and "continue with" in ln]
    assert line, r.stderr
    assert f"continue with: seres-hil sweep --resume {out} --port {srv.url} --retries 2 --reconnect-s 1" in line[0]
    stop = read_records(out)[-1]
    assert stop["record"] == "stop" and stop["status"] == "error" and "silent" in stop["error"]


def test_a_second_host_on_a_tcp_mock_is_refused_and_the_first_keeps_the_link(tmp_path, tcp_mock):
    srv = tcp_mock(time_scale=1.0)
    first = subprocess.Popen([sys.executable, "-m", "seres_hil", "sweep", "--port", srv.url, "--axis", "pitch",
                              "--samples", "2", "--settle-ms", "150", "--out", str(tmp_path / "a.jsonl"),
                              "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while len(_points_or_none(tmp_path / "a.jsonl")) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        r = cli("sweep", "--port", srv.url, "--axis", "yaw", "--out", str(tmp_path / "b.jsonl"))
        assert r.returncode == 2 and "busy" in r.stderr and "one host at a time" in r.stderr, r.stderr
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
        assert not (tmp_path / "b.jsonl").exists()
        assert first.poll() is None  # still sweeping, undisturbed
        n = len(points(tmp_path / "a.jsonl"))
        deadline = time.monotonic() + 30
        while len(points(tmp_path / "a.jsonl")) < n + 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 1 and "Traceback" not in err, err
    got = points(tmp_path / "a.jsonl")
    assert len(got) >= n + 3 and [p["index"] for p in got] == list(range(len(got)))
    assert read_records(tmp_path / "a.jsonl")[-1]["status"] == "interrupted"
    assert srv.refused == 1


class FlakyPortModule(Module):
    """A module whose port raises raw pyserial errors from the ``fail_from``-th request on."""

    fail_from = 10**9

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.requests = 0

    def _request_once(self, *a, **kw):
        self.requests += 1
        if self.requests >= self.fail_from:
            raise serial.SerialException("device reports readiness to read but returned no data")
        return super()._request_once(*a, **kw)

    def reconnect(self):
        self.counters.reconnects += 1  # "back" at once, and failing again


def test_raw_pyserial_errors_never_escape_the_link():
    with FlakyPortModule("mock://?preset=bench&seed=1&time_scale=0", reconnect_s=5) as mod:
        mod.fail_from = 1
        with pytest.raises(Disconnected, match="connection lost"):
            mod.move(10, 10)
        assert mod.counters.reconnects >= 2


def test_the_runner_writes_a_stop_record_and_parks_whatever_ends_the_run():
    recs: list[dict] = []
    with FlakyPortModule("mock://?preset=bench&seed=1&time_scale=0", reconnect_s=5) as mod:
        mod.fail_from = mod.requests + 25
        aborts = []
        real_abort = mod.abort
        mod.abort = lambda: (aborts.append(1), real_abort())  # type: ignore[method-assign]
        status = SweepRunner(mod, SweepPlan(axis="raster", n_cells=4, cell_deg=20, samples=2, settle_ms=0),
                             RunSetup(), [recs.append]).run()
    assert status == "error" and aborts
    assert recs[0]["record"] == "start" and recs[-1]["record"] == "stop" and recs[-1]["status"] == "error"
    assert "connection lost" in recs[-1]["error"] and 0 < recs[-1]["points"] < 16


def test_an_unexpected_exception_still_ends_with_a_stop_record():
    recs: list[dict] = []
    with Module("mock://?preset=bench&seed=1&time_scale=0") as mod:
        calls = {"n": 0}
        real_read = mod.read

        def read(*a, **kw):
            calls["n"] += 1
            if calls["n"] == 3:
                raise RuntimeError("a bug in a caller's hook")
            return real_read(*a, **kw)

        mod.read = read  # type: ignore[method-assign]
        status = SweepRunner(mod, SweepPlan(axis="raster", n_cells=4, cell_deg=20, samples=2, settle_ms=0),
                             RunSetup(), [recs.append]).run()
    assert status == "error" and recs[-1]["record"] == "stop" and recs[-1]["points"] == 2
    assert recs[-1]["error"] == "RuntimeError: a bug in a caller's hook"


def test_a_stale_sweep_is_refused_or_taken_over_and_said_so(tmp_path, mock_factory):
    mock = mock_factory("--preset", "bench", "--seed", "6", "--time-scale", "1")
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "sweep", "--port", mock.port, "--axis", "yaw",
                             "--samples", "2", "--settle-ms", "400", "--out", str(tmp_path / "y.jsonl"),
                             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(_points_or_none(tmp_path / "y.jsonl")) < 3:
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # the module streams on, busy: a raster refuses before it writes anything, and says how to go on
    r = cli("sweep", "--port", mock.port, *RASTER, "--out", str(tmp_path / "r.jsonl"))
    assert r.returncode == 2 and "still running a sweep" in r.stderr and "--take-over" in r.stderr
    assert not (tmp_path / "r.jsonl").exists()
    r = cli("move", "10", "10", "--port", mock.port)
    assert r.returncode == 2 and "--take-over" in r.stderr
    r = cli("status", "--port", mock.port, "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["busy"] is True and "seres-hil abort" in r.stderr
    r = cli("move", "10", "10", "--port", mock.port, "--take-over", "--json")
    assert r.returncode == 0 and "aborting it" in r.stderr, r.stderr
    assert json.loads(r.stdout)["reported"] == pytest.approx([10, 10], abs=1.5)


def _points_or_none(path) -> list[dict]:
    try:
        return points(path)
    except (ValueError, FileNotFoundError):
        return []


def test_policy_options_are_checked_in_one_line():
    for opt, bad in (("--timeout", "0"), ("--retries", "-1"), ("--backoff", "0.5"), ("--reconnect-s", "nan")):
        r = cli("ping", "--port", "mock://?time_scale=0", opt, bad)
        assert r.returncode == 2 and opt in r.stderr, (opt, r.stderr)
    with pytest.raises(ValueError, match="backoff"):
        Module("mock://", backoff=0.2)
    assert issubclass(Disconnected, LinkError)
