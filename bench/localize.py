"""Speed of the localization core (seres_hil.grid, seres_hil.localize).

    python bench/localize.py            human-readable lines, with the targets
    python bench/localize.py --json     one JSON object

Targets (marked ok / MISSED): eim_batch_per_s, bayes24_update_us, evaluate_trials_per_s. Every other key
is a figure, printed without a verdict (issue 13 retired the targets of eim_speedup_vs_newton,
eim_triangle_us and bayes400_ratio_to_floor: no user waits on them).

Keys (best of several timeit repeats, one process, one core):
    eim_triangle_us          one EIM triangle through the scalar API (`eim`, which runs the batched code with
                             T = 1), readings -> estimate, over triangles of noisy readings of beacons
                             anywhere in the workspace; eim_triangle_companion_us with the companion solver,
                             eim_newton_triangle_us with the paper's Newton (the reference, 8 starts)
    eim_speedup_vs_newton    root finding for all the workload's ellipse pairs at once (the step the solvers
                             differ in): a vectorized Newton / the closed form + polish as EIM runs it.
                             "Equal accuracy": the Newton configuration is the fastest of NEWTON_LADDER
                             (starts x iterations) that finds the same real roots (1e-9) as the closed form
                             on every pair; the ladder is printed (eim_newton_ladder)
    eim_newton_reference_us_per_pair
                             the paper-literal Newton (`localize.newton`, pure Python, 8 starts) per pair
    eim_closed_quadratic_us_per_pair, eim_closed_quartic_us_per_pair
                             the closed form's cost per pair on the pairs that reduce to a quadratic (equal yaw
                             centres; eim_closed_quadratic_pairs of them) and on the true quartics
    eim_batch_per_s          triangles per second through eim_batch (vectorized closed form)
    eim_lsq_batch_per_s      noisy triangles per second through eim_lsq_batch (Levenberg-Marquardt, batched)
    eim_flat_geometry_median_deg, eim_flat_geometry_p90_deg, eim_flat_geometry_max_deg
                             what EIM's flat offsets cost: exact readings of an ideal lobe as the pan/tilt
                             detector sees them (`calibration.geometry.detector_offsets`), beacons seen by
                             the whole triangle; the error of the closed-form intersection (clustering
                             iterated, which is exact on flat ellipses); eim_lsq_detector_p90_deg and
                             eim_lsq_flat_p90_deg: eim-lsq on the same readings with each geometry
    bayes24_update_us        one ring-likelihood Bayes update (likelihood + multiply + normalize), 24 x 24
    bayes400_ratio_to_floor  the same update on 400 x 400 (0.25 deg cells) divided by the time numpy
                             takes for one multiply-and-sum ``np.sum(a * b)`` over 400 x 400 float64
    evaluate_trials_per_s    four-sample Bayes trials per second, batched: simulate noisy readings,
                             filter, take the peak cells
The model is an analytic lobe (45 x 36 deg range, like the paper's sensor, with differently shaped
yaw and pitch curves) unless --model is given. Timings on a shared machine fluctuate: rerun.
"""

from __future__ import annotations

import argparse
import json
import sys
import timeit
from pathlib import Path

import numpy as np

# Run as a script, this file's directory comes first on sys.path, and bench/calibration.py would shadow the
# ``calibration`` package the localizers import: drop that entry before importing.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from seres_hil.grid import Grid  # noqa: E402
from seres_hil.localize import (  # noqa: E402
    EIM_TRIANGLE_CELLS,
    PAPER_PLAN_CELLS,
    bayes_batch,
    bayes_update,
    eim_batch,
    forward_likelihood,
    plan_poses_deg,
    ring_likelihood,
)
from seres_hil.localize import ellipse as E  # noqa: E402
from seres_hil.localize import eim_lsq_batch, ellipses_from_readings  # noqa: E402
from seres_hil.localize.eim import eim  # noqa: E402

TARGETS = {
    "eim_batch_per_s": (">=", 1e5),
    "bayes24_update_us": ("<=", 50.0),
    "evaluate_trials_per_s": (">=", 2000.0),
}


class LobeModel:
    """Analytic lobe: counts = base + peak * max(0, f), f = 1 - (dy/ay)^2 - (|dp|/ap)^pe.

    With pe != 2 the pitch curve differs in shape from the yaw curve, so the EIM aspect ratio a/b
    varies with brightness as for a real detector and the resultants are true quartics."""

    def __init__(self, ay=45.0, ap=36.0, pe=1.5, base=2.0, peak=600.0, floor=6.0, sat_frac=0.98):
        self.ay, self.ap, self.pe, self.base, self.peak = ay, ap, pe, base, peak
        self.floor_counts = floor
        self.saturation_counts = base + sat_frac * peak
        self.adc_max = 1023

    def brightness(self, dyaw_deg, dpitch_deg):
        f = 1.0 - (np.asarray(dyaw_deg) / self.ay) ** 2 - np.abs(np.asarray(dpitch_deg) / self.ap) ** self.pe
        return self.base + self.peak * np.maximum(f, 0.0)

    def sigma(self, counts):
        return 1.0 + 0.01 * np.asarray(counts, dtype=float)

    def offsets(self, counts):
        c = np.asarray(counts, dtype=float)
        g = 1.0 - np.clip((c - self.base) / self.peak, 0.0, 1.0)
        oor = c <= self.floor_counts
        sat = c >= self.saturation_counts
        a = np.where(oor, 1.0, np.where(sat, 0.0, np.sqrt(g)))
        b = np.where(oor, 1.0, np.where(sat, 0.0, g ** (1.0 / self.pe)))
        return self.ay * a, self.ap * b, oor


def best(fn, number: int, repeat: int = 7) -> float:
    """Best time of one call, seconds."""
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number


#: Newton configurations tried for the equal-accuracy baseline: (starting guesses, iterations per start).
#: From one start up: how many a workload needs is what the rule finds out (before 2026-12-13 the ladder began
#: at 8 starts, which overstated the speed-up about fourfold: on this workload 2 starts find every root).
NEWTON_LADDER = ((1, 25), (2, 25), (2, 50), (3, 25), (4, 25), (4, 50), (6, 25), (8, 25), (8, 50), (8, 200),
                 (12, 25), (16, 25), (16, 50), (24, 25))


def eim_workload(model, rng, n: int = 300) -> tuple[np.ndarray, list[np.ndarray]]:
    """Triangle readings as a trial sees them: beacons anywhere in the workspace, noisy ADC counts."""
    poses = plan_poses_deg(EIM_TRIANGLE_CELLS, Grid())
    src = rng.uniform(-50.0, 46.0, (n, 2))
    mu = model.brightness(src[:, None, 0] - poses[None, :, 0], src[:, None, 1] - poses[None, :, 1])
    counts = np.clip(np.round(mu + model.sigma(mu) * rng.standard_normal(mu.shape)), 0, model.adc_max)
    return poses, list(counts)


def pairs_of(model, poses, counts) -> "object":
    """Every proper ellipse pair of the given triangles that reaches root finding, as `ellipse.pair_setup`."""
    T = len(counts)
    h, k, a, b, _ = ellipses_from_readings(np.broadcast_to(poses, (T, 3, 2)), np.array(counts), model)
    i, j = np.array([0, 0, 1]), np.array([1, 2, 2])
    args = [v[:, c].ravel() for c in (i, j) for v in (h, k, a, b)]
    proper = np.minimum.reduce([np.abs(v) for v in (args[2], args[3], args[6], args[7])]) > E._ZERO_AXIS
    ps = E.pair_setup(*(v[proper] for v in args))
    keep = np.nonzero(ps.feasible)[0]
    return E.pair_setup(*(v[proper][keep] for v in args))


def batch_roots_newton(pa, n_starts: int, max_iter: int,
                       tol: float = 1e-13) -> tuple[np.ndarray, np.ndarray]:
    """(pair index, root): Newton from ``n_starts`` guesses over each feasible interval, all starts at once,
    with the rules of the paper-literal reference (``newton.newton_roots``): the same polynomial (the
    quadratic of an equal-yaw pair; leading coefficients below 1e-14 of the largest dropped), the same
    stops; converged or failed starts leave the active set. ``pa``: an `ellipse.pair_setup`."""
    c = pa.poly.copy()  # for equal yaw centres the quadratic itself, with two leading zeros
    big = np.abs(c).max(axis=1, keepdims=True)
    lead = np.cumprod(np.abs(c[:, :3]) <= 1e-14 * big, axis=1).astype(bool)  # leading ~0, up to 3 of them
    c[:, :3][lead] = 0.0
    degree = 4 - lead.sum(axis=1)
    width = pa.hi - pa.lo + 2e-6
    x = ((pa.lo - 1e-6)[:, None] + width[:, None] * (np.arange(n_starts) + 0.5) / n_starts).ravel()
    own = np.repeat(np.arange(pa.n), n_starts)
    cs, ftol, deg = c[own], 1e-15 * big[own, 0], degree[own]
    found = np.full(x.shape, np.nan)
    act = np.arange(x.size)
    for _ in range(max_iter):
        xa, ca = x[act], cs[act]
        f, df = E._horner_vec(ca, xa)
        small = np.abs(f) <= ftol[act] * (1.0 + np.abs(xa)) ** deg[act]  # |f| at rounding level: x is a root
        flat = ~small & (df == 0.0)
        xn = xa - f / np.where(df != 0.0, df, 1.0)
        stepped = ~small & ~flat & (np.abs(xa - xn) <= tol * (1.0 + np.abs(xn)))  # so small: xn is the root
        good = small | stepped
        bad = flat | (~good & (np.abs(xn) > 1e6))
        x[act] = np.where(small, xa, xn)
        found[act[good]] = x[act[good]]
        act = act[~(good | bad)]
        if not act.size:
            break
    ok = ~np.isnan(found)
    own, phi = own[ok], found[ok]
    keep = (phi >= pa.lo[own] - 1e-7) & (phi <= pa.hi[own] + 1e-7)
    own, phi = own[keep], phi[keep]
    order = np.lexsort((phi, own))
    own, phi = own[order], phi[order]
    first = np.ones(len(own), dtype=bool)  # one root per cluster of starts that found it
    first[1:] = ~((own[1:] == own[:-1]) & (np.abs(phi[1:] - phi[:-1]) <= 1e-9 * (1.0 + np.abs(phi[:-1]))))
    return own[first], phi[first]


def mismatches_to(ref: list[list[float]], got: list[list[float]]) -> int:
    """Pairs whose real roots differ (count, or any root by more than 1e-9)."""
    return sum(len(g) != len(r) or any(abs(x - y) > 1e-9 for x, y in zip(sorted(g), sorted(r)))
               for g, r in zip(got, ref))


def _per_pair(own: np.ndarray, phi: np.ndarray, n: int) -> list[list[float]]:
    out: list[list[float]] = [[] for _ in range(n)]
    for o, x in zip(own.tolist(), phi.tolist()):
        out[o].append(x)
    return [sorted(r) for r in out]


def bench_eim(model, rng) -> dict:
    poses, counts = eim_workload(model, rng)
    ps = pairs_of(model, poses, counts)
    n = ps.n

    ref = _per_pair(*E.pair_roots(ps, "closed"), n)
    t_closed = best(lambda: E.pair_roots(ps, "closed"), 10, 5)
    quad = ps.equal_h | ps.lowdeg
    t_kind = {name: best(lambda m=m: E.pair_roots(_subset(ps, m), "closed"), 10, 5) / max(int(m.sum()), 1) * 1e6
              for name, m in (("quad", quad), ("quart", ~quad))}
    ladder = []
    for ns, mi in NEWTON_LADDER:
        miss = mismatches_to(ref, _per_pair(*batch_roots_newton(ps, ns, mi), n))
        ladder.append({"n_starts": ns, "max_iter": mi, "mismatched_pairs": miss,
                       "roots_us_per_pair": round(best(lambda ns=ns, mi=mi: batch_roots_newton(ps, ns, mi), 3, 5)
                                                  / n * 1e6, 3)})
    equal = [c for c in ladder if c["mismatched_pairs"] == 0]
    base = min(equal or ladder, key=lambda c: (c["mismatched_pairs"], c["roots_us_per_pair"]))
    t_ref = best(lambda: E.pair_roots(ps, "newton", 8, False, 200), 1, 3)
    few = counts[:60]
    t_tri = best(lambda: [eim(poses, c, model) for c in few], 1, 5) / len(few)
    t_comp = best(lambda: [eim(poses, c, model, solver="companion") for c in few], 1, 5) / len(few)
    t_newton = best(lambda: [eim(poses, c, model, solver="newton") for c in few], 1, 3) / len(few)
    out = {
        "eim_triangle_us": t_tri * 1e6,
        "eim_triangle_companion_us": t_comp * 1e6,
        "eim_newton_triangle_us": t_newton * 1e6,
        "eim_speedup_vs_newton": base["roots_us_per_pair"] * 1e-6 * n / t_closed,
        "eim_closed_roots_us_per_pair": t_closed / n * 1e6,
        "eim_closed_quadratic_pairs": int(quad.sum()),
        "eim_closed_quadratic_us_per_pair": t_kind["quad"],
        "eim_closed_quartic_us_per_pair": t_kind["quart"],
        "eim_newton_roots_us_per_pair": base["roots_us_per_pair"],
        "eim_newton_equal_accuracy": bool(equal),
        "eim_newton_n_starts": base["n_starts"],
        "eim_newton_max_iter": base["max_iter"],
        "eim_newton_reference_us_per_pair": t_ref / n * 1e6,
        "eim_newton_reference_mismatched_pairs": mismatches_to(ref, _per_pair(*E.pair_roots(ps, "newton"), n)),
        "eim_pairs": n,
        "eim_newton_ladder": ladder,
    }

    # batched: T triangles from random sources (exact ellipses, random aspect ratios)
    T = 20000
    s = rng.uniform(-30, 30, (T, 2))
    h = np.broadcast_to(poses[:, 0], (T, 3)).copy()
    k = np.broadcast_to(poses[:, 1], (T, 3)).copy()
    asp = rng.uniform(0.8, 1.5, (T, 3))
    b = np.hypot((s[:, None, 0] - h) / asp, s[:, None, 1] - k)
    a = asp * b
    eim_batch(h[:100], k[:100], a[:100], b[:100])
    out["eim_batch_per_s"] = T / best(lambda: eim_batch(h, k, a, b), 1, 5)
    T2 = 2000
    noisy = (h[:T2], k[:T2], a[:T2] * rng.uniform(0.9, 1.1, (T2, 3)), b[:T2] * rng.uniform(0.9, 1.1, (T2, 3)))
    out["eim_lsq_batch_per_s"] = T2 / best(lambda: eim_lsq_batch(*noisy), 1, 3)
    return out


def _subset(ps, mask: np.ndarray):
    """The pairs of a pair setup selected by mask (every (P,) array indexed)."""
    from types import SimpleNamespace

    idx = np.nonzero(mask)[0]
    d = {key: (v[idx] if isinstance(v, np.ndarray) else v) for key, v in vars(ps).items()}
    d["n"] = len(idx)
    return SimpleNamespace(**d)


def bench_geometry(rng) -> dict:
    """What EIM's flat offsets cost when the detector sees the beacon in its own (pan/tilt) frame."""
    from calibration.geometry import detector_offsets
    from seres_hil.localize import eim_batch as batch

    poses = plan_poses_deg(EIM_TRIANGLE_CELLS, Grid())
    T = 4000
    src = rng.uniform(-50.0, 50.0, (T, 2))
    dy, dp = detector_offsets(poses[None, :, 0], poses[None, :, 1], src[:, None, 0], src[:, None, 1])
    asp = 45.0 / 36.0  # ideal lobe, the paper's ranges: a / b = 45 / 36 at every brightness
    b = np.hypot(dy / asp, dp)
    a = asp * b
    seen = (b <= 36.0).all(axis=1) & (b > 1.0).all(axis=1)  # in range of all three, not saturated
    h = np.broadcast_to(poses[:, 0], (T, 3))[seen]
    k = np.broadcast_to(poses[:, 1], (T, 3))[seen]
    a, b, src = a[seen], b[seen], src[seen]
    r = batch(h, k, a, b, rounds=None)
    err = np.hypot(*(r.estimate_deg[r.ok] - src[r.ok]).T)
    out = {"eim_flat_geometry_trials": int(seen.sum()), "eim_flat_geometry_ok": float(r.ok.mean()),
           "eim_flat_geometry_median_deg": float(np.median(err)), "eim_flat_geometry_p90_deg": float(np.percentile(err, 90)),
           "eim_flat_geometry_max_deg": float(err.max())}
    for g in ("detector", "flat"):
        lr = eim_lsq_batch(h, k, a, b, geometry=g)
        e = np.hypot(*(lr.estimate_deg - src).T)
        out[f"eim_lsq_{g}_median_deg"] = float(np.median(e))
        out[f"eim_lsq_{g}_p90_deg"] = float(np.percentile(e, 90))
    return out


def bench_bayes(model, rng) -> dict:
    out = {}
    g = Grid()
    pose = np.array(g.cell_to_deg(14, 14))
    c_in = float(model.brightness(8.4, 4.2))
    bel = np.full(g.shape, 1.0 / g.n_cells)

    def upd24():
        bayes_update(bel, ring_likelihood(g, pose, c_in, model), out=bel)

    def upd24f():
        bayes_update(bel, forward_likelihood(g, pose, c_in, model), out=bel)

    out["bayes24_update_us"] = best(upd24, 2000) * 1e6
    out["bayes24_forward_update_us"] = best(upd24f, 1000) * 1e6

    g4 = Grid.covering(100.0, 0.25)
    x = rng.random(g4.shape)
    y = rng.random(g4.shape)
    floor = best(lambda: np.sum(x * y), 100)
    bel4 = np.full(g4.shape, 1.0 / g4.n_cells)
    buf = np.empty(g4.shape, dtype=np.float32)
    out["floor400_us"] = floor * 1e6
    for name, c in (("ring", c_in), ("valley", 1.0), ("peak", model.saturation_counts + 5.0)):
        def upd400(c=c):
            bayes_update(bel4, ring_likelihood(g4, pose, c, model, out=buf), out=bel4)
        t = best(upd400, 50)
        key = "bayes400_ratio_to_floor" if name == "ring" else f"bayes400_{name}_ratio_to_floor"
        out[key] = t / floor
        if name == "ring":
            out["bayes400_update_us"] = t * 1e6
    return out


def bench_evaluate(model, rng) -> dict:
    g = Grid()
    plan = plan_poses_deg(PAPER_PLAN_CELLS, g)
    T = 4000
    src = rng.uniform(-50.0, 46.0, (T, 2))

    def trials():
        mu = model.brightness(src[:, None, 0] - plan[None, :, 0], src[:, None, 1] - plan[None, :, 1])
        c = np.clip(np.round(mu + model.sigma(mu) * rng.standard_normal(mu.shape)), 0, model.adc_max)
        return bayes_batch(plan, c, model, grid=g).peak_cell

    t = best(trials, 1, 5)
    peaks = trials()
    true = np.stack(g.deg_to_cell(src[:, 0], src[:, 1]), axis=1)
    return {"evaluate_trials_per_s": T / t,
            "evaluate_median_cell_error": float(np.median(np.max(np.abs(peaks - true), axis=1)))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--model", help="calibration model file (default: analytic lobe)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.model:
        from calibration import load_model  # type: ignore[attr-defined]

        model = load_model(args.model)
    else:
        model = LobeModel()
    rng = np.random.default_rng(args.seed)
    res: dict = {}
    res.update(bench_eim(model, rng))
    res.update(bench_geometry(rng))
    res.update(bench_bayes(model, rng))
    res.update(bench_evaluate(model, rng))
    if args.json:
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in res.items()}))
        return 0
    for k, v in res.items():
        if not isinstance(v, (int, float)):
            print(f"{k:36s} {json.dumps(v)}")
            continue
        tgt = TARGETS.get(k)
        mark = ""
        if tgt:
            op, lim = tgt
            ok = v <= lim if op == "<=" else v >= lim
            mark = f"   target {op} {lim:g}  {'ok' if ok else 'MISSED'}"
        print(f"{k:36s} {v:14.4g}{mark}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
