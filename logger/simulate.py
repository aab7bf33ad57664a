"""The simulated train: acceleration and GPS from one speed profile, no hardware needed.

:class:`SimulatedTrain` is at once the acceleration source and the GPS source of a recording
(both protocols of ``logger.sources``), so that the two streams share one timeline. Paced, it
delivers items at wall-clock pace; ``fast``, as quickly as the writer takes them, with simulated
timestamps (the recorder then runs on :meth:`SimulatedTrain.clock`).

The waveform comes from outside (``AccelWaveform``): by default :class:`TwoResonanceWaveform`,
a simple shaping; ``processing`` passes the vehicle model's time-domain simulation instead
(logger never imports processing).
"""

from __future__ import annotations

import calendar
import dataclasses
import logging
import math
import threading
import time
from typing import Mapping

import numpy as np
from scipy import signal

from gps.events import SourceEvent
from gps.nmea import LineFramer, RawLine
from gps.route import SpeedProfile
from gps.simulated import NmeaSimulator

from . import ConfigError
from .config import RecordingConfig
from .sources import (AccelBlock, AccelWaveform, BlockDropper, ChannelDescriptor, Sink, SourceLifecycle, ni9233_scaling,
                      scaling_fields)

log = logging.getLogger(__name__)

SERIAL_BITS_PER_BYTE = 10  # 8N1


def parse_utc(text: str) -> int:
    """ISO-8601 UTC ("2024-06-14T06:30:00Z") to ns since the epoch."""
    try:
        t = time.strptime(text.rstrip("Z"), "%Y-%m-%dT%H:%M:%S")
    except ValueError:
        raise ConfigError(f"simulation.start_utc: {text!r} is not YYYY-MM-DDTHH:MM:SSZ") from None
    return calendar.timegm(t) * 1_000_000_000


class TwoResonanceWaveform:
    """Vertical acceleration shaped by two resonances (bounce, bending) plus sensor noise.

    The foundation's stand-in for the vehicle model: seeded white noise through two resonant
    second-order band-passes, their r.m.s. growing with speed — bounce ∝ V, bending ∝ V^2.5 — so
    that bending takes over near 140 km/h as measured (thesis §8.2.3). The gains are *invented*
    to give r.m.s. of the order of the thesis's figures 8.5–8.6 (0.1–0.3 m/s²), not fitted.
    """

    n_channels = 1

    def __init__(self, sample_rate_hz: float, *, seed: int = 1, bounce_hz: float = 1.75, bending_hz: float = 8.45,
                 bounce_damping: float = 0.12, bending_damping: float = 0.02, noise_rms: float = 2e-4):
        self.fs = float(sample_rate_hz)
        self.bounce_hz, self.bending_hz = bounce_hz, bending_hz
        self.noise_rms = noise_rms
        self._rng = np.random.default_rng(seed)
        self._filters = []
        for f0, zeta in ((bounce_hz, bounce_damping), (bending_hz, bending_damping)):
            w0 = 2 * np.pi * f0
            # Band-pass 2ζω0 s / (s² + 2ζω0 s + ω0²): unit gain at f0, −3 dB bandwidth 2ζf0.
            b, a = signal.bilinear([2 * zeta * w0, 0.0], [1.0, 2 * zeta * w0, w0 * w0], fs=self.fs)
            # Normalise to unit output variance for unit-variance white input.
            _, h = signal.freqz(b, a, worN=1 << 16, fs=self.fs)
            gain = np.sqrt(np.mean(np.abs(h) ** 2))
            self._filters.append((b / gain, a, signal.lfilter_zi(b, a) * 0.0))

    def gains(self, speed_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(speed_mps) * 3.6 / 100.0  # in units of 100 km/h
        return 0.06 * v, 0.035 * v**2.5

    def next_block(self, t_s, speed_mps, distance_m) -> np.ndarray:
        n = len(t_s)
        g_bounce, g_bending = self.gains(speed_mps)
        out = self._rng.standard_normal(n) * self.noise_rms
        for (b, a, zi), g in zip(self._filters, (g_bounce, g_bending)):
            y, zi[:] = signal.lfilter(b, a, self._rng.standard_normal(n), zi=zi)
            out += g * y
        return out[np.newaxis, :]

    def describe(self) -> Mapping[str, str]:
        return {"waveform": "two-resonance shaping", "bounce_hz": repr(self.bounce_hz), "bending_hz": repr(self.bending_hz)}


class SimulatedChain:
    """The simulated measurement chain between the carbody's acceleration and the samples.

    Per channel: the sensor's and module's white noise floor (``simulation.sensor_noise_asd``),
    the IEPE bias step at start that the AC coupling then removes (``iepe_settling_ms2``, a DC
    step at the input from the first sample on, decaying through the high-passes: the NI 9233
    needs seconds to settle after a start, NI 9233 datasheet), the chain's low-frequency roll-off
    (first-order high-passes at the channel's ``ac_coupling_hz`` and ``sensor_highpass_hz``,
    bilinear transform, state carried across blocks) and clipping at the channel's range.
    """

    def __init__(self, cfg: RecordingConfig, n_channels: int, sample_rate_hz: float, sim=None):
        sim = cfg.simulation if sim is None else sim
        self.fs = float(sample_rate_hz)
        chans = cfg.channels[:n_channels]
        self.noise_asd = float(sim.sensor_noise_asd)
        self.offset = float(sim.iepe_settling_ms2)
        self.corners: list[tuple[float, float] | None] = []
        self._filters = []
        for c in chans:
            fcs = (c.ac_coupling_hz, c.sensor_highpass_hz) if sim.chain_rolloff else (0.0, 0.0)
            self.corners.append(fcs if any(fcs) else None)
            stages = []
            for fc in fcs:
                if fc > 0:
                    b, a = signal.bilinear([1.0, 0.0], [1.0, 2 * np.pi * fc], fs=self.fs)
                    stages.append([b, a, np.zeros(1)])
            self._filters.append(stages)
        # ±range: the channel's, or (0 = derived) the NI 9233's ±5 V ÷ sensitivity, as on the real module
        self.range_ms2 = (np.array([c.range_ms2 if c.range_ms2 > 0 else 5000.0 / c.sensitivity_mv_per_ms2 for c in chans])[:, None]
                          if chans else np.zeros((0, 1)))
        self._rng = np.random.default_rng((sim.seed, 0xC4A1))
        self._started = False
        self.settling_s = self._settling_time()

    def _settling_time(self) -> float:
        """Time until the start-up step has decayed under the noise floor (or 1 mm/s²)."""
        if self.offset <= 0 or not any(self._filters):
            return 0.0
        threshold = max(1e-3, 3 * self.noise_asd * math.sqrt(self.fs / 2))
        worst = 0.0
        for stages in self._filters:
            if not stages:
                continue
            n = int(120 * self.fs)
            y = np.full(n, self.offset)
            for b, a, _ in stages:
                y = signal.lfilter(b, a, y)
            above = np.flatnonzero(np.abs(y) > threshold)
            worst = max(worst, (above[-1] + 1) / self.fs if above.size else 0.0)
        return worst

    def apply(self, x: np.ndarray) -> np.ndarray:
        y = np.array(x, dtype=float, copy=True)
        if self.noise_asd > 0:
            y += self.noise_asd * math.sqrt(self.fs / 2) * self._rng.standard_normal(y.shape)
        for ch, stages in enumerate(self._filters):
            if not stages:
                continue
            u = y[ch]
            if self.offset > 0:
                u = u + self.offset  # the bias step is there from the first sample on
            for st in stages:
                b, a, zi = st
                u, st[2] = signal.lfilter(b, a, u, zi=zi)
            y[ch] = u
        self._started = True
        return np.clip(y, -self.range_ms2, self.range_ms2)

    def describe(self) -> dict[str, str]:
        return {
            "sensor_noise_asd_mps2_per_rthz": f"{self.noise_asd:g}",
            "chain_corners_hz": ";".join(",".join(f"{f:g}" for f in c) if c else "none" for c in self.corners),
            "iepe_settling_ms2": f"{self.offset:g}", "iepe_settling_s": f"{self.settling_s:.2f}",
        }


class SimulatedTrain:
    """Simulated acquisition (one sample clock, ``waveform.n_channels`` channels) and GPS.

    Items are produced on one thread in time order. ``gps_faults`` are passed to
    ``gps.simulated.NmeaSimulator``.
    """

    def __init__(self, cfg: RecordingConfig, *, fast: bool = False, waveform: AccelWaveform | None = None,
                 profile: SpeedProfile | None = None, gps_faults: tuple = (), start_time_ns: int | None = None,
                 emit_gps: bool = True, duration_s: float | None = None, realistic: bool | None = None):
        self.cfg = cfg
        self.duration_s = duration_s  # stop producing after this much data (None: until stopped)
        self.emit_gps = emit_gps  # False: acceleration only (a real receiver is used beside it)
        self._framer = LineFramer()
        self.fast = fast
        self._rate = float(cfg.daq.sample_rate_hz)
        sim = cfg.simulation
        self.waveform = waveform or TwoResonanceWaveform(
            self._rate, seed=sim.seed, bounce_hz=sim.bounce_hz, bending_hz=sim.bending_hz,
            bounce_damping=sim.bounce_damping, bending_damping=sim.bending_damping)
        # The realistic train (speed fluctuation, GPS noise and missing epochs, the chain's
        # roll-off, noise and settling: the [simulation] realism fields) goes with a waveform
        # that runs over a track (the vehicle model). The two-resonance shaping is an idealised
        # signal on an ideal train, so that its samples can be reproduced bit for bit.
        if realistic is None:
            realistic = hasattr(self.waveform, "set_route") and sim.realistic
        self.realistic = bool(realistic)
        if not self.realistic:
            sim = dataclasses.replace(sim, speed_fluctuation_kmh=0.0, gps_speed_noise_mps=0.0, gps_latency_jitter_s=0.0,
                                      gps_missing_epoch_rate=0.0, sensor_noise_asd=0.0, chain_rolloff=False, iepe_settling_ms2=0.0)
        self._sim = sim
        self.profile = profile or SpeedProfile.for_direction(
            sim.direction, fluctuation_kmh=sim.speed_fluctuation_kmh, fluctuation_s=sim.speed_fluctuation_s, seed=sim.seed)
        if start_time_ns is None:
            start_time_ns = parse_utc(sim.start_utc) if fast else time.time_ns()
        self.start_time_ns = int(start_time_ns)
        if hasattr(self.waveform, "set_route"):  # a waveform over a track: tell it where the train runs
            self.waveform.set_route(self.profile.route.length_m, sim.direction)
        self.nmea = NmeaSimulator(self.profile, self.start_time_ns, seed=sim.seed, rate_hz=cfg.gps.rate_hz, faults=gps_faults,
                                  speed_noise_mps=sim.gps_speed_noise_mps, missing_epoch_rate=sim.gps_missing_epoch_rate,
                                  latency_jitter_s=sim.gps_latency_jitter_s)
        self.chain = SimulatedChain(cfg, self.waveform.n_channels, self._rate, sim)
        self._block = max(1, int(round(self._rate * cfg.daq.block_seconds)))
        self._now_ns = self.start_time_ns
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._channels: tuple[ChannelDescriptor, ...] = ()
        self._scaling: tuple = ()

    # AccelSource ---------------------------------------------------------------
    @property
    def channels(self) -> tuple[ChannelDescriptor, ...]:
        return self._channels

    @property
    def sample_rate_hz(self) -> float:
        return self._rate

    def open(self) -> None:
        n = self.waveform.n_channels
        if len(self.cfg.channels) < n:
            raise ConfigError(f"channels: the simulated waveform has {n} channels, {len(self.cfg.channels)} configured")
        # The simulated NI 9233 converter: every sample is one of its 24-bit codes over ±5 V
        # (logger.sources.NI9233_NOMINAL_COEFFICIENTS), recorded as codes like a real module's.
        self._scaling = tuple(ni9233_scaling(c.sensitivity_mv_per_ms2 * 1e-3) for c in self.cfg.channels[:n])
        # The realistic train's parameters are recorded with the channel (the ideal train has none)
        desc = {**dict(self.waveform.describe()), **(self.simulation_metadata() if self.realistic else {})}
        self._channels = tuple(
            ChannelDescriptor(
                name=c.name, physical_channel=f"simulated/{c.physical_channel}", sensor_model=f"simulated ({c.sensor_model})",
                sensor_serial=c.sensor_serial, sensitivity=c.sensitivity_mv_per_ms2, calibration_date=c.calibration_date,
                daq_module=f"simulated ({self.cfg.daq.module_model})",
                coupling="AC (simulated chain)" if self.chain.corners[i] else "none (simulated)", iepe_current_a=c.iepe_current_a,
                ac_coupling_hz=self.chain.corners[i][0] if self.chain.corners[i] else 0.0,
                sensor_highpass_hz=self.chain.corners[i][1] if self.chain.corners[i] else 0.0,
                requested_rate_hz=self.cfg.daq.sample_rate_hz, actual_rate_hz=self._rate,
                position_m=c.position_m, axis=c.axis, polarity=c.polarity, extra=desc,
                **scaling_fields(self._scaling[i]))  # type: ignore[arg-type]
            for i, c in enumerate(self.cfg.channels[:n]))

    def simulation_metadata(self) -> dict[str, str]:
        """The simulated train's realism parameters (the truth behind the recording), as strings
        for the session's ``carbody.simulation`` metadata."""
        sim = self._sim
        out = {
            "realistic": str(self.realistic).lower(), "travel_direction": sim.direction, "route_from": self.profile.route.waypoints[0].name,
            "route_to": self.profile.route.waypoints[-1].name, "route_length_m": f"{self.profile.route.length_m:.1f}",
            "speed_fluctuation_kmh": f"{sim.speed_fluctuation_kmh:g}", "speed_fluctuation_s": f"{sim.speed_fluctuation_s:g}",
            "gps_speed_noise_mps": f"{sim.gps_speed_noise_mps:g}", "gps_latency_s": f"{sim.gps_latency_s:g}",
            "gps_latency_jitter_s": f"{sim.gps_latency_jitter_s:g}", "gps_missing_epoch_rate": f"{sim.gps_missing_epoch_rate:g}",
        }
        out.update(self.chain.describe())
        return out

    def start(self, sink: Sink) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, args=(sink,), name="simulated-train", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    def close(self) -> None:
        """Idempotent, in any state: the producer thread is the only thing a train holds."""
        self.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # GpsSource (the same object; started once by whichever start() comes first) ---
    def describe(self) -> Mapping[str, str]:
        return {"model": "simulated u-blox M8 (GN-803G)", "port": "simulated", "rate_hz": str(self.cfg.gps.rate_hz)}

    def clock(self) -> int:
        """Host time of the simulation (simulated in fast mode, the wall clock when paced)."""
        return self._now_ns if self.fast else time.time_ns()

    def gps_source(self) -> "SimulatedTrain._GpsView":
        return SimulatedTrain._GpsView(self)

    class _GpsView(SourceLifecycle):
        """The train's GPS as a separate source object (its items come from the train's thread)."""

        def __init__(self, train: "SimulatedTrain"):
            self._train = train

        def describe(self) -> Mapping[str, str]:
            return self._train.describe()

        def start(self, sink: Sink) -> None:
            pass

        def stop(self) -> None:
            pass

    # ---------------------------------------------------------------------------
    def _run(self, sink: Sink) -> None:
        try:
            self._produce(sink)
        except Exception as exc:  # report as data, never kill the recorder
            log.error("simulated train failed: %r", exc, exc_info=log.isEnabledFor(logging.DEBUG))  # traceback with --debug only
            sink(SourceEvent("ERROR", self.clock(), f"simulated source failed: {exc}", source="daq"))

    def _produce(self, sink: Sink) -> None:
        fs, n, t0 = self._rate, self._block, self.start_time_ns
        latency_ns = int(self.cfg.simulation.gps_latency_s * 1e9)
        baud = self.cfg.gps.baud
        wall0 = time.monotonic()
        index, epoch = 0, 0
        # About one second per waveform call where the output does not depend on how the
        # samples are cut (the vehicle model says so; the two-resonance shaping's random
        # draws do depend on it, so it keeps one call per block).
        batch_blocks = max(1, int(round(1.0 / self.cfg.daq.block_seconds))) if getattr(self.waveform, "block_size_invariant", False) else 1
        batch_start, batch = 0, np.zeros((self.waveform.n_channels, 0))
        pending: list[RawLine] = []
        end_index = None if self.duration_s is None else int(round(self.duration_s * fs))
        # Paced, the train is a real-time stream that cannot hold back: a block the writer's
        # full queue cannot take is dropped (OVERFLOW with its exact range). Fast, it waits.
        offer = None if self.fast else BlockDropper(sink, self.clock, source="daq")
        while not self._stop.is_set() and (end_index is None or index < end_index):
            block_end_ns = t0 + int(round((index + n) * 1e9 / fs))
            # GPS lines due before this block's last sample are delivered first.
            while self.emit_gps:
                if not pending:
                    utc_ns, lines = self.nmea.epoch(epoch)
                    jitter_ns = int(self.nmea.latency_offset_s(epoch) * 1e9)
                    epoch += 1
                    # The first line is complete `gps_latency_s` after the epoch; each
                    # further line takes its transmission time at the baud rate.
                    # Bytes go through the real line framer, as from a serial port: garbage
                    # and cut lines of injected faults come out as a receiver would give them.
                    t = utc_ns + latency_ns + jitter_ns
                    first = True
                    for raw in lines:
                        if not first:
                            t += int(len(raw) * SERIAL_BITS_PER_BYTE * 1e9 / baud)
                        for framed in self._framer.feed(raw):
                            pending.append(RawLine(t, framed))
                            first = False
                    if not pending:  # an epoch without bytes (unplugged receiver)
                        continue
                if pending[0].receive_time_ns > block_end_ns:
                    break
                line = pending.pop(0)
                self._wait_until(line.receive_time_ns, wall0)
                sink(line)
            if index == 0 and self.chain.settling_s > 0:
                sink(SourceEvent("SETTLING", t0, f"simulated IEPE/AC-coupling settling ({self.chain.settling_s:.1f} s)",
                                 source="daq", duration_s=self.chain.settling_s))
            if index >= batch_start + batch.shape[1]:
                # The waveform is computed a batch of blocks at a time (its cost is mostly per
                # call); the samples are the same whatever the batch (state carried across).
                batch_start = index
                t_s = (index + np.arange(n * batch_blocks)) / fs
                elapsed = (t0 - self.start_time_ns) / 1e9 + t_s
                batch = self.chain.apply(self.waveform.next_block(elapsed, self.profile.speed(elapsed), self.profile.distance(elapsed)))
            samples = batch[:, index - batch_start:index - batch_start + n]
            self._wait_until(block_end_ns, wall0)
            first_ns = t0 + int(round(index * 1e9 / fs))
            codes = np.stack([sc.quantise(samples[i]) for i, sc in enumerate(self._scaling)])
            values = np.stack([sc.values(codes[i]) for i, sc in enumerate(self._scaling)])
            block = AccelBlock(index, first_ns, self.clock() if not self.fast else block_end_ns, fs, values, codes, self._scaling)
            if offer is None:
                sink(block)
            else:
                offer(block)
            index += n
        if offer is not None:
            offer.flush()

    def _wait_until(self, t_ns: int, wall0: float) -> None:
        if self.fast:
            self._now_ns = max(self._now_ns, t_ns)
            return
        delay = wall0 + (t_ns - self.start_time_ns) / 1e9 - time.monotonic()
        if delay > 0:
            self._stop.wait(delay)
