"""The carbody recording format, defined once (documented in docs/recording-format.md).

A *session* is a folder of *parts* ``part-0000.mcap``, ``part-0001.mcap``, ... Each part is a
self-describing MCAP file (profile ``carbody``) with zstd-compressed chunks and protobuf
messages on these topics:

=====================  ==========================  =========================================
topic                  schema                      one message per
=====================  ==========================  =========================================
``/accel/<channel>``   ``carbody.v1.AccelBlock``   block of samples of one channel
``/gps/nmea``          ``carbody.v1.NmeaSentence`` line received from the GPS, as received
``/gps/fix``           ``foxglove.LocationFix``    assembled fix with a position
``/gps/velocity``      ``carbody.v1.GpsVelocity``  assembled fix (speed, validity, quality)
``/logger/event``      ``carbody.v1.LoggerEvent``  fault or state change
=====================  ==========================  =========================================

Times: ``log_time`` is the host clock when the data arrived; ``publish_time`` is the data's own
time (for acceleration the host-clock time of the first sample on the sample clock, for fixes
GPS UTC). Metadata records (repeated in every part): :data:`META_SESSION`,
:data:`META_CHANNEL_PREFIX` + channel name, :data:`META_GPS`, :data:`META_SIMULATION` (simulated
runs), and :data:`META_CLOSING` (the part's closing record, written just before the summary).
The configuration file is attached as :data:`ATTACHMENT_CONFIG`.

The metadata records are typed documents here (:class:`SessionStart`, :class:`ChannelChain`,
:class:`GpsReceiver`, :class:`Closing`, and :class:`Event` for ``/logger/event``), each with
``to_metadata``/``from_metadata`` (or ``to_proto``/``from_proto``), shared by the writer and the
reader. ``from_metadata`` reads every version-1 key and keeps keys it does not know in ``extra``.

Versions: :data:`FORMAT_VERSION` is ``MAJOR.MINOR``. A new topic, event kind or metadata key
bumps the minor version (readers of the same major version read it, ignoring what they do not
know, with a note); anything an older reader would misread bumps the major version, and
:func:`check_format_version` refuses a newer major version in one line.
"""

from __future__ import annotations

import dataclasses
import json
import re
import typing
import zlib
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

import numpy as np
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

from .proto import carbody_pb2 as pb

#: 1.1: event kinds SETTLING, MARK, STEP, OVERFLOW with its exact sample range; topics /force/,
#: /excitation/; closing keys failure, queue_seconds, queue_peak_s, live_view_*. (1 = 1.0.)
#: 1.2: every metadata record carries its integrity check :data:`META_CHECK_KEY`.
FORMAT_VERSION = "1.2"
PROFILE = "carbody"
PART_PATTERN = "part-{index:04d}.mcap"
PART_RE = re.compile(r"^part-(\d{4,})\.mcap$")

ACCEL_TOPIC_PREFIX = "/accel/"
#: Lab (stepped sine) topics: blocks of the force cell (N) and of the excitation drive written to
#: the analog output (V), both with the AccelBlock schema (the unit is in the channel's metadata).
FORCE_TOPIC_PREFIX = "/force/"
EXCITATION_TOPIC_PREFIX = "/excitation/"
BLOCK_TOPIC_PREFIXES = (ACCEL_TOPIC_PREFIX, FORCE_TOPIC_PREFIX, EXCITATION_TOPIC_PREFIX)
TOPIC_NMEA = "/gps/nmea"
TOPIC_FIX = "/gps/fix"
TOPIC_VELOCITY = "/gps/velocity"
TOPIC_EVENT = "/logger/event"

META_SESSION = "carbody.session"
META_CHANNEL_PREFIX = "carbody.channel."
META_GPS = "carbody.gps"
META_SIMULATION = "carbody.simulation"
META_CLOSING = "carbody.closing"
#: Lab sessions (``carbody lab run``): the bench, plan, drive and chain of a stepped-sine session.
META_LAB = "carbody.lab"
ATTACHMENT_CONFIG = "config.toml"

#: Exit statuses of the closing record (event-model's run-stop vocabulary, plus "continued"
#: for a part closed by rotation: the session goes on in the next part).
EXIT_STATUSES = ("success", "abort", "fail", "continued")

AccelBlock = pb.AccelBlock
SpeedTag = pb.SpeedTag
NmeaSentence = pb.NmeaSentence
GpsVelocity = pb.GpsVelocity
LoggerEvent = pb.LoggerEvent

#: Message class per fixed topic; acceleration topics use :class:`AccelBlock`.
TOPIC_MESSAGES = {
    TOPIC_NMEA: NmeaSentence,
    TOPIC_FIX: LocationFix,
    TOPIC_VELOCITY: GpsVelocity,
    TOPIC_EVENT: LoggerEvent,
}

SCHEMA_MESSAGES = {cls.DESCRIPTOR.full_name: cls for cls in (AccelBlock, *TOPIC_MESSAGES.values())}


def accel_topic(channel: str) -> str:
    return ACCEL_TOPIC_PREFIX + channel


def force_topic(channel: str) -> str:
    return FORCE_TOPIC_PREFIX + channel


def excitation_topic(channel: str) -> str:
    return EXCITATION_TOPIC_PREFIX + channel


def message_class(topic: str):
    if topic.startswith(BLOCK_TOPIC_PREFIXES):
        return AccelBlock
    return TOPIC_MESSAGES[topic]


def event_kind_value(kind: str) -> int:
    return pb.EventKind.Value(kind)


def event_kind_name(value: int) -> str:
    return pb.EventKind.Name(value)


def pack_samples(samples) -> bytes:
    """Samples of one channel as packed little-endian float32 (m/s²)."""
    return np.ascontiguousarray(samples, dtype="<f4").tobytes()


def unpack_samples(data: bytes) -> np.ndarray:
    return np.frombuffer(data, dtype="<f4")


def unpack_samples_many(payloads: list[bytes]) -> np.ndarray:
    """The samples of consecutive blocks of one channel (their ``AccelBlock.samples`` fields, in
    order), concatenated: one decode for many blocks (logger.reader's bulk channel path)."""
    return np.frombuffer(b"".join(payloads), dtype="<f4")


def encode_accel_block(
    *,
    first_sample_time_ns: int,
    first_sample_index: int,
    sample_rate_hz: float,
    samples,
    speed_valid: bool,
    speed_mps: float,
    speed_age_s: float,
) -> bytes:
    packed = pack_samples(samples)
    msg = AccelBlock(
        first_sample_time_ns=int(first_sample_time_ns),
        first_sample_index=int(first_sample_index),
        sample_rate_hz=float(sample_rate_hz),
        samples=packed,
        sample_count=len(packed) // 4,
        speed=SpeedTag(valid=bool(speed_valid), speed_mps=float(speed_mps), age_s=float(speed_age_s)),
    )
    return msg.SerializeToString()


#: The colour of every /gps/fix point (foxglove.Color, 0–1): what map views draw it with.
FIX_COLOR_RGBA = (1.0, 0.5, 0.0, 1.0)


def location_fix(*, gps_time_ns: int, lat: float, lon: float, alt_m: float | None, hdop: float | None) -> LocationFix:
    """A foxglove.LocationFix; the covariance is a diagonal from HDOP × UERE when known.

    The 5 m UERE is a typical u-blox M8 figure (assumed, not from the GN-803G datasheet); the
    covariance type is then APPROXIMATED (1), else UNKNOWN (0).
    """
    msg = LocationFix(frame_id="wgs84", latitude=float(lat), longitude=float(lon), altitude=float(alt_m or 0.0))
    msg.timestamp.FromNanoseconds(int(gps_time_ns))
    # Always set: Rerun's converter maps an absent color to a null GeoPoints color, which
    # `rerun rrd verify` rejects ("Expected non-nullable data"; rerun 0.41). Opaque orange.
    r, g, b, a = FIX_COLOR_RGBA
    msg.color.r, msg.color.g, msg.color.b, msg.color.a = r, g, b, a
    if hdop:
        var = (float(hdop) * 5.0) ** 2
        msg.position_covariance.extend([var, 0, 0, 0, var, 0, 0, 0, 4 * var])
        msg.position_covariance_type = LocationFix.PositionCovarianceType.APPROXIMATED
    else:
        msg.position_covariance.extend([0.0] * 9)
    return msg


# --------------------------------------------------------------------------- versions
def parse_format_version(text: str) -> tuple[int, int]:
    """``"1"`` → (1, 0), ``"1.1"`` → (1, 1); RecordingError-free: a malformed value is (0, 0)."""
    m = re.fullmatch(r"\s*(\d+)(?:\.(\d+))?\s*", text or "")
    return (int(m[1]), int(m[2] or 0)) if m else (0, 0)


def check_format_version(text: str, where: str = "") -> tuple[int, int]:
    """The version of a part; raises ``logger.RecordingError`` for a newer major version."""
    from . import RecordingError

    major, minor = parse_format_version(text)
    ours = parse_format_version(FORMAT_VERSION)
    if major > ours[0]:
        raise RecordingError(f"{where or 'recording'}: format version {text} is newer than this carbody reads "
                             f"({ours[0]}.x): upgrade carbody to read it")
    if major == 0:
        raise RecordingError(f"{where or 'recording'}: format version {text!r} is not MAJOR.MINOR")
    return major, minor


# --------------------------------------------------------------------------- metadata integrity
#: The metadata key holding the record's integrity check (format 1.2): the CRC-32 (zlib, as
#: MCAP's own chunk CRC) of :func:`canonical_metadata` as 8 lowercase hex digits.
META_CHECK_KEY = "_crc32"
#: Outcomes of :func:`check_metadata`.
CHECK_OK, CHECK_UNCHECKED, CHECK_MISMATCH = "ok", "unchecked", "mismatch"


def canonical_metadata(name: str, data: Mapping[str, str]) -> bytes:
    """The bytes the check covers: the record's name and its keys and values (the check key
    left out), as compact JSON with sorted keys, UTF-8. The name is covered so that a record
    cannot pass for another."""
    body = {str(k): str(v) for k, v in data.items() if k != META_CHECK_KEY}
    return json.dumps([name, body], sort_keys=True, ensure_ascii=False, separators=(",", ":")).encode("utf-8")


def metadata_check(name: str, data: Mapping[str, str]) -> str:
    return f"{zlib.crc32(canonical_metadata(name, data)):08x}"


def seal_metadata(name: str, data: Mapping[str, str]) -> dict[str, str]:
    """The record as written: its keys plus :data:`META_CHECK_KEY`."""
    out = {str(k): str(v) for k, v in data.items() if k != META_CHECK_KEY}
    out[META_CHECK_KEY] = metadata_check(name, out)
    return out


def check_metadata(name: str, data: Mapping[str, str]) -> tuple[str, dict[str, str]]:
    """(outcome, the record without its check key): ``ok``, ``unchecked`` (written before 1.2,
    or by another writer: no check key) or ``mismatch`` (a value was changed since it was
    written: not to be trusted)."""
    clean = {k: v for k, v in data.items() if k != META_CHECK_KEY}
    if META_CHECK_KEY not in data:
        return CHECK_UNCHECKED, clean
    return (CHECK_OK if data[META_CHECK_KEY] == metadata_check(name, clean) else CHECK_MISMATCH), clean


# --------------------------------------------------------------------------- typed documents
def _to_str(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return json.dumps(value, default=str, ensure_ascii=False)


def _from_str(tp: Any, text: str) -> Any:
    if tp is bool:
        return text.strip().lower() in ("true", "1", "yes")
    if tp is int:
        try:
            return int(text)
        except ValueError:
            return int(float(text)) if text.strip() else 0
    if tp is float:
        return float(text) if text.strip() else 0.0
    if typing.get_origin(tp) is tuple:
        return tuple(x for x in text.split(",") if x)
    return text


class _Document:
    """A metadata record as a frozen dataclass: every field a string in the file."""

    #: Version-1 spellings of fields renamed since (file key → field name).
    ALIASES: ClassVar[Mapping[str, str]] = {}
    extra: Mapping[str, str]  # keys the document does not define (newer writers, free-form)

    def to_metadata(self) -> dict[str, str]:
        out = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if f.name == "extra":
                continue
            out[f.name] = _to_str(getattr(self, f.name))
        out.update({str(k): _to_str(v) for k, v in self.extra.items() if k not in out})
        return out

    @classmethod
    def from_metadata(cls, data: Mapping[str, str]):
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls) if f.name != "extra"}  # type: ignore[arg-type]
        kwargs: dict[str, Any] = {}
        extra: dict[str, str] = {}
        for key, value in data.items():
            name = cls.ALIASES.get(key, key)
            if name in names:
                kwargs[name] = _from_str(hints[name], value)
            else:
                extra[key] = value
        return typing.cast(Any, cls)(**kwargs, extra=extra)


@dataclass(frozen=True)
class SessionStart(_Document):
    """:data:`META_SESSION`: what the session is, repeated in every part."""

    session_id: str = ""
    part_index: int = 0
    format_version: str = FORMAT_VERSION
    software_version: str = ""
    label: str = ""
    route: str = ""
    vehicle: str = ""
    operator: str = ""
    notes: str = ""
    host: str = ""
    sample_rate_hz: float = 0.0
    channels: tuple[str, ...] = ()
    config_json: str = "{}"
    extra: Mapping[str, str] = field(default_factory=dict)

    @property
    def config(self) -> dict:
        try:
            return json.loads(self.config_json or "{}")
        except json.JSONDecodeError:
            return {}


@dataclass(frozen=True)
class ChannelChain(_Document):
    """:data:`META_CHANNEL_PREFIX` + name: one channel's measurement chain (sensor to module)."""

    name: str = ""
    topic: str = ""
    physical_channel: str = ""
    sensor_model: str = ""
    sensor_serial: str = ""
    sensitivity: float = 0.0
    sensitivity_units: str = "mV/(m/s^2)"
    calibration_date: str = ""
    daq_module: str = ""
    daq_serial: str = ""
    coupling: str = ""
    iepe_current_a: float = 0.0
    ac_coupling_hz: float = 0.0
    sensor_highpass_hz: float = 0.0
    requested_rate_hz: float = 0.0
    actual_rate_hz: float = 0.0
    location: str = ""
    direction: str = ""
    # Where the sensor is and which way it points (the modal analysis names bounce and bending
    # from the phase between channels at different positions). Format 1 files may lack them:
    # read as 0.0 / "" / 0 (0 = polarity not recorded).
    position_m: float = 0.0  # x along the carbody from its centre, m, positive forward
    axis: str = ""  # "z" vertical, "y" lateral, "x" longitudinal
    polarity: int = 0  # +1 positive reading = up / left / forward, -1 reversed
    extra: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def from_descriptor(cls, desc: Any, topic: str) -> "ChannelChain":
        """From a source's ``logger.sources.ChannelDescriptor`` (its ``extra`` kept as strings)."""
        values = {f.name: getattr(desc, f.name) for f in dataclasses.fields(cls) if hasattr(desc, f.name) and f.name != "extra"}
        extra = {str(k): _to_str(v) for k, v in dict(getattr(desc, "extra", None) or {}).items()}
        return cls(**{**values, "topic": topic}, extra=extra)


@dataclass(frozen=True)
class GpsReceiver(_Document):
    """:data:`META_GPS`: the receiver and how its fixes were used."""

    model: str = ""
    port: str = ""
    baud: int = 0
    rate_hz: int = 0
    max_speed_age_s: float = 0.0
    present: bool = False
    extra: Mapping[str, str] = field(default_factory=dict)


#: Why a recording failed (``Closing.failure``): the CLI's exit status and message follow it.
FAILURES = ("", "source", "disk", "internal", "stalled")


@dataclass(frozen=True)
class Closing(_Document):
    """:data:`META_CLOSING`: how a part ended, written just before its summary.

    Counts are of the whole session up to this part. ``failure`` says what kind of fault ended a
    ``fail`` (disk/OS error, source, internal error, stall); ``queue_peak_s`` is the deepest the
    writer's queue went (seconds of data), against its bound ``queue_seconds``.
    """

    exit_status: str = ""
    reason: str = ""
    failure: str = ""
    session_id: str = ""
    part_index: int = 0
    parts: int = 0
    first_sample_time_ns: int = 0
    samples_per_channel: int = 0
    next_sample_index: int = 0
    lost_samples: int = 0
    gaps: int = 0
    overflows: int = 0
    nmea_lines: int = 0
    nmea_rejected: int = 0
    fixes: int = 0
    valid_fixes: int = 0
    events: int = 0
    marks: int = 0
    end_time_ns: int = 0
    queue_seconds: float = 0.0
    queue_peak_s: float = 0.0
    live_view_frames: int = 0
    live_view_dropped: int = 0
    extra: Mapping[str, str] = field(default_factory=dict)  # nmea_*, clock_* counters

    def __getitem__(self, key: str) -> str:
        """The record as written (``closing["exit_status"]``), for callers of the dict form."""
        return self.to_metadata()[key]

    def get(self, key: str, default: str | None = None) -> str | None:
        return self.to_metadata().get(key, default)

    def keys(self):
        return self.to_metadata().keys()

    def items(self):
        return self.to_metadata().items()

    def __iter__(self):
        return iter(self.to_metadata())

    def __contains__(self, key: object) -> bool:
        return key in self.to_metadata()


@dataclass(frozen=True)
class Event:
    """One ``/logger/event`` message (a fault or state change, recorded as data)."""

    time_ns: int
    kind: str
    message: str = ""
    source: str = ""
    sample_index: int = 0
    lost_samples: int = 0
    duration_s: float = 0.0
    tag: str = ""
    frequency_hz: float = 0.0
    repeat: int = 0

    def to_proto(self) -> "pb.LoggerEvent":
        return LoggerEvent(time_ns=int(self.time_ns), kind=event_kind_value(self.kind), message=self.message,
                           source=self.source, sample_index=int(self.sample_index), lost_samples=int(self.lost_samples),
                           duration_s=float(self.duration_s), tag=self.tag, frequency_hz=float(self.frequency_hz),
                           repeat=int(self.repeat))

    @classmethod
    def from_proto(cls, m: "pb.LoggerEvent") -> "Event":
        """Raises ValueError for an event kind this version does not know (the reader skips it)."""
        return cls(m.time_ns, event_kind_name(m.kind), m.message, m.source, m.sample_index, m.lost_samples,
                   m.duration_s, m.tag, m.frequency_hz, m.repeat)

    @classmethod
    def from_source(cls, ev: Any) -> "Event":
        """From a ``gps.events.SourceEvent`` (the sources' item)."""
        return cls(**{f.name: getattr(ev, f.name) for f in dataclasses.fields(cls) if hasattr(ev, f.name)})


def is_known_topic(topic: str) -> bool:
    return topic.startswith(BLOCK_TOPIC_PREFIXES) or topic in TOPIC_MESSAGES
