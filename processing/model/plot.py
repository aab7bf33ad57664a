"""Figures of the model command (``carbody model ... --plot FILE.png``): the only module of the
model that imports matplotlib, lazily, so the maths never depends on plotting."""

from __future__ import annotations

import numpy as np

from processing import AnalysisError


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise AnalysisError("--plot needs matplotlib (pip install 'matplotlib>=3.8')") from None
    return plt


def _save(fig, plt, path: str) -> None:
    try:
        fig.savefig(path, dpi=120, bbox_inches="tight")
    except OSError as exc:
        raise AnalysisError(f"cannot write plot {path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)


def plot_bars_study(path: str, st, unit: str) -> None:
    """Three panels against the bar parameter: bending frequency, r.m.s. and comfort index
    (one line per speed; dotted: the car without bars)."""
    plt = _pyplot()
    x = np.where(np.isinf(st.values), np.nan, st.values)
    finite = x[np.isfinite(x)]
    logx = finite.size > 1 and finite.min() > 0 and finite.max() / finite.min() > 50
    if np.any(np.isinf(st.values)) and finite.size:
        x = np.where(np.isinf(st.values), finite.max() * (10 if logx else 1.5), st.values)  # inf drawn at the right
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    axes[0].plot(x, st.bending_hz, "o-", color="k")
    axes[0].axhline(st.baseline_bending_hz, color="k", ls=":", label="without bars")
    axes[0].set_ylabel("carbody bending (Hz)")
    for j, vk in enumerate(st.speeds_kmh):
        line, = axes[1].plot(x, st.rms[:, j], "o-", label=f"{vk:g} km/h")
        axes[1].axhline(st.baseline_rms[j], color=line.get_color(), ls=":")
        axes[2].plot(x, st.comfort[:, j], "o-", color=line.get_color(), label=f"{vk:g} km/h")
        axes[2].axhline(st.baseline_comfort[j], color=line.get_color(), ls=":")
    axes[1].set_ylabel(f"r.m.s. at x = {st.point_m:g} m (m/s²)")
    axes[2].set_ylabel("comfort index N_MVZ = 6·a_Wb")
    for ax in axes:
        ax.set_xlabel(f"bars.{st.param} ({unit})" + (" (inf at right)" if np.any(np.isinf(st.values)) else ""))
        if logx:
            ax.set_xscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"anti-bending bars ({st.bars}) against bars.{st.param}; dotted: without bars", fontsize=10)
    _save(fig, plt, path)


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
