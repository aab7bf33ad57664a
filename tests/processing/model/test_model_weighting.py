"""processing.analysis.weighting against the check values of ISO 8041-1 and basic properties."""

import numpy as np
import pytest

from processing.analysis.weighting import (
    sperling_bz_gain,
    sperling_wz_from_psd,
    sperling_wz_total,
    weighted_rms_from_psd,
    weighting_gain,
)

F_CHECK = [0.5, 1, 2, 4, 6.3, 8, 16, 31.5, 63]
CHECK = {
    "Wb": [0.334, 0.385, 0.417, 0.889, 1.055, 1.025, 0.810, 0.492, 0.239],
    "Wk": [0.418, 0.482, 0.531, 0.967, 1.054, 1.036, 0.769, 0.405, 0.186],
    "Wd": [0.853, 1.011, 0.890, 0.512, 0.323, 0.253, 0.125, 0.063, 0.030],
}


@pytest.mark.parametrize("name", sorted(CHECK))
def test_check_values(name):
    got = weighting_gain(np.array(F_CHECK), name)
    # the table is rounded to 3 decimals
    np.testing.assert_allclose(got, CHECK[name], atol=0.0006)


def test_wc_plateau_and_dc():
    # Wc: flat ≈ 1 between the high-pass and the 8 Hz transition, zero at DC
    assert weighting_gain(2.0, "Wc") == pytest.approx(1.0, abs=0.03)
    assert weighting_gain(0.0, "Wb") == 0.0


def test_unknown_weighting():
    with pytest.raises(ValueError, match="unknown frequency weighting"):
        weighting_gain(1.0, "Wx")


def test_weighted_rms_of_a_narrow_band_is_gain_times_rms():
    f = np.linspace(0.0, 100.0, 100001)
    psd = np.where(np.abs(f - 4.0) < 0.05, 2.0, 0.0)  # band of r.m.s.² ≈ 0.2 at 4 Hz
    unweighted = weighted_rms_from_psd(f, psd, None)
    assert unweighted == pytest.approx(np.sqrt(np.trapezoid(psd, f)), rel=1e-12)
    assert unweighted == pytest.approx(np.sqrt(0.2), rel=0.01)
    assert weighted_rms_from_psd(f, psd, "Wb") == pytest.approx(0.889 * unweighted, rel=5e-3)


def test_weighted_rms_axis_and_shape_checks():
    f = np.linspace(0.5, 20, 50)
    psd = np.ones((3, 50))
    out = weighted_rms_from_psd(f, psd, "Wb")
    assert out.shape == (3,) and np.all(out > 0)
    with pytest.raises(ValueError):
        weighted_rms_from_psd(f, np.ones(49), "Wb")
    with pytest.raises(ValueError):
        weighted_rms_from_psd(f[::-1], np.ones(50), "Wb")


@pytest.mark.parametrize("freq", [1.0, 2.0, 4.0, 8.0, 10.0, 15.0])
def test_spectral_sperling_agrees_with_single_frequency_formula(freq):
    # A sinusoid of peak a at f: ∫S = a²/2. The spectral and single-frequency forms are two
    # writings of the same index; they agree within a few per cent in 1–15 Hz.
    a = 0.1
    f = np.linspace(freq - 0.5, freq + 0.5, 2001)
    psd = np.zeros_like(f)
    psd[1000] = a**2 / 2 / (f[1] - f[0])
    wz_spec = sperling_wz_from_psd(f, psd)
    F = 0.325 * freq**2 if freq < 5.9 else 400 / freq**2
    wz_single = 0.896 * ((100 * a) ** 3 * F / freq) ** 0.1
    assert wz_spec == pytest.approx(wz_single, rel=0.05)


def test_sperling_bz_shape_and_total():
    assert sperling_bz_gain(0.0) == 0.0
    g = sperling_bz_gain(np.array([1.0, 5.0, 30.0]))
    assert g[1] > g[0] and g[1] > g[2]
    assert sperling_wz_total(np.array([2.0, 2.0])) == pytest.approx(2.0 * 2**0.1)


from hypothesis import given, settings
from hypothesis import strategies as st


@settings(max_examples=40, deadline=None)
@given(
    scale=st.floats(1e-6, 1e3),
    # No subnormal levels: scaled, they lose the relative precision the homogeneity check asks for.
    levels=st.lists(st.floats(0.0, 10.0).filter(lambda v: v == 0.0 or v > 1e-200), min_size=8, max_size=8),
    name=st.sampled_from(["Wb", "Wc", "Wd", "Wk"]),
)
def test_weighted_rms_properties(scale, levels, name):
    f = np.linspace(0.1, 80.0, 800)
    psd = np.repeat(np.asarray(levels), 100)
    a = weighted_rms_from_psd(f, psd, name)
    # homogeneous of degree 1/2 in the PSD, and bounded by the largest gain
    assert weighted_rms_from_psd(f, scale * psd, name) == pytest.approx(np.sqrt(scale) * a, rel=1e-9, abs=1e-300)
    assert a <= np.max(weighting_gain(f, name)) * weighted_rms_from_psd(f, psd, None) * (1 + 1e-12)
