"""LOCATE's compute on the simulated ATmega128 against protocol/onboard.py, step by step (firmware/prof).

The end-to-end tests (test_firmware_avr, test_differential) compare a LOCATE's answer; this one compares the
kernel itself: the policy's choice and a CRC of the whole belief after every update, over 30 steps on five
beacons, with the 1 ms tick running (the naked tick ISR must keep every register the kernel uses)."""

from __future__ import annotations

import importlib.util
import struct
from pathlib import Path

import pytest

from protocol import onboard as ob
from seres_hil import sim as S

PROFILE = Path(__file__).resolve().parent.parent / "firmware" / "prof" / "profile.py"


@pytest.fixture(scope="module")
def prof():
    missing = S.missing_tools()
    if missing:
        pytest.skip(f"AVR toolchain / simavr not installed: {', '.join(missing)} (firmware/install-deps.sh)")
    spec = importlib.util.spec_from_file_location("seres_prof", PROFILE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_kernel_matches_the_reference_at_every_step(prof):
    r = prof.profile(beacons=5, steps=6)
    assert r["steps"] == 30
    assert (r["chosen_agree"], r["belief_agree"]) == (30, 30), r


def test_eeprom_image_is_a_committed_upload(prof):
    """The profiler's EEPROM holds what MODEL_COMMIT leaves: slot 0 and a record whose CRCs check."""
    image = ob.ModelImage.from_bytes(ob.ModelImage.to_bytes(_tiny_image()))
    ee = prof.eeprom_with(image)
    magic, gen, size, crc = struct.unpack_from("<HHHI", ee, 64)
    assert (magic, gen, size, crc) == (0x4D52, 1, image.size, image.crc)
    assert struct.unpack_from("<H", ee, 74)[0] == prof.crc16_ccitt_false(ee[64:74])
    assert ee[128 : 128 + image.size] == image.to_bytes() and len(ee) == 4096


def _tiny_image() -> ob.ModelImage:
    import numpy as np

    return ob.ModelImage(2, 2, -256, -256, 512, 256, 16, 4, 0, (16,) * 17, (0,) * 17, np.full((2, 2), 3, np.uint8))
