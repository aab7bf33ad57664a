"""Calibration of the vertical vehicle model from recordings: ``carbody model fit``.

The fit adjusts chosen parameters of a starting set so that the model predicts the sessions'
per-speed-bin mean acceleration PSDs (and with them the r.m.s. against speed).

Forward model (:func:`predicted_psd_fine`, windowed by :func:`hann_kernel_matrix`), what a bin's mean Welch PSD should be:

- the vehicle model (:mod:`processing.model.matrices`; carbody, suspension as chosen, rigid
  track) at the channel's position, at each clean sequence's own mean speed, averaged over
  the bin's sequences as the analysis averages their PSDs;
- the track: the starting set's irregularity spectrum (ORE B176 low unless told) times a
  level ``track_level``; the coherent part reaches the four wheelsets with their delays
  (geometric filtering), an incoherent part (:func:`processing.model.track.incoherent_spectrum`:
  ratio and wavelength, nominal values unless fitted) reaches each wheelset on its own and
  fills the notches; the wheel/rail contact filter;
- the measurement chain's low-frequency roll-off: first-order high-passes at the corners the
  recording states for the channel (the analysis's resolution of recorded / default corners);
- a white noise floor ``noise_asd`` (always fitted, a nuisance parameter);
- the estimator: the spectrum convolved with the Hann window's spectral kernel of the
  analysis's segment length (1/Δf), so a lightly damped bending peak is broadened exactly as
  the Welch estimate broadens it — without it the structural damping would come out high.

What it does not contain, and must be robust to: speed fluctuation inside a sequence, GPS
speed noise and latency jitter, missing GPS epochs, IEPE settling (flagged sequences are
left out), track-level variation along the route.

Residuals: ln(measured/predicted) PSD at the bins of ``band_hz`` per speed bin, weighted by
√(number of sequences), and ln of the bins' band r.m.s. Intervals: the Gauss–Newton covariance
s²(JᵀJ)⁻¹ with s² the residual variance, inflated for the correlation of neighbouring
frequency bins (measured from the residuals' lag-1 correlation), in log-parameter space.
A parameter whose relative standard error exceeds ``max_rel_se`` or whose correlation with
another fitted parameter exceeds 0.98 is reported as not constrained and kept at its start.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from processing import AnalysisError
from processing.model.excitation import NOMINAL_EXCITATION, ExcitationModel, load_excitation
from processing.model.matrices import VehicleModel
from processing.model.params import PARAM_SECTIONS, VehicleParams, load_params
from processing.model.response import wheelset_transfer
from processing.model.track import contact_filter_power, incoherent_spectrum, scaled_spectrum, spectrum_psd_per_hz

log = logging.getLogger(__name__)
#: Version of `carbody model fit --json` (a changed or removed key is a new version).
FIT_SCHEMA_VERSION = 1

__all__ = [
    "ExcitationModel", "FIT_NAMES", "DEFAULT_FIT", "BinData", "FitResult", "predicted_psd_fine", "hann_kernel_matrix",
    "fit_bins", "fit_sessions", "bins_from_analyses", "write_fit_toml", "read_provenance", "fit_report",
]

#: Parameters of the vehicle the fit may adjust (names as ``--set`` takes them) …
VEHICLE_FIT_NAMES = ("EI", "k_zc", "c_zc", "k_zb", "c_zb", "zeta_structural", "m_c", "J_c", "k_xc", "c_xc", "k_thc", "c_thc")
#: … and of the excitation.
EXCITATION_FIT_NAMES = ("track_level", "incoherent_ratio")
FIT_NAMES = VEHICLE_FIT_NAMES + EXCITATION_FIT_NAMES
DEFAULT_FIT = ("EI", "k_zc", "c_zc", "zeta_structural", "track_level")

@dataclass
class BinData:
    """One speed bin of the pooled sessions: its mean PSD and its sequences' speeds."""

    speed_min_kmh: float
    speed_max_kmh: float
    psd: np.ndarray  # mean over the sequences, (m/s²)²/Hz on the analysis grid
    speeds_kmh: np.ndarray  # each clean sequence's mean speed
    rms_band_ms2: float | None = None

    @property
    def n(self) -> int:
        return int(self.speeds_kmh.size)


def hann_kernel_matrix(f_out: np.ndarray, f_fine: np.ndarray, segment_s: float) -> np.ndarray:
    """Matrix K with (K @ S_fine)[k] ≈ the expected Welch (Hann, segment ``segment_s``) estimate
    at ``f_out[k]`` of a PSD sampled on the uniform grid ``f_fine``: S convolved with
    T·|W(ξT)|²/(3/8), W the Hann window's transform (0.5 sinc(u) + 0.25 sinc(u ± 1))."""
    d = f_fine[1] - f_fine[0]
    u = (f_out[:, None] - f_fine[None, :]) * segment_s
    w = 0.5 * np.sinc(u) + 0.25 * np.sinc(u - 1) + 0.25 * np.sinc(u + 1)
    return segment_s * w * w / 0.375 * d


def _speed_groups(bins: Sequence[BinData], step_kmh: float = 1.0):
    """Distinct speeds (rounded to ``step_kmh``) and, per bin, their weights."""
    all_speeds = np.unique(np.concatenate([np.round(b.speeds_kmh / step_kmh) * step_kmh for b in bins]))
    weights = np.zeros((len(bins), all_speeds.size))
    for i, b in enumerate(bins):
        idx = np.searchsorted(all_speeds, np.round(b.speeds_kmh / step_kmh) * step_kmh)
        np.add.at(weights[i], idx, 1.0)
        weights[i] /= weights[i].sum()
    return all_speeds, weights


def predicted_psd_fine(model: VehicleModel, f_fine: np.ndarray, speeds_kmh: np.ndarray, point_m: float,
                       excitation: ExcitationModel, corners_hz: Sequence[float] = (), noise_asd: float = 0.0) -> np.ndarray:
    """Expected acceleration PSD (n_speed, n_f) at ``point_m``: coherent + incoherent track input
    through the vehicle, the contact filter, the chain's high-passes, plus a white floor."""
    v = np.asarray(speeds_kmh, dtype=float) / 3.6
    G = wheelset_transfer(model, f_fine)  # (n_f, n_dof, 4)
    row = model.output_row(point_m)
    per_ws = np.einsum("d,fdj->fj", row, G)  # displacement per unit η_j, (n_f, 4)
    w = 2 * np.pi * f_fine
    delays = model.wheelset_offsets_m[None, :] / v[:, None]  # (n_v, 4)
    coh = np.abs(np.einsum("fj,vfj->vf", per_ws, np.exp(-1j * w[None, :, None] * delays[:, None, :]))) ** 2
    inc = np.sum(np.abs(per_ws) ** 2, axis=1)[None, :]
    spec = scaled_spectrum(excitation.track, excitation.track_level)
    omega = 2 * np.pi * f_fine[None, :] / v[:, None]
    contact = contact_filter_power(omega, excitation.contact_length_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        g_coh = np.nan_to_num(spectrum_psd_per_hz(f_fine[None, :], v[:, None], spec))
        psd = coh * g_coh
        if excitation.incoherent_ratio > 0:
            sp_inc = incoherent_spectrum(spec, excitation.incoherent_ratio, excitation.incoherent_wavelength_m)
            psd = psd + inc * np.nan_to_num(spectrum_psd_per_hz(f_fine[None, :], v[:, None], sp_inc))
    psd = psd * contact * (w**4)[None, :]
    from processing.analysis.spectra import highpass_power_gain  # lazily: scipy is not needed to build the CLI parser

    chain = np.ones_like(f_fine)
    for fc in corners_hz:
        chain = chain * highpass_power_gain(f_fine, fc)
    return psd * chain[None, :] + noise_asd**2


class _Forward:
    """Forward model evaluated for parameter vectors (cached grid, kernel and speed groups)."""

    def __init__(self, start: VehicleParams, carbody: str, suspension: str, bins: Sequence[BinData], f: np.ndarray,
                 band_hz: tuple[float, float], segment_s: float, point_m: float, corners_hz: Sequence[float],
                 excitation: ExcitationModel, names: Sequence[str]):
        self.start, self.carbody, self.suspension = start, carbody, suspension
        self.bins = list(bins)
        self.point_m = point_m
        self.corners = tuple(corners_hz)
        self.excitation = excitation
        self.names = tuple(names)
        sel = (f >= band_hz[0]) & (f <= band_hz[1])
        self.f_out = f[sel]
        self.sel = sel
        df = f[1] - f[0]
        step = df / 8.0
        margin = 4.0 / segment_s
        lo = max(step, self.f_out[0] - margin)
        self.f_fine = np.arange(lo, self.f_out[-1] + margin + step, step)
        self.kernel = hann_kernel_matrix(self.f_out, self.f_fine, segment_s)
        self.speeds, self.weights = _speed_groups(self.bins)
        self.measured = np.array([b.psd[sel] for b in self.bins])  # (n_bin, n_f)
        self.n_seq = np.array([b.n for b in self.bins], dtype=float)
        self.df = df
        self.noise0 = 1e-7  # start of the noise floor (set by the fit from the data)
        self.segment_s = float(segment_s)
        self.sequence_s = max(float(segment_s), 20.0)  # the analysis's sequences (sequence_s)

    def values(self, theta: np.ndarray) -> dict[str, float]:
        """Physical parameter values for θ (log of the ratio to the start), plus noise_asd."""
        out = {}
        for name, t in zip(self.names + ("noise_asd",), theta):
            base = self.start_value(name)
            out[name] = base * math.exp(t)
        return out

    def start_value(self, name: str) -> float:
        if name == "track_level":
            return self.excitation.track_level
        if name == "incoherent_ratio":
            return self.excitation.incoherent_ratio
        if name == "noise_asd":
            return self.noise0
        return float(getattr(self.start, name))

    def predict(self, theta: np.ndarray) -> np.ndarray:
        vals = self.values(theta)
        vehicle = {k: v for k, v in vals.items() if k in PARAM_SECTIONS}
        params = self.start.replace(**vehicle) if vehicle else self.start
        changes: dict[str, Any] = {k: v for k, v in vals.items() if k in EXCITATION_FIT_NAMES}
        exc = dataclasses.replace(self.excitation, **changes)
        model = VehicleModel(params, self.carbody, self.suspension, "rigid")
        fine = predicted_psd_fine(model, self.f_fine, self.speeds, self.point_m, exc, self.corners, vals["noise_asd"])
        per_speed = fine @ self.kernel.T  # (n_speed, n_f_out)
        return self.weights @ per_speed  # (n_bin, n_f_out)


@dataclass
class FitResult:
    parameters: dict[str, dict]  # NAME -> {"value", "ci", "start", "fitted", "note"}
    residual: float  # r.m.s. of ln(measured/predicted) over the fitted PSD bins
    unidentifiable: list[dict]  # {"name", "reason"}
    sessions: list[str]
    start_set: str
    carbody: str
    suspension: str
    excitation: ExcitationModel
    band_hz: tuple[float, float]
    corners_hz: tuple[float, ...]
    point_m: float
    noise_asd: float
    correlation: dict[str, dict[str, float]] = field(default_factory=dict)
    nfev: int = 0
    bins: list[dict] = field(default_factory=list)  # per bin: speed range, n, rms measured/start/fitted
    forward_model: str = ""
    session_ids: list[str] = field(default_factory=list)
    speed_range_kmh: tuple[float, float] | None = None
    quality: dict = field(default_factory=dict)  # residual against the noise floor (fit_bins)

    def to_json(self) -> dict:
        return {
            "schema_version": FIT_SCHEMA_VERSION,
            "parameters": self.parameters,
            "residual": self.residual,
            "noise_floor": self.quality.get("noise_floor"),
            "poor_fit": self.quality.get("poor_fit"),
            "unidentifiable": [u["name"] for u in self.unidentifiable],
            "sessions": self.sessions,
        }

    def fitted_params(self, start: VehicleParams) -> VehicleParams:
        vals = {k: p["value"] for k, p in self.parameters.items() if k in PARAM_SECTIONS}
        return start.replace(**vals)


def _check_names(names: Sequence[str]) -> tuple[str, ...]:
    out = []
    for n in names:
        n = n.strip()
        if not n:
            continue
        if n not in FIT_NAMES:
            raise AnalysisError(f"cannot fit {n!r}; fittable: {', '.join(FIT_NAMES)}")
        if n not in out:
            out.append(n)
    if not out:
        raise AnalysisError("--fit names no parameter")
    return tuple(out)


def fit_bins(bins: Sequence[BinData], f: np.ndarray, *, start: VehicleParams, names: Sequence[str] = DEFAULT_FIT,
             carbody: str = "flexible", suspension: str = "A", excitation: ExcitationModel = NOMINAL_EXCITATION,
             corners_hz: Sequence[float] = (), segment_s: float = 10.0, point_m: float = 0.0,
             band_hz: tuple[float, float] = (0.7, 16.0), min_sequences: int = 2, max_rel_se: float = 0.5,
             sessions: Sequence[str] = (), sequence_s: float = 20.0) -> FitResult:
    """Fit ``names`` to per-bin mean PSDs (see the module docstring). Parameters the data do not
    constrain are kept at their start value and listed with the reason."""

    names = _check_names(names)
    if carbody == "rigid":
        for n in ("EI", "zeta_structural"):
            if n in names:
                raise AnalysisError(f"{n} has no effect on a rigid carbody; fit it with --carbody flexible")
    usable = [b for b in bins if b.n >= min_sequences and b.speed_min_kmh >= 0 and np.all(np.isfinite(b.psd))]
    if not usable:
        raise AnalysisError(f"no speed bin with at least {min_sequences} clean sequences: nothing to fit")
    fwd = _Forward(start, carbody, suspension, usable, np.asarray(f), band_hz, segment_s, point_m, corners_hz, excitation, names)
    fwd.sequence_s = max(float(sequence_s), fwd.segment_s)
    # start of the noise floor: a third of the measured level at the top of the band
    fwd.noise0 = float(max(np.sqrt(np.min(np.median(fwd.measured[:, -10:], axis=1))) * 0.3, 1e-7))
    unident: list[dict] = []
    free = list(names)
    if "incoherent_ratio" in free and len(usable) < 3:
        free.remove("incoherent_ratio")
        unident.append({"name": "incoherent_ratio", "reason": "needs at least 3 speed bins (the geometric filter's notches move "
                        f"with speed); the data have {len(usable)}"})
    theta0 = _initial_guess(fwd, free)
    floor = noise_floor(fwd)
    free0 = list(free)
    sol, se, corr, rho, s2, free, dropped = _fit_from(fwd, theta0, free0, max_rel_se)
    starts = 1
    if _psd_residual(fwd, sol) > POOR_FIT_RATIO * floor:
        # a poor minimum, or a model that cannot explain the data: try other starts (log-parameter
        # space, each fitted parameter ×/÷ 2 from the first start) and keep the lowest cost
        for offs in RESTARTS[: MAX_RESTARTS]:
            t0 = theta0.copy()
            t0[:-1] += math.log(2.0) * np.resize(np.asarray(offs, float), t0.size - 1)
            cand = _fit_from(fwd, t0, free0, max_rel_se)
            starts += 1
            if cand[0].cost < sol.cost * (1 - 1e-3):
                sol, se, corr, rho, s2, free, dropped = cand
            if _psd_residual(fwd, sol) <= POOR_FIT_RATIO * floor:
                break
    unident = unident + dropped
    fwd.names = tuple(free)
    theta = sol.x
    vals = fwd.values(theta)
    z = 1.959964
    params: dict[str, dict] = {}
    correlation: dict[str, dict[str, float]] = {}
    for i, name in enumerate(fwd.names):
        v = vals[name]
        params[name] = {"value": v, "ci": [v * math.exp(-z * se[i]), v * math.exp(z * se[i])], "start": fwd.start_value(name),
                        "fitted": True}
        correlation[name] = {o: float(corr[i, j]) for j, o in enumerate(fwd.names) if j != i}
    for name in names:
        if name not in params:
            sv = fwd.start_value(name)
            params[name] = {"value": sv, "ci": [sv, sv], "start": sv, "fitted": False}
    params = {n: params[n] for n in names}
    residual = _psd_residual(fwd, sol)
    poor = residual > POOR_FIT_RATIO * floor
    if poor:
        for p in params.values():
            if p["fitted"]:
                p["ci"] = None
                p["note"] = "no interval: the fit's residual is above the noise floor (see quality)"
    quality = {"residual": residual, "noise_floor": floor, "ratio": residual / floor if floor > 0 else float("inf"),
               "poor_fit": bool(poor), "starts": starts,
               "note": (f"residual {residual:.3f} is {residual / floor:.2f}× the noise floor {floor:.3f} (the spectra's own "
                        f"sampling variance) after {starts} start(s): a poor minimum, or the unfitted parameters / the forward "
                        "model cannot explain the data; no intervals are given" if poor else
                        f"residual {residual:.3f} at the noise floor {floor:.3f} (ratio {residual / floor:.2f} <= "
                        f"{POOR_FIT_RATIO:g})")}
    if poor:
        log.warning("model fit: %s", quality["note"])
    exc_changes: dict[str, Any] = {k: params[k]["value"] for k in EXCITATION_FIT_NAMES if k in params}
    exc = dataclasses.replace(excitation, **exc_changes)
    fwd_names = fwd.names
    fwd.names = ()
    pred0 = fwd.predict(np.array([math.log(vals["noise_asd"] / fwd.noise0)]))
    fwd.names = fwd_names
    pred1 = fwd.predict(theta)
    bins_out = []
    for i, b in enumerate(usable):
        bins_out.append({"speed_min_kmh": b.speed_min_kmh, "speed_max_kmh": b.speed_max_kmh, "sequences": b.n,
                         "rms_measured_ms2": float(np.sqrt(np.sum(fwd.measured[i]) * fwd.df)),
                         "rms_start_ms2": float(np.sqrt(np.sum(pred0[i]) * fwd.df)),
                         "rms_fitted_ms2": float(np.sqrt(np.sum(pred1[i]) * fwd.df))})
    log.debug("fit: %d residuals, %d parameters, s2 %.3g, rho %.2f, nfev %d", sol.fun.size, theta.size, s2, rho, sol.nfev)
    return FitResult(params, residual, unident, list(sessions), start.name, carbody, suspension, exc,
                     (float(band_hz[0]), float(band_hz[1])),
                     tuple(corners_hz), point_m, vals["noise_asd"], correlation, int(sol.nfev), bins_out,
                     forward_model=FORWARD_MODEL, quality=quality)


FORWARD_MODEL = ("vehicle model (carbody, suspension as chosen, rigid track) at each clean sequence's mean speed; coherent "
                 "track input with the wheelsets' delays plus the incoherent per-wheelset part and the contact filter; the "
                 "recording's chain high-passes; a white noise floor; the Welch estimator's Hann window")


#: A fit whose PSD residual exceeds the noise floor by more than this factor is a poor fit. On a
#: simulated series 21-76 run (tests/processing/test_model_fit.py, seed 1) the fit at the truth
#: has 1.02× the floor and one whose unfitted parameters are the reference set's 1.83×; the
#: floor's own sampling spread over ~2000 correlated residuals is a few per cent.
POOR_FIT_RATIO = 1.25
#: Sign patterns (×/÷ 2 per fitted parameter, in log space) of the restarts after a poor fit.
RESTARTS = ((1, -1, 1, -1, 1, -1), (-1, 1, -1, 1, -1, 1), (1, 1, -1, -1, 1, 1))
MAX_RESTARTS = 3


def noise_floor(fwd: "_Forward") -> float:
    """The r.m.s. the PSD residual ln(measured/predicted) has when the model is right: the
    averaged periodogram's own sampling spread, √ψ′(ν/2) per bin (ν its degrees of freedom, as in
    :func:`_solve`; the log of a χ²_ν/ν variable has variance ψ′(ν/2)), r.m.s. over the bins."""
    from scipy.special import polygamma

    nu = _dof(fwd)
    return float(np.sqrt(np.mean(polygamma(1, nu / 2))))


def _dof(fwd: "_Forward") -> np.ndarray:
    k_seg = max(1, int(round(2 * fwd.sequence_s / fwd.segment_s)) - 1)
    return fwd.n_seq * 2 * k_seg / (1 + 2 * 0.167**2 * (k_seg - 1) / k_seg)


def _psd_residual(fwd: "_Forward", sol) -> float:
    """r.m.s. of ln(measured/predicted) over the fitted PSD bins (unweighted)."""
    r = sol.fun.reshape(len(fwd.bins), -1) / np.sqrt(fwd.n_seq)[:, None]
    return float(np.sqrt(np.mean(r[:, : fwd.f_out.size] ** 2)))


def _fit_from(fwd: "_Forward", theta0: np.ndarray, free: list[str], max_rel_se: float):
    """Solve from ``theta0``; drop what the data do not constrain and refit the rest. Returns
    (sol, se, corr, rho, s2, the names left free, the dropped ones with their reasons)."""
    free = list(free)
    dropped: list[dict] = []
    for _ in range(len(free) + 1):
        fwd.names = tuple(free)
        sol, se, corr, rho, s2 = _solve(fwd, theta0)
        bad = _unconstrained(fwd.names, sol.x, se, corr, max_rel_se)
        if not bad:
            break
        for name, reason in bad.items():
            dropped.append({"name": name, "reason": reason})
        keep = [i for i, n in enumerate(free) if n not in bad]
        free = [free[i] for i in keep]
        theta0 = np.concatenate([sol.x[keep], sol.x[-1:]])
    return sol, se, corr, rho, s2, free, dropped


def _rms_residuals(fwd: "_Forward", pred: np.ndarray) -> np.ndarray:
    """ln of each bin's band r.m.s., measured over predicted, weighted like one PSD bin × √n."""
    m = np.sum(fwd.measured, axis=1)
    p = np.sum(pred, axis=1)
    return 0.5 * np.log(m / np.maximum(p, 1e-300)) * np.sqrt(fwd.n_seq)


def _solve(fwd: "_Forward", theta0: np.ndarray):
    import scipy.optimize

    w = np.sqrt(fwd.n_seq)[:, None]
    # ln of an averaged periodogram is biased by ψ(ν/2) − ln(ν/2) (ν its degrees of freedom):
    # −10 % for a bin of five 20-s sequences with one segment each. ν per sequence for K Hann
    # segments at 50 % overlap: 2K/(1 + 2ρ²(K − 1)/K), ρ = 0.167 (Welch 1967).
    from scipy.special import digamma

    nu = _dof(fwd)
    bias = (digamma(nu / 2) - np.log(nu / 2))[:, None]
    log_meas = np.log(np.maximum(fwd.measured, 1e-300)) - bias

    def resid(theta):
        pred = fwd.predict(theta)
        r = (log_meas - np.log(np.maximum(pred, 1e-300))) * w
        return np.concatenate([r, _rms_residuals(fwd, pred)[:, None]], axis=1).ravel()

    lim = np.full(theta0.size, 2.5)
    sol = scipy.optimize.least_squares(resid, np.clip(theta0, -2.4, 2.4), method="trf", x_scale=1.0, diff_step=1e-4,
                                       max_nfev=60 * (theta0.size + 1), bounds=(-lim, lim))
    J, r = sol.jac, sol.fun
    n_res, n_par = r.size, sol.x.size
    s2 = float(r @ r) / max(n_res - n_par, 1)
    # Neighbouring frequency bins are correlated (window overlap, model mismatch): inflate the
    # covariance by (1 + ρ)/(1 − ρ), ρ the lag-1 correlation of the residuals along frequency.
    rr = r.reshape(len(fwd.bins), -1)[:, :-1]
    den = float(np.sum(rr * rr))
    rho = float(np.clip(np.sum(rr[:, 1:] * rr[:, :-1]) / den, 0.0, 0.95)) if den > 0 else 0.0
    cov = np.linalg.pinv(J.T @ J) * s2 * (1 + rho) / (1 - rho)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(cov / np.outer(se, se))
    return sol, se, corr, rho, s2


def _unconstrained(names, theta, se, corr, max_rel_se) -> dict[str, str]:
    bad: dict[str, str] = {}
    for i, name in enumerate(names):
        if not math.isfinite(se[i]) or se[i] > max_rel_se:
            bad[name] = (f"relative standard error {se[i]:.2g} > {max_rel_se:g}: the data hardly change with it "
                         "(session too short or too narrow in speed?)")
        elif abs(theta[i]) >= 2.49:
            bad[name] = "ran to the bound of the search (×/÷ 12 of the start)"
    if bad:
        return bad
    for i, name in enumerate(names):
        for j, other in enumerate(names):
            if j > i and abs(corr[i, j]) > 0.98:
                # keep the better-determined one
                worse, better = (name, other) if se[i] > se[j] else (other, name)
                bad[worse] = f"correlation {corr[i, j]:+.3f} with {better}: the data constrain only their combination"
                return bad
    return bad


def _initial_guess(fwd: "_Forward", names: Sequence[str]) -> np.ndarray:
    """Start the stiffnesses where the measured peaks are: EI scales the bending frequency
    squared, k_zc (approximately) the bounce frequency squared; the level matches the r.m.s."""
    from processing.model.response import find_mode, modes
    from processing.analysis.spectra import find_peak

    theta = np.zeros(len(names) + 1)
    weights = fwd.n_seq / fwd.n_seq.sum()
    pooled = weights @ (fwd.measured / np.maximum(np.median(fwd.measured, axis=1, keepdims=True), 1e-300))
    f = fwd.f_out
    model = VehicleModel(fwd.start, fwd.carbody, fwd.suspension, "rigid")
    ms = modes(model)
    for name, mode in (("EI", "carbody bending"), ("k_zc", "carbody bounce")):
        if name not in names:
            continue
        try:
            f0 = find_mode(ms, mode).frequency_hz
        except AnalysisError:
            continue
        pk = find_peak(f, pooled, (0.75 * f0, 1.33 * f0), 0.15)
        if pk is not None and not pk.at_edge and pk.prominence_db > 2:
            theta[list(names).index(name)] = float(np.clip(2 * math.log(pk.frequency_hz / f0), -0.6, 0.6))
    if "track_level" in names:
        fwd_names = fwd.names
        fwd.names = tuple(names)
        pred = fwd.predict(theta)
        fwd.names = fwd_names
        ratio = float(np.sum(fwd.measured * fwd.n_seq[:, None]) / np.sum(pred * fwd.n_seq[:, None]))
        theta[list(names).index("track_level")] = float(np.clip(math.log(ratio), -2.0, 2.0))
    return theta


# --- sessions -> bins ---------------------------------------------------------------------
def bins_from_analyses(analyses, bin_width_kmh: float = 10.0) -> tuple[list[BinData], np.ndarray, tuple[float, ...], float]:
    """Pool the clean sequences of several analysed sessions into speed bins.

    Returns (bins, frequencies, chain corners, segment length s). The sessions must share the
    frequency grid and the chain's corners (else: one clear error)."""
    f = None
    corners = None
    groups: dict[int, list] = {}
    segment_s = None
    for a in analyses:
        fa = np.asarray(a.frequencies_hz, dtype=float)
        if f is None:
            f = fa
            segment_s = 1.0 / a.config.df_hz
        elif fa.shape != f.shape or not np.allclose(fa, f):
            raise AnalysisError(f"{a.path}: its spectra are on another frequency grid than {analyses[0].path}: fit them separately")
        c = a.chain.corners() if a.chain else ()
        if corners is None:
            corners = c
        elif tuple(c) != tuple(corners):
            raise AnalysisError(f"{a.path}: its measurement chain (corners {c}) differs from {analyses[0].path} ({corners}): "
                                "fit them separately")
        for sq in a.sequences:
            if sq.flags or sq.psd is None or sq.speed_kmh is None or sq.speed_kmh <= 0:
                continue
            groups.setdefault(int(sq.speed_kmh // bin_width_kmh), []).append(sq)
    if f is None or not groups:
        raise AnalysisError("no clean sequence with a known speed in the session(s): nothing to fit")
    bins = []
    for k in sorted(groups):
        seqs = groups[k]
        bins.append(BinData(k * bin_width_kmh, (k + 1) * bin_width_kmh, np.mean([q.psd for q in seqs], axis=0),
                            np.array([q.speed_kmh for q in seqs], dtype=float)))
    return bins, f, tuple(corners or ()), float(segment_s)


def fit_sessions(paths: Sequence[str | Path], *, params: str | Path = "series_21_76", names: Sequence[str] = DEFAULT_FIT,
                 carbody: str = "flexible", suspension: str = "A", overrides=None, band_hz=(0.7, 16.0),
                 min_sequences: int = 2, df_hz: float = 0.05, start_from: str | Path | None = None) -> tuple[FitResult, VehicleParams]:
    """Analyse the sessions (``processing.analysis.session``, with ``df_hz``) and fit the model to them.

    ``df_hz`` 0.05 (one 20-s Hann segment per sequence) rather than the analysis's default 0.1:
    a structural damping of 0.01 at 8.45 Hz has a half-power width of 0.17 Hz, which 10-s
    segments barely resolve; with 20-s segments the damping's error halves (measured on
    simulated runs: 20 % → 13 % worst of ten seeds). ``start_from``: another set (e.g. the
    published ``reference``) whose values of the fitted parameters are the start; the unfitted
    ones stay ``params``'s."""
    from logger.reader import Recording
    from processing.analysis.session import AnalysisConfig, analyse

    names = _check_names(names)
    start = load_params(params, overrides)
    excitation = load_excitation(params)
    if start_from is not None:
        other, other_exc = load_params(start_from), load_excitation(start_from)
        start = start.replace(**{n: getattr(other, n) for n in names if n in PARAM_SECTIONS})
        excitation = dataclasses.replace(excitation, **{n: getattr(other_exc, n) for n in names if n in EXCITATION_FIT_NAMES})
    analyses = []
    for p in paths:
        try:
            rec = Recording(Path(p))
        except AnalysisError:
            raise
        except Exception as exc:  # the reader's own errors: one line
            raise AnalysisError(f"{p}: cannot read the session: {exc}") from None
        analyses.append(analyse(rec, AnalysisConfig(df_hz=df_hz)))
    bins, f, corners, segment_s = bins_from_analyses(analyses)
    result = fit_bins(bins, f, start=start, names=names, carbody=carbody, suspension=suspension, excitation=excitation,
                      corners_hz=corners, segment_s=segment_s, band_hz=band_hz, min_sequences=min_sequences,
                      sessions=[str(p) for p in paths], sequence_s=analyses[0].config.sequence_s)
    result.session_ids = [str(a.session.get("session_id", "")) for a in analyses]
    speeds = np.concatenate([b.speeds_kmh for b in bins])
    result.speed_range_kmh = (float(speeds.min()), float(speeds.max()))
    return result, start


# --- output ---------------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if math.isfinite(v) else '"nan"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v), ensure_ascii=False)


def _ci_text(p: dict, fmt: str) -> str:
    ci = p.get("ci")
    return f"95 % interval {ci[0]:{fmt}} … {ci[1]:{fmt}}" if ci else "no interval (poor fit: residual above the noise floor)"


def write_fit_toml(result: FitResult, start: VehicleParams, path: str | Path) -> Path:
    """A parameter set (like params/*.toml) with the fitted values and a ``[provenance]`` table;
    ``--params FILE``, ``simulation.vehicle_params`` and the report overlay take it."""
    path = Path(path)
    fitted = result.fitted_params(start)
    vals = fitted.as_dict()
    now = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    lines = [
        f"# Fitted by `carbody model fit` on {now} from {len(result.sessions)} session(s), starting set {start.name!r}.",
        f"# Forward model: {FORWARD_MODEL}.",
        "# Values tagged [FITTED] carry their 95 % interval; the others are the starting set's (their own tags there).",
        "",
        "[provenance]",
        f"fitted_at = {_toml_value(now)}",
        f"sessions = {_toml_value(result.sessions)}",
        f"session_ids = {_toml_value(result.session_ids)}",
        f"start_set = {_toml_value(start.name)}",
        f"carbody = {_toml_value(result.carbody)}",
        f"suspension = {_toml_value(result.suspension)}",
        f"residual = {_toml_value(result.residual)}",
        f"band_hz = {_toml_value(list(result.band_hz))}",
        f"chain_corners_hz = {_toml_value(list(result.corners_hz))}",
        f"noise_asd = {_toml_value(result.noise_asd)}",
        f"unidentifiable = {_toml_value([u['name'] for u in result.unidentifiable])}",
        *([f"noise_floor = {_toml_value(result.quality['noise_floor'])}", f"poor_fit = {_toml_value(result.quality['poor_fit'])}",
           f"quality = {_toml_value(result.quality['note'])}"] if result.quality else []),
        f"forward_model = {_toml_value(FORWARD_MODEL)}",
    ]
    for u in result.unidentifiable:
        lines.append(f"# not constrained: {u['name']}: {u['reason']}")
    for name, p in result.parameters.items():
        lines += ["", f"[provenance.parameters.{name}]", f"value = {_toml_value(p['value'])}",
                  *([f"ci = {_toml_value(p['ci'])}"] if p["ci"] is not None else ["# no interval: poor fit (see quality)"]),
                  f"start = {_toml_value(p['start'])}", f"fitted = {_toml_value(p['fitted'])}"]
    for section in dict.fromkeys(PARAM_SECTIONS.values()):
        lines += ["", f"[{section}]"]
        for key, sec in PARAM_SECTIONS.items():
            if sec != section:
                continue
            p = result.parameters.get(key)
            tag = (f"  # [FITTED] {_ci_text(p, '.6g')} (start {p['start']:.6g})" if p and p["fitted"] else "")
            lines.append(f"{key} = {_toml_value(vals[key])}{tag}")
    exc = result.excitation
    lines += ["", "[excitation]"]
    for key, v in exc.as_dict().items():
        p = result.parameters.get(key)
        tag = f"  # [FITTED] {_ci_text(p, '.6g')}" if p and p["fitted"] else ""
        lines.append(f"{key} = {_toml_value(v)}{tag}")
    text = "\n".join(lines) + "\n"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    load_params(path)  # what we wrote must load as a parameter set
    return path


def read_provenance(source: str | Path) -> dict | None:
    """The ``[provenance]`` table of a fitted parameter set (None for a set without one)."""
    import tomllib

    try:
        doc = tomllib.loads(Path(source).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc.get("provenance")


# --- report ------------------------------------------------------------------------------------
def _overlay(params: VehicleParams, excitation: ExcitationModel, label: str, freqs: np.ndarray, bin_speeds_kmh, band_hz,
             speed_range_kmh, corners_hz=(), noise_asd: float = 0.0, segment_s: float = 10.0) -> dict:
    """One model's predictions in the layout of ``processing.report.html.model_overlay`` (so the
    report's figures draw it), computed with the fit's forward model (excitation, chain, window)."""
    from processing.model.response import modes

    model = VehicleModel(params)
    eig: dict[str, float] = {}
    for m in modes(model, fmax_hz=30.0):
        eig.setdefault(m.name.rstrip(" 0123456789"), float(m.frequency_hz))
    fmax = max(float(freqs[-1]) if len(freqs) else 20.0, 1.0)
    f = np.linspace(0.2, min(fmax, 30.0), 300)
    fine = np.arange(0.0125, min(fmax, 30.0) + 1.0, 0.0125)
    K = hann_kernel_matrix(f, fine, segment_s)
    speeds = [v for v in bin_speeds_kmh if v > 0]
    psd_by_bin = {}
    if speeds:
        P = predicted_psd_fine(model, fine, np.array(speeds), 0.0, excitation, corners_hz, noise_asd) @ K.T
        psd_by_bin = {round(v, 3): (P[i], P[i]) for i, v in enumerate(speeds)}
    vmin, vmax = speed_range_kmh
    v = np.linspace(max(vmin, 10.0), max(vmax, vmin + 20.0), 30)
    Pv = predicted_psd_fine(model, fine, v, 0.0, excitation, corners_hz, noise_asd)
    sel = (fine >= band_hz[0]) & (fine <= band_hz[1])
    rms = np.sqrt(np.sum(Pv[:, sel], axis=1) * (fine[1] - fine[0]))

    def peaks(band):
        s = (fine >= band[0]) & (fine <= band[1])
        return [(float(x), float(fine[s][np.argmax(Pv[i, s])])) for i, x in enumerate(v)]

    return {"params": label, "eigen_hz": eig, "psd_f": f, "psd_by_bin": psd_by_bin, "rms_speed_kmh": v, "rms_low": rms,
            "rms_high": rms, "band_hz": tuple(band_hz), "bounce_peak_by_speed": peaks((0.8, 2.5)),
            "bending_peak_by_speed": peaks((6.0, 12.0))}


def fit_report(model_params: str | Path | None, freqs: np.ndarray, bin_speeds_kmh, band_hz, speeds_kmh) -> dict | None:
    """For the report, when ``model_params`` is a fitted set (a TOML with ``[provenance]``):
    the fitted model's overlay beside its starting set's (both through the fit's forward
    model) and the parameter table with intervals. None for any other set."""
    if not model_params or not Path(str(model_params)).is_file():
        return None
    prov = read_provenance(model_params)
    if not prov or "start_set" not in prov:
        return None
    speeds = [s for s in speeds_kmh if s is not None and s > 0]
    rng = (min(speeds), max(speeds)) if speeds else (30.0, 140.0)
    corners = tuple(prov.get("chain_corners_hz", ()))
    noise = float(prov.get("noise_asd", 0.0))
    start_name = prov["start_set"]
    try:
        start = load_params(start_name)
        start_exc = load_excitation(start_name)
    except AnalysisError:
        start = start_exc = None
    fitted = load_params(model_params)
    overlays = [("fitted", f"fitted set {fitted.name}",
                 _overlay(fitted, load_excitation(model_params), f"{fitted.name} (fitted)", freqs, bin_speeds_kmh, band_hz, rng,
                          corners, noise))]
    if start is not None:
        overlays.append(("start", f"starting set {start_name}",
                         _overlay(start, start_exc, f"{start_name} (start)", freqs, bin_speeds_kmh, band_hz, rng, corners, noise)))
    rows = []
    for name, p in (prov.get("parameters") or {}).items():
        ci = (f"{p['ci'][0]:.5g} … {p['ci'][1]:.5g}" if p.get("ci") else "none: poor fit") if p.get("fitted") \
            else "kept at start (not constrained)"
        rows.append([name, f"{p.get('start', float('nan')):.5g}", f"{p.get('value', float('nan')):.5g}", ci,
                     "yes" if p.get("fitted") else "no"])
    note = (f"fitted {prov.get('fitted_at', '?')} from {len(prov.get('sessions', []))} session(s) "
            f"({', '.join(map(str, prov.get('sessions', [])))}); residual {float(prov.get('residual', float('nan'))):.3f}; "
            f"not constrained: {', '.join(prov.get('unidentifiable', [])) or 'none'}; forward model: {prov.get('forward_model', '')}")
    return {"overlays": overlays, "header": ["parameter", "start", "fitted", "95 % interval", "fitted?"], "rows": rows, "note": note}
