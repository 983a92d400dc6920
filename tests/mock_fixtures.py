"""Shared by the tests/test_mock_*.py files split from test_mock_device.py: the mock on a pty, a pyserial
client for it, and small request helpers. Importing this registers the mock:// URL handler with pyserial."""

from __future__ import annotations

from pathlib import Path

import pytest
import serial

from mock_device import MockModule
from mock_device.pty_server import PtyServer
from mock_device.testing import FrameClient
from protocol.messages import (
    Done,
    Error,
    Status,
    StatusRequest,
)

ROOT = Path(__file__).resolve().parents[1]
IDEAL_PEAK = round(1023 * 0.12)  # on-axis counts of the ideal preset at 30 cm, no noise

if "mock_device" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("mock_device")


@pytest.fixture(name="serve")
def serve_fixture():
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


@pytest.fixture(name="connect")
def connect_fixture():
    """connect(path_or_url) -> FrameClient on a real pyserial port; closed afterwards."""
    ports: list[serial.SerialBase] = []

    def _connect(where: str) -> FrameClient:
        port = serial.serial_for_url(where, timeout=0.01) if "://" in where else serial.Serial(where, timeout=0.01)
        ports.append(port)
        return FrameClient(port)

    yield _connect
    for p in ports:
        p.close()


@pytest.fixture(name="ideal")
def ideal_fixture(serve, connect):
    """(client, module) for the ideal preset, beacon at (0, 0)."""
    dev, path = serve()
    return connect(path), dev


def status(c: FrameClient, seq: int) -> Status:
    msg = c.request(StatusRequest(), seq)
    assert isinstance(msg, Status)
    return msg


def sweep_frames(c: FrameClient, seq: int, timeout: float = 5.0) -> list:
    return c.frames(timeout=timeout, until=lambda f: f.seq == seq and isinstance(f.msg, (Done, Error)))
