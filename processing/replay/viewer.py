"""Control of the Rerun viewer for ``carbody replay``: where to save by default, which viewer
binary to run and how to stop it — plain process calls, no POSIX process groups, so ``--serve``
works the same on Windows (docs/replay.md). Rerun itself is imported only by processing/replay/session.py."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

from processing import ProcessingError


class ReplayError(ProcessingError, ValueError):
    """Bad input for a replay (exit status 2)."""


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")


def default_rrd_path(path: Path) -> Path:
    """Beside the session, never inside it (a session folder is never written to)."""
    path = path.resolve()
    if path.is_dir():
        return path.with_name(path.name + ".rrd")
    return path.parent.with_name(f"{path.parent.name}-{path.stem}.rrd")


def rerun_executable() -> str:
    here = Path(sys.executable).with_name("rerun")
    if here.exists():
        return str(here)
    found = shutil.which("rerun")
    if not found:
        raise ReplayError("the Rerun viewer (rerun) is not installed: pip install rerun-sdk")
    return found


def interrupt(signum, frame):
    raise KeyboardInterrupt


def viewer_binary() -> str:
    """The Rerun viewer binary itself (not the ``rerun`` entry-point wrapper, which runs it as a
    child: stopping the wrapper would leave the viewer serving). Found where the rerun-sdk wheel
    puts it, as its own wrapper finds it (``rerun_cli/__main__.py``)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise ReplayError("the Rerun viewer is not installed: pip install 'carbody[replay]'")
    here = Path(spec.origin).parent
    exe = ".exe" if sys.platform.startswith("win") else ""
    candidates = [here / "Rerun.app" / "Contents" / "MacOS" / "Rerun", here / f"rerun{exe}"]
    if os.environ.get("RERUN_CLI_PATH"):
        candidates.insert(0, Path(os.environ["RERUN_CLI_PATH"]))
    for c in candidates:
        if c.is_file():
            return str(c)
    raise ReplayError(f"the Rerun viewer binary is missing from {here}: reinstall rerun-sdk")


def stop(proc: subprocess.Popen) -> None:
    """Stop the viewer (terminate, then kill after 5 s): plain process calls, on any OS."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
