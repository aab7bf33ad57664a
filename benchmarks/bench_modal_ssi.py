"""Cost of the SSI-cov session identification (processing.analysis.ssi) on a 3-h session as the
analysis gives it: the long segments' decimated samples (2 kS/s → 50 S/s, q = 40), cut into runs
of 20 min; the decimation itself is the long segments' cost (``long_segments_s`` of
benchmarks/bench_analysis.py). Prints the time of each step and the modes (not a test).

Usage: python benchmarks/bench_modal_ssi.py [--hours 3] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "processing" / "analysis"))

import modal_generators as gen  # noqa: E402

from processing.analysis import ssi  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=3.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    fs = 50.0
    speeds = tuple(range(40, 170, 10))
    runs, sp, truth = gen.superposition(7, duration_s=a.hours * 3600, fs=fs, speeds_kmh=speeds, mains=False)
    per_s = [[v] * int(len(r) / fs + 1) for r, v in zip(runs, sp)]
    times = []
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        modes, lines, blocks = ssi.identify_session(runs, fs, [(0.8, 2.5), (6.0, 12.0)], per_s)
        times.append(time.perf_counter() - t0)
    print(f"{a.hours:g} h at {fs:g} S/s, {len(blocks)} blocks: identify_session {min(times):.3f} s (best of {a.repeat})")
    for m, t in zip(modes, truth):
        print(f"  truth {t}: f {m.frequency_hz} {m.frequency_ci} ζ {m.damping_ratio} {m.damping_ratio_ci} {m.reason}")
    print(f"  lines: {lines[:6]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
