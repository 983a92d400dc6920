"""The simulated firmware's images and harness: where they are built, the toolchain check, ``make``, and
``avr-size``. Paths are absolute (under the repository's ``firmware/``); sizes are in bytes."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FIRMWARE_DIR = ROOT / "firmware"
ELF = FIRMWARE_DIR / "build" / "seres.elf"  # the release image: what `make flash` writes
TEST_ELF = FIRMWARE_DIR / "build" / "test" / "seres-test.elf"  # release + test hooks (0x1F STALL); simulator only
IMAGES: dict[str, Path] = {"release": ELF, "test": TEST_ELF}
HARNESS = FIRMWARE_DIR / "sim" / "build" / "seres-sim"
F_CPU = 4_000_000


class SimError(RuntimeError):
    """The firmware or the harness cannot be built or started."""


def missing_tools() -> list[str]:
    """Names of the tools needed to build and run the simulated firmware that are not installed."""
    missing = [t for t in ("make", "avr-gcc", "cc", "pkg-config") if shutil.which(t) is None]
    if "pkg-config" not in missing:
        r = subprocess.run(["pkg-config", "--exists", "simavr", "simavrparts"], capture_output=True)
        if r.returncode != 0:
            missing.append("libsimavr-dev (pkg-config simavr)")
    if not Path("/usr/include/simavr/sim_avr.h").exists() and "libsimavr-dev (pkg-config simavr)" not in missing:
        missing.append("libsimavr-dev headers")
    return missing


def build(quiet: bool = True) -> tuple[Path, Path]:
    """``make -C firmware all test-image sim`` (a no-op when up to date): the release image, the test image
    and the harness. Returns (release firmware ELF, harness binary); the test image is ``TEST_ELF``."""
    missing = missing_tools()
    if missing:
        raise SimError(f"cannot build the firmware: missing {', '.join(missing)} (run firmware/install-deps.sh)")
    r = subprocess.run(["make", "-C", str(FIRMWARE_DIR), "all", "test-image", "sim"], capture_output=True, text=True)
    if r.returncode != 0:
        raise SimError(f"firmware build failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    if not quiet:
        sys.stderr.write(r.stdout)
    return ELF, HARNESS


def firmware_size(elf: Path = ELF) -> dict[str, int]:
    """Flash and SRAM use of a built firmware image (bytes; the release image by default), from avr-size."""
    r = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True)
    sec = {}
    for line in r.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sec[parts[0]] = int(parts[1])
    flash = sec.get(".text", 0) + sec.get(".data", 0)
    sram = sec.get(".data", 0) + sec.get(".bss", 0) + sec.get(".noinit", 0)
    return {"flash_bytes": flash, "sram_bytes": sram, "sram_total": 4096, "stack_margin_bytes": 4096 - sram}
