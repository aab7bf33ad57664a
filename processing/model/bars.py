"""Anti-bending bars on the carbody (the thesis, chapters 6 and 7).

Two bars, one under each chassis longeron, parallel to the carbody's neutral axis at a distance
``h`` below it, length ``l``, fastened at both ends to supports fixed to the longerons. The two
bars move identically (no roll), so they are modelled as one bar pair: masses and stiffnesses
below are per bar and the matrices carry ``n_bars`` times them.

Fastening of a bar end to its support (ideal elastic elements, the thesis section 6.2): vertical
``k_z``, longitudinal ``k_x``, rotation in the vertical–longitudinal plane ``k_theta``. In the
longitudinal direction a bar is a spring ``k = E·A/l`` in series with the fastenings of its two
ends (fig. 6.3): ``1/k_e = 1/k + 2/k_x`` with ``k_x = K·k`` (the thesis's proportionality
factor K; ``K = inf`` is a rigid fastening, ``k_e = k``). That the two end fastenings are in
series (not one) is inferred from Table 6.1 (see ``params/bars_reference.toml``).

When the carbody bends, a section at x turns by u_c'(x); a support at depth h moves
longitudinally by h·u_c'(x), so a bar between supports at x₁ < x₂ is stretched by
``h·(u_c'(x₂) − u_c'(x₁))`` and resists the bending (its pitch θ_c moves both supports alike).
Bar models:

- ``non-inertia``: only that longitudinal spring ``n_bars·k_e`` (bars without mass, rigidly
  fastened vertically: the thesis's "carbody with anti-bending bars without inertia");
- ``inertia``: in addition the bars are free-free Euler–Bernoulli beams (bounce ``z_a``, pitch
  ``theta_a``, first bending ``q_a``, modal method, structural damping ratio ``zeta``) tied at
  their ends to the supports by ``k_z`` (u(end) − u_c(x_support)) and ``k_theta``
  (u'(end) − u_c'(x_support)). Their longitudinal inertia is neglected, as in the thesis.

Coordinates x are from the carbody centre, positive forward (as in ``matrices.py``); the bars'
centre is at ``offset`` (0: centred), so the thesis's support positions from the carbody's left
end are l₁ = L/2 + offset − l/2, l₂ = l₁ + l.

Structural damping: the thesis gives the beams' structural damping as degrees of damping (0.015
carbody, 0.005 bars, section 7.5); a Kelvin–Voigt coefficient μ (c = μ·EI) is the same thing for
the first bending mode, μ = 2ζ/ω (reported by :meth:`BarParams.mu`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

from logger.lab.bars import BarLine, series_stiffness
from processing import AnalysisError

from processing.model.params import read_param_toml

__all__ = [
    "BAR_MODELS",
    "BOGIE_MODELS",
    "BAR_PARAMS",
    "BarParams",
    "load_bar_params",
    "builtin_bar_sets",
    "parse_bar_overrides",
    "split_overrides",
    "bar_param_help",
]

BAR_MODELS = ("none", "non-inertia", "inertia")
BOGIE_MODELS = ("dynamic", "imposed")

# name -> (unit, description); the names are the --set names after "bars."
BAR_PARAMS: dict[str, tuple[str, str]] = {
    "k_z": ("N/m", "vertical stiffness of the fastening of one bar end"),
    "K": ("-", "proportionality factor: longitudinal fastening stiffness k_x = K·k (inf = rigid)"),
    "k_theta": ("N·m/rad", "rotational stiffness of the fastening of one bar end (default k_z·r_theta²)"),
    "r_theta": ("m", "rotational lever of the fastening: k_theta = k_z·r_theta² unless bars.k_theta is set"),
    "l": ("m", "bar length (distance between its two supports)"),
    "h": ("m", "distance from the carbody's neutral axis to the bar axis"),
    "d": ("m", "bar diameter (solid round bar)"),
    "E": ("Pa", "Young's modulus of the bar material"),
    "density": ("kg/m³", "density of the bar material"),
    "zeta": ("-", "structural damping ratio of the bar's bending mode"),
    "offset": ("m", "bar centre from the carbody centre, positive forward (0 = centred)"),
    "n_bars": ("-", "number of bars (one per longeron)"),
}
_POSITIVE = {"k_z", "K", "l", "h", "d", "E", "density", "n_bars"}
_NON_NEGATIVE = {"k_theta", "r_theta", "zeta"}
_OPTIONAL = {"k_theta", "offset", "n_bars"}  # may be absent from a file


@dataclass(frozen=True)
class BarParams:
    """Numbers of the anti-bending bar system (SI units, per bar / per bar end)."""

    k_z: float
    K: float
    r_theta: float
    l: float  # noqa: E741 - the thesis's name for the bar length
    h: float
    d: float
    E: float
    density: float
    zeta: float
    offset: float = 0.0
    n_bars: float = 2.0
    k_theta: float | None = None
    name: str = "custom"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "name":
                continue
            v = getattr(self, f.name)
            if v is None and f.name == "k_theta":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise AnalysisError(f"bars.{f.name} must be a number, got {v!r}")
            if math.isinf(v) and f.name != "K":
                raise AnalysisError(f"bars.{f.name} must be finite, got {v!r}")
            if f.name in _POSITIVE and v <= 0:
                raise AnalysisError(f"bars.{f.name} must be > 0, got {v:g}")
            if f.name in _NON_NEGATIVE and v < 0:
                raise AnalysisError(f"bars.{f.name} must be >= 0, got {v:g}")
        if self.n_bars != int(self.n_bars):
            raise AnalysisError(f"bars.n_bars must be a whole number, got {self.n_bars:g}")

    # --- derived quantities -------------------------------------------------------------
    @property
    def area(self) -> float:
        return math.pi * self.d**2 / 4

    @property
    def EI(self) -> float:
        """Bending stiffness of one bar, E·πd⁴/64."""
        return self.E * math.pi * self.d**4 / 64

    @property
    def rho(self) -> float:
        """Mass per unit length of one bar (the thesis's ρ)."""
        return self.density * self.area

    @property
    def mass(self) -> float:
        """Mass of one bar."""
        return self.rho * self.l

    @property
    def k(self) -> float:
        """Longitudinal stiffness of one bar, E·A/l."""
        return self.E * self.area / self.l

    @property
    def k_th(self) -> float:
        """Rotational stiffness of the fastening of one bar end in use: ``k_theta`` if set,
        else ``k_z·r_theta²`` (a fastening whose rotational stiffness grows with its vertical one)."""
        return self.k_theta if self.k_theta is not None else self.k_z * self.r_theta**2

    @property
    def k_x(self) -> float:
        """Longitudinal stiffness of the fastening of one bar end, K·k."""
        return self.K * self.k

    @property
    def k_e(self) -> float:
        """Equivalent longitudinal stiffness of one bar with its two end fastenings in series
        (:func:`logger.lab.bars.series_stiffness`, the one bar element the lab bench also uses)."""
        return series_stiffness(self.k, self.K)

    @property
    def line(self) -> BarLine:
        """These bars as the shared longitudinal bar element (:class:`logger.lab.bars.BarLine`):
        the stiffness n·k_e·h² the non-inertia model adds. The thesis gives no fastening damping
        (``eta_joint`` = 0); the bar's loss factor is 2·zeta."""
        return BarLine(E=self.E, d=self.d, l=self.l, h=self.h, K=self.K, n=int(self.n_bars), eta_bar=2 * self.zeta)

    def mu(self, omega_bending: float) -> float:
        """Kelvin–Voigt structural damping coefficient μ (s) equivalent to ``zeta`` at ω."""
        return 2 * self.zeta / omega_bending

    def replace(self, **changes: Any) -> "BarParams":
        for k in changes:
            if k not in BAR_PARAMS and k != "name":
                raise AnalysisError(_unknown(k))
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "name"}
        d["k_theta"] = self.k_th
        return d

    def check_fits(self, L: float) -> None:
        """Refuse bars longer than the carbody and supports outside it (one line)."""
        if self.l >= L:
            raise AnalysisError(f"bars.l = {self.l:g} m is not shorter than the carbody (L = {L:g} m)")
        for x in (self.offset - self.l / 2, self.offset + self.l / 2):
            if abs(x) > L / 2 + 1e-9:
                raise AnalysisError(
                    f"a bar support at x = {x:+g} m lies outside the carbody (|x| <= L/2 = {L / 2:g} m); "
                    f"check bars.l and bars.offset"
                )

    def support_x(self) -> tuple[float, float]:
        """The two supports, x from the carbody centre (rear, front)."""
        return self.offset - self.l / 2, self.offset + self.l / 2


def _unknown(name: str) -> str:
    return f"unknown bar parameter bars.{name}; known: {', '.join('bars.' + k for k in BAR_PARAMS)}"


def bar_param_help() -> str:
    return "; ".join(f"bars.{k} ({u})" for k, (u, _) in BAR_PARAMS.items())


def builtin_bar_sets() -> dict[str, str]:
    return {"reference": "bars_reference.toml"}


def load_bar_params(source: str | Path = "reference", overrides: Mapping[str, float] | None = None) -> BarParams:
    """Load the bar parameters: the built-in ``"reference"`` set (the thesis's bars, chapters
    6–7) or a TOML file with a ``[bars]`` section; ``overrides`` replace single values."""
    doc, name = read_param_toml(source, builtin_bar_sets(), "bar parameter")
    sec = doc.get("bars")
    if not isinstance(sec, dict):
        raise AnalysisError(f"bar parameter file {source} has no [bars] section")
    values: dict[str, float] = {}
    for key in BAR_PARAMS:
        if key not in sec:
            if key in _OPTIONAL:
                continue
            raise AnalysisError(f"bar parameter file {source} lacks bars.{key}")
        v = sec[key]
        if isinstance(v, str) and v.strip().lower() in ("inf", "infinity") and key == "K":
            v = math.inf
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise AnalysisError(f"bars.{key} in {source} must be a number, got {v!r}")
        values[key] = float(v)
    for key, v in (overrides or {}).items():
        if key not in BAR_PARAMS:
            raise AnalysisError(_unknown(key))
        values[key] = float(v)
    return BarParams(**values, name=name)


def parse_bar_overrides(items: Iterable[tuple[str, str]]) -> dict[str, float]:
    """(name without ``bars.``, raw value) pairs → numbers; ``inf`` only for K."""
    out: dict[str, float] = {}
    for key, raw in items:
        if key not in BAR_PARAMS:
            raise AnalysisError(_unknown(key))
        try:
            value = float(raw)
        except ValueError:
            raise AnalysisError(f"--set bars.{key}: {raw!r} is not a number") from None
        if math.isnan(value) or (math.isinf(value) and not (key == "K" and value > 0)):
            raise AnalysisError(f"--set bars.{key}: value must be finite{' (inf only for bars.K)' if key != 'K' else ''}, got {raw!r}")
        out[key] = value
    return out


def split_overrides(items: Iterable[str]) -> tuple[list[str], dict[str, float]]:
    """Split ``--set`` items into vehicle ones (returned as given) and ``bars.NAME=VALUE`` ones
    (parsed). The ``bars.`` prefix is required for a bar parameter, so ``bars.l``/``bars.h``
    never collide with the carbody's ``L`` or ``h_c``."""
    vehicle: list[str] = []
    bar_items: list[tuple[str, str]] = []
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if sep and key.startswith("bars."):
            bar_items.append((key[len("bars."):], raw.strip()))
        else:
            vehicle.append(item)
    return vehicle, parse_bar_overrides(bar_items)
