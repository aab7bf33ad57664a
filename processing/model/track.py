"""Vertical track irregularity (longitudinal level): PSDs and random profiles in space.

Spectra (ORE B176; the FRA track classes), one-sided in Ω ≥ 0, Ω in rad/m, S in m²/(rad/m):

- ORE B176 (ERRI): ``S(Ω) = A Ω_c² / ((Ω² + Ω_r²)(Ω² + Ω_c²))``, low level A = 4.032·10⁻⁷ m·rad,
  high level A = 1.080·10⁻⁶ m·rad, Ω_c = 0.8246, Ω_r = 0.0206 rad/m.
- FRA classes 1–6: ``S(Ω) = 0.25 A_v Ω_c² / (Ω² (Ω² + Ω_c²))``, A_v in cm²·rad/m.

At speed V the temporal PSD per hertz is ``G_f(f) = 2π S(2πf/V) / V`` (m²/Hz).

:class:`TrackProfile` draws a seeded random profile η(s) with exactly that spectrum, generated
lazily in chunks of distance by the exact discretisation of a shaping filter (so a 225-km route
never needs to exist in memory, and chunk boundaries are seamless).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "TRACK_SPECTRA",
    "TrackSpectrum",
    "track_spectrum",
    "spatial_psd",
    "temporal_psd_per_hz",
    "TrackProfile",
]

# FRA class coefficients A_v in cm²·rad/m (classes 1..6), the FRA track-class PSD.
_FRA_AV_CM2 = (1.2107, 1.0181, 0.6816, 0.5376, 0.2095, 0.0339)
_FRA_OMEGA_C = 0.8245
_ORE_OMEGA_C = 0.8246
_ORE_OMEGA_R = 0.0206


@dataclass(frozen=True)
class TrackSpectrum:
    """Rational spatial PSD ``S(Ω) = gain·Ω_c² / ((Ω² + Ω_r²)(Ω² + Ω_c²))`` in m²/(rad/m).

    ``omega_r = 0`` is the FRA form (Ω⁻⁴ … Ω⁻² at long wavelengths). ``gain`` is A for ORE and
    0.25·A_v (in m²·rad/m) for FRA.
    """

    name: str
    gain: float
    omega_c: float
    omega_r: float
    source: str

    def psd(self, omega: np.ndarray) -> np.ndarray:
        omega = np.asarray(omega, dtype=float)
        with np.errstate(divide="ignore"):
            return self.gain * self.omega_c**2 / ((omega**2 + self.omega_r**2) * (omega**2 + self.omega_c**2))


def _build_spectra() -> dict[str, TrackSpectrum]:
    out = {
        "ORE_B176_low": TrackSpectrum("ORE_B176_low", 4.032e-7, _ORE_OMEGA_C, _ORE_OMEGA_R, "ORE B176 low level"),
        "ORE_B176_high": TrackSpectrum("ORE_B176_high", 1.080e-6, _ORE_OMEGA_C, _ORE_OMEGA_R, "ORE B176 high level"),
    }
    for k, av in enumerate(_FRA_AV_CM2, start=1):
        out[f"FRA_{k}"] = TrackSpectrum(f"FRA_{k}", 0.25 * av * 1e-4, _FRA_OMEGA_C, 0.0, f"FRA class {k}")
    return out


TRACK_SPECTRA: dict[str, TrackSpectrum] = _build_spectra()


def track_spectrum(name: str) -> TrackSpectrum:
    """Look up a spectrum by name: ``ORE_B176_low``, ``ORE_B176_high``, ``FRA_1`` … ``FRA_6``."""
    try:
        return TRACK_SPECTRA[name]
    except KeyError:
        raise ValueError(f"unknown track spectrum {name!r}; known: {', '.join(TRACK_SPECTRA)}") from None


def spatial_psd(omega: np.ndarray, name: str) -> np.ndarray:
    """One-sided spatial PSD S(Ω) in m²/(rad/m), Ω in rad/m."""
    return track_spectrum(name).psd(omega)


def temporal_psd_per_hz(f: np.ndarray, speed_mps: float | np.ndarray, name: str) -> np.ndarray:
    """One-sided temporal PSD per hertz G_f(f) = 2π S(2πf/V)/V in m²/Hz at speed V (m/s > 0).

    ``f`` and ``speed_mps`` broadcast against each other.
    """
    v = np.asarray(speed_mps, dtype=float)
    if np.any(~np.isfinite(v)) or np.any(v <= 0):
        raise ValueError("a track PSD in time needs a speed > 0")
    f = np.asarray(f, dtype=float)
    return 2 * np.pi * spatial_psd(2 * np.pi * f / v, name) / v


class TrackProfile:
    """Seeded random vertical profile η(s) (m) with one-sided spatial PSD ``spectrum``.

    The profile is white noise through the shaping filter ``H(p) = Ω_c/((p + Ω_r)(p + Ω_c))``
    (``|H|²·gain = S``), discretised exactly on a grid of step ``dx_m`` (Van Loan), so the
    covariance at grid points is exact and chunks join without seams. For the FRA form
    (Ω_r = 0, a random walk at very long wavelengths) ``omega_r_floor`` (default 0.002 rad/m,
    wavelengths > 3 km, below 0.003 Hz at 30 m/s) keeps the variance finite; it changes nothing
    a vehicle feels.

    ``elevation(s)`` interpolates linearly between grid points. Distances must not go back more
    than ``keep_behind_m`` behind the largest distance requested so far (the train does not
    reverse); older chunks are dropped.
    """

    def __init__(
        self,
        spectrum: str | TrackSpectrum = "ORE_B176_low",
        *,
        seed: int = 1,
        dx_m: float = 0.05,
        chunk_m: float = 500.0,
        start_m: float = -100.0,
        keep_behind_m: float = 200.0,
        omega_r_floor: float = 0.002,
    ) -> None:
        self.spectrum = track_spectrum(spectrum) if isinstance(spectrum, str) else spectrum
        if dx_m <= 0 or chunk_m < 10 * dx_m:
            raise ValueError("profile step must be > 0 and the chunk at least 10 steps")
        self.dx_m = float(dx_m)
        self._n_chunk = int(round(chunk_m / dx_m))
        self._keep_behind = float(keep_behind_m)
        self._rng = np.random.default_rng(seed)
        om_r = max(self.spectrum.omega_r, omega_r_floor)
        om_c = self.spectrum.omega_c
        self._omega_r = om_r
        # x' = A x + B w, η = Cx; H(p) = Ω_c / ((p + Ω_r)(p + Ω_c)).
        a = np.array([[0.0, 1.0], [-om_r * om_c, -(om_r + om_c)]])
        b = np.array([[0.0], [om_c]])
        self._c = np.array([1.0, 0.0])
        # White noise intensity q (E[w(s)w(s')] = q δ(s − s')) giving the one-sided PSD
        # gain·|H|²: two-sided density gain/2 per rad/m, R(0) = ∫ over ±Ω, q = 2π·gain/2.
        q = math.pi * self.spectrum.gain
        n = 2
        vl = np.zeros((2 * n, 2 * n))
        vl[:n, :n] = -a
        vl[:n, n:] = q * (b @ b.T)
        vl[n:, n:] = a.T
        import scipy.linalg  # lazily: the CLI builds its parser from this module's names

        e = scipy.linalg.expm(vl * self.dx_m)
        self._phi = e[n:, n:].T
        qd = self._phi @ e[:n, n:]
        self._chol = np.linalg.cholesky(0.5 * (qd + qd.T) + 1e-300 * np.eye(n))
        p_inf = scipy.linalg.solve_continuous_lyapunov(a, -q * (b @ b.T))
        self._state = np.linalg.cholesky(p_inf) @ self._rng.standard_normal(n)
        self._s0 = float(start_m)  # distance of self._values[0]
        self._values = np.empty(0)
        self._extend_to(self._s0)

    @property
    def variance_m2(self) -> float:
        """Variance of η implied by the (floored) shaping filter."""
        om_r, om_c = self._omega_r, self.spectrum.omega_c
        return self.spectrum.gain * om_c * math.pi / (2 * om_r * (om_r + om_c))

    def _generate(self, n: int) -> np.ndarray:
        w = self._rng.standard_normal((n, 2)) @ self._chol.T
        out = np.empty(n)
        # x[k+1] = Φ x[k] + w[k] in Φ's eigenbasis: two first-order recursions, one lfilter
        # call each (no Python loop per grid point).
        lam, vec = np.linalg.eig(self._phi)
        vinv = np.linalg.inv(vec)
        wm = w @ vinv.T  # noise in modal coordinates
        z0 = vinv @ self._state
        states = np.empty((n, 2), dtype=complex)
        for i in range(2):
            y, _ = _lfilter([1.0], [1.0, -lam[i]], wm[:, i], zi=[lam[i] * z0[i]])
            states[:, i] = y
        x = (states @ vec.T).real
        out[:] = x @ self._c
        self._state = x[-1]
        return out

    def _extend_to(self, s_max: float) -> None:
        while self._s0 + (self._values.size - 1) * self.dx_m < s_max + self.dx_m:
            self._values = np.concatenate([self._values, self._generate(self._n_chunk)])

    def _drop_before(self, s_min: float) -> None:
        k = int((s_min - self._s0) // self.dx_m) - 1
        if k > self._n_chunk:
            self._values = self._values[k:]
            self._s0 += k * self.dx_m

    def elevation(self, s_m: np.ndarray) -> np.ndarray:
        """η(s) in metres at distances ``s_m`` (any shape), linear between grid points."""
        s = np.asarray(s_m, dtype=float)
        if s.size == 0:
            return np.zeros_like(s)
        lo, hi = float(np.min(s)), float(np.max(s))
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError("distance must be finite")
        if lo < self._s0:
            raise ValueError(f"track profile requested at {lo:.2f} m, before the retained start {self._s0:.2f} m")
        self._extend_to(hi)
        pos = (s - self._s0) / self.dx_m
        i = np.minimum(pos.astype(np.int64), self._values.size - 2)
        frac = pos - i
        out = self._values[i] * (1.0 - frac) + self._values[i + 1] * frac
        self._drop_before(hi - self._keep_behind)
        return out


def _lfilter(b, a, x, zi):
    import scipy.signal  # lazily, as above

    return scipy.signal.lfilter(b, a, x, zi=zi)


# --- Realistic excitation: position-indexed profiles, the incoherent component, contact filter ---

def incoherent_spectrum(spectrum: str | TrackSpectrum, ratio: float, wavelength_m: float) -> TrackSpectrum:
    """Spectrum of the part of the irregularity that each wheelset sees on its own.

    ``S_ε(Ω) = ratio · gain · Ω_c² / ((Ω² + Ω_κ²)(Ω² + Ω_c²))`` with Ω_κ = 2π/``wavelength_m``:
    the track spectrum's own shape at short wavelengths, flattened below Ω_κ. The coherence
    between two wheelsets' inputs is then γ²(Ω) = S/(S + S_ε) = 1/(1 + κ(Ω)),
    κ(Ω) = ratio·(Ω² + Ω_r²)/(Ω² + Ω_κ²): 1 at long wavelengths (every wheel follows the same
    track geometry), 1/(1 + ratio) well below ``wavelength_m`` (each wheelset runs on its own
    line across the rail heads and the two rails differ: the coherence of the rails' vertical
    irregularity falls with wavenumber, Ammon, *Modellbildung und Systementwicklung in der
    Fahrzeugdynamik*, Teubner 1997, ch. 3 — form from there, numbers [GUESS]).
    """
    base = track_spectrum(spectrum) if isinstance(spectrum, str) else spectrum
    if not (math.isfinite(ratio) and ratio >= 0):
        raise ValueError(f"incoherent ratio must be >= 0, got {ratio!r}")
    if not (math.isfinite(wavelength_m) and wavelength_m > 0):
        raise ValueError(f"incoherence wavelength must be > 0 m, got {wavelength_m!r}")
    return TrackSpectrum(f"{base.name}_incoherent", base.gain * ratio, base.omega_c, 2 * math.pi / wavelength_m,
                         f"incoherent part of {base.name}: ratio {ratio:g}, below {wavelength_m:g} m")


def scaled_spectrum(spectrum: str | TrackSpectrum, level: float) -> TrackSpectrum:
    """The spectrum with its gain multiplied by ``level`` (a track-quality scale, > 0)."""
    base = track_spectrum(spectrum) if isinstance(spectrum, str) else spectrum
    if not (math.isfinite(level) and level > 0):
        raise ValueError(f"track level must be > 0, got {level!r}")
    if level == 1.0:
        return base
    return TrackSpectrum(base.name, base.gain * level, base.omega_c, base.omega_r, f"{base.source} x {level:g}")


def contact_filter_power(omega: np.ndarray, contact_length_m: float) -> np.ndarray:
    """|H_c(Ω)|² of averaging the irregularity over a contact patch of length ``contact_length_m``
    (the wheel cannot follow wavelengths shorter than its contact patch): sinc²(Ω·l/2).
    At 2l = 12 mm it is −3 dB near 27 mm wavelength, above 1.6 kHz at 160 km/h."""
    if contact_length_m <= 0:
        return np.ones_like(np.asarray(omega, dtype=float))
    x = np.asarray(omega, dtype=float) * contact_length_m / 2
    return np.sinc(x / np.pi) ** 2


def spectrum_psd_per_hz(f: np.ndarray, speed_mps, spectrum: TrackSpectrum) -> np.ndarray:
    """G_f(f) = 2π S(2πf/V)/V of a :class:`TrackSpectrum` object (like :func:`temporal_psd_per_hz`)."""
    v = np.asarray(speed_mps, dtype=float)
    f = np.asarray(f, dtype=float)
    return 2 * np.pi * spectrum.psd(2 * np.pi * f / v) / v


class RouteTrackProfile:
    """A seeded random profile η(p) that is a function of the position p along the route alone.

    Like :class:`TrackProfile` (same shaping filter, exact on a grid of ``dx_m``), but any chunk
    can be drawn in any order: the states at chunk boundaries ("anchors", every ``chunk_m``
    from ``origin_m``) are drawn first as their own Markov chain, and each chunk is a draw
    forward from its start anchor corrected to end on the next one (conditioning a Gaussian
    path on its end point: x_i += P_i Φ^{N−i}ᵀ P_N⁻¹ (x_N − y_N)). So a train running the route
    backwards (the return direction) meets the same track at the same place, and memory stays
    bounded (a few chunks are cached). ``contact_length_m`` > 0 averages the profile over the
    wheel/rail contact patch (exactly, for the piecewise-linear profile, at the grid points).
    """

    def __init__(self, spectrum: str | TrackSpectrum = "ORE_B176_low", *, seed: int | tuple = 1, dx_m: float = 0.05,
                 chunk_m: float = 500.0, origin_m: float = -1000.0, omega_r_floor: float = 0.002,
                 contact_length_m: float = 0.0, cache_chunks: int = 6) -> None:
        import scipy.linalg  # lazily, as in TrackProfile

        self.spectrum = track_spectrum(spectrum) if isinstance(spectrum, str) else spectrum
        if dx_m <= 0 or chunk_m < 10 * dx_m:
            raise ValueError("profile step must be > 0 and the chunk at least 10 steps")
        self.dx_m = float(dx_m)
        self._n = int(round(chunk_m / dx_m))
        self.origin_m = float(origin_m)
        self.contact_length_m = float(contact_length_m)
        self._seed = tuple(seed) if isinstance(seed, tuple) else (int(seed),)
        self._cache: dict[int, np.ndarray] = {}
        self._cache_max = int(cache_chunks)
        om_r = max(self.spectrum.omega_r, omega_r_floor)
        om_c = self.spectrum.omega_c
        a = np.array([[0.0, 1.0], [-om_r * om_c, -(om_r + om_c)]])
        b = np.array([[0.0], [om_c]])
        q = math.pi * self.spectrum.gain
        n = 2
        vl = np.zeros((2 * n, 2 * n))
        vl[:n, :n] = -a
        vl[:n, n:] = q * (b @ b.T)
        vl[n:, n:] = a.T
        e = scipy.linalg.expm(vl * self.dx_m)
        phi = e[n:, n:].T
        qd = phi @ e[:n, n:]
        qd = 0.5 * (qd + qd.T)
        self._phi = phi
        self._chol = np.linalg.cholesky(qd + 1e-300 * np.eye(n))
        p_inf = scipy.linalg.solve_continuous_lyapunov(a, -q * (b @ b.T))
        lam, vec = np.linalg.eig(phi)
        vinv = np.linalg.inv(vec)
        self._lam, self._vec, self._vinv = lam, vec, vinv
        N = self._n
        # P_i = Σ_{m<i} Φ^m Qd Φ^mᵀ in Φ's eigenbasis (geometric series), i = 0..N
        qm = vinv @ qd @ vinv.T
        ll = lam[:, None] * lam[None, :]
        i = np.arange(N + 1)
        pm = qm[None] * (1 - ll[None] ** i[:, None, None]) / (1 - ll)[None]
        P = np.einsum("ab,ibc,dc->iad", vec, pm, vec).real  # (N+1, 2, 2)
        phi_n = np.linalg.matrix_power(phi, N)
        self._phi_n = phi_n
        qn = 0.5 * (P[N] + P[N].T)
        self._chol_n = np.linalg.cholesky(qn + 1e-300 * np.eye(n))
        # Φ^{N−i}ᵀ = V⁻ᵀ Λ^{N−i} Vᵀ; row c·P_i·Φ^{N−i}ᵀ·P_N⁻¹ (c = [1, 0]) for every i.
        pw = lam[None, :] ** (N - i)[:, None]  # (N+1, 2)
        phit = np.einsum("ab,ia,ca->ibc", vinv, pw, vec).real  # Φ^{N−i}ᵀ, (N+1, 2, 2)
        g = np.einsum("ib,ibc->ic", P[:, 0, :], phit) @ np.linalg.inv(qn)  # (N+1, 2)
        self._gain = g
        self._p_inf_chol = np.linalg.cholesky(p_inf)
        self._anchors: list[np.ndarray] = []
        self._anchor_rng = np.random.default_rng((*self._seed, 0xA2C4))

    @property
    def chunk_m(self) -> float:
        return self._n * self.dx_m

    def _anchor(self, k: int) -> np.ndarray:
        while len(self._anchors) <= k:
            if not self._anchors:
                self._anchors.append(self._p_inf_chol @ self._anchor_rng.standard_normal(2))
            else:
                x = self._phi_n @ self._anchors[-1] + self._chol_n @ self._anchor_rng.standard_normal(2)
                self._anchors.append(x)
        return self._anchors[k]

    def _chunk(self, k: int) -> np.ndarray:
        got = self._cache.get(k)
        if got is not None:
            return got
        x0, x1 = self._anchor(k), self._anchor(k + 1)
        N = self._n
        rng = np.random.default_rng((*self._seed, k))
        w = rng.standard_normal((N, 2)) @ self._chol.T
        wm = w @ self._vinv.T
        z0 = self._vinv @ x0
        states = np.empty((N + 1, 2), dtype=complex)
        states[0] = z0
        for j in range(2):
            y, _ = _lfilter([1.0], [1.0, -self._lam[j]], wm[:, j], zi=[self._lam[j] * z0[j]])
            states[1:, j] = y
        x = (states @ self._vec.T).real  # (N+1, 2): forward draw from x0
        eta = x[:, 0] + self._gain @ (x1 - x[-1])
        eta[-1] = x1[0]
        if self.contact_length_m > 0:
            # Mean of the piecewise-linear profile over [p − l/2, p + l/2] at each grid point:
            # η_i + (l/2)/(4 Δx)·(η_{i−1} − 2η_i + η_{i+1}) for l/2 ≤ Δx (the chunk's two end
            # points stay unfiltered: a 3 % change of a second difference once per chunk).
            c = min(self.contact_length_m / 2, self.dx_m) / (4 * self.dx_m)
            eta[1:-1] += c * (eta[:-2] - 2 * eta[1:-1] + eta[2:])
        if len(self._cache) >= self._cache_max:
            self._cache.pop(next(iter(self._cache)))
        self._cache[k] = eta
        return eta

    def _sample(self, p: np.ndarray) -> np.ndarray:
        pos = (p - self.origin_m) / self.dx_m
        if pos.size and float(np.min(pos)) < 0:
            raise ValueError(f"track profile requested at {float(np.min(p)):.2f} m, before its origin {self.origin_m:.2f} m")
        idx = pos.astype(np.int64)
        frac = pos - idx
        chunk = idx // self._n
        local = idx - chunk * self._n
        k0, k1 = int(chunk.min()), int(chunk.max())
        if k0 == k1:  # the usual case: one block of samples lies in one chunk
            c = self._chunk(k0)
            return c[local] * (1.0 - frac) + c[local + 1] * frac
        out = np.empty(p.shape)
        for k in range(k0, k1 + 1):
            sel = chunk == k
            if not sel.any():
                continue
            c = self._chunk(int(k))
            out[sel] = c[local[sel]] * (1.0 - frac[sel]) + c[local[sel] + 1] * frac[sel]
        return out

    def elevation(self, p_m: np.ndarray) -> np.ndarray:
        """η at route positions ``p_m`` (any shape, any order), metres."""
        p = np.asarray(p_m, dtype=float)
        if p.size == 0:
            return np.zeros_like(p)
        if not np.all(np.isfinite(p)):
            raise ValueError("position must be finite")
        return self._sample(p)
