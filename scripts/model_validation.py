"""Generate docs/model-validation.md: the vehicle model against the thesis's numbers.

Run: ``.venv/bin/python scripts/model_validation.py`` (writes the page) or ``--check``
(exit 1 if the page is out of date; tests/processing/model/test_model_validation_doc.py does the same).
Everything on the page is computed here from the shipped parameter sets.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import scipy.signal

from processing.model.matrices import VehicleModel
from processing.model.params import load_params
from processing.model.response import find_mode, modes, response_peak_hz, rms_vs_speed, subsystem_frequencies
from processing.model.simulate import ModelWaveform
from processing.model.bars import load_bar_params
from processing.model.bars_checks import RMS_BAND, RMS_TRACK, Check, checks

DOC = Path(__file__).resolve().parent.parent / "docs" / "model-validation.md"
TRACK = "ORE_B176_low"
BAND = (0.1, 20.0)


def _dev(model_value: float, thesis: float) -> str:
    return f"{(model_value / thesis - 1) * 100:+.1f} %"


def _f(ms, prefix: str, which: int = 0) -> float:
    return [m.frequency_hz for m in ms if m.name.startswith(prefix)][which]


def _eigen_section(ref) -> list[str]:
    out = ["## 1. Eigenfrequencies (reference set)", "",
           "Coupled = eigenvalues |λ|/2π of the full damped model (flexible carbody, rigid track); "
           "subsystem = the uncoupled formulas of `subsystem_frequencies` (free-free bending, bogie on "
           "its suspension with the carbody fixed, ...). The issue's tolerance is 2 %.", "",
           "| mode | suspension | thesis (Hz) | coupled (Hz) | dev. | subsystem (Hz) | dev. |",
           "|---|---|---|---|---|---|---|"]
    targets = [("carbody bounce", 1.17, "AB"), ("carbody pitch", 1.46, "AB"), ("carbody bending", 8.00, "AB"),
               ("bogie bounce", 6.65, "AB"), ("bogie pitch", 9.63, "AB"),
               ("carbody bounce", 1.17, "CD"), ("carbody pitch", 1.73, "CD"), ("carbody bending", 8.00, "CD"),
               ("bogie bounce", 6.65, "CD"), ("bogie pitch", 9.63, "CD")]
    for name, thesis, group in targets:
        for susp in group:
            model = VehicleModel(ref, "flexible", susp)
            ms = modes(model)
            vals = [m.frequency_hz for m in ms if m.name.startswith(name)]
            coupled = "/".join(f"{v:.3f}" for v in vals)
            worst = max(vals, key=lambda v: abs(v / thesis - 1))
            sub = subsystem_frequencies(model)[name]
            out.append(f"| {name} | {susp} | {thesis:.2f} | {coupled} | {_dev(worst, thesis)} | {sub:.3f} | {_dev(sub, thesis)} |")
    out += ["",
            "Reading: with suspensions A and B every coupled frequency is within 2 % (bogie pitch with B: "
            "+1.8 %, the rotational spring stiffens it). With C and D the thesis's bending 8.00 Hz and "
            "bogie pitch 9.63 Hz are the subsystem values (the free-free beam, the bogie on its primary "
            "suspension): in the coupled model the longitudinal rods, h_c below the neutral axis and "
            "h_b above the bogie's centre of mass, also resist the bending slope and the bogie pitch, "
            "so those two coupled frequencies rise (bending about +4 %, bogie pitch +8 to +10 %). The thesis itself says the rods couple "
            "bending and bogie pitch (section 7.5), so its table lists the uncoupled numbers. The "
            "tests check the coupled values where the thesis's numbers are coupled (bounce, pitch, "
            "bogie bounce) and the subsystem values for bending and bogie pitch with C/D.", ""]
    return out


def _table_3_1(ref) -> list[str]:
    out = ["## 2. Bending frequency against bending stiffness (Table 3.1)", "",
           "| EI (N·m²) | thesis (Hz) | free-free (Hz) | coupled, A (Hz) | dev. coupled |", "|---|---|---|---|---|"]
    for ei, thesis in ((1.776e9, 6.0), (3.158e9, 8.0), (4.934e9, 10.0)):
        model = VehicleModel(ref.replace(EI=ei), "flexible", "A")
        c = find_mode(modes(model), "carbody bending").frequency_hz
        out.append(f"| {ei:.4g} | {thesis:.0f} | {model.bending_free_free_hz:.3f} | {c:.3f} | {_dev(c, thesis)} |")
    out += ["", "The thesis's numbers are exactly the free-free beam (m_c·L³ fixed by them); the "
            "secondary suspension adds about 0.1 % in the coupled model.", ""]
    return out


def _kxc(ref) -> list[str]:
    out = ["## 3. Carbody pitch against the longitudinal stiffness (model C, section 4.3)", "",
           "Thesis: 1.72 / 1.81 / 1.89 Hz, read from the PSD above bogie 1 at 200 km/h. "
           "h_c = 1.36 m and h_b = 0.235 m were fitted to these three numbers (two parameters).", "",
           "| k_xc (MN/m) | thesis (Hz) | coupled eigen (Hz) | dev. | PSD peak above bogie 1, 200 km/h (Hz) |",
           "|---|---|---|---|---|"]
    for kxc, thesis in ((10e6, 1.72), (15e6, 1.81), (20e6, 1.89)):
        model = VehicleModel(ref.replace(k_xc=kxc), "flexible", "C")
        f = find_mode(modes(model), "carbody pitch").frequency_hz
        peak = response_peak_hz(model, (1.3, 2.5), 200 / 3.6, ref.a_c, track=TRACK)
        out.append(f"| {kxc / 1e6:.0f} | {thesis:.2f} | {f:.3f} | {_dev(f, thesis)} | {peak:.3f} |")
    out += ["", "The PSD peak differs from the eigenfrequency by damping, geometric filtering and the "
            "slope of the track spectrum; the fit used the eigenfrequency.", ""]
    return out


def _other_modes(ref) -> list[str]:
    model = VehicleModel(ref, "flexible", "C", "elastic")
    ws = _f(modes(model), "wheelset on track")
    m6 = VehicleModel(ref, "flexible", "A")
    idx = [m6.coordinates.index(c) for c in ("z_c", "theta_c", "q")]
    K, M = m6.K[np.ix_(idx, idx)], m6.M[np.ix_(idx, idx)]
    f6 = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)) / (2 * np.pi)
    return ["## 4. Elastic track and the carbody alone", "",
            "| quantity | thesis (Hz) | model (Hz) | dev. |", "|---|---|---|---|",
            f"| wheelset on track, elastic track, model C | 43 | {ws:.2f} | {_dev(ws, 43.0)} |",
            f"| carbody on secondary suspension alone, bounce (ch. 6) | 1.328 | {f6[0]:.3f} | {_dev(f6[0], 1.328)} |",
            f"| carbody on secondary suspension alone, bending (ch. 6) | 8.058 | {f6[2]:.3f} | {_dev(f6[2], 8.058)} |",
            "",
            "The 43 Hz mode is fitted: m_o = 1400 kg, 2k_H = 1.5 GN/m, m_s = 350 kg are [GUESS]es and "
            "k_zs = 66.5 MN/m per unit was solved for 43.0 Hz. The chapter 6 pair is NOT fitted: it is an "
            "independent check of k_zc (coupled fit) and of the beam and support geometry.", ""]


def _rms(params, susp, v, points, track_model="rigid"):
    return rms_vs_speed(VehicleModel(params, "flexible", susp, track_model), v, points, track=TRACK, band_hz=BAND).rms


def _rms_section(ref) -> list[str]:
    v = np.array([165.0, 250.0]) / 3.6
    pts = (0.0, ref.a_c)
    a, c, d = _rms(ref, "A", v, pts), _rms(ref, "C", v, pts), _rms(ref, "D", v, pts)
    c0 = _rms(ref.replace(c_xc=0.0), "C", v, pts)
    out = [f"## 5. r.m.s. comparisons (the thesis, chapter 5), track {TRACK}, band {BAND[0]:g}–{BAND[1]:g} Hz", "",
           "r.m.s. of the vertical acceleration from the predicted PSD; flexible carbody, rigid track "
           "unless said. c_xc = 50 kN·s/m was fitted to the four C-vs-A ratios (one parameter, four "
           "numbers); the column c_xc = 0 shows the model without that fit.", "",
           "| comparison | thesis | model | c_xc = 0 |", "|---|---|---|---|"]
    for i, kmh in enumerate((165, 250)):
        for j, where in enumerate(("mid-carbody", "above bogie 1")):
            thesis = {(0, 0): "+140 %", (1, 0): "+47 %", (0, 1): "+4.9 %", (1, 1): "+18.5 %"}[(i, j)]
            out.append(f"| C vs A, {where}, {kmh} km/h | {thesis} | {(c[i, j] / a[i, j] - 1) * 100:+.1f} % | "
                       f"{(c0[i, j] / a[i, j] - 1) * 100:+.1f} % |")
    for i, kmh in enumerate((165, 250)):
        out.append(f"| D vs C, mid-carbody, {kmh} km/h | \"not significantly different\" | {(d[i, 0] / c[i, 0] - 1) * 100:+.1f} % | |")
    d3 = _rms(ref.replace(k_thc=300e3), "D", v, (0.0,))
    c20 = _rms(ref.replace(k_xc=20e6), "C", v, (0.0,))
    th_d = {0: ("0.20", "0.19"), 1: ("0.33", "0.32")}
    th_c = {0: ("0.22", "0.32"), 1: ("0.34", "0.52")}
    for i, kmh in enumerate((165, 250)):
        out.append(f"| D, k_θc 128 → 300 kN·m/rad, mid, {kmh} km/h (m/s²) | {th_d[i][0]} → {th_d[i][1]} | "
                   f"{d[i, 0]:.3f} → {d3[i, 0]:.3f} ({(d3[i, 0] / d[i, 0] - 1) * 100:+.1f} %) | |")
    for i, kmh in enumerate((165, 250)):
        out.append(f"| C, k_xc 10 → 20 MN/m, mid, {kmh} km/h (m/s²) | {th_c[i][0]} → {th_c[i][1]} | "
                   f"{c[i, 0]:.3f} → {c20[i, 0]:.3f} ({(c20[i, 0] / c[i, 0] - 1) * 100:+.1f} %) | |")
    vs = np.arange(20.0, 251.0, 10.0) / 3.6
    rig = _rms(ref, "C", vs, pts)
    ela = _rms(ref, "C", vs, pts, "elastic")
    ratio = ela / rig - 1
    k = int(np.argmax(ratio[:, 0]))
    out.append(f"| elastic vs rigid track, model C, mid-carbody, max over 20–250 km/h | ≤ +4 % | "
               f"{ratio[k, 0] * 100:+.2f} % at {vs[k] * 3.6:.0f} km/h | |")
    kb = int(np.argmax(ratio[:, 1]))
    out.append(f"| elastic vs rigid track, model C, above bogie 1, max | \"increases only at the middle\" | "
               f"{ratio[kb, 1] * 100:+.2f} % at {vs[kb] * 3.6:.0f} km/h | |")
    out += ["",
            "Where the model disagrees:",
            "",
            f"- **Absolute levels** are {((c[0, 0] / 0.22) - 1) * 100:+.0f} % (model C, 165 km/h) to "
            f"{((d[1, 0] / 0.33) - 1) * 100:+.0f} % (model D, 250 km/h) above the thesis's. The ratios "
            "match better than the levels, so the likely cause is the track: which spectrum and level the "
            "thesis used is not stated in the summary (ORE B176 low level is assumed here; an r.m.s. "
            "scales with √A), and the integration band.",
            f"- **k_xc 10 → 20 MN/m** raises the mid-carbody r.m.s. by {(c20[0, 0] / c[0, 0] - 1) * 100:.0f} % / "
            f"{(c20[1, 0] / c[1, 0] - 1) * 100:.0f} % against the thesis's +45 % / +53 %. The stiffer rods "
            "act through h_c on the bending slope. h_c and h_b were fitted to the pitch frequencies and "
            "c_xc to the C/A ratios, so nothing is left to fit this one: the likely cause is the rod "
            "geometry and damping (h_c, h_b, c_xc, all unpublished) — e.g. a larger h_c with a smaller "
            "h_b would give the same pitch and a stronger k_xc effect on the bending. Not tuned away.",
            "- **Elastic track above the bogie**: the model also shows a small rise there (the thesis "
            "reports rises only at the middle); it depends on the [GUESS]ed wheelset and track masses.",
            ""]
    return out


def _series_21_76() -> list[str]:
    p = load_params("series_21_76")
    model = VehicleModel(p, "flexible", "A")
    ms = modes(model)
    out = ["## 6. Series 21-76 set (params/series_21_76.toml)", "",
           "Calibrated on the coupled natural frequencies (k_zc and k_zb by one factor, EI). Measured "
           "(thesis 8.2.3): bounce 1.75 Hz, bending 8.45 Hz at mid-carbody.", "",
           "| mode | frequency (Hz) | damping ratio |", "|---|---|---|"]
    for m in ms:
        out.append(f"| {m.name} | {m.frequency_hz:.3f} | {m.damping_ratio:.3f} |")
    out += ["", "Peak of the predicted mid-carbody acceleration PSD (what a spectrum shows) against "
            "speed. Geometric filtering by the 19-m and 2.56-m wheelbases pulls the peaks off the "
            "natural frequencies at some speeds (mid-carbody: |cos(ω a_c/V) cos(ω a_b/V)|).", "",
            "| speed (km/h) | bounce peak (Hz) | bending peak (Hz) |", "|---|---|---|"]
    for kmh in (30, 40, 50, 60, 80, 100, 110, 120, 140, 160):
        b = response_peak_hz(model, (0.8, 2.5), kmh / 3.6, 0.0, track=TRACK)
        e = response_peak_hz(model, (6.0, 12.0), kmh / 3.6, 0.0, track=TRACK)
        out.append(f"| {kmh} | {b:.3f} | {e:.3f} |")
    out += ["", "Simulated check (ModelWaveform, seed 1, 512 S/s, 120 s at constant speed, Welch "
            "Δf = 0.1 Hz, quadratic interpolation on the log-PSD):", "",
            "| speed (km/h) | bounce found (Hz) | predicted peak | natural | bending found (Hz) | predicted peak | natural |",
            "|---|---|---|---|---|---|---|"]
    fs = 512.0
    for kmh in (100, 140):
        w = ModelWaveform(p, fs, seed=1)
        v = kmh / 3.6
        n = int(120 * fs)
        t = np.arange(n) / fs
        a = np.hstack([w.next_block(t[i:i + 51], np.full(t[i:i + 51].size, v), v * t[i:i + 51]) for i in range(0, n, 51)])[0]
        f, pxx = scipy.signal.welch(a, fs=fs, nperseg=int(10 * fs))

        def peak(lo, hi):
            sel = np.flatnonzero((f >= lo) & (f <= hi))
            k = sel[np.argmax(pxx[sel])]
            x, y, z = np.log(pxx[k - 1:k + 2])
            return (k + 0.5 * (x - z) / (x - 2 * y + z)) * (f[1] - f[0])

        out.append(f"| {kmh} | {peak(0.8, 2.5):.3f} | {w.predicted_peak_hz('bounce', kmh):.3f} | "
                   f"{find_mode(ms, 'carbody bounce').frequency_hz:.3f} | {peak(6.0, 12.0):.3f} | "
                   f"{w.predicted_peak_hz('bending', kmh):.3f} | {find_mode(ms, 'carbody bending').frequency_hz:.3f} |")
    out += ["", "The analysis of a simulated run should compare its peaks with the *predicted peak* at the "
            "run's speed (`ModelWaveform.predicted_peak_hz`, `describe()['bounce_peak_hz']` at "
            "100 km/h); the natural frequencies agree with it within about 0.1 Hz at 100–140 km/h but "
            "not at every speed (e.g. 80 km/h).", ""]
    return out


def _bars_section() -> list[str]:
    bp = load_bar_params("reference")
    rows = checks()
    out = ["## 7. Anti-bending bars (thesis chapters 6–7)", "",
           "Bar set `params/bars_reference.toml`: two steel bars, l = 5.28 m, h = 1.2 m [THESIS]; "
           f"d = {bp.d:g} m (EI = {bp.EI:.3g} N·m², {bp.mass:.0f} kg and k = E·A/l = {bp.k:.3g} N/m per bar) and "
           f"r_theta = {bp.r_theta:g} m (k_θ = k_z·r_θ²) [INFERRED]; ζ = {bp.zeta:g} [THESIS 7.5]; the two end fastenings "
           "of a bar in series with it longitudinally, k_x = K·k each [INFERRED from Table 6.1]. "
           "Role: **fit** = used to infer a bar parameter; **held-out** = a prediction. Tolerance: 2 % for a "
           "frequency, ±3 percentage points for a ratio.", ""]
    group = None
    for c in rows:
        if c.group != group:
            group = c.group
            out += [f"### {group}", "", "| quantity | bars | role | thesis | model | dev. | holds |", "|---|---|---|---|---|---|---|"]
        if c.kind == "frequency":
            th, mv, dev = f"{c.thesis:.3f} Hz" if c.thesis < 10 else f"{c.thesis:.2f} Hz", f"{c.value:.3f} Hz", f"{c.deviation * 100:+.1f} %"
        else:
            th, mv, dev = f"{c.thesis:.0f} %", f"{c.value:.1f} %", f"{c.deviation:+.1f} pt"
        out.append(f"| {c.quantity} | {c.model} | {c.role} | {th} | {mv} | {dev} | {'yes' if c.holds else '**no**'} |")
        if group != (rows[rows.index(c) + 1].group if rows.index(c) + 1 < len(rows) else None):
            out.append("")
    bad = [c for c in rows if not c.holds]
    n_fit = sum(c.role == "fit" for c in rows)
    n_pred = sum(c.role == "held-out" for c in rows)
    n_pred_ok = sum(c.role == "held-out" and c.holds for c in rows)
    out += [f"**{len(rows) - len(bad)} of {len(rows)} published numbers hold**: {n_fit} of them were used to infer "
            f"bars.d and bars.r_theta (calibration, not evidence); of the {n_pred} predictions {n_pred_ok} hold. Every "
            f"thesis column above is the thesis's own number. The {len(bad)} misses, each with its cause (section 8 "
            "computes the ones that need a computation):", ""]
    causes: dict[str, list[Check]] = {}
    for c in bad:
        causes.setdefault(c.cause, []).append(c)
    for cause, cs in causes.items():
        items = []
        for c in cs:
            dev = f"{c.deviation * 100:+.1f} %" if c.kind == "frequency" else f"{c.deviation:+.1f} pt"
            th = f"{c.thesis:g} Hz" if c.kind == "frequency" else f"{c.thesis:g} %"
            mv = f"{c.value:.3f} Hz" if c.kind == "frequency" else f"{c.value:.1f} %"
            items.append(f"{c.group.split(' (')[0].split(':')[0]}, {c.quantity}: {th} → {mv} ({dev})")
        out.append(f"- {'; '.join(items)}. **Cause:** {cause}.")
    ref = load_params("reference")
    vs = np.arange(100.0, 251.0, 2.0)
    rc0 = rms_vs_speed(VehicleModel(ref, "flexible", "C"), vs / 3.6, (0.0,), track=RMS_TRACK, band_hz=RMS_BAND)
    rc1 = rms_vs_speed(VehicleModel(ref, "flexible", "C", "rigid", "non-inertia"), vs / 3.6, (0.0,), track=RMS_TRACK, band_hz=RMS_BAND)
    q = rc1.rms[:, 0] / rc0.rms[:, 0]
    m1 = vs[vs < 200][int(np.argmin(q[vs < 200]))]
    m2 = vs[vs >= 200][int(np.argmin(q[vs >= 200]))]
    out += [
        "",
        f"The speeds of the largest r.m.s. reductions (geometric filtering of the bending by the inferred 19-m bogie "
        f"spacing) are {m1:.0f} and {m2:.0f} km/h in the model against 176 and 250 km/h in the thesis.",
        "",
        "Comfort index: N_MVZ = 6·a_Wb, the vertical part of the mean comfort method of EN 12299 that the "
        "thesis's authors use (M. Dumitriu, D.I. Stănică, Appl. Sci. 2021, 11(9), 3953), with the r.m.s. of the "
        "stationary response in place of the 95th percentile [INFERRED; ratios are unaffected]. The thesis's "
        "summary does not define its \"ride comfort index\".",
        "",
    ]
    return out


def _bars_trends() -> list[str]:
    ref = load_params("reference")
    bp = load_bar_params("reference")
    v = np.arange(20.0, 251.0, 10.0) / 3.6
    hs = v * 3.6 >= 150

    def r(kind="none", **bo):
        model = VehicleModel(ref, "flexible", "C", "rigid", kind, "dynamic", bp.replace(**bo) if kind != "none" else None)
        return rms_vs_speed(model, v, (0.0, ref.a_c, -ref.a_c), track=RMS_TRACK, band_hz=RMS_BAND)

    r0, rn = r(), r("non-inertia")
    ratio = rn.rms / r0.rms
    out = ["### Trends of figs. 7.6–7.10 (ch. 7 vehicle, mid-carbody unless said, means over 150–250 km/h)", "",
           "| thesis's statement | model |", "|---|---|",
           f"| bars' effect above the bogies marginal (fig. 7.6) | r.m.s. ratio above bogie 1 / 2: mean {ratio[:, 1].mean():.2f} / "
           f"{ratio[:, 2].mean():.2f} (min {ratio[:, 1].min():.2f} / {ratio[:, 2].min():.2f}); mid-carbody mean {ratio[:, 0].mean():.2f} |"]
    cr = rn.comfort / r0.comfort
    near = (v * 3.6 >= 130) & (v * 3.6 <= 140)
    wide = (v * 3.6 >= 100) & (v * 3.6 <= 250)
    out.append(f"| fig. 7.6: a narrow range around 136 km/h where the mid-carbody comfort index is less influenced | comfort "
               f"ratio mid-carbody at 130–140 km/h {cr[near, 0].mean():.2f}, mean over 100–250 km/h {cr[wide, 0].mean():.2f} "
               f"({'holds' if cr[near, 0].mean() > cr[wide, 0].mean() + 0.1 else '**not reproduced**'}) |")
    hi = v * 3.6 > 200
    out.append(f"| fig. 7.6: above the bogies the comfort index falls more after 200 km/h, especially above bogie 2 | comfort "
               f"ratio above bogie 1 / 2, mean over 210–250 km/h: {cr[hi, 1].mean():.2f} / {cr[hi, 2].mean():.2f} "
               f"({'holds' if cr[hi, 2].mean() < cr[hi, 1].mean() else '**not reproduced**: bogie 2 is reduced less'}) |")
    lo = (v * 3.6 >= 80) & (v * 3.6 <= 175)
    cells = []
    for kz in (10e6, 100e6, 1e9, 10e9):
        ri = r("inertia", k_z=kz)
        cells.append(f"{kz:.0e}: {np.mean(ri.rms[lo, 0] / rn.rms[lo, 0]):.2f} / {np.mean(ri.rms[hs, 0] / rn.rms[hs, 0]):.2f}")
    out.append("| fig. 7.7: inertia bars (rigid longitudinally) lower the r.m.s. between 80 and 175 km/h, vary around the "
               "non-inertia result above | inertia / non-inertia r.m.s., mean 80–175 / 150–250 km/h, k_z " + "; ".join(cells) + " |")
    cells = []
    for K in (float("inf"), 5.0, 2.0, 1.0, 0.5):
        ri = r("inertia", k_z=1e9, K=K)
        cells.append(f"K {K:g}: {ri.rms[hs, 0].mean():.3f} m/s², N {ri.comfort[hs, 0].mean():.2f}")
    out.append("| fig. 7.8: lower K raises the r.m.s. and the comfort index | k_z = 1 GN/m: " + "; ".join(cells) + " |")
    a = r("inertia", k_z=10e6, K=0.5).rms[hs, 0].mean()
    b = r("inertia", k_z=10e9, K=0.5).rms[hs, 0].mean()
    out.append(f"| fig. 7.8: with a soft longitudinal fastening a stiffer k_z does not help | K = 0.5: k_z 10 MN/m → 10 GN/m: "
               f"{a:.3f} → {b:.3f} m/s² |")
    cells = []
    for length in (5.28, 6.88, 8.48):
        ri = r("inertia", k_z=1e9, K=0.5, l=length)
        cells.append(f"l {length:g} m: {ri.rms[hs, 0].mean():.3f} m/s², N {ri.comfort[hs, 0].mean():.2f}")
    out.append("| fig. 7.9: longer bars lower both (K = 0.5) | k_z = 1 GN/m: " + "; ".join(cells) + " |")
    cells = []
    for h in (1.2, 1.4):
        ri = r("inertia", k_z=1e9, K=0.5, h=h)
        cells.append(f"h {h:g} m: {ri.rms[hs, 0].mean():.3f} m/s², N {ri.comfort[hs, 0].mean():.2f}")
    out.append("| fig. 7.10: bars farther from the neutral axis lower both (K = 0.5) | k_z = 1 GN/m: " + "; ".join(cells) + " |")
    out += ["", "The tests (`tests/processing/model/test_bars_trends.py`) check each statement as a trend.", ""]
    return out


def _findings() -> list[str]:
    from processing.model.bars_checks import bar_length_readings, rod_geometry_scan, table_6_1_steps

    out = ["## 8. Published numbers the published model cannot give", "",
           "Computed here (so reproducible with `scripts/model_validation.py`); nothing below was tuned to the "
           "thesis's numbers. Inputs: the thesis's parameters where it gives them, the reference set's inferred "
           "ones otherwise (params/reference.toml says which).", "",
           "### 8.1 Model C: the rods' geometry decides the bending, the bogie pitch and the fig. 7.6 ratios", "",
           "The rods of suspension C (k_xc, a distance h_c below the carbody's neutral axis and h_b above the "
           "bogie's centre of mass) are what lift the carbody pitch from 1.46 Hz (A) to 1.72–1.89 Hz; their "
           "heights are not published. Each row solves h_c so that the pitch is the thesis's 1.72 Hz at "
           "k_xc = 10 MN/m, for one h_b:", "",
           "| h_b (m) | h_c (m) | pitch at 10/15/20 MN/m (thesis 1.72/1.81/1.89) | bending (8.00) | bogie pitch (9.63) | "
           "r.m.s. 176 / 250 km/h (78 / 69 %) | comfort 178 / 250 km/h (59 / 44 %) | comfort ratio 130–140 km/h / "
           "mean 100–250 km/h (\"less influenced\" near 136) |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rod_geometry_scan():
        out.append(f"| {r.h_b:g} | {r.h_c:.3f} | {' / '.join(f'{x:.3f}' for x in r.pitch_trio)} | {r.bending:.3f} | "
                   f"{r.bogie_pitch:.3f} | {r.rms_176:.1f} / {r.rms_250:.1f} | {r.comfort_178:.1f} / {r.comfort_250:.1f} | "
                   f"{r.comfort_136:.2f} / {r.comfort_mean:.2f} |")
    out += ["",
            "- **Bending 8.00 Hz in model C cannot follow**: the same rod term h_c·X'(±a_c) that resists the pitch "
            "resists the bending slope, so with the published pitch the coupled bending is 8.32–8.35 Hz for every "
            "h_b. The thesis's 8.00 Hz for fig. 7.2 (a) is its "
            "chapter-5 (suspension A) number, quoted.",
            "- **Bogie pitch 9.63 Hz in model C** needs h_b ≈ 0 (the rods at the bogie's centre of mass); then the "
            "pitch at 20 MN/m is 1.94 Hz (+2.8 %): the thesis's pitch trio and its model-C bogie pitch cannot both hold.",
            "- **Fig. 7.6's ratios are set by h_b**, not by the bars: from 90 % (h_b = 0) to 56 % (h_b = 0.235 m, the "
            "value the pitch trio gives, used by the reference set). The thesis's 78 / 69 % and 59 / 44 % lie at "
            "h_b ≈ 0.05–0.1 m, where the pitch at 20 MN/m misses by 2.2–2.6 %, and there (h_b ≤ 0.1 m) the "
            "comfort index is also \"less influenced\" around 136 km/h, as the thesis says, which it is not at "
            "h_b = 0.235 m. So the published ratios and the "
            "published pitch trio cannot both follow from model C with one rod geometry; the reference set keeps "
            "the trio (a frequency the thesis states three times) and lists the ratios as misses.", ""]
    out += ["### 8.2 Table 6.1 at k_z = 100 MN/m", "",
            "Rise of the carbody bending from k_z = 100 MN/m to 1 GN/m, per K (ch. 6 vehicle, inertia bars):", "",
            "| K | thesis (Hz) | model (Hz) |", "|---|---|---|"]
    for K, th, mo in table_6_1_steps():
        out.append(f"| {K:g} | {th:+.2f} | {mo:+.3f} |")
    ref = load_params("reference")
    bars = load_bar_params("reference")
    cells = []
    for kz, th6, th7 in ((100e6, 12.20, 12.78), (1e9, 13.21, 13.52), (10e9, 13.52, 13.60)):
        f6 = find_mode(modes(VehicleModel(ref, "flexible", "A", "rigid", "inertia", "imposed", bars.replace(k_z=kz)), fmax_hz=500.0),
                       "carbody bending").frequency_hz
        f7 = find_mode(modes(VehicleModel(ref, "flexible", "C", "rigid", "inertia", "dynamic", bars.replace(k_z=kz)), fmax_hz=500.0),
                       "carbody bending").frequency_hz
        cells.append(f"| {kz:.0e} | {th6:.2f} → {th7:.2f} ({th7 - th6:+.2f}) | {f6:.3f} → {f7:.3f} ({f7 - f6:+.3f}) |")
    out += ["", "The same bars and fastening (K = ∞) on the ch. 6 vehicle (Table 6.1) and on the ch. 7 vehicle (fig. 7.3):", "",
            "| k_z (N/m) | thesis, Table 6.1 → fig. 7.3 (Hz) | model (Hz) |", "|---|---|---|", *cells, "",
            "In the model the rise shrinks steadily as the fastening softens, and the vehicle changes the bending by "
            "+0.1–0.2 Hz at every k_z. The thesis's row at 100 MN/m does neither: its K = 2 step (+0.86 Hz) is out of "
            "line with its K = 5 and K = 1 steps, and its K = ∞ value is 0.58 Hz below its own fig. 7.3 value for "
            "the same bars (12.78 Hz, which the model reproduces). The row is inconsistent with the thesis's other "
            "numbers, not only with the model.", ""]
    readings = bar_length_readings()
    out += ["### 8.3 Bar length 8.48 m (k_z = 10 GN/m, K = 5)", "", "| reading of K for the longer bar | l = 5.28 m | l = 8.48 m |",
            "|---|---|---|", *[f"| {k} | {a:.3f} Hz | {b:.3f} Hz |" for k, (a, b) in readings.items()],
            "| thesis | 12.16 Hz | 13.14 Hz |", "",
            "Neither reading gives the thesis's +0.98 Hz; a fastening that softens faster than the bar would, but the "
            "thesis does not say how it scaled the fastening with the length.", ""]
    v = np.array([176.0, 178.0, 250.0]) / 3.6

    def ratios(susp="C", track=RMS_TRACK, band=RMS_BAND):
        r0 = rms_vs_speed(VehicleModel(ref, "flexible", susp), v, (0.0,), track=track, band_hz=band)
        r1 = rms_vs_speed(VehicleModel(ref, "flexible", susp, "rigid", "non-inertia"), v, (0.0,), track=track, band_hz=band)
        return (100 * r1.rms[:, 0] / r0.rms[:, 0], 100 * r1.comfort[:, 0] / r0.comfort[:, 0], 100 * r1.wz[:, 0] / r0.wz[:, 0])

    out += ["### 8.4 Fig. 7.6: what else could set the ratios", "",
            "| variant | r.m.s. 176 / 250 km/h | N_MVZ 178 / 250 km/h | Sperling W_z 178 / 250 km/h |", "|---|---|---|---|",
            "| thesis | 78 / 69 % | 59 / 44 % | – |"]
    for label, kw in (("reference (C, ORE B176 low, 0.1–20 Hz)", {}), ("band 0.5–80 Hz", {"band": (0.5, 80.0)}),
                      ("ORE B176 high", {"track": "ORE_B176_high"}), ("FRA class 3", {"track": "FRA_3"}),
                      ("suspension A (no rods)", {"susp": "A"}), ("suspension D", {"susp": "D"})):
        r, n, w = ratios(**kw)
        out.append(f"| {label} | {r[0]:.1f} / {r[2]:.1f} % | {n[1]:.1f} / {n[2]:.1f} % | {w[1]:.1f} / {w[2]:.1f} % |")
    out += ["", "The band, the track spectrum's shape and level move the ratios by less than a point; Sperling's W_z "
            "(a 0.3 power of the weighted energy) cannot give ratios as low as the thesis's comfort ones, so the "
            "thesis's index is linear in a weighted r.m.s., as N_MVZ is. Only the rods (suspension A at one end, "
            "h_b in 8.1) move the ratios by tens of points.", ""]
    return out


def render() -> str:
    ref = load_params("reference")
    lines = ["# Vehicle model validation", "",
             "Generated by `scripts/model_validation.py` from the shipped parameter sets — do not edit by "
             "hand; `tests/processing/model/test_model_validation_doc.py` fails when this page is out of date. Thesis "
             "values: the thesis, chapters 3–7. Model: `processing.model` "
             "(docs/model.md).", ""]
    lines += _eigen_section(ref)
    lines += _table_3_1(ref)
    lines += _kxc(ref)
    lines += _other_modes(ref)
    lines += _rms_section(ref)
    lines += _series_21_76()
    lines += _bars_section()
    lines += _bars_trends()
    lines += _findings()
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if docs/model-validation.md is out of date")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = DOC.read_text(encoding="utf-8") if DOC.exists() else ""
        if current != text:
            print(f"{DOC} is out of date; run scripts/model_validation.py", file=sys.stderr)
            return 1
        return 0
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text(text, encoding="utf-8")
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
