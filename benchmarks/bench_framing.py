"""Benchmark of the NMEA framer on a line without an end (prints figures; not a test).

Issue 23: a long line without a newline (wrong baud rate, a receiver spewing binary) was
quadratic in ``gps --file`` and the recorder's framer (1 MB 5 s, 4 MB 28 s, 20 MB > 10 min). The
framer now keeps ``MAX_LINE_BYTES`` of such a line and discards the rest: linear. Fed in one
piece (a capture file) and in 4 KB reads (a serial port), 1, 4 and 20 MB of 0xff; CPU seconds.

Usage: python benchmarks/bench_framing.py [--mb 1,4,20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gps.nmea import LineFramer  # noqa: E402


def run(n_bytes: int, read_size: int) -> float:
    data = b"\xff" * n_bytes
    fr = LineFramer()
    t = time.process_time()
    for i in range(0, n_bytes, read_size):
        fr.feed(data[i:i + read_size])
    fr.flush()
    return time.process_time() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mb", default="1,4,20")
    args = ap.parse_args()
    for mb in (int(x) for x in args.mb.split(",")):
        n = mb << 20
        whole, reads = run(n, n), run(n, 4096)
        print(f"{mb:>3} MB without a newline: {whole:.3f} s in one feed, {reads:.3f} s in 4 KB reads "
              f"({n / max(whole, 1e-9) / 1e6:.0f} MB/s)")


if __name__ == "__main__":
    main()
