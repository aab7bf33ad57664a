"""The simulated bench behind a fake NI gRPC Device Server: a cDAQ-9174 with an NI 9234 (slot 1,
IEPE accelerometers), an NI 9263 (slot 2, analog output → amplifier → shaker) and an NI 9219
(slot 3, the force cell's full bridge), wired to :class:`logger.lab.bench.BenchSimulator`.

The real nidaqmx client code runs against it (``nidaqmx.Task(grpc_options=…)``), as with the NI
helper's fake (:mod:`logger.sim_daq`). Behaviour the lab acquisition depends on, after NI's
documentation (docs/lab.md cites each):

- rates: 9234 = 13.1072 MHz/256/n (coerced up); 9219 ≤ 1/conversion time of its ADC timing mode
  (high speed 10 ms → 100 S/s), refused above (−200077); 9263 ≤ 100 kS/s;
- the 9219 bridge: two-point linear force scaling, full bridge, ±62.5 mV/V input; an unloaded
  unbalance (offset) until offset nulling; a cable gain loss until shunt calibration
  (gain adjust = expected/measured, readable as AI.Bridge.ShuntCal.GainAdjust);
- the 9263, non-regenerative hardware-timed output: samples must be written ahead; when the
  generation runs out of samples it stops with −200290 and **the output holds its last value**;
  a stopped or cleared task holds its last generated value; an on-demand (untimed) write sets the
  output at once; a device reset sets the C Series AO to 0 V ("Initialized States for Terminals
  and Output Channels", NI-DAQmx Help); watchdog timer tasks are refused on the cDAQ-9174
  (NI: the watchdog is available on the cDAQ-9185/9189, X Series and some DIO boards);
- tasks whose start trigger is ``/cDAQ1/ao/StartTrigger`` start on the same sample-clock instant as
  the AO task (the chassis's shared start trigger);
- ``speedup`` runs every device clock that many times faster than the host clock: the documented
  deviation that ``carbody lab run --fast`` relies on (:data:`FAST_SPEEDUP`).

Truth for tests: :attr:`BenchHardware.ao_output_v` (what the 9263 puts out now),
:attr:`BenchHardware.ao_last_written_v`, ``ao_max_abs_v`` (the largest value ever generated), and
the ``state_file`` (JSON, rewritten atomically at every change of the output) which outlives a
killed server: a server restarted on the same file starts with the output the killed one left.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..sim_daq.errors import (ATTRIBUTE_NOT_SUPPORTED, CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK,
                              CAN_NOT_PERFORM_OP_WHEN_NO_DEV_IN_TASK, CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING,
                              CHAN_NOT_IN_TASK, ERROR_STRINGS, GEN_STOPPED_TO_PREVENT_REGEN, INPUT_FIFO_OVERFLOW,
                              INVALID_AO_DATA_WRITE, INVALID_ATTRIBUTE_VALUE, INVALID_DEVICE_ID, INVALID_TASK,
                              MULTI_CHAN_TYPES_IN_TASK, NO_MORE_SPACE, OUTPUT_BUFFER_EMPTY, PHYS_CHAN_MEAS_TYPE,
                              PHYSICAL_CHAN_DOES_NOT_EXIST, RESOURCE_RESERVED, RUNTIME_ABORTED_ROUTING,
                              SAMPLES_CAN_NOT_YET_BE_WRITTEN, SAMPLES_NO_LONGER_AVAILABLE,
                              SAMPLES_NOT_YET_AVAILABLE, TRIG_LINE_NOT_FOUND_ROUTING)
from ..sim_daq.errors import DaqmxFailure as _Failure
from ..sim_daq.service import DaqmxService, GrpcStatus, ServerGoing, serve_until_signal
from .bench import THESIS_BENCH, BenchParams, BenchSimulator
from .config import NI9219_CONVERSION_S, NI9234_RATES_HZ

log = logging.getLogger(__name__)

#: Device clocks run this many times faster than the host's with ``--fast`` (documented deviation).
FAST_SPEEDUP = 100.0
PHYSICS_RATE_HZ = 4096.0  # the bench is stepped at this rate (force/accel consistent to < 1e-4 at 20 Hz)
IDLE_SKIP_S = 20.0
START_TRIGGER = "/cDAQ1/ao/StartTrigger"

MS2 = 12470  # AccelUnits.METERS_PER_SECOND_SQUARED
MILLIVOLTS_PER_G = 12509
NEWTONS = 15875
FULL_BRIDGE = 10182
INTERNAL = 10200
VOLTS = 10348
CONTINUOUS = 10123
DONT_ALLOW_REGENERATION = 10158
ALLOW_REGENERATION = 10097
ADC_MODES = {14712: "high_speed", 10195: "high_resolution", 14713: "best_50_hz", 14714: "best_60_hz"}
G_N = 9.80665


@dataclass(frozen=True)
class ReadFault:
    """The first read of the ``task_kind`` task ("accel" or "force") reaching device time ``at_s``
    fails with DAQmx error ``code`` (a device error during a step)."""

    at_s: float
    task_kind: str = "accel"
    code: int = INPUT_FIFO_OVERFLOW


@dataclass(frozen=True)
class SlowCall:
    """The ``nth`` call (from 1) of RPC ``rpc`` is answered ``seconds`` late (a network or
    server hiccup): the host's loop waiting for it stalls while the device clocks run on."""

    rpc: str
    nth: int
    seconds: float


@dataclass
class _Module:
    name: str
    product: str
    serial: int
    ai: tuple[str, ...] = ()
    ao: tuple[str, ...] = ()


@dataclass
class _AOSegment:
    """What the 9263 channel puts out from device time ``t0``: a held value, or a buffer."""

    t0: float
    value: float = 0.0  # held value (kind "hold"), or before the first sample
    rate: float = 0.0
    buf: np.ndarray = field(default_factory=lambda: np.zeros(0))  # samples written (kind "buffer")
    written: int = 0
    end_t: float | None = None  # stop / underflow time (device)

    def append(self, data: np.ndarray) -> None:
        need = self.written + len(data)
        if need > len(self.buf):
            grown = np.zeros(max(need, 2 * len(self.buf), 4096))
            grown[: self.written] = self.buf[: self.written]
            self.buf = grown
        self.buf[self.written:need] = data
        self.written = need

    def sample_at(self, idx: np.ndarray) -> np.ndarray:
        return self.buf[np.clip(idx, 0, max(self.written - 1, 0))]


class BenchHardware:
    """The chassis and what is wired to it, on one device clock. Persists across server restarts
    (in the process, or through ``state_file``)."""

    CHASSIS = "cDAQ1"

    def __init__(self, *, bars: bool = False, params: BenchParams = THESIS_BENCH, speedup: float = 1.0,
                 seed: int = 1, state_file: str | Path | None = None, accel_x=(0.5, 0.25, 0.75, 0.0),
                 reports_simulated: bool = True):
        self.params, self.bars, self.speedup, self.seed = params, bars, float(speedup), seed
        self.modules = {
            "cDAQ1Mod1": _Module("cDAQ1Mod1", "NI 9234", 0x01A9234, ai=tuple(f"cDAQ1Mod1/ai{i}" for i in range(4))),
            "cDAQ1Mod2": _Module("cDAQ1Mod2", "NI 9263", 0x01A9263, ao=tuple(f"cDAQ1Mod2/ao{i}" for i in range(4))),
            "cDAQ1Mod3": _Module("cDAQ1Mod3", "NI 9219", 0x01A9219, ai=tuple(f"cDAQ1Mod3/ai{i}" for i in range(4))),
        }
        self.accel_x = tuple(accel_x)  # position (fraction of L) wired to cDAQ1Mod1/ai0…ai3
        self.lock = threading.RLock()
        self._wall_last = time.monotonic()
        self._dev = 0.0
        self.throttle: Callable[[], float | None] | None = None  # set by the server: the latest device time the host allows (fast mode)
        self.sim = BenchSimulator(params, bars, rate_hz=PHYSICS_RATE_HZ, accel_x=self.accel_x)
        self._grid_next = 0  # next physics sample index
        self._hist_start = 0
        self._hist_y = np.zeros((1 + len(self.accel_x), 0))  # force, accelerations on the physics grid
        self._hist_len = 0
        # Kept physics: at least the longest input buffer a client may ask for (seconds of device time).
        self.history_s = 320.0 if self.speedup > 1 else 40.0
        self.state_file = Path(state_file) if state_file else None
        self._last_save = 0.0
        held = 0.0
        if self.state_file and self.state_file.exists():
            try:
                held = float(json.loads(self.state_file.read_text())["ao_output_v"])
            except (ValueError, KeyError, OSError):
                held = 0.0
        self.ao: list[_AOSegment] = [_AOSegment(0.0, value=held)]
        self.ao_last_written_v = held
        self.ao_max_abs_v = abs(held)
        self.ao_reason = "restored from state file" if held else "power-up"
        self.task_owner: _Task | None = None  # the AO task reserving the channel
        #: DAQmx_Dev_IsSimulated as the devices report it (False: the bench stands in for real hardware).
        self.reports_simulated = reports_simulated
        #: (device time, value held) of every generation that ran out of samples (truth for tests).
        self.underflows: list[tuple[float, float]] = []
        self.ao_at_offset_nulling: list[float] = []  # the output during each offset nulling (truth for tests)
        self._save_state()

    # -- device clock --
    def now(self) -> float:
        """Device seconds since power-up. Accelerated (``speedup`` > 1), the clock also waits for
        the host: it never runs past what the host has written to the output or past half of an
        input buffer it has not read (the accelerated bench must not fail because the host
        computer is loaded; a paced bench behaves as the hardware does)."""
        with self.lock:
            wall = time.monotonic()
            t = self._dev + (wall - self._wall_last) * self.speedup
            self._wall_last = wall
            if self.throttle is not None and self.speedup > 1:
                bound = self.throttle()
                if bound is not None:
                    t = min(t, max(self._dev, bound))
            self._dev = t
            return t

    def wall_until(self, t_device: float) -> float:
        return max(0.0, (t_device - self.now()) / self.speedup)

    @property
    def throttled(self) -> bool:
        return self.throttle is not None and self.speedup > 1

    # -- the 9263's output --
    def _ao_values(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros(len(t))
        starts = np.array([s.t0 for s in self.ao])
        seg_i = np.searchsorted(starts, t, side="right") - 1
        for i in np.unique(seg_i):
            s = self.ao[max(int(i), 0)]
            m = seg_i == i
            if s.rate <= 0:
                out[m] = s.value
                continue
            pos = (t[m] - s.t0) * s.rate
            idx = np.floor(pos + 1e-9).astype(np.int64)
            gen = s.written if s.end_t is None else min(s.written, int(math.floor((s.end_t - s.t0) * s.rate + 1e-9)))
            idx = np.minimum(idx, gen - 1)
            if s.written:
                # The DAC's staircase as the bench sees it: linear between two updates (its output
                # filter smooths the steps; it also keeps the simulated force and accelerations
                # consistent, the bench being stepped with a first-order hold).
                nxt = np.minimum(idx + 1, gen - 1)
                frac = np.clip(pos - idx, 0.0, 1.0)
                vals = s.sample_at(idx) * (1 - frac) + s.sample_at(nxt) * frac
            else:
                vals = np.full(len(idx), s.value)
            vals = np.where(idx < 0, s.value, vals)
            out[m] = vals
        return out

    @property
    def ao_output_v(self) -> float:
        """What the NI 9263 channel puts out now."""
        with self.lock:
            self._check_underflow(self.now())
            return float(self._ao_values(np.array([self.now()]))[0])

    def _check_underflow(self, now: float) -> None:
        s = self.ao[-1]
        if s.rate > 0 and s.end_t is None and s.t0 + s.written / s.rate < now:
            s.end_t = s.t0 + s.written / s.rate
            self.underflows.append((s.end_t, float(s.buf[s.written - 1]) if s.written else s.value))
            if self.task_owner is not None:
                self.task_owner.error = GEN_STOPPED_TO_PREVENT_REGEN
            self.ao_reason = "generation ran out of samples: output holds its last value"
            self._save_state()

    def ao_hold(self, value: float, reason: str) -> None:
        """An on-demand write or a reset: the output is ``value`` from now on."""
        with self.lock:
            now = self.now()
            self._close_segment(now)
            self.ao.append(_AOSegment(now, value=float(value)))
            self.ao_last_written_v = float(value)
            self.ao_max_abs_v = max(self.ao_max_abs_v, abs(float(value)))
            self.ao_reason = reason
            self._save_state()

    def _close_segment(self, now: float) -> None:
        s = self.ao[-1]
        if s.rate > 0 and s.end_t is None:
            s.end_t = now

    def ao_start(self, t0: float, rate: float, first: np.ndarray) -> _AOSegment:
        with self.lock:
            held = float(self._ao_values(np.array([t0]))[0])
            self._close_segment(t0)
            seg = _AOSegment(t0, value=held, rate=rate)
            self.ao.append(seg)
            if len(first):
                self._append(seg, first)
            return seg

    def _append(self, seg: _AOSegment, data: np.ndarray) -> None:
        seg.append(np.asarray(data, float))
        self.ao_last_written_v = float(data[-1])
        self.ao_max_abs_v = max(self.ao_max_abs_v, float(np.max(np.abs(data))))
        self.ao_reason = "buffered generation"
        self._save_state()

    def ao_stop(self, seg: _AOSegment, reason: str) -> None:
        with self.lock:
            if seg.end_t is None:
                seg.end_t = self.now()
            self.ao_reason = reason
            self._save_state()

    def _save_state(self) -> None:
        if self.state_file is None:
            return
        # What the pin puts out now: if this process dies, the driver aborts its tasks and the
        # output holds this value (refreshed at every call, see LabFakeServer._unary).
        out = float(self._ao_values(np.array([self.now()]))[0])
        self._last_save = time.monotonic()
        data = {"ao_output_v": out, "ao_last_written_v": self.ao_last_written_v, "ao_max_abs_v": self.ao_max_abs_v,
                "reason": self.ao_reason, "device_time_s": self.now()}
        tmp = self.state_file.with_suffix(self.state_file.suffix + ".tmp")
        tmp.write_text(json.dumps(data))
        os.replace(tmp, self.state_file)

    # -- physics --
    def advance(self, t: float) -> None:
        """Compute the bench up to device time ``t``."""
        with self.lock:
            self._check_underflow(self.now())
            end = int(math.floor(t * PHYSICS_RATE_HZ)) + 2
            if end <= self._grid_next:
                return
            idle = int(IDLE_SKIP_S * PHYSICS_RATE_HZ)
            if end - self._grid_next > 2 * idle and self._constant_ao(self._grid_next / PHYSICS_RATE_HZ):
                # Nothing drives the bench: skip all but the last IDLE_SKIP_S (longer than ten time
                # constants of its slowest mode), so that a long idle time costs nothing.
                skip = end - self._grid_next - idle
                self._grid_next += skip
                self._hist_start = self._grid_next - self._hist_len
            k = np.arange(self._grid_next, end)
            volts = self._ao_values(k / PHYSICS_RATE_HZ)
            f, a = self.sim.step(volts)
            n_new = len(f)
            keep = int(self.history_s * PHYSICS_RATE_HZ)
            if self._hist_len + n_new > self._hist_y.shape[1]:
                # Full: keep the last `keep` samples (amortised: the buffer holds 2 × keep).
                cap = max(2 * keep, n_new + keep)
                kept = min(self._hist_len, keep)
                y = np.zeros((self._hist_y.shape[0], cap))
                y[:, :kept] = self._hist_y[:, self._hist_len - kept:self._hist_len]
                self._hist_start += self._hist_len - kept
                self._hist_y, self._hist_len = y, kept
            self._hist_y[0, self._hist_len:self._hist_len + n_new] = f
            self._hist_y[1:, self._hist_len:self._hist_len + n_new] = a
            self._hist_len += n_new
            self._grid_next = end
            # Forget output segments the physics has passed.
            while len(self.ao) > 1 and self.ao[1].t0 <= self._hist_start / PHYSICS_RATE_HZ and self.ao[0].end_t is not None:
                self.ao.pop(0)

    def _constant_ao(self, t_from: float) -> bool:
        """The output holds one value from ``t_from`` on (no buffered generation after it)."""
        segs = [s for s in self.ao if s.end_t is None or s.end_t > t_from]
        return all(s.rate <= 0 for s in segs) and len({s.value for s in segs}) <= 1

    def physics(self, t: np.ndarray, which: int) -> np.ndarray:
        """Interpolated bench output at device times ``t``: which = -1 force (N), i ≥ 0 accel i."""
        with self.lock:
            self.advance(float(np.max(t)) if len(t) else 0.0)
            g = t * PHYSICS_RATE_HZ - self._hist_start
            if len(g) and g[0] < 0:
                raise _Failure(SAMPLES_NO_LONGER_AVAILABLE)
            y = self._hist_y[0 if which < 0 else 1 + which, :self._hist_len]
            return np.interp(g, np.arange(len(y)), y)


@dataclass
class _Chan:
    phys: str
    name: str
    kind: str  # "accel", "force", "ao"
    min_val: float = -10.0
    max_val: float = 10.0
    scale: float = 1.0  # accel: unit per m/s²; force: N per (mV/V) of the two-point scale
    clip: float = math.inf  # input limit in the channel's units
    adc_mode: str = "high_resolution"
    initial_ratio: float = 0.0  # mV/V (offset nulling)
    gain_adjust: float = 1.0  # shunt calibration
    excit_v: float = 2.5
    bridge_ohm: float = 350.0


@dataclass
class _Task:
    id: int
    name: str
    chans: list = field(default_factory=list)
    rate: float = 0.0
    timed: bool = False
    buffer: int = 0
    trigger: str = ""
    started: bool = False
    armed: bool = False
    cleared: bool = False
    t0: float | None = None  # device time of sample 0
    read_pos: int = 0
    regen: int = ALLOW_REGENERATION
    pending: list = field(default_factory=list)  # AO samples written before start
    segment: _AOSegment | None = None
    error: int = 0
    fired: set = field(default_factory=set)
    rngs: dict = field(default_factory=dict)  # sensor noise per channel (seeded, sequential)

    @property
    def module(self) -> str:
        return self.chans[0].phys.partition("/")[0] if self.chans else ""


class LabFakeServer(DaqmxService):
    """A fake NI gRPC Device Server serving :class:`BenchHardware` on 127.0.0.1 (the service,
    its error answers and UNIMPLEMENTED for what it does not implement: :mod:`logger.sim_daq.service`)."""

    def __init__(self, port: int = 0, *, hardware: BenchHardware | None = None, faults=(), **hw_kwargs):
        super().__init__(port, max_workers=16)
        self.hw = hardware or BenchHardware(**hw_kwargs)
        self.faults = list(faults)
        self._tasks: dict[int, _Task] = {}
        self._next = 1
        self._going = False
        self._calls_of: dict[str, int] = {}
        self.slow_calls: list[tuple[str, float]] = []  # (RPC, device time) of each SlowCall (truth for tests)
        self.hw.throttle = self._clock_bound

    def _clock_bound(self) -> float | None:
        """Latest device time the host allows (fast mode): the output's written samples and half of
        every running input task's buffer beyond what was read."""
        bounds = []
        for t in list(self._tasks.values()):
            if t.cleared or not t.started or t.t0 is None or t.rate <= 0:
                continue
            if t.segment is not None:
                if t.segment.end_t is None:
                    bounds.append(t.t0 + (t.segment.written - 1) / t.rate)
            elif t.buffer:
                bounds.append(t.t0 + (t.read_pos + t.buffer // 2) / t.rate)
        return min(bounds) if bounds else None

    # -- the service's hooks --
    def _hold(self, name: str) -> None:
        slow = [f for f in self.faults if isinstance(f, SlowCall) and f.rpc == name]
        if not slow:
            return
        with self.hw.lock:
            count = self._calls_of[name] = self._calls_of.get(name, 0) + 1
        for f in slow:
            if f.nth == count:
                self.slow_calls.append((name, self.hw.now()))
                time.sleep(f.seconds)

    def _before_call(self) -> None:
        if self._going:
            raise ServerGoing()

    def _after_call(self) -> None:
        hw = self.hw
        if hw.state_file is not None and time.monotonic() - hw._last_save > 0.02:
            with hw.lock:
                hw._save_state()

    def _on_stop(self) -> None:
        self._going = True

    # -- helpers --
    def _task(self, session) -> _Task:
        t = self._tasks.get(session.id)
        if t is None or t.cleared:
            raise _Failure(INVALID_TASK)
        return t

    def _device(self, name: str) -> _Module | None:
        if name == self.hw.CHASSIS:
            return None
        m = self.hw.modules.get(name)
        if m is None:
            raise _Failure(INVALID_DEVICE_ID, f"Device Specified: {name}")
        return m

    def _phys(self, phys: str, kind: str) -> _Module:
        dev, _, _ = phys.partition("/")
        m = self._device(dev)
        chans = () if m is None else (m.ao if kind == "ao" else m.ai)
        if phys not in chans:
            raise _Failure(PHYSICAL_CHAN_DOES_NOT_EXIST, f"Physical Channel Name: {phys}")
        return m

    def _bad(self, prop: str, value, chan: str = "") -> _Failure:
        return _Failure(INVALID_ATTRIBUTE_VALUE, f"Property: {prop}\n"
                                                 f"Requested Value: {value}\nChannel Name: {chan}")

    # -- system and devices --
    def _rpc_GetSystemInfoAttributeString(self, req):
        value = ", ".join([self.hw.CHASSIS, *self.hw.modules]) if req.attribute_raw == 0x193B else ""
        return self._pb2.GetSystemInfoAttributeStringResponse(value=value)

    def _rpc_GetSystemInfoAttributeUInt32(self, req):
        return self._pb2.GetSystemInfoAttributeUInt32Response(value={0x1272: 23, 0x1923: 8}.get(req.attribute_raw, 0))

    def _rpc_GetDeviceAttributeString(self, req):
        m = self._device(req.device_name)
        a = req.attribute_raw
        if a == 0x631:
            v = "cDAQ-9174" if m is None else m.product
        elif a == 0x231E:
            v = "" if m is None else ", ".join(m.ai)
        elif a == 0x231F:  # AO physical channels
            v = "" if m is None else ", ".join(m.ao)
        elif a == 0x29B7:
            v = self.hw.CHASSIS if m is not None else ""
        elif a == 0x29B6:
            v = ", ".join(self.hw.modules) if m is None else ""
        else:
            v = ""
        return self._pb2.GetDeviceAttributeStringResponse(value=v)

    def _rpc_GetDeviceAttributeUInt32(self, req):
        m = self._device(req.device_name)
        v = (0x01C09174 if m is None else m.serial) if req.attribute_raw == 0x632 else 0
        return self._pb2.GetDeviceAttributeUInt32Response(value=v)

    def _rpc_GetDeviceAttributeBool(self, req):
        self._device(req.device_name)
        return self._pb2.GetDeviceAttributeBoolResponse(value=req.attribute_raw == 0x22CA and self.hw.reports_simulated)

    def _rpc_GetErrorString(self, req):
        return self._pb2.GetErrorStringResponse(error_string=ERROR_STRINGS.get(req.error_code, ""))

    def _rpc_ResetDevice(self, req):
        m = self._device(req.device_name)
        with self.hw.lock:
            for t in self._tasks.values():
                if t.started and (m is None or t.module == m.name):
                    self._stop(t, "device reset")
            if m is None or m.ao:
                self.hw.ao_hold(0.0, "device reset (C Series AO set to 0 V)")
                self.hw.task_owner = None
        return self._pb2.ResetDeviceResponse()

    def _rpc_CreateWatchdogTimerTaskEx(self, req):
        # NI: the watchdog timer is in the NI-DAQmx API for the cDAQ-9185/9189, X Series and some
        # industrial DIO boards — not for the USB cDAQ-9174.
        raise _Failure(ATTRIBUTE_NOT_SUPPORTED, f"Property: Watchdog timer\n"
                                                f"Device: {req.device_name} (cDAQ-9174)")

    _rpc_CreateWatchdogTimerTask = _rpc_CreateWatchdogTimerTaskEx

    # -- tasks --
    def _rpc_CreateTask(self, req):
        # Named sessions as grpc-device's SessionRepository::add_session: a name persists until
        # cleared (a killed client's tasks stay, keeping their channels reserved); INITIALIZE_NEW
        # on an existing name → ALREADY_EXISTS, ATTACH on a missing one → FAILED_PRECONDITION,
        # AUTO attaches (source/server/session_repository.cpp).
        behaviour = getattr(req, "initialization_behavior", 0)
        name = req.session_name
        with self.hw.lock:
            live = {t.name: t for t in self._tasks.values() if not t.cleared}
            if name and name in live:
                if behaviour == 1:
                    raise GrpcStatus("ALREADY_EXISTS", f"Cannot initialize '{name}' when a session already exists.")
                t = live[name]
                return self._pb2.CreateTaskResponse(task=self._session_pb2.Session(name=name, id=t.id),
                                                     new_session_initialized=False)
            if behaviour == 2:
                raise GrpcStatus("FAILED_PRECONDITION", f"Cannot attach to '{name}' because a session has not been "
                                                        "initialized.")
            tid, self._next = self._next, self._next + 1
            self._tasks[tid] = _Task(tid, name or f"_unnamedTask<{tid}>")
        return self._pb2.CreateTaskResponse(task=self._session_pb2.Session(name=self._tasks[tid].name, id=tid),
                                             new_session_initialized=True)

    @property
    def sessions(self) -> list[str]:
        """Names of the tasks the server holds (not cleared): truth for tests."""
        with self.hw.lock:
            return sorted(t.name for t in self._tasks.values() if not t.cleared)

    def _rpc_GetTaskAttributeString(self, req):
        t = self._task(req.task)
        v = t.name if req.attribute_raw == 0x1276 else (", ".join(c.name for c in t.chans) if req.attribute_raw == 0x1273 else "")
        return self._pb2.GetTaskAttributeStringResponse(value=v)

    def _rpc_GetTaskAttributeUInt32(self, req):
        t = self._task(req.task)
        return self._pb2.GetTaskAttributeUInt32Response(value=len(t.chans) if req.attribute_raw == 0x2181 else 0)

    def _mixed(self, t: _Task, module: _Module) -> None:
        if t.chans and t.module != module.name and {t.module, module.name} & {"cDAQ1Mod3"}:
            # The 9219 converts on its own timing: it cannot share a task with the 9234.
            raise _Failure(MULTI_CHAN_TYPES_IN_TASK, f"Device: {module.product}")

    def _rpc_CreateAIAccelChan(self, req):
        t = self._task(req.task)
        m = self._phys(req.physical_channel, "ai")
        if m.product != "NI 9234":
            raise _Failure(PHYS_CHAN_MEAS_TYPE, f"Measurement type: accelerometer\nDevice: {m.product}")
        self._mixed(t, m)
        if req.current_excit_source_raw != INTERNAL or abs(req.current_excit_val - 0.002) > 1e-9:
            raise self._bad("AI.Excit.Val", req.current_excit_val, req.physical_channel)
        if not req.sensitivity > 0:
            raise self._bad("AI.Accel.Sensitivity", req.sensitivity, req.physical_channel)
        unit = 1.0 if req.units_raw == MS2 else 1.0 / G_N
        v_per_ms2 = req.sensitivity * (1e-3 if req.sensitivity_units_raw == MILLIVOLTS_PER_G else 1.0) / G_N
        if max(abs(req.min_val), abs(req.max_val)) / unit * v_per_ms2 > 5.0 * 1.0001:
            raise self._bad("AI.Max", req.max_val, req.physical_channel)
        t.chans.append(_Chan(req.physical_channel, req.name_to_assign_to_channel or req.physical_channel, "accel",
                             req.min_val, req.max_val, unit, 5.0 / v_per_ms2 * unit))
        return self._pb2.CreateAIAccelChanResponse()

    def _rpc_CreateAIForceBridgeTwoPointLinChan(self, req):
        t = self._task(req.task)
        m = self._phys(req.physical_channel, "ai")
        if m.product != "NI 9219":
            raise _Failure(PHYS_CHAN_MEAS_TYPE, f"Measurement type: bridge\nDevice: {m.product}")
        self._mixed(t, m)
        ch = req.physical_channel
        if req.bridge_config_raw != FULL_BRIDGE:
            raise self._bad("AI.Bridge.Cfg", req.bridge_config_raw, ch)
        if req.voltage_excit_source_raw != INTERNAL or not 0 < req.voltage_excit_val <= 2.7:
            raise self._bad("AI.Excit.Val", req.voltage_excit_val, ch)
        if req.units_raw != NEWTONS or req.physical_units_raw != NEWTONS or req.electrical_units_raw != 15897:
            raise self._bad("AI.Force.Units", req.units_raw, ch)
        de = req.second_electrical_val - req.first_electrical_val
        if de == 0 or req.second_physical_val == req.first_physical_val:
            raise self._bad("AI.Bridge.TwoPointLin.Second.ElectricalVal", req.second_electrical_val, ch)
        n_per_mvv = (req.second_physical_val - req.first_physical_val) / de
        if max(abs(req.min_val), abs(req.max_val)) / abs(n_per_mvv) > 62.5:
            raise self._bad("AI.Max", req.max_val, ch)  # beyond the ±62.5 mV/V full-bridge range
        t.chans.append(_Chan(ch, req.name_to_assign_to_channel or ch, "force", req.min_val, req.max_val, n_per_mvv,
                             62.5 * abs(n_per_mvv), excit_v=req.voltage_excit_val, bridge_ohm=req.nominal_bridge_resistance))
        return self._pb2.CreateAIForceBridgeTwoPointLinChanResponse()

    def _rpc_CreateAOVoltageChan(self, req):
        t = self._task(req.task)
        m = self._phys(req.physical_channel, "ao")
        self._mixed(t, m)
        if req.units_raw != VOLTS or not (-10.0 <= req.min_val < req.max_val <= 10.0):
            raise self._bad("AO.Max", req.max_val, req.physical_channel)
        t.chans.append(_Chan(req.physical_channel, req.name_to_assign_to_channel or req.physical_channel, "ao",
                             req.min_val, req.max_val))
        return self._pb2.CreateAOVoltageChanResponse()

    def _chan(self, t: _Task, name: str) -> _Chan:
        for c in t.chans:
            if name in ("", c.name, c.phys):
                return c
        raise _Failure(CHAN_NOT_IN_TASK, f"Channel Name: {name}")

    def _rpc_SetChanAttributeInt32(self, req):
        t = self._task(req.task)
        c = self._chan(t, req.channel)
        if req.attribute_raw == 0x29F9:
            if c.kind != "force" or req.value_raw not in ADC_MODES:
                raise _Failure(ATTRIBUTE_NOT_SUPPORTED, "Property: AI.ADCTimingMode")
            c.adc_mode = ADC_MODES[req.value_raw]
        return self._pb2.SetChanAttributeInt32Response()

    def _rpc_GetChanAttributeInt32(self, req):
        t = self._task(req.task)
        c = self._chan(t, req.channel)
        if req.attribute_raw == 0x187F:  # channel type
            return self._pb2.GetChanAttributeInt32Response(value_raw=10102 if c.kind == "ao" else 10100)
        if req.attribute_raw == 0x29F9:
            inv = {v: k for k, v in ADC_MODES.items()}
            return self._pb2.GetChanAttributeInt32Response(value_raw=inv.get(c.adc_mode, 10195))
        return self._pb2.GetChanAttributeInt32Response(value_raw=0)

    def _rpc_GetChanAttributeDouble(self, req):
        t = self._task(req.task)
        c = self._chan(t, req.channel)
        v = {0x193F: c.gain_adjust, 0x2F86: c.initial_ratio * 1e-3}.get(req.attribute_raw, 0.0)
        return self._pb2.GetChanAttributeDoubleResponse(value=v)

    def _bridge_ratio(self, f_newton: np.ndarray) -> np.ndarray:
        """mV/V the 9219 measures for a true force: load cell + cable loss + unloaded unbalance."""
        p = self.hw.params
        return f_newton / self._true_n_per_mvv * (1.0 - p.lead_loss) + p.bridge_offset_mv_per_v

    @property
    def _true_n_per_mvv(self) -> float:
        return 147.1 / 2.0  # the simulated cell is a 15 kg, 2 mV/V one: a wrong calibration shows

    def _rpc_PerformBridgeOffsetNullingCalEx(self, req):
        t = self._task(req.task)
        if t.started:
            raise _Failure(CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING)
        now = self.hw.now()
        self.hw.ao_at_offset_nulling.append(self.hw.ao_output_v)  # truth: what the amplifier got meanwhile
        times = np.linspace(max(0.0, now - 0.49), now, 50)
        for c in t.chans:
            if c.kind == "force" and req.channel in ("", c.name, c.phys):
                f = self.hw.physics(times, -1)
                c.initial_ratio = float(np.mean(self._bridge_ratio(f)))
        return self._pb2.PerformBridgeOffsetNullingCalExResponse()

    def _rpc_PerformBridgeShuntCalEx(self, req):
        t = self._task(req.task)
        if t.started:
            raise _Failure(CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING)
        for c in t.chans:
            if c.kind == "force" and req.channel in ("", c.name, c.phys):
                r = req.bridge_resistance if req.bridge_resistance > 0 else c.bridge_ohm
                # A shunt across one arm of a full bridge: ΔV/V = R/(4(R + Rs)) (first order).
                expected = r / (4.0 * (r + req.shunt_resistor_value)) * 1e3
                actual = c.bridge_ohm / (4.0 * (c.bridge_ohm + 100_000.0)) * 1e3  # the 9219's 100 kΩ shunt
                measured = actual * (1.0 - self.hw.params.lead_loss)
                c.gain_adjust = expected / measured
        return self._pb2.PerformBridgeShuntCalExResponse()

    def _rpc_CfgSampClkTiming(self, req):
        t = self._task(req.task)
        if not t.chans:
            raise _Failure(CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK)
        kind = t.chans[0].kind
        rate = req.rate
        if kind == "accel":
            rate = next((r for r in NI9234_RATES_HZ if r >= req.rate * (1 - 1e-9)), None)
            if rate is None:
                raise self._bad("SampClk.Rate", req.rate)
        elif kind == "force":
            fmax = min(1.0 / NI9219_CONVERSION_S[c.adc_mode] for c in t.chans)
            if req.rate > fmax * (1 + 1e-9):
                raise _Failure(INVALID_ATTRIBUTE_VALUE, f"Property: SampClk.Rate\n"
                                                        f"Requested Value: {req.rate:g}\nMaximum Value: {fmax:g}")
        elif req.rate > 100_000:
            raise self._bad("SampClk.Rate", req.rate)
        t.rate, t.timed = float(rate), True
        t.buffer = max(int(req.samps_per_chan), 10_000 if kind != "ao" else 0) if req.sample_mode_raw == CONTINUOUS else int(req.samps_per_chan)
        return self._pb2.CfgSampClkTimingResponse()

    def _rpc_GetTimingAttributeDouble(self, req):
        t = self._task(req.task)
        return self._pb2.GetTimingAttributeDoubleResponse(value=t.rate if req.attribute_raw == 0x1344 else 0.0)

    def _rpc_SetBufferAttributeUInt32(self, req):
        t = self._task(req.task)
        if req.attribute_raw in (0x186C, 0x186D):
            t.buffer = int(req.value)
        return self._pb2.SetBufferAttributeUInt32Response()

    def _rpc_GetBufferAttributeUInt32(self, req):
        t = self._task(req.task)
        return self._pb2.GetBufferAttributeUInt32Response(value=t.buffer if req.attribute_raw in (0x186C, 0x186D) else 0)

    def _rpc_CfgDigEdgeStartTrig(self, req):
        t = self._task(req.task)
        if req.trigger_source != START_TRIGGER:
            raise _Failure(TRIG_LINE_NOT_FOUND_ROUTING, f"Terminal: {req.trigger_source}")
        t.trigger = req.trigger_source
        return self._pb2.CfgDigEdgeStartTrigResponse()

    def _rpc_SetWriteAttributeInt32(self, req):
        t = self._task(req.task)
        if req.attribute_raw == 0x1453:
            t.regen = req.value_raw
        return self._pb2.SetWriteAttributeInt32Response()

    def _generated(self, t: _Task) -> int:
        s = t.segment
        if s is None or t.t0 is None:
            return 0
        end = self.hw.now() if s.end_t is None else s.end_t
        return max(0, min(s.written, int(math.floor((end - t.t0) * t.rate + 1e-9))))

    def _rpc_GetWriteAttributeUInt64(self, req):
        t = self._task(req.task)
        with self.hw.lock:
            self.hw._check_underflow(self.hw.now())
            if req.attribute_raw == 0x192B:  # total samples per channel generated
                return self._pb2.GetWriteAttributeUInt64Response(value=self._generated(t))
            if req.attribute_raw == 0x1458:  # current write position
                return self._pb2.GetWriteAttributeUInt64Response(value=(t.segment.written if t.segment else len(t.pending)))
        return self._pb2.GetWriteAttributeUInt64Response(value=0)

    def _rpc_GetWriteAttributeUInt32(self, req):
        t = self._task(req.task)
        with self.hw.lock:
            if req.attribute_raw == 0x1460:  # space available in the buffer
                used = (t.segment.written - self._generated(t)) if t.segment else sum(len(p) for p in t.pending)
                return self._pb2.GetWriteAttributeUInt32Response(value=max(0, t.buffer - used))
        return self._pb2.GetWriteAttributeUInt32Response(value=len(t.chans) if req.attribute_raw == 0x217E else 0)

    def _rpc_WriteAnalogF64(self, req):
        t = self._task(req.task)
        data = np.asarray(req.write_array, float)
        ao = [c for c in t.chans if c.kind == "ao"]
        if not ao or len(ao) != 1:
            raise _Failure(CAN_NOT_PERFORM_OP_WHEN_NO_DEV_IN_TASK, "Write: the task contains no output channel (or several).")
        c = ao[0]
        if np.any(data > c.max_val * (1 + 1e-9)) or np.any(data < c.min_val * (1 + 1e-9)):
            raise _Failure(INVALID_AO_DATA_WRITE, f"Channel Name: {c.name}")
        with self.hw.lock:
            self.hw._check_underflow(self.hw.now())
            if t.error:
                raise _Failure(t.error)
            if not t.timed:  # on-demand: the output changes now
                if len(data):
                    self._own(t)
                    self.hw.ao_hold(float(data[-1]), "on-demand write")
                return self._pb2.WriteAnalogF64Response(samps_per_chan_written=len(data))
            if t.regen != DONT_ALLOW_REGENERATION:
                raise _Failure(OUTPUT_BUFFER_EMPTY, "Regeneration is allowed with a streaming application (the lab "
                                                    "acquisition writes non-regeneratively).")
            if t.segment is None:
                if sum(len(p) for p in t.pending) + len(data) > max(t.buffer, 1):
                    raise _Failure(NO_MORE_SPACE, "Written before start.")
                t.pending.append(data.copy())
                self.hw.ao_last_written_v = float(data[-1]) if len(data) else self.hw.ao_last_written_v
            else:
                used = t.segment.written - self._generated(t)
                if used + len(data) > t.buffer:
                    raise _Failure(SAMPLES_CAN_NOT_YET_BE_WRITTEN)
                if t.segment.end_t is not None:
                    raise _Failure(INVALID_TASK if t.cleared else GEN_STOPPED_TO_PREVENT_REGEN)
                self.hw._append(t.segment, data)
        return self._pb2.WriteAnalogF64Response(samps_per_chan_written=len(data))

    def _rpc_WriteAnalogScalarF64(self, req):
        t = self._task(req.task)
        c = next((c for c in t.chans if c.kind == "ao"), None)
        if c is None or t.timed:
            raise _Failure(CAN_NOT_PERFORM_OP_WHEN_NO_DEV_IN_TASK, "Write: the task contains no output channel.")
        if not c.min_val <= req.value <= c.max_val:
            raise _Failure(INVALID_AO_DATA_WRITE)
        self._own(t)
        self.hw.ao_hold(req.value, "on-demand write")
        return self._pb2.WriteAnalogScalarF64Response()

    def _own(self, t: _Task) -> None:
        # A started task keeps its channel reserved until it is stopped or cleared — also after its
        # generation stopped on an error (−200290): the task stays in the running state until
        # DAQmxStopTask (NI-DAQmx Help, "Task State Model"; "Reserved State"). A killed client's
        # task on a gRPC server therefore keeps the NI 9263 reserved (−50103).
        owner = self.hw.task_owner
        if owner is not None and owner is not t and owner.started and not owner.cleared:
            raise _Failure(RESOURCE_RESERVED)
        self.hw.task_owner = t

    def _rpc_StartTask(self, req):
        t = self._task(req.task)
        with self.hw.lock:
            now = self.hw.now()
            if any(c.kind == "ao" for c in t.chans):
                if t.timed:
                    self._own(t)
                    if not t.pending:
                        raise _Failure(OUTPUT_BUFFER_EMPTY)
                    t.t0 = now
                    t.segment = self.hw.ao_start(now, t.rate, np.concatenate(t.pending))
                    t.pending = []
                    for other in self._tasks.values():  # the shared start trigger
                        if other.armed and not other.cleared:
                            other.t0, other.armed, other.started = now, False, True
                t.started = True
                return self._pb2.StartTaskResponse()
            if t.trigger:
                t.armed = True
            else:
                t.t0, t.started = now, True
            t.read_pos = 0
        return self._pb2.StartTaskResponse()

    def _stop(self, t: _Task, reason: str) -> None:
        if t.segment is not None:
            self.hw.ao_stop(t.segment, reason)
        t.started = t.armed = False

    def _rpc_StopTask(self, req):
        t = self._task(req.task)
        with self.hw.lock:
            self._stop(t, "task stopped: output holds its last value")
        return self._pb2.StopTaskResponse()

    def _rpc_ClearTask(self, req):
        t = self._tasks.get(req.task.id)
        if t is not None:
            with self.hw.lock:
                self._stop(t, "task cleared: output holds its last value")
                t.cleared = True
                if self.hw.task_owner is t:
                    self.hw.task_owner = None
        return self._pb2.ClearTaskResponse()

    def _rpc_GetReadAttributeUInt32(self, req):
        t = self._task(req.task)
        if req.attribute_raw == 0x217B:
            return self._pb2.GetReadAttributeUInt32Response(value=len(t.chans))
        if req.attribute_raw == 0x1223:
            return self._pb2.GetReadAttributeUInt32Response(value=max(0, self._acquired(t) - t.read_pos))
        return self._pb2.GetReadAttributeUInt32Response(value=0)

    def _rpc_GetReadAttributeUInt64(self, req):
        t = self._task(req.task)
        v = self._acquired(t) if req.attribute_raw == 0x192A else (t.read_pos if req.attribute_raw == 0x1221 else 0)
        return self._pb2.GetReadAttributeUInt64Response(value=v)

    def _acquired(self, t: _Task) -> int:
        if not t.started or t.t0 is None:
            return 0
        return max(0, int(math.floor((self.hw.now() - t.t0) * t.rate + 1e-9)))

    def _rpc_ReadAnalogF64(self, req):
        t = self._task(req.task)
        n = int(req.num_samps_per_chan)
        deadline = time.monotonic() + (req.timeout if req.timeout >= 0 else 1e9)
        if n < 0:
            n = max(0, self._acquired(t) - t.read_pos)
        if req.array_size_in_samps < n * len(t.chans):
            raise _Failure(INVALID_ATTRIBUTE_VALUE, "Buffer is too small to fit read data.")
        while True:
            if self._going:
                raise _Failure(RUNTIME_ABORTED_ROUTING, "The device server went away.")
            if t.cleared or not (t.started or t.armed):
                raise _Failure(INVALID_TASK)
            acquired = self._acquired(t)
            if acquired - t.read_pos > t.buffer:
                raise _Failure(SAMPLES_NO_LONGER_AVAILABLE)
            if acquired >= t.read_pos + n and t.t0 is not None:
                break
            if time.monotonic() >= deadline:
                raise _Failure(SAMPLES_NOT_YET_AVAILABLE)
            wait = self.hw.wall_until(t.t0 + (t.read_pos + n) / t.rate) if t.t0 is not None else 0.01
            time.sleep(min(max(wait, 0.0005), 0.05))
        kind = t.chans[0].kind
        idx = np.arange(t.read_pos, t.read_pos + n, dtype=np.int64)
        times = t.t0 + idx / t.rate
        for k, f in enumerate(self.faults):
            if (isinstance(f, ReadFault) and k not in t.fired and f.task_kind == kind and len(times)
                    and times[-1] >= f.at_s):
                t.fired.add(k)
                self.faults[k] = f  # keep
                raise _Failure(f.code)
        out = np.empty((len(t.chans), n))
        p = self.hw.params
        for i, c in enumerate(t.chans):
            rng = t.rngs.setdefault(i, np.random.default_rng([self.hw.seed, t.id, i]))
            if c.kind == "accel":
                slot = int(c.phys.rpartition("ai")[2])
                a = self.hw.physics(times, slot) + p.accel_noise_ms2 * rng.standard_normal(n)
                out[i] = np.clip(a * c.scale, -c.clip, c.clip)
            else:
                f_true = self.hw.physics(times, -1) + p.force_noise_n * rng.standard_normal(n)
                ratio = np.clip(self._bridge_ratio(f_true), -62.5, 62.5)
                out[i] = (ratio - c.initial_ratio) * c.gain_adjust * c.scale
        t.read_pos += n
        return self._pb2.ReadAnalogF64Response(read_array=np.ascontiguousarray(out).ravel(), samps_per_chan_read=n)


def serve(args) -> int:
    """``carbody sim-daq --lab [--bars] [--fast] [--state FILE] [--port P]``: serve until Ctrl-C/SIGTERM."""
    from .. import ConfigError

    port = getattr(args, "listen_port", None)
    port = getattr(args, "port", 0) if port is None else port
    if not 0 <= port < 65536:
        raise ConfigError(f"sim-daq --port {port}: not a TCP port")
    hw = BenchHardware(bars=args.bars, speedup=FAST_SPEEDUP if args.fast else 1.0, seed=args.seed, state_file=args.state)
    server = LabFakeServer(port, hardware=hw)
    try:
        server.start()
    except (OSError, RuntimeError) as exc:
        raise ConfigError(f"sim-daq: cannot listen on 127.0.0.1:{port} ({exc})") from None
    return serve_until_signal(
        server, f"fake NI gRPC Device Server: simulated lab bench ({'with' if args.bars else 'without'} anti-bending "
        f"bars{', clocks x%g' % FAST_SPEEDUP if args.fast else ''}; cDAQ-9174: NI 9234 cDAQ1Mod1, NI 9263 cDAQ1Mod2, "
        "NI 9219 cDAQ1Mod3)")
