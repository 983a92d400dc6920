"""One-axis brightness-vs-offset curve families.

Every family maps an offset ``x`` (degrees, offset = source - detector) to an expected ADC reading
(counts, 10-bit)::

    counts(x) = floor + signal(|x - center|)

``signal(u)`` is non-negative, largest at ``u = 0`` and non-increasing in ``u``; its inverse
``distance(signal)`` gives the offset magnitude (degrees) that yields a reading. Parameter vectors are
ordered ``[center_deg, floor_counts, amplitude, shape...]``.

Families
    ``paper``     the paper's three-regime model (Fig. 2a): out-of-range floor, a downward parabola
                  ``peak·(1 - (u/width)²)`` reaching the floor at ``width``, and a saturation plateau
                  ``plateau`` above which the suspected offset is 0°. All five numbers are fitted.
    ``gengauss``  generalized Gaussian ``A·exp(-(u/scale)^beta)``: smooth, soft tails.
    ``lambert``   Lambertian lobe ``A·cos(u)^m`` (u < 90°).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Signal fraction of the amplitude taken as "zero" for the smooth families' nominal width (0.1 %).
NOMINAL_ZERO_FRACTION = 1e-3


class Family:
    """A curve family: names its parameters and gives signal(u) and its inverse. Stateless."""

    name: str = ""
    param_names: tuple[str, ...] = ()
    formula: str = ""

    def signal(self, p: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Signal above the floor (counts) at offset magnitude ``u`` >= 0 (degrees)."""
        raise NotImplementedError

    def peak_signal(self, p: np.ndarray) -> float:
        """Largest signal (counts above floor): the on-axis value, or the plateau if lower."""
        return float(p[2])

    def distance(self, p: np.ndarray, sig: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`signal` for 0 < sig < peak: offset magnitude (degrees)."""
        raise NotImplementedError

    def nominal_width(self, p: np.ndarray) -> float:
        """Offset (degrees) where the curve reaches its floor (or 0.1 % of the amplitude if it never does)."""
        raise NotImplementedError

    def guesses(self, center: float, floor: float, peak: float, hwhm: float) -> list[np.ndarray]:
        """Starting points for the fit, from rough data features."""
        raise NotImplementedError

    def bounds(self, xlo: float, xhi: float, adc_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper parameter bounds."""
        raise NotImplementedError


class Paper(Family):
    name = "paper"
    param_names = ("center_deg", "floor_counts", "peak_counts", "width_deg", "plateau_counts")
    formula = "floor + min(peak*max(0, 1-(u/width)^2), plateau), u=|x-center|"

    def signal(self, p: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.minimum(p[2] * np.clip(1.0 - (u / p[3]) ** 2, 0.0, None), p[4])

    def peak_signal(self, p: np.ndarray) -> float:
        return float(min(p[2], p[4]))

    def distance(self, p: np.ndarray, sig: np.ndarray) -> np.ndarray:
        return p[3] * np.sqrt(np.clip(1.0 - sig / p[2], 0.0, 1.0))

    def nominal_width(self, p: np.ndarray) -> float:
        return float(p[3])

    def guesses(self, center: float, floor: float, peak: float, hwhm: float) -> list[np.ndarray]:
        w = max(hwhm * math.sqrt(2.0), 2.0)
        return [np.array([center, floor, peak, w, peak]), np.array([center, floor, peak * 1.05, w * 1.15, peak])]

    def bounds(self, xlo: float, xhi: float, adc_max: float) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([xlo, -adc_max * 0.05, 0.0, 0.5, 0.0])
        hi = np.array([xhi, adc_max, 2.0 * adc_max, 180.0, 2.0 * adc_max])
        return lo, hi


class GenGauss(Family):
    name = "gengauss"
    param_names = ("center_deg", "floor_counts", "amplitude_counts", "scale_deg", "beta")
    formula = "floor + A*exp(-(u/scale)^beta), u=|x-center|"

    def signal(self, p: np.ndarray, u: np.ndarray) -> np.ndarray:
        return p[2] * np.exp(-((u / p[3]) ** p[4]))

    def distance(self, p: np.ndarray, sig: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return p[3] * np.log(p[2] / sig) ** (1.0 / p[4])

    def nominal_width(self, p: np.ndarray) -> float:
        return float(p[3] * math.log(1.0 / NOMINAL_ZERO_FRACTION) ** (1.0 / p[4]))

    def guesses(self, center: float, floor: float, peak: float, hwhm: float) -> list[np.ndarray]:
        out = []
        for beta in (1.5, 2.0, 3.0):
            s = max(hwhm, 1.0) / math.log(2.0) ** (1.0 / beta)
            out.append(np.array([center, floor, peak, s, beta]))
        return out

    def bounds(self, xlo: float, xhi: float, adc_max: float) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([xlo, -adc_max * 0.05, 0.0, 0.3, 0.4])
        hi = np.array([xhi, adc_max, 2.0 * adc_max, 180.0, 12.0])
        return lo, hi


class Lambert(Family):
    name = "lambert"
    param_names = ("center_deg", "floor_counts", "amplitude_counts", "m")
    formula = "floor + A*cos(min(u, 90deg))^m, u=|x-center|"

    def signal(self, p: np.ndarray, u: np.ndarray) -> np.ndarray:
        return p[2] * np.cos(np.radians(np.minimum(u, 90.0))) ** p[3]

    def distance(self, p: np.ndarray, sig: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.degrees(np.arccos(np.clip((sig / p[2]) ** (1.0 / p[3]), 0.0, 1.0)))

    def nominal_width(self, p: np.ndarray) -> float:
        return float(math.degrees(math.acos(NOMINAL_ZERO_FRACTION ** (1.0 / p[3]))))

    def guesses(self, center: float, floor: float, peak: float, hwhm: float) -> list[np.ndarray]:
        h = min(max(hwhm, 1.0), 80.0)
        m = math.log(0.5) / math.log(math.cos(math.radians(h)))
        return [np.array([center, floor, peak, m]), np.array([center, floor, peak, m * 1.5])]

    def bounds(self, xlo: float, xhi: float, adc_max: float) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([xlo, -adc_max * 0.05, 0.0, 0.05])
        hi = np.array([xhi, adc_max, 2.0 * adc_max, 5000.0])
        return lo, hi


FAMILIES: dict[str, Family] = {f.name: f for f in (Paper(), GenGauss(), Lambert())}


def get_family(name: str) -> Family:
    """Look up a family by name; ``KeyError`` with the known names if unknown."""
    try:
        return FAMILIES[name]
    except KeyError:
        raise KeyError(f"unknown curve family {name!r}; known: {', '.join(FAMILIES)}") from None


@dataclass(frozen=True)
class AxisCurve:
    """A fitted one-axis curve: a family and its parameter vector. Angles in degrees, brightness in counts."""

    family: str
    params: tuple[float, ...]

    def __post_init__(self) -> None:
        fam = get_family(self.family)
        if len(self.params) != len(fam.param_names):
            raise ValueError(f"{self.family} needs {len(fam.param_names)} parameters, got {len(self.params)}")

    @property
    def fam(self) -> Family:
        return FAMILIES[self.family]

    @property
    def p(self) -> np.ndarray:
        return np.asarray(self.params, dtype=float)

    @property
    def center_deg(self) -> float:
        """Offset (degrees) of the curve's maximum: the detector's boresight error on this axis."""
        return float(self.params[0])

    @property
    def floor(self) -> float:
        """Out-of-range floor level (counts): the reading with no light (ambient)."""
        return float(self.params[1])

    @property
    def peak_signal(self) -> float:
        """Largest signal above the floor (counts)."""
        return self.fam.peak_signal(self.p)

    @property
    def saturation_counts(self) -> float:
        """Readings at or above this (counts) mean offset 0° on this axis (the plateau / on-axis value)."""
        return self.floor + self.peak_signal

    def signal_at(self, u: np.ndarray | float) -> np.ndarray:
        """Signal above floor (counts) at offset magnitude ``u`` (degrees from the centre)."""
        return self.fam.signal(self.p, np.abs(np.asarray(u, dtype=float)))

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        """Expected counts at offset ``x`` (degrees)."""
        x = np.asarray(x, dtype=float)
        return self.floor + self.signal_at(x - self.center_deg)

    def distance(self, counts: np.ndarray | float, beyond: float | None = None) -> np.ndarray:
        """Offset magnitude (degrees from the centre) that yields ``counts``.

        Readings at or above :attr:`saturation_counts` give 0; readings at or below the floor give
        ``beyond`` (default: the family's nominal width).
        """
        c = np.asarray(counts, dtype=float)
        sig = c - self.floor
        far = self.fam.nominal_width(self.p) if beyond is None else float(beyond)
        peak = self.peak_signal
        inside = (sig > 0) & (sig < peak)
        safe = np.where(inside, sig, 0.5 * peak if peak > 0 else 1.0)
        d = np.where(inside, self.fam.distance(self.p, safe), np.where(sig >= peak, 0.0, far))
        return np.clip(d, 0.0, far)

    def width_at(self, counts: float) -> float:
        """Offset magnitude (degrees) where the curve falls to ``counts`` (nominal width if never)."""
        if counts <= self.floor:
            return self.fam.nominal_width(self.p)
        return float(self.distance(counts))

    @property
    def hwhm_deg(self) -> float:
        """Half width at half maximum (degrees)."""
        return float(self.fam.distance(self.p, np.asarray(0.5 * self.peak_signal)))

    def to_dict(self) -> dict:
        return {
            "family": self.family,
            "formula": self.fam.formula,
            "params": {n: float(v) for n, v in zip(self.fam.param_names, self.params, strict=True)},
        }

    @classmethod
    def from_dict(cls, d: dict) -> AxisCurve:
        fam = get_family(d["family"])
        params = d["params"]
        missing = [n for n in fam.param_names if n not in params]
        if missing:
            raise KeyError(f"params missing {', '.join(missing)}")
        return cls(fam.name, tuple(float(params[n]) for n in fam.param_names))
