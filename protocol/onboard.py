"""The module's on-board model image and its fixed-point LOCATE algorithm (SPEC.md §9.1, §9.2), in numpy.

This is the normative reference of what a module computes for MODEL_* and LOCATE: the reference firmware
(``firmware/src/onboard.c``) does the same integer operations in C, the mock (``mock_device/onboard.py``)
runs this code, and the host (``seres_hil/onboard.py``) replays a module's readings through it to check
the module's answer bit for bit. Everything here is integer arithmetic on int64 arrays; ``>>`` is a floor
shift in both languages (avr-gcc shifts signed values arithmetically). Only the policy's final ratio per
candidate is a float32 division.

Units: angles in Q8 degrees (1/256°) inside the image, cdeg on the wire; brightness in Q4 counts (1/16
count); variances in Q4 counts² (u16); trigonometric values in Q14, the cells' pitch cosines in Q16 (u16).
Products the firmware keeps the high 16 bits of appear here as ``(a * b) >> 16``, so that an 8-bit MCU does
each in a few hardware multiplies (see firmware/README.md, LOCATE).
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAGIC",
    "FORMAT",
    "HEADER",
    "ModelImage",
    "N",
    "CELL_CDEG",
    "CANDIDATES_CDEG",
    "K_CELLS",
    "expect",
    "update",
    "choose",
    "new_belief",
    "summary",
    "c_tables",
    "crc32",
]

# --- the image ---------------------------------------------------------------------------------------
MAGIC = 0x4D53  # "SM"
FORMAT = 1
N_KNOTS = 17  # noise-table knots, at E = k * 2^e_shift Q4 counts
# magic, format, n_yaw, n_pitch, org_yaw_q8, org_pitch_q8, step_q8, scale_q8, far_q4, e_shift, blur_q16,
# then vn_q4[17], vm_q4[17]; then the u8 table (row-major, yaw index first)
HEADER = struct.Struct("<HBBBhhHHHBH17H17H")
MAX_IMAGE = 1900  # bytes: one EEPROM slot
MAX_CELLS = MAX_IMAGE - HEADER.size


def crc32(data: bytes) -> int:
    """CRC-32 (IEEE, reflected 0xEDB88320), the image's content hash."""
    return binascii.crc32(data) & 0xFFFFFFFF


@dataclass(frozen=True)
class ModelImage:
    """The module's sensor model: a u8 table of expected brightness over detector offsets plus noise.

    ``table[iy, ip]`` is the expected reading at offset (org_yaw + iy·step, org_pitch + ip·step), in units
    of ``scale_q8 / 256`` counts. ``far_q4``: the expected reading outside the table (no beacon in view).
    ``vn_q4[k]``, ``vm_q4[k]``: one sample's noise variance and the model error's variance at
    E = k·2^e_shift (Q4 counts). ``blur_q16``: position blur, var_q4 += g2 · blur_q16 >> 16 with g2 the
    squared table gradient of the cell (see `expect`).
    """

    n_yaw: int
    n_pitch: int
    org_yaw_q8: int
    org_pitch_q8: int
    step_q8: int
    scale_q8: int
    far_q4: int
    e_shift: int
    blur_q16: int
    vn_q4: tuple[int, ...]
    vm_q4: tuple[int, ...]
    table: np.ndarray  # (n_yaw, n_pitch) uint8

    def __post_init__(self) -> None:
        t = np.asarray(self.table)
        problems = []
        if t.shape != (self.n_yaw, self.n_pitch) or t.dtype != np.uint8:
            problems.append(f"table is {t.shape} {t.dtype}, expected ({self.n_yaw}, {self.n_pitch}) uint8")
        if not (2 <= self.n_yaw <= 64 and 2 <= self.n_pitch <= 64 and self.n_yaw * self.n_pitch <= MAX_CELLS):
            problems.append(f"table of {self.n_yaw} x {self.n_pitch} does not fit ({MAX_CELLS} cells at most)")
        if not 384 <= self.step_q8 <= 2560:
            problems.append(f"step {self.step_q8 / 256:g} deg is outside 1.5..10 deg")
        for name in ("org_yaw_q8", "org_pitch_q8"):
            if not -60 * 256 <= getattr(self, name) <= 0:
                problems.append(f"{name} {getattr(self, name) / 256:g} deg is outside -60..0 deg")
        if not 1 <= self.scale_q8 <= 1027 or not 0 <= self.far_q4 <= 16368:  # 255 units <= 1023 counts
            problems.append("scale or far-field level out of range")
        if not 0 <= self.e_shift <= 10 or len(self.vn_q4) != N_KNOTS or len(self.vm_q4) != N_KNOTS:
            problems.append("noise tables malformed")
        if problems:
            raise ValueError("model image: " + "; ".join(problems))

    def to_bytes(self) -> bytes:
        head = HEADER.pack(
            MAGIC,
            FORMAT,
            self.n_yaw,
            self.n_pitch,
            self.org_yaw_q8,
            self.org_pitch_q8,
            self.step_q8,
            self.scale_q8,
            self.far_q4,
            self.e_shift,
            self.blur_q16,
            *self.vn_q4,
            *self.vm_q4,
        )
        return head + np.ascontiguousarray(self.table, dtype=np.uint8).tobytes()

    @classmethod
    def from_bytes(cls, data: bytes) -> ModelImage:
        if len(data) < HEADER.size:
            raise ValueError(f"model image: {len(data)} bytes is shorter than its {HEADER.size}-byte header")
        v = HEADER.unpack_from(data)
        if v[0] != MAGIC or v[1] != FORMAT:
            raise ValueError(f"model image: magic 0x{v[0]:04X} format {v[1]}, expected 0x{MAGIC:04X} format {FORMAT}")
        ny, npi = v[2], v[3]
        if len(data) != HEADER.size + ny * npi:
            raise ValueError(f"model image: {len(data)} bytes, expected {HEADER.size + ny * npi} for {ny} x {npi}")
        tab = np.frombuffer(data, dtype=np.uint8, offset=HEADER.size).reshape(ny, npi).copy()
        return cls(ny, npi, v[4], v[5], v[6], v[7], v[8], v[9], v[10], tuple(v[11:28]), tuple(v[28:45]), tab)

    @property
    def size(self) -> int:
        return HEADER.size + self.n_yaw * self.n_pitch

    @property
    def crc(self) -> int:
        return crc32(self.to_bytes())


# --- fixed tables (compiled into the firmware: c_tables()) ---------------------------------------------
N = 24  # belief grid, N x N cells
CELL_CDEG = 420  # cell centre (i - 12) * 4.2°
K_CELLS = 64  # cells the policy looks at, at most
NU = 6.0  # Student-t degrees of freedom of the likelihood
CANDIDATES_CDEG = np.array(
    [(y, p) for y in range(-4500, 4501, 1500) for p in range(-4500, 4501, 1500)], dtype=np.int64
)  # 7 x 7 at 15°, yaw-major
NONE_PRIOR = 64000  # belief units: P(none) prior = 64000 / (64000 + 576 * 1000) = 0.1
CELL_PRIOR = 1000
NONE_STOP_Q16 = 64880  # P(none) >= 0.99: not-found, stop
STATUS = {0: "localized", 1: "not-found", 2: "ambiguous"}


def _r(x: float) -> int:
    return int(math.floor(x + 0.5))


SIN_Q14 = np.array([_r(16384 * math.sin(math.radians(k))) for k in range(92)], dtype=np.int64)
_CENT = [(i - 12) * 4.2 for i in range(N)]
CC_Q14 = np.array([_r(16384 * math.cos(math.radians(a))) for a in _CENT], dtype=np.int64)
SS_Q14 = np.array([_r(16384 * math.sin(math.radians(a))) for a in _CENT], dtype=np.int64)
CC_Q16 = np.array([min(_r(65536 * math.cos(math.radians(a))), 65535) for a in _CENT], dtype=np.int64)  # u16
F_N = 48  # acos(fw)/sqrt(1 - fw²) in Q8 degrees at fw = 1 - k·256/16384 (k = the high byte of 16384 - fw)


def _f(k: int) -> int:
    fw = (16384 - 256 * k) / 16384
    return _r(256 * 180 / math.pi) if k == 0 else _r(256 * math.degrees(math.acos(fw)) / math.sqrt(1 - fw * fw))


F_Q8 = np.array([_f(k) for k in range(F_N + 1)], dtype=np.int64)
assert int(np.diff(F_Q8).max()) < 256  # the firmware interpolates with an 8 x 8 product
VAR_MAX = 65535  # variances are u16 (Q4 counts²); the knots are kept <= KNOT_MAX so their steps fit an i16
KNOT_MAX = 32767
N_VI = 14 * 8  # variance bins: 8 per octave of var_q4 from 4 to 2^16


def _vrep(vi: int) -> float:
    msb, mant = vi // 8 + 2, vi % 8
    return (2**msb) * (1 + (mant + 0.5) / 8) / 16.0  # counts²


RZ = np.array([_r(2**15 / math.sqrt(2 * _vrep(v))) for v in range(N_VI)], dtype=np.int64)
NORM = np.array([min(_r(65536 * math.sqrt(_vrep(0) / _vrep(v))), 65535) for v in range(N_VI)], dtype=np.int64)
TT = np.array([_r(65535 * (1 + 2 * (k / 16) ** 2 / NU) ** (-(NU + 1) / 2)) for k in range(257)], dtype=np.int64)


def isin(cdeg: int) -> int:
    """sin of an angle in cdeg (|a| <= 9000), Q14, from the 1° table with linear interpolation."""
    a = abs(int(cdeg))
    k, f = a // 100, a % 100
    v = int(SIN_Q14[k] + (((SIN_Q14[k + 1] - SIN_Q14[k]) * f * 656) >> 16))
    return -v if cdeg < 0 else v


def icos(cdeg: int) -> int:
    return isin(9000 - abs(int(cdeg)))


# --- the per-cell expectation ----------------------------------------------------------------------------
def vt_table(img: ModelImage, samples: int) -> np.ndarray:
    """Variance knots of an n-sample mean: min(vn/n + vm, KNOT_MAX) (Q4 counts²), once per LOCATE."""
    return np.array([min(img.vn_q4[k] // samples + img.vm_q4[k], KNOT_MAX) for k in range(N_KNOTS)], dtype=np.int64)


def _var_at(vt: np.ndarray, e16: np.ndarray, e_shift: int) -> np.ndarray:
    """The knots interpolated at E (Q4 counts) with an 8-bit fraction of the knot spacing."""
    k = e16 >> e_shift
    kc = np.minimum(k, N_KNOTS - 2)
    fr = e16 & ((1 << e_shift) - 1)
    fr8 = (fr << (8 - e_shift)) if e_shift <= 8 else (fr >> (e_shift - 8))
    v = vt[kc] + (((vt[kc + 1] - vt[kc]) * fr8) >> 8)
    return np.where(k >= N_KNOTS - 1, vt[N_KNOTS - 1], v)


def pose_rows(yaw_cdeg: int, pitch_cdeg: int) -> tuple[np.ndarray, ...]:
    """Per pose: (sd, A, B) per yaw row i and (C, D) per pitch column j, Q14 (the firmware's ob_pose)."""
    ct, st = icos(pitch_cdeg), isin(pitch_cdeg)
    cy, sy = icos(yaw_cdeg), isin(yaw_cdeg)
    cd = (CC_Q14 * cy + SS_Q14 * sy) >> 14  # cos(by_i - ty), per row
    sd = (SS_Q14 * cy - CC_Q14 * sy) >> 14  # sin(by_i - ty)
    return sd, (ct * cd) >> 14, (st * cd) >> 14, (st * SS_Q14) >> 14, (ct * SS_Q14) >> 14


def expect(
    img: ModelImage, vt: np.ndarray, yaw_cdeg: int, pitch_cdeg: int, cells: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Expected reading E (Q4 counts) and its variance (Q4 counts², clamped to 4..VAR_MAX) of the given
    cells (flat indices i·24 + j) seen from a pose (cdeg), exactly as the firmware computes them.

    Products that the firmware takes the high 16 bits of are ``>> 16`` here; the detector offset comes out
    directly in table steps (Q8): f·(2^24/step) >> 15 scales the projection, so one product per axis."""
    cells = np.asarray(cells, dtype=np.int64)
    i, j = cells // N, cells % N
    sd, A, B, C, D = pose_rows(yaw_cdeg, pitch_cdeg)
    cb = CC_Q16[j]
    fw = ((A[i] * cb) >> 16) + C[j]
    up = D[j] - ((B[i] * cb) >> 16)
    right = (sd[i] * cb) >> 16
    g = np.maximum(16384 - fw, 0)
    k, fr = g >> 8, g & 255
    kc = np.minimum(k, F_N - 1)
    f = F_Q8[kc] + (((F_Q8[kc + 1] - F_Q8[kc]) * fr) >> 8)
    inv = (1 << 24) // img.step_q8
    fs = (2 * f * inv) >> 16  # (f * inv) >> 15
    py = ((2 * right * fs) >> 16) - ((img.org_yaw_q8 * inv) >> 16)
    pp = ((2 * up * fs) >> 16) - ((img.org_pitch_q8 * inv) >> 16)
    iy, fy, ip, fp = py >> 8, py & 255, pp >> 8, pp & 255
    inside = (k < F_N) & (py >= 0) & (pp >= 0) & (iy < img.n_yaw - 1) & (ip < img.n_pitch - 1)
    iy, ip = np.where(inside, iy, 0), np.where(inside, ip, 0)
    t = np.asarray(img.table, dtype=np.int64)
    t00, t10, t01, t11 = t[iy, ip], t[iy + 1, ip], t[iy, ip + 1], t[iy + 1, ip + 1]
    a = t00 * 256 + (t10 - t00) * fy
    b = t01 * 256 + (t11 - t01) * fy
    e = a + (((b - a) * fp) >> 8)
    e16 = (e * img.scale_q8) >> 12
    gy, gp = t10 - t00 + t11 - t01, t01 - t00 + t11 - t10
    g2 = np.minimum(gy * gy + gp * gp, 65535)
    var = _var_at(vt, e16, img.e_shift) + ((g2 * img.blur_q16) >> 16)
    e16 = np.where(inside, e16, img.far_q4)
    var = np.where(inside, np.clip(var, 4, VAR_MAX), expect_none(img, vt))
    return e16, var


def _bit_length(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape, dtype=np.int64)
    x = v.copy()
    for s in (16, 8, 4, 2, 1):
        big = x >= (1 << s)
        out += np.where(big, s, 0)
        x = np.where(big, x >> s, x)
    return out + (x > 0)


def likelihood(b16: int, e16: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Likelihood (Q0.16 scale, >= 1) of a reading b16 (Q4 counts): a Student-t (`NU`) of that spread,
    from the variance bin's reciprocal and normalization tables (var 4..VAR_MAX)."""
    msb = _bit_length(var) - 1
    vi = (msb - 2) * 8 + (((var << 3) >> msb) & 7)
    d = np.abs(b16 - e16)
    z = (d * RZ[vi]) >> 11  # Q8 of |B - E| / sqrt(2 var)
    zc = np.minimum(z, 4095)
    k, fr = zc >> 4, zc & 15
    lt = TT[k] - (((TT[k] - TT[k + 1]) * fr) >> 4)
    lt = np.where(z >= 4096, 0, lt)
    return np.maximum((lt * NORM[vi]) >> 16, 1)


# --- belief, update, policy ------------------------------------------------------------------------------
def new_belief() -> np.ndarray:
    """577 uint16-range values: the 576 cells (row-major, i_yaw first), then "no beacon in view"."""
    b = np.full(N * N + 1, CELL_PRIOR, dtype=np.int64)
    b[-1] = NONE_PRIOR
    return b


ALL_CELLS = np.arange(N * N, dtype=np.int64)


def update(img: ModelImage, vt: np.ndarray, bel: np.ndarray, yaw_cdeg: int, pitch_cdeg: int, b16: int) -> np.ndarray:
    """The Bayes update with one reading b16 (Q4 counts) at a reported pose (cdeg): new belief (577,)."""
    e16, var = expect(img, vt, yaw_cdeg, pitch_cdeg, ALL_CELLS)
    far_var = expect_none(img, vt)
    lik = np.concatenate([likelihood(b16, e16, var), likelihood(b16, np.array([img.far_q4]), np.array([far_var]))])
    p = bel * lik
    pmax = int(p.max())
    t = u = 0
    qm = pmax
    while qm >= 65536:
        qm >>= 1
        t += 1
    while qm < 32768:
        qm <<= 1
        u += 1
    v = (p >> t) if t else (p << u)
    return np.maximum(v, 1)


def expect_none(img: ModelImage, vt: np.ndarray) -> int:
    """Variance (Q4 counts²) of the far-field reading: the "no beacon" hypothesis."""
    return int(np.clip(_var_at(vt, np.array([img.far_q4]), img.e_shift)[0], 4, VAR_MAX))


def summary(bel: np.ndarray) -> tuple[int, int, int, int]:
    """(peak_i, peak_j, P(peak) Q16, P(none) Q16) of a belief, as the module reports them."""
    c = int(np.argmax(bel[:-1]))
    s = int(bel.sum())
    return c // N, c % N, min((int(bel[c]) << 16) // s, 65535), min((int(bel[-1]) << 16) // s, 65535)


def select(bel: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The policy's cells: (cell indices, weights, weight of "none"). Live cells (within 2^-10 of the
    largest cell) in row-major order, every m-th when more than `K_CELLS`; weights = belief·m scaled by
    a power of two so that their sum (with "none") stays below 2^16."""
    cells = bel[:-1]
    thr = max(int(cells.max()) >> 10, 1)
    live = np.flatnonzero(cells >= thr)
    m = (len(live) + K_CELLS - 1) // K_CELLS
    pick = live[::m]
    raw = cells[pick] * m
    total = int(raw.sum()) + int(bel[-1])
    sh = 0
    while (total >> sh) > 65535:
        sh += 1
    w = raw >> sh
    keep = w > 0
    return pick[keep], w[keep], int(bel[-1]) >> sh


def choose(img: ModelImage, vt: np.ndarray, bel: np.ndarray) -> tuple[int, np.ndarray]:
    """The next pose: (candidate index, scores (C,) float32). Score = Var_s[E] / E_s[var] over the selected
    cells and "none" (the Gaussian approximation of the mutual information is ½ ln(1 + score/16))."""
    cells, w, wn = select(bel)
    far_var = expect_none(img, vt)
    scores = np.zeros(len(CANDIDATES_CDEG), dtype=np.float32)
    for c, (y, p) in enumerate(CANDIDATES_CDEG):
        e16, var = expect(img, vt, int(y), int(p), cells)
        e16 = np.append(e16, img.far_q4)
        var = np.append(var, far_var)
        ww = np.append(w, wn)
        s0 = int(ww.sum())
        we = ww * e16
        s1 = int(we.sum())
        s2 = int((we * e16).sum())
        sv = int((ww * var).sum())
        v = s0 * s2 - s1 * s1
        d = s0 * sv
        scores[c] = np.float32(v) / np.float32(d)
    best = int(np.argmax(scores))  # first maximum, as the firmware's strict comparison
    return best, scores


def gain_mnats(score: float) -> int:
    """The Gaussian mutual-information approximation, millinats, of a policy score."""
    return min(int(500.0 * math.log1p(float(score) / 16.0)), 65535)


def b16_of(total: int, samples: int) -> int:
    """A reading's Q4 counts from the sum of its samples: round(16·sum / n)."""
    return (16 * int(total) + samples // 2) // samples


# --- C tables ------------------------------------------------------------------------------------------------
def c_tables() -> str:
    """``firmware/src/onboard_tables.h``: the fixed tables above as PROGMEM arrays."""

    def arr(ctype: str, name: str, vals: np.ndarray) -> str:
        body = ", ".join(str(int(v)) for v in vals)
        return f"static const {ctype} {name}[{len(vals)}] PROGMEM = {{{body}}};\n"

    cand = CANDIDATES_CDEG
    return (
        "/* generated by python -m protocol.onboard > firmware/src/onboard_tables.h: do not edit */\n"
        "#include <avr/pgmspace.h>\n#include <stdint.h>\n"
        f"#define OB_F_N {F_N}\n#define OB_N_VI {N_VI}\n#define OB_K_CELLS {K_CELLS}\n"
        f"#define OB_N_CAND {len(cand)}\n#define OB_NONE_PRIOR {NONE_PRIOR}\n#define OB_CELL_PRIOR {CELL_PRIOR}\n"
        + arr("int16_t", "OB_SIN", SIN_Q14)
        + arr("int16_t", "OB_CC", CC_Q14)
        + arr("int16_t", "OB_SS", SS_Q14)
        + arr("uint16_t", "OB_CQ", CC_Q16)
        + arr("uint16_t", "OB_F", F_Q8)
        + arr("uint16_t", "OB_RZ", RZ)
        + arr("uint16_t", "OB_NORM", NORM)
        + arr("uint16_t", "OB_TT", TT)
        + arr("int16_t", "OB_CAND_YAW", cand[:, 0])
        + arr("int16_t", "OB_CAND_PITCH", cand[:, 1])
    )


if __name__ == "__main__":
    print(c_tables(), end="")
