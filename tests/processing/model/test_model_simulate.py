"""ModelWaveform: the simulated acceleration source behaves like the model predicts."""

import numpy as np
import pytest
import scipy.signal

from logger.sources import AccelWaveform
from processing import AnalysisError
from processing.model.response import acceleration_psd
from processing.model.simulate import ModelWaveform


def run(w, fs, speed_mps, seconds, block_s=0.1, s0=0.0):
    """Drive a waveform like the simulated source: contiguous blocks, time/speed/distance."""
    n = int(round(seconds * fs))
    t = np.arange(n) / fs
    v = np.broadcast_to(np.asarray(speed_mps, dtype=float), (n,)) if np.ndim(speed_mps) == 0 else np.asarray(speed_mps)
    s = s0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / fs)])
    step = int(round(block_s * fs))
    return np.hstack([w.next_block(t[i:i + step], v[i:i + step], s[i:i + step]) for i in range(0, n, step)])


def welch_peak(f, p, lo, hi):
    """Peak in [lo, hi] with quadratic interpolation on the log-PSD."""
    sel = np.flatnonzero((f >= lo) & (f <= hi))
    k = sel[np.argmax(p[sel])]
    a, b, c = np.log(p[k - 1:k + 2])
    return (k + 0.5 * (a - c) / (a - 2 * b + c)) * (f[1] - f[0])


@pytest.fixture(scope="module")
def run_100kmh():
    fs = 512.0
    w = ModelWaveform("series_21_76", fs, seed=11, points=(0.0, 9.5))
    a = run(w, fs, 100 / 3.6, 120.0)
    return w, fs, a


def test_satisfies_the_logger_protocol():
    w = ModelWaveform("series_21_76", 2000.0, points=(0.0, 9.5, -9.5))
    assert isinstance(w, AccelWaveform)
    assert w.n_channels == 3
    d = w.describe()
    for key in ("model", "params", "track", "bounce_hz", "bending_hz", "bounce_peak_hz", "bending_peak_hz"):
        assert isinstance(d[key], str) and d[key]
    assert float(d["bounce_hz"]) == pytest.approx(1.75, abs=0.01)
    assert float(d["bending_hz"]) == pytest.approx(8.45, abs=0.01)


def test_spectrum_peaks_at_the_described_frequencies(run_100kmh):
    # 120 s at 100 km/h, Welch Δf = 0.1 Hz, quadratic interpolation on the log-PSD
    w, fs, a = run_100kmh
    f, p = scipy.signal.welch(a[0], fs=fs, nperseg=int(10 * fs))
    d = w.describe()
    bounce = welch_peak(f, p, 0.8, 2.5)
    bending = welch_peak(f, p, 6.0, 12.0)
    assert bounce == pytest.approx(float(d["bounce_peak_hz"]), abs=0.1)
    assert bending == pytest.approx(float(d["bending_peak_hz"]), abs=0.1)
    # and the predicted spectrum peaks sit within 0.1 Hz of the natural frequencies at 100 km/h
    assert float(d["bounce_peak_hz"]) == pytest.approx(float(d["bounce_hz"]), abs=0.1)
    assert float(d["bending_peak_hz"]) == pytest.approx(float(d["bending_hz"]), abs=0.1)


def test_simulated_psd_level_matches_the_model(run_100kmh):
    w, fs, a = run_100kmh
    f, p = scipy.signal.welch(a, fs=fs, nperseg=int(10 * fs))
    S = acceleration_psd(w.model, f[1:], 100 / 3.6, w.points, track=w.track_name)[0]
    for lo, hi in [(0.5, 3.0), (6.0, 11.0), (0.5, 20.0)]:
        sel = (f[1:] >= lo) & (f[1:] <= hi)
        sim = np.trapezoid(p[:, 1:][:, sel], f[1:][sel], axis=-1)
        pred = np.trapezoid(S[:, sel], f[1:][sel], axis=-1)
        np.testing.assert_allclose(sim, pred, rtol=0.25, err_msg=f"band {lo}-{hi} Hz")


def test_bending_shows_more_at_mid_carbody_than_above_the_bogie(run_100kmh):
    w, fs, a = run_100kmh
    f, p = scipy.signal.welch(a, fs=fs, nperseg=int(10 * fs))
    sel = (f > 8.0) & (f < 9.0)
    assert p[0, sel].sum() > 2 * p[1, sel].sum()


def test_standstill_is_finite_and_small():
    fs = 2000.0
    w = ModelWaveform("series_21_76", fs, seed=3, noise_asd=1e-4)
    n = 4000
    out = w.next_block(np.arange(n) / fs, np.zeros(n), np.full(n, 1234.5))
    assert np.all(np.isfinite(out))
    assert np.std(out) == pytest.approx(1e-4 * np.sqrt(fs / 2), rel=0.1)  # just the noise floor
    quiet = ModelWaveform("series_21_76", fs, seed=3, noise_asd=0.0)
    assert np.max(np.abs(quiet.next_block(np.arange(n) / fs, np.zeros(n), np.zeros(n)))) < 1e-9


def test_block_size_does_not_change_the_output():
    fs = 1000.0
    a = run(ModelWaveform("reference", fs, seed=4, noise_asd=0.0), fs, 30.0, 5.0, block_s=0.1)
    b = run(ModelWaveform("reference", fs, seed=4, noise_asd=0.0), fs, 30.0, 5.0, block_s=0.037)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.max(np.abs(a)))


def test_seeded_reproducible_and_seed_dependent():
    fs = 500.0
    a = run(ModelWaveform("series_21_76", fs, seed=9), fs, 20.0, 2.0)
    b = run(ModelWaveform("series_21_76", fs, seed=9), fs, 20.0, 2.0)
    c = run(ModelWaveform("series_21_76", fs, seed=10), fs, 20.0, 2.0)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_stop_accelerate_cruise_brake_stays_finite_and_speed_dependent():
    fs = 500.0
    w = ModelWaveform("series_21_76", fs, seed=5)
    t = np.arange(int(200 * fs)) / fs
    v = np.interp(t, [0, 10, 60, 140, 190, 200], [0, 0, 44.4, 44.4, 0, 0])
    a = run(w, fs, v, 200.0, s0=100_000.0)[0]
    assert np.all(np.isfinite(a))
    still = a[t < 9].std()
    cruise = a[(t > 70) & (t < 130)].std()
    assert cruise > 50 * still
    assert 0.05 < cruise < 2.0  # m/s², the range measured on the 21-76 car (thesis 8.2.3)


def test_matches_the_direct_frequency_domain_response_to_a_sine():
    # a harmonic track η(s) replaced by a custom profile: compare amplitude with |H_a|
    fs = 400.0
    w = ModelWaveform("reference", fs, noise_asd=0.0, points=(0.0,))
    lam_m = 25.0  # wavelength
    v = 40.0
    f0 = v / lam_m

    class Sine:
        def elevation(self, s):
            return 1e-3 * np.sin(2 * np.pi * np.asarray(s) / lam_m)

    w._profile = Sine()
    a = run(w, fs, v, 40.0)[0]
    tail = a[int(20 * fs):]
    amp = np.sqrt(2) * tail.std()
    from processing.model.response import frf

    H = abs(frf(w.model, np.array([f0]), v, (0.0,))[0, 0, 0])
    assert amp == pytest.approx(1e-3 * H, rel=0.01)


def test_bad_arguments():
    with pytest.raises(AnalysisError):
        ModelWaveform("series_21_76", 0.0)
    with pytest.raises(AnalysisError, match="outside the carbody"):
        ModelWaveform("series_21_76", 1000.0, points=(20.0,))
    with pytest.raises(AnalysisError, match="unknown track spectrum"):
        ModelWaveform("series_21_76", 1000.0, track="bumpy")


# --- the realistic simulated train (issue 14) ----------------------------------------------

def test_incoherent_inputs_have_the_stated_coherence():
    # The inputs of two wheelsets, aligned in space (same track position), are coherent at long
    # wavelengths and 1/(1 + ratio) coherent well below the incoherence wavelength.
    from processing.model.track import RouteTrackProfile, incoherent_spectrum, track_spectrum

    base = track_spectrum("ORE_B176_low")
    inc = incoherent_spectrum(base, 3.0, 15.0)
    common = RouteTrackProfile(base, seed=2, dx_m=0.1, origin_m=0.0)
    own = [RouteTrackProfile(inc, seed=(2, j), dx_m=0.1, origin_m=0.0) for j in range(2)]
    p = np.arange(0.0, 60_000.0, 0.1)
    eta = common.elevation(p)
    u = [eta + o.elevation(p) for o in own]
    k, coh = scipy.signal.coherence(u[0], u[1], fs=10.0, nperseg=4096)
    om = 2 * np.pi * k
    expected = 1.0 / (1.0 + 3.0 * (om**2 + base.omega_r**2) / (om**2 + (2 * np.pi / 15.0) ** 2))
    for lo, hi in [(0.03, 0.06), (1.0, 2.0), (3.0, 6.0)]:
        sel = (om >= lo) & (om < hi)
        assert np.mean(coh[sel]) == pytest.approx(np.mean(expected[sel] ** 2), abs=0.06), (lo, hi)


def test_route_profile_is_the_same_track_both_ways_and_in_any_order():
    from processing.model.track import RouteTrackProfile, spatial_psd

    a = RouteTrackProfile("ORE_B176_low", seed=4, origin_m=-1000.0)
    b = RouteTrackProfile("ORE_B176_low", seed=4, origin_m=-1000.0)
    p = np.linspace(2000.0, 9000.0, 50_001)
    np.testing.assert_array_equal(a.elevation(p), b.elevation(p[::-1])[::-1])
    # seamless across chunk joins (conditioned on the next chunk's first state): the spectrum holds
    y = RouteTrackProfile("ORE_B176_low", seed=5, dx_m=0.1, origin_m=0.0).elevation(np.arange(0.0, 80_000.0, 0.1))
    k, P = scipy.signal.welch(y, fs=10.0, nperseg=8192)
    om, S = 2 * np.pi * k, P / (2 * np.pi)
    for lo, hi in [(0.1, 0.3), (0.5, 1.5), (2.0, 6.0), (6.0, 12.0)]:
        sel = (om >= lo) & (om < hi)
        assert np.mean(S[sel]) / np.mean(spatial_psd(om[sel], "ORE_B176_low")) == pytest.approx(1.0, abs=0.12), (lo, hi)


def test_return_direction_meets_the_same_track_at_the_same_place():
    fs = 200.0
    L = 5000.0
    out = ModelWaveform("series_21_76", fs, seed=6, noise_asd=0.0, incoherent_ratio=0.0)
    back = ModelWaveform("series_21_76", fs, seed=6, noise_asd=0.0, incoherent_ratio=0.0, direction="return", route_length_m=L)
    out._build_profiles()
    back._build_profiles()
    # the leading wheelset outbound at route position p is the trailing one on the return at p
    p = 2500.0
    assert out._profile.elevation(np.array([p])) == back._profile.elevation(np.array([p]))
    assert back.describe()["travel_direction"] == "return"
    with pytest.raises(AnalysisError, match="route length"):
        ModelWaveform("series_21_76", fs, direction="return")


def test_incoherence_fills_the_wheelbase_notch():
    # At 156 km/h the Y32R wheelbase (2.56 m) cancels a coherent input at 8.45 Hz; with the
    # incoherent part the bending peak is back in the simulated spectrum.
    fs = 256.0
    v = 156 / 3.6
    coh = run(ModelWaveform("series_21_76", fs, seed=7, noise_asd=0.0, incoherent_ratio=0.0), fs, v, 120.0)[0]
    inc = run(ModelWaveform("series_21_76", fs, seed=7, noise_asd=0.0, incoherent_ratio=4.0), fs, v, 120.0)[0]
    f, pc = scipy.signal.welch(coh, fs=fs, nperseg=int(10 * fs))
    _, pi = scipy.signal.welch(inc, fs=fs, nperseg=int(10 * fs))
    near = (f > 8.2) & (f < 8.7)
    assert pi[near].max() > 5 * pc[near].max()


def test_simulated_chain_rolls_off_settles_and_is_recorded(simulated_config):
    import dataclasses

    from logger.simulate import SimulatedTrain
    from processing.model.simulate import waveform_from_config

    cfg = simulated_config()
    train = SimulatedTrain(cfg, fast=True, waveform=waveform_from_config(cfg))
    assert train.realistic
    train.open()
    ch = train.channels[0]
    assert ch.coupling == "AC (simulated chain)" and (ch.ac_coupling_hz, ch.sensor_highpass_hz) == (0.5, 0.484)
    meta = train.simulation_metadata()
    for key in ("speed_fluctuation_kmh", "gps_speed_noise_mps", "gps_missing_epoch_rate", "gps_latency_jitter_s",
                "sensor_noise_asd_mps2_per_rthz", "chain_corners_hz", "iepe_settling_s", "travel_direction"):
        assert key in meta
    assert 1.0 < float(meta["iepe_settling_s"]) < 20.0
    # the chain's response: a 1 Hz sine comes out with the two first-order high-passes' gain
    chain = train.chain
    fs = chain.fs
    t = np.arange(int(60 * fs)) / fs
    quiet = dataclasses.replace(cfg.simulation, sensor_noise_asd=0.0, iepe_settling_ms2=0.0)
    from logger.simulate import SimulatedChain

    c = SimulatedChain(cfg, 1, fs, quiet)
    y = c.apply(np.sin(2 * np.pi * 1.0 * t)[None, :])[0]
    gain = np.sqrt(2) * y[int(30 * fs):].std()
    expected = np.prod([1 / np.sqrt(1 + (fc / 1.0) ** 2) for fc in (0.5, 0.484)])
    assert gain == pytest.approx(expected, rel=0.01)
    # settling: the start-up step decays through the high-passes
    c2 = SimulatedChain(cfg, 1, fs, dataclasses.replace(quiet, iepe_settling_ms2=50.0))
    z = c2.apply(np.zeros((1, t.size)))[0]
    assert abs(z[0]) == pytest.approx(50.0, rel=0.01) and abs(z[int(c2.settling_s * fs) + 10]) < 1e-3


def test_simulated_gps_is_noisy_jittered_and_misses_epochs():
    from gps.route import SpeedProfile
    from gps.simulated import NmeaSimulator

    profile = SpeedProfile.build()
    clean = NmeaSimulator(profile, 0, seed=3)
    real = NmeaSimulator(profile, 0, seed=3, speed_noise_mps=0.05, missing_epoch_rate=0.01, latency_jitter_s=0.015)
    ks = range(600, 4600)
    missing = sum(real.is_missing(k) for k in ks)
    assert 20 <= missing <= 65  # 1 % of 4000
    assert all(real.epoch(k)[1] == [] for k in ks if real.is_missing(k))
    err = np.array([real.measured_speed(k, 40.0) - 40.0 for k in ks])
    assert err.std() == pytest.approx(0.05, rel=0.1) and abs(err.mean()) < 0.005
    jit = np.array([real.latency_offset_s(k) for k in ks])
    assert jit.std() == pytest.approx(0.015, rel=0.1) and np.max(np.abs(jit)) <= 0.045 + 1e-12
    assert clean.latency_offset_s(700) == 0.0 and not any(clean.is_missing(k) for k in ks)


def test_speed_fluctuates_like_a_train_and_stops_stay_stops():
    from gps.route import SpeedProfile

    flat = SpeedProfile.build()
    real = SpeedProfile.build(fluctuation_kmh=1.5, fluctuation_s=40.0, seed=2)
    t = np.arange(0.0, flat.duration_s, 1.0)
    d = (real.speed(t) - flat.speed(t)) * 3.6
    cruise = flat.speed(t) > 30 / 3.6
    assert d[cruise].std() == pytest.approx(1.5, rel=0.3)
    assert np.all(real.speed(t[flat.speed(t) == 0]) == 0)
    assert real.for_direction("return").route.waypoints[0].name == "Constanța"


def test_return_run_is_recorded_from_constanta_with_settling(tmp_path, simulated_config):
    import dataclasses

    from logger.reader import Recording
    from logger.recorder import Recorder
    from logger.simulate import SimulatedTrain
    from processing.model.simulate import waveform_from_config

    cfg = simulated_config()
    cfg = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, direction="return"))
    train = SimulatedTrain(cfg, fast=True, waveform=waveform_from_config(cfg), duration_s=60.0)
    out = tmp_path / "ret"
    Recorder(cfg, out, train, train.gps_source(), clock=train.clock, queue_maxsize=256, fsync_interval_s=1.0).run(duration_s=60.0)
    rec = Recording(out)
    assert abs(rec.positions[0].lon - 28.62) < 0.01 and rec.positions[-1].lon < rec.positions[0].lon  # leaving Constanța westwards
    meta = rec.channel_metadata("carbody_mid_z")
    assert meta["travel_direction"] == "return" and meta["route_from"] == "Constanța"
    settling = [e for e in rec.events if e.kind == "SETTLING"]
    assert len(settling) == 1 and settling[0].duration_s == pytest.approx(float(meta["iepe_settling_s"]), abs=0.01)
