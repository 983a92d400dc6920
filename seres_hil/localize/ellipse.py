"""Intersections of axis-parallel ellipses, vectorized over pairs: the resultant, its roots, back-substitution.

Ellipse i, centre (h_i, k_i), semi-axes (a_i, b_i), all degrees, is
``(theta - h)^2 / a^2 + (phi - k)^2 / b^2 - 1 = 0``. Read as a polynomial in theta it is
``p theta^2 + q theta + r(phi)`` with ``p = 1/a^2``, ``q = -2h/a^2`` and
``r(phi) = h^2/a^2 + (phi-k)^2/b^2 - 1``. The Sylvester resultant of two such quadratics in theta (the
determinant of the paper's matrix (3)) is

    Res(phi) = (p1 r2 - p2 r1)^2 - (p1 q2 - p2 q1) (q1 r2 - q2 r1),

a quartic in phi whose real roots are the pitches of the intersections. theta follows by
back-substitution: of the two theta roots of the better-conditioned ellipse at that phi, keep those
that also satisfy the other ellipse (residuals verified), then polish (theta, phi) with one guarded
2-D Newton step on both ellipse equations. Every pair is worked in its own normalized coordinates
(centred on the pair, divided by its largest semi-axis), so the tolerances below are relative.

Erratum (paper, Eq. (1)-(3)). Write Q_i = (theta-h_i)^2/a_i^2 + (phi-k_i)^2/b_i^2. Eq. (1) equates the
two left-hand sides, Q1 = Q2, instead of setting each to 1; its solutions form a single conic, not the
intersection of the ellipses. Matrix (3) is the Sylvester matrix of Q1 and Q2 with constant terms
``h^2/a^2 + (phi-k)^2/b^2``: they lack the ``-1``. Taken literally it eliminates theta from Q1 = 0 and
Q2 = 0, whose only real points are the two centres, so for distinct centres the quartic has no real
roots at all (e.g. centres (0,0), (10,5): roots -5 +- 10i, 5/3 +- 10/3 i). Here the ``-1`` is in r(phi).

Root finding (``solver=``), all pairs at once:
    "closed"     Ferrari's closed form in real arithmetic (the default);
    "companion"  eigenvalues of the companion matrices (batched ``np.linalg.eigvals``);
    "newton"     the paper's Newton-Raphson from several starts (`newton.newton_roots`, pure Python per
                 pair): a reference for the replication; it can miss roots.
Closed-form and companion roots are polished by guarded Newton steps on the exact polynomial.

Degenerate pairs are handled explicitly:
    * equal yaw centres (h1 == h2): p1 q2 - p2 q1 = 0 and Res = (p1 r2 - p2 r1)^2, every root double.
      We solve the equation obtained by subtracting the ellipses, p2 E1 - p1 E2 = p1 r2 - p2 r1 = 0,
      a quadratic; the two theta are mirror images about theta = h;
    * identical ellipses: infinitely many common points; the pair contributes nothing (``coincident``);
    * equal aspect ratio (a1/b1 == a2/b2): the phi^4 and phi^3 terms vanish; the remaining quadratic is
      solved in closed form and polished on the full quartic;
    * tangency: the double root is kept once (duplicates removed);
    * zero-size ellipse (a = b = 0, the saturated regime): the pose itself is the candidate if it lies
      on the other ellipse (residual <= `point_tol`), else nothing. A zero semi-axis on one axis only
      is a segment and is intersected as such (scalar code: these pairs are rare);
    * no intersection: nothing.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from numpy.typing import ArrayLike

from seres_hil.localize.newton import newton_roots

__all__ = ["SOLVERS", "resultant_coefficients", "intersect_pairs", "intersect_ellipses"]

SOLVERS = ("companion", "closed", "newton")

# Tolerances, in pair-normalized coordinates (relative to the ellipse size) unless marked deg.
_ZERO_AXIS = 1e-9  # deg; a semi-axis at or below this is zero (saturated reading)
_IMAG_TOL = 1e-3  # |Im root| below this is a real-root candidate; residuals decide (tangency)
_RES_TOL = 1e-6  # |ellipse equation| accepted as "on the ellipse" (dimensionless)
_DUP_TOL = 1e-6  # normalized distance under which two intersections are the same point
_EQUAL_H = 1e-12  # |h1 - h2| (normalized) under which yaw centres are equal
_STEP2D = 1e-5  # largest correction of the final 2-D Newton polish (normalized)
_PREFILTER = 1e-2  # candidates this far outside the pitch interval are dropped before polishing
_LOWDEG = 1e-7  # |A2| relative to |A1|,|A0| under which the phi^4, phi^3 terms are dropped


def check_solver(solver: str) -> None:
    """ValueError unless `solver` is one of `SOLVERS`."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")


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
    return np.array([A2 * A2, 2 * A2 * A1, A1 * A1 + 2 * A2 * A0 - D * C2, 2 * A1 * A0 - D * C1, A0 * A0 - D * C0])


# ============================================================================ polynomials
def _horner_vec(c: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Value and derivative of polynomials c (n, d+1) at x (n,)."""
    f = c[:, 0].copy()
    df = np.zeros_like(f)
    for i in range(1, c.shape[1]):
        df = df * x + f
        f = f * x + c[:, i]
    return f, df


def _polish_vec(c: np.ndarray, x: np.ndarray, iters: int = 2) -> np.ndarray:
    """Guarded Newton steps on roots x (n,) of polynomials c (n, d+1), elementwise.

    A step is kept only if it lowers |f|, a step of 0.1 or more is refused, and the polish stops once
    the step is at rounding level. A step below 1e-12 (relative) is taken unguarded and ends the polish:
    it can move the root by no more than that, and near a simple root it lands at rounding level. (Near
    a double root, where f is rounding noise, a step is never below about 5e-9, half the root's error or
    noise over the slope, so those stay guarded.)"""
    x = np.array(x, dtype=float)
    f, df = _horner_vec(c, x)
    act = np.nonzero((df != 0.0) & (f != 0.0))[0]
    for _ in range(iters):
        if not act.size:
            break
        xa, fa, dfa = x[act], f[act], df[act]
        step = fa / dfa
        scale = 1.0 + np.abs(xa)
        tiny = np.abs(step) <= 1e-12 * scale
        x[act[tiny]] = xa[tiny] - step[tiny]
        go = ~tiny & (np.abs(step) < 0.1)
        act, xa, fa, step = act[go], xa[go], fa[go], step[go]
        xn = xa - step
        fn, dfn = _horner_vec(c[act], xn)
        better = np.abs(fn) <= np.abs(fa)
        act, xn, fn, dfn, step = act[better], xn[better], fn[better], dfn[better], step[better]
        x[act], f[act], df[act] = xn, fn, dfn
        more = (np.abs(step) > 1e-15 * (1.0 + np.abs(xn))) & (dfn != 0.0) & (fn != 0.0)
        act = act[more]
    return x


# ============================================================================ root finders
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

    Branch for branch (biquadratic, Cardano or trigonometric resolvent,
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


# ============================================================================ pairs
def pair_setup(h1, k1, a1, b1, h2, k2, a2, b2) -> SimpleNamespace:
    """P pairs of proper ellipses (all semi-axes > 0, arrays (P,), degrees) in normalized coordinates.

    Returns a namespace of (P,) arrays: the normalization (hc, kc, s), the normalized centres and
    coefficients, the resultant ``poly`` (P, 5) (for equal yaw centres, the quadratic A(phi) with two
    leading zeros), the masks ``equal_h``, ``lowdeg`` (a quadratic resultant), ``coincident`` and
    ``feasible``, and the feasible pitch interval [lo, hi]."""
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
    poly = np.empty((h1.shape[0], 5))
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
    if equal_h.any():  # Res = A^2: solve A = 0 itself (the same roots, single, in fewer steps)
        e = np.nonzero(equal_h)[0]
        poly[e, 0] = poly[e, 1] = 0.0
        poly[e, 2], poly[e, 3], poly[e, 4] = A2[e], A1[e], A0[e]
    return SimpleNamespace(
        n=h1.shape[0],
        hc=hc,
        kc=kc,
        s=s,
        H1=H1,
        K1=K1,
        H2=H2,
        K2=K2,
        a1n=a1n,
        a2n=a2n,
        p1=p1,
        p2=p2,
        u1=u1,
        u2=u2,
        poly=poly,
        equal_h=equal_h,
        lowdeg=lowdeg,
        coincident=coincident,
        feasible=(hi >= lo - 1e-9) & ~coincident,
        lo=lo,
        hi=hi,
    )


def pair_roots(
    ps: SimpleNamespace, solver: str = "closed", n_starts: int = 8, deflate: bool = False, max_iter: int = 200
) -> tuple[np.ndarray, np.ndarray]:
    """Real roots (normalized pitches) of every pair's resultant inside its feasible interval.

    Returns (owner (n,) pair index, phi (n,)), grouped by pair. Newton options: see `newton_roots`."""
    roots = np.zeros((ps.n, 4))
    rok = np.zeros((ps.n, 4), dtype=bool)
    poly, feasible = ps.poly, ps.feasible
    if solver == "newton":
        for i in np.nonzero(feasible)[0]:
            cs = poly[i, 2:] if ps.equal_h[i] else poly[i]
            rs = newton_roots(
                cs.tolist(), float(ps.lo[i]) - 1e-6, float(ps.hi[i]) + 1e-6, n_starts, deflate, max_iter=max_iter
            )[:4]
            roots[i, : len(rs)] = rs
            rok[i, : len(rs)] = True
        own, col = np.nonzero(rok)
        phi = roots[own, col]
    else:
        quad = (ps.equal_h | ps.lowdeg) & feasible
        if quad.any():
            e = np.nonzero(quad)[0]
            roots[e, :2], rok[e, :2] = _quadratic_roots_vec(poly[e, 2], poly[e, 3], poly[e, 4])
        quart = ~(ps.equal_h | ps.lowdeg) & feasible
        if quart.any():
            e = np.nonzero(quart)[0]
            fn = _quartic_roots_companion if solver == "companion" else _quartic_roots_closed
            roots[e], rok[e] = fn(poly[e])
        own, col = np.nonzero(rok)
        phi = roots[own, col]
        near = (phi >= ps.lo[own] - _PREFILTER) & (phi <= ps.hi[own] + _PREFILTER)  # can land in range
        own, phi = own[near], phi[near]
        phi = _polish_vec(poly[own], phi)  # on the exact resultant (for equal yaw centres: A itself)
    keep = (phi >= ps.lo[own] - 1e-7) & (phi <= ps.hi[own] + 1e-7)
    return own[keep], phi[keep]


def _backsub(ps: SimpleNamespace, own: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """theta for each pitch root: verified, polished, de-duplicated points (owner, yaw, pitch degrees)."""
    # duplicate roots (double roots: tangency, mirror points) -> keep the first
    keep = np.ones(len(phi), dtype=bool)
    for lag in (1, 2, 3):
        if len(phi) > lag:
            same = (own[lag:] == own[:-lag]) & (np.abs(phi[lag:] - phi[:-lag]) <= _DUP_TOL) & keep[:-lag]
            keep[lag:] &= ~same
    own, phi = own[keep], phi[keep]
    # the two theta of the better-conditioned ellipse (j), checked on the other one (o); candidates
    # interleaved (root0+, root0-, root1+, ...)
    gH1, gK1, gH2, gK2 = ps.H1[own], ps.K1[own], ps.H2[own], ps.K2[own]
    gp1, gu1, gp2, gu2 = ps.p1[own], ps.u1[own], ps.p2[own], ps.u2[own]
    d1 = phi - gK1
    d2 = phi - gK2
    t1 = 1.0 - d1 * d1 * gu1
    t2 = 1.0 - d2 * d2 * gu2
    use1 = t1 >= t2
    tj = np.where(use1, t1, t2)
    hh = np.where(use1, gH1, gH2)
    half = np.where(use1, ps.a1n[own], ps.a2n[own]) * np.sqrt(np.maximum(tj, 0.0))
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
    # the same point reached from two roots -> keep the first
    keep = np.ones(len(own), dtype=bool)
    for lag in range(1, 8):
        if len(own) <= lag:
            break
        same = (
            (own[lag:] == own[:-lag])
            & ((th[lag:] - th[:-lag]) ** 2 + (ph[lag:] - ph[:-lag]) ** 2 <= _DUP_TOL**2)
            & keep[:-lag]
        )
        keep[lag:] &= ~same
    own, th, ph = own[keep], th[keep], ph[keep]
    return own, th * ps.s[own] + ps.hc[own], ph * ps.s[own] + ps.kc[own]


def intersect_pairs(
    h1,
    k1,
    a1,
    b1,
    h2,
    k2,
    a2,
    b2,
    *,
    solver: str = "closed",
    point_tol: float = 1e-6,
    n_starts: int = 8,
    deflate: bool = False,
    max_iter: int = 200,
):
    """Intersections of P pairs of ellipses (arrays (P,), degrees; semi-axes >= 0), all at once.

    Args:
        h1, k1, a1, b1, h2, k2, a2, b2: the two ellipses of every pair, degrees.
        solver: "closed", "companion" or "newton" (see the module docstring).
        point_tol: tolerance for a zero-size ellipse (a point) to lie on the other one.
        n_starts, deflate, max_iter: Newton solver only (`newton.newton_roots`).
    Returns:
        (owner (n,) pair index, yaw (n,), pitch (n,) degrees, coincident (P,) bool, degenerate (P,) bool),
        the points grouped by pair in pair order.
    """
    check_solver(solver)
    h1, k1, a1, b1, h2, k2, a2, b2 = (
        np.atleast_1d(np.asarray(v, dtype=float)) for v in (h1, k1, a1, b1, h2, k2, a2, b2)
    )
    a1, b1, a2, b2 = np.abs(a1), np.abs(b1), np.abs(a2), np.abs(b2)
    P = h1.shape[0]
    degen = (np.minimum(a1, b1) <= _ZERO_AXIS) | (np.minimum(a2, b2) <= _ZERO_AXIS)
    coincident = np.zeros(P, dtype=bool)
    reg = np.nonzero(~degen)[0]
    ps = pair_setup(h1[reg], k1[reg], a1[reg], b1[reg], h2[reg], k2[reg], a2[reg], b2[reg])
    own, th, ph = _backsub(ps, *pair_roots(ps, solver, n_starts, deflate, max_iter))
    coincident[reg] = ps.coincident
    own = reg[own]
    if not degen.any():
        return own, th, ph, coincident, degen
    xo, xt, xp = [own], [th], [ph]
    for i in np.nonzero(degen)[0]:
        pts, co = _intersect_degenerate((h1[i], k1[i], a1[i], b1[i]), (h2[i], k2[i], a2[i], b2[i]), point_tol)
        coincident[i] = co
        if pts:
            xo.append(np.full(len(pts), i))
            xt.append(np.array([q[0] for q in pts]))
            xp.append(np.array([q[1] for q in pts]))
    own, th, ph = np.concatenate(xo), np.concatenate(xt), np.concatenate(xp)
    order = np.argsort(own, kind="stable")
    return own[order], th[order], ph[order], coincident, degen


def intersect_ellipses(
    e1: ArrayLike,
    e2: ArrayLike,
    *,
    solver: str = "closed",
    point_tol: float = 1e-6,
    n_starts: int = 8,
    deflate: bool = False,
    max_iter: int = 200,
) -> np.ndarray:
    """Real intersection points of two axis-parallel ellipses (`intersect_pairs` with one pair).

    Args:
        e1, e2: (h, k, a, b): centre yaw/pitch and semi-axes, degrees.
        solver, point_tol, n_starts, deflate, max_iter: as `intersect_pairs`.
    Returns:
        (M, 2) (yaw, pitch) degrees, M in 0..4. Identical ellipses give M = 0.
    """
    (h1, k1, a1, b1), (h2, k2, a2, b2) = (np.asarray(e, dtype=float).ravel() for e in (e1, e2))
    _, th, ph, _, _ = intersect_pairs(
        h1,
        k1,
        a1,
        b1,
        h2,
        k2,
        a2,
        b2,
        solver=solver,
        point_tol=point_tol,
        n_starts=n_starts,
        deflate=deflate,
        max_iter=max_iter,
    )
    return np.stack([th, ph], axis=1).reshape(-1, 2)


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
        if _on_ellipse(x, y, h1, k1, a1, b1, point_tol) and _on_ellipse(x, y, h2, k2, a2, b2, point_tol):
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
