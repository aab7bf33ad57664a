"""Analysis with signals of known content, the speed interpolation, gaps, and a simulated run."""

import dataclasses
import threading

import numpy as np
import pytest

from gps.events import SourceEvent
from logger.reader import Recording, load_channel
from logger.recorder import Recorder
from logger.sources import AccelBlock, ChannelDescriptor
from processing.analysis.session import AnalysisConfig, analyse
from processing.analysis.spectra import find_peak, rms, welch_psd
from processing.speed import clock_mapping, speed_at


def test_psd_integrates_to_the_mean_square():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(40_000) * 0.2
    f, p = welch_psd(x, 2000.0, 0.1)
    assert f[1] - f[0] == pytest.approx(0.1)
    assert np.sum(p) * 0.1 == pytest.approx(np.mean(x**2), rel=0.02)


@pytest.mark.parametrize("f0", [1.63, 1.75, 8.27, 8.45, 9.04])
def test_peak_of_a_sine_between_bins(f0):
    t = np.arange(0, 20, 1 / 2000)
    x = 0.1 * np.sin(2 * np.pi * f0 * t) + 0.001 * np.random.default_rng(2).standard_normal(len(t))
    f, p = welch_psd(x, 2000.0, 0.1)
    band = (0.8, 2.5) if f0 < 3 else (6.0, 12.0)
    pk = find_peak(f, p, band)
    assert pk is not None and not pk.at_edge
    assert abs(pk.frequency_hz - f0) < 0.01
    assert pk.prominence_db > 30


def test_peak_at_band_edge_is_not_a_resonance():
    f = np.arange(0, 20, 0.1)
    p = 1.0 / (1 + f)  # falling spectrum: the maximum in the band is its lower edge
    pk = find_peak(f, p, (6.0, 12.0))
    assert pk.at_edge


def test_speed_interpolates_between_fixes_and_is_unknown_across_gaps():
    t = np.array([0, 1, 2, 3, 10, 11], dtype=np.int64) * 1_000_000_000
    v = np.array([10.0, 11.0, 12.0, 13.0, 20.0, 21.0])
    q = np.array([0.5, 2.25, 3.0, 5.0, 10.5, 11.0, 11.5, -1.0]) * 1e9
    out = speed_at(q.astype(np.int64), t, v, max_gap_s=3.0)
    assert out[0] == pytest.approx(10.5)
    assert out[1] == pytest.approx(12.25)
    assert out[2] == pytest.approx(13.0)
    assert np.isnan(out[3])  # 7 s between the fixes around it: a tunnel
    assert out[4] == pytest.approx(20.5)
    assert out[5] == pytest.approx(21.0)
    assert np.isnan(out[6]) and np.isnan(out[7])  # never extrapolated


def test_clock_mapping_removes_the_latency():
    g = np.arange(100, dtype=np.int64) * 1_000_000_000 + 5_000_000_000
    r = g + 2_350_000_000 + np.random.default_rng(0).integers(0, 10_000_000, 100)
    m = clock_mapping(g, r, latency_s=0.35)
    assert abs(m.offset_ns / 1e9 - 2.005) < 0.006
    assert m.spread_s < 0.01


class SteppedSource:
    """An AccelSource whose sample clock skips `lost` samples at `gap_at` (announced by a GAP)."""

    def __init__(self, n_blocks=600, block=200, gap_at=60_000, lost=3_000, fs=2000.0):
        self.n_blocks, self.block, self.gap_at, self.lost, self.fs = n_blocks, block, gap_at, lost, fs
        self._t = None

    channels = (ChannelDescriptor(name="z"),)
    sample_rate_hz = 2000.0

    def open(self):
        pass

    def signal(self, idx):
        t = idx / self.fs
        return (0.1 * np.sin(2 * np.pi * 1.75 * t) + 0.05 * np.sin(2 * np.pi * 8.45 * t)).astype(np.float32)

    def start(self, sink):
        def run():
            t0 = 1_700_000_000_000_000_000
            idx = 0
            for k in range(self.n_blocks):
                if idx == self.gap_at:
                    sink(SourceEvent("GAP", t0 + int(idx / self.fs * 1e9), "overrun", idx, self.lost, "daq"))
                    idx += self.lost
                i = idx + np.arange(self.block)
                sink(AccelBlock(idx, t0 + int(round(idx * 1e9 / self.fs)), t0 + int((idx + self.block) * 1e9 / self.fs),
                                self.fs, self.signal(i)[np.newaxis]))
                idx += self.block
        self._t = threading.Thread(target=run)
        self._t.start()

    def stop(self):
        self._t.join()


def test_no_sequence_spans_a_gap(tmp_path, simulated_config):
    cfg = dataclasses.replace(simulated_config(), channels=(simulated_config().channels[0].__class__(name="z"),))
    src = SteppedSource()
    closing = Recorder(cfg, tmp_path / "g", src, None, clock=lambda: 1_700_000_000_000_000_000).run(duration_s=(600 * 200 + 3000) / 2000)
    assert closing["lost_samples"] == "3000" and closing["gaps"] == "1"
    rec = Recording(tmp_path / "g")
    a = analyse(rec, AnalysisConfig())
    starts = [(s.start_sample_index, s.start_sample_index + round(s.duration_s * 2000)) for s in a.sequences]
    for lo, hi in starts:
        assert not (lo < 60_000 < hi or lo < 63_000 < hi and lo < 60_000)
    assert starts[0] == (0, 40_000)
    assert starts[1] == (40_000, 60_000)  # closed by the gap, kept and flagged
    assert "too_short" in a.sequences[1].flags
    assert starts[2][0] == 63_000
    assert all("speed_unknown" in s.flags for s in a.sequences)  # no GPS in this recording
    assert a.bins == [] and any("no valid GPS speed" in n for n in a.notes)
    # The samples after the gap are the source's, at the right indices.
    idx, x = load_channel(rec, "z")
    assert idx[60_000] == 63_000
    assert x[60_000:60_010].tobytes() == src.signal(np.arange(63_000, 63_010)).tobytes()


@pytest.fixture(scope="module")
def simulated_run(tmp_path_factory, record_fast, simulated_config):
    out = tmp_path_factory.mktemp("sim") / "run"
    cfg = simulated_config(simulation={"waveform": "two-resonance"})
    record_fast(out, 1200.0, cfg)
    return Recording(out)


def test_simulated_run_peaks_per_bin_match_the_simulator(simulated_run):
    sim = simulated_run.parts[0].metadata["carbody.simulation"]
    bounce, bending = float(sim["bounce_hz"]), float(sim["bending_hz"])
    a = analyse(simulated_run)
    full = [b for b in a.bins if b.sequences >= 3]
    assert len(full) >= 5  # 30, 60, 90, 120, 140, 160 km/h sections of the profile
    for b in full:  # the modes tracked in each bin (the bending, ∝ V^2.5, drowns in the noise below 50 km/h)
        assert abs(b.bounce_hz - bounce) <= 0.1, (b.speed_min_kmh, b.bounce_hz)
        if b.speed_min_kmh >= 50:
            assert abs(b.bending_hz - bending) <= 0.1, (b.speed_min_kmh, b.bending_hz)
        elif b.bending_hz is None:
            assert b.bending_reason == "below_prominence"
    # the session's modes against the simulator's resonances (white noise through each)
    zb, ze = (float(simulated_run.config["simulation"][k]) for k in ("bounce_damping", "bending_damping"))
    modes = {m.name: m for m in a.modes}
    # SSI-cov with jackknife intervals over the session's blocks (docs/analysis.md): each true
    # value inside its 90 % interval, and the intervals narrow enough to say something (their
    # half-widths on this run, level ∝ V^2.5 so that the slow blocks are weak: 0.10 Hz for the
    # bounce, 0.13 Hz for the bending; bound 0.2 Hz; ζ within ±60 % of its value).
    for m, fn, z in ((modes["bounce"], bounce, zb), (modes["bending"], bending, ze)):
        (flo, fhi), (zlo, zhi) = m.frequency_ci, m.damping_ratio_ci
        assert flo <= fn <= fhi and zlo <= z <= zhi, (m.name, m.frequency_ci, m.damping_ratio_ci)
        assert (fhi - flo) / 2 <= 0.2, (m.name, m.frequency_ci)
        assert (zhi - zlo) / 2 <= 0.6 * z, (m.name, m.damping_ratio_ci)
    # r.m.s. grows with speed (the simulator's gains do)
    r = [b.rms_ms2 for b in full]
    assert r == sorted(r)


def test_sequence_rms_is_the_rms_of_its_samples(simulated_run):
    a = analyse(simulated_run)
    idx, x = load_channel(simulated_run, a.channel)
    for s in a.sequences[::7]:
        lo = s.start_sample_index
        direct = rms(x[lo:lo + round(s.duration_s * 2000)])
        assert s.rms_ms2 == pytest.approx(direct, rel=1e-6)


def test_sequence_speed_follows_the_profile(simulated_run):
    from gps.route import SpeedProfile

    profile = SpeedProfile.build()
    a = analyse(simulated_run)
    t0 = int(simulated_run.closing["first_sample_time_ns"])
    for s in a.sequences:
        if s.speed_kmh is None:
            continue
        t = (s.start_time_ns - t0) / 1e9 + np.arange(0, s.duration_s, 0.1)
        truth = profile.speed(t) * 3.6
        assert abs(s.speed_kmh - truth.mean()) < 0.1
        assert abs(s.speed_max_kmh - truth.max()) < 0.2
