"""Done-when: the whole chain (real nidaqmx client → fake gRPC server → simulated bench → MCAP
session → analysis) gives the thesis's numbers back (section 8.3.2)."""

import json
import subprocess
import sys

import pytest

from logger.lab.config import load_lab_config, replace_plan
from logger.lab.run import LabRun
from logger.reader import Recording
from processing.lab.analysis import analyse_lab, compare

# Plans around the resonances: 0.2 Hz steps, 0.1 Hz near the peaks, wide enough for the
# half-power points (bending ζ ≈ 0.034 without bars, 0.058 with).
PLAN_NO_BARS = "7.8:8.4:0.2,8.5:9.1:0.1,9.2:9.8:0.2"
PLAN_BARS = "11.8:12.6:0.2,12.8:13.6:0.1,13.8:14.6:0.2"


def _run(tmp_path, server, name, freqs):
    cfg, raw = load_lab_config(None)
    cfg = replace_plan(cfg, freqs=freqs, repeats=2, seconds=3.0)
    out = tmp_path / name
    closing = LabRun(cfg, out, address=f"grpc://{server.address}", fast=True, config_bytes=raw).run()
    assert closing["exit_status"] == "success", closing["reason"]
    assert closing["output_zeroed"] == "true"
    assert server.hw.ao_output_v == 0.0
    assert server.hw.ao_max_abs_v <= cfg.lab.excitation.amplitude_v + 1e-12
    return out


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    from logger.lab.sim_devices import FAST_SPEEDUP, BenchHardware, LabFakeServer

    tmp = tmp_path_factory.mktemp("lab")
    out = {}
    for bars, name, plan in ((False, "no_bars", PLAN_NO_BARS), (True, "bars", PLAN_BARS)):
        with LabFakeServer(0, hardware=BenchHardware(bars=bars, speedup=FAST_SPEEDUP)) as srv:
            out[name] = _run(tmp, srv, name, plan)
            assert srv.unimplemented_calls == []  # nothing passed by the fake's leniency
    return out


def test_without_bars_resonance_and_peak(sessions):
    r = analyse_lab(sessions["no_bars"])
    assert r.response.channel == "mid_z"
    assert r.response.peak_frequency_hz == pytest.approx(8.8, abs=0.1)
    assert r.response.peak_accelerance == pytest.approx(2.119, rel=0.05)
    assert r.response.damping_ratio == pytest.approx(0.0343, rel=0.25)  # the bench's fitted ζ
    assert all(p.repeats == 2 and p.coherence is None for p in r.response.points)
    assert not r.h1


def test_with_bars_resonance_and_peak(sessions):
    r = analyse_lab(sessions["bars"])
    assert r.response.peak_frequency_hz == pytest.approx(13.2, abs=0.1)
    assert r.response.peak_accelerance == pytest.approx(1.25, rel=0.05)


def test_compare_gives_the_thesis_shift_and_reduction(sessions):
    c = compare(analyse_lab(sessions["no_bars"]), analyse_lab(sessions["bars"]))
    assert c["frequency_shift_pct"] == pytest.approx(50.0, abs=2.0)
    assert c["reduction_pct"] == pytest.approx(41.0, abs=3.0)


def test_session_format_and_cli_json(sessions):
    rec = Recording(sessions["no_bars"])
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
    out = subprocess.run([sys.executable, "-m", "processing.cli", "lab", "analyse", str(sessions["no_bars"]), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert set(doc) == {"schema_version", "channel", "points", "peak", "channels"} and doc["schema_version"] == 1
    assert set(doc["points"][0]) == {"frequency_hz", "accelerance", "accelerance_sd", "coherence", "repeats"}
    assert set(doc["peak"]) == {"frequency_hz", "accelerance", "damping_ratio"}
    assert [c["channel"] for c in doc["channels"]] == ["quarter_drive_z", "quarter_free_z"]
    out = subprocess.run([sys.executable, "-m", "processing.cli", "lab", "compare", str(sessions["no_bars"]),
                          str(sessions["bars"])], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert set(json.loads(out.stdout)) == {"schema_version", "frequency_shift_pct", "reduction_pct", "a", "b"}


def test_independent_reader_checks_the_lab_part(sessions):
    import shutil
    from pathlib import Path

    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if rerun is None:
        pytest.skip("the rerun CLI (rerun-sdk) is not installed")
    part = sorted(Path(sessions["bars"]).glob("part-*.mcap"))[0]
    r = subprocess.run([rerun, "mcap", "check", str(part)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    for topic in ("/accel/mid_z", "/force/drive", "/excitation/drive", "/logger/event"):
        assert any(line.startswith("ok") and topic in line for line in r.stdout.splitlines()), r.stdout

