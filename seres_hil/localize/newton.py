"""The paper's root finding, kept as a reference: Newton-Raphson on the resultant from several starts.

Payne et al. found the real roots of each pair's quartic the way a graphing calculator would: plain
Newton-Raphson from guesses spread over the feasible pitch interval, one root at a time, pure Python
floats. EIM's default solver is the closed form in `ellipse` (every real root, vectorized); this one
is ``solver="newton"`` there, for the replication (bench/replicate.py compares the two on the paper's
trials) and for bench/localize.py's figures. It can miss roots: two close roots attracting the same
guesses, or a guess that wanders off.
"""

from __future__ import annotations

__all__ = ["newton_roots"]


def _horner(c: list[float], x: float) -> tuple[float, float]:
    """Value and derivative of the polynomial c (highest power first) at x."""
    f = c[0]
    df = 0.0
    for ci in c[1:]:
        df = df * x + f
        f = f * x + ci
    return f, df


def newton_roots(
    coef: list[float],
    lo: float,
    hi: float,
    n_starts: int = 8,
    deflate: bool = False,
    tol: float = 1e-13,
    max_iter: int = 200,
) -> list[float]:
    """Paper-style real root search: plain Newton-Raphson from `n_starts` guesses over [lo, hi].

    Args:
        coef: polynomial coefficients, highest power first (leading ~0 terms are dropped).
        lo, hi: the interval the guesses are spread over (midpoints of n_starts equal parts).
        n_starts: starting guesses.
        deflate: divide each found root out (synthetic division) before the next search, and re-polish
            it on the original polynomial.
        tol: relative step at which a start has converged.
        max_iter: iterations per start before it gives up.
    Returns:
        The distinct roots found (relative distance > 1e-9), unsorted and unfiltered by [lo, hi].
    """

    def newton(cs: list[float], x: float) -> float | None:
        # stop on a small step, or on |f| at rounding level (a double root, e.g. tangency, where
        # rounding leaves a tiny positive minimum that real Newton circles around)
        ftol = 1e-15 * max(abs(v) for v in cs)
        for _ in range(max_iter):
            f, df = _horner(cs, x)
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
