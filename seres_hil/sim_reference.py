"""numpy references for the optional messages, which the tests compare the firmware with: the EIM in
float64 (np.roots on each pair's resultant quartic) and the fixed-point Bayes update bit for bit (plus its
float64 counterpart). Angles in centidegrees (cdeg), brightness in ADC counts."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .sim_messages import BAYES_TABLE, BayesModel


def eim_reference(readings_cdeg: Sequence[Sequence[int]]) -> dict:
    """The firmware's EIM in float64 (np.roots on each pair's resultant quartic).

    ``readings_cdeg``: three (h, k, a, b) in centidegrees. Returns yaw_cdeg, pitch_cdeg, points, kept,
    status, and the intersection points (degrees).
    """
    e = [tuple(v / 5000.0 for v in r) for r in readings_cdeg]  # 1.0 = 50°
    pts: list[tuple[float, float]] = []
    for i in range(3):
        for j in range(i + 1, 3):
            pair = _intersections64(e[i], e[j])
            pts.extend(pair)
    n = len(pts)
    out = {
        "points": n,
        "kept": n,
        "status": 0 if n >= 3 else 1,
        "yaw_cdeg": 0,
        "pitch_cdeg": 0,
        "intersections_deg": [(x * 50.0, y * 50.0) for x, y in pts],
    }
    if n == 0:
        return out
    a = np.array(pts)
    c = a.mean(axis=0)
    d = np.hypot(*(a - c).T)
    keep = d <= d.mean() * 1.000001 + 1e-12
    c2 = a[keep].mean(axis=0)
    out.update(kept=int(keep.sum()), yaw_cdeg=int(np.round(c2[0] * 5000)), pitch_cdeg=int(np.round(c2[1] * 5000)))
    return out


def _intersections64(e1: tuple, e2: tuple) -> list[tuple[float, float]]:
    h1, k1, a1, b1 = e1
    h2, k2, a2, b2 = e2
    A1, A2 = 1 / a1**2, 1 / a2**2
    B1, B2 = -2 * h1 * A1, -2 * h2 * A2
    c1 = np.array([h1**2 / a1**2 + k1**2 / b1**2 - 1, -2 * k1 / b1**2, 1 / b1**2])
    c2 = np.array([h2**2 / a2**2 + k2**2 / b2**2 - 1, -2 * k2 / b2**2, 1 / b2**2])
    P = A1 * c2 - A2 * c1
    R = B1 * c2 - B2 * c1
    Q = A1 * B2 - A2 * B1
    lo, hi = max(k1 - b1, k2 - b2), min(k1 + b1, k2 + b2)
    if lo > hi:
        return []
    if abs(Q) <= 1e-9 * (abs(A1 * B2) + abs(A2 * B1) + 1e-30):
        poly = P[::-1]
    else:
        q = np.zeros(5)
        q[4] = P[2] ** 2
        q[3] = 2 * P[2] * P[1]
        q[2] = P[1] ** 2 + 2 * P[2] * P[0] - Q * R[2]
        q[1] = 2 * P[1] * P[0] - Q * R[1]
        q[0] = P[0] ** 2 - Q * R[0]
        poly = q[::-1]
    roots = np.roots(np.trim_zeros(poly, "f")) if np.any(poly) else np.array([])
    ys = sorted({round(float(r.real), 9) for r in roots if abs(r.imag) < 1e-6 and lo - 1e-9 <= r.real <= hi + 1e-9})
    out: list[tuple[float, float]] = []
    for y in ys:
        t = 1 - ((y - k1) / b1) ** 2
        if t < -1e-3:
            continue
        s = a1 * math.sqrt(max(t, 0.0))
        for x in (h1 + s, h1 - s) if s > 0 else (h1,):
            r = ((x - h2) / a2) ** 2 + ((y - k2) / b2) ** 2 - 1
            if abs(r) < 2e-3 and not any(abs(x - px) < 2e-4 and abs(y - py) < 2e-4 for px, py in out):
                out.append((x, y))
    return out


EXP_Q16 = np.array([int(math.floor(65535 * math.exp(-k / 16) + 0.5)) for k in range(257)], dtype=np.int64)
BAYES_N = 24
BAYES_CELL_CDEG = 420
VAR_MIN_Q8 = 256  # the firmware floors the noise variance at 1 count²
VAR_MAX_Q8 = 8_000_000


def _axis_r2(d: np.ndarray, w: int) -> np.ndarray:
    q = np.minimum((np.abs(d) * ((1 << 28) // w)) >> 16, 8192)
    return np.minimum((q * q) >> 12, 8192)


def bayes_fixed_reference(
    bel: np.ndarray, model: BayesModel, yaw_cdeg: int, pitch_cdeg: int, counts: int
) -> tuple[np.ndarray, dict]:
    """The firmware's fixed-point Bayes update, bit for bit. ``bel``: (24, 24) uint16 [i_yaw, i_pitch].

    Returns the new belief and a dict like BayesResult (peak_i, peak_j, peak_q16, status).
    """
    centre = (np.arange(BAYES_N, dtype=np.int64) - 12) * BAYES_CELL_CDEG
    U = _axis_r2(centre - yaw_cdeg, model.width_yaw_cdeg)
    V = _axis_r2(centre - pitch_cdeg, model.width_pitch_cdeg)
    r2 = np.minimum(U[:, None] + V[None, :], 8192)
    t = np.asarray(model.table_q4, dtype=np.int64)
    seg = r2 >> 9
    segc = np.minimum(seg, 15)
    e = np.where(seg >= 16, t[16], t[segc] + (((t[segc + 1] - t[segc]) * (r2 & 511)) >> 9))
    var = min(max(model.var0_q8 + model.var1_q8 * counts, VAR_MIN_Q8), VAR_MAX_Q8)
    s_q8 = math.isqrt(var * 512)  # sqrt(2 var), Q8
    recip = (1 << 24) // s_q8  # 2^16 / sqrt(2 var)
    d = np.abs(counts * 16 - e)
    z = (d * recip) >> 8  # |B - E| / sqrt(2 var), Q12
    zc = np.minimum(z, 16383)
    x = (zc * zc) >> 16  # (B - E)^2 / (2 var), Q8
    kk = x >> 4
    a, b = EXP_Q16[kk], EXP_Q16[kk + 1]
    L = np.where(z >= 16384, 0, a - (((a - b) * (x & 15)) >> 4))
    p = bel.astype(np.int64) * L
    pmax = int(p.max())
    status = 0
    new = bel.astype(np.int64).copy()
    if pmax == 0:
        status = 1
    else:
        down = up = 0  # right / left shifts (the name t above is the model's table)
        qm = pmax
        while qm >= 65536:
            qm >>= 1
            down += 1
        while qm < 32768:
            qm <<= 1
            up += 1
        v = (p >> down) if down else (p << up)  # a power-of-two rescale: the peak lands in [2^15, 2^16)
        new = np.where(v == 0, 1, v)
    flat = new.ravel()
    c = int(np.argmax(flat))
    pq = min((int(flat[c]) << 16) // int(flat.sum()), 65535)
    return new.astype(np.uint16), {"peak_i": c // BAYES_N, "peak_j": c % BAYES_N, "peak_q16": pq, "status": status}


def bayes_float_reference(
    prior: np.ndarray, model: BayesModel, yaw_cdeg: int, pitch_cdeg: int, counts: int
) -> np.ndarray:
    """The same update in float64 (normalized to sum 1): Gaussian P(B|cell) with σ² = var0 + var1·B."""
    centre = (np.arange(BAYES_N) - 12) * BAYES_CELL_CDEG / 100.0
    dy = (centre - yaw_cdeg / 100.0)[:, None] / (model.width_yaw_cdeg / 100.0)
    dp = (centre - pitch_cdeg / 100.0)[None, :] / (model.width_pitch_cdeg / 100.0)
    r2 = np.minimum(dy**2 + dp**2, 2.0)
    e = np.interp(r2, np.arange(BAYES_TABLE) / 8.0, np.asarray(model.table_q4) / 16.0)
    var = min(max(model.var0_q8 + model.var1_q8 * counts, VAR_MIN_Q8), VAR_MAX_Q8) / 256.0
    like = np.exp(-0.5 * (counts - e) ** 2 / var)
    post = prior * like
    s = post.sum()
    return prior / prior.sum() if s == 0 else post / s
