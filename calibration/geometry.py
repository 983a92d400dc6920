"""Pan/tilt geometry of the SeReS docking detector: where a beacon direction lies in the detector's frame.

This is a fact of the mechanism, not something fitted. The module turns its detector with two servos:
yaw θ about the vertical axis, then pitch φ about the detector's own horizontal (right) axis. A
direction is given as (yaw, pitch) degrees, azimuth and elevation in the module's base frame, so the
detector axis at pose (θ, φ) points along ``(cos φ cos θ, cos φ sin θ, sin φ)``.

The *offset* of a beacon direction seen from a pose is its position in the detector's own frame, as
(yaw offset, pitch offset) degrees, azimuthal-equidistant about the detector axis: the length of the
offset vector is the exact angle between the axis and the beacon, and its direction is the beacon's
direction along the detector's right and up vectors. Near the axis it equals ``beacon - pose``; away
from the equator the flat difference is wrong: a yaw difference Δθ at pitch φ is worth only about
``Δθ · cos φ`` of real angle (8.8° of error inside the detection range at some poses of the ±50°
workspace).

Every function broadcasts over its arguments, so one call covers many poses and many beacon cells.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["detector_offsets", "flat_offsets", "raster_coords"]


def detector_offsets(
    pose_yaw_deg: ArrayLike, pose_pitch_deg: ArrayLike, beacon_yaw_deg: ArrayLike, beacon_pitch_deg: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (yaw, pitch) in degrees of beacon directions seen by a detector at poses (all degrees).

    Args:
        pose_yaw_deg, pose_pitch_deg: detector pose, degrees (any broadcastable shapes).
        beacon_yaw_deg, beacon_pitch_deg: beacon direction in the base frame, degrees.
    Returns:
        (dyaw, dpitch) degrees in the detector frame, broadcast shape of the inputs.
    """
    ty = np.radians(np.asarray(pose_yaw_deg, dtype=float))
    tp = np.radians(np.asarray(pose_pitch_deg, dtype=float))
    by = np.radians(np.asarray(beacon_yaw_deg, dtype=float))
    bp = np.radians(np.asarray(beacon_pitch_deg, dtype=float))
    # beacon unit vector in a frame turned by the pose's yaw: only the yaw difference d matters there.
    # cos d and sin d by the difference formulas, so the sines and cosines are taken on each argument's
    # own shape (C poses, S cells) and only products run over the broadcast shape (C x S)
    cby, sby, cty, sty = np.cos(by), np.sin(by), np.cos(ty), np.sin(ty)
    cb = np.cos(bp)
    sx = cb * (cby * cty + sby * sty)
    sy = cb * (sby * cty - cby * sty)
    sz = np.sin(bp)
    ct, st = np.cos(tp), np.sin(tp)
    forward = ct * sx + st * sz  # along the detector axis
    up = ct * sz - st * sx  # along the detector's up vector
    right = sy  # along its right vector (pitch turns about it)
    lateral = np.hypot(right, up)
    angle = np.degrees(np.arctan2(lateral, forward))
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(lateral > 0, angle / np.where(lateral > 0, lateral, 1.0), 0.0)
    return right * scale, up * scale


def flat_offsets(
    pose_yaw_deg: ArrayLike, pose_pitch_deg: ArrayLike, beacon_yaw_deg: ArrayLike, beacon_pitch_deg: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's flat offsets ``beacon - pose`` (degrees): exact only near the detector axis."""
    return (
        np.asarray(beacon_yaw_deg, float) - np.asarray(pose_yaw_deg, float),
        np.asarray(beacon_pitch_deg, float) - np.asarray(pose_pitch_deg, float),
    )


def raster_coords(dyaw_deg: ArrayLike, dpitch_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Where detector-frame offsets (degrees) fall on a calibration raster's pose grid, degrees.

    A raster sweeps the detector over a regular grid of poses (θ, φ) with the beacon at (0°, 0°); the
    offsets it records (`detector_offsets`) are then not on a regular grid. This inverts them: it gives
    ``(-θ, -φ)``, the pose, negated, from which a beacon at (0°, 0°) appears at these offsets (the flat
    offset of that reading), where the raster *is* a grid, so a map over them can be bilinear. Near the
    axis it is the identity. Valid for offsets below 90°.
    """
    dy = np.radians(np.asarray(dyaw_deg, dtype=float))
    dp = np.radians(np.asarray(dpitch_deg, dtype=float))
    a = np.hypot(dy, dp)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(a > 0, np.sin(a) / np.where(a > 0, a, 1.0), 1.0)
    right, up = dy * k, dp * k  # the beacon's components along the detector's right and up vectors
    gy = np.arcsin(np.clip(right, -1.0, 1.0))
    gp = np.arcsin(np.clip(up / np.sqrt(np.maximum(1.0 - right * right, 1e-300)), -1.0, 1.0))
    return np.degrees(gy), np.degrees(gp)
