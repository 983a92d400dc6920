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
    h, k, a, b = triangle_ellipses(src, asp=(1.2, 1.0, 1.3))  # flat offsets: the paper's ellipses
    r = eim_lsq_ellipses(h, k, a, b, geometry="flat")
    assert r.status == "ok" and np.hypot(*(r.estimate_deg - src)) < 1e-4
    # shrink all ellipses by 30 %: they no longer meet, EIM has nothing, LSQ still localizes
    r0 = eim_ellipses(h, k, 0.7 * a, 0.7 * b)
    assert r0.status == "insufficient" and len(r0.intersections) == 0
    r = eim_lsq_ellipses(h, k, 0.7 * a, 0.7 * b, geometry="flat")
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


def test_closed_form_finds_every_real_root():
    """The real-arithmetic Ferrari (every EIM path) against quartics with known roots: general quartics,
    biquadratics (q = 0), double roots (tangency), no real roots, and an ill-conditioned case."""
    from seres_hil.localize.ellipse import _polish_vec, _quartic_roots_closed

    rng = np.random.default_rng(5)
    coefs, want = [], []
    for trial in range(400):
        n_real = (0, 2, 4)[trial % 3]
        real = np.sort(rng.uniform(-3, 3, n_real))
        pairs = [complex(rng.uniform(-3, 3), rng.uniform(0.05, 2)) for _ in range((4 - n_real) // 2)]
        roots = list(real) + [z for c in pairs for z in (c, c.conjugate())]
        coefs.append(np.real(np.poly(roots)) * rng.uniform(0.1, 10))
        want.append(real if not n_real or np.min(np.diff(real, prepend=-np.inf)) > 1e-3 else None)
    for r, s_ in rng.uniform(0.1, 3, (50, 2)):  # biquadratic
        coefs.append(np.poly([r, -r, s_, -s_]))
        want.append(np.sort([r, -r, s_, -s_]))
    C = np.array(coefs)
    roots, ok = _quartic_roots_closed(C)
    for c, rr, kk, w in zip(C, roots, ok, want):
        if w is None:
            continue
        got = np.sort(_polish_vec(np.repeat(c[None], kk.sum(), 0), rr[kk]))
        assert len(got) == len(w) and np.allclose(got, w, atol=1e-9), (c, got, w)
    # a double root (tangency) is returned as a candidate, not lost to rounding
    c = np.poly([1.0, 1.0, -2.0, 0.5])
    rr, kk = _quartic_roots_closed(c[None])
    got = _polish_vec(np.repeat(c[None], kk.sum(), 0), rr[0][kk[0]])
    assert min(abs(g - 1.0) for g in got) < 1e-6
    # ill-conditioned (a root near -3e5): a multiply by 1/c0 instead of a division once lost two of the
    # four candidates here. (Their accuracy near 0 is poor on such a quartic; pair normalization keeps
    # EIM's resultants far from it.)
    c = np.array([-0.001696102324392706, -502.0473702143462, -35.12491650629998, 0.0014767879292603217,
                  6.59293540075475])
    rr, kk = _quartic_roots_closed(c[None])
    assert kk.sum() == 4 and np.min(np.abs(rr[0] + 2.96000568e5)) < 1.0


def test_polish_reaches_rounding_level_and_never_makes_a_root_worse():
    from seres_hil.localize.ellipse import _polish_vec

    rng = np.random.default_rng(8)
    cs, xs, rs = [], [], []
    for _ in range(200):
        roots = np.sort(rng.uniform(-2, 2, 4))
        if np.min(np.diff(roots)) < 0.05:
            continue
        coef = np.poly(roots) * rng.uniform(0.1, 10)
        for r in roots:
            for err in (1e-13, 1e-11, 1e-6):  # the unguarded branch, and the guarded one
                cs.append(coef), xs.append(r + err), rs.append(r)
    got = _polish_vec(np.array(cs), np.array(xs))
    rs = np.array(rs)
    assert np.all(np.abs(got - rs) <= 1e-12 * (1 + np.abs(rs)))
    coef = np.poly([1.0, 1.0, -2.0, 0.5])  # a double root (tangency): steps are rounding noise
    x0 = np.array([1.0, 1.0 + 1e-12, 1.0 + 1e-9, 1.0 + 1e-7, 1.0 - 1e-7, 10.0])
    got = _polish_vec(np.repeat(coef[None], len(x0), 0), x0)
    assert np.all(np.abs(got[:-1] - 1.0) <= np.maximum(np.abs(x0[:-1] - 1.0), 1e-12))
    assert got[-1] == 10.0  # a step of 0.1 or more is refused, not taken


# ---------------------------------------------------------------- least squares, batched and in the detector frame
def _scipy_lsq(h, k, a, b):
    """The eim-lsq of before issue 13: scipy's least_squares from the best 3 starts, flat offsets."""
    from scipy.optimize import least_squares

    def res(x):
        dx, dy = x[0] - h, x[1] - k
        r, rho = np.hypot(dx, dy), np.hypot(dx / a, dy / b)
        return np.where(rho > 1e-12, r - r / np.maximum(rho, 1e-300), -np.minimum(a, b))

    base = eim_ellipses(h, k, a, b)
    starts = [np.array([h.mean(), k.mean()])] + ([base.estimate_deg] if base.ok else []) + list(base.intersections)
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    for m in range(len(h)):
        starts.extend(np.stack([h[m] + a[m] * np.cos(ang), k[m] + b[m] * np.sin(ang)], axis=1))
    S = sorted(starts, key=lambda s: float(np.sum(res(s) ** 2)))[:3]
    sols = [least_squares(res, s, x_scale=10.0, xtol=1e-10, ftol=1e-12, gtol=1e-12) for s in S]
    return min(sols, key=lambda s: s.cost)


def test_lsq_batch_minimizes_the_same_objective_as_scipy():
    from seres_hil.localize import eim_lsq_batch

    rng = np.random.default_rng(21)
    T = 120
    src = rng.uniform(-40, 40, (T, 2))
    tri = [triangle_ellipses(s, asp=rng.uniform(0.8, 1.5, 3)) for s in src]
    H, K, A, B = (np.array([t[i] for t in tri]) for i in range(4))
    A = A * rng.uniform(0.85, 1.15, (T, 3))  # noisy: most no longer meet in one point
    r = eim_lsq_batch(H, K, A, B, geometry="flat")
    assert r.ok.all() and r.estimate_deg.shape == (T, 2) and r.residuals_deg.shape == (T, 3)
    same = 0
    for t in range(T):
        ref = _scipy_lsq(H[t], K[t], A[t], B[t])
        assert r.cost[t] <= ref.cost * (1 + 1e-6) + 1e-9, (t, r.cost[t], ref.cost)
        same += np.hypot(*(r.estimate_deg[t] - ref.x)) < 1e-5
    assert same >= 0.95 * T


def test_lsq_single_is_the_batch_with_one_trial():
    from seres_hil.localize import eim_lsq_batch

    rng = np.random.default_rng(4)
    src = rng.uniform(-30, 30, (20, 2))
    tri = [triangle_ellipses(s, asp=rng.uniform(0.8, 1.5, 3)) for s in src]
    H, K, A, B = (np.array([t[i] for t in tri]) * (1.0 if i < 2 else rng.uniform(0.9, 1.1, (20, 3)))
                  for i in range(4))
    r = eim_lsq_batch(H, K, A, B)
    for t in range(20):
        s = eim_lsq_ellipses(H[t], K[t], A[t], B[t])
        assert np.allclose(s.estimate_deg, r.estimate_deg[t], atol=1e-9)
        assert s.info["rms_deg"] == pytest.approx(float(r.rms_deg[t]), abs=1e-9)


def test_lsq_detector_geometry_recovers_the_source_where_flat_offsets_do_not():
    """Ellipses drawn in the detector's own frame (what a pan/tilt detector's iso-brightness curves are):
    the detector-frame residuals recover the source exactly, the paper's flat offsets do not."""
    from calibration.geometry import detector_offsets

    p = plan_poses_deg(EIM_TRIANGLE_CELLS)
    flat_err = []
    for src in [(5.0, -3.0), (-20.0, 30.0), (25.0, -40.0), (-35.0, -20.0), (10.0, 40.0)]:
        dy, dp = detector_offsets(p[:, 0], p[:, 1], src[0], src[1])
        asp = np.array([1.25, 1.1, 1.3])
        b = np.hypot(dy / asp, dp)
        a = asp * b
        r = eim_lsq_ellipses(p[:, 0], p[:, 1], a, b)  # geometry="detector" is the default
        assert r.status == "ok" and r.info["geometry"] == "detector"
        assert np.hypot(*(r.estimate_deg - src)) < 1e-4 and r.info["rms_deg"] < 1e-5
        f = eim_lsq_ellipses(p[:, 0], p[:, 1], a, b, geometry="flat")
        flat_err.append(np.hypot(*(f.estimate_deg - src)))
    assert max(flat_err) > 1.0


def test_lsq_options_checked():
    with pytest.raises(ValueError, match="geometry"):
        eim_lsq_ellipses([0, 10, 20], [0, 5, 0], [5, 5, 5], [5, 5, 5], geometry="round")
    with pytest.raises(ValueError, match="oor_mode"):
        eim_lsq_ellipses([0, 10, 20], [0, 5, 0], [5, 5, 5], [5, 5, 5], oor_mode="inside")


@pytest.mark.parametrize("bad", [np.nan, -3.0, np.inf])
@pytest.mark.parametrize("name", ["eim", "eim-lsq"])
def test_bad_readings_refused(name, bad):
    model = LobeModel(ay=60.0, ap=50.0)
    poses = plan_poses_deg(EIM_TRIANGLE_CELLS)
    counts = model.brightness(2.0 - poses[:, 0], 3.0 - poses[:, 1])
    counts[1] = bad
    with pytest.raises(ValueError, match="reading 1 is"):
        METHODS[name](poses, counts, model)


# ---------------------------------------------------------------- evaluate: EIM over all trials, options
@pytest.fixture(scope="module")
def bench_model():
    from seres_hil.evaluate import calibrate_on_mock

    return calibrate_on_mock("bench", None, 1000, False)


def test_evaluate_scores_eim_over_all_trials_too(bench_model):
    """A beacon within ~6° of a triangle pose is almost always insufficient: scored over its successes only,
    EIM looks fine there; over all trials (insufficient = miss) it is a miss."""
    from mock_device.physics import from_preset
    from seres_hil.evaluate import localize_all, score, servo_error_deg, simulate

    grid = Grid()
    rng = np.random.default_rng(3)
    poses = plan_poses_deg(PAPER_PLAN_CELLS, grid)
    r = rng.uniform(0, 5.5, 300)
    t = rng.uniform(0, 2 * np.pi, 300)
    src = poses[3] + np.stack([r * np.cos(t), r * np.sin(t)], axis=1)  # around (14, 14), a triangle pose
    sim = simulate(from_preset("bench"), poses, src, 8, rng, *servo_error_deg("bench"))
    st = score(sim, localize_all(sim, bench_model, ["eim", "eim-lsq"], grid), grid)
    e = st["eim"]
    assert e["insufficient"] > 0.9
    assert e["median_deg_all"] is None and e["p90_cells_all"] is None  # most trials are misses
    assert e["within_1_cell_all"] == pytest.approx(e["within_1_cell"] * (1 - e["insufficient"]))
    assert e["within_2_cells_all"] <= 0.1
    lsq = st["eim-lsq"]  # never insufficient here: the two scores agree
    assert lsq["insufficient"] == 0 and lsq["median_deg_all"] == pytest.approx(lsq["median_deg"])
    assert lsq["p90_cells_all"] == pytest.approx(lsq["p90_cells"])


def test_evaluate_passes_every_eim_option_through(bench_model):
    from seres_hil.evaluate import evaluate

    base = evaluate("bench", trials=150, seed=4, methods=["eim", "eim-lsq"], model=bench_model)
    opts = {"eim": {"rounds": None, "min_intersections": 4},
            "eim-lsq": {"geometry": "flat", "oor_axes": PAPER_OOR_AXES}}
    res = evaluate("bench", trials=150, seed=4, methods=["eim", "eim-lsq"], model=bench_model, options=opts)
    for name in ("eim", "eim-lsq"):
        assert not np.allclose(np.nan_to_num(base["_est"][name]["estimate"]),
                               np.nan_to_num(res["_est"][name]["estimate"])), name
    assert res["methods"]["eim"]["insufficient"] >= base["methods"]["eim"]["insufficient"]
    with pytest.raises(ValueError, match="solver"):
        evaluate("bench", trials=20, methods=["eim"], model=bench_model, options={"eim": {"solver": "bisect"}})


def test_evaluate_option_flags(capsys):
    from seres_hil.evaluate import main, parse_options

    assert parse_options("eim", ["rounds=none", "solver=newton", "oor_axes=45,36", "deflate=true",
                                 "n-starts=4"]) == {"rounds": None, "solver": "newton", "oor_axes": (45.0, 36.0),
                                                    "deflate": True, "n_starts": 4}
    assert parse_options("eim-lsq", ["geometry=flat", "bounds_deg=-50,50,-50,50", "max_iter=20"]) == {
        "geometry": "flat", "bounds_deg": (-50.0, 50.0, -50.0, 50.0), "max_iter": 20}
    for method, bad, msg in [("eim", "rounds=x", "int|none"), ("eim", "colour=red", "KEY one of"),
                             ("eim", "solver=bisect", "closed|companion|newton"), ("eim", "rounds", "KEY=VALUE"),
                             ("eim-lsq", "x0=1", "YAW,PITCH"), ("eim-lsq", "n_best=0", "at least 1"),
                             ("eim", "oor_axes=-1,5", "A,B")]:
        with pytest.raises(ValueError, match=msg):
            parse_options(method, [bad])
    assert main(["--trials", "10", "--methods", "eim", "--eim-option", "rounds=x", "-q"]) == 2
    err = capsys.readouterr().err
    assert "--eim-option rounds='x'" in err and len(err.strip().splitlines()) == 1
