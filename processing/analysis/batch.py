"""Many sessions in one call: analysis on the machine's cores, the tables, progress on stderr.

Each session is analysed in its own process (``concurrent.futures.ProcessPoolExecutor``);
every analysis streams its recording, so memory per worker stays bounded whatever the length.
A session that cannot be analysed does not stop the others: its one-line reason is returned.
"""

from __future__ import annotations

import csv
import logging
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from logger import LoggerError
from logger.progress import Progress  # noqa: F401  (the one progress bar; re-exported here)

from processing import ProcessingError
from processing.analysis.session import Analysis, AnalysisConfig, analyse

log = logging.getLogger(__name__)


#: Decoded acceleration the analysis keeps from the recording's first scan (float32 samples and
#: their block index, all channels), so that the file is read once (issue 25): 3 h at 2 kS/s of
#: one channel is 86 MB. A longer or wider session is read a second time instead, as before.
KEEP_SAMPLES_BYTES = 256 << 20


def _analyse_path(path: str, cfg: AnalysisConfig, show_progress: bool = False, with_route: bool = False) -> Analysis:
    from logger.reader import Recording

    from processing.analysis.session import route_positions

    rec = Recording(path, keep_samples_bytes=KEEP_SAMPLES_BYTES)
    bar = Progress(f"analysing {Path(path).name}", 1) if show_progress else None
    try:
        a = analyse(rec, cfg, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    if with_route:
        a.route = route_positions(rec)
    return a


def _worker(path: str, cfg: AnalysisConfig, with_route: bool = False):
    try:
        return path, _analyse_path(path, cfg, False, with_route), None
    except (ProcessingError, LoggerError, OSError, ValueError) as exc:
        msg = str(exc) if not isinstance(exc, OSError) or not exc.filename else f"{exc.filename}: {exc.strerror}"
        return path, None, msg


def analyse_many(paths, cfg: AnalysisConfig, *, jobs: int | None = None, progress: bool = True,
                 with_route: bool = False) -> list[tuple[str, Analysis | None, str | None]]:
    """(path, analysis or None, error or None) for every path, in the order given.
    ``with_route`` also reads the position fixes (for the report's map)."""
    paths = [str(p) for p in paths]
    jobs = jobs or min(len(paths), os.cpu_count() or 1)
    if len(paths) == 1 or jobs <= 1:
        out: list[tuple[str, Analysis | None, str | None]] = []
        for p in paths:
            try:
                out.append((p, _analyse_path(p, cfg, progress, with_route), None))
            except (ProcessingError, LoggerError, OSError, ValueError) as exc:
                out.append(_worker_error(p, exc))
        return out
    results: dict[str, tuple] = {}
    bar = Progress(f"analysing {len(paths)} sessions on {jobs} cores", len(paths)) if progress else None
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_worker, p, cfg, with_route) for p in paths]
        try:
            for i, fut in enumerate(as_completed(futures), 1):
                path, a, err = fut.result()
                results[path] = (path, a, err)
                if bar:
                    bar(i, len(paths))
        finally:
            if bar:
                bar.close()
    return [results[p] for p in paths]


def _worker_error(path: str, exc: Exception):
    msg = str(exc) if not isinstance(exc, OSError) or not exc.filename else f"{exc.filename}: {exc.strerror}"
    return path, None, msg


# ------------------------------------------------------------------------------ tables

def _cell(v):
    if isinstance(v, list):
        return ";".join(f"{x:.6g}" if isinstance(x, float) else str(x) for x in v)
    return v


def sequence_rows(a: Analysis) -> list[dict]:
    sid = a.session.get("session_id", "")
    return [{"session_id": sid, "label": a.session.get("label", ""), "channel": a.channel,
             **{k: _cell(v) for k, v in s.to_json().items()}} for s in a.sequences]


def bin_rows(a: Analysis) -> list[dict]:
    sid = a.session.get("session_id", "")
    return [{"session_id": sid, "label": a.session.get("label", ""), "channel": a.channel,
             **b.to_json(with_psd=False)} for b in a.bins]


def zone_rows(a: Analysis) -> list[dict]:
    sid = a.session.get("session_id", "")
    return [{"session_id": sid, **z.to_json()} for z in a.zones]


def _write(rows: list[dict], stem: Path) -> list[Path]:
    """``stem``.csv, and ``stem``.parquet when pyarrow (carbody[report]) is installed."""
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    with open(stem.with_suffix(".csv"), "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    from processing.extras import available

    if not available("pyarrow"):
        return [stem.with_suffix(".csv")]
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist([{k: r.get(k) for k in cols} for r in rows]) if rows else pa.table({c: [] for c in cols})
    pq.write_table(table, stem.with_suffix(".parquet"))
    return [stem.with_suffix(".csv"), stem.with_suffix(".parquet")]


def write_tables(analyses: list[Analysis], out_dir: str | Path) -> list[Path]:
    """sequences, bins and comfort_zones as CSV and Parquet (one row per item, all sessions)."""
    from processing.extras import available, hint

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not available("pyarrow"):
        log.warning("tables written as CSV only: Parquet needs pyarrow (%s)", hint("pyarrow"))
    written = []
    written += _write([r for a in analyses for r in sequence_rows(a)], out / "sequences")
    written += _write([r for a in analyses for r in bin_rows(a)], out / "bins")
    written += _write([r for a in analyses for r in zone_rows(a)], out / "comfort_zones")
    return written
