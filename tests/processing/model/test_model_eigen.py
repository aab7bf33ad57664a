"""Reproduction targets of the thesis (Tables 3.1, 4.1, 5.1; chapters 4–7) — which numbers the model matches.

The model's eigenfrequencies are those of the COUPLED model (|λ|/2π of the damped state
matrix). The shipped reference set is fitted so that the coupled model returns the thesis's
bounce, bogie bounce and bogie pitch (see params/reference.toml). The thesis's bending 8.00 Hz
is the free-free beam value, and its "unchanged" bending and bogie pitch with suspensions C/D
are subsystem values: the coupled model moves them (tested below as physics, reported in
docs/model-validation.md).
"""

import numpy as np
import pytest

from processing.model.matrices import VehicleModel
from processing.model.response import find_mode, modes, subsystem_frequencies

REL = 0.02  # the tolerance


def coupled(params, suspension="A", track="rigid", carbody="flexible"):
    return modes(VehicleModel(params, carbody, suspension, track))


def freq(ms, prefix):
    return find_mode(ms, prefix).frequency_hz


def all_freqs(ms, prefix):
    return [m.frequency_hz for m in ms if m.name.startswith(prefix)]


@pytest.mark.parametrize("suspension", ["A", "B"])
def test_table_4_1_models_a_b_coupled(ref, suspension):
    """Model A's bounce, bogie bounce and bogie pitch are the calibration (see the calibration check
    below); its pitch and bending, and every model-B number, are predictions."""
    ms = coupled(ref, suspension)
    assert freq(ms, "carbody bounce") == pytest.approx(1.17, rel=REL)
    assert freq(ms, "carbody pitch") == pytest.approx(1.46, rel=REL)
    assert freq(ms, "carbody bending") == pytest.approx(8.00, rel=REL)
    assert all_freqs(ms, "bogie bounce") == pytest.approx([6.65, 6.65], rel=REL)
    assert all_freqs(ms, "bogie pitch") == pytest.approx([9.63, 9.63], rel=REL)


def test_calibration_check_model_a_reference_fit(ref):
    """Calibration check, not a validation: k_zc, k_zb and J_b of the reference set were fitted
    so that the coupled model A returns the thesis's bounce, mean bogie bounce and bogie pitch;
    EI is the thesis's (Table 3.1), with m_c·L³ derived from the same table. The predictions are
    the other tests here (pitch 1.46/1.73 Hz, the chapter-6 pair 1.328/8.058 Hz, the wheelset
    mode, Table 3.1's other stiffnesses)."""
    ms = coupled(ref, "A")
    assert freq(ms, "carbody bounce") == pytest.approx(1.17, abs=0.002)
    assert np.mean(all_freqs(ms, "bogie bounce")) == pytest.approx(6.65, abs=0.002)
    assert freq(ms, "bogie pitch") == pytest.approx(9.63, abs=0.002)
    assert freq(ms, "carbody bending") == pytest.approx(8.00, rel=0.002)


@pytest.mark.parametrize("suspension", ["C", "D"])
def test_table_4_1_models_c_d_coupled_bounce_and_pitch(ref, suspension):
    ms = coupled(ref, suspension)
    assert freq(ms, "carbody bounce") == pytest.approx(1.17, rel=REL)
    assert freq(ms, "carbody pitch") == pytest.approx(1.73, rel=REL)
    assert all_freqs(ms, "bogie bounce") == pytest.approx([6.65, 6.65], rel=REL)


@pytest.mark.parametrize("suspension", ["A", "B", "C", "D"])
def test_table_4_1_subsystem_bending_and_bogie_pitch(ref, suspension):
    sub = subsystem_frequencies(VehicleModel(ref, "flexible", suspension))
    assert sub["carbody bending"] == pytest.approx(8.00, rel=1e-3)
    assert sub["bogie pitch"] == pytest.approx(9.63, rel=1e-3)


def test_longitudinal_rods_stiffen_the_coupled_bending(ref):
    # Why the coupled C/D bending is above 8.00 Hz: the rods, h_c below the neutral axis,
    # resist the section rotation X'(±a_c)·q. Without that lever arm the shift vanishes.
    a = freq(coupled(ref, "A"), "carbody bending")
    c = freq(coupled(ref, "C"), "carbody bending")
    c0 = freq(coupled(ref.replace(h_c=0.0, h_b=0.0), "C"), "carbody bending")
    assert c > a * 1.03
    assert c0 == pytest.approx(a, rel=1e-6)


@pytest.mark.parametrize("kxc, expected", [(10e6, 1.72), (15e6, 1.81), (20e6, 1.89)])
def test_pitch_against_longitudinal_stiffness(ref, kxc, expected):
    ms = coupled(ref.replace(k_xc=kxc), "C")
    assert freq(ms, "carbody pitch") == pytest.approx(expected, rel=REL)
    assert freq(ms, "carbody pitch") == pytest.approx(expected, rel=0.005)  # what the fit achieves


@pytest.mark.parametrize("ei, expected", [(1.776e9, 6.0), (3.158e9, 8.0), (4.934e9, 10.0)])
def test_table_3_1_bending_against_ei(ref, ei, expected):
    model = VehicleModel(ref.replace(EI=ei), "flexible", "A")
    assert model.bending_free_free_hz == pytest.approx(expected, rel=1e-3)
    assert freq(modes(model), "carbody bending") == pytest.approx(expected, rel=REL)


def test_wheelset_on_track_mode_43_hz(ref):
    ms = coupled(ref, "C", track="elastic")
    ws = all_freqs(ms, "wheelset on track")
    assert len(ws) == 4
    assert ws[0] == pytest.approx(43.0, rel=REL)
    assert ws[0] == pytest.approx(43.0, abs=0.1)
    # the carbody modes barely move with the elastic track
    assert freq(ms, "carbody bending") == pytest.approx(freq(coupled(ref, "C"), "carbody bending"), rel=0.005)


def test_chapter_6_carbody_on_secondary_suspension_alone(ref):
    # bogies as imposed motion (clamped): thesis 1.328 Hz and 8.058 Hz
    model = VehicleModel(ref, "flexible", "A")
    idx = [model.coordinates.index(c) for c in ("z_c", "theta_c", "q")]
    K = model.K[np.ix_(idx, idx)]
    M = model.M[np.ix_(idx, idx)]
    f = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)) / (2 * np.pi)
    assert f[0] == pytest.approx(1.328, rel=0.005)
    assert f[2] == pytest.approx(8.058, rel=0.001)


def test_rigid_carbody_has_no_bending(ref):
    ms = coupled(ref, "A", carbody="rigid")
    assert not any(m.name.startswith("carbody bending") for m in ms)
    assert freq(ms, "carbody bounce") == pytest.approx(1.17, rel=REL)


def test_calibration_check_series_21_76(s2176):
    """Calibration check: k_zc, k_zb and EI of series_21_76.toml were scaled so that the coupled
    model returns the measured 1.75 Hz and 8.45 Hz (thesis 8.2.3); only the bogie-mode clearance
    below is a consequence, not an input."""
    ms = coupled(s2176, "A")
    assert freq(ms, "carbody bounce") == pytest.approx(1.75, abs=0.005)
    assert freq(ms, "carbody bending") == pytest.approx(8.45, abs=0.005)
    # the bogie modes stay clear of the bending mode
    assert min(all_freqs(ms, "bogie bounce")) > 8.45 + 1.0


def test_damping_ratios_are_sane(ref):
    ms = coupled(ref, "A")
    bending = find_mode(ms, "carbody bending")
    assert ref.zeta_structural <= bending.damping_ratio < 0.05
    assert 0.05 < find_mode(ms, "carbody bounce").damping_ratio < 0.2
    undamped = coupled(ref.replace(c_zc=0, c_zb=0, zeta_structural=0), "A")
    assert all(abs(m.damping_ratio) < 1e-9 for m in undamped)
