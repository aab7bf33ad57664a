"""Start-up cost of the program: CPU seconds (user + system, child process) of ``carbody
--version``, ``carbody --help`` and a few command helps, median of N runs. The goal (issue 21):
< 0.3 s CPU for --version and --help.

    python benchmarks/bench_startup.py [--runs 7]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys

CASES = (["--version"], ["--help"], ["analyse", "--help"], ["record", "--help"], ["model", "--help"])


def cpu_seconds(argv: list[str]) -> float:
    before = os.times()
    subprocess.run([sys.executable, "-m", "processing.cli", *argv], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    after = os.times()
    return (after.children_user - before.children_user) + (after.children_system - before.children_system)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    print(f"start-up CPU (median of {args.runs} runs; nproc {os.cpu_count()}, load {os.getloadavg()[0]:.1f})")
    for argv in CASES:
        runs = [cpu_seconds(argv) for _ in range(args.runs)]
        print(f"  carbody {' '.join(argv):16s} {statistics.median(runs):.3f} s CPU (min {min(runs):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
