"""Link benchmark: protocol round trips against a bare pty echo, and sweep streaming against wire capacity.

    python bench/link.py [--json] [--n 2000] [--rounds 5] [--sweeps 3] [--no-pin]

* ``ping_rtt_median_us`` / ``ping_rtt_p99_us``: ``Module.ping()`` to the mock (``python -m mock_device``, a
  separate process on a pty, time scale 0), through the full client: encode, write, read, decode, match.
* ``raw_echo_rtt_median_us``: the same-size write and read-back with bare pyserial over the same kind of
  pty, the echo run in this same process (a thread on the master side): the baseline of the target.
* ``rtt_ratio`` = ping median / raw echo median. Target ≤ 1.5.
* ``raw_echo_subprocess_rtt_median_us`` and ``rtt_ratio_vs_subprocess_echo``: the same echo in a separate
  process, which avoids the in-process thread hand-off and so is a much stricter baseline (reported for
  transparency; no target).
* ``stream_wire_fraction``: a SWEEP of SAMPLE frames with the mock emulating 115200-baud wire time
  (``--baud 115200``, servos instant): payload bytes received per second / (115200 / 10), the median of
  ``--sweeps`` sweeps of 401 points (about 2.4 s each; every run is listed in ``stream_wire_fraction_runs``).
  Target ≥ 0.9. On a shared VM the mock's CPU is sometimes not scheduled for 20–100 ms; its emulated UART
  then catches up only as far as its 256-byte TX buffer reaches, so one such stall costs a sweep a few
  per cent, and the median keeps a single stall from deciding the figure.

Conditions. The host side (this process's main thread) runs on one CPU and every device side (the echo
thread, the echo process, the mock) on another, as with real hardware, where the module is a processor of
its own (``pinned`` in the output; ``--no-pin`` leaves placement to the scheduler). Unpinned, the kernel
sometimes puts both ends on one core and sometimes not, and a round trip costs about 11 µs or 60–90 µs
accordingly, so an unpinned ratio says more about placement than about the code. The echo and the ping
are measured in alternating rounds and pooled, so both see the same spells of load.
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


def cpu_pair() -> tuple[int, int] | None:
    """(host CPU, device CPU): two CPUs this process may run on, or None if it has only one."""
    cpus = sorted(os.sched_getaffinity(0))
    return (cpus[0], cpus[1]) if len(cpus) >= 2 else None


DEVICE_CPU: int | None = None  # set by main(): where device-side processes and threads run


def _pin_device_side() -> None:
    if DEVICE_CPU is not None:
        os.sched_setaffinity(0, {DEVICE_CPU})


def start(cmd: list[str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT, preexec_fn=_pin_device_side)
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    if not line:
        proc.kill()
        raise SystemExit(f"{' '.join(cmd)}: printed no port")
    return proc, line


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def echo_rtts(ser: serial.Serial, n: int, size: int) -> list[float]:
    """``n`` round trips of ``size`` bytes with bare pyserial: write, read back. Seconds."""
    payload = bytes(range(1, size + 1))
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        ser.write(payload)
        got = b""
        while len(got) < size:
            got += ser.read(size - len(got))
        out.append(time.perf_counter() - t0)
    return out


class EchoThread:
    """An echo on the master side of a raw pty, run by a thread of this process; ``path`` is the slave."""

    def __init__(self) -> None:
        import pty
        import threading
        import tty

        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import select

        if DEVICE_CPU is not None:
            import threading

            os.sched_setaffinity(threading.get_native_id(), {DEVICE_CPU})
        while not self._stop.is_set():
            if select.select([self.master], [], [], 0.1)[0]:
                os.write(self.master, os.read(self.master, 4096))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1)
        os.close(self.master)
        os.close(self.slave)


def round_trips(n: int, rounds: int, size: int) -> dict[str, list[float]]:
    """PING through ``Module`` to the mock, and the two bare echoes, in ``rounds`` alternating batches."""
    echo_proc, echo_path = start([sys.executable, "-c", ECHO])  # processes first: no thread runs at fork
    mock, mock_path = start([sys.executable, "-m", "mock_device", "--preset", "ideal", "--time-scale", "0"])
    echo_thread = EchoThread()
    out: dict[str, list[float]] = {"ping": [], "echo": [], "echo_subprocess": []}
    try:
        with (serial.Serial(echo_thread.path, timeout=1.0) as ser_t, serial.Serial(echo_path, timeout=1.0) as ser_p,
              Module(mock_path) as mod):  # fmt: skip
            for _ in range(50):  # warm-up
                mod.ping()
            echo_rtts(ser_t, 50, size)
            echo_rtts(ser_p, 50, size)
            per = max(1, n // rounds)
            for _ in range(rounds):
                out["echo"] += echo_rtts(ser_t, per, size)
                out["ping"] += [mod.ping() for _ in range(per)]
                out["echo_subprocess"] += echo_rtts(ser_p, per, size)
    finally:
        echo_thread.close()
        echo_proc.kill()
        mock.terminate()
        mock.wait(5)
    return out


def stream_fraction(sweeps: int = 3, baud: int = 115200) -> dict:
    """``sweeps`` sweeps through one mock; the median rate as a fraction of the wire's."""
    proc, path = start([sys.executable, "-m", "mock_device", "--preset", "ideal", "--time-scale", "0",
                        "--baud", str(baud)])
    try:
        with Module(path, timeout=1.0) as mod:
            runs = [_sweep_rate(mod) for _ in range(sweeps)]
    finally:
        proc.terminate()
        proc.wait(5)
    rate = statistics.median(r for _, r in runs)
    return {"stream_points": runs[0][0], "stream_bytes_per_s": round(rate, 1), "wire_bytes_per_s": baud / 10,
            "stream_wire_fraction": round(rate / (baud / 10), 4),
            "stream_wire_fraction_runs": [round(r / (baud / 10), 4) for _, r in runs]}


def _sweep_rate(mod: Module) -> tuple[int, float]:
    """(points, SAMPLE frame bytes per second) of one sweep, timed from the first sample's arrival."""
    frame_bytes = 0
    n = 0
    t_first = t_last = None
    for pt in mod.sweep("yaw", -50, 50, 0.25, samples=24):
        now = time.perf_counter()
        size = len(p.encode(m.Sample(pt.index, 0, 0, pt.face, 0, pt.samples), 1))
        if t_first is None:
            t_first = now  # excludes the request's own trip
        else:
            frame_bytes += size
        t_last = now
        n += 1
    dt = (t_last or 0) - (t_first or 0)
    return n, frame_bytes / dt if dt > 0 else float("nan")


def main() -> int:
    global DEVICE_CPU
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--n", type=int, default=2000, help="round trips per measurement")
    ap.add_argument("--rounds", type=int, default=5, help="alternating batches the round trips are split into")
    ap.add_argument("--no-pin", action="store_true", help="do not pin host and device sides to separate CPUs")
    ap.add_argument("--sweeps", type=int, default=3, help="streaming sweeps; the median is reported")
    a = ap.parse_args()
    pair = None if a.no_pin else cpu_pair()
    if pair is not None:
        os.sched_setaffinity(0, {pair[0]})
        DEVICE_CPU = pair[1]
    ping_size = len(p.encode(m.Ping(0), 1))
    rt = round_trips(a.n, a.rounds, ping_size)
    ping, raw, raw_sub = rt["ping"], rt["echo"], rt["echo_subprocess"]
    res: dict = {
        "pinned": {"host_cpu": pair[0], "device_cpu": pair[1]} if pair else None,
        "ping_rtt_median_us": round(statistics.median(ping) * 1e6, 1),
        "ping_rtt_p99_us": round(pct(ping, 0.99) * 1e6, 1),
        "raw_echo_rtt_median_us": round(statistics.median(raw) * 1e6, 1),
        "raw_echo_rtt_p99_us": round(pct(raw, 0.99) * 1e6, 1),
        "raw_echo_subprocess_rtt_median_us": round(statistics.median(raw_sub) * 1e6, 1),
    }
    res["rtt_ratio"] = round(res["ping_rtt_median_us"] / res["raw_echo_rtt_median_us"], 3)
    res["rtt_ratio_vs_subprocess_echo"] = round(res["ping_rtt_median_us"] / res["raw_echo_subprocess_rtt_median_us"], 3)
    res.update(stream_fraction(a.sweeps))
    res["targets"] = {"rtt_ratio": "<= 1.5", "stream_wire_fraction": ">= 0.9"}
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
