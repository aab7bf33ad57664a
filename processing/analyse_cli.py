"""``carbody analyse``: sequences, r.m.s., spectra and peaks per speed bin."""

from __future__ import annotations

import json

from . import AnalysisError


def register(sub) -> None:
    p = sub.add_parser("analyse", aliases=["analyze"], help="sequences, r.m.s., spectra, peaks per speed bin",
                       description="Cut a recording into sequences and summarise them per speed bin.")
    p.add_argument("paths", nargs="+", metavar="PATH", help="a part or session folder (several: analysed one by one)")
    p.add_argument("--json", action="store_true", help="print the sequences and bins as JSON")
    add_analysis_options(p)
    p.set_defaults(func=cmd_analyse)


def add_analysis_options(p) -> None:
    p.add_argument("--channel", default="", help="channel to analyse (default: the first)")
    p.add_argument("--sequence", type=float, default=20.0, metavar="SECONDS", help="sequence length (default 20)")
    p.add_argument("--df", type=float, default=0.1, metavar="HZ", help="PSD resolution (default 0.1)")
    p.add_argument("--bin-width", type=float, default=10.0, metavar="KMH", help="speed bin width (default 10)")
    p.add_argument("--max-speed-gap", type=float, default=3.0, metavar="SECONDS", help="longest fix gap bridged (default 3)")
    p.add_argument("--include-flagged", action="store_true", help="use flagged sequences in the bins too")


def analysis_config(args):
    from .analysis import AnalysisConfig

    for name, value in (("--sequence", args.sequence), ("--df", args.df), ("--bin-width", args.bin_width), ("--max-speed-gap", args.max_speed_gap)):
        if not value > 0:
            raise AnalysisError(f"{name} must be > 0, got {value:g}")
    if args.sequence < 1.0 / args.df:
        raise AnalysisError(f"--sequence {args.sequence:g} s is shorter than one PSD segment (1/--df = {1 / args.df:g} s)")
    return AnalysisConfig(channel=args.channel, sequence_s=args.sequence, df_hz=args.df, bin_width_kmh=args.bin_width,
                          max_speed_gap_s=args.max_speed_gap, include_flagged=args.include_flagged)


def cmd_analyse(args) -> int:
    from logger.reader import Recording

    from .analysis import analyse, format_table

    cfg = analysis_config(args)
    results = [analyse(Recording(p), cfg) for p in args.paths]
    if args.json:
        out = [r.to_json() for r in results]
        print(json.dumps(out[0] if len(out) == 1 else out, indent=1, ensure_ascii=False))
    else:
        print("\n\n".join(format_table(r) for r in results))
    return 0


