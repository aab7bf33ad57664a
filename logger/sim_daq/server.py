"""The fake NI gRPC Device Server: DAQmx's behaviour where carbody depends on it.

It implements the ``NiDAQmx`` service of the stubs shipped with ``nidaqmx[grpc]`` so that the
*real* nidaqmx client code (``nidaqmx.Task(grpc_options=...)``) runs against it. Every behaviour
below is cited in docs/ni-daq.md ("The fake's strict behaviours") and has a test that a lenient
fake would fail:

- RPCs it does not implement answer ``UNIMPLEMENTED`` (never success with zeros);
- named sessions as in grpc-device's ``SessionRepository``: a session persists until cleared;
  ``INITIALIZE_NEW`` on an existing name → ``ALREADY_EXISTS``, ``ATTACH_TO_EXISTING`` on a
  missing one → ``FAILED_PRECONDITION``, ``AUTO`` attaches;
- the DAQmx task state model (unverified → verified → reserved → committed → running):
  property values are checked at *verify* (explicit, implicit on a property read, or on the way
  to commit/start), resources are reserved at *reserve* (a device held by another task that is
  reserved, committed or running → −50103 until that task is cleared or unreserved), the buffer
  against the every-N-samples interval at *commit* (−200877);
- AC-only coupling on the 9233 (refused at verify); IEPE current from the module's catalogue;
  range × sensitivity within the module's ±5 V input;
- a sample clock paced in wall time (optionally off by ``rate_drift_ppm``) whose samples reach
  the host in irregular USB-bulk-like packets, not on a perfect clock; every-N-samples events
  are streamed; reads block until the samples arrived; the buffer is a ring: in overwrite mode a
  read of a sample older than ``total − buffer`` fails with −200279, and the overwrite
  accounting (total acquired, read position, offset/relative-to) is exact;
- faults: :class:`Stall` (the host gets no events for a while → a real overwrite), :class:`Unplug`
  (the chassis gone for some seconds: every call touching it fails, running tasks are dead; on
  replug the module is power-cycled: the physics carries the IEPE settling transient),
  :class:`DriverError` (the acquisition fails with a DAQmx code at a sample index:
  ``--inject CODE:INDEX``), dead channels (the physics).

Truth for tests: :attr:`FakeDaqServer.delivered` (device index ranges returned by reads),
:attr:`skipped`, :attr:`dropped_samples`, :meth:`expected_samples`, :attr:`calls`,
:attr:`unimplemented_calls`, :attr:`ao_last`. The device index counts sample-clock ticks since
the first start, continuing across restarts by wall time.

Extension points (docs/ni-daq.md, "Extending the fake"): ``bench`` (devices from
:mod:`.catalogue`), channel types (:mod:`.channels`), ``physics`` (:mod:`.physics`), and
:meth:`FakeDaqServer.rpc` to add an RPC implementation from outside.

The stubs come from :func:`logger.nidaq.grpc_stubs` (nidaqmx is imported in one module only);
this package is never imported by :mod:`logger.nidaq` (no import circle).
"""

from __future__ import annotations

import logging
import math
import random
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import errors as E
from .catalogue import PRODUCTS, TRAIN_BENCH, Bench, ModuleSpec, module_spec, train_bench
from .channels import CHANNEL_TYPES, COUPLING, VERIFIERS, Channel, expand_physical
from .physics import Physics, TrainPhysics, default_waveform
from .service import DaqmxService, GrpcStatus, ServerGoing

log = logging.getLogger(__name__)

OVERWRITE_UNREAD_SAMPLES = 10252
DO_NOT_OVERWRITE_UNREAD_SAMPLES = 10159
READ_RELATIVE_TO_CURRENT = 10425
READ_RELATIVE_TO_FIRST = 10424
READ_RELATIVE_TO_MOST_RECENT = 10428
CONTINUOUS = 10123
# TaskMode (nidaqmx.constants.TaskMode = DAQmx_Val_Task_*)
TASK_START, TASK_STOP, TASK_VERIFY, TASK_COMMIT, TASK_RESERVE, TASK_UNRESERVE, TASK_ABORT = range(7)
# SessionInitializationBehavior (session.proto)
INIT_AUTO, INIT_NEW, INIT_ATTACH = 0, 1, 2


@dataclass(frozen=True)
class Stall:
    """From the event covering device sample ``at_index``, send no events for ``seconds``."""

    at_index: int
    seconds: float


@dataclass(frozen=True)
class Unplug:
    """At device sample ``at_index`` the chassis disappears for ``seconds`` (USB pulled).

    Calls touching it fail with ``code`` (−201003 by default; which code a real cDAQ-9171 gives is
    unconfirmed, so any of :data:`errors.INJECTABLE_CODES` can be chosen)."""

    at_index: int
    seconds: float
    code: int = E.DEV_CANNOT_BE_ACCESSED


@dataclass(frozen=True)
class DriverError:
    """The acquisition fails with DAQmx error ``code`` once the clock reaches device sample ``at_index``.

    As on the driver, the task is then in error: every later read or status query of it repeats
    the code until it is cleared (a new task works)."""

    at_index: int
    code: int = E.INPUT_FIFO_OVERFLOW
    message: str = ""


@dataclass(frozen=True)
class Silence:
    """From device sample ``at_index`` no samples reach the host for ``seconds``, and no error is
    raised (a hung USB transfer): reads time out (−200284); only a watchdog notices."""

    at_index: int
    seconds: float


@dataclass(frozen=True)
class Freeze:
    """Once reads have served device sample ``at_index``, the server stops answering for
    ``seconds``: every call — those in flight included — gets no answer until then, like a
    SIGSTOPped server process (``--freeze-at SAMPLE:SECONDS``). The device's clock runs on (the
    chassis does not stop with the server), so a freeze longer than the buffer overwrites it.

    Deviation: gRPC's own threads still answer keepalive pings (a stopped process does not);
    ``tests/logger/ni/test_ni_freeze.py`` also SIGSTOPs a real ``carbody sim-daq``."""

    at_index: int
    seconds: float


@dataclass(frozen=True)
class FailCall:
    """The ``nth`` call (from 1) of RPC ``rpc`` fails with DAQmx error ``code``; with
    ``removed_s`` > 0 the chassis is gone from then on for that long (as :class:`Unplug`), so
    every later call touching it fails too. For a fault at an exact point of a recovery path
    (e.g. the device pulled during the skip past an overwrite)."""

    rpc: str
    nth: int
    code: int
    removed_s: float = 0.0


#: Injected codes that mean the device left the system (USB pulled, chassis powered off): a real
#: one re-enumerates, so the device is absent for a while (:data:`REMOVAL_S` unless given) and a
#: recovery must wait and retry. −201003 DEV_CANNOT_BE_ACCESSED ("Device is no longer present in
#: the system"), −88705 ("the device could not be found"), −88709 ("The device has been removed"),
#: −50405 ("canceled by … a device removal") — NI-DAQmx error texts (nidaqmx error_codes.py).
REMOVAL_CODES = frozenset({E.DEV_CANNOT_BE_ACCESSED, E.DEVICE_GUID_NOT_FOUND, E.RUNTIME_ABORTED_ROUTING,
                           E.PAL_TRANSFER_ABORTED})
#: Seconds a removed device stays absent by default: a USB re-enumeration and driver reload take
#: seconds (inferred, unconfirmed on a cDAQ-9171).
REMOVAL_S = 2.0


def _quantise(spec: ModuleSpec, volts: np.ndarray) -> np.ndarray:
    """A module's codes of input voltages: the nearest code of its (linear) converter, clipped to
    the code range (a delta-sigma converter saturates at full scale)."""
    c0, c1 = spec.code_coefficients[:2]
    lo, hi = -(1 << (spec.code_bits - 1)), (1 << (spec.code_bits - 1)) - 1
    return np.clip(np.rint((volts - c0) / c1), lo, hi).astype(np.int32)


def inject(code: int, at_index: int, *, buffer_seconds_hint: float = 0.0, seconds: float | None = None):
    """``--inject CODE:INDEX[:SECONDS]`` → the fault that produces it. −200279 is a real overwrite
    (a stall longer than the buffer), so its GAP count is the server's exact count; a removal
    code (:data:`REMOVAL_CODES`) takes the device away for ``seconds`` (default :data:`REMOVAL_S`)."""
    if code == E.SAMPLES_NO_LONGER_AVAILABLE:
        return Stall(at_index, seconds or max(1.0, buffer_seconds_hint * 1.5 + 0.5))
    if code in REMOVAL_CODES:
        return Unplug(at_index, REMOVAL_S if seconds is None else seconds, code)
    return DriverError(at_index, code)


def coerce_rate(rate_hz: float, rates: tuple[float, ...]) -> float | None:
    """The driver's coercion: up to the next valid rate (None above the maximum)."""
    for r in rates:
        if r >= rate_hz * (1 - 1e-9):
            return r
    return None


def coerce_9233_rate(rate_hz: float) -> float | None:
    spec = module_spec("NI 9233")
    return coerce_rate(rate_hz, spec.rates_hz)


_ServerGoing = ServerGoing
_GrpcStatus = GrpcStatus


@dataclass
class _Task:
    id: int
    name: str
    channels: list[Channel] = field(default_factory=list)
    rate_hz: float = 0.0
    timing: bool = False
    buffer: int | None = None  # None: the driver's default for the rate
    every_n: int | None = None
    verified: bool = False
    reserved: bool = False
    committed: bool = False
    explicit: int = -1  # highest state asked for with TaskControl (for stop/abort)
    running: bool = False
    cleared: bool = False
    dead: int = 0  # DAQmx code the task is in error with (0 = fine)
    start_ns: int = 0
    index_offset: int = 0
    read_pos: int = 0
    overwrite: int = DO_NOT_OVERWRITE_UNREAD_SAMPLES
    relative_to: int = READ_RELATIVE_TO_CURRENT
    offset: int = 0
    visible: int = 0  # samples that reached the host buffer (USB packets)
    next_packet_ns: int = 0
    silent_until: int = 0
    rng: random.Random = field(default_factory=random.Random)

    @property
    def devices(self) -> list[str]:
        return sorted({c.device for c in self.channels})

    def buffer_size(self) -> int:
        if self.buffer is not None:
            return self.buffer
        # DAQmx default continuous input buffer by rate (NI-DAQmx Help, "How Is Buffer Size Determined?")
        r = self.rate_hz
        return 1_000 if r <= 100 else 10_000 if r <= 10_000 else 100_000 if r <= 1_000_000 else 1_000_000


class FakeDaqServer(DaqmxService):
    """A fake NI gRPC Device Server on 127.0.0.1. See the module docstring.

    ``bench``: the devices served (default: cDAQ-9171 + NI 9233 at ``cDAQ1Mod1``);
    ``physics``: the signal (default :class:`TrainPhysics` around ``waveform``, with
    ``dead_channels`` and the IEPE settling transient, ``settling_tau_s`` = its time constant,
    0 for none); ``rate_drift_ppm``: the sample clock runs this much fast against the host
    clock; ``bursty``: samples reach the host in irregular packets (USB bulk), not per sample;
    ``so_reuseport``: False refuses a port already in use (gRPC's default on Linux shares it).
    """

    CHASSIS = "cDAQ1"
    MODULE = "cDAQ1Mod1"

    def __init__(self, port: int = 0, *, faults=(), waveform=None, rate_drift_ppm: float = 0.0,
                 seed: int = 1, module_product_type: str = "NI 9233", module_serial: int = 0x01F2A3B4,
                 chassis_serial: int = 0x01C0FFEE, bench: Bench | None = None, physics: Physics | None = None,
                 dead_channels=(), settling_tau_s: float | None = None, bursty: bool = True,
                 host: str = "127.0.0.1"):
        super().__init__(port, host=host, max_workers=32)
        self.faults = list(faults)
        self.waveform = waveform or default_waveform(seed)
        self.rate_drift_ppm = float(rate_drift_ppm)
        self.bench = bench or (TRAIN_BENCH if (module_product_type, module_serial, chassis_serial)
                               == ("NI 9233", 0x01F2A3B4, 0x01C0FFEE)
                               else train_bench(module_product_type, module_serial, chassis_serial))
        if physics is None:
            kw = {} if settling_tau_s is None else {"ac_corner_hz": (1 / (2 * math.pi * settling_tau_s)
                                                                    if settling_tau_s > 0 else 0.0)}
            physics = TrainPhysics(self.waveform, dead_lines=dead_channels, seed=seed, **kw)
        self.physics = physics
        self.bursty = bursty
        self.seed = seed
        self._lock = threading.Condition()
        self._tasks: dict[int, _Task] = {}
        self._sessions: dict[str, int] = {}
        self._next_id = 1
        self._epoch_ns: int | None = None  # first task start: device index 0
        self._unplugged_until_ns = 0
        self._unplug_code = E.DEV_CANNOT_BE_ACCESSED
        self._power_cycle_pending = True
        self._fired: set[int] = set()
        self.delivered: list[tuple[int, int]] = []  # (first device index, n) of every read
        self.skipped: list[tuple[int, int]] = []  # (first device index, n) skipped inside a task
        self.ao_last: dict[str, float] = {}  # physical channel → last value written (lab safety)
        self.extra_rpcs: dict[str, Callable] = {}
        self._frozen_until_ns = 0
        self._served_to = 0  # highest device index + 1 any read returned (for Freeze)
        self._rpc_counts: dict[str, int] = {}
        self.frozen_calls = 0  # calls that met a frozen server (truth for tests)
        self.frozen_at_wall_ns = 0  # host time (time.time_ns) the freeze began
        self._last_rate = 2000.0
        self._last_channels: list[Channel] = []
        self._shutting_down = False

    # ---- extension -------------------------------------------------------------------------
    def rpc(self, name: str, impl: Callable) -> None:
        """Implement (or override) RPC ``name``: ``impl(server, request) -> response`` (before start())."""
        self.extra_rpcs[name] = impl

    # ---- lifecycle -------------------------------------------------------------------------
    def _on_stop(self) -> None:
        with self._lock:
            self._shutting_down = True
            self._lock.notify_all()

    # ---- truth ------------------------------------------------------------------------------
    @property
    def dropped_samples(self) -> int:
        """Samples the clock produced inside a task that no read ever returned (overwrites)."""
        return sum(n for _, n in self.skipped)

    @property
    def started(self) -> bool:
        return self._epoch_ns is not None

    @property
    def sessions(self) -> list[str]:
        """Names of the sessions (tasks) the server holds (not cleared)."""
        with self._lock:
            return sorted(self._sessions)

    def acquired_samples(self, at_monotonic_ns: int | None = None) -> int:
        now = self._now() if at_monotonic_ns is None else at_monotonic_ns
        with self._lock:
            ends = [t.index_offset + self._acquired(t, now) for t in self._tasks.values() if t.running]
        return max(ends, default=0)

    def expected_samples(self, start_index: int, n: int, n_channels: int = 4, rate_hz: float = 0.0) -> np.ndarray:
        """What the device produced for device indices [start_index, start_index + n) in the units
        of the last configured task's first ``n_channels`` channels (m/s² for our source)."""
        rate = rate_hz or self._last_rate
        chans = self._last_channels[:n_channels] or [Channel(f"{self.MODULE}/ai{k}", f"ai{k}", "ai_accel",
                                                              volts_per_si=0.01) for k in range(n_channels)]
        return self._scaled(chans, int(start_index), int(n), rate)

    def expected_codes(self, start_index: int, n: int, n_channels: int = 4, rate_hz: float = 0.0) -> np.ndarray:
        """The converter's codes for device indices [start_index, start_index + n) (int32), what a
        raw read (ReadBinaryI32) returns; :meth:`expected_samples` is their scaled value."""
        rate = rate_hz or self._last_rate
        chans = self._last_channels[:n_channels] or [Channel(f"{self.MODULE}/ai{k}", f"ai{k}", "ai_accel",
                                                              volts_per_si=0.01) for k in range(n_channels)]
        return self._codes(chans, int(start_index), int(n), rate)

    def _codes(self, chans: list[Channel], first: int, n: int, rate: float) -> np.ndarray:
        """The modules' codes: the input in volts, quantised by each module's converter
        (``ModuleSpec.code_coefficients``; the code range clips just past ±5 V)."""
        data = self.physics.ai_samples(chans, first, n, rate)
        out = np.empty(data.shape, np.int32)
        for k, c in enumerate(chans):
            spec = self._spec(c.device)
            if spec is None or not spec.code_coefficients:
                raise self._unimplemented(f"raw read of {c.physical}: the fake models no converter for this module")
            out[k] = _quantise(spec, data[k] * c.volts_per_si)
        return out

    def _scaled(self, chans: list[Channel], first: int, n: int, rate: float) -> np.ndarray:
        """What a scaled read (ReadAnalogF64) returns: for a module with a converter model, the
        device polynomial of each code (Horner, float64) through the sensor's scaling, as DAQmx
        scales raw data (AI.DevScalingCoeff: "coefficients of a polynomial equation that NI-DAQmx
        uses to scale values from the native format of the device to volts", NI-DAQmx C
        Reference); otherwise the input clipped just past the range."""
        data = self.physics.ai_samples(chans, first, n, rate)
        out = np.empty_like(data)
        for k, c in enumerate(chans):
            spec = self._spec(c.device)
            if spec is not None and spec.code_coefficients:
                codes = _quantise(spec, data[k] * c.volts_per_si).astype(np.float64)
                coeffs = list(spec.code_coefficients)
                while len(coeffs) > 1 and coeffs[-1] == 0.0:
                    coeffs.pop()
                acc = np.full(n, coeffs[-1])
                for ci in coeffs[-2::-1]:
                    acc *= codes
                    acc += ci
                out[k] = acc / c.volts_per_si * c.unit_scale
                continue
            lim = (spec.input_range_v if spec else 5.0) / c.volts_per_si * 1.02  # the ADC clips just past range
            out[k] = np.clip(data[k], -lim, lim) * c.unit_scale
        return out

    # ---- freezing (a server that stops answering) --------------------------------------------
    @property
    def frozen(self) -> bool:
        return self._now() < self._frozen_until_ns

    def _hold(self, name: str) -> None:
        with self._lock:
            now = self._now()
            for k, f in enumerate(self.faults):
                if isinstance(f, Freeze) and k not in self._fired and self._served_to > f.at_index:
                    self._fired.add(k)
                    self._frozen_until_ns = now + int(f.seconds * 1e9)
                    self.frozen_at_wall_ns = time.time_ns()
                    log.info("fake DAQ: server frozen for %.1f s", f.seconds)
            if now < self._frozen_until_ns:
                self.frozen_calls += 1
            while not self._shutting_down and self._now() < self._frozen_until_ns:
                self._lock.wait(max(0.001, (self._frozen_until_ns - self._now()) * 1e-9))

    def _count_call(self, name: str) -> None:
        """FailCall faults: the nth call of an RPC fails (after the server checked the task)."""
        with self._lock:
            count = self._rpc_counts[name] = self._rpc_counts.get(name, 0) + 1
            for k, f in enumerate(self.faults):
                if isinstance(f, FailCall) and k not in self._fired and f.rpc == name and f.nth == count:
                    self._fired.add(k)
                    log.info("fake DAQ: call %d of %s fails with %d", count, name, f.code)
                    if f.removed_s > 0:
                        self._remove_device(self._now(), f.removed_s, f.code)
                    raise E.DaqmxFailure(f.code, f"Injected at call {count} of {name}", 0 if "Read" in name else None)

    # ---- plumbing ---------------------------------------------------------------------------
    def _impl(self, name):
        impl = self._impl_of(name)
        if impl is None or not any(isinstance(f, FailCall) and f.rpc == name for f in self.faults):
            return impl

        def counted(req, *ctx):
            self._count_call(name)
            return impl(req, *ctx)

        return counted

    def _impl_of(self, name):
        if name in self.extra_rpcs:
            fn = self.extra_rpcs[name]
            return lambda req, *ctx: fn(self, req, *ctx)
        if name in CHANNEL_TYPES:
            return lambda req: self._create_channel(name, req)
        return getattr(self, "_rpc_" + name, None)

    def _now(self) -> int:
        return time.monotonic_ns()

    def _device_present(self, now: int | None = None) -> bool:
        return (now or self._now()) >= self._unplugged_until_ns

    def _spec(self, device: str) -> ModuleSpec | None:
        d = self.bench.device(device)
        return module_spec(d.product_type) if d else None

    def _check_device(self, device: str) -> None:
        if self.bench.device(device) is None:
            raise E.DaqmxFailure(E.INVALID_DEVICE_ID, f"Device Specified: {device}")
        if not self._device_present():
            raise E.DaqmxFailure(self._unplug_code, f"Device: {device}")

    def _task(self, session) -> _Task:
        t = self._tasks.get(session.id) if session.id else None
        if t is None and session.name:
            t = self._tasks.get(self._sessions.get(session.name, -1))
        if t is None or t.cleared:
            raise E.DaqmxFailure(E.INVALID_TASK)
        return t

    def _rate_factor(self) -> float:
        return 1 + self.rate_drift_ppm * 1e-6

    def _acquired(self, t: _Task, now: int) -> int:
        """Samples per channel the task's clock has produced by ``now`` (host monotonic ns)."""
        if not t.running:
            return 0
        return max(0, int((now - t.start_ns) * 1e-9 * t.rate_hz * self._rate_factor()))

    def _visible(self, t: _Task, now: int) -> int:
        """Samples that reached the host buffer: USB bulk delivers them in irregular packets."""
        if not t.running:
            return 0
        for k, f in enumerate(self.faults):
            if isinstance(f, Silence) and t.index_offset + t.visible >= f.at_index:
                if k not in self._fired:
                    self._fired.add(k)
                    t.silent_until = now + int(f.seconds * 1e9)
        if now < t.silent_until:
            return t.visible
        if not self.bursty:
            t.visible = self._acquired(t, now)
            return t.visible
        while t.next_packet_ns <= now:
            t.visible = max(t.visible, self._acquired(t, t.next_packet_ns))
            # 1–8 ms between packets, now and then a 20–40 ms hiccup (inferred: a USB 2.0 bulk
            # endpoint polled by a busy host; the real cDAQ-9171 packet size is not published).
            gap = t.rng.uniform(1e-3, 8e-3) if t.rng.random() > 0.01 else t.rng.uniform(20e-3, 40e-3)
            t.next_packet_ns += int(gap * 1e9)
        return t.visible

    def _time_of(self, t: _Task, count: int) -> int:
        return t.start_ns + int(math.ceil(count / (t.rate_hz * self._rate_factor()) * 1e9))

    def _check_faults(self, t: _Task, now: int) -> None:
        """Fire Unplug/DriverError faults whose index the running clock has reached."""
        if not t.running:
            return
        reached = t.index_offset + self._acquired(t, now)
        for k, f in enumerate(self.faults):
            if k in self._fired or reached < getattr(f, "at_index", 1 << 62):
                continue
            if isinstance(f, Unplug):
                self._fired.add(k)
                self._remove_device(now, f.seconds, f.code)
            elif isinstance(f, DriverError):
                self._fired.add(k)
                t.dead = f.code
                self._lock.notify_all()
                log.info("fake DAQ: injected DAQmx error %d at sample %d", f.code, f.at_index)

    def _remove_device(self, now: int, seconds: float, code: int) -> None:
        """The chassis leaves the system for ``seconds`` (absent from System.Devices, every call
        touching it fails with ``code``, running tasks are dead); back power-cycled."""
        self._unplugged_until_ns = now + int(seconds * 1e9)
        self._unplug_code = code
        self._power_cycle_pending = True
        for other in self._tasks.values():
            if other.running and not other.cleared:
                other.dead = code
        self._lock.notify_all()
        log.info("fake DAQ: device removed for %.1f s (%d)", seconds, code)

    def _raise_if_dead(self, t: _Task, now: int, read: bool = False) -> None:
        self._check_faults(t, now)
        if t.dead:
            raise E.DaqmxFailure(t.dead, f"Device: {', '.join(t.devices)}\nTask Name: {t.name}", 0 if read else None)

    # ---- state model ------------------------------------------------------------------------
    def _verify(self, t: _Task) -> None:
        if t.verified:
            return
        for ch in t.channels:
            spec = self._spec(ch.device)
            check = VERIFIERS.get(ch.kind)
            if spec is not None and check is not None:
                check(ch, spec)
        if t.timing and t.buffer is not None and t.buffer < 2:
            raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, f"Property: Buf.Input.BufSize\nRequested Value: {t.buffer}")
        t.verified = True

    def _reserve(self, t: _Task) -> None:
        self._verify(t)
        if t.reserved:
            return
        for dev in t.devices:
            self._check_device(dev)
            for other in self._tasks.values():
                if other is not t and not other.cleared and other.reserved and dev in other.devices:
                    raise E.DaqmxFailure(E.RESOURCE_RESERVED, f"Device: {dev}\nTask Name: {t.name}\n"
                                         f"Reserved by task: {other.name}")
        t.reserved = True

    def _commit(self, t: _Task) -> None:
        self._reserve(t)
        if t.committed:
            return
        if t.every_n and t.timing and self.bench.device(t.devices[0]) is not None:
            # USB bulk / DMA transfer: the buffer must be a whole multiple of N (DAQmxRegisterEveryNSamplesEvent)
            if t.buffer_size() % t.every_n:
                raise E.DaqmxFailure(E.BUFFER_NOT_MULTIPLE_OF_EVERY_N,
                                     f"Property: Buf.Input.BufSize\nRequested Value: {t.buffer_size()}\n"
                                     f"Every N Samples Event Interval: {t.every_n}\nTask Name: {t.name}")
        t.committed = True

    def _unverify(self, t: _Task) -> None:
        """A configuration change: checked again at the next verify (a running task refuses it)."""
        if t.running:
            raise E.DaqmxFailure(E.CANNOT_SET_PROPERTY_WHEN_TASK_RUNNING, f"Task Name: {t.name}")
        t.verified = False
        t.committed = False

    def _back_to_explicit(self, t: _Task) -> None:
        """Stop/abort: undo the implicit transitions (NI-DAQmx Help, "Task State Model")."""
        t.running = False
        if t.explicit < TASK_COMMIT:
            t.committed = False
        if t.explicit < TASK_COMMIT and t.explicit != TASK_RESERVE:
            t.reserved = False

    # ---- system and devices -----------------------------------------------------------------
    def _rpc_GetSystemInfoAttributeUInt32(self, req):
        values = {0x1272: 23, 0x1923: 8, 0x2F22: 0}  # driver version 23.8.0
        if req.attribute_raw not in values:
            raise self._unimplemented(f"GetSystemInfoAttributeUInt32(0x{req.attribute_raw:X})")
        return self._pb2.GetSystemInfoAttributeUInt32Response(value=values[req.attribute_raw])

    def _rpc_GetSystemInfoAttributeString(self, req):
        if req.attribute_raw == 0x193B:  # devices
            # A removed chassis and its modules are absent from the system until it re-enumerates.
            present = self._device_present()
            return self._pb2.GetSystemInfoAttributeStringResponse(
                value=", ".join(d.name for d in self.bench.devices if present))
        if req.attribute_raw == 0x1277:  # tasks
            return self._pb2.GetSystemInfoAttributeStringResponse(value=", ".join(self.sessions))
        raise self._unimplemented(f"GetSystemInfoAttributeString(0x{req.attribute_raw:X})")

    def _rpc_GetDeviceAttributeString(self, req):
        self._check_device(req.device_name)
        d = self.bench.device(req.device_name)
        spec = PRODUCTS.get(d.product_type)
        a = req.attribute_raw
        if a == 0x631:  # product type
            value = d.product_type
        elif a == 0x231E:  # ai physical channels
            n = spec.ai if isinstance(spec, ModuleSpec) else 0
            value = ", ".join(f"{d.name}/ai{i}" for i in range(n))
        elif a == 0x231F:  # ao physical channels
            n = spec.ao if isinstance(spec, ModuleSpec) else 0
            value = ", ".join(f"{d.name}/ao{i}" for i in range(n))
        elif a == 0x29B7:  # CompactDAQ chassis of a module
            value = d.chassis
        elif a == 0x29B6:  # modules of a chassis
            value = ", ".join(m.name for m in self.bench.modules() if m.chassis == d.name)
        else:
            raise self._unimplemented(f"GetDeviceAttributeString(0x{a:X})")
        return self._pb2.GetDeviceAttributeStringResponse(value=value)

    def _rpc_GetDeviceAttributeUInt32(self, req):
        self._check_device(req.device_name)
        d = self.bench.device(req.device_name)
        a = req.attribute_raw
        if a == 0x632:  # serial number
            value = d.serial
        elif a == 0x29A3:  # compactDAQ slot number
            value = d.slot
        else:
            raise self._unimplemented(f"GetDeviceAttributeUInt32(0x{a:X})")
        return self._pb2.GetDeviceAttributeUInt32Response(value=value)

    def _rpc_GetErrorString(self, req):
        return self._pb2.GetErrorStringResponse(error_string=E.ERROR_STRINGS.get(req.error_code, ""))

    # ---- task configuration -----------------------------------------------------------------
    def _rpc_CreateTask(self, req):
        behaviour = getattr(req, "initialization_behavior", INIT_AUTO)
        with self._lock:
            name = req.session_name
            if name and name in self._sessions:
                if behaviour == INIT_NEW:
                    raise _GrpcStatus("ALREADY_EXISTS", f"Cannot initialize '{name}' when a session already exists.")
                tid = self._sessions[name]
                return self._pb2.CreateTaskResponse(task=self._session_pb2.Session(name=name, id=tid),
                                                     new_session_initialized=False)
            if behaviour == INIT_ATTACH:
                raise _GrpcStatus("FAILED_PRECONDITION",
                                  f"Cannot attach to '{name}' because a session has not been initialized.")
            tid = self._next_id
            self._next_id += 1
            name = name or f"_unnamedTask<{tid}>"
            self._tasks[tid] = _Task(id=tid, name=name, rng=random.Random(self.seed * 7919 + tid))
            self._sessions[name] = tid
        return self._pb2.CreateTaskResponse(task=self._session_pb2.Session(name=name, id=tid),
                                             new_session_initialized=True)

    def _rpc_GetTaskAttributeString(self, req):
        t = self._task(req.task)
        if req.attribute_raw == 0x1276:
            value = t.name
        elif req.attribute_raw == 0x1273:  # channel names
            value = ", ".join(c.name for c in t.channels)
        elif req.attribute_raw == 0x230E:  # devices
            value = ", ".join(t.devices)
        else:
            raise self._unimplemented(f"GetTaskAttributeString(0x{req.attribute_raw:X})")
        return self._pb2.GetTaskAttributeStringResponse(value=value)

    def _rpc_GetTaskAttributeUInt32(self, req):
        t = self._task(req.task)
        if req.attribute_raw != 0x2181:  # number of channels
            raise self._unimplemented(f"GetTaskAttributeUInt32(0x{req.attribute_raw:X})")
        return self._pb2.GetTaskAttributeUInt32Response(value=len(t.channels))

    def _create_channel(self, rpc_name: str, req):
        t = self._task(req.task)
        handler = CHANNEL_TYPES[rpc_name]
        physicals = expand_physical(req.physical_channel)
        names = [n.strip() for n in req.name_to_assign_to_channel.split(",")] if req.name_to_assign_to_channel else []
        new = []
        with self._lock:
            self._unverify(t)
            for k, phys in enumerate(physicals):
                device, _, line = phys.partition("/")
                self._check_device(device)
                d = self.bench.device(device)
                spec = module_spec(d.product_type)
                lines = set()
                if spec is not None:
                    lines = {f"ai{i}" for i in range(spec.ai)} | {f"ao{i}" for i in range(spec.ao)}
                if line not in lines:
                    raise E.DaqmxFailure(E.PHYSICAL_CHAN_DOES_NOT_EXIST, f"Physical Channel Name: {phys}")
                if rpc_name not in spec.channel_types:
                    raise E.DaqmxFailure(E.PHYS_CHAN_MEAS_TYPE, f"Physical Channel Name: {phys}\n"
                                         f"Measurement: {rpc_name[6:]}\nDevice: {device} ({d.product_type})")
                name = names[k] if k < len(names) and names[k] else phys
                new.append(handler(req, phys, name, spec))
            t.channels.extend(new)
        resp_cls = getattr(self._pb2, rpc_name + "Response")
        return resp_cls()

    def _chan(self, t: _Task, name: str) -> list[Channel]:
        names = {n.strip() for n in name.split(",")} if name else {c.name for c in t.channels}
        chans = [c for c in t.channels if c.name in names or c.physical in names]
        if not chans:
            raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, f"Channel Name: {name}")
        return chans

    def _rpc_SetChanAttributeInt32(self, req):
        t = self._task(req.task)
        with self._lock:
            if req.attribute_raw != 0x64:  # AI.Coupling
                raise self._unimplemented(f"SetChanAttributeInt32(0x{req.attribute_raw:X})")
            self._unverify(t)
            for c in self._chan(t, req.channel):
                c.coupling = COUPLING.get(req.value_raw, str(req.value_raw))
        return self._pb2.SetChanAttributeInt32Response()

    def _rpc_GetChanAttributeInt32(self, req):
        t = self._task(req.task)
        with self._lock:
            c = self._chan(t, req.channel)[0]
            if req.attribute_raw == 0x187F:  # ChanType (nidaqmx asks it to pick the channel class)
                value = 10102 if c.kind.startswith("ao") else 10100
            elif req.attribute_raw == 0x64:  # AI.Coupling
                self._verify(t)
                value = {v: k for k, v in COUPLING.items()}.get(c.coupling, 0)
            else:
                raise self._unimplemented(f"GetChanAttributeInt32(0x{req.attribute_raw:X})")
            return self._pb2.GetChanAttributeInt32Response(value_raw=value)

    def _rpc_CfgSampClkTiming(self, req):
        t = self._task(req.task)
        with self._lock:
            self._unverify(t)
            rates = [self._spec(c.device).rates_hz for c in t.channels if self._spec(c.device)]
            rate = coerce_rate(req.rate, rates[0]) if rates and rates[0] else req.rate
            if rate is None:
                raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, f"Property: SampClk.Rate\nRequested Value: "
                                     f"{req.rate:g}\nMaximum Value: {max(rates[0]):g}")
            t.rate_hz = rate
            t.timing = True
            self._last_rate = rate
            # Continuous: the buffer is max(samps_per_chan, the default for the rate).
            if req.sample_mode_raw == CONTINUOUS:
                t.buffer = None if int(req.samps_per_chan) <= _Task(0, "", rate_hz=rate).buffer_size() \
                    else int(req.samps_per_chan)
            else:
                t.buffer = int(req.samps_per_chan)
        return self._pb2.CfgSampClkTimingResponse()

    def _rpc_GetTimingAttributeDouble(self, req):
        t = self._task(req.task)
        if req.attribute_raw != 0x1344:  # SampClk.Rate
            raise self._unimplemented(f"GetTimingAttributeDouble(0x{req.attribute_raw:X})")
        with self._lock:
            self._verify(t)  # reading a property verifies the task
            return self._pb2.GetTimingAttributeDoubleResponse(value=t.rate_hz)

    def _rpc_CfgInputBuffer(self, req):
        t = self._task(req.task)
        with self._lock:
            self._unverify(t)
            t.buffer = int(req.num_samps_per_chan)
        return self._pb2.CfgInputBufferResponse()

    def _rpc_SetBufferAttributeUInt32(self, req):
        t = self._task(req.task)
        if req.attribute_raw != 0x186C:  # Buf.Input.BufSize
            raise self._unimplemented(f"SetBufferAttributeUInt32(0x{req.attribute_raw:X})")
        with self._lock:
            self._unverify(t)
            t.buffer = int(req.value)
        return self._pb2.SetBufferAttributeUInt32Response()

    def _rpc_GetBufferAttributeUInt32(self, req):
        t = self._task(req.task)
        if req.attribute_raw != 0x186C:
            raise self._unimplemented(f"GetBufferAttributeUInt32(0x{req.attribute_raw:X})")
        with self._lock:
            self._verify(t)
            return self._pb2.GetBufferAttributeUInt32Response(value=t.buffer_size())

    def _rpc_SetReadAttributeInt32(self, req):
        t = self._task(req.task)
        a, v = req.attribute_raw, req.value_raw
        with self._lock:
            if a == 0x1211:
                t.overwrite = v
            elif a == 0x190A:
                t.relative_to = v
            elif a == 0x190B:
                t.offset = v
            else:
                raise self._unimplemented(f"SetReadAttributeInt32(0x{a:X})")
        return self._pb2.SetReadAttributeInt32Response()

    def _rpc_GetReadAttributeInt32(self, req):
        t = self._task(req.task)
        value = {0x1211: t.overwrite, 0x190A: t.relative_to, 0x190B: t.offset}.get(req.attribute_raw)
        if value is None:
            raise self._unimplemented(f"GetReadAttributeInt32(0x{req.attribute_raw:X})")
        return self._pb2.GetReadAttributeInt32Response(value_raw=value)

    def _rpc_GetReadAttributeUInt32(self, req):
        t = self._task(req.task)
        a = req.attribute_raw
        with self._lock:
            if a == 0x217B:  # number of channels to read
                self._verify(t)
                value = len(t.channels)
            elif a == 0x1223:  # available samples per channel from the read position
                now = self._now()
                self._raise_if_dead(t, now)
                value = max(0, self._visible(t, now) - self._next_read_start(t, now))
            else:
                raise self._unimplemented(f"GetReadAttributeUInt32(0x{a:X})")
        return self._pb2.GetReadAttributeUInt32Response(value=value)

    def _rpc_GetReadAttributeUInt64(self, req):
        t = self._task(req.task)
        a = req.attribute_raw
        with self._lock:
            now = self._now()
            self._raise_if_dead(t, now)
            if a == 0x192A:  # total samples acquired (transferred into the buffer)
                value = self._visible(t, now)
            elif a == 0x1221:  # current read position
                value = t.read_pos
            else:
                raise self._unimplemented(f"GetReadAttributeUInt64(0x{a:X})")
        return self._pb2.GetReadAttributeUInt64Response(value=value)

    # ---- running ----------------------------------------------------------------------------
    def _rpc_TaskControl(self, req):
        t = self._task(req.task)
        action = req.action_raw
        with self._lock:
            if action == TASK_VERIFY:
                self._verify(t)
            elif action == TASK_RESERVE:
                self._reserve(t)
            elif action == TASK_COMMIT:
                self._commit(t)
            elif action == TASK_UNRESERVE:
                if t.running:
                    raise E.DaqmxFailure(E.CANNOT_SET_PROPERTY_WHEN_TASK_RUNNING, f"Task Name: {t.name}")
                t.reserved = t.committed = False
            elif action in (TASK_STOP, TASK_ABORT):
                self._back_to_explicit(t)
            elif action == TASK_START:
                self._start(t)
            else:
                raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, f"Property: Action\nRequested Value: {action}")
            if action in (TASK_VERIFY, TASK_RESERVE, TASK_COMMIT):
                t.explicit = max(t.explicit, action)
            elif action == TASK_UNRESERVE:
                t.explicit = TASK_VERIFY
            self._lock.notify_all()
        return self._pb2.TaskControlResponse()

    def _start(self, t: _Task) -> None:
        if t.running:
            return
        for dev in t.devices:
            self._check_device(dev)
        if not t.timing:
            raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, f"Property: SampTimingType\nTask Name: {t.name}")
        self._commit(t)
        now = self._now()
        if self._epoch_ns is None:
            self._epoch_ns = now
        t.start_ns = now
        t.next_packet_ns = now
        t.visible = 0
        # A restarted clock: its sample 0 is the device index its wall time corresponds to.
        t.index_offset = int(round((now - self._epoch_ns) * 1e-9 * t.rate_hz * self._rate_factor()))
        t.read_pos = 0
        t.dead = 0
        t.running = True
        self._last_channels = list(t.channels)
        if self._power_cycle_pending:
            self._power_cycle_pending = False
            self.physics.power_on(t.index_offset, t.rate_hz)

    def _rpc_StartTask(self, req):
        t = self._task(req.task)
        with self._lock:
            self._start(t)
            self._lock.notify_all()
        return self._pb2.StartTaskResponse()

    def _rpc_StopTask(self, req):
        t = self._task(req.task)
        with self._lock:
            self._back_to_explicit(t)
            self._lock.notify_all()
        return self._pb2.StopTaskResponse()

    def _rpc_ClearTask(self, req):
        with self._lock:
            try:
                t = self._task(req.task)
            except E.DaqmxFailure:
                t = None
            if t is not None:
                t.running = t.reserved = t.committed = False
                t.cleared = True
                self._sessions.pop(t.name, None)
            self._lock.notify_all()
        return self._pb2.ClearTaskResponse()

    def _rpc_RegisterEveryNSamplesEvent(self, req, context):
        t = self._task(req.task)
        n = int(req.n_samples)
        with self._lock:
            if n <= 0:
                raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, f"Property: EveryNSamplesEventInterval\nRequested Value: {n}")
            if t.running:
                raise E.DaqmxFailure(E.CANNOT_SET_PROPERTY_WHEN_TASK_RUNNING, f"Task Name: {t.name}")
            t.every_n = n
            t.committed = False  # checked again (−200877) at commit/start
        context.send_initial_metadata(())
        sent = 0  # events sent in the current run of the task
        run_start = None
        stalled_until = 0
        try:
            while context.is_active():
                with self._lock:
                    if self._shutting_down:
                        raise _ServerGoing()
                    if t.cleared:
                        return
                    now = self._now()
                    if not t.running or t.dead:
                        self._check_faults(t, now)
                        self._lock.wait(0.05)
                        continue
                    if run_start != t.start_ns:
                        run_start, sent = t.start_ns, 0
                    self._check_faults(t, now)
                    if t.dead:
                        continue
                    visible = self._visible(t, now)
                    due = (sent + 1) * n
                    if now < stalled_until or visible < due:
                        wake = stalled_until if now < stalled_until else max(self._time_of(t, due), t.next_packet_ns)
                        self._lock.wait(max(0.0005, min(0.2, (wake - now) * 1e-9)))
                        continue
                    for k, f in enumerate(self.faults):
                        if (k not in self._fired and isinstance(f, Stall)
                                and t.index_offset + sent * n <= f.at_index < t.index_offset + due):
                            self._fired.add(k)
                            stalled_until = now + int(f.seconds * 1e9)
                    if now < stalled_until:
                        continue
                    sent += 1
                yield self._pb2.RegisterEveryNSamplesEventResponse(every_n_samples_event_type_raw=1, n_samples=n)
        finally:
            with self._lock:
                if t.every_n == n and not t.running:
                    t.every_n = None  # unregistered (the client cancelled the stream)

    def _next_read_start(self, t: _Task, now: int) -> int:
        if t.relative_to == READ_RELATIVE_TO_FIRST:
            return t.offset
        if t.relative_to == READ_RELATIVE_TO_MOST_RECENT:
            return self._visible(t, now) + t.offset
        return t.read_pos + t.offset

    def _rpc_ReadAnalogF64(self, req):
        first, n, asked, status, chans, rate = self._read(req)
        # grpc-device resizes read_array to array_size_in_samps (zeros past the data); by channel,
        # channel c's samples start at c × num_samps_per_chan (what nidaqmx's Task.read slices).
        out = np.zeros(max(int(req.array_size_in_samps), asked * len(chans)))
        if n:
            data = self._scaled(chans, first, n, rate)
            out[: asked * len(chans)].reshape(len(chans), asked)[:, :n] = data
        return self._pb2.ReadAnalogF64Response(read_array=out, samps_per_chan_read=n, status=status)

    def _rpc_ReadBinaryI32(self, req):
        """The raw read (nidaqmx ``AnalogUnscaledReader.read_int32``, DAQmxReadBinaryI32): the
        converter's codes, int32, grouped by channel. The same task, timing, buffer and partial
        read rules as ReadAnalogF64 (grpc-device generates both from one template:
        generated/nidaqmx/nidaqmx_service.cpp; a timed-out read is OK with status −200284 and the
        samples read so far)."""
        first, n, asked, status, chans, rate = self._read(req)
        out = np.zeros(max(int(req.array_size_in_samps), asked * len(chans)), np.int32)
        if n:
            out[: asked * len(chans)].reshape(len(chans), asked)[:, :n] = self._codes(chans, first, n, rate)
        return self._pb2.ReadBinaryI32Response(read_array=out, samps_per_chan_read=n, status=status)

    def _rpc_GetChanAttributeDoubleArray(self, req):
        """AI.DevScalingCoeff (0x1930, nidaqmx ``ai_dev_scaling_coeff``): the module's code → volts
        polynomial. Like every property read, it verifies the task first (an invalid
        configuration fails here, not later)."""
        t = self._task(req.task)
        with self._lock:
            if req.attribute_raw != 0x1930:
                raise self._unimplemented(f"GetChanAttributeDoubleArray(0x{req.attribute_raw:X})")
            c = self._chan(t, req.channel)[0]
            self._verify(t)
            spec = self._spec(c.device)
            if spec is None or not spec.code_coefficients:
                raise self._unimplemented(f"AI.DevScalingCoeff of {c.physical}: no converter modelled")
            return self._pb2.GetChanAttributeDoubleArrayResponse(value=list(spec.code_coefficients))

    def _read(self, req):
        """The read common to every read RPC: waits, faults, overwrite, partial read; returns
        (first device index, samples read, samples asked, status, channels, rate)."""
        t = self._task(req.task)
        n = int(req.num_samps_per_chan)
        timeout = req.timeout
        deadline = self._now() + (int(timeout * 1e9) if timeout >= 0 else 10**18)
        status = 0
        with self._lock:
            if not t.running:
                raise E.DaqmxFailure(E.INVALID_TASK, f"Task Name: {t.name} (not started)", 0)
            now = self._now()
            if n < 0:  # DAQmx_Val_Auto: all available
                n = max(0, self._visible(t, now) - self._next_read_start(t, now))
            if req.array_size_in_samps < n * len(t.channels):
                raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, "Buffer is too small to fit read data.", 0)
            start = self._next_read_start(t, now)
            asked = n
            for k, f in enumerate(self.faults):
                # A host that stops reading (blocked, busy): the first read reaching the stall's
                # index returns only after ``seconds``, by when the ring may have been overwritten
                # (→ −200279). One stall per read: a second one strikes the next read (e.g. the
                # read of a skip past the first overwrite).
                if k not in self._fired and isinstance(f, Stall) and f.at_index < t.index_offset + start + n:
                    self._fired.add(k)
                    until = self._now() + int(f.seconds * 1e9)
                    while self._now() < until and not self._shutting_down:
                        self._lock.wait((until - self._now()) * 1e-9)
                    break
            while True:
                if self._shutting_down:
                    raise _ServerGoing()
                now = self._now()
                self._raise_if_dead(t, now, read=True)
                if t.cleared or not t.running:
                    raise E.DaqmxFailure(E.INVALID_TASK, "", 0)
                acquired = self._visible(t, now)
                oldest = self._acquired(t, now) - t.buffer_size()
                if start < oldest or (t.overwrite != OVERWRITE_UNREAD_SAMPLES and acquired - t.read_pos > t.buffer_size()):
                    raise E.DaqmxFailure(E.SAMPLES_NO_LONGER_AVAILABLE, "", 0)
                if acquired >= start + n:
                    break
                if now >= deadline:
                    # The timeout expired: the real server answers OK, with status −200284 and
                    # the samples read so far (grpc-device generated/nidaqmx/nidaqmx_service.cpp,
                    # ReadAnalogF64: `if (!status_ok(status) && status !=
                    # DAQmxErrorSamplesNotYetAvailable) return error; response->set_status(status)`),
                    # and DAQmx moves the read position past them.
                    status = E.SAMPLES_NOT_YET_AVAILABLE
                    asked, n = n, max(0, min(n, acquired - start))
                    break
                wake = max(self._time_of(t, start + n), t.next_packet_ns)
                self._lock.wait(max(0.0005, min((deadline - now) * 1e-9, (wake - now) * 1e-9)))
            if start > t.read_pos:
                self.skipped.append((t.index_offset + t.read_pos, start - t.read_pos))
            first = t.index_offset + start
            t.read_pos = start + n
            if n:
                self.delivered.append((first, n))
                self._served_to = max(self._served_to, first + n)
            chans = list(t.channels)
            rate = t.rate_hz
        return first, n, asked, status, chans, rate

    # ---- analog output (dispatched to the physics; the lab adds the AO channel type) ---------
    def _ao_channels(self, t: _Task) -> list[Channel]:
        chans = [c for c in t.channels if c.kind.startswith("ao")]
        if not chans:
            raise E.DaqmxFailure(E.INVALID_TASK, f"Task Name: {t.name} has no output channels")
        return chans

    def _rpc_WriteAnalogF64(self, req):
        t = self._task(req.task)
        with self._lock:
            chans = self._ao_channels(t)
            n = int(req.num_samps_per_chan)
            data = np.asarray(req.write_array, dtype=np.float64)
            if data.size < n * len(chans):
                raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, "Write array is smaller than the samples to write.")
            data = data[: n * len(chans)]
            # data_layout: 0 = group by channel (nidaqmx's default), 1 = by scan number
            layout = req.data_layout or req.data_layout_raw
            data = data.reshape(len(chans), n) if layout == 0 else data.reshape(n, len(chans)).T
            if req.auto_start and not t.running:
                self._start(t) if t.timing else self._commit(t)
            for c, row in zip(chans, data):
                if n:
                    self.ao_last[c.physical] = float(row[-1])
            first = t.index_offset + t.read_pos
            t.read_pos += n
            rate = t.rate_hz if t.timing else 0.0
        self.physics.ao_write(chans, data, first, rate)
        return self._pb2.WriteAnalogF64Response(samps_per_chan_written=n)

    def _rpc_WriteAnalogScalarF64(self, req):
        t = self._task(req.task)
        with self._lock:
            chans = self._ao_channels(t)
            if len(chans) != 1:
                raise E.DaqmxFailure(E.INVALID_ATTRIBUTE_VALUE, "A scalar write needs a task with one channel.")
            self.ao_last[chans[0].physical] = float(req.value)
        self.physics.ao_write(chans, np.array([[req.value]]), 0, 0.0)
        return self._pb2.WriteAnalogScalarF64Response()


__all__ = ["DriverError", "FailCall", "FakeDaqServer", "Freeze", "REMOVAL_CODES", "REMOVAL_S", "Silence", "Stall",
           "Unplug", "coerce_9233_rate", "coerce_rate", "inject"]
