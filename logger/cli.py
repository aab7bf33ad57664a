"""``carbody record`` and ``carbody mark`` (``carbody info`` is in logger/info_cli.py).

The library side is typed: :class:`RecordOptions` and :func:`record`; argparse is adapted here
(:func:`options_from_args`), nowhere else.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from gps.serial_source import GPS_RATES_HZ

from . import ConfigError
from . import format as fmt
from .config import RecordingConfig, load_config

log = logging.getLogger(__name__)

#: ``processing`` injects the vehicle model's waveform here (logger must not import it).
WaveformFactory = Callable[[RecordingConfig], Any]


@dataclass(frozen=True)
class LiveViewOptions:
    """Where the live view goes: ``mode`` "spawn" (a Rerun viewer), "serve" (a web viewer on
    127.0.0.1) or "save" (``path``, an .rrd file)."""

    mode: str
    path: Path | None = None
    web_port: int = 9090
    grpc_port: int = 9876


#: ``processing`` injects its live view here: options, config → a ``logger.recorder.RecordingTap``.
LiveViewFactory = Callable[[LiveViewOptions, RecordingConfig], Any]


@dataclass(frozen=True)
class RecordOptions:
    """What ``carbody record`` was asked (typed; :func:`options_from_args` adapts argparse)."""

    simulate: bool = False
    daq: str | None = None
    config: str | None = None
    out: str | None = None
    duration: float | None = None
    fast: bool = False
    seed: int | None = None
    rate: float | None = None
    gps_port: str | None = None
    gps_rate: int | None = None
    label: str | None = None
    quiet: bool = False
    live: LiveViewOptions | None = None
    mark_keys: bool = True
    take_over: bool = False  # --daq grpc://: clear a leftover session of this recording's name


def register(subparsers, waveform_factory: WaveformFactory | None = None,
             live_view_factory: LiveViewFactory | None = None) -> None:
    p = subparsers.add_parser("record", help="record a session (simulated train, NI-DAQmx, or NI gRPC)",
                              description="Record acceleration tagged with GPS speed into a session folder of MCAP parts. "
                                          "While it records, keys mark moments (recorder.mark_keys; `carbody mark` from "
                                          "another terminal).")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--simulate", action="store_true", help="simulated train: acceleration and GPS, no hardware")
    src.add_argument("--daq", metavar="ADDRESS", help="'local' (NI-DAQmx driver), grpc://HOST:PORT (NI gRPC Device Server) "
                                                      "or sim:// (the fake NI-DAQmx in-process: a dry run of the NI path)")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: logger/default.toml)")
    p.add_argument("--out", metavar="SESSION_DIR", help="session folder to create (refused if it exists)")
    p.add_argument("--duration", type=float, metavar="SECONDS",
                   help="stop after this many seconds of samples (inf: until stopped; at least one block, daq.block_seconds)")
    p.add_argument("--fast", action="store_true", help="with --simulate: as fast as possible, simulated timestamps")
    p.add_argument("--seed", type=int, help="with --simulate: random seed (overrides simulation.seed)")
    p.add_argument("--rate", type=float, metavar="HZ", help="sample rate (overrides daq.sample_rate_hz)")
    p.add_argument("--gps-port", metavar="PORT", help="GPS serial port, or 'auto' (by USB id gps.usb_id) (overrides gps.port)")
    p.add_argument("--gps-rate", type=int, choices=GPS_RATES_HZ, help="GPS update rate in Hz (overrides gps.rate_hz)")
    p.add_argument("--label", help="session label (overrides session.label)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--take-over", action="store_true", help="with --daq grpc://: clear a leftover session of this recording's name (a crashed run)")
    live = p.add_mutually_exclusive_group()
    live.add_argument("--live", action="store_true", help="live view while recording: open a Rerun viewer")
    live.add_argument("--live-serve", action="store_true", help="live view in a web browser (served on 127.0.0.1 only)")
    live.add_argument("--live-save", metavar="FILE.rrd", help="write the live view's stream to an .rrd file (headless runs)")
    p.add_argument("--live-port", type=int, default=9090, metavar="PORT", help="with --live-serve: web viewer port (default 9090)")
    p.add_argument("--no-keys", action="store_true", help="do not read marker keys from the terminal")
    p.set_defaults(func=lambda a: cmd_record(options_from_args(a), waveform_factory, live_view_factory))

    p = subparsers.add_parser("mark", help="mark a moment in a running recording (from another terminal)",
                              description="Write a MARK event (host time now) into the recording running in SESSION_DIR.")
    p.add_argument("session", metavar="SESSION_DIR", help="the folder `carbody record` is recording into")
    p.add_argument("text", metavar="TEXT", help="what happened (e.g. \"Medgidia, platform 2\")")
    p.add_argument("--kind", default="mark", help="marker kind (station, tunnel, track works, knock, ...; default: mark)")
    p.set_defaults(func=lambda a: cmd_mark(a.session, a.text, a.kind))


def options_from_args(args) -> RecordOptions:
    """The argparse adapter (the only place a Namespace is read)."""
    live = None
    if getattr(args, "live", False):
        live = LiveViewOptions("spawn")
    elif getattr(args, "live_serve", False):
        live = LiveViewOptions("serve", web_port=args.live_port)
    elif getattr(args, "live_save", None):
        live = LiveViewOptions("save", Path(args.live_save))
    return RecordOptions(simulate=args.simulate, daq=args.daq, config=args.config, out=args.out, duration=args.duration,
                         fast=args.fast, seed=args.seed, rate=args.rate, gps_port=args.gps_port, gps_rate=args.gps_rate,
                         label=args.label, quiet=args.quiet, live=live, mark_keys=not getattr(args, "no_keys", False),
                         take_over=getattr(args, "take_over", False))


def _overrides(cfg: RecordingConfig, opts: RecordOptions) -> RecordingConfig:
    if opts.rate is not None and not (math.isfinite(opts.rate) and opts.rate > 0):
        raise ConfigError(f"record: --rate must be a finite number > 0 (samples per second), got {opts.rate:g}")
    if opts.seed is not None:
        cfg = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, seed=opts.seed))
    if opts.rate is not None:
        cfg = dataclasses.replace(cfg, daq=dataclasses.replace(cfg.daq, sample_rate_hz=opts.rate))
    if opts.gps_port is not None:
        cfg = dataclasses.replace(cfg, gps=dataclasses.replace(cfg.gps, port=opts.gps_port))
    if opts.gps_rate is not None:
        cfg = dataclasses.replace(cfg, gps=dataclasses.replace(cfg.gps, rate_hz=opts.gps_rate))
    if opts.label is not None:
        cfg = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, label=opts.label))
    from .config import validate

    validate(cfg)
    return cfg


def format_status(s, width: int) -> str:
    """The status line, fitted to ``width`` columns: the least important fields go first."""
    speed = f"{s.speed_kmh:5.1f} km/h" if s.speed_kmh is not None else "no fix"
    rms = f"{s.rms_1s:.3f}" if s.rms_1s is not None else "-"
    fields = [  # (priority: lower is dropped last, text)
        (0, f"{s.data_s:6.0f} s"),
        (0, f"lost {s.lost_samples}"),
        (0, getattr(s, "signal_warning", "")),
        (0, getattr(s, "device_warning", "")),
        (1, speed),
        (1, f"queue {s.queue_s:.1f}/{s.queue_capacity_s:g} s"),
        (2, f"rms {rms} m/s²"),
        (3, f"{s.free_bytes / 1e9:.1f} GB free"),
        (3, f"marks {s.marks}" if s.marks else ""),
        (4, s.part),
        (4, f"live dropped {s.live_dropped}" if s.live_dropped else ""),
        (5, f"{s.samples} samples @ {s.sample_rate_hz:g} S/s"),
        (6, f"{s.elapsed_s:.0f} s wall"),
    ]
    fields = [f for f in fields if f[1]]
    for cut in range(7, -1, -1):
        line = " | ".join(text for prio, text in fields if prio < cut)
        if len(line) <= width:
            return line
    return line[:max(width, 1)]


def _status_printer(stream=None) -> Callable:
    stream = stream or sys.stderr
    tty = stream.isatty()
    last = [0.0]

    def show(s) -> None:
        if tty:
            # One column spare: writing into the last one wraps on some terminals (Windows).
            width = shutil.get_terminal_size((100, 24)).columns - 1
            line = format_status(s, width)
            stream.write("\r" + line + " " * max(0, width - len(line)))
            stream.flush()
        elif s.elapsed_s - last[0] >= 10:
            last[0] = s.elapsed_s
            stream.write(format_status(s, 400) + "\n")

    return show


def build_sources(cfg: RecordingConfig, opts: RecordOptions, waveform_factory: WaveformFactory | None):
    """The acceleration and GPS sources for a recording, and recorder options."""
    from .simulate import SimulatedTrain

    if opts.simulate or not opts.daq:
        if not opts.simulate:
            raise ConfigError("record: say where the samples come from: --simulate or --daq local|grpc://HOST:PORT")
        waveform = waveform_factory(cfg) if waveform_factory else None
        train = SimulatedTrain(cfg, fast=opts.fast, waveform=waveform, duration_s=opts.duration)
        extra = {fmt.META_SIMULATION: {"fast": str(opts.fast).lower(), "seed": str(cfg.simulation.seed),
                                       "start_utc": cfg.simulation.start_utc, **dict(train.waveform.describe()),
                                       **train.simulation_metadata()}}
        rec_opts: dict = dict(clock=train.clock, extra_metadata=extra)
        if opts.fast:
            rec_opts.update(fsync_interval_s=1.0)
        return train, train.gps_source(), rec_opts
    from .daq_source import open_ni_source  # local, grpc:// or the in-process sim:// fake
    from .sources import close_source

    accel = open_ni_source(cfg, opts.daq, take_over=opts.take_over)
    try:  # a refusal from here on closes the NI source (the recorder's exit stack is not entered yet)
        warnings = preflight_warnings(cfg)
        gps = None
        if cfg.gps.port:
            from gps.serial_source import SerialReceiver

            gps = SerialReceiver(cfg.gps.port, cfg.gps.baud, rate_hz=cfg.gps.rate_hz, usb_id=cfg.gps.usb_id_pair)
    except BaseException:
        close_source(accel)
        raise
    return accel, gps, {"warnings": warnings}


#: Sensitivities outside this range (mV per m/s²) are accepted but questioned: a B&K 4514 is
#: about 10; 98 would be its value in mV/g entered in the wrong unit.
PLAUSIBLE_SENSITIVITY_MV_PER_MS2 = (1.0, 50.0)


def preflight_warnings(cfg: RecordingConfig) -> list[str]:
    """What a real run should hear before it starts, without refusing to record. The recorder
    prints them and records them as WARNING events once the pre-flight checks have passed."""
    out = []
    lo, hi = PLAUSIBLE_SENSITIVITY_MV_PER_MS2
    for ch in cfg.channels:
        if not lo <= ch.sensitivity_mv_per_ms2 <= hi:
            out.append(f"channel {ch.name}: sensitivity {ch.sensitivity_mv_per_ms2:g} mV/(m/s²) is unusual for an IEPE "
                       "accelerometer on a carbody (a B&K 4514 is about 10; is it in mV/g?)")
    if not cfg.gps.port:
        out.append("no GPS port configured (gps.port / --gps-port): the samples will have no speed")
    else:  # resolves "auto", accepts COM names, refuses a port it cannot open (gps.PortError, exit 2)
        from gps.serial_source import preflight_port

        out.extend(preflight_port(cfg.gps.port, cfg.gps.baud, cfg.gps.rate_hz, usb_id=cfg.gps.usb_id_pair))
    return out


def default_session_dir(cfg: RecordingConfig) -> Path:
    return Path(cfg.recorder.out_dir) / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())


def _check_live_target(opts: RecordOptions, out: Path) -> None:
    live = opts.live
    if live is None or live.mode != "save":
        return
    target = live.path
    if target.suffix != ".rrd":
        raise ConfigError(f"--live-save: {target} should end in .rrd (a Rerun recording)")
    if target.exists():
        raise ConfigError(f"--live-save: {target} already exists; the live view never overwrites a file")
    try:
        inside = target.resolve().is_relative_to(out.resolve())
    except OSError:
        inside = False
    if inside:
        raise ConfigError(f"--live-save: {target} is inside the session folder; a session holds only its parts")


def record(opts: RecordOptions, waveform_factory: WaveformFactory | None = None,
           live_view_factory: LiveViewFactory | None = None, *, stop: threading.Event | None = None) -> tuple[Path, fmt.Closing]:
    """Record one session as ``opts`` say; returns its folder and closing record. Raises ``ConfigError`` /
    ``RecordingError`` for bad input or a refusal before anything is recorded."""
    from .recorder import Recorder

    cfg, raw = load_config(opts.config)
    cfg = _overrides(cfg, opts)
    if opts.fast and not opts.simulate:
        raise ConfigError("record: --fast only applies to --simulate")
    duration = opts.duration
    if duration == math.inf:  # no planned end: until Ctrl-C, SIGTERM or the disk
        duration = None
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"record: --duration must be > 0 (seconds of samples; inf: until stopped), got {duration:g}")
    block_s = cfg.daq.grpc_block_seconds if (opts.daq or "").startswith("grpc://") else cfg.daq.block_seconds
    if duration is not None and duration < block_s:  # a recording holds at least one whole block (docs/cli.md)
        raise ConfigError(f"record: --duration {duration:g} s is shorter than one block of samples ({block_s:g} s): "
                          "give at least that")
    opts = dataclasses.replace(opts, duration=duration)
    out = Path(opts.out) if opts.out else default_session_dir(cfg)
    _check_live_target(opts, out)
    if out.exists():  # (the recorder's pre-flight says it too; before a live view is opened)
        from . import RecordingError

        raise RecordingError(f"{out}: already exists; a session folder is never overwritten or appended to")
    taps = []
    if opts.live is not None:
        if live_view_factory is None:
            raise ConfigError("record: no live view in this installation (it comes with carbody's processing package)")
        taps.append(live_view_factory(opts.live, cfg))
    accel, gps, rec_opts = build_sources(cfg, opts, waveform_factory)
    status = None if opts.quiet else _status_printer()
    rec = Recorder(cfg, out, accel, gps, config_bytes=raw, status=status, taps=taps,
                   mark_keys=opts.mark_keys and not opts.fast, **rec_opts)
    try:
        from .power import inhibit_sleep  # a real run keeps the laptop awake (logger/power.py)

        awake = inhibit_sleep("carbody record").acquire(warn=False) if not opts.simulate else None
        if awake is not None and not awake.active:  # said (and recorded) once the pre-flight passed
            rec.warnings = (*rec.warnings, f"sleep not inhibited: {awake.detail}")
        with awake or contextlib.nullcontext():
            closing = rec.run(duration_s=opts.duration, stop_event=stop)
    except BaseException:
        for tap in taps:  # refused before recording: the viewer/file must not stay open
            try:
                tap.close()
            except Exception:  # noqa: BLE001
                pass
        if opts.live is not None and opts.live.mode == "save" and opts.live.path is not None:
            opts.live.path.unlink(missing_ok=True)  # it did not exist before (checked): ours
        raise
    if status is not None and sys.stderr.isatty():
        sys.stderr.write("\n")
    return out, closing


def exit_status(closing: fmt.Closing) -> int:
    """0 success or stopped by the user, 1 the recording failed (disk, source, stall), 3 internal error."""
    if closing.exit_status in ("success", "abort"):
        return 0
    return 3 if closing.failure == "internal" else 1


def cmd_record(opts: RecordOptions, waveform_factory: WaveformFactory | None = None,
               live_view_factory: LiveViewFactory | None = None) -> int:
    """``carbody record``: :func:`record` with SIGINT/SIGTERM as a clean stop, and its summary."""
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        where, closing = record(opts, waveform_factory, live_view_factory, stop=stop)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    kind = {"disk": " [disk/OS error]", "internal": " [internal error]", "source": " [source error]"}.get(closing.failure, "")
    print(f"{where}: {closing.exit_status}{kind} ({closing.reason}); {closing.parts} part(s), "
          f"{closing.samples_per_channel} samples per channel on disk, {closing.lost_samples} lost, "
          f"{closing.valid_fixes}/{closing.fixes} valid fixes"
          + (f", {closing.marks} mark(s)" if closing.marks else ""))
    for verdict in ("dead", "saturated"):
        if closing.extra.get(f"signal_{verdict}"):
            print(f"warning: channel(s) {verdict} during the recording: {closing.extra[f'signal_{verdict}']} (WARNING events say when)")
    return exit_status(closing)


def cmd_mark(session: str, text: str, kind: str = "mark") -> int:
    """``carbody mark``: 0 recorded, 1 not acknowledged by the recorder, 2 no recording there."""
    from .marks import post_mark

    if post_mark(session, text, kind):
        from .marks import escape_text

        print(f"{escape_text(session)}: MARK {escape_text(kind)!r} recorded: {escape_text(text)}")
        return 0
    print(f"{session}: the mark was posted but the recorder did not acknowledge it (has the recording ended?)", file=sys.stderr)
    return 1
