"""``carbody import``: the command line of logger/importer.py (text to :class:`ImportOptions`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import ConfigError


def register(sub) -> None:
    i = sub.add_parser("import", help="make a carbody session from another logger's acceleration file and an NMEA capture",
                       description="Acceleration from CSV (one column per channel; a time column or --rate/--start; "
                                   "carbody's own export is recognised by its header and taken as it is) or "
                                   "NI TDMS (--channel), speed from an NMEA capture aligned by GPS UTC. The session starts "
                                   "at the data's first sample; its measurement chain, route and vehicle are what you give "
                                   "(options or --config), unknown otherwise. A time column is checked over the whole file.")
    i.add_argument("--accel", required=True, metavar="FILE", help="CSV or TDMS file")
    i.add_argument("--rate", type=float, metavar="HZ", help="sample rate (CSV without a time column; TDMS without wf_increment)")
    i.add_argument("--start", metavar="ISO8601", help="UTC time of the first sample, e.g. 2024-06-14T06:30:00Z")
    i.add_argument("--nmea", metavar="CAPTURE", help="raw NMEA capture of the GPS receiver (without: speed unknown)")
    i.add_argument("--out", required=True, metavar="SESSION_DIR", help="session folder to create (refused if it exists)")
    i.add_argument("--channel", action="append", default=[], metavar="NAME",
                   help="CSV column or TDMS channel ('group/channel' or 'channel') to import (repeatable; default all)")
    i.add_argument("--time-column", metavar="NAME", help="CSV column holding the sample time (s, or ISO 8601 UTC)")
    i.add_argument("--gaps", choices=("refuse", "event"), default=None,
                   help="a hole in the time column: refuse the file (default) or carry it as a GAP event of its exact length "
                        "(never interpolated; the default for carbody's own export, whose holes are the recording's gaps)")
    i.add_argument("--anti-bending-bars", choices=("fitted", "none", "unknown"), default="unknown",
                   help="does the car carry anti-bending bars (recorded as session.anti_bending_bars; the report compares without/with)")
    i.add_argument("--units", default="m/s^2", choices=["m/s^2", "g"], help="unit of the acceleration values")
    i.add_argument("--config", metavar="FILE", help="carbody TOML: [session] route/vehicle/label, [[channels]] chains "
                                                    "(matched by name, else by position), gps.output_latency_s")
    s = i.add_argument_group("session (override --config)")
    s.add_argument("--label", help="session label")
    s.add_argument("--route", help="route, e.g. 'Düsseldorf Hbf – Köln Hbf'")
    s.add_argument("--vehicle", help="vehicle, e.g. 'car, own vehicle'")
    s.add_argument("--operator", help="who measured")
    c = i.add_argument_group("measurement chain of every imported channel (overrides --config)")
    c.add_argument("--sensor-model", metavar="TEXT")
    c.add_argument("--sensor-serial", metavar="TEXT")
    c.add_argument("--sensitivity", type=float, metavar="MV_PER_MS2", help="sensitivity in mV/(m/s²)")
    c.add_argument("--calibration-date", metavar="DATE")
    c.add_argument("--range", type=float, metavar="MS2", help="measuring range ± m/s² (clipping is flagged against it)")
    c.add_argument("--coupling", help="coupling of the source logger (e.g. AC, DC)")
    c.add_argument("--ac-coupling-hz", type=float, metavar="HZ", help="its AC-coupling corner (0: none)")
    c.add_argument("--sensor-highpass-hz", type=float, metavar="HZ", help="the sensor's low-frequency corner (0: none)")
    w = i.add_argument_group("where each sensor was (per channel; overrides --config)")
    w.add_argument("--position", action="append", default=[], metavar="NAME=X_M",
                   help="x of channel NAME along the carbody from its centre, m, positive forward (repeatable)")
    w.add_argument("--axis", action="append", default=[], metavar="NAME=z|y|x",
                   help="axis of channel NAME: z vertical, y lateral, x longitudinal (repeatable)")
    w.add_argument("--polarity", action="append", default=[], metavar="NAME=+1|-1",
                   help="+1: positive reading = up/left/forward; -1 mounted reversed (repeatable)")
    i.set_defaults(func=cmd_import)


def _per_channel(flag: str, items: list[str], convert) -> dict:
    out = {}
    for item in items:
        name, sep, raw = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"import {flag}: expected NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = convert(raw.strip())
        except ValueError:
            raise ConfigError(f"import {flag} {item}: {raw.strip()!r} is not a valid value") from None
    return out


def options(args: argparse.Namespace):
    """The command line as typed options (the only place that reads the Namespace)."""
    from .importer import ChainOptions, ImportOptions

    chain = ChainOptions(sensor_model=args.sensor_model, sensor_serial=args.sensor_serial, sensitivity_mv_per_ms2=args.sensitivity,
                         calibration_date=args.calibration_date, range_ms2=args.range, coupling=args.coupling,
                         ac_coupling_hz=args.ac_coupling_hz, sensor_highpass_hz=args.sensor_highpass_hz)
    return ImportOptions(accel=Path(args.accel), out=Path(args.out), nmea=Path(args.nmea) if args.nmea else None,
                         rate_hz=args.rate, start=args.start, channels=tuple(args.channel), time_column=args.time_column,
                         units=args.units, config=args.config, label=args.label, route=args.route, vehicle=args.vehicle,
                         operator=args.operator, chain=chain,
                         positions_m=_per_channel("--position", args.position, float),
                         axes=_per_channel("--axis", args.axis, str.lower),
                         polarities=_per_channel("--polarity", args.polarity, lambda v: int(float(v))),
                         gaps=args.gaps, anti_bending_bars=args.anti_bending_bars, progress=sys.stderr.isatty())


def cmd_import(args: argparse.Namespace) -> int:
    from .importer import import_session

    opts = options(args)
    closing = import_session(opts)
    gaps = int(closing.get("gaps", "0") or 0)
    print(f"imported into {opts.out}: {closing.get('samples_per_channel')} samples per channel"
          f"{f', {gaps} gap(s) carried as GAP events' if gaps else ''}, "
          f"{closing.get('valid_fixes')} valid fixes ({closing.get('exit_status')})")
    return 0
