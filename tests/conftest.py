"""Shared fixtures: a mock module on a real pseudo-terminal, and scripted fake devices."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
import threading
import tty
from pathlib import Path
from typing import Callable, Iterator

import pytest

import protocol as p

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="session")
def _records_outside_the_repo(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Commands write test records to $SERES_DATA (else ./seres-hil-data): keep the tests' out of the tree."""
    os.environ["SERES_DATA"] = str(tmp_path_factory.mktemp("seres-data"))


class MockProcess:
    """``python -m mock_device ARGS`` in a subprocess; ``.port`` is the first line it printed."""

    def __init__(self, *args: str):
        self.proc = subprocess.Popen([sys.executable, "-m", "mock_device", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, cwd=ROOT)
        assert self.proc.stdout is not None
        self.port = self.proc.stdout.readline().strip()
        if not self.port:
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise RuntimeError(f"mock printed no port: {err}")

    def readline(self) -> str:
        assert self.proc.stdout is not None
        return self.proc.stdout.readline().strip()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


@pytest.fixture
def mock_factory() -> Iterator[Callable[..., MockProcess]]:
    made: list[MockProcess] = []

    def make(*args: str) -> MockProcess:
        mp = MockProcess(*args)
        made.append(mp)
        return mp

    yield make
    for mp in made:
        mp.stop()


@pytest.fixture
def mock_port(mock_factory) -> str:
    """A bench-preset mock on a pty, instant time, seed 1; the beacon at (17°, 17°)."""
    return mock_factory("--preset", "bench", "--source", "17,17", "--seed", "1", "--time-scale", "0").port


class FakeDevice:
    """A scripted device on a real pty: ``respond(frame) -> list of (msg, seq)`` decides every reply."""

    def __init__(self, respond: Callable[[p.Frame], list[tuple[object, int]]]):
        self.master, slave = pty.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave
        self.respond = respond
        self.received: list[p.Frame] = []
        self._stop = False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        dec = p.Decoder()
        import select

        while not self._stop:
            r, _, _ = select.select([self.master], [], [], 0.05)
            if not r:
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError:
                continue
            for item in dec.feed(data):
                if isinstance(item, p.Frame):
                    self.received.append(item)
                    for msg, seq in self.respond(item):
                        os.write(self.master, msg if isinstance(msg, bytes) else p.encode(msg, seq))

    def close(self) -> None:
        self._stop = True
        self._t.join(1)
        os.close(self.master)
        os.close(self._slave)


@pytest.fixture
def fake_device() -> Iterator[Callable[..., FakeDevice]]:
    made: list[FakeDevice] = []

    def make(respond) -> FakeDevice:
        d = FakeDevice(respond)
        made.append(d)
        return d

    yield make
    for d in made:
        d.close()
