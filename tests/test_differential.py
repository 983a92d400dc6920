"""Differential test: one scripted conversation against the mock and against the firmware under simavr.

The same bytes go to both devices over a real pty — requests, duplicates, error paths, garbage, a
sweep run to its end and one aborted (with a duplicate ABORT), a SWEEP re-sent after its DONE, a single
write over 256 bytes, a receive-ring overrun, and a reset. Every frame that comes back is compared field by
field. Excluded, because they are physics or timing and not protocol: ``uptime_ms``; ADC sample values
(their count is compared); READING_STATS ``sum``, ``sum_sq``, ``min``, ``max`` (``count`` is compared);
HELLO ``boot_count`` is compared as the change since the first HELLO; CAPABILITIES bits 0x10-0x1F (the
firmware implements the on-board EIM/Bayes messages and, in its test image, the STALL hook; the mock does
not — every other bit is compared); of a LOCATE_STEP only the reading number, and for the first reading
the candidate and pose (the policy's choice from the uniform prior, deterministic), and of a LOCATE_RESULT
after readings its status, readings and model CRC (the rest follows the readings' noise). Replies to requests sent in one write are compared per seq, in the
order each seq's frames arrived: the interleaving of different seqs follows the wire's timing, which the
two devices do not share (the mock has no input wire time).

A reset is the mock's ``reset()`` and, on the firmware, the 0x1F STALL test hook of the test image (its ACK
is the one frame not compared). Poses are on the firmware's 0.2° pulse grid, where both report the
command exactly (ideal preset). Skipped only when simavr or the AVR toolchain is missing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterator

import pytest

from mock_device import MockModule
from mock_device.pty_server import PtyServer
from mock_device.testing import raw_frame
from protocol import codec as pc
from protocol import messages as m
from seres_hil import sim as S

pytestmark = pytest.mark.avr

STALL_SEQ = 0x7777  # the firmware's reset hook; its ACK is not part of the transcript
Item = "pc.Frame | pc.FrameError"


# --- the conversation ----------------------------------------------------------------------------------------
@dataclass
class Step:
    """Write ``send`` (one write), then collect until ``until`` holds on what came back, then until quiet."""

    name: str
    send: bytes = b""
    until: Callable[[list], bool] = lambda got: True
    quiet_s: float = 0.3
    timeout_s: float = 6.0
    pause_s: float = 0.0  # before writing
    then: bytes = b""  # a second write, ``then_after_s`` after the first
    then_after_s: float = 0.0
    reset: bool = False  # reset the module first (then collect its boot HELLO)


def ob_crc(data: bytes) -> int:
    from protocol import onboard as ob

    return ob.crc32(data)


def f(msg: m.Message, seq: int) -> bytes:
    return pc.encode(msg, seq)


def n_frames(n: int) -> Callable[[list], bool]:
    return lambda got: len(got) >= n


def has(cls: type[m.Message], seq: int | None = None) -> Callable[[list], bool]:
    return lambda got: any(isinstance(g, pc.Frame) and isinstance(g.msg, cls) and (seq is None or g.seq == seq)
                           for g in got)


def crc_flipped(frame: bytes) -> bytes:
    b = bytearray(frame)
    b[5] ^= 0x10
    return bytes(b)


SWEEP_FULL = m.Sweep(m.Axis.PITCH, 0, 0, 1000, 500, 0, 2, 40, 0)  # 3 points
SWEEP_LONG = m.Sweep(m.Axis.YAW, 0, 3000, 5000, 500, 1000, 1, 1500, 50)  # 5 points, 1.5 s settle each
MOVE = m.Move(1000, -500)


def small_image():
    """A 12 x 12 model image (10° nodes): a Gaussian lobe, quick to write at 8.5 ms per EEPROM byte."""
    import numpy as np

    from protocol import onboard as ob

    ax = -55.0 + 10.0 * np.arange(12)
    dy, dp = np.meshgrid(ax, ax, indexing="ij")
    tab = np.rint(4 + 240 * np.exp(-(dy**2 + dp**2) / (2 * 15.0**2))).astype(np.uint8)
    return ob.ModelImage(12, 12, -55 * 256, -55 * 256, 10 * 256, 128, 32, 7, 900, (36,) * 17, (8,) * 17, tab)


IMAGE = small_image().to_bytes()


def conversation() -> list[Step]:
    """The script. Seqs are fixed, so both devices see byte-identical input."""
    return [
        Step("hello", f(m.HelloRequest(1), 100), n_frames(1)),
        Step("capabilities", f(m.CapabilitiesRequest(), 101), n_frames(1)),
        Step("ping", f(m.Ping(0xDEADBEEF), 102), n_frames(1)),
        Step("ping seq reused with another body: executed", f(m.Ping(7), 102), n_frames(1)),
        Step("config", f(m.ConfigGet(m.ConfigKey.SETTLE_MS), 103) + f(m.ConfigSet(m.ConfigKey.SERVO_SPEED, 30000), 104)
             + f(m.ConfigSet(m.ConfigKey.SERVO_SPEED, 20000), 105) + f(m.ConfigSet(m.ConfigKey.SETTLE_MS, 5001), 106)
             + f(m.ConfigSet(9, 1), 107) + f(m.ConfigGet(0), 108), n_frames(6)),
        Step("move", f(MOVE, 110), n_frames(1)),
        Step("move duplicate: cached reply", f(MOVE, 110), n_frames(1)),
        Step("move out of range", f(m.Move(5001, 0), 111) + f(m.Move(0, -5001), 112), n_frames(2)),
        Step("read raw, stats, bad", f(m.Read(0, 4), 113) + f(m.Read(3, 100), 114) + f(m.Read(0, 0), 115)
             + f(m.Read(4, 1), 116) + f(m.Read(0, 4097), 117), n_frames(5)),
        Step("protocol errors", raw_frame(2, m.Ping.TYPE, 120, b"\0\0\0\0") + raw_frame(1, 0x42, 121)
             + raw_frame(1, m.Move.TYPE, 122, b"\1\2") + f(m.Pong(1, 2), 123) + raw_frame(1, 0x1A, 124)
             + raw_frame(1, 0x0B, 125) + raw_frame(1, m.CapabilitiesRequest.TYPE, 126, b"\0")
             + f(m.HelloRequest(2), 127) + raw_frame(1, m.Sweep.TYPE, 128, b"\0"), n_frames(9)),
        Step("garbage, then a status", bytes.fromhex("ff13370a00") + crc_flipped(f(MOVE, 129)) + b"\x01" * 200
             + b"\x00" + bytes.fromhex("020100") + b"\x00\x00\x00" + f(m.StatusRequest(), 130), n_frames(1)),
        Step("bad sweeps (and a duplicate of one: cached error)", f(m.Sweep(0, 0, 0, 1000, 0, 0, 1, 0, 0), 131)
             + f(m.Sweep(0, 0, 0, 1000, -100, 0, 1, 0, 0), 132) + f(m.Sweep(1, 0, 0, 1000, 100, 0, 25, 0, 0), 133)
             + f(m.Sweep(0, 0, -6000, 0, 100, 0, 1, 0, 0), 134) + f(m.Sweep(1, 0, 0, 1000, 100, 9000, 1, 0, 0), 135)
             + f(m.Sweep(2, 0, 0, 1000, 100, 0, 1, 0, 0), 136) + f(m.Sweep(0, 4, 0, 1000, 100, 0, 1, 0, 0), 137)
             + f(m.Sweep(0, 0, 0, 1000, 0, 0, 1, 0, 0), 131), n_frames(8)),
        Step("sweep to the end", f(SWEEP_FULL, 140), has(m.Done, 140), timeout_s=8.0),
        Step("the same SWEEP after its DONE: ignored", f(SWEEP_FULL, 140), quiet_s=0.5),
        Step("status after the sweep", f(m.StatusRequest(), 141), n_frames(1)),
        Step("a long sweep: the first point", f(SWEEP_LONG, 150), has(m.Sample, 150), timeout_s=8.0, quiet_s=0.05),
        Step("busy: served and refused", f(m.StatusRequest(), 151) + f(m.Ping(5), 152) + f(m.HelloRequest(1), 153)
             + f(m.CapabilitiesRequest(), 154) + f(MOVE, 155) + f(m.ConfigGet(1), 156)
             + f(m.Sweep(0, 0, 0, 100, 100, 0, 1, 0, 0), 157) + f(SWEEP_LONG, 150), n_frames(7),
             pause_s=0.2, quiet_s=0.2),
        Step("abort and its duplicate in one write", f(m.Abort(), 160) + f(m.Abort(), 160), has(m.Ack, 160)),
        Step("abort duplicate after the ACK: cached ACK", f(m.Abort(), 160), n_frames(1)),
        Step("status after the abort", f(m.StatusRequest(), 161), n_frames(1)),
        Step("abort with no sweep", f(m.Abort(), 162), n_frames(1)),
        # the model store and LOCATE (SPEC §9.1, §9.2)
        Step("no model yet", f(m.ModelInfoRequest(), 170) + f(m.Locate(2, 4, 65535), 171)
             + raw_frame(1, m.Locate.TYPE, 172), n_frames(3)),
        Step("model begin", f(m.ModelBegin(0x5151, len(IMAGE), ob_crc(IMAGE), 1), 173)
             + f(m.ModelBegin(1, 10, 0, 1), 174) + f(m.ModelBegin(1, 200, 0, 2), 175), n_frames(3)),
        *(Step(f"model chunk at {off}", f(m.ModelChunk(0x5151, off, tuple(IMAGE[off:off + 48])), 176 + off // 48),
               n_frames(1)) for off in range(0, len(IMAGE), 48)),
        Step("chunks refused", f(m.ModelChunk(0x5152, 0, (1,)), 190) + f(m.ModelChunk(0x5151, 0, ()), 191)
             + f(m.ModelChunk(0x5151, len(IMAGE) - 1, (1, 2)), 192), n_frames(3)),
        Step("commit: a wrong tag, then the upload's", f(m.ModelCommit(0x5152), 193) + f(m.ModelCommit(0x5151), 194),
             n_frames(2), timeout_s=8.0),
        Step("model info", f(m.ModelInfoRequest(), 195), n_frames(1)),
        Step("locate, two readings", f(m.Locate(2, 4, 65535), 196), has(m.LocateResult, 196), timeout_s=15.0),
        Step("the same LOCATE again: ignored", f(m.Locate(2, 4, 65535), 196), quiet_s=0.5),
        Step("locate aborted at once", f(m.Locate(12, 4, 65535), 197), has(m.Ack, 198), then=f(m.Abort(), 198),
             then_after_s=0.05, timeout_s=10.0),
        Step("a single write over 256 bytes", b"".join(f(m.Ping(i), 200 + i) for i in range(25))
             + f(m.StatusRequest(), 230), n_frames(26), timeout_s=8.0),
        Step("averaging 8", f(m.ConfigSet(m.ConfigKey.ADC_AVERAGING, 8), 231), n_frames(1)),
        Step("a long READ, 400 bytes meanwhile: the ring overruns", f(m.Read(0, 1000), 232), has(m.ReadingStats, 232),
             then=b"\x00" * 400, then_after_s=0.15),
        Step("status after the overrun", f(m.ConfigSet(m.ConfigKey.ADC_AVERAGING, 1), 233)
             + f(m.StatusRequest(), 234), n_frames(2)),
        Step("reset", reset=True, until=has(m.Hello, 0)),
        Step("after the reset: counters, settings and the cache are gone", f(m.StatusRequest(), 240)
             + f(m.ConfigGet(m.ConfigKey.SETTLE_MS), 241) + f(m.ConfigGet(m.ConfigKey.ADC_AVERAGING), 242), n_frames(3)),
        Step("a pre-reset duplicate is executed", f(MOVE, 110), n_frames(1)),
        Step("hello after the reset", f(m.HelloRequest(1), 243), n_frames(1)),
        Step("the pre-reset SWEEP is not remembered", f(SWEEP_FULL, 140), has(m.Done, 140), timeout_s=8.0),
    ]


# --- running it -----------------------------------------------------------------------------------------------
@dataclass
class Device:
    name: str
    port: str
    reset: Callable[[S.RawClient], None]
    boot_base: int | None = None
    transcript: list[tuple[str, dict[int, list]]] = field(default_factory=list)


def collect(c: S.RawClient, step: Step) -> list:
    got: list = []
    deadline = time.monotonic() + step.timeout_s
    while not step.until(got) and time.monotonic() < deadline:
        item = c.receive(min(0.05, max(0.0, deadline - time.monotonic())))
        if item is not None:
            got.append(item)
    last = time.monotonic()
    while time.monotonic() - last < step.quiet_s and time.monotonic() < deadline + step.quiet_s:
        item = c.receive(0.02)
        if item is not None:
            got.append(item)
            last = time.monotonic()
    return got


def normalize(item, dev: Device) -> tuple:
    """One frame as compared: (kind, fields) with physics and timing left out (see the module docstring)."""
    if isinstance(item, pc.FrameError):
        return ("undecodable", item.reason)
    msg = item.msg
    d = {k: getattr(msg, k) for k, _ in msg.LAYOUT}
    d.pop("uptime_ms", None)
    if msg.TAIL:
        d[msg.TAIL] = f"{len(getattr(msg, msg.TAIL))} values"
    if isinstance(msg, m.ReadingStats):
        for k in ("sum", "sum_sq", "min", "max"):
            d.pop(k)
    if isinstance(msg, m.Hello):
        if dev.boot_base is None:
            dev.boot_base = msg.boot_count
        d["boot_count"] = f"+{msg.boot_count - dev.boot_base}"
    if isinstance(msg, m.LocateStep):  # the first pose is the policy's choice from the uniform prior
        keep = ("reading", "candidate", "yaw_cdeg", "pitch_cdeg") if msg.reading == 1 else ("reading",)
        d = {k: d[k] for k in keep}
    if isinstance(msg, m.LocateResult) and msg.readings:
        d = {k: d[k] for k in ("status", "readings", "model_crc32")}
    if isinstance(msg, m.Capabilities):
        d = {"types": [f"0x{t:02X}" for t in msg.types() if not 0x10 <= t <= 0x1F]}
    return (type(msg).__name__, d)


def run(dev: Device) -> None:
    with S.RawClient(dev.port, timeout=3.0) as c:
        c.receive(3.0)  # the firmware's boot HELLO (the mock's went out before the port was opened)
        for step in conversation():
            if step.reset:
                dev.reset(c)
            if step.pause_s:
                time.sleep(step.pause_s)
            if step.send:
                c.write(step.send)
            if step.then:
                time.sleep(step.then_after_s)
                c.write(step.then)
            by_seq: dict[int, list] = {}
            for item in collect(c, step):
                seq = item.seq if isinstance(item, pc.Frame) else -1
                if seq == STALL_SEQ:
                    continue
                by_seq.setdefault(seq, []).append(normalize(item, dev))
            dev.transcript.append((step.name, by_seq))


@pytest.fixture(scope="module")
def devices() -> Iterator[tuple[Device, Device]]:
    missing = S.missing_tools()
    if missing:
        pytest.skip(f"simavr / AVR toolchain missing: {', '.join(missing)} (firmware/install-deps.sh installs them)")
    S.build()
    mock = MockModule("ideal", seed=1, time_scale=1.0, module_id=0x0042)
    srv = PtyServer(mock)
    sim = S.Simulator(preset="ideal", seed=1, speed=1.0, do_build=False, image="test")
    try:
        mock_port = srv.start()
        sim_port = sim.start()

        def stall(c: S.RawClient) -> None:
            c.send(S.Stall(), seq=STALL_SEQ)  # ACK, then the watchdog resets the firmware

        yield (Device("mock", mock_port, lambda c: mock.reset()), Device("firmware", sim_port, stall))
    finally:
        srv.stop()
        mock.stop()
        sim.stop()


def test_mock_and_firmware_answer_the_same_conversation_alike(devices):
    mock, fw = devices
    run(mock)
    run(fw)
    assert len(mock.transcript) == len(fw.transcript) == len(conversation())
    diffs = []
    for (name, a), (_, b) in zip(mock.transcript, fw.transcript):
        if a != b:
            lines = [f"step {name!r}:"]
            for seq in sorted(set(a) | set(b)):
                if a.get(seq) != b.get(seq):
                    lines.append(f"  seq {seq}: mock     {a.get(seq)}")
                    lines.append(f"  seq {seq}: firmware {b.get(seq)}")
            diffs.append("\n".join(lines))
    assert not diffs, "the mock and the firmware differ:\n" + "\n".join(diffs)
    # the script really exercised what it claims (not an empty conversation compared with itself)
    steps = dict(fw.transcript)
    assert steps["sweep to the end"][140][-1] == ("Done", {"points": 3, "sent": 3, "status": 0})
    assert steps["abort and its duplicate in one write"][150] == [("Done", {"points": 5, "sent": 1, "status": 1})]
    assert steps["abort and its duplicate in one write"][160] == [("Ack", {"acked_type": 6})]
    assert steps["the same SWEEP after its DONE: ignored"] == {}
    assert len(steps["a single write over 256 bytes"]) == 26
    assert steps["status after the overrun"][234][0][1]["overruns"] == 400 - 255
    assert steps["reset"][0][0][1]["boot_count"] == "+1"
    assert steps["model info"][195][0][1]["present"] == 1
    assert [k for k, _ in steps["locate, two readings"][196]] == ["LocateStep", "LocateStep", "LocateResult"]
    assert steps["locate aborted at once"][197][-1][1]["status"] == 3
    assert steps["the same LOCATE again: ignored"] == {}
