"""The model link (chapter-6 beam model of the bench) and the lab report page."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from logger.lab import bench
from processing.lab.model import predicted_accelerance

ROOT = Path(__file__).resolve().parents[2]


def test_model_without_bars_matches_the_bench():
    f = np.arange(6.0, 12.0, 0.01)
    a = predicted_accelerance(False, f)
    k = int(np.argmax(a))
    fb, ab = bench.peak(bench.THESIS_BENCH, False)
    assert f[k] == pytest.approx(fb, abs=0.02)
    assert a[k] == pytest.approx(ab, rel=0.02)


def test_model_with_bars_raises_the_bending_frequency():
    f = np.arange(6.0, 20.0, 0.01)
    f0 = f[np.argmax(predicted_accelerance(False, f))]
    f1 = f[np.argmax(predicted_accelerance(True, f))]
    assert 1.4 < f1 / f0 < 1.7  # the one-mode model: +59 % (the bench: +50 %), see docs/lab.md


def test_model_accelerance_cli_json():
    out = subprocess.run([sys.executable, "-m", "processing.cli", "model", "accelerance", "--freqs", "8:9.6:0.2", "--json"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["peak"]["frequency_hz"] == pytest.approx(8.8)
    assert len(doc["points"]) == 9
    bad = subprocess.run([sys.executable, "-m", "processing.cli", "model", "accelerance", "--point", "2"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


def test_report_of_two_lab_sessions(tmp_path, lab_server):
    from logger.lab.config import load_lab_config, replace_plan
    from logger.lab.run import LabRun

    cfg, raw = load_lab_config(None)
    cfg = replace_plan(cfg, freqs="8.6:9.0:0.2", repeats=2, seconds=2.0)
    sessions = []
    for bars in (False, True):
        srv = lab_server(bars=bars)
        out = tmp_path / ("b" if bars else "nb")
        assert LabRun(cfg, out, address=f"grpc://{srv.address}", fast=True, config_bytes=raw).run()["exit_status"] == "success"
        sessions.append(str(out))
    res = subprocess.run([sys.executable, "-m", "processing.cli", "report", *sessions, "--out", str(tmp_path / "rep")],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    page = (tmp_path / "rep" / "report.html").read_text()
    assert "data:image/png;base64," in page and "frequency shift" in page and "Model" in page
    assert (tmp_path / "rep" / "accelerance.png").stat().st_size > 10_000
