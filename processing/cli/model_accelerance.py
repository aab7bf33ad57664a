"""``carbody model accelerance``: the command line of the lab bench's predicted accelerance
(processing/lab/model.py; docs/lab.md)."""

from __future__ import annotations

import json

from processing import AnalysisError
from processing.model.cli_args import MODEL_SCHEMA_VERSION


def register(sub) -> None:
    """``carbody model accelerance`` (registered in processing/cli/model.py)."""
    p = sub.add_parser("accelerance", help="force-input accelerance of the lab bench's scale carbody (thesis 8.3)",
                       description="Accelerance a/F of the 1:10 scale carbody (chapter-6 beam model, the simulated "
                                   "bench's inferred parameters) for a force at the shaker's end: what `carbody lab "
                                   "analyse` measures. Distinct from `model frf` (track input).")
    p.add_argument("--bars", choices=("none", "non-inertia"), default="none", help="anti-bending bars (default none)")
    p.add_argument("--freqs", default="5:20:0.05", metavar="START:STOP:STEP", help="frequencies in Hz (default 5:20:0.05)")
    p.add_argument("--point", type=float, default=0.5, metavar="X",
                   help="accelerometer position, fraction of the length from the shaker's end (default 0.5, mid-beam)")
    p.add_argument("--beam-modes", type=int, default=1, metavar="N",
                   help="bending modes of the beam: 1 = the thesis's single-bending-mode method (default); "
                        "N > 1 = the bench's Ritz beam with N free-free bending modes (8 or more: converged within 1 %%)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_accelerance)


def cmd_accelerance(args) -> int:
    import numpy as np

    from logger import ConfigError
    from logger.lab.plan import parse_freqs
    from processing.lab.model import bench_model, predicted_accelerance

    try:
        f = np.array(parse_freqs(args.freqs))
    except ConfigError as exc:
        raise AnalysisError(str(exc)) from None
    if not 0 <= args.point <= 1:
        raise AnalysisError(f"--point must be in [0, 1] (fraction of the length), got {args.point:g}")
    bars = args.bars != "none"
    if not 1 <= args.beam_modes <= 20:
        raise AnalysisError(f"--beam-modes must be 1 to 20, got {args.beam_modes}")
    if args.beam_modes == 1:
        a = predicted_accelerance(bars, f, args.point)
        name = bench_model(bars).params.name + " (one bending mode, the thesis's method)"
    else:
        import dataclasses

        from logger.lab import bench

        p = dataclasses.replace(bench.THESIS_BENCH, n_bending=args.beam_modes)
        a = np.abs(bench.accelerance(p, bars, f, args.point * p.length_m))
        name = f"lab bench {'with' if bars else 'without'} bars (Ritz beam, {args.beam_modes} bending modes)"
    k = int(np.argmax(a))
    out = {"schema_version": MODEL_SCHEMA_VERSION,  # the model documents' version (docs/cli.md, JSON)
           "model": name, "point_x": args.point, "beam_modes": args.beam_modes,
           "peak": {"frequency_hz": float(f[k]), "accelerance": float(a[k])},
           "points": [{"frequency_hz": float(x), "accelerance": float(y)} for x, y in zip(f, a)]}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"{out['model']}: peak {f[k]:.3f} Hz, {a[k]:.4g} m/(N·s²) at x = {args.point:g} L")
    for x, y in zip(f, a):
        print(f"  {x:8.3f}  {y:10.4g}")
    return 0
