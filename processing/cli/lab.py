"""``carbody lab run | analyse | compare`` (docs/lab.md)."""

from __future__ import annotations

import json
import logging
import sys
import threading

from processing import AnalysisError

log = logging.getLogger(__name__)


def register(sub) -> None:
    lab = sub.add_parser("lab", help="lab demonstrator: stepped-sine accelerance of the scale carbody (thesis 8.3)",
                         description="Stepped-sine accelerance on the NI chain (cDAQ-9174, NI 9234/9263/9219), its "
                                     "analysis and the comparison without/with anti-bending bars.")
    lsub = lab.add_subparsers(dest="lab_command", metavar="SUBCOMMAND", required=True)
    r = lsub.add_parser("run", help="run a stepped-sine plan and record it (a session folder of MCAP parts)",
                        description="Drive the shaker through the NI 9263 at each frequency of the plan (ramped on and "
                                    "off, never above lab.excitation.limit_v), record the accelerometers (NI 9234) and "
                                    "the force (NI 9219) per repeat. Keys: e / Esc / Space = emergency stop (ramp down "
                                    "now), q = stop; Ctrl-C stops too.")
    r.add_argument("--config", metavar="LAB.toml", help="lab configuration (default: the thesis's bench, logger/lab/default_lab.toml)")
    r.add_argument("--daq", metavar="ADDRESS", help="local | grpc://HOST:PORT | sim:// (overrides lab.daq_address)")
    r.add_argument("--freqs", metavar="START:STOP:STEP|LIST", help="frequency plan in Hz (overrides lab.plan.freqs)")
    r.add_argument("--repeats", type=int, metavar="N", help="recordings per frequency (overrides lab.plan.repeats)")
    r.add_argument("--seconds", type=float, metavar="T", help="length of one recording (overrides lab.plan.seconds)")
    r.add_argument("--fast", action="store_true",
                   help="simulated bench only: its clocks run 100x faster (a documented deviation of the fake)")
    r.add_argument("--bars", action="store_true", help="with --daq sim://: the simulated bench has the anti-bending bars")
    r.add_argument("--label", help="session label (overrides session.label)")
    r.add_argument("--out", required=True, metavar="SESSION", help="session folder to create (refused if it exists)")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--confirm-no-interlock", action="store_true",
                   help="run although lab.amplifier.interlock is empty (no hardware interlock: docs/lab.md)")
    r.set_defaults(func=cmd_lab_run)
    a = lsub.add_parser("analyse", aliases=["analyze"], help="accelerance per frequency, resonance, peak, damping")
    a.add_argument("session", metavar="SESSION")
    a.add_argument("--json", action="store_true", help="print JSON (docs/lab.md)")
    a.add_argument("--out", metavar="DIR", help="also write accelerance.csv and lab.json here")
    a.add_argument("--force", action="store_true", help="with --out: replace what an earlier run wrote there")
    a.set_defaults(func=cmd_lab_analyse)
    c = lsub.add_parser("compare", help="frequency shift and vibration reduction between two sessions (A without, B with bars)",
                        description="Frequency shift and vibration reduction rate from A (without the anti-bending bars) to "
                                    "B (with them), as JSON. Which session has the bars is read from each session (the "
                                    "simulated bench's configuration, else session.configuration): A with and B without "
                                    "is refused; a session that does not say, or two that say the same, are warned about.")
    c.add_argument("a", metavar="A", help="the session without the bars")
    c.add_argument("b", metavar="B", help="the session with the bars")
    c.add_argument("--json", action="store_true", help="print JSON (what compare always prints; accepted like every --json)")
    c.set_defaults(func=cmd_lab_compare)


def _config(args):
    import dataclasses

    from logger.lab.config import load_lab_config, replace_plan

    cfg, raw = load_lab_config(args.config)
    changes = {k: v for k, v in (("freqs", args.freqs), ("repeats", args.repeats), ("seconds", args.seconds)) if v is not None}
    if changes:
        cfg = replace_plan(cfg, **changes)
    if args.label is not None:
        cfg = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, label=args.label))
    if args.bars and cfg.session.configuration == "without bars":  # what compare reads (the label is the user's)
        cfg = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, configuration="with bars"))
    return cfg, raw


def cmd_lab_run(args) -> int:
    from logger import ConfigError
    from logger.lab.run import KeyWatcher, LabRun, install_stop_handlers

    cfg, raw = _config(args)
    address = args.daq if args.daq is not None else cfg.lab.daq_address
    if args.bars and address != "sim://":
        raise ConfigError("lab run: --bars chooses the simulated bench's configuration (--daq sim:// only); on a real "
                          "bench set session.configuration")
    stop = threading.Event()
    status = None
    if not args.quiet:
        def status(line: str) -> None:
            sys.stderr.write("\r" + line[:120])
            sys.stderr.flush()
    run = LabRun(cfg, args.out, address=address, fast=args.fast, bars=args.bars, config_bytes=raw, stop_event=stop,
                 status=status, confirm_no_interlock=args.confirm_no_interlock)
    restore = install_stop_handlers(run, stop)  # SIGINT, SIGTERM; Windows: SIGBREAK and the console closing
    keys = KeyWatcher(stop, run.estop_event).start()
    try:
        closing = run.run()
    finally:
        keys.close()
        restore()
    if status is not None:
        sys.stderr.write("\n")
    print(f"{args.out}: {closing['exit_status']} ({closing['reason']}); {closing['steps']} recordings, "
          f"{closing['accel_samples_per_channel']} accelerometer samples per channel, {closing['force_samples']} force samples; "
          f"output {'at 0 V' if closing['output_zeroed'] == 'true' else 'NOT CONFIRMED AT 0 V'}")
    return 0 if closing["exit_status"] in ("success", "abort") else 1


def cmd_lab_analyse(args) -> int:
    from processing.output import json_finite
    from processing.lab.analysis import analyse_lab, format_table, write_tables

    folder = None
    if args.out:
        from processing.output import OutputFolder

        folder = OutputFolder(args.out, "lab analyse", force=args.force)  # refused before any work
    r = analyse_lab(args.session)
    if args.json:
        print(json.dumps(json_finite(r.to_json()), indent=1, allow_nan=False))
    else:
        print(format_table(r))
    if folder is not None:
        written = write_tables(r, folder.path)
        folder.finish()
        print(f"tables: {', '.join(str(p) for p in written)}", file=sys.stderr if args.json else sys.stdout)
    return 0


def cmd_lab_compare(args) -> int:
    from processing.output import json_finite
    from processing.lab.analysis import analyse_lab, compare

    a, b = analyse_lab(args.a), analyse_lab(args.b)
    if not (a.response.peak_frequency_hz > 0 and a.response.peak_accelerance > 0):
        raise AnalysisError(f"{args.a}: no peak to compare with")
    if a.bars is True and b.bars is False:
        raise AnalysisError(f"lab compare: {args.a} has the anti-bending bars and {args.b} does not (as recorded): the "
                            f"comparison goes from A without to B with them: carbody lab compare {args.b} {args.a}")
    if a.bars is None or b.bars is None:
        unsaid = ", ".join(p for p, r in ((args.a, a), (args.b, b)) if r.bars is None)
        log.warning("lab compare: %s does not record whether the bench had the anti-bending bars "
                    "(session.configuration): taking A as without and B as with them", unsaid)
    elif a.bars == b.bars:
        log.warning("lab compare: both sessions are recorded %s the anti-bending bars: the shift and reduction "
                    "compare two runs of one configuration", "with" if a.bars else "without")
    print(json.dumps(json_finite(compare(a, b)), allow_nan=False))
    return 0
