"""The thesis's published anti-bending-bar numbers (chapters 6–7) beside the model's values.

One list of :class:`Check` rows, each with the model variant it comes from, the thesis's number,
the model's number, the tolerance of issue 15 (2 % for a frequency, ±3 percentage points for a
ratio) and its role: ``fit`` (used to infer a bar parameter: ``bars.d`` from 14.05 Hz,
``bars.r_theta`` from 27.94 and 78.47 Hz) or ``held-out`` (a prediction). Used by
``scripts/model_validation.py`` (docs/model-validation.md) and by the tests, so the page and the
tests judge the same numbers.

Reading of the thesis where its text is ambiguous (documented on the validation page):

- fig. 7.3's "pitch frequency of the anti-bending bars" 11.18/16.08/27.94/78.47 Hz is the bars'
  **bounce** (symmetric, seen at mid-carbody; the ch. 6 text calls the same mode bounce:
  11.08 Hz at 10 MN/m), and the "gallop just over 40 Hz" (40.29 Hz) is the bars' **pitch**
  (antisymmetric, seen above the bogies);
- the bar-length study (12.16 → 13.14 Hz at k_z = 10 GN/m) was run with K = 5: 12.16 Hz is
  Table 6.1's (10 GN/m, K = 5) entry, and with K = ∞ the same bars give 13.5 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from processing.model.bars import load_bar_params
from processing.model.matrices import VehicleModel
from processing.model.params import load_params
from processing.model.response import find_mode, modes, rms_vs_speed

__all__ = ["Check", "checks", "TABLE_6_1", "RMS_TRACK", "RMS_BAND", "RodRow", "rod_geometry_scan", "table_6_1_steps",
           "bar_length_readings"]

# Table 6.1: carbody bending (Hz) against k_z (rows) and K (columns) [the thesis, section 6.3]
TABLE_6_1 = {
    100e6: (12.20, 11.51, 10.07, 9.88, 9.11),
    1e9: (13.21, 11.98, 10.93, 10.00, 9.18),
    10e9: (13.52, 12.16, 11.04, 10.07, 9.22),
    100e9: (13.56, 12.19, 11.05, 10.08, 9.23),
}
TABLE_6_1_K = (math.inf, 5.0, 2.0, 1.0, 0.5)
RMS_TRACK = "ORE_B176_low"
RMS_BAND = (0.1, 20.0)

CAUSE_T61 = ("the model's rise from 100 MN/m to 1 GN/m shrinks steadily as the fastening softens; the thesis's does not "
             "(its K = 2 entry is out of step), and its K = ∞ entry 12.20 Hz disagrees with its own fig. 7.3 value for the "
             "same bars, 12.78 Hz, which the model reproduces (section 8)")
CAUSE_LENGTH = ("neither reading of K = 5 for a longer bar gives 13.14 Hz: 13.50 Hz with k_x = 5·k(l), 14.03 Hz with the "
                "5.28-m bar's fastening (section 8)")
CAUSE_76 = ("set by the unpublished rod geometry, not by the bars: with h_b from 0 to 0.235 m (h_c solved for the pitch "
            "1.72 Hz) the ratios run from the thesis's side to the model's; the thesis's lie at h_b ≈ 0.05–0.1 m, where "
            "the pitch trio at 20 MN/m misses by 2.2–2.6 % (section 8); band, track spectrum and comfort formula move them "
            "by < 1 point")


@dataclass(frozen=True)
class Check:
    group: str
    quantity: str
    model: str  # which model variant
    thesis: float
    value: float
    kind: str  # "frequency" (2 %) or "ratio" (±3 points, values in %)
    role: str  # "fit" or "held-out"
    note: str = ""
    cause: str = ""  # why the model misses it (docs/model-validation.md lists every miss with it)

    @property
    def deviation(self) -> float:
        """Relative deviation (frequency) or difference in percentage points (ratio)."""
        return self.value / self.thesis - 1 if self.kind == "frequency" else self.value - self.thesis

    @property
    def holds(self) -> bool:
        return abs(self.deviation) <= (0.02 if self.kind == "frequency" else 3.0) + 1e-12


def _freq(model: VehicleModel, name: str) -> float:
    return find_mode(modes(model, fmax_hz=500.0), name).frequency_hz


@lru_cache(maxsize=1)
def checks() -> tuple[Check, ...]:
    ref = load_params("reference")
    bars = load_bar_params("reference")

    def ch6(kind="none", **bo):
        return VehicleModel(ref, "flexible", "A", "rigid", kind, "imposed", bars.replace(**bo) if kind != "none" else None)

    def ch7(kind="none", **bo):
        return VehicleModel(ref, "flexible", "C", "rigid", kind, "dynamic", bars.replace(**bo) if kind != "none" else None)

    out: list[Check] = []
    gd = "Damping ratios (reference set, suspension A): the thesis's degrees of damping against the modes' (%)"
    ms_a = modes(VehicleModel(ref, "flexible", "A"))
    cause_d = ("the thesis gives degrees of damping of the suspensions, not their definition; c_zc, c_zb are derived per unit "
               "(each damper carries its share of the mass, params/reference.toml), which makes the modes' ratios "
               "0.09 / 0.33; modal 0.12 / 0.22 would need c_zb = 1.7 kN·s/m, implausible")
    out += [
        Check(gd, "carbody bounce (secondary suspension, 0.12)", "no bars", 12.0, 100 * find_mode(ms_a, "carbody bounce").damping_ratio,
              "ratio", "held-out", cause=cause_d),
        Check(gd, "bogie bounce (primary suspension, 0.22)", "no bars", 22.0, 100 * find_mode(ms_a, "bogie bounce").damping_ratio,
              "ratio", "held-out", cause=cause_d),
    ]
    g6 = "ch. 6 simplified vehicle (suspension A, bogies imposed)"
    out += [
        Check(g6, "carbody bounce, without bars", "no bars", 1.328, _freq(ch6(), "carbody bounce"), "frequency", "held-out"),
        Check(g6, "carbody bending, without bars", "no bars", 8.058, _freq(ch6(), "carbody bending"), "frequency", "held-out"),
        Check(g6, "carbody bounce, with bars", "non-inertia", 1.334, _freq(ch6("non-inertia"), "carbody bounce"), "frequency", "held-out"),
        Check(g6, "carbody bending, with bars", "non-inertia", 14.05, _freq(ch6("non-inertia"), "carbody bending"), "frequency", "fit",
              "bars.d = 0.17 m inferred from it (steel bars, E·A/l in series with rigid fastenings)"),
        Check(g6, "carbody bending, k_z = 100 GN/m", "inertia", 13.51, _freq(ch6("inertia", k_z=100e9), "carbody bending"), "frequency", "held-out"),
    ]
    for kz, f in ((10e3, 0.72), (100e3, 2.38), (1e6, 6.59), (10e6, 11.08)):
        out.append(Check(g6, f"bar bounce, k_z = {kz:.0e} N/m", "inertia", f, _freq(ch6("inertia", k_z=kz), "bar bounce"), "frequency", "held-out"))
    for kz, f in ((1e6, 31.91), (10e6, 58.40)):
        out.append(Check(g6, f"bar bending, k_z = {kz:.0e} N/m", "inertia", f, _freq(ch6("inertia", k_z=kz), "bar bending"), "frequency", "held-out"))
    gt = "Table 6.1: carbody bending against k_z and K (ch. 6 vehicle, inertia bars)"
    for kz, row in TABLE_6_1.items():
        for K, f in zip(TABLE_6_1_K, row):
            out.append(Check(gt, f"k_z = {kz:.0e} N/m, K = {K:g}", "inertia", f, _freq(ch6("inertia", k_z=kz, K=K), "carbody bending"),
                             "frequency", "held-out", cause=CAUSE_T61 if kz == 100e6 else ""))
    gl = "Bar length (ch. 6 vehicle, inertia bars, k_z = 10 GN/m, K = 5)"
    for length, f in ((5.28, 12.16), (8.48, 13.14)):
        out.append(Check(gl, f"carbody bending, l = {length:g} m", "inertia", f, _freq(ch6("inertia", k_z=10e9, K=5.0, l=length), "carbody bending"),
                         "frequency", "held-out", cause=CAUSE_LENGTH))
    g7 = "ch. 7 full vehicle (suspension C, bogies bounce + pitch, rigid track), fig. 7.2"
    base = ch7()
    nonin = ch7("non-inertia")
    cause_bend = ("the rods, h_c below the neutral axis, that lift the pitch 1.46 → 1.72 Hz also resist the bending slope: with any "
                  "rod geometry that gives the pitch the coupled bending is 8.32–8.35 Hz (section 8); the thesis quotes the "
                  "chapter-5 (suspension A) value")
    cause_bp = ("the rods, h_b above the bogie's centre of mass, stiffen the bogie pitch; 9.63 Hz needs h_b ≈ 0, which the pitch "
                "trio at k_xc = 15/20 MN/m refuses (section 8); the thesis quotes the bogie on its primary suspension")
    for name, f in (("carbody bounce", 1.17), ("carbody pitch", 1.73), ("carbody bending", 8.00), ("bogie bounce", 6.65),
                    ("bogie pitch", 9.63)):
        out.append(Check(g7, f"{name}, without bars", "no bars", f, _freq(base, name), "frequency", "held-out",
                         cause={"carbody bending": cause_bend, "bogie pitch": cause_bp}.get(name, "")))
    out.append(Check(g7, "carbody bending, with bars", "non-inertia", 14.09, _freq(nonin, "carbody bending"), "frequency", "held-out"))
    for name, f in (("carbody bounce", 1.17), ("carbody pitch", 1.73), ("bogie bounce", 6.65), ("bogie pitch", 9.63)):
        out.append(Check(g7, f"{name}, with bars (unchanged)", "non-inertia", f, _freq(nonin, name), "frequency", "held-out",
                         cause=cause_bp if name == "bogie pitch" else ""))
    g73i = "Fig. 7.3: the vehicle's own modes with inertia bars (\"in all 4 diagrams\", section 7.5)"
    for kz in (10e6, 100e6, 1e9, 10e9):
        m = ch7("inertia", k_z=kz)
        for name, f in (("carbody bounce", 1.17), ("carbody pitch", 1.73), ("bogie bounce", 6.65), ("bogie pitch", 9.63)):
            cause = {"bogie pitch": cause_bp,
                     "carbody bounce": ("the bars' mass (2 × 941 kg, 5.5 % of the carbody's) lowers the bounce by 2.3 %; the thesis's "
                                        "1.17 Hz is its value without bars, or its bars are lighter than d = 0.17 m (inferred from "
                                        "14.05 Hz) makes them")}.get(name, "")
            out.append(Check(g73i, f"{name}, k_z = {kz:.0e} N/m", "inertia", f, _freq(m, name), "frequency", "held-out", cause=cause))
    g73 = "Fig. 7.3 (ch. 7 vehicle, inertia bars, rigid fastening longitudinally)"
    for kz, fb, fa in ((10e6, 14.67, 11.18), (100e6, 12.78, 16.08), (1e9, 13.52, 27.94), (10e9, 13.60, 78.47)):
        m = ch7("inertia", k_z=kz)
        out.append(Check(g73, f"carbody bending, k_z = {kz:.0e} N/m", "inertia", fb, _freq(m, "carbody bending"), "frequency", "held-out"))
        role = "fit" if kz >= 1e9 else "held-out"
        out.append(Check(g73, f"bar bounce (thesis: 'pitch'), k_z = {kz:.0e} N/m", "inertia", fa, _freq(m, "bar bounce"), "frequency", role,
                         "bars.r_theta = 0.127 m (k_theta = k_z·r_theta²) inferred from the 1 and 10 GN/m values" if role == "fit" else ""))
    m = ch7("inertia", k_z=10e6)
    out.append(Check(g73, "bar pitch ('gallop'), k_z = 1e+07 N/m", "inertia", 40.29, _freq(m, "bar pitch"), "frequency", "held-out"))
    out.append(Check(g73, "bar bending, k_z = 1e+07 N/m", "inertia", 58.55, _freq(m, "bar bending"), "frequency", "held-out"))
    # random track (fig. 7.6): ratios with/without bars at mid-carbody
    g76 = f"Fig. 7.6 random track (ch. 7 vehicle, non-inertia bars, {RMS_TRACK}, band {RMS_BAND[0]:g}–{RMS_BAND[1]:g} Hz), % of without bars"
    v = np.array([176.0, 178.0, 250.0]) / 3.6
    r0 = rms_vs_speed(base, v, (0.0,), track=RMS_TRACK, band_hz=RMS_BAND)
    r1 = rms_vs_speed(nonin, v, (0.0,), track=RMS_TRACK, band_hz=RMS_BAND)
    rms = 100 * r1.rms[:, 0] / r0.rms[:, 0]
    comfort = 100 * r1.comfort[:, 0] / r0.comfort[:, 0]
    out += [
        Check(g76, "mid-carbody r.m.s., 176 km/h", "non-inertia", 78.0, float(rms[0]), "ratio", "held-out", cause=CAUSE_76),
        Check(g76, "mid-carbody r.m.s., 250 km/h", "non-inertia", 69.0, float(rms[2]), "ratio", "held-out", cause=CAUSE_76),
        Check(g76, "mid-carbody comfort index N_MVZ = 6·a_Wb, 178 km/h", "non-inertia", 59.0, float(comfort[1]), "ratio", "held-out",
              cause=CAUSE_76),
        Check(g76, "mid-carbody comfort index N_MVZ = 6·a_Wb, 250 km/h", "non-inertia", 44.0, float(comfort[2]), "ratio", "held-out",
              cause=CAUSE_76),
    ]
    return tuple(out)


# ---- what the published model cannot give (docs/model-validation.md section 8) ---------------

@dataclass(frozen=True)
class RodRow:
    """Model C with one rod geometry: h_b (rod above the bogie's centre of mass), h_c solved so
    that the coupled carbody pitch is the thesis's 1.72 Hz at k_xc = 10 MN/m."""

    h_b: float
    h_c: float
    pitch_trio: tuple[float, float, float]  # k_xc = 10 / 15 / 20 MN/m (thesis 1.72 / 1.81 / 1.89)
    bending: float  # without bars (thesis, fig. 7.2 a: 8.00)
    bogie_pitch: float  # without bars, the lower of the two (thesis 9.63)
    rms_176: float  # % with / without non-inertia bars, mid-carbody (thesis 78)
    rms_250: float  # (thesis 69)
    comfort_178: float  # (thesis 59)
    comfort_250: float  # (thesis 44)
    comfort_136: float  # comfort ratio at 130-140 km/h ("less influenced" near 136 km/h)
    comfort_mean: float  # mean comfort ratio over 100-250 km/h


ROD_H_B = (0.0, 0.05, 0.1, 0.15, 0.2, 0.235)


@lru_cache(maxsize=1)
def rod_geometry_scan(h_bs: tuple[float, ...] = ROD_H_B) -> tuple[RodRow, ...]:
    """Model C's bending, bogie pitch and fig. 7.6 ratios against the unpublished rod geometry,
    every row consistent with the thesis's pitch 1.72 Hz (h_c solved for it)."""
    from scipy.optimize import brentq

    ref = load_params("reference")
    v = np.array([176.0, 178.0, 250.0]) / 3.6
    out = []
    for h_b in h_bs:
        def pitch(h_c: float, k_xc: float = 10e6, h_b: float = h_b) -> float:
            return _freq(VehicleModel(ref.replace(h_b=h_b, h_c=h_c, k_xc=k_xc), "flexible", "C"), "carbody pitch")

        h_c = brentq(lambda h: pitch(h) - 1.72, 0.05, 4.0, xtol=1e-6)
        p = ref.replace(h_b=h_b, h_c=h_c)
        base = VehicleModel(p, "flexible", "C")
        ms = modes(base)
        r0 = rms_vs_speed(base, v, (0.0,), track=RMS_TRACK, band_hz=RMS_BAND)
        r1 = rms_vs_speed(VehicleModel(p, "flexible", "C", "rigid", "non-inertia"), v, (0.0,), track=RMS_TRACK, band_hz=RMS_BAND)
        rms = 100 * r1.rms[:, 0] / r0.rms[:, 0]
        com = 100 * r1.comfort[:, 0] / r0.comfort[:, 0]
        vg = np.arange(100.0, 251.0, 10.0) / 3.6
        g0 = rms_vs_speed(base, vg, (0.0,), track=RMS_TRACK, band_hz=RMS_BAND)
        g1 = rms_vs_speed(VehicleModel(p, "flexible", "C", "rigid", "non-inertia"), vg, (0.0,), track=RMS_TRACK, band_hz=RMS_BAND)
        cg = g1.comfort[:, 0] / g0.comfort[:, 0]
        near = (vg * 3.6 >= 130) & (vg * 3.6 <= 140)
        out.append(RodRow(h_b, h_c, (pitch(h_c), pitch(h_c, 15e6), pitch(h_c, 20e6)), find_mode(ms, "carbody bending").frequency_hz,
                          find_mode(ms, "bogie pitch").frequency_hz, float(rms[0]), float(rms[2]), float(com[1]), float(com[2]),
                          float(cg[near].mean()), float(cg.mean())))
    return tuple(out)


def table_6_1_steps() -> list[tuple[float, float, float]]:
    """Per K: the rise of the carbody bending from k_z = 100 MN/m to 1 GN/m, thesis and model
    (ch. 6 vehicle, inertia bars). A smooth physical dependency shrinks as the fastening softens."""
    ref = load_params("reference")
    bars = load_bar_params("reference")
    out = []
    for j, K in enumerate(TABLE_6_1_K):
        f = [_freq(VehicleModel(ref, "flexible", "A", "rigid", "inertia", "imposed", bars.replace(k_z=kz, K=K)), "carbody bending")
             for kz in (100e6, 1e9)]
        out.append((K, TABLE_6_1[1e9][j] - TABLE_6_1[100e6][j], f[1] - f[0]))
    return out


def bar_length_readings() -> dict[str, tuple[float, float]]:
    """Carbody bending at l = 5.28 and 8.48 m (ch. 6 vehicle, inertia bars, k_z = 10 GN/m) under
    two readings of "K = 5" for a longer bar: k_x = 5·k(l) (the fastening scales with the bar),
    or k_x fixed at the 5.28-m bar's (the same fastening). Thesis: 12.16 → 13.14 Hz."""
    ref = load_params("reference")
    bars = load_bar_params("reference").replace(k_z=10e9)
    kx = 5.0 * bars.k
    out = {}
    for label, K_of in (("k_x = 5·k(l)", lambda b: 5.0), ("k_x of the 5.28-m bar", lambda b: kx / b.k)):
        f = []
        for length in (5.28, 8.48):
            b = bars.replace(l=length)
            f.append(_freq(VehicleModel(ref, "flexible", "A", "rigid", "inertia", "imposed", b.replace(K=K_of(b))), "carbody bending"))
        out[label] = (f[0], f[1])
    return out
