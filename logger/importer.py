"""``carbody import``: another logger's acceleration file and an NMEA capture into a normal
carbody session, written by the recorder itself (``logger.recorder.Recorder``), so everything
downstream (info, analyse, report) works on it. It lives in ``logger/`` because it makes a
recording; ``logger/import_cli.py`` adapts the command line to :class:`ImportOptions`.

The file is replayed through a source that pushes ``AccelBlock``s and ``gps.nmea.RawLine``s in
time order, on a replay clock: the host clock of the imported session *is* UTC (the file's
start time, or its time column), so the session starts at the data's first sample. Each NMEA
line gets a receive time derived from the capture's own GPS UTC: the UTC of its epoch plus
``gps.output_latency_s`` (the same value the analysis removes again), plus 1 µs per line within
the epoch to keep their order; the session says so (GPS metadata ``receive_times``: assumed, not
measured). A capture without a date (no RMC/ZDA date) takes the date of the acceleration's start.

Imports that cannot lie:

- A time column is checked over the **whole** file: every step must be the nominal step (the
  median of the first 1000) within 1 %. A longer step is a gap: refused (one line naming the row
  and the length), or with ``gaps="event"`` carried as a ``GAP`` event with its exact length in
  seconds and the samples it stands for — never interpolated; the blocks after it carry their
  own time from the time column. The sample rate is the regular steps' own (gaps left out).
- The measurement chain (sensor model/serial, sensitivity, range, calibration date, coupling,
  corners) comes from the options or the configuration given, never from the thesis's defaults:
  what is not given is recorded as unknown (empty or 0), so the analysis flags clipping only
  against a range that was stated.
- Route, vehicle, label and operator come from the options or ``--config``; unknown otherwise.

Acceleration is read twice: once to check every row and find the length (nothing is written if
the file is bad), once to replay it block by block — memory stays bounded for any file length.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import datetime as dt
import decimal
import logging
import math
import re
import threading
import time
import uuid
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from gps.events import SourceEvent
from gps.fix import FixAssembler
from gps.nmea import LineFramer, RawLine

from . import ConfigError
from .config import ChannelConfig, DaqConfig, GpsConfig, RecordingConfig, SessionConfig, load_config
from .progress import Progress
from .sources import AccelBlock, ChannelDescriptor, SourceLifecycle
from .units import G_N

log = logging.getLogger(__name__)

BLOCK_S = 0.1
#: A step of the time column within this fraction of the nominal step is regular; longer is a gap.
STEP_TOLERANCE = 0.01


def parse_iso_utc(text: str) -> int:
    """ISO 8601 (UTC if no zone) to ns since the epoch."""
    t = text.strip()
    try:
        d = dt.datetime.fromisoformat(t.replace("Z", "+00:00"))
    except ValueError:
        raise ConfigError(f"--start: {text!r} is not an ISO 8601 time (e.g. 2024-06-14T06:30:00Z)") from None
    if d.tzinfo is None:
        d = d.replace(tzinfo=dt.timezone.utc)
    return int(round(d.timestamp() * 1e6)) * 1000


#: carbody's CSV export (processing/export.py): utc_s, sample_index, one NAME_ms2 per channel, speed_kmh, flags.
EXPORT_UNIT_SUFFIX = "_ms2"


def carbody_export_channels(path: Path) -> list[str] | None:
    """The channel names of a CSV file written by ``carbody export`` (recognised by its header),
    or None for any other file. Its ``speed_kmh`` and ``flags`` columns are not imported: the
    speed is the analysis's own, derived from the recording's GPS (give its NMEA capture with
    ``--nmea``), never a measured input; the flags are recomputed from the imported session."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            header = next(csv.reader(f), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return None
    header = [c.strip() for c in header]
    if (len(header) < 5 or header[:2] != ["utc_s", "sample_index"] or header[-2:] != ["speed_kmh", "flags"]
            or not all(c.endswith(EXPORT_UNIT_SUFFIX) and len(c) > len(EXPORT_UNIT_SUFFIX) for c in header[2:-2])):
        return None
    return [c[:-len(EXPORT_UNIT_SUFFIX)] for c in header[2:-2]]


def _safe_name(name: str, i: int) -> str:
    s = re.sub(r"[^A-Za-z0-9_-]+", "_", name.strip()).strip("_")
    return s or f"ch{i}"


# ------------------------------------------------------------------------------ sources of samples

@dataclasses.dataclass(frozen=True)
class Gap:
    """A hole in an imported time column: after data row ``row`` (0-based) the time jumps from
    ``before_ns`` to ``after_ns``; ``lost_samples`` is the hole in whole samples at the file's rate."""

    row: int
    line: int  # line number in the file (1-based), for the user
    before_ns: int
    after_ns: int
    lost_samples: int

    @property
    def seconds(self) -> float:
        return (self.after_ns - self.before_ns) / 1e9


@dataclasses.dataclass
class AccelFile:
    """What was found in the acceleration file."""

    names: list[str]
    sample_rate_hz: float
    start_ns: int
    n_samples: int
    fmt: str

    def blocks(self, n: int) -> Iterator[np.ndarray]:  # pragma: no cover - overridden
        raise NotImplementedError

    @property
    def gaps(self) -> list[Gap]:
        return []


class _LineCounter:
    """Iterates the lines of a text file and counts the characters read (progress by size)."""

    def __init__(self, f, progress: Progress | None):
        self.f, self.progress, self.done = f, progress, 0

    def __iter__(self):
        for line in self.f:
            self.done += len(line)
            if self.progress is not None:
                self.progress(self.done)
            yield line


class CsvAccel(AccelFile):
    def __init__(self, path: Path, channels: list[str], time_column: str | None, rate: float | None, start_ns: int | None,
                 scale: float, *, allow_gaps: bool = False, progress: bool = False):
        self.path, self.scale = path, scale
        self._gaps: list[Gap] = []
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = csv.reader(f)
            try:
                first = next(rows)
            except StopIteration:
                raise ConfigError(f"{path}: empty CSV file") from None
            except (csv.Error, UnicodeDecodeError) as exc:
                raise ConfigError(f"{path}: not a CSV file ({exc})") from None
        header = [c.strip() for c in first]
        self.has_header = not all(_is_number(c) for c in header if c)
        if not self.has_header:
            header = [f"ch{i}" for i in range(len(first))]
        if time_column is not None and time_column not in header:
            raise ConfigError(f"{path}: no time column {time_column!r} (columns: {', '.join(header)})")
        data_cols = [c for c in header if c != time_column]
        if channels:
            missing = [c for c in channels if c not in header]
            if missing:
                raise ConfigError(f"{path}: no column {missing[0]!r} (columns: {', '.join(header)})")
            data_cols = list(channels)
        if not data_cols:
            raise ConfigError(f"{path}: no acceleration column")
        self.cols = [header.index(c) for c in data_cols]
        self.tcol = header.index(time_column) if time_column is not None else None
        size = path.stat().st_size
        with Progress(f"checking {path.name}", size, unit="B") if progress else contextlib.nullcontext() as bar:
            n, t_first, regular_s, regular_steps = self._check(time_column is not None, allow_gaps, bar)
        if n == 0:
            raise ConfigError(f"{path}: no data rows")
        if self.tcol is not None:
            if n < 2:
                raise ConfigError(f"{path}: a time column needs at least two rows")
            # The rate of the regular steps over the whole file (gaps left out): exact to the last digit.
            rate = rate or regular_steps / regular_s
            if start_ns is None:
                if t_first < 100_000_000 * 10**9:  # seconds since something, not since 1970
                    raise ConfigError(f"{path}: the time column is relative ({t_first / 1e9:g} s first): give --start ISO8601")
                start_ns = t_first
            elif self._gaps:
                # Relative times: the gaps' times move with the given start.
                shift = int(start_ns) - int(t_first)
                self._gaps = [dataclasses.replace(g, before_ns=g.before_ns + shift, after_ns=g.after_ns + shift) for g in self._gaps]
        if not rate or rate <= 0:
            raise ConfigError(f"{path}: give --rate HZ (or --time-column) for a CSV file")
        if start_ns is None:
            raise ConfigError(f"{path}: give --start ISO8601 (or a --time-column in ISO 8601 / epoch seconds)")
        fs = float(rate)
        self._gaps = [dataclasses.replace(g, lost_samples=max(1, int(round(g.seconds * fs)) - 1)) for g in self._gaps]
        super().__init__([_safe_name(c, i) for i, c in enumerate(data_cols)], fs, int(start_ns), n, "csv")

    @property
    def gaps(self) -> list[Gap]:
        return list(self._gaps)

    def _rows(self, progress: Progress | None = None):
        with open(self.path, newline="", encoding="utf-8-sig") as f:
            rows = csv.reader(_LineCounter(f, progress))
            for lineno, row in enumerate(rows, 1):
                if lineno == 1 and self.has_header:
                    continue
                if not row or all(not c.strip() for c in row):
                    continue
                yield lineno, row

    def _time(self, cell: str) -> int:
        c = cell.strip()
        if _is_number(c):
            # Decimal, not float: epoch seconds with µs digits need 19 significant digits in ns.
            return int((decimal.Decimal(c) * 1_000_000_000).to_integral_value())
        return parse_iso_utc(c)

    def _check(self, timed: bool, allow_gaps: bool, progress: Progress | None):
        """Every row numeric; with a time column, every step of the **whole** file regular or a
        gap (see the module doc). Returns (rows, first time, regular seconds, regular steps)."""
        n, t_first, t_prev = 0, None, None
        first_steps: list[int] = []
        pending: list[tuple[int, int, int]] = []  # steps before the nominal step is known: (row, line, step)
        nominal = None
        regular_ns, regular_steps = 0, 0

        def judge(row: int, line: int, t_before: int, step: int) -> None:
            nonlocal regular_ns, regular_steps
            assert nominal is not None
            if abs(step - nominal) <= STEP_TOLERANCE * nominal:
                regular_ns += step
                regular_steps += 1
                return
            if step >= 1.5 * nominal:
                gap = Gap(row, line, t_before, t_before + step, 0)
                if not allow_gaps:
                    raise ConfigError(f"{self.path}: the time column jumps by {gap.seconds:.6g} s at line {line} (a gap of about "
                                      f"{gap.seconds * 1e9 / nominal - 1:.0f} samples): a hole in the recording is never "
                                      "interpolated; cut the file there, or --gaps event to carry it as a GAP event")
                self._gaps.append(gap)
                return
            what = "goes backwards" if step <= 0 else f"steps {step / 1e9:.6g} s where the rows are {nominal / 1e9:.6g} s apart"
            raise ConfigError(f"{self.path}: the time column {what} at line {line}: not evenly spaced; resample first, "
                              "carbody sequences need a uniform sample clock")

        for lineno, row in self._rows(progress):
            try:
                for c in self.cols:
                    float(row[c])
                t = self._time(row[self.tcol]) if timed else None
            except (ValueError, IndexError, ConfigError):
                bad = row[:max(self.cols + [self.tcol or 0]) + 1]
                raise ConfigError(f"{self.path}: line {lineno} is not numeric in the acceleration columns: {','.join(bad)[:80]!r}") from None
            if timed:
                assert t is not None
                if t_first is None:
                    t_first = t
                else:
                    assert t_prev is not None
                    step = t - t_prev
                    if nominal is None:
                        pending.append((n, lineno, step))
                        first_steps.append(step)
                        if len(first_steps) == 1000:
                            nominal = int(np.median(first_steps))
                            if not nominal > 0:
                                raise ConfigError(f"{self.path}: the time column does not increase")
                            self._judge_pending(pending, t_first, judge)
                            pending = []
                    else:
                        judge(n - 1, lineno, t_prev, step)
                t_prev = t
            n += 1
        if timed and nominal is None and first_steps:
            nominal = int(np.median(first_steps))
            if not nominal > 0:
                raise ConfigError(f"{self.path}: the time column does not increase")
            self._judge_pending(pending, t_first, judge)
        return n, t_first, regular_ns / 1e9, regular_steps

    @staticmethod
    def _judge_pending(pending, t_first, judge) -> None:
        t = t_first
        for row, line, step in pending:
            judge(row - 1, line, t, step)
            t += step

    def blocks(self, n: int) -> Iterator[np.ndarray]:
        """Blocks of at most ``n`` rows; a block never spans a gap (it ends at the gap)."""
        cuts = {g.row for g in self._gaps}  # the last row before each gap
        buf: list[list[float]] = []
        row = 0
        with Progress(f"importing {self.path.name}", self.path.stat().st_size, unit="B") as bar:
            for _, r in self._rows(bar):
                buf.append([float(r[c]) for c in self.cols])
                if len(buf) == n or row in cuts:
                    yield np.asarray(buf, dtype=np.float64).T * self.scale
                    buf = []
                row += 1
        if buf:
            yield np.asarray(buf, dtype=np.float64).T * self.scale


class TdmsAccel(AccelFile):
    def __init__(self, path: Path, channels: list[str], rate: float | None, start_ns: int | None, scale: float):
        try:
            from nptdms import TdmsFile
        except ImportError:  # pragma: no cover - a dependency
            raise ConfigError("reading TDMS needs npTDMS, which is not installed: pip install 'carbody[tdms]'") from None
        self.scale = scale
        try:
            self._file = TdmsFile.open(str(path))
        except Exception as exc:  # npTDMS raises ValueError/KeyError/... on a bad file
            raise ConfigError(f"{path}: not a TDMS file ({type(exc).__name__}: {exc})") from None
        all_ch = {f"{g.name}/{c.name}": c for g in self._file.groups() for c in g.channels()}
        if not all_ch:
            raise ConfigError(f"{path}: no channels in the TDMS file")
        chosen = []
        for want in channels or list(all_ch):
            hit = all_ch.get(want) or next((c for k, c in all_ch.items() if k.split("/", 1)[1] == want), None)
            if hit is None:
                raise ConfigError(f"{path}: no TDMS channel {want!r} (channels: {', '.join(all_ch)})")
            chosen.append(hit)
        self._channels = chosen
        lengths = {len(c) for c in chosen}
        if len(lengths) != 1:
            raise ConfigError(f"{path}: the chosen TDMS channels differ in length ({sorted(lengths)})")
        props = chosen[0].properties
        if rate is None:
            inc = props.get("wf_increment")
            rate = 1.0 / float(inc) if inc else None
        if not rate or rate <= 0:
            raise ConfigError(f"{path}: no wf_increment in the TDMS channel: give --rate HZ")
        if start_ns is None:
            st = props.get("wf_start_time")
            if st is None:
                raise ConfigError(f"{path}: no wf_start_time in the TDMS channel: give --start ISO8601")
            start_ns = int(np.datetime64(st, "ns").astype(np.int64))
        n = lengths.pop()
        if n == 0:
            raise ConfigError(f"{path}: the TDMS channels hold no samples")
        super().__init__([_safe_name(c.name, i) for i, c in enumerate(chosen)], float(rate), int(start_ns), n, "tdms")

    def blocks(self, n: int) -> Iterator[np.ndarray]:
        for lo in range(0, self.n_samples, n):
            hi = min(lo + n, self.n_samples)
            yield np.vstack([np.asarray(c[lo:hi], dtype=np.float64) for c in self._channels]) * self.scale


def _is_number(s: str) -> bool:
    try:
        return math.isfinite(float(s))
    except ValueError:
        return False


# ------------------------------------------------------------------------------ NMEA

def capture_lines(data: bytes, day0_ns: int, latency_s: float) -> tuple[list[RawLine], int]:
    """Lines of a capture with receive times from their epoch's GPS UTC (see module doc).
    A time-carrying sentence (RMC, GGA, GNS, GLL) with a new time of day opens an epoch; the
    other lines belong to the epoch open when they come. Returns (lines in order, fixes)."""
    from gps.fix import TIMED_TYPES, _field, _tod
    from gps.nmea import NmeaRejected, parse_sentence

    framer = LineFramer()
    lines = framer.feed(data) + framer.flush()
    asm = FixAssembler()
    fixes = []
    for line in lines:
        fixes.extend(asm.feed_line(line, 0))
    fixes.extend(asm.flush())
    day = day0_ns - day0_ns % 86_400_000_000_000
    by_tod: dict[float, list[int]] = {}
    n_timed = 0
    for fx in fixes:
        if fx.tod_s is None or fx.revision:  # a revision is the same epoch again
            continue
        utc = fx.utc_ns or day + int(round(fx.tod_s * 1e9))
        by_tod.setdefault(round(fx.tod_s, 3), []).append(utc)
        n_timed += 1
    out: list[RawLine] = []
    lat = int(round(latency_s * 1e9))
    cur_tod, cur_utc, within = None, None, 0
    for line in lines:
        tod = None
        try:
            msg = parse_sentence(line)
            typ = getattr(msg, "sentence_type", "")
            if typ in TIMED_TYPES:
                tod = _tod(_field(msg, 4 if typ == "GLL" else 0))
        except NmeaRejected:
            pass
        if tod is not None and round(tod, 3) != cur_tod:
            queue = by_tod.get(round(tod, 3))
            if queue:
                cur_tod, cur_utc, within = round(tod, 3), queue.pop(0), 0
        if cur_utc is None:
            continue  # before the first timed epoch: no time to give it
        out.append(RawLine(cur_utc + lat + within * 1000, line))
        within += 1
    return out, n_timed


# ------------------------------------------------------------------------------ replay source

class ReplaySource(SourceLifecycle):
    """AccelSource + GpsSource in one: replays the file and the capture in time order."""

    def __init__(self, accel: AccelFile, lines: list[RawLine], descriptors: tuple[ChannelDescriptor, ...]):
        self.accel, self.lines, self._channels = accel, lines, descriptors
        self._now = accel.start_ns
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    channels = property(lambda self: self._channels)
    sample_rate_hz = property(lambda self: self.accel.sample_rate_hz)

    @property
    def index_span(self) -> int:
        """Samples on the sample clock, the gaps' missing samples included."""
        return self.accel.n_samples + sum(g.lost_samples for g in self.accel.gaps)

    def open(self) -> None:
        pass

    def close(self) -> None:
        self.stop()

    def __enter__(self) -> ReplaySource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def clock(self) -> int:
        return self._now

    def describe(self):
        return {"model": "imported NMEA capture", "port": "file", "rate_hz": "",
                # No host clock saw these lines arrive: their receive times are derived (module doc).
                "receive_times": "assumed: epoch GPS UTC + gps.output_latency_s (imported capture, not measured)"}

    def gps_view(self):
        src = self

        class _Gps(SourceLifecycle):
            def describe(self):
                return src.describe()

            def start(self, sink):
                pass

            def stop(self):
                pass

            def close(self):
                pass

        return _Gps()

    def start(self, sink) -> None:
        self._thread = threading.Thread(target=self._run, args=(sink,), name="import-replay", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10)

    def _run(self, sink) -> None:
        try:
            fs = self.accel.sample_rate_hz
            n = max(1, int(round(fs * BLOCK_S)))
            gaps = list(self.accel.gaps)
            # Each run between gaps is timed from its own first sample (the time column's value).
            run_index, run_t0 = 0, self.accel.start_ns
            li, index, row = 0, 0, 0
            blocks = self.accel.blocks(n)
            nxt = next(blocks, None)
            while nxt is not None:
                block, nxt = nxt, next(blocks, None)
                if self._stop.is_set():
                    return
                m = block.shape[1]
                t_first = run_t0 + int(round((index - run_index) * 1e9 / fs))
                end_ns = run_t0 + int(round((index + m - run_index) * 1e9 / fs))
                # Before the last block, every remaining line (the fixes just after the last
                # sample still bracket it): the recorder stops at the last sample.
                last = nxt is None
                while li < len(self.lines) and (last or self.lines[li].receive_time_ns <= end_ns):
                    self._now = max(self._now, self.lines[li].receive_time_ns)
                    sink(self.lines[li])
                    li += 1
                self._now = max(self._now, end_ns)
                sink(AccelBlock(index, t_first, end_ns, fs, block.astype(np.float32)))
                index += m
                row += m
                if gaps and gaps[0].row == row - 1:
                    g = gaps.pop(0)
                    sink(SourceEvent("GAP", g.before_ns, f"the imported time column jumps by {g.seconds:.6f} s after line "
                                     f"{g.line - 1} ({g.lost_samples} samples at {fs:g} S/s missing; not interpolated)",
                                     index, g.lost_samples, "import"))
                    index += g.lost_samples
                    run_index, run_t0 = index, g.after_ns
        except Exception as exc:  # reported as data: the recorder ends the session cleanly
            log.error("import replay failed: %r", exc, exc_info=log.isEnabledFor(logging.DEBUG))  # traceback with --debug only
            sink(SourceEvent("ERROR", self._now, f"import failed: {exc}", source="daq"))


# ------------------------------------------------------------------------------ the command

@dataclasses.dataclass(frozen=True)
class ChainOptions:
    """The measurement chain of the imported channels, as given by the user (None: not given,
    then the configuration's channel if one was given, else unknown)."""

    sensor_model: str | None = None
    sensor_serial: str | None = None
    sensitivity_mv_per_ms2: float | None = None
    calibration_date: str | None = None
    range_ms2: float | None = None
    coupling: str | None = None
    ac_coupling_hz: float | None = None
    sensor_highpass_hz: float | None = None


@dataclasses.dataclass(frozen=True)
class ImportOptions:
    """What ``carbody import`` was asked (logger/import_cli.py builds it from the command line)."""

    accel: Path
    out: Path
    nmea: Path | None = None
    rate_hz: float | None = None
    start: str | None = None  # ISO 8601 UTC of the first sample
    channels: tuple[str, ...] = ()
    time_column: str | None = None
    units: str = "m/s^2"  # or "g"
    config: str | None = None  # a carbody TOML: session, channels' chains, gps.output_latency_s
    label: str | None = None
    route: str | None = None
    vehicle: str | None = None
    operator: str | None = None
    chain: ChainOptions = ChainOptions()
    # Per channel (name → value): where each sensor was and which way it pointed (the modal
    # analysis names modes from the phase between positions); otherwise --config's, else the
    # defaults (mid-carbody, vertical, +1).
    positions_m: Mapping[str, float] = dataclasses.field(default_factory=dict)
    axes: Mapping[str, str] = dataclasses.field(default_factory=dict)
    polarities: Mapping[str, int] = dataclasses.field(default_factory=dict)
    # "refuse" or "event": a gap in the time column carried as a GAP event; None: refuse, except in
    # carbody's own export (its gaps are the recording's GAP events, flagged after_gap): event.
    gaps: str | None = None
    anti_bending_bars: str = "unknown"  # fitted | none | unknown (session.anti_bending_bars)
    progress: bool = True

    def __post_init__(self) -> None:
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"--rate must be a finite number > 0 (samples per second), got {self.rate_hz:g}")
        if self.units not in ("m/s^2", "g"):
            raise ConfigError(f"--units must be m/s^2 or g, got {self.units!r}")
        if self.gaps not in (None, "refuse", "event"):
            raise ConfigError(f"--gaps must be refuse or event, got {self.gaps!r}")
        c = self.chain
        for name in ("sensitivity_mv_per_ms2", "range_ms2"):
            v = getattr(c, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"import: {name} must be > 0, got {v:g}")
        for name in ("ac_coupling_hz", "sensor_highpass_hz"):
            v = getattr(c, name)
            if v is not None and not (math.isfinite(v) and 0 <= v < 10):
                raise ConfigError(f"import: {name} must be a low-frequency corner in Hz (0 = none), got {v:g}")


def _placed(ch: ChannelConfig, opts: ImportOptions) -> ChannelConfig:
    """The channel with its position, axis and polarity as given per channel on the command line."""
    changes: dict = {}
    if ch.name in opts.positions_m:
        changes["position_m"] = float(opts.positions_m[ch.name])
    if ch.name in opts.axes:
        changes["axis"] = opts.axes[ch.name]
    if ch.name in opts.polarities:
        changes["polarity"] = int(opts.polarities[ch.name])
    return dataclasses.replace(ch, **changes)


def _check_placements(opts: ImportOptions, names: list[str]) -> None:
    for flag, given in (("--position", opts.positions_m), ("--axis", opts.axes), ("--polarity", opts.polarities)):
        for name in given:
            if name not in names:
                raise ConfigError(f"import {flag} {name}=…: no imported channel {name!r} (channels: {', '.join(names)})")
    for name, x in opts.positions_m.items():
        if not (math.isfinite(x) and abs(x) <= 50):
            raise ConfigError(f"import --position {name}={x:g}: not a position along a carbody (m from its centre)")
    for name, a in opts.axes.items():
        if a not in ("z", "y", "x"):
            raise ConfigError(f"import --axis {name}={a}: the axis is z (vertical), y (lateral) or x (longitudinal)")
    for name, p in opts.polarities.items():
        if p not in (1, -1):
            raise ConfigError(f"import --polarity {name}={p}: the polarity is +1 or -1")


def _channel(name: str, i: int, given: tuple[ChannelConfig, ...], chain: ChainOptions) -> ChannelConfig:
    """The imported channel's chain: the options, else the configuration's channel of that name
    (or at that position), else unknown — never the thesis's defaults."""
    base = next((c for c in given if c.name == name), given[i] if i < len(given) else None)
    unknown = ChannelConfig(name=name, physical_channel=f"imported/{name}", sensor_model="", sensor_serial="",
                            sensitivity_mv_per_ms2=0.0, calibration_date="", iepe_current_a=0.0, coupling="",
                            range_ms2=0.0, ac_coupling_hz=0.0, sensor_highpass_hz=0.0)
    ch = dataclasses.replace(base, name=name, physical_channel=f"imported/{name}") if base is not None else unknown
    changes = {k: v for k, v in dataclasses.asdict(chain).items() if v is not None}
    return dataclasses.replace(ch, **changes)


def import_session(opts: ImportOptions) -> dict[str, str]:
    from .recorder import Recorder

    path = Path(opts.accel)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    out = Path(opts.out)
    if out.exists():
        raise ConfigError(f"{out}: already exists; a session folder is never overwritten or appended to")
    given_cfg, config_bytes = load_config(opts.config) if opts.config else (None, b"")
    start_ns = parse_iso_utc(opts.start) if opts.start else None
    scale = G_N if opts.units == "g" else 1.0
    exported = None
    if path.suffix.lower() in (".tdms",):
        accel: AccelFile = TdmsAccel(path, list(opts.channels), opts.rate_hz, start_ns, scale)
    else:
        exported = carbody_export_channels(path)
        if exported is not None:  # carbody's own export: taken as it is (processing/export.py)
            if opts.units != "m/s^2":
                raise ConfigError(f"{path}: carbody's export is in m/s^2 (its *_ms2 columns): --units g does not apply")
            opts = dataclasses.replace(opts, time_column=opts.time_column or "utc_s",
                                       channels=tuple(opts.channels) or tuple(f"{c}_ms2" for c in exported),
                                       gaps=opts.gaps or "event")
            log.info("%s: carbody's own export: time column utc_s, channels %s", path, ", ".join(exported))
            if opts.nmea is None:
                log.warning("%s: its speed_kmh column is not imported (derived by the analysis, not measured): "
                            "give the recording's NMEA capture with --nmea for speed", path.name)
        if opts.time_column is None and opts.rate_hz is None:
            raise ConfigError(f"{path}: give --rate HZ and --start ISO8601, or --time-column NAME")
        accel = CsvAccel(path, list(opts.channels), opts.time_column, opts.rate_hz, start_ns, scale,
                         allow_gaps=opts.gaps == "event", progress=opts.progress)
        if exported is not None:  # the channels' own names, without the unit suffix
            accel.names = [n[:-len(EXPORT_UNIT_SUFFIX)] if n.endswith(EXPORT_UNIT_SUFFIX) else n for n in accel.names]
    latency = (given_cfg or RecordingConfig()).gps.output_latency_s
    lines: list[RawLine] = []
    lost = sum(g.lost_samples for g in accel.gaps)
    end_ns = accel.start_ns + int(round((accel.n_samples + lost) * 1e9 / accel.sample_rate_hz))
    if accel.gaps:
        end_ns = accel.gaps[-1].after_ns + int(round((accel.n_samples - 1 - accel.gaps[-1].row) * 1e9 / accel.sample_rate_hz))
    if opts.nmea:
        try:
            data = Path(opts.nmea).read_bytes()
        except OSError as exc:
            raise ConfigError(f"{opts.nmea}: cannot read ({exc.strerror or exc})") from None
        lines, n_fix = capture_lines(data, accel.start_ns, latency)
        if n_fix == 0:
            raise ConfigError(f"{opts.nmea}: no NMEA fix with a time in the capture")
        first, last = lines[0].receive_time_ns, lines[-1].receive_time_ns
        if last < accel.start_ns or first > end_ns:
            def iso(t: int) -> str:
                return dt.datetime.fromtimestamp(t / 1e9, dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")

            raise ConfigError(f"{opts.nmea}: the capture ({iso(first)} – {iso(last)} UTC) does not overlap the "
                              f"acceleration ({iso(accel.start_ns)} – {iso(end_ns)} UTC)")
        # Only the capture around the acceleration (a few seconds either side for interpolation).
        margin = 10_000_000_000
        lines = [ln for ln in lines if accel.start_ns - margin <= ln.receive_time_ns <= end_ns + margin]
    given_channels = given_cfg.channels if given_cfg is not None else ()
    _check_placements(opts, list(accel.names))
    chans = tuple(_placed(_channel(n, i, given_channels, opts.chain), opts) for i, n in enumerate(accel.names))
    base_session = given_cfg.session if given_cfg is not None else SessionConfig(route="", vehicle="")
    notes = f"imported from {path.name}" + (f" and {Path(opts.nmea).name}" if opts.nmea else "")
    session = dataclasses.replace(
        base_session, label=opts.label if opts.label is not None else (base_session.label or f"imported {path.name}"),
        route=opts.route if opts.route is not None else base_session.route,
        vehicle=opts.vehicle if opts.vehicle is not None else base_session.vehicle,
        operator=opts.operator if opts.operator is not None else base_session.operator,
        notes="; ".join(x for x in (base_session.notes if given_cfg is not None else "", notes) if x),
        anti_bending_bars=opts.anti_bending_bars if opts.anti_bending_bars != "unknown" or given_cfg is None
        else base_session.anti_bending_bars)
    cfg = RecordingConfig(
        session=session,
        daq=DaqConfig(device="imported", chassis_model="", module_model=f"imported ({accel.fmt})", sample_rate_hz=accel.sample_rate_hz,
                      block_seconds=BLOCK_S),
        channels=chans, gps=dataclasses.replace(GpsConfig(), model="", port="file" if opts.nmea else "", output_latency_s=latency))
    extra = {"imported_from": str(path.name), "source_format": accel.fmt}
    desc = tuple(ChannelDescriptor(name=c.name, physical_channel=c.physical_channel, sensor_model=c.sensor_model,
                                   sensor_serial=c.sensor_serial, sensitivity=c.sensitivity_mv_per_ms2,
                                   calibration_date=c.calibration_date, daq_module=f"imported ({accel.fmt})",
                                   coupling=c.coupling, ac_coupling_hz=c.ac_coupling_hz, sensor_highpass_hz=c.sensor_highpass_hz,
                                   requested_rate_hz=accel.sample_rate_hz, actual_rate_hz=accel.sample_rate_hz,
                                   position_m=c.position_m, axis=c.axis, polarity=c.polarity,
                                   extra={**extra, "range_ms2": f"{c.range_ms2:g}" if c.range_ms2 else "unknown"})
                 for c in chans)
    with ReplaySource(accel, lines, desc) as src:
        rec = Recorder(cfg, out, src, src.gps_view() if opts.nmea else None, clock=src.clock, config_bytes=config_bytes,
                       queue_maxsize=256, fsync_interval_s=5.0)
        # The session is named after its data's first sample (unique: a re-import is a new session).
        rec.session_id = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(accel.start_ns // 1_000_000_000)) + "-" + uuid.uuid4().hex[:6]
        result = rec.run(duration_s=src.index_span / accel.sample_rate_hz)
    closing: dict[str, str] = result.to_metadata()  # the typed closing record (logger/format.py)
    if closing.get("exit_status") == "fail":
        raise ConfigError(f"{out}: import ended early: {closing.get('reason')}")
    return closing
