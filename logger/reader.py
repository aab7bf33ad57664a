"""Reading recordings: a part, or a session folder of parts, finished or cut short.

Parts are read with mcap's streaming reader, record by record, so a part without summary or
footer (killed recorder, power cut) yields every message of every complete chunk before the cut;
such a part is reported ``recovered``. Nothing here loads a whole session into memory: the
acceleration is iterated block by block.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import struct
import threading
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, ChunkIndex, Footer, Message, MessageIndex, Metadata
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from . import RecordingError
from . import format as fmt

FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, summary CRC

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class ChunkDamage:
    """A chunk (or a record between chunks) of a part that could not be read and was skipped."""

    path: Path
    offset: int  # of the chunk's record in the file
    reason: str  # "CRC mismatch", "decompression failed (...)", ...
    start_ns: int | None  # log times of its first and last message (None: unknown)
    end_ns: int | None
    channel_counts: dict[int, int] = field(default_factory=dict)  # messages per channel id (message index)
    messages: dict[str, int] = field(default_factory=dict)  # the same per topic (resolve())
    what: str = "chunk"

    def resolve(self, channels: Mapping[int, str]) -> None:
        self.messages = {channels.get(cid, f"channel {cid}"): n for cid, n in sorted(self.channel_counts.items())}

    def line(self) -> str:
        return f"damaged {self.what} at byte {self.offset} skipped ({self.reason})"


@dataclass
class PartInfo:
    path: Path
    recovered: bool = False  # read without summary/footer (cut short)
    error: str = ""  # why reading stopped early, when recovered
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    message_counts: dict[str, int] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    #: metadata name -> "ok", "unchecked" (no check: written before format 1.2) or "mismatch"
    integrity: dict[str, str] = field(default_factory=dict)
    #: records that failed their check: kept apart, never used as the part's metadata
    untrusted: dict[str, dict[str, str]] = field(default_factory=dict)
    #: chunks skipped because they could not be read (CRC, decompression, records)
    damage: list[ChunkDamage] = field(default_factory=list)
    #: the part's summary section as read (None: none usable), kept so that a second reading
    #: of the same part (Recording.channel_runs) need not parse it again
    summary: Summary | None = field(default=None, repr=False, compare=False)

    @property
    def config(self) -> bytes:
        return self.attachments.get(fmt.ATTACHMENT_CONFIG, b"")

    @property
    def session(self) -> dict[str, str]:
        return self.metadata.get(fmt.META_SESSION, {})

    @property
    def closing(self) -> dict[str, str] | None:
        return self.metadata.get(fmt.META_CLOSING)


@dataclass(frozen=True)
class BlockRecord:
    """One /accel block as read: samples as float32 m/s²."""

    channel: str
    log_time_ns: int
    first_sample_time_ns: int
    first_sample_index: int
    sample_rate_hz: float
    samples: np.ndarray
    speed_valid: bool
    speed_mps: float
    speed_age_s: float


@dataclass(frozen=True)
class ChannelRun:
    """Consecutive blocks of one channel read from one chunk, contiguous in sample index and at
    one rate, their samples decoded together (:func:`logger.format.block_samples_many`): the
    bulk form of :class:`BlockRecord` (no object per block). Block k starts at
    ``samples[block_offsets[k]]``, its first sample taken at ``block_times_ns[k]``."""

    channel: str
    first_sample_index: int
    sample_rate_hz: float
    samples: np.ndarray  # float32 m/s², read-only
    block_offsets: np.ndarray  # int64
    block_times_ns: np.ndarray  # int64

    def time_ns(self, pos: int) -> int:
        """Host time of ``samples[pos]``: its block's first-sample time + its offset in the
        block at the rate (as :class:`BlockRecord` readers compute it)."""
        k = int(np.searchsorted(self.block_offsets, pos, side="right")) - 1
        return int(self.block_times_ns[k]) + int(round((pos - int(self.block_offsets[k])) * 1e9 / self.sample_rate_hz))


def _runs(channel: str, payloads: list[bytes], scaling: fmt.Scaling | None) -> Iterator[ChannelRun]:
    """The runs of one chunk's blocks of one channel (a discontinuity in sample index or a
    change of rate starts a new run); ``scaling``: the channel's in this part (blocks of codes).
    Each block's fields are read once (a bytes field of a parsed message is a new copy at every
    access)."""
    parse = fmt.AccelBlock.FromString
    blocks: list[tuple[bytes, int, float, int, int]] = []  # (samples field, first index, rate, first-sample time, encoding)
    counts: list[int] = []
    end = rate = None
    for data in payloads:
        m = parse(data)
        samples, first, r = m.samples, m.first_sample_index, m.sample_rate_hz
        n = m.sample_count or len(samples) // 4
        if blocks and (first != end or r != rate):
            yield from _run(channel, blocks, counts, scaling)
            blocks, counts = [], []
        blocks.append((samples, first, r, m.first_sample_time_ns, m.encoding))
        counts.append(n)
        end, rate = first + n, r
    if blocks:
        yield from _run(channel, blocks, counts, scaling)


def _run(channel: str, blocks: list[tuple[bytes, int, float, int, int]], counts: list[int],
         scaling: fmt.Scaling | None) -> Iterator[ChannelRun]:
    x = fmt.samples_many([b[0] for b in blocks], [b[4] for b in blocks], scaling)
    if len(x) != sum(counts):  # a block whose sample_count does not match its samples: one run each
        for samples, first, r, t, enc in blocks:
            xi = fmt.samples_many([samples], [enc], scaling)
            yield ChannelRun(channel, first, r, xi, np.zeros(1, np.int64), np.array([t], np.int64))
        return
    offsets = np.zeros(len(blocks), np.int64)
    if len(blocks) > 1:
        np.cumsum(counts[:-1], out=offsets[1:])
    yield ChannelRun(channel, blocks[0][1], blocks[0][2], x, offsets, np.array([b[3] for b in blocks], np.int64))


@dataclass(frozen=True)
class FixRecord:
    log_time_ns: int
    gps_time_ns: int
    receive_time_ns: int
    valid: bool
    speed_known: bool
    speed_mps: float
    course_deg: float | None
    source: str
    quality: int
    satellites: int
    hdop: float
    epoch_receive_time_ns: int


@dataclass(frozen=True)
class PositionRecord:
    """One /gps/fix (foxglove.LocationFix): where the train was."""

    log_time_ns: int
    gps_time_ns: int
    lat: float
    lon: float
    alt_m: float


#: One /logger/event as read: the format's typed event (kept under its reader name).
EventRecord = fmt.Event


def part_paths(path: str | Path) -> list[Path]:
    """The parts of a recording: a part file itself, or the part-NNNN.mcap files of a folder."""
    p = Path(path)
    if p.is_dir():
        parts = sorted((q for q in p.iterdir() if fmt.PART_RE.match(q.name) and q.is_file()), key=lambda q: int(fmt.PART_RE.match(q.name)[1]))
        if not parts:
            raise RecordingError(f"{p}: no recording here (no part-NNNN.mcap files)")
        return parts
    if not p.exists():
        raise RecordingError(f"{p}: no such file or folder")
    return [p]


def _check_file(p: Path) -> None:
    try:
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if not head:
        raise RecordingError(f"{p}: empty file, not a recording")
    if head != MCAP_MAGIC[: len(head)] or len(head) < len(MCAP_MAGIC):
        raise RecordingError(f"{p}: not an MCAP file")


_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHANNEL_ID = struct.Struct("<H")
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, length
_OP_CHANNEL, _OP_MESSAGE, _OP_MESSAGE_INDEX = 0x04, 0x05, 0x07


_DCTX = threading.local()


def _zstd() -> "zstandard.ZstdDecompressor":
    """One decompression context per thread, reused (``zstandard.decompress`` makes one per
    call: about a fifth of a chunk's decompression at the recorder's chunk size; a context is
    not to be shared between threads)."""
    d = getattr(_DCTX, "d", None)
    if d is None:
        d = _DCTX.d = zstandard.ZstdDecompressor()
    return d


def _chunk_bytes(chunk: Chunk) -> bytes:
    """A chunk's records, decompressed and checked against its CRC."""
    if chunk.compression == "zstd":
        data = _zstd().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise McapError(f"unsupported chunk compression {chunk.compression!r}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError("chunk CRC mismatch (damaged chunk)")
    return data


def _chunk_messages(data: bytes, channels: dict[int, str], counts: dict[str, int], topics: set[str] | None,
                    known: Mapping[int, str] | None = None, raw: bool = False, raw_prefix: str | None = None,
                    sink: dict[str, list[bytes]] | None = None):
    """Parse a chunk's records directly (mcap's record objects cost most of a read otherwise):
    channels are noted, messages counted, and only those on ``topics`` are built. ``known``:
    the summary's channels, for a channel whose record was in a chunk that could not be read.
    ``raw``: (topic, payload bytes) instead of (topic, mcap Message); ``raw_prefix`` (with
    ``sink``): the payloads of every topic starting with it go to ``sink[topic]`` instead, in
    order, whatever ``topics`` says (one pass that routes a chunk's small messages and its
    samples)."""
    # cid -> [topic (None: not a known channel, skipped), its list in sink or None, wanted, count]:
    # resolved once per channel and chunk (cleared when a channel record changes the mapping),
    # messages counted per channel and added to ``counts`` by topic at the end
    routes: dict[int, list] = {}
    hunpack, munpack, cunpack = _RECORD_HEADER.unpack_from, _MESSAGE_HEADER.unpack_from, _CHANNEL_ID.unpack_from
    hsize, msize = _RECORD_HEADER.size, _MESSAGE_HEADER.size

    def route(cid: int) -> list:
        topic = channels.get(cid) or (known.get(cid) if known else None)
        to = sink.setdefault(topic, []) if sink is not None and raw_prefix and topic and topic.startswith(raw_prefix) else None
        return [topic, to, topics is None or topic in topics, 0]

    def count() -> None:
        for r in routes.values():
            if r[0] is not None and r[3]:
                counts[r[0]] = counts.get(r[0], 0) + r[3]
                r[3] = 0

    pos, n = 0, len(data)
    while pos < n:
        if pos + hsize > n:
            raise McapError("truncated record in chunk")
        op, length = hunpack(data, pos)
        body = pos + hsize
        pos = body + length
        if pos > n:
            raise McapError("record runs past the end of its chunk")
        if op == _OP_MESSAGE:
            if length < msize:  # a header shorter than a message's: struct.error where it runs past the chunk
                munpack(data, body)
            (cid,) = cunpack(data, body)
            r = routes.get(cid)
            if r is None:
                r = routes[cid] = route(cid)
            if r[0] is None:
                continue
            r[3] += 1
            if r[1] is not None:
                r[1].append(data[body + msize:pos])
            elif r[2]:
                if raw:
                    yield r[0], data[body + msize:pos]
                else:
                    cid, seq, log_time, publish_time = munpack(data, body)
                    yield r[0], Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=publish_time,
                                        data=data[body + msize:pos])
        elif op == _OP_CHANNEL:
            cid, _schema = struct.unpack_from("<HH", data, body)
            (size,) = struct.unpack_from("<I", data, body + 4)
            channels[cid] = data[body + 8:body + 8 + size].decode("utf-8")
            count()
            routes.clear()
        # schemas and unknown records: skipped by their length
    count()


class _StreamReader(StreamReader):
    """mcap's streaming reader with one record parsed in bulk: a message index's entries (16
    bytes each, a timestamp and an offset) are unpacked in one ``struct.iter_unpack`` instead of
    two Python reads per entry (mcap ``MessageIndex.read``), which cost about as much as the rest
    of a read together. Same records, same errors: the entries' bytes are read at once, as many
    whole entries as the stated length covers (mcap reads entries until it has passed it); fewer
    bytes than that raise ``EndOfFile`` or ``struct.error`` as mcap's reader would."""

    def _read_record(self, opcode: int, length: int):
        if opcode != _OP_MESSAGE_INDEX:
            return super()._read_record(opcode, length)
        stream = self._stream
        channel_id = stream.read2()
        records_length = stream.read4()
        want = -(-records_length // 16) * 16
        data = stream.read(want) if want else b""
        if want and not data:
            raise EndOfFile()
        if len(data) != want:
            raise struct.error(f"message index runs past the end of the file ({len(data)} of {want} bytes)")
        return MessageIndex(channel_id, list(struct.iter_unpack("<QQ", data)))


def _summary(f, size: int) -> Summary | None:
    """The part's summary section (chunk, metadata and attachment indexes, channels), or None:
    a part cut short has none, and a damaged summary is not used (the data section is read on
    its own then)."""
    try:
        if size < 2 * len(MCAP_MAGIC) + FOOTER_SIZE:
            return None
        return SeekingReader(f, record_size_limit=size).get_summary()
    except Exception:  # noqa: BLE001 - any failure: no usable summary
        return None
    finally:
        f.seek(0)


def _record_at(f, offset: int, size: int):
    """The one top-level record at ``offset`` (used only through the summary's indexes)."""
    f.seek(offset)
    return next(iter(_StreamReader(f, skip_magic=True, emit_chunks=True, record_size_limit=size).records))


def _index_counts(f, size: int, ci: ChunkIndex) -> dict[int, int]:
    """Messages per channel id in one chunk, from the message index records after it."""
    out: dict[int, int] = {}
    for cid, off in ci.message_index_offsets.items():
        try:
            rec = _record_at(f, off, size)
            if isinstance(rec, MessageIndex):
                out[cid] = len(rec.records)
        except Exception:  # noqa: BLE001 - the index is damaged too: count unknown
            pass
    return out


_STREAM_ERRORS = (McapError, struct.error, EOFError, ValueError, UnicodeDecodeError, zstandard.ZstdError, MemoryError,
                  OverflowError)


def read_messages(path: Path, info: PartInfo | None = None, *, topics: set[str] | None = None) -> Iterator[tuple[str, Message]]:
    """Yield (topic, message) of any MCAP file in file order; fills ``info`` (metadata,
    attachments, counts, integrity, damage) as it goes (:func:`read_batches`, message by message)."""
    for batch in read_batches(path, info, topics=topics):
        yield from batch


def read_batches(path: Path, info: PartInfo | None = None, *, topics: set[str] | None = None,
                 raw: bool = False, summary: Summary | None = None, raw_prefix: str | None = None,
                 on_samples=None) -> Iterator[list]:
    """The messages of any MCAP file in file order, a chunk's at a time: a list of (topic,
    message) per chunk (one per message outside chunks); ``raw``: (topic, payload bytes), no
    message objects. ``raw_prefix`` and ``on_samples``: the payloads of the topics starting with
    it are not in the lists but given to ``on_samples({topic: [payload, ...]})``, once per chunk
    that reads (or message outside chunks), before that chunk's list. Fills ``info`` (metadata, attachments, counts, integrity, damage) as it goes.

    Top-level records come from mcap's streaming reader (which yields a chunk only when it is
    complete: what makes a cut part recoverable); the records inside chunks are parsed here, a
    chunk at a time, so a chunk is given out whole or not at all. A chunk whose CRC,
    decompression or records fail is skipped and described in ``info.damage`` (with the message
    counts of its message index); a damaged record that breaks the stream itself (a changed
    length) is stepped over with the summary's chunk index, when the part has one. A part cut
    short (no summary) stops quietly at the cut: ``info.recovered`` says so."""
    _check_file(path)
    info = info if info is not None else PartInfo(path)
    channels: dict[int, str] = {}
    counts = info.message_counts
    complete = False
    size = path.stat().st_size
    with open(path, "rb") as f:
        summary = summary if summary is not None else _summary(f, size)
        info.summary = summary
        indexed = {ci.chunk_start_offset: ci for ci in summary.chunk_indexes} if summary else {}
        starts = sorted(indexed)
        known: dict[int, str] = {cid: ch.topic for cid, ch in summary.channels.items()} if summary else {}
        damaged: ChunkDamage | None = None  # the chunk just skipped (its message indexes follow)
        pos, skip_magic = 0, False
        while True:
            reader = _StreamReader(f, skip_magic=skip_magic, emit_chunks=True, record_size_limit=size)
            start = pos
            try:
                for rec in reader.records:
                    start, pos = pos, f.tell()
                    if isinstance(rec, MessageIndex):
                        if damaged is not None:
                            damaged.channel_counts[rec.channel_id] = len(rec.records)
                        continue
                    damaged = None
                    if isinstance(rec, Chunk):
                        if indexed and start not in indexed:
                            raise McapError(f"a chunk at offset {start} that the chunk index does not know")
                        try:
                            new: dict[str, int] = {}
                            sink: dict[str, list[bytes]] | None = {} if on_samples is not None else None
                            got = list(_chunk_messages(_chunk_bytes(rec), channels, new, topics, known, raw, raw_prefix, sink))
                        except _STREAM_ERRORS as exc:
                            ci = indexed.get(start)
                            damaged = ChunkDamage(path, start, _reason(exc),
                                                  ci.message_start_time if ci else rec.message_start_time,
                                                  ci.message_end_time if ci else rec.message_end_time)
                            info.damage.append(damaged)
                            log.debug("%s: %s", path, damaged.line())
                            continue
                        for t, c in new.items():
                            counts[t] = counts.get(t, 0) + c
                        if sink:
                            on_samples(sink)
                        if got:
                            yield got
                    elif isinstance(rec, Message):
                        topic = channels.get(rec.channel_id) or known.get(rec.channel_id)
                        if topic is None:
                            continue
                        counts[topic] = counts.get(topic, 0) + 1
                        if on_samples is not None and raw_prefix and topic.startswith(raw_prefix):
                            on_samples({topic: [rec.data]})
                        elif topics is None or topic in topics:
                            yield [(topic, rec.data if raw else rec)]
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec.topic
                    elif isinstance(rec, Metadata):
                        _add_metadata(info, rec.name, rec.metadata)
                    elif isinstance(rec, Attachment):
                        info.attachments[rec.name] = bytes(rec.data)
                    elif isinstance(rec, Footer):
                        complete = True
                break
            except _STREAM_ERRORS as exc:
                # A cut mid-record, garbage after the last complete chunk, or a damaged record
                # that broke the stream: with a chunk index, go on at the next chunk.
                # The record that failed began at or after ``start`` and before where the reading
                # stopped (a damaged length may have read far beyond it): the first indexed chunk
                # in between is the damaged one; none: a record between chunks.
                stop = max(f.tell(), start + 1)
                inside = [o for o in starts if start <= o < stop]
                ci = indexed[inside[0]] if inside else None
                at = ci.chunk_start_offset if ci else start
                nxt = next((o for o in starts if o > at), None)
                if not indexed:
                    info.error = f"{type(exc).__name__}: {exc}"
                    break
                d = ChunkDamage(path, at, _reason(exc), ci.message_start_time if ci else None,
                                ci.message_end_time if ci else None, _index_counts(f, size, ci) if ci else {})
                if ci is None:  # the stream broke on a record between chunks: what it held is unknown
                    d = dataclasses.replace(d, what="record")
                info.damage.append(d)
                log.debug("%s: %s", path, d.line())
                damaged = None
                if nxt is None:  # nothing but metadata and the (intact) summary after it
                    complete = True
                    break
                f.seek(nxt)
                pos, skip_magic = nxt, True
        if summary is not None:
            _fill_from_indexes(f, size, summary, info)
        for d in info.damage:
            d.resolve({**known, **channels})
    info.recovered = not complete or bool(info.error)


def _fill_from_indexes(f, size: int, summary: Summary, info: PartInfo) -> None:
    """Metadata and attachments the stream could not reach (a damaged record before them), read
    at their offsets in the summary's indexes."""
    for mi in summary.metadata_indexes:
        if mi.name not in info.metadata and mi.name not in info.untrusted:
            try:
                rec = _record_at(f, mi.offset, size)
                if isinstance(rec, Metadata):
                    _add_metadata(info, rec.name, rec.metadata)
            except Exception:  # noqa: BLE001 - damaged too: absent
                pass
    for ai in summary.attachment_indexes:
        if ai.name not in info.attachments:
            try:
                rec = _record_at(f, ai.offset, size)
                if isinstance(rec, Attachment):
                    info.attachments[rec.name] = bytes(rec.data)
            except Exception:  # noqa: BLE001
                pass


def _add_metadata(info: PartInfo, name: str, data: dict[str, str]) -> None:
    outcome, clean = fmt.check_metadata(name, data)
    info.integrity[name] = outcome
    if outcome == fmt.CHECK_MISMATCH:
        info.untrusted[name] = clean
        log.warning("%s: metadata %s fails its integrity check: its values are not used", info.path, name)
    else:
        info.metadata[name] = clean


def _reason(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if "CRC" in text:
        return "CRC mismatch"
    if isinstance(exc, zstandard.ZstdError) or "decompress" in text.lower() or "zstd" in text.lower():
        return f"decompression failed ({text})"
    return f"{type(exc).__name__}: {text}"


def iter_part(path: Path, info: PartInfo | None = None, *, topics: set[str] | None = None) -> Iterator[tuple[str, Message]]:
    """:func:`read_messages` of a carbody part; raises RecordingError if it is not one, or if it
    was written in a newer major format version (checked as soon as its session record is read,
    before any of its messages is given out)."""
    for batch in iter_part_batches(path, info, topics=topics):
        yield from batch


def iter_part_batches(path: Path, info: PartInfo | None = None, *, topics: set[str] | None = None,
                      raw: bool = False, summary: Summary | None = None, raw_prefix: str | None = None,
                      on_samples=None) -> Iterator[list]:
    """:func:`read_batches` of a carbody part, checked as :func:`iter_part` is."""
    info = info if info is not None else PartInfo(path)
    checked = False

    def session() -> dict[str, str] | None:
        return info.metadata.get(fmt.META_SESSION) or info.untrusted.get(fmt.META_SESSION)

    for item in read_batches(path, info, topics=topics, raw=raw, summary=summary, raw_prefix=raw_prefix,
                             on_samples=on_samples):
        if not checked and session() is not None:
            fmt.check_format_version(session().get("format_version", "1"), str(path))
            checked = True
        yield item
    s = session()
    if not checked and s is not None:
        fmt.check_format_version(s.get("format_version", "1"), str(path))
    if s is None:
        # The parser's own words ("unpack requires a buffer of 4 bytes") say nothing to a user:
        # what the file is, is said here; the parser's reason goes to the debug log.
        if info.error:
            log.debug("%s: reading stopped: %s", path, info.error)
        size = Path(path).stat().st_size
        raise RecordingError(f"{path}: not a carbody recording, or cut short before its session record "
                             f"({size} bytes, no {fmt.META_SESSION} metadata)")


def decode_block(topic: str, msg: Message, scaling: fmt.Scaling | None = None) -> BlockRecord:
    """One block; ``scaling``: its channel's (:meth:`Recording.scaling`), needed for blocks of codes."""
    m = fmt.AccelBlock.FromString(msg.data)
    return BlockRecord(
        channel=topic[len(fmt.ACCEL_TOPIC_PREFIX):], log_time_ns=msg.log_time, first_sample_time_ns=m.first_sample_time_ns,
        first_sample_index=m.first_sample_index, sample_rate_hz=m.sample_rate_hz, samples=fmt.block_samples(m, scaling),
        speed_valid=m.speed.valid, speed_mps=m.speed.speed_mps, speed_age_s=m.speed.age_s)


def decode_fix(msg: Message) -> FixRecord:
    m = fmt.GpsVelocity.FromString(msg.data)
    return FixRecord(msg.log_time, m.gps_time_ns, m.receive_time_ns, m.valid, m.speed_known, m.speed_mps,
                     m.course_deg if m.course_known else None, m.source, m.quality, m.satellites, m.hdop,
                     m.epoch_receive_time_ns or m.receive_time_ns)


def decode_position(msg: Message) -> PositionRecord:
    m = fmt.TOPIC_MESSAGES[fmt.TOPIC_FIX].FromString(msg.data)
    return PositionRecord(msg.log_time, m.timestamp.ToNanoseconds(), m.latitude, m.longitude, m.altitude)


def decode_event(msg: Message) -> EventRecord | None:
    """The event, or None for an event kind this version does not know (a newer minor version)."""
    try:
        return fmt.Event.from_proto(fmt.LoggerEvent.FromString(msg.data))
    except ValueError:
        return None


@dataclass(frozen=True)
class Loss:
    """What a recording lost to damage, for every command to show (docs/recording-format.md,
    "Damage and integrity"). Empty (``damaged`` False) for an intact recording; a part merely
    cut short is ``recovered``, not damaged."""

    chunks: int = 0  #: damaged chunks (or records between chunks) skipped
    seconds: float = 0.0  #: acceleration lost: the largest over channels of samples / rate
    spans_ns: tuple[tuple[int, int], ...] = ()  #: log-time range of each skipped chunk (where known)
    samples: Mapping[str, int] = field(default_factory=dict)  #: samples lost per channel
    fixes: int = 0  #: /gps/velocity records lost
    positions: int = 0  #: /gps/fix records lost
    nmea_lines: int = 0  #: /gps/nmea lines lost
    events: int = 0  #: /logger/event records lost
    #: metadata records failing their integrity check, "part-0000.mcap carbody.closing"
    untrusted: tuple[str, ...] = ()
    #: "ok" (every record checked), "unchecked" (some written without a check: before 1.2), "mismatch"
    integrity: str = fmt.CHECK_OK
    warnings: tuple[str, ...] = ()  #: one line each, for the commands to print

    @property
    def damaged(self) -> bool:
        return bool(self.chunks or self.untrusted)

    def to_json(self) -> dict:
        return {"damaged": self.damaged, "chunks": self.chunks, "seconds": self.seconds,
                "spans_ns": [list(x) for x in self.spans_ns], "samples": dict(self.samples), "fixes": self.fixes,
                "positions": self.positions, "nmea_lines": self.nmea_lines, "events": self.events,
                "untrusted_metadata": list(self.untrusted), "integrity": self.integrity, "warnings": list(self.warnings)}


class Recording:
    """A part or a session. Construction scans every part once (GPS fixes and positions, events,
    metadata); acceleration is streamed on demand by :meth:`blocks`. What damage made it lose
    is :attr:`loss`.

    ``keep_samples_bytes`` > 0: the same scan also decodes the acceleration of every channel into
    :class:`ChannelRun` s and keeps them while they total at most that many bytes, so that
    :meth:`channel_runs` need not read (decompress, parse) every chunk a second time (the
    analysis: one pass over the file). Beyond the budget the kept runs are dropped and
    :meth:`channel_runs` reads the parts again, as without it: memory stays bounded whatever
    the recording's length. Parts larger on disk than the budget are not kept from the start
    (their samples, decoded, are at least as large)."""

    def __init__(self, path: str | Path, *, keep_samples_bytes: int = 0):
        self.path = Path(path)
        self.parts: list[PartInfo] = []
        self.fixes: list[FixRecord] = []
        self.positions: list[PositionRecord] = []
        self.events: list[EventRecord] = []
        self.notes: list[str] = []  # what this reader ignored (newer minor version), said once
        small = {fmt.TOPIC_VELOCITY, fmt.TOPIC_EVENT, fmt.TOPIC_FIX}
        unknown_kinds = 0
        undecodable: dict[str, int] = {}
        # channel -> its runs in sample order across parts (None: not kept, read again)
        paths = part_paths(path)
        keep = keep_samples_bytes > 0 and sum(p.stat().st_size for p in paths) <= keep_samples_bytes
        # channel -> (part index, one chunk's payloads of it) in file order; decoded by channel_runs
        # with that part's scaling (a part's channel record may come after its first chunks)
        self._kept: dict[str, list[tuple[int, list[bytes]]] | None] | None = {} if keep else None
        self._kept_bytes, self._keep_budget = 0, keep_samples_bytes
        for p in paths:
            info = PartInfo(p)
            on_samples = functools.partial(self._keep, len(self.parts)) if self._kept is not None else None
            for batch in iter_part_batches(p, info, topics=small, raw_prefix=fmt.ACCEL_TOPIC_PREFIX, on_samples=on_samples):
                for topic, msg in batch:
                    try:
                        if topic == fmt.TOPIC_VELOCITY:
                            self.fixes.append(decode_fix(msg))
                        elif topic == fmt.TOPIC_FIX:
                            self.positions.append(decode_position(msg))
                        else:
                            ev = decode_event(msg)
                            if ev is None:
                                unknown_kinds += 1
                            else:
                                self.events.append(ev)
                    except Exception:  # noqa: BLE001 - a message that does not decode (a writer without chunk CRCs)
                        undecodable[topic] = undecodable.get(topic, 0) + 1
            self.parts.append(info)
        for topic, n in undecodable.items():
            self.notes.append(f"{n} message(s) on {topic} that do not decode skipped")
        if unknown_kinds:
            self.notes.append(f"{unknown_kinds} event(s) of a kind this carbody does not know ignored "
                              f"(written by format {self.session.get('format_version', '?')})")
        topics = sorted({t for pi in self.parts for t in pi.message_counts if not fmt.is_known_topic(t)})
        if topics:
            self.notes.append(f"topic(s) this carbody does not know ignored: {', '.join(topics)}")
        for note in self.notes:
            log.info("%s: %s", self.path, note)
        trust_notes = self._resolve_untrusted()
        ids = {pi.session.get("session_id") for pi in self.parts}
        if len(ids) > 1:
            raise RecordingError(f"{self.path}: parts of different sessions mixed in one folder ({', '.join(sorted(map(str, ids)))})")
        self.fixes.sort(key=lambda r: r.receive_time_ns)
        self.loss = self._loss(trust_notes)
        for w in self.loss.warnings:
            log.warning("%s", w)

    def _keep(self, part: int, per_topic: dict[str, list[bytes]]) -> None:
        """A chunk's acceleration messages of part ``part``, kept per channel (undecoded: :meth:`channel_runs`
        decodes them with the part's scaling) while within the budget; beyond it nothing is kept
        (read again later)."""
        kept = self._kept
        if kept is None:
            return
        got = 0
        skip = len(fmt.ACCEL_TOPIC_PREFIX)
        for topic, payloads in per_topic.items():
            runs = kept.setdefault(topic[skip:], [])
            if runs is None:
                continue
            runs.append((part, payloads))
            got += sum(map(len, payloads))  # about the decoded float32 samples' size (4 B per sample either way)
        self._kept_bytes += got
        if self._kept_bytes > self._keep_budget:  # over budget: read again later, as without keeping
            log.debug("%s: acceleration over %d bytes: not kept", self.path, self._keep_budget)
            self._kept = None

    def _resolve_untrusted(self) -> list[str]:
        """Metadata that failed its check is not used: an intact copy from another part of the
        session replaces it (every part repeats the metadata), a closing record stays absent
        (the part reads as not closed), anything else is refused in one line."""
        notes = []
        for pi in self.parts:
            for name, bad in pi.untrusted.items():
                where = f"{pi.path.name}: metadata {name} fails its integrity check (changed since it was written)"
                if name == fmt.META_CLOSING:
                    notes.append(f"{where}: its values are not used (the part reads as not closed)")
                    continue
                sid = bad.get("session_id") if name == fmt.META_SESSION else None
                copy = next((q for q in self.parts if q is not pi and name in q.metadata
                             and (sid is None or q.metadata[name].get("session_id") == sid)), None)
                if copy is None:
                    raise RecordingError(f"{pi.path}: metadata {name} fails its integrity check (changed since it was "
                                         f"written) and no other part holds an intact copy: its values cannot be trusted")
                good = dict(copy.metadata[name])
                if name == fmt.META_SESSION:
                    m = fmt.PART_RE.match(pi.path.name)
                    good["part_index"] = m[1].lstrip("0") or "0" if m else bad.get("part_index", "0")
                pi.metadata[name] = good
                notes.append(f"{where}: the intact copy in {copy.path.name} is used")
        return notes

    def _loss(self, trust_notes: list[str]) -> Loss:
        outcomes = {o for pi in self.parts for o in pi.integrity.values()}
        integrity = (fmt.CHECK_MISMATCH if fmt.CHECK_MISMATCH in outcomes
                     else fmt.CHECK_UNCHECKED if fmt.CHECK_UNCHECKED in outcomes else fmt.CHECK_OK)
        untrusted = tuple(f"{pi.path.name} {name}" for pi in self.parts for name in pi.untrusted)
        damage = [d for pi in self.parts for d in pi.damage]
        if not damage:
            return Loss(untrusted=untrusted, integrity=integrity, warnings=tuple(trust_notes))
        topics_lost: dict[str, int] = {}
        for d in damage:
            for t, n in d.messages.items():
                topics_lost[t] = topics_lost.get(t, 0) + n
        samples = self._samples_lost()
        rate = self.session_start.sample_rate_hz or 0.0
        seconds = max(samples.values(), default=0) / rate if rate else 0.0
        warnings = list(trust_notes)
        for pi in self.parts:
            if not pi.damage:
                continue
            reasons = ", ".join(sorted({d.reason for d in pi.damage}))
            lost = {t: sum(d.messages.get(t, 0) for d in pi.damage) for t in (fmt.TOPIC_VELOCITY, fmt.TOPIC_EVENT, fmt.TOPIC_NMEA)}
            part_samples = self._samples_lost([pi])
            n = max(part_samples.values(), default=0)
            warnings.append(f"{pi.path.name}: {len(pi.damage)} damaged chunk(s) skipped ({reasons}): "
                            f"{n / rate if rate else 0.0:.1f} s of acceleration ({n} samples per channel), "
                            f"{lost[fmt.TOPIC_VELOCITY]} fix(es), {lost[fmt.TOPIC_EVENT]} event(s), "
                            f"{lost[fmt.TOPIC_NMEA]} NMEA line(s) lost; the rest was read")
        return Loss(chunks=len(damage), seconds=seconds,
                    spans_ns=tuple((d.start_ns, d.end_ns) for d in damage if d.start_ns is not None and d.end_ns is not None),
                    samples=samples, fixes=topics_lost.get(fmt.TOPIC_VELOCITY, 0), positions=topics_lost.get(fmt.TOPIC_FIX, 0),
                    nmea_lines=topics_lost.get(fmt.TOPIC_NMEA, 0), events=topics_lost.get(fmt.TOPIC_EVENT, 0),
                    untrusted=untrusted, integrity=integrity, warnings=tuple(warnings))

    def _samples_lost(self, parts: list[PartInfo] | None = None) -> dict[str, int]:
        """Samples per channel that damaged chunks took, in the damaged parts only: the part's
        sample range (from the previous part's closing ``next_sample_index``, or 0 for part 0,
        to its own closing's) less the samples read and the losses its readable GAP/OVERFLOW
        events account for; at least the lost blocks the message index counts times the
        median block length (a part without a usable closing record)."""
        out = {c: 0 for c in self.channels}
        losses = self.losses()
        for k, pi in enumerate(self.parts):
            if not pi.damage or (parts is not None and pi not in parts):
                continue
            blocks: dict[str, list[tuple[int, int]]] = {c: [] for c in self.channels}
            want = {fmt.accel_topic(c): c for c in self.channels}
            for t, msg in iter_part(pi.path, PartInfo(pi.path), topics=set(want)):
                m = fmt.AccelBlock.FromString(msg.data)
                blocks[want[t]].append((m.first_sample_index, m.sample_count or len(m.samples) // 4))
            prev = self.parts[k - 1].closing if k > 0 else None
            for c, bl in blocks.items():
                first_end = [b[0] for b in bl], [b[0] + b[1] for b in bl]
                lo: int | None = None
                if prev and prev.get("next_sample_index", "").isdigit():
                    lo = int(prev["next_sample_index"])
                elif pi.session.get("part_index", "") in ("0", ""):
                    lo = 0
                elif bl:
                    lo = min(first_end[0])
                hi = int(pi.closing["next_sample_index"]) if pi.closing and pi.closing.get("next_sample_index", "").isdigit() else (
                    max(first_end[1]) if bl else lo)
                read = sum(b[1] for b in bl)
                missing = 0
                if lo is not None and hi is not None:
                    accounted = sum(e.lost_samples for e in losses if lo <= e.sample_index < hi)
                    missing = max(0, hi - lo - read - accounted)
                median = int(np.median([b[1] for b in bl])) if bl else 0
                est = sum(d.messages.get(fmt.accel_topic(c), 0) for d in pi.damage) * median
                out[c] += max(missing, est)
        return out

    @property
    def session(self) -> dict[str, str]:
        return self.parts[0].session

    @property
    def session_start(self) -> fmt.SessionStart:
        """The typed session record (:class:`logger.format.SessionStart`)."""
        return fmt.SessionStart.from_metadata(self.session)

    @property
    def closing_record(self) -> fmt.Closing | None:
        """The typed closing record of the last part (None: the part was cut short)."""
        c = self.closing
        return None if c is None else fmt.Closing.from_metadata(c)

    def channel_chain(self, channel: str) -> fmt.ChannelChain:
        return fmt.ChannelChain.from_metadata(self.channel_metadata(channel))

    @property
    def format_version(self) -> tuple[int, int]:
        return fmt.parse_format_version(self.session.get("format_version", "1"))

    @property
    def marks(self) -> list[EventRecord]:
        """The operator's markers (MARK events: ``tag`` = kind, ``message`` = text)."""
        return [e for e in self.events if e.kind == "MARK"]

    @property
    def recovered(self) -> bool:
        return any(p.recovered for p in self.parts)

    @property
    def closing(self) -> dict[str, str] | None:
        return self.parts[-1].closing

    @property
    def config(self) -> dict:
        try:
            return json.loads(self.session.get("config_json", "{}"))
        except json.JSONDecodeError:
            return {}

    @property
    def channels(self) -> list[str]:
        names = [c for c in self.session.get("channels", "").split(",") if c]
        return names

    def channel_metadata(self, channel: str) -> dict[str, str]:
        return self.parts[0].metadata.get(fmt.META_CHANNEL_PREFIX + channel, {})

    def message_count(self, topic: str) -> int:
        return sum(p.message_counts.get(topic, 0) for p in self.parts)

    def scaling(self, channel: str, part: PartInfo | None = None) -> fmt.Scaling | None:
        """The channel's code scaling in ``part`` (default the first; format 2.0: recorded once per
        part), None for float samples; RecordingError in one line if malformed."""
        key = fmt.META_CHANNEL_PREFIX + channel
        pi = part if part is not None else self.parts[0]
        if key not in pi.metadata:  # a part whose channel record was lost: another part's copy
            pi = next((q for q in self.parts if key in q.metadata), pi)
        try:
            return fmt.ChannelChain.from_metadata(pi.metadata.get(key, {})).scaling
        except ValueError as exc:
            raise RecordingError(f"{pi.path}: channel {channel}: its scaling is malformed ({exc})") from None

    def blocks(self, channel: str) -> Iterator[BlockRecord]:
        """The blocks of one channel in sample order, across parts."""
        topic = fmt.accel_topic(channel)
        for p in self.parts:
            scaling = self.scaling(channel, p)
            for t, msg in iter_part(p.path, PartInfo(p.path), topics={topic}):
                yield decode_block(t, msg, scaling)

    def channel_runs(self, channel: str) -> Iterator[ChannelRun]:
        """The samples of one channel in sample order, across parts, in bulk: a
        :class:`ChannelRun` per chunk (more where the blocks of a chunk are not contiguous).
        The same samples, indices and times as :meth:`blocks`, without an object per block.
        Runs kept by the construction's scan (``keep_samples_bytes``) are given out by the first
        call and let go; a later call reads the parts again."""
        kept = self._kept.get(channel, []) if self._kept is not None else None
        if kept is not None:  # kept by the construction's scan (keep_samples_bytes): given out once,
            self._kept[channel] = None  # each chunk let go as it is decoded (a second reading reads the parts)
            scalings: dict[int, fmt.Scaling | None] = {}
            kept.reverse()
            while kept:
                part, payloads = kept.pop()
                if part not in scalings:
                    scalings[part] = self.scaling(channel, self.parts[part])
                yield from _runs(channel, payloads, scalings[part])
            return
        topic = fmt.accel_topic(channel)
        for p in self.parts:
            scaling = self.scaling(channel, p)
            for batch in iter_part_batches(p.path, PartInfo(p.path), topics={topic}, raw=True, summary=p.summary):
                yield from _runs(channel, [d for _, d in batch], scaling)

    def gaps(self) -> list[EventRecord]:
        return [e for e in self.events if e.kind == "GAP"]

    def losses(self) -> list[EventRecord]:
        """Every loss of samples: GAP (the source lost them) and OVERFLOW (dropped at the
        recorder's full queue), each with its exact ``sample_index`` and ``lost_samples``."""
        return [e for e in self.events if e.kind in ("GAP", "OVERFLOW")]


def load_channel(recording: Recording, channel: str) -> tuple[np.ndarray, np.ndarray]:
    """All samples of one channel with their sample indices (for tests and small recordings)."""
    idx, data = [], []
    for b in recording.blocks(channel):
        idx.append(np.arange(b.first_sample_index, b.first_sample_index + len(b.samples), dtype=np.int64))
        data.append(b.samples)
    if not data:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    return np.concatenate(idx), np.concatenate(data)
