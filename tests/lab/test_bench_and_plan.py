"""The simulated bench's physics, the drive plan and the analysis maths (pure parts)."""

import dataclasses
import math

import numpy as np
import pytest

from logger import ConfigError
from logger.lab import bench
from logger.lab.plan import DriveSchedule, parse_freqs
from processing.lab.analysis import half_power_damping, interpolate_peak, tone_amplitude


@pytest.mark.parametrize("bars,f,a", [(False, 8.8, 2.119), (True, 13.2, 1.25)])
def test_fitted_bench_reproduces_the_thesis_peaks(bars, f, a):
    fp, ap = bench.peak(bench.THESIS_BENCH, bars)
    assert fp == pytest.approx(f, abs=1e-3)
    assert ap == pytest.approx(a, rel=1e-4)


def test_fit_recovers_the_stored_parameters():
    start = dataclasses.replace(bench.THESIS_BENCH, thickness_m=0.012, bending_zeta=0.02,
                                bars_rot_stiffness_nm_per_rad=1000.0, bars_bending_zeta=0.03)
    fitted = bench.fit_bench(start)
    assert fitted.thickness_m == pytest.approx(bench.THESIS_BENCH.thickness_m, rel=1e-6)
    assert fitted.bars_rot_stiffness_nm_per_rad == pytest.approx(bench.THESIS_BENCH.bars_rot_stiffness_nm_per_rad, rel=1e-4)


def test_bars_only_stiffen_bending_not_the_rubber_modes():
    f0 = bench.natural_frequencies_hz(bench.THESIS_BENCH, False)
    f1 = bench.natural_frequencies_hz(bench.THESIS_BENCH, True)
    assert f0[0] == pytest.approx(f1[0], rel=1e-3)  # bounce on the rubber
    assert f1[2] > 1.45 * f0[2]  # first bending: 8.8 → 13.2 Hz


@pytest.mark.parametrize("bars,f", [(False, 8.8), (True, 13.2), (False, 5.0), (False, 20.0)])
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
