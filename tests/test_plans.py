"""Sweep plans as data: expansion, indices, limits, duration estimates."""

from __future__ import annotations

import pytest

from seres_hil.plans import LineSegment, PointSegment, SweepPlan


def test_default_yaw_sweep_is_101_points_one_segment():
    plan = SweepPlan(axis="yaw")
    segs = plan.segments()
    assert len(segs) == 1 and isinstance(segs[0], LineSegment)
    pts = list(plan.points())
    assert len(pts) == 101 and pts[0].cmd_yaw == -50.0 and pts[-1].cmd_yaw == 50.0
    assert all(p.cmd_pitch == 0.0 for p in pts)
    assert [p.index for p in pts] == list(range(101))


def test_pitch_sweep_holds_yaw_at_reference():
    plan = SweepPlan(axis="pitch", reference=(10.0, -5.0), step=5.0)
    assert {p.cmd_yaw for p in plan.points()} == {10.0}
    assert [p.cmd_pitch for p in plan.points()][:3] == [-50.0, -45.0, -40.0]


def test_repeats_and_both_directions_number_points_globally():
    plan = SweepPlan(axis="yaw", step=10.0, repeats=2, both_directions=True)
    segs = plan.segments()
    assert len(segs) == 4 and plan.n_points == 44
    assert [s.step for s in segs] == [10.0, -10.0, 10.0, -10.0]
    assert segs[1].points[0].cmd_yaw == 50.0 and segs[1].points[0].direction == -1
    assert [p.index for p in plan.points()] == list(range(44))


def test_raster_covers_cell_centres_clipped_to_limits():
    plan = SweepPlan(axis="raster")
    pts = list(plan.points())
    assert len(pts) == 576 and all(isinstance(s, PointSegment) for s in plan.segments())
    yaws = sorted({p.cmd_yaw for p in pts})
    assert yaws[0] == -50.0 and yaws[12] == 0.0 and yaws[-1] == pytest.approx(46.2)
    assert (pts[0].cmd_yaw, pts[0].cmd_pitch) == (-50.0, -50.0)


def test_limits_are_checked_before_anything_moves():
    plan = SweepPlan(axis="yaw", start=-60.0, stop=0.0, step=5.0)
    with pytest.raises(ValueError, match=r"point 0: yaw -60.0° is outside the servo limits"):
        plan.check_limits((-50.0, 50.0), (-50.0, 50.0))


@pytest.mark.parametrize("kw,msg", [({"samples": 0}, "samples"), ({"step": 0.0}, "step"),
                                    ({"repeats": 0}, "repeats"), ({"axis": "roll"}, "axis")])
def test_bad_plans_are_refused(kw, msg):
    with pytest.raises(ValueError, match=msg):
        SweepPlan(**kw)


def test_duration_estimate_scales_with_speed_and_settle():
    plan = SweepPlan(axis="yaw", settle_ms=0, samples=1)
    fast, slow = plan.estimate_s(200.0, sample_ms=0), plan.estimate_s(100.0, sample_ms=0)
    assert slow == pytest.approx(2 * fast)
    assert fast == pytest.approx((50 + 100) / 200.0)  # park -> −50°, then 100° of steps
    assert plan.estimate_s(200.0, settle_ms=10, sample_ms=0) == pytest.approx(fast + 101 * 0.01)


def test_plan_round_trips_through_dict():
    plan = SweepPlan(axis="pitch", reference=(3.0, 4.0), repeats=2)
    assert SweepPlan.from_dict(plan.to_dict()) == plan
