"""Small signal-processing pieces in NumPy (and ``scipy.special``, which ``scipy.fft`` imports
anyway), each equal to the ``scipy.signal`` / ``scipy.stats`` function it stands for, so that
``carbody analyse`` need not import those packages: with SciPy 1.17 ``scipy.signal`` costs
0.5–0.75 s of start-up and ``scipy.stats`` about 0.5 s (their docstrings are parsed at import;
measured with ``python -X importtime``, issue 25). tests/processing/analysis/test_dsp.py
compares each with the SciPy function it replaces.

References: the periodic Hann window and Welch's method (Welch 1967; Harris 1978); Kaiser's
window design formulas (Oppenheim & Schafer, Discrete-Time Signal Processing, 3rd ed., §7.6);
the windowed-sinc low-pass (ibid., §7.5).
"""

from __future__ import annotations

import math

import numpy as np


def hann_periodic(n: int) -> np.ndarray:
    """The periodic ("DFT-even") Hann window of ``n`` points, as ``scipy.signal.get_window('hann',
    n)`` (the window ``scipy.signal.welch`` uses): computed the same way (scipy's
    ``general_cosine`` on n + 1 points, the last dropped), so equal bit for bit."""
    n = int(n)
    if n <= 1:
        return np.ones(max(n, 0))
    fac = np.linspace(-np.pi, np.pi, n + 1)
    w = np.zeros(n + 1)
    w += 0.5 * np.cos(0 * fac)
    w += 0.5 * np.cos(1 * fac)
    return w[:-1]


def kaiser_beta(atten_db: float) -> float:
    """Kaiser's β for a stop-band attenuation in dB (``scipy.signal.kaiser_beta``)."""
    a = float(atten_db)
    if a > 50:
        return 0.1102 * (a - 8.7)
    if a > 21:
        return 0.5842 * (a - 21) ** 0.4 + 0.07886 * (a - 21)
    return 0.0


def kaiserord(ripple_db: float, width: float) -> tuple[int, float]:
    """(taps, β) of a Kaiser-window FIR for ``ripple_db`` attenuation and a transition ``width``
    as a fraction of Nyquist (``scipy.signal.kaiserord``)."""
    a = abs(float(ripple_db))
    if a < 8:
        raise ValueError(f"attenuation {a:g} dB is too small for Kaiser's formula")
    return int(math.ceil((a - 7.95) / 2.285 / (np.pi * width) + 1)), kaiser_beta(a)


def kaiser_symmetric(n: int, beta: float) -> np.ndarray:
    """The symmetric Kaiser window (``scipy.signal.get_window(('kaiser', β), n, fftbins=False)``)."""
    from scipy import special

    if n <= 1:
        return np.ones(max(n, 0))
    k = np.arange(0, n, dtype=np.float64)
    alpha = (n - 1) / 2.0
    return special.i0(beta * np.sqrt(1 - ((k - alpha) / alpha) ** 2.0)) / special.i0(np.float64(beta))


def firwin_kaiser_lowpass(numtaps: int, cutoff_hz: float, beta: float, fs: float) -> np.ndarray:
    """Windowed-sinc low-pass, Kaiser window, unit gain at DC: ``scipy.signal.firwin(numtaps,
    cutoff_hz, window=('kaiser', beta), fs=fs)`` (its default ``pass_zero=True, scale=True``)."""
    c = float(cutoff_hz) / (0.5 * float(fs))
    if not 0 < c < 1:
        raise ValueError(f"cutoff {cutoff_hz:g} Hz is not between 0 and fs/2")
    if numtaps % 2 == 0:
        raise ValueError("a low-pass with an even number of taps would have to pass Nyquist: give an odd number")
    m = np.arange(0, numtaps, dtype=np.float64) - 0.5 * (numtaps - 1)
    h = c * np.sinc(c * m)
    h *= kaiser_symmetric(numtaps, beta)
    return h / np.sum(h)


def fir_decimate(h: np.ndarray, x: np.ndarray, q: int, first: int, last: int) -> np.ndarray:
    """Outputs ``first … last`` (inclusive) of ``scipy.signal.upfirdn(h, x, 1, q)``, each of
    which must lie wholly inside ``x`` (``first * q >= len(h) - 1`` and ``last * q < len(x)``):
    y[i] = Σ_j h[j] x[i q − j], one matrix–vector product over strided windows of x instead of
    the full-length polyphase filter (the same sums, to rounding)."""
    h = np.asarray(h, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    L = len(h)
    if last < first:
        return np.zeros(0)
    if first * q < L - 1 or last * q >= len(x):
        raise ValueError("fir_decimate: outputs outside the fully settled range")
    lo = first * q - (L - 1)
    win = np.lib.stride_tricks.sliding_window_view(x[lo:last * q + 1], L)[::q]
    return win @ h[::-1]


def t_quantile(p: float, dof: float) -> float:
    """Student's t quantile (``scipy.stats.t.ppf(p, dof)``), through ``scipy.special.stdtrit``
    (the function ``scipy.stats`` evaluates; scipy.special is loaded with scipy.fft)."""
    from scipy import special

    return float(special.stdtrit(dof, p))


def bandpass_zero_phase(x: np.ndarray, fs: float, lo: float, hi: float) -> np.ndarray:
    """``x`` band-passed between ``lo`` and ``hi`` Hz, zero phase, by one FFT: the spectrum is
    kept in the band with raised-cosine edges a quarter of the band wide on each side, and
    nothing else (the role of a Butterworth band-pass run forwards and backwards,
    ``scipy.signal.sosfiltfilt``, without scipy.signal's import; a stationary Gaussian stays
    Gaussian and a sinusoid in the band a sinusoid, which is what a kurtosis of the band needs)."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n < 2:
        return x - x.mean() if n else x
    spec = np.fft.rfft(x - x.mean())
    f = np.fft.rfftfreq(n, 1.0 / fs)
    edge = max((hi - lo) / 4.0, 1e-12)
    gain = np.zeros_like(f)
    gain[(f >= lo) & (f <= hi)] = 1.0
    for a, b, rising in ((lo - edge, lo, True), (hi, hi + edge, False)):
        sel = (f > a) & (f < b)
        u = (f[sel] - a) / (b - a)
        gain[sel] = 0.5 - 0.5 * np.cos(np.pi * (u if rising else 1.0 - u))
    return np.fft.irfft(spec * gain, n)
