"""Light physics of the simulated SeReS docking detector.

This is the mock's *truth*: where the beacon is and how bright the detector sees it. Nothing here is ever
sent over the protocol; the host only sees ADC counts.

Geometry
    The beacon is a stationary IR source at direction (``source_yaw``, ``source_pitch``) degrees and
    ``distance_cm``. The detector points along the module's pose (yaw, pitch). The angle between the detector
    axis and the beacon is resolved into a yaw and a pitch component in the detector's own frame
    (azimuthal-equidistant), so that near the axis the offset is simply ``source - pose``.

Response
    ``fraction(dyaw, dpitch)`` is the noise-free brightness as a fraction of ADC full scale. Two shapes:

    * ``parabolic`` (preset ``ideal``): ``peak * max(0, 1 - r²)`` with the elliptical radius
      ``r² = (dyaw/width_yaw)² + (dpitch/width_pitch)²``. Exactly the paper's downward parabola, reaching zero
      at 45° in yaw and 36° in pitch (the paper's "bare minimum" out-of-range offsets).
    * ``lobe`` (preset ``bench``): a generalized-Gaussian lobe ``peak * exp(-ln(1000)·r^beta)`` that falls to
      0.1 % of the peak at the widths, with soft tails, plus *oblique anomalies*: secondary lobes above-east
      and below-west of the axis, which 1D yaw/pitch sweeps never see. The paper blames such anomalies for
      its bench failures.

    Or a measured table (``response_table``): a regular grid of ``yaw_offset_deg, pitch_offset_deg,
    brightness_fraction``, interpolated bilinearly, zero outside.

    The peak scales with (30 cm / distance)² and stays below full scale: at 30 cm it never saturates.

ADC
    counts = clip(round(ambient + 1023·fraction + N(0, σ(signal))), 0, 1023), with
    σ(signal) = sqrt(noise_floor² + noise_shot · signal) in counts.
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

ADC_MAX = 1023
LN1000 = math.log(1000.0)


@dataclass(frozen=True)
class Anomaly:
    """A secondary Gaussian lobe of the response, centred at an offset (degrees)."""

    yaw_deg: float
    pitch_deg: float
    sigma_deg: float
    fraction: float  # peak height, fraction of full scale at 30 cm


@dataclass(frozen=True)
class LightPhysics:
    """The simulated beacon and detector. All angles in degrees, brightness in fractions of full scale."""

    source_yaw: float = 0.0
    source_pitch: float = 0.0
    distance_cm: float = 30.0
    shape: str = "parabolic"  # "parabolic" | "lobe" | "table"
    peak_fraction: float = 0.12  # on-axis brightness at 30 cm (paper: never saturates; > 4.3 % on axis)
    width_yaw_deg: float = 45.0  # offset where the response reaches the out-of-range floor
    width_pitch_deg: float = 36.0
    beta: float = 2.0  # generalized-Gaussian exponent ("lobe" shape)
    ambient_counts: float = 0.0
    noise_floor_counts: float = 0.0
    noise_shot: float = 0.0  # counts of variance per count of signal
    anomalies: tuple[Anomaly, ...] = ()
    table: ResponseTable | None = field(default=None, compare=False)
    beacon_present: bool = True  # False (``source=none``): no beacon anywhere, the detector sees ambient light only
    extra_sources: tuple[tuple[float, float], ...] = ()  # more beacons (yaw, pitch) deg, as bright: light adds

    # -- response ---------------------------------------------------------------------------------------
    def scale(self) -> float:
        """Inverse-square brightness scale relative to 30 cm."""
        return (30.0 / self.distance_cm) ** 2

    def fraction(self, dyaw: np.ndarray | float, dpitch: np.ndarray | float) -> np.ndarray:
        """Noise-free brightness (fraction of full scale) at detector-frame offsets (degrees)."""
        dy = np.asarray(dyaw, dtype=float)
        dp = np.asarray(dpitch, dtype=float)
        if not self.beacon_present:
            return np.zeros(np.broadcast(dy, dp).shape)
        if self.shape == "table":
            assert self.table is not None
            f = self.table(dy, dp)
        else:
            r2 = (dy / self.width_yaw_deg) ** 2 + (dp / self.width_pitch_deg) ** 2
            if self.shape == "parabolic":
                f = self.peak_fraction * np.clip(1.0 - r2, 0.0, None)
            elif self.shape == "lobe":
                f = self.peak_fraction * np.exp(-LN1000 * r2 ** (self.beta / 2.0))
            else:
                raise ValueError(f"unknown response shape {self.shape!r}")
            for an in self.anomalies:
                d2 = (dy - an.yaw_deg) ** 2 + (dp - an.pitch_deg) ** 2
                f = f + an.fraction * np.exp(-0.5 * d2 / an.sigma_deg**2)
        return np.clip(f * self.scale(), 0.0, 1.0)

    def offsets_at(self, pose_yaw: np.ndarray | float, pose_pitch: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Detector-frame (yaw, pitch) offsets of the beacon, degrees, for a detector at the given pose."""
        return detector_frame_offsets(pose_yaw, pose_pitch, self.source_yaw, self.source_pitch)

    def expected_counts_at(self, pose_yaw: np.ndarray | float, pose_pitch: np.ndarray | float) -> np.ndarray:
        """Noise-free mean ADC reading (float counts) with the detector at a pose (degrees)."""
        dy, dp = self.offsets_at(pose_yaw, pose_pitch)
        f = self.fraction(dy, dp)
        for sy, sp in self.extra_sources if self.beacon_present else ():  # the light of every beacon adds
            f = f + self.fraction(*detector_frame_offsets(pose_yaw, pose_pitch, sy, sp))
        return self.ambient_counts + ADC_MAX * np.clip(f, 0.0, 1.0)

    def noise_sigma(self, signal_counts: np.ndarray | float) -> np.ndarray:
        """ADC noise std-dev (counts) at a given mean signal (counts above ambient)."""
        s = np.clip(np.asarray(signal_counts, dtype=float), 0.0, None)
        return np.sqrt(self.noise_floor_counts**2 + self.noise_shot * s)

    def sample_counts_at(
        self, pose_yaw: float | np.ndarray, pose_pitch: float | np.ndarray, n: int, rng: np.random.Generator
    ) -> np.ndarray:
        """``n`` noisy, quantized 10-bit readings (int counts) per pose; shape ``pose.shape + (n,)``."""
        mean = np.asarray(self.expected_counts_at(pose_yaw, pose_pitch))[..., None]
        sig = self.noise_sigma(mean - self.ambient_counts)
        x = mean + sig * rng.standard_normal(mean.shape[:-1] + (n,))
        return np.clip(np.rint(x), 0, ADC_MAX).astype(np.int64)

    # -- description ------------------------------------------------------------------------------------
    def describe(self) -> dict:
        """Truth for tests and evaluation: every physics parameter and the beacon (JSON-ready)."""
        d = asdict(replace(self, table=None))
        d.pop("table", None)
        d["anomalies"] = [asdict(a) for a in self.anomalies]
        d["units"] = {"angles": "deg", "fractions": "of ADC full scale", "counts": "10-bit ADC counts"}
        d["adc_max"] = ADC_MAX
        if self.table is not None:
            d["response_table"] = str(self.table.path)
        return d


def detector_frame_offsets(
    pose_yaw: np.ndarray | float,
    pose_pitch: np.ndarray | float,
    src_yaw: np.ndarray | float,
    src_pitch: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """Resolve the angle between the detector axis and the source into (yaw, pitch) components, degrees.

    All four arguments broadcast against each other, so one call covers many poses and many sources.

    Azimuthal-equidistant about the detector axis: the total angle is exact and its direction is split
    along the detector's right and up vectors. For small offsets this equals ``source - pose``.
    """
    ty, tp = np.radians(pose_yaw), np.radians(pose_pitch)
    sy, sp = np.radians(src_yaw), np.radians(src_pitch)
    s = (np.cos(sp) * np.cos(sy), np.cos(sp) * np.sin(sy), np.sin(sp))
    # detector frame: forward f, right r (toward +yaw), up u (toward +pitch)
    fx, fy, fz = np.cos(tp) * np.cos(ty), np.cos(tp) * np.sin(ty), np.sin(tp)
    rx, ry = -np.sin(ty), np.cos(ty)
    ux, uy, uz = -np.sin(tp) * np.cos(ty), -np.sin(tp) * np.sin(ty), np.cos(tp)
    z = fx * s[0] + fy * s[1] + fz * s[2]
    x = rx * s[0] + ry * s[1]
    y = ux * s[0] + uy * s[1] + uz * s[2]
    rho = np.hypot(x, y)
    alpha = np.degrees(np.arctan2(rho, z))
    with np.errstate(invalid="ignore", divide="ignore"):
        ux_, uy_ = np.where(rho > 0, x / rho, 0.0), np.where(rho > 0, y / rho, 0.0)
    return alpha * ux_, alpha * uy_


class ResponseTable:
    """A measured response on a regular (yaw offset, pitch offset) grid; bilinear, zero outside."""

    def __init__(self, path: str | Path):
        from scipy.interpolate import RegularGridInterpolator

        self.path = Path(path)
        rows = _read_table(self.path)
        ys = np.unique(rows[:, 0])
        ps = np.unique(rows[:, 1])
        if len(ys) * len(ps) != len(rows):
            raise ValueError(f"{self.path}: not a regular grid ({len(rows)} rows, {len(ys)}×{len(ps)} axes)")
        grid = np.full((len(ys), len(ps)), np.nan)
        iy = np.searchsorted(ys, rows[:, 0])
        ip = np.searchsorted(ps, rows[:, 1])
        grid[iy, ip] = rows[:, 2]
        if np.isnan(grid).any():
            raise ValueError(f"{self.path}: grid has duplicate or missing points")
        self._interp = RegularGridInterpolator((ys, ps), grid, bounds_error=False, fill_value=0.0)

    def __call__(self, dy: np.ndarray, dp: np.ndarray) -> np.ndarray:
        dy, dp = np.broadcast_arrays(np.asarray(dy, float), np.asarray(dp, float))
        pts = np.stack([dy.ravel(), dp.ravel()], axis=-1)
        return self._interp(pts).reshape(dy.shape)


def _read_table(path: Path) -> np.ndarray:
    cols = ("yaw_offset_deg", "pitch_offset_deg", "brightness_fraction")
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or any(c not in reader.fieldnames for c in cols):
                raise ValueError(f"{path}: response table needs columns {','.join(cols)}, got {reader.fieldnames}")
            out = []
            for lineno, row in enumerate(reader, start=2):
                try:
                    out.append([float(row[c]) for c in cols])
                except (TypeError, ValueError):
                    raise ValueError(f"{path}:{lineno}: non-numeric value in response table row {row}") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read response table: {e.strerror}") from None
    if not out:
        raise ValueError(f"{path}: response table is empty")
    arr = np.array(out)
    if (arr[:, 2] < 0).any() or (arr[:, 2] > 1).any():
        raise ValueError(f"{path}: brightness_fraction must lie in [0, 1]")
    return arr


# Bench: paper-like. Noise ≈ 1.5 counts at the floor; ambient light 2 counts; oblique lobes above-east and
# below-west, ~20 counts high, invisible on the 1D yaw and pitch axes.
BENCH_ANOMALIES = (
    Anomaly(yaw_deg=24.0, pitch_deg=28.0, sigma_deg=7.0, fraction=0.022),
    Anomaly(yaw_deg=-24.0, pitch_deg=-28.0, sigma_deg=7.0, fraction=0.018),
)

PRESETS: dict[str, dict] = {
    "ideal": dict(shape="parabolic", peak_fraction=0.12, width_yaw_deg=45.0, width_pitch_deg=36.0),
    "bench": dict(
        shape="lobe",
        peak_fraction=0.12,
        width_yaw_deg=47.0,
        width_pitch_deg=40.0,
        beta=1.6,
        ambient_counts=2.0,
        noise_floor_counts=1.5,
        noise_shot=0.02,
        anomalies=BENCH_ANOMALIES,
    ),
}


def from_preset(
    preset: str = "bench",
    source: tuple[float, float] | None = (0.0, 0.0),
    distance_cm: float = 30.0,
    response_table: str | Path | None = None,
    extra_sources: tuple[tuple[float, float], ...] = (),
) -> LightPhysics:
    """Build the physics of a preset (``ideal`` | ``bench``), optionally with a measured response table.

    ``source=None`` builds a scene with no beacon at all (``mock://?source=none``). ``extra_sources``: more
    beacons as bright as the first (``mock://?source=Y1,P1;Y2,P2``); their light adds at the detector.

    With a table, the table replaces the response shape and the preset keeps its noise and ambient light.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if distance_cm <= 0:
        raise ValueError(f"distance must be positive, got {distance_cm} cm")
    kw = dict(PRESETS[preset])
    if response_table is not None:
        kw.update(shape="table", table=ResponseTable(response_table), anomalies=())
    if source is None:
        return LightPhysics(distance_cm=distance_cm, beacon_present=False, **kw)
    extra = tuple((float(y), float(p)) for y, p in extra_sources)
    return LightPhysics(
        source_yaw=float(source[0]), source_pitch=float(source[1]), distance_cm=distance_cm, extra_sources=extra, **kw
    )
