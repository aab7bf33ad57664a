"""``carbody replay``: the command line of the Rerun replay (processing/replay/; docs/replay.md)."""

from __future__ import annotations



def register(sub) -> None:
    p = sub.add_parser("replay", help="replay a recording in Rerun (map, speed, acceleration, sequences, spectrogram)",
                       description="Replay a part or session in Rerun on GPS-time and distance timelines. "
                                   "Without an option: --spawn when a display is available, else --save.")
    p.add_argument("path", metavar="SESSION", help="a session folder or one part-NNNN.mcap")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--save", metavar="FILE.rrd", help="write a Rerun file (default without a display: SESSION.rrd beside the session)")
    p.add_argument("--force", action="store_true", help="replace an existing FILE.rrd")
    out.add_argument("--spawn", action="store_true", help="start the Rerun viewer and stream into it")
    out.add_argument("--serve", action="store_true", help="serve the web viewer on localhost only (until Ctrl-C)")
    p.add_argument("--channel", default="", help="channel to analyse for sequences and spectrogram (default: the first)")
    p.add_argument("--full-rate-limit", type=float, default=None, metavar="HZ",
                   help="acceleration above this rate is decimated with an anti-alias FIR (default 2000)")
    p.add_argument("--web-port", "--port", dest="port", type=int, default=9090,
                   help="with --serve: web viewer (HTTP) port (default 9090; --port is the old spelling)")
    p.add_argument("--grpc-port", type=int, default=9876, help="with --serve: the viewer's gRPC port (default 9876)")
    p.set_defaults(func=cmd_replay)


def cmd_replay(args) -> int:
    from processing.replay.session import ReplayOptions, run_replay

    return run_replay(ReplayOptions(path=args.path, save=args.save, force=args.force, spawn=args.spawn, serve=args.serve,
                                    channel=args.channel, full_rate_limit=args.full_rate_limit, port=args.port,
                                    grpc_port=args.grpc_port))
