"""Bytes to NMEA sentences: framing and strict parsing (pure, no I/O).

CONTRACT (used by logger.recorder; implemented by the GPS issue):

- ``RawLine(receive_time_ns, data)``: one line as received, without its line ending.
- ``LineFramer().feed(data: bytes) -> list[bytes]`` splits a byte stream into lines across
  reads (CRLF or LF; NUL bytes, UBX binary and run-together sentences handled);
  ``flush() -> list[bytes]`` returns what is left.
- ``parse_sentence(line: bytes)`` -> a pynmea2 sentence, or raises ``NmeaRejected`` with a
  ``reason`` attribute (a key of the rejection counters).

Framing rules (what a serial port and a capture file really contain, see docs/gps.md):

- A line ends at LF; a trailing CR is removed. Empty lines are dropped (counted).
- A NUL byte ends the current line (it is never part of a sentence; a sentence cut by NULs
  then fails its checksum instead of being glued back together).
- A ``$`` in the middle of a line starts a new line: two sentences run together (an
  unterminated sentence followed by a complete one) become two lines; the first then fails
  for lack of a checksum.
- A UBX frame (``b5 62`` class id length payload ck_a ck_b) with a correct Fletcher checksum is
  skipped as a whole (its payload may contain LF, NUL and ``$``), ending the current line.
  A ``b5 62`` whose frame does not check out is ordinary (garbage) data.
- A line longer than :data:`MAX_LINE_BYTES` without an LF (wrong baud rate, binary noise) is
  cut there: its first :data:`MAX_LINE_BYTES` bytes are returned (they reach the recording),
  the rest up to the next line boundary (LF, NUL, ``$``, UBX frame) is discarded and counted
  (``discarded_bytes``). Memory stays bounded and the work is linear in the input, however
  long the line (every byte is looked at a bounded number of times).
- ``#`` lines (comments in capture files) are returned as lines; :func:`parse_sentence`
  rejects them with reason ``"comment"``.

Every byte that is not part of a skipped UBX frame, a line ending or the discarded excess of an
over-long line ends up in some returned line, so the recording keeps the raw material for a
later re-parse.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import pynmea2

from gps import GpsError

#: NMEA 0183's longest sentence: 82 characters including ``$`` and CRLF (NMEA 0183 v4.10 §5.3).
NMEA_MAX_SENTENCE_BYTES = 82
#: Longest line the framer keeps: the rest of a longer line (wrong baud rate, binary noise, a
#: missing LF) is discarded up to the next line boundary and counted (``cut_lines``,
#: ``discarded_bytes``). Slack over the standard's 82 for proprietary sentences: MediaTek's
#: ``$PMTKCHN`` is 203 bytes in gpsd's mtk-3301 capture.
MAX_LINE_BYTES = 256
#: Longest sentence accepted, without line ending. NMEA 0183 says 80 (82 with CRLF); some
#: receivers exceed it slightly (long proprietary sentences), so allow a margin.
MAX_SENTENCE_CHARS = 120
#: Largest UBX payload the framer waits for (MON-VER is 160+30n; NAV-SAT up to ~1 kB).
MAX_UBX_PAYLOAD = 4096

#: Rejection reasons (keys of the rejection counters), in the order they are checked.
REJECTION_REASONS = (
    "comment",
    "not_nmea",
    "too_long",
    "no_checksum",
    "bad_checksum",
    "unknown_type",
    "malformed",
    "bad_field",
)


class NmeaRejected(GpsError, ValueError):
    """A line that is not an acceptable NMEA sentence. ``reason`` is a key of the counters."""

    def __init__(self, reason: str, message: str = ""):
        super().__init__(f"{reason}: {message}" if message else reason)
        self.reason = reason


@dataclass(frozen=True)
class RawLine:
    """One line as received, without its line ending; ``receive_time_ns`` is the host clock."""

    receive_time_ns: int
    data: bytes


_SPECIAL = re.compile(rb"[\n\x00$\xb5]")


def ubx_checksum(body: bytes) -> bytes:
    """8-bit Fletcher checksum of a UBX frame body (class, id, length, payload)."""
    a = b = 0
    for byte in body:
        a = (a + byte) & 0xFF
        b = (b + a) & 0xFF
    return bytes((a, b))


def ubx_frame(msg_class: int, msg_id: int, payload: bytes) -> bytes:
    """A complete UBX frame (sync chars, header, payload, checksum)."""
    body = bytes((msg_class, msg_id)) + len(payload).to_bytes(2, "little") + payload
    return b"\xb5\x62" + body + ubx_checksum(body)


class LineFramer:
    """Split a byte stream into lines across reads; see the module docstring for the rules.

    ``counters``: ``bytes``, ``lines``, ``empty_lines``, ``nul_bytes``, ``ubx_frames``,
    ``ubx_bytes``, ``split_lines`` (a ``$`` started a new line), ``cut_lines`` (too long),
    ``discarded_bytes`` (their excess), and ``work``: bytes copied or examined by the framer
    (linear in the input: a test asserts it).
    """

    def __init__(self, max_line_bytes: int = MAX_LINE_BYTES):
        self.max_line_bytes = max_line_bytes
        self._buf = bytearray()  # bytes not yet examined (a possibly incomplete UBX frame)
        self._cur = bytearray()  # the line being assembled
        self._discarding = False  # the current line was cut: drop bytes until a line boundary
        self.counters = dict.fromkeys(
            ("bytes", "lines", "empty_lines", "nul_bytes", "ubx_frames", "ubx_bytes",
             "split_lines", "cut_lines", "discarded_bytes", "work"), 0)

    def feed(self, data: bytes) -> list[bytes]:
        self.counters["bytes"] += len(data)
        self._buf += data
        out: list[bytes] = []
        self._scan(out, final=False)
        return out

    def flush(self) -> list[bytes]:
        """Return the rest (a partial last line, an incomplete UBX frame as garbage)."""
        out: list[bytes] = []
        self._scan(out, final=True)
        if self._cur:
            self._end_line(out)
        self._discarding = False
        return out

    def _end_line(self, out: list[bytes]) -> None:
        line = bytes(self._cur)
        self._cur.clear()
        if line.endswith(b"\r"):
            line = line[:-1]
        if line:
            out.append(line)
            self.counters["lines"] += 1
        else:
            self.counters["empty_lines"] += 1

    def _append(self, buf: bytearray, i: int, j: int, out: list[bytes]) -> None:
        """Add ``buf[i:j]`` to the current line; at most :attr:`max_line_bytes` are kept."""
        if self._discarding:
            self.counters["discarded_bytes"] += j - i
            return
        room = self.max_line_bytes - len(self._cur)
        take = min(room, j - i)
        self._cur += buf[i:i + take]
        self.counters["work"] += take
        if j - i > room:
            self.counters["cut_lines"] += 1
            self.counters["discarded_bytes"] += j - i - room
            self._end_line(out)
            self._discarding = True

    def _scan(self, out: list[bytes], final: bool) -> None:
        buf = self._buf
        i, n = 0, len(buf)
        while i < n:
            m = _SPECIAL.search(buf, i)
            if m is None:
                self.counters["work"] += n - i
                self._append(buf, i, n, out)
                i = n
                break
            j = m.start()
            self.counters["work"] += j - i + 1
            if j > i:
                self._append(buf, i, j, out)
            c = buf[j]
            if c == 0x0A:  # LF
                if self._discarding:
                    self._discarding = False
                else:
                    self._end_line(out)
                i = j + 1
            elif c == 0x00:
                self._discarding = False
                self.counters["nul_bytes"] += 1
                if self._cur:
                    self._end_line(out)
                i = j + 1
            elif c == 0x24:  # '$' inside a line: a new sentence starts here
                self._discarding = False
                if self._cur:
                    self.counters["split_lines"] += 1
                    self._end_line(out)
                self._cur.append(c)
                i = j + 1
            else:  # 0xB5: maybe a UBX frame
                size = self._ubx_size(buf, j)
                if size is None:  # not enough bytes yet to decide
                    if final:
                        self._append(buf, j, j + 1, out)
                        i = j + 1
                        continue
                    i = j
                    break
                if size > 0:
                    self._discarding = False
                    if self._cur:
                        self._end_line(out)
                    self.counters["ubx_frames"] += 1
                    self.counters["ubx_bytes"] += size
                    self.counters["work"] += size
                    i = j + size
                else:
                    self._append(buf, j, j + 1, out)
                    i = j + 1
        del buf[:i]

    @staticmethod
    def _ubx_size(buf: bytearray, j: int) -> int | None:
        """Frame size if a valid UBX frame starts at j, 0 if not, None if undecidable yet."""
        n = len(buf)
        if j + 1 >= n:
            return None
        if buf[j + 1] != 0x62:
            return 0
        if j + 6 > n:
            return None
        length = buf[j + 4] | (buf[j + 5] << 8)
        if length > MAX_UBX_PAYLOAD:
            return 0
        size = 8 + length
        if j + size > n:
            return None
        body = bytes(buf[j + 2:j + 6 + length])
        return size if ubx_checksum(body) == bytes(buf[j + 6 + length:j + size]) else 0


_SENTENCE = re.compile(r"^\$([A-Z0-9]{2,})(,[^*]*)?\*([0-9A-Fa-f]{2})$")


def nmea_checksum(body: str | bytes) -> int:
    """XOR of the characters between ``$`` and ``*``."""
    if isinstance(body, str):
        body = body.encode("ascii")
    c = 0
    for byte in body:
        c ^= byte
    return c


def has_valid_checksum(line: bytes) -> bool:
    """Cheap test (no pynmea2): ``$...*hh`` with a matching checksum."""
    line = line.strip()
    if len(line) < 4 or line[:1] != b"$" or line[-3:-2] != b"*":
        return False
    try:
        return nmea_checksum(line[1:-3]) == int(line[-2:], 16)
    except ValueError:
        return False


def sentence_with_checksum(body: str) -> str:
    """``$body*hh`` for a body without ``$`` (used by the simulator and tests)."""
    return f"${body}*{nmea_checksum(body):02X}"


# Fields the fix assembler reads, by sentence type, and what they must look like when not
# empty. pynmea2 leaves a field that fails to convert as a str (``'0.D'``); these checks make
# such a sentence a rejection instead of a silently wrong value.
_NUM = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)$")
_UNSIGNED = re.compile(r"^(\d+(\.\d*)?|\.\d+)$")
_INT = re.compile(r"^\d+$")
_TIME = re.compile(r"^([01]\d|2[0-3])[0-5]\d([0-5]\d|60)(\.\d+)?$")
_DATE = re.compile(r"^\d{6}$")
_LAT = re.compile(r"^\d{4}(\.\d+)?$")
_LON = re.compile(r"^\d{5}(\.\d+)?$")

_FIELD_RULES: dict[str, dict[str, object]] = {
    "RMC": {"timestamp": _TIME, "status": "AV", "lat": _LAT, "lat_dir": "NS", "lon": _LON,
            "lon_dir": "EW", "spd_over_grnd": _UNSIGNED, "true_course": _UNSIGNED,
            "datestamp": _DATE},
    "GGA": {"timestamp": _TIME, "lat": _LAT, "lat_dir": "NS", "lon": _LON, "lon_dir": "EW",
            "gps_qual": _INT, "num_sats": _INT, "horizontal_dil": _UNSIGNED, "altitude": _NUM},
    "GNS": {"timestamp": _TIME, "lat": _LAT, "lat_dir": "NS", "lon": _LON, "lon_dir": "EW",
            "num_sats": _INT, "hdop": _UNSIGNED, "altitude": _NUM},
    "GLL": {"timestamp": _TIME, "lat": _LAT, "lat_dir": "NS", "lon": _LON, "lon_dir": "EW",
            "status": "AV"},
    "ZDA": {"timestamp": _TIME, "day": _INT, "month": _INT, "year": _INT},
}


def _check_fields(msg) -> None:
    typ = getattr(msg, "sentence_type", "")
    if typ == "VTG":
        _check_vtg(msg)
    rules = _FIELD_RULES.get(typ)
    if rules is None:
        return
    names = [f[1] for f in msg.fields]
    for name, rule in rules.items():
        if name not in names:
            continue
        idx = names.index(name)
        raw = msg.data[idx] if idx < len(msg.data) else ""
        if raw == "":
            continue
        ok = raw in rule if isinstance(rule, str) else rule.match(raw) is not None
        if name in ("lat", "lon") and ok:
            deg_digits = 2 if name == "lat" else 3
            minutes = float(raw[deg_digits:])
            ok = minutes < 60.0 and int(raw[:deg_digits]) <= (90 if name == "lat" else 180)
        if not ok:
            raise NmeaRejected("bad_field", f"{msg.sentence_type}.{name}={raw!r}")
    if typ == "RMC":
        # The mode indicator (NMEA 2.3+) and nav status (4.10+) are single letters.
        for extra in msg.data[11:13]:
            if len(extra) > 1 or (extra and not extra.isalpha()):
                raise NmeaRejected("bad_field", f"RMC mode/status {extra!r}")


def _check_vtg(msg) -> None:
    # Two layouts exist: NMEA 2.3+ "trk,T,mag,M,kn,N,kmh,K[,mode]" and the old
    # "trk,mag,kn,kmh" (seen as $GPVTG,,,,,,,,,N on ANTARIS). Check the numbers of either.
    d = msg.data
    numeric = (0, 2, 4, 6) if len(d) > 1 and d[1] == "T" else (0, 1, 2, 3)
    for i in numeric:
        if i < len(d) and d[i] and not _UNSIGNED.match(d[i]):
            raise NmeaRejected("bad_field", f"VTG field {i}={d[i]!r}")


def parse_sentence(line: bytes):
    """Strictly parse one framed line; return the pynmea2 sentence or raise NmeaRejected.

    Strict means: ``$`` start, printable ASCII, at most :data:`MAX_SENTENCE_CHARS`, a ``*hh``
    checksum that matches (a sentence *without* checksum is rejected: a truncated line would
    otherwise parse), a known sentence type, and the fields the fix assembler uses well formed.
    """
    s = line.strip()
    if s.startswith(b"#"):
        raise NmeaRejected("comment")
    if not s.startswith(b"$"):
        raise NmeaRejected("not_nmea", repr(s[:20]))
    try:
        text = s.decode("ascii")
    except UnicodeDecodeError:
        raise NmeaRejected("not_nmea", "non-ASCII bytes") from None
    if not text.isprintable():
        raise NmeaRejected("not_nmea", "control characters")
    if len(text) > MAX_SENTENCE_CHARS:
        raise NmeaRejected("too_long", f"{len(text)} characters")
    m = _SENTENCE.match(text)
    if m is None:
        if "*" not in text:
            raise NmeaRejected("no_checksum", text[:20])
        raise NmeaRejected("malformed", text[:20])
    if nmea_checksum(text[1:-3]) != int(m.group(3), 16):
        raise NmeaRejected("bad_checksum", text[:20])
    try:
        msg = pynmea2.parse(text, check=True)
    except pynmea2.SentenceTypeError:
        raise NmeaRejected("unknown_type", m.group(1)) from None
    except pynmea2.ChecksumError:  # pragma: no cover - checked above
        raise NmeaRejected("bad_checksum", text[:20]) from None
    except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
        raise NmeaRejected("malformed", text[:20]) from None
    _check_fields(msg)
    return msg
