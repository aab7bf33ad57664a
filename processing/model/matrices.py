"""Equations of motion of the vertical vehicle model: M ẍ + C ẋ + K x = K_η η + C_η η̇.

Coordinates (in this order; absent ones are left out):

- carbody bounce ``z_c`` (m), pitch ``theta_c`` (rad), first bending modal coordinate ``q``
  (flexible carbody only; the mode shape is normalised so that its modal mass is ``m_c``);
- bogie ``i`` = 1 (front, at x = +a_c), 2 (rear, at x = −a_c): ``z_b{i}``, ``theta_b{i}``;
- elastic track only: wheelset displacements ``z_o1..4`` and track masses ``z_s1..4``.

x is measured along the carbody from its centre, positive towards the front (direction of
travel); the displacement of the carbody at x is ``u(x) = z_c + x·θ_c + X(x)·q``. The inputs
η₁…η₄ are the irregularity under wheelsets 1 (front) … 4 (rear), at x = a_c + a_b, a_c − a_b,
−a_c + a_b, −a_c − a_b; wheelset j sees η₁ delayed by ``(x₁ − x_j)/V``.

Every connection is a Kelvin–Voigt element whose extension is ``b·x − e·η``; its stiffness k
and damping c add ``k bᵀb`` to K, ``k bᵀe`` to K_η (and likewise for C). That one rule builds
all suspension models:

- A: vertical secondary 2k_zc, 2c_zc at x = ±a_c;
- B: A + rotational 2k_thc, 2c_thc on the relative angle θ_c + X'(±a_c)q − θ_b;
- C: A + longitudinal 2k_xc, 2c_xc between a carbody point h_c below the neutral axis and a
  bogie point h_b above its centre of mass: extension h_c(θ_c + X'(±a_c)q) + h_b θ_b
  (the carbody has no longitudinal degree of freedom, as in the thesis);
- D: A + B + C.

Primary suspension 2k_zb, 2c_zb per wheelset; rigid track: the wheelsets follow η; elastic
track: each wheelset (m_o) rests through a linear Hertzian contact 2k_H on a track mass m_s on
2k_zs, 2c_zs, and η acts in the contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from processing import AnalysisError
from processing.model.bars import BAR_MODELS, BOGIE_MODELS, BarParams
from processing.model.params import VehicleParams

__all__ = ["VehicleModel", "beam_model", "FreeFreeMode", "CARBODY_MODELS", "SUSPENSION_MODELS", "TRACK_MODELS", "BAR_MODELS", "BOGIE_MODELS"]

CARBODY_MODELS = ("rigid", "flexible")
SUSPENSION_MODELS = ("A", "B", "C", "D")
TRACK_MODELS = ("rigid", "elastic")


@dataclass(frozen=True)
class FreeFreeMode:
    """Bending mode ``index`` (1 = first, symmetric) of a uniform free-free Euler–Bernoulli beam
    of length L.

    Symmetric modes (odd index): X(ξ) = N·[cosh(βL/2)·cos(βξ) + cos(βL/2)·cosh(βξ)];
    antisymmetric (even index): X(ξ) = N·[sinh(βL/2)·sin(βξ) + sin(βL/2)·sinh(βξ)]; ξ from the
    centre, normalised so that (1/L)∫X² dξ = 1 (modal mass = beam mass). β_nL is the n-th root of
    cos βL · cosh βL = 1 (4.7300, 7.8532, 10.9956, …); ω = (β_nL)² √(EI/(m L³)).
    """

    L: float
    index: int = 1
    beta_l: float = field(default=0.0)
    norm: float = field(default=0.0)

    def __post_init__(self) -> None:
        import scipy.optimize  # lazily: the CLI builds its parser from this module's names

        if int(self.index) != self.index or self.index < 1:
            raise AnalysisError(f"bending mode index must be a whole number >= 1, got {self.index!r}")
        centre = (2 * self.index + 1) * math.pi / 2
        bl = scipy.optimize.brentq(lambda x: math.cos(x) * math.cosh(x) - 1.0, centre - 0.3, centre + 0.3, xtol=1e-14)
        object.__setattr__(self, "beta_l", bl)
        xi = np.linspace(-self.L / 2, self.L / 2, 4001 + 400 * self.index)
        raw = self._raw(xi)
        mean_sq = np.trapezoid(raw**2, xi) / self.L
        object.__setattr__(self, "norm", 1.0 / math.sqrt(mean_sq))

    @property
    def symmetric(self) -> bool:
        return self.index % 2 == 1

    @property
    def beta(self) -> float:
        return self.beta_l / self.L

    def _raw(self, xi: np.ndarray) -> np.ndarray:
        b, h = self.beta, self.beta_l / 2
        if self.symmetric:
            return math.cosh(h) * np.cos(b * xi) + math.cos(h) * np.cosh(b * xi)
        # scaled by 1/cosh(h) against overflow of the higher modes (the norm takes the scale)
        return (math.sinh(h) * np.sin(b * xi) + math.sin(h) * np.sinh(b * xi)) / math.cosh(h)

    def shape(self, xi: np.ndarray | float) -> np.ndarray:
        return self.norm * self._raw(np.asarray(xi, dtype=float))

    def slope(self, xi: np.ndarray | float) -> np.ndarray:
        b, h = self.beta, self.beta_l / 2
        xi = np.asarray(xi, dtype=float)
        if self.symmetric:
            return self.norm * b * (-math.cosh(h) * np.sin(b * xi) + math.cos(h) * np.sinh(b * xi))
        return self.norm * b * (math.sinh(h) * np.cos(b * xi) + math.sin(h) * np.cosh(b * xi)) / math.cosh(h)

    def angular_frequency(self, EI: float, mass: float) -> float:
        return self.beta_l**2 * math.sqrt(EI / (mass * self.L**3))


@dataclass(frozen=True)
class VehicleModel:
    """Mass, damping, stiffness and input matrices of one model variant."""

    params: VehicleParams
    carbody: str = "flexible"
    suspension: str = "A"
    track: str = "rigid"
    bars: str = "none"
    bogies: str = "dynamic"
    bar_params: BarParams | None = None
    #: Bending modes of the carbody beam: 1 = the thesis's modal method (chapters 3–7, its first
    #: bending mode only); N > 1 adds the next free-free modes (symmetric and antisymmetric), the
    #: converged beam the bars' end moments also bend (docs/model.md).
    beam_modes: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.beam_modes, bool) or int(self.beam_modes) != self.beam_modes or not 1 <= self.beam_modes <= 20:
            raise AnalysisError(f"--beam-modes must be a whole number from 1 to 20, got {self.beam_modes!r}")
        if self.carbody not in CARBODY_MODELS:
            raise AnalysisError(f"unknown carbody model {self.carbody!r}; choose rigid or flexible")
        if self.suspension not in SUSPENSION_MODELS:
            raise AnalysisError(f"unknown suspension model {self.suspension!r}; choose A, B, C or D")
        if self.track not in TRACK_MODELS:
            raise AnalysisError(f"unknown track model {self.track!r}; choose rigid or elastic")
        if self.bars not in BAR_MODELS:
            raise AnalysisError(f"unknown bar model {self.bars!r}; choose none, non-inertia or inertia")
        if self.bogies not in BOGIE_MODELS:
            raise AnalysisError(f"unknown bogie model {self.bogies!r}; choose dynamic or imposed")
        if self.bogies == "imposed" and self.track == "elastic":
            raise AnalysisError("--bogies imposed needs the rigid track (the bogies follow the rails; an elastic track has nothing to act on)")
        if self.bars != "none":
            if not self.flexible:
                raise AnalysisError("anti-bending bars act on the carbody's bending: use the flexible carbody with --bars")
            if self.bar_params is None:
                from processing.model.bars import load_bar_params

                object.__setattr__(self, "bar_params", load_bar_params("reference"))
            self.bar_params.check_fits(self.params.L)

    # --- geometry -----------------------------------------------------------------------
    @property
    def flexible(self) -> bool:
        return self.carbody == "flexible"

    @cached_property
    def mode(self) -> FreeFreeMode:
        return self.bending_modes[0]

    @cached_property
    def bending_modes(self) -> tuple[FreeFreeMode, ...]:
        return tuple(FreeFreeMode(self.params.L, n) for n in range(1, int(self.beam_modes) + 1))

    @cached_property
    def bending_coords(self) -> tuple[str, ...]:
        """Modal coordinates of the bending modes: ``q`` (first), ``q2``, ``q3``, …"""
        return tuple("q" if n == 1 else f"q{n}" for n in range(1, int(self.beam_modes) + 1))

    def _bend(self, x: float, what: str = "shape", scale: float = 1.0) -> dict[str, float]:
        """{coordinate: scale·X_n(x)} (or X_n'(x)) over the bending modes (empty for a rigid carbody)."""
        if not self.flexible:
            return {}
        return {c: scale * float(getattr(m, what)(x)) for c, m in zip(self.bending_coords, self.bending_modes)}

    @cached_property
    def wheelset_x(self) -> np.ndarray:
        p = self.params
        return np.array([p.a_c + p.a_b, p.a_c - p.a_b, -p.a_c + p.a_b, -p.a_c - p.a_b])

    @cached_property
    def wheelset_offsets_m(self) -> np.ndarray:
        """Distance of each wheelset behind the leading one: 0, 2a_b, 2a_c, 2(a_c + a_b)."""
        return self.wheelset_x[0] - self.wheelset_x

    @cached_property
    def bar_mode(self) -> FreeFreeMode:
        """First bending mode of one bar (free-free beam of length bars.l)."""
        if self.bar_params is None:
            raise AnalysisError("the model has no anti-bending bars")
        return FreeFreeMode(self.bar_params.l)

    @cached_property
    def coordinates(self) -> tuple[str, ...]:
        names = ["z_c", "theta_c"] + (list(self.bending_coords) if self.flexible else [])
        if self.bars == "inertia":
            names += ["z_a", "theta_a", "q_a"]
        if self.bogies == "dynamic":
            names += ["z_b1", "theta_b1", "z_b2", "theta_b2"]
        if self.track == "elastic":
            names += [f"z_o{j}" for j in range(1, 5)] + [f"z_s{j}" for j in range(1, 5)]
        return tuple(names)

    @property
    def n_dof(self) -> int:
        return len(self.coordinates)

    def _idx(self, name: str) -> int:
        return self.coordinates.index(name)

    @cached_property
    def bending_free_free_hz(self) -> float:
        """Bending frequency of the free-free carbody alone (the thesis's Table 3.1 number)."""
        return self.mode.angular_frequency(self.params.EI, self.params.m_c) / (2 * math.pi)

    # --- matrices -----------------------------------------------------------------------
    @cached_property
    def _matrices(self) -> tuple[np.ndarray, ...]:
        p = self.params
        n = self.n_dof
        M = np.zeros((n, n))
        K = np.zeros((n, n))
        C = np.zeros((n, n))
        Ke = np.zeros((n, 4))
        Ce = np.zeros((n, 4))

        # Imposed bogies (chapter 6's simplified vehicle): each bogie frame follows its two
        # wheelsets, z_b = (η_front + η_rear)/2, θ_b = (η_front − η_rear)/(2a_b); a bogie
        # coordinate in an element's extension then moves into its input vector.
        imposed = {
            "z_b1": np.array([0.5, 0.5, 0.0, 0.0]), "theta_b1": np.array([1.0, -1.0, 0.0, 0.0]) / (2 * p.a_b),
            "z_b2": np.array([0.0, 0.0, 0.5, 0.5]), "theta_b2": np.array([0.0, 0.0, 1.0, -1.0]) / (2 * p.a_b),
        }

        def add(k: float, c: float, b: dict[str, float], e: np.ndarray | None = None) -> None:
            bv = np.zeros(n)
            e = None if e is None else e.astype(float)
            for name, val in b.items():
                if self.bogies == "imposed" and name in imposed:
                    e = (np.zeros(4) if e is None else e) - val * imposed[name]
                    continue
                bv[self._idx(name)] += val
            K[:] += k * np.outer(bv, bv)
            C[:] += c * np.outer(bv, bv)
            if e is not None:
                Ke[:] += k * np.outer(bv, e)
                Ce[:] += c * np.outer(bv, e)

        M[self._idx("z_c"), self._idx("z_c")] = p.m_c
        M[self._idx("theta_c"), self._idx("theta_c")] = p.J_c
        if self.flexible:
            w_1 = self.mode.angular_frequency(p.EI, p.m_c)
            for coord, mode in zip(self.bending_coords, self.bending_modes):
                iq = self._idx(coord)
                M[iq, iq] = p.m_c  # modal mass (normalisation of FreeFreeMode)
                w_b = mode.angular_frequency(p.EI, p.m_c)
                K[iq, iq] += p.m_c * w_b**2
                # structural damping as the thesis's Kelvin–Voigt coefficient μ_c = 2ζ/ω₁ (c = μ_c·EI):
                # the first mode's ratio is zeta_structural, mode n's ζ·ω_n/ω₁
                C[iq, iq] += 2 * p.zeta_structural * w_b * (w_b / w_1) * p.m_c
        if self.bars != "none":
            self._add_bars(M, C, add)
        for i, xb in ((1, p.a_c), (2, -p.a_c)):
            if self.bogies == "dynamic":
                M[self._idx(f"z_b{i}"), self._idx(f"z_b{i}")] = p.m_b
                M[self._idx(f"theta_b{i}"), self._idx(f"theta_b{i}")] = p.J_b
            # secondary vertical (all models)
            b = {"z_c": 1.0, "theta_c": xb, f"z_b{i}": -1.0, **self._bend(xb)}
            add(2 * p.k_zc, 2 * p.c_zc, b)
            if self.suspension in ("B", "D"):
                b = {"theta_c": 1.0, f"theta_b{i}": -1.0, **self._bend(xb, "slope")}
                add(2 * p.k_thc, 2 * p.c_thc, b)
            if self.suspension in ("C", "D"):
                b = {"theta_c": p.h_c, f"theta_b{i}": p.h_b, **self._bend(xb, "slope", p.h_c)}
                add(2 * p.k_xc, 2 * p.c_xc, b)
        for j in range(4 if self.bogies == "dynamic" else 0):
            i = 1 if j < 2 else 2
            lever = p.a_b if j % 2 == 0 else -p.a_b
            e = np.zeros(4)
            b = {f"z_b{i}": 1.0, f"theta_b{i}": lever}
            if self.track == "rigid":
                e[j] = 1.0
                add(2 * p.k_zb, 2 * p.c_zb, b, e)
            else:
                b[f"z_o{j + 1}"] = -1.0
                add(2 * p.k_zb, 2 * p.c_zb, b)
                io, is_ = self._idx(f"z_o{j + 1}"), self._idx(f"z_s{j + 1}")
                M[io, io] = p.m_o
                M[is_, is_] = p.m_s
                e[j] = 1.0
                add(2 * p.k_H, 0.0, {f"z_o{j + 1}": 1.0, f"z_s{j + 1}": -1.0}, e)
                add(2 * p.k_zs, 2 * p.c_zs, {f"z_s{j + 1}": 1.0})
        return M, C, K, Ke, Ce

    def _add_bars(self, M: np.ndarray, C: np.ndarray, add) -> None:
        """The anti-bending bars' terms (see processing/model/bars.py for the model)."""
        bp = self.bar_params
        nb = bp.n_bars
        x1, x2 = bp.support_x()
        # longitudinal: the bar pair stretched by h·(u_c'(x2) − u_c'(x1)); both bar models
        # (logger.lab.bars.BarLine: n·k_e·h² on the slope difference, the lab bench's bar too)
        s1, s2 = self._bend(x1, "slope"), self._bend(x2, "slope")
        add(bp.line.rot_stiffness, 0.0, {c: s2[c] - s1[c] for c in s1})
        if self.bars != "inertia":
            return
        m = nb * bp.mass
        ia, ita, iqa = self._idx("z_a"), self._idx("theta_a"), self._idx("q_a")
        M[ia, ia] = m
        M[ita, ita] = m * bp.l**2 / 12
        M[iqa, iqa] = m  # modal mass (FreeFreeMode normalisation)
        w_a = self.bar_mode.angular_frequency(bp.EI, bp.mass)
        add(m * w_a**2, 2 * bp.zeta * w_a * m, {"q_a": 1.0})
        for s_bar, x_c in ((-bp.l / 2, x1), (bp.l / 2, x2)):
            add(nb * bp.k_z, 0.0, {"z_a": 1.0, "theta_a": s_bar, "q_a": float(self.bar_mode.shape(s_bar)),
                                   "z_c": -1.0, "theta_c": -x_c, **self._bend(x_c, "shape", -1.0)})
            if bp.k_th > 0:
                add(nb * bp.k_th, 0.0, {"theta_a": 1.0, "q_a": float(self.bar_mode.slope(s_bar)),
                                           "theta_c": -1.0, **self._bend(x_c, "slope", -1.0)})

    def bar_output_row(self, s_m: float = 0.0) -> np.ndarray:
        """Row r with u(s) = r·x: vertical displacement of the bars at s from their centre
        (inertia bar model only)."""
        if self.bars != "inertia":
            raise AnalysisError("bar displacements exist only in the inertia bar model (--bars inertia)")
        bp = self.bar_params
        if not math.isfinite(s_m) or abs(s_m) > bp.l / 2 + 1e-9:
            raise AnalysisError(f"point s = {s_m:g} m is outside the bar (|s| <= l/2 = {bp.l / 2:g} m)")
        r = np.zeros(self.n_dof)
        r[self._idx("z_a")] = 1.0
        r[self._idx("theta_a")] = s_m
        r[self._idx("q_a")] = float(self.bar_mode.shape(s_m))
        return r

    @property
    def M(self) -> np.ndarray:
        return self._matrices[0]

    @property
    def C(self) -> np.ndarray:
        return self._matrices[1]

    @property
    def K(self) -> np.ndarray:
        return self._matrices[2]

    @property
    def K_input(self) -> np.ndarray:
        return self._matrices[3]

    @property
    def C_input(self) -> np.ndarray:
        return self._matrices[4]

    def output_row(self, x_m: float) -> np.ndarray:
        """Row r with u(x) = r·x (carbody vertical displacement at x from the centre)."""
        p = self.params
        if not math.isfinite(x_m) or abs(x_m) > p.L / 2 + 1e-9:
            raise AnalysisError(f"point x = {x_m:g} m is outside the carbody (|x| <= L/2 = {p.L / 2:g} m)")
        r = np.zeros(self.n_dof)
        r[self._idx("z_c")] = 1.0
        r[self._idx("theta_c")] = x_m
        if self.flexible:
            for c, v in self._bend(x_m).items():
                r[self._idx(c)] = v
        return r

    def output_rows(self, points_m) -> np.ndarray:
        return np.array([self.output_row(float(x)) for x in np.atleast_1d(points_m)])

    def state_space(self) -> tuple[np.ndarray, np.ndarray]:
        """State matrix A (2n × 2n) for state [x, ẋ] (for eigenvalues)."""
        n = self.n_dof
        minv = np.linalg.inv(self.M)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -minv @ self.K
        A[n:, n:] = -minv @ self.C
        return A, minv


def beam_model(
    *,
    length: float,
    mass: float,
    EI: float,
    zeta: float,
    support_k: float,
    support_c: float,
    support_x: float,
    bars: str = "none",
    bar_params: BarParams | None = None,
    name: str = "beam",
):
    """A free-free beam on two elastic supports, with or without bars: the chapter-6 model
    (carbody on its secondary suspension, bogies imposed and held still) for a beam of any
    size — e.g. the 1:10 scale carbody of the lab bench (the thesis, section 8.3).

    ``length`` (m), ``mass`` (kg, uniform), ``EI`` (N·m²), ``zeta`` (structural damping ratio
    of the first bending mode), ``support_k``/``support_c`` (N/m, N·s/m: one support, vertical
    Kelvin–Voigt), supports at x = ±``support_x`` from the centre. Returns a
    :class:`VehicleModel` (flexible carbody, suspension A, imposed
    bogies) for :func:`processing.model.response.modes` and
    :func:`processing.model.response.accelerance`.
    """
    for label, v in (("length", length), ("mass", mass), ("EI", EI), ("support_k", support_k), ("support_x", support_x)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise AnalysisError(f"beam {label} must be > 0, got {v!r}")
    if support_x >= length / 2:
        raise AnalysisError(f"beam supports at ±{support_x:g} m must lie inside the beam (length {length:g} m)")
    if bars != "none" and bar_params is None:
        raise AnalysisError("a beam with bars needs bar_params (the reference bars are for the full-size carbody)")
    a_b = min(1e-3, (length / 2 - support_x) / 2)  # bogie geometry is unused with imposed bogies
    params = VehicleParams(
        m_c=mass, L=length, a_c=support_x, J_c=mass * length**2 / 12, EI=EI, zeta_structural=zeta,
        m_b=1.0, a_b=a_b, J_b=1.0, k_zc=support_k / 2, c_zc=support_c / 2, k_zb=1.0, c_zb=0.0,
        k_xc=0.0, c_xc=0.0, h_c=0.0, h_b=0.0, k_thc=0.0, c_thc=0.0, m_o=1.0, k_H=1.0, m_s=1.0, k_zs=1.0, c_zs=0.0,
        name=name,
    )
    return VehicleModel(params, "flexible", "A", "rigid", bars, "imposed", bar_params)
