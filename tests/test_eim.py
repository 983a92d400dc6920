"""Elliptical Intersection Method: intersections, degenerate pairs, clustering, solvers, batch, LSQ."""

import math

import numpy as np
from lobe_model import LobeModel as _Lobe
import pytest

from seres_hil.grid import Grid
from seres_hil.localize import (
    EIM_TRIANGLE_CELLS,
    METHODS,
    PAPER_OOR_AXES,
    PAPER_PLAN_CELLS,
    cluster_intersections,
    eim_batch,
    eim_ellipses,
    eim_lsq,
    eim_lsq_ellipses,
    ellipses_from_readings,
    intersect_ellipses,
    plan_poses_deg,
    resultant_coefficients,
)

SOLVERS = ("companion", "closed", "newton")
from seres_hil.localize.eim import eim


class LobeModel(_Lobe):
    """The analytic lobe (tests/lobe_model.py) with the paper's widths: 45° yaw, 36° pitch."""

    def __init__(self, ay=45.0, ap=36.0, base=2.0, peak=600.0, floor=6.0, sat_frac=0.999):
        super().__init__(ay, ap, base, peak, floor, sat_frac)


def on_ellipse(pts, e, tol=1e-9):
    h, k, a, b = e
    return np.all(np.abs(((pts[:, 0] - h) / a) ** 2 + ((pts[:, 1] - k) / b) ** 2 - 1.0) < tol)


def crossings(e1, e2, n=40000):
    """Number of transversal intersections, counted as sign changes of ellipse 2 along ellipse 1."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = e1[0] + e1[2] * np.cos(t)
    y = e1[1] + e1[3] * np.sin(t)
    f = ((x - e2[0]) / e2[2]) ** 2 + ((y - e2[1]) / e2[3]) ** 2 - 1.0
    return int(np.count_nonzero(np.sign(f) != np.sign(np.roll(f, 1))))


def triangle_ellipses(src, asp=(1.25, 1.25, 1.25)):
    """Exact ellipses from the EIM triangle through the source `src` (degrees)."""
    p = plan_poses_deg(EIM_TRIANGLE_CELLS)
    asp = np.asarray(asp, dtype=float)
    b = np.hypot((src[0] - p[:, 0]) / asp, src[1] - p[:, 1])
    return p[:, 0], p[:, 1], asp * b, b


# ---------------------------------------------------------------- pairwise intersection
@pytest.mark.parametrize("solver", SOLVERS)
def test_two_circles_known_points(solver):
    pts = intersect_ellipses((0, 0, 5, 5), (6, 0, 5, 5), solver=solver)
    assert sorted(map(tuple, np.round(pts, 10))) == [(3.0, -4.0), (3.0, 4.0)]


@pytest.mark.parametrize("solver", ("companion", "closed"))
def test_random_pairs_complete_and_exact(solver):
    rng = np.random.default_rng(7)
    for _ in range(150):
        e1 = (*rng.uniform(-30, 30, 2), *rng.uniform(5, 40, 2))
        e2 = (*rng.uniform(-30, 30, 2), *rng.uniform(5, 40, 2))
        pts = intersect_ellipses(e1, e2, solver=solver)
        assert on_ellipse(pts, e1) and on_ellipse(pts, e2)
        assert len(pts) == crossings(e1, e2)


def test_solvers_agree():
    rng = np.random.default_rng(11)
    newton_found_all = 0
    n = 300
    for _ in range(n):
        e1 = (*rng.uniform(-30, 30, 2), *rng.uniform(5, 40, 2))
        e2 = (*rng.uniform(-30, 30, 2), *rng.uniform(5, 40, 2))
        ref = np.sort(intersect_ellipses(e1, e2, solver="companion"), axis=0)
        clo = np.sort(intersect_ellipses(e1, e2, solver="closed"), axis=0)
        assert clo.shape == ref.shape and np.allclose(clo, ref, atol=1e-8)
        nwt = np.sort(intersect_ellipses(e1, e2, solver="newton"), axis=0)
        assert len(nwt) <= len(ref)
        if nwt.shape == ref.shape:
            newton_found_all += 1
            assert np.allclose(nwt, ref, atol=1e-8)
    # the paper-style multi-start Newton can miss close roots, but rarely
    assert newton_found_all >= 0.97 * n


@pytest.mark.parametrize("e1, e2", [((0, 0, 20, 10), (10, 5, 15, 15)),
                                    ((-29.4, 0, 40, 30), (8.4, -25.2, 30, 25))])
def test_resultant_and_paper_erratum(e1, e2):
    pts = intersect_ellipses(e1, e2)
    assert len(pts) == 2
    roots = np.roots(resultant_coefficients(e1, e2))
    real = np.sort(roots[np.abs(roots.imag) < 1e-9].real)
    assert np.allclose(real, np.sort(pts[:, 1]), atol=1e-8)  # real roots = intersection pitches
    # the matrix (3) as printed (no -1): Q1 = 0 and Q2 = 0 meet nowhere, no real root at all
    lit = np.roots(resultant_coefficients(e1, e2, paper_literal=True))
    assert np.all(np.abs(lit.imag) > 1.0)


def test_newton_deflation_variant():
    pts = intersect_ellipses((0, 0, 20, 10), (10, 5, 15, 15), solver="newton", deflate=True)
    ref = intersect_ellipses((0, 0, 20, 10), (10, 5, 15, 15))
    assert np.allclose(np.sort(pts, axis=0), np.sort(ref, axis=0), atol=1e-9)


# ---------------------------------------------------------------- degenerate cases
@pytest.mark.parametrize("solver", SOLVERS)
def test_equal_yaw_centres_and_axes(solver):
    # resultant = A(phi)^2 with A linear: a double root at the mid pitch, two mirror points
    pts = intersect_ellipses((0, 0, 10, 5), (0, 4, 10, 5), solver=solver)
    x = 10 * math.sqrt(1 - (2 / 5) ** 2)
    assert sorted(map(tuple, np.round(pts, 9))) == [(round(-x, 9), 2.0), (round(x, 9), 2.0)]


@pytest.mark.parametrize("solver", SOLVERS)
def test_equal_yaw_centres_different_axes(solver):
    e1, e2 = (8.4, -25.2, 30.0, 20.0), (8.4, 8.4, 25.0, 22.0)  # the paper triangle's (14,6)-(14,14) pair
    pts = intersect_ellipses(e1, e2, solver=solver)
    assert len(pts) == crossings(e1, e2) == 2
    assert on_ellipse(pts, e1) and on_ellipse(pts, e2)
    assert pts[:, 0].sum() == pytest.approx(2 * 8.4)  # mirror images about yaw = h


def test_identical_ellipses_give_nothing():
    assert len(intersect_ellipses((1, 2, 10, 5), (1, 2, 10, 5))) == 0
    r = eim_ellipses([1, 1, 30], [2, 2, 0], [10, 10, 20], [5, 5, 20])
    assert r.info["coincident_pairs"] == [(0, 1)]


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize(
    "e1, e2, point",
    [
        ((0, 0, 5, 5), (10, 0, 5, 5), (5.0, 0.0)),  # external tangency, circles
        ((0, 0, 5, 5), (2, 0, 3, 3), (5.0, 0.0)),  # internal tangency
        ((0, 0, 10, 5), (0, 10, 10, 5), (0.0, 5.0)),  # tangency with equal yaw centres
        ((0, 0, 4, 2), (7, 0, 3, 6), (4.0, 0.0)),  # ellipses, different aspect ratios
    ],
)
def test_tangency_single_point(solver, e1, e2, point):
    pts = intersect_ellipses(e1, e2, solver=solver)
    assert len(pts) == 1
    assert np.allclose(pts[0], point, atol=1e-6)


def test_zero_size_ellipse():
    assert np.allclose(intersect_ellipses((3, 4, 0, 0), (0, 0, 5, 5)), [[3, 4]])
    assert np.allclose(intersect_ellipses((0, 0, 5, 5), (3, 4, 0, 0)), [[3, 4]])
    assert len(intersect_ellipses((1, 1, 0, 0), (0, 0, 5, 5))) == 0
    assert np.allclose(intersect_ellipses((1, 1, 0, 0), (1, 1, 0, 0)), [[1, 1]])
    assert len(intersect_ellipses((1, 1, 0, 0), (2, 1, 0, 0))) == 0


def test_zero_axis_segment():
    pts = intersect_ellipses((3, 0, 0, 10), (0, 0, 5, 5))  # vertical segment yaw=3, |pitch|<=10
    assert sorted(map(tuple, np.round(pts, 9))) == [(3.0, -4.0), (3.0, 4.0)]
    assert len(intersect_ellipses((3, 0, 0, 2), (0, 0, 5, 5))) == 0  # too short to reach


@pytest.mark.parametrize("solver", SOLVERS)
def test_no_intersection(solver):
    assert len(intersect_ellipses((0, 0, 5, 5), (20, 0, 5, 5), solver=solver)) == 0  # apart
    assert len(intersect_ellipses((0, 0, 20, 15), (1, 1, 5, 4), solver=solver)) == 0  # nested


# ---------------------------------------------------------------- clustering
def test_clustering_is_the_papers_single_pass():
    pts = np.array([[0, 0], [0, 0], [0, 0], [1, 0], [12, 0], [0, 12]], dtype=float)
    com = pts.mean(axis=0)
    d = np.hypot(*(pts - com).T)
    expect = pts[d <= d.mean()].mean(axis=0)
    keep, est = cluster_intersections(pts)
    assert keep.tolist() == [True, True, True, True, False, False]
    assert np.allclose(est, expect) and np.allclose(est, [0.25, 0.0])
    # iterating (an option, not the paper) drops the remaining outlier too
    keep, est = cluster_intersections(pts, rounds=None)
    assert keep.tolist() == [True, True, True, False, False, False] and np.allclose(est, 0.0)


def test_fewer_than_three_intersections_is_insufficient():
    keep, est = cluster_intersections(np.array([[0.0, 0.0], [1.0, 1.0]]))
    assert est is None and not keep.any()
    r = eim_ellipses([0, 6], [0, 0], [5, 5], [5, 5])  # two ellipses: 2 points
    assert r.status == "insufficient" and r.estimate_deg is None and len(r.intersections) == 2
    r = eim_ellipses([0, 30, -30], [0, 30, 30], [5, 5, 5], [5, 5, 5])  # nothing meets
    assert r.status == "insufficient" and r.estimate_deg is None and len(r.intersections) == 0


# ---------------------------------------------------------------- EIM end to end
@pytest.mark.parametrize("src", [(0.0, 0.0), (-30.0, 25.0), (-50.0, -50.0)])  # Table 1 I-b, I-d, I-c
@pytest.mark.parametrize("solver", SOLVERS)
def test_eim_exact_ellipses_recover_source(src, solver):
    # exact ellipses with the aspect ratio of LobeModel (45/36); the paper's single-pass clustering
    r = eim_ellipses(*triangle_ellipses(src), solver=solver)
    assert r.status == "ok"
    assert np.hypot(*(r.estimate_deg - src)) < 0.5
    assert r.pair_index.shape == (len(r.intersections), 2)
    assert len(r.intersections) == 6 and len(r.cluster) == 3  # 3 pairs x 2 points; 3 at the source


def test_paper_clustering_bias_on_exact_ellipses():
    """Characterization: one outlier pass often keeps a secondary intersection near the source
    (as for Table 1's I-a at (17, 17)); iterating removes it."""
    grid = Grid()
    err1, errn = [], []
    for i in range(0, 24, 2):
        for j in range(0, 24, 2):
            src = np.array(grid.cell_to_deg(i, j))
            ell = triangle_ellipses(src)
            err1.append(np.hypot(*(eim_ellipses(*ell).estimate_deg - src)))
            errn.append(np.hypot(*(eim_ellipses(*ell, rounds=None).estimate_deg - src)))
    assert np.max(errn) < 1e-6
    assert np.median(err1) > 0.5 and np.mean(np.array(err1) < 0.5) > 0.1
    r = eim_ellipses(*triangle_ellipses((17.0, 17.0)))
    assert len(r.cluster) == 5 and np.hypot(*(r.estimate_deg - 17.0)) > 2.0


def test_eim_from_readings_with_model():
    model = LobeModel(ay=60.0, ap=50.0)  # every triangle vertex sees these sources
    grid = Grid()
    poses = plan_poses_deg(EIM_TRIANGLE_CELLS, grid)
    for cell in [(12, 12), (9, 14), (14, 10), (16, 16)]:
        src = np.array(grid.cell_to_deg(*cell))
        counts = model.brightness(src[0] - poses[:, 0], src[1] - poses[:, 1])
        r = eim(poses, counts, model, rounds=None)
        assert r.status == "ok" and not r.out_of_range.any()
        assert np.hypot(*(r.estimate_deg - src)) < 1e-6
        assert np.allclose(r.ellipses[:, :2], poses)
        assert np.allclose(r.ellipses[:, 2] / r.ellipses[:, 3], 60.0 / 50.0)


def test_iterated_clustering_is_exact_everywhere():
    rng = np.random.default_rng(3)
    for src in rng.uniform(-30, 30, (40, 2)):
        r = eim_ellipses(*triangle_ellipses(src, asp=rng.uniform(0.8, 1.5, 3)), rounds=None)
        assert r.status == "ok" and np.hypot(*(r.estimate_deg - src)) < 1e-6


def test_out_of_range_substitute_axes():
    model = LobeModel(ay=20.0, ap=16.0)
    poses = plan_poses_deg(EIM_TRIANGLE_CELLS)
    counts = np.array([2.0, 2.0, 300.0])
    h, k, a, b, oor = ellipses_from_readings(poses, counts, model)
    assert oor.tolist() == [True, True, False]
    assert np.allclose(a[:2], 20.0) and np.allclose(b[:2], 16.0)  # the model's own range
    h, k, a, b, oor = ellipses_from_readings(poses, counts, model, oor_axes=PAPER_OOR_AXES)
    assert np.allclose(a[:2], 45.0) and np.allclose(b[:2], 36.0) and a[2] < 20.0
    r = eim(poses, counts, model, oor_axes=(50.0, 50.0))
    assert np.allclose(r.ellipses[:2, 2:], 50.0) and r.out_of_range.tolist() == [True, True, False]


def test_saturated_reading_zero_size_ellipse_in_eim():
    # source exactly at the third pose: that ellipse is a point lying on the other two
    model = LobeModel()
    poses = plan_poses_deg(EIM_TRIANGLE_CELLS)
    src = poses[2]
    counts = model.brightness(src[0] - poses[:, 0], src[1] - poses[:, 1])
    r = eim(poses, counts, model)
    assert r.ellipses[2, 2] == 0.0 and r.ellipses[2, 3] == 0.0
    assert (0, 2) in r.info["degenerate_pairs"]
    assert r.status == "ok" and np.hypot(*(r.estimate_deg - src)) < 1e-6


# ---------------------------------------------------------------- batch
@pytest.mark.parametrize("solver", ("closed", "companion"))
def test_batch_matches_scalar(solver):
    rng = np.random.default_rng(5)
    T = 300
    src = rng.uniform(-40, 40, (T, 2))
    H, K, A, B = (np.empty((T, 3)) for _ in range(4))
    for t in range(T):
        H[t], K[t], A[t], B[t] = triangle_ellipses(src[t], asp=rng.uniform(0.8, 1.5, 3))
    A *= rng.uniform(0.9, 1.1, (T, 3))  # perturbed: some triangles lose intersections
    A[0, 2] = B[0, 2] = 0.0  # one zero-size ellipse goes through the scalar fallback
    res = eim_batch(H, K, A, B, solver=solver)
    assert res.estimate_deg.shape == (T, 2) and res.intersections.shape == (T, 12, 2)
    for t in range(T):
        s = eim_ellipses(H[t], K[t], A[t], B[t], solver=solver)
        assert res.n_intersections[t] == len(s.intersections)
        assert bool(res.ok[t]) == s.ok
        got = res.intersections[t][res.valid[t]]
        assert np.allclose(np.sort(got, axis=0), np.sort(s.intersections, axis=0), atol=1e-7)
        if s.ok:
            assert np.allclose(res.estimate_deg[t], s.estimate_deg, atol=1e-7)
            assert res.kept[t].sum() == len(s.cluster)
        else:
            assert np.isnan(res.estimate_deg[t]).all()
    assert 0 < res.ok.sum() < T


def test_batch_rounds_none_exact():
    rng = np.random.default_rng(9)
    T = 500
    src = rng.uniform(-30, 30, (T, 2))
    tri = [triangle_ellipses(s, asp=rng.uniform(0.8, 1.5, 3)) for s in src]
    H, K, A, B = (np.array([t[i] for t in tri]) for i in range(4))
    res = eim_batch(H, K, A, B, rounds=None)
    assert res.ok.all()
    assert np.max(np.hypot(*(res.estimate_deg - src).T)) < 1e-6


# ---------------------------------------------------------------- least squares
def test_lsq_exact_and_non_meeting():
    src = np.array([5.0, -3.0])
    h, k, a, b = triangle_ellipses(src, asp=(1.2, 1.0, 1.3))
    r = eim_lsq_ellipses(h, k, a, b)
    assert r.status == "ok" and np.hypot(*(r.estimate_deg - src)) < 1e-4
    # shrink all ellipses by 30 %: they no longer meet, EIM has nothing, LSQ still localizes
    r0 = eim_ellipses(h, k, 0.7 * a, 0.7 * b)
    assert r0.status == "insufficient" and len(r0.intersections) == 0
    r = eim_lsq_ellipses(h, k, 0.7 * a, 0.7 * b)
    assert r.status == "ok" and np.hypot(*(r.estimate_deg - src)) < 8.0
    assert r.info["rms_deg"] > 1.0


def test_lsq_out_of_range_outside_mode():
    model = LobeModel(ay=20.0, ap=16.0)
    grid = Grid()
    poses = plan_poses_deg(PAPER_PLAN_CELLS, grid)
    src = np.array(grid.cell_to_deg(16, 16))
    counts = model.brightness(src[0] - poses[:, 0], src[1] - poses[:, 1])
    assert (counts[:3] <= model.floor_counts).all() and counts[3] > model.floor_counts
    r = eim_lsq(poses, counts, model, oor_mode="outside")
    assert r.status == "ok"
    est = r.estimate_deg
    # on the in-range ellipse, outside the three detection ellipses
    assert abs(r.info["residuals_deg"][3]) < 1e-3
    for p in poses[:3]:
        assert ((est[0] - p[0]) / 20.0) ** 2 + ((est[1] - p[1]) / 16.0) ** 2 >= 1.0 - 1e-6
    only_oor = eim_lsq(poses[:3], counts[:3], model, oor_mode="outside")
    assert only_oor.status == "insufficient" and only_oor.estimate_deg is None


def test_methods_registry_eim():
    assert set(METHODS) == {"eim", "eim-lsq", "bayes-ring", "bayes-forward", "elfes"}
    model = LobeModel(ay=60.0, ap=50.0)
    poses = plan_poses_deg(EIM_TRIANGLE_CELLS)
    counts = model.brightness(2.0 - poses[:, 0], 3.0 - poses[:, 1])
    for name in ("eim", "eim-lsq"):
        opts = {"rounds": None} if name == "eim" else {}
        r = METHODS[name](poses, counts, model, grid=Grid(), **opts)
        assert r.method == name and r.status == "ok"
        assert np.hypot(r.estimate_deg[0] - 2.0, r.estimate_deg[1] - 3.0) < 0.5


def test_unknown_solver_rejected():
    with pytest.raises(ValueError):
        intersect_ellipses((0, 0, 1, 1), (1, 0, 1, 1), solver="bisect")


def test_scalar_ferrari_finds_every_real_root():
    """The real-arithmetic Ferrari of the scalar path against quartics with known roots."""
    from seres_hil.localize.eim import _py_polish, _py_quartic_closed

    rng = np.random.default_rng(5)
    for trial in range(400):
        n_real = (0, 2, 4)[trial % 3]
        real = np.sort(rng.uniform(-3, 3, n_real))
        pairs = [complex(rng.uniform(-3, 3), rng.uniform(0.05, 2)) for _ in range((4 - n_real) // 2)]
        roots = list(real) + [z for c in pairs for z in (c, c.conjugate())]
        coef = list(np.real(np.poly(roots)) * rng.uniform(0.1, 10))
        got = np.sort([_py_polish(coef, x) for x in _py_quartic_closed(coef)])
        if n_real and np.min(np.diff(real, prepend=-np.inf)) > 1e-3:
            assert len(got) == n_real and np.allclose(got, real, atol=1e-9), (roots, got)
        elif not n_real:
            assert len(got) == 0
    # a double root (tangency) is returned as a candidate, not lost to rounding
    coef = list(np.poly([1.0, 1.0, -2.0, 0.5]))
    got = [_py_polish(coef, x) for x in _py_quartic_closed(coef)]
    assert min(abs(g - 1.0) for g in got) < 1e-6


def test_scalar_polish_reaches_rounding_level_and_never_makes_a_root_worse():
    from seres_hil.localize.eim import _py_polish

    rng = np.random.default_rng(8)
    for _ in range(200):
        roots = np.sort(rng.uniform(-2, 2, 4))
        if np.min(np.diff(roots)) < 0.05:
            continue
        coef = list(np.poly(roots) * rng.uniform(0.1, 10))
        for r in roots:
            for err in (1e-13, 1e-11, 1e-6):  # the unguarded branch, and the guarded one
                assert abs(_py_polish(coef, r + err) - r) <= 1e-12 * (1 + abs(r)), (roots, r, err)
    coef = list(np.poly([1.0, 1.0, -2.0, 0.5]))  # a double root (tangency): steps are rounding noise
    for x0 in (1.0, 1.0 + 1e-12, 1.0 + 1e-9, 1.0 + 1e-7, 1.0 - 1e-7):
        assert abs(_py_polish(coef, x0) - 1.0) <= max(abs(x0 - 1.0), 1e-12)
    assert _py_polish(coef, 10.0) == 10.0  # a step of 0.1 or more is refused, not taken


def test_batched_ferrari_finds_what_the_scalar_one_finds():
    """The vectorized closed form (eim_batch) against the scalar one, candidate for candidate: general
    quartics, biquadratics (q = 0), double roots (tangency) and no real roots."""
    from seres_hil.localize.eim import _py_quartic_closed, _quartic_roots_closed

    rng = np.random.default_rng(11)
    coefs = [np.poly(rng.uniform(-3, 3, 4)) * rng.uniform(0.1, 10) for _ in range(300)]
    coefs += [np.poly([r, -r, s, -s]) for r, s in rng.uniform(0.1, 3, (50, 2))]  # biquadratic
    coefs += [np.poly([1.0, 1.0, -2.0, x]) for x in rng.uniform(-3, 3, 50)]  # a double root
    coefs += [np.real(np.poly([complex(a, b), complex(a, -b), complex(c, d), complex(c, -d)]))
              for a, b, c, d in rng.uniform(0.2, 2, (50, 4))]  # no real root
    # ill-conditioned: a multiply by 1/c0 instead of the scalar's division once lost two candidates here
    coefs.append(np.array([-0.001696102324392706, -502.0473702143462, -35.12491650629998,
                           0.0014767879292603217, 6.59293540075475]))
    roots, ok = _quartic_roots_closed(np.array(coefs))
    assert ok.any(axis=1).sum() >= 400
    for c, r, k in zip(coefs, roots, ok):
        want = np.sort(_py_quartic_closed(list(c)))
        got = np.sort(r[k])
        assert len(got) == len(want) and np.allclose(got, want, rtol=1e-12, atol=1e-12), (c, got, want)
