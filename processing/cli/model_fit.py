"""``carbody model fit``: the command line of the model calibration (processing/model/fit.py;
docs/model.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from processing import AnalysisError


def register(sub) -> None:
    """Add ``fit`` to the ``carbody model`` sub-commands."""
    from processing.model.fit import DEFAULT_FIT, FIT_NAMES
    from processing.model.matrices import CARBODY_MODELS, SUSPENSION_MODELS

    p = sub.add_parser("fit", help="fit model parameters to recorded sessions (per-bin PSDs, r.m.s. against speed)")
    p.add_argument("sessions", nargs="+", metavar="SESSION", help="session folder(s), pooled")
    p.add_argument("--fit", default=",".join(DEFAULT_FIT), metavar="NAME,...",
                   help=f"parameters to fit (default {','.join(DEFAULT_FIT)}; any of {', '.join(FIT_NAMES)})")
    p.add_argument("--params", default="series_21_76", help="starting parameter set: a built-in name or a TOML file (default series_21_76)")
    p.add_argument("--start-from", metavar="SET", help="start the fitted parameters at another set's values (e.g. reference); "
                   "the unfitted ones stay --params's")
    p.add_argument("--carbody", choices=CARBODY_MODELS, default="flexible")
    p.add_argument("--suspension", choices=SUSPENSION_MODELS, default="A")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one starting value (repeatable)")
    p.add_argument("--band", default="0.7:16", help="fitted band FMIN:FMAX in Hz (default 0.7:16)")
    p.add_argument("--df", type=float, default=0.05, help="frequency resolution of the fitted spectra, Hz (default 0.05: 20-s segments)")
    p.add_argument("--out", metavar="FILE.toml", help="write the fitted parameter set (with [provenance]; refused if FILE exists, unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing --out FILE")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_fit)




def _cmd_fit(args) -> int:
    from processing.model.fit import FORWARD_MODEL, _check_names, fit_sessions, write_fit_toml
    from processing.model.cli_args import parse_band
    from processing.model.params import parse_overrides

    names = _check_names(args.fit.split(","))
    band = parse_band(args.band)
    if not (math.isfinite(args.df) and 0.01 <= args.df <= 1.0):
        raise AnalysisError(f"--df must be between 0.01 and 1 Hz, got {args.df:g}")
    for s in args.sessions:
        if not Path(s).exists():
            raise AnalysisError(f"{s}: no such session")
    if args.out and not str(args.out).endswith(".toml"):
        raise AnalysisError(f"--out {args.out}: give a .toml file name")
    target = None
    if args.out:  # refused before the fit: an existing FILE (without --force), a session, a read-only folder
        from processing.output import output_file

        target = output_file(args.out, force=args.force, what="the parameter set")
    result, start = fit_sessions(args.sessions, params=args.params, names=names, carbody=args.carbody, suspension=args.suspension,
                                 overrides=parse_overrides(args.set), band_hz=band, df_hz=args.df,
                                 start_from=args.start_from)
    if target is not None:
        from processing.output import atomic_path

        with atomic_path(target) as tmp:  # written whole, or not at all
            write_fit_toml(result, start, tmp)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
        return 0
    lo, hi = result.speed_range_kmh or (float("nan"), float("nan"))
    print(f"# fit of {start.name} ({result.carbody} carbody, suspension {result.suspension}) to {len(result.sessions)} session(s), "
          f"{len(result.bins)} speed bins, {lo:.0f}–{hi:.0f} km/h, band {band[0]:g}–{band[1]:g} Hz")
    print(f"{'parameter':18s} {'start':>12s} {'fitted':>12s} {'95 % interval':>27s}")
    for n, p in result.parameters.items():
        ci = (f"{p['ci'][0]:.5g} … {p['ci'][1]:.5g}" if p["ci"] else "none (poor fit)") if p["fitted"] else "(kept at start)"
        print(f"{n:18s} {p['start']:12.5g} {p['value']:12.5g} {ci:>27s}")
    print(f"residual (r.m.s. of ln measured/predicted PSD): {result.residual:.3f}; noise floor "
          f"{result.quality.get('noise_floor', float('nan')):.3f}")
    if result.quality.get("poor_fit"):
        print(f"POOR FIT: {result.quality['note']}")
    for u in result.unidentifiable:
        print(f"not constrained by these data: {u['name']}: {u['reason']}")
    strong = [(a, b, c) for a, d in result.correlation.items() for b, c in d.items() if a < b and abs(c) > 0.8]
    for a, b, c in strong:
        print(f"note: {a} and {b} are correlated ({c:+.2f}): the data constrain mostly their combination")
    print(f"forward model: {FORWARD_MODEL}")
    if args.out:
        print(f"wrote {args.out}")
    return 0
