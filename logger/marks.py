"""Operator's markers during a recording: MARK events (``tag`` = kind, ``message`` = text).

Two ways in, both with the host time of the moment the operator marked:

- a key in the terminal running ``carbody record`` (:class:`KeyMarks`: ``recorder.mark_keys``
  maps keys to kinds, e.g. ``s`` station, ``t`` tunnel); cross-platform: ``msvcrt`` on
  Windows, ``termios`` (cbreak mode, restored on the way out) on POSIX, and only when stdin is
  a terminal;
- ``carbody mark SESSION TEXT [--kind KIND]`` from another terminal (:func:`post_mark`).

How ``mark`` reaches the running recorder: the session folder holds, while it records, an
*inbox* file (:data:`INBOX`). ``mark`` appends one JSON line ``{"id", "time_ns", "kind",
"text"}`` in a single write; the writer thread polls the inbox's size every
:data:`POLL_INTERVAL_S`, records every complete new line as a MARK event and appends the line's
``id`` to the acknowledgement file (:data:`ACK`). ``mark`` waits for its ``id`` there
(:data:`ACK_TIMEOUT_S`), so it says whether the mark was recorded. At the end of the recording
the inbox is read a last time and both files are removed: a session folder holds only parts.
A plain file works the same on Windows and POSIX and needs no port, socket or signal.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Callable, Mapping

from gps.events import SourceEvent

from . import LoggerError

log = logging.getLogger(__name__)

INBOX = "marks.inbox"
ACK = "marks.ack"
#: The recorder's heartbeat: touched at every poll of the inbox. An inbox whose heartbeat is
#: older than :data:`STALE_AFTER_S` (or missing) was left by a recorder that is gone (kill -9,
#: power cut): ``mark`` refuses it at once instead of waiting for an acknowledgement.
ALIVE = "marks.alive"
POLL_INTERVAL_S = 0.5
STALE_AFTER_S = 3.0
ACK_TIMEOUT_S = 5.0
#: Longest mark text and ``--kind`` (characters).
MAX_TEXT = 500
MAX_KIND = 40

#: Bidirectional formatting characters (Unicode UAX #9: embeddings, overrides, isolates, marks):
#: they reorder what a terminal shows after them ("Trojan Source", CVE-2021-42574).
BIDI_CONTROLS = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def _unsafe(c: str, allow: str = "") -> bool:
    import unicodedata

    return c not in allow and (c in BIDI_CONTROLS or unicodedata.category(c) in ("Cc", "Cs") or c in "\u2028\u2029")


def check_user_text(text: str, what: str, max_len: int, *, allow: str = "") -> str:
    """``text`` if it has no control or bidirectional character (``allow``: e.g. a newline in
    notes) and at most ``max_len`` characters; else ValueError with one line naming ``what``."""
    bad = next((c for c in text if _unsafe(c, allow)), None)
    if bad is not None:
        raise ValueError(f"{what}: contains U+{ord(bad):04X}, a control or bidirectional character "
                         "(not allowed: they change what a terminal shows)")
    if len(text) > max_len:
        raise ValueError(f"{what}: {len(text)} characters long, at most {max_len}")
    return text


def escape_text(text: str) -> str:
    """For a terminal: control and bidirectional characters as ``\\xNN`` / ``\\uNNNN``
    escapes (a recording may hold anything: files written before these checks, other writers)."""
    if not any(_unsafe(c) for c in text):
        return text
    return "".join((f"\\x{ord(c):02x}" if ord(c) < 0x100 else f"\\u{ord(c):04x}") if _unsafe(c) else c for c in text)


class MarkError(LoggerError):
    """A mark cannot be posted (no running recording in that folder, empty text, ...)."""


def parse_mark_keys(entries: tuple[str, ...] | list[str]) -> dict[str, str]:
    """``("s=station", "t=tunnel")`` → ``{"s": "station", "t": "tunnel"}`` (ConfigError if malformed)."""
    from . import ConfigError

    keys: dict[str, str] = {}
    for i, entry in enumerate(entries):
        key, sep, kind = entry.partition("=")
        if not sep or len(key) != 1 or not key.isprintable() or key.isspace() or not kind.strip():
            raise ConfigError(f"recorder.mark_keys[{i}]: {entry!r} must be KEY=KIND with a single printable key, e.g. \"s=station\"")
        try:
            check_user_text(kind, f"recorder.mark_keys[{i}]", MAX_KIND)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if key in keys:
            raise ConfigError(f"recorder.mark_keys[{i}]: key {key!r} given twice")
        keys[key] = kind.strip()
    return keys


# ----------------------------------------------------------------------------- the mark command
def post_mark(session_dir: str | Path, text: str, kind: str = "mark", *, time_ns: int | None = None,
              wait_s: float = ACK_TIMEOUT_S) -> bool:
    """Post a mark to the recording running in ``session_dir``; True once the recorder has
    recorded it, False if it did not acknowledge within ``wait_s`` (MarkError if there is no
    running recording there)."""
    folder = Path(session_dir)
    inbox = folder / INBOX
    text, kind = text.strip(), kind.strip()
    if not text:
        raise MarkError("mark: the text is empty")
    if not kind:
        raise MarkError("mark: --kind must not be empty")
    try:
        check_user_text(text, "mark: the text", MAX_TEXT)
        check_user_text(kind, "mark: --kind", MAX_KIND)
    except ValueError as exc:
        raise MarkError(str(exc)) from None
    if not folder.is_dir():
        raise MarkError(f"{folder}: no such session folder")
    if not inbox.exists():
        raise MarkError(f"{folder}: no recording is running there (no {INBOX}); marks go to a running `carbody record`")
    age = _heartbeat_age(folder)
    if age is None or age > STALE_AFTER_S:
        since = "" if age is None else f" for {age:.0f} s"
        raise MarkError(f"{folder}: no recording is running there: the inbox is stale (no heartbeat from the recorder{since}; "
                        "it ended without removing it, e.g. killed or a power cut)")
    mark_id = uuid.uuid4().hex
    line = json.dumps({"id": mark_id, "time_ns": int(time_ns if time_ns is not None else time.time_ns()),
                       "kind": kind, "text": text}, ensure_ascii=False) + "\n"
    data = line.encode("utf-8")
    # One write of a short line in append mode: never interleaved with another mark's line.
    fd = os.open(inbox, os.O_WRONLY | os.O_APPEND | getattr(os, "O_BINARY", 0))
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    deadline = time.monotonic() + wait_s
    ack = folder / ACK
    while time.monotonic() < deadline:
        try:
            if mark_id in ack.read_text(encoding="utf-8").split():
                return True
        except OSError:
            pass
        age = _heartbeat_age(folder)
        if age is None or age > STALE_AFTER_S:  # the recorder went away meanwhile: no need to wait
            return False
        time.sleep(0.05)
    return False


def _heartbeat_age(folder: Path) -> float | None:
    """Seconds since the recorder last touched its heartbeat (None: there is none)."""
    try:
        return max(0.0, time.time() - (folder / ALIVE).stat().st_mtime)
    except OSError:
        return None


# ----------------------------------------------------------------------------- the recorder side
class MarkInbox:
    """The writer thread's side of the inbox: created at the start, polled, removed at the end."""

    def __init__(self, session_dir: Path, clock_wall: Callable[[], float] = time.monotonic):
        self.inbox = session_dir / INBOX
        self.ack = session_dir / ACK
        self.alive = session_dir / ALIVE
        self._offset = 0
        self._last_poll = 0.0
        self._wall = clock_wall
        self.inbox.write_bytes(b"")
        self.ack.write_bytes(b"")
        self.alive.write_text(f"{os.getpid()}\n", encoding="utf-8")

    def _beat(self) -> None:
        try:
            os.utime(self.alive)
        except OSError as exc:
            log.debug("mark heartbeat: %s", exc)

    def poll(self, force: bool = False) -> list[SourceEvent]:
        """New complete lines as MARK events (at most every POLL_INTERVAL_S unless ``force``)."""
        now = self._wall()
        if not force and now - self._last_poll < POLL_INTERVAL_S:
            return []
        self._last_poll = now
        self._beat()
        try:
            size = self.inbox.stat().st_size
            if size <= self._offset:
                return []
            with open(self.inbox, "rb") as f:
                f.seek(self._offset)
                data = f.read(size - self._offset)
        except OSError as exc:
            log.debug("mark inbox: %s", exc)
            return []
        end = data.rfind(b"\n") + 1  # a line still being written waits for the next poll
        self._offset += end
        events, ids = [], []
        for raw in data[:end].splitlines():
            try:
                m = json.loads(raw.decode("utf-8"))
                # The inbox is a file anyone may write to: escaped and cut here too.
                ev = SourceEvent("MARK", int(m["time_ns"]), escape_text(str(m["text"]))[:MAX_TEXT], source="mark",
                                 tag=escape_text(str(m.get("kind") or "mark"))[:MAX_KIND])
            except (ValueError, KeyError, TypeError) as exc:
                log.warning("mark inbox: ignoring a malformed line (%s)", exc)
                continue
            events.append(ev)
            ids.append(str(m.get("id", "")))
        self._pending_ack = ids
        return events

    def acknowledge(self) -> None:
        """Called once the events of the last poll are written: `mark` may report success."""
        ids, self._pending_ack = getattr(self, "_pending_ack", []), []
        if ids:
            try:
                with open(self.ack, "a", encoding="utf-8") as f:
                    f.write("".join(i + "\n" for i in ids))
            except OSError as exc:
                log.warning("mark inbox: cannot acknowledge (%s)", exc)

    def remove(self) -> None:
        for p in (self.alive, self.inbox, self.ack):
            try:
                p.unlink()
            except OSError:
                pass


class KeyMarks:
    """A thread reading single key presses from the terminal running the recorder.

    Each key of ``keys`` delivers a MARK event (host time of the press) to ``sink``; other keys
    are ignored. Inactive (and harmless) when stdin is not a terminal. On POSIX the terminal is
    put in cbreak mode (no echo, no line buffering; Ctrl-C still interrupts) and restored by
    :meth:`stop`; on Windows ``msvcrt.kbhit``/``getwch`` are polled: no POSIX call there.
    """

    def __init__(self, sink: Callable[[object], None], keys: Mapping[str, str], clock: Callable[[], int] = time.time_ns,
                 stream=None):
        self.sink, self.keys, self.clock = sink, dict(keys), clock
        self.stream = stream if stream is not None else sys.stdin
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._restore: Callable[[], None] | None = None
        self.pressed = 0

    @property
    def active(self) -> bool:
        try:
            return bool(self.keys) and self.stream is not None and self.stream.isatty()
        except (AttributeError, ValueError, OSError):
            return False

    def help(self) -> str:
        return "marks: " + ", ".join(f"{k} {v}" for k, v in self.keys.items())

    def start(self) -> bool:
        if not self.active:
            return False
        read = self._windows_reader() if sys.platform == "win32" else self._posix_reader()
        if read is None:
            return False
        self._thread = threading.Thread(target=self._run, args=(read,), name="mark-keys", daemon=True)
        self._thread.start()
        return True

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)  # wakes within its 0.1-s poll
            self._thread = None
        if self._restore is not None:
            self._restore()
            self._restore = None

    close = stop

    def _run(self, read: Callable[[], str | None]) -> None:
        while not self._stop.is_set():
            try:
                key = read()
            except (OSError, ValueError) as exc:  # the terminal went away: no more keys
                log.debug("mark keys: %s", exc)
                return
            for k in key or "":
                if k in self.keys:
                    self.pressed += 1
                    self.sink(SourceEvent("MARK", self.clock(), f"key {k!r} in the recording terminal", source="key",
                                          tag=self.keys[k]))

    def _windows_reader(self):
        if sys.platform != "win32":  # pragma: no cover - (and for the type checker)
            return None
        import msvcrt  # Windows only

        def read() -> str | None:
            if msvcrt.kbhit():
                return msvcrt.getwch()
            self._stop.wait(0.1)
            return None

        return read

    def _posix_reader(self):
        try:
            import select
            import termios
            import tty
        except ImportError:  # pragma: no cover - a POSIX without termios
            return None
        fd = self.stream.fileno()
        try:
            if os.tcgetpgrp(fd) != os.getpgrp():
                return None  # a background job: changing the terminal would stop it (SIGTTOU)
        except OSError:
            pass  # not our controlling terminal: no job control on it, nothing to fear
        try:
            saved = termios.tcgetattr(fd)
            tty.setcbreak(fd, termios.TCSANOW)
        except termios.error:
            return None

        def restore() -> None:
            try:
                termios.tcsetattr(fd, termios.TCSANOW, saved)
            except termios.error:
                pass

        self._restore = restore

        def read() -> str | None:
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                return None
            data = os.read(fd, 32)
            if not data:
                raise OSError("end of input")
            return data.decode("utf-8", "replace")

        return read
