"""The anti-bending bar as a longitudinal element — the thesis's "non-inertia" bar (section 6.2,
fig. 6.3) — defined once for the full-size carbody model (:mod:`processing.model.bars`,
:mod:`processing.model.matrices`) and the simulated lab bench (:mod:`logger.lab.bench`).

Pure arithmetic, no I/O; it lives under ``logger/`` because the bench may not import
``processing/`` (the dependencies run ``logger`` <- ``processing``).

The element
-----------
A bar of Young's modulus E, solid round section of diameter d and length l (distance between its
two supports) is, longitudinally, a spring ``k = E·A/l`` in series with the longitudinal
stiffness ``k_x`` of each of its two end fastenings (the thesis, fig. 6.3; ``k_x = K·k`` with the
thesis's proportionality factor K, ``K = inf`` a rigid fastening):

    1/k_e = 1/k + 2/k_x.

Its axis lies ``h`` from the beam's neutral axis, so when the beam bends the bar is stretched by
``h·(w'(x₂) − w'(x₁))`` (x₁, x₂ the two supports) and ``n`` identical bars add
``n·k_e·h²·g gᵀ`` to the stiffness of any Ritz/modal model, with ``g = ψ'(x₂) − ψ'(x₁)`` the
difference of the basis functions' slopes (:func:`bar_stiffness_matrix`).

Damping of the element (what the bars and their fastenings dissipate): each part of the line is
given a loss factor (hysteretic damping, a complex stiffness k(1 + iη)): the bar's material
``eta_bar`` (twice the thesis's "degree of structural damping of the anti-bending bars", 0.005,
section 7.5) and the fastenings' ``eta_joint`` (friction and micro-slip in a clamped or bolted
joint: the thesis gives no number). In series the line has the complex stiffness

    1/k_e* = 1/(k(1 + iη_bar)) + 2/(k_x(1 + iη_joint)),

whose loss factor ``eta_line = Im k_e*/Re k_e*`` is what :func:`strain_energy_damping` uses:
the modal damping ratio of a mode is Σ_j η_j U_j / (2 Σ_j U_j) over the elements' strain
energies U_j in that mode (the modal strain energy method; Ungar & Kerwin, "Loss factors of
viscoelastic systems in terms of energy concepts", J. Acoust. Soc. Am. 34 (1962) 954; Johnson &
Kienholz, AIAA J. 20 (1982) 1284). A rigid fastening (K = inf) cannot dissipate: then only the
bar's own material loss remains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BarLine", "series_stiffness", "line_loss_factor", "bar_stiffness_matrix", "strain_energy_damping"]


def series_stiffness(k: float, K: float) -> float:
    """Equivalent longitudinal stiffness of a bar ``k`` (N/m) with its two end fastenings of
    ``k_x = K·k`` each in series (``K = inf``: rigid fastenings, ``k_e = k``)."""
    if math.isinf(K):
        return k
    return 1.0 / (1.0 / k + 2.0 / (K * k))


def line_loss_factor(K: float, eta_bar: float, eta_joint: float) -> float:
    """Loss factor of the bar line (bar in series with its two fastenings), see the module text."""
    if math.isinf(K):
        return eta_bar
    # k = 1 (the loss factor does not depend on the scale)
    z = 1.0 / (1.0 + 1j * eta_bar) + 2.0 / (K * (1.0 + 1j * eta_joint))
    ke = 1.0 / z
    return float(ke.imag / ke.real)


@dataclass(frozen=True)
class BarLine:
    """``n`` identical anti-bending bars as longitudinal elements (SI units; per bar / per
    fastening). Every value is an input: where it comes from is said where it is set."""

    E: float  # Pa, Young's modulus of the bar
    d: float  # m, diameter (solid round bar)
    l: float  # noqa: E741 - m, length between the two supports (the thesis's l)
    h: float  # m, bar axis from the beam's neutral axis
    K: float = math.inf  # -, fastening stiffness factor: k_x = K·k per end (inf = rigid)
    n: int = 2  # bars (one per side / longeron)
    eta_bar: float = 0.01  # -, loss factor of the bar material (2 × the thesis's 0.005)
    eta_joint: float = 0.0  # -, loss factor of each end fastening (no thesis value)

    def __post_init__(self) -> None:
        for name in ("E", "d", "l", "h", "K"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and (math.isfinite(v) or name == "K")):
                raise ValueError(f"bar {name} must be a positive number, got {v!r}")
        for name in ("eta_bar", "eta_joint"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"bar {name} must be >= 0, got {v!r}")
        if int(self.n) != self.n or self.n < 1:
            raise ValueError(f"bar count n must be a whole number >= 1, got {self.n!r}")

    @property
    def area(self) -> float:
        return math.pi * self.d**2 / 4

    @property
    def k(self) -> float:
        """Longitudinal stiffness of one bar, E·A/l (N/m)."""
        return self.E * self.area / self.l

    @property
    def k_e(self) -> float:
        """Equivalent stiffness of one bar with its fastenings (N/m)."""
        return series_stiffness(self.k, self.K)

    @property
    def eta(self) -> float:
        """Loss factor of the whole line."""
        return line_loss_factor(self.K, self.eta_bar, self.eta_joint)

    @property
    def rot_stiffness(self) -> float:
        """n·k_e·h² (N·m/rad): the moment per unit of relative rotation of the two supports."""
        return self.n * self.k_e * self.h**2


def bar_stiffness_matrix(line: BarLine, slope_x1: np.ndarray, slope_x2: np.ndarray) -> np.ndarray:
    """Stiffness the bars add to a model whose basis functions have slopes ``slope_x1`` and
    ``slope_x2`` (one value per coordinate) at the two supports: n·k_e·h²·g gᵀ, g = ψ'(x₂) − ψ'(x₁)."""
    g = np.asarray(slope_x2, float) - np.asarray(slope_x1, float)
    return line.rot_stiffness * np.outer(g, g)


def strain_energy_damping(phi: np.ndarray, parts: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """Modal damping ratios by the modal strain energy method: ``phi`` (n, m) the modes (columns),
    ``parts`` the elements' stiffness matrices with their loss factors; the total stiffness is
    their sum. ζ_i = Σ η_j φᵢᵀK_jφᵢ / (2 φᵢᵀKφᵢ). A mode with no strain energy (a free rigid-body
    mode) gets ζ = 0."""
    total = np.sum([Kj for Kj, _ in parts], axis=0)
    u = np.einsum("ij,ik,kj->j", phi, total, phi)
    d = sum(eta * np.einsum("ij,ik,kj->j", phi, Kj, phi) for Kj, eta in parts)
    out = np.zeros(phi.shape[1])
    ok = u > 1e-12 * np.max(np.abs(u))
    out[ok] = d[ok] / (2 * u[ok])
    return out
