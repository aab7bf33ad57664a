"""Benchmark of the lab demonstrator (prints figures; not a test).

The thesis's full plan — 5 to 20 Hz in 0.2-Hz steps, six recordings of 5 s per frequency
(76 frequencies, 456 recordings, ≈ 43 min of drive paced) — through the whole chain with
``--fast``: the real nidaqmx client, the fake gRPC server (device clocks ×100, waiting for the
host when it falls behind), the simulated bench, the MCAP session; then ``carbody lab analyse``.
Target: the run in < 60 s. Prints the wall and CPU time, the data written and the peak found.

    .venv/bin/python benchmarks/bench_lab.py [--bars]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

from logger.lab.config import load_lab_config
from logger.lab.run import LabRun
from processing.lab.analysis import analyse_lab


def main() -> int:
    bars = "--bars" in sys.argv
    cfg, raw = load_lab_config(None)  # the default plan is the thesis's: 5:20:0.2, 6 × 5 s
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "session"
        run = LabRun(cfg, out, address="sim://", fast=True, bars=bars, config_bytes=raw)
        t0, c0 = time.perf_counter(), time.process_time()
        closing = run.run()
        t1, c1 = time.perf_counter(), time.process_time()
        size = sum(p.stat().st_size for p in out.iterdir())
        r = analyse_lab(out)
        t2 = time.perf_counter()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"plan: {len(run.schedule.steps)} recordings, {run.schedule.duration_s:.0f} s of drive "
          f"({'with' if bars else 'without'} bars)")
    print(f"lab run --fast: {t1 - t0:.1f} s wall ({run.schedule.duration_s / (t1 - t0):.0f}x real time), "
          f"{c1 - c0:.1f} s CPU (this process: client + in-process fake), target < 60 s; "
          f"{closing['exit_status']}, {size / 1e6:.0f} MB")
    print(f"lab analyse: {t2 - t1:.1f} s; peak {r.response.peak_frequency_hz:.3f} Hz, "
          f"{r.response.peak_accelerance:.4g} m/(N·s²), damping ratio {r.response.damping_ratio}")
    return 0 if closing["exit_status"] == "success" else 1


if __name__ == "__main__":
    sys.exit(main())
