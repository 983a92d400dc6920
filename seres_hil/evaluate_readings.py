"""The simulated readings of ``seres-hil evaluate``: T trials of a fixed plan at once, from the mock's physics.

The servo lands within its slop of the commanded pose, the detector sees the beacon at that true pose, the
ADC adds noise and quantization, and the localizer sees the mean of ``samples`` samples and the reported
pose: the commanded one, quantized (a hobby servo has no position feedback). The beacon directions are the
caller's, so the truth is known without asking a mock: only the mock's physics functions are used, never a
module's ``truth()``. Degrees in; mean ADC counts out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def servo_error_deg(preset: str) -> tuple[float, float]:
    """(std-dev of where a servo really lands, reported-pose quantum), degrees, from the mock's preset.

    The batched simulation has no move history, so the backlash (a ±half-play offset that depends on the
    direction of approach) is folded into the random error: std = hypot(slop, backlash / 2)."""
    from mock_device.servo import SERVO_PRESETS

    sp = SERVO_PRESETS.get(preset, SERVO_PRESETS["bench"])
    return float(np.hypot(sp.slop_deg, sp.backlash_deg / 2)), float(sp.quantum_deg)


@dataclass
class Simulation:
    sources: np.ndarray  # (T, 2) true beacon directions, degrees
    poses_cmd: np.ndarray  # (R, 2) commanded
    poses_rep: np.ndarray  # (T, R, 2) reported
    counts: np.ndarray  # (T, R) mean counts
    samples: int = 1  # ADC samples averaged into each reading


def simulate(
    physics: Any,
    poses: np.ndarray,
    sources: np.ndarray,
    samples: int,
    rng: np.random.Generator,
    slop_deg: float,
    quant_deg: float,
) -> Simulation:
    """Readings of T trials of an R-pose plan, all at once. Degrees in; mean ADC counts out."""
    from mock_device.physics import ADC_MAX, detector_frame_offsets

    T, R = len(sources), len(poses)
    true = poses[None, :, :] + slop_deg * rng.standard_normal((T, R, 2))
    rep = np.broadcast_to(np.round(poses / quant_deg) * quant_deg, true.shape).copy()  # the firmware reports the pulse
    dy, dp = detector_frame_offsets(true[..., 0], true[..., 1], sources[:, 0:1], sources[:, 1:2])
    mean = physics.ambient_counts + ADC_MAX * physics.fraction(dy, dp)
    sig = physics.noise_sigma(mean - physics.ambient_counts)
    x = mean[..., None] + sig[..., None] * rng.standard_normal((T, R, samples))
    counts = np.clip(np.rint(x), 0, ADC_MAX).mean(axis=-1)
    return Simulation(sources, poses, rep, counts, samples)
