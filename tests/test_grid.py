"""Grid: the paper's cell conventions (Table 1) and configurable resolutions."""

import numpy as np
import pytest

from seres_hil.grid import PAPER_GRID, Grid


@pytest.mark.parametrize(
    "deg, cell",
    [((17.0, 17.0), (16, 16)), ((0.0, 0.0), (12, 12)), ((-50.0, -50.0), (0, 0)), ((-30.0, 25.0), (5, 18))],
)
def test_table1_conversions(deg, cell):
    assert Grid().deg_to_cell(*deg) == cell


def test_default_grid_is_papers():
    g = Grid()
    assert (g.n_yaw, g.n_pitch, g.cell_deg, g.centre_yaw, g.centre_pitch) == (24, 24, 4.2, 12, 12)
    assert g == PAPER_GRID == Grid.covering(100.0, 4.2)
    assert g.cell_to_deg(12, 12) == (0.0, 0.0)
    assert g.cell_to_deg(0, 0) == pytest.approx((-50.4, -50.4))
    assert g.cell_to_deg(23, 23) == pytest.approx((46.2, 46.2))


def test_clipping_and_unclipped():
    g = Grid()
    assert g.deg_to_cell(50.0, -60.0) == (23, 0)
    assert g.deg_to_cell(50.0, -60.0, clip=False) == (24, -2)


def test_half_cell_rounds_up():
    # 2.1 / 4.2 is exactly 0.5 in binary floating point: the boundary belongs to the higher cell
    g = Grid()
    assert g.deg_to_cell(2.1, -2.1) == (13, 12)


def test_round_trip_every_cell():
    for g in (Grid(), Grid.covering(100.0, 1.0), Grid(n_yaw=7, n_pitch=5, cell_deg=3.0)):
        iy, ip = np.meshgrid(np.arange(g.n_yaw), np.arange(g.n_pitch), indexing="ij")
        y, p = g.cell_to_deg(iy, ip)
        by, bp = g.deg_to_cell(y + 0.49 * g.cell_deg, p - 0.49 * g.cell_deg)
        assert np.array_equal(by, iy) and np.array_equal(bp, ip)


def test_cell_centre_arrays_indexing():
    g = Grid(n_yaw=5, n_pitch=3, cell_deg=2.0)
    assert g.yaw_deg.shape == g.pitch_deg.shape == (5, 3) == g.shape
    assert np.array_equal(g.yaw_deg[:, 0], [-4.0, -2.0, 0.0, 2.0, 4.0])  # yaw is the first index
    assert np.array_equal(g.pitch_deg[0, :], [-2.0, 0.0, 2.0])
    assert np.all(g.yaw_deg == g.yaw_deg[:, :1]) and np.all(g.pitch_deg == g.pitch_deg[:1, :])
    assert g.yaw_deg[3, 1] == g.cell_to_deg(3, 1)[0] and g.pitch_deg[3, 1] == g.cell_to_deg(3, 1)[1]
    with pytest.raises(ValueError):
        g.yaw_deg[0, 0] = 1.0  # cached arrays are read-only
    assert g.yaw_deg is g.yaw_deg  # cached


def test_configurable_resolutions():
    g1 = Grid.covering(100.0, 1.0)
    assert g1.shape == (100, 100) and g1.centre_yaw == 50
    assert g1.deg_to_cell(-50.0, 49.0) == (0, 99)
    g4 = Grid.covering(100.0, 0.25)
    assert g4.shape == (400, 400)
    assert g4.deg_to_cell(17.0, -30.0) == (268, 80)
    lo_y, hi_y, lo_p, hi_p = g4.extent_deg
    assert lo_y == pytest.approx(-50.125) and hi_y == pytest.approx(49.875)


def test_vectorized_conversion():
    g = Grid()
    iy, ip = g.deg_to_cell(np.array([17.0, 0.0, -50.0, -30.0]), np.array([17.0, 0.0, -50.0, 25.0]))
    assert iy.tolist() == [16, 12, 0, 5] and ip.tolist() == [16, 12, 0, 18]


def test_invalid_grid():
    with pytest.raises(ValueError):
        Grid(n_yaw=0)
    with pytest.raises(ValueError):
        Grid(cell_deg=-1.0)
