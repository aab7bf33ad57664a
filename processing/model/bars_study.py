"""Design helper for anti-bending bars: ``carbody model bars-study`` (the thesis's parametric
studies, section 7.6 and figs. 7.7–7.10, for any car).

For each value of one bar parameter (``bars.k_z``, ``bars.K``, ``bars.l``, ``bars.h`` or any
other bar parameter) it computes the carbody's coupled bending frequency, the r.m.s. of the
carbody acceleration at a point (mid-carbody by default) and the ride comfort index
N_MVZ = 6·a_Wb (``processing.analysis.weighting.comfort_index_nmvz``) at the given speeds, beside the
same car without bars.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from processing import AnalysisError
from processing.model.bars import BAR_PARAMS, BarParams
from processing.model.matrices import VehicleModel
from processing.model.params import VehicleParams
from processing.model.response import find_mode, modes, rms_vs_speed

__all__ = ["BarsStudy", "bars_study", "parse_values", "add_parser"]


@dataclass(frozen=True)
class BarsStudy:
    """Results of a study: arrays over (value) and (value, speed)."""

    param: str
    values: np.ndarray
    speeds_kmh: np.ndarray
    point_m: float
    bars: str
    bending_hz: np.ndarray
    rms: np.ndarray
    comfort: np.ndarray
    baseline_bending_hz: float
    baseline_rms: np.ndarray
    baseline_comfort: np.ndarray
    band_hz: tuple[float, float]

    def as_json(self) -> dict:
        def num(x):
            return None if not math.isfinite(x) else float(x)

        return {
            "param": f"bars.{self.param}", "bars": self.bars, "point_m": self.point_m, "band_hz": list(self.band_hz),
            "speed_kmh": self.speeds_kmh.tolist(),
            "without_bars": {"bending_hz": self.baseline_bending_hz, "rms_mps2": self.baseline_rms.tolist(),
                             "comfort_index": self.baseline_comfort.tolist()},
            "rows": [{"value": num(v), "bending_hz": float(self.bending_hz[i]), "rms_mps2": self.rms[i].tolist(),
                      "comfort_index": self.comfort[i].tolist(),
                      "rms_ratio": (self.rms[i] / self.baseline_rms).tolist(),
                      "comfort_ratio": (self.comfort[i] / self.baseline_comfort).tolist()}
                     for i, v in enumerate(self.values)],
        }


def bars_study(
    vehicle: VehicleParams,
    bar_params: BarParams,
    param: str,
    values,
    speeds_mps,
    *,
    bars: str = "inertia",
    suspension: str = "C",
    track: str = "rigid",
    bogies: str = "dynamic",
    irregularity: str = "ORE_B176_low",
    band_hz: tuple[float, float] = (0.1, 20.0),
    point_m: float = 0.0,
    n_f: int = 2000,
    beam_modes: int = 1,
) -> BarsStudy:
    """Bending frequency, r.m.s. and comfort index against one bar parameter."""
    if param not in BAR_PARAMS:
        raise AnalysisError(f"unknown bar parameter bars.{param}; known: {', '.join('bars.' + k for k in BAR_PARAMS)}")
    if bars == "none":
        raise AnalysisError("bars-study needs --bars non-inertia or --bars inertia")
    vals = np.atleast_1d(np.asarray(values, dtype=float))
    v = np.atleast_1d(np.asarray(speeds_mps, dtype=float))
    if vals.size == 0:
        raise AnalysisError("bars-study needs at least one value")
    base = VehicleModel(vehicle, "flexible", suspension, track, "none", bogies, None, beam_modes)
    rb = rms_vs_speed(base, v, (point_m,), track=irregularity, band_hz=band_hz, n_f=n_f)
    f_base = find_mode(modes(base), "carbody bending").frequency_hz
    bend, rms, comfort = [], [], []
    for x in vals:
        model = VehicleModel(vehicle, "flexible", suspension, track, bars, bogies, bar_params.replace(**{param: float(x)}), beam_modes)
        bend.append(find_mode(modes(model), "carbody bending").frequency_hz)
        r = rms_vs_speed(model, v, (point_m,), track=irregularity, band_hz=band_hz, n_f=n_f)
        rms.append(r.rms[:, 0])
        comfort.append(r.comfort[:, 0])
    return BarsStudy(param, vals, np.round(v * 3.6, 9), float(point_m), bars, np.array(bend), np.array(rms), np.array(comfort),
                     f_base, rb.rms[:, 0], rb.comfort[:, 0], (float(band_hz[0]), float(band_hz[1])))


def parse_values(text: str) -> np.ndarray:
    """``1e7,1e8,1e9`` or ``MIN:MAX:STEP`` (inclusive); ``inf`` allowed (for bars.K)."""
    text = text.strip()
    try:
        if ":" in text:
            lo, hi, step = (float(x) for x in text.split(":"))
            if not (math.isfinite(lo) and math.isfinite(hi) and step > 0 and hi >= lo):
                raise ValueError
            out = np.arange(lo, hi + step * 1e-9, step)
        else:
            out = np.array([float(x) for x in text.split(",") if x.strip()])
    except ValueError:
        raise AnalysisError(f"--values expects V,V,... or MIN:MAX:STEP, got {text!r}") from None
    if out.size == 0 or np.any(np.isnan(out)):
        raise AnalysisError(f"--values expects V,V,... or MIN:MAX:STEP, got {text!r}")
    if out.size > 200:
        raise AnalysisError(f"--values gives {out.size} values; at most 200")
    return out


_DEFAULT_VALUES = {"k_z": "1e7,1e8,1e9,1e10", "K": "inf,5,2,1,0.5", "l": "5.28,6.08,6.88,7.68,8.48", "h": "1.0,1.2,1.4"}


def add_parser(sub, add_common) -> None:
    """Register ``bars-study`` on the ``carbody model`` sub-parsers."""
    p = sub.add_parser("bars-study", help="anti-bending bars: bending frequency, r.m.s. and comfort index against one bar parameter")
    add_common(p)
    p.set_defaults(bars="inertia", suspension="C", func=_cmd_bars_study)
    p.add_argument("--param", default="bars.k_z", help="bar parameter to vary: bars.k_z (default), bars.K, bars.l, bars.h or another bars.NAME")
    p.add_argument("--values", help="values: V,V,... or MIN:MAX:STEP (default: the thesis's values for the parameter)")
    p.add_argument("--speeds", "--speed", dest="speed", default="120,160,200,250", help="km/h: KMH,KMH,... or MIN:MAX:STEP")
    p.add_argument("--point", default="middle", help="middle, bogie1, bogie2 or x in m (default middle)")
    p.add_argument("--band", default="0.1:20", help="r.m.s. band FMIN:FMAX in Hz (default 0.1:20)")
    from processing.model.track import TRACK_SPECTRA

    p.add_argument("--irregularity", choices=tuple(TRACK_SPECTRA), default="ORE_B176_low")


def _cmd_bars_study(args) -> int:
    from processing.model.cli_args import MODEL_SCHEMA_VERSION, model_from_args, parse_band, parse_point, parse_speeds_kmh

    name = args.param[len("bars."):] if args.param.startswith("bars.") else None
    if name is None or name not in BAR_PARAMS:
        raise AnalysisError(f"--param expects a bar parameter (bars.k_z, bars.K, bars.l, bars.h, ...), got {args.param!r}")
    values = parse_values(args.values or _DEFAULT_VALUES.get(name, ""))
    if args.bars == "none":
        raise AnalysisError("bars-study needs --bars non-inertia or --bars inertia")
    model = model_from_args(args)
    for x in values:  # refuse a bad value before the long computation, with its own message
        model.bar_params.replace(**{name: float(x)}).check_fits(model.params.L)
    speeds = parse_speeds_kmh(args.speed)
    point = parse_point(args.point, model.params.a_c)
    model.output_row(point)
    band = parse_band(args.band)
    st = bars_study(model.params, model.bar_params, name, values, speeds / 3.6, bars=model.bars,
                    suspension=model.suspension, track=model.track, bogies=model.bogies,
                    irregularity=args.irregularity, band_hz=band, point_m=point, beam_modes=model.beam_modes)
    if args.json:
        print(json.dumps({"schema_version": MODEL_SCHEMA_VERSION, "params": model.params.name, "suspension": model.suspension, "track": model.track,
                          "bogies": model.bogies, "irregularity": args.irregularity, **st.as_json()}))
    else:
        print(f"# bars-study of bars.{name} ({BAR_PARAMS[name][0]}), {model.params.name}, suspension {model.suspension}, "
              f"{model.track} track, bars {model.bars}; x = {point:g} m, {args.irregularity}, band {band[0]:g}-{band[1]:g} Hz")
        print("# comfort index N_MVZ = 6 a_Wb; ratio = with bars / without bars")
        head = f"{'bars.' + name:>12s} {'bend_hz':>8s}"
        for vk in st.speeds_kmh:
            head += f" {'rms@' + format(vk, 'g'):>10s} {'ratio':>6s} {'N@' + format(vk, 'g'):>8s} {'ratio':>6s}"
        print(head)
        row = f"{'none':>12s} {st.baseline_bending_hz:8.3f}"
        for j in range(st.speeds_kmh.size):
            row += f" {st.baseline_rms[j]:10.4f} {1.0:6.3f} {st.baseline_comfort[j]:8.3f} {1.0:6.3f}"
        print(row)
        for i, x in enumerate(st.values):
            row = f"{x:12.4g} {st.bending_hz[i]:8.3f}"
            for j in range(st.speeds_kmh.size):
                row += (f" {st.rms[i, j]:10.4f} {st.rms[i, j] / st.baseline_rms[j]:6.3f}"
                        f" {st.comfort[i, j]:8.3f} {st.comfort[i, j] / st.baseline_comfort[j]:6.3f}")
            print(row)
    if args.plot:
        from processing.model.plot import plot_bars_study

        plot_bars_study(args.plot, st, BAR_PARAMS[name][0])
    return 0
