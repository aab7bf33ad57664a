"""``carbody export``: a session's acceleration as a time series for the tools researchers
already use — CSV (any spreadsheet, pandas, MATLAB's readtable) or MATLAB's .mat (scipy.io).

    carbody export SESSION --format csv|mat [--channel NAME]... [--start ISO --end ISO] --out FILE [--force]

One row per sample: GPS UTC time, the sample index, the acceleration of each channel (m/s²), the
speed (km/h; the analysis's own offline speed, processing/speed.py: NaN/empty where unknown,
never extrapolated) and flags (below). Times are GPS UTC through the recording's one clock
mapping; a recording without a valid fix has none, its times are the host clock and the export
says so (``time_base``).

Flags, per sample (CSV: names joined by ``;``; MAT: a bit mask ``flags`` with ``flag_names``):

- ``speed_unknown`` (bit 0): no measured speed brackets this sample (tunnel, no receiver);
- ``after_gap`` (bit 1): the first sample after a gap (lost samples before it, exact count in the
  recording's GAP event);
- ``clipping`` (bit 2): |a| at or above 99 % of the channel's stated range (none stated: never);
- ``settling`` (bit 3): inside a SETTLING interval (the IEPE/AC-coupling transient after start).

CSV is written block by block (memory stays bounded); MAT holds the exported window in memory
(about 30 bytes per sample and channel: use --start/--end for hours at high rates). Both are
written under a temporary name and renamed when complete; an existing file is refused unless
``--force`` (docs/cli.md, output safety).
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
FORMATS = ("csv", "mat")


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

    def __post_init__(self) -> None:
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


def export(opts: ExportOptions) -> tuple[int, Path]:
    """Write the export; returns (samples written, path)."""
    from processing.output import output_file, temporary_beside
    from processing.speed import recording_speed

    out = output_file(opts.out, force=opts.force, what="the export")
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
    gap_ends = {e.sample_index + e.lost_samples for e in rec.events if e.kind == "GAP"}
    clip = {c: 0.99 * _range_ms2(rec, c) for c in channels}
    time_base = "GPS UTC" if mapping is not None else "host clock (no valid GPS fix: not GPS UTC)"
    tmp = temporary_beside(out)
    try:
        with _Writer.open(opts.format, tmp, channels) as w:
            n = 0
            total = rec.message_count(f"/accel/{channels[0]}")
            from logger.progress import Progress

            with Progress(f"exporting {Path(opts.session).name}", total) if opts.progress else _NoProgress() as bar:
                for k, blocks in enumerate(zip(*(rec.blocks(c) for c in channels)), 1):
                    b0 = blocks[0]
                    m = len(b0.samples)
                    t = b0.first_sample_time_ns + np.round(np.arange(m) * 1e9 / b0.sample_rate_hz).astype(np.int64)
                    keep = np.ones(m, bool)
                    if lo is not None:
                        keep &= t >= lo
                    if hi is not None:
                        keep &= t < hi
                    bar(k)
                    if not keep.any():
                        if hi is not None and t[0] >= hi:
                            break
                        continue
                    idx = b0.first_sample_index + np.arange(m, dtype=np.int64)
                    data = np.stack([b.samples for b in blocks], axis=1)  # (m, channels)
                    speed = track.at(t) * 3.6
                    flags = np.zeros(m, np.uint8)
                    flags |= np.isnan(speed).astype(np.uint8) << 0
                    flags |= np.isin(idx, list(gap_ends)).astype(np.uint8) << 1
                    flags |= np.any(np.abs(data) >= np.array([clip[c] for c in channels]), axis=1).astype(np.uint8) << 2
                    for s0, s1 in settling:
                        flags |= ((t >= s0) & (t < s1)).astype(np.uint8) << 3
                    w.write((t[keep] - offset), idx[keep], data[keep], speed[keep], flags[keep])
                    n += int(keep.sum())
            w.finish(meta={"session_id": rec.session.get("session_id", ""), "label": rec.session.get("label", ""),
                           "sample_rate_hz": float(rec.session.get("sample_rate_hz", "0") or 0), "time_base": time_base,
                           "channels": channels, "flag_names": list(FLAG_NAMES), "units": "m/s^2; speed km/h"})
        if n == 0:
            raise AnalysisError(f"export: no sample between {opts.start or 'the start'} and {opts.end or 'the end'} (GPS UTC)")
        tmp.replace(out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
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
    def open(fmt_: str, path: Path, channels: list[str]) -> _Writer:
        return _CsvWriter(path, channels) if fmt_ == "csv" else _MatWriter(path, channels)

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


class _CsvWriter(_Writer):
    def __init__(self, path: Path, channels: list[str]):
        self.f = open(path, "w", encoding="utf-8", newline="")
        self.f.write(",".join(["utc_s", "sample_index", *(f"{c}_ms2" for c in channels), "speed_kmh", "flags"]) + "\n")

    def write(self, utc_ns, idx, data, speed, flags) -> None:
        names = np.array(FLAG_NAMES)
        lines = []
        for i in range(len(idx)):
            fl = ";".join(names[[(flags[i] >> b) & 1 == 1 for b in range(len(FLAG_NAMES))]])
            v = "" if math.isnan(speed[i]) else f"{speed[i]:.3f}"
            secs, ns = divmod(int(utc_ns[i]), 1_000_000_000)
            lines.append(f"{secs}.{ns:09d},{idx[i]}," + ",".join(f"{x:.7g}" for x in data[i]) + f",{v},{fl}\n")
        self.f.write("".join(lines))

    def close(self) -> None:
        self.f.close()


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
        scipy.io.savemat(self.path, {
            "utc_s": utc_ns.astype(np.float64) / 1e9, "sample_index": idx.astype(np.float64), "accel_ms2": data.astype(np.float32),
            "speed_kmh": speed.astype(np.float64), "flags": flags.astype(np.uint8),
            "channels": np.array(meta["channels"], dtype=object), "flag_names": np.array(meta["flag_names"], dtype=object),
            "session_id": meta["session_id"], "label": meta["label"], "sample_rate_hz": meta["sample_rate_hz"],
            "time_base": meta["time_base"], "units": meta["units"],
        }, do_compression=True, appendmat=False)
