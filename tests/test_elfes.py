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


def test_reading_probability_scaled_to_unit_max():
    m = LobeModel()
    for c in (2.0, 200.0, 599.0):
        rp = reading_probability(GRID, (0.0, 0.0), c, m)
        assert rp.max() == pytest.approx(1.0) and rp.min() >= 0.0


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
    counts = np.round(np.array([readings(m, tuple(c)) for c in cells]) + rng.normal(0, 2, (6, 4)))
    bb = elfes_batch(PLAN, counts, m, prior=0.2)
    for t in range(6):
        s = METHODS["elfes"](PLAN, counts[t], m, grid=GRID, prior=0.2)
        assert np.allclose(bb.belief[t], s.belief)
        assert np.array_equal(bb.peak_cells[t], s.peak_cells)
        assert bb.credible_cells[t] == s.credible_cells
