"""Discretised orientation workspace of the SeReS docking detector.

The paper maps the 100 deg x 100 deg yaw/pitch workspace onto a 24 x 24 grid of 4.2 deg cells
(cell (0,0) is the lower west corner, (23,23) the upper east, (12,12) the centre at (0 deg, 0 deg)).
Its Table 1 fixes the conversion

    cell = round(deg / 4.2) + 12        (clipped to the grid)

so (17,17) deg -> (16,16), (0,0) -> (12,12), (-50,-50) -> (0,0), (-30,25) -> (5,18).

`Grid` generalises this to any cell size and count: the centre of cell i is
``(i - centre) * cell_deg`` degrees, and a direction belongs to the cell whose centre is nearest
(ties, exactly half-way, go to the higher index: floor(x + 0.5)).

Arrays over cells are indexed ``[i_yaw, i_pitch]`` (yaw is the first axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Grid", "PAPER_GRID"]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, init=False)
class Grid:
    """A rectangular grid of square cells over the yaw/pitch workspace.

    Attributes:
        n_yaw, n_pitch: number of cells along yaw (first array axis) and pitch.
        cell_deg: cell size, degrees (same on both axes).
        centre_yaw, centre_pitch: index of the cell whose centre is at 0 deg; default n // 2
            (12 for the paper's 24 x 24 grid).
    """

    n_yaw: int
    n_pitch: int
    cell_deg: float
    centre_yaw: int
    centre_pitch: int
    # cell-centre arrays are cached_property values (stored in the instance __dict__)

    def __init__(
        self,
        n_yaw: int = 24,
        n_pitch: int = 24,
        cell_deg: float = 4.2,
        centre_yaw: int | None = None,
        centre_pitch: int | None = None,
    ) -> None:
        """A centre left as None is ``n // 2`` on its axis (the centre is always an int after this)."""
        if n_yaw < 1 or n_pitch < 1:
            raise ValueError("grid needs at least one cell on each axis")
        if not (cell_deg > 0 and math.isfinite(cell_deg)):
            raise ValueError("cell_deg must be a positive finite number")
        object.__setattr__(self, "n_yaw", n_yaw)
        object.__setattr__(self, "n_pitch", n_pitch)
        object.__setattr__(self, "cell_deg", cell_deg)
        object.__setattr__(self, "centre_yaw", n_yaw // 2 if centre_yaw is None else centre_yaw)
        object.__setattr__(self, "centre_pitch", n_pitch // 2 if centre_pitch is None else centre_pitch)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def covering(cls, span_deg: float = 100.0, cell_deg: float = 4.2) -> Grid:
        """Square grid of ``ceil(span/cell)`` cells per axis with the centre cell at n // 2.

        ``Grid.covering(100, 4.2)`` is the paper's 24 x 24 grid; ``covering(100, 1.0)`` is 100 x 100,
        ``covering(100, 0.25)`` is 400 x 400.
        """
        n = int(math.ceil(span_deg / cell_deg - 1e-9))
        return cls(n_yaw=n, n_pitch=n, cell_deg=float(cell_deg))

    # ------------------------------------------------------------------ shape / extent
    @property
    def shape(self) -> tuple[int, int]:
        """(n_yaw, n_pitch)."""
        return (self.n_yaw, self.n_pitch)

    @property
    def n_cells(self) -> int:
        return self.n_yaw * self.n_pitch

    @property
    def extent_deg(self) -> tuple[float, float, float, float]:
        """(yaw_min, yaw_max, pitch_min, pitch_max) of the outer cell edges, degrees."""
        c = self.cell_deg
        return (
            (-self.centre_yaw - 0.5) * c,
            (self.n_yaw - self.centre_yaw - 0.5) * c,
            (-self.centre_pitch - 0.5) * c,
            (self.n_pitch - self.centre_pitch - 0.5) * c,
        )

    # ------------------------------------------------------------------ cell centres (cached)
    @cached_property
    def yaw_centres(self) -> NDArray[np.float64]:
        """1-D yaw of the cell centres, degrees, shape (n_yaw,)."""
        return _readonly((np.arange(self.n_yaw) - self.centre_yaw) * float(self.cell_deg))

    @cached_property
    def pitch_centres(self) -> NDArray[np.float64]:
        """1-D pitch of the cell centres, degrees, shape (n_pitch,)."""
        return _readonly((np.arange(self.n_pitch) - self.centre_pitch) * float(self.cell_deg))

    @cached_property
    def yaw_deg(self) -> NDArray[np.float64]:
        """Yaw of every cell centre, degrees, shape (n_yaw, n_pitch)."""
        return _readonly(np.repeat(self.yaw_centres[:, None], self.n_pitch, axis=1))

    @cached_property
    def pitch_deg(self) -> NDArray[np.float64]:
        """Pitch of every cell centre, degrees, shape (n_yaw, n_pitch)."""
        return _readonly(np.repeat(self.pitch_centres[None, :], self.n_yaw, axis=0))

    # ------------------------------------------------------------------ conversions
    def cell_to_deg(self, i_yaw: ArrayLike, i_pitch: ArrayLike):
        """Cell indices -> cell-centre direction (yaw_deg, pitch_deg). Floats for scalar input."""
        iy = np.asarray(i_yaw, dtype=float)
        ip = np.asarray(i_pitch, dtype=float)
        y = (iy - self.centre_yaw) * self.cell_deg
        p = (ip - self.centre_pitch) * self.cell_deg
        if y.ndim == 0 and p.ndim == 0:
            return float(y), float(p)
        return y, p

    def deg_to_cell(self, yaw_deg: ArrayLike, pitch_deg: ArrayLike, clip: bool = True):
        """Direction (degrees) -> cell indices ``round(deg / cell_deg) + centre``.

        With ``clip`` (default) indices are clipped into the grid, as the paper does for -50 deg
        (-> 0) and +50 deg (-> 23). Ints for scalar input, else intp arrays.
        """
        y = np.asarray(yaw_deg, dtype=float)
        p = np.asarray(pitch_deg, dtype=float)
        iy = np.floor(y / self.cell_deg + 0.5).astype(np.intp) + self.centre_yaw
        ip = np.floor(p / self.cell_deg + 0.5).astype(np.intp) + self.centre_pitch
        if clip:
            iy = np.clip(iy, 0, self.n_yaw - 1)
            ip = np.clip(ip, 0, self.n_pitch - 1)
        if iy.ndim == 0 and ip.ndim == 0:
            return int(iy), int(ip)
        return iy, ip

    def snap_deg(self, yaw_deg: ArrayLike, pitch_deg: ArrayLike):
        """Direction -> centre of its (clipped) cell, degrees."""
        return self.cell_to_deg(*self.deg_to_cell(yaw_deg, pitch_deg))

    def contains_cell(self, i_yaw: ArrayLike, i_pitch: ArrayLike) -> NDArray[np.bool_]:
        iy = np.asarray(i_yaw)
        ip = np.asarray(i_pitch)
        return (iy >= 0) & (iy < self.n_yaw) & (ip >= 0) & (ip < self.n_pitch)


PAPER_GRID = Grid()
