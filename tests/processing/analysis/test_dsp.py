"""processing/analysis/dsp.py against the scipy.signal / scipy.stats functions it replaces."""

import numpy as np
import pytest
from scipy import signal, stats

from processing.analysis import dsp
from processing.analysis.spectra import welch_psd, welch_psd_many


@pytest.mark.parametrize("n", [0, 1, 2, 7, 20, 2000, 2001])
def test_hann_periodic_is_scipy_bit_for_bit(n):
    assert np.array_equal(dsp.hann_periodic(n), signal.get_window("hann", n)) if n else len(dsp.hann_periodic(0)) == 0


@pytest.mark.parametrize("atten", [10.0, 30.0, 50.0, 80.0])
def test_kaiserord_and_beta(atten):
    for width in (0.01, 0.0437, 0.3):
        assert dsp.kaiserord(atten, width) == signal.kaiserord(atten, width)
    assert dsp.kaiser_beta(atten) == signal.kaiser_beta(atten)
    with pytest.raises(ValueError):
        dsp.kaiserord(5.0, 0.1)


@pytest.mark.parametrize("fs,cut,numtaps", [(2000.0, 40.0, 461), (25000.0, 30.0, 8001), (100.0, 12.5, 31)])
def test_firwin_kaiser_lowpass(fs, cut, numtaps):
    beta = dsp.kaiser_beta(80.0)
    h = dsp.firwin_kaiser_lowpass(numtaps, cut, beta, fs)
    ref = signal.firwin(numtaps, cut, window=("kaiser", beta), fs=fs)
    assert np.max(np.abs(h - ref)) <= 1e-15 * np.max(np.abs(ref)) * 10  # rounding of the same sums
    assert np.array_equal(dsp.kaiser_symmetric(numtaps, beta), signal.get_window(("kaiser", beta), numtaps, fftbins=False))


def test_fir_decimate_equals_upfirdn():
    rng = np.random.default_rng(3)
    h = signal.firwin(101, 40.0, fs=2000.0)
    x = rng.standard_normal(40_000) * 3.0
    q = 12
    i0 = -(-(len(h) - 1) // q)
    i1 = (len(x) - 1) // q
    ref = signal.upfirdn(h, x, 1, q)[i0:i1 + 1]
    got = dsp.fir_decimate(h, x, q, i0, i1)
    assert got.shape == ref.shape
    assert np.max(np.abs(got - ref)) <= 1e-12 * np.max(np.abs(ref))
    assert len(dsp.fir_decimate(h, x, q, 5, 4)) == 0
    with pytest.raises(ValueError):
        dsp.fir_decimate(h, x, q, 0, i1)  # output 0 needs samples before x


@pytest.mark.parametrize("dof", [1, 2, 5, 17, 300])
def test_t_quantile(dof):
    assert dsp.t_quantile(0.95, dof) == pytest.approx(float(stats.t.ppf(0.95, dof)), rel=1e-13)


def test_welch_psd_equals_scipy_welch():
    """spectra.welch_psd (its window now dsp.hann_periodic) against scipy.signal.welch itself."""
    rng = np.random.default_rng(7)
    fs, n = 2000.0, 40_000
    x = rng.standard_normal(n) + 0.3 * np.sin(2 * np.pi * 8.4 * np.arange(n) / fs) + 0.05
    f_ref, p_ref = signal.welch(x, fs, "hann", 20_000, 10_000, detrend="constant", scaling="density")
    f, p = welch_psd(x, fs, 0.1)
    assert np.array_equal(f, f_ref)
    assert np.max(np.abs(p - p_ref)) <= 1e-12 * np.max(p_ref)
    fm, pm = welch_psd_many(np.vstack([x, 2 * x]), fs, 0.1, 40.0)
    keep = len(fm)
    assert np.max(np.abs(pm[1] - 4 * p_ref[:keep])) <= 1e-12 * 4 * np.max(p_ref)


def test_zero_phase_band_pass_keeps_the_band_and_its_phase():
    """A tone in the band comes out as it went in (amplitude and phase), one outside is removed,
    and white noise keeps the band's share of its variance (the kept bandwidth / Nyquist)."""
    fs, n = 50.0, 50 * 600
    t = np.arange(n) / fs
    inside, outside = np.sin(2 * np.pi * 7.0 * t + 0.3), np.sin(2 * np.pi * 12.0 * t)
    y = dsp.bandpass_zero_phase(inside + outside, fs, 6.5, 7.5)
    np.testing.assert_allclose(y, inside, atol=1e-9)
    noise = np.random.default_rng(3).standard_normal(n)
    kept = dsp.bandpass_zero_phase(noise, fs, 5.0, 9.0)
    # flat gain over 4 Hz plus two raised-cosine edges of 1 Hz (each worth 0.375 Hz in power): 4.75 of 25 Hz
    assert np.var(kept) == pytest.approx(4.75 / 25.0, rel=0.05)
