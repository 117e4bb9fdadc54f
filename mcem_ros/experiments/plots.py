"""Learning curves: mean over seeds with a shaded band (+-1 sd, or +-1 standard error) (Agg)."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mcem_ros.experiments.results import RunResult
from mcem_ros.experiments.tables import curves


def plot_curves(results: Sequence[RunResult], column: str, path: str, labels: dict[str, str],
                title: str, ylabel: str, methods: Sequence[str] | None = None,
                xlabel: str = "EM iteration", dpi: int = 80, gain: bool = False,
                band: str = "sd") -> str | None:
    """Write one PNG of ``column`` vs iteration per method; None if no method has the column.

    ``gain``: plot each seed's change from its first evaluated value (paired over methods);
    ``band``: 'sd' (spread over seeds) or 'se' (standard error of the mean).
    """
    if band not in ("sd", "se"):
        raise ValueError(f"band must be 'sd' or 'se', got {band!r}")
    import matplotlib  # matplotlib: only when plots are drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when plots are drawn

    cur = curves(results, column)
    keys = [k for k in (methods or list(cur)) if k in cur]
    if not keys:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for key in keys:
        its, vals = cur[key]
        if gain:
            vals = vals - vals[:, :1]
        mean = vals.mean(axis=0)
        sd = vals.std(axis=0, ddof=1) if vals.shape[0] > 1 else np.zeros_like(mean)
        if band == "se":
            sd = sd / np.sqrt(vals.shape[0])
        line, = ax.plot(its, mean, label=f"{labels.get(key, key)} (n={vals.shape[0]})", lw=1.6)
        ax.fill_between(its, mean - sd, mean + sd, color=line.get_color(), alpha=0.15, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
