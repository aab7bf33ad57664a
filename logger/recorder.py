"""The crash-safe recorder: sources → bounded queue → one writer thread → MCAP parts.

Sources hand items to a :class:`WriterQueue` from their own threads or driver callbacks;
:meth:`Recorder.run` is the single writer: it tags acceleration with the latest valid GPS speed,
encodes, writes, and finalises a chunk at least every ``recorder.flush_seconds`` of data (and of
wall time). The queue is bounded in seconds of acceleration (``recorder.queue_seconds``), so a
``kill -9`` or power cut loses at most ``flush_seconds`` plus what waits in the queue (shown on
the status line, normally next to nothing). When the queue is full a source that can hold back
waits (the NI source leaves the samples in the driver's buffer), one that cannot drops whole
blocks, each run of dropped blocks an ``OVERFLOW`` event with the exact range; GPS lines and
events are never dropped.

Lifecycle: every source is entered into one ``ExitStack`` before the pre-flight, so a refusal or
failure anywhere closes them all. Stop is request → drain → join: the queue stops blocking
(nothing a source hands over waits any more), the sources stop and join, and the writer writes
what they delivered. Faults are events in the recording; the recording goes on, or ends cleanly
with the reason (and its kind: ``Closing.failure``) in the closing record.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import datetime as dt
import json
import logging
import math
import os
import queue
import shutil
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from gps.events import SourceEvent
from gps.fix import FixAssembler
from gps.nmea import RawLine

from . import RecordingError
from . import format as fmt
from .config import RecordingConfig
from .marks import KeyMarks, MarkInbox, parse_mark_keys
from .sources import AccelBlock, AccelSource, ChannelDescriptor, managed

log = logging.getLogger(__name__)

def _software_version() -> str:
    try:
        from importlib.metadata import version

        return f"carbody {version('carbody')}"
    except Exception:  # running from a source tree that was never installed
        return "carbody (not installed)"


SOFTWARE_VERSION = _software_version()
#: Wall-clock seconds past a recording's planned duration before it gives up waiting for samples.
STALL_GRACE_S = 30.0
#: The same, while the acceleration source says it is recovering from a fault (``recovering``).
RECOVERY_GRACE_S = 0.5
#: How often (wall seconds) the free disk space is checked during a recording.
DISK_CHECK_INTERVAL_S = 5.0


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def _strings(mapping: Mapping[str, object]) -> dict[str, str]:
    return {str(k): v if isinstance(v, str) else json.dumps(v, default=str) for k, v in mapping.items()}


def _channel_scaling(ch: ChannelDescriptor) -> fmt.Scaling | None:
    """The code scaling a channel's descriptor records (None: its blocks are written as floats)."""
    try:
        return ch.scaling
    except ValueError as exc:
        log.warning("channel %s: its scaling is malformed (%s): its samples are written as float32", ch.name, exc)
        return None


class PartError(OSError):
    """A part could not be opened or written (disk or OS error): the recording ends cleanly."""


class WriterQueue:
    """The sink of every source: a queue bounded in seconds of acceleration.

    Implements the back-pressure interface of ``logger.sources``: :meth:`has_room`,
    :meth:`offer` (never blocks; False when full) and calling it (blocks while full: for a
    source that can hold back). GPS lines and events are always taken, bound or not (they are
    small and never dropped). :meth:`open_gate` ends all waiting: from then on nothing blocks
    (the recorder is stopping and drains what comes). Memory is bounded by ``seconds`` of samples
    of every channel plus one block.
    """

    def __init__(self, seconds: float, max_items: int = 0):
        self.seconds = float(seconds)
        self.max_items = max_items
        self._items: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._samples = 0  # queued samples per channel
        self._capacity = 0  # samples per channel (set by set_rate, once the source is open)
        self._rate = 0.0
        self._gate_open = False
        self.peak_samples = 0
        self.writer_thread: int | None = None  # the thread that drains (never blocked by a put)

    def set_rate(self, rate_hz: float) -> None:
        with self._cond:
            self._rate = float(rate_hz)
            self._capacity = max(1, int(round(self.seconds * self._rate)))

    @property
    def depth_s(self) -> float:
        return self._samples / self._rate if self._rate else 0.0

    @property
    def peak_s(self) -> float:
        return self.peak_samples / self._rate if self._rate else 0.0

    @staticmethod
    def _count(item) -> int:
        """Samples per channel of a block (a malformed block counts its last axis; the writer
        refuses it, the queue must not fail on it)."""
        shape = getattr(item.samples, "shape", ())
        return int(shape[-1]) if shape else 0

    def _fits(self, item) -> bool:
        if not isinstance(item, AccelBlock):
            return True
        if self._gate_open or self._capacity == 0:
            return True
        if self.max_items and len(self._items) >= self.max_items:
            return False
        return self._samples == 0 or self._samples + self._count(item) <= self._capacity

    def _append(self, item) -> None:
        self._items.append(item)
        if isinstance(item, AccelBlock):
            self._samples += self._count(item)
            self.peak_samples = max(self.peak_samples, self._samples)
        self._cond.notify_all()

    def has_room(self) -> bool:
        with self._cond:
            return self._gate_open or self._capacity == 0 or (
                self._samples < self._capacity and not (self.max_items and len(self._items) >= self.max_items))

    def offer(self, item) -> bool:
        with self._cond:
            if not self._fits(item):
                return False
            self._append(item)
            return True

    def __call__(self, item) -> None:
        with self._cond:
            # The writer itself never waits on its own queue (a source that delivers from
            # inside start() would deadlock it): its items are taken as they come.
            while threading.get_ident() != self.writer_thread and not self._fits(item):
                self._cond.wait(0.5)
            self._append(item)

    put = __call__

    def open_gate(self) -> None:
        with self._cond:
            self._gate_open = True
            self._cond.notify_all()

    def get(self, timeout: float | None = None):
        with self._cond:
            if not self._items and not self._cond.wait_for(lambda: bool(self._items), timeout):
                raise queue.Empty
            return self._take()

    def get_nowait(self):
        with self._cond:
            if not self._items:
                raise queue.Empty
            return self._take()

    def _take(self):
        item = self._items.popleft()
        if isinstance(item, AccelBlock):
            self._samples -= self._count(item)
        self._cond.notify_all()
        return item

    def qsize(self) -> int:
        return len(self._items)


@dataclass(frozen=True)
class TapFix:
    """A fix as a tap sees it (the recorder's view: valid, speed when measured, position)."""

    receive_time_ns: int
    valid: bool
    speed_mps: float | None
    lat: float | None
    lon: float | None


class RecordingTap(Protocol):
    """Something that watches a recording as it is written (the live view), injected from outside
    (``processing`` injects its Rerun live view; logger never imports processing).

    Every method is called from the writer thread and must return at once: a tap hands items to
    its own thread and drops what it cannot take. A tap that raises is switched off (one line in
    the log) and the recording goes on. ``close()`` returns its counters (``frames``, ``dropped``),
    which the recorder records in the closing record (and a WARNING event when frames were dropped).
    """

    def open(self, session: fmt.SessionStart, channels: tuple[ChannelDescriptor, ...]) -> None: ...

    def block(self, block: AccelBlock) -> None: ...

    def fix(self, fix: TapFix) -> None: ...

    def event(self, event: fmt.Event) -> None: ...

    def close(self) -> Mapping[str, int]: ...


class DiskBudget:
    """Free disk space during a recording, tracked from the bytes written (issue 23): the
    operating system's figure is read every :data:`DISK_CHECK_INTERVAL_S` and at once whenever
    the estimate (last figure − bytes written since) comes near ``stop_free_bytes``, so a fast
    fill cannot run the disk full between two polls. ``low()`` says when to stop: while what the
    part still needs to close (``reserve``: the chunk in memory, the summary) fits above
    ``stop_free_bytes``."""

    def __init__(self, path: Path, stop_free_bytes: int, usage: Callable[[Path], Any] | None = None):
        self.path = path
        self.stop_free_bytes = int(stop_free_bytes)
        self._usage = usage or (lambda p: shutil.disk_usage(p))
        self._free: int | None = None  # the last figure read
        self._written_at = 0  # bytes written when it was read
        self._polled = -math.inf
        self.polls = 0

    def _poll(self, written: int) -> int | None:
        self._polled = time.monotonic()
        try:
            free = int(self._usage(self.path).free)
        except OSError:
            return None
        self.polls += 1
        self._free, self._written_at = free, written
        return free

    def estimate(self, written: int) -> int | None:
        return None if self._free is None else self._free - (written - self._written_at)

    def low(self, written: int, reserve: int) -> str | None:
        est = self.estimate(written)
        due = time.monotonic() - self._polled >= DISK_CHECK_INTERVAL_S
        if due or est is None or est - reserve < self.stop_free_bytes:
            est = self._poll(written)
        if est is not None and est - reserve < self.stop_free_bytes:
            return (f"disk almost full: {max(est, 0) / 1e6:.0f} MB free (recorder.stop_free_bytes = "
                    f"{self.stop_free_bytes / 1e6:.0f} MB); the part is closed while it still can be")
        return None


def _number(value) -> float:
    """A recorded chain value as a positive number, 0.0 where it is unknown ("unknown", "", None)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return 0.0
    return x if math.isfinite(x) and x > 0 else 0.0


#: Seconds of samples per judgement of the running signal (carbody check's default length).
SIGNAL_WINDOW_S = 10.0


class SignalWatch:
    """Dead or saturated channels during a recording (issue 23): ``carbody check``'s test
    (:func:`logger.check.judge_signal`) on every :data:`SIGNAL_WINDOW_S` of each channel,
    not judged for ``settle_s`` after the start and after each SETTLING event (IEPE bias). A
    change of verdict is returned as (channel, verdict, text); ``ever`` keeps which channels
    were dead or saturated at some point, for the closing record."""

    def __init__(self, channels: Sequence[ChannelDescriptor], cfg: RecordingConfig, rate_hz: float):
        by_name = {c.name: c for c in cfg.channels}
        self.names = [c.name for c in channels]
        # (sensitivity mV/(m/s²), module, ±range m/s²), or None where the chain is unknown (an
        # imported file says "unknown"): such a channel is not judged, never guessed.
        self._judge: list[tuple[float, str, float] | None] = []
        for d in channels:
            c = by_name.get(d.name)
            sens = c.sensitivity_mv_per_ms2 if c is not None else _number(d.sensitivity)
            if not sens:
                self._judge.append(None)
                continue
            rng = _number(d.extra.get("range_ms2")) or (c.range_ms2 if c is not None else 0.0) or 5000.0 / sens
            self._judge.append((sens, d.daq_module, rng))
        self.rate = float(rate_hz)
        self.settle = int(round(cfg.daq.settle_seconds * self.rate))
        self.window = max(1, int(round(SIGNAL_WINDOW_S * self.rate)))
        self._skip_until = self.settle
        self.state = {n: "ok" for n in self.names}
        self.ever: dict[str, set[str]] = {n: set() for n in self.names}
        self._reset()

    def _reset(self) -> None:
        k = len(self.names)
        self._n, self._s, self._q, self._peak = 0, np.zeros(k), np.zeros(k), np.zeros(k)

    def settling(self, from_index: int) -> None:
        self._skip_until = from_index + self.settle
        self._reset()

    def feed(self, first_index: int, samples: np.ndarray) -> list[tuple[str, str, str]]:
        if first_index + samples.shape[1] <= self._skip_until:
            return []
        x = np.asarray(samples[:, max(0, self._skip_until - first_index):], dtype=np.float64)
        self._n += x.shape[1]
        self._s += x.sum(axis=1)
        self._q += (x * x).sum(axis=1)
        self._peak = np.maximum(self._peak, np.abs(x).max(axis=1, initial=0.0))
        if self._n < self.window:
            return []
        from .check import judge_signal

        mean = self._s / self._n
        rms = np.sqrt(np.maximum(self._q / self._n - mean * mean, 0.0))
        out = []
        for k, name in enumerate(self.names):
            if self._judge[k] is None:
                continue
            sens, module, rng = self._judge[k]
            j = judge_signal(float(rms[k]), float(self._peak[k]), sensitivity_mv_per_ms2=sens, daq_module=module, range_ms2=rng)
            if j.verdict != self.state[name]:
                out.append((name, j.verdict, j.text))
                self.state[name] = j.verdict
            if j.verdict != "ok":
                self.ever[name].add(j.verdict)
        self._reset()
        return out

    def warning(self) -> str:
        """For the status line: "" when every channel is fine."""
        bad = [f"{v.upper()} {n}" for n, v in self.state.items() if v != "ok"]
        return ", ".join(bad)

    def closing_keys(self) -> dict[str, str]:
        return {f"signal_{v}": ",".join(n for n in self.names if v in self.ever[n]) for v in ("dead", "saturated")}


#: zstd level of the parts' chunks. mcap 1.6's Writer has no level option and calls
#: ``zstandard.compress`` (level 3); :func:`_chunk_level` points its module at a compressor of
#: this level. Measured on 0.5-s chunks of codes (docs/recording-format.md): level 1 compresses
#: 4 × 50 kS/s of the fake's waveform 1.55× faster than level 3 for 4.6 % more bytes (2 % on the
#: simulated train at 2 kS/s). Any level is plain zstd for every reader.
CHUNK_ZSTD_LEVEL = 1


class _LevelledZstd:
    """``zstandard`` as mcap's writer module uses it, with ``compress`` at a fixed level."""

    def __init__(self, module, level: int):
        self._module = module
        self._compressor = module.ZstdCompressor(level=level)
        self.level = level

    def compress(self, data: bytes) -> bytes:
        return self._compressor.compress(data)

    def __getattr__(self, name: str):
        return getattr(self._module, name)


_CHUNK_LOCK = threading.Lock()


def _chunk_level(level: int = CHUNK_ZSTD_LEVEL) -> None:
    """Make mcap's writer compress chunks at ``level`` (idempotent; a later mcap that no longer
    calls ``zstandard.compress`` from its writer module keeps its own level: only slower)."""
    import mcap.writer as mw  # noqa: PLC0415

    with _CHUNK_LOCK:
        z = getattr(mw, "zstandard", None)
        if z is None or getattr(z, "level", None) == level:
            return
        # One compressor object is not thread-safe: parts written from several threads (never
        # in carbody: one writer thread) would need one each.
        mw.zstandard = _LevelledZstd(getattr(z, "_module", z), level)  # type: ignore[assignment]


class PartWriter:
    """One MCAP part. Created exclusively (never overwrites), metadata first, then messages.

    ``flush_due`` finalises the chunk in progress and fsyncs: the only data a crash can lose is
    the chunk still in memory.
    """

    def __init__(self, path: Path, topics: list[str], header: Mapping[str, Mapping[str, str]], config_bytes: bytes):
        self.path = path
        _chunk_level()
        self._file = open(path, "xb")  # "x": an existing part is never overwritten
        # The chunk size only bounds memory: chunks are normally closed by time (flush()).
        self._writer = Writer(self._file, chunk_size=8 * 1024 * 1024, compression=CompressionType.ZSTD)
        self._writer.start(profile=fmt.PROFILE, library=SOFTWARE_VERSION)
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        schema_ids: dict[str, int] = {}
        for topic in topics:
            cls = fmt.message_class(topic)
            name = cls.DESCRIPTOR.full_name
            if name not in schema_ids:
                schema_ids[name] = register_schema(self._writer, cls)
            cid = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema_ids[name])
            self._channel_ids[topic] = cid
            self._sequence[cid] = 0
        for name, data in header.items():
            self._writer.add_metadata(name, fmt.seal_metadata(name, data))
        if config_bytes:
            now = time.time_ns()
            self._writer.add_attachment(now, now, fmt.ATTACHMENT_CONFIG, "application/toml", config_bytes)
        self.bytes_written = 0
        self.chunks = 0
        self.sync()

    def write(self, topic: str, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
        cid = self._channel_ids[topic]
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._writer.add_message(cid, log_time=int(log_time_ns), data=data, publish_time=int(publish_time_ns), sequence=seq)
        self.bytes_written += len(data)

    def flush(self) -> None:
        """Finalise the chunk in progress and hand it to the OS (survives kill -9)."""
        self._chunks_indexed = len(getattr(self._writer, "_Writer__chunk_indices", ()))
        self._writer.flush()
        self.chunks += 1

    def chunk_on_disk(self) -> bool:
        """After a failed :meth:`flush`: whether the chunk it finalised is nevertheless whole in
        the file (the file reaches the end of that chunk's record, per the writer's chunk index)."""
        indexes = getattr(self._writer, "_Writer__chunk_indices", None)  # mcap's Writer keeps them privately
        if not indexes or len(indexes) <= getattr(self, "_chunks_indexed", len(indexes)):
            return False
        ci = indexes[-1]
        try:
            return os.fstat(self._file.fileno()).st_size >= ci.chunk_start_offset + ci.chunk_length
        except (OSError, ValueError):
            return False

    @property
    def file_bytes(self) -> int:
        """Bytes handed to the file so far (its position)."""
        try:
            return self._file.tell()
        except (OSError, ValueError):
            return 0

    def sync(self) -> None:
        """flush() and fsync (survives a power cut)."""
        self._writer.flush()
        os.fsync(self._file.fileno())

    def close(self, closing: Mapping[str, str]) -> None:
        try:
            self._writer.add_metadata(fmt.META_CLOSING, fmt.seal_metadata(fmt.META_CLOSING, closing))
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def abandon(self) -> None:
        """Close the file without a summary (after a write error): readers recover it."""
        try:
            self._file.close()
        except OSError:
            pass


@dataclass
class Counters:
    samples: dict[str, int] = field(default_factory=dict)
    lost_samples: int = 0
    gaps: int = 0
    overflows: int = 0
    nmea_lines: int = 0
    nmea_rejected: int = 0
    fixes: int = 0
    valid_fixes: int = 0
    events: int = 0
    marks: int = 0


def device_warning(shown: str, ev: SourceEvent) -> str:
    """The status line's device field after ``ev``: an acceleration source's WARNING (e.g. "cDAQ1Mod1
    is reserved" while a recovery waits for another task, NI-DAQmx -50103) stays until the
    device is back (DEVICE_REGAINED); the signal and GPS warnings have fields of their own."""
    if ev.kind == "WARNING" and ev.source not in ("signal", "gps"):
        return "DEVICE: " + ev.message.split(" (")[0].split(":")[0][:48]
    return "" if ev.kind == "DEVICE_REGAINED" else shown


@dataclass(frozen=True)
class Status:
    """What the live status line shows (see logger.cli)."""

    elapsed_s: float
    data_s: float
    samples: int
    sample_rate_hz: float
    lost_samples: int
    speed_kmh: float | None
    fix_valid: bool
    rms_1s: float | None
    part: str
    free_bytes: int
    queue_s: float = 0.0  # seconds of acceleration waiting for the writer
    queue_capacity_s: float = 0.0
    marks: int = 0
    overflows: int = 0
    live_dropped: int = 0
    signal_warning: str = ""  # "DEAD ch, SATURATED ch" while a channel is (SignalWatch)
    device_warning: str = ""  # "DEVICE: cDAQ1Mod1 is reserved" until the source is back


class Recorder:
    """Record one session from an acceleration source and an optional GPS source.

    ``clock`` gives host time in ns (simulated runs pass a simulated clock). The writer queue is
    bounded by ``cfg.recorder.queue_seconds`` of acceleration (``queue_maxsize`` adds a bound
    in items, 0 = none). ``fsync_interval_s`` limits fsyncs per wall second (0 = fsync at every
    chunk). ``taps`` watch the recording as it is written (:class:`RecordingTap`);
    ``mark_keys`` enables marker keys in the terminal (when stdin is one); ``marks_inbox``
    (default on) lets ``carbody mark`` reach the running recording.
    """

    def __init__(
        self,
        cfg: RecordingConfig,
        session_dir: str | Path,
        accel: AccelSource,
        gps=None,
        *,
        config_bytes: bytes = b"",
        clock: Callable[[], int] = time.time_ns,
        extra_metadata: Mapping[str, Mapping[str, str]] | None = None,
        queue_maxsize: int = 0,
        fsync_interval_s: float = 0.0,
        status: Callable[[Status], None] | None = None,
        status_interval_s: float = 1.0,
        warnings: tuple[str, ...] | list[str] = (),
        taps: Sequence[RecordingTap] = (),
        mark_keys: bool = False,
        marks_inbox: bool = True,
    ):
        self.cfg = cfg
        self.session_dir = Path(session_dir)
        self.accel = accel
        self.gps = gps
        self.config_bytes = config_bytes
        self.clock = clock
        self.extra_metadata = dict(extra_metadata or {})
        self.queue = WriterQueue(cfg.recorder.queue_seconds, max_items=queue_maxsize)
        self.fsync_interval_s = fsync_interval_s
        self.status = status
        self.status_interval_s = status_interval_s
        self.warnings = tuple(warnings)  # pre-flight doubts: printed and recorded once recording starts
        self.taps = list(taps)
        self.mark_keys = mark_keys
        self.marks_inbox = marks_inbox
        self.counters = Counters()
        self.session_id = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + uuid.uuid4().hex[:6]
        self._part: PartWriter | None = None
        self._part_index = -1
        self._channels: tuple[ChannelDescriptor, ...] = ()
        self._scalings: tuple[fmt.Scaling | None, ...] = ()
        self._rate = 0.0
        self._next_index = 0
        self._first_time_ns: int | None = None
        self._speed: tuple[float, int] | None = None  # (m/s, host receive time ns) of last valid fix
        self._fix_state = "none"  # none | valid | lost
        self._last_fix_ns: int | None = None
        self._gps_lost_ns: int | None = None  # when the fix was declared lost (None: not lost)
        self._gps_event_ns = 0  # time of the last GPS_LOST / GPS_REGAINED written
        self._assembler = FixAssembler()
        self._epoch_first: dict[float, int] = {}  # UTC time of day -> first receive time (ns)
        self._last_flush_index = 0
        self._last_flush_wall = 0.0
        self._last_fsync_wall = 0.0
        self._last_status_wall = 0.0
        self._disk: DiskBudget | None = None
        self._signal: SignalWatch | None = None  # dead / saturated channels (created with the first block)
        # The acceleration source's last WARNING while it is not back (e.g. the module reserved by
        # another task during a recovery, -50103): shown on the status line until DEVICE_REGAINED.
        self._device_warning = ""
        self._bytes_closed_parts = 0  # bytes of the parts closed by rotation
        self._durable = (0, 0)  # (next_sample_index, lost_samples) as of the last successful flush
        self._write_failed = False  # a write to the current part failed: it is not written to again
        self._rms_window: collections.deque[tuple[int, float]] = collections.deque()  # (samples, sum of squares), ≈ last 1 s
        self._now_ns = 0
        self._wall_start = 0.0
        self._inbox: MarkInbox | None = None
        self._no_more_parts = False
        self._tap_counts = {"frames": 0, "dropped": 0}

    # ----------------------------------------------------------------- pre-flight
    def preflight(self, duration_s: float | None) -> None:
        """Everything that can be refused is refused here, before anything is written. (The
        sources are closed by :meth:`run`'s exit stack whatever happens here.)"""
        out = self.session_dir
        if out.exists():
            raise RecordingError(f"{out}: already exists; a session folder is never overwritten or appended to")
        parent = out.parent if str(out.parent) else Path(".")
        probe = parent
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        if not os.access(probe, os.W_OK | os.X_OK):
            raise RecordingError(f"{out}: cannot create the session folder ({probe} is not writable)")
        self.accel.open()
        self._channels = tuple(self.accel.channels)
        self._scalings = tuple(_channel_scaling(ch) for ch in self._channels)
        self._rate = float(self.accel.sample_rate_hz)
        self.queue.set_rate(self._rate)
        free = shutil.disk_usage(probe).free
        # float32 samples, ~1/3 saved by zstd on noisy data at best: plan for the raw size.
        need = self.cfg.recorder.min_free_bytes
        if duration_s:
            need += int(duration_s * self._rate * 4 * len(self._channels) * 1.05)
        if free < need:
            raise RecordingError(
                f"{probe}: not enough free disk: {free / 1e6:.0f} MB free, {need / 1e6:.0f} MB needed "
                f"for {duration_s or 0:.0f} s at {self._rate:g} S/s × {len(self._channels)} channels"
            )

    # ----------------------------------------------------------------- main loop
    def run(self, duration_s: float | None = None, stop_event: threading.Event | None = None) -> fmt.Closing:
        """Record until ``duration_s`` of samples, ``stop_event``, or a fatal error.

        Returns the closing record (also written into the last part). Raises only for a refusal
        before anything is recorded (``RecordingError``, ``ConfigError`` of a source, an OS
        error creating the folder); every source is closed either way.
        """
        stop_event = stop_event or threading.Event()
        with contextlib.ExitStack() as stack:
            for src in dict.fromkeys(x for x in (self.accel, self.gps) if x is not None):
                stack.enter_context(managed(src))
            self.preflight(duration_s)
            self.session_dir.mkdir(parents=True)
            self._wall_start = time.monotonic()
            self._now_ns = self.clock()
            self._part = self._new_part(0)
            return self._record(duration_s, stop_event, stack)
        raise AssertionError("unreachable")  # pragma: no cover

    def _record(self, duration_s: float | None, stop_event: threading.Event, stack: contextlib.ExitStack) -> fmt.Closing:
        self._open_taps()
        self._event(SourceEvent("START", self._now_ns, f"session {self.session_id}", source="recorder"))
        for text in self.warnings:
            self._event(SourceEvent("WARNING", self._now_ns, text, source="preflight"))
        if self.gps is None:
            self._event(SourceEvent("GPS_MISSING", self._now_ns, "no GPS receiver configured: speed unknown", source="gps"))
        if self.marks_inbox:
            try:
                self._inbox = MarkInbox(self.session_dir)
                stack.callback(self._inbox.remove)
            except OSError as exc:
                log.warning("`carbody mark` cannot reach this recording: %s", exc.strerror or exc)
        status, reason, failure = "success", "duration reached" if duration_s else "stopped", ""
        started = []
        self.queue.writer_thread = threading.get_ident()
        try:
            if self.mark_keys:
                keys = KeyMarks(self.queue, parse_mark_keys(self.cfg.recorder.mark_keys), clock=self.clock)
                if keys.start():
                    stack.callback(keys.stop)
                    log.warning("%s", keys.help())
            for src in (self.gps, self.accel):
                if src is not None:
                    src.start(self.queue)
                    started.append(src)
            limit = None if duration_s is None else int(round(duration_s * self._rate))
            while True:
                if stop_event.is_set():
                    status, reason = "abort", "stopped by the user (signal)"
                    break
                if limit is not None and self._next_index >= limit:
                    break
                # A device gone for good must not keep a planned recording open forever. (A fast
                # simulation runs ahead of the wall clock, so this never stops one early.)
                # A source restarting after a fault (its server frozen, the device gone) cannot
                # deliver the rest in time: --duration ends the run at once, not 30 s later.
                grace = RECOVERY_GRACE_S if getattr(self.accel, "recovering", False) else STALL_GRACE_S
                if limit is not None and time.monotonic() - self._wall_start > duration_s + grace:
                    status, failure = "fail", "stalled"
                    reason = f"the planned {duration_s:g} s of samples did not arrive ({self._next_index / self._rate:.1f} s did)"
                    break
                try:
                    item = self.queue.get(timeout=0.2)
                except queue.Empty:
                    self._housekeeping()
                    continue
                fatal = self._handle(item)
                if fatal:
                    status, reason, failure = "fail", fatal, "source"
                    break
                self._housekeeping()
                low = self._disk_low()
                if low:
                    status, reason, failure = "fail", low, "disk"
                    break
        except OSError as exc:
            status, failure = "fail", "disk"
            reason = str(exc) if isinstance(exc, PartError) else f"disk/OS error: write failed: {exc.strerror or exc}"
            # A write failed: the part's file may end in a partial chunk. Nothing more is
            # written to it (a closing after that would claim what is not there); it is left
            # for recovery with what the last successful flush put on disk.
            self._write_failed = not isinstance(exc, PartError)
            log.error("recording failed: %s", reason)
        except Exception as exc:  # never crash in the field: end the part cleanly, say why
            status, failure = "fail", "internal"
            reason = f"internal error: {type(exc).__name__}: {exc}"
            log.error("recording failed: %r", exc, exc_info=log.isEnabledFor(logging.DEBUG))  # traceback with --debug only
        finally:
            self._stop_sources(started)
            if self._part is not None and not self._write_failed:
                self._drain()
        return self._finish(status, reason, failure)

    def _stop_sources(self, started: list) -> None:
        """Request → drain → join: first nothing may block on the queue any more (a producer
        waiting for room goes on at once), then each source stops and joins its threads; what
        they delivered meanwhile stays in the queue for :meth:`_drain`."""
        for src in started:
            request = getattr(src, "request_stop", None)
            if request is not None:
                try:
                    request()
                except Exception as exc:  # noqa: BLE001
                    log.warning("stopping %s failed: %s", type(src).__name__, exc)
        self.queue.open_gate()
        for src in reversed(started):
            try:
                src.stop()
            except Exception as exc:  # a source that fails to stop must not lose the part
                log.warning("stopping %s failed: %s", type(src).__name__, exc)

    def _drain(self) -> None:
        """Write what the sources delivered before they stopped: received data is never dropped."""
        while True:
            try:
                item = self.queue.get_nowait()
            except queue.Empty:
                return
            try:
                self._handle(item)
            except OSError:
                return
            except Exception as exc:  # noqa: BLE001 - a bad item must not lose the rest
                log.warning("not written while stopping: %s", exc)

    # ----------------------------------------------------------------- taps (live view)
    def _open_taps(self) -> None:
        session = fmt.SessionStart.from_metadata(self._header(self._part_index)[fmt.META_SESSION])
        for tap in list(self.taps):
            self._tap_call(tap, "open", session, self._channels)

    def _tap_call(self, tap, method: str, *args) -> None:
        try:
            getattr(tap, method)(*args)
        except Exception as exc:  # noqa: BLE001 - a viewer closed by the user must not end the recording
            log.warning("live view off: %s: %s", type(exc).__name__, exc, exc_info=log.isEnabledFor(logging.DEBUG))
            self.taps.remove(tap)
            self._close_tap(tap)

    def _close_tap(self, tap) -> None:
        try:
            counts = dict(tap.close() or {})
        except Exception as exc:  # noqa: BLE001
            log.warning("closing the live view: %s", exc)
            return
        for k in ("frames", "dropped"):
            self._tap_counts[k] += int(counts.get(k, 0))

    def _close_taps(self) -> None:
        for tap in self.taps:
            self._close_tap(tap)
        self.taps = []
        c = self._tap_counts
        if c["dropped"]:
            self._event(SourceEvent("WARNING", self._now_ns, f"live view dropped {c['dropped']} of {c['frames']} frames "
                                    "under load (the view only; the recording is complete)", source="live-view"))

    # ----------------------------------------------------------------- items
    def _handle(self, item) -> str | None:
        if isinstance(item, AccelBlock):
            self._on_block(item)
        elif isinstance(item, RawLine):
            self._on_line(item)
        elif isinstance(item, SourceEvent):
            if item.kind == "SETTLING" and self._signal is not None:
                self._signal.settling(self._next_index)
            self._event(item)
            # An acquisition error ends the recording (the part is closed, the reason kept); a
            # GPS error does not: acceleration goes on, without speed.
            if item.kind == "ERROR" and item.source != "gps":
                return item.message or "source error"
        else:
            log.warning("ignoring unknown item %r", type(item).__name__)
        return None

    def _on_block(self, b: AccelBlock) -> None:
        shape = getattr(b.samples, "shape", ())
        if len(shape) != 2 or shape[0] != len(self._channels):
            # A source bug: refuse the block whole rather than write part of it.
            raise ValueError(f"malformed block at sample {b.first_sample_index}: samples of shape {shape}, "
                             f"expected ({len(self._channels)}, n)")
        self._now_ns = max(self._now_ns, b.arrival_time_ns)
        if self._first_time_ns is None:
            self._first_time_ns = b.first_sample_time_ns
        if b.first_sample_index > self._next_index:
            # The source did not announce this gap (or announced less): record it exactly.
            lost = b.first_sample_index - self._next_index
            self._event(SourceEvent("GAP", b.arrival_time_ns, "samples missing between blocks", self._next_index, lost, "recorder"))
        elif b.first_sample_index < self._next_index:
            self._event(SourceEvent("WARNING", b.arrival_time_ns, f"block index {b.first_sample_index} repeats samples before {self._next_index}", source="recorder"))
        data_s = b.first_sample_index / self._rate
        failed = None
        if not self._no_more_parts and data_s >= (self._part_index + 1) * self.cfg.recorder.part_minutes * 60.0:
            try:
                self._rotate(b.arrival_time_ns)
            except PartError as exc:
                # No next part: this block (and what is drained after it) still goes into the
                # current part, which is then closed as `fail` with the reason.
                self._no_more_parts, failed = True, exc
        self._check_gps_timeout(b.first_sample_time_ns)
        valid, speed, age = False, 0.0, 0.0
        if self._speed is not None:
            age = (b.first_sample_time_ns - self._speed[1]) / 1e9
            if abs(age) <= self.cfg.gps.max_speed_age_s:
                valid, speed = True, self._speed[0]
        codes = b.codes if b.codes is not None and b.scaling is not None else None
        payloads = fmt.pack_codes_rows(codes) if codes is not None else None
        for i, ch in enumerate(self._channels):
            # The converter's codes when the block's scaling is the one this part records for
            # the channel (format 2.0), else the float samples (a source without codes, or a
            # scaling that changed since the part began, e.g. another module after a recovery).
            own = codes is not None and self._scalings[i] is not None and b.scaling[i] == self._scalings[i]
            data = fmt.encode_accel_block(
                first_sample_time_ns=b.first_sample_time_ns,
                first_sample_index=b.first_sample_index,
                sample_rate_hz=b.sample_rate_hz,
                samples=None if own else b.samples[i],
                codes_payload=payloads[i] if own else None,
                speed_valid=valid,
                speed_mps=speed,
                speed_age_s=age,
            )
            self._part.write(fmt.accel_topic(ch.name), b.arrival_time_ns, b.first_sample_time_ns, data)
            self.counters.samples[ch.name] = self.counters.samples.get(ch.name, 0) + b.n_samples
        self._next_index = max(self._next_index, b.first_sample_index + b.n_samples)
        self._watch_signal(b)
        for tap in list(self.taps):
            self._tap_call(tap, "block", b)
        if failed is not None:
            raise failed
        # Running 1-s r.m.s. of the first channel for the status line. A ufunc sum, not np.dot:
        # BLAS (OpenBLAS) runs a dot of >~10^4 elements on worker threads that then spin, which
        # cost ~40 % of a core at 0.25-s blocks of 50 kS/s (benchmarks/bench_paced_cpu.py).
        first = b.samples[0].astype(np.float64)
        self._rms_window.append((b.n_samples, float(np.sum(first * first))))
        while sum(n for n, _ in self._rms_window) - self._rms_window[0][0] >= self._rate:
            self._rms_window.popleft()

    def _on_line(self, line: RawLine) -> None:
        self._now_ns = max(self._now_ns, line.receive_time_ns)
        self.counters.nmea_lines += 1
        # Every line goes to the assembler, rejected ones too: a broken RMC must stop the next
        # VTG being credited to the wrong epoch. Its verdict says whether the line was accepted.
        fixes = self._assembler.feed_line(line.data, line.receive_time_ns)
        reason = self._assembler.last_rejection or ""
        if reason:
            self.counters.nmea_rejected += 1
        else:
            self._note_epoch_time(self._assembler.last_sentence, line.receive_time_ns)
        msg = fmt.NmeaSentence(receive_time_ns=line.receive_time_ns, raw=line.data, accepted=not reason, reject_reason=reason)
        self._part.write(fmt.TOPIC_NMEA, line.receive_time_ns, line.receive_time_ns, msg.SerializeToString())
        for fix in fixes:
            self._on_fix(fix)

    def _note_epoch_time(self, sentence, receive_time_ns: int) -> None:
        """Remember when the first time-carrying sentence of each epoch arrived: the best
        host-clock reading of the epoch (later sentences queue behind it on the wire)."""
        ts = getattr(sentence, "timestamp", None) if getattr(sentence, "sentence_type", "") in ("RMC", "GGA", "GNS", "GLL") else None
        if isinstance(ts, dt.time):
            tod = round(ts.hour * 3600 + ts.minute * 60 + ts.second + ts.microsecond / 1e6, 3)
            self._epoch_first.setdefault(tod, receive_time_ns)
            if len(self._epoch_first) > 64:
                self._epoch_first.pop(next(iter(self._epoch_first)))

    def _on_fix(self, fix) -> None:
        self.counters.fixes += 1
        t = fix.receive_time_ns
        gps_ns = fix.utc_ns or 0
        speed_known = fix.valid and fix.speed_mps is not None
        vel = fmt.GpsVelocity(
            gps_time_ns=gps_ns,
            receive_time_ns=t,
            valid=bool(fix.valid),
            speed_known=speed_known,
            speed_mps=float(fix.speed_mps) if speed_known else 0.0,
            course_known=fix.course_deg is not None,
            course_deg=float(fix.course_deg or 0.0),
            source=fix.source if speed_known else "",
            quality=int(fix.quality or 0),
            satellites=int(fix.satellites or 0),
            hdop=float(fix.hdop or 0.0),
            epoch_receive_time_ns=self._epoch_first.get(round(fix.tod_s, 3), t) if getattr(fix, "tod_s", None) is not None else t,
        )
        publish = gps_ns or t
        self._part.write(fmt.TOPIC_VELOCITY, t, publish, vel.SerializeToString())
        if fix.valid and fix.lat is not None and fix.lon is not None:
            loc = fmt.location_fix(gps_time_ns=publish, lat=fix.lat, lon=fix.lon, alt_m=fix.alt_m, hdop=fix.hdop)
            self._part.write(fmt.TOPIC_FIX, t, publish, loc.SerializeToString())
        if self.taps:
            tf = TapFix(t, bool(fix.valid), float(fix.speed_mps) if speed_known else None,
                        fix.lat if fix.valid else None, fix.lon if fix.valid else None)
            for tap in list(self.taps):
                self._tap_call(tap, "fix", tf)
        if fix.valid:
            self.counters.valid_fixes += 1
        if self._gps_lost_ns is not None and t < self._gps_lost_ns:
            # Received before the loss was declared (an epoch completed late): recorded above,
            # but it neither regains the fix nor feeds the live speed tag.
            return
        if fix.valid:
            self._last_fix_ns = t
            if speed_known:
                self._speed = (float(fix.speed_mps), t)
            if self._fix_state == "lost":
                self._gps_event("GPS_REGAINED", t, f"fix regained ({fix.satellites or 0} satellites)")
            self._fix_state = "valid"
        elif self._fix_state == "valid":
            self._fix_state = "lost"
            self._gps_event("GPS_LOST", t, "receiver reports no fix")

    def _gps_event(self, kind: str, t: int, message: str) -> None:
        """A GPS state event, its time never before the previous one's (events in time order)."""
        t = max(t, self._gps_lost_ns or 0, self._gps_event_ns)
        self._gps_event_ns = t
        self._gps_lost_ns = t if kind == "GPS_LOST" else None
        self._event(SourceEvent(kind, t, message, source="gps"))

    def _check_gps_timeout(self, now_ns: int) -> None:
        if self._fix_state == "valid" and self._last_fix_ns is not None:
            if (now_ns - self._last_fix_ns) / 1e9 > self.cfg.gps.max_speed_age_s:
                self._fix_state = "lost"
                self._gps_event("GPS_LOST", now_ns, f"no valid fix for more than {self.cfg.gps.max_speed_age_s:g} s")

    def _event(self, ev: SourceEvent) -> None:
        self.counters.events += 1
        if ev.kind in ("GAP", "OVERFLOW"):
            # Both are exact losses of samples on every channel: a GAP lost by the source, an
            # OVERFLOW dropped at this recorder's full queue (its range: sample_index, lost_samples).
            if ev.kind == "GAP":
                self.counters.gaps += 1
            else:
                self.counters.overflows += 1
            self.counters.lost_samples += ev.lost_samples
            if ev.sample_index == self._next_index:
                self._next_index += ev.lost_samples
        elif ev.kind == "MARK":
            self.counters.marks += 1
        self._device_warning = device_warning(self._device_warning, ev)
        doc = fmt.Event.from_source(ev)
        if ev.kind in ("GAP", "OVERFLOW", "DEVICE_LOST", "ERROR", "GPS_MISSING", "WARNING"):
            log.warning("%s", ev.message if ev.kind == "WARNING" else f"{ev.kind}: {ev.message}")
        self._part.write(fmt.TOPIC_EVENT, ev.time_ns, ev.time_ns, doc.to_proto().SerializeToString())
        for tap in list(self.taps):
            self._tap_call(tap, "event", doc)

    # ----------------------------------------------------------------- parts
    def _header(self, part_index: int) -> dict[str, dict[str, str]]:
        cfg = self.cfg
        session = fmt.SessionStart(
            session_id=self.session_id,
            part_index=part_index,
            format_version=fmt.FORMAT_VERSION,
            software_version=SOFTWARE_VERSION,
            label=cfg.session.label,
            route=cfg.session.route,
            vehicle=cfg.session.vehicle,
            operator=cfg.session.operator,
            notes=cfg.session.notes,
            host=socket.gethostname(),
            sample_rate_hz=self._rate,
            channels=tuple(c.name for c in self._channels),
            config_json=json.dumps(cfg.to_dict(), ensure_ascii=False),
        )
        header = {fmt.META_SESSION: session.to_metadata()}
        for ch in self._channels:
            header[fmt.META_CHANNEL_PREFIX + ch.name] = fmt.ChannelChain.from_descriptor(ch, fmt.accel_topic(ch.name)).to_metadata()
        receiver = fmt.GpsReceiver(model=cfg.gps.model, port=cfg.gps.port, baud=cfg.gps.baud, rate_hz=cfg.gps.rate_hz,
                                   max_speed_age_s=cfg.gps.max_speed_age_s, present=self.gps is not None,
                                   extra=_strings(self.gps.describe()) if self.gps is not None else {})
        gps_meta = receiver.to_metadata()
        if self.gps is not None:
            gps_meta.update(_strings(self.gps.describe()))  # the receiver's own words win
        header[fmt.META_GPS] = gps_meta
        for name, data in self.extra_metadata.items():
            header[name] = _strings(data)
        return header

    def _new_part(self, index: int) -> PartWriter:
        path = self.session_dir / fmt.PART_PATTERN.format(index=index)
        topics = [fmt.accel_topic(c.name) for c in self._channels] + [fmt.TOPIC_NMEA, fmt.TOPIC_FIX, fmt.TOPIC_VELOCITY, fmt.TOPIC_EVENT]
        part = PartWriter(path, topics, self._header(index), self.config_bytes)
        self._part_index = index
        self._last_flush_wall = self._last_fsync_wall = time.monotonic()
        log.info("recording to %s", path)
        return part

    def _closing(self, status: str, reason: str, failure: str = "") -> fmt.Closing:
        c = self.counters
        extra: dict[str, str] = {}
        # The GPS parser's own counters (every kind of rejected input, sentence types, ...).
        extra.update({f"nmea_{k}": str(v) for k, v in sorted(self._assembler.counters.items())
                      if k.startswith(("rejected_", "type_", "speed_")) or k in ("after_emit", "duplicates", "unattributed")})
        report = getattr(self.accel, "clock_report", None)
        if callable(report):
            try:
                extra.update({f"clock_{k}": str(v) for k, v in report().items()})
            except Exception as exc:  # noqa: BLE001 - the closing record must be written anyway
                log.warning("clock report: %s", exc)
        if self._signal is not None:
            extra.update(self._signal.closing_keys())
        return fmt.Closing(
            exit_status=status, reason=reason, failure=failure, session_id=self.session_id,
            part_index=self._part_index, parts=self._part_index + 1, first_sample_time_ns=self._first_time_ns or 0,
            samples_per_channel=self._next_index - c.lost_samples, next_sample_index=self._next_index,
            lost_samples=c.lost_samples, gaps=c.gaps, overflows=c.overflows, nmea_lines=c.nmea_lines,
            nmea_rejected=c.nmea_rejected, fixes=c.fixes, valid_fixes=c.valid_fixes, events=c.events, marks=c.marks,
            end_time_ns=self._now_ns, queue_seconds=self.queue.seconds, queue_peak_s=round(self.queue.peak_s, 3),
            live_view_frames=self._tap_counts["frames"], live_view_dropped=self._tap_counts["dropped"], extra=extra)

    #: Wall seconds between the two attempts to open the next part at a rotation.
    ROTATION_RETRY_S = 0.5

    def _rotate(self, t_ns: int) -> None:
        """Open the next part, then close this one as ``continued``. The next part is opened
        first, so a failure leaves this one open: it is tried once more, and if it still
        cannot be opened the recording ends with this part closed as ``fail`` with the reason
        (never ``continued`` with nothing after it)."""
        index = self._part_index + 1
        name = fmt.PART_PATTERN.format(index=index)
        try:
            new = self._new_part(index)
        except OSError as first:
            log.warning("cannot open %s (%s): trying once more", name, first.strerror or first)
            time.sleep(self.ROTATION_RETRY_S)
            try:
                new = self._new_part(index)
            except OSError as exc:
                self._part_index = index - 1
                raise PartError(f"disk/OS error: cannot open the next part {name}: {exc.strerror or exc}") from None
        old = self._part
        self._part_index = index - 1
        self._event(SourceEvent("ROTATION", t_ns, f"continues in part {index:04d}", source="recorder"))
        try:
            old.close(self._closing("continued", "rotation").to_metadata())
            self._durable = (self._next_index, self.counters.lost_samples)
        except OSError as exc:
            old.abandon()  # readable by recovery; the session goes on in the new part
            log.error("could not close %s: %s", old.path, exc.strerror or exc)
        self._bytes_closed_parts += _size(old.path)
        self._part, self._part_index = new, index
        self._event(SourceEvent("ROTATION", t_ns, f"continued from part {index - 1:04d}", source="recorder"))

    def _poll_marks(self, force: bool = False) -> None:
        if self._inbox is None:
            return
        events = self._inbox.poll(force)
        for ev in events:
            self._event(ev)
        if events:
            self._flush_part()  # a mark is on disk before `carbody mark` says so
            self._inbox.acknowledge()

    def _housekeeping(self) -> None:
        self._poll_marks()
        wall = time.monotonic()
        flush_s = self.cfg.recorder.flush_seconds
        data_due = (self._next_index - self._last_flush_index) >= flush_s * self._rate
        if data_due or wall - self._last_flush_wall >= flush_s:
            self._flush_part()
            self._last_flush_index = self._next_index
            self._last_flush_wall = wall
            if wall - self._last_fsync_wall >= self.fsync_interval_s:
                os.fsync(self._part._file.fileno())
                self._last_fsync_wall = wall
        if self.status is not None and wall - self._last_status_wall >= self.status_interval_s:
            self._last_status_wall = wall
            self.status(self._status(wall))

    def _disk_low(self) -> str | None:
        """After every item: a nearly full disk ends the recording while the part can still be
        closed properly (:class:`DiskBudget`: tracked from the bytes written)."""
        if self._disk is None:
            self._disk = DiskBudget(self.session_dir, self.cfg.recorder.stop_free_bytes)
        return self._disk.low(self._bytes_written(), self._close_reserve())

    def _bytes_written(self) -> int:
        return self._bytes_closed_parts + (self._part.file_bytes if self._part is not None else 0)

    def _close_reserve(self) -> int:
        """Bytes the current part may still need to close: the data not yet written (the chunk
        in memory, at most about two flush intervals, and the queue) and its summary (chunk and
        message indexes, ~64 bytes per channel and chunk) and closing record."""
        per_s = self._rate * max(len(self._channels), 1) * 4
        pending = per_s * (2 * self.cfg.recorder.flush_seconds + self.queue.depth_s)
        chunks = self._part.chunks if self._part is not None else 0
        return int(pending + 64 * (len(self._channels) + 4) * (chunks + 1) + 65_536)

    def _watch_signal(self, b: AccelBlock) -> None:
        if self._signal is None:
            self._signal = SignalWatch(self._channels, self.cfg, self._rate)
        for name, verdict, text in self._signal.feed(b.first_sample_index, b.samples):
            what = {"dead": "dead", "saturated": "saturated"}.get(verdict, "signal back")
            self._event(SourceEvent("WARNING", b.arrival_time_ns, f"channel {name} {what}: {text}", source="signal"))

    def _flush_part(self) -> None:
        """Flush the current part; what was counted until now is then on disk (the closing
        summary says what is on disk, not what was queued)."""
        try:
            self._part.flush()
        except OSError:
            # The chunk may be whole on disk although a later write of the flush failed (its
            # message index, the stream's buffer): then its samples are on disk (recovery reads it).
            if self._part.chunk_on_disk():
                self._durable = (self._next_index, self.counters.lost_samples)
            raise
        self._durable = (self._next_index, self.counters.lost_samples)

    def _rms_1s(self) -> float | None:
        n = sum(k for k, _ in self._rms_window)
        return float(np.sqrt(sum(q for _, q in self._rms_window) / n)) if n else None

    def _status(self, wall: float) -> Status:
        speed = self._speed[0] * 3.6 if self._speed is not None and self._fix_state == "valid" else None
        try:
            free = shutil.disk_usage(self.session_dir).free
        except OSError:
            free = -1
        return Status(
            elapsed_s=wall - self._wall_start,
            data_s=self._next_index / self._rate if self._rate else 0.0,
            samples=self._next_index - self.counters.lost_samples,
            sample_rate_hz=self._rate,
            lost_samples=self.counters.lost_samples,
            speed_kmh=speed,
            fix_valid=self._fix_state == "valid",
            rms_1s=self._rms_1s(),
            part=self._part.path.name if self._part else "",
            free_bytes=free,
            queue_s=self.queue.depth_s,
            queue_capacity_s=self.queue.seconds,
            marks=self.counters.marks,
            overflows=self.counters.overflows,
            live_dropped=self._live_dropped(),
            signal_warning=self._signal.warning() if self._signal is not None else "",
            device_warning=self._device_warning,
        )

    def _on_disk(self, closing: fmt.Closing) -> fmt.Closing:
        """The closing figures of a part that could not be closed: what its last successful
        flush put on disk (what a reader recovers), not what was counted or queued after it."""
        index, lost = self._durable
        if (index, lost) == (closing.next_sample_index, closing.lost_samples):
            return closing
        log.warning("%d samples per channel counted after the last successful write are not on disk",
                    closing.next_sample_index - index)
        return dataclasses.replace(closing, samples_per_channel=index - lost, next_sample_index=index, lost_samples=lost,
                                   extra={**closing.extra, "samples_not_written": str(closing.next_sample_index - index)})

    def _live_dropped(self) -> int:
        return self._tap_counts["dropped"] + sum(int(getattr(t, "dropped", 0) or 0) for t in self.taps)

    def _finish(self, status: str, reason: str, failure: str = "") -> fmt.Closing:
        if self._part is not None and self._write_failed:
            self._close_taps()
            self._part.abandon()
            self._part = None
            return self._on_disk(self._closing(status, reason, failure))
        if self._part is not None:
            try:
                for fix in self._assembler.flush():
                    self._on_fix(fix)
                self._poll_marks(force=True)
                self._close_taps()
            except OSError as exc:
                if status != "fail":
                    status, failure = "fail", "disk"
                    reason = f"disk/OS error: write failed: {exc.strerror or exc}"
        else:
            self._close_taps()
        closing = self._closing(status, reason, failure)
        if self._part is not None:
            try:
                self._event(SourceEvent("STOP", self._now_ns, f"{status}: {reason}", source="recorder"))
                self._part.close(closing.to_metadata())
            except OSError as exc:
                # Disk full while closing: the part stays readable by recovery.
                log.error("could not close %s: %s", self._part.path, exc)
                self._part.abandon()
                closing = self._on_disk(dataclasses.replace(closing, exit_status="fail", failure=closing.failure or "disk",
                                                            reason=f"{reason}; closing failed: {exc.strerror or exc}"))
            except Exception as exc:  # noqa: BLE001 - the file is closed whatever happens
                log.error("could not close %s: %r", self._part.path, exc, exc_info=log.isEnabledFor(logging.DEBUG))
                self._part.abandon()
                closing = dataclasses.replace(closing, exit_status="fail", failure="internal",
                                              reason=f"{reason}; closing failed: {type(exc).__name__}: {exc}")
            self._part = None
        return closing
