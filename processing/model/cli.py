"""``carbody model``: predictions of the vertical vehicle model on the command line.

Sub-commands: ``eigen`` (modes), ``frf`` (frequency response to the irregularity), ``psd``
(acceleration PSD for a track spectrum at one speed), ``rms`` (r.m.s., Wb-weighted r.m.s. and
Sperling Wz against speed). Common options: ``--params`` (a built-in set name or a TOML file),
``--carbody``, ``--suspension``, ``--track``, ``--set NAME=VALUE`` (repeatable), ``--json``,
``--plot FILE.png`` (drawn by processing/model/plot.py, the model's only matplotlib user).

Handlers return an exit code and raise :class:`processing.AnalysisError` for bad input.
``main(argv)`` runs the sub-commands stand-alone: ``python -m processing.model.cli eigen``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Sequence

import numpy as np

from processing import AnalysisError, ProcessingError
from processing.model.matrices import CARBODY_MODELS, SUSPENSION_MODELS, TRACK_MODELS, VehicleModel
from processing.model.params import builtin_param_sets, load_params, parse_overrides
from processing.model.response import acceleration_psd, frf, modes, rms_vs_speed
from processing.track import TRACK_SPECTRA

from .plot import plot_series

__all__ = ["register", "main", "parse_speeds_kmh", "parse_point"]


def parse_speeds_kmh(text: str) -> np.ndarray:
    """``"120"``, ``"100,140,160"`` or a range ``"MIN:MAX:STEP"`` (inclusive) in km/h."""
    text = text.strip()
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3 or parts[2] <= 0 or parts[1] < parts[0]:
                raise ValueError
            lo, hi, step = parts
            speeds = np.arange(lo, hi + step * 1e-9, step)
        else:
            speeds = np.array([float(x) for x in text.split(",") if x.strip()])
    except ValueError:
        raise AnalysisError(f"--speed expects KMH, KMH,KMH,... or MIN:MAX:STEP, got {text!r}") from None
    if speeds.size == 0 or np.any(~np.isfinite(speeds)):
        raise AnalysisError(f"--speed expects KMH, KMH,KMH,... or MIN:MAX:STEP, got {text!r}")
    if np.any(speeds <= 0):
        raise AnalysisError(f"speed must be > 0 km/h for a response to the track, got {text!r}")
    return speeds


def parse_point(text: str, a_c: float) -> float:
    """``middle``, ``bogie1`` (x = +a_c), ``bogie2`` (x = −a_c) or x in metres from the centre."""
    named = {"middle": 0.0, "m": 0.0, "bogie1": a_c, "b1": a_c, "bogie2": -a_c, "b2": -a_c}
    key = text.strip().lower()
    if key in named:
        return named[key]
    try:
        return float(text)
    except ValueError:
        raise AnalysisError(f"--point expects middle, bogie1, bogie2 or x in metres, got {text!r}") from None


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", default="reference",
                   help=f"parameter set: {', '.join(builtin_param_sets())} or a TOML file (default reference)")
    p.add_argument("--carbody", choices=CARBODY_MODELS, default="flexible")
    p.add_argument("--suspension", choices=SUSPENSION_MODELS, default="A")
    p.add_argument("--track", choices=TRACK_MODELS, default="rigid", help="track model (rigid or elastic)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one parameter (repeatable)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--plot", metavar="FILE.png", help="also draw a figure (needs matplotlib)")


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
    sub = parser.add_subparsers(dest="model_command", metavar="{eigen,frf,psd,rms}")
    sub.required = True
    p = sub.add_parser("eigen", help="eigenfrequencies, damping ratios and mode names")
    _add_common(p)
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


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``carbody model`` to the program's sub-parsers."""
    p = subparsers.add_parser("model", help="vertical vehicle model: eigen, frf, psd, rms")
    add_model_commands(p)
    return p


# --- handlers --------------------------------------------------------------------------
def _model(args) -> VehicleModel:
    params = load_params(args.params, parse_overrides(args.set))
    return VehicleModel(params, args.carbody, args.suspension, args.track)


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


def _header(model: VehicleModel) -> dict:
    return {"params": model.params.name, "carbody": model.carbody, "suspension": model.suspension, "track": model.track}


def _cmd_eigen(args) -> int:
    if args.plot:
        raise AnalysisError("eigen has no plot; use frf, psd or rms with --plot")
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
        print(f"# {model.params.name}: {model.carbody} carbody, suspension {model.suspension}, {model.track} track")
        print(f"{'mode':28s} {'f (Hz)':>9s} {'zeta':>7s}")
        for m in ms:
            print(f"{m.name:28s} {m.frequency_hz:9.3f} {m.damping_ratio:7.3f}")
    return 0


def _table(f: np.ndarray, cols: dict[str, np.ndarray], fmt: str = "{:12.5g}") -> None:
    print("f_hz".rjust(10) + "".join(k.rjust(14) for k in cols))
    for i, fi in enumerate(f):
        print(f"{fi:10.4f}" + "".join(fmt.format(c[i]).rjust(14) for c in cols.values()))


def _single_speed(args, refusal: str):
    """(model, frequencies, speed array of one, points) for the one-speed commands."""
    model = _model(args)
    f = _freqs(args)
    v = parse_speeds_kmh(args.speed)
    if v.size != 1:
        raise AnalysisError(refusal)
    return model, f, v, _points(args, model)


def _cmd_frf(args) -> int:
    model, f, v, pts = _single_speed(args, "frf takes one --speed")
    H = frf(model, f, v / 3.6, pts, quantity=args.quantity)[0]
    unit = "(m/s^2)/m" if args.quantity == "acceleration" else "m/m"
    if args.json:
        print(json.dumps({**_header(model), "speed_kmh": float(v[0]), "quantity": args.quantity, "unit": unit,
                          "points_m": pts, "f_hz": f.tolist(), "magnitude": np.abs(H).tolist(),
                          "phase_rad": np.angle(H).tolist()}))
    else:
        print(f"# |H| {args.quantity} in {unit} at {v[0]:g} km/h")
        _table(f, {f"x={x:g}m": np.abs(H[i]) for i, x in enumerate(pts)})
    if args.plot:
        plot_series(args.plot, f, {f"x = {x:g} m": np.abs(H[i]) for i, x in enumerate(pts)}, "frequency (Hz)",
              f"|H| {unit}", f"{args.quantity} FRF at {v[0]:g} km/h", logy=True)
    return 0


def _cmd_psd(args) -> int:
    model, f, v, pts = _single_speed(args, "psd takes one --speed; use rms for a speed range")
    S = acceleration_psd(model, f, v / 3.6, pts, track=args.irregularity)[0]
    if args.json:
        print(json.dumps({**_header(model), "speed_kmh": float(v[0]), "irregularity": args.irregularity,
                          "unit": "(m/s^2)^2/Hz", "points_m": pts, "f_hz": f.tolist(), "psd": S.tolist()}))
    else:
        print(f"# acceleration PSD in (m/s^2)^2/Hz at {v[0]:g} km/h, {args.irregularity}")
        _table(f, {f"x={x:g}m": S[i] for i, x in enumerate(pts)})
    if args.plot:
        plot_series(args.plot, f, {f"x = {x:g} m": S[i] for i, x in enumerate(pts)}, "frequency (Hz)",
              "PSD (m/s²)²/Hz", f"acceleration PSD at {v[0]:g} km/h", logy=True)
    return 0


def _cmd_rms(args) -> int:
    model = _model(args)
    v = parse_speeds_kmh(args.speed)
    pts = _points(args, model)
    try:
        lo, hi = (float(x) for x in args.band.split(":"))
    except ValueError:
        raise AnalysisError(f"--band expects FMIN:FMAX in Hz, got {args.band!r}") from None
    r = rms_vs_speed(model, v / 3.6, pts, track=args.irregularity, band_hz=(lo, hi))
    if args.json:
        print(json.dumps({**_header(model), "irregularity": args.irregularity, "band_hz": list(r.band_hz),
                          "points_m": pts, "speed_kmh": v.tolist(), "rms_mps2": r.rms.T.tolist(),
                          "rms_wb_mps2": r.rms_wb.T.tolist(), "sperling_wz": r.wz.T.tolist()}))
    else:
        print(f"# r.m.s. of carbody acceleration (m/s^2), {args.irregularity}, band {lo:g}-{hi:g} Hz")
        head = "speed_kmh".rjust(10)
        for x in pts:
            head += f"{'rms@' + format(x, 'g'):>12s}{'Wb@' + format(x, 'g'):>12s}{'Wz@' + format(x, 'g'):>10s}"
        print(head)
        for i, vk in enumerate(v):
            row = f"{vk:10.1f}"
            for j in range(len(pts)):
                row += f"{r.rms[i, j]:12.4f}{r.rms_wb[i, j]:12.4f}{r.wz[i, j]:10.3f}"
            print(row)
    if args.plot:
        plot_series(args.plot, v, {f"x = {x:g} m": r.rms[:, j] for j, x in enumerate(pts)}, "speed (km/h)",
              "r.m.s. acceleration (m/s²)", "carbody acceleration r.m.s.", logy=False)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry: ``python -m processing.model.cli eigen --json``."""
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
