"""Moving and multiple beacons in the mock: paths on the virtual clock, light that adds, options and errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from mock_device.options import OptionError, options_from_query
from mock_device.paths import WALK_LIMIT_DEG, parse_path
from mock_device.physics import from_preset
from seres_hil.link import Module


def test_circle_line_jump_positions() -> None:
    c = parse_path("circle:20,30,5,-5")
    assert c.position(0.0) == pytest.approx((25.0, -5.0))
    assert c.position(7.5) == pytest.approx((5.0, 15.0))
    assert c.describe()["speed_deg_s"] == pytest.approx(2 * math.pi * 20 / 30)
    ln = parse_path("line:-30,0,30,10,6")
    assert ln.position(3.0) == pytest.approx((0.0, 5.0))
    assert ln.position(60.0) == pytest.approx((30.0, 10.0))  # rests at the end
    j = parse_path("jump:-20,0,20,0,4")
    assert j.position(3.999) == (-20.0, 0.0) and j.position(4.0) == (20.0, 0.0)


def test_walk_is_seeded_bounded_and_at_its_speed() -> None:
    a, b, c = parse_path("walk:10", seed=3), parse_path("walk:10", seed=3), parse_path("walk:10", seed=4)
    ts = np.linspace(0, 200, 4001)
    pa = np.array([a.position(t) for t in ts])
    pb = np.array([b.position(t) for t in ts[::-1]])[::-1]  # asked in another order: the same walk
    assert np.allclose(pa, pb)
    assert not np.allclose(pa, np.array([c.position(t) for t in ts]))
    assert np.abs(pa).max() <= WALK_LIMIT_DEG + 1e-9
    step = np.hypot(*np.diff(pa, axis=0).T) / np.diff(ts)
    assert np.median(step) == pytest.approx(10.0, rel=0.05)


@pytest.mark.parametrize("bad", ["circle:1", "circle:5,0", "spiral:3", "walk:x", "walk:-1", "line:1,2,3,4,0",
                                 "jump:1,2,3,4", "circle:nan,3"])
def test_bad_path_names_the_option(bad: str) -> None:
    with pytest.raises(OptionError, match="^path: "):
        options_from_query({"path": bad})


def test_two_beacons_light_adds() -> None:
    one = from_preset("bench", (-25.0, 10.0))
    other = from_preset("bench", (20.0, -15.0))
    both = from_preset("bench", (-25.0, 10.0), extra_sources=((20.0, -15.0),))
    poses = np.array([[-25.0, 10.0], [0.0, 0.0], [20.0, -15.0], [45, 45]])
    e1, e2, e12 = (ph.expected_counts_at(poses[:, 0], poses[:, 1]) for ph in (one, other, both))
    assert np.allclose(e12, e1 + e2 - one.ambient_counts)
    opts = options_from_query({"source": "-25,10;20,-15"})
    assert opts.source == (-25.0, 10.0) and opts.extra_sources == ((20.0, -15.0),)
    with pytest.raises(OptionError, match="^source: "):
        options_from_query({"source": "1,2;none"})


def test_moving_beacon_on_the_virtual_clock_is_deterministic() -> None:
    url = "mock://?preset=bench&path=circle:20,30&seed=2&time_scale=0"

    def run() -> list[tuple[int, float]]:
        out = []
        with Module(url) as m:
            for i in range(30):
                m.move(20.0 * math.cos(i / 5), 20.0 * math.sin(i / 5))
                r = m.read(8)
                out.append((r.device_time_ms, r.mean))
        return out

    a, b = run(), run()
    assert a == b
    assert a[-1][0] > a[0][0] > 0  # module time advances by the modelled durations


def test_truth_carries_a_timestamp_and_follows_the_path() -> None:
    d = options_from_query({"path": "line:-30,0,30,0,10", "seed": "1", "time_scale": "0"}).build().start()
    try:
        for _ in range(200):  # booted (uptime counts from the boot)
            if d.boot_count:
                break
            time.sleep(0.01)
        t0 = d.truth()
        d.clock.advance(5.0)
        t1 = d.truth()
        assert t1["time_s"] == pytest.approx(t0["time_s"] + 5.0)
        assert t1["source_yaw_deg"] == pytest.approx(-30.0 + 6.0 * t1["time_s"], abs=1e-6)
        assert t1["uptime_ms"] >= 5000 and t1["path"]["spec"] == "line:-30,0,30,0,10"
        d.set_source(10.0, 10.0)  # the Mock panel's sliders: the beacon stops following its path
        d.clock.advance(1.0)
        assert (d.truth()["source_yaw_deg"], d.truth()["path"]) == (10.0, None)
    finally:
        d.stop()


def test_mock_cli_path_describe_and_error() -> None:
    r = subprocess.run([sys.executable, "-m", "mock_device", "--path", "circle:20,30", "--source", "-5,5;10,10",
                        "--time-scale", "0", "--seed", "1", "--describe", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    t = json.loads(r.stdout)["truth"]
    assert t["path"]["kind"] == "circle" and len(t["sources_deg"]) == 2 and "time_s" in t
    assert t["sources_deg"][0] == pytest.approx([20.0, 0.0], abs=1e-6)
    r = subprocess.run([sys.executable, "-m", "mock_device", "--path", "spiral:1", "--describe"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--path" in r.stderr
