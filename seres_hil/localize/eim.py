"""Elliptical Intersection Method (EIM) of Payne et al., and a least-squares variant.

Each sample taken at detector pose (h, k) (yaw, pitch, degrees) with brightness B gives an ellipse of
candidate source directions

    (theta - h)^2 / a^2 + (phi - k)^2 / b^2 - 1 = 0,        (a, b) = model.offsets(B)

with axes parallel to yaw and pitch. Every pair of ellipses is intersected, and the source is the
centre of mass of the intersections after one outlier-rejection pass (paper, section 2).

Pairwise intersection
---------------------
Read as a polynomial in theta, ellipse i is ``p_i theta^2 + q_i theta + r_i(phi)`` with
``p = 1/a^2``, ``q = -2h/a^2`` and ``r(phi) = h^2/a^2 + (phi-k)^2/b^2 - 1``. The Sylvester resultant of the
two quadratics in theta (the determinant of the paper's matrix (3)) is

    Res(phi) = (p1 r2 - p2 r1)^2 - (p1 q2 - p2 q1) (q1 r2 - q2 r1),

a quartic in phi whose real roots are the pitches of the intersections. theta follows by
back-substitution: of the two theta roots of the better-conditioned ellipse at that phi, keep those
that also satisfy the other ellipse (residuals verified), then polish (theta, phi) with one guarded
2-D Newton step on both ellipse equations.

Erratum (paper, Eq. (1)-(3)). Write Q_i = (theta-h_i)^2/a_i^2 + (phi-k_i)^2/b_i^2. Eq. (1) equates the
two left-hand sides, Q1 = Q2, instead of setting each to 1 (Q1 = 1 and Q2 = 1); its solutions form a
single conic, not the intersection of the ellipses. Matrix (3) is the Sylvester matrix of Q1 and Q2
with constant terms ``h^2/a^2 + (phi-k)^2/b^2``: they lack the ``-1``. Taken literally it eliminates
theta from Q1 = 0 and Q2 = 0, whose only real points are the two centres, so for distinct centres the
quartic has no real roots at all (e.g. centres (0,0), (10,5): roots -5 +- 10i, 5/3 +- 10/3 i). This
module intersects the true ellipses Q_i - 1 = 0: the ``-1`` is in r(phi).

Root finding (``solver=``):
    "closed"     closed-form Ferrari solution, the default: real arithmetic in pure Python for single
                 triangles, complex and vectorized in `eim_batch`;
    "companion"  eigenvalues of the companion matrix (batched ``np.linalg.eigvals``);
    "newton"     the paper's way: Newton-Raphson on the quartic from several starting points across
                 the feasible pitch interval (optionally deflating found roots), pure Python scalars as a
                 calculator would do it. Kept for comparison; it can miss roots.
All real roots are polished by guarded Newton steps on the exact polynomial.

Degenerate pairs are handled explicitly:
    * equal yaw centres (h1 == h2): p1 q2 - p2 q1 = 0 and Res = (p1 r2 - p2 r1)^2, every root double
      (and if the semi-axes are equal too, the quartic collapses to a linear factor squared). We solve
      the equation obtained by subtracting the ellipses, p2 E1 - p1 E2 = p1 r2 - p2 r1 = 0, directly;
      the two theta are mirror images about theta = h;
    * identical ellipses: infinitely many common points; the pair contributes nothing
      (``info["coincident_pairs"]``);
    * equal aspect ratio (a1/b1 == a2/b2): the phi^4 and phi^3 terms vanish; the remaining quadratic is
      solved in closed form and polished on the full quartic;
    * tangency: the double root is kept once (duplicates removed);
    * zero-size ellipse (a = b = 0, the saturated regime): the pose itself is the candidate if it lies
      on the other ellipse (residual <= `point_tol`), else nothing. A zero semi-axis on one axis only
      is a segment and is intersected as such;
    * no intersection: nothing.

Clustering (paper): centre of mass of all intersections, drop those farther from it than the mean
distance, recompute. Fewer than `min_intersections` (3) intersections -> status "insufficient" and
``estimate_deg is None``; no estimate is made up.

``eim_lsq`` instead finds the direction that best satisfies all ellipses (least squares on the
radial distance, degrees, to every ellipse) and works when the ellipses do not meet.
"""

from __future__ import annotations

import math
from itertools import combinations
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import least_squares

from seres_hil.localize.result import EIMBatchResult, EIMResult

__all__ = [
    "PAPER_OOR_AXES",
    "EXTREME_OOR_AXES",
    "ellipses_from_readings",
    "intersect_ellipses",
    "resultant_coefficients",
    "cluster_intersections",
    "eim",
    "eim_ellipses",
    "eim_batch",
    "eim_lsq",
    "eim_lsq_ellipses",
]

#: Out-of-range substitute semi-axes (yaw, pitch), degrees: "bare minimum" offset of the model.
PAPER_OOR_AXES: tuple[float, float] = (45.0, 36.0)
#: The paper's alternative: the absolute extreme offset measured at 0 % intensity.
EXTREME_OOR_AXES: tuple[float, float] = (50.0, 50.0)

# Tolerances. Coordinates of a pair are normalized: centred on the pair and divided by its largest
# semi-axis, so these are relative to the ellipse size.
_ZERO_AXIS = 1e-9  # deg; a semi-axis at or below this is zero (saturated reading)
_IMAG_TOL = 1e-3  # |Im root| below this is a real-root candidate; residuals decide (tangency)
_RES_TOL = 1e-6  # |ellipse equation| accepted as "on the ellipse" (dimensionless)
_DUP_TOL = 1e-6  # normalized distance under which two intersections are the same point
_EQUAL_H = 1e-12  # |h1 - h2| (normalized) under which yaw centres are equal
_STEP2D = 1e-5  # largest correction of the final 2-D Newton polish (normalized)
_PREFILTER = 1e-2  # candidates this far outside the pitch interval are dropped before polishing
_LOWDEG = 1e-7  # |A2| relative to |A1|,|A0| under which the phi^4, phi^3 terms are dropped
_SOLVERS = ("companion", "closed", "newton")


# ============================================================================ ellipses from data
def ellipses_from_readings(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    oor_axes: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sampling ellipses (h, k, a, b) in degrees and the out-of-range mask, any leading shape.

    Args:
        poses_deg: (..., 2) detector (yaw, pitch) at each sample, degrees.
        counts: (...) brightness, ADC counts.
        model: SensorModel-like; ``model.offsets(counts) -> (a_deg, b_deg, out_of_range)``.
        oor_axes: semi-axes (yaw, pitch) in degrees substituted for out-of-range readings, e.g.
            `PAPER_OOR_AXES` (45, 36) or `EXTREME_OOR_AXES` (50, 50). None: keep what the model
            returns, falling back to `PAPER_OOR_AXES` where that is not finite.
    """
    poses = np.asarray(poses_deg, dtype=float)
    c = np.asarray(counts, dtype=float)
    if poses.shape[-1] != 2 or poses.shape[:-1] != c.shape:
        raise ValueError(f"poses_deg shape {poses.shape} does not match counts shape {c.shape}")
    a, b, oor = model.offsets(c)
    a = np.abs(np.asarray(a, dtype=float))
    b = np.abs(np.asarray(b, dtype=float))
    oor = np.asarray(oor, dtype=bool)
    if a.shape != c.shape or b.shape != c.shape or oor.shape != c.shape:
        a, b, oor = (np.array(np.broadcast_to(v, c.shape)) for v in (a, b, oor))
    if oor.any():
        if oor_axes is not None:
            sub_a = sub_b = oor
            ya, yb = oor_axes
        else:
            sub_a = sub_b = oor & ~(np.isfinite(a) & np.isfinite(b))
            ya, yb = PAPER_OOR_AXES
        a = np.where(sub_a, abs(float(ya)), a)
        b = np.where(sub_b, abs(float(yb)), b)
    return poses[..., 0].copy(), poses[..., 1].copy(), a, b, oor


# ============================================================================ the resultant
def resultant_coefficients(e1: ArrayLike, e2: ArrayLike, *, paper_literal: bool = False) -> np.ndarray:
    """Coefficients (phi^4 ... phi^0) of the Sylvester resultant that eliminates theta, degrees.

    Args:
        e1, e2: (h, k, a, b) ellipses, degrees (a, b > 0).
        paper_literal: build the paper's matrix (3) as printed, without the ``-1`` in the constant
            terms (see the erratum in the module docstring); its real roots are not the
            intersections.
    Returns:
        (5,) float array, highest power first (for ``np.roots``). Unnormalized: the solvers work
        in pair-normalized coordinates instead.
    """
    (h1, k1, a1, b1), (h2, k2, a2, b2) = (np.asarray(e, dtype=float).ravel() for e in (e1, e2))
    one = 0.0 if paper_literal else 1.0
    p1, p2, u1, u2 = 1 / a1**2, 1 / a2**2, 1 / b1**2, 1 / b2**2
    q1, q2, v1, v2 = -2 * h1 * p1, -2 * h2 * p2, -2 * k1 * u1, -2 * k2 * u2
    w1 = h1 * h1 * p1 + k1 * k1 * u1 - one
    w2 = h2 * h2 * p2 + k2 * k2 * u2 - one
    A2, A1, A0 = p1 * u2 - p2 * u1, p1 * v2 - p2 * v1, p1 * w2 - p2 * w1
    C2, C1, C0 = q1 * u2 - q2 * u1, q1 * v2 - q2 * v1, q1 * w2 - q2 * w1
    D = p1 * q2 - p2 * q1
    return np.array([A2 * A2, 2 * A2 * A1, A1 * A1 + 2 * A2 * A0 - D * C2, 2 * A1 * A0 - D * C1,
                     A0 * A0 - D * C0])


# ============================================================================ pair set-up
class _Pair:
    """One pair of proper ellipses in normalized coordinates (centred on the pair, scaled by s)."""

    __slots__ = ("hc", "kc", "s", "H1", "K1", "H2", "K2", "p1", "u1", "p2", "u2", "a1n", "a2n",
                 "lo", "hi", "kind", "quad", "poly")

    def __init__(self, h1, k1, a1, b1, h2, k2, a2, b2):
        hc = 0.5 * (h1 + h2)
        kc = 0.5 * (k1 + k2)
        s = max(a1, a2, b1, b2)
        H1, K1, H2, K2 = (h1 - hc) / s, (k1 - kc) / s, (h2 - hc) / s, (k2 - kc) / s
        p1, p2 = (s / a1) ** 2, (s / a2) ** 2
        u1, u2 = (s / b1) ** 2, (s / b2) ** 2
        q1, q2 = -2.0 * H1 * p1, -2.0 * H2 * p2
        v1, v2 = -2.0 * K1 * u1, -2.0 * K2 * u2
        w1 = H1 * H1 * p1 + K1 * K1 * u1 - 1.0
        w2 = H2 * H2 * p2 + K2 * K2 * u2 - 1.0
        A2, A1, A0 = p1 * u2 - p2 * u1, p1 * v2 - p2 * v1, p1 * w2 - p2 * w1
        C2, C1, C0 = q1 * u2 - q2 * u1, q1 * v2 - q2 * v1, q1 * w2 - q2 * w1
        D = p1 * q2 - p2 * q1
        quart = [A2 * A2, 2.0 * A2 * A1, A1 * A1 + 2.0 * A2 * A0 - D * C2, 2.0 * A1 * A0 - D * C1,
                 A0 * A0 - D * C0]
        self.hc, self.kc, self.s = hc, kc, s
        self.H1, self.K1, self.H2, self.K2 = H1, K1, H2, K2
        self.p1, self.u1, self.p2, self.u2 = p1, u1, p2, u2
        self.a1n, self.a2n = a1 / s, a2 / s
        self.lo = max(K1 - b1 / s, K2 - b2 / s)
        self.hi = min(K1 + b1 / s, K2 + b2 / s)
        if abs(H1 - H2) <= _EQUAL_H:
            # equal yaw centres: Res = A^2; subtracting the ellipses leaves A(phi) = 0
            if max(abs(A2), abs(A1), abs(A0)) <= 1e-12 * (1.0 + max(abs(p1), abs(u1), abs(w1))):
                self.kind = "coincident"
            else:
                self.kind = "quad"
            self.quad = [A2, A1, A0]
            self.poly = [0.0, 0.0, A2, A1, A0]
        elif abs(A2) <= _LOWDEG * max(abs(A1), abs(A0), 1e-300):
            self.kind = "quad"  # equal aspect ratio: phi^4, phi^3 terms vanish
            self.quad = quart[2:]
            self.poly = quart
        else:
            self.kind = "quart"
            self.quad = None
            self.poly = quart
        if self.kind != "coincident" and self.hi < self.lo - 1e-9:
            self.kind = "none"


# ============================================================================ scalar root finders
def _py_horner(c: list[float], x: float) -> tuple[float, float]:
    f = c[0]
    df = 0.0
    for ci in c[1:]:
        df = df * x + f
        f = f * x + ci
    return f, df


def _py_polish(c: list[float], x: float, iters: int = 2) -> float:
    """Guarded Newton steps (a step is kept only if it lowers |f|); stops once the step is at
    rounding level. A step below 1e-12 is taken unguarded and ends the polish: it can move the root by no
    more than that, and near a simple root it lands at rounding level. (Near a double root, where f is
    rounding noise, a step is never below about 5e-9, half the root's error or noise over the slope, so
    those stay guarded.)"""
    f, df = _py_horner(c, x)
    for _ in range(iters):
        if df == 0.0 or f == 0.0:
            break
        step = f / df
        if abs(step) <= 1e-12 * (1.0 + abs(x)):
            return x - step
        if abs(step) >= 0.1:
            break
        xn = x - step
        fn, dfn = _py_horner(c, xn)
        if abs(fn) > abs(f):
            break
        x, f, df = xn, fn, dfn
        if abs(step) <= 1e-15 * (1.0 + abs(x)):
            break
    return x


def _py_quad_roots(c2: float, c1: float, c0: float) -> list[float]:
    scale = max(abs(c2), abs(c1), abs(c0))
    if scale == 0.0:
        return []
    c2, c1, c0 = c2 / scale, c1 / scale, c0 / scale
    if abs(c2) < 1e-12:
        return [-c0 / c1] if abs(c1) > 1e-12 else []
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc < -1e-12 * (c1 * c1 + abs(4.0 * c2 * c0)):
        return []
    sq = math.sqrt(max(disc, 0.0))
    r = -0.5 * (c1 + (sq if c1 >= 0 else -sq))
    if r == 0.0:
        return [0.0, 0.0]
    return [r / c2, c0 / r]


def _py_cbrt(x: float) -> float:
    return math.copysign(abs(x) ** (1.0 / 3.0), x)


def _py_quartic_closed(c: list[float], imag_tol: float = _IMAG_TOL) -> list[float]:
    """Real-root candidates of c0 x^4 + ... + c4 = 0 (c0 != 0) by Ferrari's method in real arithmetic.

    Depress to y^4 + p y^2 + q y + r (x = y - c1/(4 c0)); take the largest real root m of the resolvent
    cubic m^3 - (p/2) m^2 - r m + (p r/2 - q^2/8), so that s^2 = 2m - p > 0 and the quartic splits into
    y^2 -+ s y + (m +- q/(2s)). A quadratic whose discriminant is negative by at most the square of
    ``imag_tol`` (a root pair with |Im| <= imag_tol: near tangency) yields its double-root candidate;
    the residual test of back-substitution decides. Unpolished: callers polish on the exact polynomial.
    """
    c0 = c[0]
    B, C, D, E = c[1] / c0, c[2] / c0, c[3] / c0, c[4] / c0
    B2 = B * B
    p = C - 0.375 * B2
    q = D - 0.5 * B * C + 0.125 * B2 * B
    r = E - 0.25 * B * D + 0.0625 * B2 * C - 0.01171875 * B2 * B2
    sh = 0.25 * B
    out: list[float] = []
    scale = 1.0 + abs(p) + math.sqrt(abs(r))
    tol2 = imag_tol * imag_tol
    if abs(q) <= 1e-14 * scale ** 1.5:  # biquadratic: z^2 + p z + r with z = y^2
        disc = p * p - 4.0 * r
        if disc < 0.0:
            if disc < -4.0 * tol2 * scale * scale:
                return out
            disc = 0.0
        sq = math.sqrt(disc)
        for z in (0.5 * (-p + sq), 0.5 * (-p - sq)):
            if z >= 0.0:
                y = math.sqrt(z)
                out += [y - sh, -y - sh]
            elif z > -tol2 * scale:
                out.append(-sh)
        return out
    a = -0.5 * p  # resolvent m^3 + a m^2 + b m + cc, depressed by m = t - a/3 to t^3 + P t + Q
    b = -r
    cc = 0.5 * p * r - 0.125 * q * q
    a3 = a / 3.0
    P = b - a * a3
    Q = 2.0 * a3 * a3 * a3 - a3 * b + cc
    disc = 0.25 * Q * Q + P * P * P / 27.0
    if disc > 0.0:  # one real root (Cardano), the larger cube root taken for accuracy
        sd = math.sqrt(disc)
        u = _py_cbrt(-0.5 * Q + (sd if Q <= 0.0 else -sd))
        m = u - P / (3.0 * u) - a3 if u != 0.0 else -a3
    else:  # three real roots (trigonometric form): the largest
        rr = math.sqrt(max(-P / 3.0, 0.0))
        if rr == 0.0:
            m = -a3
        else:
            m = 2.0 * rr * math.cos(math.acos(max(-1.0, min(1.0, 1.5 * Q / (P * rr)))) / 3.0) - a3
    f = ((m + a) * m + b) * m + cc  # one Newton step on the resolvent
    df = (3.0 * m + 2.0 * a) * m + b
    if df != 0.0:
        m -= f / df
    s2 = 2.0 * m - p
    if s2 <= 0.0:
        return out
    s = math.sqrt(s2)
    t = q / (2.0 * s)
    for hb, k0 in ((0.5 * s, m + t), (-0.5 * s, m - t)):  # y^2 - 2 hb y + k0 = 0
        dq = hb * hb - k0
        if dq < 0.0:
            if dq < -tol2 * (1.0 + abs(hb - sh)) ** 2:
                continue
            dq = 0.0
        sq = math.sqrt(dq)
        out += [hb + sq - sh, hb - sq - sh]
    return out


def _newton_scalar(coef: list[float], lo: float, hi: float, n_starts: int, deflate: bool,
                   tol: float = 1e-13, max_iter: int = 200) -> list[float]:
    """Paper-style real root search: plain Newton-Raphson from `n_starts` guesses over [lo, hi].

    Pure Python floats, one root at a time, as a graphing calculator would. With `deflate`, each
    found root is divided out (synthetic division) before the next search and re-polished on the
    original polynomial. Roots can be missed (e.g. two close roots attracting the same guesses).
    """
    def newton(cs: list[float], x: float) -> float | None:
        # stop on a small step, or on |f| at rounding level (a double root, e.g. tangency, where
        # rounding leaves a tiny positive minimum that real Newton circles around)
        ftol = 1e-15 * max(abs(v) for v in cs)
        for _ in range(max_iter):
            f, df = _py_horner(cs, x)
            if abs(f) <= ftol * (1.0 + abs(x)) ** (len(cs) - 1):
                return x
            if df == 0.0:
                return None
            step = f / df
            x -= step
            if abs(step) <= tol * (1.0 + abs(x)):
                return x
            if abs(x) > 1e6:
                return None
        return None

    cs = list(coef)
    big = max(abs(v) for v in cs) or 1.0
    while len(cs) > 1 and abs(cs[0]) <= 1e-14 * big:
        cs.pop(0)
    if len(cs) < 2:
        return []
    width = hi - lo
    roots: list[float] = []
    work = cs
    for i in range(n_starts):
        if len(work) < 2:
            break
        x = newton(work, lo + width * (i + 0.5) / n_starts)
        if x is None:
            continue
        if deflate:
            xr = newton(cs, x)
            if xr is not None:
                x = xr
            q = [work[0]]
            for ci in work[1:-1]:
                q.append(ci + q[-1] * x)
            work = q
        if all(abs(x - r) > 1e-9 * (1.0 + abs(r)) for r in roots):
            roots.append(x)
    return roots


# ============================================================================ scalar pair path
def _py_backsub(pr: _Pair, phis: list[float]) -> list[tuple[float, float]]:
    """theta for each pitch root; verified, polished, de-duplicated points in degrees."""
    H1, K1, H2, K2 = pr.H1, pr.K1, pr.H2, pr.K2
    p1, u1, p2, u2 = pr.p1, pr.u1, pr.p2, pr.u2
    out: list[tuple[float, float]] = []
    for ph in phis:
        t1 = 1.0 - (ph - K1) ** 2 * u1
        t2 = 1.0 - (ph - K2) ** 2 * u2
        if t1 >= t2:
            hh, half = H1, pr.a1n * math.sqrt(max(t1, 0.0))
        else:
            hh, half = H2, pr.a2n * math.sqrt(max(t2, 0.0))
        cands = (hh + half, hh - half) if half > _DUP_TOL else (hh,)
        for th in cands:
            dx1, dy1, dx2, dy2 = th - H1, ph - K1, th - H2, ph - K2
            e1 = p1 * dx1 * dx1 + u1 * dy1 * dy1 - 1.0
            e2 = p2 * dx2 * dx2 + u2 * dy2 * dy2 - 1.0
            r0 = abs(e1) + abs(e2)
            if r0 > 1e-2:
                continue
            if r0 > 1e-14:  # one guarded 2-D Newton step on (E1, E2) = 0
                j11, j12, j21, j22 = 2 * p1 * dx1, 2 * u1 * dy1, 2 * p2 * dx2, 2 * u2 * dy2
                det = j11 * j22 - j12 * j21
                if abs(det) > 1e-8:
                    dth = (-e1 * j22 + e2 * j12) / det
                    dph = (-e2 * j11 + e1 * j21) / det
                    if abs(dth) < _STEP2D and abs(dph) < _STEP2D:
                        tn, pn = th + dth, ph + dph
                        f1 = p1 * (tn - H1) ** 2 + u1 * (pn - K1) ** 2 - 1.0
                        f2 = p2 * (tn - H2) ** 2 + u2 * (pn - K2) ** 2 - 1.0
                        if abs(f1) + abs(f2) <= r0:
                            th, e1, e2 = tn, f1, f2
                            ph_c = pn
                        else:
                            ph_c = ph
                    else:
                        ph_c = ph
                else:
                    ph_c = ph
            else:
                ph_c = ph
            if abs(e1) > _RES_TOL or abs(e2) > _RES_TOL:
                continue
            if any((th - x) ** 2 + (ph_c - y) ** 2 <= _DUP_TOL ** 2 for x, y in out):
                continue
            out.append((th, ph_c))
    s, hc, kc = pr.s, pr.hc, pr.kc
    return [(x * s + hc, y * s + kc) for x, y in out]


def _pair_roots(pr: _Pair, solver: str, eig: list[float] | None, n_starts: int, deflate: bool,
                max_iter: int) -> list[float]:
    """Real roots (normalized pitches) of a proper pair's resultant inside its feasible pitch interval.

    ``eig``: the companion solver's real eigenvalues for this pair (computed batched by the caller)."""
    if solver == "newton":
        cs = pr.quad if pr.quad is not None and pr.poly[0] == 0.0 else pr.poly
        phis = _newton_scalar(cs, pr.lo - 1e-6, pr.hi + 1e-6, n_starts, deflate, max_iter=max_iter)
    else:
        if pr.kind == "quad":
            phis = _py_quad_roots(*pr.quad)
        elif solver == "companion":
            phis = eig or []
        else:
            phis = _py_quartic_closed(pr.poly)
        # polish on the exact resultant; for equal yaw centres that is the quadratic itself (poly is it
        # with two leading zeros: the same values, in fewer steps)
        exact = pr.quad if pr.quad is not None and pr.poly[0] == 0.0 else pr.poly
        wlo, whi = pr.lo - _PREFILTER, pr.hi + _PREFILTER  # only roots that can land in range
        lo, hi = pr.lo - 1e-7, pr.hi + 1e-7
        out = []
        for x in phis:
            if wlo <= x <= whi:
                x = _py_polish(exact, x)
                if lo <= x <= hi:
                    out.append(x)
        return out
    lo, hi = pr.lo - 1e-7, pr.hi + 1e-7
    return [x for x in phis if lo <= x <= hi]


def _intersect_list_py(ell: list[tuple[float, float, float, float]], pairs: list[tuple[int, int]],
                       solver: str, point_tol: float, n_starts: int, deflate: bool,
                       max_iter: int = 200):
    """Scalar path (pure Python floats, one numpy call for the companion eigenvalues).

    Returns (points: list of (yaw, pitch) deg, owners: list of pair positions, coincident, degenerate)."""
    setups: list[_Pair | None] = []
    quart_idx: list[int] = []
    for n, (i, j) in enumerate(pairs):
        e1, e2 = ell[i], ell[j]
        if min(e1[2], e1[3], e2[2], e2[3]) <= _ZERO_AXIS:
            setups.append(None)
            continue
        pr = _Pair(*e1, *e2)
        setups.append(pr)
        if pr.kind == "quart":
            quart_idx.append(n)
    eig: dict[int, list[float]] = {}
    if solver == "companion" and quart_idx:
        m = np.zeros((len(quart_idx), 4, 4))
        m[:, 1, 0] = m[:, 2, 1] = m[:, 3, 2] = 1.0
        cs = np.array([setups[n].poly for n in quart_idx])
        m[:, 0, :] = -cs[:, 1:] / cs[:, :1]
        z = np.linalg.eigvals(m)
        for row, n in enumerate(quart_idx):
            eig[n] = [zz.real for zz in z[row].tolist() if abs(zz.imag) <= _IMAG_TOL * (1 + abs(zz.real))]
    points: list[tuple[float, float]] = []
    owners: list[int] = []
    coincident: list[int] = []
    degenerate: list[int] = []
    for n, pr in enumerate(setups):
        if pr is None:
            i, j = pairs[n]
            ps, co = _intersect_degenerate(ell[i], ell[j], point_tol)
            degenerate.append(n)
            if co:
                coincident.append(n)
        elif pr.kind == "coincident":
            coincident.append(n)
            continue
        elif pr.kind == "none":
            continue
        else:
            phis = _pair_roots(pr, solver, eig.get(n), n_starts, deflate, max_iter)
            ps = _py_backsub(pr, phis)
        points.extend(ps)
        owners.extend([n] * len(ps))
    return points, owners, coincident, degenerate


# ============================================================================ vectorized pair path
def _horner_vec(c: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Value and derivative of polynomials c (n, d+1) at x (n,)."""
    f = c[:, 0].copy()
    df = np.zeros_like(f)
    for i in range(1, c.shape[1]):
        df = df * x + f
        f = f * x + c[:, i]
    return f, df


def _polish_vec(c: np.ndarray, x: np.ndarray, iters: int = 2) -> np.ndarray:
    """Newton steps on real roots x (n,) of polynomials c (n, 5); steps >= 0.1 are refused.

    With iters == 1 a single unguarded step (cheap); otherwise a step is kept only if it lowers |f|."""
    f, df = _horner_vec(c, x)
    if iters == 1:
        safe = df != 0.0
        step = np.where(safe, f, 0.0) / np.where(safe, df, 1.0)
        return x - np.where(np.abs(step) < 0.1, step, 0.0)
    for _ in range(iters):
        safe = df != 0.0
        step = np.where(safe, f, 0.0) / np.where(safe, df, 1.0)
        step = np.where(np.abs(step) < 0.1, step, 0.0)
        xn = x - step
        fn, dfn = _horner_vec(c, xn)
        better = np.abs(fn) <= np.abs(f)
        x = np.where(better, xn, x)
        f = np.where(better, fn, f)
        df = np.where(better, dfn, df)
    return x


def _quadratic_roots_vec(c2, c1, c0):
    """Real roots of c2 x^2 + c1 x + c0, vectorized: (x (n,2), ok (n,2)); degree drops handled."""
    scale = np.maximum(np.maximum(np.abs(c2), np.abs(c1)), np.abs(c0))
    scale = np.where(scale > 0, scale, 1.0)
    c2, c1, c0 = c2 / scale, c1 / scale, c0 / scale
    lin = np.abs(c2) < 1e-12
    disc = c1 * c1 - 4.0 * c2 * c0
    real = disc >= -1e-12 * (c1 * c1 + np.abs(4.0 * c2 * c0))
    sq = np.sqrt(np.maximum(disc, 0.0))
    r = -0.5 * (c1 + np.where(c1 >= 0, sq, -sq))
    c1s = np.where(np.abs(c1) > 1e-12, c1, 1.0)
    x1 = np.where(lin, -c0 / c1s, r / np.where(lin, 1.0, c2))
    x2 = np.where(r != 0, c0 / np.where(r != 0, r, 1.0), x1)
    ok1 = np.where(lin, np.abs(c1) > 1e-12, real)
    ok2 = ~lin & real
    return np.stack([x1, x2], axis=1), np.stack([ok1, ok2], axis=1)


def _quartic_roots_companion(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roots of quartics c (n,5), c[:,0] != 0, as eigenvalues of companion matrices: (re, is_real)."""
    m = np.zeros((c.shape[0], 4, 4))
    m[:, 0, :] = -c[:, 1:] / c[:, :1]
    m[:, 1, 0] = m[:, 2, 1] = m[:, 3, 2] = 1.0
    z = np.linalg.eigvals(m)
    return z.real, np.abs(z.imag) <= _IMAG_TOL * (1.0 + np.abs(z.real))


def _quartic_roots_closed(c: np.ndarray, imag_tol: float = _IMAG_TOL) -> tuple[np.ndarray, np.ndarray]:
    """Ferrari's closed form for quartics c (n, 5), c[:, 0] != 0, in real arithmetic: (roots (n, 4), ok).

    ``_py_quartic_closed`` vectorized, branch for branch (biquadratic, Cardano or trigonometric resolvent,
    near-tangent quadratics), so the batched and the scalar EIM find the same candidates."""
    n = c.shape[0]
    c0 = c[:, 0]
    B, C, D, E = c[:, 1] / c0, c[:, 2] / c0, c[:, 3] / c0, c[:, 4] / c0  # divided, as the scalar one does
    B2 = B * B
    p = C - 0.375 * B2
    q = D - 0.5 * B * C + 0.125 * B2 * B
    r = E - 0.25 * B * D + 0.0625 * B2 * C - 0.01171875 * B2 * B2
    sh = 0.25 * B
    scale = 1.0 + np.abs(p) + np.sqrt(np.abs(r))
    tol2 = imag_tol * imag_tol
    roots = np.zeros((n, 4))
    ok = np.zeros((n, 4), dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        biq = np.abs(q) <= 1e-14 * scale * np.sqrt(scale)
        if biq.any():  # z^2 + p z + r with z = y^2
            i = np.nonzero(biq)[0]
            pb, sb, shb = p[i], scale[i], sh[i]
            disc = pb * pb - 4.0 * r[i]
            real = disc >= -4.0 * tol2 * sb * sb
            sq = np.sqrt(np.maximum(disc, 0.0))
            for k, z in ((0, 0.5 * (-pb + sq)), (2, 0.5 * (-pb - sq))):
                y = np.sqrt(np.maximum(z, 0.0))
                roots[i, k], roots[i, k + 1] = y - shb, -y - shb
                ok[i, k] = real & (z > -tol2 * sb)  # a slightly negative z: its one double root, -sh
                ok[i, k + 1] = real & (z >= 0.0)
        i = np.nonzero(~biq)[0]
        p, q, r, sh = p[i], q[i], r[i], sh[i]
        a = -0.5 * p  # resolvent m^3 + a m^2 + b m + cc, depressed by m = t - a/3 to t^3 + P t + Q
        b = -r
        cc = 0.5 * p * r - 0.125 * q * q
        a3 = a / 3.0
        P = b - a * a3
        Q = 2.0 * a3 * a3 * a3 - a3 * b + cc
        disc = 0.25 * Q * Q + P * P * P / 27.0
        sd = np.sqrt(np.maximum(disc, 0.0))
        u = np.cbrt(-0.5 * Q + np.where(Q <= 0.0, sd, -sd))  # Cardano, the larger cube root
        m1 = np.where(u != 0.0, u - P / (3.0 * u), 0.0) - a3
        rr = np.sqrt(np.maximum(-P / 3.0, 0.0))  # three real roots: the largest, trigonometric form
        cos = np.cos(np.arccos(np.clip(1.5 * Q / (P * rr), -1.0, 1.0)) / 3.0)
        m3 = np.where(rr != 0.0, 2.0 * rr * cos, 0.0) - a3
        m = np.where(disc > 0.0, m1, m3)
        f = ((m + a) * m + b) * m + cc  # one Newton step on the resolvent
        df = (3.0 * m + 2.0 * a) * m + b
        m = m - np.where(df != 0.0, f / df, 0.0)
        s2 = 2.0 * m - p
        split = s2 > 0.0
        s = np.sqrt(np.where(split, s2, 1.0))
        t = q / (2.0 * s)
        for k, hb, k0 in ((0, 0.5 * s, m + t), (2, -0.5 * s, m - t)):  # y^2 - 2 hb y + k0 = 0
            dq = hb * hb - k0
            real = split & (dq >= -tol2 * (1.0 + np.abs(hb - sh)) ** 2)
            sq = np.sqrt(np.maximum(dq, 0.0))
            roots[i, k], roots[i, k + 1] = hb + sq - sh, hb - sq - sh
            ok[i, k] = ok[i, k + 1] = real
    return roots, ok


def _intersect_vec(h1, k1, a1, b1, h2, k2, a2, b2, solver: str):
    """Vectorized intersections of P pairs of proper ellipses (all semi-axes > 0).

    Returns compressed (owner (n,) pair index, yaw (n,), pitch (n,) degrees, coincident (P,))."""
    hc = 0.5 * (h1 + h2)
    kc = 0.5 * (k1 + k2)
    s = np.maximum(np.maximum(a1, a2), np.maximum(b1, b2))
    inv = 1.0 / s
    H1, K1, H2, K2 = (h1 - hc) * inv, (k1 - kc) * inv, (h2 - hc) * inv, (k2 - kc) * inv
    a1n, b1n, a2n, b2n = a1 * inv, b1 * inv, a2 * inv, b2 * inv
    p1, p2, u1, u2 = 1.0 / (a1n * a1n), 1.0 / (a2n * a2n), 1.0 / (b1n * b1n), 1.0 / (b2n * b2n)
    q1, q2 = -2.0 * H1 * p1, -2.0 * H2 * p2
    v1, v2 = -2.0 * K1 * u1, -2.0 * K2 * u2
    w1 = H1 * H1 * p1 + K1 * K1 * u1 - 1.0
    w2 = H2 * H2 * p2 + K2 * K2 * u2 - 1.0
    A2, A1, A0 = p1 * u2 - p2 * u1, p1 * v2 - p2 * v1, p1 * w2 - p2 * w1
    C2, C1, C0 = q1 * u2 - q2 * u1, q1 * v2 - q2 * v1, q1 * w2 - q2 * w1
    D = p1 * q2 - p2 * q1
    P = h1.shape[0]
    poly = np.empty((P, 5))
    poly[:, 0] = A2 * A2
    poly[:, 1] = 2.0 * A2 * A1
    poly[:, 2] = A1 * A1 + 2.0 * A2 * A0 - D * C2
    poly[:, 3] = 2.0 * A1 * A0 - D * C1
    poly[:, 4] = A0 * A0 - D * C0
    equal_h = np.abs(H1 - H2) <= _EQUAL_H
    amax = np.maximum(np.maximum(np.abs(A2), np.abs(A1)), np.abs(A0))
    pmax = np.maximum(np.maximum(np.abs(p1), np.abs(u1)), np.abs(w1))
    coincident = equal_h & (amax <= 1e-12 * (1.0 + pmax))
    lowdeg = ~equal_h & (np.abs(A2) <= _LOWDEG * np.maximum(np.maximum(np.abs(A1), np.abs(A0)), 1e-300))
    lo = np.maximum(K1 - b1n, K2 - b2n)
    hi = np.minimum(K1 + b1n, K2 + b2n)
    feasible = (hi >= lo - 1e-9) & ~coincident
    roots = np.zeros((P, 4))
    rok = np.zeros((P, 4), dtype=bool)
    if equal_h.any():
        e = np.nonzero(equal_h)[0]
        poly[e, 0] = poly[e, 1] = 0.0
        poly[e, 2], poly[e, 3], poly[e, 4] = A2[e], A1[e], A0[e]
    if solver == "newton":
        for i in np.nonzero(feasible)[0]:
            cs = poly[i, 2:] if equal_h[i] else poly[i]
            rs = _newton_scalar(cs.tolist(), float(lo[i]) - 1e-6, float(hi[i]) + 1e-6, 8, False)[:4]
            roots[i, : len(rs)] = rs
            rok[i, : len(rs)] = True
    else:
        quad = (equal_h | lowdeg) & feasible
        if quad.any():
            e = np.nonzero(quad)[0]
            x, ok = _quadratic_roots_vec(poly[e, 2], poly[e, 3], poly[e, 4])
            roots[e, :2] = x
            rok[e, :2] = ok
        quart = ~(equal_h | lowdeg) & feasible
        if quart.any():
            e = np.nonzero(quart)[0]
            fn = _quartic_roots_companion if solver == "companion" else _quartic_roots_closed
            roots[e], rok[e] = fn(poly[e])
    # ---- compress real roots, polish on the exact polynomial, keep the feasible ones
    own, col = np.nonzero(rok)
    phi = roots[own, col]
    if solver != "newton":
        phi = _polish_vec(poly[own], phi, iters=1)
    keep = (phi >= lo[own] - 1e-7) & (phi <= hi[own] + 1e-7)
    # duplicate roots (double roots: tangency, mirror points) -> keep the first
    for lag in (1, 2, 3):
        if len(phi) > lag:
            same = (own[lag:] == own[:-lag]) & (np.abs(phi[lag:] - phi[:-lag]) <= _DUP_TOL) & keep[:-lag]
            keep[lag:] &= ~same
    own, phi = own[keep], phi[keep]
    # ---- back-substitution: the two theta of the better-conditioned ellipse (j), checked on the
    # other one (o); candidates interleaved (root0+, root0-, root1+, ...) like the scalar path
    gH1, gK1, gH2, gK2 = H1[own], K1[own], H2[own], K2[own]
    gp1, gu1, gp2, gu2 = p1[own], u1[own], p2[own], u2[own]
    d1 = phi - gK1
    d2 = phi - gK2
    t1 = 1.0 - d1 * d1 * gu1
    t2 = 1.0 - d2 * d2 * gu2
    use1 = t1 >= t2
    tj = np.where(use1, t1, t2)
    hh = np.where(use1, gH1, gH2)
    half = np.where(use1, a1n[own], a2n[own]) * np.sqrt(np.maximum(tj, 0.0))
    Ho = np.where(use1, gH2, gH1)[:, None]
    po = np.where(use1, gp2, gp1)[:, None]
    eo_phi = np.where(use1, d2 * d2 * gu2, d1 * d1 * gu1)[:, None]
    th = hh[:, None] + np.array([1.0, -1.0]) * half[:, None]  # (n, 2)
    dxo = th - Ho
    r0 = np.abs(po * dxo * dxo + eo_phi - 1.0) + np.maximum(-tj, 0.0)[:, None]
    sel = r0 <= 1e-2
    sel[:, 1] &= half > _DUP_TOL
    ph = np.broadcast_to(phi[:, None], th.shape).copy()
    # one guarded 2-D Newton step on (E1, E2) = 0, only where the residual is not already tiny
    rr, cc = np.nonzero(sel & (r0 > 1e-14))
    if rr.size:
        x, y = th[rr, cc], ph[rr, cc]
        qH1, qK1, qH2, qK2 = gH1[rr], gK1[rr], gH2[rr], gK2[rr]
        qp1, qu1, qp2, qu2 = gp1[rr], gu1[rr], gp2[rr], gu2[rr]
        dx1, dy1, dx2, dy2 = x - qH1, y - qK1, x - qH2, y - qK2
        e1 = qp1 * dx1 * dx1 + qu1 * dy1 * dy1 - 1.0
        e2 = qp2 * dx2 * dx2 + qu2 * dy2 * dy2 - 1.0
        j11, j12, j21, j22 = 2.0 * qp1 * dx1, 2.0 * qu1 * dy1, 2.0 * qp2 * dx2, 2.0 * qu2 * dy2
        det = j11 * j22 - j12 * j21
        good = np.abs(det) > 1e-8
        det = np.where(good, det, 1.0)
        dth = np.where(good, (-e1 * j22 + e2 * j12) / det, 0.0)
        dph = np.where(good, (-e2 * j11 + e1 * j21) / det, 0.0)
        small = (np.abs(dth) < _STEP2D) & (np.abs(dph) < _STEP2D)
        tn = x + np.where(small, dth, 0.0)
        pn = y + np.where(small, dph, 0.0)
        f1 = qp1 * (tn - qH1) ** 2 + qu1 * (pn - qK1) ** 2 - 1.0
        f2 = qp2 * (tn - qH2) ** 2 + qu2 * (pn - qK2) ** 2 - 1.0
        r1 = np.abs(f1) + np.abs(f2)
        better = r1 <= np.abs(e1) + np.abs(e2)
        th[rr, cc] = np.where(better, tn, x)
        ph[rr, cc] = np.where(better, pn, y)
        r0[rr, cc] = np.where(better, r1, np.abs(e1) + np.abs(e2))
    sel &= r0 <= _RES_TOL
    flat = sel.ravel()
    own = np.repeat(own, 2)[flat]
    th = th.ravel()[flat]
    ph = ph.ravel()[flat]
    # the same point reached from two roots -> keep the first (as the scalar path does)
    keep = np.ones(len(own), dtype=bool)
    for lag in range(1, 8):
        if len(own) <= lag:
            break
        same = ((own[lag:] == own[:-lag]) & ((th[lag:] - th[:-lag]) ** 2 + (ph[lag:] - ph[:-lag]) ** 2
                                             <= _DUP_TOL ** 2) & keep[:-lag])
        keep[lag:] &= ~same
    own, th, ph = own[keep], th[keep], ph[keep]
    return own, th * s[own] + hc[own], ph * s[own] + kc[own], coincident


def _intersect_arrays(h1, k1, a1, b1, h2, k2, a2, b2, *, solver: str, point_tol: float):
    """Vectorized path with scalar fallback for degenerate pairs. Compressed output."""
    if solver not in _SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {_SOLVERS}")
    degen = (np.minimum(a1, b1) <= _ZERO_AXIS) | (np.minimum(a2, b2) <= _ZERO_AXIS)
    if not degen.any():
        return _intersect_vec(h1, k1, a1, b1, h2, k2, a2, b2, solver)
    reg = np.nonzero(~degen)[0]
    own, th, ph, co_r = _intersect_vec(h1[reg], k1[reg], a1[reg], b1[reg], h2[reg], k2[reg],
                                       a2[reg], b2[reg], solver)
    coincident = np.zeros(h1.shape[0], dtype=bool)
    coincident[reg] = co_r
    own = reg[own]
    xo, xt, xp = [own], [th], [ph]
    for i in np.nonzero(degen)[0]:
        ps, co = _intersect_degenerate((h1[i], k1[i], a1[i], b1[i]), (h2[i], k2[i], a2[i], b2[i]),
                                       point_tol)
        coincident[i] = co
        if ps:
            xo.append(np.full(len(ps), i))
            xt.append(np.array([q[0] for q in ps]))
            xp.append(np.array([q[1] for q in ps]))
    own, th, ph = np.concatenate(xo), np.concatenate(xt), np.concatenate(xp)
    order = np.argsort(own, kind="stable")
    return own[order], th[order], ph[order], coincident


# ============================================================================ degenerate pairs
def _on_ellipse(x, y, h, k, a, b, tol) -> bool:
    """Is (x, y) on the (possibly degenerate) ellipse (h, k, a, b)?"""
    if a <= _ZERO_AXIS and b <= _ZERO_AXIS:
        return math.hypot(x - h, y - k) <= tol * max(1.0, abs(h), abs(k))
    if a <= _ZERO_AXIS:  # vertical segment
        return abs(x - h) <= tol * max(1.0, b) and abs(y - k) <= b * (1 + tol)
    if b <= _ZERO_AXIS:  # horizontal segment
        return abs(y - k) <= tol * max(1.0, a) and abs(x - h) <= a * (1 + tol)
    return abs(((x - h) / a) ** 2 + ((y - k) / b) ** 2 - 1.0) <= tol


def _intersect_degenerate(e1, e2, point_tol: float) -> tuple[list[tuple[float, float]], bool]:
    """Intersections when at least one ellipse has a zero semi-axis (a point or a segment).

    Returns (points in degrees, coincident)."""
    e1 = tuple(float(v) for v in e1)
    e2 = tuple(float(v) for v in e2)
    (h1, k1, a1, b1), (h2, k2, a2, b2) = e1, e2
    z1 = (a1 <= _ZERO_AXIS) + (b1 <= _ZERO_AXIS)  # 2 point, 1 segment, 0 ellipse
    z2 = (a2 <= _ZERO_AXIS) + (b2 <= _ZERO_AXIS)
    if z2 > z1:
        return _intersect_degenerate(e2, e1, point_tol)
    if z1 == 2:  # a point: the candidate itself if it lies on the other one
        return ([(h1, k1)] if _on_ellipse(h1, k1, h2, k2, a2, b2, point_tol) else []), False
    vertical1 = a1 <= _ZERO_AXIS
    if z2 == 1:  # segment vs segment
        vertical2 = a2 <= _ZERO_AXIS
        if vertical1 == vertical2:
            same_line = abs(h1 - h2) <= point_tol if vertical1 else abs(k1 - k2) <= point_tol
            overlap = (abs(k1 - k2) <= b1 + b2) if vertical1 else (abs(h1 - h2) <= a1 + a2)
            return [], bool(same_line and overlap)
        x, y = (h1, k2) if vertical1 else (h2, k1)
        if _on_ellipse(x, y, *e1, point_tol) and _on_ellipse(x, y, *e2, point_tol):
            return [(x, y)], False
        return [], False
    pts: list[tuple[float, float]] = []  # segment vs proper ellipse
    if vertical1:
        t = 1.0 - ((h1 - h2) / a2) ** 2
        if t < -point_tol:
            return [], False
        r = b2 * math.sqrt(max(t, 0.0))
        for y in (k2 + r, k2 - r):
            if abs(y - k1) <= b1 * (1 + 1e-12) + 1e-12 and all(abs(y - q[1]) > 1e-9 for q in pts):
                pts.append((h1, y))
    else:
        t = 1.0 - ((k1 - k2) / b2) ** 2
        if t < -point_tol:
            return [], False
        r = a2 * math.sqrt(max(t, 0.0))
        for x in (h2 + r, h2 - r):
            if abs(x - h1) <= a1 * (1 + 1e-12) + 1e-12 and all(abs(x - q[0]) > 1e-9 for q in pts):
                pts.append((x, k1))
    return pts, False


def intersect_ellipses(e1: ArrayLike, e2: ArrayLike, *, solver: str = "closed",
                       point_tol: float = 1e-6, n_starts: int = 8, deflate: bool = False,
                       max_iter: int = 200) -> np.ndarray:
    """Real intersection points of two axis-parallel ellipses.

    Args:
        e1, e2: (h, k, a, b): centre yaw/pitch and semi-axes, degrees.
        solver: "closed" (default), "companion" or "newton" (see module docstring).
        point_tol: tolerance for a zero-size ellipse (a point) to count as lying on the other one.
        n_starts, deflate, max_iter: Newton solver only (see `eim`).
    Returns:
        (M, 2) (yaw, pitch) degrees, M in 0..4. Identical ellipses give M = 0.
    """
    if solver not in _SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {_SOLVERS}")
    ell = [tuple(float(v) for v in np.ravel(e)) for e in (e1, e2)]
    pts, _, _, _ = _intersect_list_py([(e[0], e[1], abs(e[2]), abs(e[3])) for e in ell], [(0, 1)],
                                      solver, point_tol, n_starts, deflate, max_iter)
    return np.array(pts, dtype=float).reshape(-1, 2)


# ============================================================================ clustering
def cluster_intersections(points: ArrayLike, min_intersections: int = 3, rounds: int | None = 1):
    """The paper's clustering: centre of mass, drop points farther than the mean distance, recompute.

    Args:
        points: (M, 2) intersections, degrees.
        min_intersections: fewer points -> no estimate.
        rounds: outlier-rejection passes; 1 is the paper. None repeats until the kept set stops
            changing, never going below `min_intersections` points (an improvement: secondary
            intersections near the source otherwise bias the estimate).
    Returns:
        (kept_mask (M,) bool, estimate (2,) or None).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    keep, est = _cluster_py(pts.tolist(), min_intersections, rounds)
    return np.array(keep, dtype=bool), (None if est is None else np.array(est))


def _cluster_py(pts: list, min_intersections: int, rounds: int | None):
    """`cluster_intersections` on a list of [x, y] (pure Python; M is small)."""
    n = len(pts)
    if n < max(min_intersections, 1):
        return [False] * n, None
    keep = [True] * n
    limit = n if rounds is None else rounds
    for _ in range(limit):
        sub = [p for p, kk in zip(pts, keep) if kk]
        m = len(sub)
        cx = sum(p[0] for p in sub) / m
        cy = sum(p[1] for p in sub) / m
        d = [math.hypot(p[0] - cx, p[1] - cy) for p in pts]
        dm = sum(di for di, kk in zip(d, keep) if kk) / m
        lim = dm * (1.0 + 1e-9) + 1e-12
        new = [kk and di <= lim for di, kk in zip(d, keep)]
        nn = sum(new)
        if nn == m:
            break
        if rounds is None and nn < min_intersections:
            break
        keep = new
    sub = [p for p, kk in zip(pts, keep) if kk]
    m = len(sub)
    return keep, (sum(p[0] for p in sub) / m, sum(p[1] for p in sub) / m)


def _cluster_batch(trial: np.ndarray, x: np.ndarray, y: np.ndarray, T: int,
                   min_intersections: int, rounds: int | None):
    """Vectorized `cluster_intersections` over trials: (estimate (T,2), kept (n,), count (T,))."""
    cnt = np.bincount(trial, minlength=T)
    keep = np.ones(len(trial), dtype=bool)
    limit = 1 if rounds == 1 else (max(int(cnt.max(initial=1)), 1) if rounds is None else rounds)
    active = cnt >= max(min_intersections, 1)
    for _ in range(limit):
        t, w = trial, keep.astype(float)
        nk = np.bincount(t, weights=w, minlength=T)
        nks = np.maximum(nk, 1.0)
        cx = np.bincount(t, weights=x * w, minlength=T) / nks
        cy = np.bincount(t, weights=y * w, minlength=T) / nks
        d = np.hypot(x - cx[t], y - cy[t])
        dm = np.bincount(t, weights=d * w, minlength=T) / nks
        new = keep & (d <= dm[t] * (1.0 + 1e-9) + 1e-12)
        if rounds is None:
            nnew = np.bincount(t, weights=new.astype(float), minlength=T)
            ok_t = (nnew >= min_intersections) & active
            new = np.where(ok_t[t], new, keep)
            if np.array_equal(new, keep):
                break
        keep = new
    w = keep.astype(float)
    nk = np.maximum(np.bincount(trial, weights=w, minlength=T), 1.0)
    est = np.stack([np.bincount(trial, weights=x * w, minlength=T) / nk,
                    np.bincount(trial, weights=y * w, minlength=T) / nk], axis=1)
    est[~active] = np.nan
    return est, keep & active[trial], cnt


# ============================================================================ public EIM
def eim_ellipses(
    h: ArrayLike,
    k: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    *,
    out_of_range: ArrayLike | None = None,
    solver: str = "closed",
    min_intersections: int = 3,
    rounds: int | None = 1,
    point_tol: float = 1e-6,
    n_starts: int = 8,
    deflate: bool = False,
    max_iter: int = 200,
) -> EIMResult:
    """EIM on given ellipses (h, k, a, b), each (N,), degrees. See `eim` for the options."""
    if solver not in _SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {_SOLVERS}")
    hh, kk, aa, bb = (np.asarray(v, dtype=float).ravel() for v in (h, k, a, b))
    if not (len(hh) == len(kk) == len(aa) == len(bb)):
        raise ValueError("h, k, a, b must have the same length")
    ell_arr = np.empty((len(hh), 4))
    ell_arr[:, 0], ell_arr[:, 1], ell_arr[:, 2], ell_arr[:, 3] = hh, kk, np.abs(aa), np.abs(bb)
    oor = np.zeros(len(hh), dtype=bool) if out_of_range is None else np.asarray(out_of_range, dtype=bool)
    return _eim_core(ell_arr, oor, solver, min_intersections, rounds, point_tol, n_starts, deflate, max_iter)


def _eim_core(ell_arr: np.ndarray, oor: np.ndarray, solver: str, min_intersections: int,
              rounds: int | None, point_tol: float, n_starts: int, deflate: bool,
              max_iter: int) -> EIMResult:
    if solver not in _SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {_SOLVERS}")
    n = ell_arr.shape[0]
    ell = [tuple(e) for e in ell_arr.tolist()]
    pairs = _PAIRS.get(n) or list(combinations(range(n), 2))
    pts, owners, coincident, degenerate = _intersect_list_py(ell, pairs, solver, point_tol,
                                                             n_starts, deflate, max_iter)
    info: dict = {"solver": solver, "rounds": rounds}
    if coincident:
        info["coincident_pairs"] = [pairs[o] for o in coincident]
    if degenerate:
        info["degenerate_pairs"] = [pairs[o] for o in degenerate]
    keep, est = _cluster_py(pts, min_intersections, rounds)
    if pts:
        inter = np.array(pts)
        pair_index = np.array([pairs[o] for o in owners])
        cluster = inter[np.array(keep)]
    else:
        inter = cluster = np.zeros((0, 2))
        pair_index = np.zeros((0, 2), dtype=int)
    if est is None:
        return EIMResult("eim", ell_arr, oor, inter, pair_index, cluster, None, "insufficient", info)
    return EIMResult("eim", ell_arr, oor, inter, pair_index, cluster, np.array(est), "ok", info)


_PAIRS = {n: list(combinations(range(n), 2)) for n in range(2, 9)}


def eim(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    grid: Any = None,
    oor_axes: tuple[float, float] | None = None,
    solver: str = "closed",
    min_intersections: int = 3,
    rounds: int | None = 1,
    point_tol: float = 1e-6,
    n_starts: int = 8,
    deflate: bool = False,
    max_iter: int = 200,
) -> EIMResult:
    """Elliptical Intersection Method on N >= 2 readings (the paper uses a triangle of 3).

    Args:
        poses_deg: (N, 2) detector (yaw, pitch) at each reading, degrees.
        counts: (N,) brightness readings, ADC counts.
        model: SensorModel-like (duck-typed ``offsets``).
        grid: unused (accepted for a uniform localizer signature).
        oor_axes: substitute semi-axes for out-of-range readings (see `ellipses_from_readings`).
        solver: "closed" (default), "companion" or "newton" (paper-faithful Newton-Raphson).
        min_intersections: fewer intersections than this -> status "insufficient".
        rounds: clustering passes, 1 = paper; None = until stable (see `cluster_intersections`).
        point_tol: tolerance for a zero-size (saturated) ellipse to lie on another ellipse.
        n_starts, deflate, max_iter: Newton solver only: starting guesses per pair, deflation of found
            roots, and iterations per start before giving up.
    Returns:
        `EIMResult` (estimate_deg is None unless status == "ok").
    """
    poses = np.asarray(poses_deg, dtype=float).reshape(-1, 2)
    h, k, a, b, oor = ellipses_from_readings(poses, np.asarray(counts, dtype=float).ravel(), model,
                                             oor_axes=oor_axes)
    ell_arr = np.empty((len(h), 4))
    ell_arr[:, :2] = poses
    ell_arr[:, 2] = a
    ell_arr[:, 3] = b
    return _eim_core(ell_arr, oor, solver, min_intersections, rounds, point_tol, n_starts, deflate, max_iter)


def eim_batch(
    h: ArrayLike,
    k: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    *,
    solver: str = "closed",
    min_intersections: int = 3,
    rounds: int | None = 1,
    point_tol: float = 1e-6,
) -> EIMBatchResult:
    """EIM for T independent sample sets at once (numpy-vectorized; for Monte Carlo).

    Args:
        h, k, a, b: (T, N) ellipse centres and semi-axes, degrees (N = 3 for a triangle).
        solver: "closed" (default, vectorized Ferrari), "companion" (batched eigvals) or "newton"
            (scalar loop, slow).
        min_intersections, rounds, point_tol: as `eim`.
    Returns:
        `EIMBatchResult`; per trial the same intersections and estimate as `eim_ellipses`.
    """
    h, k, a, b = (np.asarray(v, dtype=float) for v in (h, k, a, b))
    if h.ndim != 2 or not (h.shape == k.shape == a.shape == b.shape):
        raise ValueError("eim_batch expects four arrays of the same shape (T, N)")
    T, n = h.shape
    pairs = np.array(list(combinations(range(n), 2)), dtype=int).reshape(-1, 2)
    npair = len(pairs)
    i, j = pairs[:, 0], pairs[:, 1]
    a, b = np.abs(a), np.abs(b)
    own, x, y, _ = _intersect_arrays(h[:, i].ravel(), k[:, i].ravel(), a[:, i].ravel(), b[:, i].ravel(),
                                     h[:, j].ravel(), k[:, j].ravel(), a[:, j].ravel(), b[:, j].ravel(),
                                     solver=solver, point_tol=point_tol)
    trial = own // max(npair, 1)
    est, kept, cnt = _cluster_batch(trial, x, y, T, min_intersections, rounds)
    M = 4 * npair
    start = np.cumsum(cnt) - cnt
    slot = np.arange(len(trial)) - start[trial]
    inside = slot < M
    lin = (trial * M + slot)[inside]
    inter = np.full((T * M, 2), np.nan)
    inter[lin, 0] = x[inside]
    inter[lin, 1] = y[inside]
    valid = np.zeros(T * M, dtype=bool)
    valid[lin] = True
    keptm = np.zeros(T * M, dtype=bool)
    keptm[lin] = kept[inside]
    inter, valid, keptm = inter.reshape(T, M, 2), valid.reshape(T, M), keptm.reshape(T, M)
    ok = cnt >= max(min_intersections, 1)
    return EIMBatchResult(est, ok, cnt, inter, valid, keptm)


# ============================================================================ least squares
def _radial_residuals(x: np.ndarray, h, k, a, b, one_sided) -> np.ndarray:
    """Signed distance (degrees) from x to each ellipse along the ray from its centre.

    Positive outside. One-sided entries (out-of-range, "outside" mode) only count when inside."""
    dx, dy = x[0] - h, x[1] - k
    r = np.hypot(dx, dy)
    rho = np.hypot(dx / a, dy / b)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(rho > 1e-12, r - r / rho, -np.minimum(a, b))
    return np.where(one_sided, np.minimum(d, 0.0), d)


def eim_lsq_ellipses(
    h: ArrayLike,
    k: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    *,
    out_of_range: ArrayLike | None = None,
    oor_mode: str = "ellipse",
    x0: ArrayLike | None = None,
    bounds_deg: tuple[float, float, float, float] | None = None,
    min_samples: int = 3,
) -> EIMResult:
    """Least-squares ellipse localization on given ellipses (N,), degrees. See `eim_lsq`."""
    h, k, a, b = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (h, k, a, b))
    n = h.shape[0]
    oor = np.zeros(n, dtype=bool) if out_of_range is None else np.asarray(out_of_range, dtype=bool)
    if oor_mode not in ("ellipse", "outside"):
        raise ValueError("oor_mode must be 'ellipse' or 'outside'")
    one_sided = oor & (oor_mode == "outside")
    ea, eb = np.maximum(np.abs(a), 1e-6), np.maximum(np.abs(b), 1e-6)
    ell = np.stack([h, k, np.abs(a), np.abs(b)], axis=1)
    # intersections (for starting points and for the record)
    base = eim_ellipses(h, k, a, b, out_of_range=oor, solver="closed")
    info: dict = {"oor_mode": oor_mode}
    if n < min_samples or (~one_sided).sum() < 1:
        return EIMResult("eim-lsq", ell, oor, base.intersections, base.pair_index, np.zeros((0, 2)),
                         None, "insufficient", info)
    starts = [np.array([h.mean(), k.mean()])]
    if base.estimate_deg is not None:
        starts.insert(0, base.estimate_deg)
    starts.extend(list(base.intersections))
    # a few points on each two-sided ellipse (useful when nothing intersects)
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    for m in np.nonzero(~one_sided)[0]:
        starts.extend(np.stack([h[m] + ea[m] * np.cos(ang), k[m] + eb[m] * np.sin(ang)], axis=1))
    S = np.array(starts)
    if bounds_deg is not None:
        y0, y1, p0, p1 = bounds_deg
        S = np.clip(S, [y0, p0], [y1, p1])
        bounds = ([y0, p0], [y1, p1])
    else:
        bounds = (-np.inf, np.inf)
    costs = np.array([np.sum(_radial_residuals(s, h, k, ea, eb, one_sided) ** 2) for s in S])
    best = None
    for s in S[np.argsort(costs)[:3]] if x0 is None else [np.asarray(x0, dtype=float)]:
        sol = least_squares(_radial_residuals, s, args=(h, k, ea, eb, one_sided), bounds=bounds,
                            x_scale=10.0, xtol=1e-10, ftol=1e-12, gtol=1e-12, method="trf")
        if best is None or sol.cost < best.cost:
            best = sol
    est = np.asarray(best.x, dtype=float)
    res = _radial_residuals(est, h, k, ea, eb, one_sided)
    info.update(cost=float(best.cost), residuals_deg=res, rms_deg=float(np.sqrt(np.mean(res ** 2))),
                nfev=int(best.nfev))
    return EIMResult("eim-lsq", ell, oor, base.intersections, base.pair_index, est[None, :], est,
                     "ok", info)


def eim_lsq(
    poses_deg: ArrayLike,
    counts: ArrayLike,
    model: Any,
    *,
    grid: Any = None,
    oor_axes: tuple[float, float] | None = None,
    oor_mode: str = "ellipse",
    x0: ArrayLike | None = None,
    bounds_deg: tuple[float, float, float, float] | None = None,
    min_samples: int = 3,
) -> EIMResult:
    """Improved EIM: the direction that best satisfies all sampling ellipses.

    Minimizes the sum of squared radial distances (degrees) to the ellipses with
    `scipy.optimize.least_squares`, from the best few of: the EIM cluster estimate, the pairwise
    intersections, points on each ellipse and the centroid of the poses. Works when the ellipses
    do not meet.

    Args:
        poses_deg, counts, model, oor_axes: as `eim`.
        grid: if given and `bounds_deg` is None, nothing changes (the source may lie outside the
            grid); pass `bounds_deg=grid.extent_deg` to confine the search.
        oor_mode: "ellipse" treats out-of-range readings like the paper (an ellipse with the
            substitute axes); "outside" only penalizes being *inside* their detection ellipse.
        x0: a single starting point (yaw, pitch) instead of the automatic ones.
        min_samples: fewer readings -> "insufficient" (two ellipses leave a mirror ambiguity).
    Returns:
        `EIMResult` with method "eim-lsq"; ``cluster`` holds the single estimate; ``info`` holds
        the cost, per-ellipse residuals (degrees) and their rms.
    """
    h, k, a, b, oor = ellipses_from_readings(np.reshape(poses_deg, (-1, 2)), np.ravel(counts), model,
                                             oor_axes=oor_axes)
    return eim_lsq_ellipses(h, k, a, b, out_of_range=oor, oor_mode=oor_mode, x0=x0,
                            bounds_deg=bounds_deg, min_samples=min_samples)
