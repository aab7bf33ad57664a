"""The GN-803G on a serial port (USB CDC ``/dev/ttyACM0``, 9600 8N1): a ``GpsSource``.

The only module that imports pyserial, and only inside functions, so that ``gps`` (and the
processing side) import on machines without it.

Fault handling, all as :class:`~gps.events.SourceEvent` items in the sink, never as an
exception out of the thread (the recording goes on):

- receiver absent at start: ``GPS_MISSING`` once, then the port is retried with back-off;
- read error (USB unplug, laptop suspend, a closed pty): a partial line is flushed as a
  ``RawLine``, ``DEVICE_LOST``, then reopen attempts with back-off doubling from
  ``backoff_initial_s`` to ``backoff_max_s`` (1 s, so a replug is picked up within ~1 s plus
  the open time); a successful reopen gives ``RECONNECT``;
- all garbage (wrong baud rate): one ``WARNING`` per opening naming the port and the baud
  rate, after ``garbage_bytes`` bytes without a single line with a valid checksum;
- ``rate_hz`` 2, 5 or 10: at every opening (the receiver forgets the rate on a power cycle,
  and we do not save it to its flash) one full cycle is measured at the power-up rate, then
  UBX-CFG-RATE is sent; a ``WARNING`` says if that cycle's bytes cannot fit the baud rate at
  the requested rate (bytes/epoch x rate x 10 bits > baud), and another if, ``rate_check_s``
  after a settling second, fewer than 80 % of the requested epochs per second are seen.

Lines are delivered as :class:`~gps.nmea.RawLine`, framed by :class:`~gps.nmea.LineFramer`
(a timed-out read that ended mid-line keeps the partial line in the framer), with the host
receive time of the read that completed them.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Mapping

from gps.events import SourceEvent
from gps.nmea import LineFramer, RawLine, has_valid_checksum, ubx_frame

log = logging.getLogger(__name__)

#: UBX class/id of CFG-RATE (u-blox M8 receiver description, domain-facts §2).
UBX_CFG_RATE = (0x06, 0x08)
#: Bits per byte on the wire at 8N1 (start + 8 data + stop).
BITS_PER_BYTE_8N1 = 10


def ubx_cfg_rate(rate_hz: int, nav_rate: int = 1, time_ref: int = 1) -> bytes:
    """UBX-CFG-RATE frame: measurement period 1000/rate_hz ms, ``time_ref`` 1 = GPS time."""
    if rate_hz <= 0 or 1000 % rate_hz:
        raise ValueError(f"rate_hz must divide 1000 ms, not {rate_hz!r}")
    payload = ((1000 // rate_hz).to_bytes(2, "little") + nav_rate.to_bytes(2, "little")
               + time_ref.to_bytes(2, "little"))
    return ubx_frame(*UBX_CFG_RATE, payload)


def required_baud(bytes_per_epoch: float, rate_hz: float) -> float:
    """Baud rate needed to send ``bytes_per_epoch`` at ``rate_hz`` (8N1)."""
    return bytes_per_epoch * rate_hz * BITS_PER_BYTE_8N1


def fits_baud(bytes_per_epoch: float, rate_hz: float, baud: int) -> bool:
    return required_baud(bytes_per_epoch, rate_hz) <= baud


def list_ports() -> list[dict[str, str]]:
    """Serial ports of this machine (``device``, ``description``, ``hwid``), for ``devices``.

    The GN-803G shows as USB id 1546:01a8 (u-blox); prefer its ``/dev/serial/by-id/`` link.
    """
    from serial.tools import list_ports as _lp  # pyserial, lazily (see module docstring)

    return [{"device": p.device, "description": p.description or "", "hwid": p.hwid or ""}
            for p in sorted(_lp.comports(), key=lambda p: p.device)]


def _time_field(line: bytes) -> bytes | None:
    """The time field of an RMC/GGA line (cheap, no pynmea2), for the epoch-rate check."""
    if line[3:6] in (b"RMC", b"GGA"):
        parts = line.split(b",", 2)
        if len(parts) > 1 and parts[1]:
            return parts[1]
    return None


class _OpenSession:
    """Per-opening state: garbage detection and the rate configuration/check."""

    def __init__(self, opened_ns: int):
        self.opened_ns = opened_ns
        self.bytes = 0
        self.good_lines = 0
        self.garbage_warned = False
        # rate configuration: measure one full cycle at the power-up rate first
        self.cfg_sent_ns: int | None = None
        self.cycle_first: bytes | None = None
        self.cycle_bytes = 0
        self.bytes_per_epoch: float | None = None
        # rate check after the configuration
        self.rate_t0: int | None = None
        self.rate_epochs: set[bytes] = set()
        self.rate_done = False


class SerialReceiver:
    """``GpsSource`` reading NMEA from a serial port (see the module docstring)."""

    def __init__(self, port: str, baud: int = 9600, *, rate_hz: int = 1, name: str = "gps",
                 read_timeout_s: float = 0.2, backoff_initial_s: float = 0.1,
                 backoff_max_s: float = 1.0, garbage_bytes: int = 2000,
                 rate_check_s: float = 3.0):
        if rate_hz not in (1, 2, 5, 10):
            raise ValueError(f"rate_hz must be 1, 2, 5 or 10, not {rate_hz!r}")
        self.port = port
        self.baud = int(baud)
        self.rate_hz = int(rate_hz)
        self.name = name
        self.read_timeout_s = read_timeout_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.garbage_bytes = garbage_bytes
        self.rate_check_s = rate_check_s
        self.counters = dict.fromkeys(("bytes", "lines", "opens", "losses", "open_failures"), 0)
        self.framer = LineFramer()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._serial = None

    def describe(self) -> Mapping[str, str]:
        return {
            "kind": "serial",
            "port": self.port,
            "baud": str(self.baud),
            "framing": "8N1",
            "rate_hz": str(self.rate_hz),
            "receiver": "TOPGNSS GN-803G (u-blox UBX-M8030, NMEA 4.10), as configured",
        }

    def start(self, sink) -> None:
        if self._thread is not None:
            raise RuntimeError("already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(sink,), name="gps-serial",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    # -- the thread --

    def _event(self, sink, kind: str, message: str) -> None:
        log.info("%s: %s", kind, message)
        sink(SourceEvent(kind, time.time_ns(), message, source=self.name))

    def _run(self, sink) -> None:
        try:
            self._loop(sink)
        except Exception as exc:  # last resort: the recording must go on without GPS
            log.error("GPS serial thread failed: %r", exc, exc_info=log.isEnabledFor(logging.DEBUG))  # traceback with --debug only
            self._event(sink, "ERROR", f"GPS reader on {self.port} stopped: {exc!r}")
        finally:
            self._close()

    def _open(self):
        import serial  # the one pyserial import of the project (lazy)

        return serial.Serial(self.port, self.baud, timeout=self.read_timeout_s)

    def _close(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception:  # closing a vanished device may fail; nothing to do then
                pass
            self._serial = None

    def _loop(self, sink) -> None:
        import serial

        errors = (serial.SerialException, OSError, ValueError)
        backoff = self.backoff_initial_s
        ever_opened = missing_reported = lost = False
        session: _OpenSession | None = None
        while not self._stop.is_set():
            if self._serial is None:
                try:
                    self._serial = self._open()
                except errors as exc:
                    self.counters["open_failures"] += 1
                    if not ever_opened and not missing_reported:
                        self._event(sink, "GPS_MISSING",
                                    f"no GPS receiver at {self.port} ({exc}); retrying")
                        missing_reported = True
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, self.backoff_max_s)
                    continue
                self.counters["opens"] += 1
                if lost or missing_reported:
                    self._event(sink, "RECONNECT", f"GPS receiver at {self.port} opened "
                                f"({self.baud} baud)")
                ever_opened, lost, missing_reported = True, False, False
                session = _OpenSession(time.time_ns())
            try:
                data = self._serial.read(max(1, self._serial.in_waiting))
            except errors as exc:
                now = time.time_ns()
                for line in self.framer.flush():
                    self.counters["lines"] += 1
                    sink(RawLine(now, line))
                self.counters["losses"] += 1
                self._close()
                lost = True
                self._event(sink, "DEVICE_LOST", f"GPS receiver at {self.port} lost: {exc}")
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.backoff_max_s)
                continue
            if not data:
                continue
            # Back-off restarts only once the port delivers: a device that opens and fails
            # at once (flapping) is retried at the capped pace, not ten times a second.
            backoff = self.backoff_initial_s
            now = time.time_ns()
            self.counters["bytes"] += len(data)
            session.bytes += len(data)
            for line in self.framer.feed(data):
                self.counters["lines"] += 1
                sink(RawLine(now, line))
                if has_valid_checksum(line):
                    session.good_lines += 1
                    if self.rate_hz != 1:
                        self._rate_line(sink, session, line, now)
            self._check(sink, session, now)
        for line in self.framer.flush():
            self.counters["lines"] += 1
            sink(RawLine(time.time_ns(), line))

    def _rate_line(self, sink, session: _OpenSession, line: bytes, now: int) -> None:
        tf = _time_field(line)
        if session.cfg_sent_ns is None:
            # Before configuring, measure one full cycle at the power-up rate (1 Hz): the
            # bytes from one epoch's first timed sentence to the next epoch's.
            if session.cycle_first is None:
                if tf is not None:
                    session.cycle_first, session.cycle_bytes = tf, len(line) + 2
                return
            if tf is None or tf == session.cycle_first:
                session.cycle_bytes += len(line) + 2
                return
            session.bytes_per_epoch = float(session.cycle_bytes)
            self._configure_rate(sink, session, now)
            return
        if tf is None or session.rate_done:
            return
        if session.rate_t0 is None:
            # skip a settling second (sentences already queued at the old rate)
            if now - session.cfg_sent_ns < 1_000_000_000:
                return
            session.rate_t0 = now
        session.rate_epochs.add(tf)

    def _configure_rate(self, sink, session: _OpenSession, now: int) -> None:
        session.cfg_sent_ns = now
        try:
            self._serial.write(ubx_cfg_rate(self.rate_hz))
            self._serial.flush()
        except Exception as exc:  # a failed write shows up as a failed read next
            self._event(sink, "WARNING", f"could not send UBX-CFG-RATE to {self.port}: {exc}")
            return
        per_epoch = session.bytes_per_epoch
        if per_epoch is not None and not fits_baud(per_epoch, self.rate_hz, self.baud):
            self._event(sink, "WARNING",
                        f"{per_epoch:.0f} bytes/epoch at {self.rate_hz} Hz need "
                        f"{required_baud(per_epoch, self.rate_hz):.0f} baud; {self.port} runs "
                        f"at {self.baud}: disable GSV/GLL or raise the baud rate")

    def _check(self, sink, session: _OpenSession, now: int) -> None:
        if (not session.garbage_warned and session.good_lines == 0
                and session.bytes >= self.garbage_bytes):
            session.garbage_warned = True
            self._event(sink, "WARNING",
                        f"no valid NMEA from {self.port} at {self.baud} baud in "
                        f"{session.bytes} bytes: wrong baud rate or not a GPS receiver?")
        if (self.rate_hz != 1 and session.cfg_sent_ns is None
                and now - session.opened_ns > 2_500_000_000):
            self._configure_rate(sink, session, now)  # no full cycle seen: configure anyway
        if (session.rate_t0 is not None and not session.rate_done
                and now - session.rate_t0 >= self.rate_check_s * 1e9):
            session.rate_done = True
            elapsed = (now - session.rate_t0) / 1e9
            observed = len(session.rate_epochs) / elapsed
            if observed < 0.8 * self.rate_hz:
                self._event(sink, "WARNING",
                            f"requested {self.rate_hz} Hz from {self.port}, observed "
                            f"{observed:.1f} Hz")
