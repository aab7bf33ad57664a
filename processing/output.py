"""Output safety: no command destroys a user's file or writes into a session (docs/cli.md).

Every command that writes checks its target *before* any work starts:

- :func:`output_file` — one file (``replay --save``, ``export --out``, ``model fit --out``,
  ``model ... --plot``, ``record --live-save``): refused if it exists (unless ``force``) or is a
  folder, or if its folder cannot be written (checked by creating and removing a probe file, so
  the refusal comes before the work, and names the target, never a temporary file); written through
  :func:`atomic_write` or :func:`atomic_path` (a temporary file beside it, renamed at the end), so
  an interrupted command leaves the old file or none, never half.
- :class:`OutputFolder` — a folder of files (``analyse --out``, ``report --out``, lab and
  campaign reports): refused if it exists and is not empty (unless ``force``). The folder keeps a
  manifest (``.carbody-output.json``: which command wrote which files); with ``force`` the files of
  the previous run that this run did not write again are removed, anything else (the user's own
  files) is left alone. A folder marked as *maintained* by a command (a campaign folder) is
  reused by that command without ``force``.

Neither ever accepts a target inside a session folder (a folder holding ``part-NNNN.mcap``) or the
session folder itself: a session is never written to. ``record`` and ``import`` do not use this
module's ``force``: a session is created new or refused (logger/recorder.py).

One file-mode policy: every file carbody writes has the mode the user's umask gives a new file
(``0o666 & ~umask``, e.g. 0644), whether it was written directly or through a temporary file
(``tempfile.mkstemp`` creates 0600: :func:`temporary_beside` sets the umask's mode at once).
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterator

from logger import format as fmt

from processing import ProcessingError

MANIFEST = ".carbody-output.json"


class OutputRefused(ProcessingError, ValueError):
    """An output that would overwrite something or write into a session (exit status 2)."""


def is_session_folder(path: Path) -> bool:
    """A folder holding recording parts (``part-NNNN.mcap``)."""
    try:
        return path.is_dir() and any(fmt.PART_RE.match(p.name) for p in path.iterdir())
    except OSError:
        return False


def session_holding(path: str | Path) -> Path | None:
    """The session folder that ``path`` is, or lies inside (None if none)."""
    p = Path(path).absolute()
    for q in (p, *p.parents):
        if is_session_folder(q):
            return q
    return None


def _refuse_session(path: Path, what: str) -> None:
    s = session_holding(path)
    if s is not None:
        where = "is the session folder" if s == path.absolute() else f"is inside the session folder {s}"
        raise OutputRefused(f"{path}: {what} {where}; a session is never written to (write beside it)")


_UMASK: int | None = None


def file_mode() -> int:
    """The mode a new file gets from the user's umask (``0o666 & ~umask``): the one file-mode
    policy of carbody's outputs. The umask is read once (reading it means setting it)."""
    global _UMASK
    if _UMASK is None:
        _UMASK = os.umask(0o022)
        os.umask(_UMASK)
    return 0o666 & ~_UMASK


def _set_mode(path: str | Path) -> None:
    if sys.platform == "win32":  # no POSIX modes: a new file's ACL comes from its folder
        return
    os.chmod(path, file_mode())


def _existing_ancestor(p: Path) -> Path:
    q = p.absolute()
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def check_writable(folder: str | Path, target: str | Path) -> None:
    """Refuse (before any work) a target whose folder cannot be written: a probe file is made and
    removed in ``folder`` (or the nearest folder above it that exists, where it would be created).
    ``os.access`` is not used: it does not see ACLs, read-only mounts or Windows' folder rights."""
    where = _existing_ancestor(Path(folder))
    if not where.is_dir():
        raise OutputRefused(f"{target}: {where} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".carbody-probe-", dir=where)
    except OSError as exc:
        raise OutputRefused(f"{target}: cannot write in {where} ({exc.strerror or exc})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def output_file(path: str | Path, *, force: bool = False, what: str = "the output") -> Path:
    """Check a file target before the work starts; returns it (its parent is created)."""
    p = Path(path)
    if p.is_dir():
        raise OutputRefused(f"{p}: {what} is a folder; give a file name")
    _refuse_session(p, what)
    if p.parent.exists() and not p.parent.is_dir():
        raise OutputRefused(f"{p.parent}: is not a folder")
    if (p.exists() or p.is_symlink()) and not force:
        raise OutputRefused(f"{p}: already exists; use --force to replace it")
    check_writable(p.parent, p)
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def _named_after(exc: OSError, tmp: str | Path, target: Path) -> OSError:
    """An OSError about the temporary file, named after the target the user gave."""
    if exc.filename is not None and str(exc.filename) == str(tmp):
        return type(exc)(exc.errno or errno.EIO, exc.strerror or str(exc), str(target))
    return exc


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb", **kwargs) -> Iterator:
    """Open a temporary file beside ``path``; on success it replaces ``path`` in one rename, on an
    error (or Ctrl-C) it is removed and ``path`` is untouched."""
    with atomic_path(path) as tmp:
        try:
            f = open(tmp, mode, **kwargs)
        except OSError as exc:
            raise _named_after(exc, tmp, Path(path)) from None
        with f:
            yield f


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix) for a library that writes by name
    (``savefig``, ``scipy.io.savemat``, ``rr.save``, a TOML writer): on success it replaces
    ``path`` in one rename, on an error (or Ctrl-C) it is removed and ``path`` is untouched. An
    OSError about the temporary file is reported with ``path``'s name."""
    p = Path(path)
    try:
        tmp = temporary_beside(p)
    except OSError as exc:
        raise OutputRefused(f"{p}: cannot write in {p.parent.absolute()} ({exc.strerror or exc})") from None
    try:
        try:
            yield tmp
            os.replace(tmp, p)
        except OSError as exc:
            raise _named_after(exc, tmp, p) from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def temporary_beside(path: str | Path) -> Path:
    """A temporary path in ``path``'s folder (same file system: the final rename is atomic), with
    ``path``'s suffix and the umask's mode (:func:`file_mode`; mkstemp alone would give 0600)."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part" + p.suffix, dir=p.parent)
    os.close(fd)
    _set_mode(tmp)
    return Path(tmp)


class OutputFolder:
    """A folder a command writes files into (see the module doc). Make one before the work (the
    checks run then; nothing is created), write into ``path``, then call :meth:`finish`
    (manifest, the previous run's stale files removed)."""

    def __init__(self, path: str | Path, command: str, *, force: bool = False, maintained: bool = False):
        self.path, self.command, self.force = Path(path), command, force
        p = self.path
        if p.exists() and not p.is_dir():
            raise OutputRefused(f"{p}: exists and is not a folder")
        _refuse_session(p, f"the {command} folder")
        self.previous = self._read_manifest()
        self.reused = False
        if p.is_dir() and any(p.iterdir()):
            prev = self.previous or {}
            if maintained and prev.get("command") == command and prev.get("maintained"):
                self.reused = True  # e.g. a campaign folder: the campaign command keeps it up to date
            elif not force:
                raise OutputRefused(f"{p}: already exists and is not empty; use --force to replace what "
                                    f"carbody {command} wrote there (other files are left alone)")
        check_writable(p, p)  # a read-only place is refused now, not after the work
        self.maintained = maintained
        self._before = self._snapshot()  # the folder itself is made by whoever writes first

    def _read_manifest(self) -> dict | None:
        try:
            doc = json.loads((self.path / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return doc if isinstance(doc, dict) else None

    def _snapshot(self) -> dict[str, tuple[int, int]]:
        out: dict[str, tuple[int, int]] = {}
        if not self.path.is_dir():
            return out
        for q in self.path.rglob("*"):
            if q.is_file() and q.name != MANIFEST:
                st = q.stat()
                out[q.relative_to(self.path).as_posix()] = (st.st_mtime_ns, st.st_size)
        return out

    def finish(self) -> list[Path]:
        """Record what this run wrote (new or changed files), remove the previous run's files that
        this run did not write again, and return the written files."""
        self.path.mkdir(parents=True, exist_ok=True)
        after = self._snapshot()
        written = sorted(k for k, v in after.items() if self._before.get(k) != v)
        prev = self.previous or {}
        old = set(prev.get("files", [])) if prev.get("command") == self.command else set()
        if self.force or self.reused:
            for name in sorted(old - set(written)):
                q = self.path / name
                if not self.reused and q.is_file():
                    q.unlink()
        files = sorted(set(written) | (old if self.reused else set()))
        manifest = {"command": self.command, "maintained": self.maintained, "files": files,
                    "written_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        with atomic_write(self.path / MANIFEST, "w", encoding="utf-8") as f:
            json.dump(manifest, f, indent=1)
        return [self.path / k for k in written]


def json_finite(o):
    """A document with NaN and infinities as null (and NumPy scalars as Python numbers): what
    every ``--json`` output and JSON file of processing writes, so it stays valid JSON."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: json_finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_finite(v) for v in o]
    if type(o).__module__ == "numpy" and hasattr(o, "item"):  # a NumPy scalar (numpy not imported here)
        return json_finite(o.item())
    return o
