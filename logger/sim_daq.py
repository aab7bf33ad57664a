"""A fake NI-DAQmx gRPC Device Server: a cDAQ-9171 chassis with an NI 9233 at ``cDAQ1Mod1``.

It implements the ``NiDAQmx`` service of the stubs shipped with ``nidaqmx[grpc]`` so that the
*real* nidaqmx client code path (``nidaqmx.Task(grpc_options=...)``) runs against it. One generic
handler answers every one of the service's RPCs with its response type's defaults; the RPCs a
continuous IEPE accelerometer acquisition uses (domain-facts.md §1, plus what nidaqmx 1.7 was
seen to call) have real behaviour:

- devices and attributes: product types ``cDAQ-9171`` / ``NI 9233``, serial numbers, 4 ai
  channels; an unknown device → −200220 (invalid device identifier);
- ``CreateAIAccelChan`` refuses an IEPE current other than 2 mA (−200077) and channels that
  the module does not have (−200170);
- ``CfgSampClkTiming`` coerces the rate *up* to the next valid 9233 rate; the buffer is
  ``max(samps_per_chan, DAQmx default)`` samples per channel, as the driver does;
- a sample clock paced in wall time (optionally off by ``rate_drift_ppm``); samples exist once
  their time has passed; every-N-samples events are streamed; reads block until the samples
  exist; the buffer is a ring: in overwrite mode a read of a sample older than
  ``total − buffer`` fails with −200279 (SAMPLES_NO_LONGER_AVAILABLE), as the driver does;
  ``ReadTotalSampPerChanAcquired``, ``ReadCurrReadPos``, ``ReadAvailSampPerChan``,
  ``ReadOffset``/``ReadRelativeTo``/``ReadOverWrite`` and the buffer size behave as documented;
- faults: :class:`Stall` (the host stops getting events for a while → a real overwrite, the
  server counts exactly which samples were never delivered), :class:`Unplug` (the device is
  gone for some seconds: −201003 on every call that touches it; the old task is dead, the
  sample clock restarts in the new task), :class:`DriverError` (a read fails with a given code).

Truth for tests: :attr:`FakeDaqServer.delivered` (ranges of device sample index actually
returned by reads), :attr:`dropped_samples`, :meth:`expected_samples`. The device sample index
counts sample-clock ticks since the first task start, continuing across restarts by wall time
(so a restarted clock lands at the index its time corresponds to).

The stubs come from :func:`logger.nidaq.grpc_stubs`: this module never imports nidaqmx.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from concurrent import futures
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .config import NI9233_RATES_HZ

log = logging.getLogger(__name__)

# DAQmx error codes used (nidaqmx.error_codes.DAQmxErrors names).
SAMPLES_NO_LONGER_AVAILABLE = -200279
SAMPLES_NOT_YET_AVAILABLE = -200284
INVALID_DEVICE_ID = -200220
PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
INVALID_ATTRIBUTE_VALUE = -200077
INVALID_TASK = -200088
DEV_CANNOT_BE_ACCESSED = -201003

ERROR_STRINGS = {
    SAMPLES_NO_LONGER_AVAILABLE: "Attempted to read samples that are no longer available. The requested "
    "sample was previously available, but has since been overwritten.",
    SAMPLES_NOT_YET_AVAILABLE: "Some or all of the samples requested have not yet been acquired.",
    INVALID_DEVICE_ID: "Device identifier is invalid.",
    PHYSICAL_CHAN_DOES_NOT_EXIST: "Physical channel specified does not exist on this device.",
    INVALID_ATTRIBUTE_VALUE: "Requested value is not a supported value for this property.",
    INVALID_TASK: "Task specified is invalid or does not exist.",
    DEV_CANNOT_BE_ACCESSED: "Device cannot be accessed. Possible causes: Device is no longer present in the system.",
}

OVERWRITE_UNREAD_SAMPLES = 10252
DO_NOT_OVERWRITE_UNREAD_SAMPLES = 10159
READ_RELATIVE_TO_CURRENT = 10425
READ_RELATIVE_TO_FIRST = 10424
READ_RELATIVE_TO_MOST_RECENT = 10428
CONTINUOUS = 10123
ACCEL_UNIT_MS2 = 12470
ACCEL_UNIT_G = 10186
MILLIVOLTS_PER_G = 12509
VOLTS_PER_G = 12510

G_N = 9.80665  # standard gravity (CGPM 1901), m/s² per g


@dataclass(frozen=True)
class Stall:
    """From the event covering device sample ``at_index``, send no events for ``seconds``."""

    at_index: int
    seconds: float


@dataclass(frozen=True)
class Unplug:
    """At device sample ``at_index`` the chassis disappears for ``seconds`` (USB pulled)."""

    at_index: int
    seconds: float


@dataclass(frozen=True)
class DriverError:
    """The first read reaching device sample ``at_index`` fails with DAQmx error ``code``."""

    at_index: int
    code: int = -200361  # input FIFO overflow (hardware), not recoverable by re-reading
    message: str = ("Onboard device memory overflow. Because of system and/or bus-bandwidth limitations, "
                    "the driver could not read data from the device fast enough to keep up with the device throughput.")


def _splitmix64(x: np.ndarray) -> np.ndarray:
    x = (x + np.uint64(0x9E3779B97F4A7C15)).astype(np.uint64)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def default_waveform(seed: int = 1) -> Callable[[int, int, int, float], np.ndarray]:
    """A deterministic function of the sample index: bounce + bending sines + seeded noise, m/s².

    ``f(first_index, n, n_channels, rate_hz) -> (n_channels, n) float64``; the same index gives
    the same value whatever the block boundaries (tests compare bit for bit).
    """

    def waveform(first_index: int, n: int, n_channels: int, rate_hz: float) -> np.ndarray:
        idx = np.arange(first_index, first_index + n, dtype=np.int64)
        t = idx / rate_hz
        out = np.empty((n_channels, n))
        with np.errstate(over="ignore"):
            for c in range(n_channels):
                key = np.uint64((seed * 1_000_003 + c) & 0xFFFFFFFF) << np.uint64(32)
                u = _splitmix64(idx.astype(np.uint64) ^ key) >> np.uint64(11)
                noise = u.astype(np.float64) / float(1 << 53) - 0.5
                out[c] = (0.30 * np.sin(2 * np.pi * 1.75 * t + c) + 0.12 * np.sin(2 * np.pi * 8.45 * t)
                          + 0.05 * noise)
        return out

    return waveform


def coerce_9233_rate(rate_hz: float) -> float | None:
    """The driver's coercion: up to the next valid rate (None above the maximum)."""
    for r in NI9233_RATES_HZ:
        if r >= rate_hz * (1 - 1e-9):
            return r
    return None


class _ServerGoing(Exception):
    """The server is shutting down: in-flight calls end as UNAVAILABLE, as a real server's do."""


class _DaqmxFailure(Exception):
    def __init__(self, code: int, message: str = "", samps_per_chan_read: int | None = None):
        super().__init__(message or ERROR_STRINGS.get(code, f"DAQmx error {code}"))
        self.code = code
        self.samps_per_chan_read = samps_per_chan_read


@dataclass
class _Task:
    id: int
    name: str
    channels: list = field(default_factory=list)  # (physical, name, scale) scale: m/s² → unit
    rate_hz: float = 0.0
    buffer: int = 0
    started: bool = False
    cleared: bool = False
    dead: bool = False  # the device went away while it ran
    start_ns: int = 0
    index_offset: int = 0  # device index of this task's sample 0
    read_pos: int = 0
    overwrite: int = DO_NOT_OVERWRITE_UNREAD_SAMPLES
    relative_to: int = READ_RELATIVE_TO_CURRENT
    offset: int = 0
    events: list = field(default_factory=list)


class FakeDaqServer:
    """A fake NI gRPC Device Server on 127.0.0.1. See the module docstring.

    ``waveform(first_index, n, n_channels, rate_hz)`` gives the samples (m/s²) by device index.
    ``rate_drift_ppm``: the sample clock runs this much fast against the host clock.
    """

    CHASSIS = "cDAQ1"
    MODULE = "cDAQ1Mod1"

    def __init__(self, port: int = 0, *, faults=(), waveform=None, rate_drift_ppm: float = 0.0,
                 seed: int = 1, module_product_type: str = "NI 9233", module_serial: int = 0x01F2A3B4,
                 chassis_serial: int = 0x01C0FFEE):
        self._port = port
        self.faults = list(faults)
        self.waveform = waveform or default_waveform(seed)
        self.rate_drift_ppm = float(rate_drift_ppm)
        self.module_product_type = module_product_type
        self.module_serial = module_serial
        self.chassis_serial = chassis_serial
        self._lock = threading.Condition()
        self._tasks: dict[int, _Task] = {}
        self._next_id = 1
        self._epoch_ns: int | None = None  # first task start: device index 0
        self._unplugged_until_ns = 0
        self._fired: set[int] = set()
        self.delivered: list[tuple[int, int]] = []  # (first device index, n) of every read
        self.skipped: list[tuple[int, int]] = []  # (first device index, n) skipped inside a task
        self.calls: list[str] = []
        self._server = None
        self._last_rate = 2000.0  # of the last configured task (default for expected_samples)
        self._shutting_down = False
        self.address = ""

    # ---- lifecycle -------------------------------------------------------------------------
    def start(self) -> "FakeDaqServer":
        import grpc

        from .nidaq import grpc_stubs

        pb2, _pb2_grpc, session_pb2 = grpc_stubs()
        self._pb2, self._session_pb2 = pb2, session_pb2
        service = pb2.DESCRIPTOR.services_by_name["NiDAQmx"]
        handlers = {}
        for method in service.methods:
            req_cls = getattr(pb2, method.input_type.name)
            resp_cls = getattr(pb2, method.output_type.name)
            impl = getattr(self, "_rpc_" + method.name, None)
            if method.server_streaming:
                fn = self._wrap_stream(method.name, impl, resp_cls)
                handlers[method.name] = grpc.unary_stream_rpc_method_handler(
                    fn, request_deserializer=req_cls.FromString, response_serializer=resp_cls.SerializeToString)
            else:
                fn = self._wrap_unary(method.name, impl, resp_cls)
                handlers[method.name] = grpc.unary_unary_rpc_method_handler(
                    fn, request_deserializer=req_cls.FromString, response_serializer=resp_cls.SerializeToString)
        self._server = grpc.server(futures.ThreadPoolExecutor(max_workers=32))
        self._server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler(service.full_name, handlers),))
        port = self._server.add_insecure_port(f"127.0.0.1:{self._port}")
        if port == 0:
            raise OSError(f"cannot listen on 127.0.0.1:{self._port}")
        self.address = f"127.0.0.1:{port}"
        self._server.start()
        log.info("fake NI-DAQmx gRPC server on %s", self.address)
        return self

    def stop(self) -> None:
        with self._lock:
            self._shutting_down = True
            self._lock.notify_all()
        if self._server is not None:
            self._server.stop(grace=0.5).wait()
            self._server = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ---- truth ------------------------------------------------------------------------------
    @property
    def dropped_samples(self) -> int:
        """Samples the clock produced inside a task that no read ever returned (overwrites)."""
        return sum(n for _, n in self.skipped)

    @property
    def started(self) -> bool:
        """A task has started its sample clock."""
        return self._epoch_ns is not None

    def acquired_samples(self, at_monotonic_ns: int | None = None) -> int:
        """Device index reached by the running clock (all tasks), at ``time.monotonic_ns()``."""
        now = self._now() if at_monotonic_ns is None else at_monotonic_ns
        with self._lock:
            ends = [t.index_offset + self._acquired(t, now) for t in self._tasks.values() if t.started]
        return max(ends, default=0)

    def expected_samples(self, start_index: int, n: int, n_channels: int = 4, rate_hz: float = 0.0) -> np.ndarray:
        """What the device produced for device indices [start_index, start_index + n), m/s²."""
        rate = rate_hz or self._last_rate
        return self.waveform(int(start_index), int(n), n_channels, rate)

    # ---- plumbing ---------------------------------------------------------------------------
    def _wrap_unary(self, name, impl, resp_cls):
        def handler(request, context):
            self.calls.append(name)
            if impl is None:
                return resp_cls()
            try:
                return impl(request)
            except _ServerGoing:
                import grpc

                context.abort(grpc.StatusCode.UNAVAILABLE, "server shutting down")
            except _DaqmxFailure as f:
                md = [("ni-error", str(f.code))]
                if f.samps_per_chan_read is not None:
                    md.append(("ni-samps-per-chan-read", str(f.samps_per_chan_read)))
                context.set_trailing_metadata(tuple(md))
                import grpc

                context.abort(grpc.StatusCode.UNKNOWN, str(f))

        return handler

    def _wrap_stream(self, name, impl, resp_cls):
        def handler(request, context):
            self.calls.append(name)
            if impl is None:
                context.send_initial_metadata(())
                return
            try:
                yield from impl(request, context)
            except _ServerGoing:
                import grpc

                context.abort(grpc.StatusCode.UNAVAILABLE, "server shutting down")
            except _DaqmxFailure as f:
                import grpc

                context.set_trailing_metadata((("ni-error", str(f.code)),))
                context.abort(grpc.StatusCode.UNKNOWN, str(f))

        return handler

    def _now(self) -> int:
        return time.monotonic_ns()

    def _device_present(self, now: int | None = None) -> bool:
        return (now or self._now()) >= self._unplugged_until_ns

    def _check_device(self, device: str) -> None:
        if device not in (self.CHASSIS, self.MODULE):
            raise _DaqmxFailure(INVALID_DEVICE_ID, f"{ERROR_STRINGS[INVALID_DEVICE_ID]}\nDevice Specified: {device}")
        if not self._device_present():
            raise _DaqmxFailure(DEV_CANNOT_BE_ACCESSED, f"{ERROR_STRINGS[DEV_CANNOT_BE_ACCESSED]}\nDevice: {device}")

    def _task(self, session) -> _Task:
        t = self._tasks.get(session.id)
        if t is None or t.cleared:
            raise _DaqmxFailure(INVALID_TASK)
        return t

    def _acquired(self, t: _Task, now: int) -> int:
        """Samples per channel the task's clock has produced by ``now`` (host monotonic ns)."""
        if not t.started:
            return 0
        return max(0, int((now - t.start_ns) * 1e-9 * t.rate_hz * (1 + self.rate_drift_ppm * 1e-6)))

    def _time_of(self, t: _Task, count: int) -> int:
        return t.start_ns + int(math.ceil(count / (t.rate_hz * (1 + self.rate_drift_ppm * 1e-6)) * 1e9))

    def _check_unplug_faults(self, t: _Task, now: int) -> None:
        """Fire an Unplug whose index the running clock has reached; kills running tasks."""
        for k, f in enumerate(self.faults):
            if k in self._fired or not isinstance(f, Unplug) or not t.started:
                continue
            if t.index_offset + self._acquired(t, now) >= f.at_index:
                self._fired.add(k)
                self._unplugged_until_ns = now + int(f.seconds * 1e9)
                for other in self._tasks.values():
                    if other.started:
                        other.dead = True
                self._lock.notify_all()
                log.info("fake DAQ: device unplugged for %.1f s", f.seconds)

    # ---- system and devices -----------------------------------------------------------------
    def _rpc_GetSystemInfoAttributeUInt32(self, req):
        values = {0x1272: 23, 0x1923: 8, 0x2F22: 0}
        return self._pb2.GetSystemInfoAttributeUInt32Response(value=values.get(req.attribute_raw, 0))

    def _rpc_GetSystemInfoAttributeString(self, req):
        if req.attribute_raw == 0x193B:  # devices
            return self._pb2.GetSystemInfoAttributeStringResponse(value=f"{self.CHASSIS}, {self.MODULE}")
        return self._pb2.GetSystemInfoAttributeStringResponse(value="")

    def _rpc_GetDeviceAttributeString(self, req):
        self._check_device(req.device_name)
        is_module = req.device_name == self.MODULE
        a = req.attribute_raw
        if a == 0x631:  # product type
            value = self.module_product_type if is_module else "cDAQ-9171"
        elif a == 0x231E:  # ai physical channels
            value = ", ".join(f"{self.MODULE}/ai{i}" for i in range(4)) if is_module else ""
        elif a == 0x29B7:  # CompactDAQ chassis of a module
            value = self.CHASSIS if is_module else ""
        elif a == 0x29B6:  # modules of a chassis
            value = "" if is_module else self.MODULE
        else:
            value = ""
        return self._pb2.GetDeviceAttributeStringResponse(value=value)

    def _rpc_GetDeviceAttributeUInt32(self, req):
        self._check_device(req.device_name)
        is_module = req.device_name == self.MODULE
        a = req.attribute_raw
        if a == 0x632:  # serial number
            value = self.module_serial if is_module else self.chassis_serial
        elif a == 0x29A3:  # compactDAQ slot number
            value = 1 if is_module else 0
        else:
            value = 0
        return self._pb2.GetDeviceAttributeUInt32Response(value=value)

    def _rpc_GetErrorString(self, req):
        return self._pb2.GetErrorStringResponse(error_string=ERROR_STRINGS.get(req.error_code, ""))

    # ---- task configuration -----------------------------------------------------------------
    def _rpc_CreateTask(self, req):
        with self._lock:
            tid = self._next_id
            self._next_id += 1
            name = req.session_name or f"_unnamedTask<{tid}>"
            self._tasks[tid] = _Task(id=tid, name=name)
        return self._pb2.CreateTaskResponse(task=self._session_pb2.Session(name=name, id=tid),
                                             new_session_initialized=True)

    def _rpc_GetTaskAttributeString(self, req):
        t = self._task(req.task)
        value = t.name if req.attribute_raw == 0x1276 else ""
        if req.attribute_raw == 0x1273:  # channel names
            value = ", ".join(c[1] for c in t.channels)
        return self._pb2.GetTaskAttributeStringResponse(value=value)

    def _rpc_GetTaskAttributeUInt32(self, req):
        t = self._task(req.task)
        value = len(t.channels) if req.attribute_raw == 0x2181 else 0
        return self._pb2.GetTaskAttributeUInt32Response(value=value)

    def _rpc_CreateAIAccelChan(self, req):
        t = self._task(req.task)
        physicals = [p.strip() for p in req.physical_channel.split(",") if p.strip()]
        names = [n.strip() for n in req.name_to_assign_to_channel.split(",")] if req.name_to_assign_to_channel else []
        for k, phys in enumerate(physicals):
            device, _, chan = phys.partition("/")
            self._check_device(device)
            if device != self.MODULE or chan not in {f"ai{i}" for i in range(4)}:
                raise _DaqmxFailure(PHYSICAL_CHAN_DOES_NOT_EXIST,
                                    f"{ERROR_STRINGS[PHYSICAL_CHAN_DOES_NOT_EXIST]}\nPhysical Channel Name: {phys}")
            if req.current_excit_source_raw != 10200 or abs(req.current_excit_val - 0.002) > 1e-9:
                raise _DaqmxFailure(INVALID_ATTRIBUTE_VALUE,
                                    f"{ERROR_STRINGS[INVALID_ATTRIBUTE_VALUE]}\nProperty: AI.Excit.Val\n"
                                    f"Requested Value: {req.current_excit_val:g}\nPossible Values: 2.0e-3\n"
                                    f"Channel Name: {phys}")
            if not req.sensitivity > 0:
                raise _DaqmxFailure(INVALID_ATTRIBUTE_VALUE, f"{ERROR_STRINGS[INVALID_ATTRIBUTE_VALUE]}\n"
                                    f"Property: AI.Accel.Sensitivity\nChannel Name: {phys}")
            # Values are produced in m/s²; scale them to the channel's units. The sensitivity
            # only matters for the ±5 V input range: |a|·sensitivity must fit.
            unit_scale = 1.0 if req.units_raw == ACCEL_UNIT_MS2 else 1.0 / G_N
            sens_v_per_ms2 = req.sensitivity * (1e-3 if req.sensitivity_units_raw == MILLIVOLTS_PER_G else 1.0) / G_N
            if max(abs(req.min_val), abs(req.max_val)) / unit_scale * sens_v_per_ms2 > 5.0 * 1.0001:
                raise _DaqmxFailure(INVALID_ATTRIBUTE_VALUE, f"{ERROR_STRINGS[INVALID_ATTRIBUTE_VALUE]}\n"
                                    f"Property: AI.Max\nRequested Value: {req.max_val:g}\nChannel Name: {phys}")
            name = names[k] if k < len(names) and names[k] else phys
            t.channels.append((phys, name, unit_scale))
        return self._pb2.CreateAIAccelChanResponse()

    def _rpc_CfgSampClkTiming(self, req):
        t = self._task(req.task)
        rate = coerce_9233_rate(req.rate)
        if rate is None:
            raise _DaqmxFailure(INVALID_ATTRIBUTE_VALUE, f"{ERROR_STRINGS[INVALID_ATTRIBUTE_VALUE]}\n"
                                f"Property: SampClk.Rate\nRequested Value: {req.rate:g}\nMaximum Value: 50.0e3")
        t.rate_hz = rate
        self._last_rate = rate
        default = 10_000 if rate <= 10_000 else 100_000  # DAQmx default continuous input buffer
        t.buffer = max(int(req.samps_per_chan), default) if req.sample_mode_raw == CONTINUOUS else int(req.samps_per_chan)
        return self._pb2.CfgSampClkTimingResponse()

    def _rpc_GetTimingAttributeDouble(self, req):
        t = self._task(req.task)
        return self._pb2.GetTimingAttributeDoubleResponse(value=t.rate_hz if req.attribute_raw == 0x1344 else 0.0)

    def _rpc_CfgInputBuffer(self, req):
        self._task(req.task).buffer = int(req.num_samps_per_chan)
        return self._pb2.CfgInputBufferResponse()

    def _rpc_SetBufferAttributeUInt32(self, req):
        t = self._task(req.task)
        if req.attribute_raw == 0x186C:
            t.buffer = int(req.value)
        return self._pb2.SetBufferAttributeUInt32Response()

    def _rpc_GetBufferAttributeUInt32(self, req):
        t = self._task(req.task)
        return self._pb2.GetBufferAttributeUInt32Response(value=t.buffer if req.attribute_raw == 0x186C else 0)

    def _rpc_SetReadAttributeInt32(self, req):
        t = self._task(req.task)
        a, v = req.attribute_raw, req.value_raw
        if a == 0x1211:
            t.overwrite = v
        elif a == 0x190A:
            t.relative_to = v
        elif a == 0x190B:
            t.offset = v
        return self._pb2.SetReadAttributeInt32Response()

    def _rpc_GetReadAttributeInt32(self, req):
        t = self._task(req.task)
        value = {0x1211: t.overwrite, 0x190A: t.relative_to, 0x190B: t.offset}.get(req.attribute_raw, 0)
        return self._pb2.GetReadAttributeInt32Response(value_raw=value)

    def _rpc_GetReadAttributeUInt32(self, req):
        t = self._task(req.task)
        a = req.attribute_raw
        if a == 0x217B:
            value = len(t.channels)
        elif a == 0x1223:  # available samples per channel from the read position
            with self._lock:
                now = self._now()
                self._check_unplug_faults(t, now)
                if t.dead:
                    raise _DaqmxFailure(DEV_CANNOT_BE_ACCESSED)
                value = max(0, self._acquired(t, now) - self._next_read_start(t))
        else:
            value = 0
        return self._pb2.GetReadAttributeUInt32Response(value=value)

    def _rpc_GetReadAttributeUInt64(self, req):
        t = self._task(req.task)
        a = req.attribute_raw
        with self._lock:
            if t.dead:
                raise _DaqmxFailure(DEV_CANNOT_BE_ACCESSED)
            if a == 0x192A:
                value = self._acquired(t, self._now())
            elif a == 0x1221:
                value = t.read_pos
            else:
                value = 0
        return self._pb2.GetReadAttributeUInt64Response(value=value)

    # ---- running ----------------------------------------------------------------------------
    def _rpc_StartTask(self, req):
        t = self._task(req.task)
        with self._lock:
            for c in t.channels:
                self._check_device(c[0].partition("/")[0])
            now = self._now()
            if self._epoch_ns is None:
                self._epoch_ns = now
            t.start_ns = now
            # A restarted clock: its sample 0 is the device index its wall time corresponds to.
            t.index_offset = int(round((now - self._epoch_ns) * 1e-9 * t.rate_hz * (1 + self.rate_drift_ppm * 1e-6)))
            t.read_pos = 0
            t.started = True
            self._lock.notify_all()
        return self._pb2.StartTaskResponse()

    def _rpc_StopTask(self, req):
        t = self._task(req.task)
        with self._lock:
            t.started = False
            self._lock.notify_all()
        return self._pb2.StopTaskResponse()

    def _rpc_ClearTask(self, req):
        t = self._tasks.get(req.task.id)
        with self._lock:
            if t is not None:
                t.started = False
                t.cleared = True
            self._lock.notify_all()
        return self._pb2.ClearTaskResponse()

    def _rpc_RegisterEveryNSamplesEvent(self, req, context):
        t = self._task(req.task)
        n = int(req.n_samples)
        if n <= 0:
            raise _DaqmxFailure(INVALID_ATTRIBUTE_VALUE)
        context.send_initial_metadata(())
        sent = 0  # events sent in the current run of the task
        run_start = None
        stalled_until = 0
        while context.is_active():
            with self._lock:
                if self._shutting_down:
                    raise _ServerGoing()
                if t.cleared:
                    return
                now = self._now()
                if not t.started or t.dead:
                    self._check_unplug_faults(t, now)
                    self._lock.wait(0.05)
                    continue
                if run_start != t.start_ns:
                    run_start, sent = t.start_ns, 0
                self._check_unplug_faults(t, now)
                if t.dead:
                    continue
                acquired = self._acquired(t, now)
                due = (sent + 1) * n
                if now < stalled_until or acquired < due:
                    wake = stalled_until if now < stalled_until else self._time_of(t, due)
                    self._lock.wait(max(0.0, min(0.2, (wake - now) * 1e-9)))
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

    def _next_read_start(self, t: _Task) -> int:
        if t.relative_to == READ_RELATIVE_TO_FIRST:
            return t.offset
        if t.relative_to == READ_RELATIVE_TO_MOST_RECENT:
            return self._acquired(t, self._now()) + t.offset
        return t.read_pos + t.offset

    def _rpc_ReadAnalogF64(self, req):
        t = self._task(req.task)
        n = int(req.num_samps_per_chan)
        timeout = req.timeout
        deadline = self._now() + (int(timeout * 1e9) if timeout >= 0 else 10**18)
        with self._lock:
            if n < 0:  # DAQmx_Val_Auto: all available
                n = max(0, self._acquired(t, self._now()) - self._next_read_start(t))
            if req.array_size_in_samps < n * len(t.channels):
                raise _DaqmxFailure(INVALID_ATTRIBUTE_VALUE, "Buffer is too small to fit read data.", 0)
            start = self._next_read_start(t)
            while True:
                if self._shutting_down:
                    raise _ServerGoing()
                now = self._now()
                self._check_unplug_faults(t, now)
                if t.dead or not self._device_present(now):
                    raise _DaqmxFailure(DEV_CANNOT_BE_ACCESSED, f"{ERROR_STRINGS[DEV_CANNOT_BE_ACCESSED]}\n"
                                        f"Device: {self.MODULE}\nTask Name: {t.name}", 0)
                if t.cleared or not t.started:
                    raise _DaqmxFailure(INVALID_TASK, "", 0)
                acquired = self._acquired(t, now)
                oldest = acquired - t.buffer
                if start < oldest or (t.overwrite != OVERWRITE_UNREAD_SAMPLES and acquired - t.read_pos > t.buffer):
                    raise _DaqmxFailure(SAMPLES_NO_LONGER_AVAILABLE, "", 0)
                if acquired >= start + n:
                    break
                if now >= deadline:
                    raise _DaqmxFailure(SAMPLES_NOT_YET_AVAILABLE, "", 0)
                self._lock.wait(max(0.0005, min((deadline - now) * 1e-9,
                                                (self._time_of(t, start + n) - now) * 1e-9)))
            for k, f in enumerate(self.faults):
                if (k not in self._fired and isinstance(f, DriverError)
                        and t.index_offset + start <= f.at_index < t.index_offset + start + n):
                    self._fired.add(k)
                    raise _DaqmxFailure(f.code, f.message, 0)
            if start > t.read_pos:
                self.skipped.append((t.index_offset + t.read_pos, start - t.read_pos))
            first = t.index_offset + start
            t.read_pos = start + n
            self.delivered.append((first, n))
        data = self.waveform(first, n, len(t.channels), t.rate_hz)
        scales = np.array([c[2] for c in t.channels])[:, None]
        data = (data * scales) if np.any(scales != 1.0) else data
        return self._pb2.ReadAnalogF64Response(read_array=np.ascontiguousarray(data, dtype=np.float64).ravel(),
                                               samps_per_chan_read=n)
