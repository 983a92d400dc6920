"""The report of ``seres-hil evaluate``: the statistics per method, the text table and the error plot.

What each statistic means is in the docstring of ``seres_hil.evaluate`` (4. Report). Errors in degrees and
in cells (the Chebyshev distance of cell indices).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .evaluate_readings import Simulation
from .grid import Grid
from .trials import EIM_METHODS


def score(sim: Simulation, est: dict[str, dict[str, np.ndarray]], grid: Grid) -> dict[str, dict[str, Any]]:
    """The summary statistics per method (see ``seres_hil.evaluate``'s docstring, 4. Report)."""
    true_cell = np.stack(grid.deg_to_cell(sim.sources[:, 0], sim.sources[:, 1]), axis=-1)
    out = {}
    for name, e in est.items():
        ok = e["ok"]
        err_deg = np.hypot(*(e["estimate"] - sim.sources).T)
        err_cells = np.abs(np.asarray(e["cell"]) - true_cell).max(axis=-1)
        d, c = err_deg[ok], err_cells[ok]
        n = max(len(d), 1)
        out[name] = {
            "median_deg": float(np.median(d)) if len(d) else None,
            "p90_deg": float(np.percentile(d, 90)) if len(d) else None,
            "median_cells": float(np.median(c)) if len(c) else None,
            "within_1_cell": float((c <= 1).sum() / n) if len(c) else 0.0,
            "within_2_cells": float((c <= 2).sum() / n) if len(c) else 0.0,
            "p90_cells": float(np.percentile(c, 90)) if len(c) else None,
            "insufficient": float(1.0 - ok.mean()),
            "trials": int(len(ok)),
        }
        if name in EIM_METHODS or not ok.all():  # over all trials, an insufficient (or tied) one a miss
            out[name].update(_all_trials(np.where(ok, err_deg, np.inf), np.where(ok, err_cells, np.inf)))
        if "ties" in e:
            out[name]["peak_ties_median"] = float(np.median(e["ties"]))
            out[name]["tied_fraction"] = float((e["ties"] > 1).mean())
        e["err_deg"] = err_deg
        e["err_cells"] = err_cells
    return out


def _all_trials(err_deg: np.ndarray, err_cells: np.ndarray) -> dict[str, float | None]:
    """The ``*_all`` statistics: misses are infinite errors; a quantile that lands on one is None."""

    def q(v, pct):
        x = float(np.percentile(np.minimum(v, 1e300), pct))  # interpolating towards a miss is a miss too
        return x if x < 1e299 else None

    return {
        "median_deg_all": q(err_deg, 50),
        "p90_deg_all": q(err_deg, 90),
        "median_cells_all": q(err_cells, 50),
        "p90_cells_all": q(err_cells, 90),
        "within_1_cell_all": float((err_cells <= 1).mean()),
        "within_2_cells_all": float((err_cells <= 2).mean()),
    }


def plot(sim: Simulation, est: dict[str, dict[str, np.ndarray]], path: str, title: str) -> None:
    """Error against the beacon's position: one square panel per method on a grid (at most three per row),
    colour = error of the estimate in degrees; every marker is in the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    names = list(est)
    cols = min(3, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.2 * cols + 1.4, 4.2 * rows + 1.0), squeeze=False, layout="constrained"
    )
    sc = None
    for ax in axes.ravel()[len(names) :]:
        ax.set_visible(False)
    for ax, name in zip(axes.ravel(), names, strict=False):  # the grid may have spare panels
        e = est[name]
        ok = e["ok"]
        sc = ax.scatter(
            sim.sources[ok, 0],
            sim.sources[ok, 1],
            c=np.clip(e["err_deg"][ok], 0, 20),
            s=7,
            cmap="viridis",
            vmin=0,
            vmax=20,
        )
        if (~ok).any():
            ax.scatter(sim.sources[~ok, 0], sim.sources[~ok, 1], marker="x", c="red", s=10, lw=0.8)
        poses = e.get("poses_shown", sim.poses_cmd)
        ax.plot(*np.asarray(poses).T, "w^", mec="k", ms=8)
        plan = e.get("plan_label", "paper plan")
        ax.set_title(f"{name} ({plan})", fontsize=10)
        ax.set_xlim(-52, 52)
        ax.set_ylim(-52, 52)
        ax.set_xticks(range(-50, 51, 25))
        ax.set_yticks(range(-50, 51, 25))
        ax.set_xlabel("beacon yaw (deg)")
        ax.set_ylabel("beacon pitch (deg)")
        ax.set_aspect("equal")
    handles = [
        Line2D([], [], ls="", marker="o", mfc="tab:green", mec="none", ms=5, label="beacon (colour: error, deg)"),
        Line2D([], [], ls="", marker="x", c="red", ms=6, label="no estimate (insufficient / not-found)"),
        Line2D(
            [],
            [],
            ls="",
            marker="^",
            mfc="w",
            mec="k",
            ms=8,
            label="sample poses (adaptive: the first one; the rest are chosen per trial)",
        ),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    if sc is not None:
        fig.colorbar(sc, ax=axes, label="error (deg, clipped at 20)", shrink=0.85)
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def score_no_beacon(est: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    """With no beacon in view: the fraction of trials in which each fixed-plan method names no cell (a
    grid method always names one: its not_found_rate is 0)."""
    return {
        name: {"trials": int(len(e["ok"])), "not_found_rate": float(1.0 - np.mean(e["ok"]))} for name, e in est.items()
    }


def format_table(res: dict) -> str:
    lines = [
        f"{res['preset']}: {res['trials']} trials, plan {res['plan']}, {res['samples']} samples per pose",
        f"{'method':14s} {'median°':>8s} {'p90°':>7s} {'med cells':>9s} {'≤1 cell':>8s} {'≤2 cells':>8s} "
        f"{'insuff.':>8s}",
    ]
    for n, s in res["methods"].items():

        def f(v, fmt):
            return format(v, fmt) if v is not None else "—"

        if "median_deg" not in s:  # no beacon: what each method said
            lines.append(
                f"{n:14s} not-found in {s['not_found_rate']:.0%} of {s['trials']} trials with no beacon in view"
            )
            continue
        note = ""
        if n == "adaptive":
            note = (
                f"  readings mean {s['readings_mean']:.1f} (p90 {s['readings_p90']:.0f}), p90 {f(s['p90_cells'], '.0f')} "
                f"cells, 90% region covers the truth in {s['credible90_coverage']:.0%}"
            )
        if "median_deg_all" in s:  # EIM over all trials, an insufficient one a miss
            note = (
                f"  all trials: median {f(s['median_deg_all'], '.1f')}°, p90 {f(s['p90_cells_all'], '.0f')} cells, "
                f"≤1 cell {s['within_1_cell_all']:.2f}, ≤2 cells {s['within_2_cells_all']:.2f}"
            )
        if "peak_ties_median" in s:
            note = f"  peak ties: median {s['peak_ties_median']:.0f} cells, {s['tied_fraction']:.0%} of trials tied"
        lines.append(
            f"{n:14s} {f(s['median_deg'], '8.1f')} {f(s['p90_deg'], '7.1f')} {f(s['median_cells'], '9.1f')} "
            f"{s['within_1_cell']:8.2f} {s['within_2_cells']:8.2f} {s['insufficient']:8.2f}{note}"
        )
    return "\n".join(lines)
