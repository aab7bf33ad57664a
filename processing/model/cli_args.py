"""Helpers of the ``carbody model`` commands shared by :mod:`processing.cli.model` and the
sub-commands that live in their own modules (:mod:`processing.model.bars_study`): the option
parsers and the model the common options describe. Imports neither of them (no import circle).
"""

from __future__ import annotations

import math

import numpy as np

from processing import AnalysisError
from processing.model.bars import load_bar_params, split_overrides
from processing.model.matrices import VehicleModel
from processing.model.params import load_params, parse_overrides

__all__ = ["parse_speeds_kmh", "parse_point", "parse_band", "model_from_args"]



#: Version of the `carbody model … --json` documents (a changed or removed key is a new version).
MODEL_SCHEMA_VERSION = 1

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


def parse_band(text: str) -> tuple[float, float]:
    """``FMIN:FMAX`` in Hz with 0 < FMIN < FMAX."""
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise AnalysisError(f"--band expects FMIN:FMAX in Hz, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise AnalysisError(f"--band expects 0 < FMIN < FMAX in Hz, got {text!r}")
    return lo, hi


def model_from_args(args) -> VehicleModel:
    """The model the common options describe (``--set bars.NAME=...`` needs ``--bars``)."""
    vehicle_sets, bar_overrides = split_overrides(args.set)
    params = load_params(args.params, parse_overrides(vehicle_sets))
    bars = getattr(args, "bars", "none")
    if bar_overrides and bars == "none":
        raise AnalysisError("--set bars.* needs --bars non-inertia or --bars inertia")
    bar_params = load_bar_params(args.bar_params, bar_overrides) if bars != "none" else None
    return VehicleModel(params, args.carbody, args.suspension, args.track, bars, getattr(args, "bogies", "dynamic"), bar_params,
                        getattr(args, "beam_modes", 1))
