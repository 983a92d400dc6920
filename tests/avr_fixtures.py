"""Shared by the tests/test_firmware_*.py files split from test_firmware_avr.py: the golden vectors, the
built images, one simulator per test module (real-time pacing) with a raw client, and small request helpers."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from protocol import codec as pc
from protocol import messages as m
from seres_hil import sim as S

VECTORS = json.loads((Path(__file__).resolve().parent.parent / "protocol" / "vectors.json").read_text())
GOLDEN = {f["name"]: f for f in VECTORS["frames"]}
GARBAGE = {g["name"]: g for g in VECTORS["garbage"]}
SOURCE = (10.0, 5.0)


@pytest.fixture(scope="session", name="built")
def built_fixture():
    missing = S.missing_tools()
    if missing:
        pytest.skip(f"AVR toolchain / simavr not installed: {', '.join(missing)} (firmware/install-deps.sh)")
    return S.build()


@pytest.fixture(scope="module", name="sim")
def sim_fixture(built):
    s = S.Simulator(preset="ideal", source=SOURCE, seed=3, speed=1.0, do_build=False)
    s.start()
    # the first client sees the boot announcement (the CPU is held until the pty is opened)
    with S.RawClient(s.port) as c:
        s.boot = c.receive(3.0)
    yield s
    rc = s.stop()
    assert rc == 0, s.stderr_tail


@pytest.fixture(name="client")
def client_fixture(sim):
    with S.RawClient(sim.port, timeout=3.0) as c:
        yield c


def frames_until(c: S.RawClient, cls, timeout: float) -> list:
    """All frames up to and including the first of type ``cls``."""
    out = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        item = c.receive(deadline - time.monotonic())
        if item is None:
            break
        assert isinstance(item, pc.Frame), f"firmware sent an undecodable frame: {item}"
        out.append(item)
        if isinstance(item.msg, cls):
            return out
    raise AssertionError(f"no {cls.__name__} within {timeout} s; got {[type(f.msg).__name__ for f in out]}")


def status(c: S.RawClient) -> m.Status:
    return c.request(m.StatusRequest()).msg


def set_config(c: S.RawClient, key: int, value: int) -> None:
    r = c.request(m.ConfigSet(key, value)).msg
    assert r == m.Config(key, value)
