"""``carbody lab run``: the stepped-sine acquisition (docs/lab.md).

Three DAQmx tasks in one cDAQ-9174: the accelerometers (NI 9234, IEPE), the force cell (NI 9219,
full bridge: load-cell calibration, offset nulling, shunt calibration) and the drive (NI 9263,
hardware-timed, non-regenerative). The 9234 and the 9219 cannot share a task or a sample clock:
each input task has its own rate; both are armed on the chassis's AO start trigger, so all three
start on the same sample-clock instant. Sample k of a task is at ``t0 + k / rate`` (t0: host time
when the AO task's start returned; with ``--fast`` the device clocks run faster than the host's
and the times are the simulated bench's).

Safety: everything that can be refused (plan, limits, channel types, calibration) is refused
before any output is driven; the drive is a pure function of the AO sample index (ramps, never a
step, never above ``limit_v``); a stop, Ctrl-C, the emergency-stop key and every error path ramp
the drive down (from the next sample not yet written: latency ≤ ``lead_s`` + ``ramp_s``), stop
the task (a stopped AO task holds its last value — 0 after the ramp) and write 0 V on demand.
When the device or its server is gone, the output cannot be commanded: the run keeps trying to
zero it for ``lab.excitation.recover_s`` and says loudly if it could not (the amplifier's interlock is then the
only protection: docs/lab.md).

Crash-safe like the train recording: :class:`logger.recorder.PartWriter` parts, a chunk finalised
and fsynced every ``flush_seconds``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import socket
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gps.clock import time_ns as host_time_ns  # the one host clock (sub-ms on Windows too)

from .. import ConfigError, LoggerError
from .. import format as fmt
from ..recorder import SOFTWARE_VERSION, PartWriter, _strings
from .config import LabConfig
from .plan import DriveSchedule, parse_freqs

log = logging.getLogger(__name__)

LOOP_S = 0.05
MAX_READ = 32768  # wall seconds between two passes of the acquisition loop
ADC_MODE_NAMES = {"high_speed": "HIGH_SPEED", "high_resolution": "HIGH_RESOLUTION",
                  "best_50_hz": "BEST_50_HZ_REJECTION", "best_60_hz": "BEST_60_HZ_REJECTION"}


class LabError(LoggerError):
    """The lab run could not start (refused) or failed."""


#: Every lab task's name: this prefix, the run's session id, its role (accel, force, ao, zero).
#: Named per run so that a restart can find and clear a crashed run's tasks on an NI gRPC Device
#: Server, where sessions persist until cleared (grpc-device ``session_repository.cpp``).
TASK_PREFIX = "carbody-lab-"
#: The run keeps the names of its tasks in ``.carbody-lab-<session id>.tasks.json`` beside its
#: session folder, touched every ``flush_seconds``; a file untouched this long is a crashed run's.
REGISTRY_STALE_S = 10.0
REGISTRY_GLOB = ".carbody-lab-*.tasks.json"
#: Windows gives a console process about 5 s after CTRL_CLOSE_EVENT before it ends it (Microsoft,
#: "HandlerRoutine callback function"): the handler waits this long for the output to be at 0 V.
CONSOLE_CLOSE_WAIT_S = 4.5
#: CTRL_CLOSE_EVENT, CTRL_LOGOFF_EVENT, CTRL_SHUTDOWN_EVENT (wincon.h): the console is going away.
CONSOLE_GOING_EVENTS = (2, 5, 6)


def _console_ctrl(run: "LabRun", stop: threading.Event, ctrl_type: int, wait_s: float = CONSOLE_CLOSE_WAIT_S) -> bool:
    """A Windows console control event (the window closed, log-off, shut-down): emergency stop,
    then hold the process until the output is at 0 V (or ``wait_s``). Ctrl-C / Ctrl-Break
    (0, 1) are left to Python's SIGINT / SIGBREAK handlers (returns False)."""
    if ctrl_type not in CONSOLE_GOING_EVENTS:
        return False
    run.estop_event.set()
    stop.set()
    run.output_safe.wait(wait_s)
    return True


def install_stop_handlers(run: "LabRun", stop: threading.Event) -> Callable[[], None]:
    """SIGINT and SIGTERM set ``stop`` (the drive ramps down); on Windows also SIGBREAK
    (Ctrl-Break) and the console's close / log-off / shut-down events, which end the process a
    few seconds later whatever it does (``SetConsoleCtrlHandler``). Returns the undo function."""
    import signal

    def on_signal(signum, frame):
        stop.set()

    sigs = [signal.SIGINT, signal.SIGTERM]
    if sys.platform == "win32":
        sigs.append(signal.SIGBREAK)  # type: ignore[attr-defined]
    old = {s: signal.signal(s, on_signal) for s in sigs}
    undo_console = None
    if sys.platform == "win32":  # pragma: no cover - CI is Linux; tests/lab/test_lab_safety.py runs it on Windows
        import ctypes

        routine = ctypes.WINFUNCTYPE(ctypes.c_int, ctypes.c_uint)(lambda t: int(_console_ctrl(run, stop, int(t))))
        kernel32 = ctypes.windll.kernel32  # type: ignore[attr-defined]
        if kernel32.SetConsoleCtrlHandler(routine, True):
            def undo_console():
                kernel32.SetConsoleCtrlHandler(routine, False)
        run._console_routine = routine  # keep the callback alive as long as the run

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)
        if undo_console is not None:
            undo_console()

    return restore


class _Housekeeper:
    """Everything slow the drive's thread must not wait for: the fsync of the part (a disk can
    stall for seconds), the status line (a paused console blocks its writer), closing a rotated
    part, and the heartbeat of the run's task registry. One thread; requests coalesce."""

    def __init__(self, run: "LabRun"):
        self.run = run
        self._cv = threading.Condition()
        self._sync = None
        self._status: str | None = None
        self._close: list = []
        self._done = False
        self.fsyncs = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="lab-housekeeping", daemon=True)
        self._thread.start()

    def request(self, part, status: str | None = None) -> None:
        with self._cv:
            self._sync = part
            if status is not None:
                self._status = status
            self._cv.notify()

    def close_later(self, part, closing: dict) -> None:
        with self._cv:
            self._close.append((part, closing))
            self._cv.notify()

    def _main(self) -> None:
        while True:
            with self._cv:
                while not (self._done or self._sync or self._status or self._close):
                    self._cv.wait()
                part, self._sync = self._sync, None
                status, self._status = self._status, None
                close, self._close = self._close, []
                done = self._done
            try:
                for old, closing in close:
                    old.close(closing)
                if part is not None:
                    with self.run._part_lock:  # the part is not closed under us
                        if not part._file.closed:
                            os.fsync(part._file.fileno())
                            self.fsyncs += 1
                self.run._touch_registry()
                if status is not None and self.run.status is not None:
                    self.run.status(status)
            except Exception as exc:  # noqa: BLE001 - said once the drive is safe
                self.error = self.error or exc
                log.warning("lab housekeeping: %s", exc)
            if done:
                return

    def stop(self) -> None:
        with self._cv:
            self._done = True
            self._cv.notify()
        self._thread.join(timeout=30)


def schedule_for(cfg: LabConfig) -> DriveSchedule:
    p, ex = cfg.lab.plan, cfg.lab.excitation
    return DriveSchedule(parse_freqs(p.freqs), rate_hz=ex.rate_hz, amplitude_v=ex.amplitude_v, limit_v=ex.limit_v,
                         repeats=p.repeats, seconds=p.seconds, ramp_s=p.ramp_s, settle_s=p.settle_s,
                         settle_cycles=p.settle_cycles, gap_s=p.gap_s)


class LabRun:
    """One stepped-sine session. ``address``: "" local driver, ``grpc://HOST:PORT``, ``sim://``
    (an in-process simulated bench, ``bars`` choosing its configuration). ``fast``: only against
    a simulated bench, whose clocks then run :data:`logger.lab.sim_devices.FAST_SPEEDUP` × faster."""

    def __init__(self, cfg: LabConfig, out: str | Path, *, address: str = "", fast: bool = False, bars: bool = False,
                 config_bytes: bytes = b"", stop_event: threading.Event | None = None,
                 status: Callable[[str], None] | None = None, sim_faults=(), sim_hardware=None,
                 confirm_no_interlock: bool = False, registry_dir: str | Path | None = None):
        self.cfg = cfg
        self.out = Path(out)
        self.address = address if address != "local" else ""
        self.fast = fast
        self.bars = bars
        self.config_bytes = config_bytes
        self.stop_event = stop_event or threading.Event()
        self.estop_event = threading.Event()
        self.status = status
        self.sim_faults = sim_faults
        self.sim_hardware = sim_hardware
        self.schedule = schedule_for(cfg)
        self.session_id = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + uuid.uuid4().hex[:6]
        self._nd: Any = None  # the nidaqmx module (logger.nidaq.nidaqmx_module)
        self._channel: Any = None
        self._conn: Any = None  # logger.nidaq._Connection (gRPC channel with call deadlines)
        self._target = ""
        self._sim: Any = None
        self.tasks: dict[str, Any] = {}
        self.part: PartWriter | None = None
        self._part_index = -1
        self.k_written = 0
        self.t0_ns = 0
        self.counts = {"accel": 0, "force": 0, "excitation": 0, "steps": 0, "events": 0}
        self.shunt_gain_adjust: float | None = None
        self.initial_ratio: float | None = None
        self.output_zeroed = False
        self.ao_phys = cfg.lab.excitation.physical_channel
        self.speedup = 1.0
        self._generated_cache = 0  # AO samples generated, as last read
        #: ``lab.amplifier.interlock`` is empty: run anyway only when the operator confirmed it
        #: (``carbody lab run --confirm-no-interlock``); a simulated bench needs no confirmation.
        self.confirm_no_interlock = confirm_no_interlock
        #: Set once the output is at 0 V for good (or the run gave up): a console-close handler waits for it.
        self.output_safe = threading.Event()
        self.registry_dir = Path(registry_dir) if registry_dir is not None else (self.out.parent if str(self.out.parent) else Path("."))
        self.registry_path = self.registry_dir / f".carbody-lab-{self.session_id}.tasks.json"
        self.task_names: list[str] = []
        self._part_lock = threading.RLock()
        self._housekeeper: _Housekeeper | None = None
        self._notes: list[tuple[str, str]] = []  # events said before the part exists
        self._all_simulated = False
        self._zeroed_at_start = False
        self.quiet_held_v: list[float] = []  # |last written sample| of each write ahead (truth for tests)

    # ---------------------------------------------------------------- connection and checks
    def _connect(self) -> None:
        from ..nidaq import nidaqmx_module, parse_address

        if self.fast and not self.address.startswith(("sim://", "grpc://")):
            raise ConfigError("lab run: --fast applies only to the simulated bench (--daq sim:// or the "
                              "`carbody sim-daq --lab --fast` server)")
        self._nd = nidaqmx_module()
        if self.address == "sim://":
            from .sim_devices import FAST_SPEEDUP, BenchHardware, LabFakeServer

            hw = self.sim_hardware or BenchHardware(bars=self.bars, speedup=FAST_SPEEDUP if self.fast else 1.0)
            self._sim = LabFakeServer(0, hardware=hw, faults=self.sim_faults).start()
            target = self._sim.address
        else:
            target = parse_address(self.address)
        if target:
            self._target = target
            self._open_channel()

    def _open_channel(self) -> None:
        """A gRPC channel whose every call has a deadline (logger.nidaq's interceptor: nidaqmx
        passes none, so a server that stops answering would hold the drive's thread for ever)."""
        from ..nidaq import GRPC_PREFIX, grpc_connection

        if self._conn is not None:
            self._conn.close()
        self._conn = grpc_connection(GRPC_PREFIX + self._target)
        self._channel = self._conn.channel

    def _opts(self, name: str = ""):
        if self._channel is None:
            return None
        return self._nd.GrpcSessionOptions(self._channel, name)

    def _task(self, role: str):
        """A task named ``carbody-lab-<session id>-<role>`` (local driver and gRPC alike), listed in
        the run's registry before it is created so that a crash leaves its name behind."""
        name = f"{TASK_PREFIX}{self.session_id}-{role}"
        if name not in self.task_names:
            self.task_names.append(name)
            self._write_registry()
        opts = self._opts(name)
        return self._nd.Task(name, grpc_options=opts) if opts is not None else self._nd.Task(name)

    # ---------------------------------------------------------------- the task registry
    def _write_registry(self) -> None:
        # The local driver clears a dead process's tasks itself; the in-process fake dies with us.
        if self._channel is None or self._sim is not None:
            return
        try:
            self.registry_dir.mkdir(parents=True, exist_ok=True)
            tmp = self.registry_path.with_suffix(".tmp")
            tmp.write_text(json.dumps({"session_id": self.session_id, "target": self._target,
                                       "host": socket.gethostname(), "tasks": self.task_names}))
            os.replace(tmp, self.registry_path)
        except OSError as exc:
            log.warning("cannot write the lab task registry %s: %s", self.registry_path, exc)

    def _touch_registry(self) -> None:
        if self._channel is not None and self._sim is None and self.registry_path.exists():
            os.utime(self.registry_path)

    def _remove_registry(self) -> None:
        try:
            self.registry_path.unlink()
        except OSError:
            pass

    def clear_leftover_tasks(self) -> list[str]:
        """Clear the tasks a crashed lab run left on this gRPC server (its registry beside the
        session folders untouched for :data:`REGISTRY_STALE_S`): a task left running keeps the
        NI 9263 reserved (−50103) and its output where it stopped. Returns the names cleared."""
        if self._conn is None:
            return []
        cleared = []
        for path in sorted(self.registry_dir.glob(REGISTRY_GLOB)):
            if path == self.registry_path:
                continue
            try:
                age = time.time() - path.stat().st_mtime
                info = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            if age < REGISTRY_STALE_S or info.get("target") != self._target:
                continue  # a live run (or another server's)
            for name in info.get("tasks", []):
                if not str(name).startswith(TASK_PREFIX):
                    continue
                try:
                    self._nd.Task(name, grpc_options=self._conn.grpc_options(name, "attach")).close()
                    cleared.append(name)
                except (self._nd.errors.DaqError, self._nd.errors.RpcError) as exc:
                    log.debug("leftover task %s: %s", name, _one_line(exc))  # already gone
            try:
                path.unlink()
            except OSError:
                pass
            if cleared:
                self._notes.append(("WARNING", f"cleared {len(cleared)} task(s) left on the server by the crashed lab run "
                                               f"{info.get('session_id', '?')}: {', '.join(cleared)}"))
        return cleared

    def _device(self, name: str):
        return self._nd.system.Device(name, grpc_options=self._opts())

    def check_devices(self) -> dict[str, dict[str, str]]:
        """Module types and channels, before any task exists (ConfigError: one line)."""
        errors = self._nd.errors
        lab = self.cfg.lab
        want = [(lab.excitation.physical_channel, lab.excitation.module_model, "ao")]
        want += [(c.physical_channel, lab.accel.module_model, "ai") for c in lab.accel.channels]
        want.append((lab.force.physical_channel, lab.force.module_model if lab.force.kind == "bridge" else lab.accel.module_model, "ai"))
        found: dict[str, dict[str, str]] = {}
        simulated = []
        for phys, model, kind in want:
            dev = phys.partition("/")[0]
            try:
                d = self._device(dev)
                product = d.product_type
                chans = (d.ao_physical_chans if kind == "ao" else d.ai_physical_chans).channel_names
                found[dev] = {"product_type": product, "serial": f"{d.serial_num:X}"}
                try:
                    simulated.append(bool(d.is_simulated))
                except errors.DaqError:
                    simulated.append(False)
            except errors.DaqNotFoundError:  # no NI-DAQmx driver on this computer (nidaqmx's own check)
                raise ConfigError("lab run: NI-DAQmx is not installed on this computer (use --daq grpc://HOST:PORT for "
                                  "an NI gRPC Device Server, or --daq sim:// for the simulated bench)") from None
            except errors.DaqError as exc:
                raise ConfigError(f"lab: device {dev!r} not found ({_one_line(exc)})") from None
            except errors.RpcError as exc:
                raise ConfigError(f"lab: NI gRPC Device Server not reachable ({_one_line(exc)})") from None
            if kind == "ao" and product != model:
                raise ConfigError(f"lab.excitation.physical_channel: {phys} is on a {product or 'unknown module'}, "
                                  f"not an analog output module ({model})")
            if product != model:
                raise ConfigError(f"lab: {dev} is a {product or 'unknown module'}, the configuration expects an {model}")
            if phys not in chans:
                raise ConfigError(f"lab: {phys} does not exist (the {product} {dev} has {', '.join(chans) or 'none'})")
        self._all_simulated = bool(simulated) and all(simulated)
        if self.fast and not all(simulated):
            raise ConfigError("lab run: --fast applies only to the simulated bench (a device here is not simulated)")
        return found

    # ---------------------------------------------------------------- tasks
    def _configure(self) -> None:
        nd = self._nd
        c = nd.constants
        lab = self.cfg.lab
        buf_s = 300.0 if self.fast else 20.0  # device seconds the host may fall behind on the inputs
        acc = self._task("accel")
        self.tasks["accel"] = acc
        for ch in lab.accel.channels:
            acc.ai_channels.add_ai_accel_chan(
                ch.physical_channel, name_to_assign_to_channel=ch.name, min_val=-ch.range_ms2, max_val=ch.range_ms2,
                units=c.AccelUnits.METERS_PER_SECOND_SQUARED, sensitivity=ch.sensitivity_mv_per_ms2 * 9.80665,
                sensitivity_units=c.AccelSensitivityUnits.MILLIVOLTS_PER_G,
                current_excit_source=c.ExcitationSource.INTERNAL, current_excit_val=ch.iepe_current_a)
        acc.timing.cfg_samp_clk_timing(lab.accel.sample_rate_hz, sample_mode=c.AcquisitionType.CONTINUOUS,
                                       samps_per_chan=int(lab.accel.sample_rate_hz * buf_s))
        self.accel_rate = float(acc.timing.samp_clk_rate)
        if abs(self.accel_rate - lab.accel.sample_rate_hz) > 1e-6 * self.accel_rate:
            raise ConfigError(f"lab.accel.sample_rate_hz: asked {lab.accel.sample_rate_hz:g}, the NI 9234 runs at {self.accel_rate:g}")
        f = lab.force
        frc = self._task("force")
        self.tasks["force"] = frc
        chan = frc.ai_channels.add_ai_force_bridge_two_point_lin_chan(
            f.physical_channel, name_to_assign_to_channel=f.name, min_val=-f.range_n, max_val=f.range_n,
            units=c.ForceUnits.NEWTONS, bridge_config=c.BridgeConfiguration.FULL_BRIDGE,
            voltage_excit_source=c.ExcitationSource.INTERNAL, voltage_excit_val=f.excitation_v,
            nominal_bridge_resistance=f.bridge_resistance_ohm, first_electrical_val=0.0,
            second_electrical_val=f.rated_output_mv_per_v, electrical_units=c.BridgeElectricalUnits.MILLIVOLTS_PER_VOLT,
            first_physical_val=0.0, second_physical_val=f.capacity_n, physical_units=c.BridgePhysicalUnits.NEWTONS)
        chan.ai_adc_timing_mode = getattr(c.ADCTimingMode, ADC_MODE_NAMES[f.adc_timing_mode])
        frc.timing.cfg_samp_clk_timing(f.sample_rate_hz, sample_mode=c.AcquisitionType.CONTINUOUS,
                                       samps_per_chan=max(100, int(f.sample_rate_hz * buf_s)))
        self.force_rate = float(frc.timing.samp_clk_rate)
        # Calibrations with the drive at zero, before anything is generated.
        if f.offset_nulling:
            frc.perform_bridge_offset_nulling_cal(f.name)
            self.initial_ratio = float(chan.ai_bridge_initial_ratio)
        if f.shunt_cal:
            frc.perform_bridge_shunt_cal(f.name, shunt_resistor_value=f.shunt_resistor_ohm,
                                         shunt_resistor_location=getattr(c.ShuntElementLocation, f.shunt_location),
                                         bridge_resistance=f.bridge_resistance_ohm)
            self.shunt_gain_adjust = float(chan.ai_bridge_shunt_cal_gain_adjust)
        for t in (acc, frc):
            t.triggers.start_trigger.cfg_dig_edge_start_trig(f"/{lab.chassis}/ao/StartTrigger")
        ex = lab.excitation
        ao = self._task("ao")
        self.tasks["ao"] = ao
        ao.ao_channels.add_ao_voltage_chan(ex.physical_channel, name_to_assign_to_channel=ex.name,
                                           min_val=-ex.limit_v, max_val=ex.limit_v)
        # With --fast the device runs `speedup` × faster (and its clock waits for the host's writes).
        self.lead = int(round(ex.lead_s * (self.speedup if self.fast else 1.0) * ex.rate_hz))
        ao.timing.cfg_samp_clk_timing(ex.rate_hz, sample_mode=c.AcquisitionType.CONTINUOUS,
                                      samps_per_chan=4 * self.lead)
        self.ao_rate = float(ao.timing.samp_clk_rate)
        if abs(self.ao_rate - ex.rate_hz) > 1e-6 * ex.rate_hz:
            raise ConfigError(f"lab.excitation.rate_hz: asked {ex.rate_hz:g}, the NI 9263 runs at {self.ao_rate:g}")
        ao.out_stream.regen_mode = c.RegenerationMode.DONT_ALLOW_REGENERATION
        self.writer = nd.stream_writers.AnalogSingleChannelWriter(ao.out_stream, auto_start=False)
        self.readers = {k: nd.stream_readers.AnalogMultiChannelReader(self.tasks[k].in_stream) for k in ("accel", "force")}
        for r in self.readers.values():
            r.verify_array_shape = False
        self.read_pos = {"accel": 0, "force": 0}

    # ---------------------------------------------------------------- the part
    def _header(self, devices: dict) -> dict:
        cfg, lab = self.cfg, self.cfg.lab
        accel_names = [c.name for c in lab.accel.channels]
        session = {"session_id": self.session_id, "part_index": str(self._part_index), "format_version": fmt.FORMAT_VERSION,
                   "software_version": SOFTWARE_VERSION, "kind": "lab", "label": cfg.session.label,
                   "operator": cfg.session.operator, "notes": cfg.session.notes, "host": socket.gethostname(),
                   "sample_rate_hz": repr(self.accel_rate), "channels": ",".join(accel_names),
                   "config_json": json.dumps(cfg.to_dict(), ensure_ascii=False)}
        header = {fmt.META_SESSION: session}
        for ch in lab.accel.channels:
            d = dataclasses.asdict(ch)
            header[fmt.META_CHANNEL_PREFIX + ch.name] = {
                **_strings(d), "topic": fmt.accel_topic(ch.name), "daq_module": lab.accel.module_model,
                "daq_serial": devices.get(ch.physical_channel.partition('/')[0], {}).get("serial", ""),
                "task": "accel", "actual_rate_hz": repr(self.accel_rate), "units": "m/s^2", "coupling": "AC (IEPE)"}
        f = lab.force
        header[fmt.META_CHANNEL_PREFIX + "force." + f.name] = {
            **_strings(dataclasses.asdict(f)), "topic": fmt.force_topic(f.name), "task": "force", "units": "N",
            "actual_rate_hz": repr(self.force_rate),
            "daq_serial": devices.get(f.physical_channel.partition('/')[0], {}).get("serial", ""),
            "shunt_cal_gain_adjust": "" if self.shunt_gain_adjust is None else repr(self.shunt_gain_adjust),
            "offset_nulling_initial_ratio_v_per_v": "" if self.initial_ratio is None else repr(self.initial_ratio)}
        ex = lab.excitation
        header[fmt.META_CHANNEL_PREFIX + "excitation." + ex.name] = {
            **_strings(dataclasses.asdict(ex)), "topic": fmt.excitation_topic(ex.name), "task": "ao", "units": "V",
            "actual_rate_hz": repr(self.ao_rate), "content": "the drive written to the NI 9263 (the amplifier's input)"}
        header[fmt.META_LAB] = {
            "configuration": cfg.session.configuration, "specimen": cfg.session.specimen,
            "chassis": lab.chassis, "chassis_model": lab.chassis_model, "daq_address": self.address or "local",
            "simulated": str(self._sim is not None or self.fast).lower(), "fast": str(self.fast).lower(),
            "bench_bars": str(self.bars).lower() if self._sim is not None else "",
            "accel_channels": ",".join(accel_names), "force_channel": f.name, "excitation_channel": ex.name,
            "response_channel": lab.response_channel, "force_shares_accel_clock": str(f.kind == "iepe").lower(),
            "freqs_hz": ",".join(f"{x:g}" for x in parse_freqs(lab.plan.freqs)), "repeats": str(lab.plan.repeats),
            "seconds": repr(lab.plan.seconds), "amplitude_v": repr(ex.amplitude_v), "limit_v": repr(ex.limit_v),
            "amplifier_model": lab.amplifier.model, "amplifier_gain": repr(lab.amplifier.gain),
            "amplifier_gain_units": lab.amplifier.gain_units, "shaker_model": lab.amplifier.shaker_model,
            "amplifier_interlock": lab.amplifier.interlock, "start_trigger": f"/{lab.chassis}/ao/StartTrigger",
            "time_base": "t0 (host time when the AO start returned) + index / rate" + (
                "; --fast: simulated device clock" if self.fast else ""),
            "devices": json.dumps(devices),
            "output_zeroed_at_start": str(self._zeroed_at_start).lower(),
            "task_names": ",".join(self.task_names)}
        if self._sim is not None:
            header[fmt.META_SIMULATION] = self._sim.hw.params.describe()
        return header

    def _open_part(self) -> None:
        self._part_index += 1
        lab = self.cfg.lab
        topics = [fmt.accel_topic(c.name) for c in lab.accel.channels] + [
            fmt.force_topic(lab.force.name), fmt.excitation_topic(lab.excitation.name), fmt.TOPIC_EVENT]
        self.part = PartWriter(self.out / fmt.PART_PATTERN.format(index=self._part_index), topics,
                               self._header(self.devices), self.config_bytes)

    def _event(self, kind: str, message: str, t_ns: int | None = None, **kw) -> None:
        t = self._device_ns() if t_ns is None else t_ns
        msg = fmt.LoggerEvent(time_ns=t, kind=fmt.event_kind_value(kind), message=message, source="lab",
                              sample_index=kw.get("sample_index", 0), duration_s=kw.get("duration_s", 0.0),
                              tag=kw.get("tag", ""), frequency_hz=kw.get("frequency_hz", 0.0), repeat=kw.get("repeat", 0))
        self.part.write(fmt.TOPIC_EVENT, t, t, msg.SerializeToString())
        self.counts["events"] += 1
        if kind in ("ERROR", "WARNING"):
            log.warning("%s: %s", kind, message)

    def _device_ns(self) -> int:
        return self.t0_ns + int(self._generated_cache / self.ao_rate * 1e9) if self.t0_ns else host_time_ns()

    def _block(self, topic: str, first_index: int, rate: float, samples: np.ndarray) -> None:
        t = self.t0_ns + int(round(first_index / rate * 1e9))
        data = fmt.encode_accel_block(first_sample_time_ns=t, first_sample_index=first_index, sample_rate_hz=rate,
                                      samples=samples, speed_valid=False, speed_mps=0.0, speed_age_s=0.0)
        self.part.write(topic, t, t, data)

    # ---------------------------------------------------------------- the run
    def preflight(self) -> None:
        if self.cfg.lab.force.kind != "bridge":
            raise ConfigError("lab.force.kind = \"iepe\": acquiring a force sensor on the NI 9234 is not implemented yet "
                              "(the analysis computes H1 and coherence for it); use the NI 9219 bridge")
        out = self.out
        if out.exists():
            raise ConfigError(f"{out}: already exists; a session folder is never overwritten or appended to")
        probe = out.parent if str(out.parent) else Path(".")
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        if not os.access(probe, os.W_OK | os.X_OK):
            raise ConfigError(f"{out}: cannot create the session folder ({probe} is not writable)")
        lab = self.cfg.lab
        need = lab.recorder.min_free_bytes + int(self.schedule.duration_s * 4 * 1.05 * (
            lab.accel.sample_rate_hz * len(lab.accel.channels) + lab.force.sample_rate_hz + lab.excitation.rate_hz))
        free = shutil.disk_usage(probe).free
        if free < need:
            raise ConfigError(f"{probe}: not enough free disk: {free / 1e6:.0f} MB free, {need / 1e6:.0f} MB needed")

    def _check_interlock(self) -> None:
        """An empty ``lab.amplifier.interlock`` refuses a run on real hardware unless the operator
        confirmed it (``confirm_no_interlock``): without a hardware interlock nothing stops the
        shaker when the host or its USB link dies (the cDAQ-9174 has no watchdog; docs/lab.md)."""
        if self.cfg.lab.amplifier.interlock.strip() or self.confirm_no_interlock:
            return
        if self._sim is not None or self._all_simulated:
            return
        raise ConfigError("lab.amplifier.interlock: empty — describe the amplifier's hardware interlock (emergency "
                          "stop, heartbeat relay: docs/lab.md) or run with --confirm-no-interlock")

    def _zero_before_start(self) -> None:
        """0 V on the output before anything else (offset nulling included): a value left by a
        crashed run would otherwise stay on the amplifier through the calibrations."""
        try:
            self._on_demand_zero()
        except self._nd.errors.DaqError as exc:
            if getattr(exc, "error_code", 0) == -50103:
                raise ConfigError(f"lab: {self.ao_phys} is reserved by another task (NI-DAQmx error -50103): another "
                                  "lab run, NI MAX's test panel, or a crashed run's task on the server (cleared "
                                  f"automatically once its registry is {REGISTRY_STALE_S:g} s old)") from None
            raise
        self.output_zeroed = False  # the end has to zero it again
        self.output_safe.clear()
        self._zeroed_at_start = True

    def _zero_quietly(self) -> None:
        # Only once the output channel was checked and zeroed at the start: a refusal of the
        # configuration itself (a wrong channel) must not write anywhere.
        if not self._zeroed_at_start:
            return
        try:
            self._on_demand_zero()
        except Exception as exc:  # noqa: BLE001 - a refusal's own cause (device absent) may repeat
            log.debug("zeroing after a refusal: %s", _one_line(exc))

    def run(self) -> dict[str, str]:
        """Refuse (ConfigError) or run the whole plan; returns the closing record."""
        self.preflight()
        self._generated_cache = 0
        try:
            self._connect()
            if self.fast:
                from .sim_devices import FAST_SPEEDUP

                self.speedup = FAST_SPEEDUP
            self.devices = self.check_devices()
            self._check_interlock()
            self.clear_leftover_tasks()
            self._zero_before_start()
            self._configure()
        except BaseException as exc:
            self._close_all()
            self._zero_quietly()  # after every end, a refusal too (nothing was driven: a no-op)
            self._remove_registry()
            self.output_safe.set()
            self._shutdown()
            errors = self._nd.errors if self._nd is not None else None
            if errors is not None and isinstance(exc, (errors.DaqError, errors.RpcError)):
                raise ConfigError(f"lab: {_one_line(exc)}") from None
            raise
        self.out.mkdir(parents=True)
        self.t0_ns = 0
        self._open_part()
        self._event("START", f"lab session {self.session_id}: {len(self.schedule.steps)} recordings, "
                             f"{self.schedule.duration_s:.0f} s of drive", t_ns=host_time_ns())
        for kind, message in self._notes:
            self._event(kind, message, t_ns=host_time_ns())
        self._housekeeper = _Housekeeper(self)
        status, reason = "success", "plan completed"
        try:
            reason2 = self._loop()
            if reason2:
                status, reason = "abort", reason2
        except KeyboardInterrupt:
            status, reason = "abort", "interrupted"
            self._safe_stop("interrupted")
        except Exception as exc:  # every error path ends with the output zeroed (or says it could not)
            status, reason = "fail", _one_line(exc)
            log.error("lab run failed: %s", reason, exc_info=log.isEnabledFor(logging.DEBUG))
            try:
                self._event("ERROR", f"{reason}; ramping the drive down")
            except OSError:
                pass
            self._safe_stop(reason)
        finally:
            self._close_all()
            if self._housekeeper is not None:
                self._housekeeper.stop()
        if not self.output_zeroed:
            status = "fail"
            reason += "; OUTPUT NOT CONFIRMED AT 0 V: switch the amplifier off"
        return self._finish(status, reason)

    def _loop(self) -> str | None:
        ao, writer = self.tasks["ao"], self.writer
        sched = self.schedule
        steps = list(sched.steps)
        next_step = 0
        first = sched.samples(0, min(self.lead, sched.total))
        writer.write_many_sample(first)
        self._write_excitation(0, first)
        self.k_written = len(first)
        for k in ("accel", "force"):
            self.tasks[k].start()
        ao.start()
        self.t0_ns = host_time_ns()
        last_flush = time.monotonic()
        stop_reason = None
        flush_s = self.cfg.lab.recorder.flush_seconds
        while True:
            if (self.stop_event.is_set() or self.estop_event.is_set()) and not sched.aborted:
                stop_reason = "emergency stop (key)" if self.estop_event.is_set() else "stopped by the user"
                end = sched.abort_at(self.k_written)
                self._event("WARNING", f"{stop_reason}: drive ramped down from sample {self.k_written} "
                                       f"(zero from sample {end})")
                self._mark_cut_steps(steps[:next_step])
            generated = int(ao.out_stream.total_samp_per_chan_generated)
            self._generated_cache = generated
            target = min(generated + self.lead, sched.end + self.lead)
            while next_step < len(steps) and steps[next_step].start < min(target, sched.end):
                s = steps[next_step]
                if sched.aborted and s.start + s.n > sched.end:
                    break
                self._event("STEP", f"{s.frequency_hz:g} Hz, repeat {s.repeat}", t_ns=self.t0_ns + int(s.start / self.ao_rate * 1e9),
                            frequency_hz=s.frequency_hz, repeat=s.repeat, duration_s=s.n / self.ao_rate,
                            sample_index=s.start, tag=f"f={s.frequency_hz:g}Hz r={s.repeat}")
                self.counts["steps"] += 1
                next_step += 1
            self._write_ahead(generated, target)
            self._read_inputs()
            if generated >= sched.end + 2 and self._inputs_caught_up(sched.end):
                break
            wall = time.monotonic()
            if wall - last_flush >= flush_s:
                # The chunk goes to the OS here; its fsync, the status line and the registry's
                # heartbeat on the housekeeping thread (a stalled disk or console must not
                # starve the drive: the lead is only 0.5 s).
                self.part.flush()
                last_flush = wall
                self._housekeeper.request(self.part, f"{generated / self.ao_rate:7.1f} / {sched.duration_s:.0f} s "
                                                     f"drive, step {next_step}/{len(steps)}")
                self._maybe_rotate(generated)
            time.sleep(LOOP_S)
        self._zero_and_stop()
        return stop_reason

    def _write_ahead(self, generated: int, target: int) -> None:
        """Write the drive up to ``target``, ending next to a zero crossing (:meth:`DriveSchedule.quiet_end`)
        once at least half a lead is buffered: if the host then stalls past the lead, the
        generation runs out (−200290) holding ≈ 0 V, not up to the amplitude."""
        if target <= self.k_written:
            return
        end = self.schedule.quiet_end(max(self.k_written + 1, generated + self.lead // 2), target)
        if end is None:
            if self.k_written >= generated + self.lead // 2:
                return  # half a lead is buffered: wait for the next crossing (a half period ≤ lead/2 from 2 Hz)
            end = target
        if end <= self.k_written:
            return
        data = self.schedule.samples(self.k_written, end - self.k_written)
        self.writer.write_many_sample(data)
        self._write_excitation(self.k_written, data)
        self.k_written = end
        self.quiet_held_v.append(abs(float(data[-1])))

    def _mark_cut_steps(self, emitted) -> None:
        """A recording already announced whose interval reaches into the ramp down is not a
        steady-state recording: say so (MARK ``step_cut``), the analysis leaves it out."""
        start = self.schedule._abort_at
        for s in emitted:
            if start is not None and s.start + s.n > start:
                self._event("MARK", f"{s.frequency_hz:g} Hz repeat {s.repeat} cut short by the stop", tag="step_cut",
                            frequency_hz=s.frequency_hz, repeat=s.repeat, t_ns=self.t0_ns + int(start / self.ao_rate * 1e9))

    def _inputs_caught_up(self, ao_end: int) -> bool:
        t_end = ao_end / self.ao_rate
        return (self.read_pos["accel"] / self.accel_rate >= t_end) and (self.read_pos["force"] / self.force_rate >= t_end)

    def _read_inputs(self) -> None:
        lab = self.cfg.lab
        for kind, rate in (("accel", self.accel_rate), ("force", self.force_rate)):
            task = self.tasks[kind]
            # At most MAX_READ samples per call (a gRPC message is limited to 4 MB).
            avail = min(int(task.in_stream.avail_samp_per_chan), MAX_READ)
            if avail <= 0:
                continue
            n_ch = len(lab.accel.channels) if kind == "accel" else 1
            buf = np.zeros((n_ch, avail))
            self.readers[kind].read_many_sample(buf, avail, timeout=10.0)
            first = self.read_pos[kind]
            if kind == "accel":
                for i, ch in enumerate(lab.accel.channels):
                    self._block(fmt.accel_topic(ch.name), first, rate, buf[i])
            else:
                self._block(fmt.force_topic(lab.force.name), first, rate, buf[0])
            self.read_pos[kind] += avail
            self.counts[kind] += avail

    def _write_excitation(self, k0: int, data: np.ndarray) -> None:
        self._block(fmt.excitation_topic(self.cfg.lab.excitation.name), k0, self.cfg.lab.excitation.rate_hz, data)
        self.counts["excitation"] += len(data)

    def _maybe_rotate(self, generated: int) -> None:
        minutes = self.cfg.lab.recorder.part_minutes
        if generated / self.ao_rate >= (self._part_index + 1) * minutes * 60.0:
            self._event("ROTATION", f"continues in part {self._part_index + 1:04d}")
            old, closing = self.part, self._closing("continued", "rotation")
            old.flush()
            self._open_part()
            with self._part_lock:
                self._housekeeper.close_later(old, closing)  # its summary and fsync off the drive's thread
            self._event("ROTATION", f"continued from part {self._part_index - 1:04d}")

    # ---------------------------------------------------------------- stopping safely
    def _zero_and_stop(self) -> None:
        """After the drive reached zero (end of the plan or of the abort ramp): stop the AO task
        (it holds its last value, 0) and write 0 V on demand."""
        ao = self.tasks.get("ao")
        if ao is not None:
            ao.stop()
            ao.close()
            self.tasks.pop("ao", None)
        self._on_demand_zero()

    def _on_demand_zero(self) -> None:
        t = self._task("zero")
        try:
            t.ao_channels.add_ao_voltage_chan(self.ao_phys, min_val=-self.cfg.lab.excitation.limit_v,
                                              max_val=self.cfg.lab.excitation.limit_v)
            self._nd.stream_writers.AnalogSingleChannelWriter(t.out_stream, auto_start=True).write_one_sample(0.0)
            t.stop()
        finally:
            t.close()
        self.output_zeroed = True
        self.output_safe.set()

    def _safe_stop(self, why: str) -> None:
        """Ramp the drive down from the next unwritten sample, then zero; if the output task or the
        device is gone, keep trying to zero the output for lab.excitation.recover_s."""
        sched = self.schedule
        try:
            ao = self.tasks["ao"]
            end = sched.abort_at(self.k_written)
            self._mark_cut_steps([s for s in sched.steps if s.start < self.k_written])
            deadline = time.monotonic() + (sched.ramp + 2 * self.lead) / self.ao_rate / self.speedup + 5.0
            while time.monotonic() < deadline:
                generated = int(ao.out_stream.total_samp_per_chan_generated)
                self._generated_cache = generated
                self._write_ahead(generated, min(generated + self.lead, end + self.lead))
                try:
                    self._read_inputs()
                except Exception:  # noqa: BLE001 - the inputs may be what failed; the drive comes first
                    pass
                if generated >= end + 2:
                    break
                time.sleep(LOOP_S)
            self._zero_and_stop()
            self._safe_event("WARNING", f"drive ramped down and zeroed after: {why}")
            return
        except Exception as exc:  # noqa: BLE001 - fall through to recovery
            log.warning("could not ramp the drive down (%s); trying to zero the output", _one_line(exc))
        self._close_all(keep_connection=True)
        self._recover_zero()

    def _recover_zero(self) -> None:
        recover_s = self.cfg.lab.excitation.recover_s
        deadline = time.monotonic() + recover_s
        last = ""
        while time.monotonic() < deadline:
            try:
                if self._channel is not None:  # a fresh channel: no reconnection back-off from the dead one
                    self._open_channel()
                try:
                    self._on_demand_zero()
                except self._nd.errors.DaqError as exc:
                    if getattr(exc, "error_code", 0) != -50103:
                        raise
                    self._device(self.ao_phys.partition("/")[0]).reset_device()  # C Series AO → 0 V
                    self._on_demand_zero()
                self._safe_event("WARNING", "output zeroed by recovery (on-demand write of 0 V)")
                return
            except Exception as exc:  # noqa: BLE001 - the server may come back
                last = _one_line(exc)
                time.sleep(0.5)
        self._safe_event("ERROR", f"could not zero the output within {recover_s:g} s ({last}): "
                                  "the amplifier's interlock is the only protection now")

    def _safe_event(self, kind: str, message: str) -> None:
        try:
            if self.part is not None:
                self._event(kind, message)
        except OSError:
            pass

    def _close_all(self, keep_connection: bool = False) -> None:
        for name in list(self.tasks):
            t = self.tasks.pop(name)
            try:
                t.close()
            except Exception as exc:  # noqa: BLE001 - closing after a fault may fail again
                log.debug("closing %s task: %s", name, exc)
        if keep_connection:
            return

    def _shutdown(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
            self._channel = None
        if self._sim is not None:
            self._sim.stop(grace=0.2)

    def _closing(self, status: str, reason: str) -> dict[str, str]:
        return {"exit_status": status, "reason": reason, "session_id": self.session_id,
                "part_index": str(self._part_index), "parts": str(self._part_index + 1),
                "accel_samples_per_channel": str(self.counts["accel"]), "force_samples": str(self.counts["force"]),
                "excitation_samples": str(self.counts["excitation"]), "steps": str(self.counts["steps"]),
                "events": str(self.counts["events"]), "output_zeroed": str(self.output_zeroed).lower(),
                "samples_per_channel": str(self.counts["accel"]), "lost_samples": "0",
                "end_time_ns": str(self._device_ns())}

    def _finish(self, status: str, reason: str) -> dict[str, str]:
        closing = self._closing(status, reason)
        self.output_safe.set()
        if self._housekeeper is not None and self._housekeeper.error is not None:
            self._safe_event("WARNING", f"housekeeping failed: {self._housekeeper.error}")
        self._remove_registry()
        try:
            self._event("STOP", f"{status}: {reason}")
            self.part.close(closing)
        except OSError as exc:
            log.error("could not close %s: %s", self.part.path, exc)
            self.part.abandon()
        finally:
            self._shutdown()
        return closing


def _one_line(exc: BaseException) -> str:
    code = getattr(exc, "error_code", None)
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip() and not ln.startswith("Status Code")]
    text = "; ".join(lines[:3]) if lines else type(exc).__name__
    return f"NI-DAQmx error {code}: {text}" if code is not None else text


class KeyWatcher:
    """The emergency-stop key: ``e``, Esc or Space in the terminal sets ``estop``; ``q`` sets
    ``stop``. Only when stdin is a terminal; POSIX (termios) and Windows (msvcrt) are handled."""

    def __init__(self, stop: threading.Event, estop: threading.Event):
        self.stop, self.estop = stop, estop
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "KeyWatcher":
        if not sys.stdin.isatty():
            return self
        self._thread = threading.Thread(target=self._run, name="lab-estop-key", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            if os.name == "nt":
                import msvcrt

                while not self._done.is_set():
                    if msvcrt.kbhit():  # type: ignore[attr-defined]
                        self._key(msvcrt.getwch())  # type: ignore[attr-defined]
                    time.sleep(0.05)
                return
            import select
            import termios
            import tty

            fd = sys.stdin.fileno()
            old = termios.tcgetattr(fd)
            tty.setcbreak(fd)
            try:
                while not self._done.is_set():
                    r, _, _ = select.select([fd], [], [], 0.1)
                    if r:
                        self._key(os.read(fd, 1).decode(errors="ignore"))
            finally:
                termios.tcsetattr(fd, termios.TCSADRAIN, old)
        except Exception as exc:  # noqa: BLE001 - no key watcher: Ctrl-C still works
            log.debug("emergency-stop key unavailable: %s", exc)

    def _key(self, ch: str) -> None:
        if ch in ("e", "E", "\x1b", " "):
            self.estop.set()
        elif ch in ("q", "Q"):
            self.stop.set()

    def close(self) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
