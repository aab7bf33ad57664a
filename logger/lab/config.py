"""Configuration of a lab session (``LAB.toml``): frozen dataclasses, checked before anything runs.

The default, ``logger/lab/default_lab.toml``, describes the thesis's bench (section 8.3.1): an
NI cDAQ-9174 with an NI 9234 (IEPE accelerometers, slot 1), an NI 9263 (analog output driving the
LDS PA25E amplifier of the LDS V201 shaker, slot 2) and an NI 9219 (the Laumas SA15 force cell
on a full bridge, slot 3). Values the thesis does not give (sensitivities, load-cell rating,
amplifier gain, slots, drive level) are marked unconfirmed there: they are recorded in every part.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .. import ConfigError
from ..config import from_mapping
from .plan import parse_freqs

#: NI 9234 rates: 13.1072 MHz / 256 / n, n = 1 … 31 (NI 9234 datasheet).
NI9234_RATES_HZ: tuple[float, ...] = tuple(sorted(13_107_200.0 / 256 / n for n in range(1, 32)))
#: NI 9219 conversion times per ADC timing mode (s): high speed 10 ms, best 60 Hz 110 ms, best
#: 50 Hz 130 ms, high resolution 500 ms (NI 9144 User Guide, "NI 9219 ADC Format": conversion
#: speed in multiples of 10 ms). The sample rate may not exceed 1 / conversion time.
NI9219_CONVERSION_S = {"high_speed": 0.010, "best_60_hz": 0.110, "best_50_hz": 0.130, "high_resolution": 0.500}
NI9263_MAX_V = 10.0  # the NI 9263's output range is ±10 V
#: Sane limits of a plan (a typo, not a plan, beyond them): the thesis's runs are 6 repeats of 5 s (8.3.2).
MAX_REPEATS = 1000
MAX_SECONDS = 3600.0


@dataclass(frozen=True)
class LabSessionConfig:
    label: str = ""
    operator: str = ""
    notes: str = ""
    specimen: str = "1:10 scale carbody model: aluminium beam on rubber supports (thesis 8.3.1)"
    configuration: str = "without bars"  # "without bars" / "with bars": what compare puts side by side


@dataclass(frozen=True)
class PlanConfig:
    freqs: str = "5:20:0.2"  # START:STOP:STEP (inclusive) or a list "8.6,8.7,8.8", or both, comma-separated
    repeats: int = 6  # recordings per frequency (thesis 8.3.2: six)
    seconds: float = 5.0  # length of one recording
    ramp_s: float = 0.5  # raised-cosine ramp of the drive on and off (never a step into the amplifier)
    settle_s: float = 3.0  # wait after the ramp for the steady state, at least settle_cycles periods
    settle_cycles: float = 20.0
    gap_s: float = 0.1  # drive at zero between frequencies
    min_frequency_hz: float = 2.0  # limits the plan must stay inside (the shaker, the bench)
    max_frequency_hz: float = 40.0


@dataclass(frozen=True)
class ExcitationConfig:
    name: str = "drive"  # topic /excitation/drive (volts written to the NI 9263)
    physical_channel: str = "cDAQ1Mod2/ao0"
    module_model: str = "NI 9263"
    amplitude_v: float = 0.1  # sine amplitude of the drive (unconfirmed: set for the amplifier's gain)
    limit_v: float = 0.5  # never exceeded, whatever the plan (and the AO channel's range is set to it)
    rate_hz: float = 1000.0  # AO sample clock
    lead_s: float = 0.5  # how far ahead of the generation the host writes (latency of a stop)
    recover_s: float = 30.0  # after losing the device or its server: how long to keep trying to zero the output


@dataclass(frozen=True)
class AmplifierConfig:
    model: str = "LDS PA25E"
    gain: float = 5.0  # the gain setting of the amplifier (unconfirmed; recorded with the session)
    gain_units: str = "V/V"
    shaker_model: str = "LDS V201"
    interlock: str = ""  # how the amplifier is interlocked (recorded; docs/lab.md); empty: run refused on real hardware unless confirmed


@dataclass(frozen=True)
class AccelChannelConfig:
    name: str = "mid_z"  # topic /accel/mid_z
    physical_channel: str = "cDAQ1Mod1/ai0"
    sensor_model: str = "Brüel & Kjær 4514"
    sensor_serial: str = ""
    sensitivity_mv_per_ms2: float = 10.0  # nominal (unconfirmed): the calibration chart's value
    calibration_date: str = ""
    iepe_current_a: float = 0.002
    range_ms2: float = 100.0
    location: str = "mid-beam"
    position_x: float = 0.5  # fraction of the beam length from the shaker's end


@dataclass(frozen=True)
class AccelConfig:
    module_model: str = "NI 9234"
    sample_rate_hz: float = 2048.0  # 13.1072 MHz / 256 / 25
    channels: tuple[AccelChannelConfig, ...] = (AccelChannelConfig(),)


@dataclass(frozen=True)
class ForceConfig:
    name: str = "drive"  # topic /force/drive
    physical_channel: str = "cDAQ1Mod3/ai0"
    module_model: str = "NI 9219"
    kind: str = "bridge"  # "bridge" (NI 9219, own task and clock) or "iepe" (a channel of the 9234 task: H1)
    sensor_model: str = "Laumas SA15"
    sensor_serial: str = ""
    calibration_date: str = ""
    # Load-cell calibration (two-point linear: 0 mV/V → 0 N, rated output → capacity). Both
    # unconfirmed for the SA15: take them from its calibration certificate.
    rated_output_mv_per_v: float = 2.0
    capacity_n: float = 147.1  # 15 kg
    excitation_v: float = 2.5
    bridge_resistance_ohm: float = 350.0
    range_n: float = 50.0
    sample_rate_hz: float = 100.0
    adc_timing_mode: str = "high_speed"
    offset_nulling: bool = True  # DAQmx bridge offset nulling before the drive starts
    shunt_cal: bool = True  # DAQmx bridge shunt calibration (gain adjust recorded)
    shunt_resistor_ohm: float = 100_000.0
    shunt_location: str = "R3"
    sensitivity_mv_per_n: float = 0.0  # kind = "iepe" only
    iepe_current_a: float = 0.002


@dataclass(frozen=True)
class LabRecorderConfig:
    part_minutes: float = 10.0
    flush_seconds: float = 0.5
    min_free_bytes: int = 200_000_000


@dataclass(frozen=True)
class LabSettings:
    daq_address: str = ""  # "" local driver; grpc://HOST:PORT; sim:// (in-process simulated bench)
    chassis: str = "cDAQ1"
    chassis_model: str = "NI cDAQ-9174"
    response_channel: str = "mid_z"  # the accelerometer the accelerance is reported for
    plan: PlanConfig = field(default_factory=PlanConfig)
    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)
    amplifier: AmplifierConfig = field(default_factory=AmplifierConfig)
    accel: AccelConfig = field(default_factory=AccelConfig)
    force: ForceConfig = field(default_factory=ForceConfig)
    recorder: LabRecorderConfig = field(default_factory=LabRecorderConfig)


@dataclass(frozen=True)
class LabConfig:
    session: LabSessionConfig = field(default_factory=LabSessionConfig)
    lab: LabSettings = field(default_factory=LabSettings)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


DEFAULT_PATH = Path(__file__).with_name("default_lab.toml")


def load_lab_config(path: str | Path | None) -> tuple[LabConfig, bytes]:
    p = DEFAULT_PATH if path is None else Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the lab configuration ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    cfg = from_mapping(LabConfig, data)
    validate(cfg)
    return cfg, raw


def replace_plan(cfg: LabConfig, **changes) -> LabConfig:
    lab = dataclasses.replace(cfg.lab, plan=dataclasses.replace(cfg.lab.plan, **changes))
    out = dataclasses.replace(cfg, lab=lab)
    validate(out)
    return out


def validate(cfg: LabConfig) -> None:
    """Everything that can be refused without hardware (all before any output is driven)."""
    lab = cfg.lab
    plan, ex, acc, force = lab.plan, lab.excitation, lab.accel, lab.force
    freqs = parse_freqs(plan.freqs)
    if not 0 < plan.min_frequency_hz < plan.max_frequency_hz:
        raise ConfigError("lab.plan: need 0 < min_frequency_hz < max_frequency_hz")
    bad = [f for f in freqs if not plan.min_frequency_hz <= f <= plan.max_frequency_hz]
    if bad:
        raise ConfigError(f"lab.plan.freqs: {bad[0]:g} Hz is outside the configured limits "
                          f"[{plan.min_frequency_hz:g}, {plan.max_frequency_hz:g}] Hz")
    if not 1 <= plan.repeats <= MAX_REPEATS:
        raise ConfigError(f"lab.plan.repeats (--repeats): must be between 1 and {MAX_REPEATS}, got {plan.repeats}")
    if not (math.isfinite(plan.seconds) and 0 < plan.seconds <= MAX_SECONDS):
        raise ConfigError(f"lab.plan.seconds (--seconds): must be a finite number of seconds in (0, {MAX_SECONDS:g}], "
                          f"got {plan.seconds:g}")
    short = [f for f in freqs if f * plan.seconds < 4]
    if short:
        raise ConfigError(f"lab.plan.seconds: {plan.seconds:g} s holds fewer than 4 periods of {short[0]:g} Hz")
    if not plan.ramp_s > 0:
        raise ConfigError("lab.plan.ramp_s: must be > 0 (the drive is never switched on or off as a step)")
    if plan.settle_s < 0 or plan.settle_cycles < 0 or plan.gap_s < 0:
        raise ConfigError("lab.plan: settle_s, settle_cycles and gap_s must be ≥ 0")
    if not 0 < ex.limit_v <= NI9263_MAX_V:
        raise ConfigError(f"lab.excitation.limit_v: must be in (0, {NI9263_MAX_V:g}] V (the NI 9263's range), got {ex.limit_v:g}")
    if not 0 < ex.amplitude_v <= ex.limit_v:
        raise ConfigError(f"lab.excitation.amplitude_v: {ex.amplitude_v:g} V is outside (0, limit_v = {ex.limit_v:g} V]")
    if not ex.physical_channel.partition("/")[2].startswith("ao"):
        raise ConfigError(f"lab.excitation.physical_channel: {ex.physical_channel!r} is not an analog output channel (…/aoN)")
    if not ex.rate_hz >= 10 * max(freqs):
        raise ConfigError(f"lab.excitation.rate_hz: {ex.rate_hz:g} S/s is under 10 samples per period of {max(freqs):g} Hz")
    if not ex.recover_s >= 0:
        raise ConfigError(f"lab.excitation.recover_s: must be ≥ 0, got {ex.recover_s:g}")
    if not 0 < ex.lead_s <= 2.0:
        raise ConfigError(f"lab.excitation.lead_s: must be in (0, 2] s, got {ex.lead_s:g}")
    if not acc.channels:
        raise ConfigError("lab.accel.channels: at least one accelerometer")
    names = [c.name for c in acc.channels]
    if len(set(names)) != len(names) or force.name in ():
        raise ConfigError(f"lab.accel.channels: duplicate names {names}")
    if len(acc.channels) + (force.kind == "iepe") > 4:
        raise ConfigError("lab.accel.channels: an NI 9234 has 4 channels")
    for i, ch in enumerate(acc.channels):
        if not ch.name or not all(c.isalnum() or c in "_-" for c in ch.name):
            raise ConfigError(f"lab.accel.channels[{i}].name: {ch.name!r} must be letters, digits, _ or -")
        if not ch.sensitivity_mv_per_ms2 > 0 or not ch.range_ms2 > 0:
            raise ConfigError(f"lab.accel.channels[{i}]: sensitivity_mv_per_ms2 and range_ms2 must be > 0")
    if lab.response_channel not in names:
        raise ConfigError(f"lab.response_channel: {lab.response_channel!r} is not one of the accelerometers {names}")
    if not any(abs(acc.sample_rate_hz - r) < 1e-6 * r for r in NI9234_RATES_HZ):
        near = min(NI9234_RATES_HZ, key=lambda r: abs(r - acc.sample_rate_hz))
        raise ConfigError(f"lab.accel.sample_rate_hz: {acc.sample_rate_hz:g} S/s is not an NI 9234 rate "
                          f"(13.1072 MHz / 256 / n; nearest {near:.6g})")
    if force.kind not in ("bridge", "iepe"):
        raise ConfigError(f"lab.force.kind: must be \"bridge\" or \"iepe\", got {force.kind!r}")
    if force.kind == "bridge":
        if not (force.rated_output_mv_per_v > 0 and force.capacity_n > 0):
            raise ConfigError("lab.force: the force channel has no calibration (rated_output_mv_per_v and "
                              "capacity_n from the load cell's certificate)")
        if force.adc_timing_mode not in NI9219_CONVERSION_S:
            raise ConfigError(f"lab.force.adc_timing_mode: one of {', '.join(NI9219_CONVERSION_S)}, got {force.adc_timing_mode!r}")
        fmax = 1.0 / NI9219_CONVERSION_S[force.adc_timing_mode]
        if not 0 < force.sample_rate_hz <= fmax + 1e-9:
            raise ConfigError(f"lab.force.sample_rate_hz: {force.sample_rate_hz:g} S/s; the NI 9219 in "
                              f"{force.adc_timing_mode} mode gives at most {fmax:g} S/s")
        if max(freqs) > 0.4 * force.sample_rate_hz:
            raise ConfigError(f"lab.plan.freqs: {max(freqs):g} Hz needs a force rate ≥ {2.5 * max(freqs):g} S/s "
                              f"(lab.force.sample_rate_hz = {force.sample_rate_hz:g})")
        if force.shunt_location not in ("R1", "R2", "R3", "R4"):
            raise ConfigError(f"lab.force.shunt_location: R1…R4, got {force.shunt_location!r}")
        if not (force.range_n > 0 and force.excitation_v > 0 and force.bridge_resistance_ohm > 0):
            raise ConfigError("lab.force: range_n, excitation_v and bridge_resistance_ohm must be > 0")
    elif not force.sensitivity_mv_per_n > 0:
        raise ConfigError("lab.force: the force channel has no calibration (sensitivity_mv_per_n of the IEPE force sensor)")
    if not 0 < lab.recorder.flush_seconds <= 1.0:
        raise ConfigError("lab.recorder.flush_seconds: must be in (0, 1]")
