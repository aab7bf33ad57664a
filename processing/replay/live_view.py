"""The live view of a running recording (``carbody record --live | --live-serve | --live-save``).

A *tap* on the recorder (``logger.recorder.RecordingTap``, injected by ``processing.cli``: the
logger never imports processing): the writer hands each block, fix and event over and goes on;
this module's own thread decimates, computes and logs to Rerun. It never blocks the writer: its
inbound queue is bounded and what does not fit is dropped and counted (the count is shown in the
viewer, and the recorder records it at the end). The acceleration recorded is the same with or
without it (it only reads the blocks).

What it shows (Rerun entities):

- ``/acceleration/<channel>`` — the acceleration decimated to :attr:`LiveViewConfig.display_rate_hz`
  (a stateful Butterworth low-pass before taking every q-th sample: no aliasing into 0–50 Hz);
- ``/spectrum/<channel>`` — the Welch PSD of the last ``window_s`` (one 20-s sequence, as the
  analysis cuts them) of the decimated stream, 0–``max_hz`` Hz, refreshed every ``refresh_s``
  seconds of data; ``/spectrum/<channel>/bounce`` and ``/bending`` are the same bars inside the
  bounce and bending bands (``processing.analysis.session.AnalysisConfig``), coloured, so the bands are
  marked; ``/peaks/<channel>/bounce_hz``, ``/bending_hz`` the peak frequency in each band;
- ``/speed_kmh`` — the measured GPS speed; ``/map/position`` — the train on the map;
- ``/events`` — the recording's events (faults, marks, rotations) as a text log;
- ``/live/dropped_frames`` — how many items this view dropped under load.
"""

from __future__ import annotations

import collections
import logging
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy import signal

from processing import ProcessingError

log = logging.getLogger(__name__)

TIMELINE = "time"  # host-clock time of the samples (the recording's clock)


@dataclass(frozen=True)
class LiveViewConfig:
    display_rate_hz: float = 200.0  # decimated stream: what is shown and what the spectrum is computed from
    max_hz: float = 50.0  # the spectrum shows 0–max_hz
    window_s: float = 20.0  # one sequence: the spectrum is of the last window_s of data
    segment_s: float = 5.0  # Welch segment: 0.2-Hz resolution (the bounce peak at ~1.75 Hz is broad)
    refresh_s: float = 3.0  # a new spectrum every refresh_s of data
    send_every_s: float = 0.5  # the decimated acceleration is sent in batches of this much data
    queue_items: int = 256  # inbound items held before the view drops (≈ 25 s of 0.1-s blocks)
    bounce_band_hz: tuple[float, float] = (0.8, 2.5)
    bending_band_hz: tuple[float, float] = (6.0, 12.0)


class Decimator:
    """Stateful low-pass + downsampling of one channel, across blocks (q = rate // target).

    The output sample k is input sample ``k·q`` of the session's sample clock, whatever the block
    boundaries; after a hole (dropped items, a gap) the filter restarts at the next block.
    """

    def __init__(self, rate_hz: float, target_hz: float):
        self.q = max(1, int(rate_hz // target_hz))
        self.rate_hz = rate_hz / self.q
        # 8th-order Butterworth at 0.4 × the output rate: < -40 dB at its Nyquist frequency.
        self.sos = signal.butter(8, 0.4 * self.rate_hz, fs=rate_hz, output="sos") if self.q > 1 else None
        self._zi: np.ndarray | None = None
        self._next = 0  # expected first index of the next block

    def feed(self, first_index: int, x: np.ndarray) -> tuple[int, np.ndarray]:
        """(first output index in output samples, decimated samples)."""
        if first_index != self._next:
            self._zi = None
        self._next = first_index + len(x)
        if self.sos is None:
            return first_index, np.asarray(x, np.float64)
        x = np.asarray(x, np.float64)
        if self._zi is None:
            self._zi = signal.sosfilt_zi(self.sos) * (x[0] if len(x) else 0.0)
        y, self._zi = signal.sosfilt(self.sos, x, zi=self._zi)
        start = (-first_index) % self.q
        return (first_index + start) // self.q, y[start::self.q]


def sequence_psd(x: np.ndarray, fs: float, cfg: LiveViewConfig) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD ((m/s²)²/Hz) of the decimated stream ``x`` at ``fs``, 0–``cfg.max_hz`` Hz."""
    f, p = signal.welch(x, fs=fs, nperseg=int(round(cfg.segment_s * fs)), detrend="constant")
    keep = f <= cfg.max_hz
    return f[keep], p[keep]


def band_peak(f: np.ndarray, p: np.ndarray, band: tuple[float, float]) -> float | None:
    sel = (f >= band[0]) & (f <= band[1])
    return float(f[sel][np.argmax(p[sel])]) if sel.any() else None


class LiveView:
    """A ``RecordingTap`` logging to a Rerun ``RecordingStream`` from its own thread."""

    def __init__(self, stream, cfg: LiveViewConfig = LiveViewConfig(), *, on_close=None):
        self.stream = stream
        self.cfg = cfg
        self._on_close = on_close
        self._items: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self.frames = 0  # items offered
        self.dropped = 0  # items not taken (queue full)
        self._channels: list[str] = []
        self._decimators: dict[str, Decimator] = {}
        self._ring: dict[str, collections.deque] = {}
        self._pending: dict[str, list] = {}
        self._t0_ns: int | None = None
        self._rate = 0.0
        self._last_spectrum_index = 0
        self._last_sent_index = 0
        self._last_dropped_logged = -1
        self.spectra = 0
        self._last_t_ns = 0

    # ---------------------------------------------------------------- construction
    @classmethod
    def create(cls, options, rec_cfg) -> "LiveView":
        """From ``logger.cli.LiveViewOptions``: a stream with its sink (viewer, web, file)."""
        import rerun as rr

        from processing.analysis.session import AnalysisConfig

        a = AnalysisConfig()
        cfg = LiveViewConfig(bounce_band_hz=(a.bounce_band_hz[0], a.bounce_band_hz[1]),
                             bending_band_hz=(a.bending_band_hz[0], a.bending_band_hz[1]))
        stream = rr.RecordingStream("carbody-live")
        bp = blueprint([c.name for c in rec_cfg.channels])
        closer = None
        if options.mode == "save":
            from processing.output import output_file

            # --live-save FILE.rrd: the output-safety helper (docs/cli.md) refuses an existing file
            # (record takes no --force), any session folder (this recording's own is checked by
            # logger/cli.py, before it exists) and a folder it cannot write, before recording.
            target = output_file(options.path, what="the live view file")
            rr.save(target, default_blueprint=bp, recording=stream)
        elif options.mode == "spawn":
            from processing.replay.session import rerun_executable

            try:
                rr.spawn(recording=stream, default_blueprint=bp, executable_path=rerun_executable())
            except (RuntimeError, OSError) as exc:
                raise ProcessingError(f"--live: cannot start the Rerun viewer: {str(exc).splitlines()[0]}") from None
        elif options.mode == "serve":
            closer = _serve_local(stream, bp, options.web_port, options.grpc_port)
        else:  # pragma: no cover - the CLI offers only these
            raise ProcessingError(f"live view: unknown mode {options.mode!r}")
        return cls(stream, cfg, on_close=closer)

    # ---------------------------------------------------------------- the tap (writer thread)
    def open(self, session, channels) -> None:
        self._channels = [c.name for c in channels]
        self._rate = float(session.sample_rate_hz) or float(channels[0].actual_rate_hz or 0.0)
        for name in self._channels:
            d = Decimator(self._rate, self.cfg.display_rate_hz)
            self._decimators[name] = d
            self._ring[name] = collections.deque(maxlen=int(round(self.cfg.window_s * d.rate_hz)))
            self._pending[name] = []
        self._log_about(session)
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    def _offer(self, item) -> None:
        self.frames += 1
        with self._cond:
            if len(self._items) >= self.cfg.queue_items:
                self.dropped += 1
                return
            self._items.append(item)
            self._cond.notify()

    def block(self, block) -> None:
        self._offer(("block", block))

    def fix(self, fix) -> None:
        self._offer(("fix", fix))

    def event(self, event) -> None:
        self._offer(("event", event))

    def close(self) -> Mapping[str, int]:
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        left = len(self._items)
        self.dropped += left  # not shown before the end: counted as dropped
        self._items.clear()
        try:
            import rerun as rr

            self._set_time(None)
            rr.log("/events", rr.TextLog(f"live view: {self.dropped} of {self.frames} frames dropped under load",
                                         level="WARN" if self.dropped else "INFO"), recording=self.stream)
            self._log_dropped(force=True)
            self.stream.flush()
            self.stream.disconnect()
        except Exception as exc:  # noqa: BLE001 - a closed viewer must not fail the recording
            log.debug("live view close: %s", exc)
        if self._on_close is not None:
            self._on_close()
        return {"frames": self.frames, "dropped": self.dropped}

    # ---------------------------------------------------------------- the view's thread
    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._items and not self._stop:
                    self._cond.wait(0.5)
                if not self._items and self._stop:
                    break
                item = self._items.popleft()
            try:
                self._handle(*item)
            except Exception as exc:  # noqa: BLE001 - the view degrades, the recording goes on
                log.warning("live view: %s: %s", type(exc).__name__, exc, exc_info=log.isEnabledFor(logging.DEBUG))
        self._send_acceleration(force=True)

    def _handle(self, kind: str, item) -> None:
        import rerun as rr

        if kind == "block":
            self._on_block(item)
        elif kind == "fix":
            self._set_time(item.receive_time_ns)
            if item.speed_mps is not None:
                rr.log("/speed_kmh", rr.Scalars(item.speed_mps * 3.6), recording=self.stream)
            if item.valid and item.lat is not None and item.lon is not None:
                rr.log("/map/position", rr.GeoPoints(lat_lon=[[item.lat, item.lon]], radii=rr.Radius.ui_points(6.0)),
                       recording=self.stream)
        elif kind == "event":
            self._set_time(item.time_ns)
            text = f"{item.kind}: {item.tag + ' — ' if item.tag else ''}{item.message}"
            level = "WARN" if item.kind in ("GAP", "OVERFLOW", "GPS_LOST", "GPS_MISSING", "DEVICE_LOST", "WARNING") else \
                "ERROR" if item.kind == "ERROR" else "INFO"
            rr.log("/events", rr.TextLog(text, level=level), recording=self.stream)

    def _set_time(self, t_ns: int | None) -> None:
        import rerun as rr

        if t_ns is None:
            t_ns = self._last_t_ns or time.time_ns()
        self._last_t_ns = max(self._last_t_ns, int(t_ns))
        rr.set_time(TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"), recording=self.stream)

    def _on_block(self, b) -> None:
        if self._t0_ns is None:
            self._t0_ns = b.first_sample_time_ns - int(round(b.first_sample_index * 1e9 / b.sample_rate_hz))
        for i, name in enumerate(self._channels):
            d = self._decimators[name]
            k0, y = d.feed(b.first_sample_index, b.samples[i])
            if len(y):
                self._ring[name].extend(y.tolist())
                self._pending[name].append((k0, y))
        end = b.first_sample_index + b.n_samples
        if (end - self._last_sent_index) >= self.cfg.send_every_s * self._rate:
            self._last_sent_index = end
            self._send_acceleration()
            self._log_dropped()
        if (end - self._last_spectrum_index) >= self.cfg.refresh_s * self._rate:
            self._last_spectrum_index = end
            self._spectrum(b.first_sample_time_ns + int(b.n_samples * 1e9 / b.sample_rate_hz))

    def _send_acceleration(self, force: bool = False) -> None:
        import rerun as rr

        for name in self._channels:
            parts = self._pending.get(name) or []
            if not parts:
                continue
            self._pending[name] = []
            d = self._decimators[name]
            idx = np.concatenate([k0 + np.arange(len(y)) for k0, y in parts])
            y = np.concatenate([y for _, y in parts])
            t = (self._t0_ns + np.round(idx * (d.q * 1e9 / self._rate))).astype("int64").astype("datetime64[ns]")
            rr.send_columns(f"/acceleration/{name}", indexes=[rr.TimeColumn(TIMELINE, timestamp=t)],
                            columns=rr.Scalars.columns(scalars=y), recording=self.stream)

    def _spectrum(self, t_ns: int) -> None:
        import rerun as rr

        self._set_time(t_ns)
        cfg = self.cfg
        for name in self._channels:
            d = self._decimators[name]
            x = np.fromiter(self._ring[name], np.float64)
            nper = int(round(cfg.segment_s * d.rate_hz))
            if len(x) < nper:
                continue
            f, p = sequence_psd(x, d.rate_hz, cfg)
            rr.log(f"/spectrum/{name}", rr.BarChart(p, abscissa=f, color=[120, 120, 120]), recording=self.stream)
            for band_name, band, colour in (("bounce", cfg.bounce_band_hz, [31, 119, 180]),
                                            ("bending", cfg.bending_band_hz, [214, 39, 40])):
                inside = np.where((f >= band[0]) & (f <= band[1]), p, 0.0)
                rr.log(f"/spectrum/{name}/{band_name}", rr.BarChart(inside, abscissa=f, color=colour), recording=self.stream)
                peak = band_peak(f, p, band)
                if peak is not None:
                    rr.log(f"/peaks/{name}/{band_name}_hz", rr.Scalars(peak), recording=self.stream)
            self.spectra += 1

    def _log_dropped(self, force: bool = False) -> None:
        import rerun as rr

        if force or self.dropped != self._last_dropped_logged:
            self._last_dropped_logged = self.dropped
            rr.log("/live/dropped_frames", rr.Scalars(float(self.dropped)), recording=self.stream)

    def _log_about(self, session) -> None:
        import rerun as rr

        c = self.cfg
        text = (f"# Live view of session {session.session_id}\n\n{session.label or ''}  \n"
                f"{session.route} — {session.vehicle}\n\n"
                f"Acceleration decimated to {c.display_rate_hz:g} S/s; spectrum: Welch PSD of the last {c.window_s:g} s "
                f"(segments of {c.segment_s:g} s), 0–{c.max_hz:g} Hz, every {c.refresh_s:g} s; bounce band "
                f"{c.bounce_band_hz[0]:g}–{c.bounce_band_hz[1]:g} Hz (blue), bending band "
                f"{c.bending_band_hz[0]:g}–{c.bending_band_hz[1]:g} Hz (red). The view drops its own frames under "
                "load (/live/dropped_frames); the recording is never affected.")
        rr.log("/about", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True, recording=self.stream)


def blueprint(channels: list[str]):
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/acceleration", name="Vertical acceleration (m/s², decimated)"),
                rrb.Vertical(
                    rrb.MapView(origin="/map", name="Position"),
                    rrb.TimeSeriesView(origin="/speed_kmh", name="Speed (km/h)"),
                ),
                column_shares=[3, 2],
            ),
            rrb.Horizontal(
                rrb.Tabs(*[rrb.BarChartView(origin=f"/spectrum/{c}", name=f"PSD of the last 20 s: {c}") for c in channels]),
                rrb.Tabs(
                    rrb.TextLogView(origin="/events", name="Events and marks"),
                    rrb.TimeSeriesView(origin="/peaks", name="Peaks (Hz)"),
                    rrb.TimeSeriesView(origin="/live", name="Live view: dropped frames"),
                    rrb.TextDocumentView(origin="/about", name="About"),
                ),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=False,
    )


def _serve_local(stream, bp, web_port: int, grpc_port: int):
    """A web viewer bound to 127.0.0.1 only: the ``rerun`` CLI's gRPC proxy with its web
    viewer, the stream connected to it. Returns the function that stops it."""

    from processing.replay.session import rerun_executable

    for name, port in (("--live-port", web_port), ("gRPC port", grpc_port)):
        if not 0 < port < 65536:
            raise ProcessingError(f"{name} must be a TCP port (1–65535), got {port}")
    cmd = [rerun_executable(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port),
           "--port", str(grpc_port)]
    # Its own process group (the `rerun` entry point may start the viewer binary as a child).
    if sys.platform == "win32":
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                creationflags=subprocess.CREATE_NEW_PROCESS_GROUP)
    else:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    time.sleep(1.0)  # the proxy binds its port
    if proc.poll() is not None:
        raise ProcessingError(f"--live-serve: the Rerun web viewer did not start (ports {web_port}/{grpc_port} in use?)")
    stream.connect_grpc(f"rerun+http://127.0.0.1:{grpc_port}/proxy", default_blueprint=bp)
    print(f"live view: http://127.0.0.1:{web_port} (localhost only)", file=sys.stderr, flush=True)

    def stop() -> None:
        # The whole group: the `rerun` entry point starts the viewer binary as its child.
        if sys.platform == "win32":
            proc.terminate()
        else:
            import os
            import signal as _signal

            try:
                os.killpg(proc.pid, _signal.SIGTERM)
            except ProcessLookupError:
                pass
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()

    return stop

