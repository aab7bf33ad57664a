"""SSI-cov session identification (processing.analysis.ssi): lines, absent, weak, line-only and
white-noise sessions never raise and say why a mode is not identified; the found mode's interval
holds its truth. The generator is the study's (a), modal superposition with coloured,
speed-dependent input through the bogies' geometric filter (tests/processing/analysis/modal_generators.py)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

sys.path.insert(0, str(Path(__file__).parent))
import modal_generators as gen  # noqa: E402

from processing.analysis import modal, ssi  # noqa: E402

BANDS = [(0.8, 2.5), (6.0, 12.0)]
FS = 200.0  # generated; decimated ×4 to 50 S/s, the rate the analysis's long segments give


def _identify(runs, speeds):
    d = [signal.resample_poly(r, 1, 4) for r in runs]
    sp = [[v] * int(len(r) / 50.0 + 1) for r, v in zip(d, speeds)]
    return ssi.identify_session(d, 50.0, BANDS, sp)


def test_sinusoid_and_gaussian_kurtosis():
    """A sinusoid's band-passed kurtosis is 1.5, a Gaussian response's 3 (Brincker & Ventura §10.3)."""
    t = np.arange(200000) / 50.0  # 4000 s: a 0.7-Hz band gives ~2800 independent values, sd of kurtosis ≈ 0.1
    assert ssi.kurtosis_at(np.sin(2 * math.pi * 7.0 * t), 50.0, 7.0, 0.01) == pytest.approx(1.5, abs=0.05)
    y = np.random.default_rng(1).standard_normal(len(t))
    assert ssi.kurtosis_at(y, 50.0, 7.0, 0.01) == pytest.approx(3.0, abs=0.3)


def test_wheel_order():
    """k·V/(πD): 120 km/h on 0.92-m wheels is 11.53 Hz per order."""
    f1 = 120 / 3.6 / (math.pi * 0.92)
    assert ssi.wheel_order(2 * f1, 120.0) == 2
    assert ssi.wheel_order(1.5 * f1, 120.0) is None
    assert ssi.wheel_order(f1, None) is None


def test_absent_bending_with_line_is_not_identified_and_bounce_unaffected():
    """Bending absent, a narrow 7 Hz line in its band: bending not identified (a reason), the
    bounce found with an interval that holds 1.75 Hz (the old fit called the line a mode, ζ 0.002)."""
    runs, sp, _ = gen.superposition(3, duration_s=1800.0, fs=FS, bending_gain=0.0, line_hz=7.0, mains=False)
    modes, lines, _ = _identify(runs, sp)
    assert not modes[1].identified and modes[1].reason in ("line", "no_stable_pole", "no_interval")
    assert modes[0].identified and modes[0].frequency_ci[0] <= 1.75 <= modes[0].frequency_ci[1]
    assert any(ln["frequency_hz"] is not None and abs(ln["frequency_hz"] - 7.0) < 0.15 for ln in lines), lines


def test_white_noise_and_line_only_sessions_identify_nothing():
    """Sensor noise alone, or noise plus lines and wheel orders: nothing identified, no exception."""
    rng = np.random.default_rng(5)
    t = np.arange(int(1200 * FS)) / FS
    noise = [0.01 * rng.standard_normal(len(t))]
    modes, _, _ = _identify(noise, [100.0])
    assert [m.identified for m in modes] == [False, False] and all(m.reason for m in modes)
    lines = [0.01 * rng.standard_normal(len(t)) + 0.05 * np.sin(2 * math.pi * 1.6 * t) + 0.05 * np.sin(2 * math.pi * 7.3 * t)]
    modes, found, _ = _identify(lines, [100.0])
    assert [m.identified for m in modes] == [False, False] and all(m.reason for m in modes)


def test_short_empty_and_nan_inputs_do_not_raise():
    assert all(m.reason == "too_few_sequences" for m in _identify([np.zeros(1000)], [50.0])[0])
    assert all(not m.identified for m in ssi.identify_session([], 50.0, BANDS)[0])
    bad = [np.full(int(900 * 50), np.nan)]
    out = modal.identify_ssi(bad, 50.0, BANDS, ["bounce", "bending"], None, ("c",), 45)[0]
    assert all(not m.identified and m.reason for m in out)


def test_weak_bending_is_either_not_identified_or_honest():
    """Bending at 1/30 of its level (below the lines and wheel orders in its band): not identified
    with a reason, or identified with an interval holding 8.45 Hz — never a line or order named
    bending (the old fit gave 11.57 Hz, the first wheel order at 120 km/h)."""
    runs, sp, _ = gen.superposition(4, duration_s=1800.0, fs=FS, bending_gain=1 / 30, mains=False)
    modes, _, _ = _identify(runs, sp)
    b = modes[1]
    assert modes[0].identified
    if b.identified:
        assert b.frequency_ci[0] <= 8.45 <= b.frequency_ci[1], b
    else:
        assert b.reason in ("line", "no_stable_pole", "no_interval"), b


def test_wheel_diameter_is_configurable_and_moves_the_order():
    # An 8-min 50 S/s session (4 blocks) at 60 km/h: a random bounce response plus a sinusoid at the first
    # wheel order of an 840 mm (worn) wheel, 60/3.6/(π·0.84) = 6.316 Hz, in the bending band.
    # With D = 0.84 m it is listed as wheel order 1; with the new-wheel 0.92 m (order 1 at
    # 5.77 Hz, 1 % tolerance) it is not an order. A changed fixed line list does the same.
    fs, v = 50.0, 60.0
    f_line = v / 3.6 / (math.pi * 0.84)
    rng = np.random.default_rng(5)
    n = int(480 * fs)
    b, a = signal.cont2discrete(([2 * 0.1 * 11.0, 121.0], [1.0, 2 * 0.1 * 11.0, 121.0]), 1 / fs, method="zoh")[:2]
    y = signal.lfilter(np.ravel(b), np.ravel(a), rng.standard_normal(n)) + 0.05 * rng.standard_normal(n)
    y += 0.5 * np.sin(2 * math.pi * f_line * np.arange(n) / fs)
    sp = [[v] * int(n / fs + 1)]
    assert ssi.WHEEL_DIAMETER_M == 0.92
    _, worn, summary = modal.identify_ssi([y], fs, BANDS, ["bounce", "bending"], sp, ("c",), 24, wheel_diameter_m=0.84,
                                          fixed_lines_hz=(16.7,))
    _, new, _ = ssi.identify_session([y], fs, BANDS, sp, wheel_diameter_m=0.92)
    assert any(ln["wheel_order"] == 1 for ln in worn), worn
    assert not any(ln["wheel_order"] == 1 for ln in new), new
    assert any(ln["frequency_hz"] is not None and abs(ln["frequency_hz"] - f_line) < 0.1 for ln in new), new
    # what was used is recorded in the identification's summary (the analysis JSON's modal.ssi)
    assert summary["wheel_diameter_m"] == 0.84 and summary["fixed_lines_hz"] == [16.7]
    from processing import AnalysisError
    from processing.analysis.session import AnalysisConfig

    c = AnalysisConfig(wheel_diameter_m=0.84, fixed_lines_hz=[16.7, 50.0])
    assert c.fixed_lines_hz == (16.7, 50.0)
    for bad in ({"wheel_diameter_m": 0.0}, {"fixed_lines_hz": [-1.0]}):
        with pytest.raises(AnalysisError):
            AnalysisConfig(**bad)


def test_a_broad_mode_on_a_wheel_order_is_the_mode_and_a_sinusoid_there_the_line():
    """At 88 km/h the first order of 0.92-m wheels is 8.457 Hz, on the bending: a block whose
    bending (ζ 0.03, white input) sits there keeps it (it was called a line, and a 10-minute
    two-channel session lost its bending); a pure tone at that frequency is the line, listed as
    order 1 and never taken for the mode (what else the block's band holds is not asserted here)."""
    fs, speed = 50.0, 88.0
    order_hz = speed / 3.6 / (math.pi * 0.92)
    y = modal.synthetic_modal_response(fs, 150.0, [(1.75, 0.10, 1.0), (order_hz * 1.002, 0.03, 0.4)], seed=5,
                                       noise_rms=0.01)
    got = ssi.identify_block(y, fs, BANDS, speed)
    assert got.reasons == [None, None], got
    assert abs(got.f[1] - order_hz * 1.002) < 0.1 and 0.015 < got.z[1] < 0.06, got
    t = np.arange(int(150 * fs)) / fs
    tone = modal.synthetic_modal_response(fs, 150.0, [(1.75, 0.10, 1.0)], seed=6, noise_rms=0.01) \
        + 0.4 * np.sin(2 * math.pi * order_hz * t)
    got = ssi.identify_block(tone, fs, BANDS, speed)
    assert any(abs(f - order_hz) < 0.01 and k == 1 for f, k in got.lines), got.lines  # listed as order 1
    assert got.f[1] is None or abs(got.f[1] - order_hz) > 0.05 * order_hz, got  # and never the bending
