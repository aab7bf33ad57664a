"""Benchmark: the live view's cost on a paced recording, 4 channels at 50 kS/s (prints figures).

The same paced source (pre-generated 0.1-s blocks handed over at the sample clock's pace) is
recorded twice through the real recorder for ``--seconds`` of data: plain, and with the Rerun
live view writing to an .rrd file (``--live-save``'s path: decimation, Welch PSD every 3 s,
logging). Prints process CPU (all threads) / wall time of each, the difference (goal ≤ 5 % of
one core), lost samples (goal 0), the view's dropped frames, and the bytes of messages written
(goal: the same with and without).

    python benchmarks/bench_live_view.py [--seconds 60] [--rate 50000]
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


def run(rate: float, seconds: float, out: Path, live: bool) -> dict:
    cfg = four_channel_config(rate)
    taps = []
    if live:
        from logger.cli import LiveViewOptions
        from processing.replay.live_view import LiveView

        taps.append(LiveView.create(LiveViewOptions("save", out.with_suffix(".rrd")), cfg))
    src = PregeneratedBlocks(rate, seconds=seconds, paced=True, seed=3)  # exactly `seconds` of blocks
    rec = Recorder(cfg, out, src, None, taps=taps, marks_inbox=False)
    c0, w0 = time.process_time(), time.perf_counter()
    closing = rec.run(duration_s=seconds)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    size = sum(p.stat().st_size for p in out.glob("*.mcap"))
    return dict(cpu=cpu, wall=wall, closing=closing, size=size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=50_000.0)
    args = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="bench-live-"))
    load = os.getloadavg()
    print(f"live view cost: paced 4 ch x {args.rate:g} S/s, {args.seconds:g} s each, nproc {os.cpu_count()}, "
          f"load {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    try:
        plain = run(args.rate, args.seconds, base / "plain", live=False)
        live = run(args.rate, args.seconds, base / "live", live=True)
        for name, r in (("plain", plain), ("live ", live)):
            c = r["closing"]
            print(f"  {name}: {r['cpu'] / r['wall'] * 100:5.2f} % of one core ({r['cpu']:.2f} s CPU / {r['wall']:.1f} s wall); "
                  f"{c.samples_per_channel} samples/ch, {c.lost_samples} lost, queue peak {c.queue_peak_s:.2f} s, "
                  f"MCAP {r['size'] / 1e6:.2f} MB; view frames {c.live_view_frames}, dropped {c.live_view_dropped}")
        extra = (live["cpu"] / live["wall"] - plain["cpu"] / plain["wall"]) * 100
        rrd = (base / "live.rrd").stat().st_size
        print(f"  extra CPU of the live view: {extra:.2f} % of one core (goal <= 5 %); .rrd {rrd / 1e6:.2f} MB")
        from logger.reader import Recording, load_channel

        a, b = Recording(base / "plain"), Recording(base / "live")
        same = all(load_channel(a, ch)[1].tobytes() == load_channel(b, ch)[1].tobytes()
                   and (load_channel(a, ch)[0] == load_channel(b, ch)[0]).all() for ch in a.channels)
        print(f"  sample bytes and indices identical with and without: {same}; MCAP {plain['size']} vs "
              f"{live['size']} bytes (host timestamps differ between runs, so zstd sizes differ slightly)")
    finally:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
