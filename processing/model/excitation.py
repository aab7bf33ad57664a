"""The track input of the simulated train and of the fit's forward model.

A parameter set may carry an ``[excitation]`` table (the line the car was measured on, as far
as the set's author assumed it); a set without one gets the nominal values below. Fields:

- ``track``: irregularity spectrum name (:mod:`processing.model.track`), ``track_level``: a scale
  on its gain (track quality: 1 = the spectrum as published);
- ``incoherent_ratio``, ``incoherent_wavelength_m``: the part of the irregularity each
  wheelset sees on its own (:func:`processing.model.track.incoherent_spectrum`; coherence between
  wheelsets γ² = 1/(1 + κ(Ω)), κ → ratio below the wavelength);
- ``contact_length_m``: the wheel/rail contact patch the irregularity is averaged over.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

from processing import AnalysisError
from processing.model.params import VehicleParams, builtin_param_sets
from processing.model.track import track_spectrum

__all__ = ["ExcitationModel", "load_excitation", "NOMINAL_EXCITATION"]


@dataclass(frozen=True)
class ExcitationModel:
    track: str = "ORE_B176_low"
    track_level: float = 1.0
    # [GUESS] nominal: half the short-wave power independent per wheelset below 10 m; the
    # series_21_76 set states its own (larger) values and why.
    incoherent_ratio: float = 0.5
    incoherent_wavelength_m: float = 10.0
    # [GUESS] 2 × 6 mm, a typical semi-axis of a wheel/rail contact ellipse under a 60 kN load.
    contact_length_m: float = 0.012

    def __post_init__(self) -> None:
        try:
            track_spectrum(self.track)
        except ValueError as exc:
            raise AnalysisError(str(exc)) from None
        for name, lo in (("track_level", 0.0), ("incoherent_wavelength_m", 0.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise AnalysisError(f"excitation.{name} must be > {lo:g}, got {v!r}")
        for name in ("incoherent_ratio", "contact_length_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise AnalysisError(f"excitation.{name} must be >= 0, got {v!r}")

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


NOMINAL_EXCITATION = ExcitationModel()


def load_excitation(source: str | Path | VehicleParams) -> ExcitationModel:
    """The ``[excitation]`` table of a parameter set (built-in name or TOML path), the nominal
    values for a set without one."""
    if isinstance(source, VehicleParams):
        source = source.name
    sets = builtin_param_sets()
    try:
        if isinstance(source, str) and source in sets:
            text = resources.files("processing.model").joinpath("params", sets[source]).read_text(encoding="utf-8")
        else:
            path = Path(source)
            if not path.is_file():
                return NOMINAL_EXCITATION
            text = path.read_text(encoding="utf-8")
        doc = tomllib.loads(text)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise AnalysisError(f"parameter file {source}: {exc}") from None
    table = doc.get("excitation")
    if table is None:
        return NOMINAL_EXCITATION
    known = {f.name for f in fields(ExcitationModel)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise AnalysisError(f"parameter file {source}: [excitation] has unknown field {unknown[0]!r} (known: {', '.join(sorted(known))})")
    return ExcitationModel(**table)
