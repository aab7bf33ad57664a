"""Parameter sets of the vertical vehicle model, loaded from TOML.

A parameter set is a TOML file laid out like ``params/reference.toml``: sections ``carbody``,
``bogie``, ``secondary``, ``primary``, ``longitudinal``, ``rotational``, ``elastic_track``.
Each value's provenance tag ([THESIS], [DERIVED], [INFERRED], [GUESS], [PUBLIC]) is written in
the comment next to it in the file; the loader reads the numbers only.

Conventions (as in the thesis): stiffness/damping values are *per unit*: the secondary
suspension of one bogie is ``2·k_zc``/``2·c_zc``, the primary suspension of one wheelset
``2·k_zb``/``2·c_zb``, the rotational system of one bogie ``2·k_thc``, the longitudinal system
of one bogie ``2·k_xc``/``2·c_xc``, the Hertz contact of one wheelset ``2·k_H``, the track
under one wheelset ``2·k_zs``/``2·c_zs``; ``m_o`` is one wheelset, ``m_s`` the equivalent track
mass under one wheelset.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Iterable, Mapping

from processing import AnalysisError

__all__ = ["VehicleParams", "load_params", "builtin_param_sets", "parse_overrides", "PARAM_SECTIONS"]

# Which TOML section each parameter lives in.
PARAM_SECTIONS: dict[str, str] = {
    "m_c": "carbody", "L": "carbody", "a_c": "carbody", "J_c": "carbody", "EI": "carbody",
    "zeta_structural": "carbody",
    "m_b": "bogie", "a_b": "bogie", "J_b": "bogie",
    "k_zc": "secondary", "c_zc": "secondary",
    "k_zb": "primary", "c_zb": "primary",
    "k_xc": "longitudinal", "c_xc": "longitudinal", "h_c": "longitudinal", "h_b": "longitudinal",
    "k_thc": "rotational", "c_thc": "rotational",
    "m_o": "elastic_track", "k_H": "elastic_track", "m_s": "elastic_track", "k_zs": "elastic_track",
    "c_zs": "elastic_track",
}

# Must be > 0 (masses, inertias, lengths, the vertical suspension and the carbody stiffness).
_POSITIVE = {"m_c", "L", "a_c", "J_c", "EI", "m_b", "a_b", "J_b", "k_zc", "k_zb", "m_o", "k_H", "m_s", "k_zs"}
# Must be ≥ 0 (dampers, optional springs, heights).
_NON_NEGATIVE = {"zeta_structural", "c_zc", "c_zb", "k_xc", "c_xc", "k_thc", "c_thc", "c_zs", "h_c", "h_b"}

# Informational entries of the files: read by people, not by the model. Setting them would do
# nothing, so --set refuses them with a hint.
_INFORMATIONAL = {"zeta_c": "c_zc", "zeta_b": "c_zb", "zeta_zs": "c_zs"}


@dataclass(frozen=True)
class VehicleParams:
    """Numbers of one vehicle (SI units). See the module docstring for the per-unit convention."""

    m_c: float
    L: float
    a_c: float
    J_c: float
    EI: float
    zeta_structural: float
    m_b: float
    a_b: float
    J_b: float
    k_zc: float
    c_zc: float
    k_zb: float
    c_zb: float
    k_xc: float
    c_xc: float
    h_c: float
    h_b: float
    k_thc: float
    c_thc: float
    m_o: float
    k_H: float
    m_s: float
    k_zs: float
    c_zs: float
    name: str = "custom"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "name":
                continue
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise AnalysisError(f"parameter {f.name} must be a finite number, got {v!r}")
            if f.name in _POSITIVE and v <= 0:
                raise AnalysisError(f"parameter {f.name} must be > 0, got {v:g}")
            if f.name in _NON_NEGATIVE and v < 0:
                raise AnalysisError(f"parameter {f.name} must be >= 0, got {v:g}")
        if self.a_c + self.a_b > self.L / 2:
            raise AnalysisError(
                f"outer wheelsets at ±(a_c + a_b) = ±{self.a_c + self.a_b:g} m lie outside the carbody (L/2 = {self.L / 2:g} m)"
            )

    def replace(self, **changes: float) -> "VehicleParams":
        """A copy with some values changed (validated like the original)."""
        for k in changes:
            if k not in PARAM_SECTIONS and k != "name":
                raise AnalysisError(_unknown_message(k))
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "name"}


def _unknown_message(name: str) -> str:
    if name in _INFORMATIONAL:
        return f"parameter {name} is informational in the parameter files; set {_INFORMATIONAL[name]} instead"
    return f"unknown parameter {name!r}; known: {', '.join(PARAM_SECTIONS)}"


def builtin_param_sets() -> dict[str, str]:
    """Names of the parameter sets shipped with the package → resource file names."""
    return {"reference": "reference.toml", "series_21_76": "series_21_76.toml"}


def read_param_toml(source: str | Path, sets: Mapping[str, str], what: str = "parameter") -> tuple[dict, str]:
    """The TOML document of a built-in set (a name of ``sets`` → its resource file in
    ``processing/model/params``) or of a file, and the set's name; one-line errors name ``what``."""
    if isinstance(source, str) and source in sets:
        text = resources.files("processing.model").joinpath("params", sets[source]).read_text(encoding="utf-8")
        name = source
    else:
        path = Path(source)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise AnalysisError(f"cannot read {what} file {path}: {exc.strerror or exc}") from None
        name = path.stem
    try:
        return tomllib.loads(text), name
    except tomllib.TOMLDecodeError as exc:
        raise AnalysisError(f"{what} file {source}: invalid TOML: {exc}") from None


def _read_toml(source: str | Path) -> tuple[dict, str]:
    return read_param_toml(source, builtin_param_sets())


def load_params(source: str | Path = "reference", overrides: Mapping[str, float] | None = None) -> VehicleParams:
    """Load a parameter set: a built-in name (``"reference"``, ``"series_21_76"``) or a TOML
    path; ``overrides`` replace single values (names as in :data:`PARAM_SECTIONS`)."""
    doc, name = _read_toml(source)
    values: dict[str, float] = {}
    missing = []
    for key, section in PARAM_SECTIONS.items():
        sec = doc.get(section, {})
        if key in sec:
            v = sec[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise AnalysisError(f"parameter {section}.{key} in {source} must be a number, got {v!r}")
            values[key] = float(v)
        else:
            missing.append(f"{section}.{key}")
    if missing:
        raise AnalysisError(f"parameter file {source} lacks {', '.join(missing)}")
    for key, v in (overrides or {}).items():
        if key not in PARAM_SECTIONS:
            raise AnalysisError(_unknown_message(key))
        values[key] = float(v)
    return VehicleParams(**values, name=name)


def parse_overrides(items: Iterable[str]) -> dict[str, float]:
    """Parse ``NAME=VALUE`` strings (``--set``); ``NAME`` may be ``section.name``."""
    out: dict[str, float] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise AnalysisError(f"--set expects NAME=VALUE, got {item!r}")
        if "." in key:
            section, _, key = key.rpartition(".")
            if key in PARAM_SECTIONS and PARAM_SECTIONS[key] != section:
                raise AnalysisError(f"parameter {key} lives in section [{PARAM_SECTIONS[key]}], not [{section}]")
        if key not in PARAM_SECTIONS:
            raise AnalysisError(_unknown_message(key))
        try:
            value = float(raw)
        except ValueError:
            raise AnalysisError(f"--set {key}: {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise AnalysisError(f"--set {key}: value must be finite, got {raw!r}")
        out[key] = value
    return out
