"""processing.model.track: spectra, per-hertz conversion and the random profile."""

import numpy as np
import pytest
import scipy.signal

from processing.model.track import TRACK_SPECTRA, TrackProfile, spatial_psd, temporal_psd_per_hz


def test_ore_formula_value():
    om = 0.5
    expected = 4.032e-7 * 0.8246**2 / ((om**2 + 0.0206**2) * (om**2 + 0.8246**2))
    assert spatial_psd(om, "ORE_B176_low") == pytest.approx(expected, rel=1e-12)
    assert spatial_psd(om, "ORE_B176_high") / spatial_psd(om, "ORE_B176_low") == pytest.approx(1.080e-6 / 4.032e-7)


def test_fra_classes_decrease_with_class():
    vals = [spatial_psd(1.0, f"FRA_{k}") for k in range(1, 7)]
    assert all(a > b for a, b in zip(vals, vals[1:]))
    # class 1: 0.25 A_v Ω_c²/(Ω²(Ω²+Ω_c²)), A_v = 1.2107 cm² rad/m
    assert vals[0] == pytest.approx(0.25 * 1.2107e-4 * 0.8245**2 / (1.0 * (1.0 + 0.8245**2)), rel=1e-12)


def test_per_hertz_psd_conserves_variance():
    v = 120 / 3.6
    om = np.linspace(0.05, 20, 200001)
    f = om * v / (2 * np.pi)
    var_space = np.trapezoid(spatial_psd(om, "ORE_B176_low"), om)
    var_time = np.trapezoid(temporal_psd_per_hz(f, v, "ORE_B176_low"), f)
    assert var_time == pytest.approx(var_space, rel=1e-9)


def test_per_hertz_rejects_zero_speed():
    with pytest.raises(ValueError, match="speed > 0"):
        temporal_psd_per_hz(1.0, 0.0, "ORE_B176_low")
    with pytest.raises(ValueError, match="unknown track spectrum"):
        spatial_psd(1.0, "nope")


@pytest.mark.parametrize("name", ["ORE_B176_low", "FRA_4"])
def test_profile_has_the_spectrum(name):
    tp = TrackProfile(name, seed=5, dx_m=0.1, start_m=0.0)
    s = np.arange(0.0, 100_000.0, 0.1)
    y = tp.elevation(s)
    k, P = scipy.signal.welch(y, fs=10.0, nperseg=8192)
    om, S = 2 * np.pi * k, P / (2 * np.pi)
    for lo, hi in [(0.1, 0.3), (0.5, 1.5), (2.0, 6.0), (6.0, 12.0)]:
        sel = (om >= lo) & (om < hi)
        ratio = np.mean(S[sel]) / np.mean(spatial_psd(om[sel], name))
        assert ratio == pytest.approx(1.0, abs=0.12), (lo, hi, ratio)


def test_profile_is_seeded_and_seamless_across_calls():
    s = np.arange(0.0, 3000.0, 0.037)
    a = TrackProfile(seed=7, chunk_m=100.0, start_m=-50.0).elevation(s)
    tp = TrackProfile(seed=7, chunk_m=100.0, start_m=-50.0)
    b = np.concatenate([tp.elevation(part) for part in np.array_split(s, 97)])
    # identical up to rounding of the grid origin after old chunks are dropped
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.max(np.abs(a)))
    c = TrackProfile(seed=8, chunk_m=100.0, start_m=-50.0).elevation(s)
    assert not np.allclose(a, c)


def test_profile_drops_old_chunks_and_refuses_going_back():
    tp = TrackProfile(seed=1, chunk_m=100.0, start_m=0.0, keep_behind_m=200.0)
    for start in range(0, 20_000, 500):
        tp.elevation(np.linspace(start, start + 500, 1000))
    assert tp._values.size * tp.dx_m < 2000  # memory bounded, not the whole 20 km
    with pytest.raises(ValueError, match="before the retained start"):
        tp.elevation(np.array([100.0]))


def test_all_spectra_named():
    assert {"ORE_B176_low", "ORE_B176_high", *(f"FRA_{k}" for k in range(1, 7))} == set(TRACK_SPECTRA)
