"""Benchmark of `carbody analyse` end to end (prints figures; not a test).

A 3-hour recording at 2 kS/s and one at 25 kS/s (synthetic modal responses: white noise through
two resonances, bounce 1.75 Hz ζ 0.1 and bending 8.45 Hz ζ 0.02 — exact poles, see
``processing.analysis.modal`` — growing with speed, plus white noise; speed steps 30…140 km/h from 1-Hz GPS
velocity records) are written once
straight through ``logger.recorder.PartWriter`` in 10-minute parts and cached under
benchmarks/out/ (git-ignored). Each case runs in its own process, so that its peak memory
(``ru_maxrss`` of that process, from ``os.wait4``) is its own:

- ``carbody``: ``Recording(path)`` + ``processing.analysis.session.analyse`` (streaming, one core),
  the recording read once as ``carbody analyse`` reads it (``keep_samples_bytes``:
  processing.analysis.batch.KEEP_SAMPLES_BYTES);
- ``baseline`` (benchmarks/baseline_analysis.py): the obvious way — decode every message,
  concatenate the whole channel, ``scipy.signal.welch`` per 20-s sequence, r.m.s., speed by
  ``np.interp``, the bending peak. It computes less than carbody (no band/Wb r.m.s., comfort,
  bins): the comparison favours it.

Goals (issue 6): ≥ 1000× real time at 2 kS/s on one core; peak memory < 500 MB at either rate.
Usage: python benchmarks/bench_analysis.py [--hours 3] [--rates 2000,25000] [--no-baseline-above HZ]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"
T0_NS = 1_718_346_600_000_000_000  # 2024-06-14T06:30:00Z
SPEEDS_KMH = (30, 40, 50, 60, 80, 100, 110, 120, 140, 120, 100, 60)  # 15-minute steps
MODES = ((1.75, 0.10), (8.45, 0.02))  # (natural frequency Hz, damping ratio) of the synthetic modes


def speed_at(t_s: float) -> float:
    return SPEEDS_KMH[int(t_s // 900) % len(SPEEDS_KMH)] / 3.6


def generate(path: Path, hours: float, rate: float) -> None:
    """Write the synthetic session (about 11 MB per minute at 25 kS/s, zstd barely shrinks noise)."""
    sys.path.insert(0, str(ROOT))
    from scipy import signal

    from _blocks import write_session

    rng = np.random.default_rng(7)
    filters = []
    for fn, zeta in MODES:
        w = 2 * np.pi * fn
        pole = np.exp((-zeta * w + 1j * w * np.sqrt(1 - zeta * zeta)) / rate)
        a = np.real(np.poly([pole, pole.conjugate()]))
        b = np.array([1.0, 0.0, -1.0])
        _, h = signal.freqz(b, a, worN=1 << 15, fs=rate)
        filters.append([b / np.sqrt(np.mean(np.abs(h) ** 2)), a, np.zeros(2)])

    def samples(i0, t):
        v = speed_at(t[0])
        x = 0.02 * rng.standard_normal(len(t))
        for (fb, fa, zi), g in zip(filters, (0.05 * v / 30, 0.03 * (v / 30) ** 2)):
            y, zi[:] = signal.lfilter(fb, fa, rng.standard_normal(len(t)), zi=zi)
            x += g * y
        return x.astype(np.float32), v

    write_session(path, rate=rate, hours=hours, session_id=f"bench-{rate:g}", label=f"benchmark {hours:g} h at {rate:g} S/s",
                  t0_ns=T0_NS, samples=samples)


CHILD = r"""
import json, sys, time
sys.path.insert(0, {root!r})
sys.path.insert(0, {bench!r})
mode, path = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
if mode == "carbody":
    from logger.reader import Recording
    from processing.analysis.batch import KEEP_SAMPLES_BYTES
    from processing.analysis.session import analyse
    a = analyse(Recording(path, keep_samples_bytes=KEEP_SAMPLES_BYTES))
    rows = [(s.rms_ms2, s.speed_kmh, s.bending_hz) for s in a.sequences if s.duration_s >= 20]
    from processing.analysis.session import speed_bins, track_sequence
    t1 = time.perf_counter()
    for s in a.sequences:  # again, to time them: what analyse spent on them
        track_sequence(s, a.frequencies_hz, a.modes, a.config)
    speed_bins(a.sequences, a.frequencies_hz, a.config, a.modes)
    t2 = time.perf_counter()
    extra = {{"identify_s": a.modal["identify_s"], "long_segments_s": a.modal["long_segments_s"], "track_and_bins_s": t2 - t1,
             "spectra": a.modal["spectra"],
             "modes": [(m.name, m.frequency_hz, m.damping_ratio, m.damping_ratio_ci) for m in a.modes]}}
else:
    from baseline_analysis import baseline
    rows = baseline(path, {rate!r})
    extra = {{}}
t = time.perf_counter() - t0 - extra.get("track_and_bins_s", 0.0)  # analyse alone
print(json.dumps({{"seconds": t, "sequences": len(rows), "rms": [r[0] for r in rows], **extra}}))
"""


def run_case_rusage(mode: str, path: Path, rate: float) -> dict:
    """Run one case in a child process; its own wall time and peak RSS."""
    code = CHILD.format(root=str(ROOT), bench=str(ROOT / "benchmarks"), rate=rate)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: exec python with stdout into the pipe
        os.close(r)
        os.dup2(w, 1)
        os.environ.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        os.execv(sys.executable, [sys.executable, "-c", code, mode, str(path)])
    os.close(w)
    with os.fdopen(r) as f:
        out = f.read()
    _, status, ru = os.wait4(pid, 0)
    if status != 0:
        raise SystemExit(f"{mode} on {path} failed (status {status})")
    res = json.loads(out.strip().splitlines()[-1])
    res["peak_mb"] = ru.ru_maxrss / 1024.0  # Linux: kilobytes
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=3.0)
    ap.add_argument("--rates", default="2000,25000")
    ap.add_argument("--no-baseline-above", type=float, default=1e9, metavar="HZ",
                    help="skip the baseline above this rate (it holds the whole channel in memory)")
    args = ap.parse_args()
    print(f"bench_analysis: {args.hours:g}-hour recordings; nproc = {os.cpu_count()}; one core per case")
    for rate in [float(v) for v in args.rates.split(",")]:
        path = OUT / f"analysis-modal-codes-{args.hours:g}h-{rate:g}Sps"
        if not path.exists():
            t = time.perf_counter()
            generate(path, args.hours, rate)
            print(f"  generated {path.name} in {time.perf_counter() - t:.0f} s")
        size = sum(p.stat().st_size for p in path.iterdir()) / 1e6
        duration = args.hours * 3600
        c = run_case_rusage("carbody", path, rate)
        line = (f"  {rate:>6g} S/s ({size:.0f} MB): carbody {c['seconds']:.1f} s = {duration / c['seconds']:.0f}× real time, "
                f"peak {c['peak_mb']:.0f} MB, {c['sequences']} sequences; of which the modal long segments "
                f"{c['long_segments_s']:.2f} s, the identification {c['identify_s']:.2f} s, tracking + bins "
                f"{c['track_and_bins_s']:.2f} s ({c['spectra']}); modes "
                + ", ".join(f"{n} {f:.3f} Hz ζ {z:.4f} [{ci[0]:.4f}, {ci[1]:.4f}]" for n, f, z, ci in c["modes"] if f)
                + f" (truth {MODES})")
        if rate <= args.no_baseline_above:
            b = run_case_rusage("baseline", path, rate)
            same = len(b["rms"]) == len(c["rms"]) and np.allclose(b["rms"], c["rms"], rtol=1e-6)
            line += (f" | baseline {b['seconds']:.1f} s = {duration / b['seconds']:.0f}× real time, peak {b['peak_mb']:.0f} MB"
                     f" | carbody is {b['seconds'] / c['seconds']:.1f}× faster, {b['peak_mb'] / c['peak_mb']:.1f}× less memory"
                     f"; same sequence r.m.s.: {'yes' if same else 'NO'}")
        print(line, flush=True)
    print("goals: >= 1000x real time at 2 kS/s on one core; peak memory < 500 MB at either rate")
    return 0


if __name__ == "__main__":
    sys.exit(main())
