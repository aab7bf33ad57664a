"""``carbody analyse`` and ``carbody report`` (docs/analysis.md; ``carbody import`` is logger/import_cli.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from processing import AnalysisError
from processing.cli.common import add_analysis_options, analysis_config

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
    r.add_argument("--campaign", metavar="DIR", help="the campaign page of a carbody campaign folder instead (processing/campaign/run.py)")
    r.add_argument("--out", required=True, metavar="DIR", help="report folder (a new or empty folder)")
    r.add_argument("--force", action="store_true", help="replace the report an earlier run wrote there (other files are left alone)")
    r.add_argument("--model-params", default="series_21_76", metavar="SET",
                   help="vehicle model parameter set for the overlays (built-in name or TOML; default series_21_76)")
    r.add_argument("--no-model", action="store_true", help="no model overlays")
    add_analysis_options(r)
    r.set_defaults(func=cmd_report)


def _run_analyses(args, cfg, with_route: bool = False):
    from processing.analysis.batch import analyse_many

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
    from processing.analysis.session import format_table

    cfg = analysis_config(args)
    folder = None
    if args.out:
        from processing.output import OutputFolder

        folder = OutputFolder(args.out, "analyse", force=args.force)  # refused here, before any work
    good, errors = _run_analyses(args, cfg)
    if args.json:
        # One shape for one session or many (docs/cli.md): the analyses in the order given.
        doc = {"schema_version": ANALYSE_SCHEMA_VERSION, "analyses": [r.to_json() for r in good],
               "errors": [{"path": p, "error": e} for p, e in errors]}
        from processing.output import json_finite

        print(json.dumps(json_finite(doc), indent=1, ensure_ascii=False, allow_nan=False))
    elif good:
        print("\n\n".join(format_table(r) for r in good))
    if folder is not None and good:
        from processing.analysis.batch import write_tables

        write_tables(good, folder.path)
        written = folder.finish()
        print(f"tables written to {folder.path}: {', '.join(p.name for p in written)}", file=sys.stderr if args.json else sys.stdout)
    _raise_errors(errors, len(args.paths))
    return 0




def cmd_report(args) -> int:
    from processing.extras import require
    from processing.lab.analysis import is_lab_session, write_lab_report

    require("matplotlib", "carbody report")  # before any work: the figures need it
    from processing.output import OutputFolder
    from processing.report.html import write_report

    if args.campaign:  # a campaign folder (carbody campaign): its page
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


def cmd_report_campaign(args) -> int:
    """``carbody report --campaign DIR --out OUT``: the campaign page into a report folder."""
    from processing.campaign.run import campaign_report_html
    from processing.output import OutputFolder, atomic_write

    folder = OutputFolder(args.out, "report", force=args.force)  # refused here, before any work
    page = campaign_report_html(args.campaign)  # refused here if DIR is no campaign
    folder.path.mkdir(parents=True, exist_ok=True)
    with atomic_write(folder.path / "report.html", "w", encoding="utf-8") as f:
        f.write(page)
    folder.finish()
    print(f"campaign report written to {folder.path / 'report.html'}")
    return 0
