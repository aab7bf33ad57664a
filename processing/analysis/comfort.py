"""Ride comfort of vertical carbody acceleration (EN 12299:2009 vertical parts, Sperling).

Formulas from EN 12299:2009 (mean and continuous comfort) and Sperling's ride index; the weightings themselves are :mod:`processing.analysis.weighting`
(shared with the vehicle model):

- a_ZP: r.m.s. of Wb-weighted vertical floor acceleration over 5 s.
- Continuous comfort C_Cz(t): the running 5-s r.m.s. of Wb-weighted vertical acceleration
  (here evaluated every ``step_s``, default 1 s, with the window inside one sequence).
- Mean comfort, standard method, vertical part only: N_MVZ = 6·a_ZP95, a_ZP95 the 95th
  percentile of the 60 consecutive 5-s values of a 5-minute zone. With only the vertical axis
  measured this is what can be reported (N_MV also needs a_XP95 and a_YP95).
- Sperling Wz, spectral form, from the PSD.

Weighting is done in the frequency domain (exact for the PSD pipeline; a bilinear digital
filter is not, near fs/2): one real FFT of the sequence, multiplied by |Wb(f)| (and by the
measurement-chain correction when asked), transformed back with only the bins up to
``fmax_hz`` — which is at once an exact band-limited resampling to 2·fmax_hz, so the running
r.m.s. costs little at any sample rate. The FFT treats the sequence as periodic: the first
and last second of a sequence carry a little of each other's content through the 0.4 Hz
high-pass of Wb (a known, small edge effect; sequences are 20 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from processing.analysis.weighting import sperling_wz_from_psd, weighting_gain

#: EN 12299 window of a_ZP and C_Cz (s), and the mean-comfort zone (s), 60 windows.
WINDOW_S = 5.0
ZONE_S = 300.0


def sequence_spectrum(x, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(f, X): the real FFT of the whole sequence, mean removed (one per sequence, shared by
    the band-limited r.m.s. and the Wb weighting)."""
    x = np.asarray(x, dtype=np.float64)
    X = scipy.fft.rfft(x - x.mean())
    return np.arange(len(X)) * (fs / len(x)), X


def sequence_spectrum_many(x, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sequence_spectrum` of every row of ``x`` (n_sequences × n samples): one batched
    real FFT; row i of X is ``sequence_spectrum(x[i], fs)[1]``, to rounding."""
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    X = scipy.fft.rfft(x - x.mean(axis=1, keepdims=True), axis=1)
    return np.arange(X.shape[1]) * (fs / x.shape[1]), X


def band_rms(f, X, n: int, band_hz, power_correction=None) -> float:
    """r.m.s. of the sequence's content in ``band_hz`` (an ideal band-pass, by Parseval on its
    FFT ``X`` of ``n`` samples), divided by the chain's gain when ``power_correction`` is given."""
    sel = (f >= band_hz[0]) & (f <= band_hz[1]) & (f > 0)
    p = X[sel].real ** 2 + X[sel].imag ** 2
    if power_correction is not None:
        p = p / power_correction(f[sel])
    w = np.where((n % 2 == 0) & (np.flatnonzero(sel) == len(X) - 1), 1.0, 2.0)  # Nyquist bin once
    return float(np.sqrt(np.sum(w * p)) / n)


def wb_weighted(x, fs: float, *, fmax_hz: float = 250.0, power_correction=None, spectrum=None) -> tuple[np.ndarray, float]:
    """Wb-weighted acceleration of ``x`` (m/s²), resampled to ``2·fmax_hz`` (or kept at fs
    if that is lower). ``power_correction(f) -> |H_chain|²`` divides the spectrum by the chain's
    gain (its magnitude: r.m.s. needs no phase). ``spectrum``: :func:`sequence_spectrum` of x,
    if already computed. Returns (weighted samples, their rate)."""
    n = len(x)
    f, X = spectrum if spectrum is not None else sequence_spectrum(x, fs)
    keep = len(X) if fmax_hz * 2 >= fs else int(np.searchsorted(f, fmax_hz, side="right"))
    Xk = X[:keep] * _wb_gain(f, keep)
    if power_correction is not None:
        Xk = Xk / np.sqrt(power_correction(f[:keep]))
    if keep == len(X):
        return scipy.fft.irfft(Xk, n=n), fs
    m = 2 * (keep - 1)
    # irfft of the first `keep` bins at length m: the same signal at rate m/n·fs (scaled by m/n).
    return scipy.fft.irfft(Xk, n=m) * (m / n), fs * m / n


_GAINS: dict[tuple[int, float], np.ndarray] = {}


def _wb_gain(f: np.ndarray, keep: int) -> np.ndarray:
    """|Wb| on the first ``keep`` bins of grid ``f`` (cached: every sequence has the same grid)."""
    key = (keep, float(f[1]) if len(f) > 1 else 0.0)
    g = _GAINS.get(key)
    if g is None:
        if len(_GAINS) > 8:
            _GAINS.clear()
        g = _GAINS[key] = weighting_gain(f[:keep], "Wb")
    return g


def running_rms(y, fs: float, window_s: float = WINDOW_S, step_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """r.m.s. over windows of ``window_s`` every ``step_s`` (windows wholly inside ``y``).
    Returns (window start offsets in s, r.m.s.)."""
    y = np.asarray(y, dtype=np.float64)
    nw = int(round(window_s * fs))
    if nw <= 0 or len(y) < nw:
        return np.zeros(0), np.zeros(0)
    c = np.concatenate([[0.0], np.cumsum(y * y)])
    starts = np.arange(0, len(y) - nw + 1, max(1, int(round(step_s * fs))))
    ms = (c[starts + nw] - c[starts]) / nw
    return starts / fs, np.sqrt(np.maximum(ms, 0.0))


def n_mvz(a_zp_values) -> tuple[float, float]:
    """(a_ZP95, N_MVZ = 6·a_ZP95) of one zone's 5-s Wb r.m.s. values (m/s²)."""
    a = np.asarray(a_zp_values, dtype=np.float64)
    if a.size == 0:
        return float("nan"), float("nan")
    p95 = float(np.percentile(a, 95))
    return p95, 6.0 * p95


def comfort_scale(n: float) -> str:
    """EN 12299 mean-comfort scale (N < 1 very comfortable … N ≥ 5 very uncomfortable)."""
    if not np.isfinite(n):
        return ""
    for limit, word in ((1, "very comfortable"), (2, "comfortable"), (4, "medium"), (5, "uncomfortable")):
        if n < limit:
            return word
    return "very uncomfortable"


def sperling_wz(f, psd) -> float:
    """Spectral Sperling ride index Wz of a PSD in (m/s²)²/Hz (DC bin excluded)."""
    f = np.asarray(f)
    psd = np.asarray(psd)
    if len(f) < 3:
        return float("nan")
    return float(sperling_wz_from_psd(f[1:], psd[1:]))


@dataclass(frozen=True)
class ComfortZone:
    """One 5-minute mean-comfort zone (EN 12299 standard method, vertical part)."""

    index: int
    start_time_ns: int
    start_utc: str
    windows: int  # 5-s values in the zone (60 when complete)
    speed_kmh: float | None  # mean of its sequences' speeds, where known
    a_zp95_ms2: float
    n_mvz: float
    complete: bool
    excluded_windows: int = 0  # 5-s values of flagged sequences (standstill, clipping, settling, marker) left out

    def to_json(self) -> dict:
        return {"index": self.index, "start_utc": self.start_utc, "windows": self.windows, "speed_kmh": self.speed_kmh,
                "a_zp95_ms2": self.a_zp95_ms2, "n_mvz": self.n_mvz, "complete": self.complete,
                "scale": comfort_scale(self.n_mvz), "excluded_windows": self.excluded_windows}
