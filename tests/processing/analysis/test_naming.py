"""Naming bounce and bending from the measured shape along the carbody (issue 22, item 5).

The generator is built without the naming code: modal superposition of a rigid bounce (the same
motion at every position) and the first bending mode of a free-free beam, whose shape is solved
here from the beam's frequency equation cos(βL)·cosh(βL) = 1 (by root finding, not the naming
module's constant) and its closed-form shape, each mode a second-order resonance driven by its
own white noise, plus independent sensor noise per channel."""

import dataclasses
import math

import numpy as np
import pytest
from scipy import optimize, signal

from logger.reader import Recording
from processing.analysis import naming
from processing.analysis.session import AnalysisConfig, analyse
from processing.analysis.spectra import welch_csd_matrix

L_M = 26.4
BOGIE_X_M = 9.5


def beam_shape(x_m, length_m=L_M):
    bl = optimize.brentq(lambda b: math.cos(b) * math.cosh(b) - 1.0, 4.0, 5.0)
    s = (math.cosh(bl) - math.cos(bl)) / (math.sinh(bl) - math.sin(bl))
    xi = bl * (np.asarray(x_m, float) / length_m + 0.5)
    return np.cosh(xi) + np.cos(xi) - s * (np.sinh(xi) + np.sin(xi))


def resonator(fn, zeta, fs):
    """Acceleration of a mode under white modal force, discretised (bilinear transform)."""
    w = 2 * math.pi * fn
    return signal.bilinear_zpk([0.0, 0.0], np.roots([1.0, 2 * zeta * w, w * w]), 1.0, fs)


class TwoModeBeam:
    """Channels at ``points`` (m from the centre): bounce (rigid, in phase) + first bending
    (free-free beam) + optional extra modes of given shape, each an independent resonance."""

    def __init__(self, fs, points, modes, noise=0.002, seed=1):
        self.fs, self.points, self.n_channels = fs, np.asarray(points, float), len(points)
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        self.modes = []
        for fn, zeta, gain, shape in modes:
            z, p, k = resonator(fn, zeta, fs)
            sos = signal.zpk2sos(z, p, k)
            self.modes.append((sos, np.zeros((sos.shape[0], 2)), gain, np.asarray(shape, float)))

    def next_block(self, t_s, speed_mps, distance_m):
        n = len(t_s)
        out = self.noise * self.rng.standard_normal((self.n_channels, n))
        for i, (sos, zi, gain, shape) in enumerate(self.modes):
            q, zf = signal.sosfilt(sos, self.rng.standard_normal(n), zi=zi)
            self.modes[i] = (sos, zf, gain, shape)
            out += gain * shape[:, None] * q[None, :]
        return out

    def describe(self):
        return {"waveform": "test: two-mode beam superposition"}


def shapes(points):
    b = beam_shape(points)
    return {"bounce": np.ones(len(points)), "bending": b / beam_shape([0.0])[0], "pitch": np.asarray(points) / (L_M / 2)}


def test_beam_shape_and_nodes():
    """The naming's closed-form shape equals the root-found one; nodes at 0.224 L from the ends."""
    x = np.linspace(-L_M / 2, L_M / 2, 41)
    assert np.allclose(naming.beam_first_bending(x, L_M), shapes(x)["bending"], atol=1e-9)
    node = optimize.brentq(lambda v: naming.beam_first_bending(v, L_M), 0.0, L_M / 2)
    assert L_M / 2 - node == pytest.approx(0.2242 * L_M, rel=1e-3)
    assert naming.beam_first_bending([BOGIE_X_M], L_M)[0] < -0.5  # above a bogie: antiphase with mid-carbody


def _csd_at(wave, freqs_hz, seconds=600.0):
    x = np.concatenate([wave.next_block(np.zeros(20_000), None, None) for _ in range(int(seconds * wave.fs / 20_000))], axis=1)
    f, G = welch_csd_matrix(x, wave.fs, 0.1, 20.0)
    return [G[int(np.argmin(np.abs(f - fr)))] for fr in freqs_hz]


def test_shape_names_bounce_bending_and_rejects_pitch_and_in_phase_line():
    pts = [0.0, BOGIE_X_M]
    sh = shapes(pts)
    fs = 200.0
    # bounce 1.75 Hz, bending 8.45 Hz, pitch 3.0 Hz and an in-phase "line" (ζ 0.001) at 7.0 Hz
    wave = TwoModeBeam(fs, pts, [(1.75, 0.10, 1.0, sh["bounce"]), (8.45, 0.02, 0.3, sh["bending"]),
                                 (3.0, 0.08, 1.0, sh["pitch"]), (7.0, 0.001, 0.05, sh["bounce"])])
    G = _csd_at(wave, [8.45, 1.75, 3.0, 7.0])  # order unrelated to any band
    out = naming.name_by_shape(G, pts, L_M, [8.45, 1.75, 3.0, 7.0])
    assert out[0].name == "bending" and out[0].mac["bending"] > 0.95
    assert out[1].name == "bounce" and out[1].mac["bounce"] > 0.95
    assert out[2].name is None and out[2].reason == "shape_unmatched"  # pitch: matches neither
    assert out[3].name is None and out[3].reason == "shape_duplicate"  # bounce's shape, but not the lowest such mode


def test_symmetric_or_single_positions_leave_naming_to_the_bands():
    assert not naming.distinguishable([-BOGIE_X_M, BOGIE_X_M], L_M)  # both shapes symmetric: constant there
    assert not naming.distinguishable([0.0, 0.0], L_M)
    assert naming.distinguishable([0.0, BOGIE_X_M], L_M)
    with pytest.raises(ValueError):
        naming.name_by_shape([np.eye(2)], [-BOGIE_X_M, BOGIE_X_M], L_M)


def test_noise_or_a_dead_channel_names_nothing():
    """Equal independent noise on both channels (no mode dominates) and a NaN matrix: not named."""
    bad = np.full((2, 2), np.nan, complex)
    out = naming.name_by_shape([np.eye(2) * 1e-6, bad], [0.0, BOGIE_X_M], L_M, [3.0, 4.0])
    assert [(o.name, o.reason) for o in out] == [(None, "shape_undetermined")] * 2


@pytest.fixture(scope="module")
def beam_run(tmp_path_factory, record_fast, simulated_config):
    """10 recorded minutes of the independent generator, mid-carbody and above the leading bogie."""
    cfg = simulated_config()
    mid = cfg.channels[0]
    bogie = dataclasses.replace(mid, name="carbody_bogie1_z", physical_channel="cDAQ1Mod1/ai1", position_m=BOGIE_X_M)
    cfg = dataclasses.replace(cfg, channels=(mid, bogie))
    out = tmp_path_factory.mktemp("beam") / "run"
    sh = shapes([0.0, BOGIE_X_M])
    wave = TwoModeBeam(cfg.daq.sample_rate_hz, [0.0, BOGIE_X_M],
                       [(1.75, 0.10, 0.05, sh["bounce"]), (8.45, 0.03, 0.02, sh["bending"])], noise=0.001, seed=3)
    record_fast(out, 600.0, cfg, waveform=wave)
    return Recording(out)


@pytest.mark.slow
def test_two_channel_session_keeps_names_when_bands_are_swapped(beam_run):
    a = analyse(beam_run)
    b = analyse(beam_run, AnalysisConfig(bounce_band_hz=(6.0, 12.0), bending_band_hz=(0.8, 2.5)))
    for r in (a, b):
        named = {m.name: m for m in r.modes if m.identified}
        assert set(named) == {"bounce", "bending"}, [(m.name, m.reason) for m in r.modes]
        assert abs(named["bounce"].frequency_hz - 1.75) < 0.1 and abs(named["bending"].frequency_hz - 8.45) < 0.1
        assert named["bounce"].naming.startswith("shape along the carbody")
    assert [m.name for m in b.modes] == ["bending", "bounce"]  # found in the swapped bands, named by shape


def test_three_channels_both_ends_and_mid():
    """Channels above both bogies and mid-carbody: bounce, bending named; pitch (antiphase between
    the ends, nothing at the centre) named neither."""
    pts = [-BOGIE_X_M, 0.0, BOGIE_X_M]
    sh = shapes(pts)
    wave = TwoModeBeam(200.0, pts, [(1.75, 0.10, 1.0, sh["bounce"]), (8.45, 0.02, 0.3, sh["bending"]),
                                    (2.6, 0.08, 1.0, sh["pitch"])], seed=4)
    out = naming.name_by_shape(_csd_at(wave, [2.6, 8.45, 1.75], 300.0), pts, L_M, [2.6, 8.45, 1.75])
    assert [(o.name, o.reason) for o in out] == [(None, "shape_unmatched"), ("bending", None), ("bounce", None)]
    assert out[0].mac["pitch"] > 0.95
