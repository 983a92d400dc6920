"""Bayes grid filter: likelihood regimes, the paper's trial shapes, batching, numerics."""

import numpy as np
from lobe_model import LobeModel
import pytest

from seres_hil.grid import Grid
from seres_hil.localize import (
    METHODS,
    PAPER_PLAN_CELLS,
    bayes_batch,
    bayes_update,
    credible_region,
    forward_likelihood,
    peak_cell,
    plan_poses_deg,
    posterior_mean,
    ring_likelihood,
)
from seres_hil.localize.bayes import bayes




GRID = Grid()
PLAN = plan_poses_deg(PAPER_PLAN_CELLS, GRID)


def readings(model, src_cell, poses=PLAN, grid=GRID):
    src = np.array(grid.cell_to_deg(*src_cell))
    return model.brightness(src[0] - poses[:, 0], src[1] - poses[:, 1])


def cheb(a, b):
    return int(np.max(np.abs(np.asarray(a) - np.asarray(b))))


# ---------------------------------------------------------------- likelihood regimes
def test_ring_regimes():
    m = LobeModel()
    pose = np.array(GRID.cell_to_deg(12, 12))
    # saturated: a blob peaking at the pose
    sat = ring_likelihood(GRID, pose, m.saturation_counts + 1, m)
    assert tuple(peak_cell(sat)) == (12, 12)
    # in range: high on the ellipse (a, b) around the pose, low at the pose and far away
    c = m.brightness(8.4, 0.0)
    a, b, _ = m.offsets(c)
    ring = ring_likelihood(GRID, pose, c, m, sigma_deg=2.0)
    assert a == pytest.approx(8.4)
    assert ring[14, 12] == pytest.approx(1.0) and ring[10, 12] == pytest.approx(1.0)
    assert ring[12, 12] < 1e-3 and ring[0, 0] < 1e-3 and ring.min() >= 1e-6
    # out of range: a valley inside the detection ellipse (20 x 16 deg), ~1 far away
    val = ring_likelihood(GRID, pose, 2.0, m, oor_low=0.05)
    assert val[12, 12] == pytest.approx(0.05, abs=1e-3)
    assert val[0, 0] > 0.99 and val[23, 12] > 0.99
    assert val[14, 12] < 0.1  # 8.4 deg from the pose: inside the detection ellipse
    # the valley ellipse follows oor_axes when given
    wide = ring_likelihood(GRID, pose, 2.0, m, oor_axes=(45.0, 36.0))
    assert wide[20, 12] < 0.1 < val[20, 12]


def test_ring_sigma_from_model_and_shapes():
    m = LobeModel()
    lik = ring_likelihood(GRID, PLAN, np.array([2.0, 300.0, 599.5, 100.0]), m, sigma_deg="model")
    assert lik.shape == (4, 24, 24)
    for r in range(4):  # the batched call equals the single ones
        assert np.allclose(lik[r], ring_likelihood(GRID, PLAN[r], [2.0, 300.0, 599.5, 100.0][r], m,
                                                   sigma_deg="model"))


def test_forward_likelihood_shape_spread_and_mean_noise():
    m = LobeModel()
    pose = (0.0, 0.0)
    dark = forward_likelihood(GRID, pose, 2.0, m)
    # a dark reading is impossible where the lobe would be bright, likely where it is dark
    assert dark[12, 12] < 1e-5 * dark[0, 0]  # only the outlier floor is left there
    zero = forward_likelihood(GRID, pose, 0.0, m, outlier=0.0)  # every sample at the ADC floor: censored
    assert zero[0, 0] > 0.05 and zero[12, 12] < 1e-9
    c = m.brightness(8.4, 8.4)
    sharp = forward_likelihood(GRID, pose, c, m, outlier=0.0, cell_spread=False, pose_sigma_deg=0.0)
    assert tuple(peak_cell(sharp)) in {(14, 14), (10, 14), (14, 10), (10, 10)}
    assert sharp[14, 14] == pytest.approx(sharp[10, 10])  # symmetric lobe: mirror cells equal
    # with the within-cell spread the ring is wider: more cells keep a fair share of the peak
    lit = forward_likelihood(GRID, pose, c, m, outlier=0.0, pose_sigma_deg=0.0)
    assert lit[14, 14] == pytest.approx(lit[10, 10]) and lit[14, 14] > 0.5 * lit.max()
    assert (lit > 0.1 * lit.max()).sum() > 1.5 * (sharp > 0.1 * sharp.max()).sum()
    wider = forward_likelihood(GRID, pose, c, m, outlier=0.0, pose_sigma_deg=3.0)
    assert (wider > 0.1 * wider.max()).sum() > (lit > 0.1 * lit.max()).sum()
    # the mean of 8 samples is known sqrt(8) times better than one: a sharper likelihood
    one = forward_likelihood(GRID, pose, c, m, outlier=0.0, cell_spread=False, pose_sigma_deg=0.0)
    eight = forward_likelihood(GRID, pose, c, m, samples=8, outlier=0.0, cell_spread=False, pose_sigma_deg=0.0)
    assert (eight > 0.1 * eight.max()).sum() < (one > 0.1 * one.max()).sum()


def test_forward_likelihood_refuses_bad_readings():
    m = LobeModel()
    for bad in (float("nan"), -1.0, float("inf")):
        with pytest.raises(ValueError, match="reading 1 is"):
            forward_likelihood(GRID, np.zeros((2, 2)), np.array([5.0, bad]), m)


def test_likelihoods_use_the_pan_tilt_geometry():
    """Away from the equator the detector sees a yaw difference shrunk by about cos(pitch): a beacon 20°
    of yaw away at 45° of pitch is only ~14° off the axis, so the ring of a reading made there passes
    through it (with flat offsets the ring would miss it by ~6°)."""
    from calibration.geometry import detector_offsets

    m = LobeModel()
    fine = Grid.covering(100.0, 1.0)
    pose = (0.0, 40.0)
    src = (20.0, 40.0)
    dy, dp = detector_offsets(pose[0], pose[1], *src)
    assert 14.0 < float(np.hypot(dy, dp)) < 16.0
    c = float(m.brightness(dy, dp))
    for lik in (forward_likelihood(fine, pose, c, m, outlier=0.0, samples=8),
                ring_likelihood(fine, pose, c, m, sigma_deg=1.0)):
        iy, ip = fine.deg_to_cell(*src)
        row = lik[:, ip]  # along yaw at the source's pitch
        best = int(np.argmax(row[fine.deg_to_cell(0.0, 0.0)[0]:])) + fine.deg_to_cell(0.0, 0.0)[0]
        assert abs(fine.yaw_centres[best] - src[0]) <= 1.5


def test_float32_fine_grid_matches_float64():
    m = LobeModel(ay=45.0, ap=36.0)
    fine = Grid.covering(100.0, 0.5)
    assert fine.n_cells > 2**14
    for c in (2.0, 300.0, 600.0):
        l32 = ring_likelihood(fine, (8.4, -4.2), c, m)
        l64 = ring_likelihood(fine, (8.4, -4.2), c, m, dtype=np.float64)
        assert l32.dtype == np.float32 and l64.dtype == np.float64
        assert np.max(np.abs(l32 - l64)) < 1e-5


def test_ring_where_exp_underflows_is_the_formula_and_floored_at_eps():
    """A narrow ring on a fine grid: most cells are many sigma off the ring, where exp(-z^2/2) would be
    subnormal or zero. They must come out exactly eps, and the rest as the paper's formula."""
    m = LobeModel()
    fine = Grid.covering(100.0, 0.25)
    pose = (8.4, -4.2)
    c = float(m.brightness(10.0, 0.0))  # a ring of 10 x 8 deg
    a, b, _ = m.offsets(c)
    sigma, eps = 0.5, 1e-6
    from calibration.geometry import detector_offsets

    dy, dp = detector_offsets(pose[0], pose[1], fine.yaw_deg, fine.pitch_deg)
    rho = np.hypot(dy / a, dp / b)
    sn = sigma / (0.5 * (a + b))
    want = eps + (1 - eps) * np.exp(-0.5 * ((rho - 1) / sn) ** 2)
    for dtype, rtol in ((np.float32, 1e-4), (np.float64, 1e-9)):
        got = ring_likelihood(fine, pose, c, m, sigma_deg=sigma, eps=eps, dtype=dtype)
        far = want.astype(dtype) == dtype(eps)  # the exp term rounds away against eps
        assert far.mean() > 0.5
        assert np.all(got[far] == dtype(eps))
        assert np.allclose(got, want, rtol=rtol, atol=0)
        assert not np.any((got > 0) & (got < np.finfo(dtype).tiny))


# ---------------------------------------------------------------- filters
@pytest.mark.parametrize("cell", [(16, 16), (9, 14), (12, 12), (15, 7)])
def test_forward_noise_free_peaks_at_true_cell(cell):
    m = LobeModel(ay=45.0, ap=36.0)  # wide enough that every reading of the plan sees the source
    r = bayes(PLAN, readings(m, cell), m, likelihood="forward")
    assert r.method == "bayes-forward" and r.status == "ok"
    assert r.peak_cell == cell
    assert r.beliefs.shape == (4, 24, 24) and r.peak_cells.shape == (4, 2)
    assert np.allclose(r.beliefs.sum(axis=(1, 2)), 1.0)


def test_trial_Ba_converges_on_fourth_sample():
    m = LobeModel()  # 20 x 16 deg detection range
    c = readings(m, (16, 16))
    assert (c[:3] <= m.floor_counts).all() and c[3] > m.floor_counts  # three out of range, then light
    r = bayes(PLAN, c, m, likelihood="ring")
    assert cheb(r.peak_cell, (16, 16)) <= 2
    # after the three dark readings the map is broad; the fourth reading concentrates it
    _, n3 = credible_region(r.beliefs[2])
    assert r.credible_cells < n3 / 3 and r.beliefs[3].max() > 3 * r.beliefs[2].max()
    rf = bayes(PLAN, c, m, likelihood="forward")
    assert rf.beliefs[3].max() > 3 * rf.beliefs[2].max()


def test_halving_sigma_sharpens_the_peak():
    m = LobeModel(ay=45.0, ap=36.0)
    c = readings(m, (12, 12))  # Trials B-b / B-c: source at the centre
    wide = bayes(PLAN, c, m, sigma_deg=4.2)
    sharp = bayes(PLAN, c, m, sigma_deg=2.1)
    assert sharp.belief.max() > 1.5 * wide.belief.max()
    assert sharp.credible_cells < wide.credible_cells
    assert cheb(sharp.peak_cell, (12, 12)) <= 1 and cheb(wide.peak_cell, (12, 12)) <= 1


def test_noisy_ring_bayes_stays_close():
    rng = np.random.default_rng(1)
    m = LobeModel(ay=45.0, ap=36.0)
    errs = []
    for cell in [(12, 12), (16, 16), (8, 14), (15, 9), (10, 10)]:
        mu = readings(m, cell)
        c = np.round(mu + m.sigma(mu) * rng.standard_normal(4))
        errs.append(cheb(bayes(PLAN, c, m).peak_cell, cell))
    assert max(errs) <= 3


def test_batch_matches_single():
    rng = np.random.default_rng(2)
    m = LobeModel(ay=45.0, ap=36.0)
    cells = rng.integers(0, 24, (12, 2))
    counts = np.array([readings(m, tuple(cl)) for cl in cells])
    counts = np.clip(np.round(counts + rng.normal(0, 2, counts.shape)), 0, None)
    counts[0, 0] = 1.0  # an out-of-range reading
    counts[1, 2] = 1000.0  # a saturated one
    for lik in ("ring", "forward"):
        bb = bayes_batch(PLAN, counts, m, likelihood=lik)
        assert bb.belief.shape == (12, 24, 24) and bb.peak_cells.shape == (12, 4, 2)
        for t in range(12):
            s = bayes(PLAN, counts[t], m, likelihood=lik)
            assert np.allclose(bb.belief[t], s.belief, rtol=1e-9, atol=1e-15)
            assert np.array_equal(bb.peak_cells[t], s.peak_cells)
            assert np.allclose(bb.mean_deg[t], s.mean_deg)
            assert bb.credible_cells[t] == s.credible_cells


def test_prior_and_methods_registry():
    m = LobeModel(ay=45.0, ap=36.0)
    c = readings(m, (14, 14))
    prior = np.zeros(GRID.shape)
    prior[:12, :] = 1.0  # the west half only
    r = bayes(PLAN, c, m, prior=prior)
    assert r.peak_cell[0] < 12 and r.belief[12:, :].sum() == 0.0
    for name in ("bayes-ring", "bayes-forward"):
        res = METHODS[name](PLAN, c, m, grid=GRID)
        assert res.method == name and cheb(res.peak_cell, (14, 14)) <= 1
        assert np.allclose(res.estimate_deg, GRID.cell_to_deg(*res.peak_cell))


def test_many_readings_no_underflow():
    m = LobeModel()
    poses = np.repeat(PLAN[3:4], 200, axis=0)
    c = np.full(200, m.brightness(8.4, 8.4))
    r = bayes(poses, c, m, sigma_deg=1.0)
    assert np.isfinite(r.belief).all() and r.belief.sum() == pytest.approx(1.0)
    assert r.belief.max() > 0.1  # mass on the few ring cells, not spread (uniform would be 1/576)


# ---------------------------------------------------------------- belief helpers
def test_credible_region_and_mean():
    b = np.zeros((3, 3))
    b[0, 0], b[1, 1], b[2, 2], b[0, 2] = 0.5, 0.3, 0.15, 0.05
    mask, n = credible_region(b, 0.9)
    assert n == 3 and mask[0, 0] and mask[1, 1] and mask[2, 2] and not mask[0, 2]
    assert credible_region(b, 0.5)[1] == 1
    masks, ns = credible_region(np.stack([b, np.full((3, 3), 1 / 9)]), 0.9)
    assert ns.tolist() == [3, 9] and masks.shape == (2, 3, 3)
    g = Grid(n_yaw=3, n_pitch=3, cell_deg=2.0)
    d = np.zeros((3, 3))
    d[2, 0] = 1.0
    assert np.allclose(posterior_mean(d, g), [2.0, -2.0])


def test_bayes_update_normalizes_and_resets():
    b = np.full((2, 2), 0.25)
    out = bayes_update(b, np.array([[1.0, 3.0], [0.0, 0.0]]))
    assert np.allclose(out, [[0.25, 0.75], [0.0, 0.0]]) and b[0, 0] == 0.25
    z = bayes_update(out.copy(), np.array([[0.0, 0.0], [1.0, 1.0]]))  # contradicts all mass
    assert np.allclose(z, 0.25)
    bb = np.full((2, 2, 2), 0.25)
    bayes_update(bb, np.array([[[1.0, 1.0], [2.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]]), out=bb)
    assert np.allclose(bb.sum(axis=(1, 2)), 1.0) and np.allclose(bb[1], 0.25)


def test_a_plan_that_sees_no_light_names_no_cell():
    """The audit's unseen beacons: four dark readings leave a map of exclusions whose argmax is wherever
    the probing was thinnest (over the workspace: a low-west bias); the grid methods say not-found."""
    from seres_hil.localize.elfes import elfes, elfes_batch

    m = LobeModel()
    dark = np.full(len(PLAN), m.base)
    for res in (bayes(PLAN, dark, m, likelihood="ring"), bayes(PLAN, dark, m, likelihood="forward"),
                elfes(PLAN, dark, m)):
        assert res.status == "not-found" and not res.ok
    lit = dark.copy()
    lit[3] = m.brightness(8.4, 8.4)
    assert bayes(PLAN, lit, m, likelihood="forward").status == "ok"
    for fn in (bayes_batch, elfes_batch):
        bb = fn(PLAN, np.stack([dark, lit]), m)
        assert list(bb.seen) == [False, True]
