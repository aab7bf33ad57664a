"""``carbody model``: predictions of the vertical vehicle model on the command line.

Sub-commands: ``eigen`` (modes), ``frf`` (frequency response to the irregularity), ``psd``
(acceleration PSD for a track spectrum), ``rms`` (r.m.s., Wb-weighted r.m.s. and Sperling Wz
against speed), ``bars-study`` (the anti-bending bars' effect against one bar parameter).
Common options: ``--params`` (a built-in set name or a TOML file; default series_21_76, the set
the simulator and the report use), ``--carbody``, ``--suspension``, ``--track``, ``--bars``,
``--bogies``, ``--bar-params``, ``--set NAME=VALUE`` (repeatable; ``bars.NAME`` for the bars),
``--json``; ``--plot FILE.png`` on frf/psd/rms/bars-study (drawn by processing/model/plot.py,
the model's only matplotlib user).

Handlers return an exit code and raise :class:`processing.AnalysisError` for bad input.
``main(argv)`` runs the sub-commands stand-alone: ``python -m processing.cli.model eigen``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Sequence

import numpy as np

from processing import AnalysisError, ProcessingError
from processing.model.bars import BAR_MODELS, BOGIE_MODELS, bar_param_help, builtin_bar_sets
from processing.model.matrices import CARBODY_MODELS, SUSPENSION_MODELS, TRACK_MODELS, VehicleModel
from processing.model.params import builtin_param_sets
from processing.model.response import acceleration_psd, frf, modes, rms_vs_speed
from processing.model.track import TRACK_SPECTRA

from processing.model.cli_args import MODEL_SCHEMA_VERSION, model_from_args, parse_band, parse_point, parse_speeds_kmh
from processing.model.plot import plot_series

__all__ = ["register", "main", "parse_speeds_kmh", "parse_point", "parse_band", "model_from_args", "DEFAULT_PARAMS"]


DEFAULT_PARAMS = "series_21_76"


def _add_common(p: argparse.ArgumentParser, *, plot: bool = True) -> None:
    p.add_argument("--params", default=DEFAULT_PARAMS,
                   help=f"parameter set: {', '.join(builtin_param_sets())} or a TOML file (default {DEFAULT_PARAMS}; "
                        "the thesis's reference vehicle is 'reference')")
    p.add_argument("--carbody", choices=CARBODY_MODELS, default="flexible")
    p.add_argument("--suspension", choices=SUSPENSION_MODELS, default="A")
    p.add_argument("--track", choices=TRACK_MODELS, default="rigid", help="track model (rigid or elastic)")
    p.add_argument("--bars", choices=BAR_MODELS, default="none",
                   help="anti-bending bars: none, non-inertia (longitudinal springs) or inertia (beams on elastic fastenings)")
    p.add_argument("--bogies", choices=BOGIE_MODELS, default="dynamic",
                   help="dynamic (bounce and pitch on the primary suspension) or imposed (they follow the rails: the thesis's ch. 6 simplified vehicle)")
    p.add_argument("--beam-modes", type=int, default=1, metavar="N",
                   help="bending modes of the carbody beam: 1 = the thesis's single-bending-mode method (default); "
                        "N > 1 adds the next free-free modes (the converged beam: the bars' end moments bend them too)")
    p.add_argument("--bar-params", default="reference", metavar="SET",
                   help=f"bar parameter set: {', '.join(builtin_bar_sets())} or a TOML file with a [bars] section")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help=f"override one parameter (repeatable); bar parameters: {bar_param_help()} (bars.K accepts inf)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    if plot:
        p.add_argument("--plot", metavar="FILE.png", help="also draw a figure (needs matplotlib; refused if FILE exists, unless --force)")
        p.add_argument("--force", action="store_true", help="replace an existing --plot FILE")


def _add_response(p: argparse.ArgumentParser, *, speed_default: str, spectrum: bool) -> None:
    p.add_argument("--speed", default=speed_default, help="km/h: KMH, KMH,KMH or MIN:MAX:STEP")
    p.add_argument("--point", action="append", default=[], help="middle, bogie1, bogie2 or x in m (repeatable; default middle)")
    if spectrum:
        p.add_argument("--irregularity", choices=tuple(TRACK_SPECTRA), default="ORE_B176_low",
                       help="track irregularity spectrum (default ORE_B176_low)")


def _add_freq(p: argparse.ArgumentParser, fmin: float, fmax: float, n: int) -> None:
    p.add_argument("--fmin", type=float, default=fmin, help="Hz")
    p.add_argument("--fmax", type=float, default=fmax, help="Hz")
    p.add_argument("--n", type=int, default=n, help="number of frequencies")


def add_model_commands(parser: argparse.ArgumentParser) -> None:
    """Add the eigen/frf/psd/rms sub-commands to ``parser``."""
    sub = parser.add_subparsers(dest="model_command", metavar="{" + ",".join(MODEL_COMMANDS) + "}")
    sub.required = True
    p = sub.add_parser("eigen", help="eigenfrequencies, damping ratios and mode names")
    _add_common(p, plot=False)
    p.add_argument("--fmax", type=float, default=60.0, help="list modes up to this frequency (Hz)")
    p.set_defaults(func=_cmd_eigen)
    p = sub.add_parser("frf", help="frequency response of the carbody to the irregularity")
    _add_common(p)
    _add_response(p, speed_default="200", spectrum=False)
    _add_freq(p, 0.1, 30.0, 600)
    p.add_argument("--quantity", choices=("acceleration", "displacement"), default="acceleration")
    p.set_defaults(func=_cmd_frf)
    p = sub.add_parser("psd", help="PSD of the carbody acceleration for a track spectrum")
    _add_common(p)
    _add_response(p, speed_default="200", spectrum=True)
    _add_freq(p, 0.1, 30.0, 600)
    p.set_defaults(func=_cmd_psd)
    p = sub.add_parser("rms", help="r.m.s., Wb r.m.s. and Sperling Wz against speed")
    _add_common(p)
    _add_response(p, speed_default="20:250:10", spectrum=True)
    p.add_argument("--band", default="0.1:20", help="integration band FMIN:FMAX in Hz (default 0.1:20)")
    p.set_defaults(func=_cmd_rms)
    from processing.model import bars_study  # the design helper lives in its own module

    bars_study.add_parser(sub, _add_common)
    from processing.cli import model_accelerance  # the lab bench's force-input accelerance

    model_accelerance.register(sub)
    from processing.cli import model_fit  # `model fit` (processing/model/fit.py)

    model_fit.register(sub)
    for sp in sub.choices.values():  # every --plot through the output-safety helper (docs/cli.md)
        if any("--plot" in a.option_strings for a in sp._actions):
            sp.set_defaults(func=_guard_plot(sp.get_default("func")))


#: Every ``carbody model`` sub-command, as ``carbody --help`` and ``carbody model --help`` list them.
MODEL_COMMANDS = ("eigen", "frf", "psd", "rms", "bars-study", "accelerance", "fit")


def _guard_plot(func):
    """``--plot FILE``: refused before the computation if FILE exists (unless --force), is inside a
    session or cannot be written (processing/output.py), and drawn under a temporary name renamed
    onto FILE once complete."""
    def run(args) -> int:
        if not getattr(args, "plot", None):
            return func(args)
        from processing.extras import require
        from processing.output import output_file, temporary_beside

        require("matplotlib", "--plot")
        target = output_file(args.plot, force=args.force, what="the plot")
        tmp = temporary_beside(target)
        try:
            try:
                rc = func(argparse.Namespace(**{**vars(args), "plot": str(tmp)}))
            except ProcessingError as exc:  # named after the user's FILE, never the temporary name
                raise type(exc)(str(exc).replace(str(tmp), str(target))) from None
            if rc == 0 and tmp.stat().st_size > 0:
                tmp.replace(target)
                print(f"plot written to {target}", file=sys.stderr)
        finally:
            tmp.unlink(missing_ok=True)
        return rc

    run.__wrapped__ = func
    return run


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``carbody model`` to the program's sub-parsers."""
    p = subparsers.add_parser("model", help="vertical vehicle model: " + ", ".join(MODEL_COMMANDS))
    add_model_commands(p)
    return p


# --- handlers --------------------------------------------------------------------------
_model = model_from_args


def _points(args, model: VehicleModel) -> list[float]:
    pts = [parse_point(t, model.params.a_c) for t in (args.point or ["middle"])]
    model.output_rows(pts)
    return pts


def _freqs(args) -> np.ndarray:
    if not (math.isfinite(args.fmin) and math.isfinite(args.fmax) and 0 <= args.fmin < args.fmax):
        raise AnalysisError(f"need 0 <= --fmin < --fmax, got {args.fmin:g} and {args.fmax:g}")
    if not 2 <= args.n <= 1_000_000:
        raise AnalysisError(f"--n must be between 2 and 1000000, got {args.n}")
    return np.linspace(args.fmin, args.fmax, args.n)


def _header(model: VehicleModel) -> dict[str, Any]:
    out: dict[str, Any] = {"schema_version": MODEL_SCHEMA_VERSION,
                           "params": model.params.name, "carbody": model.carbody, "suspension": model.suspension, "track": model.track,
           "bars": model.bars, "bogies": model.bogies, "beam_modes": model.beam_modes}
    if model.bar_params is not None:
        out["bar_params"] = {k: (None if math.isinf(v) else v) for k, v in model.bar_params.as_dict().items()}
        out["bar_params"]["name"] = model.bar_params.name
    return out


def _describe(model: VehicleModel) -> str:
    text = f"{model.params.name}: {model.carbody} carbody, suspension {model.suspension}, {model.track} track"
    if model.bogies == "imposed":
        text += ", imposed bogies"
    if model.flexible and model.beam_modes > 1:
        text += f", {model.beam_modes} bending modes"
    if model.bars != "none":
        bp = model.bar_params
        text += (f", bars {model.bars} (l {bp.l:g} m, h {bp.h:g} m, k_z {bp.k_z:.3g} N/m, K {bp.K:g}, "
                 f"k_e {bp.k_e:.3g} N/m per bar)")
    return text


def _cmd_eigen(args) -> int:
    model = _model(args)
    ms = modes(model, fmax_hz=args.fmax)
    out = {
        **_header(model),
        "bending_free_free_hz": model.bending_free_free_hz if model.flexible else None,
        "modes": [{"name": m.name, "frequency_hz": round(m.frequency_hz, 6), "damping_ratio": round(m.damping_ratio, 6)} for m in ms],
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"# {_describe(model)}")
        print(f"{'mode':28s} {'f (Hz)':>9s} {'zeta':>7s}")
        for m in ms:
            print(f"{m.name:28s} {m.frequency_hz:9.3f} {m.damping_ratio:7.3f}")
    return 0


def _table(f: np.ndarray, cols: dict[str, np.ndarray], fmt: str = "{:12.5g}") -> None:
    print("f_hz".rjust(10) + "".join(k.rjust(14) for k in cols))
    for i, fi in enumerate(f):
        print(f"{fi:10.4f}" + "".join(fmt.format(c[i]).rjust(14) for c in cols.values()))


def _response_setup(args):
    """(model, frequencies, speeds in km/h, points) for frf and psd (one or more speeds)."""
    model = _model(args)
    f = _freqs(args)
    v = parse_speeds_kmh(args.speed)
    if v.size > 50:
        raise AnalysisError(f"frf/psd take at most 50 speeds, got {v.size}; use rms for a speed sweep")
    return model, f, v, _points(args, model)


def _columns(v: np.ndarray, pts: list[float], data: np.ndarray) -> dict[str, np.ndarray]:
    """Table/plot columns of (n_speed, n_point, n_f) data, one per speed and point."""
    cols = {}
    for i, vk in enumerate(v):
        for j, x in enumerate(pts):
            key = f"x={x:g}m" if v.size == 1 else f"{vk:g}kmh,x={x:g}m"
            cols[key] = data[i, j]
    return cols


def _cmd_frf(args) -> int:
    model, f, v, pts = _response_setup(args)
    H = frf(model, f, v / 3.6, pts, quantity=args.quantity)
    unit = "(m/s^2)/m" if args.quantity == "acceleration" else "m/m"
    if args.json:
        one = v.size == 1
        mag, ph = np.abs(H), np.angle(H)
        print(json.dumps({**_header(model), "speed_kmh": float(v[0]) if one else v.tolist(), "quantity": args.quantity,
                          "unit": unit, "points_m": pts, "f_hz": f.tolist(),
                          "magnitude": (mag[0] if one else mag).tolist(), "phase_rad": (ph[0] if one else ph).tolist()}))
    else:
        print(f"# |H| {args.quantity} in {unit} at {', '.join(f'{x:g}' for x in v)} km/h; {_describe(model)}")
        _table(f, _columns(v, pts, np.abs(H)))
    if args.plot:
        plot_series(args.plot, f, {k.replace("x=", "x = "): c for k, c in _columns(v, pts, np.abs(H)).items()}, "frequency (Hz)",
              f"|H| {unit}", f"{args.quantity} FRF at {', '.join(f'{x:g}' for x in v)} km/h", logy=True)
    return 0


def _cmd_psd(args) -> int:
    model, f, v, pts = _response_setup(args)
    S = acceleration_psd(model, f, v / 3.6, pts, track=args.irregularity)
    if args.json:
        one = v.size == 1
        print(json.dumps({**_header(model), "speed_kmh": float(v[0]) if one else v.tolist(), "irregularity": args.irregularity,
                          "unit": "(m/s^2)^2/Hz", "points_m": pts, "f_hz": f.tolist(), "psd": (S[0] if one else S).tolist()}))
    else:
        print(f"# acceleration PSD in (m/s^2)^2/Hz at {', '.join(f'{x:g}' for x in v)} km/h, {args.irregularity}; {_describe(model)}")
        _table(f, _columns(v, pts, S))
    if args.plot:
        plot_series(args.plot, f, {k.replace("x=", "x = "): c for k, c in _columns(v, pts, S).items()}, "frequency (Hz)",
              "PSD (m/s²)²/Hz", f"acceleration PSD at {', '.join(f'{x:g}' for x in v)} km/h", logy=True)
    return 0


def _cmd_rms(args) -> int:
    model = _model(args)
    v = parse_speeds_kmh(args.speed)
    pts = _points(args, model)
    lo, hi = parse_band(args.band)
    r = rms_vs_speed(model, v / 3.6, pts, track=args.irregularity, band_hz=(lo, hi))
    if args.json:
        print(json.dumps({**_header(model), "irregularity": args.irregularity, "band_hz": list(r.band_hz),
                          "points_m": pts, "speed_kmh": v.tolist(), "rms_mps2": r.rms.T.tolist(),
                          "rms_wb_mps2": r.rms_wb.T.tolist(), "sperling_wz": r.wz.T.tolist(),
                          "comfort_index": r.comfort.T.tolist()}))
    else:
        print(f"# r.m.s. of carbody acceleration (m/s^2), {args.irregularity}, band {lo:g}-{hi:g} Hz; {_describe(model)}")
        head = "speed_kmh".rjust(10)
        for x in pts:
            head += (f"{'rms@' + format(x, 'g'):>12s}{'Wb@' + format(x, 'g'):>12s}{'Wz@' + format(x, 'g'):>10s}"
                     f"{'N@' + format(x, 'g'):>10s}")
        print(head)
        for i, vk in enumerate(v):
            row = f"{vk:10.1f}"
            for j in range(len(pts)):
                row += f"{r.rms[i, j]:12.4f}{r.rms_wb[i, j]:12.4f}{r.wz[i, j]:10.3f}{r.comfort[i, j]:10.3f}"
            print(row)
    if args.plot:
        plot_series(args.plot, v, {f"x = {x:g} m": r.rms[:, j] for j, x in enumerate(pts)}, "speed (km/h)",
              "r.m.s. acceleration (m/s²)", "carbody acceleration r.m.s.", logy=False)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry: ``python -m processing.cli.model eigen --json``."""
    parser = argparse.ArgumentParser(prog="carbody model", description="vertical vehicle model")
    add_model_commands(parser)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ProcessingError as exc:
        print(f"carbody: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
