"""Benchmark of `carbody campaign` (prints figures; not a test).

N sessions of H hours at R S/s, each with its own content (its own seed, session id, start day and
speed order), are written once straight through ``logger.recorder.PartWriter`` in 10-minute parts
(as benchmarks/bench_analysis.py does; not simulated) and cached under benchmarks/out/campaign/
(git-ignored). Then, on a Dask LocalCluster of ``--jobs`` process workers with one thread each:

1. cold: every session analysed;
2. warm: the same command again, everything from the cache (content hashes remembered);
3. one more session added: only it analysed;
4. with ``--switch``: another setting (speed bins of 20 km/h), everything analysed again, then the
   setting back: everything from the cache (old entries are kept by their full key).

Issue 17's case is 50 sessions x 3 h at 2 kS/s with --jobs 2 (the default below); on a loaded
machine a scaled run (e.g. --sessions 4 --hours 0.333) gives the per-session cost the fleet
arithmetic in docs/analysis.md ("Campaigns") scales from.
Usage: python benchmarks/bench_campaign.py [--sessions 50] [--hours 3] [--rate 2000] [--jobs 2] [--switch]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out" / "campaign"
T0_NS = 1_718_346_600_000_000_000  # 2024-06-14T06:30:00Z
SPEEDS_KMH = (30, 40, 50, 60, 80, 100, 110, 120, 140, 120, 100, 60)  # 15-minute steps


def generate(path: Path, hours: float, rate: float, k: int) -> None:
    """Session ``k``: its own noise seed, start (k days after T0), speed order (rotated by k) and
    resonance levels, so no two sessions share content."""
    sys.path.insert(0, str(ROOT))
    from _blocks import write_session

    rng = np.random.default_rng(1000 + k)
    speeds = SPEEDS_KMH[k % len(SPEEDS_KMH):] + SPEEDS_KMH[:k % len(SPEEDS_KMH)]
    bending = 8.45 * (1 + 0.002 * ((k % 5) - 2))  # a little drift from run to run

    def samples(i0, t):
        v = speeds[int(t[0] // 900) % len(speeds)] / 3.6
        x = (0.05 * v / 30 * np.sin(2 * np.pi * 1.75 * t) + 0.03 * (v / 30) ** 2 * np.sin(2 * np.pi * bending * t)
             + 0.02 * rng.standard_normal(len(t)))
        return x.astype(np.float32), v

    write_session(path, rate=rate, hours=hours, session_id=f"bench-campaign-{k:03d}", label=f"campaign benchmark {k}",
                  t0_ns=T0_NS + k * 86_400_000_000_000, samples=samples)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=50)
    ap.add_argument("--hours", type=float, default=3.0)
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--switch", action="store_true", help="also: another setting, then back (from the cache)")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from processing.analysis.session import AnalysisConfig
    from processing.campaign.run import CampaignOptions, run_campaign

    tag = f"{args.hours:g}h-{args.rate:g}"
    sessions = OUT / tag
    t = time.perf_counter()
    paths = []
    for k in range(args.sessions + 1):  # the last one is "added" in step 3
        p = sessions / f"session-{k:03d}"
        if not p.exists():
            generate(p, args.hours, args.rate, k)
        paths.append(p)
    gen_s = time.perf_counter() - t
    load = os.getloadavg()
    print(f"bench_campaign: {args.sessions} sessions x {args.hours:g} h at {args.rate:g} S/s, --jobs {args.jobs}; "
          f"nproc = {os.cpu_count()}; load {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; generation {gen_s:.1f} s")
    camp = OUT / f"campaign-{tag}-{args.sessions}"
    if camp.exists():
        shutil.rmtree(camp)
    opts = CampaignOptions(jobs=args.jobs, progress=sys.stderr.isatty())
    steps = [("cold", paths[:-1], None), ("warm (all cached)", paths[:-1], None), ("one added", paths, None)]
    if args.switch:
        other = AnalysisConfig(bin_width_kmh=20.0)
        steps += [("another setting", paths, other), ("setting back", paths, None)]
    for step, given, cfg in steps:
        t = time.perf_counter()
        s = run_campaign([str(p) for p in given], camp, cfg, options=opts)
        wall = time.perf_counter() - t
        n = len(s["analysed"])
        per = wall * min(args.jobs, n) / n if n else 0.0  # the local cluster starts min(jobs, tasks) workers
        print(f"  {step:18s} {wall:8.1f} s wall  analysed {n:3d}  cached {len(s['cached']):3d}  failed {len(s['failed'])}"
              + (f"  -> {per:.1f} worker-s per session, {args.hours * 3600 * n / wall:.0f}x real time"
                 if n else ""))
    print(f"  load after: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
