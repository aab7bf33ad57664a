"""Frequency response, PSD and r.m.s. of the model: physics properties and the thesis's
r.m.s. comparisons that the model reproduces (the others are listed, with numbers, in
docs/model-validation.md)."""

import numpy as np
import pytest

from processing import AnalysisError
from processing.model.matrices import VehicleModel
from processing.model.response import acceleration_psd, frf, rms_vs_speed, wheelset_transfer
from processing.model.track import temporal_psd_per_hz
from processing.analysis.weighting import weighted_rms_from_psd


def test_quasi_static_carbody_follows_the_track(ref):
    model = VehicleModel(ref, "flexible", "D", "elastic")
    H = frf(model, np.array([0.001]), 30.0, (0.0, ref.a_c, -ref.a_c, 13.2), quantity="displacement")
    np.testing.assert_allclose(np.abs(H), 1.0, atol=1e-3)


def test_geometric_filtering_zero_at_mid_carbody(ref):
    # rigid symmetric carbody: mid-carbody motion is bounce only, driven by Σ η_j, which is
    # 4 cos(ω a_c/V) cos(ω a_b/V) × a delay — zero at f = V/(4 a_c)
    model = VehicleModel(ref, "rigid", "A")
    v = 100 / 3.6
    f0 = v / (4 * ref.a_c)
    f = np.array([f0 * 0.8, f0, f0 * 1.2])
    H = np.abs(frf(model, f, v, (0.0,))[0, 0])
    assert H[1] < 1e-9 * max(H[0], H[2])
    # above the bogie the pitch fills it in
    Hb = np.abs(frf(model, f, v, (ref.a_c,))[0, 0])
    assert Hb[1] > 0.1 * Hb[0]


def test_undamped_response_above_bogies_is_symmetric_damped_is_not(ref):
    f = np.linspace(0.5, 12, 300)
    und = ref.replace(c_zc=0, c_zb=0, zeta_structural=0)
    H = np.abs(frf(VehicleModel(und), f + 0.0013, 200 / 3.6, (ref.a_c, -ref.a_c))[0])
    np.testing.assert_allclose(H[0], H[1], rtol=1e-6)
    Hd = np.abs(frf(VehicleModel(ref), f, 200 / 3.6, (ref.a_c, -ref.a_c))[0])
    assert np.max(np.abs(Hd[0] / Hd[1] - 1)) > 0.05


def test_psd_is_frf_squared_times_track_psd_and_vectorised_over_speed(ref):
    model = VehicleModel(ref, "flexible", "C")
    f = np.linspace(0.2, 30, 400)
    v = np.array([50, 120, 250]) / 3.6
    S = acceleration_psd(model, f, v, (0.0, ref.a_c), track="FRA_3")
    for i, vi in enumerate(v):
        H = frf(model, f, vi, (0.0, ref.a_c))[0]
        np.testing.assert_allclose(S[i], np.abs(H) ** 2 * temporal_psd_per_hz(f, vi, "FRA_3"), rtol=1e-10)
    G = wheelset_transfer(model, f)
    np.testing.assert_allclose(acceleration_psd(model, f, v, (0.0,), track="FRA_3", transfer=G), S[:, :1], rtol=1e-12)


def test_rms_is_parseval_of_the_psd(ref):
    model = VehicleModel(ref)
    v = np.array([100, 200]) / 3.6
    r = rms_vs_speed(model, v, (0.0,), band_hz=(0.1, 20.0), n_f=4000)
    f = np.linspace(0.1, 20.0, 4000)
    S = acceleration_psd(model, f, v, (0.0,))
    np.testing.assert_allclose(r.rms, np.sqrt(np.trapezoid(S, f, axis=-1)), rtol=1e-12)
    np.testing.assert_allclose(r.rms_wb, weighted_rms_from_psd(f, S, "Wb"), rtol=1e-12)
    assert np.all(r.rms_wb < r.rms) and np.all(r.wz > 1.0)


def test_bad_input(ref):
    model = VehicleModel(ref)
    with pytest.raises(AnalysisError, match="speed must be > 0"):
        acceleration_psd(model, np.array([1.0]), 0.0)
    with pytest.raises(AnalysisError, match="outside the carbody"):
        frf(model, np.array([1.0]), 10.0, (13.3,))
    with pytest.raises(AnalysisError, match="unknown suspension"):
        VehicleModel(ref, suspension="E")


V165_250 = np.array([165.0, 250.0]) / 3.6


def _rms(params, suspension, track="rigid", points=(0.0,)):
    return rms_vs_speed(VehicleModel(params, "flexible", suspension, track), V165_250, points).rms


def test_model_c_raises_mid_carbody_rms_more_at_165_than_250(ref):
    # thesis: +140 % at 165 km/h, +47 % at 250 km/h at mid-carbody; above the bogie +4.9 %,
    # +18.5 %. The model reproduces the pattern (numbers in docs/model-validation.md).
    a = _rms(ref, "A", points=(0.0, ref.a_c))
    c = _rms(ref, "C", points=(0.0, ref.a_c))
    mid = c[:, 0] / a[:, 0] - 1
    bogie = c[:, 1] / a[:, 1] - 1
    assert mid[0] > 1.0 and 0.2 < mid[1] < mid[0]
    assert 0 < bogie[0] < bogie[1] < mid[1]


def test_model_d_close_to_model_c(ref):
    c, d = _rms(ref, "C"), _rms(ref, "D")
    np.testing.assert_allclose(d, c, rtol=0.06)


def test_rotational_stiffness_lowers_model_d_rms_modestly(ref):
    lo, hi = _rms(ref, "D"), _rms(ref.replace(k_thc=300e3), "D")
    drop = 1 - hi / lo
    assert np.all(drop > 0) and np.all(drop < 0.10)


def test_longitudinal_stiffness_raises_model_c_rms(ref):
    lo, hi = _rms(ref, "C"), _rms(ref.replace(k_xc=20e6), "C")
    assert np.all(hi / lo > 1.2)


def test_elastic_track_raises_mid_carbody_rms_by_at_most_4_percent(ref):
    v = np.arange(20.0, 251.0, 10.0) / 3.6
    rigid = rms_vs_speed(VehicleModel(ref, "flexible", "C", "rigid"), v, (0.0,)).rms[:, 0]
    elastic = rms_vs_speed(VehicleModel(ref, "flexible", "C", "elastic"), v, (0.0,)).rms[:, 0]
    ratio = elastic / rigid - 1
    assert np.all(ratio > -0.01)
    assert np.max(ratio) <= 0.04


from hypothesis import given, settings
from hypothesis import strategies as st


@settings(max_examples=25, deadline=None)
@given(
    kmh=st.floats(5.0, 300.0),
    x=st.floats(-13.2, 13.2),
    suspension=st.sampled_from(["A", "B", "C", "D"]),
    carbody=st.sampled_from(["rigid", "flexible"]),
)
def test_any_point_any_speed_follows_long_waves(ref, kmh, x, suspension, carbody):
    # wavelengths far longer than the vehicle: the whole car rides them, |H_disp| -> 1, and the
    # acceleration PSD is finite and non-negative everywhere
    model = VehicleModel(ref, carbody, suspension)
    v = kmh / 3.6
    H = frf(model, np.array([v / 20000.0]), v, (x,), quantity="displacement")
    assert abs(H[0, 0, 0]) == pytest.approx(1.0, abs=2e-3)
    S = acceleration_psd(model, np.linspace(0.1, 40, 50), v, (x,))
    assert np.all(np.isfinite(S)) and np.all(S >= 0)
