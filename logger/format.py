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
#: 2.0: ``AccelBlock.samples`` may hold the converter's integer codes (``AccelBlock.encoding``
#: INT32_ZIGZAG_DELTA) with the channel's scaling in its metadata (:class:`Scaling`): a 1.x reader
#: would read those bytes as float32, hence the major version.
FORMAT_VERSION = "2.0"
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


# --------------------------------------------------------------------------- samples
#: ``AccelBlock.encoding`` values (the enum ``carbody.v1.SampleEncoding``): float32 in the
#: channel's unit (every 1.x file; imports and other loggers), or the converter's int32 codes,
#: as differences, byte-shuffled (format 2.0; needs the channel's :class:`Scaling`).
FLOAT32 = pb.FLOAT32
INT32_ZIGZAG_DELTA = pb.INT32_ZIGZAG_DELTA
#: The same in a channel's metadata (``sample_encoding``; absent = float32).
ENCODING_NAMES = {FLOAT32: "float32", INT32_ZIGZAG_DELTA: "int32-zigzag-delta"}


def pack_samples(samples) -> bytes:
    """Samples of one channel as packed little-endian float32 (m/s²)."""
    return np.ascontiguousarray(samples, dtype="<f4").tobytes()


def unpack_samples(data: bytes) -> np.ndarray:
    """A FLOAT32 payload (every 1.x block) as float32, without a copy."""
    return np.frombuffer(data, dtype="<f4")


def pack_codes(codes) -> bytes:
    """Codes of one channel as an INT32_ZIGZAG_DELTA payload: the first code, then each code
    minus the one before (int32, wrapping: lossless for every int32), zigzag-mapped (0, −1, 1,
    −2, … → 0, 1, 2, 3, …: a small difference of either sign has zero high bytes), as
    little-endian uint32, byte-shuffled (the n lowest bytes, then the n second, third and
    highest). The differences of a signal sampled far above its content are small, and the
    shuffle puts their zero high bytes together for the chunk's zstd: 1.26 B/sample on the
    simulated train at 2 kS/s against 1.84 for the codes shuffled alone, 1.49 against 1.65 on the
    fake DAQ's 50 kS/s waveform, and zstd runs faster on it (docs/recording-format.md)."""
    c = np.ascontiguousarray(codes, dtype="<i4").reshape(-1)
    d = np.empty_like(c)
    if c.size:
        d[0] = c[0]
        np.subtract(c[1:], c[:-1], out=d[1:])
    z = (d << 1) ^ (d >> 31)
    return z.view(np.uint8).reshape(-1, 4).T.tobytes()


def pack_codes_rows(codes) -> list[bytes]:
    """:func:`pack_codes` of every row of a (channels, n) array of codes, in one go (the
    recorder's path: one set of NumPy operations per block of all channels, in place, the
    shuffle plane by plane)."""
    c = np.ascontiguousarray(codes, dtype="<i4")
    if c.ndim != 2:
        raise ValueError("pack_codes_rows() takes a (channels, n) array")
    nch, n = c.shape
    z = np.empty_like(c)
    if n:
        z[:, 0] = c[:, 0]
        np.subtract(c[:, 1:], c[:, :-1], out=z[:, 1:])
    sign = z >> 31
    np.left_shift(z, 1, out=z)
    np.bitwise_xor(z, sign, out=z)
    zb = z.view(np.uint8).reshape(nch, n, 4)
    planes = np.empty((nch, 4, n), np.uint8)
    for k in range(4):
        planes[:, k, :] = zb[:, :, k]
    return [planes[i].tobytes() for i in range(nch)]


def _unzigzag_inplace(z: np.ndarray) -> np.ndarray:
    """uint32 zigzag values → the int32 differences, in place (returned as an int32 view)."""
    sign = z & np.uint32(1)
    np.negative(sign, out=sign)  # 0 or 0xFFFFFFFF
    z >>= np.uint32(1)
    z ^= sign
    return z.view(np.int32)


def unpack_codes(data: bytes) -> np.ndarray:
    """An INT32_ZIGZAG_DELTA payload as int32 codes (a new array)."""
    b = np.frombuffer(data, dtype=np.uint8)
    z = np.ascontiguousarray(b.reshape(4, -1).T).view("<u4").reshape(-1)
    return np.cumsum(_unzigzag_inplace(z), dtype=np.int32)


@dataclass(frozen=True)
class Scaling:
    """How a channel's codes become its unit (format 2.0), recorded once per part in the
    channel's metadata: ``value = polynomial(code) / volts_per_unit`` with

    - ``coefficients``: the device scaling coefficients, code → volts, in ascending powers
      (``c0 + c1·code + c2·code² + …``), as NI-DAQmx gives them for the channel
      (``AI.DevScalingCoeff``, nidaqmx ``ai_dev_scaling_coeff``: "coefficients of a polynomial
      equation that NI-DAQmx uses to scale values from the native format of the device to
      volts", NI-DAQmx C Reference);
    - ``volts_per_unit``: the sensor's sensitivity, V per unit (V per m/s² for acceleration).

    Evaluated in float64 (Horner's scheme from the highest coefficient, exactly as
    ``numpy.polynomial.polynomial.polyval``; trailing zero coefficients change no value), divided
    by ``volts_per_unit`` and rounded once to float32: a 24-bit code is exact in float32, and the
    float32 value keeps every code apart.
    """

    coefficients: tuple[float, ...]
    volts_per_unit: float

    def __post_init__(self) -> None:
        if not self.coefficients or not all(np.isfinite(self.coefficients)):
            raise ValueError(f"scaling coefficients must be finite numbers, got {self.coefficients!r}")
        if not (np.isfinite(self.volts_per_unit) and self.volts_per_unit > 0):
            raise ValueError(f"volts per unit must be > 0, got {self.volts_per_unit!r}")

    def to_metadata(self) -> dict[str, str]:
        return {"scale_coefficients": ",".join(repr(float(c)) for c in self.coefficients),
                "scale_volts_per_unit": repr(float(self.volts_per_unit))}

    @classmethod
    def from_metadata(cls, data: Mapping[str, str]) -> "Scaling | None":
        """The scaling of a channel's metadata; None when it has none (1.x, float channels).
        Raises ValueError for a malformed one."""
        text = str(data.get("scale_coefficients", "") or "").strip()
        if not text:
            return None
        return cls(tuple(float(x) for x in text.split(",")), float(data.get("scale_volts_per_unit", "") or "nan"))

    def values(self, codes: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """float32 values of int codes (any shape)."""
        codes = np.asarray(codes)
        out = np.empty(codes.shape, np.float32) if out is None else out
        c = list(self.coefficients)
        while len(c) > 1 and c[-1] == 0.0:
            c.pop()
        flat_in, flat_out = codes.reshape(-1), out.reshape(-1)
        step = 1 << 16  # float64 temporaries that stay in cache
        for i in range(0, flat_in.size, step):
            x = flat_in[i:i + step].astype(np.float64)
            acc = np.full(x.shape, c[-1])
            for ci in c[-2::-1]:
                acc *= x
                acc += ci
            acc /= self.volts_per_unit
            flat_out[i:i + step] = acc
        return out

    def quantise(self, values: np.ndarray, bits: int = 24) -> np.ndarray:
        """int32 codes of values in the unit, as a converter of ``bits`` bits with this (linear)
        scaling would give them: rounded to the nearest code, clipped to the code range. For
        the simulated sources and the fake DAQ; a real module's codes come from the driver."""
        if len(self.coefficients) > 2 and any(self.coefficients[2:]):
            raise ValueError("quantise() inverts a linear scaling only")
        c0, c1 = self.coefficients[0], (self.coefficients[1] if len(self.coefficients) > 1 else 0.0)
        volts = np.asarray(values, dtype=np.float64) * self.volts_per_unit
        lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        return np.clip(np.rint((volts - c0) / c1), lo, hi).astype(np.int32)


def _need_scaling(scaling: "Scaling | None") -> Scaling:
    if scaling is None:
        from . import RecordingError

        raise RecordingError("a block holds integer codes but its channel has no scaling "
                             "(carbody.channel.<name> scale_coefficients): its values cannot be known")
    return scaling


def _unknown_encoding(value: int):
    from . import RecordingError

    return RecordingError(f"a block's sample encoding {value} is unknown to this carbody "
                          f"(it knows {', '.join(ENCODING_NAMES.values())}): upgrade carbody to read it")


def block_codes(msg: "pb.AccelBlock") -> np.ndarray:
    """The int32 codes of an INT32_ZIGZAG_DELTA block (exactly as the converter gave them)."""
    if msg.encoding != INT32_ZIGZAG_DELTA:
        raise ValueError("block_codes() of a block without codes (FLOAT32)")
    return unpack_codes(msg.samples)


def block_samples(msg: "pb.AccelBlock", scaling: "Scaling | None") -> np.ndarray:
    """A parsed AccelBlock's samples in the channel's unit (m/s²), float32: a FLOAT32 payload
    as it is (a view), codes through ``scaling`` (the channel's :class:`Scaling`; None for a
    channel without one: a block of codes then raises ``RecordingError`` in one line)."""
    enc = msg.encoding
    if enc == FLOAT32:
        return unpack_samples(msg.samples)
    if enc == INT32_ZIGZAG_DELTA:
        return _need_scaling(scaling).values(unpack_codes(msg.samples))
    raise _unknown_encoding(enc)


def codes_many(payloads: "typing.Sequence[bytes]") -> np.ndarray:
    """The codes of consecutive INT32_ZIGZAG_DELTA payloads (blocks' ``samples``), concatenated (see
    :func:`block_samples_many`): one join, one un-shuffle per run of equal-length blocks, the
    zigzag undone, the
    first difference of each block made relative to the previous block's last code (that
    block's sum of differences), one cumulative sum."""
    if not payloads:
        return np.zeros(0, np.int32)
    lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads)) // 4
    raw = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    d = np.empty(int(lengths.sum()), np.int32)
    # Runs of blocks of one length are un-shuffled in one reshape each (normally the whole list:
    # blocks are of one length but for a short last block or a partial read).
    cuts = np.flatnonzero(np.diff(lengths)) + 1
    run_starts = np.concatenate(([0], cuts))
    run_ends = np.concatenate((cuts, [len(lengths)]))
    offsets = np.concatenate(([0], np.cumsum(lengths)))
    for a, b in zip(run_starts.tolist(), run_ends.tolist()):
        n, lo, hi = int(lengths[a]), int(offsets[a]), int(offsets[b])
        if n == 0:
            continue
        planes = raw[4 * lo:4 * hi].reshape(b - a, 4, n)
        dst = d[lo:hi].view(np.uint8).reshape(b - a, n, 4)
        group = max(1, (1 << 16) // n)  # ~64 k samples at a time: stays in cache; plane by plane is 2× a transpose
        for g in range(0, b - a, group):
            for k in range(4):
                dst[g:g + group, :, k] = planes[g:g + group, k, :]
    step = 1 << 16
    u = d.view(np.uint32)
    for i in range(0, u.size, step):  # in cache-sized pieces
        _unzigzag_inplace(u[i:i + step])
    nonempty = lengths > 0
    starts = offsets[:-1][nonempty]
    if starts.size > 1:
        last = np.add.reduceat(d, starts, dtype=np.int32)  # each block's last code (wrapping int32)
        d[starts[1:]] -= last[:-1]
    return np.cumsum(d, dtype=np.int32, out=d)  # in place: no second array to fault in


def block_codes_many(msgs: "typing.Sequence[pb.AccelBlock]") -> np.ndarray:
    """:func:`codes_many` of consecutive parsed INT32_ZIGZAG_DELTA blocks."""
    return codes_many([m.samples for m in msgs])


def block_samples_many(msgs: "typing.Sequence[pb.AccelBlock]", scaling: "Scaling | None") -> np.ndarray:
    """:func:`block_samples` of a list of consecutive parsed AccelBlock messages of one channel,
    concatenated (float32, m/s²): :func:`samples_many` of their payloads and encodings."""
    return samples_many([m.samples for m in msgs], [m.encoding for m in msgs], scaling)


def samples_many(payloads: "typing.Sequence[bytes]", encodings: "typing.Sequence[int]",
                 scaling: "Scaling | None") -> np.ndarray:
    """The samples of consecutive blocks of one channel — their ``samples`` payloads and
    ``encoding`` values, in order — concatenated (float32, m/s²) and decoded in one go (one
    join, one view or un-shuffle per run of equal-length blocks, one scaling), with no
    per-block NumPy work (logger.reader's bulk channel path). Blocks of both encodings in one
    list (not written by carbody) are decoded one by one."""
    if not payloads:
        return np.zeros(0, np.float32)
    kinds = set(encodings)
    if kinds == {FLOAT32}:
        return np.frombuffer(b"".join(payloads), dtype="<f4")
    if kinds == {INT32_ZIGZAG_DELTA}:
        return _need_scaling(scaling).values(codes_many(payloads))
    bad = kinds - set(ENCODING_NAMES)
    if bad:
        raise _unknown_encoding(min(bad))
    out = [unpack_samples(d) if e == FLOAT32 else _need_scaling(scaling).values(unpack_codes(d))
           for d, e in zip(payloads, encodings)]
    return np.concatenate(out).astype(np.float32, copy=False)


def encode_accel_block(
    *,
    first_sample_time_ns: int,
    first_sample_index: int,
    sample_rate_hz: float,
    samples=None,
    speed_valid: bool,
    speed_mps: float,
    speed_age_s: float,
    codes=None,
    codes_payload: bytes | None = None,
) -> bytes:
    """One serialised AccelBlock: of ``codes`` (the converter's int codes: INT32_ZIGZAG_DELTA) when
    given (or ``codes_payload``, already packed by :func:`pack_codes_rows`), else of ``samples``
    (float32 in the channel's unit: FLOAT32)."""
    if codes_payload is not None:
        packed, encoding = codes_payload, INT32_ZIGZAG_DELTA
    elif codes is not None:
        packed, encoding = pack_codes(codes), INT32_ZIGZAG_DELTA
    else:
        packed, encoding = pack_samples(samples), FLOAT32
    msg = AccelBlock(
        first_sample_time_ns=int(first_sample_time_ns),
        first_sample_index=int(first_sample_index),
        sample_rate_hz=float(sample_rate_hz),
        samples=packed,
        sample_count=len(packed) // 4,
        speed=SpeedTag(valid=bool(speed_valid), speed_mps=float(speed_mps), age_s=float(speed_age_s)),
        encoding=encoding,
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
    # Format 2.0: how the channel's blocks hold their samples ("float32", "int32-zigzag-delta"; ""
    # in 1.x files = float32) and, for codes, their scaling (:class:`Scaling`, once per part).
    sample_encoding: str = ""
    scale_coefficients: str = ""  # code → volts, ascending powers, comma-separated (repr floats)
    scale_volts_per_unit: float = 0.0  # V per unit (m/s²); 0 = no scaling
    extra: Mapping[str, str] = field(default_factory=dict)

    @property
    def scaling(self) -> "Scaling | None":
        """The channel's :class:`Scaling`, or None (float samples); ValueError if malformed."""
        return Scaling.from_metadata({"scale_coefficients": self.scale_coefficients,
                                      "scale_volts_per_unit": repr(self.scale_volts_per_unit)})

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
