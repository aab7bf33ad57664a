"""``carbody export``: the command line of the CSV / MATLAB export (processing/export.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DESCRIPTION = ("carbody export: a session's acceleration as a time series for the tools researchers already use — "
               "CSV (any spreadsheet, pandas, MATLAB's readtable) or MATLAB's .mat (scipy.io).")


def register(sub) -> None:
    p = sub.add_parser("export", help="a session's samples with time, speed and flags as CSV or MATLAB .mat",
                       description=DESCRIPTION)
    p.add_argument("session", metavar="SESSION", help="a session folder or one part")
    p.add_argument("--format", choices=("csv", "mat"), required=True, help="csv or mat (MATLAB, scipy.io)")
    p.add_argument("--channel", action="append", default=[], metavar="NAME", help="channel to export (repeatable; default all)")
    p.add_argument("--start", metavar="ISO8601", help="first sample to export, GPS UTC (default: the first)")
    p.add_argument("--end", metavar="ISO8601", help="end of the export, GPS UTC, exclusive (default: the last sample)")
    p.add_argument("--out", required=True, metavar="FILE", help="FILE.csv or FILE.mat (refused if it exists, unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing FILE")
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    from processing.export import ExportOptions, export

    opts = ExportOptions(session=Path(args.session), out=Path(args.out), format=args.format, channels=tuple(args.channel),
                         start=args.start, end=args.end, force=args.force, progress=sys.stderr.isatty())
    n, path = export(opts)
    print(f"exported {n} samples to {path}")
    return 0


