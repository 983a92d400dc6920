"""The reference firmware on simavr: the optional on-board computation (EIM, Bayes, the compute marker) and
the model on the module with LOCATE (SPEC §9.1, §9.2), against numpy and the host's reference algorithms.
Skipped only when the AVR toolchain or simavr is not installed; the fixtures are in avr_fixtures.py.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from avr_fixtures import SOURCE, built_fixture, client_fixture, sim_fixture  # noqa: F401  (fixtures: found by name)

from protocol import codec as pc
from protocol import messages as m
from seres_hil import sim as S
from seres_hil.link import Module

pytestmark = pytest.mark.avr


# --- optional on-board computation ------------------------------------------------------------------------------
def _ellipse_through(src, pose, ratio=1.25):
    """Semi-axes (a, b) of the axis-parallel ellipse centred at pose through src, a/b = ratio."""
    dy, dp = src[0] - pose[0], src[1] - pose[1]
    b = math.sqrt((dy / ratio) ** 2 + dp**2)
    return ratio * b, b


def test_on_board_eim_matches_numpy_and_finds_the_source(client):
    rng = np.random.default_rng(11)
    triangle = [(0.0, 0.0), (-29.4, 0.0), (8.4, -25.2)]  # the paper's cells (12,12), (5,12), (14,6)
    for trial in range(8):
        src = tuple(rng.uniform(-30, 30, 2))
        # even trials: one aspect ratio for all (a sensor model's 45/36); odd: each its own (full quartic)
        ratios = [1.25] * 3 if trial % 2 == 0 else list(rng.uniform(1.0, 1.5, 3))
        readings = [(h, k, *_ellipse_through(src, (h, k), r)) for (h, k), r in zip(triangle, ratios)]
        req = S.Eim.from_readings(readings)
        fw = client.request(req, timeout=5.0).msg
        assert isinstance(fw, S.EimResult), fw
        ref = S.eim_reference(req.readings_cdeg())
        assert (fw.points, fw.kept, fw.status) == (ref["points"], ref["kept"], ref["status"]), (src, fw, ref)
        assert abs(fw.yaw_cdeg - ref["yaw_cdeg"]) <= 3 and abs(fw.pitch_cdeg - ref["pitch_cdeg"]) <= 3
        assert fw.status == 0 and fw.kept >= 3 and fw.cycles > 0
        # every pair meets at the source: three intersections there (the paper's one-round clustering
        # does not always land on them, so the centre is compared with numpy, not with the truth)
        near = [p for p in ref["intersections_deg"] if math.dist(p, src) < 0.3]
        assert len(near) == 3, (src, ref["intersections_deg"])


def test_on_board_eim_insufficient_and_same_yaw_pairs(client):
    # far apart small ellipses: no intersections at all
    fw = client.request(S.Eim.from_readings([(-40, -40, 3, 3), (40, 40, 3, 3), (40, -40, 3, 3)])).msg
    assert (fw.points, fw.status) == (0, 1)
    # two readings at the same yaw: the resultant is a perfect square (double roots)
    readings = [(h, k, *_ellipse_through((6.0, 4.0), (h, k))) for h, k in ((0, 0), (0, 20), (-20, 10))]
    req = S.Eim.from_readings(readings)
    fw = client.request(req).msg
    ref = S.eim_reference(req.readings_cdeg())
    assert (fw.points, fw.kept) == (ref["points"], ref["kept"]) and fw.status == 0
    assert abs(fw.yaw_cdeg - ref["yaw_cdeg"]) <= 3 and abs(fw.pitch_cdeg - ref["pitch_cdeg"]) <= 3
    assert sum(math.dist(p, (6.0, 4.0)) < 0.3 for p in ref["intersections_deg"]) == 3
    # a non-positive semi-axis is refused
    e = client.request(S.Eim(0, 0, 0, 100, 0, 0, 100, 100, 0, 0, 100, 100)).msg
    assert isinstance(e, m.Error) and e.code == m.ErrorCode.BAD_ARGUMENT


def _bench_model(sim) -> S.BayesModel:
    ph = sim.physics
    wy, wp = ph.width_yaw_deg, ph.width_pitch_deg
    return S.BayesModel.from_response(
        lambda r2: ph.ambient_counts + 1023 * ph.fraction(wy * np.sqrt(r2), 0.0), wy, wp,
        4.0, ph.noise_shot)  # sigma 4 counts: noise plus the 4.2° cells


def test_on_board_bayes_is_bit_exact_and_close_to_float(sim, client):
    model = _bench_model(sim)
    assert client.request(model).msg == m.Ack(0x12)
    assert client.request(S.BayesReset()).msg == m.Ack(0x11)
    bel = np.full((24, 24), 65535, dtype=np.uint16)
    post = np.full((24, 24), 1 / 576)
    src = SOURCE
    for cell in ((12, 12), (5, 12), (14, 6), (14, 14)):  # the paper's sampling plan
        pose = ((cell[0] - 12) * 4.2, (cell[1] - 12) * 4.2)
        counts = int(round(float(sim.physics.expected_counts_at(*pose))))
        h, k = int(round(pose[0] * 100)), int(round(pose[1] * 100))
        fw = client.request(S.BayesUpdate(h, k, counts), timeout=5.0).msg
        assert isinstance(fw, S.BayesResult), fw
        bel, info = S.bayes_fixed_reference(bel, model, h, k, counts)
        post = S.bayes_float_reference(post, model, h, k, counts)
        assert (fw.peak_i, fw.peak_j, fw.peak_q16, fw.status) == (info["peak_i"], info["peak_j"],
                                                                 info["peak_q16"], info["status"])
    rows = np.array([client.request(S.BayesGet(i)).msg.cells for i in range(24)], dtype=np.uint16)
    assert np.array_equal(rows, bel)
    fixed = rows / rows.sum()
    assert 0.5 * np.abs(fixed - post).sum() < 0.02  # total variation vs float64
    pi, pj = np.unravel_index(np.argmax(post), post.shape)
    assert abs(int(pi) - fw.peak_i) <= 1 and abs(int(pj) - fw.peak_j) <= 1
    want = (round(src[0] / 4.2) + 12, round(src[1] / 4.2) + 12)
    assert abs(fw.peak_i - want[0]) <= 2 and abs(fw.peak_j - want[1]) <= 2, (fw, want)
    assert fw.updates == 4
    e = client.request(S.BayesGet(24)).msg
    assert isinstance(e, m.Error) and e.code == m.ErrorCode.BAD_ARGUMENT


def test_compute_markers_match_the_firmware_cycle_stamp(sim, client):
    n0 = len(sim.marker_spans())
    fw = client.request(S.Eim.from_readings([(0, 0, 20, 16), (-20, 0, 25, 20), (5, -15, 22, 18)])).msg
    time.sleep(0.05)
    spans = sim.marker_spans()
    assert len(spans) == n0 + 1
    assert abs(spans[-1] - fw.cycles) <= 400  # 8-cycle timer resolution plus the stamp's own cost


# --- the model on the module and LOCATE (SPEC §9.1, §9.2) -----------------------------------------------------
@pytest.fixture(scope="module")
def onboard_model(tmp_path_factory):
    from seres_hil.evaluate import calibrate_on_mock

    path = tmp_path_factory.mktemp("obmodel") / "model.json"
    calibrate_on_mock("bench", None, 1001, True).save(path)
    return path


def test_model_survives_a_restart_and_locate_matches_the_reference(built, onboard_model, tmp_path):
    """Upload at simavr speed with the EEPROM write time modelled; restart the simulator on the same EEPROM
    file; the model is still in force, and LOCATE's answer is the reference algorithm's, bit for bit."""
    from calibration import load_model
    from seres_hil.onboard import build_image, info, locate_onboard, upload

    model = load_model(onboard_model)
    image = build_image(model)
    ee = tmp_path / "ee.bin"
    with S.Simulator(preset="bench", source=(-35, 30), seed=2, speed=0.0, eeprom=ee, do_build=False) as sim:
        with Module(sim.port, baudrate=38400) as mod:
            got = upload(mod, image)
    assert got["crc32"] == f"0x{image.crc:08X}" and got["present"]
    with S.Simulator(preset="bench", source=(-35, 30), seed=2, speed=0.0, eeprom=ee, do_build=False, image="test") as sim:
        with Module(sim.port, baudrate=38400) as mod:
            now = info(mod)
            assert (now["crc32"], now["size"], now["generation"]) == (got["crc32"], 1767, 1)
            # a torn upload (another image's first chunks, then a watchdog reset): the model stays
            other = image.to_bytes()[:16] + bytes([image.to_bytes()[16] ^ 1]) + image.to_bytes()[17:]
            from protocol import onboard as ob

            mod.request(m.ModelBegin(5, len(other), ob.crc32(other), 1), reply=(m.Ack,))
            mod.request(m.ModelChunk(5, 0, tuple(other[:48])), extra_s=1.0, reply=(m.Ack,))
            try:
                mod.request(S.Stall(), reply=(m.Ack,))
            except Exception:  # noqa: BLE001 - the reset may overtake the ACK
                pass
            time.sleep(1.0)
            assert info(mod)["crc32"] == got["crc32"]
            res = locate_onboard(mod, model=model)
            # an ABORT during a LOCATE: the result says aborted (3), then the servos park and the ABORT is ACKed
            seq = mod._next_seq()
            mod._send(m.Locate(12, 8, 65535), seq)
            mod._send(m.Abort(), 900)
            frames = []
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any(isinstance(f.msg, m.Ack) for f in frames):
                f = mod._poll(time.monotonic() + 0.5)
                if f is not None:
                    frames.append(f)
            kinds = [type(f.msg).__name__ for f in frames]
            assert "LocateResult" in kinds and kinds.index("LocateResult") < kinds.index("Ack"), kinds
            assert [f.msg.status for f in frames if isinstance(f.msg, m.LocateResult)] == [3]
            assert [f.seq for f in frames if isinstance(f.msg, m.Ack)] == [900]
            st = mod.status()
            assert (st["yaw"], st["pitch"], st["busy"]) == (0.0, 0.0, False), st
        time.sleep(0.2)
    assert res["status"] == "localized" and max(abs(res["peak_cell"][0] - 4), abs(res["peak_cell"][1] - 19)) <= 1
    assert res["checks"]["exact"]["match"] and res["checks"]["host_agrees"]
    # the first pose is the reference policy's choice from the uniform prior
    assert res["steps"][0]["candidate"] == ob.choose(image, ob.vt_table(image, 8), ob.new_belief())[0]
    size = S.firmware_size()
    assert sim.stack_peak_bytes is not None and size["stack_margin_bytes"] - sim.stack_peak_bytes >= 64


def test_locate_refuses_bad_requests(client):
    e = client.request(m.Locate(0, 8, 100)).msg
    assert isinstance(e, m.Error) and (e.code, e.detail) in ((m.ErrorCode.BAD_ARGUMENT, 0),)
    client.write(pc.encode(m.Ping(1), 9))  # a LOCATE with an empty body: BAD_LENGTH (detail 4)
    from mock_device.testing import raw_frame

    client.write(raw_frame(1, 0x19, 4321))
    err = None
    for _ in range(20):
        item = client.receive(1.0)
        if isinstance(item, pc.Frame) and item.seq == 4321:
            err = item.msg
            break
    assert isinstance(err, m.Error) and (err.code, err.detail) == (m.ErrorCode.BAD_LENGTH, 4)
