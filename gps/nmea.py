"""Bytes to NMEA sentences: framing and strict parsing (pure, no I/O).

CONTRACT (used by logger.recorder; implemented by the GPS issue):

- ``RawLine(receive_time_ns, data)``: one line as received, without its line ending.
- ``LineFramer().feed(data: bytes) -> list[bytes]`` splits a byte stream into lines across
  reads (CRLF or LF; NUL bytes, UBX binary and run-together sentences handled);
  ``flush() -> list[bytes]`` returns what is left.
- ``parse_sentence(line: bytes)`` -> a pynmea2 sentence, or raises ``NmeaRejected`` with a
  ``reason`` attribute (a key of the rejection counters).
"""
