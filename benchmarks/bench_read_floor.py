"""The analysis against the read floor (issue 25, item 2; prints figures; not a test).

Three whole processes on the same cached session (benchmarks/bench_analysis.py writes it: 3 h at
2 kS/s, one channel, 10-minute parts), each timed from ``fork`` to exit (wall time, so start-up
and imports count), one core each (``OMP_NUM_THREADS=1``):

- ``read floor``: the mcap library's stream reader reading every message of every part
  (``mcap.stream_reader.StreamReader(f).records``, chunks decompressed, nothing decoded): the
  least any reader of the file must pay;
- ``analyse``: ``python -m processing.cli analyse PATH`` (its table to /dev/null);
- ``baseline``: benchmarks/baseline_analysis.py (decode every message, one array,
  ``scipy.signal.welch`` per sequence) in a fresh interpreter.

Goals (issue 25): analyse ≤ 3 × the read floor and ≥ 1.5 × faster than the baseline. Wall and
CPU time (user + system of the child) are both printed: on a shared machine the wall time follows
the load, the CPU time much less.
Median of ``--runs`` runs of each, interleaved. ``--src DIR``: the carbody source tree the
analyse and baseline processes import (default: this one), to time an older checkout on the
same file.

    python benchmarks/bench_read_floor.py [--hours 3] [--rate 2000] [--runs 3] [--src DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

READ_FLOOR = r"""
import sys
from pathlib import Path
from mcap.stream_reader import StreamReader
n = 0
for p in sorted(Path(sys.argv[1]).glob("part-*.mcap")):
    with open(p, "rb") as f:
        for rec in StreamReader(f).records:
            n += 1
print(n)
"""

BASELINE = r"""
import sys
sys.path.insert(0, sys.argv[3])
from baseline_analysis import baseline
print(len(baseline(sys.argv[1], float(sys.argv[2]))))
"""


def timed(argv: list[str], src: Path) -> tuple[float, float]:
    """(wall seconds, CPU seconds: user + system) of one child process."""
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONPATH=str(src))
    before = os.times()
    t = time.perf_counter()
    subprocess.run(argv, env=env, cwd=str(src), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    wall = time.perf_counter() - t
    after = os.times()
    return wall, (after.children_user - before.children_user) + (after.children_system - before.children_system)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=3.0)
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--src", type=Path, default=ROOT, help="carbody source tree to time (default: this one)")
    args = ap.parse_args()
    from bench_analysis import OUT, generate

    path = OUT / f"analysis-modal-codes-{args.hours:g}h-{args.rate:g}Sps"
    if not path.exists():
        generate(path, args.hours, args.rate)
    src = args.src.resolve()
    cases = {
        "read floor": [sys.executable, "-c", READ_FLOOR, str(path)],
        "analyse": [sys.executable, "-m", "processing.cli", "analyse", str(path)],
        "baseline": [sys.executable, "-c", BASELINE, str(path), str(args.rate), str(ROOT / "benchmarks")],
    }
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.runs):
        for name, argv in cases.items():
            w, c = timed(argv, src)
            wall[name].append(w)
            cpu[name].append(c)
    print(f"bench_read_floor: {path.name} ({sum(p.stat().st_size for p in path.iterdir()) / 1e6:.0f} MB), src {src}; "
          f"nproc {os.cpu_count()}, load {' '.join(f'{v:.2f}' for v in os.getloadavg())}; median of {args.runs} "
          f"(whole processes; CPU = user + system, what the process would take on an idle core)")
    for label, times in (("wall", wall), ("CPU", cpu)):
        med = {k: statistics.median(v) for k, v in times.items()}
        for k, v in times.items():
            print(f"  {label:4s} {k:10s} {med[k]:6.2f} s  (runs: {', '.join(f'{t:.2f}' for t in v)})")
        print(f"  {label:4s} analyse / read floor = {med['analyse'] / med['read floor']:.2f} (goal <= 3); "
              f"baseline / analyse = {med['baseline'] / med['analyse']:.2f} (goal >= 1.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
