"""Benchmark of `carbody replay`: one hour of simulated recording to .rrd, on one core.

Target (issue 7): one hour at 2 kS/s in under 10 s on one core. Prints, per rate: wall and CPU
time of the whole conversion and of its phases, the .rrd size, the peak memory, and for
reference the cost of one bare pass of the reader over the acceleration and of analyse() alone.

    .venv/bin/python benchmarks/bench_replay.py                 # 2 kS/s and 25 kS/s, 1 h each
    .venv/bin/python benchmarks/bench_replay.py --rates 2000 --duration 600

Recordings are generated once (simulated, --fast, two-resonance waveform for speed) and cached
under benchmarks/out/ (git-ignored), as is the .rrd written.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"
sys.path.insert(0, str(ROOT))


def ensure_recording(rate: float, duration: float) -> Path:
    session = OUT / f"sim-{duration:g}s-{rate:g}Sps"
    if (session / "part-0000.mcap").exists():
        return session
    OUT.mkdir(parents=True, exist_ok=True)
    cfg = OUT / "two-resonance.toml"
    cfg.write_text('[simulation]\nwaveform = "two-resonance"\n')
    print(f"generating {session.name} ...", flush=True)
    t = time.monotonic()
    subprocess.run([sys.executable, "-m", "processing.cli", "record", "--simulate", "--fast", "--duration", str(duration),
                    "--rate", str(rate), "--config", str(cfg), "--out", str(session), "--quiet"], check=True, cwd=ROOT)
    print(f"  recorded in {time.monotonic() - t:.1f} s", flush=True)
    return session


class Clock:
    def __init__(self):
        self.w, self.c = time.perf_counter(), time.process_time()

    def lap(self) -> tuple[float, float]:
        w, c = time.perf_counter(), time.process_time()
        out = (w - self.w, c - self.c)
        self.w, self.c = w, c
        return out


def bench(session: Path) -> dict:
    import rerun as rr

    from logger.reader import Recording
    from processing.analysis.session import analyse
    from processing.replay.session import replay

    rrd = OUT / f"{session.name}.rrd"
    res = {}
    clk = Clock()
    total = Clock()
    stream = rr.RecordingStream("carbody-bench")
    stream.set_log_time_enabled(False)
    stream.set_log_tick_enabled(False)
    rr.save(rrd, recording=stream)
    rec = Recording(session)
    res["open (reader: GPS, events, metadata)"] = clk.lap()
    summary = replay(rec, stream)
    res["replay (one pass: analysis + acceleration + positions; logging)"] = clk.lap()
    stream.disconnect()
    res["flush .rrd"] = clk.lap()
    res["TOTAL"] = total.lap()
    samples = summary.rows.get(f"/accel/{rec.channels[0]}", 0)
    rate = float(rec.session["sample_rate_hz"])
    # References, not part of the conversion:
    clk = Clock()
    n = sum(len(b.samples) for b in rec.blocks(rec.channels[0]))
    res["ref: one bare reader pass over the acceleration"] = clk.lap()
    analyse(rec)
    res["ref: analyse() alone (includes a reader pass)"] = clk.lap()
    return {"phases": res, "rrd": rrd, "size": rrd.stat().st_size, "samples_in": n, "accel_rows": samples, "rate": rate,
            "decimation": summary.decimation, "duration_s": n / rate}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[2000.0, 25000.0])
    ap.add_argument("--duration", type=float, default=3600.0)
    args = ap.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpus[0]})  # one core, as the target says
    sessions = [ensure_recording(r, args.duration) for r in args.rates]
    print(f"nproc {os.cpu_count()} (benchmark pinned to CPU {cpus[0]}); python {sys.version.split()[0]}")
    for s in sessions:
        r = bench(s)
        print(f"\n{s.name}: {r['duration_s'] / 3600:.2f} h, {r['samples_in']:,} samples at {r['rate']:g} S/s → "
              f"{r['accel_rows']:,} acceleration rows (decimation {r['decimation']})")
        for name, (w, c) in r["phases"].items():
            print(f"  {name:<66s} wall {w:6.2f} s   cpu {c:6.2f} s")
        w = r["phases"]["TOTAL"][0]
        print(f"  .rrd {r['size'] / 1e6:.1f} MB ({r['size'] / max(r['accel_rows'], 1):.1f} B per acceleration row)  "
              f"{r['samples_in'] / w / 1e6:.2f} MS/s in; {r['duration_s'] / w:.0f}× real time")
    print(f"\npeak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
