"""Profile LOCATE's compute on the simulated ATmega128 and check it bit for bit: ``python firmware/prof/profile.py``.

Builds ``prof.c`` (the firmware's ``onboard.c``, ``model.c`` and its 1 ms tick, without the link) and the
simavr runner ``run.c`` into ``firmware/prof/build/``, writes the bench model's image into an EEPROM image as
MODEL_COMMIT leaves it (slot 0 and its directory record), and replays a sequence of steps on the chip: for
each, the policy's choice (``ob_choose``) and one update (``ob_pose`` + ``ob_update``) at a pose near the
chosen candidate with the noise-free bench reading of a beacon. Spans are simulated CPU cycles between
PORTA marks (ms at 4 MHz = cycles / 4000, the tick's interrupts included, as the firmware's own stamp); the
chosen candidates and a CRC-16 of the belief after every update are compared with ``protocol/onboard.py``.

Faster than ``bench/avr.py`` (seconds, no link or servo time) and repeatable, so it is the tool to measure a
change of the kernel; ``bench/avr.py`` stays the measure of the targets. ``--json`` prints one object; the exit
code is 1 when the module and the reference disagree, 2 when the tools are missing.
"""

from __future__ import annotations

import argparse
import binascii
import json
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from protocol import onboard as ob  # noqa: E402

SRC = HERE.parent / "src"
BUILD = HERE / "build"
CFLAGS = [
    "-mmcu=atmega128",
    "-DF_CPU=4000000UL",
    "-Os",
    "-std=gnu11",
    "-fshort-enums",
    "-ffunction-sections",
    "-fdata-sections",
    "-Wall",
    "-Wextra",
    "-Wno-unused-parameter",
]
SOURCES = ["onboard.c", "model.c", "bayes.c", "clock.c", "servo.c", "persist.c"]
SAMPLES = 8


def crc16_ccitt_false(data: bytes) -> int:
    """avr-libc ``_crc_xmodem_update`` seeded 0xFFFF."""
    c = 0xFFFF
    for b in data:
        c ^= b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
    return c


def eeprom_with(image: ob.ModelImage) -> bytes:
    """A 4 KB EEPROM as a committed upload leaves it: the image in slot 0 (128), its record at 64."""
    ee = bytearray(b"\xff" * 4096)
    data = image.to_bytes()
    ee[128 : 128 + len(data)] = data
    rec = struct.pack("<HHHI", 0x4D52, 1, len(data), binascii.crc32(data) & 0xFFFFFFFF)
    ee[64:76] = rec + struct.pack("<H", crc16_ccitt_false(rec))
    return bytes(ee)


def sequence(
    image: ob.ModelImage, beacons: list[tuple[float, float]], steps: int, seed: int
) -> list[tuple[int, int, int, int]]:
    """(candidate, yaw_cdeg, pitch_cdeg, b16) per step: the reference policy's choice, a pose within 0.4° of it,
    the bench physics' noise-free reading there; a fresh belief per beacon."""
    from mock_device.physics import ADC_MAX, detector_frame_offsets, from_preset

    ph = from_preset("bench")
    vt = ob.vt_table(image, SAMPLES)
    rng = np.random.default_rng(seed)
    out = []
    for src in beacons:
        bel = ob.new_belief()
        for _ in range(steps):
            c, _ = ob.choose(image, vt, bel)
            y, p = (int(v) + int(rng.integers(-40, 40)) for v in ob.CANDIDATES_CDEG[c])
            dy, dp = detector_frame_offsets(y / 100, p / 100, *src)
            b16 = int(round(16 * float(ph.ambient_counts + ADC_MAX * ph.fraction(dy, dp))))
            out.append((c, y, p, b16))
            bel = ob.update(image, vt, bel, y, p, b16)
    return out


def build(seq: list[tuple[int, int, int, int]], steps: int) -> tuple[Path, Path]:
    """The profiler image for a sequence and the runner, in firmware/prof/build/."""
    BUILD.mkdir(exist_ok=True)
    rows = ",".join(f"{{{y},{p},{b}}}" for _, y, p, b in seq)
    (BUILD / "seq.h").write_text(
        f"#define NSEQ {len(seq)}\n#define SEQ_RESET {steps}\n#define SEQ_SAMPLES {SAMPLES}\n"
        f"static const int16_t SEQ[NSEQ][3] = {{{rows}}};\n"
    )
    elf = BUILD / "prof.elf"
    subprocess.run(
        [
            "avr-gcc",
            *CFLAGS,
            f"-I{SRC}",
            f"-I{BUILD}",
            "-o",
            str(elf),
            str(HERE / "prof.c"),
            *(str(SRC / s) for s in SOURCES),
            "-Wl,--gc-sections",
            "-lm",
        ],
        check=True,
    )
    runner = BUILD / "run"
    flags = subprocess.run(
        ["pkg-config", "--cflags", "--libs", "simavr"], capture_output=True, text=True
    ).stdout.split()
    if not any(f.startswith("-I") for f in flags):
        flags = ["-I/usr/include/simavr", "-lsimavr"]
    subprocess.run(["cc", "-O2", "-o", str(runner), str(HERE / "run.c"), *flags, "-lelf"], check=True)
    return elf, runner


def profile(beacons: int = 3, steps: int = 6, seed: int = 1) -> dict:
    """Build, run and compare (see the module docstring); the bench model, beacons at fixed spots."""
    from seres_hil.evaluate import calibrate_on_mock
    from seres_hil.onboard import build_image

    image = build_image(calibrate_on_mock("bench", None, 1001, True))
    spots = [(-35.0, 30.0), (12.0, -7.0), (44.0, 41.0), (-20.0, -45.0), (0.0, 0.0), (30.0, -25.0)]
    seq = sequence(image, spots[:beacons], steps, seed)
    elf, runner = build(seq, steps)
    ee = BUILD / "ee.bin"
    ee.write_bytes(eeprom_with(image))
    nm = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    sym = {f[2]: int(f[0], 16) & 0xFFFF for f in (line.split() for line in nm.splitlines()) if len(f) == 3}
    n = len(seq)
    out = subprocess.run(
        [str(runner), str(elf), str(ee), f"{sym['chosen']:x}:{n:x}", f"{sym['bcrc']:x}:{2 * n:x}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    marks = [(int(a), int(b)) for a, b in re.findall(r"^A (\d+) (\d+)", out, re.M)]
    dumps = [bytes(int(x, 16) for x in line.split()[2:]) for line in out.splitlines() if line.startswith("D ")]
    chosen, crcs = list(dumps[0]), struct.unpack(f"<{n}H", dumps[1])
    pol = [cb - ca for (a, ca), (b, cb) in zip(marks, marks[1:], strict=False) if (a, b) == (1, 2)]
    upd = [cb - ca for (a, ca), (b, cb) in zip(marks, marks[1:], strict=False) if (a, b) == (3, 4)]
    vt = ob.vt_table(image, SAMPLES)
    same_c = same_b = 0
    for k, (_, y, p, b16) in enumerate(seq):
        if k % steps == 0:
            bel = ob.new_belief()
        same_c += ob.choose(image, vt, bel)[0] == chosen[k]
        bel = ob.update(image, vt, bel, y, p, b16)
        same_b += crc16_ccitt_false(b"".join(struct.pack("<H", int(v)) for v in bel[:-1])) == crcs[k]
    return {
        "steps": n,
        "policy_max_ms": round(max(pol) / 4000, 1),
        "policy_median_ms": round(float(np.median(pol)) / 4000, 1),
        "update_mean_ms": round(float(np.mean(upd)) / 4000, 1),
        "update_max_ms": round(max(upd) / 4000, 1),
        "update_cycles_per_cell": round(float(np.mean(upd)) / 577),
        "policy_cycles_per_candidate": round(float(np.median(pol)) / 49),
        "chosen_agree": same_c,
        "belief_agree": same_b,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beacons", type=int, default=3, help="beacons (1..6), a fresh belief each")
    ap.add_argument("--steps", type=int, default=6, help="steps per beacon")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    missing = [t for t in ("avr-gcc", "avr-nm", "cc", "pkg-config") if shutil.which(t) is None]
    if missing:
        print(f"firmware/prof/profile.py: missing {', '.join(missing)} (firmware/install-deps.sh)", file=sys.stderr)
        return 2
    if not 1 <= a.beacons <= 6 or not 1 <= a.steps or a.beacons * a.steps > 255:
        print("firmware/prof/profile.py: --beacons 1..6, --steps >= 1, at most 255 steps in all", file=sys.stderr)
        return 2
    r = profile(a.beacons, a.steps)
    if a.json:
        print(json.dumps(r))
    else:
        print(
            f"policy {r['policy_max_ms']} ms max, {r['policy_median_ms']} median; update {r['update_mean_ms']} ms mean,"
            f" {r['update_max_ms']} max ({r['update_cycles_per_cell']} cycles per cell); agree with the reference:"
            f" choices {r['chosen_agree']}/{r['steps']}, beliefs {r['belief_agree']}/{r['steps']}"
        )
    return 0 if r["chosen_agree"] == r["belief_agree"] == r["steps"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
