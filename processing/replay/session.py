"""``carbody replay``: a recording in Rerun — acceleration, 1-s r.m.s., speed, the train on a
map, the analysis's sequences and a spectrogram, and the logger's events, on shared timelines.

The replay's Rerun logging and its command; the only replay module that imports ``rerun``
(lazily, inside functions, so the rest of ``processing`` works without it). Its other jobs are
modules of their own: the filters (processing/replay/filters.py), the time base
(processing/replay/timebase.py) and the viewer control (processing/replay/viewer.py).

Everything is logged in bulk with ``rr.send_columns``; the acceleration is streamed block by
block and sent in batches of ``batch_s`` seconds, so memory does not grow with the length of
the recording.

Timelines (docs/replay.md):

- ``gps_time`` (timestamp): GPS UTC. GPS data carry their own UTC; samples and events are on the
  host clock and are mapped with the one offset the analysis uses (processing/speed.py). A
  recording without a valid fix has no mapping: the host clock is used and /about says so.
- ``distance_m`` (sequence, whole metres): distance along the route, the cumulative great-circle
  length of the /gps/fix positions, interpolated in time between fixes (held at 0 before the
  first fix and at the total after the last). Left out when the recording has no position.
- ``sample_index`` (sequence): the sample clock of the acceleration (on /accel and /rms_1s).

Acceleration above ``full_rate_limit_hz`` is decimated by the smallest integer factor q that
brings it to the limit or below, through a linear-phase Kaiser-window FIR low-pass (stop band at
the new Nyquist frequency, pass band to 0.8 of it, designed for 60 dB attenuation), evaluated polyphase
(scipy ``upfirdn``) at every q-th sample; its delay is compensated exactly, so a decimated point
sits at the time of its centre sample. The 1-s r.m.s. is always computed from the full-rate
samples.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from gps.route import haversine_m  # noqa: F401  (re-exported: the one great-circle distance)
from logger.reader import BlockRecord, Recording

from processing import ProcessingError  # noqa: F401
from processing.speed import latest_per_epoch
from processing.replay.filters import FirDecimator, WindowRms, anti_alias_taps, decimation_factor, psd_db  # noqa: F401
from processing.replay.timebase import (TIMELINE_DISTANCE, TIMELINE_SAMPLE, TIMELINE_UTC, RouteClock,  # noqa: F401
                          clock_offset_ns, cumulative_distance_m, route_clock)
from processing.replay.timebase import indexes as _indexes
from processing.replay.viewer import ReplayError, default_rrd_path, has_display, rerun_executable, viewer_binary  # noqa: F401

log = logging.getLogger(__name__)


EVENT_LEVELS = {"GAP": "WARN", "OVERFLOW": "WARN", "GPS_LOST": "WARN", "GPS_MISSING": "WARN", "DEVICE_LOST": "WARN",
                "RECONNECT": "WARN", "WARNING": "WARN", "ERROR": "ERROR"}  # everything else INFO


@dataclass(frozen=True)
class ReplayConfig:
    channel: str = ""  # the analysed channel (sequences, spectrogram); "" = the first
    full_rate_limit_hz: float = 2000.0  # above this the acceleration is decimated (FIR, see module doc)
    stopband_db: float = 60.0
    rms_window_s: float = 1.0
    spectrogram_max_hz: float = 30.0
    max_track_gap_s: float = 3.0  # fixes further apart start a new line of the track on the map
    batch_s: float = 60.0  # acceleration sent in batches of this many seconds


@dataclass
class ReplaySummary:
    """What was logged: rows per entity, and the decisions taken (for the CLI and the tests)."""

    rows: dict[str, int] = field(default_factory=dict)
    timelines: list[str] = field(default_factory=list)
    decimation: dict[str, int] = field(default_factory=dict)  # channel -> factor (1 = full rate)
    gps_offset_s: float | None = None
    notes: list[str] = field(default_factory=list)

    def add(self, entity: str, n: int) -> None:
        self.rows[entity] = self.rows.get(entity, 0) + int(n)


# --- the acceleration stream -----------------------------------------------------------------

class ChannelReplay:
    """Receives the blocks of one channel in order; sends acceleration (full rate or decimated)
    in batches, and the 1-s r.m.s. at the end. Every position is in the clock before the first
    block (the reader's scan has them), so each sample's distance is known when it is sent."""

    def __init__(self, rr, stream, channel: str, rate_hz: float, clock: RouteClock, cfg: ReplayConfig, summary: ReplaySummary):
        self.rr, self.stream, self.channel, self.rate, self.clock, self.summary = rr, stream, channel, rate_hz, clock, summary
        self.entity = f"/accel/{channel}"
        self.q = decimation_factor(rate_hz, cfg.full_rate_limit_hz)
        self.decimator = FirDecimator(self.q, anti_alias_taps(self.q, cfg.stopband_db)) if self.q > 1 else None
        self.rms = WindowRms(max(1, int(round(cfg.rms_window_s * rate_hz))))
        self.batch = max(1, int(cfg.batch_s * rate_hz / self.q))
        self._idx: list[np.ndarray] = []
        self._val: list[np.ndarray] = []
        self._pending = 0
        self._expected: int | None = None
        self._runs: list[tuple[int, int]] = []  # (first sample index, its host time) of each run without a gap
        summary.decimation[channel] = self.q

    def feed(self, b: BlockRecord) -> None:
        if self._expected is None or b.first_sample_index != self._expected:
            # A gap (or the start): a new run; the decimator does not filter across it.
            if self.decimator is not None:
                self._take(*self.decimator.flush())
            self._runs.append((b.first_sample_index, b.first_sample_time_ns))
        x = b.samples
        self._expected = b.first_sample_index + len(x)
        self.rms.push(b.first_sample_index, x)
        if self.decimator is None:
            self._take(b.first_sample_index + np.arange(len(x), dtype=np.int64), x)
        else:
            self._take(*self.decimator.push(b.first_sample_index, x))
        if self._pending >= self.batch:
            self._send()

    def _host_time(self, idx: np.ndarray) -> np.ndarray:
        # Sample i of a run was taken at t_run + (i − i_run)/rate (docs/recording-format.md).
        starts = np.array([i for i, _ in self._runs], np.int64)
        k = np.searchsorted(starts, idx, side="right") - 1
        t0 = np.array([t for _, t in self._runs], np.int64)[k]
        return t0 + np.round((idx - starts[k]) * (1e9 / self.rate)).astype(np.int64)

    def _take(self, idx: np.ndarray, val: np.ndarray) -> None:
        if len(idx):
            self._idx.append(idx)
            self._val.append(val)
            self._pending += len(idx)

    def _send(self) -> None:
        if not self._pending:
            return
        idx = np.concatenate(self._idx)
        val = np.concatenate(self._val)
        utc = self.clock.utc(self._host_time(idx))
        self._idx, self._val, self._pending = [], [], 0
        self.rr.send_columns(self.entity, indexes=_indexes(self.rr, self.clock, utc, idx),
                             columns=self.rr.Scalars.columns(scalars=val.astype(np.float64)), recording=self.stream)
        self.summary.add(self.entity, len(idx))

    def finish(self) -> None:
        if self.decimator is not None:
            self._take(*self.decimator.flush())
        self._send()
        rr = self.rr
        name = f"{self.channel} (full rate, {self.rate:g} S/s)" if self.q == 1 else \
            f"{self.channel} (decimated ×{self.q} to {self.rate / self.q:g} S/s, FIR anti-alias)"
        rr.log(self.entity, rr.SeriesLines(names=name, widths=0.75), static=True, recording=self.stream)
        idx, r = self.rms.result()
        if len(idx):
            ent = f"/rms_1s/{self.channel}"
            rr.send_columns(ent, indexes=_indexes(rr, self.clock, self.clock.utc(self._host_time(idx)), idx),
                            columns=rr.Scalars.columns(scalars=r), recording=self.stream)
            rr.log(ent, rr.SeriesLines(names=f"{self.channel} 1-s r.m.s.", widths=2.0), static=True, recording=self.stream)
            self.summary.add(ent, len(idx))


class _TeeRecording:
    """The recording as the analysis sees it, with the analysed channel's blocks also handed to
    the replay as the analysis reads them: one pass over the
    acceleration serves both. If the analysis did not read that channel exactly once from start
    to end, ``complete`` stays False and the replay reads it itself."""

    def __init__(self, recording: Recording, channel: str, sink: ChannelReplay, clock: RouteClock):
        self._rec, self._channel, self._sink, self._clock = recording, channel, sink, clock
        self._used = False
        self.complete = False

    def __getattr__(self, name):
        return getattr(self._rec, name)

    def blocks(self, channel: str):
        if channel != self._channel or self._used:
            yield from self._rec.blocks(channel)
            return
        self._used = True
        for b in self._rec.blocks(channel):
            self._sink.feed(b)
            yield b
        self.complete = True


# --- the whole replay --------------------------------------------------------------------------

def blueprint(channels: list[str]):
    import rerun.blueprint as rrb

    accel = [f"/accel/{c}" for c in channels]
    rms = [f"/rms_1s/{c}" for c in channels] + ["/sequences/rms_ms2"]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.MapView(origin="/gps", contents=["/gps/position", "/gps/track"], name="Route (GPS)"),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="/gps/speed_kmh", name="Speed (km/h)"),
                    rrb.TimeSeriesView(origin="/", contents=accel, name="Vertical acceleration (m/s²)"),
                    rrb.TimeSeriesView(origin="/", contents=rms, name="r.m.s. (m/s²): 1 s and per sequence"),
                ),
                column_shares=[2, 3],
            ),
            rrb.Horizontal(
                rrb.Tabs(
                    rrb.TensorView(origin="/spectrogram", name="Spectrogram (dB)"),
                    rrb.BarChartView(origin="/sequences/psd_db", name="PSD of the sequence (dB)"),
                    rrb.TimeSeriesView(origin="/", contents=["/sequences/bounce_hz", "/sequences/bending_hz"],
                                       name="Peaks (Hz)"),
                ),
                rrb.Tabs(
                    rrb.DataframeView(origin="/sequences/table", name="Sequences"),
                    rrb.TextLogView(origin="/", contents=["/events", "/sequences/flags"], name="Events and flags"),
                    rrb.TextDocumentView(origin="/about", name="About"),
                ),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE_UTC),
        collapse_panels=False,
    )


def _opt(values) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], np.float64)


def replay(recording: Recording, stream, cfg: ReplayConfig = ReplayConfig(), progress=None) -> ReplaySummary:
    """Log ``recording`` into the Rerun ``stream`` (a RecordingStream with its sink set).
    ``progress(done_blocks, total_blocks)`` is called now and then during the main pass."""
    import rerun as rr

    from processing.analysis.session import AnalysisConfig, analyse

    summary = ReplaySummary()
    channels = recording.channels
    if not channels:
        raise ReplayError(f"{recording.path}: the recording has no acceleration channel")
    channel = cfg.channel or channels[0]
    if channel not in channels:
        raise ReplayError(f"{recording.path}: no channel {channel!r} (channels: {', '.join(channels)})")
    rate = float(recording.session.get("sample_rate_hz", "0") or 0)
    if rate <= 0:
        raise ReplayError(f"{recording.path}: no sample rate in the session metadata")

    offset = clock_offset_ns(recording)
    summary.gps_offset_s = None if offset is None else offset / 1e9
    if offset is None:
        summary.notes.append("no valid GPS fix: gps_time is the host clock, not GPS UTC")
    clock = route_clock(recording, offset or 0)

    # Acceleration: the analysed channel rides along with the analysis's pass.
    sinks = {c: ChannelReplay(rr, stream, c, rate, clock, cfg, summary) for c in channels}
    tee = _TeeRecording(recording, channel, sinks[channel], clock)
    analysis = analyse(tee, AnalysisConfig(channel=channel), progress=progress)  # type: ignore[arg-type]  # a Recording view
    if not tee.complete:
        log.warning("the analysis did not stream %s once; reading it again for the replay", channel)
        summary.rows.pop(f"/accel/{channel}", None)
        sinks = {c: ChannelReplay(rr, stream, c, rate, clock, cfg, summary) for c in channels}
        for b in recording.blocks(channel):
            sinks[channel].feed(b)
    for c in channels:
        if c != channel:
            for b in recording.blocks(c):
                sinks[c].feed(b)
        sinks[c].finish()
    if analysis.gps_offset_s is not None and offset is not None and abs(analysis.gps_offset_s - offset / 1e9) > 1e-6:
        summary.notes.append(f"clock offset differs from the analysis's ({analysis.gps_offset_s:+.6f} s)")

    utc, lat, lon, _ = clock.positions
    summary.timelines = [TIMELINE_UTC] + ([TIMELINE_DISTANCE] if clock.distance_timeline else []) + [TIMELINE_SAMPLE]
    if len(utc) == 0:
        summary.notes.append("no GPS position: nothing on the map" + ("" if clock.distance_timeline else ", no distance_m timeline"))

    # GPS: speed of the valid fixes that have one (never a speed not measured), positions, track.
    # One point per epoch: a revision (the epoch completed by a later sentence) replaces the earlier.
    fixes = [f for f in latest_per_epoch(recording.fixes) if f.valid and f.speed_known and f.gps_time_ns > 0]
    if fixes:
        t = np.array([f.gps_time_ns for f in fixes], np.int64)
        order = np.argsort(t, kind="stable")
        v = np.array([f.speed_mps * 3.6 for f in fixes])[order]
        rr.send_columns("/gps/speed_kmh", indexes=_indexes(rr, clock, t[order]), columns=rr.Scalars.columns(scalars=v),
                        recording=stream)
        rr.log("/gps/speed_kmh", rr.SeriesLines(names="GPS speed (valid fixes)"), static=True, recording=stream)
        summary.add("/gps/speed_kmh", len(v))
    if len(utc):
        latlon = np.column_stack([lat, lon])
        rr.send_columns("/gps/position", indexes=_indexes(rr, clock, utc),
                        columns=rr.GeoPoints.columns(positions=latlon), recording=stream)
        rr.log("/gps/position", rr.GeoPoints.from_fields(radii=-6.0, colors=[230, 40, 40]), static=True, recording=stream)
        summary.add("/gps/position", len(latlon))
        cut = np.flatnonzero(np.diff(utc) > cfg.max_track_gap_s * 1e9) + 1
        strips = [s for s in np.split(latlon, cut) if len(s) >= 2]
        if strips:
            rr.log("/gps/track", rr.GeoLineStrings(lat_lon=strips, radii=-2.0, colors=[40, 90, 230]), static=True,
                   recording=stream)
            summary.add("/gps/track", len(strips))

    # Events, on the host clock.
    if recording.events:
        ev = sorted(recording.events, key=lambda e: e.time_ns)
        text = []
        for e in ev:
            extra = f" ({e.lost_samples} samples lost from index {e.sample_index})" if e.lost_samples else ""
            text.append(f"{e.kind}: {e.message}{extra}" + (f" [{e.source}]" if e.source else ""))
        rr.send_columns("/events", indexes=_indexes(rr, clock, clock.utc([e.time_ns for e in ev])),
                        columns=rr.TextLog.columns(text=text, level=[EVENT_LEVELS.get(e.kind, "INFO") for e in ev]),
                        recording=stream)
        summary.add("/events", len(ev))

    _log_sequences(rr, stream, clock, analysis, cfg, summary)
    _log_about(rr, stream, recording, channel, rate, analysis, summary)
    try:
        stream.flush()
    except RuntimeError as exc:  # the sink is gone: a viewer that closed or never started
        raise ReplayError(f"Rerun could not deliver the data: {str(exc).splitlines()[0]}") from None
    return summary


def _log_sequences(rr, stream, tb: RouteClock, analysis, cfg: ReplayConfig, summary: ReplaySummary) -> None:
    seqs = analysis.sequences
    t = tb.utc([s.start_time_ns for s in seqs])
    rr.send_columns("/sequences/rms_ms2", indexes=_indexes(rr, tb, t),
                    columns=rr.Scalars.columns(scalars=[s.rms_ms2 for s in seqs]), recording=stream)
    rr.log("/sequences/rms_ms2", rr.SeriesPoints(names="sequence r.m.s.", marker_sizes=4.0), static=True, recording=stream)
    summary.add("/sequences/rms_ms2", len(seqs))
    for name in ("bounce_hz", "bending_hz"):
        keep = [i for i, s in enumerate(seqs) if getattr(s, name) is not None]
        if keep:
            rr.send_columns(f"/sequences/{name}", indexes=_indexes(rr, tb, t[keep]),
                            columns=rr.Scalars.columns(scalars=[getattr(seqs[i], name) for i in keep]), recording=stream)
            rr.log(f"/sequences/{name}", rr.SeriesPoints(names=name.replace("_hz", " peak"), marker_sizes=4.0), static=True,
                   recording=stream)
            summary.add(f"/sequences/{name}", len(keep))
    # The table: one row per sequence, at its start (absent values as NaN / "").
    rr.send_columns("/sequences/table", indexes=_indexes(rr, tb, t), columns=rr.AnyValues.columns(
        sequence=np.array([s.index for s in seqs], np.int64),
        duration_s=np.array([s.duration_s for s in seqs]),
        speed_kmh=_opt(s.speed_kmh for s in seqs),
        rms_ms2=np.array([s.rms_ms2 for s in seqs]),
        bounce_hz=_opt(s.bounce_hz for s in seqs),
        bending_hz=_opt(s.bending_hz for s in seqs),
        dominant=[s.dominant or "" for s in seqs],
        flags=[",".join(s.flags) for s in seqs]), recording=stream)
    summary.add("/sequences/table", len(seqs))
    flagged = [i for i, s in enumerate(seqs) if s.flags]
    if flagged:
        rr.send_columns("/sequences/flags", indexes=_indexes(rr, tb, t[flagged]), columns=rr.TextLog.columns(
            text=[f"sequence {seqs[i].index}: {', '.join(seqs[i].flags)}" for i in flagged], level=["WARN"] * len(flagged)),
            recording=stream)
        summary.add("/sequences/flags", len(flagged))
    # Spectrogram: the sequences' Welch PSDs (the analysis's Δf) up to spectrogram_max_hz.
    f = np.asarray(analysis.frequencies_hz)
    with_psd = [i for i, s in enumerate(seqs) if s.psd is not None]
    if len(f) and with_psd:
        in_band = f <= cfg.spectrogram_max_hz
        db = np.stack([psd_db(seqs[i].psd[in_band]) for i in with_psd])  # (sequence, frequency)
        # Rerun tensors do not batch, so this is one call per sequence (a few hundred per hour).
        fk = f[in_band]
        for row, i in zip(db, with_psd):
            stream.set_time(TIMELINE_UTC, timestamp=np.datetime64(int(t[i]), "ns"))
            if tb.distance_timeline:
                stream.set_time(TIMELINE_DISTANCE, sequence=int(tb.distance([t[i]])[0]))
            rr.log("/sequences/psd_db", rr.BarChart(row, abscissa=fk), recording=stream)
        stream.reset_time()
        summary.add("/sequences/psd_db", len(with_psd))
        # Frequency downwards (30 Hz at the top row), sequences left to right in time.
        image = db.T[::-1].astype(np.float32)
        rr.log("/spectrogram", rr.Tensor(image, dim_names=[f"frequency {f[in_band][-1]:g}→0 Hz", "sequence"]), static=True,
               recording=stream)
        summary.add("/spectrogram", 1)


def _log_about(rr, stream, recording: Recording, channel: str, rate: float, analysis, summary: ReplaySummary) -> None:
    s = recording.session
    lines = [f"# {s.get('label') or 'carbody recording'}", "",
             f"- session `{s.get('session_id', '?')}`, {len(recording.parts)} part(s){' (recovered)' if recording.recovered else ''}",
             f"- route: {s.get('route', '')}; vehicle: {s.get('vehicle', '')}",
             f"- {rate:g} S/s; channels: {', '.join(recording.channels)}; analysed: {channel}"]
    for c, q in summary.decimation.items():
        lines.append(f"- /accel/{c}: " + ("full rate" if q == 1 else f"decimated ×{q} ({rate / q:g} S/s) by a linear-phase "
                                          "Kaiser FIR (pass band 0.8, stop band 1.0 of the new Nyquist, 60 dB design)"))
    if summary.gps_offset_s is not None:
        lines.append(f"- gps_time = host clock − {summary.gps_offset_s:+.3f} s (GPS UTC, the analysis's mapping)")
    lines.append(f"- {len(analysis.sequences)} sequences of {analysis.config.sequence_s:g} s; "
                 "spectrogram: their Welch PSDs in dB re 1 (m/s²)²/Hz")
    lines.extend(f"- note: {n}" for n in summary.notes)
    rr.log("/about", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True, recording=stream)


@dataclass(frozen=True)
class ReplayOptions:
    """What ``carbody replay`` was asked (processing/cli/replay.py adapts the command line)."""

    path: str
    save: str | None = None
    force: bool = False
    spawn: bool = False
    serve: bool = False
    channel: str = ""
    full_rate_limit: float | None = None  # None: ReplayConfig's default
    port: int = 9090
    grpc_port: int = 9876


def run_replay(args: ReplayOptions) -> int:
    """Replay ``args.path`` into a file, a spawned viewer or a served web viewer; the exit status."""
    import os
    import shutil
    import signal
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    import rerun as rr

    from logger import LoggerError
    from processing.replay.viewer import interrupt as _interrupt
    from processing.replay.viewer import stop as _stop

    if args.full_rate_limit is None:
        args = dataclasses.replace(args, full_rate_limit=ReplayConfig.full_rate_limit_hz)

    for name, port in (("--web-port", args.port), ("--grpc-port", args.grpc_port)):
        if not 0 < port < 65536:
            raise ReplayError(f"{name} must be a TCP port (1–65535), got {port}")
    if not args.full_rate_limit > 0:
        raise ReplayError(f"--full-rate-limit must be > 0, got {args.full_rate_limit:g}")
    try:
        recording = Recording(args.path)
    except LoggerError as exc:
        raise ReplayError(str(exc)) from None
    cfg = ReplayConfig(channel=args.channel, full_rate_limit_hz=args.full_rate_limit)
    bp = blueprint(recording.channels)
    stream = rr.RecordingStream("carbody")
    stream.set_log_time_enabled(False)  # our own timelines only; no wall clock of the replay
    stream.set_log_tick_enabled(False)
    mode = "save" if args.save else "spawn" if args.spawn else "serve" if args.serve else ("spawn" if has_display() else "save")
    target = Path(args.save) if args.save else default_rrd_path(Path(args.path))
    tmpdir = None
    if mode == "serve":
        tmpdir = tempfile.mkdtemp(prefix="carbody-replay-")
        target = Path(tmpdir) / "replay.rrd"
    if mode == "spawn":
        if sys.platform.startswith("linux") and not has_display():
            raise ReplayError("--spawn needs a display (DISPLAY/WAYLAND_DISPLAY not set): use --save FILE.rrd or --serve")
        try:
            # The viewer next to this Python (a venv's bin is often not on PATH).
            rr.spawn(recording=stream, default_blueprint=bp, executable_path=rerun_executable())
        except (RuntimeError, OSError) as exc:
            raise ReplayError(f"cannot start the Rerun viewer: {str(exc).splitlines()[0]}") from None
    else:
        from processing.output import output_file, temporary_beside

        if mode == "save" and target.suffix.lower() != ".rrd":
            raise ReplayError(f"{target}: a Rerun file is named *.rrd")
        if mode == "save":
            target = output_file(target, force=args.force, what="the replay file")
        partial = temporary_beside(target)  # renamed onto the target once complete
        rr.save(partial, default_blueprint=bp, recording=stream)
    from processing.analysis.batch import Progress

    try:
        with Progress(f"replaying {Path(args.path).name}", 1) as bar:
            summary = replay(recording, stream, cfg, progress=bar)
        stream.disconnect()
        if mode != "spawn":
            os.replace(partial, target)
    except BaseException:
        if mode != "spawn":
            partial.unlink(missing_ok=True)
        raise
    for n in summary.notes:
        log.warning("%s", n)
    what = ", ".join(f"{e} {n}" for e, n in sorted(summary.rows.items()))
    if mode == "save":
        print(f"carbody replay: {target} ({target.stat().st_size / 1e6:.1f} MB): {what}")
        print(f"open with: rerun {target}")
    elif mode == "spawn":
        print(f"carbody replay: streamed to the viewer: {what}")
    else:
        cmd = [viewer_binary(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(args.port),
               "--port", str(args.grpc_port), str(target)]
        print(f"carbody replay: serving on http://127.0.0.1:{args.port} (localhost only); Ctrl-C to stop", flush=True)
        previous = signal.signal(signal.SIGTERM, _interrupt)  # a plain kill also cleans up
        proc = subprocess.Popen(cmd)
        try:
            return proc.wait()
        except KeyboardInterrupt:
            return 0
        finally:
            signal.signal(signal.SIGTERM, previous)
            _stop(proc)
            if tmpdir is not None:
                shutil.rmtree(tmpdir, ignore_errors=True)
    return 0
