"""Configuration: frozen dataclasses loaded from TOML and passed down explicitly.

One file configures a recording (``[session]``, ``[daq]``, ``[[channels]]``, ``[gps]``,
``[recorder]``, ``[simulation]``); ``logger/default.toml`` documents every field with the
thesis's measurement chain as the example. Unknown fields and wrong types are refused with the
field's dotted path in the message (:class:`logger.ConfigError`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import ConfigError

#: NI 9233 valid rates: 100 kS/s ÷ 2, 3 and 50 kS/s ÷ 2…25 (NI KB "Valid Sampling Rates for the
#: NI 9233, NI 9234, and NI 9237").
NI9233_RATES_HZ: tuple[float, ...] = tuple(
    sorted({100_000.0 / 2, 100_000.0 / 3} | {50_000.0 / n for n in range(2, 26)})
)


@dataclass(frozen=True)
class SessionConfig:
    label: str = ""
    route: str = "București Nord – Constanța"
    vehicle: str = "series 21-76 passenger car, Y32 R bogies"
    operator: str = ""
    notes: str = ""
    # Whether the car carries anti-bending bars (thesis ch. 6-7): "fitted", "none" or "unknown";
    # the report compares a car without and with bars against the model's predicted change.
    anti_bending_bars: str = "unknown"


@dataclass(frozen=True)
class ChannelConfig:
    """One accelerometer channel. Sensitivity is per sensor, from its calibration chart."""

    name: str = "carbody_mid_z"
    physical_channel: str = "cDAQ1Mod1/ai0"
    sensor_model: str = "Brüel & Kjær 4514"
    sensor_serial: str = ""
    # Nominal B&K 4514 value (unconfirmed, B&K product data): replace with the chart's value.
    sensitivity_mv_per_ms2: float = 10.0
    calibration_date: str = ""
    iepe_current_a: float = 0.002
    coupling: str = "AC"
    # ±input range, m/s². 0 = derived from the sensitivity: the 9233's ±5 V ÷ sensitivity
    # (10 mV/(m/s²) → 500 m/s²). A set value must fit: range × sensitivity ≤ 5 V.
    range_ms2: float = 0.0
    # A sensitivity outside 1–50 mV/(m/s²) (e.g. 98: mV/g typed by mistake) is refused unless true.
    sensitivity_confirmed: bool = False
    # Low-frequency corners of the chain, recorded with the channel for the analysis's optional
    # correction. Both unconfirmed: the NI 9233's AC coupling is about 0.5 Hz (take it from its
    # spec sheet); 0.484 Hz is a first-order high-pass giving the B&K 4514's −10 % at 1 Hz.
    ac_coupling_hz: float = 0.5
    sensor_highpass_hz: float = 0.484
    # Where the sensor is and which way it points, recorded with the chain: the modal analysis
    # names bounce and bending from the phase between channels at different positions.
    position_m: float = 0.0  # x along the carbody from its centre, m, positive forward
    axis: str = "z"  # "z" vertical, "y" lateral, "x" longitudinal
    polarity: int = 1  # +1: positive reading = acceleration up (z) / left (y) / forward (x); -1 reversed


@dataclass(frozen=True)
class DaqConfig:
    address: str = ""  # "" = local NI-DAQmx driver; "grpc://HOST:PORT" = NI gRPC Device Server
    device: str = "cDAQ1Mod1"
    chassis_model: str = "NI cDAQ-9171"
    module_model: str = "NI 9233"
    sample_rate_hz: float = 2000.0
    buffer_seconds: float = 10.0
    block_seconds: float = 0.1
    # Over the NI gRPC Device Server each read is a network round trip costing ~1 ms of host CPU
    # whatever its size (benchmarks/bench_paced_cpu.py), so remote reads are longer: 0.5 s keeps
    # 4 × 50 kS/s under 2 % of a core. A kill -9 loses at most recorder.flush_seconds + a block.
    grpc_block_seconds: float = 0.5
    # No samples for this long (and no error) → the task is restarted as after a device loss.
    watchdog_seconds: float = 2.0
    # IEPE bias and AC coupling settle after every start and replug (SETTLING events): a 12 V bias
    # step through the 0.5 Hz coupling (τ = 0.32 s), clipped at 5 V, falls below 1 mV in 2.7 s,
    # plus the sensor's own 0.48 Hz high-pass: 5 s (unconfirmed: measure on the real chain).
    settle_seconds: float = 5.0
    # Delta-sigma input delay, NI's form "samples ÷ fs + fixed µs", subtracted from sample times.
    # Unconfirmed for the 9233: these are the NI 9237's figures (NI KB "Calculate the Input Delay
    # on NI-9237": (40 + 5/512) ÷ fs + 4.5 µs); take the 9233's line from its specifications.
    input_delay_samples: float = 40.009765625
    input_delay_us: float = 4.5
    # gRPC session (task) name; "" = derived from host and chassis ("carbody-HOST-cDAQ1").
    session_name: str = ""


@dataclass(frozen=True)
class GpsConfig:
    port: str = ""  # e.g. /dev/serial/by-id/usb-u-blox_AG_-_www.u-blox.com_u-blox_GNSS_receiver-if00, COM3, "auto"
    baud: int = 9600
    rate_hz: int = 1
    # USB vendor:product "auto" looks for (u-blox 8/M8 GNSS receiver, the GN-803G's UBX-M8030).
    usb_id: str = "1546:01a8"
    model: str = "TOPGNSS GN-803G (u-blox UBX-M8030)"
    max_speed_age_s: float = 3.0  # older than this, a sample's speed is unknown
    # Time from the GPS epoch to the arrival of its first sentence at the host. Unconfirmed for
    # the GN-803G (u-blox M8 over USB: tens of ms); used to map GPS UTC onto the host clock.
    output_latency_s: float = 0.1

    @property
    def usb_id_pair(self) -> tuple[int, int]:
        from gps.serial_source import parse_usb_id

        return parse_usb_id(self.usb_id)


@dataclass(frozen=True)
class RecorderConfig:
    out_dir: str = "recordings"
    part_minutes: float = 10.0
    # A chunk is finalised at least this often (seconds of data and of wall time): with the
    # queue content (queue_seconds at most) what a crash loses.
    flush_seconds: float = 0.5
    min_free_bytes: int = 200_000_000  # pre-flight: refuse to start below this (plus the planned data)
    # During the run: below this much free disk the recording stops and closes its part
    # properly (summary, closing record) rather than running into a failed write.
    stop_free_bytes: int = 50_000_000
    # The writer's queue holds at most this many seconds of acceleration: what a disk stall
    # can absorb before sources hold back or drop (OVERFLOW), and with flush_seconds the bound
    # on what a crash loses. Recorded (in the configuration and the closing record).
    queue_seconds: float = 5.0
    # Marker keys in the terminal running `carbody record`: "KEY=KIND" (MARK event, tag = KIND).
    mark_keys: tuple[str, ...] = ("m=mark", "s=station", "t=tunnel", "w=track works", "k=knock")


@dataclass(frozen=True)
class SimulationConfig:
    seed: int = 1
    start_utc: str = "2024-06-14T06:30:00Z"  # departure time of the simulated train
    # "model": the vehicle model's response to a random track (processing.model); "two-resonance":
    # the simple shaping below (bounce_hz ... bending_damping apply to it only).
    waveform: str = "model"
    vehicle_params: str = "series_21_76"  # built-in parameter set name or a TOML path
    track: str = ""  # track spectrum name; "": the vehicle parameter set's [excitation] (ORE_B176_low if none)
    bounce_hz: float = 1.75  # measured on the 21-76 car (thesis §8.2.3)
    bending_hz: float = 8.45
    bounce_damping: float = 0.12
    bending_damping: float = 0.02
    gps_latency_s: float = 0.1  # arrival of an epoch's first sentence after its GPS UTC
    # Realism of the simulated train (docs/model.md, "Simulated train"); each value is recorded
    # in the session's carbody.simulation metadata as the truth a fit can be checked against.
    # false: the idealised train of the earlier simulator (coherent track input, constant speed
    # on plateaus, clean GPS, no chain), for tests that compare against the coherent model.
    realistic: bool = True
    direction: str = "outbound"  # "outbound" București Nord → Constanța, "return" Constanța → București Nord
    track_level: float = -1.0  # scale on the track spectrum's gain; < 0: the parameter set's [excitation]
    incoherent_ratio: float = -1.0  # independent short-wave input per wheelset; < 0: the set's
    incoherent_wavelength_m: float = -1.0  # below which the inputs lose coherence; < 0: the set's
    contact_length_m: float = -1.0  # wheel/rail contact patch; < 0: the set's
    speed_fluctuation_kmh: float = 1.5  # r.m.s. of the train's speed around the profile (driver, traction)
    speed_fluctuation_s: float = 40.0  # its correlation time
    sensor_noise_asd: float = 4.0e-5  # (m/s²)/√Hz, white: 4514 + 9233 noise floor (unconfirmed)
    chain_rolloff: bool = True  # apply the channel's ac_coupling_hz / sensor_highpass_hz high-passes
    iepe_settling_ms2: float = 50.0  # DC step the AC coupling removes after start (IEPE bias settling)
    gps_speed_noise_mps: float = 0.05  # r.m.s. speed error of a fix (u-blox M8 datasheet: 0.05 m/s)
    gps_latency_jitter_s: float = 0.015  # r.m.s. spread of gps_latency_s from epoch to epoch
    gps_missing_epoch_rate: float = 0.002  # fraction of epochs the receiver does not output at all


@dataclass(frozen=True)
class AnalysisSettings:
    """Defaults for the analysis recorded with the run (``[analysis]``; processing.analysis.session)."""

    # MARK kinds (the event's tag) whose sequences are flagged ``marker`` and kept out of the
    # bins, the modal identification and the comfort zones.
    exclude_markers: tuple[str, ...] = ("knock",)


@dataclass(frozen=True)
class RecordingConfig:
    session: SessionConfig = field(default_factory=SessionConfig)
    daq: DaqConfig = field(default_factory=DaqConfig)
    channels: tuple[ChannelConfig, ...] = (ChannelConfig(),)
    gps: GpsConfig = field(default_factory=GpsConfig)
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    analysis: AnalysisSettings = field(default_factory=AnalysisSettings)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def from_mapping(cls, data: Any, where: str = ""):
    """Build the frozen dataclass ``cls`` from a TOML mapping, checking names and types."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'configuration'}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{_join(where, unknown[0])}: unknown field (known: {', '.join(sorted(names))})")
    kwargs = {k: _convert(hints[k], v, _join(where, k)) for k, v in data.items()}
    return cls(**kwargs)


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _convert(tp, value, where):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, where)
    if origin is tuple:
        (item,) = {a for a in typing.get_args(tp) if a is not Ellipsis}
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected an array, got {type(value).__name__}")
        return tuple(_convert(item, v, f"{where}[{i}]") for i, v in enumerate(value))
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _convert(arg, value, where)
            except ConfigError:
                pass
        raise ConfigError(f"{where}: wrong type {type(value).__name__}")
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):  # TOML has nan and inf; no field of ours means either
            raise ConfigError(f"{where}: must be a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported type {tp}")  # pragma: no cover - schema bug


def load_config(path: str | Path | None) -> tuple[RecordingConfig, bytes]:
    """Load a recording configuration; returns it and the file's bytes (attached to parts).

    ``None`` gives the defaults (and the bytes of the documented default file).
    """
    if path is None:
        raw = (Path(__file__).with_name("default.toml")).read_bytes()
    else:
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read configuration ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path or 'default.toml'}: not valid TOML ({exc})") from None
    cfg = from_mapping(RecordingConfig, data)
    validate(cfg)
    return cfg, raw


#: Longest session label, route, vehicle and operator; longest notes (characters).
MAX_LABEL = 200
MAX_NOTES = 4000


@dataclass(frozen=True)
class Range:
    """The allowed values of a numeric field: ``low``..``high``, each bound closed unless open."""

    low: float
    high: float
    low_open: bool = False
    high_open: bool = False
    why: str = ""

    def holds(self, v: float) -> bool:
        return (v > self.low if self.low_open else v >= self.low) and (v < self.high if self.high_open else v <= self.high)

    def text(self) -> str:
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"


#: The range of every numeric field of a recording configuration, by dotted path (``channels[*]``
#: for every channel): checked at load with the path in the message, so no value can reach the
#: recorder that makes it fail (issue 23: 1e12 S/s was a MemoryError, seed -1 a crash, nan and
#: negative times were accepted). ``tests/logger/test_config.py`` checks that every numeric field
#: of the dataclasses is here. Bounds are the physical or hardware limits where there are some,
#: else generous sanity limits (marked "sanity").
NUMERIC_RANGES: dict[str, Range] = {
    "channels[*].sensitivity_mv_per_ms2": Range(0.0, 10_000.0, low_open=True, why="mV/(m/s²)"),
    "channels[*].iepe_current_a": Range(0.0, 0.01, why="A"),
    "channels[*].range_ms2": Range(0.0, 1e6, why="m/s² (0 = derived)"),
    "channels[*].ac_coupling_hz": Range(0.0, 10.0, high_open=True, why="Hz (0 = none)"),
    "channels[*].sensor_highpass_hz": Range(0.0, 10.0, high_open=True, why="Hz (0 = none)"),
    "channels[*].position_m": Range(-50.0, 50.0, why="m along a carbody"),
    "channels[*].polarity": Range(-1, 1, why="1 or -1"),
    # NI DSA modules: the NI 9233 runs 2–50 kS/s, the 9234 up to 51.2 kS/s; 100 S/s is below any.
    "daq.sample_rate_hz": Range(100.0, 102_400.0, why="S/s"),
    "daq.buffer_seconds": Range(0.1, 3600.0, why="s"),
    "daq.block_seconds": Range(0.0, 1.0, low_open=True, why="s"),
    "daq.grpc_block_seconds": Range(0.0, 1.0, low_open=True, why="s"),
    "daq.watchdog_seconds": Range(0.1, 600.0, why="s"),
    "daq.settle_seconds": Range(0.0, 600.0, why="s"),
    "daq.input_delay_samples": Range(0.0, 10_000.0, why="samples (sanity)"),
    "daq.input_delay_us": Range(0.0, 1e6, why="µs (sanity)"),
    "gps.baud": Range(300, 4_000_000, why="baud"),
    "gps.rate_hz": Range(1, 10, why="Hz"),
    "gps.max_speed_age_s": Range(0.0, 600.0, low_open=True, why="s"),
    "gps.output_latency_s": Range(0.0, 5.0, why="s"),
    "recorder.part_minutes": Range(0.0, 1440.0, low_open=True, why="min"),
    "recorder.flush_seconds": Range(0.0, 1.0, low_open=True, why="s"),
    "recorder.min_free_bytes": Range(0, 2**63 - 1, why="bytes"),
    "recorder.stop_free_bytes": Range(0, 2**63 - 1, why="bytes"),
    "recorder.queue_seconds": Range(0.5, 600.0, why="s"),
    # numpy's generators take seeds >= 0; the legacy ones below 2**32
    "simulation.seed": Range(0, 2**32 - 1),
    "simulation.bounce_hz": Range(0.0, 100.0, low_open=True, why="Hz"),
    "simulation.bending_hz": Range(0.0, 100.0, low_open=True, why="Hz"),
    "simulation.bounce_damping": Range(0.0, 1.0, low_open=True, high_open=True, why="(fraction of critical)"),
    "simulation.bending_damping": Range(0.0, 1.0, low_open=True, high_open=True, why="(fraction of critical)"),
    "simulation.gps_latency_s": Range(0.0, 5.0, why="s"),
    "simulation.track_level": Range(-1e6, 100.0, why="(< 0: the parameter set's; sanity)"),
    "simulation.incoherent_ratio": Range(-1e6, 100.0, why="(< 0: the parameter set's; sanity)"),
    "simulation.incoherent_wavelength_m": Range(-1e6, 1000.0, why="m (< 0: the parameter set's; sanity)"),
    "simulation.contact_length_m": Range(-1e6, 1.0, why="m (< 0: the parameter set's; sanity)"),
    "simulation.speed_fluctuation_kmh": Range(0.0, 50.0, why="km/h"),
    "simulation.speed_fluctuation_s": Range(0.0, 3600.0, why="s"),
    "simulation.sensor_noise_asd": Range(0.0, 1.0, why="(m/s²)/√Hz"),
    "simulation.iepe_settling_ms2": Range(0.0, 10_000.0, why="m/s²"),
    "simulation.gps_speed_noise_mps": Range(0.0, 10.0, why="m/s"),
    "simulation.gps_latency_jitter_s": Range(0.0, 1.0, why="s"),
    "simulation.gps_missing_epoch_rate": Range(0.0, 0.5, high_open=True),
}


def numeric_fields(cls=None, where: str = "") -> list[str]:
    """The dotted paths of every numeric (int or float, not bool) field of a configuration."""
    cls = cls or RecordingConfig
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        path = _join(where, f.name)
        if dataclasses.is_dataclass(tp):
            out += numeric_fields(tp, path)
        elif typing.get_origin(tp) is tuple and dataclasses.is_dataclass(typing.get_args(tp)[0]):
            out += numeric_fields(typing.get_args(tp)[0], f"{path}[*]")
        elif tp in (int, float):
            out.append(path)
    return out


def _check_ranges(cfg: RecordingConfig) -> None:
    for path, rng in NUMERIC_RANGES.items():
        section, name = path.split(".")
        if section == "channels[*]":
            items = [(f"channels[{i}].{name}", getattr(ch, name)) for i, ch in enumerate(cfg.channels)]
        else:
            items = [(path, getattr(getattr(cfg, section), name))]
        for where, v in items:
            if not (math.isfinite(v) and rng.holds(v)):
                raise ConfigError(f"{where}: must be in {rng.text()}{' ' + rng.why if rng.why else ''}, got {v!r}")


def validate(cfg: RecordingConfig) -> None:
    """Checks that need no hardware; the NI source adds device checks at open time."""
    if not cfg.channels:
        raise ConfigError("channels: at least one channel is needed")
    from .marks import check_user_text

    for name, limit, allow in (("label", MAX_LABEL, ""), ("route", MAX_LABEL, ""), ("vehicle", MAX_LABEL, ""),
                               ("operator", MAX_LABEL, ""), ("notes", MAX_NOTES, "\n\t")):
        try:
            check_user_text(getattr(cfg.session, name), f"session.{name}", limit, allow=allow)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    if cfg.session.anti_bending_bars not in ("fitted", "none", "unknown"):
        raise ConfigError(f"session.anti_bending_bars: must be fitted, none or unknown, got {cfg.session.anti_bending_bars!r}")
    if len(cfg.channels) > 4 and cfg.daq.module_model == "NI 9233":
        raise ConfigError(f"channels: {len(cfg.channels)} channels configured, an NI 9233 has 4")
    names = [c.name for c in cfg.channels]
    if len(set(names)) != len(names):
        raise ConfigError(f"channels: duplicate channel names {names}")
    for i, ch in enumerate(cfg.channels):
        if not ch.name or not all(c.isalnum() or c in "_-" for c in ch.name):
            raise ConfigError(f"channels[{i}].name: {ch.name!r} must be letters, digits, _ or -")
        if not ch.sensitivity_mv_per_ms2 > 0:
            raise ConfigError(f"channels[{i}].sensitivity_mv_per_ms2: must be > 0, got {ch.sensitivity_mv_per_ms2}")
        if not 0 <= ch.iepe_current_a <= 0.01:
            raise ConfigError(f"channels[{i}].iepe_current_a: {ch.iepe_current_a} A is not an IEPE current")
        if not ch.range_ms2 >= 0:
            raise ConfigError(f"channels[{i}].range_ms2: must be > 0 (or 0 = derived from the sensitivity), got {ch.range_ms2}")
        if ch.axis not in ("x", "y", "z"):
            raise ConfigError(f"channels[{i}].axis: must be \"x\", \"y\" or \"z\", got {ch.axis!r}")
        if ch.polarity not in (1, -1):
            raise ConfigError(f"channels[{i}].polarity: must be 1 or -1, got {ch.polarity}")
        if not math.isfinite(ch.position_m) or abs(ch.position_m) > 50:
            raise ConfigError(f"channels[{i}].position_m: {ch.position_m} m is not a position along a carbody")
        for corner in ("ac_coupling_hz", "sensor_highpass_hz"):
            if not 0 <= getattr(ch, corner) < 10:
                raise ConfigError(f"channels[{i}].{corner}: {getattr(ch, corner)} Hz is not a low-frequency corner (0 = none)")
    if not cfg.daq.sample_rate_hz > 0:
        raise ConfigError(f"daq.sample_rate_hz: must be > 0, got {cfg.daq.sample_rate_hz}")
    for name in ("block_seconds", "grpc_block_seconds"):
        if not 0 < getattr(cfg.daq, name) <= 1.0:
            raise ConfigError(f"daq.{name}: must be in (0, 1], got {getattr(cfg.daq, name)}")
    if not cfg.recorder.part_minutes > 0:
        raise ConfigError(f"recorder.part_minutes: must be > 0, got {cfg.recorder.part_minutes}")
    if not 0 < cfg.recorder.flush_seconds <= 1.0:
        raise ConfigError(f"recorder.flush_seconds: must be in (0, 1], got {cfg.recorder.flush_seconds}")
    if not 0.5 <= cfg.recorder.queue_seconds <= 600:
        raise ConfigError(f"recorder.queue_seconds: must be in [0.5, 600] s, got {cfg.recorder.queue_seconds}")
    from .marks import parse_mark_keys

    parse_mark_keys(cfg.recorder.mark_keys)
    from gps.serial_source import GPS_RATES_HZ, parse_usb_id

    if cfg.gps.rate_hz not in GPS_RATES_HZ:
        raise ConfigError(f"gps.rate_hz: must be one of {', '.join(map(str, GPS_RATES_HZ))}, got {cfg.gps.rate_hz}")
    try:
        parse_usb_id(cfg.gps.usb_id)
    except ValueError as exc:
        raise ConfigError(f"gps.usb_id: {exc}") from None
    if cfg.simulation.waveform not in ("model", "two-resonance"):
        raise ConfigError(f"simulation.waveform: must be \"model\" or \"two-resonance\", got {cfg.simulation.waveform!r}")
    sim = cfg.simulation
    if sim.direction not in ("outbound", "return"):
        raise ConfigError(f"simulation.direction: must be \"outbound\" or \"return\", got {sim.direction!r}")
    for name in ("speed_fluctuation_kmh", "speed_fluctuation_s", "sensor_noise_asd", "iepe_settling_ms2", "gps_speed_noise_mps",
                 "gps_latency_jitter_s"):
        v = getattr(sim, name)
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"simulation.{name}: must be >= 0, got {v}")
    if not 0 <= sim.gps_missing_epoch_rate < 0.5:
        raise ConfigError(f"simulation.gps_missing_epoch_rate: must be in [0, 0.5), got {sim.gps_missing_epoch_rate}")
    if sim.speed_fluctuation_kmh > 0 and not sim.speed_fluctuation_s > 0:
        raise ConfigError("simulation.speed_fluctuation_s: must be > 0 with a speed fluctuation")
    if not cfg.gps.max_speed_age_s > 0:
        raise ConfigError(f"gps.max_speed_age_s: must be > 0, got {cfg.gps.max_speed_age_s}")
    _check_ranges(cfg)
    if cfg.daq.sample_rate_hz * cfg.daq.block_seconds < 1:
        raise ConfigError(f"daq.block_seconds: {cfg.daq.block_seconds:g} s at {cfg.daq.sample_rate_hz:g} S/s is less than one sample")
    if cfg.daq.buffer_seconds < max(cfg.daq.block_seconds, cfg.daq.grpc_block_seconds):
        raise ConfigError(f"daq.buffer_seconds: {cfg.daq.buffer_seconds:g} s must hold at least one block "
                          f"({max(cfg.daq.block_seconds, cfg.daq.grpc_block_seconds):g} s)")


def check_ni9233_rate(rate_hz: float) -> None:
    """Refuse a rate the NI 9233 would coerce: the user should ask for what they get."""
    if not any(abs(rate_hz - r) < 1e-6 * r for r in NI9233_RATES_HZ):
        near = min(NI9233_RATES_HZ, key=lambda r: abs(r - rate_hz))
        raise ConfigError(
            f"daq.sample_rate_hz: {rate_hz:g} S/s is not an NI 9233 rate "
            f"(valid: 50 kS/s ÷ 2…25 and 100 kS/s ÷ 2, 3; nearest {near:.6g} S/s)"
        )
