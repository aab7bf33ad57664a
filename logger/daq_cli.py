"""``carbody sim-daq`` (a fake NI gRPC Device Server) and ``carbody devices`` (what is plugged in).

``devices`` exits 0 when the NI-DAQmx query worked (local driver or ``--daq grpc://HOST:PORT``)
and 2 when NI-DAQmx could not be reached (no driver installed, server unreachable): one line on
stderr says why, and the serial ports are listed either way.
"""

from __future__ import annotations

import os
import sys

from . import ConfigError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sim-daq", help="run a fake NI-DAQmx gRPC Device Server (cDAQ-9171 + NI 9233) on 127.0.0.1",
        description="A fake NI gRPC Device Server emulating a cDAQ-9171 with an NI 9233 at cDAQ1Mod1, as strict as "
                    "NI-DAQmx where carbody depends on it (docs/ni-daq.md), for `carbody record --daq "
                    "grpc://127.0.0.1:PORT`. Prints its address; runs until Ctrl-C or SIGTERM. A port already in "
                    "use is refused (exit 2).")
    p.add_argument("--tcp-port", "--listen-port", "--port", dest="listen_port", type=int, default=0, metavar="PORT",
                   help="TCP port on 127.0.0.1 to listen on (default: any free port; --listen-port and --port are older "
                        "spellings, still accepted)")
    p.add_argument("--rate-drift-ppm", type=float, default=0.0, metavar="PPM",
                   help="sample clock error against the host clock (default 0)")
    p.add_argument("--seed", type=int, default=1, help="seed of the deterministic waveform (default 1)")
    p.add_argument("--inject", action="append", default=[], metavar="CODE:SAMPLE_INDEX[:SECONDS]",
                   help="the acquisition fails with DAQmx error CODE when the clock reaches SAMPLE_INDEX "
                        "(repeatable; write --inject=-88705:4000 or --inject 88705:4000, DAQmx errors being "
                        "negative; -200279 is a real buffer overwrite; a removal code -201003, -88705, -88709 or "
                        "-50405 takes the device out of the system for SECONDS, default 2, as a re-enumeration does)")
    p.add_argument("--freeze-at", action="append", default=[], metavar="SAMPLE:SECONDS",
                   help="once SAMPLE samples were served, stop answering every call for SECONDS (like a "
                        "SIGSTOPped server; the device's clock runs on)")
    p.add_argument("--dead-channel", action="append", default=[], type=int, metavar="N",
                   help="input aiN carries only the module's noise floor (sensor cable off; repeatable)")
    p.add_argument("--settling-tau-s", type=float, default=None, metavar="S",
                   help="time constant of the IEPE settling transient after each power-on (default: the "
                        "0.5 Hz AC coupling's 0.32 s; 0 = none)")
    p.add_argument("--no-bursts", action="store_true", help="deliver samples on a perfect clock (not USB packets)")
    p.add_argument("--stall", action="append", default=[], metavar="INDEX:SECONDS",
                   help="withhold events for SECONDS from sample INDEX (forces a buffer overwrite)")
    p.add_argument("--unplug", action="append", default=[], metavar="INDEX:SECONDS",
                   help="the chassis disappears for SECONDS at sample INDEX (then a power-cycled module)")
    p.add_argument("--error", action="append", default=[], metavar="INDEX",
                   help="same as --inject -200361:INDEX")
    p.add_argument("--lab", action="store_true", help="the lab bench instead: cDAQ-9174 with NI 9234, 9263, 9219 and a "
                   "simulated scale carbody (docs/lab.md)")
    p.add_argument("--bars", action="store_true", help="with --lab: the scale carbody has the anti-bending bars")
    p.add_argument("--fast", action="store_true", help="with --lab: device clocks 100x faster (for `carbody lab run --fast`)")
    p.add_argument("--state", metavar="FILE", help="with --lab: keep the output's state in FILE (survives a killed server)")
    p.set_defaults(func=cmd_sim_daq)

    p = subparsers.add_parser(
        "devices", help="list NI-DAQmx devices and modules, and serial ports",
        description="NI devices (product type, serial number, ai channels) through the local NI-DAQmx "
                    "driver or an NI gRPC Device Server, and the serial ports (GPS). Exit 2 if NI-DAQmx "
                    "cannot be reached (the serial ports are still listed).")
    p.add_argument("--daq", default="", metavar="grpc://HOST:PORT",
                   help="NI gRPC Device Server (default: the local driver)")
    p.set_defaults(func=cmd_devices)


def cmd_sim_daq(args) -> int:
    if args.lab:
        from .lab.sim_devices import serve

        return serve(args)
    from .daq_source import fake_options
    from .sim_daq import FakeDaqServer
    from .sim_daq.service import serve_until_signal

    if not 0 <= args.listen_port < 65536:
        raise ConfigError(f"sim-daq --tcp-port {args.listen_port}: not a TCP port")
    pairs = [("inject", v) for v in args.inject] + [("inject", f"-200361:{v}") for v in args.error]
    pairs += [("stall", v) for v in args.stall] + [("unplug", v) for v in args.unplug]
    pairs += [("freeze-at", v) for v in args.freeze_at]
    pairs += [("dead-channel", str(v)) for v in args.dead_channel]
    opts = fake_options(pairs)
    server = FakeDaqServer(args.listen_port, rate_drift_ppm=args.rate_drift_ppm, seed=args.seed,
                           settling_tau_s=args.settling_tau_s, bursty=not args.no_bursts, **opts)
    # gRPC's core would print its own (multi-line) bind failure on stderr: ours is the one line.
    os.environ.setdefault("GRPC_VERBOSITY", "NONE")
    try:
        server.start()
    except (OSError, RuntimeError) as exc:
        raise ConfigError(f"sim-daq: {exc}") from None
    return serve_until_signal(server, f"fake NI gRPC Device Server ({server.bench.description})")


def _serial_ports() -> list[str] | None:
    """Serial ports via gps.serial_source.list_ports() (the one module importing pyserial)."""
    try:
        from gps import serial_source
    except ImportError:
        return None
    lister = getattr(serial_source, "list_ports", None)
    if lister is None:
        return None
    out = []
    for p in lister():
        if isinstance(p, str):
            out.append(p)
        elif isinstance(p, dict):
            out.append("  ".join(str(v) for v in p.values() if v))
        else:
            out.append("  ".join(str(x) for x in (getattr(p, "device", p), getattr(p, "description", ""),
                                                   getattr(p, "hwid", "")) if x))
    return out


def cmd_devices(args) -> int:
    from .nidaq import DaqUnavailable, describe_devices, parse_address

    parse_address(args.daq)  # bad address: ConfigError (exit 2 via the dispatcher)
    status = 0
    try:
        devices = describe_devices(args.daq)
    except DaqUnavailable as exc:
        print(f"carbody devices: {exc}", file=sys.stderr)
        devices, status = None, 2
    if devices is not None:
        print(f"NI-DAQmx devices ({args.daq or 'local driver'}):")
        if not devices:
            print("  (none)")
        for d in devices:
            chans = d.get("ai_channels") or "-"
            print(f"  {d['name']:<12} {d['product_type']:<12} serial {d['serial']:<10} ai: {chans}")
    ports = _serial_ports()
    if ports is None:
        print("serial ports: (not available)")
    else:
        print("serial ports:" + ("" if ports else " (none)"))
        for p in ports:
            print(f"  {p}")
    return status
