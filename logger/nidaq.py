"""NI-DAQmx acceleration source (NI 9233 in a cDAQ-9171), local driver or NI gRPC Device Server.

The only module of the project that imports ``nidaqmx`` — lazily, inside functions, so that the
rest of carbody works on a machine without it. :func:`grpc_stubs` hands the generated gRPC
stubs to the fake server (:mod:`logger.sim_daq`, which this module never imports; ``sim://`` is
resolved by :mod:`logger.daq_source`). Tested against nidaqmx 1.7 (``nidaqmx._stubs`` is
private: pyproject pins ``nidaqmx[grpc]>=1.7,<1.8``).

Acquisition (see docs/ni-daq.md): one DAQmx task holds every configured channel (a task may
span several modules of one CompactDAQ chassis; it shares one sample clock). Each channel is an
IEPE accelerometer channel in m/s². The sensitivity is configured in mV/(m/s²) (the calibration
chart's unit) but nidaqmx 1.7 only offers mV/g and V/g, so it is passed as
``mV/(m/s²) × 9.80665`` mV/g (exact: standard gravity is a defined constant).

One reader thread owns the task: it reads whole blocks with blocking reads (one RPC per block
over gRPC, no every-N event stream), holds back while the recorder's queue is full (the samples
stay in the driver's buffer), and on any driver error closes and restarts the task itself.

The buffer is a ring in *overwrite* mode: when the host falls behind, the driver keeps the
sample clock running and a read of overwritten samples fails with −200279. The source then reads
the total acquired count and the buffer size, skips its read position forward past the lost
samples (``ReadOffset``) and reports a GAP with the exact count; the sample clock never stops so
indices and times after the gap stay right.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from typing import Any

import numpy as np

from gps.clock import time_ns as host_time_ns  # the one host clock (≤ 1 ms on Windows too)

from . import ConfigError, LoggerError
from .config import RecordingConfig, check_ni9233_rate
from .sample_clock import SampleClockEstimator
from .sources import AccelBlock, ChannelDescriptor, SourceEvent, ni9233_scaling, scaling_fields, sink_has_room

log = logging.getLogger(__name__)

from .units import G_N  # noqa: E402

# DAQmx error codes (nidaqmx.error_codes.DAQmxErrors).
SAMPLES_NO_LONGER_AVAILABLE = -200279  # ring buffer overwritten before it was read: exact GAP
SAMPLES_NOT_YET_AVAILABLE = -200284  # a read timed out (no data for that long)
RESOURCE_RESERVED = -50103  # PAL_RESOURCE_RESERVED: another task holds the module
#: Codes that say the device went away (USB pulled, chassis powered off, network device
#: unreachable); only the wording of the DEVICE_LOST event depends on it: during acquisition
#: *every* error but the overwrite goes through the same close–restart path.
DEVICE_LOST_CODES = frozenset({
    -201003,  # DEV_CANNOT_BE_ACCESSED
    -50405,  # PAL_TRANSFER_ABORTED: USB transfer aborted (a USB chassis pulled)
    -200220,  # INVALID_DEVICE_ID
    -200045,  # DEVICE_REMOVED
    -200324,  # DEV_ABSENT_OR_UNAVAILABLE
    -200088,  # INVALID_TASK: the task is gone (e.g. the gRPC Device Server restarted)
    -88705,  # DRIVER_DEVICE_GUID_NOT_FOUND_ROUTING
    -88709,  # RUNTIME_ABORTED_ROUTING
})
#: The NI 9233's input range (V): |range| × sensitivity must fit (NI 9233 datasheet).
NI9233_INPUT_V = 5.0
#: Couplings the NI 9233's inputs offer: AC only (NI 9233 Operating Instructions and Specifications,
#: "AC coupled"; the driver refuses AI.Coupling = DC with −200077).
NI9233_COUPLINGS = frozenset({"AC"})
#: Plausible IEPE accelerometer sensitivities on a carbody, mV/(m/s²): a B&K 4514 is about 10;
#: 98 is its value in mV/g typed in the wrong unit. Outside: refused unless confirmed.
PLAUSIBLE_SENSITIVITY_MV_PER_MS2 = (1.0, 50.0)


def _rpc_code_name(exc: BaseException) -> str:
    rpc_code = getattr(exc, "rpc_code", None)  # nidaqmx.errors.RpcError (not a DaqError)
    return "" if rpc_code is None else str(getattr(rpc_code, "name", rpc_code))


def _is_device_lost(exc: BaseException) -> bool:
    """The device went away, or the gRPC server is unreachable (wording of the event only)."""
    if getattr(exc, "error_code", None) in DEVICE_LOST_CODES:
        return True
    return _rpc_code_name(exc) in ("UNAVAILABLE", "CANCELLED", "DEADLINE_EXCEEDED")


def _fault_cause(exc: BaseException) -> str:
    """The cause written into DEVICE_LOST: what the operator should look at."""
    name = _rpc_code_name(exc)
    if name == "DEADLINE_EXCEEDED":
        return "server not answering"  # a call met its deadline: the server (or network) hangs
    if name in ("UNAVAILABLE", "CANCELLED"):
        return "server unreachable"
    if isinstance(exc, _Silent):
        return "no samples, watchdog"
    return "device lost" if _is_device_lost(exc) else "acquisition stopped by the driver"


GRPC_PREFIX = "grpc://"


class DaqUnavailable(LoggerError):
    """No NI-DAQmx driver here (nidaqmx raised DaqNotFoundError) or the gRPC server is unreachable."""


def nidaqmx_module():
    """The ``nidaqmx`` package (imported here, lazily: the one module that imports it), with the
    submodules the lab acquisition uses loaded (constants, errors, stream readers/writers, system)."""
    import nidaqmx  # noqa: PLC0415
    import nidaqmx.constants  # noqa: F401, PLC0415
    import nidaqmx.errors  # noqa: F401, PLC0415
    import nidaqmx.stream_readers  # noqa: F401, PLC0415
    import nidaqmx.stream_writers  # noqa: F401, PLC0415
    import nidaqmx.system  # noqa: F401, PLC0415

    return nidaqmx


def grpc_stubs():
    """The generated NI-DAQmx gRPC stubs: ``(nidaqmx_pb2, nidaqmx_pb2_grpc, session_pb2)``."""
    from nidaqmx._stubs import nidaqmx_pb2, nidaqmx_pb2_grpc  # noqa: PLC0415
    import session_pb2  # noqa: PLC0415  (installed by nidaqmx[grpc])

    return nidaqmx_pb2, nidaqmx_pb2_grpc, session_pb2


def parse_address(address: str) -> str:
    """``""`` (local driver) or ``grpc://HOST:PORT`` → ``""`` or ``HOST:PORT``."""
    if not address:
        return address
    if not address.startswith(GRPC_PREFIX):
        raise ConfigError(f"daq address {address!r}: expected grpc://HOST:PORT (or empty for the local driver)")
    target = address[len(GRPC_PREFIX):].rstrip("/")
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"daq address {address!r}: expected grpc://HOST:PORT")
    return target


def session_name_for(device: str, host: str | None = None) -> str:
    """The gRPC session (task) name of a recording: fixed per host and chassis, so that the
    leftover of a crashed run is found (and not silently duplicated) by the next one."""
    host = host or socket.gethostname() or "host"
    clean = "".join(c if c.isalnum() or c in "-_." else "_" for c in f"{host}-{device}")
    return f"carbody-{clean}"


#: gRPC channel options: the sample stream is ~1.6 MB/s at 4 × 50 kS/s (float64); larger HTTP/2
#: frames and windows mean fewer frames, window updates and wake-ups per block.
#: Keepalive: a ping every 5 s while a call is in flight (never on an idle channel:
#: ``keepalive_permit_without_calls`` 0, and at most gRPC's default 2 pings without data, so a
#: server with gRPC's default ping policy — 5 min between pings without data, 2 strikes — is not
#: provoked into a GOAWAY); no answer within 2 s closes the transport and fails the calls in
#: flight (UNAVAILABLE). Reconnection back-off 0.5–5 s (gRPC's default grows to 120 s): a server
#: that comes back is reached within seconds. (gRPC core "Keepalive User Guide", doc/keepalive.md;
#: "Connection Backoff Protocol", doc/connection-backoff.md.)
CHANNEL_OPTIONS = [("grpc.http2.max_frame_size", 1 << 20), ("grpc.http2.bdp_probe", 1),
                   ("grpc.max_receive_message_length", 64 << 20),
                   ("grpc.keepalive_time_ms", 5000), ("grpc.keepalive_timeout_ms", 2000),
                   ("grpc.keepalive_permit_without_calls", 0),
                   ("grpc.initial_reconnect_backoff_ms", 500), ("grpc.min_reconnect_backoff_ms", 500),
                   ("grpc.max_reconnect_backoff_ms", 5000)]

#: Deadline of every unary gRPC call that carries no ``timeout`` of its own (attributes, task
#: control, create/clear): nidaqmx passes no deadline to its stubs (``_grpc_interpreter._invoke``
#: calls ``func(request, metadata=...)``), so a server that stops answering would block the
#: caller for ever. Committing a task on a real chassis takes tens of ms; 3 s is generous.
RPC_DEADLINE_S = 3.0
#: A call whose request carries a DAQmx ``timeout`` (ReadAnalogF64, ReadRaw, WriteAnalogF64,
#: WaitUntilTaskDone, …) gets that timeout plus this margin: the server answers a read that timed
#: out itself (OK, status −200284, grpc-device ``nidaqmx_service.cpp`` ReadAnalogF64), so only a
#: server that does not answer at all meets the deadline.
RPC_DEADLINE_MARGIN_S = 1.5
#: Deadline cap while stopping (Ctrl-C, SIGTERM, --duration): the last calls (ClearTask) must not
#: hold the end of a recording.
STOP_DEADLINE_S = 1.0
#: How long stop() waits for the reader thread before cutting it loose (a read returns within
#: one block on a live driver).
STOP_JOIN_S = 1.0
#: A DAQmx ``timeout`` of −1 (DAQmx_Val_WaitInfinitely) still gets a deadline: this long.
INFINITE_TIMEOUT_DEADLINE_S = 60.0


def call_deadline_s(request, cap: float | None = None) -> float:
    """The deadline of a unary call: its request's DAQmx ``timeout`` + margin, else :data:`RPC_DEADLINE_S`."""
    timeout = None
    try:
        if "timeout" in type(request).DESCRIPTOR.fields_by_name:
            timeout = float(request.timeout)
    except AttributeError:  # not a protobuf message
        timeout = None
    if timeout is None:
        deadline = RPC_DEADLINE_S
    elif timeout < 0:
        deadline = INFINITE_TIMEOUT_DEADLINE_S
    else:
        deadline = timeout + RPC_DEADLINE_MARGIN_S
    return deadline if cap is None else min(deadline, cap)


def _deadline_interceptor(conn: "_Connection"):
    """A gRPC client interceptor giving every unary call nidaqmx makes on ``conn`` a deadline.

    Server-streaming calls (``RegisterEveryNSamplesEvent``, ``RegisterDoneEvent``: they live as
    long as the task) get none: keepalive covers them. ``conn.cap_s`` (set while stopping) caps
    every deadline."""
    import grpc  # noqa: PLC0415

    class Deadlines(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor):
        def intercept_unary_unary(self, continuation, details, request):
            if details.timeout is None:
                details = _CallDetails(details.method, call_deadline_s(request, conn.cap_s), details.metadata,
                                       details.credentials, details.wait_for_ready, details.compression)
            return continuation(details, request)

        def intercept_unary_stream(self, continuation, details, request):
            return continuation(details, request)

    class _CallDetails(grpc.ClientCallDetails):
        def __init__(self, method, timeout, metadata, credentials, wait_for_ready, compression):
            self.method = method
            self.timeout = timeout
            self.metadata = metadata
            self.credentials = credentials
            self.wait_for_ready = wait_for_ready
            self.compression = compression

    return Deadlines()


class _Connection:
    """A gRPC channel to a device server (or nothing, for the local driver).

    :attr:`channel` is the raw channel wrapped in :func:`_deadline_interceptor`: nidaqmx's stubs
    are built on it, so every call they make has a deadline."""

    def __init__(self, address: str):
        self.target = parse_address(address)
        self.channel = None
        self._raw = None
        self.cap_s: float | None = None
        if self.target:
            import grpc  # noqa: PLC0415

            self._raw = grpc.insecure_channel(self.target, options=CHANNEL_OPTIONS)
            self.channel = grpc.intercept_channel(self._raw, _deadline_interceptor(self))

    def grpc_options(self, session_name: str = "", behaviour: str = "auto"):
        if self.channel is None:
            return None
        import nidaqmx  # noqa: PLC0415
        from nidaqmx.grpc_session_options import SessionInitializationBehavior as B  # noqa: PLC0415

        b = {"auto": B.AUTO, "new": B.INITIALIZE_SERVER_SESSION, "attach": B.ATTACH_TO_SERVER_SESSION}[behaviour]
        return nidaqmx.GrpcSessionOptions(self.channel, session_name, initialization_behavior=b)

    def system(self):
        import nidaqmx.system  # noqa: PLC0415

        if self.channel is None:
            return nidaqmx.system.System.local()
        return nidaqmx.system.System.remote(self.grpc_options())

    def close(self) -> None:
        """Close the channel: every call still in flight on it ends at once (CANCELLED)."""
        if self._raw is not None:
            self._raw.close()
            self._raw = None
            self.channel = None


def grpc_connection(address: str) -> _Connection:
    """A gRPC channel to ``grpc://HOST:PORT`` with carbody's call deadlines and keepalive (for the
    lab's tasks too): ``.channel`` for nidaqmx's GrpcSessionOptions, ``.close()``."""
    return _Connection(address)


class _OneLine(logging.Filter):
    """nidaqmx's worker threads log unhandled exceptions with a traceback: keep them on one line
    (the traceback only with --debug, i.e. when carbody's logger is at DEBUG)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and not log.isEnabledFor(logging.DEBUG):
            exc = record.exc_info[1]
            record.msg = f"{record.getMessage()} {_describe_error(exc) if exc is not None else ''}".strip()
            record.args = ()
            record.exc_info = None
            record.exc_text = None
        return True


_ONE_LINE = _OneLine()


def speed_up_grpc_reads() -> bool:
    """Make nidaqmx 1.7's gRPC reads copy the response with one vectorised assignment.

    ``nidaqmx._grpc_interpreter._assign_numpy_array`` copies a protobuf repeated field into the
    caller's array with ``array.flat[:n] = field``, element by element: 4.5 ms per 0.1-s block of
    4 × 50 kS/s here, i.e. ~4.5 % of a core — most of the gRPC path's CPU. For a C-contiguous
    array the same values land with ``array.reshape(-1)[:n] = np.asarray(field)`` (0.02 ms);
    anything else (bytes, a strided array) goes to nidaqmx's own function. Applied only to the
    pinned 1.7.x interpreter (the function is private); the bit-identical tests check the data.
    Returns whether the fast copy is in place.
    """
    import nidaqmx  # noqa: PLC0415
    from nidaqmx import _grpc_interpreter as gi  # noqa: PLC0415

    orig = getattr(gi, "_assign_numpy_array", None)
    if orig is None or not str(getattr(nidaqmx, "__version__", "")).startswith("1.7."):
        return False
    if getattr(orig, "carbody_fast", False):
        return True

    def assign(numpy_array, grpc_array):
        if isinstance(grpc_array, bytes) or not numpy_array.flags.c_contiguous:
            return orig(numpy_array, grpc_array)
        n = len(grpc_array)
        assert numpy_array.size >= n
        numpy_array.reshape(-1)[:n] = np.asarray(grpc_array, dtype=numpy_array.dtype)
        return None

    assign.carbody_fast = True
    assign.original = orig
    gi._assign_numpy_array = assign
    return True


def quiet_driver_tracebacks() -> None:
    for name in ("nidaqmx", "nidaqmx._grpc_interpreter", "nidaqmx._library_interpreter"):
        lg = logging.getLogger(name)
        if _ONE_LINE not in lg.filters:
            lg.addFilter(_ONE_LINE)


def _daq_error_types():
    import nidaqmx.errors  # noqa: PLC0415

    return nidaqmx.errors


def _describe_error(exc: BaseException) -> str:
    """One line: code and first line of a DAQmx error's message."""
    code = getattr(exc, "error_code", None)
    # DAQmx messages are several lines (property, value, channel, task): keep them on one.
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip() and not ln.startswith("Status Code")]
    text = "; ".join(lines) if lines else type(exc).__name__
    rpc_code = getattr(exc, "rpc_code", None)
    if code is None and rpc_code is not None:
        return f"gRPC {getattr(rpc_code, 'name', rpc_code)}: {text}"
    return f"NI-DAQmx error {code}: {text}" if code is not None else text


def _driver_missing(exc: BaseException) -> bool:
    errors = _daq_error_types()
    return isinstance(exc, errors.DaqNotFoundError)


def describe_devices(address: str = "") -> list[dict[str, str]]:
    """NI devices (chassis and modules) with product type, serial and ai channels.

    Raises :class:`DaqUnavailable` with one line when there is no driver / no server.
    """
    try:
        import nidaqmx  # noqa: F401, PLC0415
    except ImportError:  # pragma: no cover - nidaqmx is a dependency of carbody[ni]
        raise DaqUnavailable("nidaqmx is not installed (optional part 'ni' of carbody): pip install 'carbody[ni]'") from None
    errors = _daq_error_types()
    conn = _Connection(address)
    try:
        system = conn.system()
        out = []
        for dev in system.devices:
            info = {"name": dev.name, "product_type": dev.product_type}
            try:
                info["serial"] = f"{dev.serial_num:X}"
            except errors.DaqError:
                info["serial"] = "?"
            try:
                info["ai_channels"] = ", ".join(dev.ai_physical_chans.channel_names)
            except errors.DaqError:
                info["ai_channels"] = ""
            out.append(info)
        return out
    except errors.DaqNotFoundError:
        raise DaqUnavailable("NI-DAQmx is not installed on this computer (use --daq grpc://HOST:PORT "
                             "for a remote NI gRPC Device Server)") from None
    except errors.RpcError as exc:
        raise DaqUnavailable(f"NI gRPC Device Server at {address}: {exc}".splitlines()[0]) from None
    except errors.DaqError as exc:
        raise DaqUnavailable(_describe_error(exc)) from None
    finally:
        conn.close()


# ---- the source ------------------------------------------------------------------------------


class NidaqSource:
    """``logger.sources.AccelSource`` for an NI 9233 through NI-DAQmx (local or gRPC).

    ``address``: ``""`` → ``cfg.daq.address``; ``""`` there → local driver; ``grpc://HOST:PORT``
    → NI gRPC Device Server. (``sim://`` is resolved by :func:`logger.daq_source.open_ni_source`,
    which hands the in-process fake server over in ``owned``: closed with the source.)
    ``take_over``: a gRPC session of this recording's name already on the server (the leftover
    of a crashed run) is cleared instead of refusing the run.
    """

    def __init__(self, cfg: RecordingConfig, *, address: str = "", take_over: bool = False,
                 retry_backoff_s: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 4.0, 5.0), owned=(), waveform=None):
        if waveform is not None:
            raise LoggerError("NidaqSource(waveform=...): use logger.daq_source.open_ni_source('sim://', waveform=...)")
        self.cfg = cfg
        self.address = address or cfg.daq.address
        if self.address.startswith("sim://"):
            raise ConfigError("daq address sim://: open it with logger.daq_source.open_ni_source (in-process fake)")
        self.take_over = take_over
        self.retry_backoff_s = retry_backoff_s
        self._owned = list(owned)
        self._channels: tuple[ChannelDescriptor, ...] = ()
        self._rate = 0.0
        self._task = None
        self._reader = None
        self._conn: _Connection | None = None
        self._session_name = ""
        self._sink: Any = None  # the recorder's sink (callable; may have has_room/offer)
        # Everything below is shared by the reader thread (which owns the task), stop() and
        # clock_report(): guarded by _lock. The reader never holds it across a driver call
        # that can block for long (reads wait at most a block).
        self._lock = threading.RLock()
        self._index = 0  # session index of the next sample to read
        self._n = 0
        self._flat = np.zeros(0)
        self._scalings: tuple | None = None  # per channel, when reading raw codes
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._clock: SampleClockEstimator | None = None
        self._gaps = 0
        self._lost_exact = 0
        self._lost_estimated = 0
        self._held_back_s = 0.0
        self._modules: dict[str, tuple[str, str]] = {}
        self._start_returned_ns: int | None = None
        self._delay_ns = 0
        self._fast_copy = False
        self._buffer_samples = 0
        self._max_blocks = 1
        self._catch_up = False
        self._silent_for = 0.0
        self._pending_restart: tuple[int, int] | None = None  # (index, host ns) before a restart
        self._recovering = threading.Event()

    # -- contract --
    @property
    def channels(self) -> tuple[ChannelDescriptor, ...]:
        return self._channels

    @property
    def sample_rate_hz(self) -> float:
        return self._rate

    @property
    def session_name(self) -> str:
        return self._session_name

    def __enter__(self) -> "NidaqSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def block_seconds(self) -> float:
        """Samples per read ÷ rate: ``daq.grpc_block_seconds`` over gRPC, else ``daq.block_seconds``.

        A read through the gRPC Device Server is a network round trip whose CPU cost hardly
        depends on its size, so remote reads are longer.
        """
        remote = self._conn is not None and self._conn.channel is not None
        return self.cfg.daq.grpc_block_seconds if remote else self.cfg.daq.block_seconds

    def input_range_ms2(self, ch) -> float:
        """±range of a channel: ``range_ms2`` when set, else the module's ±5 V ÷ sensitivity
        (less 0.01 %, so that rounding in the driver's own unit conversion cannot exceed 5 V)."""
        if ch.range_ms2 > 0:
            return ch.range_ms2
        return NI9233_INPUT_V / (ch.sensitivity_mv_per_ms2 * 1e-3) * (1 - 1e-4)

    def _check_config(self) -> dict[str, list[str]]:
        cfg = self.cfg
        check_ni9233_rate(cfg.daq.sample_rate_hz)
        if not cfg.channels:
            raise ConfigError("channels: at least one channel is needed")
        lo, hi = PLAUSIBLE_SENSITIVITY_MV_PER_MS2
        per_device: dict[str, list[str]] = {}
        for i, ch in enumerate(cfg.channels):
            s = ch.sensitivity_mv_per_ms2
            if not s > 0:
                raise ConfigError(f"channels[{i}].sensitivity_mv_per_ms2: must be > 0, got {s:g}")
            if not lo <= s <= hi and not ch.sensitivity_confirmed:
                hint = f" ({s:g} mV/g would be {s / G_N:.4g} mV/(m/s²))" if s > hi else ""
                raise ConfigError(
                    f"channels[{i}].sensitivity_mv_per_ms2: {s:g} mV/(m/s²) is outside {lo:g}–{hi:g} for an IEPE "
                    f"accelerometer on a carbody — is it in mV/g?{hint} If the chart really says so, set "
                    f"channels[{i}].sensitivity_confirmed = true")
            if ch.coupling.strip().upper() not in NI9233_COUPLINGS:
                raise ConfigError(f"channels[{i}].coupling: {ch.coupling!r} is not possible on the NI 9233, which is "
                                  "AC-coupled only (NI 9233 specifications); set coupling = \"AC\"")
            if ch.range_ms2 < 0:
                raise ConfigError(f"channels[{i}].range_ms2: must be > 0 (or 0 = derived), got {ch.range_ms2:g}")
            top = self.input_range_ms2(ch) * s * 1e-3
            if top > NI9233_INPUT_V * (1 + 1e-6):
                raise ConfigError(
                    f"channels[{i}].range_ms2: ±{ch.range_ms2:g} m/s² × {s:g} mV/(m/s²) = ±{top:.3g} V exceeds the "
                    f"NI 9233's ±5 V input; the largest range is {NI9233_INPUT_V / (s * 1e-3):.4g} m/s² "
                    "(or leave range_ms2 = 0 to derive it)")
            dev, sep, chan = ch.physical_channel.partition("/")
            if not sep or not dev or not chan:
                raise ConfigError(f"channels[{i}].physical_channel: {ch.physical_channel!r} is not DEVICE/aiN")
            per_device.setdefault(dev, []).append(ch.physical_channel)
        for dev, phys in per_device.items():
            if len(phys) > 4:
                raise ConfigError(f"channels: {len(phys)} channels on {dev}, an NI 9233 has 4 (ai0…ai3)")
            if len(set(phys)) != len(phys):
                raise ConfigError(f"channels: the same physical channel is configured twice on {dev}")
        d = cfg.daq
        if not d.watchdog_seconds > 0:
            raise ConfigError(f"daq.watchdog_seconds: must be > 0, got {d.watchdog_seconds:g}")
        if d.settle_seconds < 0 or d.input_delay_samples < 0 or d.input_delay_us < 0:
            raise ConfigError("daq.settle_seconds, daq.input_delay_samples, daq.input_delay_us: must be ≥ 0")
        return per_device

    def open(self) -> None:
        """Check everything, configure and commit the task; ``ConfigError`` (one line) if anything is wrong.

        Commit (TaskMode.TASK_COMMIT) reserves the module and programs timing and buffer, so a
        module reserved by another task (−50103) or a refused timing is reported here, before the
        recorder creates anything."""
        per_device = self._check_config()
        rate = self.cfg.daq.sample_rate_hz
        try:
            import nidaqmx  # noqa: F401, PLC0415
        except ImportError:  # pragma: no cover
            raise ConfigError("daq: nidaqmx is not installed (optional part 'ni' of carbody): pip install 'carbody[ni]'") from None
        quiet_driver_tracebacks()
        errors = _daq_error_types()
        self._conn = _Connection(self.address)
        if self._conn.channel is not None:
            self._fast_copy = speed_up_grpc_reads()
        try:
            self._check_devices(per_device)
            chassis = self._modules.get("_chassis", ("", "", ""))[-1]
            self._session_name = self.cfg.daq.session_name or session_name_for(chassis or next(iter(per_device)))
            self._configure_task(first=True)
        except errors.DaqNotFoundError:
            self.close()
            raise ConfigError("daq: NI-DAQmx is not installed on this computer "
                              "(use --daq grpc://HOST:PORT for a remote chassis)") from None
        except errors.RpcError as exc:
            self.close()
            raise ConfigError(f"daq: NI gRPC Device Server at {self.address} not reachable "
                              f"({_describe_error(exc)})") from None
        except errors.DaqError as exc:
            self.close()
            if exc.error_code == RESOURCE_RESERVED:
                raise ConfigError(f"daq: the module is reserved by another task ({_describe_error(exc)}); "
                                  "close the other program (NI MAX test panel, another recording) or clear its "
                                  "task") from None
            raise ConfigError(f"daq: {_describe_error(exc)}") from None
        except BaseException:
            self.close()
            raise
        actual = self._rate
        if abs(actual - rate) > 1e-6 * rate:
            self.close()
            raise ConfigError(f"daq.sample_rate_hz: asked {rate:g} S/s, the device runs at {actual:g} S/s "
                              "(an NI 9234 in the chassis? ask for a rate both support)")
        d = self.cfg.daq
        self._delay_ns = int(round((d.input_delay_samples / actual + d.input_delay_us * 1e-6) * 1e9))
        mods = self._modules
        self._channels = tuple(
            ChannelDescriptor(
                name=ch.name, physical_channel=ch.physical_channel, sensor_model=ch.sensor_model,
                sensor_serial=ch.sensor_serial, sensitivity=ch.sensitivity_mv_per_ms2,
                sensitivity_units="mV/(m/s^2)", calibration_date=ch.calibration_date,
                daq_module=mods[ch.physical_channel.partition('/')[0]][0],
                daq_serial=mods[ch.physical_channel.partition('/')[0]][1],
                coupling=ch.coupling, iepe_current_a=ch.iepe_current_a,
                ac_coupling_hz=ch.ac_coupling_hz if ch.coupling.upper().startswith("AC") else 0.0,
                sensor_highpass_hz=ch.sensor_highpass_hz,
                requested_rate_hz=rate, actual_rate_hz=actual,
                position_m=ch.position_m, axis=ch.axis, polarity=ch.polarity,
                extra={"chassis": mods.get("_chassis", ("", ""))[0],
                       "chassis_serial": mods.get("_chassis", ("", ""))[1],
                       "daq_address": self.address or "local",
                       "daq_session": self._session_name if self._conn.channel is not None else "",
                       "range_ms2": f"{self.input_range_ms2(ch):.6g}",
                       "range_derived": str(ch.range_ms2 <= 0).lower(),
                       "sensitivity_passed_mv_per_g": f"{ch.sensitivity_mv_per_ms2 * G_N:.9g}",
                       "sensitivity_confirmed": str(ch.sensitivity_confirmed).lower(),
                       "settle_seconds": f"{d.settle_seconds:g}",
                       "input_delay_samples": f"{d.input_delay_samples:g}",
                       "input_delay_us": f"{d.input_delay_us:g}",
                       "input_delay_applied_ns": str(self._delay_ns),
                       "buffer_samples": str(self._buffer_samples),
                       "watchdog_seconds": f"{d.watchdog_seconds:g}"},
                **scaling_fields(self._scalings[i] if self._scalings else None),  # type: ignore[arg-type]
            )
            for i, ch in enumerate(self.cfg.channels)
        )

    def _check_devices(self, per_device: dict[str, list[str]]) -> None:
        errors = _daq_error_types()
        import nidaqmx.system  # noqa: PLC0415

        opts = self._conn.grpc_options()
        chassis = set()
        for dev_name in per_device:
            dev = nidaqmx.system.Device(dev_name, grpc_options=opts)
            try:
                product = dev.product_type
            except errors.DaqError as exc:
                raise ConfigError(f"daq: device {dev_name!r} not found ({_describe_error(exc)})") from None
            if product != "NI 9233":
                raise ConfigError(f"daq: {dev_name} is a {product or 'unknown device'}, not an NI 9233")
            serial = f"{dev.serial_num:X}"
            self._modules[dev_name] = (product, serial)
            try:
                ch_dev = dev.compact_daq_chassis_device
                chassis.add(ch_dev.name)
                self._modules["_chassis"] = (ch_dev.product_type, f"{ch_dev.serial_num:X}", ch_dev.name)
            except errors.DaqError:
                pass
            known = set(dev.ai_physical_chans.channel_names)
            for phys in per_device[dev_name]:
                if phys not in known:
                    raise ConfigError(f"daq: {phys} does not exist (the {product} {dev_name} has "
                                      f"{', '.join(sorted(known)) or 'no ai channels'})")
        if len(chassis) > 1:
            raise ConfigError(f"channels: modules in {len(chassis)} chassis ({', '.join(sorted(chassis))}); "
                              "one task = one chassis (one sample clock)")

    def _new_task(self, first: bool):
        """A task under this recording's fixed session name (gRPC) or a local one."""
        import nidaqmx  # noqa: PLC0415

        errors = _daq_error_types()
        if self._conn.channel is None:
            return nidaqmx.Task()
        name = self._session_name
        try:
            # nidaqmx requires a gRPC session name to equal the task name.
            return nidaqmx.Task(name, grpc_options=self._conn.grpc_options(name, "new"))
        except errors.RpcError as exc:
            if getattr(exc.rpc_code, "name", "") != "ALREADY_EXISTS":
                raise
            if first and not self.take_over:
                raise ConfigError(
                    f"daq: a session {name!r} already exists on the NI gRPC Device Server at {self.address} — a "
                    "recording on this chassis may be running; if it is the leftover of a crashed run, add "
                    "--take-over to clear it") from None
        # The leftover of a crashed run (or, during recovery, our own task that could not be
        # closed while the server was gone): attach to it and clear it, then start afresh.
        old = nidaqmx.Task(name, grpc_options=self._conn.grpc_options(name, "attach"))
        old.close()
        log.warning("cleared the leftover gRPC session %r", name)
        return nidaqmx.Task(name, grpc_options=self._conn.grpc_options(name, "new"))

    def _configure_task(self, first: bool = False) -> None:
        """Create, configure and commit the task (at open and after every recovery)."""
        from nidaqmx.constants import (  # noqa: PLC0415
            AccelSensitivityUnits, AccelUnits, AcquisitionType, Coupling, ExcitationSource, OverwriteMode, TaskMode)
        from nidaqmx.stream_readers import AnalogMultiChannelReader, AnalogUnscaledReader  # noqa: PLC0415

        cfg = self.cfg
        task = self._new_task(first)
        try:
            for ch in cfg.channels:
                r = self.input_range_ms2(ch)
                chan = task.ai_channels.add_ai_accel_chan(
                    ch.physical_channel, name_to_assign_to_channel=ch.name,
                    min_val=-r, max_val=r,
                    units=AccelUnits.METERS_PER_SECOND_SQUARED,
                    # nidaqmx 1.7 has no mV/(m/s²) unit: convert exactly with standard gravity.
                    sensitivity=ch.sensitivity_mv_per_ms2 * G_N,
                    sensitivity_units=AccelSensitivityUnits.MILLIVOLTS_PER_G,
                    current_excit_source=ExcitationSource.INTERNAL,
                    current_excit_val=ch.iepe_current_a,
                )
                # The coupling recorded is the one the driver was given (and verifies at commit).
                chan.ai_coupling = Coupling[ch.coupling.strip().upper()]
            rate = cfg.daq.sample_rate_hz
            n = max(1, int(round(rate * self.block_seconds)))
            # The buffer: a whole multiple of the block (DAQmx refuses an every-N interval that
            # does not divide the buffer on USB bulk/DMA, −200877; reads stay aligned), ≥ 2 blocks.
            buf = max(2, -(-int(round(rate * cfg.daq.buffer_seconds)) // n)) * n
            task.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=buf)
            # Ask for exactly this buffer (DAQmx would round small ones up to its default):
            # buffer_seconds is then how long the host may stall without a loss.
            task.in_stream.input_buf_size = buf
            # Overwrite mode keeps the clock running over an overrun, so the loss is countable.
            task.in_stream.overwrite = OverwriteMode.OVERWRITE_UNREAD_SAMPLES
            self._rate = float(task.timing.samp_clk_rate)  # a property read verifies the task
            # Reserve the module and program the hardware now: reservation (−50103) and timing
            # errors surface here, not after the session folder exists.
            task.control(TaskMode.TASK_COMMIT)
        except BaseException:
            try:
                task.close()
            except Exception:  # noqa: BLE001 - closing a half-made task; the first error matters
                pass
            raise
        # Raw reads (format 2.0): the converter's codes (DAQmxReadBinaryI32, nidaqmx
        # AnalogUnscaledReader.read_int32) with each channel's device scaling coefficients
        # (AI.DevScalingCoeff, nidaqmx ai_dev_scaling_coeff: the polynomial NI-DAQmx itself uses
        # from the device's native format to volts), so that the recording holds exactly what the
        # module gave. A driver or module that does not give them: scaled float64 reads, as before.
        scalings = self._read_scalings(task)
        reader = AnalogUnscaledReader(task.in_stream) if scalings else AnalogMultiChannelReader(task.in_stream)
        reader.verify_array_shape = False  # shape fixed here; saves an attribute RPC per read
        with self._lock:
            self._task = task
            self._reader = reader
            self._scalings = scalings
            self._n = n
            self._buffer_samples = buf
            # Room for a catch-up read of up to 1 s (or the whole buffer) at once.
            self._max_blocks = max(1, min(buf // n, int(round(1.0 / self.block_seconds))))
            # One flat array: a read of k samples uses its C-contiguous prefix viewed as
            # (channels, k) — the local driver's ctypes interface requires contiguous arrays.
            self._flat = np.zeros(len(cfg.channels) * n * self._max_blocks, np.int32 if scalings else np.float64)

    def _read_scalings(self, task) -> tuple | None:
        """Each channel's :class:`logger.format.Scaling` (device coefficients, code → volts, and
        the sensitivity the driver was given, in V per m/s²), or None when the driver gives no
        coefficients (then the source reads scaled values)."""
        errors = _daq_error_types()
        out = []
        for ch in self.cfg.channels:
            try:
                coeffs = tuple(float(c) for c in task.ai_channels[ch.name].ai_dev_scaling_coeff)
                # The volts per m/s² of the sensitivity passed to the driver (mV/g, G_N), computed
                # as the driver was given it.
                out.append(ni9233_scaling(ch.sensitivity_mv_per_ms2 * G_N * 1e-3 / G_N, coeffs))
            except (errors.DaqError, errors.RpcError, ValueError) as exc:
                log.warning("channel %s: no device scaling coefficients (%s): recording scaled values (float32)",
                            ch.name, _describe_error(exc))
                return None
        return tuple(out)

    def _read_into(self, buf: np.ndarray, n: int, timeout: float) -> int:
        if self._scalings:
            return self._reader.read_int32(buf, n, timeout=timeout)
        return self._reader.read_many_sample(buf, n, timeout=timeout)

    def start(self, sink) -> None:
        if self._task is None:
            raise LoggerError("NidaqSource.start() before open()")
        self._sink = sink
        self._stopping.clear()
        if self._conn is not None:
            self._conn.cap_s = None  # a source stopped once and started again: full deadlines
        self._clock = self._clock or SampleClockEstimator(self._rate)
        self._start_task(first=True)
        self._settling("start")
        self._thread = threading.Thread(target=self._run, name="nidaq-reader", daemon=True)
        self._thread.start()

    def _start_task(self, first: bool) -> None:
        self._start_returned_ns = None
        self._task.start()
        t = host_time_ns()
        with self._lock:
            self._start_returned_ns = t
            if first:
                self._clock.bound_start(t)

    def _settling(self, after: str) -> None:
        settle = self.cfg.daq.settle_seconds
        if settle > 0:
            # IEPE bias and AC coupling settle after every start (and a replug power-cycles the
            # module): the analysis keeps sequences overlapping this interval out of the bins.
            self._sink(SourceEvent("SETTLING", self._start_returned_ns or host_time_ns(),
                                   f"IEPE bias / AC coupling settling after {after}: {settle:g} s",
                                   duration_s=settle, source="nidaq"))

    def request_stop(self) -> None:
        """First step of the recorder's stop: the reader ends at its next call (nothing joined)."""
        self._stopping.set()
        if self._conn is not None:
            self._conn.cap_s = STOP_DEADLINE_S

    @property
    def recovering(self) -> bool:
        """True while the task is being restarted after a fault (no samples can arrive)."""
        return self._recovering.is_set()

    def stop(self) -> None:
        """Stop within :data:`STOP_JOIN_S` + :data:`STOP_DEADLINE_S` whatever the driver does.

        The reader ends at its next call (≤ one block on a live driver). A reader still stuck in
        a call after :data:`STOP_JOIN_S` (a frozen gRPC server) is cut loose: the gRPC channel is
        closed, which ends its call at once (CANCELLED); on the local driver the (daemon) thread
        is left to the driver. The task is then cleared with the stop deadline; a task that
        could not be cleared stays on the server (the next run says so: --take-over)."""
        self.request_stop()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=STOP_JOIN_S)
            if t.is_alive():
                log.warning("the NI reader did not return within %.1f s (the driver/server does not answer): "
                            "leaving it", STOP_JOIN_S)
                if self._conn is not None and self._conn.channel is not None:
                    self._conn.close()  # ends the call in flight (CANCELLED)
                    t.join(timeout=0.5)
        self._thread = None
        self._close_task_quietly(wait_s=STOP_DEADLINE_S + 0.2)

    def close(self) -> None:
        """Stop if running and release everything (task, gRPC channel, an owned in-process server)."""
        self.stop()
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        for o in self._owned:
            try:
                o.stop()
            except Exception as exc:  # noqa: BLE001
                log.debug("stopping %r: %s", o, exc)
        self._owned = []

    def clock_report(self) -> dict[str, str]:
        """Sample clock against host clock, and the gap tally — for the recording's closing record.

        The recorder stores each item as ``clock_<key>``.
        """
        with self._lock:
            rep = self._clock.report() if self._clock else {}
            rep.update({
                "gaps": str(self._gaps),
                "lost_samples_exact": str(self._lost_exact),
                "lost_samples_estimated": str(self._lost_estimated),
                "samples_read": str(self._index - self._lost_exact - self._lost_estimated),
                "held_back_s": f"{self._held_back_s:.1f}",
                "input_delay_ns": str(self._delay_ns),
                "grpc_fast_copy": str(self._fast_copy).lower(),
                "read_block_samples": str(self._n),
            })
        return rep

    # -- the reader thread: owns the task --
    def _run(self) -> None:
        errors = _daq_error_types()
        try:
            while not self._stopping.is_set():
                try:
                    self._read_once()
                    continue
                except (errors.DaqError, errors.RpcError, _Silent) as exc:
                    fault: BaseException = exc
                if self._stopping.is_set():
                    return
                if getattr(fault, "error_code", None) == SAMPLES_NO_LONGER_AVAILABLE:
                    # Errors inside the skip (the device gone meanwhile, a second overwrite the
                    # skip could not outrun) go to the recovery, never to the outer handler.
                    again = self._skip_overwritten_or_fault()
                    if again is None:
                        continue
                    fault = again
                    if self._stopping.is_set():
                        return
                if not self._recover(fault):
                    return
        except Exception as exc:  # noqa: BLE001 - never let the reader die silently
            if not self._stopping.is_set():
                log.error("NI reader failed: %s", _describe_error(exc), exc_info=log.isEnabledFor(logging.DEBUG))
                self._sink(SourceEvent("ERROR", host_time_ns(), f"{_describe_error(exc)}; acquisition stopped",
                                       source="nidaq"))

    def _read_timeout(self, n: int) -> float:
        """DAQmx timeout of a read of ``n`` samples: its length + ≤ 0.5 s (so stop() and the
        watchdog are answered). The gRPC deadline adds :data:`RPC_DEADLINE_MARGIN_S` to it."""
        return min(0.5, self.cfg.daq.watchdog_seconds) + n / self._rate

    def _read_once(self) -> None:
        errors = _daq_error_types()
        sink = self._sink
        if not sink_has_room(sink):
            # Hold back: the samples stay in the driver's buffer; an overrun is then counted
            # exactly by DAQmx's overwrite accounting (−200279 → GAP).
            if self._stopping.wait(0.01):
                return
            with self._lock:
                self._held_back_s += 0.01
            return
        n = self._n
        blocks = 1
        if self._catch_up:
            # Behind the clock (the last read returned at once, or after a gap): read every whole
            # block waiting, in one call. Caught up, a read waits for its block and no attribute
            # is read (each is a round trip over gRPC).
            self._catch_up = False
            blocks = max(1, min(self._max_blocks, self._task.in_stream.avail_samp_per_chan // n))
        # Blocking read with a short timeout so that stop() is answered; consecutive timeouts
        # add up to the watchdog (no data for daq.watchdog_seconds → restart the task).
        timeout = self._read_timeout(n * blocks)
        buf = self._view(n * blocks)
        called = time.monotonic()
        try:
            got = self._read_into(buf, n * blocks, timeout)
        except errors.DaqReadError as exc:
            if exc.error_code != SAMPLES_NOT_YET_AVAILABLE:
                raise
            # A timed-out read returns the samples it did read (the gRPC Device Server answers
            # OK with status −200284 and samps_per_chan_read, grpc-device nidaqmx_service.cpp
            # ReadAnalogF64); they are kept. Group-by-channel: channel c's samples start at
            # c × (samples asked), as nidaqmx's own Task.read slices them (data[:, :samples_read]).
            got = int(exc.samps_per_chan_read or 0)
            if got:
                self._emit(buf[:, :got], host_time_ns())
                self._silent_for = 0.0
                return
            self._silent_for += timeout
            if self._silent_for >= self.cfg.daq.watchdog_seconds:
                self._silent_for = 0.0
                raise _Silent(f"no samples for {self.cfg.daq.watchdog_seconds:g} s (watchdog)") from None
            return
        self._silent_for = 0.0
        arrival = host_time_ns()
        # Samples were already waiting if the read returned in under a quarter of its length.
        self._catch_up = time.monotonic() - called < 0.25 * got / self._rate
        for k in range(0, got, n):
            self._emit(buf[:, k:k + n], arrival if k + n >= got else arrival - int((got - k - n) / self._rate * 1e9))

    def _view(self, k: int) -> np.ndarray:
        nch = len(self.cfg.channels)
        return self._flat[: nch * k].reshape(nch, k)

    def _emit(self, data: np.ndarray, arrival: int) -> None:
        n = data.shape[1]
        with self._lock:
            if self._pending_restart is not None:
                self._emit_restart_gap(n, arrival)
            t = self._clock.place(self._index, n, arrival) - self._delay_ns
            sc = self._scalings
            if sc:
                codes = data.copy()
                values = np.empty(codes.shape, np.float32)
                for i, s in enumerate(sc):
                    s.values(codes[i], out=values[i])
                block = AccelBlock(self._index, t, arrival, self._rate, values, codes, sc)
            else:
                block = AccelBlock(self._index, t, arrival, self._rate, data.copy())
            self._index += n
        self._sink(block)

    #: A skip whose own read is overwritten again (the host still too slow) is retried this often
    #: with fresh counts before the task is restarted.
    SKIP_ATTEMPTS = 3

    def _skip_overwritten_or_fault(self) -> BaseException | None:
        """After −200279: skip (:meth:`_skip_overwritten`); None when done, else the error to recover from."""
        errors = _daq_error_types()
        fault: BaseException | None = None
        for _ in range(self.SKIP_ATTEMPTS):
            if self._stopping.is_set():
                return None
            try:
                self._skip_overwritten()
                return None
            except (errors.DaqError, errors.RpcError) as exc:
                if getattr(exc, "error_code", None) != SAMPLES_NO_LONGER_AVAILABLE:
                    log.warning("the skip past an overwrite failed: %s", _describe_error(exc))
                    return exc
                fault = exc
                log.warning("the skip past an overwrite was overwritten again: skipping again")
        return fault

    def _skip_overwritten(self) -> None:
        """After −200279: move the read position past what was overwritten; GAP with the count.

        Nothing is counted until the read at the new position worked: a skip that fails (the
        device gone, overwritten again) leaves the index at the first lost sample, so the
        recovery's estimated GAP, or the next skip, covers the whole hole once."""
        stream = self._task.in_stream
        total = stream.total_samp_per_chan_acquired
        pos = stream.curr_read_pos
        size = stream.input_buf_size
        # Resume a quarter buffer ahead of the oldest sample still there, so that the next
        # reads are not overwritten again while the host catches up; a whole block of the
        # clock, so reads stay aligned.
        n = self._n
        resume = -(-(total - size + size // 4) // n) * n
        lost = max(0, resume - pos)
        now = host_time_ns()
        buf = self._view(n)
        stream.offset = lost
        try:
            self._read_into(buf, n, self._read_timeout(n))
        except BaseException:
            try:
                stream.offset = 0
            except Exception as exc:  # noqa: BLE001 - the read's error is the one that matters
                log.debug("resetting the read offset: %s", _describe_error(exc))
            raise
        with self._lock:
            first_lost = self._index
            self._index += lost
            self._gaps += 1
            self._lost_exact += lost
        self._sink(SourceEvent("GAP", now, f"NI-DAQmx buffer overwritten (−200279): {lost} samples per "
                               f"channel lost (exact, sample clock kept running)", sample_index=first_lost,
                               lost_samples=lost, source="nidaq"))
        self._emit(buf, host_time_ns())
        self._catch_up = True
        stream.offset = 0  # a failure here goes to the recovery; the samples above are kept

    def _emit_restart_gap(self, n: int, arrival: int) -> None:
        """First block after the clock restarted: estimate the lost count from host time (under _lock)."""
        last_index, last_end_ns = self._pending_restart
        self._pending_restart = None
        first_ns = arrival - int(round(n / self._rate * 1e9))
        if self._start_returned_ns is not None:
            first_ns = min(first_ns, self._start_returned_ns)
        lost = max(0, int(round((first_ns - last_end_ns) * 1e-9 * self._rate)))
        self._index = last_index + lost
        self._clock.restart(self._index, first_ns)
        self._gaps += 1
        self._lost_estimated += lost
        self._sink(SourceEvent("GAP", arrival, f"sample clock restarted after a driver fault: {lost} samples per "
                               "channel lost (ESTIMATED from host time, ± a few ms)", sample_index=last_index,
                               lost_samples=lost, source="nidaq"))

    def _modules_text(self) -> str:
        return ", ".join(dict.fromkeys(ch.physical_channel.partition("/")[0] for ch in self.cfg.channels))

    def _recover(self, exc) -> bool:
        """Any driver fault but the overwrite: close, recreate, commit, start — until it works or stop()."""
        errors = _daq_error_types()
        self._recovering.set()
        try:
            return self._recover_loop(exc, errors)
        finally:
            self._recovering.clear()

    def _recover_loop(self, exc, errors) -> bool:
        lost_at = host_time_ns()
        with self._lock:
            self._pending_restart = (self._index, self._clock.time_of(self._index))
        what = _fault_cause(exc)
        log.warning("%s: %s; restarting the task", what, _describe_error(exc))
        # The event first: closing the old task may itself wait for a server that hangs.
        self._sink(SourceEvent("DEVICE_LOST", lost_at, f"{_describe_error(exc)} ({what}); restarting the task",
                               sample_index=self._index, source="nidaq"))
        self._close_task_quietly()
        attempt = 0
        reserved_said = False
        while not self._stopping.is_set():
            delay = self.retry_backoff_s[min(attempt, len(self.retry_backoff_s) - 1)]
            if delay and self._stopping.wait(delay):
                return False
            attempt += 1
            try:
                self._configure_task()
                self._start_task(first=False)
            except (errors.DaqError, errors.RpcError, ConfigError) as exc2:
                self._close_task_quietly()
                if getattr(exc2, "error_code", None) == RESOURCE_RESERVED:
                    if not reserved_said:
                        # Not a device still gone: someone else holds the module (NI MAX's test
                        # panel, another program). Said once per recovery, retried meanwhile.
                        reserved_said = True
                        mods = self._modules_text()
                        text = (f"{mods} is reserved (NI-DAQmx error {RESOURCE_RESERVED}): another task or the MAX "
                                f"test panel holds {mods}; close it — the recording retries until it is free")
                        log.warning("%s", text)
                        self._sink(SourceEvent("WARNING", host_time_ns(), text, source="nidaq"))
                    else:
                        log.debug("still reserved (attempt %d)", attempt)
                    continue
                log.debug("device still gone (attempt %d): %s", attempt, _describe_error(exc2))
                continue
            self._sink(SourceEvent("DEVICE_REGAINED", host_time_ns(), f"acquisition restarted after {attempt} "
                                   f"attempt(s), {(host_time_ns() - lost_at) * 1e-9:.1f} s", sample_index=self._index,
                                   source="nidaq"))
            self._settling("the restart")
            return True
        return False

    def _close_task_quietly(self, wait_s: float | None = None) -> None:
        """Clear the task; with ``wait_s``, in a helper thread waited for at most that long (a
        driver that does not answer must not hold a stop)."""
        with self._lock:
            task, self._task = self._task, None
        if task is None:
            return

        def close() -> None:
            try:
                task.close()
            except Exception as exc:  # noqa: BLE001 - closing after a fault may fail again
                log.debug("closing the task: %s", _describe_error(exc))

        if wait_s is None:
            close()
            return
        helper = threading.Thread(target=close, name="nidaq-close", daemon=True)
        helper.start()
        helper.join(wait_s)
        if helper.is_alive():
            log.warning("the task %r could not be cleared within %.1f s (left on the driver/server)",
                        self._session_name or "local", wait_s)


class _Silent(Exception):
    """The watchdog: no samples arrived for ``daq.watchdog_seconds`` although no error was raised."""
