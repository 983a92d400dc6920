"""Test helper: check samples against the mock's physics at their reported pose (the mock's own API).

Test code, not the host: the host never sees this physics. ``z_scores`` says how many σ of the mock's
noise each sample lies from what the physics gives for preset ``bench``, the beacon at 0°, 0° and 30 cm.
"""

from __future__ import annotations

import numpy as np

from mock_device.physics import from_preset

PHYS = from_preset("bench", (0.0, 0.0), 30.0)
FACE_YAW_STEP_DEG = 90.0


def z_scores(yaw: float, pitch: float, samples, face: int = 0) -> np.ndarray:
    """How many σ each sample (counts) lies from the physics' expected counts at (yaw, pitch) degrees."""
    expected = float(PHYS.expected_counts_at(yaw + FACE_YAW_STEP_DEG * face, pitch))
    sigma = float(PHYS.noise_sigma(expected - PHYS.ambient_counts))
    return (np.asarray(samples, dtype=float) - expected) / max(sigma, 0.5)


def worst_z(points: list[dict]) -> tuple[float, dict | None]:
    """The largest |z| over the samples of point records, and its record."""
    worst, where = 0.0, None
    for p in points:
        z = float(np.max(np.abs(z_scores(p["yaw"], p["pitch"], p["samples"], p.get("face", 0)))))
        if z > worst:
            worst, where = z, p
    return worst, where
