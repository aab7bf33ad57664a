"""The lab bench in the chapter-6 beam model: ``carbody model accelerance`` (force input, distinct
from the track-input ``frf``) and the model overlay of the lab report page.

The scale carbody is :func:`processing.model.matrices.beam_model` (a free-free Euler–Bernoulli
beam on two elastic supports, bogies imposed, with or without the non-inertia bars) built from the
simulated bench's parameters (:data:`logger.lab.bench.THESIS_BENCH`: inferred; only the no-bars
bench is calibrated, to 8.8 Hz / 2.119 m/(N·s²)). The bars are the bench's own
:class:`logger.lab.bars.BarLine` (the one bar element both use) carried into
:class:`processing.model.bars.BarParams`. The beam keeps the thesis's single bending mode (its
modal method, chapters 6–7): with the bars its stiffening is larger than the bench's converged
Ritz beam gives (docs/lab.md).

Damping: as on the bench, by element loss factors (beam, rubber, bar line) turned into modal
damping by the modal strain energy method (:func:`logger.lab.bars.strain_energy_damping`), so the
with-bars damping is predicted by the same rule, not set.
"""

from __future__ import annotations

import math

import numpy as np


STEEL_DENSITY = 7850.0  # kg/m³ (handbook; the non-inertia bars' mass is not used)


def bench_model(bars: bool, params=None):
    """The bench as a :class:`processing.model.matrices.VehicleModel` (chapter-6 beam model)."""
    from logger.lab.bench import THESIS_BENCH

    from processing.model.bars import BarParams
    from processing.model.matrices import beam_model

    p = params or THESIS_BENCH
    L = p.length_m
    support_x = abs(p.support_x[1] - 0.5) * L
    # Rubber supports: Kelvin–Voigt placeholder; the damping used is modal (bench_damping).
    support_c = p.support_eta / 2 * math.sqrt(2 * p.support_k_n_per_m * p.mass_kg)
    bar_params = None
    if bars:
        line = p.bar_line
        bar_params = BarParams(k_z=1e9, K=line.K, r_theta=0.0, l=line.l, h=line.h, d=line.d, E=line.E,
                               density=STEEL_DENSITY, zeta=line.eta_bar / 2, n_bars=float(line.n),
                               name="lab bench bars (1:10 model of the full-size design)")
    return beam_model(length=L, mass=p.mass_kg, EI=p.bending_ei, zeta=p.beam_eta / 2, support_k=p.support_k_n_per_m,
                      support_c=support_c, support_x=support_x, bars="non-inertia" if bars else "none",
                      bar_params=bar_params, name=f"lab bench {'with' if bars else 'without'} bars")


def bench_damping(model, params=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Modal damping matrix of the one-mode bench model from the bench's loss factors (beam,
    rubber, bar line): returns (C, modal frequencies Hz, modal damping ratios)."""
    from scipy.linalg import eigh

    from logger.lab.bars import strain_energy_damping
    from logger.lab.bench import THESIS_BENCH

    p = params or THESIS_BENCH
    M, K = model.M, model.K
    n = model.n_dof
    iq = model.coordinates.index("q")
    w_b = model.mode.angular_frequency(model.params.EI, model.params.m_c)
    K_beam = np.zeros((n, n))
    K_beam[iq, iq] = model.params.m_c * w_b**2
    parts = [(K_beam, p.beam_eta)]
    K_rest = K - K_beam
    if model.bars != "none":
        x1, x2 = model.bar_params.support_x()
        g = np.zeros(n)
        g[iq] = float(model.mode.slope(x2) - model.mode.slope(x1))
        K_bars = model.bar_params.line.rot_stiffness * np.outer(g, g)
        parts.append((K_bars, p.bar_line.eta))
        K_rest = K_rest - K_bars
    parts.append((K_rest, p.support_eta))
    w2, phi = eigh(K, M)
    w = np.sqrt(np.maximum(w2, 0.0))
    zeta = strain_energy_damping(phi, parts)
    C = M @ phi @ np.diag(2 * zeta * w) @ phi.T @ M
    return C, w / (2 * math.pi), zeta


def predicted_accelerance(bars: bool, freqs_hz, point_x: float = 0.5, params=None) -> np.ndarray:
    """|a/F| (m/(N·s²)) at ``point_x`` (fraction of the length from the shaker's end)."""
    from logger.lab.bench import THESIS_BENCH

    p = params or THESIS_BENCH
    model = bench_model(bars, p)
    C, _, _ = bench_damping(model, p)
    L = p.length_m
    f = np.atleast_1d(np.asarray(freqs_hz, float))
    w = 2 * np.pi * f
    r_force = model.output_row((p.drive_x - 0.5) * L)
    r_point = model.output_row((point_x - 0.5) * L)
    D = model.K[None] - (w**2)[:, None, None] * model.M[None] + 1j * w[:, None, None] * C[None]
    u = np.linalg.solve(D, np.broadcast_to(r_force.astype(complex), (f.size, model.n_dof))[..., None])[..., 0]
    return np.abs(-(w**2) * (u @ r_point))
