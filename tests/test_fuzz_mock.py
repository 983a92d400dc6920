"""10⁵ random and mutated frames into the mock module's parser (issue: Faults, "Fuzzing").

No crash, no hang (the firmware thread keeps answering), and the module's own counters account for every
delimited run it received: good-CRC frames + CRC errors + framing errors = runs fed.
"""

from __future__ import annotations

import random
import threading
import time

from protocol import messages as m
from mock_device.device import MockModule
from test_fuzz import fuzz_stream

import protocol as p


class Sink:
    """A link that keeps the module's output for decoding."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.lock = threading.Lock()

    def write(self, data: bytes) -> None:
        with self.lock:
            self.data += data

    def disconnect(self) -> None:
        pass


def test_100k_fuzzed_frames_into_the_mock():
    data, n, _ = fuzz_stream(100_000, seed=9, exclude=(m.Sweep,))
    runs = data.split(b"\x00")[:-1]
    dev = MockModule("ideal", seed=1, time_scale=0)
    sink = Sink()
    dev.attach(sink)
    dev.start()
    try:
        assert dev.wait_ready()
        rng = random.Random(3)
        i = 0
        deadline = time.monotonic() + 120
        while i < len(runs):
            chunk = runs[i] + b"\x00"  # a few frames at a time, within the module's 256-byte receive buffer
            i += 1
            while i < len(runs) and len(chunk) + len(runs[i]) < 250 and rng.random() < 0.7:
                chunk += runs[i] + b"\x00"
                i += 1
            dev.feed(chunk)
            while dev.rx_waiting and time.monotonic() < deadline:
                time.sleep(0)  # let the firmware drain its 256-byte receive buffer
            assert time.monotonic() < deadline, "mock stopped consuming input (hang)"
        c = dev.counters
        assert c.overruns == 0
        assert c.frames_rx + c.crc_errors + c.framing_errors == n
        # still alive and correct afterwards
        before = len(sink.data)
        dev.feed(b"\x00" + p.encode(m.Ping(0xC0FFEE), 4242))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5:
            with sink.lock:
                tail = bytes(sink.data[before:])
            pongs = [f for f in p.Decoder().feed(tail) if isinstance(f, p.Frame) and isinstance(f.msg, m.Pong)]
            if pongs:
                break
            time.sleep(0.01)
        assert pongs and pongs[-1].msg.token == 0xC0FFEE and pongs[-1].seq == 4242
    finally:
        dev.stop()
