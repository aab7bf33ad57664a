"""Benchmark of `carbody export --format csv`: the whole export against pyarrow's CSV writer on
the same rows.

Target (issue 21): the whole export (read the session, speed, flags, format, write) takes at most
3× what pyarrow's CSV writer alone takes to write the same rows (a table of the exported values in
their natural types: utc_s float64, sample_index int64, the channels float32, speed_kmh float64
with nulls, flags text). The export uses pyarrow's writer when pyarrow is installed (the
[report] and [campaign] extras), else the NumPy formatter of processing/export.py; both are
measured, and the MAT export for reference.

    .venv/bin/python benchmarks/bench_export.py                      # 10 min at 2 kS/s, 1 channel
    .venv/bin/python benchmarks/bench_export.py --duration 600 --rate 25600

The recording is generated once (simulated, --fast, two-resonance waveform) and cached under
benchmarks/out/ (git-ignored), as are the files written. Figures: wall and CPU seconds, best of
--repeats runs (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"
sys.path.insert(0, str(ROOT))

from bench_replay import ensure_recording  # noqa: E402  (the same cached recordings)


def timed(fn, repeats: int) -> tuple[float, float]:
    """Best wall and CPU seconds of ``repeats`` calls."""
    best = (float("inf"), float("inf"))
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        best = min(best, (time.perf_counter() - w, time.process_time() - c))
    return best


def reference_table(session: Path):
    """The exported rows as a pyarrow table in their natural types (what a user would write)."""
    import numpy as np
    import pyarrow as pa

    from processing.export import flag_texts

    tmp = OUT / "bench-export-ref.mat"
    from processing.export import ExportOptions, export

    export(ExportOptions(session=session, out=tmp, format="mat", force=True, progress=False))
    import scipy.io

    m = scipy.io.loadmat(tmp)
    speed = m["speed_kmh"].ravel()
    cols = {"utc_s": pa.array(m["utc_s"].ravel()), "sample_index": pa.array(m["sample_index"].ravel().astype(np.int64))}
    for j in range(m["accel_ms2"].shape[1]):
        cols[f"ch{j}_ms2"] = pa.array(np.ascontiguousarray(m["accel_ms2"][:, j]))
    cols["speed_kmh"] = pa.array(speed, mask=np.isnan(speed))
    cols["flags"] = pa.array(flag_texts()).take(pa.array(m["flags"].ravel()))
    return pa.table(cols)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    session = ensure_recording(a.rate, a.duration)
    import pyarrow  # noqa: F401  (imported once, outside the timings)
    import pyarrow.csv as pacsv

    from processing.export import ExportOptions, export

    table = reference_table(session)
    rows = table.num_rows
    ref_path = OUT / "bench-export-ref.csv"
    ref = timed(lambda: pacsv.write_csv(table, str(ref_path)), a.repeats)
    print(f"{a.duration:g} s at {a.rate:g} S/s: {rows} rows; nproc {os.cpu_count()}, load {os.getloadavg()[0]:.1f}")
    print(f"  pyarrow write_csv of the same rows      {ref[0]:6.2f} s wall {ref[1]:6.2f} s CPU "
          f"({ref_path.stat().st_size / 1e6:.0f} MB)")
    for engine in ("pyarrow", "numpy"):
        out = OUT / f"bench-export-{engine}.csv"
        opts = ExportOptions(session=session, out=out, force=True, progress=False, csv_engine=engine)
        w, c = timed(lambda opts=opts: export(opts), a.repeats)
        print(f"  carbody export csv ({engine:7s} engine)  {w:6.2f} s wall {c:6.2f} s CPU "
              f"({out.stat().st_size / 1e6:.0f} MB): {w / ref[0]:.1f}x the writer alone in wall time, "
              f"{c / ref[1]:.1f}x in CPU time (target <= 3x)")
    out = OUT / "bench-export.mat"
    w, c = timed(lambda: export(ExportOptions(session=session, out=out, format="mat", force=True, progress=False)), a.repeats)
    print(f"  carbody export mat                      {w:6.2f} s wall {c:6.2f} s CPU ({out.stat().st_size / 1e6:.0f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
