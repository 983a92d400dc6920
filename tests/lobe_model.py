"""An analytic SensorModel stand-in for the localizer tests (and bench/localize.py).

counts = base + peak · max(0, 1 − (dy/ay)² − (dp/ap)²): its iso-brightness contours are exactly the
axis-parallel ellipses EIM assumes, so ``offsets`` inverts it exactly: a = ay·√(1−f), b = ap·√(1−f),
f = (counts − base) / peak.
"""

from __future__ import annotations

import numpy as np


class LobeModel:
    def __init__(self, ay=20.0, ap=16.0, base=2.0, peak=600.0, floor=6.0, sat_frac=0.98):
        self.ay, self.ap, self.base, self.peak = ay, ap, base, peak
        self.floor_counts = floor
        self.saturation_counts = base + sat_frac * peak
        self.adc_max = 1023

    def brightness(self, dyaw_deg, dpitch_deg):
        f = 1.0 - (np.asarray(dyaw_deg) / self.ay) ** 2 - (np.asarray(dpitch_deg) / self.ap) ** 2
        return self.base + self.peak * np.maximum(f, 0.0)

    def sigma(self, counts):
        return 1.0 + 0.01 * np.asarray(counts, dtype=float)

    def offsets(self, counts):
        c = np.asarray(counts, dtype=float)
        f = np.clip((c - self.base) / self.peak, 0.0, 1.0)
        oor = c <= self.floor_counts
        r = np.where(oor, 1.0, np.where(c >= self.saturation_counts, 0.0, np.sqrt(1.0 - f)))
        return self.ay * r, self.ap * r, oor
