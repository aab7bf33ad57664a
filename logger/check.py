"""``carbody check``: run the measurement chain for a few seconds, without a session, and say if it is fit.

One verdict per item (PASS / WARN / FAIL, or SKIP when it does not apply): device and module,
rate, sensitivity and range, per channel signal present and plausible, IEPE status, samples
contiguous, GPS (when a port is given), disk for the planned duration, host clock resolution,
sleep and USB suspend. Exit 0 when nothing FAILs, 1 when something does; bad input (an
unreadable configuration, a bad address) is exit 2 as everywhere.

Signal thresholds (stated, per channel, on the r.m.s. about the mean — on an AC-coupled input the
mean says nothing): *dead* when the r.m.s. is at most ``DEAD_FACTOR`` × the module's noise floor
(NI 9233: 30 µV r.m.s. idle-channel noise, inferred from its specifications; in m/s² through the
sensitivity); *saturated* when a sample reaches ``SATURATION_FRACTION`` of the input range. The
first ``daq.settle_seconds`` after the start are not judged (IEPE bias settling).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import ConfigError
from .config import RecordingConfig, load_config

NOISE_FLOOR_V_RMS = {"NI 9233": 30e-6}  # idle-channel noise (inferred: NI 9233 specifications)
DEAD_FACTOR = 2.0
SATURATION_FRACTION = 0.98
MAX_CLOCK_RESOLUTION_NS = 1_000_000  # timestamps need ≤ 1 ms (issue 11 item 7)
DEFAULT_DURATION_S = 4 * 3600.0
#: Version of `carbody check --json` (a new key is not a new version; a changed or removed one is).
CHECK_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Item:
    name: str
    verdict: str  # PASS | WARN | FAIL | SKIP
    detail: str

    def as_dict(self) -> dict[str, str]:
        return {"name": self.name, "verdict": self.verdict, "detail": self.detail}


def overall(items: list[Item]) -> str:
    verdicts = {i.verdict for i in items}
    return "FAIL" if "FAIL" in verdicts else "WARN" if "WARN" in verdicts else "PASS"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "check", help="pre-run check of the chain (DAQ, signal, GPS, disk, clock, sleep); no session",
        description="Run the measurement chain for --seconds without creating a session and print a verdict "
                    "per item. Exit 0 when nothing FAILs, 1 when something does, 2 for bad input.")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: logger/default.toml)")
    p.add_argument("--daq", metavar="ADDRESS", default="",
                   help="local | grpc://HOST:PORT | sim:// (default: daq.address, empty = local driver)")
    p.add_argument("--gps-port", metavar="PORT", help="GPS serial port (overrides gps.port; 'auto' by USB id)")
    p.add_argument("--seconds", type=float, default=10.0, help="seconds of signal to judge (default 10)")
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="SECONDS",
                   help="planned recording length for the disk check (default 4 h)")
    p.add_argument("--out-dir", metavar="DIR", help="where sessions will go (default recorder.out_dir)")
    p.add_argument("--take-over", action="store_true", help="clear a leftover gRPC session of this recording's name")
    p.add_argument("--json", action="store_true", help='print {"verdict", "items": [{"name", "verdict", "detail"}]}')
    p.set_defaults(func=cmd_check)


def cmd_check(args) -> int:
    cfg, _raw = load_config(args.config)
    if args.gps_port is not None:
        cfg = dataclasses.replace(cfg, gps=dataclasses.replace(cfg.gps, port=args.gps_port))
    if not args.seconds > 0 or not math.isfinite(args.seconds):
        raise ConfigError(f"check: --seconds must be > 0, got {args.seconds:g}")
    if not args.duration > 0:
        raise ConfigError(f"check: --duration must be > 0, got {args.duration:g}")
    items = run_check(cfg, daq=args.daq, seconds=args.seconds, duration_s=args.duration,
                      out_dir=args.out_dir or cfg.recorder.out_dir, take_over=args.take_over,
                      progress=None if args.json else _progress)
    verdict = overall(items)
    if args.json:
        print(json.dumps({"schema_version": CHECK_SCHEMA_VERSION, "verdict": verdict, "items": [i.as_dict() for i in items]},
                         indent=2, ensure_ascii=False))
    else:
        for i in items:
            print(f"{i.verdict:<5} {i.name:<28} {i.detail}")
        print(f"verdict: {verdict}")
    return 1 if verdict == "FAIL" else 0


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_check(cfg: RecordingConfig, *, daq: str = "", seconds: float = 10.0, duration_s: float = DEFAULT_DURATION_S,
              out_dir: str = "recordings", take_over: bool = False, progress=None, waveform=None) -> list[Item]:
    """The items, in order. ``daq``: as ``--daq``. Creates no session folder."""
    items: list[Item] = []
    gps_result: dict = {}
    gps_thread = None
    if cfg.gps.port:
        wait_s = seconds + max(0.0, cfg.daq.settle_seconds)
        gps_thread = threading.Thread(target=_gps_probe, args=(cfg, wait_s, gps_result), name="check-gps", daemon=True)
        gps_thread.start()
    items += _daq_items(cfg, daq, seconds, take_over, progress, waveform)
    if gps_thread is not None:
        gps_thread.join(timeout=seconds + cfg.daq.settle_seconds + 30)
        items.append(gps_result.get("item") or Item("GPS", "FAIL", "the GPS probe did not finish"))
    else:
        items.append(Item("GPS", "SKIP", "no GPS port given (--gps-port / gps.port): the samples would have no speed"))
    items.append(_disk_item(cfg, out_dir, duration_s))
    items.append(_clock_item())
    items.append(_sleep_item())
    return items


# ---- DAQ ---------------------------------------------------------------------------------------


def _open_failure_item(msg: str) -> str:
    if msg.startswith("daq.sample_rate_hz"):
        return "rate accepted"
    if msg.startswith("channels[") and ("sensitivity" in msg or "range" in msg):
        return "sensitivity and range"
    return "device and module"


DAQ_ITEMS = ("device and module", "rate accepted", "sensitivity and range")


def _daq_items(cfg, daq, seconds, take_over, progress, waveform) -> list[Item]:
    from .daq_source import open_ni_source

    src = open_ni_source(cfg, daq, take_over=take_over, waveform=waveform)  # bad address: ConfigError (exit 2)
    try:
        if progress:
            progress(f"check: opening the NI chain ({daq or cfg.daq.address or 'local driver'}) …")
        src.open()
    except ConfigError as exc:
        src.close()
        failed = _open_failure_item(str(exc))
        out = [Item(name, "FAIL" if name == failed else "SKIP", str(exc) if name == failed else "not reached")
               for name in DAQ_ITEMS]
        return out + [Item("signal", "SKIP", "the DAQ could not be opened"),
                      Item("samples contiguous", "SKIP", "the DAQ could not be opened")]
    try:
        return _acquire_items(cfg, src, seconds, progress)
    finally:
        src.close()


def _acquire_items(cfg, src, seconds, progress) -> list[Item]:
    chans = src.channels
    c0 = chans[0]
    items = [Item("device and module", "PASS",
                  f"{c0.extra.get('chassis', '?')} (serial {c0.extra.get('chassis_serial', '?')}) with "
                  + ", ".join(sorted({f'{c.daq_module} (serial {c.daq_serial}) at {c.physical_channel.split("/")[0]}'
                                      for c in chans})) + f" via {c0.extra.get('daq_address', '?')}"),
             Item("rate accepted", "PASS", f"{cfg.daq.sample_rate_hz:g} S/s asked, {src.sample_rate_hz:g} S/s read back")]
    sens = []
    verdict = "PASS"
    for ch, d in zip(cfg.channels, chans):
        rng = float(d.extra.get("range_ms2", "0") or 0)
        v = rng * ch.sensitivity_mv_per_ms2 * 1e-3
        sens.append(f"{ch.name}: {ch.sensitivity_mv_per_ms2:g} mV/(m/s²), ±{rng:.4g} m/s² "
                    f"({'derived' if d.extra.get('range_derived') == 'true' else 'set'}, {v:.3g} V)")
        if ch.sensitivity_confirmed:
            verdict = "WARN"
            sens[-1] += " — outside the plausible range, confirmed by the operator"
    items.append(Item("sensitivity and range", verdict, "; ".join(sens)))
    settle = max(0.0, cfg.daq.settle_seconds)
    got: list = []
    lock = threading.Lock()

    def sink(item):
        with lock:
            got.append(item)

    if progress:
        progress(f"check: acquiring {settle:g} s (settling, not judged) + {seconds:g} s …")
    t_start = time.monotonic()
    src.start(sink)
    deadline = t_start + settle + seconds + 0.5
    while time.monotonic() < deadline:
        time.sleep(0.05)
    src.stop()
    with lock:
        items_got = list(got)
    blocks = [b for b in items_got if hasattr(b, "samples")]
    faults = [e for e in items_got if getattr(e, "kind", "") not in ("", "SETTLING")]
    rate = src.sample_rate_hz
    skip = int(round(settle * rate))
    judged = [b for b in blocks if b.first_sample_index >= skip]
    n_judged = sum(b.n_samples for b in judged)
    if not judged:
        items.append(Item("signal", "FAIL", f"no samples after the {settle:g}-s settling interval"))
    else:
        data = np.concatenate([b.samples for b in judged], axis=1)
        for k, (ch, d) in enumerate(zip(cfg.channels, chans)):
            items.append(_signal_item(ch, d, data[k]))
    items.append(Item("IEPE status", "SKIP", f"the {c0.daq_module} reports no IEPE open/short status; "
                      "the signal check stands in for it"))
    idx = [b.first_sample_index for b in blocks]
    ends = [b.first_sample_index + b.n_samples for b in blocks]
    contiguous = all(a == b for a, b in zip(ends[:-1], idx[1:])) and (not idx or idx[0] == 0)
    expected = seconds * rate
    if faults:
        items.append(Item("samples contiguous", "FAIL", "; ".join(f"{e.kind}: {e.message}" for e in faults[:3])))
    elif not contiguous:
        items.append(Item("samples contiguous", "FAIL", "sample indices jump without a fault event"))
    elif n_judged < 0.9 * expected:
        items.append(Item("samples contiguous", "FAIL", f"{n_judged} samples per channel in {seconds:g} s, "
                          f"expected {expected:.0f}"))
    else:
        items.append(Item("samples contiguous", "PASS", f"{sum(b.n_samples for b in blocks)} samples per channel, "
                          "no gap, no fault"))
    return items


@dataclass(frozen=True)
class SignalJudgement:
    """The verdict on a stretch of one channel's signal: ``ok``, ``dead`` or ``saturated``."""

    verdict: str
    text: str  # "r.m.s. … m/s², peak … m/s²[: why]"


def judge_signal(rms: float, peak: float, *, sensitivity_mv_per_ms2: float, daq_module: str = "",
                 range_ms2: float = 0.0) -> SignalJudgement:
    """The signal test (pure): *dead* when the r.m.s. about the mean is at most ``DEAD_FACTOR``
    × the module's noise floor (in m/s² through the sensitivity), *saturated* when the peak
    reaches ``SATURATION_FRACTION`` of the ±range (0: unknown, not judged). Used by
    ``carbody check`` and by the recorder on the running signal."""
    floor = NOISE_FLOOR_V_RMS.get(daq_module, NOISE_FLOOR_V_RMS["NI 9233"]) / (sensitivity_mv_per_ms2 * 1e-3)
    text = f"r.m.s. {rms:.4g} m/s², peak {peak:.4g} m/s²"
    if rms <= DEAD_FACTOR * floor:
        return SignalJudgement("dead", f"{text}: at the module's noise floor (≤ {DEAD_FACTOR:g} × {floor:.2g} m/s²): "
                               "dead — sensor or cable unplugged?")
    if range_ms2 and peak >= SATURATION_FRACTION * range_ms2:
        return SignalJudgement("saturated", f"{text}: reaches the ±{range_ms2:.4g} m/s² range: saturated")
    return SignalJudgement("ok", text)


def signal_stats(x: np.ndarray) -> tuple[float, float]:
    """(r.m.s. about the mean, peak |x|) of one channel's samples."""
    return float(np.sqrt(np.mean((x - x.mean()) ** 2))), float(np.max(np.abs(x)))


def _signal_item(ch, d, x: np.ndarray) -> Item:
    rms, peak = signal_stats(x)
    j = judge_signal(rms, peak, sensitivity_mv_per_ms2=ch.sensitivity_mv_per_ms2, daq_module=d.daq_module,
                     range_ms2=float(d.extra.get("range_ms2", "0") or 0))
    return Item(f"signal {ch.name}", "PASS" if j.verdict == "ok" else "FAIL", j.text)


# ---- GPS ---------------------------------------------------------------------------------------


def _gps_probe(cfg, seconds: float, result: dict) -> None:
    """Listen on the port for ``seconds`` through the gps package's public API."""
    try:
        from gps import serial_source
        from gps.fix import FixAssembler
    except ImportError as exc:  # pragma: no cover
        result["item"] = Item("GPS", "FAIL", f"the GPS package cannot be used: {exc}")
        return
    port = cfg.gps.port
    checker = getattr(serial_source, "check_port", None)
    if checker is not None:
        pc = checker(port, cfg.gps.baud)
        if not pc.ok:
            result["item"] = Item("GPS", "FAIL", pc.message)
            return
        port = pc.device or port
    lines: list = []
    rec = serial_source.SerialReceiver(port, cfg.gps.baud, rate_hz=cfg.gps.rate_hz)
    rec.start(lines.append)
    time.sleep(seconds)
    rec.stop()
    raw = [x for x in lines if hasattr(x, "data")]
    asm = FixAssembler()
    fixes = []
    for line in raw:
        fixes += asm.feed_line(line.data, line.receive_time_ns)
    fixes += asm.flush()
    valid = [f for f in fixes if f.valid]
    speeds = [f.speed_mps for f in valid if f.speed_mps is not None]
    if not raw:
        result["item"] = Item("GPS", "FAIL", f"{port}: no NMEA line in {seconds:g} s (receiver silent or not there)")
    elif not valid:
        result["item"] = Item("GPS", "WARN", f"{port}: {len(raw)} lines, no valid fix yet (sky view? cold start?)")
    elif not speeds:
        result["item"] = Item("GPS", "WARN", f"{port}: {len(valid)} valid fixes but no speed")
    else:
        result["item"] = Item("GPS", "PASS", f"{port}: {len(raw)} lines, {len(valid)} valid fixes, speed "
                              f"{speeds[-1] * 3.6:.1f} km/h")


# ---- host --------------------------------------------------------------------------------------


def _disk_item(cfg, out_dir: str, duration_s: float) -> Item:
    probe = Path(out_dir)
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        free = shutil.disk_usage(probe).free
    except OSError as exc:
        return Item("disk", "FAIL", f"{out_dir}: {exc.strerror or exc}")
    n = len(cfg.channels)
    need = cfg.recorder.min_free_bytes + int(duration_s * cfg.daq.sample_rate_hz * 4 * n * 1.05)
    text = (f"{free / 1e9:.1f} GB free at {probe}; {duration_s / 3600:.3g} h at {cfg.daq.sample_rate_hz:g} S/s × {n} "
            f"channels needs {need / 1e9:.2f} GB")
    if free < need:
        return Item("disk", "FAIL", text)
    if free < 1.5 * need:
        return Item("disk", "WARN", text + " (less than 1.5× the need)")
    return Item("disk", "PASS", text)


def clock_resolution_ns() -> int:
    """Resolution of the host clock the recorder and the sources stamp with (gps.clock)."""
    from gps import clock

    return int(clock.resolution_ns())


def _clock_item() -> Item:
    r = clock_resolution_ns()
    text = f"host clock resolution {r / 1e3:.3g} µs"
    return Item("host clock", "PASS" if r <= MAX_CLOCK_RESOLUTION_NS else "FAIL",
                text if r <= MAX_CLOCK_RESOLUTION_NS else text + " (> 1 ms: timestamps would be coarse)")


def _sleep_item() -> Item:
    from .power import inhibit_sleep, usb_autosuspend

    inh = inhibit_sleep("carbody check").acquire(warn=False)
    active, detail = inh.active, inh.detail
    inh.release()
    auto, usb = usb_autosuspend()
    text = f"{detail}; USB: {usb}"
    if auto:
        return Item("sleep and USB suspend", "WARN", text)
    if not active:
        return Item("sleep and USB suspend", "WARN", text + " — set the power plan never to sleep during the run")
    return Item("sleep and USB suspend", "PASS", text)
