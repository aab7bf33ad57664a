"""Output safety: no command destroys a user's file or writes into a session (docs/cli.md).

Every command that writes checks its target *before* any work starts:

- :func:`output_file` — one file (``replay --save``, ``export --out``): refused if it exists
  (unless ``force``) or is a folder; written through :func:`atomic_write` (a temporary file beside
  it, renamed at the end), so an interrupted command leaves the old file or none, never half.
- :class:`OutputFolder` — a folder of files (``analyse --out``, ``report --out``, lab and
  campaign reports): refused if it exists and is not empty (unless ``force``). The folder keeps a
  manifest (``.carbody-output.json``: which command wrote which files); with ``force`` the files of
  the previous run that this run did not write again are removed, anything else (the user's own
  files) is left alone. A folder marked as *maintained* by a command (a campaign folder) is
  reused by that command without ``force``.

Neither ever accepts a target inside a session folder (a folder holding ``part-NNNN.mcap``) or the
session folder itself: a session is never written to. ``record`` and ``import`` do not use this
module's ``force``: a session is created new or refused (logger/recorder.py).
"""

from __future__ import annotations

import contextlib
import json
import os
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
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb", **kwargs) -> Iterator:
    """Open a temporary file beside ``path``; on success it replaces ``path`` in one rename, on an
    error (or Ctrl-C) it is removed and ``path`` is untouched."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part", dir=p.parent)
    os.close(fd)
    try:
        with open(tmp, mode, **kwargs) as f:
            yield f
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def temporary_beside(path: str | Path) -> Path:
    """A temporary path in ``path``'s folder (same file system: the final rename is atomic)."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part" + p.suffix, dir=p.parent)
    os.close(fd)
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
