"""PNG calibration report (matplotlib, Agg backend).

Rows: (1) each axis's measured means with ±σ error bars and every fitted family (chosen one bold), plus
the noise model over the measured sample σ; (2) residuals of each family per axis, and a fit table;
(3, with a raster) the measured raster, the 1D-only model's error at every raster offset, and the raster
model's error (on the held-out sweep when given, otherwise its checkerboard cross-validation).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .fit import CalibrationResult, evaluate, oblique_mask  # noqa: E402
from .points import PointSet  # noqa: E402
from .raster import checkerboard_errors  # noqa: E402

_COLORS = {"paper": "tab:red", "gengauss": "tab:blue", "lambert": "tab:green"}


def make_report(
    result: CalibrationResult,
    path: str | Path,
    holdout: PointSet | None = None,
    title: str | None = None,
) -> Path:
    """Write the report PNG to ``path`` and return the path."""
    path = Path(path)
    fig = report_figure(result, holdout, title)
    fig.savefig(path, format="png", bbox_inches="tight")
    plt.close(fig)
    return path


def report_figure(result: CalibrationResult, holdout: PointSet | None = None, title: str | None = None) -> Any:
    """The report as a matplotlib figure (see the module docstring); the caller closes it.

    The legends of the sweep and residual panels sit above their axes, between the title and the plot, so
    they cover neither the data nor the tick labels."""
    model = result.model
    has_raster = model.raster is not None and "raster" in result.points
    nrows = 3 if has_raster else 2
    fig = plt.figure(figsize=(16, 4.6 * nrows), dpi=90)
    gs = fig.add_gridspec(nrows, 3, height_ratios=[1.3, 1.0] + ([1.3] if has_raster else []), hspace=0.5, wspace=0.25)

    for col, name in enumerate(("yaw", "pitch")):
        af = result.axes[name]
        ax = fig.add_subplot(gs[0, col])
        ax.errorbar(af.x, af.y, yerr=af.sigma, fmt="o", ms=3, color="k", ecolor="0.5", lw=0.8, label="measured mean ±σ")
        xs = np.linspace(af.x.min(), af.x.max(), 600)
        for fam, cand in af.candidates.items():
            chosen = fam == af.chosen
            ax.plot(
                xs,
                cand.curve(xs),
                color=_COLORS.get(fam),
                lw=2.4 if chosen else 1.0,
                alpha=1.0 if chosen else 0.8,
                label=f"{fam}{' (chosen)' if chosen else ''}: rms {cand.rms_counts:.2f}, AIC {cand.aic:.0f}",
            )
        ax.axhline(model.floor_counts, color="0.4", ls=":", lw=1, label=f"out of range <= {model.floor_counts:.1f}")
        ax.axhline(
            af.curve.saturation_counts,
            color="0.4",
            ls="--",
            lw=1,
            label=f"saturation >= {af.curve.saturation_counts:.1f}",
        )
        w = model.out_of_range_deg[col]
        for s in (-1, 1):
            ax.axvline(af.curve.center_deg + s * w, color="tab:purple", lw=0.8, ls="-.")
        ax.set_title(f"{name} sweep (out-of-range width {w:.1f}°)", fontsize=11, pad=54)
        ax.set_ylim(top=1.12 * float(max(af.y.max(), af.curve.saturation_counts)))
        ax.set_xlabel(f"{name} offset (deg)")
        ax.set_ylabel("ADC counts")
        ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.03), ncol=2, frameon=False)

        rx = fig.add_subplot(gs[1, col])
        for fam, cand in af.candidates.items():
            chosen = fam == af.chosen
            res = af.y - cand.curve(af.x)
            if chosen:
                rx.errorbar(
                    af.x, res, yerr=af.sigma, fmt="o", ms=3, color=_COLORS.get(fam), lw=0.8, label=f"{fam} (chosen)"
                )
            else:
                rx.plot(af.x, res, "-", color=_COLORS.get(fam), lw=0.9, alpha=0.7, label=fam)
        rx.axhline(0, color="k", lw=0.6)
        lim = max(4.0 * float(np.median(af.sigma)), 3.0 * af.best.rms_counts, 1.0)
        rx.set_ylim(-lim, lim)
        rx.set_title(f"{name} residuals (measured − fit)", pad=26)
        rx.set_xlabel(f"{name} offset (deg)")
        rx.set_ylabel("counts")
        rx.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.03), ncol=3, frameon=False)

    # noise model
    nx = fig.add_subplot(gs[0, 2])
    allp = PointSet.concat(list(result.points.values()))
    rep = allp.n >= 2
    nx.plot(allp.mean[rep], np.sqrt(allp.var[rep]), ".", ms=2, color="0.5", label="sample σ of repeats")
    cs = np.linspace(0, max(float(allp.mean.max()), 1.0), 300)
    nx.plot(
        cs, model.sigma(cs), "r-", lw=2, label=f"model: s0={result.noise.s0_counts:.2f}, k={result.noise.k_counts:.4f}"
    )
    nx.set_xlabel("mean reading (counts)")
    nx.set_ylabel("σ of one reading (counts)")
    nx.set_title("noise model")
    nx.legend(fontsize=7)

    # fit table
    tx = fig.add_subplot(gs[1, 2])
    tx.axis("off")
    lines = ["family      axis   rms     AIC       BIC"]
    for name in ("yaw", "pitch"):
        for fam, c in result.axes[name].candidates.items():
            mark = "*" if fam == result.axes[name].chosen else " "
            lines.append(f"{mark}{fam:10s} {name:5s} {c.rms_counts:6.3f} {c.aic:9.1f} {c.bic:9.1f}")
    st = result.stats
    lines.append("")
    lines.append(f"floor {model.floor_counts:.2f}  saturation {model.saturation_counts:.1f} counts")
    lines.append(f"out-of-range widths a={model.out_of_range_deg[0]:.2f}°  b={model.out_of_range_deg[1]:.2f}°")
    if st.get("raster_1d_rms_counts") is not None:
        lines.append(
            f"raster: 1D-only rms {st['raster_1d_rms_counts']:.2f}, map CV rms {st.get('raster_cv_rms_counts') or float('nan'):.2f}"
        )
    tx.text(0.0, 1.0, "\n".join(lines), family="monospace", fontsize=9, va="top")

    if has_raster:
        _raster_row(fig, gs, result, holdout)

    fig.suptitle(title or "SeReS detector calibration", fontsize=13, y=1.0)
    return fig


def _raster_row(fig, gs, result: CalibrationResult, holdout: PointSet | None) -> None:
    model = result.model
    r = result.points["raster"]
    ax = fig.add_subplot(gs[2, 0])
    tc = ax.tripcolor(r.dyaw, r.dpitch, r.mean, shading="gouraud", cmap="viridis")
    fig.colorbar(tc, ax=ax, label="counts")
    ax.set_title("raster: measured mean brightness")
    ax.set_xlabel("yaw offset (deg)")
    ax.set_ylabel("pitch offset (deg)")
    ax.set_aspect("equal")

    if holdout is not None and len(holdout):
        pts, label = holdout, "held-out"
        e2 = holdout.mean - model.brightness(holdout.dyaw, holdout.dpitch)
    else:
        pts, label = r, "checkerboard CV"
        e2 = checkerboard_errors(r.dyaw, r.dpitch, r.mean - model.brightness_1d(r.dyaw, r.dpitch))
    e1 = pts.mean - model.brightness_1d(pts.dyaw, pts.dpitch)
    lim = max(float(np.nanmax(np.abs(e1))), 1.0)
    obl = oblique_mask(pts.dyaw, pts.dpitch)
    label1 = label if holdout is not None and len(holdout) else "on the raster points"
    for col, (err, what, lab) in enumerate(((e1, "1D-only model", label1), (e2, "raster model", label)), start=1):
        a = fig.add_subplot(gs[2, col])
        ok = np.isfinite(err)
        tc = a.tripcolor(pts.dyaw[ok], pts.dpitch[ok], err[ok], shading="gouraud", cmap="RdBu_r", vmin=-lim, vmax=lim)
        fig.colorbar(tc, ax=a, label="measured − model (counts)")
        rms = float(np.sqrt(np.nanmean(err**2)))
        ro = float(np.sqrt(np.nanmean(err[obl & ok] ** 2))) if (obl & ok).any() else float("nan")
        a.set_title(f"{what} error, {lab}\nrms {rms:.2f}, oblique (|offsets|≥10°) rms {ro:.2f} counts", fontsize=10)
        a.set_xlabel("yaw offset (deg)")
        a.set_aspect("equal")
        for s in (-1, 1):
            a.plot([-50, 50], [s * 10, s * 10], color="0.6", lw=0.5)
            a.plot([s * 10, s * 10], [-50, 50], color="0.6", lw=0.5)
    if holdout is not None and len(holdout):
        ev = evaluate(model, holdout)
        fig.text(
            0.70,
            0.005,
            f"held-out: rms per reading {ev['rms_counts']:.2f} counts = {ev['ratio']:.2f} × model σ",
            fontsize=9,
        )
