"""The replay's maths: anti-alias decimation, windowed r.m.s., distance, and a gap in the
acceleration going through the real Rerun logging path."""

from __future__ import annotations

import numpy as np
import pytest

from logger.reader import BlockRecord
from processing.replay.session import (ChannelReplay, FirDecimator, ReplayConfig, ReplayError, ReplaySummary, RouteClock,
                               WindowRms, anti_alias_taps, cumulative_distance_m, decimation_factor, haversine_m)


def _decimate(x, q, block, first=0):
    d = FirDecimator(q, anti_alias_taps(q), chunk=4096)
    idx, y = [], []
    for s in range(0, len(x), block):
        i, v = d.push(first + s, x[s:s + block])
        idx.append(i)
        y.append(v)
    i, v = d.flush()
    return np.concatenate(idx + [i]), np.concatenate(y + [v])


def test_decimation_factor():
    assert decimation_factor(2000.0, 2000.0) == 1
    assert decimation_factor(2000.2, 2000.0) == 1  # a read-back rate a hair above stays full
    assert decimation_factor(25000.0, 2000.0) == 13
    assert decimation_factor(50000.0, 2000.0) == 25
    with pytest.raises(ReplayError):
        decimation_factor(2000.0, 0.0)


def test_fir_passes_the_band_keeps_the_phase_and_rejects_aliases():
    fs, q = 25000.0, 13
    n = 100_000
    t = np.arange(n) / fs
    low = np.sin(2 * np.pi * 8.45 * t)  # bending: must pass unchanged and in phase
    alias = np.sin(2 * np.pi * 1500.0 * t)  # above the new Nyquist (961.5 Hz): would fold to 423 Hz
    idx, y = _decimate(low + alias, q, 2500)
    assert np.all(idx % q == 0) and np.all(np.diff(idx) == q)
    err = y - np.sin(2 * np.pi * 8.45 * idx / fs)
    assert np.max(np.abs(err)) < 2e-3  # ≥ 60 dB on the alias, delay compensated exactly
    _, y_alias = _decimate(alias, q, 2500)
    assert 20 * np.log10(np.max(np.abs(y_alias))) < -55.0


@pytest.mark.parametrize("q", [2, 13, 25])
def test_fir_response_pass_and_stop_band(q):
    from scipy import signal

    h = anti_alias_taps(q)
    assert len(h) % (2 * q) == 1  # delay a whole number of output samples
    np.testing.assert_allclose(h, h[::-1])  # linear phase
    f, resp = signal.freqz(h, worN=100_000, fs=1.0)
    nyq_new = 0.5 / q
    gain_db = 20 * np.log10(np.abs(resp) + 1e-300)
    assert np.max(gain_db[f >= nyq_new]) < -59.0
    assert np.max(np.abs(gain_db[f <= 0.8 * nyq_new])) < 0.01


def test_fir_streaming_does_not_depend_on_block_size():
    x = np.random.default_rng(3).standard_normal(60_000)
    i1, y1 = _decimate(x, 13, 2500, first=77)
    i2, y2 = _decimate(x, 13, 997, first=77)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_allclose(y1, y2, rtol=1e-12, atol=1e-12)


def test_window_rms_against_direct():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(10_000)
    w = WindowRms(1000, batch=3000)
    for s in range(0, 10_000, 700):
        w.push(5_000 + s, x[s:s + 700])
    centres, r = w.result()
    # Indices 5000…14999 → windows 5…14, all full.
    np.testing.assert_array_equal(centres, np.arange(5, 15) * 1000 + 500)
    np.testing.assert_allclose(r, np.sqrt(np.mean(x.reshape(10, 1000) ** 2, axis=1)), rtol=1e-12)


@pytest.mark.parametrize("n", [1000, 300, 7])
def test_window_rms_random_blocks_and_gaps(n):
    rng = np.random.default_rng(n)
    w = WindowRms(n, batch=5000)
    idx, xs, i = [], [], 123
    for _ in range(200):
        length = int(rng.integers(1, 2600))
        x = rng.standard_normal(length).astype(np.float32)
        w.push(i, x)
        idx.append(np.arange(i, i + length))
        xs.append(x)
        i += length + (int(rng.integers(1, 5000)) if rng.random() < 0.1 else 0)
    idx, x = np.concatenate(idx), np.concatenate(xs).astype(np.float64)
    centres, r = w.result(min_fraction=0.0)
    k = idx // n
    windows = np.unique(k)
    count = np.bincount(k - k[0])[windows - k[0]]
    ref = np.sqrt(np.bincount(k - k[0], weights=x * x)[windows - k[0]] / count)
    np.testing.assert_array_equal(centres, windows * n + n // 2)
    np.testing.assert_allclose(r, ref, rtol=1e-12)
    # Windows a gap left less than half full are left out by default.
    assert len(w.result()[0]) == int(np.sum(count >= n / 2))


def test_distance_one_degree_of_latitude():
    assert haversine_m(44.0, 26.0, 45.0, 26.0) == pytest.approx(111_195, rel=1e-3)
    d = cumulative_distance_m([44.0, 44.5, 45.0], [26.0, 26.0, 26.0])
    np.testing.assert_allclose(d, [0.0, 55_597.5, 111_195.0], rtol=1e-3)


def test_a_gap_is_not_filtered_across_and_times_restart_at_the_block(tmp_path, rrd_entities):
    import rerun as rr

    fs, q = 25000.0, 13
    stream = rr.RecordingStream("carbody-test")
    rrd = tmp_path / "gap.rrd"
    rr.save(rrd, recording=stream)
    clock = RouteClock(offset_ns=0, distance_timeline=False)
    summary = ReplaySummary()
    sink = ChannelReplay(rr, stream, "z", fs, clock, ReplayConfig(), summary)
    t0 = 1_700_000_000_000_000_000
    rng = np.random.default_rng(2)
    lost = 12_345  # samples lost in the gap; the second run's clock is its own block's time
    runs = [(0, t0, 50_000), (50_000 + lost, t0 + int((50_000 + lost) / fs * 1e9) + 7_000, 50_000)]
    for first, t, n in runs:
        for s in range(0, n, 2500):
            sink.feed(BlockRecord("z", t, t + int(round(s / fs * 1e9)), first + s, fs,
                                  rng.standard_normal(2500).astype(np.float32), False, 0.0, 0.0))
    sink.finish()
    stream.disconnect()
    e = rrd_entities(rrd)["/accel/z"]
    si = np.sort(e.column("sample_index"))
    ts = np.sort(e.column("gps_time"))
    half = (len(anti_alias_taps(q)) - 1) // 2
    in_gap = (si > 50_000 - 1 - half) & (si < 50_000 + lost + half)
    assert not in_gap.any()  # no output needs samples across the gap
    assert e.timelines == {"gps_time", "sample_index"}  # no position: no distance timeline
    after = si >= 50_000 + lost
    k = np.flatnonzero(after)[0]
    first, t, _ = runs[1]
    assert ts[k] == t + round((si[k] - first) / fs * 1e9)
    assert summary.rows["/accel/z"] == len(si)


def test_a_revised_gps_epoch_is_one_position_the_last_recorded():
    # A receiver that completes an epoch with a later sentence has it recorded twice (a
    # revision): the map and the distance timeline keep the last record of each GPS time.
    clock = RouteClock(offset_ns=0, distance_timeline=True)
    t0 = 1_700_000_000_000_000_000
    for k, (lat, lon) in enumerate([(44.40, 26.10), (44.41, 26.10), (44.42, 26.10)]):
        clock.add_position(t0 + k * 10**9, lat, lon)
    clock.add_position(t0 + 10**9, 44.4105, 26.10)  # epoch 1 again, revised
    t, lat, lon, d = clock.positions
    assert list(t) == [t0, t0 + 10**9, t0 + 2 * 10**9]
    assert list(lat) == [44.40, 44.4105, 44.42]
    assert d[-1] == pytest.approx((44.42 - 44.40) * 111_195, rel=2e-3)  # no back-and-forth added
