"""The simulated laboratory bench (the thesis, section 8.3.1): a 1:10 scale carbody — an aluminium
beam on two rubber supports, free-free otherwise — with or without anti-bending bars, excited at
one end by an LDS V201 shaker (LDS PA25E amplifier) through a force cell, accelerometers along it.

Pure physics, no I/O. The fake NI server (:mod:`logger.lab.sim_devices`) drives it with the
voltage the NI 9263 generates and samples its force and accelerations at the modules' rates.

Model
-----
- Beam: Euler–Bernoulli, uniform, free-free. Ritz basis: rigid bounce, rigid pitch and the first
  ``n_bending`` free-free bending modes (β_n L = 4.7300, 7.8532, 10.9956, 14.1372, 17.2788),
  each normalised so that ∫φ² dx = L (mass matrix m·I).
- Rubber supports: vertical springs ``support_k_n_per_m`` at ``support_x`` (fractions of L).
- Anti-bending bars: the thesis's non-inertia bar (section 6.2), :class:`logger.lab.bars.BarLine`
  — the one bar model the full-size carbody model also uses: a steel bar E·A/l in series with its
  two end fastenings (k_x = K·k each), its axis ``bars_h_m`` from the neutral axis, between the
  sections ``bars_x``; it adds n·k_e·h²·g gᵀ to the stiffness (g = ψ'(x₂) − ψ'(x₁)).
- Damping: hysteretic, by element, turned into modal damping of the beam on its supports (with or
  without bars) by the modal strain energy method (:func:`logger.lab.bars.strain_energy_damping`):
  the beam's own loss factor ``beam_eta`` on its bending stiffness, the rubber's
  ``support_eta`` on the supports, the bar line's loss factor (its steel and its fastenings,
  ``bars_eta_joint``) on the bars' stiffness. So the with-bars damping is not a parameter: it
  follows from how much of each mode's strain energy the bars carry and what they dissipate.
- Shaker (drive end, x = 0): coil force Bl·i, amplifier in voltage mode with gain G, coil
  resistance R: i = (G·V − Bl·ẋ)/R, so the shaker adds a back-EMF damper Bl²/R; its armature
  (mass, suspension) moves with the drive point. The force cell between armature and beam
  measures the force into the beam, so the measured accelerance a/F is the beam's own (the
  shaker shapes the force, e.g. the force drop at resonance, not the accelerance).

Provenance (:data:`THESIS_BENCH`): the thesis publishes the bench's results (8.8 Hz and
2.119 m/(N·s²) without bars, 13.2 Hz and 1.25 m/(N·s²) with bars, section 8.3.2), not its
dimensions. Only the **no-bars** bench is calibrated (:func:`calibrate_no_bars`): the beam
thickness to 8.8 Hz and the beam's loss factor to 2.119 m/(N·s²). The bars are sized as a 1:10
model of the thesis's full-size bar design (:func:`scale_model_bars`: the same span and depth as
fractions of the length, the same stiffness number n·k·h²·L/(E·I) of the bar against the
beam); their fastenings' K and loss factor are guesses. The with-bars frequency, peak and damping
are then **predictions**, compared with the thesis's 13.2 Hz / 1.25 / −41 % in docs/lab.md. The
rest (length = 1/10 of the inferred 26.4 m carbody, width, supports, shaker) are plausible choices.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .bars import BarLine, strain_energy_damping

#: β_n·L of the free-free beam's bending modes (roots of cos βL · cosh βL = 1); beyond the fifth the
#: asymptote (2n + 1)π/2 is exact to better than 1e-8.
FREE_FREE_BETA_L = (4.730040745, 7.853204624, 10.99560784, 14.13716549, 17.27875966) + tuple(
    (2 * n + 1) * math.pi / 2 for n in range(6, 21))

#: The thesis's full-size design the bench's bars are scaled from (processing/model/params/
#: reference.toml and bars_reference.toml): carbody length (inferred), bending stiffness E_cI_c
#: (Table 3.1, 8 Hz), bar length 5.28 m (section 6.3), depth 1.2 m (section 7.6), bar diameter
#: 0.17 m (inferred from the thesis's 14.05 Hz), steel, two bars.
FULL_SIZE_DESIGN = {"L": 26.4, "EI": 3.158e9, "l": 5.28, "h": 1.2, "d": 0.17, "E": 2.1e11, "n": 2}


def scale_model_bars(length_m: float, beam_ei: float, scale_E: float = 2.1e11) -> tuple[float, float, float]:
    """Bars for a scale model of the full-size design: span and depth at the same fractions of the
    length, diameter so that the stiffness number Π = n·(E·A/l)·h²·L/(E_cI_c) is the full-size
    one (the bars stiffen the scale beam as the real bars stiffen the real carbody). Returns
    (span l, depth h, diameter d), m."""
    fs = FULL_SIZE_DESIGN
    k_full = fs["E"] * math.pi * fs["d"] ** 2 / 4 / fs["l"]
    pi_full = fs["n"] * k_full * fs["h"] ** 2 * fs["L"] / fs["EI"]
    s = length_m / fs["L"]
    l_b, h_b = fs["l"] * s, fs["h"] * s
    k = pi_full * beam_ei / (fs["n"] * h_b**2 * length_m)
    area = k * l_b / scale_E
    return l_b, h_b, math.sqrt(4 * area / math.pi)


_L, _W, _T = 2.64, 0.20, 0.0117165196  # _T: calibrated (no bars), see calibrate_no_bars
_EI = 70e9 * _W * _T**3 / 12
_SPAN, _DEPTH, _DIAMETER = scale_model_bars(_L, _EI)


@dataclass(frozen=True)
class BenchParams:
    """The bench. Provenance: see the module docstring; the two ``calibrated`` values are
    reproduced by :func:`calibrate_no_bars` (no-bars bench only)."""

    length_m: float = _L  # 1/10 of the 26.4 m carbody (inferred)
    width_m: float = _W  # inferred
    thickness_m: float = _T  # calibrated (no bars): first bending 8.8 Hz
    youngs_pa: float = 70e9  # aluminium (typical handbook value)
    density_kg_m3: float = 2700.0  # aluminium (typical handbook value)
    n_bending: int = 8  # 8 bending modes: the bars' peak within 1 % of a 20-mode basis (docs/lab.md)
    support_x: tuple[float, float] = (0.224, 0.776)  # rubber supports near the bending nodes (inferred)
    support_k_n_per_m: float = 3000.0  # each rubber element (inferred: bounce ≈ 3 Hz)
    support_eta: float = 0.12  # loss factor of the rubber (inferred; ζ ≈ 0.06 of the rubber modes)
    beam_eta: float = 0.0686148  # calibrated (no bars): 2.119 m/(N·s²) — includes the beam's joints and clamps
    # Anti-bending bars (BarLine): a 1:10 model of the full-size design (scale_model_bars)
    bars_x: tuple[float, float] = (0.5 - _SPAN / _L / 2, 0.5 + _SPAN / _L / 2)  # supports (fractions of L)
    bars_h_m: float = _DEPTH  # bar axis below the neutral axis (1/10 of the thesis's 1.2 m)
    bars_d_m: float = _DIAMETER  # steel bar diameter, stiffness number of the full-size design
    bars_E_pa: float = 2.1e11  # steel (handbook)
    bars_n: int = 2  # one bar on each side (thesis fig. 8.9)
    bars_K: float = 2.0  # fastening stiffness factor k_x = K·k (guess: the middle of Table 6.1's 0.5-5 range)
    bars_eta_bar: float = 0.01  # steel bar: 2 × the thesis's 0.005 (section 7.5)
    bars_eta_joint: float = 0.1  # clamped fastening, friction (guess: no value in the thesis)
    drive_x: float = 0.0  # shaker at one end (thesis 8.3.1)
    # LDS V201 shaker and LDS PA25E amplifier (all inferred; the datasheets' values are unconfirmed)
    shaker_bl_n_per_a: float = 2.0
    shaker_coil_ohm: float = 1.1
    shaker_armature_kg: float = 0.02
    shaker_suspension_n_per_m: float = 3500.0
    shaker_suspension_damping: float = 1.0
    amplifier_gain: float = 5.0  # V/V: the bench's setting is recorded, this is its default
    # sensors (inferred)
    accel_noise_ms2: float = 0.003  # r.m.s. per sample, B&K 4514 + NI 9234 + bench
    force_noise_n: float = 0.01  # r.m.s. per sample, force cell + NI 9219
    bridge_offset_mv_per_v: float = 0.12  # unloaded bridge unbalance (removed by offset nulling)
    lead_loss: float = 0.015  # relative gain loss of the cable (corrected by shunt calibration)

    @property
    def mass_kg(self) -> float:
        return self.density_kg_m3 * self.width_m * self.thickness_m * self.length_m

    @property
    def bending_ei(self) -> float:
        return self.youngs_pa * self.width_m * self.thickness_m ** 3 / 12.0

    @property
    def bar_line(self) -> BarLine:
        """The bars as the shared bar element (:mod:`logger.lab.bars`)."""
        return BarLine(E=self.bars_E_pa, d=self.bars_d_m, l=(self.bars_x[1] - self.bars_x[0]) * self.length_m,
                       h=self.bars_h_m, K=self.bars_K, n=self.bars_n, eta_bar=self.bars_eta_bar,
                       eta_joint=self.bars_eta_joint)

    def describe(self) -> dict[str, str]:
        d = {k: (",".join(f"{x:g}" for x in v) if isinstance(v, tuple) else f"{v:g}")
             for k, v in dataclasses.asdict(self).items()}
        d["mass_kg"] = f"{self.mass_kg:.4g}"
        d["provenance"] = ("inferred; thickness and beam_eta calibrated on the no-bars bench to the thesis 8.3.2 "
                           "(8.8 Hz, 2.119 m/(N s^2)); bars a 1:10 model of the full-size design, fastening K and "
                           "loss factor guessed; the with-bars response is predicted")
        return d


THESIS_BENCH = BenchParams()


# ---- the beam on its supports -----------------------------------------------------------------

def _basis(p: BenchParams, x: np.ndarray, derivative: bool = False) -> np.ndarray:
    """Ritz basis (bounce, pitch, bending 1..n) at positions ``x`` (m): shape (n_basis, len(x))."""
    L = p.length_m
    xi = np.asarray(x, float) / L
    rows = [np.zeros_like(xi) if derivative else np.ones_like(xi),
            np.full_like(xi, 2 * math.sqrt(3) / L) if derivative else math.sqrt(3) * (2 * xi - 1)]
    for b in FREE_FREE_BETA_L[: p.n_bending]:
        s = (math.cosh(b) - math.cos(b)) / (math.sinh(b) - math.sin(b))
        u = b * xi
        if derivative:
            rows.append(b / L * (np.sinh(u) - np.sin(u) - s * (np.cosh(u) + np.cos(u))))
        else:
            rows.append(np.cosh(u) + np.cos(u) - s * (np.sinh(u) + np.sin(u)))
    return np.array(rows)


def stiffness_parts(p: BenchParams, bars: bool) -> list[tuple[np.ndarray, float]]:
    """The elements' stiffness matrices (Ritz coordinates) with their loss factors: beam bending,
    rubber supports, and the bars if fitted."""
    n = 2 + p.n_bending
    m = p.mass_kg
    w_free = np.array([0.0, 0.0] + [b * b / p.length_m ** 2 * math.sqrt(p.bending_ei / (p.density_kg_m3 * p.width_m * p.thickness_m))
                                     for b in FREE_FREE_BETA_L[: p.n_bending]])
    psi_s = _basis(p, np.array(p.support_x) * p.length_m)
    parts = [(m * np.diag(w_free ** 2), p.beam_eta), (p.support_k_n_per_m * psi_s @ psi_s.T, p.support_eta)]
    if bars:
        line = p.bar_line
        d = _basis(p, np.array(p.bars_x) * p.length_m, derivative=True)
        parts.append((line.rot_stiffness * np.outer(d[:, 1] - d[:, 0], d[:, 1] - d[:, 0]), line.eta))
    assert parts[0][0].shape == (n, n)
    return parts


def structure(p: BenchParams, bars: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass, damping and stiffness matrices of the beam on its supports (Ritz coordinates); the
    damping is modal, from the elements' loss factors (modal strain energy)."""
    n = 2 + p.n_bending
    M = p.mass_kg * np.eye(n)
    parts = stiffness_parts(p, bars)
    K = np.sum([Kj for Kj, _ in parts], axis=0)
    w2, phi = _eig(K, M)
    w = np.sqrt(np.maximum(w2, 0.0))
    zeta = strain_energy_damping(phi, parts)
    C = M @ phi @ np.diag(2 * zeta * w) @ phi.T @ M
    return M, C, K


def modal_damping(p: BenchParams, bars: bool) -> np.ndarray:
    """Damping ratio of each mode of the beam on its supports (ascending frequency)."""
    n = 2 + p.n_bending
    parts = stiffness_parts(p, bars)
    _, phi = _eig(np.sum([Kj for Kj, _ in parts], axis=0), p.mass_kg * np.eye(n))
    return strain_energy_damping(phi, parts)


def _eig(K: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.linalg import eigh

    w2, phi = eigh(K, M)  # mass-normalised: phiᵀ M phi = I
    return w2, phi


def natural_frequencies_hz(p: BenchParams, bars: bool) -> np.ndarray:
    M, _, K = structure(p, bars)
    w2, _ = _eig(K, M)
    return np.sqrt(np.maximum(w2, 0.0)) / (2 * math.pi)


def accelerance(p: BenchParams, bars: bool, freqs_hz, x_m: float | None = None) -> np.ndarray:
    """Complex accelerance a(x)/F (m/(N·s²)) of the beam for a force at the drive point."""
    x_m = p.length_m / 2 if x_m is None else x_m
    M, C, K = structure(p, bars)
    psi_f = _basis(p, np.array([p.drive_x * p.length_m]))[:, 0]
    psi_a = _basis(p, np.array([x_m]))[:, 0]
    out = []
    for f in np.atleast_1d(np.asarray(freqs_hz, float)):
        w = 2 * math.pi * f
        q = np.linalg.solve(K - w * w * M + 1j * w * C, psi_f)
        out.append(-w * w * psi_a @ q)
    return np.array(out)


def peak(p: BenchParams, bars: bool, band_hz: tuple[float, float] = (5.0, 20.0)) -> tuple[float, float]:
    """Frequency (Hz) and height (m/(N·s²)) of the largest accelerance peak at mid-beam in the band."""
    from scipy.optimize import minimize_scalar

    f = np.linspace(band_hz[0], band_hz[1], 1501)
    a = np.abs(accelerance(p, bars, f))
    k = int(np.argmax(a))
    lo, hi = f[max(k - 1, 0)], f[min(k + 1, len(f) - 1)]
    res = minimize_scalar(lambda x: -abs(accelerance(p, bars, [x])[0]), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-6})
    return float(res.x), float(-res.fun)


def calibrate_no_bars(p: BenchParams = THESIS_BENCH, *, f_no_bars: float = 8.8, a_no_bars: float = 2.119) -> BenchParams:
    """The one calibration of the bench, on the **no-bars** bench only: the beam thickness so that
    the mid-beam accelerance peaks at ``f_no_bars`` and the beam's loss factor so that the peak is
    ``a_no_bars`` (the thesis, section 8.3.2). The bars' geometry follows the thickness
    (:func:`scale_model_bars`); nothing is fitted to the with-bars numbers. Deterministic."""
    from scipy.optimize import brentq

    def solve(p: BenchParams, name: str, which: int, target: float, lo: float, hi: float) -> BenchParams:
        def err(v: float) -> float:
            return peak(dataclasses.replace(p, **{name: v}), False)[which] - target  # type: ignore[arg-type]

        return dataclasses.replace(p, **{name: brentq(err, lo, hi, xtol=1e-10)})

    for _ in range(3):  # the damping moves the peak a little: iterate to a fixed point
        p = solve(p, "thickness_m", 0, f_no_bars, 0.009, 0.015)
        p = solve(p, "beam_eta", 1, a_no_bars, 0.004, 0.6)
    span, depth, diameter = scale_model_bars(p.length_m, p.bending_ei, p.bars_E_pa)
    return dataclasses.replace(p, bars_x=(0.5 - span / p.length_m / 2, 0.5 + span / p.length_m / 2),
                               bars_h_m=depth, bars_d_m=diameter)


# ---- the bench in time: drive voltage → force and accelerations -------------------------------


class BenchSimulator:
    """The bench stepped in time at ``rate_hz``: drive voltage samples in, the force-cell force (N)
    and the accelerations (m/s²) at ``accel_x`` (fractions of L) out. Stateful (continuous over
    calls), exact for a piecewise-linear input (first-order-hold discretisation: the direct
    feedthrough and the states see the same input, so the force and the accelerations stay
    consistent to second order in the step; modal recursions)."""

    def __init__(self, p: BenchParams, bars: bool, *, rate_hz: float, accel_x: tuple[float, ...] = (0.5,)):
        from scipy.signal import cont2discrete

        self.params, self.bars, self.rate_hz = p, bars, float(rate_hz)
        M, C, K = structure(p, bars)
        n = M.shape[0]
        psi_f = _basis(p, np.array([p.drive_x * p.length_m]))[:, 0]
        psi_a = _basis(p, np.array(accel_x) * p.length_m)  # (n, n_acc)
        c_e = p.shaker_bl_n_per_a ** 2 / p.shaker_coil_ohm
        c_drive = p.shaker_suspension_damping + c_e
        Mt = M + p.shaker_armature_kg * np.outer(psi_f, psi_f)
        Ct = C + c_drive * np.outer(psi_f, psi_f)
        Kt = K + p.shaker_suspension_n_per_m * np.outer(psi_f, psi_f)
        Mi = np.linalg.inv(Mt)
        g_v = p.shaker_bl_n_per_a * p.amplifier_gain / p.shaker_coil_ohm  # N of coil force per V
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Mi @ Kt, -Mi @ Ct]])
        B = np.concatenate([np.zeros(n), Mi @ psi_f * g_v])[:, None]
        acc_rows = np.hstack([-psi_a.T @ Mi @ Kt, -psi_a.T @ Mi @ Ct])  # (n_acc, 2n)
        acc_d = psi_a.T @ Mi @ psi_f * g_v
        af_row = np.hstack([-psi_f @ Mi @ Kt, -psi_f @ Mi @ Ct])
        af_d = psi_f @ Mi @ psi_f * g_v
        f_row = (-c_drive * np.concatenate([np.zeros(n), psi_f]) - p.shaker_suspension_n_per_m * np.concatenate([psi_f, np.zeros(n)])
                 - p.shaker_armature_kg * af_row)
        f_d = g_v - p.shaker_armature_kg * af_d
        Cm = np.vstack([f_row, acc_rows])
        Dm = np.concatenate([[f_d], acc_d])[:, None]
        Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, Cm, Dm), 1.0 / self.rate_hz, method="foh")
        lam, V = np.linalg.eig(Ad)
        bz = np.linalg.solve(V, Bd[:, 0])  # input into modal states
        cz = Cd @ V  # (n_out, 2n)
        # A real system's modes come in conjugate pairs: run one of each, count it twice.
        keep = [i for i in range(len(lam)) if lam[i].imag > 1e-12 or abs(lam[i].imag) <= 1e-12]
        self._lam = lam[keep]
        self._bz = bz[keep]
        self._cz = cz[:, keep] * np.where(self._lam.imag > 1e-12, 2.0, 1.0)
        self._d = Dd[:, 0]
        self._z = np.zeros(len(self._lam), complex)

    def step(self, volts) -> tuple[np.ndarray, np.ndarray]:
        """Advance by ``len(volts)`` samples; returns (force (n,), accelerations (n_acc, n))."""
        from scipy.signal import lfilter

        u = np.asarray(volts, float)
        if u.size == 0:
            return np.zeros(0), np.zeros((self._cz.shape[0] - 1, 0))
        y = np.outer(self._d, u)
        for i, lam in enumerate(self._lam):
            # Direct form II transposed of b·z⁻¹/(1 − λz⁻¹) with zi = z[0] gives exactly
            # z[k+1] = λ z[k] + b u[k], k = 0…n−1, and its final state z[n].
            z, zf = lfilter([0.0, self._bz[i]], [1.0, -lam], u, zi=[self._z[i]])
            self._z[i] = zf[0]
            # Real part of c·z without a (threaded) BLAS call: cheap and quiet on a loaded machine.
            c = self._cz[:, i]
            y += np.outer(c.real, z.real) - np.outer(c.imag, z.imag)
        return y[0], y[1:]
