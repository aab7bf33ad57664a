"""Frequency weightings for ride comfort, evaluated in the frequency domain.

One implementation, shared by the analysis of measurements and the vehicle model:

- ISO 8041-1 / EN 12299 weightings ``Wb``, ``Wc``, ``Wd``, ``Wk`` as the product of the
  high-pass, low-pass, acceleration–velocity transition and upward-step stages
  (ISO 8041-1:2017): ``W = Hh·Hl·Ht·Hs`` with ``s = j2πf``.
- Sperling's vertical weighting ``B_z(f)`` and the spectral ride index
  ``Wz = [2·10⁴ ∫ B_z² S_a df]^0.15`` (S_a in (m/s²)²/Hz).

Weighting in the frequency domain, ``a_w² = ∫ |W(f)|² S_a(f) df``, is exact for a PSD pipeline
(a bilinear digital filter at a low sample rate is not, near fs/2).

All functions are pure and NumPy-shaped: ``f`` may be any array shape; ``psd`` is one-sided
density in (m/s²)²/Hz along the last axis (or ``axis``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "WEIGHTINGS",
    "WeightingStages",
    "weighting_response",
    "weighting_gain",
    "weighted_rms_from_psd",
    "sperling_bz_gain",
    "sperling_wz_from_psd",
    "sperling_wz_total",
    "comfort_index_nmvz",
]

_Q12 = 1.0 / math.sqrt(2.0)


@dataclass(frozen=True)
class WeightingStages:
    """Parameters of one ISO 8041 weighting (frequencies in Hz; ``inf`` removes a stage)."""

    f1: float
    f2: float
    f3: float
    f4: float
    q4: float
    f5: float
    q5: float
    f6: float
    q6: float
    k: float


# ISO 8041-1 table (its form; Wb as EN 12299 writes it, K = 1.024 ≡ ISO 2631-4's
# K = 0.4 with the (ω5/ω6)² factor folded in).
WEIGHTINGS: dict[str, WeightingStages] = {
    "Wb": WeightingStages(0.4, 100.0, 16.0, 16.0, 0.55, 2.5, 0.90, 4.0, 0.95, 1.024),
    "Wc": WeightingStages(0.4, 100.0, 8.0, 8.0, 0.63, math.inf, 1.0, math.inf, 1.0, 1.0),
    "Wd": WeightingStages(0.4, 100.0, 2.0, 2.0, 0.63, math.inf, 1.0, math.inf, 1.0, 1.0),
    "Wk": WeightingStages(0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91, 1.0),
}


def _stages(name: str) -> WeightingStages:
    try:
        return WEIGHTINGS[name]
    except KeyError:
        raise ValueError(f"unknown frequency weighting {name!r}; known: {', '.join(WEIGHTINGS)}") from None


def weighting_response(f: np.ndarray | float, name: str) -> np.ndarray:
    """Complex frequency response W(j2πf) of weighting ``name`` (``"Wb"``, ``"Wc"``, ``"Wd"``,
    ``"Wk"``). At f = 0 the response is 0 (the high-pass stage)."""
    p = _stages(name)
    f = np.asarray(f, dtype=float)
    s = 2j * np.pi * f
    with np.errstate(divide="ignore", invalid="ignore"):
        w1 = 2 * np.pi * p.f1
        inv_s = np.where(s == 0, np.inf, 1.0 / np.where(s == 0, 1.0, s))
        hh = 1.0 / (1.0 + w1 / _Q12 * inv_s + (w1 * inv_s) ** 2)
        hh = np.where(f == 0, 0.0, hh)
    w2 = 2 * np.pi * p.f2
    hl = 1.0 / (1.0 + s / (_Q12 * w2) + (s / w2) ** 2)
    w3, w4 = 2 * np.pi * p.f3, 2 * np.pi * p.f4
    ht = p.k * (1.0 + s / w3) / (1.0 + s / (p.q4 * w4) + (s / w4) ** 2)
    if math.isinf(p.f5):
        hs = np.ones_like(s)
    else:
        w5, w6 = 2 * np.pi * p.f5, 2 * np.pi * p.f6
        hs = (1.0 + s / (p.q5 * w5) + (s / w5) ** 2) / (1.0 + s / (p.q6 * w6) + (s / w6) ** 2) * (w5 / w6) ** 2
    return hh * hl * ht * hs


def weighting_gain(f: np.ndarray | float, name: str) -> np.ndarray:
    """|W(f)| of weighting ``name``; e.g. ``weighting_gain(4.0, "Wb") ≈ 0.889``."""
    return np.abs(weighting_response(f, name))


def _check_psd(f: np.ndarray, psd: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(f, dtype=float)
    psd = np.asarray(psd, dtype=float)
    if f.ndim != 1 or f.size < 2:
        raise ValueError("frequency axis must be 1-D with at least 2 values")
    if psd.shape[axis] != f.size:
        raise ValueError(f"psd has {psd.shape[axis]} values along axis {axis}, frequency axis has {f.size}")
    if np.any(np.diff(f) <= 0):
        raise ValueError("frequencies must be strictly increasing")
    return f, psd


def _integrate(y: np.ndarray, f: np.ndarray, axis: int) -> np.ndarray:
    return np.trapezoid(y, f, axis=axis)


def weighted_rms_from_psd(f: np.ndarray, psd: np.ndarray, name: str | None = "Wb", *, axis: int = -1) -> np.ndarray:
    """r.m.s. √∫|W(f)|² S(f) df of a one-sided PSD (trapezoidal rule on the given grid).

    ``name=None`` gives the unweighted r.m.s. (Parseval). Limit the band by slicing ``f``.
    """
    f, psd = _check_psd(f, psd, axis)
    if name is None:
        w2 = np.ones_like(f)
    else:
        w2 = weighting_gain(f, name) ** 2
    shape = [1] * psd.ndim
    shape[axis] = f.size
    return np.sqrt(_integrate(psd * w2.reshape(shape), f, axis))


def sperling_bz_gain(f: np.ndarray | float) -> np.ndarray:
    """Sperling's vertical weighting B_z(f) (the ride index's spectral form)."""
    f = np.asarray(f, dtype=float)
    num = 1.911 * f**2 + (0.25 * f**2) ** 2
    den = (1.0 - 0.277 * f**2) ** 2 + (1.563 * f - 0.0368 * f**3) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 0.588 * np.sqrt(num / den)
    return np.where(f == 0, 0.0, out)


def sperling_wz_from_psd(f: np.ndarray, psd: np.ndarray, *, axis: int = -1) -> np.ndarray:
    """Spectral Sperling ride index Wz = [2·10⁴ ∫ B_z² S_a df]^0.15, S_a in (m/s²)²/Hz."""
    f, psd = _check_psd(f, psd, axis)
    shape = [1] * psd.ndim
    shape[axis] = f.size
    integral = _integrate(psd * (sperling_bz_gain(f) ** 2).reshape(shape), f, axis)
    return (2.0e4 * np.maximum(integral, 0.0)) ** 0.15


def sperling_wz_total(wz: np.ndarray, *, axis: int = -1) -> np.ndarray:
    """Combine band or single-frequency indices: Wz_total = (Σ Wzᵢ¹⁰)^(1/10)."""
    wz = np.asarray(wz, dtype=float)
    return np.sum(wz**10, axis=axis) ** 0.1


def comfort_index_nmvz(a_wb_rms: np.ndarray | float) -> np.ndarray:
    """Vertical ride comfort index of the mean comfort (simplified) method, N_MVZ = 6·a_Wb.

    EN 12299 defines N_MV = 6·√((a_XP95^Wd)² + (a_YP95^Wd)² + (a_ZP95^Wb)²) with a_P95 the
    95th percentile of 5-s r.m.s. values; its vertical part is the index the thesis's authors
    use as "ride comfort index N_MVZ" (M. Dumitriu, D.I. Stănică, Appl. Sci. 2021, 11(9), 3953).
    For the stationary random response of a linear model the Wb-weighted r.m.s. replaces
    a_ZP95 (an inference: a P95 of a stationary Gaussian process is a fixed multiple of its
    r.m.s., so ratios of the index are ratios of a_Wb either way).
    """
    return 6.0 * np.asarray(a_wb_rms, dtype=float)
