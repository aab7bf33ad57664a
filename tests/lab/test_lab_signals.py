"""The real signal path of `carbody lab run` (SIGINT), --fast refused off the simulated bench, H1."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from logger import ConfigError
from logger.lab.config import load_lab_config
from logger.lab.run import LabRun
from logger.reader import Recording
from processing.lab.analysis import h1_coherence

ROOT = Path(__file__).resolve().parents[2]


def test_sigint_ends_the_run_with_the_output_zeroed(tmp_path):
    out = tmp_path / "s"
    p = subprocess.Popen([sys.executable, "-m", "processing.cli", "lab", "run", "--daq", "sim://", "--freqs", "8.6:9.4:0.2",
                          "--repeats", "2", "--seconds", "2", "--out", str(out), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("part-*.mcap")):
        time.sleep(0.1)
    time.sleep(3.0)  # paced: the drive is on
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr  # stopped by the user: exit 0
    assert "output at 0 V" in stdout
    rec = Recording(out)
    assert rec.closing["exit_status"] == "abort" and rec.closing["output_zeroed"] == "true"


def test_fast_refused_off_the_simulated_bench(tmp_path):
    cfg, raw = load_lab_config(None)
    with pytest.raises(ConfigError, match="--fast applies only to the simulated bench"):
        LabRun(cfg, tmp_path / "s", address="", fast=True, config_bytes=raw).run()
    assert not (tmp_path / "s").exists()


def test_h1_and_coherence_on_a_shared_clock():
    rate, f = 2048.0, 8.8
    t = np.arange(int(5 * rate)) / rate
    rng = np.random.default_rng(3)
    force = np.sin(2 * np.pi * f * t) + 0.05 * rng.standard_normal(len(t))
    accel = 2.0 * np.sin(2 * np.pi * f * t - 0.7) + 0.05 * rng.standard_normal(len(t))
    h1, coh = h1_coherence(force, accel, rate, f)
    assert abs(h1) == pytest.approx(2.0, rel=0.05)
    assert np.angle(h1) == pytest.approx(-0.7, abs=0.1)
    assert coh > 0.95
    _, coh_noise = h1_coherence(force, rng.standard_normal(len(t)), rate, f)
    assert coh_noise < 0.5
