"""Benchmark of ``carbody model fit`` (prints figures; not a test).

A 3-hour SIMULATED session (the realistic simulated train, series_21_76 with EI and k_zc off
by +15 % / −12 %, c_zc +20 %, track level 1.2; București Nord → Constanța and back, 2 kS/s)
is recorded once with --fast, analysed, and fitted: 5 parameters (EI, k_zc, c_zc,
zeta_structural, track_level) and 6 (+ c_zb); the 5 again started at the published reference
set's values (unfitted as simulated), and from the whole reference set (a poor fit: residual
above the noise floor, so up to three restarts — the cost of the check). Target: a fit of 4–6 parameters to a 3-h
session < 60 s on one core. Reported: recording, analysis and fit times (process CPU and
wall), the fit's forward-model evaluations, the recovered values.

Run: ``.venv/bin/python benchmarks/bench_fit.py [--keep DIR]``; pin BLAS to one thread
(OMP_NUM_THREADS=1 ... is set below) for the one-core figure.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from gps.route import BUCHAREST_CONSTANTA, SPEED_LIMITS_KMH, Route, SpeedProfile, reverse_limits  # noqa: E402
from logger.config import load_config  # noqa: E402
from logger.reader import Recording  # noqa: E402
from logger.recorder import Recorder  # noqa: E402
from logger.simulate import SimulatedTrain  # noqa: E402
from processing.analysis.session import AnalysisConfig, analyse  # noqa: E402
from processing.model.excitation import load_excitation  # noqa: E402
from processing.model.fit import bins_from_analyses, fit_bins  # noqa: E402
from processing.model.params import load_params  # noqa: E402
from processing.model.simulate import ModelWaveform  # noqa: E402

DURATION_S = 3 * 3600.0
TRUTH = {"EI": 1.15, "k_zc": 0.88, "c_zc": 1.2}
LEVEL = 1.2


def there_and_back() -> SpeedProfile:
    out = Route()
    length_km = out.length_m / 1000
    route = Route(BUCHAREST_CONSTANTA + tuple(reversed(BUCHAREST_CONSTANTA))[1:])
    back = tuple((length_km + k, v) for k, v in reverse_limits(SPEED_LIMITS_KMH, length_km))
    return SpeedProfile.build(route, tuple(SPEED_LIMITS_KMH) + back, fluctuation_kmh=1.5, seed=5)


def record(out: Path) -> tuple[float, float]:
    cfg, _ = load_config(None)
    start = load_params("series_21_76")
    truth = start.replace(**{k: getattr(start, k) * f for k, f in TRUTH.items()})
    exc = load_excitation("series_21_76")
    w = ModelWaveform(truth, cfg.daq.sample_rate_hz, seed=5, track_level=LEVEL, incoherent_ratio=exc.incoherent_ratio,
                      incoherent_wavelength_m=exc.incoherent_wavelength_m, contact_length_m=exc.contact_length_m, noise_asd=0.0)
    cfg = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, seed=5))
    train = SimulatedTrain(cfg, fast=True, waveform=w, profile=there_and_back(), duration_s=DURATION_S)
    c0, w0 = time.process_time(), time.perf_counter()
    Recorder(cfg, out, train, train.gps_source(), clock=train.clock, queue_maxsize=512, fsync_interval_s=1.0).run(duration_s=DURATION_S)
    return time.process_time() - c0, time.perf_counter() - w0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--keep", help="record into / reuse this folder")
    args = ap.parse_args()
    print(f"nproc {os.cpu_count()}, load {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep) if args.keep else Path(tmp) / "session"
        if not out.exists():
            cpu, wall = record(out)
            print(f"recorded 3 h simulated: {cpu:.1f} s CPU, {wall:.1f} s wall ({DURATION_S / wall:.0f}x real time)")
        c0, w0 = time.process_time(), time.perf_counter()
        a = analyse(Recording(out), AnalysisConfig(df_hz=0.05))  # as `carbody model fit` analyses (--df 0.05)
        print(f"analysis: {time.process_time() - c0:.1f} s CPU, {time.perf_counter() - w0:.1f} s wall, {len(a.sequences)} sequences")
        bins, f, corners, seg = bins_from_analyses([a])
        start = load_params("series_21_76")
        exc = load_excitation("series_21_76")
        five = ("EI", "k_zc", "c_zc", "zeta_structural", "track_level")
        ref, ref_exc = load_params("reference"), load_excitation("reference")
        cases = [("series_21_76 start", five, start, exc), ("series_21_76 start", five + ("c_zb",), start, exc),
                 ("reference values start", five, start.replace(**{n: getattr(ref, n) for n in five if n != "track_level"}),
                  dataclasses.replace(exc, track_level=ref_exc.track_level)),
                 ("whole reference set (poor fit)", five, ref, ref_exc)]
        for label, names, st, ex in cases:
            c0, w0 = time.process_time(), time.perf_counter()
            r = fit_bins(bins, f, start=st, names=names, excitation=ex, corners_hz=corners, segment_s=seg)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            q = r.quality
            print(f"fit of {len(names)} parameters to {len(bins)} bins, {label}: {cpu:.1f} s CPU, {wall:.1f} s wall, "
                  f"{r.nfev} evaluations (+ Jacobians), residual {r.residual:.3f}, noise floor {q['noise_floor']:.3f} "
                  f"(ratio {q['ratio']:.2f}, {q['starts']} start(s), poor_fit {q['poor_fit']}) (target < 60 s)")
            for n, p in r.parameters.items():
                truth = LEVEL if n == "track_level" else getattr(start, n) * TRUTH.get(n, 1.0)
                ci = f"[{p['ci'][0]:.5g}, {p['ci'][1]:.5g}]" if p["ci"] else "none"
                print(f"  {n:16s} {p['value']:.5g} (truth {truth:.5g}, {p['value'] / truth - 1:+.3f}) "
                      f"95 % {ci} fitted={p['fitted']}")


if __name__ == "__main__":
    main()
