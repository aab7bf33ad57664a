"""Fix lost / regained: GPS state changes as events, from fixes and from silence (pure).

Used by whoever assembles fixes (the recorder's writer thread, ``carbody gps``):
``on_fix(fix, now_ns)`` after each fix, ``on_data(now_ns)`` when any line arrives, and
``poll(now_ns)`` periodically. Each returns the :class:`~gps.events.SourceEvent` items to record.

States: ``unknown`` (start) -> ``fix`` / ``no_fix``. The first fix always produces an event,
so a recording says from the start whether it has GPS: ``GPS_REGAINED`` ("fix acquired") or
``GPS_LOST`` ("no fix at start"). Afterwards only changes produce events. Silence (no line at
all for more than ``silence_s``, e.g. a receiver that hangs without a read error) while in
``fix`` gives ``GPS_LOST`` too; the next valid fix gives ``GPS_REGAINED``.
"""

from __future__ import annotations

from gps.events import SourceEvent


class FixMonitor:
    def __init__(self, *, silence_s: float = 3.0, source: str = "gps"):
        self.silence_ns = int(silence_s * 1e9)
        self.source = source
        self.state = "unknown"
        self._last_data_ns: int | None = None
        self._lost_since_ns: int | None = None
        self._event_ns: int | None = None  # time of the last event given out

    def _event(self, kind: str, now_ns: int, message: str) -> SourceEvent:
        now_ns = max(now_ns, self._event_ns or 0)  # events in time order
        self._event_ns = now_ns
        return SourceEvent(kind, now_ns, message, source=self.source)

    def on_data(self, now_ns: int) -> None:
        self._last_data_ns = now_ns

    def on_fix(self, fix, now_ns: int | None = None) -> list[SourceEvent]:
        now = fix.receive_time_ns if now_ns is None else now_ns
        self._last_data_ns = now if self._last_data_ns is None else max(self._last_data_ns, now)
        if self._event_ns is not None and now < self._event_ns:
            # Received before the last state change was declared (an epoch completed late, e.g.
            # by the first sentence after a replug): it changes nothing, events stay in order.
            return []
        if fix.valid:
            if self.state == "fix":
                return []
            if self.state == "unknown":
                msg = "fix acquired"
            else:
                lost_s = (now - self._lost_since_ns) / 1e9 if self._lost_since_ns else 0.0
                msg = f"fix regained after {lost_s:.1f} s"
            self.state, self._lost_since_ns = "fix", None
            return [self._event("GPS_REGAINED", now, msg)]
        if self.state == "no_fix":
            return []
        msg = "no fix at start" if self.state == "unknown" else "fix lost (receiver reports no fix)"
        self.state, self._lost_since_ns = "no_fix", now
        return [self._event("GPS_LOST", now, msg)]

    def poll(self, now_ns: int) -> list[SourceEvent]:
        if (self.state == "fix" and self._last_data_ns is not None
                and now_ns - self._last_data_ns > self.silence_ns):
            self.state, self._lost_since_ns = "no_fix", self._last_data_ns
            silent = (now_ns - self._last_data_ns) / 1e9
            return [self._event("GPS_LOST", now_ns, f"no NMEA sentence for {silent:.1f} s")]
        return []
