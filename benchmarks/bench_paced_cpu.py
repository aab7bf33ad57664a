"""Benchmark: CPU of a paced real-time recording, 4 channels at 50 kS/s (prints figures).

Two sources, each recorded through the real recorder into MCAP for ``--seconds`` of wall time:

- ``grpc``: NidaqSource through nidaqmx's gRPC client against the fake NI gRPC Device Server
  running in *another* process (``carbody sim-daq``; its CPU is reported but is not the
  logger's) — the remote-chassis path, protobuf decoding included; reads of
  ``daq.grpc_block_seconds`` (default 0.5 s; ``--block-seconds`` overrides);
- ``blocks``: a source that hands pre-generated 0.1-s blocks over at the sample clock's pace —
  the recorder's own share (what the local-driver path adds beyond the driver).

The figure is the share of one core in steady state: process CPU time (all threads, gRPC's own
C threads included) ÷ wall time from ``--warmup`` seconds after the start to the stop. The
one-off start (importing nidaqmx and grpc, creating and committing the task), which a recording
of hours pays once, is printed beside it, with the whole-run share. On Linux the steady-state
share is also split by thread (``/proc/self/task``). Goal ≤ 2 % for the gRPC path, with the
local-path figure (``blocks``) beside it, ``nproc`` and the load average before and after.

    python benchmarks/bench_paced_cpu.py [--seconds 60] [--rate 50000] [--source grpc|blocks|both]
                                         [--block-seconds S] [--warmup 5]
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

from _blocks import PregeneratedBlocks, four_channel_config

from logger.recorder import Recorder


def _thread_cpu() -> dict[int, tuple[str, float]]:
    """CPU seconds of each thread of this process (Linux ``/proc``; {} elsewhere)."""
    out: dict[int, tuple[str, float]] = {}
    tasks = Path("/proc/self/task")
    if not tasks.is_dir():
        return out
    tick = os.sysconf("SC_CLK_TCK")
    for d in tasks.iterdir():
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        comm = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        out[int(d.name)] = (comm, (int(fields[11]) + int(fields[12])) / tick)
    return out


def _record(source, cfg, seconds: float, out: Path, warmup: float) -> dict:
    """Record for ``seconds`` of wall time; CPU shares whole-run and after ``warmup``."""
    stop = threading.Event()
    mark: dict = {}

    def warm() -> None:
        mark.update(cpu=time.process_time(), wall=time.perf_counter(), threads=_thread_cpu())

    def last() -> None:
        mark.update(threads_end=_thread_cpu(), names={t.native_id: t.name for t in threading.enumerate()},
                    wall_end=time.perf_counter())
        stop.set()

    rec = Recorder(cfg, out, source, None)  # the real-source settings: unbounded queue, fsync per chunk
    timers = [threading.Timer(warmup, warm), threading.Timer(seconds, last)]
    c0, w0 = time.process_time(), time.perf_counter()
    for t in timers:
        t.start()
    closing = rec.run(stop_event=stop)
    c1, w1 = time.process_time(), time.perf_counter()
    threads = []
    span = mark["wall_end"] - mark["wall"]
    for tid, (comm, cpu) in mark["threads_end"].items():
        used = cpu - mark["threads"].get(tid, (comm, 0.0))[1]
        if used > 0:
            threads.append((mark["names"].get(tid, comm), used / span * 100))
    return {"closing": closing, "whole": (c1 - c0) / (w1 - w0) * 100, "wall": w1 - w0,
            "steady": (c1 - mark["cpu"]) / (w1 - mark["wall"]) * 100,
            "start_cpu": mark["cpu"] - c0,
            "warmup": warmup, "threads": sorted(threads, key=lambda x: -x[1])}


def _print(name: str, r: dict, extra: str = "") -> None:
    c = r["closing"]
    print(f"{name:6s}: {r['steady']:5.2f} % of one core in steady state{extra}  (whole run {r['whole']:.2f} % "
          f"over {r['wall']:.1f} s, incl. {r['start_cpu']:.2f} s CPU in the first {r['warmup']:g} s; "
          f"{c['samples_per_channel']} samples/ch, {c['lost_samples']} lost)")
    if r["threads"]:
        print("        by thread: " + ", ".join(f"{n} {p:.2f} %" for n, p in r["threads"] if p >= 0.01))


def _cfg(rate: float, block_s: float | None):
    import dataclasses

    cfg = four_channel_config(rate)
    if block_s is None:
        return cfg
    return dataclasses.replace(cfg, daq=dataclasses.replace(cfg.daq, grpc_block_seconds=block_s))


def bench_grpc(rate: float, seconds: float, out: Path, block_s: float | None, warmup: float) -> None:
    from logger.nidaq import NidaqSource

    server = subprocess.Popen([sys.executable, "-m", "processing.cli", "sim-daq"], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
    try:
        address = server.stdout.readline().strip()
        cfg = _cfg(rate, block_s)
        src = NidaqSource(cfg, address=address)
        r = _record(src, cfg, seconds, out / "grpc", warmup)
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=10)
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    _print("grpc", r, f" at {cfg.daq.grpc_block_seconds:g}-s reads (fake server process, not the logger: "
                      f"{(child.ru_utime + child.ru_stime) / r['wall'] * 100:.1f} %)")


def bench_blocks(rate: float, seconds: float, out: Path, warmup: float) -> None:
    r = _record(PregeneratedBlocks(rate, paced=True, seed=3), four_channel_config(rate), seconds, out / "blocks", warmup)
    _print("blocks", r, " at 0.1-s blocks")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="wall seconds per source (default 60)")
    ap.add_argument("--rate", type=float, default=50_000.0)
    ap.add_argument("--source", choices=("grpc", "blocks", "both"), default="both")
    ap.add_argument("--block-seconds", type=float, default=None,
                    help="daq.grpc_block_seconds of the gRPC source (default: the configuration's, 0.5)")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds before the steady-state figure starts (default 5)")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-paced-"))
    print(f"paced recording, 4 ch x {args.rate:g} S/s, {args.seconds:g} s per source, nproc {os.cpu_count()}, "
          f"load {' '.join(f'{x:.2f}' for x in os.getloadavg())}; goal <= 2 % of one core in steady state (gRPC)")
    try:
        if args.source in ("blocks", "both"):
            bench_blocks(args.rate, args.seconds, out, args.warmup)
        if args.source in ("grpc", "both"):
            bench_grpc(args.rate, args.seconds, out, args.block_seconds, args.warmup)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    print(f"load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
