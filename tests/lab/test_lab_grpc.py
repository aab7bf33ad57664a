"""The whole chain (real nidaqmx client → fake gRPC server → simulated bench → MCAP session →
analysis) recovers the accelerance, resonance and damping of the bench it ran on.

What is asserted is the *method*: the analysis's peak, height and half-power damping against the
simulated bench's own truth (:func:`logger.lab.bench.peak`, :func:`logger.lab.bench.modal_damping`),
on the thesis-like bench and on a bench unlike it (another resonance, damping, bars, noise and
drive level). The thesis's numbers (section 8.3.2) are not asserted here: the no-bars bench is
calibrated to 8.8 Hz / 2.119 (a calibration check, ``test_calibration_check_...`` in
test_bench_and_plan.py) and the with-bars bench is a prediction compared with 13.2 Hz / 1.25 /
−41 % in docs/lab.md.
"""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from logger.lab import bench
from logger.lab.config import load_lab_config, replace_plan, validate
from logger.lab.run import LabRun
from logger.reader import Recording
from processing.lab.analysis import analyse_lab, compare

#: A bench unlike the thesis's: thicker beam (11.3 Hz), half the damping, a stiffer rubber, thicker
#: bars with stiffer, lossier fastenings (14.9 Hz with bars), 3× the sensor noise, 2.5× the drive.
OTHER_BENCH = dataclasses.replace(bench.THESIS_BENCH, thickness_m=0.015, beam_eta=0.04, support_k_n_per_m=5000.0,
                                  bars_d_m=0.0025, bars_K=5.0, bars_eta_joint=0.2, accel_noise_ms2=0.01,
                                  force_noise_n=0.03)
OTHER_DRIVE_V = 0.25

# Tolerances of the method (2 repeats × 3 s per frequency, 0.05 Hz steps across the half-power band):
# about 3× the largest error seen on these four benches (peak 0.005 Hz, height 0.3 %, points 0.5 %,
# ζ 0.6 %), docs/lab.md.
F_TOL_HZ = 0.02
A_TOL_REL = 0.015
ZETA_TOL_REL = 0.05


def _plan(params, bars):
    """Frequencies around the bench's own resonance: 0.05 Hz across ±2.5 half-power bandwidths,
    0.25 Hz out to ±1.5 Hz (what an operator does after a coarse sweep)."""
    fp, _ = bench.peak(params, bars)
    half = max(2.5 * bench.modal_damping(params, bars)[2] * fp, 0.3)
    fine = np.arange(fp - half, fp + half + 1e-9, 0.05)
    coarse = np.concatenate([np.arange(fp - 1.5, fp - half, 0.25), np.arange(fp + half + 0.25, fp + 1.5 + 1e-9, 0.25)])
    return ",".join(f"{x:.3f}" for x in np.sort(np.concatenate([fine, coarse])))


def _run(tmp_path, server, name, freqs, amplitude_v=None):
    cfg, raw = load_lab_config(None)
    cfg = replace_plan(cfg, freqs=freqs, repeats=2, seconds=3.0)
    if amplitude_v is not None:
        cfg = dataclasses.replace(cfg, lab=dataclasses.replace(cfg.lab, excitation=dataclasses.replace(
            cfg.lab.excitation, amplitude_v=amplitude_v)))
        validate(cfg)
    out = tmp_path / name
    closing = LabRun(cfg, out, address=f"grpc://{server.address}", fast=True, config_bytes=raw).run()
    assert closing["exit_status"] == "success", closing["reason"]
    assert closing["output_zeroed"] == "true"
    assert server.hw.ao_output_v == 0.0
    assert server.hw.ao_max_abs_v <= cfg.lab.excitation.amplitude_v + 1e-12
    return out


CASES = {"thesis_no_bars": (bench.THESIS_BENCH, False, None), "thesis_bars": (bench.THESIS_BENCH, True, None),
         "other_no_bars": (OTHER_BENCH, False, OTHER_DRIVE_V), "other_bars": (OTHER_BENCH, True, OTHER_DRIVE_V)}


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    from logger.lab.sim_devices import FAST_SPEEDUP, BenchHardware, LabFakeServer

    tmp = tmp_path_factory.mktemp("lab")
    out = {}
    for name, (params, bars, drive) in CASES.items():
        with LabFakeServer(0, hardware=BenchHardware(bars=bars, params=params, speedup=FAST_SPEEDUP)) as srv:
            out[name] = _run(tmp, srv, name, _plan(params, bars), drive)
            assert srv.unimplemented_calls == []  # nothing passed by the fake's leniency
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_analysis_recovers_the_benchs_resonance_peak_and_damping(sessions, case):
    params, bars, _ = CASES[case]
    r = analyse_lab(sessions[case])
    f_true, a_true = bench.peak(params, bars)
    zeta_true = bench.modal_damping(params, bars)[2]
    assert r.response.channel == "mid_z"
    assert r.response.peak_frequency_hz == pytest.approx(f_true, abs=F_TOL_HZ)
    assert r.response.peak_accelerance == pytest.approx(a_true, rel=A_TOL_REL)
    assert r.response.damping_ratio == pytest.approx(zeta_true, rel=ZETA_TOL_REL)
    # Every point's accelerance against the bench's at that frequency (not only the peak).
    f = np.array([p.frequency_hz for p in r.response.points])
    a = np.array([p.accelerance for p in r.response.points])
    np.testing.assert_allclose(a, np.abs(bench.accelerance(params, bars, f)), rtol=A_TOL_REL)
    assert all(p.repeats == 2 and p.coherence is None for p in r.response.points)
    assert not r.h1


@pytest.mark.parametrize("which", ["thesis", "other"])
def test_compare_gives_the_benchs_shift_and_reduction(sessions, which):
    p = CASES[f"{which}_no_bars"][0]
    c = compare(analyse_lab(sessions[f"{which}_no_bars"]), analyse_lab(sessions[f"{which}_bars"]))
    (f0, a0), (f1, a1) = bench.peak(p, False), bench.peak(p, True)
    assert c["frequency_shift_pct"] == pytest.approx((f1 - f0) / f0 * 100, abs=1.0)
    assert c["reduction_pct"] == pytest.approx((a0 - a1) / a0 * 100, abs=4.0)


def test_session_format_and_cli_json(sessions):
    rec = Recording(sessions["thesis_no_bars"])
    assert not rec.recovered and rec.closing["exit_status"] == "success"
    steps = [e for e in rec.events if e.kind == "STEP"]
    assert len(steps) == 2 * len(set(round(e.frequency_hz, 6) for e in steps))
    assert all(e.duration_s == pytest.approx(3.0) for e in steps)
    topics = set(rec.parts[0].message_counts)
    assert {"/accel/mid_z", "/force/drive", "/excitation/drive", "/logger/event"} <= topics
    lab = rec.parts[0].metadata["carbody.lab"]
    assert lab["amplifier_gain"] == "5.0" and lab["force_shares_accel_clock"] == "false"
    force_meta = rec.parts[0].metadata["carbody.channel.force.drive"]
    assert float(force_meta["shunt_cal_gain_adjust"]) == pytest.approx(1 / (1 - 0.015), rel=1e-6)
    out = subprocess.run([sys.executable, "-m", "processing.cli", "lab", "analyse", str(sessions["thesis_no_bars"]), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert set(doc) == {"schema_version", "channel", "points", "peak", "channels"} and doc["schema_version"] == 1
    assert set(doc["points"][0]) == {"frequency_hz", "accelerance", "accelerance_sd", "coherence", "repeats"}
    assert set(doc["peak"]) == {"frequency_hz", "accelerance", "damping_ratio"}
    assert [c["channel"] for c in doc["channels"]] == ["quarter_drive_z", "quarter_free_z"]
    out = subprocess.run([sys.executable, "-m", "processing.cli", "lab", "compare", str(sessions["thesis_no_bars"]),
                          str(sessions["thesis_bars"])], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert set(json.loads(out.stdout)) == {"schema_version", "frequency_shift_pct", "reduction_pct", "a", "b"}


def test_independent_reader_checks_the_lab_part(sessions):
    import shutil
    from pathlib import Path

    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if rerun is None:
        pytest.skip("the rerun CLI (rerun-sdk) is not installed")
    part = sorted(Path(sessions["thesis_bars"]).glob("part-*.mcap"))[0]
    r = subprocess.run([rerun, "mcap", "check", str(part)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    for topic in ("/accel/mid_z", "/force/drive", "/excitation/drive", "/logger/event"):
        assert any(line.startswith("ok") and topic in line for line in r.stdout.splitlines()), r.stdout
