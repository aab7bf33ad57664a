"""``carbody export``: a session's acceleration as a time series for the tools researchers
already use — CSV (any spreadsheet, pandas, MATLAB's readtable) or MATLAB's .mat (scipy.io).

    carbody export SESSION --format csv|mat [--channel NAME]... [--start ISO --end ISO] --out FILE [--force]

One row per sample: GPS UTC time, the sample index, the acceleration of each channel (m/s²), the
speed (km/h; the analysis's own offline speed, processing/speed.py: NaN/empty where unknown,
never extrapolated) and flags (below). Times are GPS UTC through the recording's one clock
mapping; a recording without a valid fix has none, its times are the host clock and the export
says so (``time_base``).

Flags, per sample (CSV: names joined by ``;``, ``none`` when there is none, so the column is
always text; MAT: a bit mask ``flags`` with ``flag_names``):

- ``speed_unknown`` (bit 0): no measured speed brackets this sample (tunnel, no receiver);
- ``after_gap`` (bit 1): the first sample after a gap (lost samples before it, exact count in the
  recording's GAP event);
- ``clipping`` (bit 2): |a| at or above 99 % of the channel's stated range (none stated: never);
- ``settling`` (bit 3): inside a SETTLING interval (the IEPE/AC-coupling transient after start).

CSV is written in chunks of :data:`CHUNK_ROWS` rows (memory stays bounded), each formatted in one
vectorised call: pyarrow's CSV writer when pyarrow is installed (the ``[report]`` and
``[campaign]`` extras), otherwise :func:`format_csv_rows` (NumPy, no Python loop per row; see
benchmarks/bench_export.py). Both give the same columns: ``utc_s`` exact to the nanosecond
(``SECONDS.NNNNNNNNN``), the speed with three decimals, the acceleration with enough digits to
give back the recorded float32 value exactly (pyarrow: the shortest such text; NumPy: nine
significant digits, trailing zeros dropped). ``carbody import`` recognises the header and takes
the file back as it is (logger/importer.py). MAT holds the exported window in memory (about 30
bytes per sample and channel: use --start/--end for hours at high rates); every vector is a
column (N×1), ``accel_ms2`` N×channels. Both are written under a temporary name and renamed when
complete; an existing file is refused unless ``--force`` (docs/cli.md, output safety).
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from logger import LoggerError
from logger.reader import Recording

from processing import AnalysisError

FLAG_NAMES = ("speed_unknown", "after_gap", "clipping", "settling")
#: The CSV ``flags`` text of a sample without any flag (never empty: the column is always text).
NO_FLAG = "none"
FORMATS = ("csv", "mat")
#: CSV engines: "auto" (pyarrow when installed, else numpy), "pyarrow", "numpy".
CSV_ENGINES = ("auto", "pyarrow", "numpy")
#: Rows formatted and written at once (bounded memory: ~10 MB per chunk and a few channels).
CHUNK_ROWS = 1 << 16


@dataclass(frozen=True)
class ExportOptions:
    session: Path
    out: Path
    format: str = "csv"
    channels: tuple[str, ...] = ()  # () = every channel
    start: str | None = None  # ISO 8601 UTC
    end: str | None = None
    force: bool = False
    progress: bool = True
    csv_engine: str = "auto"  # see CSV_ENGINES (not a command-line option: the benchmark compares them)

    def __post_init__(self) -> None:
        if self.csv_engine not in CSV_ENGINES:
            raise AnalysisError(f"export: csv_engine must be one of {', '.join(CSV_ENGINES)}, got {self.csv_engine!r}")
        if self.format not in FORMATS:
            raise AnalysisError(f"export: --format must be csv or mat, got {self.format!r}")
        if Path(self.out).suffix.lower() != f".{self.format}":
            raise AnalysisError(f"{self.out}: a {self.format.upper()} export is named *.{self.format}")


def _utc_ns(text: str, name: str) -> int:
    try:
        d = dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise AnalysisError(f"export: {name} {text!r} is not an ISO 8601 time (e.g. 2024-06-14T06:45:00Z)") from None
    if d.tzinfo is None:
        d = d.replace(tzinfo=dt.timezone.utc)
    return int(round(d.timestamp() * 1e6)) * 1000


def _settling_intervals(rec: Recording) -> list[tuple[int, int]]:
    return [(e.time_ns, e.time_ns + int(e.duration_s * 1e9)) for e in rec.events if e.kind == "SETTLING" and e.duration_s > 0]


def _range_ms2(rec: Recording, channel: str) -> float:
    try:
        r = float(rec.config["channels"][rec.channels.index(channel)]["range_ms2"])
    except (KeyError, IndexError, TypeError, ValueError):
        return math.inf
    return r if r > 0 else math.inf


def csv_header(channels: list[str]) -> str:
    """The CSV export's header line (``carbody import`` recognises it)."""
    return ",".join(["utc_s", "sample_index", *(f"{c}_ms2" for c in channels), "speed_kmh", "flags"])


def export(opts: ExportOptions) -> tuple[int, Path]:
    """Write the export; returns (samples written, path)."""
    from processing.output import atomic_path, output_file
    from processing.speed import recording_speed

    out = output_file(opts.out, force=opts.force, what="the export")  # before any work
    try:
        rec = Recording(opts.session)
    except LoggerError as exc:
        raise AnalysisError(str(exc)) from None
    channels = list(opts.channels) or rec.channels
    unknown = [c for c in channels if c not in rec.channels]
    if unknown or not channels:
        raise AnalysisError(f"{opts.session}: no channel {unknown[0] if unknown else ''!r} (channels: {', '.join(rec.channels)})")
    track, mapping = recording_speed(rec)
    offset = mapping.offset_ns if mapping is not None else 0
    lo = _utc_ns(opts.start, "--start") + offset if opts.start else None
    hi = _utc_ns(opts.end, "--end") + offset if opts.end else None
    if lo is not None and hi is not None and not hi > lo:
        raise AnalysisError(f"export: --end {opts.end} is not after --start {opts.start}")
    settling = _settling_intervals(rec)
    gap_ends = np.array(sorted({e.sample_index + e.lost_samples for e in rec.events if e.kind == "GAP"}), np.int64)
    clip = np.array([0.99 * _range_ms2(rec, c) for c in channels])
    time_base = "GPS UTC" if mapping is not None else "host clock (no valid GPS fix: not GPS UTC)"

    def rows(blocks_of_chunk):
        """(host ns, index, data, speed km/h, flags) of the kept samples of a chunk of blocks."""
        t = np.concatenate([b0.first_sample_time_ns + np.round(np.arange(len(b0.samples)) * 1e9 / b0.sample_rate_hz).astype(np.int64)
                            for b0, *_ in blocks_of_chunk])
        idx = np.concatenate([b0.first_sample_index + np.arange(len(b0.samples), dtype=np.int64) for b0, *_ in blocks_of_chunk])
        data = np.concatenate([np.stack([b.samples for b in blocks], axis=1) for blocks in blocks_of_chunk])  # (m, channels)
        keep = np.ones(len(t), bool)
        if lo is not None:
            keep &= t >= lo
        if hi is not None:
            keep &= t < hi
        if not keep.all():
            t, idx, data = t[keep], idx[keep], data[keep]
        speed = track.at(t) * 3.6
        flags = np.isnan(speed).astype(np.uint8)
        if gap_ends.size:
            flags |= np.isin(idx, gap_ends).astype(np.uint8) << 1
        flags |= np.any(np.abs(data) >= clip, axis=1).astype(np.uint8) << 2
        for s0, s1 in settling:
            flags |= ((t >= s0) & (t < s1)).astype(np.uint8) << 3
        return t, idx, data, speed, flags

    with atomic_path(out) as tmp:  # written whole under a temporary name, or not at all
        with _Writer.open(opts.format, tmp, channels, opts.csv_engine) as w:
            n = 0
            total = rec.message_count(f"/accel/{channels[0]}")
            from logger.progress import Progress

            with Progress(f"exporting {Path(opts.session).name}", total) if opts.progress else _NoProgress() as bar:
                chunk: list[tuple] = []
                size = 0
                done = False
                for k, blocks in enumerate(zip(*(rec.blocks(c) for c in channels)), 1):
                    b0 = blocks[0]
                    m = len(b0.samples)
                    bar(k)
                    t_first = b0.first_sample_time_ns
                    t_last = t_first + int(round((m - 1) * 1e9 / b0.sample_rate_hz))
                    if hi is not None and t_first >= hi:
                        done = True
                    elif lo is None or t_last >= lo:
                        chunk.append(blocks)
                        size += m
                    if chunk and (size >= CHUNK_ROWS or done):
                        t, idx, data, speed, flags = rows(chunk)
                        w.write(t - offset, idx, data, speed, flags)
                        n += len(t)
                        chunk, size = [], 0
                    if done:
                        break
                if chunk:
                    t, idx, data, speed, flags = rows(chunk)
                    w.write(t - offset, idx, data, speed, flags)
                    n += len(t)
            w.finish(meta={"session_id": rec.session.get("session_id", ""), "label": rec.session.get("label", ""),
                           "sample_rate_hz": float(rec.session.get("sample_rate_hz", "0") or 0), "time_base": time_base,
                           "channels": channels, "flag_names": list(FLAG_NAMES), "units": "m/s^2; speed km/h"})
        if n == 0:
            raise AnalysisError(f"export: no sample between {opts.start or 'the start'} and {opts.end or 'the end'} (GPS UTC)")
    return n, out


class _NoProgress:
    def __call__(self, *a) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


class _Writer:
    @staticmethod
    def open(fmt_: str, path: Path, channels: list[str], csv_engine: str = "auto") -> _Writer:
        return _CsvWriter(path, channels, csv_engine) if fmt_ == "csv" else _MatWriter(path, channels)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass

    def write(self, utc_ns, idx, data, speed, flags) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def finish(self, meta: dict) -> None:
        pass


def flag_texts() -> list[str]:
    """The CSV text of every flag mask 0..2**len(FLAG_NAMES)-1 (``none`` for 0)."""
    return [";".join(n for b, n in enumerate(FLAG_NAMES) if mask >> b & 1) or NO_FLAG for mask in range(1 << len(FLAG_NAMES))]


def _has_pyarrow() -> bool:
    import importlib.util

    return importlib.util.find_spec("pyarrow") is not None


class _CsvWriter(_Writer):
    def __init__(self, path: Path, channels: list[str], engine: str = "auto"):
        if engine == "auto":
            engine = "pyarrow" if _has_pyarrow() else "numpy"
        if engine == "pyarrow" and not _has_pyarrow():
            raise AnalysisError("export: the pyarrow CSV engine needs pyarrow (pip install 'carbody[report]')")
        self.engine, self.channels = engine, channels
        self.f = open(path, "wb")
        self.f.write((csv_header(channels) + "\n").encode("utf-8"))

    def write(self, utc_ns, idx, data, speed, flags) -> None:
        if self.engine == "pyarrow":
            _write_pyarrow(self.f, self.channels, utc_ns, idx, data, speed, flags)
        else:
            self.f.write(format_csv_rows(utc_ns, idx, data, speed, flags))

    def close(self) -> None:
        self.f.close()


def _string_array(pa, mat: np.ndarray):
    """A pyarrow string array from a NUL-padded byte matrix (one text per row), built on its
    buffers (offsets, data) without a Python object per value; an empty row is an empty text."""
    keep = mat != 0
    offsets = np.zeros(len(mat) + 1, np.int32)
    np.cumsum(keep.sum(axis=1), out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), len(mat), [None, pa.py_buffer(offsets), pa.py_buffer(mat[keep])])


def _write_pyarrow(f, channels, utc_ns, idx, data, speed, flags) -> None:
    """The rows through pyarrow's CSV writer: the acceleration as float32 (its shortest text that
    gives the value back), the time, speed and flags as the NumPy formatter's text."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    cols = {"utc_s": _string_array(pa, _format_utc(np.asarray(utc_ns, np.int64))),
            "sample_index": pa.array(np.asarray(idx, np.int64))}
    for j, c in enumerate(channels):
        cols[f"{c}_ms2"] = pa.array(np.ascontiguousarray(data[:, j], np.float32))
    cols["speed_kmh"] = _string_array(pa, _format_speed(np.asarray(speed, np.float64)))
    cols["flags"] = pa.array(flag_texts()).take(pa.array(np.asarray(flags, np.uint8)))
    pacsv.write_csv(pa.table(cols), f, pacsv.WriteOptions(include_header=False, quoting_style="none"))


# ---------------------------------------------------------------- the NumPy CSV formatter
# Each field is a matrix of bytes (one row per sample), NUL where the text is shorter; the fields
# and separators are put side by side and the NULs dropped: one vectorised pass, no per-row call.
# Digits come four at a time from a table of "0000".."9999" (one division per four digits).

_TABLES: dict[str, np.ndarray] = {}


def _tables() -> tuple[np.ndarray, np.ndarray]:
    """(the 4-byte text of 0..9999 as uint32, the trailing zeros of each; 4 for 0)."""
    if not _TABLES:
        text = np.frombuffer(b"".join(b"%04d" % i for i in range(10_000)), np.uint8).reshape(10_000, 4)
        _TABLES["t4"] = np.ascontiguousarray(text).view(np.uint32).ravel()
        tz = np.zeros(10_000, np.int64)
        for k in (10, 100, 1000, 10_000):
            tz += (np.arange(10_000) % k == 0)
        _TABLES["tz4"] = tz
    return _TABLES["t4"], _TABLES["tz4"]


def _digits(v: np.ndarray, width: int, ndigits: np.ndarray | None = None) -> np.ndarray:
    """Decimal digits of non-negative int64 ``v`` (< 10**width) as an (n, width) uint8 matrix,
    zero-padded; with ``ndigits`` (per row) the leading columns beyond it are NUL."""
    t4, _ = _tables()
    groups = -(-width // 4)
    out = np.empty((len(v), groups), np.uint32)
    r = np.asarray(v, np.int64)
    for j in range(groups - 1, -1, -1):
        r, q = np.divmod(r, 10_000)
        out[:, j] = t4[q]
    d = out.view(np.uint8)[:, 4 * groups - width:]
    if ndigits is not None:
        d = d.copy()
        d[np.arange(width) < (width - ndigits)[:, None]] = 0
    return d


def _ndigits(v: np.ndarray) -> np.ndarray:
    """Digits of non-negative int64 ``v`` (1 for 0)."""
    return np.searchsorted(10 ** np.arange(1, 19, dtype=np.int64), v, side="right") + 1


def _int_field(v: np.ndarray) -> tuple[int, np.ndarray]:
    """(width, digits) of non-negative int64 ``v``: leading NULs only where the widths differ."""
    if not len(v):
        return 1, np.zeros((0, 1), np.uint8)
    lo, hi = (int(q) for q in _ndigits(np.array([v.min(), v.max()])))
    return hi, _digits(v, hi, None if lo == hi else _ndigits(v))


def _trailing_zeros9(m: np.ndarray) -> np.ndarray:
    """Trailing zeros of nine-digit int64 ``m`` (9 for 0)."""
    _, tz4 = _tables()
    g0, rest = np.divmod(m, 100_000_000)
    g1, g2 = np.divmod(rest, 10_000)
    tz = tz4[g2]
    tz = np.where(g2 == 0, 4 + np.where(g1 == 0, 4 + np.where(g0 == 0, 1, 0), tz4[g1]), tz)
    return tz


def _put(mat: np.ndarray, col: int, part: np.ndarray) -> int:
    mat[:, col:col + part.shape[1]] = part
    return col + part.shape[1]


def _format_float32(x: np.ndarray) -> np.ndarray:
    """float32 values as text with nine significant digits (enough to give back the same float32),
    trailing zeros dropped: positional for 1e-5 <= |x| < 1e9 (and 0), else scientific (``1.5e-07``)."""
    n = len(x)
    a = np.abs(x.astype(np.float64))
    finite = np.isfinite(a)
    nz = finite & (a > 0)
    a = np.where(finite, a, 0.0)
    e = np.floor(np.log10(np.where(nz, a, 1.0))).astype(np.int64)
    m = np.rint(a * 10.0 ** (8 - e))
    for _ in range(2):  # log10 rounded at a power of ten: one decade up or down
        up, down = m >= 1e9, nz & (m < 1e8)
        if not (up.any() or down.any()):
            break
        e += up.astype(np.int64) - down.astype(np.int64)
        m = np.where(up | down, np.rint(a * 10.0 ** (8 - e)), m)
    m = m.astype(np.int64)
    e = np.where(nz, e, 0)
    tz = _trailing_zeros9(m)
    mat = np.zeros((n, 24), np.uint8)  # sign, 9 integer digits, '.', 13 fraction digits
    mat[:, 0] = np.where(np.signbit(x) & nz, 45, 0)
    positional = (e >= -5) & (e <= 8)
    k = np.clip(8 - e, 0, 13)  # fraction digits of m at its scale
    scale = 10 ** k
    ip = m // scale
    fp = (m % scale) * 10 ** (13 - k)
    mat[:, 1:10] = _digits(ip, 9, np.maximum(e + 1, 1))
    nfrac = np.maximum(k - tz, 0)
    mat[:, 10] = np.where(nfrac > 0, 46, 0)
    frac = _digits(fp, 13).copy()
    frac[np.arange(13) >= nfrac[:, None]] = 0
    mat[:, 11:24] = frac
    sci = np.flatnonzero(~positional)
    if sci.size:  # d.dddddddde±XX
        ms, es, ts = m[sci], e[sci], tz[sci]
        mant = _digits(ms, 9)
        tail = mant[:, 1:].copy()
        tail[np.arange(8) >= (8 - ts)[:, None]] = 0
        row = np.zeros((sci.size, 23), np.uint8)
        row[:, 0] = mat[sci, 0]
        row[:, 1] = mant[:, 0]
        row[:, 2] = np.where(ts < 8, 46, 0)
        row[:, 3:11] = tail
        row[:, 11] = 101  # e
        row[:, 12] = np.where(es < 0, 45, 43)
        row[:, 13:15] = _digits(np.abs(es), 2)
        mat[sci] = 0
        mat[sci, :23] = row
    if not finite.all():
        for bad, text in ((np.isnan(x), "nan"), (np.isposinf(x), "inf"), (np.isneginf(x), "-inf")):
            if bad.any():
                mat[bad] = 0
                mat[bad, :len(text)] = np.frombuffer(text.encode(), np.uint8)
    return mat


def _flag_table() -> np.ndarray:
    texts = flag_texts()
    table = np.zeros((len(texts), max(len(t) for t in texts)), np.uint8)
    for i, t in enumerate(texts):
        table[i, :len(t)] = np.frombuffer(t.encode(), np.uint8)
    return table


def _format_int(v: np.ndarray) -> np.ndarray:
    """int64 values as text (NUL-padded byte matrix)."""
    w, d = _int_field(np.abs(v))
    mat = np.zeros((len(v), w + 1), np.uint8)
    mat[:, 0] = np.where(v < 0, 45, 0)
    mat[:, 1:] = d
    return mat


def _format_utc(utc_ns: np.ndarray) -> np.ndarray:
    """ns since the epoch as ``SECONDS.NNNNNNNNN`` (exact)."""
    secs, ns = np.divmod(utc_ns, 1_000_000_000)
    whole = _format_int(secs)
    mat = np.zeros((len(utc_ns), whole.shape[1] + 10), np.uint8)
    mat[:, :whole.shape[1]] = whole
    mat[:, whole.shape[1]] = 46
    mat[:, whole.shape[1] + 1:] = _digits(ns, 9)
    return mat


def _format_speed(speed: np.ndarray) -> np.ndarray:
    """km/h with three decimals (``%.3f``); empty where unknown (NaN)."""
    unknown = np.isnan(speed)
    v = np.rint(np.where(unknown, 0.0, speed) * 1000.0).astype(np.int64)
    kmh, milli = np.divmod(np.abs(v), 1000)
    wk, d = _int_field(kmh)
    sp = np.zeros((len(v), 1 + wk + 1 + 3), np.uint8)
    sp[:, 0] = np.where(v < 0, 45, 0)
    sp[:, 1:1 + wk] = d
    sp[:, 1 + wk] = 46
    sp[:, 2 + wk:] = _digits(milli, 3)
    sp[unknown] = 0
    return sp


def format_csv_rows(utc_ns, idx, data, speed, flags) -> bytes:
    """The CSV rows of the export (no header), formatted by NumPy without a Python call per row;
    the same text as pyarrow's writer except the acceleration digits (the same float32 values)."""
    utc_ns = np.asarray(utc_ns, np.int64)
    data = np.asarray(data)
    n = len(utc_ns)
    if n == 0:
        return b""
    fields = [_format_utc(utc_ns), _format_int(np.asarray(idx, np.int64))]
    fields += [_format_float32(np.asarray(data[:, j], np.float32)) for j in range(data.shape[1])]
    fields += [_format_speed(np.asarray(speed, np.float64)), _flag_table()[np.asarray(flags, np.uint8)]]
    mat = np.zeros((n, sum(f.shape[1] + 1 for f in fields)), np.uint8)
    c = 0
    for f in fields:
        c = _put(mat, c, f)
        mat[:, c] = 44  # ','
        c += 1
    mat[:, c - 1] = 10  # '\n' after the last field
    return mat[mat != 0].tobytes()


class _MatWriter(_Writer):
    def __init__(self, path: Path, channels: list[str]):
        self.path, self.channels = path, channels
        self.parts: list[tuple] = []

    def write(self, utc_ns, idx, data, speed, flags) -> None:
        self.parts.append((utc_ns.copy(), idx.copy(), data.copy(), speed.copy(), flags.copy()))

    def finish(self, meta: dict) -> None:
        import scipy.io

        cols = list(zip(*self.parts)) if self.parts else [[np.zeros(0)]] * 5
        utc_ns, idx, data, speed, flags = (np.concatenate(c) for c in cols)

        def column(v: np.ndarray) -> np.ndarray:  # every vector N×1, as accel_ms2 (N×channels)
            return np.asarray(v).reshape(-1, 1)

        scipy.io.savemat(self.path, {
            "utc_s": column(utc_ns.astype(np.float64) / 1e9), "sample_index": column(idx.astype(np.float64)),
            "accel_ms2": data.astype(np.float32).reshape(len(idx), len(self.channels)),
            "speed_kmh": column(speed.astype(np.float64)), "flags": column(flags.astype(np.uint8)),
            "channels": np.array(meta["channels"], dtype=object).reshape(-1, 1),
            "flag_names": np.array(meta["flag_names"], dtype=object).reshape(-1, 1),
            "session_id": meta["session_id"], "label": meta["label"], "sample_rate_hz": meta["sample_rate_hz"],
            "time_base": meta["time_base"], "units": meta["units"],
        }, do_compression=True, appendmat=False, oned_as="column")
