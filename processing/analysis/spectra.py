"""Spectra and peaks of acceleration (pure, NumPy-shaped).

Conventions (Welch 1967; Bendat & Piersol, Random Data): one-sided PSD in (m/s²)²/Hz by Welch's method with a Hann
window and 50 % overlap, so that r.m.s.² = ∫ S df; peaks by quadratic interpolation on the log
PSD of the three bins around the maximum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.fft

from processing.analysis.dsp import hann_periodic

#: Equivalent noise bandwidth of the Hann window in bins (B_e = 1.5 Δf; Harris 1978, "On the use of windows for harmonic analysis").
HANN_ENBW_BINS = 1.5


def rms(x, axis=None) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return np.sqrt(np.mean(x * x, axis=axis))


_WINDOWS: dict[int, tuple[np.ndarray, float]] = {}


def _hann(n: int) -> tuple[np.ndarray, float]:
    w = _WINDOWS.get(n)
    if w is None:
        win = hann_periodic(n)  # periodic Hann, as scipy.signal.welch uses (bit for bit: test_dsp.py)
        w = _WINDOWS[n] = (win, float(np.sum(win * win)))
        if len(_WINDOWS) > 8:
            _WINDOWS.pop(next(iter(_WINDOWS)))
    return w


def _segment_spectra(x2: np.ndarray, fs: float, df_hz: float, fmax_hz: float | None):
    """The Welch segments' spectra of every row of ``x2`` (rows × n samples): segments of
    1/df_hz seconds at 50 % overlap, constant detrend, periodic Hann, one batched real FFT.
    Returns the kept frequencies, X (rows, segments, kept bins), the window's Σw² and the bin
    below which a one-sided density is doubled (all but DC, and Nyquist for an even segment when
    kept): what :func:`welch_psd`, :func:`welch_psd_many` and :func:`welch_csd_matrix` share."""
    nperseg = int(round(fs / df_hz))
    if x2.shape[1] < nperseg:
        raise ValueError(f"{x2.shape[1]} samples are fewer than one Welch segment ({nperseg} for Δf = {df_hz:g} Hz)")
    step = nperseg - nperseg // 2
    seg = np.lib.stride_tricks.sliding_window_view(x2, nperseg, axis=1)[:, ::step]  # (rows, nseg, nperseg)
    win, s2 = _hann(nperseg)
    nfreq = nperseg // 2 + 1
    f = np.arange(nfreq) * (fs / nperseg)
    keep = nfreq if fmax_hz is None else int(np.searchsorted(f, fmax_hz, side="right"))
    d = seg - seg.mean(axis=2, keepdims=True)
    d *= win
    X = scipy.fft.rfft(d, axis=2)[:, :, :keep]
    last = keep if (nperseg % 2 or keep < nfreq) else keep - 1
    return f[:keep], X, s2, last


def welch_psd(x, fs: float, df_hz: float = 0.1, fmax_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD with segments of 1/df_hz seconds (Hann, 50 % overlap, constant detrend per
    segment), optionally cut at fmax: numerically what ``scipy.signal.welch(x, fs, 'hann',
    nperseg, nperseg // 2, detrend='constant', scaling='density')`` gives, computed with one
    batched real FFT of the segments (about 5× faster for 20-s sequences)."""
    f, X, s2, last = _segment_spectra(np.asarray(x, dtype=np.float64)[None, :], fs, df_hz, fmax_hz)
    p = np.mean(X[0].real**2 + X[0].imag**2, axis=0) / (fs * s2)
    p[1:last] *= 2.0
    return f, p


def welch_psd_many(x, fs: float, df_hz: float = 0.1, fmax_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`welch_psd` of every row of ``x`` (n_sequences × n samples) at once: one batched
    real FFT of all the rows' segments. Row i of the result is what ``welch_psd(x[i], ...)``
    gives, to rounding: the same operations on the same segments (tests/processing/analysis/
    test_batched_spectra.py compares them)."""
    f, X, s2, last = _segment_spectra(np.atleast_2d(np.asarray(x, dtype=np.float64)), fs, df_hz, fmax_hz)
    p = np.mean(X.real**2 + X.imag**2, axis=1) / (fs * s2)
    p[:, 1:last] *= 2.0
    return f, p


def welch_csd_matrix(x, fs: float, df_hz: float = 0.1, fmax_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cross-spectral density matrix of the rows of ``x`` (n_channels × n samples), Welch
    exactly as :func:`welch_psd` (Hann, 50 % overlap, constant detrend): G[k, i, j] =
    one-sided E[X_i X_j*] in (m/s²)²/Hz, so that G[k, i, i] is channel i's PSD."""
    f, X, s2, last = _segment_spectra(np.atleast_2d(np.asarray(x, dtype=np.float64)), fs, df_hz, fmax_hz)
    G = np.einsum("isk,jsk->kij", X, X.conj()) / (X.shape[1] * fs * s2)
    G[1:last] *= 2.0
    return f, G


def amplitude_spectrum(psd, df_hz: float, enbw_bins: float = HANN_ENBW_BINS) -> np.ndarray:
    """Amplitude (m/s², peak) of the sine that would give each bin's PSD value:
    A = √(2 S B_e) with B_e the window's noise bandwidth (Hann: 1.5 Δf). Reads sines off a
    spectrum; for broad-band content the PSD is the meaningful quantity."""
    return np.sqrt(2.0 * np.asarray(psd, dtype=np.float64) * enbw_bins * df_hz)


def highpass_power_gain(f, corner_hz: float | None) -> np.ndarray:
    """|H|² of a first-order high-pass with −3 dB corner ``corner_hz`` (None/0: no filter)."""
    f = np.asarray(f, dtype=np.float64)
    if not corner_hz:
        return np.ones_like(f)
    r = (f / corner_hz) ** 2
    return r / (1.0 + r)


def chain_power_gain(f, corners_hz, max_correction: float = 10.0) -> np.ndarray:
    """|H_chain(f)|² of first-order high-passes in series (AC coupling, sensor roll-off),
    floored at 1/``max_correction`` so that dividing by it never amplifies by more than that
    (near DC the correction would blow up noise)."""
    g = np.ones_like(np.asarray(f, dtype=np.float64))
    for fc in corners_hz:
        g = g * highpass_power_gain(f, fc)
    return np.maximum(g, 1.0 / max_correction)


@dataclass(frozen=True)
class Peak:
    frequency_hz: float
    psd: float  # interpolated peak density, (m/s²)²/Hz
    prominence_db: float  # dB over the higher of the minima either side of it in the band: a confidence
    at_edge: bool  # the maximum is on the band's edge: not a resonance peak inside the band
    damping_ratio: float | None = None  # half-power (f2 − f1)/(2 f_n), None where unreliable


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
    zeta = None if at_edge else half_power_damping(f, psd, k, height, freq, band)
    return Peak(float(freq), float(height), float(prominence), bool(at_edge), zeta)


def half_power_damping(f, psd, k: int, height: float, f_peak: float, band, *, max_zeta: float = 0.1,
                       min_width_bins: float = 3.0) -> float | None:
    """Half-power damping ratio ζ ≈ (f₂ − f₁)/(2 f_n) of the peak at bin ``k``.

    f₁, f₂ are where the PSD falls to half the (interpolated) peak, linearly interpolated
    between bins, searched inside ``band``. None where it is not reliable: a crossing outside
    the band, a width under ``min_width_bins`` bins (twice the Hann window's 1.5 Δf: beyond it
    the resolution bias passes −8 %, Bendat & Piersol), or ζ > ``max_zeta`` (the formula needs light damping,
    Bendat & Piersol; the heavily damped bounce usually lands here).
    """
    half = 0.5 * height
    lo = int(np.searchsorted(f, band[0], side="left"))
    hi = int(np.searchsorted(f, band[1], side="right")) - 1
    i = k
    while i > lo and psd[i] > half:
        i -= 1
    j = k
    while j < hi and psd[j] > half:
        j += 1
    if psd[i] > half or psd[j] > half or i == k or j == k:
        return None
    f1 = f[i] + (half - psd[i]) / (psd[i + 1] - psd[i]) * (f[i + 1] - f[i])
    f2 = f[j - 1] + (psd[j - 1] - half) / (psd[j - 1] - psd[j]) * (f[j] - f[j - 1])
    df = f[1] - f[0]
    if f2 - f1 < min_width_bins * df or f_peak <= 0:
        return None
    zeta = (f2 - f1) / (2.0 * f_peak)
    return float(zeta) if math.isfinite(zeta) and zeta <= max_zeta else None
