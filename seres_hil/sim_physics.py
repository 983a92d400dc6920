"""The harness's ADC answered from the mock's light physics: "pose, channel -> millivolts".

Each conversion the simulated ATmega128 makes is one noisy, quantized reading of ``mock_device.physics``
(passed in: this module does not import the mock), turned into the millivolts simavr reads back as those
counts (Vref 5000 mV, 10 bits).
"""

from __future__ import annotations

import numpy as np

ADC_MAX = 1023
VREF_MV = 5000
FACE_YAW_STEP_DEG = 90.0  # dock face k looks along yaw + 90°·k (as mock_device); face 0 is the detector


def counts_to_mv(counts: int) -> int:
    """Millivolts that simavr's ADC (mV·1023/Vref, truncated) reads back as exactly ``counts``."""
    c = min(max(int(counts), 0), ADC_MAX)
    return -(-c * VREF_MV // ADC_MAX)


class PhysicsServer:
    """Answers "pose, channel -> millivolts" for the harness from ``mock_device.physics``.

    One conversion = one noisy, quantized reading of the light physics at the face's direction (face k
    looks 90°·k further in yaw, as in the mock). The noise comes from a seeded numpy generator.
    """

    def __init__(self, physics, seed: int | None = 0):
        self.physics = physics
        self.rng = np.random.default_rng(seed)
        self._cache: dict[tuple[int, int, int], tuple[float, float]] = {}
        self.conversions = 0

    def counts(self, channel: int, yaw_deg: float, pitch_deg: float) -> int:
        key = (channel, round(yaw_deg * 100), round(pitch_deg * 100))
        hit = self._cache.get(key)
        if hit is None:
            if len(self._cache) > 100_000:
                self._cache.clear()
            y = yaw_deg + FACE_YAW_STEP_DEG * channel
            mean = float(self.physics.expected_counts_at(y, pitch_deg))
            sigma = float(self.physics.noise_sigma(mean - self.physics.ambient_counts))
            hit = self._cache[key] = (mean, sigma)
        mean, sigma = hit
        self.conversions += 1
        x = mean + sigma * self.rng.standard_normal() if sigma > 0 else mean
        return int(min(max(round(x), 0), ADC_MAX))

    def millivolts(self, channel: int, yaw_deg: float, pitch_deg: float) -> int:
        return counts_to_mv(self.counts(channel, yaw_deg, pitch_deg))
