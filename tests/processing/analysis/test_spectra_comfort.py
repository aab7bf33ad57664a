"""Pure maths of the analysis: Welch, peaks and damping, chain response, weighting, comfort."""

import numpy as np
import pytest
from scipy import signal

from processing.analysis.session import DEFAULT_AC_COUPLING_HZ, DEFAULT_SENSOR_HIGHPASS_HZ, AnalysisConfig, resolve_chain
from processing.analysis.comfort import comfort_scale, n_mvz, running_rms, sperling_wz, wb_weighted
from processing.analysis.spectra import amplitude_spectrum, chain_power_gain, find_peak, highpass_power_gain, welch_psd
from processing.analysis.weighting import sperling_wz_from_psd, weighting_gain

FS = 2000.0


@pytest.mark.parametrize("n", [40_000, 39_999, 47_123])
def test_welch_is_scipys(n):
    x = np.random.default_rng(n).standard_normal(n) + 0.3
    f, p = welch_psd(x, FS, 0.1)
    f2, p2 = signal.welch(x, fs=FS, window="hann", nperseg=20_000, noverlap=10_000, detrend="constant")
    assert np.allclose(f, f2) and np.allclose(p, p2, rtol=1e-9, atol=0)
    fc, pc = welch_psd(x, FS, 0.1, 50.0)
    assert fc[-1] == pytest.approx(50.0) and np.allclose(pc, p2[: len(pc)], rtol=1e-9)


def test_amplitude_spectrum_reads_a_sines_amplitude():
    t = np.arange(0, 20, 1 / FS)
    x = 0.2 * np.sin(2 * np.pi * 8.0 * t)  # on a bin: the amplitude spectrum reads 0.2
    f, p = welch_psd(x, FS, 0.1)
    assert amplitude_spectrum(p, 0.1)[80] == pytest.approx(0.2, rel=0.01)


def _sdof_psd(f, fn, zeta, level=1e-3):
    r = f / fn
    return level / ((1 - r**2) ** 2 + (2 * zeta * r) ** 2)


@pytest.mark.parametrize("zeta", [0.02, 0.04, 0.07])
def test_half_power_damping_of_a_light_resonance(zeta):
    f = np.arange(0, 50, 0.1)
    pk = find_peak(f, _sdof_psd(f, 8.45, zeta), (6.0, 12.0), 0.2)
    # linear interpolation between 0.1-Hz bins widens a sharp peak a little (+12 % at ζ = 0.02)
    assert pk.damping_ratio == pytest.approx(zeta, rel=0.15)


def test_half_power_damping_refused_where_unreliable():
    f = np.arange(0, 50, 0.1)
    assert find_peak(f, _sdof_psd(f, 1.75, 0.15), (0.8, 2.5), 0.4).damping_ratio is None  # ζ > 0.1
    assert find_peak(f, _sdof_psd(f, 8.45, 0.004), (6.0, 12.0), 0.2).damping_ratio is None  # narrower than 3 bins


def test_chain_gain_is_the_first_order_high_pass():
    # |H| = f/√(f² + fc²): a 0.5 Hz first-order high-pass is 0.894 at 1 Hz, 0.949 at 1.5 Hz, 0.970 at 2 Hz.
    g = np.sqrt(highpass_power_gain(np.array([1.0, 1.5, 2.0]), 0.5))
    assert g == pytest.approx([0.894, 0.949, 0.970], abs=0.001)
    both = chain_power_gain(np.array([1.0, 0.01]), (0.5, 0.484), max_correction=10.0)
    assert both[0] == pytest.approx(highpass_power_gain(1.0, 0.5) * highpass_power_gain(1.0, 0.484))
    assert both[1] == pytest.approx(0.1)  # floored: never amplifies by more than 10


def test_chain_values_come_from_the_channel_or_documented_defaults():
    cfg = AnalysisConfig(chain_correction=True)
    ni = resolve_chain({"coupling": "AC", "sensor_model": "Brüel & Kjær 4514"}, cfg)
    assert ni.applied and ni.ac_coupling_hz == DEFAULT_AC_COUPLING_HZ and ni.sensor_highpass_hz == DEFAULT_SENSOR_HIGHPASS_HZ
    assert "default" in ni.ac_coupling_source and "default" in ni.sensor_highpass_source
    rec = resolve_chain({"coupling": "AC", "ac_coupling_hz": "0.35", "sensor_model": "x", "sensor_highpass_hz": "0.2"}, cfg)
    assert (rec.ac_coupling_hz, rec.ac_coupling_source, rec.sensor_highpass_hz) == (0.35, "recorded", 0.2)
    sim = resolve_chain({"coupling": "none (simulated)", "sensor_model": "simulated (Brüel & Kjær 4514)"}, cfg)
    assert not sim.applied and sim.corners() == () and "not applied" in sim.note
    off = resolve_chain({"coupling": "AC", "sensor_model": "Brüel & Kjær 4514"}, AnalysisConfig())
    assert not off.applied and not off.requested and off.ac_coupling_hz == DEFAULT_AC_COUPLING_HZ
    # The 4514 default is derived: −10 % at 1 Hz.
    assert np.sqrt(highpass_power_gain(1.0, DEFAULT_SENSOR_HIGHPASS_HZ)) == pytest.approx(0.90, abs=0.001)


@pytest.mark.parametrize("f0", [0.5, 1.0, 2.0, 4.0, 6.3, 8.0, 16.0, 31.5, 63.0])
def test_wb_weighted_sine_meets_the_check_values(f0):
    # ISO 8041-1 check values of |Wb|; the analysis weights in the frequency domain.
    table = {0.5: .334, 1: .385, 2: .417, 4: .889, 6.3: 1.055, 8: 1.025, 16: .810, 31.5: .492, 63: .239}
    t = np.arange(0, 20, 1 / FS)
    x = np.sin(2 * np.pi * f0 * t)
    y, fy = wb_weighted(x, FS)
    assert np.sqrt(np.mean(y * y)) / np.sqrt(0.5) == pytest.approx(table[f0], abs=0.004)
    assert float(weighting_gain(f0, "Wb")) == pytest.approx(table[f0], abs=0.002)


def test_weighted_signal_is_resampled_without_loss():
    t = np.arange(0, 20, 1 / 25_000.0)
    x = np.sin(2 * np.pi * 4.0 * t)
    y, fy = wb_weighted(x, 25_000.0, fmax_hz=250.0)
    assert fy == pytest.approx(500.0) and len(y) == 10_000
    assert np.sqrt(np.mean(y * y)) == pytest.approx(0.889 * np.sqrt(0.5), abs=0.003)


def test_running_rms_and_mean_comfort():
    fs = 100.0
    y = np.concatenate([np.full(500, 0.1), np.full(1500, 0.3)])  # 5 s at 0.1, 15 s at 0.3
    t, r = running_rms(y, fs, 5.0, 1.0)
    assert list(t) == list(np.arange(16.0)) and r[0] == pytest.approx(0.1) and r[-1] == pytest.approx(0.3)
    assert r[1] == pytest.approx(np.sqrt((4 * 0.01 + 0.09) / 5))
    a = np.linspace(0.0, 0.59, 60)  # 60 five-second values of a zone
    p95, n = n_mvz(a)
    assert p95 == pytest.approx(np.percentile(a, 95)) and n == pytest.approx(6 * p95)
    assert [comfort_scale(v) for v in (0.5, 1.5, 3, 4.5, 6)] == [
        "very comfortable", "comfortable", "medium", "uncomfortable", "very uncomfortable"]


def test_sperling_of_a_psd():
    f = np.arange(0, 50.05, 0.1)
    psd = np.where((f > 1) & (f < 10), 1e-3, 0.0)
    assert sperling_wz(f, psd) == pytest.approx(float(sperling_wz_from_psd(f[1:], psd[1:])))
    assert sperling_wz(f, 4 * psd) == pytest.approx(sperling_wz(f, psd) * 4**0.15)


class _Stream:
    def __init__(self, tty):
        self.tty, self.text = tty, ""

    def isatty(self):
        return self.tty

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_progress_bar_only_on_a_terminal():
    from processing.analysis.batch import Progress

    tty, pipe = _Stream(True), _Stream(False)
    for stream in (tty, pipe):
        bar = Progress("analysing x", 10, stream=stream)
        bar(0)
        bar(10)
    assert pipe.text == ""
    assert "100%" in tty.text and tty.text.endswith("\n") and "\r" in tty.text  # tqdm's bar, left when done
