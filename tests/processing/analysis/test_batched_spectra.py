"""The bulk read path and the batched spectra (issue 25) against the block-by-block reading and
per-sequence spectra they replace, on a session recorded through the real recorder.

Tolerances: the batched and per-sequence spectra are the same float64 operations on the same
samples (segment means, Hann window, real FFT, mean over segments); only the FFT library's
row-batched code and the order of summation may round differently, at about 1e-16 relative per
operation on a few thousand terms. ``rtol=1e-12`` leaves 4 orders of magnitude above that and
is still 9 orders below any figure the analysis reports (to 3-4 digits). Against
``scipy.signal.welch`` itself (an independent implementation: its own detrend and scaling
code) ``rtol=1e-9``.
"""

import numpy as np
from scipy import signal

from logger.reader import Recording, load_channel
from processing.analysis.comfort import sequence_spectrum, sequence_spectrum_many
from processing.analysis.session import AnalysisConfig, analyse, sequence_spans
from processing.analysis.spectra import welch_psd, welch_psd_many


def test_channel_runs_are_the_blocks(short_run):
    rec = Recording(short_run)
    ch = rec.channels[0]
    blocks = list(rec.blocks(ch))
    runs = list(rec.channel_runs(ch))
    assert len(blocks) > 900  # 100 s of 0.1-s blocks
    assert sum(len(r.block_offsets) for r in runs) == len(blocks)
    samples = np.concatenate([r.samples for r in runs])
    assert samples.tobytes() == np.concatenate([b.samples for b in blocks]).tobytes()
    firsts = [r.first_sample_index + int(o) for r in runs for o in r.block_offsets]
    times = [int(t) for r in runs for t in r.block_times_ns]
    assert firsts == [b.first_sample_index for b in blocks]
    assert times == [b.first_sample_time_ns for b in blocks]
    # a time inside a block: its block's first-sample time plus the offset at the rate
    r, b = runs[0], blocks[1]
    pos = int(r.block_offsets[1]) + 7
    assert r.time_ns(pos) == b.first_sample_time_ns + int(round(7 * 1e9 / b.sample_rate_hz))


def test_sequence_spans_start_where_the_blocks_say(short_run):
    rec = Recording(short_run)
    ch = rec.channels[0]
    rate = float(rec.session["sample_rate_hz"])
    n_seq = int(20 * rate)
    idx, x = load_channel(rec, ch)
    blocks = list(rec.blocks(ch))
    spans = list(sequence_spans(rec, ch, n_seq))
    assert [len(s[3]) for s in spans] == [n_seq] * 5
    for start, t, fs, xs, by_gap in spans:
        b = next(b for b in blocks if b.first_sample_index <= start < b.first_sample_index + len(b.samples))
        assert t == b.first_sample_time_ns + int(round((start - b.first_sample_index) * 1e9 / fs))
        assert not by_gap
        k = int(np.searchsorted(idx, start))
        assert xs.tobytes() == x[k:k + n_seq].tobytes()


def test_batched_spectra_equal_per_sequence_ones(short_run):
    rec = Recording(short_run)
    cfg = AnalysisConfig()
    a = analyse(rec, cfg)
    idx, x = load_channel(rec, a.channel)
    rate = a.sample_rate_hz
    n_seq = int(cfg.sequence_s * rate)
    nperseg = int(rate / cfg.df_hz)
    full = [s for s in a.sequences if s.duration_s >= cfg.sequence_s]
    assert len(full) == 5
    X = np.stack([x[int(np.searchsorted(idx, s.start_sample_index)):][:n_seq].astype(np.float64) for s in full])
    f_many, p_many = welch_psd_many(X, rate, cfg.df_hz, cfg.psd_max_hz)
    fs_many, s_many = sequence_spectrum_many(X, rate)
    for s, row, pm, sm in zip(full, X, p_many, s_many):
        f, p = welch_psd(row, rate, cfg.df_hz, cfg.psd_max_hz)
        np.testing.assert_array_equal(f, f_many)
        np.testing.assert_allclose(pm, p, rtol=1e-12, atol=0)
        np.testing.assert_allclose(s.psd, p, rtol=1e-12, atol=0)  # what the analysis kept
        fw, pw = signal.welch(row, fs=rate, window="hann", nperseg=nperseg, noverlap=nperseg // 2)
        np.testing.assert_allclose(s.psd, pw[:len(p)], rtol=1e-9, atol=0)
        fx, sx = sequence_spectrum(row, rate)
        np.testing.assert_allclose(np.abs(sm - sx), 0.0, atol=1e-12 * np.abs(sx).max())
        assert s.rms_ms2 == float(np.sqrt(np.mean(row * row)))
    # the comparisons above are not between zeros
    assert max(float(np.max(s.psd)) for s in full) > 1e-6


class _View:
    """A recording seen through another object (as the replay's tee does): only ``blocks``."""

    def __init__(self, rec):
        self._rec = rec
        self.blocks_read = 0

    def __getattr__(self, name):
        return getattr(self._rec, name)

    def blocks(self, channel):
        for b in self._rec.blocks(channel):
            self.blocks_read += 1
            yield b


def test_a_recording_view_is_read_through_its_blocks(short_run):
    """The replay hands the analysis a view whose ``blocks`` it tees: the analysis must read the
    channel through it (else the replay reads the channel a second time), with the same result."""
    rec = Recording(short_run)
    view = _View(rec)
    a, b = analyse(rec), analyse(view)  # type: ignore[arg-type]
    assert view.blocks_read == rec.message_count(f"/accel/{a.channel}") > 900
    assert [s.to_json() for s in b.sequences] == [s.to_json() for s in a.sequences]
    for sa, sb in zip(a.sequences, b.sequences):
        np.testing.assert_array_equal(sa.psd, sb.psd)
