"""Sessions the campaign tests share: fast simulated runs through the real recorder."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from logger.config import load_config
from logger.recorder import Recorder
from logger.simulate import SimulatedTrain

ROOT = Path(__file__).resolve().parents[3]
DURATION_S = 70.0  # three full 20-s sequences and a short one: enough rows, seconds to record


def record_session(out: Path, simulated_config, start_utc: str, direction: str, seed: int, *,
                   duration_s: float = DURATION_S, **simulation) -> Path:
    """A fast simulated session through the real recorder, outbound or in the return direction
    (``simulation.direction``), with any other ``simulation`` field (e.g. ``bounce_hz``)."""
    changes = {"start_utc": start_utc, "seed": seed, "waveform": "two-resonance", "direction": direction, **simulation}
    cfg = simulated_config(simulation=changes)
    train = SimulatedTrain(cfg, fast=True, duration_s=duration_s)
    rec = Recorder(cfg, out, train, train.gps_source(), clock=train.clock, queue_maxsize=64, fsync_interval_s=1.0,
                   config_bytes=load_config(None)[1])
    rec.run(duration_s=duration_s)
    return out


@pytest.fixture(scope="package")
def sessions(tmp_path_factory, simulated_config):
    """Four 70-s sessions on three days: (path, direction) by index; the third is a return run."""
    root = tmp_path_factory.mktemp("campaign_sessions")
    plan = [("2024-06-14T06:30:00Z", "outbound", 1), ("2024-06-15T06:30:00Z", "outbound", 2),
            ("2024-06-15T16:00:00Z", "return", 3), ("2024-06-16T06:30:00Z", "outbound", 4)]
    return {i: (record_session(root / "runs" / f"run{i}", simulated_config, start, direction, seed), direction)
            for i, (start, direction, seed) in enumerate(plan)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise AssertionError(f"the dask scheduler did not listen on {port} within {timeout_s} s")


def dask_cli() -> Path:
    cli = Path(sys.executable).with_name("dask")
    if not cli.exists():
        pytest.skip("the dask command is not installed beside this Python")
    return cli


def dask_env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")


def start_scheduler(port: int) -> subprocess.Popen:
    p = subprocess.Popen([str(dask_cli()), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                         env=dask_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_port(port, 60)
    return p


def start_worker(port: int, hide: Path | None = None) -> subprocess.Popen:
    """A `dask worker` process; with ``hide``, in a mount namespace of its own where that folder is
    an empty tmpfs (unshare(1)): a worker that cannot see a path the campaign's machine sees."""
    cmd = [str(dask_cli()), "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1", "--nworkers", "1", "--no-dashboard"]
    if hide is not None:
        cmd = ["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
               'mount -t tmpfs none "$0" && exec "$@"', str(hide), *cmd]
    return subprocess.Popen(cmd, env=dask_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def can_hide_a_folder(tmp: Path) -> bool:
    d = tmp / "probe-hidden"
    d.mkdir(exist_ok=True)
    (d / "f").write_text("x")
    try:
        r = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                            f'mount -t tmpfs none "{d}" && test ! -e "{d}/f"'], capture_output=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def stop(procs) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture(scope="session")
def recorded_session(simulated_config):
    """recorded_session(out, start_utc, direction, seed, duration_s=70, **simulation) -> out."""
    def make(out: Path, start_utc: str, direction: str, seed: int, **kw) -> Path:
        return record_session(out, simulated_config, start_utc, direction, seed, **kw)
    return make


@pytest.fixture(scope="session")
def dask_procs():
    """Helpers to run a `dask scheduler` / `dask worker` pair (free_port, start_scheduler,
    start_worker, stop, can_hide_a_folder); skipped without the dask command."""
    import types

    dask_cli()
    return types.SimpleNamespace(free_port=free_port, start_scheduler=start_scheduler, start_worker=start_worker,
                                 stop=stop, can_hide_a_folder=can_hide_a_folder)
