"""The model on the module and LOCATE on board (SPEC §9.1, §9.2), on the mock: the image format, the upload
with its CRC-gated commit and torn uploads, MODEL_INFO against the host's hash, LOCATE's errors, runs and
ABORT, and ``seres-hil model`` / ``seres-hil locate --onboard`` with both checks of the module's answer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration import load_model
from mock_device import MockModule
from mock_device.registry import register_instance, unregister_instance
from protocol import messages as m
from protocol import onboard as ob
from seres_hil.cli import main as cli_main
from seres_hil.link import Module
from seres_hil.link_types import DeviceError
from seres_hil.onboard import build_image, info, locate_onboard, upload


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from seres_hil.evaluate import calibrate_on_mock

    path = tmp_path_factory.mktemp("model") / "model.json"
    calibrate_on_mock("bench", None, 1001, True).save(path)
    return path


@pytest.fixture(scope="module")
def image(model):
    return build_image(load_model(model))


@pytest.fixture
def mock_url():
    made = []

    def make(source=(-35.0, 30.0), seed=3, name="onboard"):
        dev = MockModule("bench", source=source, seed=seed, time_scale=0).start()
        made.append((name, dev))
        return dev, register_instance(name, dev)

    yield make
    for name, dev in made:
        unregister_instance(name)
        dev.stop()


def test_image_round_trips_and_is_what_the_spec_says(image):
    data = image.to_bytes()
    assert len(data) == image.size == 86 + 41 * 41 == 1767  # SPEC §9.1
    assert ob.ModelImage.from_bytes(data).to_bytes() == data
    assert image.crc == ob.crc32(data)
    assert image.table.max() <= 255 and image.table.max() >= 240  # the brightest node uses the byte's range
    with pytest.raises(ValueError, match="bytes, expected"):
        ob.ModelImage.from_bytes(data[:-1])
    with pytest.raises(ValueError, match="magic"):
        ob.ModelImage.from_bytes(b"\0\0" + data[2:])


def test_c_tables_header_is_generated_from_the_reference():
    from pathlib import Path

    header = Path(__file__).resolve().parent.parent / "firmware" / "src" / "onboard_tables.h"
    assert header.read_text() == ob.c_tables(), "regenerate: python -m protocol.onboard > firmware/src/onboard_tables.h"


def test_fixed_point_expectation_follows_the_float_geometry(image):
    """The module's E (Q16 column cosines, the projection scaled straight to table steps) against the table
    interpolated at the exact detector offsets of `mock_device.physics`: within half a count everywhere."""
    from mock_device.physics import detector_frame_offsets

    vt = ob.vt_table(image, 8)
    t = image.table.astype(float)
    step, rng = image.step_q8 / 256, np.random.default_rng(0)
    i, j = ob.ALL_CELLS // ob.N, ob.ALL_CELLS % ob.N
    worst, seen = 0.0, 0
    for y, p in rng.integers(-5000, 5001, (30, 2)):
        e16, _ = ob.expect(image, vt, int(y), int(p), ob.ALL_CELLS)
        dy, dp = detector_frame_offsets(y / 100, p / 100, (i - 12) * 4.2, (j - 12) * 4.2)
        fy, fp = (dy - image.org_yaw_q8 / 256) / step, (dp - image.org_pitch_q8 / 256) / step
        ok = (fy >= 0.05) & (fp >= 0.05) & (fy < image.n_yaw - 1.05) & (fp < image.n_pitch - 1.05)
        iy, ip = np.floor(fy[ok]).astype(int), np.floor(fp[ok]).astype(int)
        ry, rp = fy[ok] - iy, fp[ok] - ip
        units = (
            t[iy, ip] * (1 - ry) * (1 - rp)
            + t[iy + 1, ip] * ry * (1 - rp)
            + t[iy, ip + 1] * (1 - ry) * rp
            + t[iy + 1, ip + 1] * ry * rp
        )
        worst = max(worst, float(np.abs(e16[ok] - units * image.scale_q8 / 16).max()))
        seen += int(ok.sum())
    assert seen > 5000 and worst <= 8  # Q4: half a count


def test_variances_stay_u16_and_the_knot_steps_fit_an_i16(image):
    """The firmware keeps variances in u16 and the knots' steps in i16: a model with the noisiest fields
    still gives knots <= KNOT_MAX and variances in 4..VAR_MAX, and every likelihood bin is in the tables."""
    import dataclasses

    noisy = dataclasses.replace(image, vn_q4=(65535,) * 17, vm_q4=(65535,) * 17, blur_q16=65535)
    vt = ob.vt_table(noisy, 1)
    assert vt.max() == ob.KNOT_MAX
    cand = ob.CANDIDATES_CDEG[24]
    e16, var = ob.expect(noisy, vt, int(cand[0]), int(cand[1]), ob.ALL_CELLS)
    assert var.max() <= ob.VAR_MAX == 65535 and var.min() >= 4
    lik = ob.likelihood(int(e16.max()), e16, var)
    assert lik.min() >= 1 and lik.max() <= 65535
    assert ob.N_VI == len(ob.RZ) == len(ob.NORM) == 112  # 4..2^16, 8 bins per octave


def test_upload_info_and_a_torn_upload_leave_the_previous_model(mock_url, image):
    dev, url = mock_url()
    with Module(url) as mod:
        assert info(mod)["present"] is False
        assert {0x15, 0x16, 0x17, 0x18, 0x19} <= set(mod.capabilities())
        got = upload(mod, image)
        assert got["present"] and got["crc32"] == f"0x{image.crc:08X}" and got["generation"] == 1
        # a torn upload: BEGIN and two chunks of another image, then a reset: the commit is refused
        other = image.to_bytes()[:-1] + b"\x07"
        mod.request(m.ModelBegin(9, len(other), ob.crc32(other), 1), reply=(m.Ack,))
        mod.request(m.ModelChunk(9, 0, tuple(other[:48])), reply=(m.Ack,))
        dev.reset()
        with pytest.raises(DeviceError, match="BAD_ARGUMENT") as e:
            mod.request(m.ModelCommit(9), reply=(m.Ack,))
        assert e.value.detail == 0  # no such upload any more
        assert info(mod)["crc32"] == f"0x{image.crc:08X}"
        # a lost chunk: the CRC does not match, the model in force stays (the spare slot still holds the torn
        # upload's first chunk, so this image differs there: its blur byte)
        other = other[:16] + bytes([other[16] ^ 1]) + other[17:]
        mod.request(m.ModelBegin(10, len(other), ob.crc32(other), 1), reply=(m.Ack,))
        for off in range(48, len(other), 48):  # chunk 0 never arrives
            mod.request(m.ModelChunk(10, off, tuple(other[off:off + 48])), reply=(m.Ack,))
        with pytest.raises(DeviceError, match="BAD_ARGUMENT") as e:
            mod.request(m.ModelCommit(10), reply=(m.Ack,))
        assert e.value.detail == 1
        assert info(mod)["crc32"] == f"0x{image.crc:08X}"
        # the missing chunk re-sent: the commit goes through, generation 2
        mod.request(m.ModelChunk(10, 0, tuple(other[:48])), reply=(m.Ack,))
        mod.request(m.ModelCommit(10), reply=(m.Ack,))
        assert info(mod) == {"present": True, "format": 1, "size": len(other), "crc32": f"0x{ob.crc32(other):08X}",
                             "generation": 2}
        with pytest.raises(DeviceError, match="OUT_OF_RANGE"):
            mod.request(m.ModelBegin(11, 5000, 0, 1), reply=(m.Ack,))
        with pytest.raises(DeviceError, match="BAD_ARGUMENT"):
            mod.request(m.ModelBegin(11, 1767, 0, 2), reply=(m.Ack,))


def test_eeprom_writes_take_the_real_time(image):
    dev = MockModule("bench", seed=1, time_scale=0).start()
    try:
        register_instance("ee_time", dev)
        with Module("mock://?instance=ee_time") as mod:
            t0 = dev.clock.now()
            upload(mod, image)
            spent = dev.clock.now() - t0
        changed = int(np.count_nonzero(np.frombuffer(image.to_bytes(), np.uint8) != 0xFF))
        assert spent >= changed * 0.0085  # 8.5 ms per byte written, in the module's (virtual) time
    finally:
        unregister_instance("ee_time")
        dev.stop()


def test_locate_errors(mock_url, image):
    from mock_device.testing import raw_frame

    dev, url = mock_url()
    with Module(url) as mod:
        with pytest.raises(DeviceError, match="BAD_ARGUMENT") as e:
            locate_onboard(mod)
        assert e.value.detail == 3  # no model yet
        upload(mod, image)
        for bad, detail in ((m.Locate(0, 8, 100), 0), (m.Locate(12, 0, 100), 1), (m.Locate(12, 65, 100), 1),
                            (m.Locate(12, 8, 0), 2)):
            with pytest.raises(DeviceError) as e:
                mod.request(bad)
            assert (e.value.code, e.value.detail) == (m.ErrorCode.BAD_ARGUMENT, detail)
    # an empty body (a probe of unknown types) is BAD_LENGTH and starts nothing
    c = dev  # the raw frame through a fresh host
    with Module(url) as mod:
        mod._send(m.StatusRequest(), 1)
    got = []
    dev2, url2 = mock_url(name="onboard2")
    import serial

    ser = serial.serial_for_url(url2, timeout=0.5)
    ser.write(raw_frame(1, 0x19, 77))
    from protocol import Decoder

    data = ser.read(64)
    got = [f for f in Decoder().feed(data) if getattr(f, "seq", None) == 77]
    ser.close()
    assert got and isinstance(got[0].msg, m.Error) and got[0].msg.code == m.ErrorCode.BAD_LENGTH and got[0].msg.detail == 4
    assert c is dev


@pytest.mark.parametrize("source", [(-35.0, 30.0), (12.0, -41.0), (3.0, 4.0)])
def test_locate_on_the_mock_finds_the_beacon_and_the_host_agrees(mock_url, model, image, source):
    dev, url = mock_url(source=source)
    with Module(url) as mod:
        upload(mod, image)
        res = locate_onboard(mod, model=load_model(model))
    truth = [int(np.floor(v / 4.2 + 0.5)) + 12 for v in source]
    assert res["status"] == "localized"
    assert max(abs(a - b) for a, b in zip(res["peak_cell"], truth)) <= 1
    ck = res["checks"]
    assert ck["exact"]["match"] and ck["exact"]["same_model"]
    assert ck["host"]["distance_cells"] <= 1 and ck["host_agrees"]
    assert len(res["steps"]) == res["readings_used"] <= 12
    assert res["steps"][0]["candidate"] == ob.choose(image, ob.vt_table(image, 8), ob.new_belief())[0]


def test_abort_stops_a_locate(mock_url, image):
    dev, url = mock_url()
    with Module(url) as mod:
        upload(mod, image)
    slow = MockModule("bench", source=(-35.0, 30.0), seed=3, time_scale=0.2).start()
    try:
        slow.onboard.slots, slow.onboard.records = dev.onboard.slots, dev.onboard.records  # the same EEPROM
        register_instance("slow", slow)
        with Module("mock://?instance=slow") as mod:
            seq = mod._next_seq()
            mod._send(m.Locate(12, 8, 65535), seq)
            import time

            time.sleep(0.3)
            mod._send(m.Abort(), 900)
            frames = []
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not any(isinstance(f.msg, m.Ack) for f in frames):
                f = mod._poll(time.monotonic() + 0.5)
                if f is not None:
                    frames.append(f)
        results = [f.msg for f in frames if isinstance(f.msg, m.LocateResult)]
        assert len(results) == 1 and results[0].status == 3
        kinds = [type(f.msg).__name__ for f in frames]
        assert kinds.index("LocateResult") < kinds.index("Ack")
        assert [f.seq for f in frames if isinstance(f.msg, m.Ack)] == [900]
    finally:
        unregister_instance("slow")
        slow.stop()


def test_cli_model_upload_info_and_locate_onboard(mock_url, model, capsys):
    dev, url = mock_url()
    assert cli_main(["model", "info", "--port", url, "--model", str(model), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["match"] is False
    assert cli_main(["model", "upload", "--port", url, "--model", str(model), "--json"]) == 0
    up = json.loads(capsys.readouterr().out)
    assert up["match"] and up["size"] == 1767
    assert cli_main(["model", "info", "--port", url, "--model", str(model), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["match"] is True
    assert cli_main(["locate", "--onboard", "--port", url, "--model", str(model), "--json", "--truth", "-35,30"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in ("status", "peak_cell", "estimate_deg", "p_peak", "p_none", "readings_used", "credible90"):
        assert key in res
    assert res["verdict"] == "PASS" and res["checks"]["host_agrees"] is True
    # the region has the host locate's fields; its outline (the cells' corners) holds the truth
    c90 = res["credible90"]
    assert set(c90) == {"area_deg2", "polygon", "parts", "cells"} and c90["parts"] >= 1
    poly = np.array(c90["polygon"])
    assert len(poly) >= 4 and poly[:, 0].min() <= -35 <= poly[:, 0].max() and poly[:, 1].min() <= 30 <= poly[:, 1].max()
    assert c90["area_deg2"] == pytest.approx(c90["cells"] * 4.2**2, abs=1e-3)
    # without --model: the module's answer alone
    assert cli_main(["locate", "--onboard", "--port", url, "--json"]) == 0
    assert "checks" not in json.loads(capsys.readouterr().out)
    # bad input: one line, exit 2
    assert cli_main(["model", "upload", "--port", url, "--model", "/nonexistent.json"]) == 2
    assert cli_main(["locate", "--onboard", "--port", url, "--samples", "65"]) == 2
    assert cli_main(["locate", "--port", url]) == 2
    err = capsys.readouterr().err
    assert "--model is required" in err and "--samples 65" in err
