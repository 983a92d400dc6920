"""A family of sensor models over beacon distance: brightness(dyaw, dpitch, distance_cm).

The paper calibrates at one distance; its future work asks for "a variable set of light models taken at
varying distances". A `SensorModelSet` holds one fitted `SensorModel` per calibration distance (yaw and
pitch sweeps, optionally a raster, at each) and interpolates between them:

    brightness(dy, dp, r) = level(r) + A(r) * shape(dy, dp; r)

* ``shape_k = (model_k.brightness - level_k) / peak_k``: each distance's lobe normalized to a peak of 1
  (``level_k`` the model's far-field level, ``peak_k`` its on-axis signal above it). Between two
  calibration distances the shapes are blended linearly in ln(distance); beyond the outermost ones the
  nearest shape is held.
* ``A(r)``: the on-axis signal against distance is **fitted**, not assumed: a least-squares polynomial
  in ln(distance) of ln(peak_k) (degree 1 with two distances, 2 with three or more: a power law whose
  exponent may drift). On the mock's inverse-square beacon the fitted exponent comes out near -2; a real
  LED with a lens or a detector with a non-linear response will not. ``amp_rel_sd`` is the fit's RMS
  residual in ln(peak), added to the reading variance as a relative error of the signal.
* ``level(r)``: the far-field levels, linear in ln(distance) (ambient light: nearly constant).

Noise, model error and everything distance-free come from the *reference* model (the calibration
distance nearest 30 cm): the detector's noise does not depend on where the beacon is. Without a
distance, a set behaves as its reference model (``brightness(dy, dp)``, ``offsets``, ``sigma``...), so
every single-distance localizer accepts a set file.

File: ``{"kind": "seres-hil-calibration-set", "schema_version": 1, "distances_cm": [...],
"models": [<SensorModel document>, ...], "amplitude_fit": {...}, "pose_sigma_deg": ...}``. Distances in
cm, brightness in ADC counts, angles in degrees.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .model import CalibrationFileError, SensorModel, ServoPlay, servo_play_of

__all__ = ["SET_KIND", "SET_SCHEMA_VERSION", "SensorModelSet", "is_model_set"]

SET_KIND = "seres-hil-calibration-set"
SET_SCHEMA_VERSION = 1
#: The reference distance of the paper's calibration, cm: the set's distance-free behaviour is its
#: model nearest this distance.
REFERENCE_CM = 30.0
#: Floor of the amplitude fit's relative error (1 %): four points fit a quadratic almost exactly.
MIN_AMP_REL_SD = 0.01
#: Step of the regular table a model's raster residual is read from, degrees (see `SensorModelSet.shapes`).
RASTER_TABLE_DEG = 0.5


def is_model_set(model: Any) -> bool:
    """True for a `SensorModelSet` (a model with a distance axis)."""
    return isinstance(model, SensorModelSet)


def _level(m: SensorModel) -> float:
    """Far-field brightness of a model (counts): its level far off the axis."""
    return float(m.brightness_1d(179.0, 0.0))


def _peak(m: SensorModel) -> float:
    """On-axis signal above the far-field level (counts)."""
    return float(m.brightness_1d(*m.boresight_deg)) - _level(m)


class SensorModelSet:
    """Sensor models at several beacon distances, interpolated in distance (see the module docstring).

    Attributes:
        distances_cm: (K,) calibration distances, cm, increasing.
        models: the K fitted models, in that order.
        reference: the model nearest `REFERENCE_CM`: noise, model error, distance-free behaviour.
        amp_coef: ln A = polyval(amp_coef, ln d) (numpy order, highest power first).
        amp_rel_sd: RMS residual of that fit in ln A (relative error of the signal), floored at 1 %.
        pose_sigma_deg: the pose uncertainty, degrees (None: not calibrated).
    """

    def __init__(
        self,
        distances_cm: Sequence[float],
        models: Sequence[SensorModel],
        pose_sigma_deg: float | None = None,
        meta: dict[str, Any] | None = None,
    ):
        d = np.asarray(distances_cm, float)
        if len(d) != len(models) or len(d) < 2:
            raise ValueError(
                f"a model set needs at least two distances, one model each (got {len(d)} "
                f"distances, {len(models)} models)"
            )
        if not (np.all(np.isfinite(d)) and np.all(d > 0)):
            raise ValueError(f"distances must be positive cm, got {d.tolist()}")
        order = np.argsort(d)
        d = d[order]
        if np.any(np.diff(d) <= 0):
            raise ValueError(f"distances must differ, got {d.tolist()}")
        self.distances_cm = d
        self.models = [models[i] for i in order]
        self.meta: dict[str, Any] = dict(meta or {})
        self.reference = self.models[int(np.argmin(np.abs(np.log(d / REFERENCE_CM))))]
        self._levels = np.array([_level(m) for m in self.models])
        self.peaks_counts = np.array([_peak(m) for m in self.models])
        if np.any(self.peaks_counts <= 0):
            bad = d[self.peaks_counts <= 0].tolist()
            raise ValueError(f"the models at {bad} cm see no signal above their floor")
        x, y = np.log(d), np.log(self.peaks_counts)
        deg = 1 if len(d) == 2 else 2
        self.amp_coef = np.polyfit(x, y, deg)
        resid = y - np.polyval(self.amp_coef, x)
        dof = max(len(d) - deg - 1, 1)
        self.amp_rel_sd = max(float(np.sqrt(np.sum(resid**2) / dof)) if len(d) > deg + 1 else 0.0, MIN_AMP_REL_SD)
        self.pose_sigma_deg = pose_sigma_deg if pose_sigma_deg is not None else self._models_pose_sigma()

    def _models_pose_sigma(self) -> float | None:
        vals = [m.pose_sigma_deg for m in self.models if m.pose_sigma_deg is not None]
        return float(np.median(vals)) if vals else None

    # -- distance-free: the reference model ---------------------------------------------------------------
    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("reference", "models"):
            raise AttributeError(name)
        return getattr(self.reference, name)

    @property
    def servo_play(self) -> ServoPlay | None:
        """The servo's play calibrated over every distance (``stats.pose``), else the reference model's."""
        return servo_play_of(self.meta) or self.reference.servo_play

    @property
    def fingerprint(self) -> str:
        """SHA-256 of the set's document: two loads of one file share it (a cache key for the tables)."""
        if "_fingerprint" not in self.__dict__:
            import hashlib

            self.__dict__["_fingerprint"] = hashlib.sha256(
                json.dumps(self.to_dict(), sort_keys=True).encode()
            ).hexdigest()
        return self.__dict__["_fingerprint"]

    @property
    def range_cm(self) -> tuple[float, float]:
        """(nearest, farthest) calibration distance, cm."""
        return float(self.distances_cm[0]), float(self.distances_cm[-1])

    # -- the distance axis --------------------------------------------------------------------------------
    def amplitude(self, distance_cm: ArrayLike) -> np.ndarray:
        """Fitted on-axis signal above the far-field level (counts) at ``distance_cm``."""
        return np.exp(np.polyval(self.amp_coef, np.log(np.asarray(distance_cm, float))))

    def exponent(self, distance_cm: float = REFERENCE_CM) -> float:
        """d ln A / d ln distance at a distance: -2 for an inverse-square beacon."""
        return float(np.polyval(np.polyder(self.amp_coef), math.log(distance_cm)))

    def weights(self, distance_cm: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The interpolation at distances r (R,): (W (R, K) shape weights, level (R,) counts, A (R,) counts),
        so that ``brightness = level + A * (W @ shapes)`` with ``shapes`` from `shapes`."""
        r = np.atleast_1d(np.asarray(distance_cm, float))
        if not (np.all(np.isfinite(r)) and np.all(r > 0)):
            raise ValueError(f"distance must be positive cm, got {r.tolist()}")
        lx, ld = np.log(r), np.log(self.distances_cm)
        K = len(ld)
        W = np.zeros((len(r), K))
        j = np.clip(np.searchsorted(ld, lx), 1, K - 1)
        w = np.clip((lx - ld[j - 1]) / (ld[j] - ld[j - 1]), 0.0, 1.0)
        W[np.arange(len(r)), j - 1] = 1.0 - w
        W[np.arange(len(r)), j] += w
        level = np.interp(lx, ld, self._levels)
        return W, level, self.amplitude(r)

    def shapes(self, dyaw_deg: ArrayLike, dpitch_deg: ArrayLike) -> np.ndarray:
        """(K, ...) every model's normalized lobe (peak 1, far field 0) at detector offsets (degrees).

        A model's raster residual is read from a table of it on a regular `RASTER_TABLE_DEG` grid
        (bilinear; built once per model), not from its scattered-point triangulation: the same map to
        within its linear pieces' curvature at the triangle edges, and ~100 times faster."""
        dy, dp = np.broadcast_arrays(np.asarray(dyaw_deg, float), np.asarray(dpitch_deg, float))
        out = []
        for k, (m, lv, pk) in enumerate(zip(self.models, self._levels, self.peaks_counts, strict=True)):
            b = np.asarray(m.brightness_1d(dy, dp), float)
            if m.raster is not None:
                b = np.clip(b + self._raster_table(k)(dy, dp), 0.0, m.adc_max)
            out.append((b - lv) / pk)
        return np.stack(out)

    def _raster_table(self, k: int) -> Any:
        tabs = self.__dict__.setdefault("_tables", {})
        if k not in tabs:
            from scipy.interpolate import RegularGridInterpolator

            r = self.models[k].raster
            y0, y1, p0, p1 = r.extent
            ys = np.arange(math.floor(y0) - 1, math.ceil(y1) + 1 + 1e-9, RASTER_TABLE_DEG)
            ps = np.arange(math.floor(p0) - 1, math.ceil(p1) + 1 + 1e-9, RASTER_TABLE_DEG)
            Y, P = np.meshgrid(ys, ps, indexing="ij")
            interp = RegularGridInterpolator((ys, ps), r(Y, P), bounds_error=False, fill_value=0.0)

            def table(dy: np.ndarray, dp: np.ndarray, _f: Any = interp) -> np.ndarray:
                return _f(np.stack([dy.ravel(), dp.ravel()], axis=1)).reshape(dy.shape)

            tabs[k] = table
        return tabs[k]

    def brightness(
        self, dyaw_deg: ArrayLike, dpitch_deg: ArrayLike, distance_cm: ArrayLike | None = None
    ) -> np.ndarray:
        """Expected counts at detector offsets (degrees) for a beacon at ``distance_cm`` (broadcast against the
        offsets); without a distance, the reference model's."""
        if distance_cm is None:
            return self.reference.brightness(dyaw_deg, dpitch_deg)
        dy, dp, r = np.broadcast_arrays(
            np.asarray(dyaw_deg, float), np.asarray(dpitch_deg, float), np.asarray(distance_cm, float)
        )
        S = self.shapes(dy, dp)  # (K, ...)
        W, level, A = self.weights(r.ravel())
        shape = np.einsum("nk,kn->n", W, S.reshape(len(self.models), -1))
        return np.clip(level + A * shape, 0.0, self.adc_max).reshape(dy.shape)

    def model_at(self, distance_cm: float) -> SensorModel:
        """The calibration model nearest ``distance_cm`` (in ln distance)."""
        return self.models[int(np.argmin(np.abs(np.log(self.distances_cm / float(distance_cm)))))]

    # -- file ---------------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The set file's JSON document."""
        return {
            "kind": SET_KIND,
            "schema_version": SET_SCHEMA_VERSION,
            "units": {"distance": "cm", "brightness": "10-bit ADC counts", "angles": "deg"},
            "distances_cm": self.distances_cm.tolist(),
            "reference_cm": float(self.distances_cm[self.models.index(self.reference)]),
            "amplitude_fit": {
                "formula": "ln(peak counts above the far-field level) = polynomial in ln(distance cm)",
                "coef_highest_first": self.amp_coef.tolist(),
                "peaks_counts": self.peaks_counts.tolist(),
                "levels_counts": self._levels.tolist(),
                "rel_sd": self.amp_rel_sd,
                "exponent_at_reference": self.exponent(),
            },
            "pose_sigma_deg": self.pose_sigma_deg,
            **{k: v for k, v in self.meta.items() if k in ("provenance", "stats")},
            "models": [m.to_dict() for m in self.models],
        }

    def save(self, path: str | Path) -> None:
        """Write the set file (JSON, atomically via a temporary file beside it)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), allow_nan=False) + "\n")
        tmp.replace(path)

    @classmethod
    def from_dict(cls, doc: Any, source: str | Path = "<calibration set>") -> SensorModelSet:
        """Rebuild from a set document; :class:`CalibrationFileError` naming ``source`` if unusable."""
        if not isinstance(doc, dict) or doc.get("kind") != SET_KIND:
            raise CalibrationFileError(
                source,
                f"not a calibration set: kind is "
                f"{doc.get('kind') if isinstance(doc, dict) else None!r}, expected {SET_KIND!r}",
            )
        ver = doc.get("schema_version")
        if ver != SET_SCHEMA_VERSION:
            raise CalibrationFileError(
                source, f"unsupported calibration set schema_version {ver!r} (this tool reads {SET_SCHEMA_VERSION})"
            )
        dists, docs = doc.get("distances_cm"), doc.get("models")
        if not isinstance(dists, list) or not isinstance(docs, list) or len(dists) != len(docs):
            raise CalibrationFileError(source, "bad field distances_cm/models: need two lists of the same length")
        models = []
        for i, md in enumerate(docs):
            try:
                models.append(SensorModel.from_dict(md, source=f"{source} models[{i}]"))
            except CalibrationFileError as e:
                raise CalibrationFileError(source, f"models[{i}]: {e.problem}") from None
        psig = doc.get("pose_sigma_deg")
        try:
            if psig is not None and not (isinstance(psig, (int, float)) and math.isfinite(psig) and psig >= 0):
                raise ValueError(f"bad field pose_sigma_deg: {psig!r} must be a finite number >= 0 degrees")
            return cls(
                [float(v) for v in dists],
                models,
                None if psig is None else float(psig),
                {k: doc[k] for k in ("provenance", "stats") if k in doc},
            )
        except (TypeError, ValueError) as e:
            raise CalibrationFileError(source, str(e)) from None

    def summary(self) -> str:
        """A few readable lines describing the family."""
        lines = [
            f"model set: {len(self.models)} distances {', '.join(f'{d:g}' for d in self.distances_cm)} cm; "
            f"reference {self.distances_cm[self.models.index(self.reference)]:g} cm"
        ]
        for d, m, pk in zip(self.distances_cm, self.models, self.peaks_counts, strict=True):
            lines.append(
                f"  {d:5.1f} cm: peak {pk:7.1f} counts above floor, HWHM yaw {m.yaw.hwhm_deg:.1f} deg "
                f"pitch {m.pitch.hwhm_deg:.1f} deg, {'raster' if m.raster is not None else '1D'}"
            )
        lines.append(
            f"peak vs distance: fitted exponent {self.exponent():.2f} at {REFERENCE_CM:g} cm "
            f"(inverse square: -2), fit rel. sd {self.amp_rel_sd:.3f}"
        )
        ps = "not calibrated" if self.pose_sigma_deg is None else f"{self.pose_sigma_deg:.3f} deg"
        lines.append(f"pose uncertainty: {ps}")
        return "\n".join(lines)


# -- pose uncertainty from sweeps in both directions ------------------------------------------------------
def fit_pose_sigma(
    offset_deg: ArrayLike, mean: ArrayLike, sigma_mean: ArrayLike, direction: ArrayLike, curve: Any
) -> dict[str, float] | None:
    """The servo's pose uncertainty from one axis swept forward and back (the sweep's ``both_directions``).

    A hobby servo reports the pulse it commands; the shaft lags it by half the backlash on the side it
    came from, plus a random slop. The offsets of the two passes are computed from the reported pose,
    so each pass sees the lobe shifted: the forward pass by +b/2, the backward by -b/2.

    * ``backlash_deg`` b: the difference of the two passes' centre shifts, each fitted (weighted least
      squares, ±3°) with the axis curve's shape held.
    * ``slop_deg`` s: the pairs (same commanded pose, both passes) differ, after the shifts, by noise and
      by the slop through the curve's slope f': E[d²] = σ_f² + σ_b² + 2 s² f'², solved for s² by least
      squares over the pairs (floored at 0).
    * ``pose_sigma_deg`` = sqrt((b/2)² + s²): a pose approached from either side at random.

    Args:
        offset_deg: (P,) offsets of the axis, degrees, from the reported pose.
        mean, sigma_mean: (P,) point means and their std-devs, counts.
        direction: (P,) +1 forward, -1 backward.
        curve: the axis curve (callable offset -> counts).
    Returns: {backlash_deg, slop_deg, pose_sigma_deg, pairs}, or None without both passes.
    """
    from scipy.optimize import minimize_scalar

    x = np.asarray(offset_deg, float)
    y = np.asarray(mean, float)
    s = np.maximum(np.asarray(sigma_mean, float), 1e-6)
    dr = np.asarray(direction)
    fw, bw = dr > 0, dr < 0
    if fw.sum() < 5 or bw.sum() < 5:
        return None

    def shift(m: np.ndarray) -> float:
        r = minimize_scalar(
            lambda c: float(np.sum(((y[m] - curve(x[m] + c)) / s[m]) ** 2)),
            bounds=(-3.0, 3.0),
            method="bounded",
            options={"xatol": 1e-4},
        )
        return float(r.x)

    cf, cb = shift(fw), shift(bw)
    b = abs(cf - cb)
    key_f = {round(float(v), 4): i for i, v in zip(np.flatnonzero(fw), x[fw], strict=True)}
    pairs = [
        (key_f[round(float(v), 4)], i)
        for i, v in zip(np.flatnonzero(bw), x[bw], strict=True)
        if round(float(v), 4) in key_f
    ]
    slop = 0.0
    if len(pairs) >= 5:
        i_f, i_b = np.array(pairs).T
        rf = y[i_f] - curve(x[i_f] + cf)
        rb = y[i_b] - curve(x[i_b] + cb)
        h = 1e-3
        slope = (curve(x[i_f] + h) - curve(x[i_f] - h)) / (2 * h)
        excess = (rf - rb) ** 2 - s[i_f] ** 2 - s[i_b] ** 2
        g2 = 2.0 * slope**2
        den = float(np.sum(g2 * g2))
        if den > 0:
            slop = math.sqrt(max(float(np.sum(g2 * excess)) / den, 0.0))
    return {"backlash_deg": b, "slop_deg": slop, "pose_sigma_deg": math.hypot(b / 2.0, slop), "pairs": len(pairs)}
