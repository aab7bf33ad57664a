"""Benchmark: CPU of a paced real-time recording, 4 channels at 50 kS/s (prints figures).

Two sources, each recorded through the real recorder into MCAP for ``--seconds`` of wall time:

- ``grpc``: NidaqSource through nidaqmx's gRPC client against the fake NI gRPC Device Server
  running in *another* process (``carbody sim-daq``; its CPU is reported but is not the
  logger's) — the remote-chassis path, protobuf decoding included;
- ``blocks``: a source that hands pre-generated 0.1-s blocks over at the sample clock's pace —
  the recorder's own share (what the local-driver path adds beyond the driver).

Prints the share of one core used: process CPU time (all threads) / wall time; goal ≤ 2 %.

    python benchmarks/bench_paced_cpu.py [--seconds 60] [--rate 50000] [--source grpc|blocks|both]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from logger.config import ChannelConfig, DaqConfig, RecordingConfig
from logger.recorder import Recorder
from logger.sim_daq import default_waveform
from logger.sources import AccelBlock, ChannelDescriptor


class PacedBlocks:
    """Pre-generated blocks delivered in real time (block k at start + (k+1)·n/fs)."""

    def __init__(self, rate_hz: float, n_channels: int = 4, block_s: float = 0.1):
        self.rate = rate_hz
        self.n = int(round(rate_hz * block_s))
        wave = default_waveform(seed=3)
        self.bank = [wave(k * self.n, self.n, n_channels, rate_hz) for k in range(int(10 / block_s))]
        self._channels = tuple(ChannelDescriptor(name=f"ch{i}", physical_channel=f"cDAQ1Mod1/ai{i}",
                                                 actual_rate_hz=rate_hz, requested_rate_hz=rate_hz)
                               for i in range(n_channels))
        self._stop = threading.Event()
        self._thread = None

    channels = property(lambda self: self._channels)
    sample_rate_hz = property(lambda self: self.rate)

    def open(self) -> None:
        pass

    def start(self, sink) -> None:
        def run():
            t0 = time.time_ns()
            mono0 = time.monotonic()
            k = 0
            while True:
                due = mono0 + (k + 1) * self.n / self.rate
                if self._stop.wait(max(0.0, due - time.monotonic())):
                    return
                first = k * self.n
                sink(AccelBlock(first, t0 + int(first / self.rate * 1e9), time.time_ns(), self.rate,
                                self.bank[k % len(self.bank)].copy()))
                k += 1

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)


def _cfg(rate: float) -> RecordingConfig:
    import dataclasses

    cfg = RecordingConfig(daq=DaqConfig(sample_rate_hz=rate),
                          channels=tuple(ChannelConfig(name=f"ch{i}", physical_channel=f"cDAQ1Mod1/ai{i}")
                                         for i in range(4)))
    return dataclasses.replace(cfg, recorder=dataclasses.replace(cfg.recorder, flush_seconds=0.5))


def _record(source, cfg, seconds: float, out: Path) -> tuple[float, float, dict]:
    stop = threading.Event()
    timer = threading.Timer(seconds, stop.set)
    rec = Recorder(cfg, out, source, None)  # the real-source settings: unbounded queue, fsync per chunk
    c0, w0 = time.process_time(), time.perf_counter()
    timer.start()
    closing = rec.run(stop_event=stop)
    return time.process_time() - c0, time.perf_counter() - w0, closing


def bench_grpc(rate: float, seconds: float, out: Path) -> None:
    from logger.nidaq import NidaqSource

    server = subprocess.Popen([sys.executable, "-m", "processing.cli", "sim-daq"], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
    try:
        address = server.stdout.readline().strip()
        src = NidaqSource(_cfg(rate), address=address)
        cpu, wall, closing = _record(src, _cfg(rate), seconds, out / "grpc")
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=10)
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"grpc  : {cpu / wall * 100:5.2f} % of one core  ({cpu:.2f} s CPU / {wall:.1f} s wall; "
          f"{closing['samples_per_channel']} samples/ch, {closing['lost_samples']} lost; "
          f"fake server process, not the logger: {(child.ru_utime + child.ru_stime) / wall * 100:.1f} %)")


def bench_blocks(rate: float, seconds: float, out: Path) -> None:
    cpu, wall, closing = _record(PacedBlocks(rate), _cfg(rate), seconds, out / "blocks")
    print(f"blocks: {cpu / wall * 100:5.2f} % of one core  ({cpu:.2f} s CPU / {wall:.1f} s wall; "
          f"{closing['samples_per_channel']} samples/ch)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="wall seconds per source (default 60)")
    ap.add_argument("--rate", type=float, default=50_000.0)
    ap.add_argument("--source", choices=("grpc", "blocks", "both"), default="both")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-paced-"))
    print(f"paced recording, 4 ch x {args.rate:g} S/s, {args.seconds:g} s per source, nproc {os.cpu_count()}; "
          "goal <= 2 % of one core")
    try:
        if args.source in ("blocks", "both"):
            bench_blocks(args.rate, args.seconds, out)
        if args.source in ("grpc", "both"):
            bench_grpc(args.rate, args.seconds, out)
    finally:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
