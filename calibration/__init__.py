"""Calibration: sweep points in, fitted :class:`SensorModel` out; JSON save/load; PNG report.

Pure fitting on arrays (numpy, scipy, matplotlib only; imports nothing else of seres-hil). Units: offsets
in degrees (offset = source - detector), brightness in 10-bit ADC counts.

    from calibration import PointSet, calibrate, evaluate, load_model
    res = calibrate(PointSet.from_samples(dy, dp, samples), pitch_points, raster_points)
    res.model.save("model.json"); model = load_model("model.json")
"""

from .curves import FAMILIES, AxisCurve
from .fit import (
    AxisFit,
    CalibrationError,
    CalibrationResult,
    CandidateFit,
    calibrate,
    evaluate,
    fit_axis,
    fit_curve,
    oblique_mask,
)
from .model import KIND, SCHEMA_VERSION, CalibrationFileError, SensorModel, ServoPlay, load_model, servo_play_of
from .noise import NoiseModel, fit_noise
from .points import PointSet
from .raster import ResponseMap

__all__ = [
    "FAMILIES",
    "KIND",
    "SCHEMA_VERSION",
    "AxisCurve",
    "AxisFit",
    "CalibrationError",
    "CalibrationFileError",
    "CalibrationResult",
    "CandidateFit",
    "NoiseModel",
    "PointSet",
    "ResponseMap",
    "SensorModel",
    "ServoPlay",
    "calibrate",
    "evaluate",
    "fit_axis",
    "fit_curve",
    "fit_noise",
    "load_model",
    "oblique_mask",
    "servo_play_of",
]


def make_report(*args, **kwargs):  # noqa: D401 - thin lazy wrapper so importing calibration stays light
    """Write the PNG calibration report; see :func:`calibration.report.make_report`."""
    from .report import make_report as _mr

    return _mr(*args, **kwargs)


__all__.append("make_report")
