"""PNG report of a model set: the family over distance (matplotlib, Agg backend).

Panels: (1, 2) the yaw and the pitch curve of every calibration distance, with that distance's measured
sweep means; (3) the on-axis signal against distance on log-log axes, the measured peaks and the fitted
dependence (with the inverse square through the reference for comparison); (4) the lobes normalized to
their peaks (does the shape change with distance?).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def make_set_report(
    model_set: Any, results: dict[float, Any] | None, path: str | Path, title: str | None = None
) -> Path:
    """Write the report PNG; ``results`` maps distance (cm) to its `CalibrationResult` (for the data points),
    or None for the curves alone."""
    path = Path(path)
    fig, axes = plt.subplots(2, 2, figsize=(14, 10), dpi=90)
    cmap = plt.get_cmap("viridis")
    K = len(model_set.models)
    for col, name in enumerate(("yaw", "pitch")):
        ax = axes[0, col]
        for k, (d, m) in enumerate(zip(model_set.distances_cm, model_set.models, strict=True)):
            c = cmap(k / max(K - 1, 1))
            x = np.linspace(-50, 50, 400)
            ax.plot(x, m.axis(name)(x), color=c, lw=2, label=f"{d:g} cm ({m.axis(name).family})")
            if results and d in results:
                af = results[d].axes[name]
                ax.plot(af.x, af.y, "o", ms=2.5, color=c, alpha=0.6)
        ax.set_xlabel(f"{name} offset, deg")
        ax.set_ylabel("mean reading, counts")
        ax.set_title(f"{name} curve per distance (dots: sweep means)")
        ax.legend(fontsize=8)
    ax = axes[1, 0]
    d = model_set.distances_cm
    r = np.exp(np.linspace(np.log(d[0] / 1.3), np.log(d[-1] * 1.3), 200))
    ax.loglog(d, model_set.peaks_counts, "ko", label="measured peak above floor")
    ax.loglog(
        r,
        model_set.amplitude(r),
        "b-",
        label=f"fit: exponent {model_set.exponent():.2f} at 30 cm, rel. sd {model_set.amp_rel_sd:.3f}",
    )
    ref = float(model_set.amplitude(30.0))
    ax.loglog(r, ref * (30.0 / r) ** 2, "0.5", ls=":", label="inverse square through the 30 cm fit")
    ax.set_xlabel("distance, cm")
    ax.set_ylabel("on-axis signal, counts")
    ax.set_title("peak brightness against distance")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    x = np.linspace(-50, 50, 400)
    S = model_set.shapes(x, np.zeros_like(x))
    for k, dk in enumerate(d):
        ax.plot(x, S[k], color=cmap(k / max(K - 1, 1)), lw=1.5, label=f"{dk:g} cm")
    ax.set_xlabel("yaw offset, deg (pitch 0)")
    ax.set_ylabel("brightness / peak")
    ax.set_title("normalized lobes (the shape the set interpolates)")
    ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
    return path
