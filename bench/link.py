"""Link benchmark: protocol round trips against a bare pty echo, and sweep streaming against wire capacity.

    python bench/link.py [--json] [--n 2000]

* ``ping_rtt_median_us`` / ``ping_rtt_p99_us``: ``Module.ping()`` to the mock (``python -m mock_device``, a
  separate process on a pty, time scale 0), through the full client: encode, write, read, decode, match.
* ``raw_echo_rtt_median_us``: the same-size write and read-back with bare pyserial over the same kind of
  pty, the echo run in this same process (a thread on the master side) — the baseline the issue defines.
* ``rtt_ratio`` = ping median / raw echo median. Target ≤ 1.5.
* ``raw_echo_subprocess_rtt_median_us`` and ``rtt_ratio_vs_subprocess_echo``: the same echo in a separate
  process, which avoids the in-process thread hand-off and so is a much stricter baseline (reported for
  transparency; no target).
* ``stream_wire_fraction``: a SWEEP of SAMPLE frames with the mock emulating 115200-baud wire time
  (``--baud 115200``, servos instant): payload bytes received per second / (115200 / 10). Target ≥ 0.9.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import serial

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import protocol as p  # noqa: E402
from protocol import messages as m  # noqa: E402
from seres_hil.link import Module  # noqa: E402

ECHO = r"""
import os, pty, sys, tty
master, slave = pty.openpty()
tty.setraw(slave)
print(os.ttyname(slave), flush=True)
while True:
    try:
        data = os.read(master, 4096)
    except OSError:
        continue
    if data:
        os.write(master, data)
"""


def start(cmd: list[str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    if not line:
        proc.kill()
        raise SystemExit(f"{' '.join(cmd)}: printed no port")
    return proc, line


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def _echo_rtts(path: str, n: int, size: int) -> list[float]:
    ser = serial.Serial(path, timeout=1.0)
    payload = bytes(range(1, size + 1))
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        ser.write(payload)
        got = b""
        while len(got) < size:
            got += ser.read(size - len(got))
        out.append(time.perf_counter() - t0)
    ser.close()
    return out


def raw_echo_in_process(n: int, size: int) -> list[float]:
    """Bare pyserial against an echo thread of this process on the master side of a raw pty."""
    import pty
    import select
    import threading
    import tty

    master, slave = pty.openpty()
    tty.setraw(slave)
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            if select.select([master], [], [], 0.1)[0]:
                os.write(master, os.read(master, 4096))

    t = threading.Thread(target=echo, daemon=True)
    t.start()
    try:
        return _echo_rtts(os.ttyname(slave), n, size)
    finally:
        stop.set()
        t.join(1)
        os.close(master)
        os.close(slave)


def raw_echo(n: int, size: int) -> list[float]:
    """Bare pyserial against a minimal echo process on a raw pty."""
    proc, path = start([sys.executable, "-c", ECHO])
    try:
        return _echo_rtts(path, n, size)
    finally:
        proc.kill()


def ping_rtts(n: int) -> list[float]:
    proc, path = start([sys.executable, "-m", "mock_device", "--preset", "ideal", "--time-scale", "0"])
    try:
        with Module(path) as mod:
            for _ in range(50):
                mod.ping()
            return [mod.ping() for _ in range(n)]
    finally:
        proc.terminate()
        proc.wait(5)


def stream_fraction(baud: int = 115200) -> dict:
    proc, path = start([sys.executable, "-m", "mock_device", "--preset", "ideal", "--time-scale", "0",
                        "--baud", str(baud)])
    try:
        with Module(path, timeout=1.0) as mod:
            frame_bytes = 0
            n = 0
            t_first = t_last = None
            for pt in mod.sweep("yaw", -50, 50, 0.25, samples=24):
                now = time.perf_counter()
                size = len(p.encode(m.Sample(pt.index, 0, 0, pt.face, 0, pt.samples), 1))
                if t_first is None:
                    t_first = now  # time from the first sample's arrival: excludes the request's own trip
                else:
                    frame_bytes += size
                t_last = now
                n += 1
            dt = (t_last or 0) - (t_first or 0)
            rate = frame_bytes / dt if dt > 0 else float("nan")
            return {"stream_points": n, "stream_bytes_per_s": round(rate, 1),
                    "wire_bytes_per_s": baud / 10, "stream_wire_fraction": round(rate / (baud / 10), 4)}
    finally:
        proc.terminate()
        proc.wait(5)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--n", type=int, default=2000, help="round trips per measurement")
    a = ap.parse_args()
    ping_size = len(p.encode(m.Ping(0), 1))
    raw = raw_echo_in_process(a.n, ping_size)
    raw_sub = raw_echo(a.n, ping_size)
    ping = ping_rtts(a.n)
    res = {
        "ping_rtt_median_us": round(statistics.median(ping) * 1e6, 1),
        "ping_rtt_p99_us": round(pct(ping, 0.99) * 1e6, 1),
        "raw_echo_rtt_median_us": round(statistics.median(raw) * 1e6, 1),
        "raw_echo_rtt_p99_us": round(pct(raw, 0.99) * 1e6, 1),
        "raw_echo_subprocess_rtt_median_us": round(statistics.median(raw_sub) * 1e6, 1),
    }
    res["rtt_ratio"] = round(res["ping_rtt_median_us"] / res["raw_echo_rtt_median_us"], 3)
    res["rtt_ratio_vs_subprocess_echo"] = round(res["ping_rtt_median_us"] / res["raw_echo_subprocess_rtt_median_us"], 3)
    res.update(stream_fraction())
    res["targets"] = {"rtt_ratio": "<= 1.5", "stream_wire_fraction": ">= 0.9"}
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
