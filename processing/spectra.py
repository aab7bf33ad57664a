"""Spectra and peaks of acceleration (pure, NumPy-shaped).

Conventions (domain-facts.md §4): one-sided PSD in (m/s²)²/Hz by Welch's method with a Hann
window and 50 % overlap, so that r.m.s.² = ∫ S df; peaks by quadratic interpolation on the log
PSD of the three bins around the maximum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal


def rms(x, axis=None) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return np.sqrt(np.mean(x * x, axis=axis))


def welch_psd(x, fs: float, df_hz: float = 0.1, fmax_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD with segments of 1/df_hz seconds (Hann, 50 % overlap), optionally cut at fmax."""
    x = np.asarray(x, dtype=np.float64)
    nperseg = int(round(fs / df_hz))
    if len(x) < nperseg:
        raise ValueError(f"{len(x)} samples are fewer than one Welch segment ({nperseg} for Δf = {df_hz:g} Hz)")
    f, p = signal.welch(x, fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2, detrend="constant", scaling="density")
    if fmax_hz is not None:
        keep = f <= fmax_hz
        f, p = f[keep], p[keep]
    return f, p


@dataclass(frozen=True)
class Peak:
    frequency_hz: float
    psd: float  # interpolated peak density, (m/s²)²/Hz
    prominence_db: float  # dB over the higher of the minima either side of it in the band: a confidence
    at_edge: bool  # the maximum is on the band's edge: not a resonance peak inside the band


def find_peak(f: np.ndarray, psd: np.ndarray, band: tuple[float, float], fit_halfwidth_hz: float = 0.0) -> Peak | None:
    """The highest peak of ``psd`` inside ``band``, located by a parabola on log10(psd).

    With ``fit_halfwidth_hz`` at most one bin, the parabola goes through the three bins around
    the maximum (the classic interpolation). A wider half-width fits the parabola by least
    squares to the bins within it: for a broad, heavily damped peak (bounce, ζ ≈ 0.1–0.2) on a
    noisy 20-s PSD that averages out the bin-to-bin scatter that moves a 3-bin estimate.
    """
    lo, hi = band
    idx = np.flatnonzero((f >= lo) & (f <= hi))
    if len(idx) < 3:
        return None
    seg = psd[idx]
    if not np.all(np.isfinite(seg)) or np.max(seg) <= 0:
        return None
    k = idx[int(np.argmax(seg))]
    at_edge = k == idx[0] or k == idx[-1]
    df = f[1] - f[0]
    freq, height = f[k], psd[k]
    half = max(1, int(round(fit_halfwidth_hz / df)))
    win = np.arange(max(k - half, 0), min(k + half, len(f) - 1) + 1)
    if len(win) >= 3 and np.all(psd[win] > 0) and not at_edge:
        x = (f[win] - f[k]) / df
        c2, c1, c0 = np.polyfit(x, np.log10(psd[win]), 2)
        if c2 < 0:
            p = -c1 / (2 * c2)
            if abs(p) <= half:
                freq = f[k] + p * df
                height = 10 ** (c0 - c1 * c1 / (4 * c2))
    floor = max(max(np.min(psd[idx[0]:k + 1]), np.min(psd[k:idx[-1] + 1])), 1e-300)
    prominence = 10 * np.log10(height / floor)
    return Peak(float(freq), float(height), float(prominence), bool(at_edge))
