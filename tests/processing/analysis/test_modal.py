"""Session-level modal identification and per-bin / per-sequence tracking (processing.analysis.modal).

Synthetic modal responses (``processing.analysis.modal.synthetic_modal_response``: white noise through
resonances whose poles are exact, so f_n and ζ are known) go through the same Welch PSDs as a
recording's 20-s sequences; the criteria are issue 13's."""

import dataclasses
import math

import numpy as np
import pytest

from processing.analysis import modal
from processing.analysis.spectra import amplitude_spectrum, welch_psd

FS, DF = 100.0, 0.1
BANDS = [(0.8, 2.5), (6.0, 12.0)]


def _sequence_psds(x, fs=FS, seq_s=20.0):
    seqs = x[: len(x) // int(seq_s * fs) * int(seq_s * fs)].reshape(-1, int(seq_s * fs))
    f = welch_psd(seqs[0], fs, DF, 50.0)[0]
    return f, np.array([welch_psd(s, fs, DF, 50.0)[1] for s in seqs])


def assert_has_intervals(m):
    """An identified mode carries both finite 90 % intervals around its estimates, or says why
    not (``damping_note``): never a bare None."""
    assert m.identified, (m.name, m.reason)
    if m.damping_note is None:
        assert m.frequency_ci is not None and m.damping_ratio_ci is not None, (
            f"{m.name} identified without its intervals and without a damping_note: f {m.frequency_ci}, ζ {m.damping_ratio_ci}")
        assert m.frequency_ci[0] < m.frequency_hz < m.frequency_ci[1], (m.name, m.frequency_hz, m.frequency_ci)
        assert m.damping_ratio_ci[0] < m.damping_ratio < m.damping_ratio_ci[1], (m.name, m.damping_ratio, m.damping_ratio_ci)


CASES = [(0.05, 0.01), (0.1, 0.02), (0.2, 0.05)]  # (bounce ζ at 1.75 Hz, bending ζ at 8.45 Hz): each mode's range on a carbody
LONG_S = 160.0  # AnalysisConfig.modal_segment_s


def _run(zb, ze, minutes, seeds, long=True):
    """Per seed and mode: (f error, ζ relative error, ζ covered, f covered) for bounce (1.75 Hz,
    ζ zb) and bending (8.45 Hz, ζ ze), identified as a session is: long segments over the
    contiguous record, the 20-s sequences' PSDs for the starting values."""
    out = []
    for seed in seeds:
        x = modal.synthetic_modal_response(FS, minutes * 60, [(1.75, zb, 1.0), (8.45, ze, 0.5)], seed=1000 + seed, noise_rms=0.01)
        f, psds = _sequence_psds(x)
        spectra = [modal.long_segment_group(x, FS, LONG_S, 20.0)] if long else None
        modes, fit, _ = modal.identify(f, psds, BANDS, ["bounce", "bending"], DF, min_prominence_db=3.0, spectra=spectra)
        assert fit.ok and all(m.identified for m in modes), [(m.name, m.reason) for m in modes]
        row = []
        for m, (fn, z) in zip(modes, ((1.75, zb), (8.45, ze))):
            assert_has_intervals(m)
            row.append((m.frequency_hz - fn, m.damping_ratio / z - 1, m.damping_ratio_ci[0] <= z <= m.damping_ratio_ci[1],
                        m.frequency_ci[0] <= fn <= m.frequency_ci[1]))
        out.append(row)
    return np.array(out, dtype=float)  # (seed, mode, [df, dz rel, zeta covered, f covered])


@pytest.mark.parametrize("zb, ze", CASES)
def test_session_modes_20_minutes_few_seeds(zb, ze):
    """20 min, 4 seeds (the quick suite's share of the 20-seed study below): ζ within 10 % in
    every seed, for both modes, at both ends of their ranges; f within 0.02 Hz for the light
    modes, 0.035 Hz for the broad ones (their scatter at 20 min is 0.009–0.014 Hz)."""
    r = _run(zb, ze, 20, range(4))
    assert np.all(np.abs(r[:, :, 0]) <= (0.02 if (zb, ze) == (0.05, 0.01) else 0.035)), np.round(r[:, :, 0], 4)
    assert np.all(np.abs(r[:, :, 1]) <= 0.10), np.round(r[:, :, 1], 3)


@pytest.mark.slow
@pytest.mark.parametrize("zb, ze", CASES)
def test_session_modes_20_minutes(zb, ze):
    """Issue 13's criterion, 20 seeds × 20 min: ζ within 10 % in every seed, the nominal 90 %
    intervals of ζ and f covering the truth in at least 15 of 20, no bias beyond the scatter's
    standard error, f within 0.02 Hz for the light modes in every seed (the broad ones, ζ 0.2
    bounce and ζ 0.05 bending, scatter 0.009–0.014 Hz: within 0.035 Hz). Measured, and the
    statistical bound, in docs/analysis.md."""
    r = _run(zb, ze, 20, range(20))
    for j, name in enumerate(("bounce", "bending")):
        assert r[:, j, 2].sum() >= 15, (name, "ζ interval coverage", r[:, j, 2].sum())
        assert r[:, j, 3].sum() >= 15, (name, "f interval coverage", r[:, j, 3].sum())
        assert np.all(np.abs(r[:, j, 1]) <= 0.10), (name, np.round(r[:, j, 1], 3))
        assert abs(np.mean(r[:, j, 1])) < 3 * np.std(r[:, j, 1]) / math.sqrt(len(r)) + 0.01, (name, "bias")
    light = (zb, ze) == (0.05, 0.01)
    assert np.all(np.abs(r[:, :, 0]) <= (0.02 if light else 0.035)), np.round(r[:, :, 0], 4)


@pytest.mark.slow
@pytest.mark.parametrize("zb, ze", CASES)
def test_session_modes_60_minutes(zb, ze):
    """60 min, 20 seeds: ζ within 10 % in every seed, the intervals covering ζ and f in at least
    15 of 20; f within 0.02 Hz in every seed for the light and middle cases (the broad bending,
    ζ 0.05, scatters 0.009 Hz: within 0.03)."""
    r = _run(zb, ze, 60, range(20))
    assert np.all(np.abs(r[:, :, 1]) <= 0.10), np.round(r[:, :, 1], 3)
    assert np.all(np.abs(r[:, :, 0]) <= (0.03 if ze >= 0.05 else 0.02)), np.round(r[:, :, 0], 4)
    assert np.all(r[:, :, 3].sum(axis=0) >= 15), r[:, :, 3].sum(axis=0)
    assert np.all(r[:, :, 2].sum(axis=0) >= 15), r[:, :, 2].sum(axis=0)


@pytest.mark.slow
@pytest.mark.parametrize("zb, ze", CASES)
def test_session_modes_3_hours(zb, ze):
    """A session of the length of a Bucharest–Constanța run (3 h), 20 seeds: every criterion
    of issue 13 in every seed for every case — f within 0.02 Hz (the broad modes too: their
    scatter falls as 1/√T, 0.003–0.004 Hz here), ζ within 10 %, the intervals covering ζ and f
    in at least 15 of 20."""
    r = _run(zb, ze, 180, range(20))
    assert np.all(np.abs(r[:, :, 0]) <= 0.02), np.round(r[:, :, 0], 4)
    assert np.all(np.abs(r[:, :, 1]) <= 0.10), np.round(r[:, :, 1], 3)
    assert np.all(r[:, :, 3].sum(axis=0) >= 15), r[:, :, 3].sum(axis=0)
    assert np.all(r[:, :, 2].sum(axis=0) >= 15), r[:, :, 2].sum(axis=0)


def test_sequence_psds_alone_are_unbiased_too():
    """Without contiguous runs (the 20-s sequences' 10-s Welch PSDs only, as when pooling
    sessions) the same likelihood with the window modelled: ζ within 10 %, f within 0.02 Hz
    (bending ζ 0.02, bounce ζ 0.1, 3 seeds)."""
    r = _run(0.1, 0.02, 20, range(3), long=False)
    assert np.all(np.abs(r[:, :, 1]) <= 0.10) and np.all(np.abs(r[:, :, 0]) <= 0.02), np.round(r, 3)


@pytest.mark.parametrize("segment_s", [160.0, 10.0])
def test_fit_models_the_window_exactly(segment_s):
    """On the generator's exact expected periodogram (its PSD convolved with the Hann kernel)
    the fit returns the poles — f within 1e-4 Hz, ζ within 0.1 % — for long and for 10-s
    segments: the window's resolution is modelled, not left in ζ, and the generator is the
    continuous model the estimator fits (a digital band-pass with the same poles read a broad
    bounce's ζ 3 % low)."""
    d = 1.0 / segment_s
    f = np.arange(0, 50.0001, d)
    half, over = modal._LONG_KERNEL if segment_s >= modal._LONG_SEGMENT_S else modal._SHORT_KERNEL
    nu, kern = modal.hann_kernel(half, over)
    for truth in (((1.75, 0.2), (8.45, 0.01)), ((1.75, 0.05), (8.45, 0.05))):
        expected = modal.synthetic_psd(f[:, None] + nu[None, :] * d, FS, [(fn, z, g) for (fn, z), g in zip(truth, (1.0, 0.5))],
                                       0.01) @ kern
        g = modal.SpectrumGroup(f, expected, 10.0, segment_s, 10, 0.0)
        fit = modal.fit_whittle([g], [(1.7, 0.1), (8.5, 0.03)], BANDS)
        assert fit.ok
        assert fit.frequency_hz == pytest.approx([t[0] for t in truth], abs=1e-4)
        assert fit.damping_ratio == pytest.approx([t[1] for t in truth], rel=1e-3)
    # the half-power ζ read off a 10-s spectrum (what the old analysis did) is the window's
    from processing.analysis.spectra import find_peak

    f10 = np.arange(0, 50.0001, 0.1)
    nu, kern = modal.hann_kernel(*modal._SHORT_KERNEL)
    e10 = modal.synthetic_psd(f10[:, None] + nu[None, :] * 0.1, FS, [(8.45, 0.01, 0.5)], 0.01) @ kern
    assert find_peak(f10, e10, (6.0, 12.0), 0.2).damping_ratio is None  # narrower than 3 bins: never reportable


def test_generator_has_its_stated_spectrum():
    """The synthetic response's Welch PSD over an hour is the exact PSD the test above fits
    (ratio 1 within 3 % on average over the modal bands, each bin within its χ² scatter)."""
    from scipy import signal

    modes = [(1.75, 0.1, 1.0), (8.45, 0.02, 0.5)]
    x = modal.synthetic_modal_response(FS, 3600, modes, seed=5, noise_rms=0.01)
    f, p = signal.welch(x, FS, "hann", 1000, 500, detrend="constant")
    nu, kern = modal.hann_kernel(*modal._SHORT_KERNEL)
    e = modal.synthetic_psd(f[:, None] + nu[None, :] * 0.1, FS, modes, 0.01) @ kern
    sel = (f > 0.8) & (f < 12)
    ratio = p[sel] / e[sel]
    assert abs(np.mean(ratio) - 1) < 0.03 and np.std(ratio) < 0.1


def test_long_segments_are_welch_over_runs():
    """The streaming long-segment periodograms equal scipy.signal.welch over each contiguous run
    (fed sequence by sequence), a break starts a new run, and K is Welch's overlap-corrected
    count; members of runs shorter than one segment are not covered."""
    from scipy import signal

    rng = np.random.default_rng(3)
    fs, seg = 50.0, 40.0
    runs = [rng.standard_normal(int(200 * fs)), rng.standard_normal(int(100 * fs)), rng.standard_normal(int(20 * fs))]
    acc = modal.LongSegments(fs, seg, 10.0)
    k = 0
    for r in runs:
        for i, chunk in enumerate(np.split(r, len(r) // int(20 * fs))):
            acc.add(chunk, member=k, contiguous=i > 0)
            k += 1
    g = acc.group()
    n = acc.nperseg
    ws = [signal.welch(r, fs, "hann", n, n // 2, detrend="constant") for r in runs[:2]]
    counts = [(len(r) - n) // (n - n // 2) + 1 for r in runs[:2]]
    expect = (ws[0][1] * counts[0] + ws[1][1] * counts[1]) / sum(counts)
    assert g.segments == sum(counts) and acc.runs == counts
    assert np.allclose(g.psd, expect[:len(g.f)], rtol=1e-9)
    assert acc.covered == list(range(15))  # 10 + 5 sequences; the 20-s run gave no segment
    assert modal.welch_overlap_correlation(n) == pytest.approx(1 / 36, rel=1e-6)
    assert g.k_eff == pytest.approx(sum(counts) ** 2 / sum(c + 2 / 36 * (c - 1) for c in counts))


def test_neighbouring_bins_correlate_as_the_window_says():
    """The sandwich's bin correlations: on a flat spectrum the powers of Hann bins 1, 2, 3 apart
    correlate by 4/9, 1/36, 0 — checked against periodograms of white noise."""
    nu, k0 = modal.hann_kernel(6, 8)
    ks = modal._cross_kernels(nu)
    assert [float(np.sum(km)) ** 2 / float(np.sum(k0)) ** 2 for km in ks] == pytest.approx([4 / 9, 1 / 36, 0.0], abs=2e-3)
    from scipy import signal

    x = np.random.default_rng(0).standard_normal((4000, 256))
    p = np.abs(np.fft.rfft(x * signal.get_window("hann", 256), axis=1)) ** 2
    c = [np.corrcoef(p[:, 40], p[:, 40 + m])[0, 1] for m in (1, 2, 3)]
    assert c == pytest.approx([4 / 9, 1 / 36, 0.0], abs=0.05)


def test_hann_kernel_is_the_welch_window():
    """The analytic kernel equals the squared DTFT of the periodic Hann window of a segment."""
    from scipy import signal

    nu, k = modal.hann_kernel()
    n = 2000
    w = signal.get_window("hann", n)
    dtft = np.abs(np.exp(-2j * np.pi * np.outer(nu, np.arange(n)) / n) @ w) ** 2
    assert np.allclose(k, dtft / dtft.sum(), atol=1e-5)


def _flat_with_bump(db):
    f = np.arange(0, 20.0001, DF)
    psd = np.full_like(f, 1e-4) * (1 + 0.0 * f)
    k = 17  # 1.7 Hz
    psd[k] *= 10 ** (db / 10)
    return f, psd


def test_a_002_db_peak_is_no_mode():
    f, psd = _flat_with_bump(0.02)
    t = modal.track_mode(f, psd, f[17], 0.3, (0.8, 2.5), 10.0)
    assert not t.identified and t.frequency_hz is None and t.reason == "below_prominence"
    assert t.prominence_db == pytest.approx(0.02, abs=1e-6)
    assert t.level == pytest.approx(psd[17], rel=1e-9)  # the level at the mode is still given
    modes, _, _ = modal.identify(f, np.vstack([psd] * 10), [(0.8, 2.5)], ["bounce"], DF, min_prominence_db=3.0)
    assert not modes[0].identified and modes[0].reason == "below_prominence" and modes[0].frequency_hz is None


def test_tracking_reasons():
    f = np.arange(0, 20.0001, DF)
    shoulder = 1e-3 / (1 + ((f - 6.7) / 0.3) ** 2) + 1e-6  # a lobe at 6.7 Hz, nothing at 8.45
    t = modal.track_mode(f, shoulder, 8.45, 0.4, (6.0, 12.0), 10.0)
    assert t.frequency_hz is None and t.reason == "at_window_edge"  # rising out of the window towards 6.7
    flat = np.full_like(f, 1e-6) * np.exp(-f / 5)  # monotone: no peak anywhere
    assert modal.track_mode(f, flat, 8.45, 0.4, (6.0, 12.0), 10.0).reason == "no_local_maximum"
    assert modal.track_mode(f, None, 8.45, 0.4, (6.0, 12.0), 10.0).reason == "no_spectrum"
    assert modal.track_mode(f, flat, None, 0.4, (6.0, 12.0), 10.0).reason == "not_in_session"
    assert set(modal.REASONS) >= {"no_spectrum", "too_few_sequences", "not_in_session", "no_local_maximum",
                                  "at_window_edge", "below_prominence", "fit_failed"}


@pytest.mark.parametrize("f0", [1.75, 1.73, 1.78, 8.45, 8.41])
def test_sine_amplitude_is_the_3_bin_estimate(f0):
    """A 0.1 m/s² sine anywhere between bins: the tracked peak's amplitude is 0.100–0.104 m/s²
    (the wide least-squares fits of the old analysis gave 0.043–0.144)."""
    fs = 2000.0
    t = np.arange(int(20 * fs)) / fs
    f, psd = welch_psd(0.1 * np.sin(2 * np.pi * f0 * t) + 1e-5 * np.random.default_rng(1).standard_normal(len(t)), fs, DF, 50)
    band = (0.8, 2.5) if f0 < 3 else (6.0, 12.0)
    tr = modal.track_mode(f, psd, f0, 0.3, band, 10.0, fit_halfwidth_hz=0.3)
    assert tr.identified and abs(tr.frequency_hz - f0) < 0.02
    assert 0.0995 <= float(amplitude_spectrum(tr.psd, DF)) <= 0.104


def test_a_pure_line_is_tracked_without_a_damping():
    """A sine is a line, not a resonance: identified, its ζ null (narrower than the resolution)."""
    fs = 500.0
    t = np.arange(int(200 * fs)) / fs
    x = 0.1 * np.sin(2 * np.pi * 1.75 * t) + 0.01 * np.random.default_rng(2).standard_normal(len(t))
    f, psds = _sequence_psds(x, fs)
    modes, _, _ = modal.identify(f, psds, [(0.8, 2.5)], ["bounce"], DF, min_prominence_db=3.0)
    m = modes[0]
    assert m.identified and abs(m.frequency_hz - 1.75) < 0.01
    assert m.damping_ratio is None and "resolution" in m.damping_note


def test_mode_json_shape():
    x = modal.synthetic_modal_response(FS, 600, [(1.75, 0.1, 1.0), (8.45, 0.02, 0.5)], seed=3, noise_rms=0.01)
    f, psds = _sequence_psds(x)
    modes, _, _ = modal.identify(f, psds, BANDS, ["bounce", "bending"], DF, min_prominence_db=3.0, channels=("z",))
    for m in modes:
        d = m.to_json()
        for key in ("name", "frequency_hz", "damping_ratio", "damping_ratio_ci", "frequency_ci", "method", "channels"):
            assert key in d
        lo, hi = d["damping_ratio_ci"]
        assert lo < d["damping_ratio"] < hi and d["channels"] == ["z"] and d["identified"] and d["reason"] is None
        assert not math.isnan(d["shape_prominence_db"])
    assert dataclasses.replace(modes[0], name="x").name == "x"


def test_bins_of_enough_sequences_get_their_own_damping():
    """A bin of 30 sequences (10 min) at one speed: ζ of each mode from the bin's mean PSD,
    near the truth, with an interval around it; a bin of 10 sequences gets none."""
    from processing.analysis.session import AnalysisConfig, Sequence, session_modes, speed_bins, track_sequence

    cfg = AnalysisConfig()
    x = modal.synthetic_modal_response(FS, 1200, [(1.75, 0.1, 1.0), (8.45, 0.02, 0.5)], seed=77, noise_rms=0.01)
    f, psds = _sequence_psds(x)
    seqs = [Sequence(index=i, start_sample_index=i * 2000, start_time_ns=i * 20 * 10**9, start_utc="", duration_s=20.0,
                     speed_kmh=95.0 if i < 30 else 125.0, speed_min_kmh=None, speed_max_kmh=None, rms_ms2=1.0, peak_ms2=3.0,
                     crest_factor=3.0, bounce_hz=None, bounce_prominence_db=None, bending_hz=None, bending_prominence_db=None,
                     dominant=None, psd=p) for i, p in enumerate(psds[:40])]
    modes, _ = session_modes(seqs, f, cfg, ("z",))
    for s in seqs:
        track_sequence(s, f, modes, cfg)
    big, small = speed_bins(seqs, f, cfg, modes)
    assert (big.sequences, small.sequences) == (30, 10)
    for name, z in (("bounce", 0.1), ("bending", 0.02)):
        est, ci = getattr(big, f"{name}_damping"), getattr(big, f"{name}_damping_ci")
        assert abs(est / z - 1) < 0.2 and ci[0] < est < ci[1], (name, est, ci)
        assert getattr(small, f"{name}_damping") is None and getattr(small, f"{name}_identified")


def test_long_segments_decimate_exactly_and_flat():
    """At 2 kS/s the long segments are computed from samples decimated to about 4 × fmax by a
    FIR run across the sequences of a run: fed in 20-s sequences they equal the one-shot
    filtering of the whole run (no seams), the filter is flat to 1e-3 in power up to fmax and
    suppresses what would alias below fmax by 75 dB, and the result is Welch's PSD of the
    decimated run (plus one segment aligned to the run's end)."""
    from scipy import signal

    fs, fmax = 2000.0, 16.0
    x = np.random.default_rng(4).standard_normal(int(400 * fs))
    acc = modal.LongSegments(fs, 160.0, fmax)
    assert acc.q == 31 and acc.fs == pytest.approx(fs / 31)
    for i, chunk in enumerate(np.split(x, 20)):
        acc.add(chunk, contiguous=i > 0)
    g = acc.group()
    L = len(acc.fir)
    i0 = -(-(L - 1) // acc.q)
    d = signal.upfirdn(acc.fir, x, 1, acc.q)[i0:(len(x) - 1) // acc.q + 1]
    n, hop = acc.nperseg, acc.nperseg - acc.nperseg // 2
    starts = list(range(0, len(d) - n + 1, hop))
    if len(d) - starts[-1] - n >= n // 8:  # the run's end: one more segment aligned to it
        starts.append(len(d) - n)
    p = np.mean([signal.periodogram(d[s:s + n], acc.fs, "hann", detrend="constant")[1] for s in starts], axis=0)
    assert g.segments == len(starts) == 4 and np.allclose(g.psd, p[:len(g.f)], rtol=1e-9)
    assert 3.0 < g.k_eff < 4 / (1 + 2 / 36 * 3 / 4)  # the last two overlap by more than half
    fr, h = signal.freqz(acc.fir, worN=np.r_[np.linspace(0, fmax, 200), np.linspace(acc.fs - fmax, fs / 2, 400)], fs=fs)
    power = np.abs(h) ** 2
    assert np.all(np.abs(power[:200] - 1) < 1e-3) and np.all(power[200:] < 3e-8)
