"""Benchmark of the write path (prints figures; not a test).

Simulated blocks of 4 channels at 50 kS/s (0.1-s blocks, realistic signal: the fake DAQ's
waveform) go through the real recorder as fast as it takes them: queue → GPS tag → protobuf
encode → MCAP zstd chunks (finalised every ``recorder.flush_seconds`` of data) → disk. Prints
the real-time factor (seconds of data per second of wall time; goal ≥ 250×). ``--samples codes``
(default) gives the converter's codes as the NI source does since format 2.0; ``float32`` the values only.

    python benchmarks/bench_write_path.py [--seconds 600] [--rate 50000] [--samples codes|float32] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import dataclasses

import numpy as np
from _blocks import PregeneratedBlocks, four_channel_config

from logger.recorder import Recorder
from logger.sources import ni9233_scaling, scaling_fields


class CodeBlocks(PregeneratedBlocks):
    """The same blocks as the NI source delivers them since format 2.0: the converter's 24-bit
    codes (the fake's waveform quantised by the nominal NI 9233 converter at 10 mV/(m/s²)), their
    values, and the channels' scaling."""

    def __init__(self, rate_hz: float, **kw):
        super().__init__(rate_hz, **kw)
        self.scaling = tuple(ni9233_scaling(0.01) for _ in self._channels)
        codes = [np.stack([s.quantise(b[i]) for i, s in enumerate(self.scaling)]) for b in self.bank]
        self.bank = [np.stack([s.values(c[i]) for i, s in enumerate(self.scaling)]) for c in codes]
        self._codes = {id(v): c for v, c in zip(self.bank, codes)}
        self._channels = tuple(dataclasses.replace(ch, **scaling_fields(s)) for ch, s in zip(self._channels, self.scaling))

    def start(self, sink) -> None:
        def with_codes(item):
            codes = self._codes.get(id(getattr(item, "samples", None)))
            sink(item if codes is None else dataclasses.replace(item, codes=codes, scaling=self.scaling))

        super().start(with_codes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="seconds of data to write (default 600)")
    ap.add_argument("--rate", type=float, default=50_000.0)
    ap.add_argument("--out", help="folder for the session (default: a temporary folder, removed)")
    ap.add_argument("--samples", choices=("codes", "float32"), default="codes",
                    help="what the source gives: the converter's codes (format 2.0, default) or float32 values")
    args = ap.parse_args()
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench-write-"))
    session = base / "session"
    cfg = four_channel_config(args.rate)
    src = (CodeBlocks if args.samples == "codes" else PregeneratedBlocks)(args.rate, seconds=args.seconds)
    # A simulated clock (the blocks' own time) as the lead's fast simulation uses; bounded
    # queue for back-pressure; fsync at most once per wall second.
    rec = Recorder(cfg, session, src, None, clock=lambda: src.now_ns, queue_maxsize=512, fsync_interval_s=1.0)
    c0, w0 = time.process_time(), time.perf_counter()
    closing = rec.run(duration_s=args.seconds)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    size = sum(p.stat().st_size for p in session.glob("*.mcap"))
    raw = args.seconds * args.rate * 4 * 4
    print(f"write path ({args.samples}): {args.seconds:g} s of 4 ch x {args.rate:g} S/s in {wall:.2f} s wall, {cpu:.2f} s CPU "
          f"(nproc {os.cpu_count()}, load {os.getloadavg()[0]:.2f})")
    print(f"  real-time factor: {args.seconds / wall:.0f}x  (goal >= 250x)")
    print(f"  throughput: {raw / wall / 1e6:.1f} MB/s of float32 samples; files {size / 1e6:.1f} MB "
          f"(float32 / files {raw / size:.2f}; {size / args.seconds * 3600 / 1e9:.2f} GB per hour); exit {closing['exit_status']}, "
          f"{closing['samples_per_channel']} samples per channel, {closing['parts']} part(s)")
    if not args.out:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
