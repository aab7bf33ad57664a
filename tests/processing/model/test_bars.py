"""The anti-bending bars against the thesis's published numbers (chapters 6-7).

Each published number is checked within issue 15's tolerance (2 % for a frequency, ±3 points for
a ratio) unless docs/model-validation.md lists it as not reproduced; the list of those is fixed
here, so a change that breaks a reproduced number, or silently "fixes" a listed one, fails.
"""

import math

import numpy as np
import pytest

from processing import AnalysisError
from processing.model.bars import BarParams, load_bar_params
from processing.model.bars_checks import checks
from processing.model.matrices import VehicleModel
from processing.model.response import find_mode, modes

#: (start of the group, quantity) of every published number the model does not reproduce; each
#: carries its cause on docs/model-validation.md (section 7's list, section 8's computations).
NOT_REPRODUCED = {
    ("Damping", "bogie bounce (primary suspension, 0.22)"),
    ("Table 6.1", "k_z = 1e+08 N/m, K = inf"), ("Table 6.1", "k_z = 1e+08 N/m, K = 5"), ("Table 6.1", "k_z = 1e+08 N/m, K = 2"),
    ("Bar length", "carbody bending, l = 8.48 m"),
    ("ch. 7", "carbody bending, without bars"), ("ch. 7", "bogie pitch, without bars"),
    ("ch. 7", "bogie pitch, with bars (unchanged)"),
    *{("Fig. 7.3: the vehicle", f"{name}, k_z = {kz:.0e} N/m") for kz in (10e6, 100e6, 1e9, 10e9)
      for name in ("carbody bounce", "bogie pitch")},
    ("Fig. 7.6", "mid-carbody r.m.s., 176 km/h"), ("Fig. 7.6", "mid-carbody r.m.s., 250 km/h"),
    ("Fig. 7.6", "mid-carbody comfort index N_MVZ = 6·a_Wb, 178 km/h"),
    ("Fig. 7.6", "mid-carbody comfort index N_MVZ = 6·a_Wb, 250 km/h"),
}


def _listed(check) -> bool:
    return any(check.group.startswith(g) and check.quantity == q for g, q in NOT_REPRODUCED)


@pytest.mark.parametrize("check", checks(), ids=lambda c: f"{c.group[:12]}|{c.quantity}")
def test_published_number(check):
    if _listed(check):
        assert not check.holds, f"{check.quantity} now holds: move it out of the not-reproduced list and the doc"
        assert check.cause, f"{check.quantity}: a miss needs its cause"
        # documented with its closest value; it must still be the right order of magnitude
        assert 0.5 < check.value / check.thesis < 1.6
    else:
        assert check.holds, f"{check.quantity}: thesis {check.thesis}, model {check.value:.4g}"


def test_every_listed_miss_exists():
    rows = checks()
    for g, q in NOT_REPRODUCED:
        assert any(c.group.startswith(g) and c.quantity == q for c in rows), (g, q)


def test_rod_geometry_decides_model_c_and_the_fig_7_6_ratios():
    """Section 8 of docs/model-validation.md: with the pitch held at the thesis's 1.72 Hz, no rod
    geometry gives model C's bending 8.00 Hz; the bogie pitch 9.63 Hz needs h_b ≈ 0; the fig. 7.6
    ratios sweep across the thesis's values with h_b; the pitch trio wants h_b ≈ 0.235 m."""
    from processing.model.bars_checks import rod_geometry_scan

    rows = rod_geometry_scan()
    assert all(r.bending > 8.00 * 1.03 for r in rows)
    assert rows[0].h_b == 0 and rows[0].bogie_pitch == pytest.approx(9.63, rel=1e-3)
    assert rows[-1].pitch_trio[2] == pytest.approx(1.89, rel=0.005) and rows[0].pitch_trio[2] > 1.89 * 1.02
    r176 = [r.rms_176 for r in rows]
    assert r176 == sorted(r176, reverse=True) and r176[0] > 78 > r176[-1]


def test_fit_and_held_out_roles():
    rows = checks()
    fits = {c.quantity for c in rows if c.role == "fit"}
    assert fits == {"carbody bending, with bars", "bar bounce (thesis: 'pitch'), k_z = 1e+09 N/m",
                    "bar bounce (thesis: 'pitch'), k_z = 1e+10 N/m"}
    assert sum(c.role == "held-out" for c in rows) >= 45


def test_chapter_3_5_numbers_unchanged_by_the_bars_code(ref):
    """Without bars the model is the chapters 3-5 model (same matrices as before)."""
    plain = VehicleModel(ref, "flexible", "C")
    explicit = VehicleModel(ref, "flexible", "C", "rigid", "none", "dynamic")
    np.testing.assert_array_equal(plain.K, explicit.K)
    ms = modes(plain)
    assert find_mode(ms, "carbody bounce").frequency_hz == pytest.approx(1.17, rel=0.01)
    assert find_mode(ms, "carbody pitch").frequency_hz == pytest.approx(1.73, rel=0.01)


def test_non_inertia_bars_stiffen_only_the_bending(ref):
    bars = load_bar_params("reference")
    m = VehicleModel(ref, "flexible", "A", "rigid", "non-inertia", "dynamic", bars)
    assert m.coordinates == VehicleModel(ref).coordinates  # springs only, no new coordinates
    d = m.K - VehicleModel(ref).K
    iq = m.coordinates.index("q")
    assert d[iq, iq] > 0 and np.count_nonzero(d) == 1
    # the added modal stiffness is n_bars k_e h² (X'(x2) - X'(x1))²
    x1, x2 = bars.support_x()
    dslope = m.mode.slope(x2) - m.mode.slope(x1)
    assert d[iq, iq] == pytest.approx(2 * bars.k_e * bars.h**2 * dslope**2)


def test_longitudinal_series_stiffness():
    b = load_bar_params("reference")
    assert b.k == pytest.approx(b.E * math.pi * b.d**2 / 4 / b.l)
    assert b.k_e == b.k  # K = inf: rigid fastening
    assert b.replace(K=1.0).k_e == pytest.approx(b.k / 3)  # k in series with two k_x = k
    assert b.replace(K=2.0).k_e == pytest.approx(b.k / 2)


def test_inertia_bars_modes_named_and_bar_mass_counts(ref):
    bars = load_bar_params("reference", {"k_z": 1e7})
    m = VehicleModel(ref, "flexible", "C", "rigid", "inertia", "dynamic", bars)
    names = [x.name for x in modes(m, fmax_hz=100)]
    for n in ("bar bounce", "bar pitch", "bar bending", "carbody bending", "carbody bounce"):
        assert names.count(n) == 1
    assert np.trace(m.M[:3, :3]) > 0 and m.M[m.coordinates.index("z_a")].sum() == pytest.approx(2 * bars.mass)


def test_imposed_bogies_is_the_carbody_on_its_secondary_suspension(ref):
    """Chapter 6's simplified vehicle: the coupled model with the bogies held equals the carbody
    block of the full model."""
    full = VehicleModel(ref, "flexible", "A")
    imp = VehicleModel(ref, "flexible", "A", "rigid", "none", "imposed")
    assert imp.coordinates == ("z_c", "theta_c", "q")
    np.testing.assert_allclose(imp.K, full.K[:3, :3])
    # a uniform rise of the track lifts the carbody statically by the same amount
    u = np.linalg.solve(imp.K, imp.K_input @ np.ones(4))
    assert u == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)


@pytest.mark.parametrize("changes, message", [
    ({"k_z": 0.0}, "bars.k_z must be > 0"),
    ({"k_z": -1.0}, "bars.k_z must be > 0"),
    ({"l": 0.0}, "bars.l must be > 0"),
    ({"K": -2.0}, "bars.K must be > 0"),
    ({"d": math.inf}, "bars.d must be finite"),
    ({"l": 30.0}, "not shorter than the carbody"),
    ({"offset": 11.0}, "outside the carbody"),
])
def test_bad_bar_parameters_refused(ref, changes, message):
    with pytest.raises(AnalysisError, match=message):
        VehicleModel(ref, "flexible", "A", "rigid", "inertia", "dynamic", load_bar_params("reference").replace(**changes))


def test_bad_combinations_refused(ref):
    with pytest.raises(AnalysisError, match="rigid track"):
        VehicleModel(ref, "flexible", "A", "elastic", "none", "imposed")
    with pytest.raises(AnalysisError, match="flexible carbody"):
        VehicleModel(ref, "rigid", "A", "rigid", "inertia")
    with pytest.raises(AnalysisError, match="unknown bar parameter"):
        load_bar_params("reference").replace(L=3.0)
    with pytest.raises(AnalysisError, match="must be a number"):
        BarParams(k_z=float("nan"), K=1, r_theta=0, l=1, h=1, d=0.1, E=1e11, density=7800, zeta=0)
