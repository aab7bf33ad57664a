"""Time-domain simulation of the vehicle model: simulated carbody acceleration for the logger.

:class:`ModelWaveform` implements ``logger.sources.AccelWaveform``. The vehicle ODE is in time,
``M ẍ + C ẋ + K x = K_η η(t) + C_η η̇(t)``, and the inputs are the irregularity under each
wheelset at its own position, ``η_j(t) = η(s(t) − d_j)`` with d_j = 0, 2a_b, 2a_c, 2(a_c + a_b)
behind the leading wheelset. Speed therefore enters only through where the track profile is
sampled: geometric filtering and speed dependence come out of the physics, any speed profile
works (stations, standstill at 0 m/s), and the discrete system is built once per sample rate.

Numerics: the input derivative is removed by the state change ``v = ẋ − M⁻¹C_η η``; the
system is discretised with a first-order hold (``scipy.signal.cont2discrete``, exact for
inputs linear between samples), diagonalised, and each of the 2n first-order complex modal
recursions runs as one ``scipy.signal.lfilter`` call per block with its state carried across
blocks — no Python loop per sample, and first-order recursions stay accurate even at 50 kS/s
where the poles sit very close to 1. The first block starts from the static equilibrium of
its first input (no start-up transient).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.signal

from processing import AnalysisError
from processing.model.matrices import VehicleModel
from processing.model.params import VehicleParams, load_params
from processing.model.response import find_mode, modes, response_peak_hz
from processing.model.track import RouteTrackProfile, TrackProfile, incoherent_spectrum, scaled_spectrum, track_spectrum

log = logging.getLogger(__name__)

__all__ = ["ModelWaveform", "discrete_modal_system"]

_BOUNCE_BAND_HZ = (0.8, 2.5)
_BENDING_BAND_HZ = (6.0, 12.0)


def discrete_modal_system(model: VehicleModel, points_m: Sequence[float], sample_rate_hz: float):
    """Discrete modal form of the model from wheelset irregularities (4) to the carbody
    acceleration at ``points_m``: returns (lam, b_modal, c_modal, d) with
    ``z[k+1] = lam·z[k] + b_modal @ u[k]``, ``y[k] = Re(c_modal @ z[k]) + d @ u[k]``."""
    M, C, K, Ke, Ce = model.M, model.C, model.K, model.K_input, model.C_input
    n = model.n_dof
    minv = np.linalg.inv(M)
    b0 = minv @ Ce  # ẋ = v + b0 η
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -minv @ K
    A[n:, n:] = -minv @ C
    B = np.vstack([b0, minv @ (Ke - C @ b0)])
    rows = model.output_rows(points_m)
    # a = r ẍ = r(v̇ + b0 η̇); r b0 = 0 because the carbody carries no damper to the track.
    if np.max(np.abs(rows @ b0)) > 1e-12:
        raise AnalysisError("internal: carbody acceleration would depend on the irregularity's rate")
    Cy = rows @ A[n:, :]
    Cy = np.hstack([Cy[:, :n], Cy[:, n:]])
    Dy = rows @ B[n:, :]
    dt = 1.0 / sample_rate_hz
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, Cy, Dy), dt, method="foh")
    lam, V = np.linalg.eig(Ad)
    Vinv = np.linalg.inv(V)
    # A defective (non-diagonalisable) system would make the modal form wrong: refuse it
    # rather than simulate garbage. Physical suspensions (distinct or symmetric-pair modes) pass.
    err = np.linalg.norm((V * lam) @ Vinv - Ad) / np.linalg.norm(Ad)
    if not err < 1e-8:
        raise AnalysisError(f"the model cannot be simulated in modal form (reconstruction error {err:.1e}); change the damping slightly")
    return lam, Vinv @ Bd, Cd @ V, Dd


class ModelWaveform:
    """Simulated vertical carbody acceleration (m/s²) from the vehicle model over a random track.

    ``params``: a :class:`VehicleParams`, a built-in set name (``"series_21_76"``,
    ``"reference"``) or a TOML path. ``points``: positions x (m from the carbody centre,
    positive forward), one channel each. ``track``: a spectrum name of
    :mod:`processing.model.track`. ``noise_asd``: white sensor noise floor in (m/s²)/√Hz (seeded;
    0 disables it). ``track_seed`` defaults to ``seed``.
    """

    #: The samples do not depend on how the caller cuts them into blocks (tested), so a
    #: source may ask for several blocks at once.
    block_size_invariant = True

    def __init__(
        self,
        params: VehicleParams | str | Path = "series_21_76",
        sample_rate_hz: float = 2000.0,
        *,
        seed: int = 1,
        track: str = "ORE_B176_low",
        points: Sequence[float] = (0.0,),
        carbody: str = "flexible",
        suspension: str = "A",
        track_model: str = "rigid",
        noise_asd: float = 1.0e-4,
        profile_step_m: float = 0.05,
        peak_speed_kmh: float = 100.0,
        bars: str = "none",
        bar_params=None,
        track_level: float = 1.0,
        incoherent_ratio: float = 0.0,
        incoherent_wavelength_m: float = 10.0,
        contact_length_m: float = 0.0,
        direction: str = "outbound",
        route_length_m: float = 0.0,
        forward_profile: bool = False,
    ) -> None:
        if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
            raise AnalysisError(f"sample rate must be > 0, got {sample_rate_hz!r}")
        if not (math.isfinite(noise_asd) and noise_asd >= 0):
            raise AnalysisError(f"noise_asd must be >= 0, got {noise_asd!r}")
        self.params = params if isinstance(params, VehicleParams) else load_params(params)
        self.model = VehicleModel(self.params, carbody, suspension, track_model, bars, "dynamic", bar_params)  # bars: issue 15
        self.points = tuple(float(x) for x in points)
        if not self.points:
            raise AnalysisError("at least one point along the carbody is needed")
        self.model.output_rows(self.points)  # validates the points
        self.sample_rate_hz = float(sample_rate_hz)
        try:
            self.track_name = track_spectrum(track).name
        except ValueError as exc:
            raise AnalysisError(str(exc)) from None
        self.seed = int(seed)
        self.noise_asd = float(noise_asd)
        try:
            self.track_spectrum = scaled_spectrum(self.track_name, float(track_level))
            self.incoherent_spectrum = incoherent_spectrum(self.track_spectrum, float(incoherent_ratio), float(incoherent_wavelength_m))
        except ValueError as exc:
            raise AnalysisError(str(exc)) from None
        if not (math.isfinite(contact_length_m) and 0 <= contact_length_m < 1.0):
            raise AnalysisError(f"contact length must be in [0, 1) m, got {contact_length_m!r}")
        self.track_level = float(track_level)
        self.incoherent_ratio = float(incoherent_ratio)
        self.incoherent_wavelength_m = float(incoherent_wavelength_m)
        self.contact_length_m = float(contact_length_m)
        # forward_profile: the earlier simulator's TrackProfile, drawn forward from the first
        # distance (outbound only; the idealised train uses it, so its runs stay as they were)
        self.forward_profile = bool(forward_profile)
        self.set_route(route_length_m, direction)
        self.n_channels = len(self.points)
        self._offsets = self.model.wheelset_offsets_m
        self._lam, bm, cm, self._d = discrete_modal_system(self.model, self.points, self.sample_rate_hz)
        # Real and imaginary parts kept apart: mixed complex @ real products are ~100x slower
        # than two real ones.
        self._bm_re, self._bm_im = np.ascontiguousarray(bm.real), np.ascontiguousarray(bm.imag)
        self._cm_re, self._cm_im = np.ascontiguousarray(cm.real), np.ascontiguousarray(cm.imag)
        self._zi: np.ndarray | None = None  # modal state at the next block's first sample
        self._profile_step = float(profile_step_m)
        self._profile: Any = None  # the coherent track profile (RouteTrackProfile), built on first use
        self._incoherent: list[RouteTrackProfile] = []
        self._noise_rng = np.random.default_rng([self.seed, 0x5E15])
        self._peak_speed_kmh = float(peak_speed_kmh)
        self._mode_list = modes(self.model)
        self._description: dict[str, str] | None = None
        log.debug("ModelWaveform %s, %s, %g S/s, points %s", self.params.name, self.track_name, self.sample_rate_hz, self.points)

    # --- AccelWaveform -----------------------------------------------------------------
    def next_block(self, t_s: np.ndarray, speed_mps: np.ndarray, distance_m: np.ndarray) -> np.ndarray:
        s = np.asarray(distance_m, dtype=float)
        n = s.size
        if n == 0:
            return np.zeros((self.n_channels, 0))
        if self._profile is None:
            if self.forward_profile:
                start = float(np.min(s)) - float(self._offsets[-1]) - 10.0
                self._profile = TrackProfile(self.track_spectrum, seed=self.seed, dx_m=self._profile_step, start_m=start)
            else:
                self._build_profiles()
        # Wheelset j is d_j behind the leading one. Outbound it is at route position s − d_j;
        # on the return the train runs from the route's end back, so at L − s + d_j: the same
        # track at the same place whichever way the train goes.
        if self.direction == "return":
            pos = (self.route_length_m - s)[None, :] + self._offsets[:, None]
        else:
            pos = s[None, :] - self._offsets[:, None]
        u = self._profile.elevation(pos)  # (4, n): the coherent part η(p_j)
        for j, prof in enumerate(self._incoherent):
            u[j] += prof.elevation(pos[j])  # each wheelset's own short-wavelength part
        w = np.empty((self._lam.size, n), dtype=complex)  # modal inputs
        w.real = self._bm_re @ u
        w.imag = self._bm_im @ u
        if self._zi is None:
            # static equilibrium of the first input: z = b u0 / (1 − λ)
            self._zi = w[:, 0] / (1.0 - self._lam)
        z = np.empty((self._lam.size, n), dtype=complex)
        zi_next = np.empty_like(self._zi)
        for i, lam in enumerate(self._lam):
            # z[k] = λ z[k−1] + w[k−1]; the first output sample is the carried state.
            zi_i = self._zi[i]
            if n > 1:
                y, zf = scipy.signal.lfilter([1.0], [1.0, -lam], w[i, :-1], zi=[lam * zi_i])
                z[i, 0] = zi_i
                z[i, 1:] = y
                zi_next[i] = lam * y[-1] + w[i, -1]
            else:
                z[i, 0] = zi_i
                zi_next[i] = lam * zi_i + w[i, 0]
        self._zi = zi_next
        acc = self._cm_re @ z.real - self._cm_im @ z.imag + self._d @ u
        if self.noise_asd > 0:
            sigma = self.noise_asd * math.sqrt(self.sample_rate_hz / 2.0)
            acc += sigma * self._noise_rng.standard_normal(acc.shape)
        return acc

    def set_route(self, length_m: float, direction: str) -> None:
        """Where the train runs: ``direction`` "outbound" (distance = route position) or
        "return" (route position = ``length_m`` − distance). Called by the simulated train
        before the first block."""
        if direction not in ("outbound", "return"):
            raise AnalysisError(f"direction must be outbound or return, got {direction!r}")
        if direction == "return" and not (math.isfinite(length_m) and length_m > 0):
            raise AnalysisError("the return direction needs the route length")
        self.direction = direction
        self.route_length_m = float(length_m) if math.isfinite(length_m) else 0.0
        self._description = None

    def _build_profiles(self) -> None:
        origin = -1000.0  # route positions before the first station (the train's length and more)
        self._profile = RouteTrackProfile(self.track_spectrum, seed=self.seed, dx_m=self._profile_step, origin_m=origin,
                                          contact_length_m=self.contact_length_m)
        if self.incoherent_ratio > 0:
            self._incoherent = [RouteTrackProfile(self.incoherent_spectrum, seed=(self.seed, 0x1C0 + j), dx_m=self._profile_step,
                                                  origin_m=origin, contact_length_m=self.contact_length_m) for j in range(4)]

    def describe(self) -> Mapping[str, str]:
        if self._description is None:
            self._description = self._build_description()
        return dict(self._description)

    # --- helpers -------------------------------------------------------------------------
    def predicted_peak_hz(self, which: str, speed_kmh: float, point_m: float | None = None) -> float:
        """Frequency of the maximum of the predicted acceleration PSD near the bounce
        (0.8–2.5 Hz) or bending (6–12 Hz) mode at ``speed_kmh`` — what a spectrum of this
        simulation shows at that speed (it moves with speed by geometric filtering)."""
        band = {"bounce": _BOUNCE_BAND_HZ, "bending": _BENDING_BAND_HZ}.get(which)
        if band is None:
            raise AnalysisError(f"unknown mode {which!r}; choose bounce or bending")
        if not speed_kmh > 0:
            raise AnalysisError("speed must be > 0 km/h for a predicted spectrum peak")
        x = self.points[0] if point_m is None else float(point_m)
        return response_peak_hz(self.model, band, speed_kmh / 3.6, x, track=self.track_name)

    def _build_description(self) -> dict[str, str]:
        bounce = find_mode(self._mode_list, "carbody bounce")
        d = {
            "model": f"vertical {self.model.carbody} carbody, suspension {self.model.suspension}, {self.model.track} track",
            "params": self.params.name,
            "track": self.track_name,
            "seed": str(self.seed),
            "sample_rate_hz": f"{self.sample_rate_hz:g}",
            "points_m": ",".join(f"{x:g}" for x in self.points),
            "noise_asd_mps2_per_rthz": f"{self.noise_asd:g}",
            "track_level": f"{self.track_level:g}",
            "incoherent_ratio": f"{self.incoherent_ratio:g}",
            "incoherent_wavelength_m": f"{self.incoherent_wavelength_m:g}",
            "contact_length_m": f"{self.contact_length_m:g}",
            "travel_direction": self.direction,
            "route_length_m": f"{self.route_length_m:.1f}",
            "excitation": "coherent track profile at each wheelset's route position plus an independent "
            "short-wavelength part per wheelset (incoherent_ratio, incoherent_wavelength_m), averaged over the contact patch",
            "frequency_definition": "bounce_hz/bending_hz: natural frequencies |lambda|/2pi of the coupled damped model; "
            "*_peak_hz: maximum of the predicted acceleration PSD at the first point at peak_speed_kmh",
            "bounce_hz": f"{bounce.frequency_hz:.4f}",
            "bounce_damping_ratio": f"{bounce.damping_ratio:.4f}",
            "peak_speed_kmh": f"{self._peak_speed_kmh:g}",
            "bounce_peak_hz": f"{self.predicted_peak_hz('bounce', self._peak_speed_kmh):.3f}",
        }
        if self.model.flexible:
            bending = find_mode(self._mode_list, "carbody bending")
            d["bending_hz"] = f"{bending.frequency_hz:.4f}"
            d["bending_damping_ratio"] = f"{bending.damping_ratio:.4f}"
            d["bending_peak_hz"] = f"{self.predicted_peak_hz('bending', self._peak_speed_kmh):.3f}"
            speeds = (40, 60, 80, 100, 120, 140, 160)
            d["bending_peak_hz_by_kmh"] = ",".join(f"{v}:{self.predicted_peak_hz('bending', v):.2f}" for v in speeds)
            d["bounce_peak_hz_by_kmh"] = ",".join(f"{v}:{self.predicted_peak_hz('bounce', v):.2f}" for v in speeds)
        d["modes_hz"] = ",".join(f"{m.name}:{m.frequency_hz:.3f}" for m in self._mode_list)
        return d


def waveform_from_config(cfg) -> ModelWaveform:
    """The simulated train's vehicle-model waveform from a ``logger.config.RecordingConfig``:
    the ``[simulation]`` section, with the vehicle set's ``[excitation]`` where the section
    leaves a value to it (negative numbers, empty track name). The sensor noise floor is the
    simulated chain's (``logger.simulate``), so the waveform itself has none."""
    from processing.model.excitation import load_excitation

    sim = cfg.simulation
    exc = load_excitation(sim.vehicle_params)

    def pick(value, default):
        return default if value is None or value < 0 else value

    if not sim.realistic:  # the idealised train: one coherent profile under every wheelset
        return ModelWaveform(sim.vehicle_params, cfg.daq.sample_rate_hz, seed=sim.seed, track=sim.track or exc.track,
                             track_level=pick(sim.track_level, exc.track_level), incoherent_ratio=0.0, contact_length_m=0.0,
                             noise_asd=1e-4, forward_profile=True)
    return ModelWaveform(
        sim.vehicle_params, cfg.daq.sample_rate_hz, seed=sim.seed, track=sim.track or exc.track,
        track_level=pick(sim.track_level, exc.track_level), incoherent_ratio=pick(sim.incoherent_ratio, exc.incoherent_ratio),
        incoherent_wavelength_m=pick(sim.incoherent_wavelength_m, exc.incoherent_wavelength_m),
        contact_length_m=pick(sim.contact_length_m, exc.contact_length_m), noise_asd=0.0, direction="outbound")
