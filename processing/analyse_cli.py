"""``carbody analyse`` and ``carbody report`` (docs/analysis.md; ``carbody import`` is logger/import_cli.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import AnalysisError

#: Version of the ``analyse --json`` shape (docs/cli.md): raised when a field changes meaning or goes.
ANALYSE_SCHEMA_VERSION = 1


def register(sub) -> None:
    p = sub.add_parser("analyse", aliases=["analyze"], help="sequences, r.m.s., spectra, peaks, comfort per speed bin",
                       description="Cut recordings into sequences and summarise them per speed bin. Several sessions "
                                   "are analysed in parallel on the machine's cores.")
    p.add_argument("paths", nargs="+", metavar="PATH", help="a part or session folder (several: one analysis each)")
    p.add_argument("--json", action="store_true", help="print the analysis as JSON (docs/analysis.md)")
    p.add_argument("--out", metavar="DIR", help="write sequences, bins, comfort_zones as .csv and .parquet here (a new or empty folder)")
    p.add_argument("--force", action="store_true", help="with --out: replace the tables an earlier analyse wrote there")
    add_analysis_options(p)
    p.set_defaults(func=cmd_analyse)

    r = sub.add_parser("report", help="one self-contained HTML report of one or more sessions",
                       description="Analyse sessions and write DIR/report.html (figures embedded) and every figure as PNG.")
    r.add_argument("paths", nargs="*", metavar="SESSION", help="session folders or parts")
    r.add_argument("--campaign", metavar="DIR", help="the campaign page of a carbody campaign folder instead (processing/campaign.py)")
    r.add_argument("--out", required=True, metavar="DIR", help="report folder (a new or empty folder)")
    r.add_argument("--force", action="store_true", help="replace the report an earlier run wrote there (other files are left alone)")
    r.add_argument("--model-params", default="series_21_76", metavar="SET",
                   help="vehicle model parameter set for the overlays (built-in name or TOML; default series_21_76)")
    r.add_argument("--no-model", action="store_true", help="no model overlays")
    add_analysis_options(r)
    r.set_defaults(func=cmd_report)


def parse_band(text: str, name: str) -> tuple[float, float]:
    """``LO:HI`` in Hz (the spelling of every band option, as ``model rms --band``); the older
    ``LO,HI`` is accepted too."""
    try:
        lo, hi = (float(v) for v in text.replace(",", ":").split(":"))
    except ValueError:
        raise AnalysisError(f"{name} expects LOW:HIGH in Hz, got {text!r}") from None
    return lo, hi


def add_analysis_options(p) -> None:
    """Every option defaults to the analysis's own default (processing.analysis.AnalysisConfig,
    where the values are validated): only what the user gives is passed on. The figures in the
    help are checked against AnalysisConfig by tests/test_cli.py."""
    S = argparse.SUPPRESS
    p.add_argument("--channel", default=S, help="channel to analyse (default: the first with samples)")
    p.add_argument("--sequence", type=float, default=S, metavar="SECONDS", help="sequence length (default 20)")
    p.add_argument("--df", type=float, default=S, metavar="HZ", help="PSD resolution (default 0.1)")
    p.add_argument("--bin-width", type=float, default=S, metavar="KMH", help="speed bin width (default 10)")
    p.add_argument("--bin-edges", default=S, metavar="KMH,KMH,...", help="explicit speed bin edges instead of --bin-width")
    p.add_argument("--bounce-band", default=S, metavar="LO:HI", help="bounce peak search band, Hz (default 0.8:2.5)")
    p.add_argument("--bending-band", default=S, metavar="LO:HI", help="bending peak search band, Hz (default 6:12)")
    p.add_argument("--rms-band", default=S, metavar="LO:HI", help="band of the band-limited r.m.s., Hz (default 0.5:20)")
    p.add_argument("--max-speed-gap", type=float, default=S, metavar="SECONDS", help="longest fix gap bridged (default 3)")
    p.add_argument("--max-speed-range", type=float, default=S, metavar="KMH",
                   help="a sequence whose speed varies more is flagged speed_varying (default 10)")
    p.add_argument("--include-flagged", action="store_true", default=S, help="use flagged sequences in the bins too")
    p.add_argument("--chain-correction", action="store_true", default=S,
                   help="correct the spectra for the AC coupling and sensor roll-off (values recorded with the channel, else defaults)")
    p.add_argument("--ac-coupling-hz", type=float, default=S, metavar="HZ", help="AC-coupling corner to use (overrides the recorded value; 0: none)")
    p.add_argument("--sensor-highpass-hz", type=float, default=S, metavar="HZ", help="sensor roll-off corner to use (0: none)")
    p.add_argument("--modal-segment", type=float, default=S, metavar="SECONDS",
                   help="long segments of the session modal identification over contiguous clean sequences "
                        "(default 160; 0: the sequences' own PSDs only)")
    p.add_argument("--jobs", type=int, default=0, metavar="N", help="processes for several sessions (default: all cores)")


#: option dest -> AnalysisConfig field
_FIELDS = {"channel": "channel", "sequence": "sequence_s", "df": "df_hz", "bin_width": "bin_width_kmh",
           "bin_edges": "bin_edges_kmh", "bounce_band": "bounce_band_hz", "bending_band": "bending_band_hz",
           "rms_band": "rms_band_hz", "max_speed_gap": "max_speed_gap_s", "max_speed_range": "max_speed_range_kmh",
           "include_flagged": "include_flagged", "chain_correction": "chain_correction",
           "ac_coupling_hz": "ac_coupling_hz", "sensor_highpass_hz": "sensor_highpass_hz", "modal_segment": "modal_segment_s"}


def analysis_options(args: argparse.Namespace) -> dict:
    """The AnalysisConfig fields the user gave, parsed (the CLI adapter: text to typed values)."""
    given = {field: getattr(args, dest) for dest, field in _FIELDS.items() if hasattr(args, dest)}
    for key in ("bounce_band_hz", "bending_band_hz", "rms_band_hz"):
        if key in given:
            given[key] = parse_band(given[key], "--" + key[:-3].replace("_", "-"))
    if "bin_edges_kmh" in given:
        try:
            given["bin_edges_kmh"] = tuple(float(v) for v in given["bin_edges_kmh"].split(",") if v.strip())
        except ValueError:
            raise AnalysisError(f"--bin-edges expects KMH,KMH,..., got {given['bin_edges_kmh']!r}") from None
    return given


def analysis_config(args: argparse.Namespace):
    from .analysis import AnalysisConfig

    return AnalysisConfig(**analysis_options(args))


def _run_analyses(args, cfg, with_route: bool = False):
    from .batch import analyse_many

    results = analyse_many(args.paths, cfg, jobs=args.jobs or None, progress=not getattr(args, "json", False),
                           with_route=with_route)
    good = [a for _, a, _ in results if a is not None]
    errors = [(p, e) for p, a, e in results if a is None]
    return good, errors


def _raise_errors(errors, total: int) -> None:
    if not errors:
        return
    if total == 1:
        raise AnalysisError(errors[0][1])
    raise AnalysisError(f"{len(errors)} of {total} recordings could not be analysed: "
                        + "; ".join(e for _, e in errors))


def cmd_analyse(args) -> int:
    from .analysis import format_table

    cfg = analysis_config(args)
    folder = None
    if args.out:
        from .output import OutputFolder

        folder = OutputFolder(args.out, "analyse", force=args.force)  # refused here, before any work
    good, errors = _run_analyses(args, cfg)
    if args.json:
        # One shape for one session or many (docs/cli.md): the analyses in the order given.
        doc = {"schema_version": ANALYSE_SCHEMA_VERSION, "analyses": [r.to_json() for r in good],
               "errors": [{"path": p, "error": e} for p, e in errors]}
        print(json.dumps(_finite(doc), indent=1, ensure_ascii=False, allow_nan=False))
    elif good:
        print("\n\n".join(format_table(r) for r in good))
    if folder is not None and good:
        from .batch import write_tables

        write_tables(good, folder.path)
        written = folder.finish()
        print(f"tables written to {folder.path}: {', '.join(p.name for p in written)}", file=sys.stderr if args.json else sys.stdout)
    _raise_errors(errors, len(args.paths))
    return 0


def _finite(o):
    """NaN and infinities as null: the JSON stays valid JSON."""
    if isinstance(o, float):
        return o if o == o and o not in (float("inf"), float("-inf")) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def cmd_report(args) -> int:
    from .extras import require
    from .lab import is_lab_session, write_lab_report

    require("matplotlib", "carbody report")  # before any work: the figures need it
    from .output import OutputFolder
    from .report import write_report

    if args.campaign:  # a campaign folder (carbody campaign): its page
        from .campaign import cmd_report_campaign

        return cmd_report_campaign(args)
    if not args.paths:
        raise AnalysisError("report: give SESSION... or --campaign DIR")
    if args.paths and all(is_lab_session(p) for p in args.paths):  # lab sessions: the lab page (docs/lab.md)
        lab_folder = OutputFolder(args.out, "report", force=args.force)  # refused here, before any work
        write_lab_report(args.paths, lab_folder.path, model=not args.no_model)
        print(f"report written to {lab_folder.path}: report.html and {len(lab_folder.finish()) - 1} figure(s)")
        return 0

    cfg = analysis_config(args)
    folder = OutputFolder(args.out, "report", force=args.force)  # refused here, before any work
    good, errors = _run_analyses(args, cfg, with_route=True)
    if good:
        path = write_report(good, folder.path, model_params=None if args.no_model else args.model_params,
                            failed=[f"{p}: {e}" for p, e in errors])
        written = folder.finish()
        print(f"report written to {folder.path}: {Path(path).name} and {len(written) - 1} figure(s)")
    _raise_errors(errors, len(args.paths))
    return 0
