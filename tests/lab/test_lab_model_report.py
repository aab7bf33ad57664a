"""The model link (chapter-6 beam model of the bench) and the lab report page."""

import dataclasses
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


@pytest.mark.parametrize("bars", [False, True])
def test_model_and_bench_share_one_bar_model(bars):
    """processing's chapter-6 model (one bending mode) and the bench's Ritz beam cut to one bending
    mode are the same physics (beam, rubber, bar element, loss factors): the same accelerance."""
    f = np.arange(5.0, 20.0, 0.05)
    p1 = dataclasses.replace(bench.THESIS_BENCH, n_bending=1)
    np.testing.assert_allclose(predicted_accelerance(bars, f), np.abs(bench.accelerance(p1, bars, f)), rtol=3e-3)


def test_with_bars_prediction_one_mode_over_ritz():
    """The thesis's single-bending-mode method stiffens more than the converged beam: the bars' end
    moments also bend the higher modes (docs/lab.md, docs/model.md)."""
    f = np.arange(6.0, 20.0, 0.01)
    f0 = f[np.argmax(predicted_accelerance(False, f))]
    f1 = f[np.argmax(predicted_accelerance(True, f))]
    fr, _ = bench.peak(bench.THESIS_BENCH, True)
    f20, _ = bench.peak(dataclasses.replace(bench.THESIS_BENCH, n_bending=20), True)
    assert f1 > fr > f0 * 1.1
    assert fr == pytest.approx(f20, rel=0.01)  # the bench's 8 modes are converged within 1 %


def test_model_accelerance_cli_json():
    out = subprocess.run([sys.executable, "-m", "processing.cli", "model", "accelerance", "--freqs", "8:9.6:0.2", "--json"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["peak"]["frequency_hz"] == pytest.approx(8.8)
    assert len(doc["points"]) == 9 and doc["beam_modes"] == 1
    ritz = subprocess.run([sys.executable, "-m", "processing.cli", "model", "accelerance", "--bars", "non-inertia",
                           "--beam-modes", "8", "--freqs", "10:12:0.01", "--json"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert ritz.returncode == 0, ritz.stderr
    assert json.loads(ritz.stdout)["peak"]["frequency_hz"] == pytest.approx(bench.peak(bench.THESIS_BENCH, True)[0], abs=0.01)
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
