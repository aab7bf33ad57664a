"""Predictions of the vertical vehicle model: modes, frequency responses, PSD and r.m.s.

All functions are pure: a :class:`~processing.model.matrices.VehicleModel` and arrays in,
arrays or small frozen dataclasses out. Frequency responses are vectorised over frequency
(one batched solve of the dynamic stiffness per frequency, shared by all speeds and points).

Conventions: f in Hz, speed in m/s (> 0 wherever a track PSD is involved), points as x in m
from the carbody centre (positive towards the front), irregularity η₁ under the leading
wheelset as the reference input. The PSD is one-sided in (m/s²)²/Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from processing import AnalysisError
from processing.model.matrices import VehicleModel
from processing.model.track import temporal_psd_per_hz
from processing.analysis.weighting import comfort_index_nmvz, sperling_wz_from_psd, weighted_rms_from_psd

__all__ = [
    "Mode",
    "modes",
    "find_mode",
    "wheelset_transfer",
    "frf",
    "acceleration_psd",
    "rms_vs_speed",
    "response_peak_hz",
    "RmsResult",
    "subsystem_frequencies",
    "accelerance",
]

# Coordinate → group used to name modes by their dominant kinetic energy.
_GROUPS = {
    "z_c": "carbody bounce", "theta_c": "carbody pitch", "q": "carbody bending",
    "z_b1": "bogie bounce", "z_b2": "bogie bounce", "theta_b1": "bogie pitch", "theta_b2": "bogie pitch",
    "z_a": "bar bounce", "theta_a": "bar pitch", "q_a": "bar bending",
}


@dataclass(frozen=True)
class Mode:
    """One vibration mode: undamped-equivalent natural frequency |λ|/2π, damping ratio
    −Re λ/|λ|, name from the coordinates holding most of its kinetic energy, and that share."""

    name: str
    frequency_hz: float
    damping_ratio: float
    energy_share: float
    damped_frequency_hz: float


def _group(coord: str) -> str:
    if coord in _GROUPS:
        return _GROUPS[coord]
    if coord[:1] == "q" and coord[1:].isdigit():  # the higher bending modes (--beam-modes)
        return "carbody bending"
    if coord.startswith("z_o") or coord.startswith("z_s"):
        return "wheelset on track"
    return coord


def modes(model: VehicleModel, *, fmax_hz: float = 200.0) -> list[Mode]:
    """Eigenmodes of the damped model up to ``fmax_hz``, sorted by frequency.

    Modes of the same group (the two bogie bounce modes, the wheelset-on-track modes) are
    numbered in order of frequency ("bogie bounce 1", "bogie bounce 2"): with two identical
    bogies the pairs are nearly degenerate and "in phase"/"anti-phase" would be arbitrary.
    """
    A, _ = model.state_space()
    lam, vec = np.linalg.eig(A)
    n = model.n_dof
    keep = lam.imag > 1e-9
    lam, vec = lam[keep], vec[:n, keep]
    order = np.argsort(np.abs(lam))
    lam, vec = lam[order], vec[:, order]
    mdiag = np.diag(model.M)
    coords = model.coordinates
    names = list(dict.fromkeys(_group(c) for c in coords))
    share = np.zeros((lam.size, len(names)))
    for k in range(lam.size):
        energy = mdiag * np.abs(vec[:, k]) ** 2
        for c, e in zip(coords, energy):
            share[k, names.index(_group(c))] += e
        share[k] /= energy.sum()
    # Each group names as many modes as it has coordinates, the modes where it holds the most
    # kinetic energy first: where the carbody bending and the bars' bounce mix (stiff
    # fastenings) the two modes still get one name each.
    capacity = {g: sum(_group(c) == g for c in coords) for g in names}
    label: dict[int, str] = {}
    for flat in np.argsort(-share, axis=None):
        k, g = divmod(int(flat), len(names))
        if k in label or capacity[names[g]] == 0:
            continue
        label[k] = names[g]
        capacity[names[g]] -= 1
    out: list[Mode] = []
    for k in range(lam.size):
        w = abs(lam[k])
        f = w / (2 * math.pi)
        if f > fmax_hz:
            continue
        name = label.get(k, names[int(np.argmax(share[k]))])
        out.append(Mode(name, f, float(-lam[k].real / w), float(share[k, names.index(name)]), float(lam[k].imag / (2 * math.pi))))
    # number repeated names (e.g. the four wheelset-on-track modes)
    counts: dict[str, int] = {}
    for m in out:
        counts[m.name] = counts.get(m.name, 0) + 1
    seen: dict[str, int] = {}
    result = []
    for m in out:
        if counts[m.name] > 1:
            seen[m.name] = seen.get(m.name, 0) + 1
            m = Mode(f"{m.name} {seen[m.name]}", m.frequency_hz, m.damping_ratio, m.energy_share, m.damped_frequency_hz)
        result.append(m)
    return result


def find_mode(mode_list: list[Mode], prefix: str) -> Mode:
    """The lowest mode whose name starts with ``prefix`` (e.g. ``"carbody bending"``)."""
    for m in mode_list:
        if m.name.startswith(prefix):
            return m
    raise AnalysisError(f"the model has no {prefix} mode")


def _check_freq(f_hz: np.ndarray) -> np.ndarray:
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if f.ndim != 1 or np.any(~np.isfinite(f)) or np.any(f < 0):
        raise AnalysisError("frequencies must be finite and >= 0")
    return f


def _check_speed(speed_mps: np.ndarray) -> np.ndarray:
    v = np.atleast_1d(np.asarray(speed_mps, dtype=float))
    if np.any(~np.isfinite(v)) or np.any(v <= 0):
        raise AnalysisError("speed must be > 0 km/h for a frequency response to the track or a PSD")
    return v


def wheelset_transfer(model: VehicleModel, f_hz: np.ndarray) -> np.ndarray:
    """Displacement of every coordinate per unit irregularity at each wheelset:
    shape (n_f, n_dof, 4), G(ω) = (K − ω²M + jωC)⁻¹ (K_η + jωC_η). Independent of speed."""
    f = _check_freq(f_hz)
    w = 2 * np.pi * f
    D = model.K[None] - (w**2)[:, None, None] * model.M[None] + 1j * w[:, None, None] * model.C[None]
    rhs = model.K_input[None] + 1j * w[:, None, None] * model.C_input[None]
    return np.linalg.solve(D, rhs)


def accelerance(
    model: VehicleModel,
    f_hz: np.ndarray,
    force_x_m: float,
    points_m=(0.0,),
    *,
    on: str = "carbody",
) -> np.ndarray:
    """Accelerance (m/s²)/N at ``points_m`` for a vertical harmonic force at ``force_x_m`` on
    the carbody (a shaker on the beam; the track input is held still).

    Returns complex array (n_point, n_f): a(ω)/F(ω) = −ω² r_p (K − ω²M + jωC)⁻¹ r_Fᵀ, with
    r the displacement rows of :meth:`VehicleModel.output_row` (``on="carbody"``) or of
    :meth:`VehicleModel.bar_output_row` (``on="bars"``, points s from the bars' centre; inertia
    bar model). Positions in m from the carbody (beam) centre, positive forward.
    """
    if on not in ("carbody", "bars"):
        raise AnalysisError(f"accelerance on {on!r}: choose carbody or bars")
    f = _check_freq(f_hz)
    w = 2 * np.pi * f
    r_force = model.output_row(float(force_x_m))
    pts = np.atleast_1d(np.asarray(points_m, dtype=float))
    rows = model.output_rows(pts) if on == "carbody" else np.array([model.bar_output_row(float(s)) for s in pts])
    D = model.K[None] - (w**2)[:, None, None] * model.M[None] + 1j * w[:, None, None] * model.C[None]
    u = np.linalg.solve(D, np.broadcast_to(r_force.astype(complex), (f.size, model.n_dof))[..., None])[..., 0]
    return -(w**2)[None, :] * np.einsum("pd,fd->pf", rows, u)


def frf(
    model: VehicleModel,
    f_hz: np.ndarray,
    speed_mps: np.ndarray | float,
    points_m=(0.0,),
    *,
    quantity: str = "acceleration",
    transfer: np.ndarray | None = None,
) -> np.ndarray:
    """Frequency response of the carbody at ``points_m`` to the irregularity η₁ under the
    leading wheelset, with the other wheelsets delayed (geometric filtering).

    Returns complex array (n_speed, n_point, n_f): displacement in m/m, or acceleration in
    (m/s²)/m (= −ω² × displacement). ``transfer`` may pass a precomputed
    :func:`wheelset_transfer` for the same ``f_hz``.
    """
    if quantity not in ("acceleration", "displacement"):
        raise AnalysisError(f"unknown response quantity {quantity!r}; choose acceleration or displacement")
    f = _check_freq(f_hz)
    v = _check_speed(speed_mps)
    G = wheelset_transfer(model, f) if transfer is None else transfer
    rows = model.output_rows(points_m)  # (n_p, n_dof)
    per_wheelset = np.einsum("pd,fdj->pfj", rows, G)  # (n_p, n_f, 4)
    w = 2 * np.pi * f
    delays = model.wheelset_offsets_m[None, :] / v[:, None]  # (n_v, 4)
    phase = np.exp(-1j * w[None, :, None] * delays[:, None, :])  # (n_v, n_f, 4)
    H = np.einsum("pfj,vfj->vpf", per_wheelset, phase)
    if quantity == "acceleration":
        H = -(w**2)[None, None, :] * H
    return H


def acceleration_psd(
    model: VehicleModel,
    f_hz: np.ndarray,
    speed_mps: np.ndarray | float,
    points_m=(0.0,),
    *,
    track: str = "ORE_B176_low",
    transfer: np.ndarray | None = None,
) -> np.ndarray:
    """One-sided PSD of the carbody acceleration (m/s²)²/Hz, shape (n_speed, n_point, n_f):
    |H_a(f, V)|² · G_f(f, V) with G_f the track PSD per hertz at speed V."""
    f = _check_freq(f_hz)
    v = _check_speed(speed_mps)
    H = frf(model, f, v, points_m, transfer=transfer)
    with np.errstate(divide="ignore", invalid="ignore"):
        G = temporal_psd_per_hz(np.where(f == 0, np.nan, f)[None, :], v[:, None], track)
    G = np.nan_to_num(G, nan=0.0, posinf=0.0)
    return (np.abs(H) ** 2) * G[:, None, :]


@dataclass(frozen=True)
class RmsResult:
    """r.m.s. predictions at each (speed, point): unweighted, Wb-weighted, Sperling Wz."""

    speed_mps: np.ndarray
    points_m: np.ndarray
    rms: np.ndarray
    rms_wb: np.ndarray
    wz: np.ndarray
    band_hz: tuple[float, float]

    @property
    def comfort(self) -> np.ndarray:
        """Ride comfort index N_MVZ = 6·a_Wb (processing.analysis.weighting.comfort_index_nmvz)."""
        return comfort_index_nmvz(self.rms_wb)


def rms_vs_speed(
    model: VehicleModel,
    speed_mps: np.ndarray,
    points_m=(0.0,),
    *,
    track: str = "ORE_B176_low",
    band_hz: tuple[float, float] = (0.1, 20.0),
    n_f: int = 2000,
) -> RmsResult:
    """r.m.s. of the carbody acceleration against speed, from the predicted PSD integrated
    over ``band_hz`` (trapezoid on a uniform grid of ``n_f`` points)."""
    lo, hi = band_hz
    if not (0 < lo < hi):
        raise AnalysisError(f"frequency band must satisfy 0 < low < high, got {band_hz}")
    f = np.linspace(lo, hi, n_f)
    v = _check_speed(speed_mps)
    S = acceleration_psd(model, f, v, points_m, track=track)
    return RmsResult(
        speed_mps=v,
        points_m=np.atleast_1d(np.asarray(points_m, dtype=float)),
        rms=weighted_rms_from_psd(f, S, None),
        rms_wb=weighted_rms_from_psd(f, S, "Wb"),
        wz=sperling_wz_from_psd(f, S),
        band_hz=(float(lo), float(hi)),
    )


def response_peak_hz(
    model: VehicleModel,
    band_hz: tuple[float, float],
    speed_mps: float,
    point_m: float = 0.0,
    *,
    track: str = "ORE_B176_low",
    df_hz: float = 0.002,
) -> float:
    """Frequency of the maximum of the predicted acceleration PSD at ``point_m`` in
    ``band_hz`` at ``speed_mps`` (what a measured spectrum shows; it differs from the
    natural frequency by damping, geometric filtering and the slope of the track PSD)."""
    f = np.arange(band_hz[0], band_hz[1] + df_hz / 2, df_hz)
    S = acceleration_psd(model, f, speed_mps, (point_m,), track=track)[0, 0]
    return float(f[int(np.argmax(S))])


def subsystem_frequencies(model: VehicleModel) -> dict[str, float]:
    """Uncoupled ("textbook") frequencies of the subsystems, in Hz.

    carbody bounce on the two stages in series, carbody pitch on them (plus the longitudinal
    rods at h_c for suspensions C, D), free-free bending of the carbody alone, bogie bounce on
    both stages with the carbody fixed, bogie pitch on the primary suspension. The thesis's
    tables (4.1, 5.1) list numbers of this kind (its bending 8.00 Hz is exactly the free-free
    value); :func:`modes` gives the coupled eigenfrequencies.
    """
    p = model.params
    ks, kp = 2 * p.k_zc, 4 * p.k_zb
    keq = ks * kp / (ks + kp)
    pitch_k = 2 * keq * p.a_c**2
    if model.suspension in ("C", "D"):
        pitch_k += 2 * (2 * p.k_xc) * p.h_c**2
    tau = 2 * math.pi
    return {
        "carbody bounce": math.sqrt(2 * keq / p.m_c) / tau,
        "carbody pitch": math.sqrt(pitch_k / p.J_c) / tau,
        "carbody bending": model.bending_free_free_hz,
        "bogie bounce": math.sqrt((ks + kp) / p.m_b) / tau,
        "bogie pitch": math.sqrt(2 * (2 * p.k_zb) * p.a_b**2 / p.J_b) / tau,
    }
