"""Benchmark of the write path (prints figures; not a test).

Simulated blocks of 4 channels at 50 kS/s (0.1-s blocks, realistic signal: the fake DAQ's
waveform) go through the real recorder as fast as it takes them: queue → GPS tag → protobuf
encode → MCAP zstd chunks (finalised every ``recorder.flush_seconds`` of data) → disk. Prints
the real-time factor (seconds of data per second of wall time; goal ≥ 200×).

    python benchmarks/bench_write_path.py [--seconds 600] [--rate 50000] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from logger.config import ChannelConfig, DaqConfig, RecordingConfig
from logger.recorder import Recorder
from logger.sim_daq import default_waveform
from logger.sources import AccelBlock, ChannelDescriptor


class PregeneratedSource:
    """An AccelSource that replays 10 s of pre-generated blocks as fast as the queue takes them."""

    def __init__(self, rate_hz: float, seconds: float, n_channels: int = 4, block_s: float = 0.1,
                 t0_ns: int = 1_718_346_600 * 10**9):
        self.rate = rate_hz
        self.n = int(round(rate_hz * block_s))
        self.n_blocks = int(np.ceil(seconds * rate_hz / self.n))  # then stop: the queue put blocks
        wave = default_waveform(seed=7)
        self.bank = [wave(k * self.n, self.n, n_channels, rate_hz) for k in range(int(10 / block_s))]
        self._channels = tuple(ChannelDescriptor(name=f"ch{i}", physical_channel=f"cDAQ1Mod1/ai{i}",
                                                 actual_rate_hz=rate_hz, requested_rate_hz=rate_hz)
                               for i in range(n_channels))
        self.t0 = t0_ns
        self.now_ns = t0_ns
        self._stop = threading.Event()
        self._thread = None

    channels = property(lambda self: self._channels)
    sample_rate_hz = property(lambda self: self.rate)

    def open(self) -> None:
        pass

    def start(self, sink) -> None:
        def run():
            k = 0
            while not self._stop.is_set() and k < self.n_blocks:
                first = k * self.n
                t = self.t0 + int(first / self.rate * 1e9)
                self.now_ns = t + int(self.n / self.rate * 1e9)
                sink(AccelBlock(first, t, self.now_ns, self.rate, self.bank[k % len(self.bank)]))
                k += 1

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="seconds of data to write (default 600)")
    ap.add_argument("--rate", type=float, default=50_000.0)
    ap.add_argument("--out", help="folder for the session (default: a temporary folder, removed)")
    args = ap.parse_args()
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench-write-"))
    session = base / "session"
    cfg = RecordingConfig(daq=DaqConfig(sample_rate_hz=args.rate),
                          channels=tuple(ChannelConfig(name=f"ch{i}", physical_channel=f"cDAQ1Mod1/ai{i}")
                                         for i in range(4)))
    cfg = dataclasses.replace(cfg, recorder=dataclasses.replace(cfg.recorder, flush_seconds=0.5))
    src = PregeneratedSource(args.rate, args.seconds)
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
