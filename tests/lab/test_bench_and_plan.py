"""The simulated bench's physics, the drive plan and the analysis maths (pure parts)."""

import dataclasses
import math

import numpy as np
import pytest

from logger import ConfigError
from logger.lab import bench
from logger.lab.bars import BarLine, bar_stiffness_matrix, line_loss_factor, strain_energy_damping
from logger.lab.plan import DriveSchedule, parse_freqs
from processing.lab.analysis import half_power_damping, interpolate_peak, tone_amplitude


def test_calibration_check_no_bars_bench_reproduces_the_thesis_peak():
    """Calibration check, not a validation: the thickness and the beam's loss factor were
    calibrated so that the no-bars bench peaks at the thesis's 8.8 Hz / 2.119 m/(N·s²)."""
    fp, ap = bench.peak(bench.THESIS_BENCH, False)
    assert fp == pytest.approx(8.8, abs=1e-3)
    assert ap == pytest.approx(2.119, rel=1e-4)


def test_calibration_recovers_the_stored_no_bars_parameters_and_leaves_the_bars_to_physics():
    start = dataclasses.replace(bench.THESIS_BENCH, thickness_m=0.012, beam_eta=0.03, bars_d_m=0.01)
    fitted = bench.calibrate_no_bars(start)
    assert fitted.thickness_m == pytest.approx(bench.THESIS_BENCH.thickness_m, rel=1e-6)
    assert fitted.beam_eta == pytest.approx(bench.THESIS_BENCH.beam_eta, rel=1e-4)
    # The bars follow from the scale rule (geometry of the full-size design), not from a fit.
    span, depth, d = bench.scale_model_bars(fitted.length_m, fitted.bending_ei)
    assert fitted.bars_d_m == pytest.approx(d, rel=1e-12) and fitted.bars_h_m == pytest.approx(depth)
    assert (fitted.bars_x[1] - fitted.bars_x[0]) * fitted.length_m == pytest.approx(span)
    assert span == pytest.approx(5.28 / 10) and depth == pytest.approx(1.2 / 10)  # 1:10 of the thesis's bars


def test_scale_rule_keeps_the_full_size_stiffness_number():
    fs = bench.FULL_SIZE_DESIGN
    pi_full = fs["n"] * fs["E"] * math.pi * fs["d"] ** 2 / 4 / fs["l"] * fs["h"] ** 2 * fs["L"] / fs["EI"]
    line = bench.THESIS_BENCH.bar_line
    pi_bench = line.n * line.k * line.h ** 2 * bench.THESIS_BENCH.length_m / bench.THESIS_BENCH.bending_ei
    assert pi_bench == pytest.approx(pi_full, rel=1e-9)
    assert 15 < pi_full < 30  # n·k·h²·L/(E_cI_c) of the thesis's bars (d = 0.17 m): about 22


def test_bars_add_the_shared_bar_element_and_only_to_symmetric_bending():
    p = bench.THESIS_BENCH
    _, _, K0 = bench.structure(p, False)
    _, _, K1 = bench.structure(p, True)
    d = bench._basis(p, np.array(p.bars_x) * p.length_m, derivative=True)
    np.testing.assert_allclose(K1 - K0, bar_stiffness_matrix(p.bar_line, d[:, 0], d[:, 1]), rtol=1e-12, atol=1e-9)
    f0 = bench.natural_frequencies_hz(p, False)
    f1 = bench.natural_frequencies_hz(p, True)
    assert f0[0] == pytest.approx(f1[0], rel=1e-3)  # bounce on the rubber
    assert f1[2] > 1.1 * f0[2]  # first bending stiffened
    assert f1[3] == pytest.approx(f0[3], rel=1e-9)  # antisymmetric bending: centred bars do not stretch


def test_with_bars_damping_follows_from_the_elements_loss_factors():
    p = bench.THESIS_BENCH
    z0 = bench.modal_damping(p, False)[2]
    # The bars carry part of the bending mode's strain energy; their own loss factor takes that part.
    stiff = dataclasses.replace(p, bars_eta_joint=0.0, bars_eta_bar=0.0)
    lossy = dataclasses.replace(p, bars_eta_joint=0.3)
    assert bench.modal_damping(stiff, True)[2] < 0.9 * z0  # lossless bars dilute the beam's damping
    assert bench.modal_damping(lossy, True)[2] > bench.modal_damping(p, True)[2]
    assert bench.modal_damping(lossy, False)[2] == pytest.approx(z0, rel=1e-12)  # no bars, no effect


def test_bar_element_series_stiffness_and_loss_factor():
    line = BarLine(E=2.1e11, d=0.02, l=1.0, h=0.1, K=2.0, eta_bar=0.01, eta_joint=0.1)
    assert line.k == pytest.approx(2.1e11 * math.pi * 1e-4)
    assert line.k_e == pytest.approx(line.k / 2)  # 1/k_e = 1/k + 2/(2k)
    assert line_loss_factor(math.inf, 0.01, 0.3) == 0.01  # a rigid fastening cannot dissipate
    assert line_loss_factor(2.0, 0.05, 0.05) == pytest.approx(0.05, rel=1e-12)
    assert 0.01 < line.eta < 0.1
    # Two springs in parallel: ζ = (η₁k₁ + η₂k₂)/(2(k₁ + k₂)).
    z = strain_energy_damping(np.array([[1.0]]), [(np.array([[3.0]]), 0.1), (np.array([[1.0]]), 0.5)])
    assert z[0] == pytest.approx((0.3 + 0.5) / 8)


def test_full_size_bar_params_use_the_shared_element():
    from processing.model.bars import load_bar_params

    bp = load_bar_params("reference", {"K": 2.0})
    assert bp.k_e == pytest.approx(bp.line.k_e) and bp.line.rot_stiffness == pytest.approx(2 * bp.k_e * bp.h ** 2)


@pytest.mark.parametrize("bars,f", [(False, 8.8), (True, 10.9), (False, 5.0), (False, 20.0)])
def test_time_domain_bench_measures_the_beams_accelerance(bars, f):
    # Force cell between shaker and beam: a/F is the beam's accelerance whatever the shaker does.
    rate = 4096.0
    sim = bench.BenchSimulator(bench.THESIS_BENCH, bars, rate_hz=rate, accel_x=(0.5,))
    t = np.arange(int(rate * 25)) / rate
    force, acc = np.zeros(0), np.zeros(0)
    for k in range(0, len(t), 10000):  # in blocks: the state carries over
        fo, ac = sim.step(0.1 * np.sin(2 * np.pi * f * t[k:k + 10000]))
        force, acc = np.concatenate([force, fo]), np.concatenate([acc, ac[0]])
    last = slice(-int(5 * rate), None)
    ratio = abs(tone_amplitude(acc[last], rate, f)) / abs(tone_amplitude(force[last], rate, f))
    assert ratio == pytest.approx(abs(bench.accelerance(bench.THESIS_BENCH, bars, [f])[0]), rel=2e-3)


def test_parse_freqs():
    assert parse_freqs("5:6:0.5") == (5.0, 5.5, 6.0)
    assert parse_freqs("8.8, 8.7,8.8") == (8.7, 8.8)
    assert parse_freqs("5:6:0.5,5.25") == (5.0, 5.25, 5.5, 6.0)
    for bad in ("", "5:4:1", "a", "5:6", "-1", "5:6:0"):
        with pytest.raises(ConfigError):
            parse_freqs(bad)


def _schedule(**kw):
    args = dict(rate_hz=1000.0, amplitude_v=0.3, limit_v=0.5, repeats=2, seconds=1.0, ramp_s=0.5, settle_s=1.0,
                settle_cycles=5, gap_s=0.1)
    args.update(kw)
    return DriveSchedule((5.0, 13.2, 20.0), **args)


def test_drive_is_ramped_bounded_and_continuous():
    s = _schedule()
    v = s.samples(0, s.total)
    assert np.max(np.abs(v)) <= 0.3 + 1e-12
    assert v[0] == 0.0 and abs(v[-1]) < 1e-12
    # No step: the largest sample-to-sample change is that of the full-amplitude 20 Hz sine.
    assert np.max(np.abs(np.diff(v))) <= 0.3 * 2 * math.pi * 20.0 / 1000.0 * 1.001
    # The recordings are at full amplitude.
    for st in s.steps:
        seg = v[st.start:st.start + st.n]
        assert np.all(s.envelope(np.arange(st.start, st.start + st.n))[0] == 1.0)
        assert np.max(np.abs(seg)) == pytest.approx(0.3, rel=5e-3)
    with pytest.raises(ConfigError):
        _schedule(amplitude_v=0.6)


def test_abort_ramps_down_from_where_the_drive_is():
    s = _schedule()
    k = s.steps[1].start + 123
    end = s.abort_at(k)
    v = s.samples(0, s.total)
    assert np.all(v[end:] == 0)
    assert np.max(np.abs(np.diff(v[k - 5:end + 5]))) <= 0.3 * 2 * math.pi * 5.0 / 1000.0 * 1.01
    assert abs(v[k]) > 0 or abs(v[k + 1]) > 0  # the ramp starts from the running drive, not from zero


def test_tone_amplitude_is_exact_off_bin():
    rate = 100.0
    t = np.arange(500) / rate  # 5 s: bins every 0.2 Hz
    for f in (8.7, 8.8, 13.33):
        x = 0.7 * np.sin(2 * np.pi * f * t + 0.3) + 0.05
        assert abs(tone_amplitude(x, rate, f)) == pytest.approx(0.7, rel=2e-3)


def test_peak_and_half_power_of_a_single_mode():
    fn, zeta = 8.8, 0.03
    f = np.arange(7.6, 10.01, 0.1)
    r = f / fn
    a = r ** 2 / np.sqrt((1 - r ** 2) ** 2 + (2 * zeta * r) ** 2)
    fp, ap = interpolate_peak(f, a)
    assert fp == pytest.approx(fn, abs=0.02)
    assert ap == pytest.approx(1 / (2 * zeta * math.sqrt(1 - zeta ** 2)), rel=0.03)
    assert half_power_damping(f, a, fp, ap) == pytest.approx(zeta, rel=0.1)
