"""Independent generators of vertical carbody acceleration for the modal identification's study
(tests/processing/analysis/test_modal_study.py). Neither is shaped like the estimator (SSI-cov):

(a) :func:`superposition`: modal superposition of a bounce (base-excited) and a free–free
    bending mode (force-excited), each a continuous second-order system discretised exactly
    (zero-order hold maps s-poles to e^{sT}); the input is a track irregularity low-passed in
    space (falling with f), passed through the geometric filter of the two bogies and their
    wheelsets at each plateau's speed (four delayed copies), level rising with speed; plus
    white sensor noise, 50 Hz mains, wheel-rotation orders k·V/(πD) and knocks. Truth: the
    (f, ζ) given — inputs.
(b) :func:`vehicle_model`: the project's vehicle-model simulator
    (:class:`processing.model.simulate.ModelWaveform`), truth = its eigen poles
    (:func:`processing.model.response.modes`, as ``carbody model eigen``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

A_HALF_M = 9.5  # half bogie-pivot distance a (2a = 19 m) — input
B_HALF_M = 1.28  # half wheelbase b (2b = 2.56 m) — input
WHEEL_D_M = 0.92


def _mode_filter(fn: float, zeta: float, fs: float, base: bool):
    w = 2 * math.pi * fn
    den = [1.0, 2 * zeta * w, w * w]
    num = [2 * zeta * w, w * w] if base else [w * w]
    # acceleration of base-excited (num: 2ζωs + ω²) or force-driven (ω²) oscillator, from a
    # velocity-like input: multiply by s once (input here is the irregularity's velocity)
    num = np.polymul(num, [1.0, 0.0])
    b, a, _ = signal.cont2discrete((num, den), 1.0 / fs, method="zoh")
    return np.ravel(b), np.ravel(a)


def superposition(seed: int, *, duration_s: float = 1800.0, fs: float = 1000.0, speeds_kmh=(80, 120, 160, 100, 140, 60),
                  bounce=(1.75, 0.10), bending=(8.45, 0.02), bending_gain: float = 1.0, line_hz: float | None = None,
                  orders: bool = True, mains: bool = True, knocks: bool = True, white: bool = False):
    """Returns (runs, speeds, truth): one run per speed plateau (decimated later), the plateau
    speeds (km/h) and the true (f, ζ) per mode (None for an absent mode)."""
    rng = np.random.default_rng(seed)
    n_pl = len(speeds_kmh)
    n = int(duration_s / n_pl * fs)
    runs = []
    fb, ab = _mode_filter(*bounce, fs, base=True)
    fe, ae = _mode_filter(*bending, fs, base=False)
    t = np.arange(n) / fs
    for v_kmh in speeds_kmh:
        v = v_kmh / 3.6
        # irregularity velocity: white in time, low-passed (track spectrum falling with f, corner 4 Hz at 120 km/h)
        w = rng.standard_normal(n + int(2 * (A_HALF_M + B_HALF_M) * 2 / v * fs) + 10)
        if not white:
            sos = signal.butter(1, 4.0 * v / 33.3, fs=fs, output="sos")
            w = signal.sosfilt(sos, w)
        d = [0.0, 2 * B_HALF_M, 2 * A_HALF_M, 2 * (A_HALF_M + B_HALF_M)]
        m = len(w) - n
        u = sum(w[m - int(round(dd / v * fs)):m - int(round(dd / v * fs)) + n] for dd in d) / 4.0
        if white:
            u = rng.standard_normal(n)
        level = (v_kmh / 120.0) ** 1.5
        y = level * (0.05 * signal.lfilter(fb, ab, u) + 0.03 * bending_gain * signal.lfilter(fe, ae, u))
        y += 0.002 * rng.standard_normal(n)
        if mains:
            y += 0.01 * np.sin(2 * math.pi * 50.0 * t + rng.uniform(0, 6.3))
        if orders:
            f1 = v / (math.pi * WHEEL_D_M)
            for k in (1, 2, 3):
                y += 0.004 / k * np.sin(2 * math.pi * k * f1 * t + rng.uniform(0, 6.3))
        if line_hz:
            y += 0.006 * np.sin(2 * math.pi * line_hz * t + rng.uniform(0, 6.3))
        if knocks:
            for k0 in rng.integers(0, n - int(fs), size=int(n / fs / 30)):
                y[k0:k0 + int(0.05 * fs)] += 0.5 * rng.standard_normal() * np.exp(-np.arange(int(0.05 * fs)) / (0.005 * fs))
        runs.append(y)
    truth = [bounce, bending if bending_gain > 0 else None]
    return runs, [float(v) for v in speeds_kmh], truth


def vehicle_model(seed: int, *, duration_s: float = 1800.0, fs: float = 1000.0, speeds_kmh=(80, 120, 160, 100, 140, 60)):
    """The project's simulator at the carbody's centre, plateaus of constant speed; truth = its
    eigen poles (bounce, bending)."""
    from processing.model.response import modes
    from processing.model.simulate import ModelWaveform

    wf = ModelWaveform(sample_rate_hz=fs, seed=seed)
    ms = modes(wf.model)
    truth = []
    for key in ("bounce", "bending"):
        m = next(m for m in ms if key in m.name)
        truth.append((m.frequency_hz, m.damping_ratio))
    n_pl = len(speeds_kmh)
    n = int(duration_s / n_pl * fs)
    blk = int(10 * fs)
    runs, s0 = [], 0.0
    for v_kmh in speeds_kmh:
        v = v_kmh / 3.6
        parts = []
        for k in range(0, n, blk):
            m = min(blk, n - k)
            tt = (k + np.arange(m)) / fs
            parts.append(np.asarray(wf.next_block(tt, np.full(m, v), s0 + v * tt))[0])
        s0 += v * n / fs + 1000.0
        runs.append(np.concatenate(parts))
    return runs, [float(v) for v in speeds_kmh], truth


def third(seed: int, *, duration_s: float = 7200.0, fs: float = 1000.0, bounce=(1.3, 0.2), bending=(10.5, 0.012),
          wheel_d_m: float = 0.84):
    """(c) A generator the intervals were not designed on: other modes (bounce 1.3 Hz ζ 0.2,
    bending 10.5 Hz ζ 0.012 — inputs), a track spectrum of the shape A/(Ω² + Ω_c²)
    (displacement PSD with a corner, ORE B176-like — in velocity a first-order high/low shelf),
    a continuous speed ramp between plateaus (no constant-speed runs: the speed per second is
    given), level ∝ V², two channels (mid-carbody and above a bogie, bending phase reversed at
    −0.6 of its mid amplitude) of which the mid one is returned, 16.7 Hz traction line, worn
    wheels (840 mm) orders, knocks. Returns (runs, speeds per second, truth)."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * fs)
    t = np.arange(n) / fs
    # speed profile: random walk between 60 and 200 km/h, smoothed over ~2 min
    ns = int(duration_s) + 1
    v_s = np.cumsum(rng.standard_normal(ns)) * 3.0
    v_s = signal.sosfiltfilt(signal.butter(2, 1 / 120.0, fs=1.0, output="sos"), v_s)
    v_s = 130.0 + 70.0 * np.tanh((v_s - v_s.mean()) / (3 * v_s.std() + 1e-9))
    v = np.interp(t, np.arange(ns), v_s) / 3.6
    # velocity of irregularity: white shaped by a first-order corner at 0.5 Hz·V/(30 m/s), then a second pole at 15 Hz
    w = rng.standard_normal(n)
    w = signal.sosfilt(signal.butter(1, [0.3, 15.0], btype="bandpass", fs=fs, output="sos"), w)
    w = signal.sosfilt(signal.butter(2, 6.0, fs=fs, output="sos"), w) + 0.3 * w
    level = (v / (130 / 3.6)) ** 2
    u = w * level
    fb, ab = _mode_filter(*bounce, fs, base=True)
    fe, ae = _mode_filter(*bending, fs, base=False)
    yb = signal.lfilter(fb, ab, u)
    ye = signal.lfilter(fe, ae, rng.standard_normal(n) * level)  # bending driven by its own (pitch/roll-coupled) input
    y = 0.05 * yb + 0.004 * ye + 0.003 * rng.standard_normal(n)
    y += 0.008 * np.sin(2 * math.pi * 16.7 * t + rng.uniform(0, 6.3))
    phase = 2 * math.pi * np.cumsum(v) / fs / (math.pi * wheel_d_m)
    for k in (1, 2, 4):
        y += 0.003 / k * np.sin(k * phase + rng.uniform(0, 6.3))
    for k0 in rng.integers(0, n - int(fs), size=int(n / fs / 20)):
        y[k0:k0 + int(0.04 * fs)] += 0.4 * rng.standard_normal() * np.exp(-np.arange(int(0.04 * fs)) / (0.004 * fs))
    return [y], [list(v_s)], [bounce, bending]
