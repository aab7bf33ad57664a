"""Figures of the model command (``carbody model ... --plot FILE.png``): the only module of the
model that imports matplotlib, lazily, so the maths never depends on plotting."""

from __future__ import annotations

import numpy as np

from .. import AnalysisError


def plot_series(path: str, x: np.ndarray, series: dict[str, np.ndarray], xlabel: str, ylabel: str, title: str, *, logy: bool) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise AnalysisError("--plot needs matplotlib (pip install 'matplotlib>=3.8')") from None
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, y in series.items():
        ax.plot(x, y, label=label)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    try:
        fig.savefig(path, dpi=120, bbox_inches="tight")
    except OSError as exc:
        raise AnalysisError(f"cannot write plot {path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
