"""The fitted sensor model (``SensorModel``) and its calibration file.

Units everywhere: offsets in degrees (offset = source direction - detector orientation, (yaw, pitch)),
brightness in raw 10-bit ADC counts (0..1023), noise std-dev in counts.

Forward model ``brightness(dyaw, dpitch)``
    1D only: the yaw and pitch curves are combined with an elliptical radius. With ``u, v`` the offsets
    from the boresight divided by each axis's half width at half maximum, ``r = hypot(u, v)`` and the
    direction weights ``cy = u²/r², cp = v²/r²``::

        counts = cy·yaw_curve(r·hwhm_yaw) + cp·pitch_curve(r·hwhm_pitch)

    which is exactly each axis curve on its own axis and an elliptical lobe when both curves share a shape.
    With a raster, the raster map's interpolated residual (measured - 1D) is added inside the measured
    region; outside it the 1D model stands alone.

Inverse ``offsets(counts)`` (for the elliptical intersection method)
    Each axis curve is inverted on its own: readings >= ``saturation_counts`` give (0°, 0°); readings <=
    ``floor_counts`` are out of range and give the fitted out-of-range widths; readings in between give
    the offset magnitude on each axis's curve.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .curves import AxisCurve
from .model_error import ModelError
from .noise import NoiseModel
from .raster import ResponseMap

KIND = "seres-hil.calibration"
SCHEMA_VERSION = 1
ADC_MAX = 1023
UNITS = {
    "angles": "deg (offset = source - detector, yaw/pitch)",
    "brightness": "10-bit ADC counts (0..1023, 5 V full scale)",
    "sigma": "ADC counts",
    "distance": "cm",
}


class CalibrationFileError(ValueError):
    """A calibration file cannot be used: unreadable, corrupt, another schema version or another kind."""

    def __init__(self, path: str | Path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


@dataclass(frozen=True)
class ServoPlay:
    """A hobby servo's pose error, calibrated from sweeps in both directions (degrees).

    The shaft follows the commanded pose through a play of ``backlash_deg`` (it lags the command by half of
    it, on the side it came from) and lands with a random error of std-dev ``slop_deg``."""

    backlash_deg: float
    slop_deg: float


def servo_play_of(meta: dict[str, Any]) -> ServoPlay | None:
    """The `ServoPlay` a calibration recorded in its ``stats.pose`` (``backlash_deg``, ``slop_deg``), or None
    if it has none or they are not finite non-negative numbers."""
    pose = (meta.get("stats") or {}).get("pose") if isinstance(meta.get("stats"), dict) else None
    if not isinstance(pose, dict):
        return None
    try:
        b, s = float(pose["backlash_deg"]), float(pose["slop_deg"])
    except (KeyError, TypeError, ValueError):
        return None
    if not (math.isfinite(b) and math.isfinite(s) and b >= 0 and s >= 0):
        return None
    return ServoPlay(b, s)


class SensorModel:
    """Expected brightness, noise and inverse offsets of the docking detector (see module docstring)."""

    def __init__(
        self,
        yaw: AxisCurve,
        pitch: AxisCurve,
        noise: NoiseModel,
        floor_counts: float,
        raster: ResponseMap | None = None,
        adc_max: int = ADC_MAX,
        meta: dict[str, Any] | None = None,
        model_error: ModelError | None = None,
        pose_sigma_deg: float | None = None,
    ):
        self.yaw = yaw
        self.pitch = pitch
        self.noise = noise
        self.floor_counts = float(floor_counts)  # readings <= this are out of range (no light seen)
        self.raster = raster
        self.adc_max = int(adc_max)
        self.meta: dict[str, Any] = dict(meta or {})
        self.model_error = model_error  # std-dev of the expected brightness itself (None: not fitted)
        self.pose_sigma_deg = pose_sigma_deg  # pose uncertainty, degrees (None: not calibrated)
        # readings >= this mean offset 0° on both axes
        self.saturation_counts = float(min(yaw.saturation_counts, pitch.saturation_counts))
        if self.saturation_counts <= self.floor_counts:
            raise ValueError(
                f"model has no usable range: saturation {self.saturation_counts:.2f} <= floor {self.floor_counts:.2f} counts"
            )
        self._hy = max(yaw.hwhm_deg, 1e-6)
        self._hp = max(pitch.hwhm_deg, 1e-6)
        self.out_of_range_deg = (yaw.width_at(self.floor_counts), pitch.width_at(self.floor_counts))

    # -- SensorModel interface ------------------------------------------------------------------------
    def brightness_1d(self, dyaw_deg: np.ndarray | float, dpitch_deg: np.ndarray | float) -> np.ndarray:
        """Expected counts from the two axis curves alone (elliptical combination), any broadcastable shapes."""
        dy, dp = np.broadcast_arrays(np.asarray(dyaw_deg, float), np.asarray(dpitch_deg, float))
        u = (dy - self.yaw.center_deg) / self._hy
        v = (dp - self.pitch.center_deg) / self._hp
        r2 = u * u + v * v
        r = np.sqrt(r2)
        with np.errstate(invalid="ignore", divide="ignore"):
            cy = np.where(r2 > 0, u * u / np.where(r2 > 0, r2, 1.0), 0.5)
        cp = 1.0 - cy
        out = cy * (self.yaw.floor + self.yaw.signal_at(r * self._hy)) + cp * (
            self.pitch.floor + self.pitch.signal_at(r * self._hp)
        )
        return np.clip(out, 0.0, self.adc_max)

    def brightness(self, dyaw_deg: np.ndarray | float, dpitch_deg: np.ndarray | float) -> np.ndarray:
        """Expected ADC counts (float) at detector offsets (degrees); raster map added where measured."""
        b = self.brightness_1d(dyaw_deg, dpitch_deg)
        if self.raster is not None:
            b = np.clip(b + self.raster(dyaw_deg, dpitch_deg), 0.0, self.adc_max)
        return b

    def sigma(self, counts: np.ndarray | float) -> np.ndarray:
        """Noise std-dev (counts) of one reading at expected brightness ``counts``."""
        return self.noise.sigma(counts)

    def model_error_sd(self, counts: np.ndarray | float) -> np.ndarray:
        """Std-dev (counts) of the model's own error at expected brightness ``counts`` (0 if not fitted)."""
        if self.model_error is None:
            return np.zeros(np.shape(counts))
        return self.model_error.sd(counts, self.noise.floor_counts)

    def offsets(self, counts: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """EIM semi-axes for readings: (a_deg yaw, b_deg pitch, out_of_range bool mask), same shape as input."""
        c = np.asarray(counts, dtype=float)
        wy, wp = self.out_of_range_deg
        a = self.yaw.distance(c, beyond=wy)
        b = self.pitch.distance(c, beyond=wp)
        oor = c <= self.floor_counts
        sat = c >= self.saturation_counts
        a = np.where(oor, wy, np.where(sat, 0.0, a))
        b = np.where(oor, wp, np.where(sat, 0.0, b))
        return a, b, oor

    # -- extras -----------------------------------------------------------------------------------------
    @property
    def boresight_deg(self) -> tuple[float, float]:
        """Offset (yaw, pitch) degrees of the brightness maximum; (0, 0) for a perfectly aligned detector."""
        return (self.yaw.center_deg, self.pitch.center_deg)

    @property
    def servo_play(self) -> ServoPlay | None:
        """The servo's calibrated play (backlash and slop, degrees), or None when the calibration had no
        sweeps in both directions (see `servo_play_of`)."""
        return servo_play_of(self.meta)

    @property
    def has_raster(self) -> bool:
        return self.raster is not None

    def without_raster(self) -> SensorModel:
        """The same model with the 1D curves only (to compare, or when a raster is not trusted)."""
        return SensorModel(
            self.yaw,
            self.pitch,
            self.noise,
            self.floor_counts,
            None,
            self.adc_max,
            self.meta,
            None,
            self.pose_sigma_deg,
        )

    def axis(self, name: str) -> AxisCurve:
        """The ``yaw`` or ``pitch`` curve."""
        if name not in ("yaw", "pitch"):
            raise KeyError(f"axis must be 'yaw' or 'pitch', got {name!r}")
        return self.yaw if name == "yaw" else self.pitch

    def to_dict(self) -> dict:
        """The calibration file's JSON document."""
        axes = {}
        for name, wid in zip(("yaw", "pitch"), self.out_of_range_deg, strict=True):
            c = self.axis(name)
            fitmeta = dict(self.meta.get("axes", {}).get(name, {}))
            axes[name] = {
                "model": c.family,
                "formula": c.fam.formula,
                "params": c.to_dict()["params"],
                "floor_level_counts": c.floor,
                "saturation_counts": c.saturation_counts,
                "out_of_range_deg": wid,
                "hwhm_deg": c.hwhm_deg,
                **fitmeta,
            }
        doc = {
            "kind": KIND,
            "schema_version": SCHEMA_VERSION,
            "units": UNITS,
            "adc_max": self.adc_max,
            "floor_counts": self.floor_counts,
            "saturation_counts": self.saturation_counts,
            "out_of_range_deg": {"yaw": self.out_of_range_deg[0], "pitch": self.out_of_range_deg[1]},
            "boresight_deg": {"yaw": self.boresight_deg[0], "pitch": self.boresight_deg[1]},
            "combination": "elliptical radius over per-axis HWHM; raster residual added inside the measured region",
            "axes": axes,
            "noise": self.noise.to_dict(),
            "raster": self.raster.to_dict() if self.raster is not None else None,
            "model_error": self.model_error.to_dict() if self.model_error is not None else None,
            "pose_sigma_deg": self.pose_sigma_deg,
        }
        for key, val in self.meta.items():
            if key != "axes":
                doc[key] = val
        return _jsonable(doc)

    def save(self, path: str | Path) -> None:
        """Write the calibration file (JSON, atomically via a temporary file beside it)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n")
        tmp.replace(path)

    @classmethod
    def from_dict(cls, doc: Any, source: str | Path = "<calibration>") -> SensorModel:
        """Rebuild from a calibration document; :class:`CalibrationFileError` naming ``source`` if unusable."""
        if not isinstance(doc, dict):
            raise CalibrationFileError(
                source, f"not a calibration file: top level is a JSON {type(doc).__name__}, expected an object"
            )
        if doc.get("record") is not None:
            raise CalibrationFileError(
                source,
                f"not a calibration file: it is a data record (record={doc.get('record')!r}, kind={doc.get('kind')!r})",
            )
        if doc.get("kind") != KIND:
            raise CalibrationFileError(
                source, f"not a calibration file: kind is {doc.get('kind')!r}, expected {KIND!r}"
            )
        ver = doc.get("schema_version")
        if ver != SCHEMA_VERSION:
            raise CalibrationFileError(
                source, f"unsupported calibration schema_version {ver!r} (this tool reads {SCHEMA_VERSION})"
            )
        field = "?"
        try:
            field = "axes.yaw"
            yaw = _curve(doc["axes"]["yaw"])
            field = "axes.pitch"
            pitch = _curve(doc["axes"]["pitch"])
            field = "noise"
            noise = NoiseModel.from_dict(doc["noise"])
            field = "floor_counts"
            floor = float(doc["floor_counts"])
            field = "adc_max"
            adc_max = int(doc.get("adc_max", ADC_MAX))
            field = "raster"
            raster = ResponseMap.from_dict(doc["raster"]) if doc.get("raster") else None
            field = "model_error"
            merr = ModelError.from_dict(doc["model_error"]) if doc.get("model_error") else None
            field = "pose_sigma_deg"
            psig = doc.get("pose_sigma_deg")
            if psig is not None:
                psig = float(psig)
                if not (math.isfinite(psig) and psig >= 0):
                    raise ValueError("must be a finite number >= 0 degrees")
        except KeyError as e:
            raise CalibrationFileError(source, f"missing or unknown entry in field {field}: {e.args[0]}") from None
        except (TypeError, ValueError) as e:
            raise CalibrationFileError(source, f"bad field {field}: {e}") from None
        for name, val in (
            ("floor_counts", floor),
            *((f"axes.{a}.params", v) for a, c in (("yaw", yaw), ("pitch", pitch)) for v in c.params),
        ):
            if not math.isfinite(val):
                raise CalibrationFileError(source, f"bad field {name}: not a finite number")
        _check_noise(noise, source)
        if not 1 <= adc_max <= 65535:
            raise CalibrationFileError(source, f"bad field adc_max: {adc_max} is outside 1..65535 counts")
        meta = {k: v for k, v in doc.items() if k in ("stats", "provenance", "fit_settings")}
        meta["axes"] = {
            a: {k: v for k, v in doc["axes"][a].items() if k in ("fit", "candidates")} for a in ("yaw", "pitch")
        }
        try:
            return cls(yaw, pitch, noise, floor, raster, adc_max, meta, merr, psig)
        except ValueError as e:
            raise CalibrationFileError(source, str(e)) from None

    def summary(self) -> str:
        """A few readable lines describing the model."""
        lines = []
        prov = self.meta.get("provenance", {})
        if prov:
            lines.append(
                f"module {prov.get('module_id')}  distance {prov.get('distance_cm')} cm  date {prov.get('date')}"
            )
        for name, wid in zip(("yaw", "pitch"), self.out_of_range_deg, strict=True):
            c = self.axis(name)
            fit = self.meta.get("axes", {}).get(name, {}).get("fit", {})
            ps = ", ".join(f"{k}={v:.4g}" for k, v in c.to_dict()["params"].items())
            extra = (
                f"  rms {fit['rms_counts']:.3f} counts  AIC {fit['aic']:.1f}  BIC {fit['bic']:.1f}"
                if "rms_counts" in fit
                else ""
            )
            lines.append(f"{name:5s} {c.family:8s} {ps}{extra}")
            lines.append(
                f"      out of range beyond {wid:.2f} deg, saturation {c.saturation_counts:.1f} counts, HWHM {c.hwhm_deg:.2f} deg"
            )
        n = self.noise
        lines.append(f"noise sigma^2 = {n.s0_counts:.3f}^2 + {n.k_counts:.4f}*max(counts-{n.floor_counts:.2f},0)")
        lines.append(
            f"floor (out of range at or below) {self.floor_counts:.2f} counts; saturation (0 deg at or above) {self.saturation_counts:.2f} counts"
        )
        if self.raster is not None:
            e = self.raster.extent
            lines.append(
                f"raster map: {len(self.raster)} points over yaw {e[0]:.1f}..{e[1]:.1f}, pitch {e[2]:.1f}..{e[3]:.1f} deg"
            )
        else:
            lines.append("raster map: none (1D elliptical model everywhere)")
        st = self.meta.get("stats", {})
        for key in ("raster_1d_rms_counts", "raster_cv_rms_counts"):
            if key in st and st[key] is not None:
                lines.append(f"{key} {st[key]:.3f}")
        return "\n".join(lines)


def _check_noise(noise: NoiseModel, source: str | Path) -> None:
    """A noise model must be finite, with levels s0, k >= 0 (counts): a NaN or negative one gives garbage."""
    for name in ("s0_counts", "k_counts", "floor_counts"):
        val = getattr(noise, name)
        if not math.isfinite(val):
            raise CalibrationFileError(source, f"bad field noise.{name}: {val} is not a finite number")
        if name != "floor_counts" and val < 0:
            raise CalibrationFileError(
                source, f"bad field noise.{name}: {val} is negative (a noise level is >= 0 counts)"
            )
    for name in ("n_points", "dof"):
        if getattr(noise, name) < 0:
            raise CalibrationFileError(source, f"bad field noise.{name}: {getattr(noise, name)} is negative")


def _curve(d: Any) -> AxisCurve:
    if not isinstance(d, dict):
        raise TypeError("expected an object")
    return AxisCurve.from_dict({"family": d["model"], "params": d["params"]})


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


def load_model(path: str | Path) -> SensorModel:
    """Read a calibration file. Raises :class:`CalibrationFileError` (a ValueError) naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise CalibrationFileError(path, f"cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise CalibrationFileError(path, "not a calibration file: not UTF-8 text") from None
    try:
        doc = json.loads(text)
    except RecursionError:
        raise CalibrationFileError(path, "corrupt calibration file: JSON nested too deeply") from None
    except json.JSONDecodeError as e:
        first = text.lstrip().splitlines()[0] if text.strip() else ""
        try:
            head = json.loads(first)
        except (json.JSONDecodeError, ValueError):
            head = None
        if isinstance(head, dict) and "record" in head:
            raise CalibrationFileError(
                path,
                f"not a calibration file: it is a JSON Lines data file (record={head.get('record')!r}, kind={head.get('kind')!r})",
            ) from None
        if not text.strip():
            raise CalibrationFileError(path, "corrupt calibration file: empty") from None
        raise CalibrationFileError(
            path, f"corrupt calibration file: invalid JSON at line {e.lineno} column {e.colno} ({e.msg})"
        ) from None
    if isinstance(doc, dict) and doc.get("kind") == "seres-hil-calibration-set":  # several distances
        from .model_set import SensorModelSet

        return SensorModelSet.from_dict(doc, source=path)  # type: ignore[return-value]
    return SensorModel.from_dict(doc, source=path)
