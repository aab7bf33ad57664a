"""Benchmark of the write path (prints figures; not a test).

Simulated blocks of 4 channels at 50 kS/s (0.1-s blocks, realistic signal: the fake DAQ's
waveform) go through the real recorder as fast as it takes them: queue → GPS tag → protobuf
encode → MCAP zstd chunks (finalised every ``recorder.flush_seconds`` of data) → disk. Prints
the real-time factor (seconds of data per second of wall time; goal ≥ 200×).

    python benchmarks/bench_write_path.py [--seconds 600] [--rate 50000] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from _blocks import PregeneratedBlocks, four_channel_config

from logger.recorder import Recorder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="seconds of data to write (default 600)")
    ap.add_argument("--rate", type=float, default=50_000.0)
    ap.add_argument("--out", help="folder for the session (default: a temporary folder, removed)")
    args = ap.parse_args()
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench-write-"))
    session = base / "session"
    cfg = four_channel_config(args.rate)
    src = PregeneratedBlocks(args.rate, seconds=args.seconds)
    # A simulated clock (the blocks' own time) as the lead's fast simulation uses; bounded
    # queue for back-pressure; fsync at most once per wall second.
    rec = Recorder(cfg, session, src, None, clock=lambda: src.now_ns, queue_maxsize=512, fsync_interval_s=1.0)
    c0, w0 = time.process_time(), time.perf_counter()
    closing = rec.run(duration_s=args.seconds)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    size = sum(p.stat().st_size for p in session.glob("*.mcap"))
    raw = args.seconds * args.rate * 4 * 4
    print(f"write path: {args.seconds:g} s of 4 ch x {args.rate:g} S/s in {wall:.2f} s wall, {cpu:.2f} s CPU "
          f"(nproc {os.cpu_count()})")
    print(f"  real-time factor: {args.seconds / wall:.0f}x  (goal >= 200x)")
    print(f"  throughput: {raw / wall / 1e6:.1f} MB/s of float32 samples; files {size / 1e6:.1f} MB "
          f"(zstd ratio {raw / size:.2f}); exit {closing['exit_status']}, "
          f"{closing['samples_per_channel']} samples per channel, {closing['parts']} part(s)")
    if not args.out:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
