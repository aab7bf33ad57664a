"""Operational modal identification of the carbody's modes from averaged spectra, and the
tracking of each identified mode per speed bin and per sequence (docs/analysis.md, "Modes").

A session with a contiguous clean run of ``modal_segment_s`` is identified by SSI-cov on the
long segments' decimated samples (:func:`identify_ssi`, processing/analysis/ssi.py: lines
excluded, jackknife intervals over blocks; issue 22). Otherwise, and for campaigns:

Method — a maximum-likelihood (Whittle) modal fit of averaged periodograms whose expected
value is modelled exactly, window included:

- Data: the clean sequences' periodograms, as one or more :class:`SpectrumGroup` of one
  segment length each: long Hann segments (``[analysis] modal_segment_s``, 160 s, 50 % overlap)
  over every contiguous run of clean sequences at least that long, and the 20-s sequences' own
  Welch PSDs (10-s segments) for the rest. Long segments resolve what 10-s segments smear
  (ζ = 0.01 at 1.75 Hz is a half-power width of 0.035 Hz: 6 bins of 1/160 s, a third of a bin
  of 0.1 Hz).
- Model: the expected value of a periodogram is the true PSD convolved with the window's
  power kernel |W(ν)|², so the model is convolved with it too. Each mode contributes
  ``(a0 + a1 u² + a2 u⁴) (2ζ)² / ((1 − u²)² + (2ζu)²)``, u = f/f_n: the PSD of one pair of
  complex poles (f_n = |p|/2π, ζ = −Re p/|p|, as ``carbody model eigen`` names them) seen in
  displacement, velocity or acceleration (the numerator's three terms, each ≥ 0, absorb the
  excitation's slow colour); plus a constant floor (sensor noise). All the modes found in the
  configured bands are fitted together, each over ±``FIT_HALF_WIDTHS`` half-power half-widths
  (ζ f_n) around it (at least ±5 bins, inside its band).
- Estimator: each averaged bin is S·χ²_{2K}/(2K), K the group's equivalent number of
  segments (Welch's overlap correction), so the negative log-likelihood is
  Σ K (log S + P/S) (Whittle 1953). It is minimised as least squares of the deviance residuals
  sign(P − S)·√(2K (P/S − 1 − log P/S)), whose sum of squares is twice that likelihood up to
  a constant. Unlike least squares on log PSD it needs no large K and weighs the groups right.
- Intervals (90 %): from the Fisher information with the sandwich correction for the
  correlation of neighbouring bins of one segment (a Hann window correlates a bin's power with
  its neighbours' by 4/9 on a flat spectrum): cov = H⁻¹ J H⁻¹, with H = Σ K w wᵀ, w = ∂log S/∂θ,
  and J the same sum with every pair of bins ≤ 3 apart weighted by their power correlation,
  computed from the fitted spectrum and the window (Gaussian data). ζ's interval is formed on
  log ζ.

Tracking: per bin (mean PSD) and per sequence, a mode is *identified* when the PSD has a real
local maximum strictly inside a narrow window around the session frequency, with a prominence
of at least ``min_prominence_db`` within the mode's band. Otherwise its frequency is null and
the reason is one word of :data:`REASONS`; the level at the session frequency is still given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Why a mode was not identified (the ``<mode>_reason`` / ``reason`` values).
REASONS = {
    "no_spectrum": "the sequence is shorter than one PSD segment",
    "too_few_sequences": "fewer clean sequences than the identification needs",
    "not_in_session": "the mode was not identified at session level, so it is not tracked",
    "no_local_maximum": "no local maximum of the PSD inside the window around the mode (a shoulder or a filtered-out mode)",
    "at_window_edge": "the highest point of the window is on its edge: the maximum lies outside the window",
    "below_prominence": "the local maximum stands less than min_prominence_db above its surroundings",
    "fit_failed": "the modal fit did not converge to a mode inside the band",
    "no_interval": "the fit gives no finite, non-degenerate 90 % interval for the mode's frequency or damping",
}

METHOD = ("maximum-likelihood (Whittle) modal fit of averaged periodograms (long segments where contiguous, "
          "Hann kernel modelled), 90 % intervals from the Fisher information with the bin-correlation sandwich")
MIN_SEQUENCES = 5
#: A session mode's starting peak must stand this far above its band (the fit then decides);
#: tracking per bin and sequence uses the analysis's ``min_prominence_db``.
SESSION_MIN_PROMINENCE_DB = 3.0
#: Each mode is fitted over ±this many half-power half-widths ζ f_n around it (inside its band):
#: wide enough that the mode's level and the background are told apart from its width (over
#: ±3 widths the amplitude takes half of the information on ζ), narrow enough that the
#: excitation's colour stays slow over the window.
FIT_HALF_WIDTHS = 20.0
#: ... widened beyond the configured search band by this fraction of its width on either side,
#: never below FIT_MIN_HZ (where the AC coupling and the sensor roll the spectrum off).
FIT_BAND_MARGIN = 0.5
FIT_MIN_HZ = 0.5
#: Eigenvalues of the correlation-form information below this fraction of the largest are
#: directions the data do not determine (dropped from its inverse); a frequency or log-damping
#: weighing more than NULL_WEIGHT_MAX in one of them has no interval.
EIG_RTOL = 1e-10
NULL_WEIGHT_MAX = 1e-3
#: Two-sided 90 % normal quantile.
Z90 = 1.6448536269514722
#: Long segments (modal_segment_s) resolve the peaks: a coarser kernel sampling suffices there.
_KERNEL_HALF_BINS = 4
_KERNEL_OVERSAMPLE = 8
_SHORT_KERNEL = (6, 8)
_LONG_KERNEL = (4, 4)
_LONG_SEGMENT_S = 40.0  # a group of segments this long or longer uses the coarser kernel


def _hann_amplitude(nu: np.ndarray) -> np.ndarray:
    """W(ν) = sinc(ν)/(1 − ν²): the periodic Hann window's spectrum, ν in bins, up to phase."""
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.sinc(nu) / (1.0 - nu * nu)
    w[np.isclose(np.abs(nu), 1.0)] = 0.5
    return w


def hann_kernel(half_bins: int = _KERNEL_HALF_BINS, oversample: int = _KERNEL_OVERSAMPLE) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (in bins) and weights (sum 1) of the Hann window's power kernel |W(ν)|²,
    W(ν) = sinc(ν)/(1 − ν²) (the periodic Hann of a long segment; exact as N → ∞, within
    1e-4 for segments of ≥ 1000 samples), sampled every 1/oversample bin over ±half_bins."""
    nu = np.arange(-half_bins * oversample, half_bins * oversample + 1) / oversample
    k = _hann_amplitude(nu) ** 2
    return nu, k / k.sum()


def _cross_kernels(nu: np.ndarray, lags: int = 3) -> list[np.ndarray]:
    """W(ν) W(ν − m) for m = 1 … lags on the kernel's grid, scaled as :func:`hann_kernel`'s
    weights: for a spectrum S, (S ⋆ k_m)² / ((S ⋆ k_0)_j (S ⋆ k_0)_{j+m}) is the correlation of
    the periodogram's powers at bins j and j + m (Gaussian data)."""
    w0 = _hann_amplitude(nu)
    norm = float(np.sum(w0 * w0))
    return [w0 * _hann_amplitude(nu - m) / norm for m in range(1, lags + 1)]


def welch_overlap_correlation(nperseg: int) -> float:
    """Correlation of the periodograms of two Hann segments overlapping by half (flat spectrum):
    (Σ w[n] w[n + N/2])² / (Σ w²)² over the overlap = (1/6)² = 1/36 (Welch 1967)."""
    from processing.analysis.dsp import hann_periodic

    w = hann_periodic(nperseg)
    hop = nperseg - nperseg // 2
    return float((np.dot(w[hop:], w[:nperseg - hop]) / np.dot(w, w)) ** 2)


def equivalent_segments(runs: list[int], rho: float = 1.0 / 36.0) -> float:
    """K of the mean of the periodograms of ``runs`` (segments per contiguous run, each run's
    segments overlapping by half): N² / Σ (n + 2ρ (n − 1)), the Welch overlap correction."""
    n = float(sum(runs))
    den = sum(r + 2.0 * rho * (r - 1) for r in runs if r > 0)
    return n * n / den if den > 0 else 0.0


@dataclass
class SpectrumGroup:
    """Averaged periodograms of one segment length: the data of the Whittle likelihood."""

    f: np.ndarray  # bin frequencies (Hz), spacing 1/segment_s
    psd: np.ndarray  # mean of the segments' one-sided periodograms, (m/s²)²/Hz
    k_eff: float  # equivalent number of independent segments
    segment_s: float
    segments: int
    duration_s: float  # of data the segments cover
    # The averaged units (each a long segment's periodogram, or a sequence's Welch PSD),
    # n_units × len(f), for the intervals' level factors; and per unit its run.
    units: np.ndarray | None = field(default=None, repr=False)
    unit_runs: np.ndarray | None = field(default=None, repr=False)
    # The decimated samples of each contiguous run (rate ``series_fs``) and, per run, its
    # members (sequence indices) in order: the data of the SSI-cov identification.
    series: list[np.ndarray] | None = field(default=None, repr=False)
    series_fs: float = 0.0
    series_members: list[list] | None = field(default=None, repr=False)

    @property
    def df(self) -> float:
        return float(self.f[1] - self.f[0])

    def summary(self) -> dict:
        return {"segment_s": self.segment_s, "segments": self.segments, "k_eff": round(self.k_eff, 2),
                "duration_s": self.duration_s}


def sequence_group(f: np.ndarray, psds: np.ndarray, df: float, segments_per_psd: int = 3,
                   sequence_s: float | None = None) -> SpectrumGroup:
    """The sequences' Welch PSDs (Hann 1/df segments, 50 % overlap, ``segments_per_psd`` each:
    3 in a 20-s sequence at Δf 0.1 Hz) as one group: the mean, K = n × Welch's K of one."""
    k1 = equivalent_segments([segments_per_psd])
    n = len(psds)
    dur = n * (sequence_s if sequence_s else (segments_per_psd + 1) / (2 * df))
    psds = np.asarray(psds, float)
    return SpectrumGroup(np.asarray(f, float), psds.mean(axis=0), n * k1, 1.0 / df, n * segments_per_psd, float(dur),
                         units=psds)


class LongSegments:
    """Streaming long-segment periodograms over contiguous runs of samples: the samples are first
    decimated (a linear-phase Kaiser FIR low-pass, 80 dB, flat to 1e-4 below ``fmax_hz``, run
    with its state across the sequences of a run, to about 4 × ``fmax_hz``: the modes need no
    more, and a 160-s FFT at 25 kS/s would cost more than the rest of the analysis), then cut
    into Hann segments of ``segment_s`` (rounded up to a fast FFT length), 50 % overlap,
    constant detrend, one-sided density up to ``fmax_hz`` — numerically ``scipy.signal.welch`` of
    each run's decimated samples, summed over runs. Feed the clean sequences in time order with
    :meth:`add`; a sequence that does not continue the previous one (``contiguous=False``)
    starts a new run. Memory: one segment."""

    def __init__(self, fs: float, segment_s: float, fmax_hz: float):
        # processing.analysis.dsp, not scipy.signal: the same filter (tested against kaiserord,
        # firwin, upfirdn) without scipy.signal's import on every analysis (issue 25)
        from processing.analysis import dsp
        from processing.analysis.spectra import _hann

        self.fs_in = float(fs)
        self.q = max(1, int(self.fs_in // (4.0 * fmax_hz)))
        self.fs = self.fs_in / self.q
        self.fir = np.array([1.0])
        if self.q > 1:
            width = (self.fs - 2.0 * fmax_hz) / (self.fs_in / 2)  # pass to fmax, stop where aliases reach fmax
            numtaps, beta = dsp.kaiserord(80.0, width)
            numtaps |= 1  # odd: linear phase, integer delay
            self.fir = dsp.firwin_kaiser_lowpass(numtaps, self.fs / 2, beta, self.fs_in)
        self.nperseg = int(round(segment_s * self.fs))  # (decimated: a short FFT of any length is fast)
        self.hop = self.nperseg - self.nperseg // 2
        self.win, s2 = _hann(self.nperseg)
        self._rho_hop = float((np.dot(self.win[self.hop:], self.win[:self.nperseg - self.hop]) / s2) ** 2)
        self.norm = self.fs * s2
        f = np.arange(self.nperseg // 2 + 1) * (self.fs / self.nperseg)
        self.keep = int(np.searchsorted(f, fmax_hz, side="right"))
        self.f = f[:self.keep]
        self.total = np.zeros(self.keep)
        self.segment_psds: list[np.ndarray] = []  # each segment's periodogram (for the intervals)
        self.segment_runs: list[int] = []
        self.runs: list[int] = []
        self.covered: list = []  # members (e.g. sequence indices) of runs that gave ≥ 1 segment
        self._tail = np.zeros(0)  # undecimated input still needed by the filter (starts on a multiple of q)
        self._buf = np.zeros(0)  # decimated samples not yet in a segment
        self._last: np.ndarray | None = None  # the run's last segment's samples
        self._pair_rho = 0.0  # Σ over pairs of neighbouring segments of their periodograms' correlation
        self._run_segments = 0
        self._members: list = []
        self._covered_s = 0.0
        self._run_s = 0.0
        self.seconds = 0.0  # time spent in add() (the benchmark's cost of the long segments)
        self._run_series: list[np.ndarray] = []  # decimated samples of the run in progress
        self.series: list[np.ndarray] = []  # of each closed run (SSI-cov: 3 h at ~50 S/s is 4 MB)
        self.series_members: list[list] = []

    @property
    def segment_s(self) -> float:
        return self.nperseg / self.fs

    def _decimate(self, x: np.ndarray) -> np.ndarray:
        """The filter's outputs at every q-th input that x completes (none in the first
        len(fir) − 1 samples of a run: the filter settling)."""
        if self.q == 1:
            return x
        from processing.analysis.dsp import fir_decimate

        xx = np.concatenate([self._tail, x]) if len(self._tail) else x
        # xx[0] is on a multiple of q; output i (at xx index i q) needs xx[i q − len(fir) + 1 … i q]
        i0 = -(-(len(self.fir) - 1) // self.q)
        i_max = (len(xx) - 1) // self.q
        if i_max < i0:
            self._tail = xx
            return np.zeros(0)
        out = fir_decimate(self.fir, xx, self.q, i0, i_max)
        self._tail = xx[(i_max + 1 - i0) * self.q:]  # the next output is then again the i0-th
        return out

    def add(self, x: np.ndarray, member=None, contiguous: bool = True) -> None:
        import time


        t0 = time.perf_counter()
        if not contiguous:
            self.close_run()
        d = self._decimate(np.asarray(x, dtype=np.float64))
        if len(d):
            self._run_series.append(d)
        self._buf = np.concatenate([self._buf, d]) if len(self._buf) else d
        self._run_s += len(x) / self.fs_in
        if member is not None:
            self._members.append(member)
        n = self.nperseg
        while len(self._buf) >= n:
            self._segment(self._buf[:n])
            if self._run_segments > 1:
                self._pair_rho += self._rho_hop
            self._last = self._buf[:n]
            self._buf = self._buf[self.hop:]
        self.seconds += time.perf_counter() - t0

    def _segment(self, seg: np.ndarray) -> None:
        import scipy.fft

        n = self.nperseg
        X = scipy.fft.rfft((seg - seg.mean()) * self.win)[:self.keep]
        p = (X.real ** 2 + X.imag ** 2) / self.norm
        last = self.keep if (n % 2 or self.keep < n // 2 + 1) else self.keep - 1
        p[1:last] *= 2.0
        self.total += p
        self.segment_psds.append(p)
        self.segment_runs.append(len(self.runs))
        self._run_segments += 1

    def _overlap_rho(self, shift: int) -> float:
        """Correlation of the periodograms of two segments ``shift`` samples apart (flat spectrum)."""
        w = self.win
        n = self.nperseg
        return float((np.dot(w[shift:], w[:n - shift]) / np.dot(w, w)) ** 2) if shift < n else 0.0

    def close_run(self) -> None:
        # the run's end: one more segment aligned to its last sample when the samples after the
        # last segment add at least an eighth of a segment (else up to a hop of data is lost per run)
        n = self.nperseg
        shift = len(self._buf) - (n - self.hop)
        if self._run_segments and self._last is not None and shift >= n // 8:
            self._segment(np.concatenate([self._last[:self.hop], self._buf])[-n:])  # contiguous from the last start
            self._pair_rho += self._overlap_rho(shift)
        if self._run_segments:
            self.runs.append(self._run_segments)
            self.covered.extend(self._members)
            self._covered_s += self._run_s
        if self._run_series:
            self.series.append(np.concatenate(self._run_series))
            self.series_members.append(list(self._members))
        self._run_series = []
        self._buf = np.zeros(0)
        self._tail = np.zeros(0)
        self._last = None
        self._run_segments = 0
        self._members = []
        self._run_s = 0.0

    def group(self, power_gain=None) -> SpectrumGroup | None:
        """The mean periodogram so far (the run in progress closed), divided by
        ``power_gain(f)`` when given (the chain correction); None without any segment."""
        self.close_run()
        n = sum(self.runs)
        if not n:
            return None
        psd = self.total / n
        if power_gain is not None:
            psd = psd / power_gain(self.f)
        units = np.array(self.segment_psds)
        if power_gain is not None:
            units = units / power_gain(self.f)
        # Welch's overlap correction, each pair of neighbours with its own correlation
        k_eff = n * n / (n + 2.0 * self._pair_rho)
        return SpectrumGroup(self.f.copy(), psd, k_eff, self.segment_s, n, self._covered_s,
                             units=units, unit_runs=np.array(self.segment_runs), series=list(self.series),
                             series_fs=self.fs, series_members=[list(m) for m in self.series_members])


def long_segment_group(x: np.ndarray, fs: float, segment_s: float, fmax_hz: float) -> SpectrumGroup | None:
    """One contiguous record's long-segment group (:class:`LongSegments` fed at once)."""
    acc = LongSegments(fs, segment_s, fmax_hz)
    acc.add(x)
    return acc.group()


@dataclass
class FitResult:
    frequency_hz: list[float]
    damping_ratio: list[float]
    ok: bool
    model_f: np.ndarray | None = None  # fitted expected PSD on the fitted bins of the first group
    model_psd: np.ndarray | None = None
    data_psd: np.ndarray | None = None  # that group's averaged periodogram on those bins
    params: np.ndarray | None = None
    scale: float = 1.0
    sd_frequency: list[float] | None = None
    sd_log_damping: list[float] | None = None
    dof: int = 0
    unresolved: list[bool] = field(default_factory=list)
    segment_s: float | None = None  # of the first group
    interval_dof: int | None = None  # of the Student t quantile of the intervals (None: normal)


def fit_range(band: tuple[float, float]) -> tuple[float, float]:
    """Where a mode found in ``band`` may be fitted: the band widened by FIT_BAND_MARGIN of its
    width on either side (a broad mode's skirts beyond a narrow search band carry most of what
    tells its frequency from the excitation's colour), never below FIT_MIN_HZ."""
    m = FIT_BAND_MARGIN * (band[1] - band[0])
    return max(FIT_MIN_HZ, band[0] - m), band[1] + m


def _mode_windows(f, modes, bands, df):
    sel = np.zeros(len(f), bool)
    for (fn, z), band in zip(modes, bands):
        hw = max(FIT_HALF_WIDTHS * z * fn, 5.0 * df)
        lo, hi = fit_range(band)
        sel |= (f >= max(lo, fn - hw)) & (f <= min(hi, fn + hw))
    return sel


def _terms(th: np.ndarray, fine: np.ndarray, nm: int, with_jac: bool):
    """The modes' PSD on the fine grid (without the floor) and, if asked, its derivatives by
    the parameters (list over parameters, the floor's last)."""
    tot = np.zeros(fine.shape)
    cols = []
    for i in range(nm):
        fn, lz, a0, a1, a2 = th[5 * i:5 * i + 5]
        z4 = 4.0 * math.exp(2.0 * lz)
        u2 = (fine / fn) ** 2
        num = a0 + a1 * u2 + a2 * u2 * u2
        den = (1 - u2) ** 2 + z4 * u2
        t = z4 * num / den
        tot += t
        if with_jac:
            dt_du2 = z4 * ((a1 + 2 * a2 * u2) / den - num * (-2 * (1 - u2) + z4) / den ** 2)
            cols += [dt_du2 * (-2 * u2 / fn), 2 * t - t * z4 * u2 * 2 / den, z4 / den, z4 * u2 / den, z4 * u2 * u2 / den]
    return tot, cols


def fit_whittle(groups: list[SpectrumGroup], init: list[tuple[float, float]], bands: list[tuple[float, float]], *,
                iterations: int = 3, warm: "FitResult | None" = None, intervals: bool = True) -> FitResult:
    """Fit the modes (f_n, ζ) started at ``init`` (one per band) to the groups' averaged
    periodograms by maximum likelihood (see the module's docstring for the model)."""
    from scipy.optimize import least_squares

    modes = [(float(a), float(b)) for a, b in init]
    nm = len(modes)
    kernels = []
    for g in groups:
        half, over = _LONG_KERNEL if g.segment_s >= _LONG_SEGMENT_S else _SHORT_KERNEL
        nu, kern = hann_kernel(half, over)
        kernels.append((nu, kern))
    res = None
    data: list[tuple[SpectrumGroup, np.ndarray, np.ndarray, np.ndarray]] = []
    for _ in range(iterations):
        data.clear()
        for g, (nu, kern) in zip(groups, kernels):
            sel = _mode_windows(g.f, modes, bands, g.df) & (g.psd > 0) & (g.f > 0)
            idx = np.flatnonzero(sel)
            if len(idx):
                data.append((g, idx, g.f[idx][:, None] + nu[None, :] * g.df, kern))
        if sum(len(d[1]) for d in data) < 5 * nm + 2:
            return FitResult([m[0] for m in modes], [m[1] for m in modes], False)
        scale = max(float(np.max(g.psd[idx])) for g, idx, _, _ in data)
        ps = [g.psd[idx] / scale for g, idx, _, _ in data]
        ks = [math.sqrt(g.k_eff) for g, _, _, _ in data]

        def expected(th, data=data):
            return [_terms(th, fine, nm, False)[0] @ kern + th[-1] for _, _, fine, kern in data]

        def resid(th, ps=ps, ks=ks, expected=expected):
            out = []
            for p, e, sk in zip(ps, expected(th), ks):
                q = p / np.maximum(e, 1e-300)
                x = q - 1.0
                h = np.where(np.abs(x) < 1e-4, x * x * (0.5 - x / 3.0), x - np.log(np.maximum(q, 1e-300)))
                out.append(np.sign(x) * np.sqrt(2.0 * np.maximum(h, 0.0)) * sk)
            return np.concatenate(out)

        def jac(th, ps=ps, ks=ks, data=data):
            out = []
            for p, sk, (_, _, fine, kern) in zip(ps, ks, data):
                tot, cols = _terms(th, fine, nm, True)
                e = np.maximum(tot @ kern + th[-1], 1e-300)
                w = np.column_stack([c @ kern for c in cols] + [np.ones(len(e))]) / e[:, None]
                q = p / e
                x = q - 1.0
                h = np.maximum(x - np.log(np.maximum(q, 1e-300)), 1e-300)
                g = np.where(np.abs(x) < 1e-4, -(1.0 + x / 3.0), np.sign(x) * (-x) / np.sqrt(2.0 * h))
                out.append(w * (sk * g)[:, None])
            return np.vstack(out)

        th0: list[float] = []
        lo: list[float] = []
        hi: list[float] = []
        g0, idx0, _, _ = data[0]
        for (fn, z), band in zip(modes, bands):
            peak = float(np.interp(fn, g0.f[idx0], g0.psd[idx0])) / scale
            th0 += [fn, math.log(min(max(z, 0.003), 0.4)), peak / 3, peak / 3, peak / 3]
            lo += [band[0], math.log(0.002), 0, 0, 0]
            hi += [band[1], math.log(0.6), np.inf, np.inf, np.inf]
        th0.append(max(min(float(np.min(p)) for p in ps) * 0.1, 1e-9))
        lo.append(0.0)
        hi.append(np.inf)
        if warm is not None and warm.params is not None and len(warm.params) == len(th0):
            th0 = list(warm.params)
            th0[-1] = warm.params[-1] * warm.scale / scale
            for i in range(nm):
                for q in range(2, 5):
                    th0[5 * i + q] = warm.params[5 * i + q] * warm.scale / scale
        elif res is not None:
            th0 = list(res.x)  # the previous pass (same scale unless the windows moved the maximum)
        x0 = np.clip(th0, np.array(lo) + 1e-12, np.array(hi) - 1e-12)
        try:
            res = least_squares(resid, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=300,
                                ftol=1e-10, xtol=1e-10, gtol=1e-10)
        except (ValueError, np.linalg.LinAlgError):
            return FitResult([m[0] for m in modes], [m[1] for m in modes], False)
        modes = [(float(res.x[5 * i]), float(math.exp(res.x[5 * i + 1]))) for i in range(nm)]
    ok = bool(res is not None and res.status >= 0)
    for (fn, z), band in zip(modes, bands):
        # a mode pushed onto its band's edge or onto the upper damping bound is no estimate
        if not (band[0] + groups[0].df < fn < band[1] - groups[0].df) or not z < 0.59:
            ok = False
    out = FitResult([m[0] for m in modes], [m[1] for m in modes], ok)
    dmin = min(g.df for g in groups)
    # half-power bandwidth 2ζf_n under a fifth of the finest bin: narrower than the resolution
    # can tell (a line, or ζ ≪ Δf/f_n); its ζ is not reported
    out.unresolved = [z * fn < 0.1 * dmin for fn, z in modes]
    if res is None:
        return out
    g0, idx0, fine0, kern0 = data[0]
    out.model_f = g0.f[idx0]
    out.model_psd = (_terms(res.x, fine0, nm, False)[0] @ kern0 + res.x[-1]) * scale
    out.data_psd = g0.psd[idx0]
    out.segment_s = g0.segment_s
    out.params, out.scale = res.x.copy(), scale
    out.dof = int(sum(len(d[1]) for d in data) - len(res.x))
    if intervals:
        cov = _sandwich(res.x, data, nm, np.asarray(res.active_mask) == 0, bands)
        if cov is not None:
            out.sd_frequency = [float(math.sqrt(max(cov[5 * i, 5 * i], 0.0))) for i in range(nm)]
            out.sd_log_damping = [float(math.sqrt(max(cov[5 * i + 1, 5 * i + 1], 0.0))) for i in range(nm)]
    return out


def _level_factors(g: SpectrumGroup, idx: np.ndarray, modes, bands) -> np.ndarray:
    """Per fitted bin, how much the units' changing level inflates the variance of their mean:
    φ = mean(c²)/mean(c)² of each unit's power c in the mode's window (1 for a stationary
    record; the bending's power ∝ V^2.5 over a 30–160 km/h run gives several). A bin in two
    windows takes the larger."""
    phi = np.ones(len(idx))
    if g.units is None or len(g.units) < 2:
        return phi
    f = g.f[idx]
    for (fn, z), band in zip(modes, bands):
        hw = max(FIT_HALF_WIDTHS * z * fn, 5.0 * g.df)
        lo, hi = fit_range(band)
        inw = (f >= max(lo, fn - hw)) & (f <= min(hi, fn + hw))
        if not inw.any():
            continue
        c = g.units[:, idx[inw]].sum(axis=1)
        m = float(np.mean(c))
        if m > 0:
            phi[inw] = np.maximum(phi[inw], float(np.mean(c * c)) / (m * m))
    return phi


def _sandwich(th: np.ndarray, data, nm: int, free: np.ndarray, bands) -> np.ndarray | None:
    """Covariance of the Whittle estimate, H⁻¹ J H⁻¹ over the free parameters (those not on a
    bound), zero elsewhere: H = Σ K w wᵀ (Fisher information, bins independent, stationary),
    J the score's covariance with each bin's power correlated with its neighbours' (≤ 3 bins
    apart, from the fitted spectrum and the window) and each bin's variance scaled by the
    level factor of its mode (:func:`_level_factors`: the segments' power changes with speed).
    (An empirical score covariance from the segments was tried: with 14 segments at 20 min and
    11 parameters it is too noisy along the weakly determined amplitudes, ζ's interval came out
    6× too wide.)"""
    p = len(th)
    H = np.zeros((p, p))
    J = np.zeros((p, p))
    modes = [(float(th[5 * i]), math.exp(float(th[5 * i + 1]))) for i in range(nm)]
    for g, idx, fine, kern in data:
        nu = (fine[0] - fine[0, fine.shape[1] // 2]) / g.df
        tot, cols = _terms(th, fine, nm, True)
        s_fine = tot + th[-1]
        e = np.maximum(s_fine @ kern, 1e-300)
        w = np.column_stack([c @ kern for c in cols] + [np.ones(len(e))]) / e[:, None]
        H += g.k_eff * (w.T @ w)
        sq = np.sqrt(_level_factors(g, idx, modes, bands))
        ws = w * sq[:, None]
        Jg = ws.T @ ws
        for m, km in enumerate(_cross_kernels(nu), start=1):
            # neighbours j, j + m both fitted: correlation (S ⋆ k_m)_j² / (E_j E_{j+m})
            pos = np.searchsorted(idx, idx + m)
            okm = (pos < len(idx))
            okm[okm] = idx[pos[okm]] == idx[okm] + m
            j = np.flatnonzero(okm)
            if not len(j):
                continue
            a = s_fine[j] @ km
            rho = a * a / (e[j] * e[pos[j]])
            c = (ws[j] * rho[:, None]).T @ ws[pos[j]]
            Jg += c + c.T
        J += g.k_eff * Jg
    fr = np.flatnonzero(free & (np.diag(H) > 0) & np.isfinite(np.diag(H)))
    if not len(fr) or not np.all(np.isfinite(H[np.ix_(fr, fr)])) or not np.all(np.isfinite(J[np.ix_(fr, fr)])):
        return None
    d = np.sqrt(np.diag(H)[fr])
    # Inverted in correlation form (the amplitudes and the frequency differ by orders of
    # magnitude) by its eigen-decomposition, keeping the directions the data determine: over a
    # narrow window the numerator's three amplitudes can be all but collinear, and whether a
    # plain inverse of that near-singular matrix raises or returns noise depends on the LAPACK
    # build (numpy 2.0.1/scipy 1.13.1 raised where 2.x did not, at identical f and ζ). A
    # direction dropped as undetermined that moves a frequency or a damping makes that
    # parameter's variance infinite (the mode then has no interval and is not identified).
    Hn = H[np.ix_(fr, fr)] / np.outer(d, d)
    try:
        lam, vec = np.linalg.eigh((Hn + Hn.T) / 2)
    except np.linalg.LinAlgError:
        return None
    keep = lam > EIG_RTOL * max(float(lam[-1]), 1e-300)
    Hi = (vec[:, keep] / lam[keep]) @ vec[:, keep].T / np.outer(d, d)
    cov = np.zeros((p, p))
    cov[np.ix_(fr, fr)] = Hi @ J[np.ix_(fr, fr)] @ Hi
    if not keep.all():
        null = np.abs(vec[:, ~keep]).max(axis=1)  # each parameter's weight in the undetermined directions
        for k, i in enumerate(fr):
            if i < 5 * nm and i % 5 in (0, 1) and null[k] > NULL_WEIGHT_MAX:
                cov[i, i] = np.inf
    return cov


def fit_modes(f: np.ndarray, psd: np.ndarray, init: list[tuple[float, float]], bands: list[tuple[float, float]],
              df: float, *, k_eff: float = 100.0, iterations: int = 3, warm: "FitResult | None" = None,
              units: np.ndarray | None = None) -> FitResult:
    """:func:`fit_whittle` on one averaged spectrum ``psd`` (grid ``f``, spacing ``df``) of
    ``k_eff`` equivalent Hann segments of 1/df (the mean of ``units``, when given: the intervals
    then use their empirical score covariance)."""
    g = SpectrumGroup(np.asarray(f, float), np.asarray(psd, float), float(k_eff), 1.0 / df, int(round(k_eff)), 0.0,
                      units=None if units is None else np.asarray(units, float))
    return fit_whittle([g], init, bands, iterations=iterations, warm=warm)


def mode_term(f: np.ndarray, th: np.ndarray, df: float) -> np.ndarray:
    """One fitted mode's expected Welch PSD on ``f`` (its 5 parameters ``th``: f_n, ln ζ, a0,
    a1, a2 in the fit's scale), without the floor and the other modes."""
    nu, kern = hann_kernel()
    fine = f[:, None] + nu[None, :] * df
    fn, lz, a0, a1, a2 = th
    z4 = 4 * math.exp(2 * lz)
    u2 = (fine / fn) ** 2
    return (z4 * (a0 + a1 * u2 + a2 * u2 * u2) / ((1 - u2) ** 2 + z4 * u2)) @ kern


def shape_prominence_db(f: np.ndarray, th: np.ndarray, band: tuple[float, float], df: float) -> float:
    """The prominence the fitted mode alone would have in its band: what a clean spectrum of
    it can show at best (a broad bounce, ζ ≈ 0.12 in 0.8–2.5 Hz, stands only ≈ 10 dB)."""
    idx = np.flatnonzero((f >= band[0]) & (f <= band[1]))
    m = mode_term(f[idx], th, df)
    k = int(np.argmax(m))
    return _prominence_db(m, k, 0, len(m) - 1)


@dataclass
class Peak3:
    """A tracked peak: classic 3-bin parabola on log PSD."""

    frequency_hz: float
    psd: float
    prominence_db: float


def _prominence_db(psd: np.ndarray, k: int, lo: int, hi: int) -> float:
    """dB of bin k over the higher of the minima either side, each side searched until a
    higher bin or the band's end (scipy's topographic prominence, on [lo, hi])."""
    left = k
    while left > lo and psd[left - 1] <= psd[k]:
        left -= 1
    right = k
    while right < hi and psd[right + 1] <= psd[k]:
        right += 1
    base = max(float(np.min(psd[left:k + 1])), float(np.min(psd[k:right + 1])), 1e-300)
    return 10.0 * math.log10(psd[k] / base)


def parabola3(f: np.ndarray, psd: np.ndarray, k: int) -> tuple[float, float]:
    """(frequency, height) of the parabola through log PSD at bins k−1, k, k+1."""
    a, b, c = (math.log10(max(psd[j], 1e-300)) for j in (k - 1, k, k + 1))
    den = a - 2 * b + c
    p = 0.5 * (a - c) / den if den < 0 else 0.0
    p = min(max(p, -0.5), 0.5)
    df = f[1] - f[0]
    return float(f[k] + p * df), float(10 ** (b - 0.25 * (a - c) * p))


@dataclass
class Track:
    """One mode in one spectrum (a bin's mean PSD or a sequence's)."""

    frequency_hz: float | None
    identified: bool
    reason: str | None
    level: float | None  # PSD at the peak when identified, else at the session frequency, (m/s²)²/Hz
    prominence_db: float | None
    psd: float | None  # interpolated peak density when identified


def track_mode(f: np.ndarray, psd: np.ndarray | None, mode_hz: float | None, window_hz: float,
               band: tuple[float, float], min_prominence_db: float, fit_halfwidth_hz: float = 0.0) -> Track:
    """Track a session mode at ``mode_hz`` in one spectrum (see the module's docstring). The
    peak's density (and so the sine amplitude) is the classic 3-bin parabola's; its frequency
    the least-squares parabola over ±``fit_halfwidth_hz`` (3-bin when 0)."""
    if psd is None or f is None or len(f) < 3:
        return Track(None, False, "no_spectrum", None, None, None)
    if mode_hz is None:
        return Track(None, False, "not_in_session", None, None, None)
    level_at_mode = float(np.interp(mode_hz, f, psd))
    lo_w = int(np.searchsorted(f, mode_hz - window_hz, side="left"))
    hi_w = int(np.searchsorted(f, mode_hz + window_hz, side="right")) - 1
    lo_w, hi_w = max(lo_w, 1), min(hi_w, len(f) - 2)
    if hi_w - lo_w < 2:
        return Track(None, False, "no_local_maximum", level_at_mode, None, None)
    lo_b = max(int(np.searchsorted(f, min(band[0], mode_hz - window_hz), side="left")), 0)
    hi_b = min(int(np.searchsorted(f, max(band[1], mode_hz + window_hz), side="right")) - 1, len(f) - 1)
    seg = psd[lo_w:hi_w + 1]
    k_max = lo_w + int(np.argmax(seg))
    inner = [k for k in range(lo_w + 1, hi_w) if psd[k] > psd[k - 1] and psd[k] >= psd[k + 1]]
    if not inner:
        reason = "no_local_maximum"
        if k_max in (lo_w, hi_w):  # rising out of the window: a peak outside it, or none at all?
            step = -1 if k_max == lo_w else 1
            j = k_max
            while lo_b < j < hi_b and psd[j + step] > psd[j]:
                j += step
            if lo_b < j < hi_b:
                reason = "at_window_edge"
        return Track(None, False, reason, level_at_mode, None, None)
    proms = [_prominence_db(psd, k, lo_b, hi_b) for k in inner]
    i = int(np.argmax(proms))
    k = inner[i]
    if proms[i] < min_prominence_db:
        return Track(None, False, "below_prominence", level_at_mode, float(proms[i]), None)
    fk, height = parabola3(f, psd, k)
    if fit_halfwidth_hz > 0:
        fk = _ls_parabola_hz(f, psd, k, fit_halfwidth_hz, fk)
    return Track(fk, True, None, height, float(proms[i]), height)


def _ls_parabola_hz(f, psd, k: int, half_hz: float, default: float) -> float:
    """Frequency of the least-squares parabola on log PSD over ±half_hz around bin k (steadier
    than three bins on a noisy spectrum of a broad peak); ``default`` if it has no maximum there."""
    df = f[1] - f[0]
    half = max(1, int(round(half_hz / df)))
    win = np.arange(max(k - half, 0), min(k + half, len(f) - 1) + 1)
    if len(win) < 3 or not np.all(psd[win] > 0):
        return default
    c2, c1, _ = np.polyfit((f[win] - f[k]) / df, np.log10(psd[win]), 2)
    if c2 >= 0:
        return default
    p = -c1 / (2 * c2)
    return float(f[k] + p * df) if abs(p) <= 1.0 else default


def window_hz(mode_hz: float, zeta: float | None, df: float) -> float:
    """Half-width of the tracking window: 3 ζ f_n (the geometric filtering of the track input
    moves a bin's peak by up to about the half-power bandwidth), at most 6 % of f_n (so a lobe at
    6.7 Hz can never stand for a bending mode at 8.45 Hz) and at least 3.5 bins (a peak needs a
    bin either side)."""
    hw = min(3.0 * (zeta or 0.05) * mode_hz, 0.06 * mode_hz)
    return float(max(hw, 3.5 * df))


@dataclass
class Mode:
    """A mode of the carbody identified from a whole session (``modes`` in the JSON)."""

    name: str  # bounce, bending, or the band's label when it cannot be named
    band_hz: tuple[float, float]
    frequency_hz: float | None
    damping_ratio: float | None
    frequency_ci: tuple[float, float] | None
    damping_ratio_ci: tuple[float, float] | None
    identified: bool
    reason: str | None
    method: str
    channels: tuple[str, ...]
    naming: str  # how the name was decided
    sequences: int  # clean sequences pooled
    phase_deg: float | None = None  # cross-spectrum phase at the mode (polarity-corrected), 2+ channels
    coherence: float | None = None
    prominence_db: float | None = None
    damping_note: str | None = None  # why damping_ratio is null for an identified mode
    shape_prominence_db: float | None = None  # what the fitted mode alone would stand in its band

    def tracking_prominence_db(self, min_prominence_db: float) -> float:
        """The prominence a tracked peak needs: ``min_prominence_db``, or half of what this mode
        can show in its band when that is lower (a broad mode never stands 10 dB)."""
        if self.shape_prominence_db is None:
            return min_prominence_db
        return float(min(min_prominence_db, 0.5 * self.shape_prominence_db))

    def to_json(self) -> dict:
        return {"name": self.name, "frequency_hz": self.frequency_hz, "damping_ratio": self.damping_ratio,
                "damping_ratio_ci": list(self.damping_ratio_ci) if self.damping_ratio_ci else None,
                "frequency_ci": list(self.frequency_ci) if self.frequency_ci else None, "method": self.method,
                "channels": list(self.channels), "identified": self.identified, "reason": self.reason,
                "band_hz": list(self.band_hz), "naming": self.naming, "sequences": self.sequences,
                "phase_deg": self.phase_deg, "coherence": self.coherence, "prominence_db": self.prominence_db,
                "damping_note": self.damping_note, "shape_prominence_db": self.shape_prominence_db}


def quantile90(dof: int | None) -> float:
    """Two-sided 90 % quantile: Student's t with ``dof`` degrees of freedom, normal for None."""
    if dof is None:
        return Z90
    from processing.analysis.dsp import t_quantile

    return t_quantile(0.95, max(int(dof), 1))


def intervals90(fit: "FitResult", j: int) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
    """The 90 % intervals (f, ζ) of the fit's j-th mode, or None for each that the fit cannot
    give: no covariance, a parameter on a bound (variance 0: a degenerate interval) or
    undetermined (infinite or not finite), or an interval that leaves the physical range."""
    if fit.sd_frequency is None or fit.sd_log_damping is None:
        return None, None
    fn, z = fit.frequency_hz[j], fit.damping_ratio[j]
    sf, sz = fit.sd_frequency[j], fit.sd_log_damping[j]
    q = quantile90(fit.interval_dof)
    fci = zci = None
    if math.isfinite(sf) and sf > 0 and q * sf < 0.5 * fn:
        fci = (fn - q * sf, fn + q * sf)
    if math.isfinite(sz) and 0 < q * sz < 5.0 and math.isfinite(z) and z > 0:  # beyond a factor e⁵ either way the interval says nothing
        zci = (z * math.exp(-q * sz), z * math.exp(q * sz))
    return fci, zci


def identify(f: np.ndarray, psds: np.ndarray, bands: list[tuple[float, float]], labels: list[str], df: float, *,
             min_prominence_db: float, channels: tuple[str, ...] = (), spectra: list[SpectrumGroup] | None = None,
             segments_per_psd: int = 3, with_intervals: bool = True) -> tuple[list[Mode], FitResult | None, np.ndarray | None]:
    """Identify one mode per band from the stack of sequence PSDs ``psds`` (n_seq × n_f, time
    order, Welch with ``segments_per_psd`` Hann segments of 1/df each). The modes are found on
    their mean; the fit uses ``spectra`` (e.g. long-segment groups plus the sequences they do
    not cover, :func:`sequence_group`) or, by default, the sequences' PSDs as one group.
    Returns (modes in band order, the fit, the pooled PSD)."""
    n = 0 if psds is None else len(psds)
    if n < MIN_SEQUENCES or f is None or len(f) < 3:
        return [Mode(lab, band, None, None, None, None, False, "too_few_sequences", METHOD, channels, "configured band", n)
                for lab, band in zip(labels, bands)], None, None
    pooled = psds.mean(axis=0)
    starts: list[tuple[int, float, float, float]] = []  # (band index, f0, ζ0, prominence)
    modes: list[Mode | None] = [None] * len(bands)
    for i, (lab, band) in enumerate(zip(labels, bands)):
        idx = np.flatnonzero((f >= band[0]) & (f <= band[1]))
        if len(idx) < 5:
            modes[i] = Mode(lab, band, None, None, None, None, False, "no_local_maximum", METHOD, channels, "configured band", n)
            continue
        lo, hi = idx[0], idx[-1]
        inner = [k for k in range(lo + 1, hi) if pooled[k] > pooled[k - 1] and pooled[k] >= pooled[k + 1]]
        if not inner:
            modes[i] = Mode(lab, band, None, None, None, None, False, "no_local_maximum", METHOD, channels, "configured band", n)
            continue
        proms = [_prominence_db(pooled, k, lo, hi) for k in inner]
        j = int(np.argmax(proms))
        if proms[j] < min_prominence_db:
            modes[i] = Mode(lab, band, None, None, None, None, False, "below_prominence", METHOD, channels,
                            "configured band", n, prominence_db=float(proms[j]))
            continue
        k = inner[j]
        f0, h = parabola3(f, pooled, k)
        # half-power width for a starting ζ (broadened by the window; the fit models that)
        a, b = k, k
        while a > lo and pooled[a] > 0.5 * h:
            a -= 1
        while b < hi and pooled[b] > 0.5 * h:
            b += 1
        z0 = min(max((f[b] - f[a]) / (2 * f0) * 0.8, 0.005), 0.3)
        starts.append((i, f0, z0, float(proms[j])))
    fit = None
    if starts:
        sb = [bands[i] for i, *_ in starts]
        groups = [g for g in (spectra or []) if g is not None and g.segments > 0]
        if not groups:
            groups = [sequence_group(f, psds, df, segments_per_psd)]
        init = [(f0, z0) for _, f0, z0, _ in starts]
        if groups[0].segment_s > 1.5 / df:
            # long segments: start from the sequences' own fit (their kernel-modelled ζ), then refine
            pre = fit_whittle([sequence_group(f, psds, df, segments_per_psd)], init, sb, iterations=2, intervals=False)
            if pre.ok:
                init = list(zip(pre.frequency_hz, pre.damping_ratio))
        fit = fit_whittle(groups, init, sb, intervals=with_intervals)
        for j, (i, _, _, prom) in enumerate(starts):
            lab, band = labels[i], bands[i]
            if not fit.ok:
                modes[i] = Mode(lab, band, None, None, None, None, False, "fit_failed", METHOD, channels, "configured band", n,
                                prominence_db=prom)
                continue
            fn, z = fit.frequency_hz[j], fit.damping_ratio[j]
            fci = zci = None
            if not (math.isfinite(z) and z > 0.002 * 1.05) or not math.isfinite(fn):
                # ζ on its lower bound: a line (zero bandwidth), not a mode
                modes[i] = Mode(lab, band, fn, None, None, None, False, "at_bound", METHOD, channels, "configured band", n,
                                prominence_db=prom)
                continue
            if fit.unresolved[j]:
                modes[i] = Mode(lab, band, fn, None, None, None, True, None, METHOD, channels, "configured band", n,
                                prominence_db=prom, damping_note="narrower than the resolution (Δf): damping not resolved")
                continue
            if with_intervals:
                fci, zci = intervals90(fit, j)
                if fci is None or zci is None:
                    modes[i] = Mode(lab, band, fn, z, None, None, False, "no_interval", METHOD, channels,
                                    "configured band", n, prominence_db=prom)
                    continue
            modes[i] = Mode(lab, band, fn, z, fci, zci, True, None, METHOD, channels, "configured band", n,
                            prominence_db=prom)
        for j, (i, *_rest) in enumerate(starts):
            found = modes[i]
            if found is not None and found.identified and fit.params is not None:
                found.shape_prominence_db = shape_prominence_db(f, fit.params[5 * j:5 * j + 5], bands[i], df)
    return [m for m in modes if m is not None], fit, pooled


def name_by_phase(modes: list[Mode], phase_deg: list[float | None], coherence: list[float | None], *,
                  min_coherence: float = 0.5) -> tuple[list[str], str]:
    """Names from the mode shape between a mid-carbody channel and one towards an end: in phase
    (|phase| < 90°) is bounce, in antiphase bending. Falls back to the bands (and says why) when
    a mode's coherence is low or two modes would get the same name."""
    names, how = [], "phase between channels (in phase: bounce, antiphase: bending)"
    for m, ph, co in zip(modes, phase_deg, coherence):
        if not m.identified or ph is None or co is None or co < min_coherence:
            return [m.name for m in modes], "configured band (coherence too low at a mode to name it by phase)"
        names.append("bounce" if abs(ph) < 90.0 else "bending")
    if len(set(names)) != len(names):
        return [m.name for m in modes], "configured band (the phases give two modes the same shape)"
    return names, how


def _sampled_oscillator(fn: float, zeta: float, fs: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The velocity of x'' + 2ζω x' + ω² x = w(t) (w continuous white noise) sampled every 1/fs,
    exactly: the state recursion x_k = Φ x_{k−1} + η_k (Φ = e^{A/fs}, η ~ N(0, Q), Q by Van
    Loan's method) written as two filters of independent unit white noises, (b1, b2, a)."""
    from scipy.linalg import cholesky, expm

    w = 2 * math.pi * fn
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    BB = np.array([[0.0, 0.0], [0.0, 1.0]])
    M = expm(np.block([[-A, BB], [np.zeros((2, 2)), A.T]]) / fs)
    phi = M[2:, 2:].T
    Q = phi @ M[:2, 2:]
    L = cholesky((Q + Q.T) / 2, lower=True)
    a = np.array([1.0, -np.trace(phi), np.linalg.det(phi)])
    # velocity = [0 1] (I − Φ z⁻¹)⁻¹ L ε: numerator L2i + (φ21 L1i − φ11 L2i) z⁻¹ for noise i
    b = [np.array([L[1, i], phi[1, 0] * L[0, i] - phi[0, 0] * L[1, i]]) for i in range(2)]
    return b[0], b[1], a


def synthetic_psd(f: np.ndarray, sample_rate_hz: float, modes, noise_rms: float = 0.0) -> np.ndarray:
    """The exact one-sided PSD of :func:`synthetic_modal_response` at ``f`` (before the random
    normalisation to each mode's r.m.s., which this applies from the exact variance)."""
    from scipy import signal

    f = np.asarray(f, float)
    out = np.full(f.shape, noise_rms ** 2 / (sample_rate_hz / 2))
    for fn, zeta, amp in modes:
        b1, b2, a = _sampled_oscillator(fn, zeta, sample_rate_hz)
        p = np.zeros(f.size)
        for b in (b1, b2):
            _, h = signal.freqz(b, a, worN=np.abs(f.ravel()), fs=sample_rate_hz)
            p += np.abs(h) ** 2
        var = float(sum(np.sum(signal.dimpulse((b, a, 1.0 / sample_rate_hz), n=20000)[1][0] ** 2) for b in (b1, b2)))
        out += (amp * amp / var) * 2.0 / sample_rate_hz * p.reshape(f.shape)
    return out


def synthetic_modal_response(sample_rate_hz: float, duration_s: float, modes, *, seed: int = 0,
                             noise_rms: float = 0.0) -> np.ndarray:
    """White noise through one resonance per ``(frequency_hz, damping_ratio, rms)`` of ``modes``,
    summed, plus white noise of ``noise_rms``: a synthetic operational response whose modal
    parameters are known exactly. Each resonance is the velocity of a single-degree-of-freedom
    oscillator under continuous white force, sampled exactly (:func:`_sampled_oscillator`), so
    its PSD is the continuous one, ∝ u² / ((1 − u²)² + (2ζu)²) with u = f/f_n (plus its
    aliases, under 1e-5 of the peak at 100 S/s), poles p = −ζω ± jω√(1 − ζ²):
    f_n = |p|/2π and ζ = −Re p/|p| are the truth, in the form the estimator models. (A digital
    band-pass with the same poles is not: its spectrum differs from the continuous one by a
    slow tilt that moves a broad mode, ζ 0.2 at 1.75 Hz read 3 % low, ζ 0.05 at 8.45 Hz 0.025 Hz
    high.)"""
    from scipy import signal

    rng = np.random.default_rng(seed)
    n = int(round(duration_s * sample_rate_hz))
    out = noise_rms * rng.standard_normal(n)
    for fn, zeta, amp in modes:
        b1, b2, a = _sampled_oscillator(fn, zeta, sample_rate_hz)
        y = signal.lfilter(b1, a, rng.standard_normal(n)) + signal.lfilter(b2, a, rng.standard_normal(n))
        out += amp * y / np.std(y)
    return out


SSI_METHOD = ("SSI-cov (Peeters & De Roeck 1999) of the decimated contiguous clean runs, orders "
              "stabilised, lines (ζ ≤ 0.002, kurtosis of a sinusoid, wheel orders, fixed lines) excluded; "
              "90 % intervals by the delete-one-block jackknife over independent blocks (Student t, blocks − 1 dof)")
REASONS.update({
    "line": "the only stable candidate in the band is a line (no bandwidth, a sinusoid's kurtosis, a wheel order "
            "k·V/(πD) or a fixed line): not a mode",
    "at_bound": "the fitted damping sits on its bound: a line or an unresolved peak, not a mode",
    "no_stable_pole": "no pole of the subspace model is stable across model orders in the band (absent or too weak)",
})


def identify_ssi(runs: list[np.ndarray], fs: float, bands: list[tuple[float, float]], labels: list[str],
                 speeds: list[list[float | None]] | None, channels: tuple[str, ...], sequences: int,
                 df: float = 0.1, wheel_diameter_m: float | None = None,
                 fixed_lines_hz: tuple[float, ...] | None = None) -> tuple[list[Mode], list[dict], dict]:
    """The modes of the configured bands by SSI-cov on the decimated runs (processing.analysis.ssi),
    as :class:`Mode`; also the lines found and a summary (which records the wheel diameter and
    fixed lines used; None: ssi's defaults). Never raises: an unexpected failure
    gives every mode ``fit_failed`` (and is logged)."""
    import logging

    from processing.analysis import ssi

    d_m = ssi.WHEEL_DIAMETER_M if wheel_diameter_m is None else float(wheel_diameter_m)
    fixed = ssi.FIXED_LINES_HZ if fixed_lines_hz is None else tuple(float(v) for v in fixed_lines_hz)
    try:
        sm, lines, blocks = ssi.identify_session(runs, fs, bands, speeds, d_m, fixed)
    except Exception:  # never lose the session's analysis to the identification
        logging.getLogger(__name__).exception("SSI-cov identification failed")
        return [Mode(lab, band, None, None, None, None, False, "fit_failed", SSI_METHOD, channels, "configured band",
                     sequences) for lab, band in zip(labels, bands)], [], {}
    modes = []
    for lab, band, m in zip(labels, bands, sm):
        mode = Mode(lab, band, m.frequency_hz, m.damping_ratio, m.frequency_ci, m.damping_ratio_ci, m.identified,
                    m.reason, SSI_METHOD, channels, "configured band", sequences)
        if m.identified and m.frequency_hz and m.damping_ratio:
            # what the mode alone can stand in its band on the sequences' Δf (its pole pair seen in
            # velocity: a1 only), for the tracking's prominence (a broad bounce never stands 10 dB)
            grid = np.arange(0.0, band[1] + 2 * df, df)
            mode.shape_prominence_db = shape_prominence_db(grid, np.array([m.frequency_hz, math.log(m.damping_ratio), 0.0, 1.0, 0.0]),
                                                           band, df)
        modes.append(mode)
    summary = {"blocks": len(blocks), "blocks_identified": {lab: m.blocks for lab, m in zip(labels, sm)},
               "sample_rate_hz": fs, "wheel_diameter_m": d_m, "fixed_lines_hz": list(fixed)}
    return modes, lines, summary
