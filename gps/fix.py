"""Fix assembly: the sentences of one epoch (RMC, VTG, GGA, GSA, GSV) into one :class:`Fix`.

CONTRACT (used by logger.recorder; implemented by the GPS issue):

- ``Fix``: frozen dataclass with ``utc_ns: int | None`` (GPS UTC, ns since the Unix epoch),
  ``receive_time_ns: int`` (host clock when the epoch's last sentence arrived),
  ``lat, lon, alt_m: float | None``, ``speed_mps: float | None`` (None = unknown, never 0),
  ``course_deg: float | None``, ``quality: int``, ``satellites: int``, ``hdop: float | None``,
  ``valid: bool``, ``source: str`` (sentence type the speed came from, "RMC"/"VTG"/"").
- ``FixAssembler().feed_line(line: bytes, receive_time_ns: int) -> list[Fix]``: feed one framed
  line; returns the fixes completed by it. ``flush() -> list[Fix]``; ``counters: dict[str, int]``.
"""
