"""Analysis of simulated recordings against the simulator's truth and the samples themselves."""

import dataclasses

import numpy as np
import pytest
from scipy import signal

from logger.reader import Recording, load_channel
from logger.recorder import Recorder
from logger.sources import AccelBlock, ChannelDescriptor
from processing import AnalysisError
from processing.analysis.session import AnalysisConfig, analyse
from processing.analysis.comfort import running_rms, wb_weighted
from processing.model.simulate import ModelWaveform
from processing.analysis.spectra import welch_psd
from processing.analysis.weighting import weighted_rms_from_psd


def test_bin_peaks_follow_the_model_simulation(model_run, model_analysis):
    """Each session mode tracked per well-filled bin: where the model's predicted PSD maximum at
    the bin's mean speed (the simulator's truth: it moves with speed by geometric filtering)
    stands near the mode, the bin's frequency is within ±0.1 Hz of it; where geometric
    filtering has pushed that maximum more than 0.5 Hz away (the bending at 150–160 km/h, the
    bounce at 20–30 km/h), the spectrum shows a filter lobe or shoulder, and the bin says "not
    identified" with a reason instead of reporting it (rewritten: the old analysis reported the
    band maximum, 6.7 Hz, as the bending)."""
    sim = Recording(model_run).parts[0].metadata["carbody.simulation"]
    truth = ModelWaveform(sim["params"], 2000.0)
    full = [b for b in model_analysis.bins if b.sequences >= 6]
    assert len(full) >= 5
    compared = {"bounce": 0, "bending": 0}
    for b in full:
        for name in ("bounce", "bending"):
            mode = next(m for m in model_analysis.modes if m.name == name)
            predicted = truth.predicted_peak_hz(name, b.speed_mean_kmh)
            hz, reason = getattr(b, f"{name}_hz"), getattr(b, f"{name}_reason")
            if abs(predicted - mode.frequency_hz) < 0.5:
                if hz is not None:
                    assert abs(hz - predicted) <= 0.1, (name, b.speed_mean_kmh, hz, predicted)
                    compared[name] += 1
            else:  # filtered out: never the shoulder
                assert hz is None and reason in ("below_prominence", "no_local_maximum", "at_window_edge"), (name, b.speed_mean_kmh, hz)
                assert getattr(b, f"{name}_level") is not None  # the level at the mode is still given
    assert compared["bounce"] >= 4 and compared["bending"] >= 4, compared
    shoulder = next(b for b in model_analysis.bins if b.speed_min_kmh == 150)
    assert shoulder.bending_hz is None and shoulder.bending_reason == "below_prominence"
    assert 6.5 < shoulder.bending_band_max_hz < 7.1  # the band maximum, reported under its own name


def test_sequence_rms_values_against_the_samples(model_run, model_analysis):
    rec = Recording(model_run)
    idx, x = load_channel(rec, model_analysis.channel)
    checked = 0
    for s in model_analysis.sequences[::5]:
        if s.duration_s < 20:
            continue
        lo = s.start_sample_index
        seg = x[lo:lo + 40_000].astype(np.float64)
        assert s.rms_ms2 == pytest.approx(np.sqrt(np.mean(seg**2)), rel=1e-6)
        # band-limited and Wb r.m.s. against the PSD route on the sequence's periodogram
        # (a_w² = ∫|W|² S df, ISO 8041-1 weighting), an independent computation (scipy)
        f, p = signal.periodogram(seg - seg.mean(), 2000.0)
        band = (f >= 0.5) & (f <= 20)
        assert s.rms_band_ms2 == pytest.approx(np.sqrt(np.sum(p[band]) * (f[1] - f[0])), rel=1e-6)
        assert s.rms_wb_ms2 == pytest.approx(float(weighted_rms_from_psd(f[1:], p[1:], "Wb")), rel=0.01)
        # the stored PSD is the Welch PSD of exactly these samples
        fw, pw = welch_psd(seg, 2000.0, 0.1, 50.0)
        assert np.allclose(s_psd(s), pw, rtol=1e-9)
        assert s.peak_ms2 == pytest.approx(np.max(np.abs(seg)), rel=1e-6)
        assert s.crest_factor == pytest.approx(s.peak_ms2 / s.rms_ms2)
        checked += 1
    assert checked >= 8


def s_psd(s):
    return s.psd


def test_sequence_speed_fields_and_flags(model_analysis):
    a = model_analysis
    for s in a.sequences:
        if s.speed_kmh is not None:
            assert s.speed_min_kmh <= s.speed_kmh <= s.speed_max_kmh
            assert ("speed_varying" in s.flags) == (s.speed_max_kmh - s.speed_min_kmh > 10.0)
    # flagged sequences are in the table, not in the bins
    flagged = [s for s in a.sequences if s.flags]
    assert flagged and sum(b.sequences for b in a.bins) == len(a.sequences) - len(flagged)
    assert sum(b.excluded for b in a.bins) <= len(flagged)
    inc = analyse(Recording(a.path), dataclasses.replace(a.config, include_flagged=True))
    assert sum(b.sequences for b in inc.bins) > sum(b.sequences for b in a.bins)


def test_bins_quartiles_and_dominant_mode(model_analysis):
    for obj in [*model_analysis.bins, *model_analysis.sequences]:
        # dominant: the identified mode with the larger level, null when neither is identified
        ident = {n: getattr(obj, f"{n}_level") for n in ("bounce", "bending") if getattr(obj, f"{n}_identified")}
        assert obj.dominant == (max(ident, key=ident.get) if ident else None)
        for n in ("bounce", "bending"):  # never a frequency beside "not identified"
            assert (getattr(obj, f"{n}_hz") is not None) == getattr(obj, f"{n}_identified")
            assert (getattr(obj, f"{n}_reason") is None) == getattr(obj, f"{n}_identified")
    assert any(not (s.bounce_identified and s.bending_identified) for s in model_analysis.sequences)  # the rule is exercised
    for b in model_analysis.bins:
        assert b.rms_q1_ms2 <= b.rms_ms2 <= b.rms_q3_ms2
    # thesis §8.2.3: the r.m.s. grows with speed
    r = [b.rms_ms2 for b in model_analysis.bins if b.sequences >= 6]
    assert r[0] < r[-1]


def test_comfort_zones_of_a_20_minute_run(model_run, model_analysis):
    a = model_analysis
    complete = [z for z in a.zones if z.complete]
    assert len(complete) == 4 and all(z.windows == 60 for z in complete)
    # the C_Cz of one sequence recomputed from its samples
    rec = Recording(model_run)
    idx, x = load_channel(rec, a.channel)
    s = a.sequences[30]
    seg = x[s.start_sample_index:s.start_sample_index + 40_000].astype(np.float64)
    y, fy = wb_weighted(seg, 2000.0)
    _, cc = running_rms(y, fy, 5.0, 1.0)
    assert len(cc) == 16 and s.cc_z_max == pytest.approx(cc.max())
    assert len(s.a_zp_ms2) == 4
    # N_MVZ of the first zone from its 60 values
    vals = [v for q in a.sequences if (q.start_time_ns - a.sequences[0].start_time_ns) < 300e9 for v in q.a_zp_ms2]
    assert complete[0].n_mvz == pytest.approx(6 * np.percentile(vals[:60], 95))


def test_chain_correction_divides_the_psd_by_the_chain(model_run, model_analysis):
    cfg = AnalysisConfig(chain_correction=True, ac_coupling_hz=0.5, sensor_highpass_hz=0.0)
    c = analyse(Recording(model_run), cfg)
    assert c.chain.applied and c.chain.ac_coupling_source == "configured"
    f = c.frequencies_hz
    k = int(np.argmin(np.abs(f - 1.0)))
    s0, s1 = model_analysis.sequences[20], c.sequences[20]
    assert s1.psd[k] / s0.psd[k] == pytest.approx(1 + 0.5**2, rel=1e-9)  # 1/|H|² of a 0.5 Hz high-pass at 1 Hz
    assert s1.rms_ms2 == s0.rms_ms2  # the samples' own r.m.s. is never corrected
    assert s1.rms_wb_ms2 > s0.rms_wb_ms2
    assert any("applied" in n for n in c.notes)
    # the simulated channel records no coupling: asked without values, nothing is applied, and it says so
    d = analyse(Recording(model_run), AnalysisConfig(chain_correction=True))
    assert not d.chain.applied and any("not applied" in n for n in d.notes)
    assert d.sequences[20].psd[k] == model_analysis.sequences[20].psd[k]


class SineSource:
    """An acquisition task without GPS: ``seconds`` of two sines on ``channels`` channels."""

    sample_rate_hz = 2000.0

    def __init__(self, seconds=45.0, channels=("z",)):
        self.seconds, self.channels = seconds, tuple(ChannelDescriptor(name=c) for c in channels)

    def open(self):
        pass

    def start(self, sink):
        t0, fs, n = 1_700_000_000_000_000_000, 2000.0, 200
        for k in range(int(self.seconds * fs / n)):
            t = (k * n + np.arange(n)) / fs
            x = 0.1 * np.sin(2 * np.pi * 1.75 * t) + 0.05 * np.sin(2 * np.pi * 8.45 * t)
            rows = np.vstack([x] * len(self.channels)).astype(np.float32)
            sink(AccelBlock(k * n, t0 + int(k * n / fs * 1e9), t0 + int((k + 1) * n / fs * 1e9), fs, rows))

    def stop(self):
        pass


def _record(out, simulated_config, source, **kw):
    cfg = simulated_config()
    cfg = dataclasses.replace(cfg, channels=tuple(dataclasses.replace(cfg.channels[0], name=c.name) for c in source.channels))
    Recorder(cfg, out, source, None, clock=lambda: 1_700_000_000_000_000_000).run(**kw)
    return Recording(out)


def test_session_without_gps_is_analysed_with_speed_unknown(tmp_path, simulated_config):
    rec = _record(tmp_path / "nogps", simulated_config, SineSource(45.0), duration_s=45.0)
    a = analyse(rec)
    assert [s.duration_s for s in a.sequences] == [20.0, 20.0, 5.0]
    assert all("speed_unknown" in s.flags for s in a.sequences)
    assert a.bins == [] and any("no GPS receiver was recorded" in n for n in a.notes)
    for s in a.sequences[:2]:  # spectra still computed; the band maxima are the two sines
        assert abs(s.bounce_band_max_hz - 1.75) < 0.02 and abs(s.bending_band_max_hz - 8.45) < 0.02
    # 40 s are too few for a session's modes (rewritten: per-sequence peaks are now tracked modes)
    assert [m.reason for m in a.modes] == ["too_few_sequences"] * 2
    assert all(s.bounce_hz is None and s.bounce_reason == "not_in_session" for s in a.sequences[:2])
    assert a.quality["gps_speed_coverage"] == 0.0


def test_session_without_acceleration_is_one_clear_error(tmp_path, simulated_config):
    import threading

    stop = threading.Event()
    stop.set()
    rec = _record(tmp_path / "empty", simulated_config, SineSource(0.0), stop_event=stop)
    with pytest.raises(AnalysisError, match="no acceleration samples"):
        analyse(rec)


def test_channel_without_samples_is_skipped_and_said(tmp_path, simulated_config):
    import logger.recorder as lr

    class FirstChannelLost(lr.Recorder):
        def _on_block(self, b):
            # write only the second channel's messages: the first channel is listed, never written
            chans = self._channels
            self._channels = chans[1:]
            try:
                super()._on_block(dataclasses.replace(b, samples=b.samples[1:]))
            finally:
                self._channels = chans

    src = SineSource(45.0, channels=("z_bogie", "z_mid"))
    cfg = simulated_config()
    cfg = dataclasses.replace(cfg, channels=tuple(dataclasses.replace(cfg.channels[0], name=c.name) for c in src.channels))
    FirstChannelLost(cfg, tmp_path / "half", src, None, clock=lambda: 1_700_000_000_000_000_000).run(duration_s=45.0)
    rec = Recording(tmp_path / "half")
    assert rec.channels == ["z_bogie", "z_mid"]
    a = analyse(rec)
    assert a.channel == "z_mid" and any("'z_bogie' has no samples" in n for n in a.notes)
    with pytest.raises(AnalysisError, match="channel 'z_bogie' has no samples"):
        analyse(rec, AnalysisConfig(channel="z_bogie"))
    with pytest.raises(AnalysisError, match="no channel 'nope'"):
        analyse(rec, AnalysisConfig(channel="nope"))


class GapSource(SineSource):
    """45 s with 3000 samples lost after sample 30 000, announced by a GAP event."""

    def start(self, sink):
        from gps.events import SourceEvent

        t0, fs, n = 1_700_000_000_000_000_000, 2000.0, 200
        idx = 0
        while idx < 90_000:
            if idx == 30_000:
                sink(SourceEvent("GAP", t0 + int(idx / fs * 1e9), "overrun", idx, 3_000, "daq"))
                idx += 3_000
            t = (idx + np.arange(n)) / fs
            x = (0.1 * np.sin(2 * np.pi * 1.75 * t)).astype(np.float32)[np.newaxis]
            sink(AccelBlock(idx, t0 + int(idx / fs * 1e9), t0 + int((idx + n) / fs * 1e9), fs, x))
            idx += n


def test_gap_closes_and_flags_the_sequence(tmp_path, simulated_config):
    rec = _record(tmp_path / "gap", simulated_config, GapSource(), duration_s=45.0)
    a = analyse(rec)
    spans = [(s.start_sample_index, s.start_sample_index + round(s.duration_s * 2000), s.flags) for s in a.sequences]
    assert spans[0][:2] == (0, 30_000) and {"gap", "too_short"} <= set(spans[0][2])
    for lo, hi, _ in spans:  # no sequence spans the lost samples
        assert hi <= 30_000 or lo >= 33_000
    closed = [s for s in spans if s[1] == 30_000]
    assert len(closed) == 1 and {"gap", "too_short"} <= set(closed[0][2])
    assert any(s[0] == 33_000 for s in spans)  # the next one starts after the lost samples
    assert a.quality["gaps"] == 1 and a.quality["lost_samples"] == 3_000


def test_part_cut_short_is_recovered_and_analysed(tmp_path, short_run):
    import shutil

    cut = tmp_path / "cut"
    shutil.copytree(short_run, cut)
    part = cut / "part-0000.mcap"
    data = part.read_bytes()
    part.write_bytes(data[: int(len(data) * 0.6)])  # killed: no summary, last chunks gone
    rec = Recording(cut)
    assert rec.recovered
    a = analyse(rec)
    full = analyse(Recording(short_run))
    assert a.quality["recovered_parts"] == 1 and 0 < len(a.sequences) < len(full.sequences)
    for s, t in zip(a.sequences[:-1], full.sequences):  # what was recovered analyses the same
        assert s.rms_ms2 == t.rms_ms2 and s.speed_kmh == t.speed_kmh
