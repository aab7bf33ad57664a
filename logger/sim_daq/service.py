"""The ``NiDAQmx`` gRPC service every fake NI gRPC Device Server of carbody is built on.

It serves the service of the stubs shipped with ``nidaqmx[grpc]`` (so the *real* nidaqmx
client runs against it) the way the NI gRPC Device Server answers (ni/grpc-device
``source/server/converters.h``, read by ``nidaqmx/_grpc_interpreter.py`` ``_invoke``):

- a DAQmx error is an aborted call (``UNKNOWN``) with the code in the ``ni-error`` trailing
  metadata (and, for a read that returned part of its samples, ``ni-samps-per-chan-read``);
- an RPC the fake does not implement answers ``UNIMPLEMENTED`` — never success with zeros, which
  would let a test pass on a call the real driver may refuse;
- a server shutting down ends in-flight calls as ``UNAVAILABLE``;
- a second server on the same port fails to bind (``grpc.so_reuseport`` 0) instead of sharing it.

Subclasses (the train fake :class:`logger.sim_daq.FakeDaqServer`, the lab bench
:class:`logger.lab.sim_devices.LabFakeServer`) implement RPC ``Name`` as ``_rpc_Name(request)``
(unary; a generator ``_rpc_Name(request, context)`` for server streaming), raise
:class:`~logger.sim_daq.errors.DaqmxFailure` for a driver error, and may override the hooks
:meth:`DaqmxService._impl`, :meth:`_hold`, :meth:`_before_call`, :meth:`_after_call` and :meth:`_on_stop`.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
from concurrent import futures
from typing import Any, Callable

from . import errors as E

log = logging.getLogger(__name__)


class ServerGoing(Exception):
    """The server is shutting down: in-flight calls end as UNAVAILABLE, as a real server's do."""


class GrpcStatus(Exception):
    """A call that ends with a gRPC status other than a DAQmx error (e.g. ALREADY_EXISTS)."""

    def __init__(self, code_name: str, message: str):
        super().__init__(message)
        self.code_name = code_name


class DaqmxService:
    """A fake NI gRPC Device Server's ``NiDAQmx`` service on ``host:port`` (0: any free port).

    :attr:`calls` lists every RPC received, :attr:`unimplemented_calls` those answered
    UNIMPLEMENTED (truth for tests).
    """

    def __init__(self, port: int = 0, *, host: str = "127.0.0.1", max_workers: int = 32):
        self._port = port
        self._host = host
        self._max_workers = max_workers
        self.calls: list[str] = []
        self.unimplemented_calls: list[str] = []
        self._server: Any = None
        self._pb2: Any = None
        self._session_pb2: Any = None
        self.address = ""

    # ---- hooks ------------------------------------------------------------------------------
    def _impl(self, name: str) -> Callable | None:
        """The implementation of RPC ``name``, or None (→ UNIMPLEMENTED)."""
        return getattr(self, "_rpc_" + name, None)

    def _before_call(self) -> None:
        """Called before every implemented RPC (raise :class:`ServerGoing` to refuse it)."""

    def _after_call(self) -> None:
        """Called after every implemented RPC, whether it succeeded or failed."""

    def _hold(self, name: str) -> None:
        """Called before every implemented RPC and again before its answer is sent: a server
        that has stopped answering (a frozen process) blocks here."""

    def _on_stop(self) -> None:
        """Called by :meth:`stop` before the gRPC server stops (wake blocked calls here)."""

    # ---- lifecycle --------------------------------------------------------------------------
    def start(self):
        import grpc

        from ..nidaq import grpc_stubs

        pb2, _pb2_grpc, session_pb2 = grpc_stubs()
        self._pb2, self._session_pb2 = pb2, session_pb2
        service = pb2.DESCRIPTOR.services_by_name["NiDAQmx"]
        handlers = {}
        for method in service.methods:
            req_cls = getattr(pb2, method.input_type.name)
            resp_cls = getattr(pb2, method.output_type.name)
            impl = self._impl(method.name)
            make = grpc.unary_stream_rpc_method_handler if method.server_streaming else grpc.unary_unary_rpc_method_handler
            wrap = self._wrap_stream if method.server_streaming else self._wrap_unary
            handlers[method.name] = make(wrap(method.name, impl), request_deserializer=req_cls.FromString,
                                         response_serializer=resp_cls.SerializeToString)
        # so_reuseport=0: a second server on the same port must fail to bind, not share it.
        # 1 MiB HTTP/2 frames: a 0.5-s read of 4 × 50 kS/s is 0.8 MB.
        self._server = grpc.server(futures.ThreadPoolExecutor(max_workers=self._max_workers),
                                   options=[("grpc.so_reuseport", 0), ("grpc.http2.max_frame_size", 1 << 20)])
        self._server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler(service.full_name, handlers),))
        try:
            port = self._server.add_insecure_port(f"{self._host}:{self._port}")
        except RuntimeError:  # grpc ≥ 1.6x raises instead of returning 0
            port = 0
        if port == 0:
            self._server = None
            raise OSError(f"cannot listen on {self._host}:{self._port}: the port is in use (or not allowed)")
        self.address = f"{self._host}:{port}"
        self._server.start()
        log.info("fake NI-DAQmx gRPC server (%s) on %s", type(self).__name__, self.address)
        return self

    def stop(self, grace: float = 0.5) -> None:
        self._on_stop()
        if self._server is not None:
            self._server.stop(grace=grace).wait()
            self._server = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ---- answering --------------------------------------------------------------------------
    def _unimplemented(self, name: str) -> E.Unimplemented:
        self.unimplemented_calls.append(name)
        return E.Unimplemented(f"{name} is not implemented by carbody's fake NI-DAQmx server")

    def _abort(self, context, exc: BaseException):
        import grpc

        if isinstance(exc, ServerGoing):
            context.abort(grpc.StatusCode.UNAVAILABLE, "server shutting down")
        if isinstance(exc, GrpcStatus):
            context.abort(getattr(grpc.StatusCode, exc.code_name), str(exc))
        if isinstance(exc, E.Unimplemented):
            context.abort(grpc.StatusCode.UNIMPLEMENTED, str(exc))
        assert isinstance(exc, E.DaqmxFailure)
        md = [("ni-error", str(exc.code))]
        if exc.samps_per_chan_read is not None:
            md.append(("ni-samps-per-chan-read", str(exc.samps_per_chan_read)))
        context.set_trailing_metadata(tuple(md))
        context.abort(grpc.StatusCode.UNKNOWN, str(exc))

    _ANSWERED = (ServerGoing, GrpcStatus, E.Unimplemented, E.DaqmxFailure)

    def _wrap_unary(self, name: str, impl: Callable | None):
        def handler(request, context):
            self.calls.append(name)
            try:
                if impl is None:
                    raise self._unimplemented(name)
                self._hold(name)
                if not context.is_active():
                    # A call its client gave up on (deadline, cancel) while the server was not
                    # answering is not executed: grpc-device's handlers begin with `if
                    # (context->IsCancelled()) return ::grpc::Status::CANCELLED;` (nidaqmx_service.cpp).
                    import grpc

                    context.abort(grpc.StatusCode.CANCELLED, "cancelled")
                self._before_call()
                try:
                    response = impl(request)
                finally:
                    self._after_call()
                self._hold(name)  # a call in flight when the server froze is not answered either
                return response
            except self._ANSWERED as exc:
                self._hold(name)
                self._abort(context, exc)

        return handler

    def _wrap_stream(self, name: str, impl: Callable | None):
        def handler(request, context):
            self.calls.append(name)
            try:
                if impl is None:
                    raise self._unimplemented(name)
                self._hold(name)
                self._before_call()
                yield from impl(request, context)
            except self._ANSWERED as exc:
                self._abort(context, exc)

        return handler


def serve_until_signal(server: DaqmxService, banner: str) -> int:
    """Print the address (stdout, for scripts) and ``banner`` (stderr); serve until SIGINT/SIGTERM."""
    done = threading.Event()
    old = {s: signal.signal(s, lambda *_: done.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"grpc://{server.address}", flush=True)
    print(f"{banner} on {server.address}; Ctrl-C to stop", file=sys.stderr, flush=True)
    try:
        while not done.wait(0.5):
            pass
    finally:
        server.stop()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
