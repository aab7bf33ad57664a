"""``carbody campaign`` and ``carbody report --campaign``: the command line of the campaign
(processing/campaign/; docs/analysis.md, Campaigns)."""

from __future__ import annotations

import json
import sys

from processing.cli.common import add_analysis_options, analysis_config


def register(sub) -> None:
    p = sub.add_parser("campaign", help="many sessions analysed as one: Parquet datasets, comparisons (Dask)",
                       description="Find every session under the paths, analyse each once (cached by content, "
                                   "configuration and version) on Dask, and write one Parquet dataset per table "
                                   "partitioned by session_id, comparisons and DIR/campaign.json.")
    p.add_argument("paths", nargs="+", metavar="SESSION_OR_FOLDER", help="session folders or folders holding sessions")
    p.add_argument("--out", required=True, metavar="DIR", help="campaign folder (created, or reused when it is one)")
    p.add_argument("--scheduler", default="", metavar="ADDRESS", help="tcp://HOST:PORT of an existing Dask scheduler "
                   "(workers must read the session paths); default: a local cluster on this machine's cores")
    p.add_argument("--dashboard", default="", metavar="HOST:PORT", help="serve the local cluster's Dask dashboard "
                   "there (needs bokeh; e.g. 127.0.0.1:8787); default: none, and the cluster listens on 127.0.0.1 only")
    p.add_argument("--json", action="store_true", help="print the summary as JSON (docs/analysis.md, Campaigns)")
    add_analysis_options(p)  # its --jobs: the local cluster's workers
    p.set_defaults(func=cmd_campaign)


def cmd_campaign(args) -> int:
    from processing.campaign.run import SUMMARY, CampaignOptions, SchedulerLost, run_campaign
    from processing.output import json_finite

    cfg = analysis_config(args)
    options = CampaignOptions(jobs=args.jobs or 0, scheduler=args.scheduler, progress=not args.json,
                              dashboard=args.dashboard)
    try:
        summary = run_campaign(args.paths, args.out, cfg, options)
    except SchedulerLost as exc:  # the work ran and failed (exit 1), not bad input
        print(f"carbody: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(json_finite(summary), indent=1, ensure_ascii=False, allow_nan=False))
    else:
        print(f"campaign {summary['folder']}: {len(summary['sessions'])} sessions "
              f"({len(summary['analysed'])} analysed, {len(summary['cached'])} cached, {len(summary['failed'])} failed)")
        for s in summary["sessions"]:
            km = "" if s["km_start"] is None else f", km {s['km_start']:.1f} → {s['km_end']:.1f}"
            damaged = "  DAMAGED: " + s["damage"] if s.get("damaged") else ""
            print(f"  {s['session_id']}  {s['start_utc']}  {s['direction']}{km}  {s['sequences']} sequences  {s['status']}{damaged}")
        for f in summary["failed"]:
            print(f"  failed: {f['path']}: {f['reason']}")
    print(f"written to {summary['folder']}: {', '.join(summary['tables'])}, {SUMMARY}", file=sys.stderr if args.json else sys.stdout)
    return 1 if summary["failed"] else 0
