"""Elfes' update P + R - P R on the reading-probability map."""

import numpy as np
from lobe_model import LobeModel
import pytest

from seres_hil.grid import Grid
from seres_hil.localize import (
    METHODS,
    PAPER_PLAN_CELLS,
    elfes_batch,
    elfes_update,
    peak_ties,
    plan_poses_deg,
    reading_probability,
)
from seres_hil.localize.bayes import bayes
from seres_hil.localize.elfes import elfes




GRID = Grid()
PLAN = plan_poses_deg(PAPER_PLAN_CELLS, GRID)


def readings(model, cell):
    src = np.array(GRID.cell_to_deg(*cell))
    return model.brightness(src[0] - PLAN[:, 0], src[1] - PLAN[:, 1])


def test_update_formula_and_in_place():
    p = np.array([0.0, 0.5, 0.2, 1.0])
    r = np.array([0.3, 0.5, 0.0, 0.7])
    expect = p + r - p * r
    assert np.allclose(elfes_update(p, r), expect)
    q = p.copy()
    assert elfes_update(q, r, out=q) is q and np.allclose(q, expect)


def test_reading_probability_is_the_single_reading_posterior():
    """R = L / sum(L): unit mass, a maximum below 1 that grows with how informative the reading is.
    (Scaled to a maximum of exactly 1, every reading pinned some cell at P = 1 for good.)"""
    m = LobeModel()
    maxima = {}
    for c in (2.0, 200.0, 599.0):  # out of range, a ring, saturated
        rp = reading_probability(GRID, (0.0, 0.0), c, m)
        assert rp.sum() == pytest.approx(1.0) and rp.min() >= 0.0 and rp.max() < 0.5
        maxima[c] = rp.max()
    assert maxima[2.0] < maxima[200.0] < maxima[599.0]  # valley < ring < blob


def test_peak_is_unique_and_meaningful():
    """Before the fix the peak was tied in every trial (6 to 410 cells here) and the lowest index won,
    e.g. (0, 23) or (0, 0) for a beacon at (16, 16); now it is the cell where the readings agree."""
    for ay, ap in ((45.0, 36.0), (60.0, 50.0)):
        m = LobeModel(ay=ay, ap=ap)
        for cell in [(16, 16), (12, 12), (9, 14), (14, 10), (5, 18)]:
            r = elfes(PLAN, readings(m, cell), m)
            assert r.info["peak_ties"] == 1
            assert r.belief.max() < 1.0
            assert r.peak_cell == cell, (ay, cell, r.peak_cell)


def test_ties_are_counted():
    p = np.zeros((2, 24, 24))
    p[0, 3, 4] = p[0, 5, 6] = p[0, 7, 8] = 0.5
    p[1, 1, 1] = 0.7
    p[1, 2, 2] = 0.7 * (1 - 1e-9)  # close, but not a tie
    assert peak_ties(p).tolist() == [3, 1] and peak_ties(p[0]) == 3
    m = LobeModel()
    blind = np.full(4, 2.0)  # nothing seen: the map is flat far from every pose
    r = elfes(PLAN, blind, m, prior=0.5)
    assert r.info["peak_ties"] == peak_ties(r.belief) >= 1


def test_batch_seen_beacons_do_not_pile_up_in_a_corner():
    rng = np.random.default_rng(2)
    m = LobeModel(ay=45.0, ap=36.0)
    cells = rng.integers(4, 20, (200, 2))
    counts = np.array([readings(m, tuple(c)) for c in cells]) + rng.normal(0, 2, (200, 4))
    bb = elfes_batch(PLAN, np.clip(counts, 0, None), m)
    assert (peak_ties(bb.belief) == 1).all()
    assert not (bb.peak_cell == 0).all(axis=1).any()
    err = np.abs(bb.peak_cell - cells).max(axis=1)
    assert np.median(err) <= 1


@pytest.mark.parametrize("bad", [np.nan, -1.0, np.inf])
def test_bad_readings_refused(bad):
    m = LobeModel()
    c = readings(m, (12, 12))
    c[2] = bad
    with pytest.raises(ValueError, match="reading 2 is"):
        elfes(PLAN, c, m)
    with pytest.raises(ValueError, match=r"reading \(1, 2\) is"):
        elfes_batch(PLAN, np.stack([readings(m, (12, 12)), c]), m)


def test_map_only_grows_and_peaks_are_reported():
    m = LobeModel()
    r = elfes(PLAN, readings(m, (16, 16)), m)
    assert r.method == "elfes" and r.beliefs.shape == (4, 24, 24) and r.peak_cells.shape == (4, 2)
    assert np.all(np.diff(r.beliefs, axis=0) >= -1e-15)
    assert r.beliefs.min() >= 0.0 and r.beliefs.max() <= 1.0
    for i in range(4):
        assert tuple(r.peak_cells[i]) == np.unravel_index(np.argmax(r.beliefs[i]), GRID.shape)


def test_prior_changes_levels_not_ranking():
    m = LobeModel(ay=45.0, ap=36.0)
    c = readings(m, (12, 12))
    r0 = elfes(PLAN, c, m, prior=0.0)
    r5 = elfes(PLAN, c, m, prior=0.5)
    assert np.allclose(1.0 - r5.belief, 0.5 * (1.0 - r0.belief))
    assert np.array_equal(r0.peak_cells, r5.peak_cells)
    with pytest.raises(ValueError):
        elfes(PLAN, c, m, prior=1.5)


@pytest.mark.parametrize("cell, ay, ap", [((16, 16), 20.0, 16.0), ((12, 12), 45.0, 36.0)])
def test_elfes_less_concentrated_than_bayes(cell, ay, ap):
    # Trials B-a and E-a: after four samples Elfes still holds a broad region, Bayes a peak
    m = LobeModel(ay=ay, ap=ap)
    c = readings(m, cell)
    e = elfes(PLAN, c, m)
    b = bayes(PLAN, c, m)
    assert e.credible_cells > 2 * b.credible_cells
    en = e.belief / e.belief.sum()
    assert en.max() < 0.5 * b.belief.max()


def test_batch_matches_single_and_registry():
    rng = np.random.default_rng(4)
    m = LobeModel(ay=45.0, ap=36.0)
    cells = rng.integers(0, 24, (6, 2))
    counts = np.clip(np.round(np.array([readings(m, tuple(c)) for c in cells]) + rng.normal(0, 2, (6, 4))), 0, None)
    bb = elfes_batch(PLAN, counts, m, prior=0.2)
    for t in range(6):
        s = METHODS["elfes"](PLAN, counts[t], m, grid=GRID, prior=0.2)
        assert np.allclose(bb.belief[t], s.belief)
        assert np.array_equal(bb.peak_cells[t], s.peak_cells)
        assert bb.credible_cells[t] == s.credible_cells


def test_evaluate_reports_elfes_ties():
    """Over the workspace the old update tied the peak in every trial (median 146 cells, (0,0) won 70 %)."""
    from seres_hil.evaluate import evaluate, format_table

    res = evaluate("bench", trials=200, seed=5, methods=["elfes"])
    e = res["methods"]["elfes"]
    assert e["peak_ties_median"] == 1 and e["tied_fraction"] < 0.05
    corner = (res["_est"]["elfes"]["cell"] == 0).all(axis=1)
    assert corner.mean() < 0.3  # what is left there: beacons no reading saw (the valley maps peak far away)
    assert "peak ties: median 1 cells" in format_table({k: v for k, v in res.items() if not k.startswith("_")})
