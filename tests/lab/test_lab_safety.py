"""Bad input refused before any output is driven; Ctrl-C, a device error during a step and a killed
server leave the output at 0 V (the fake records what the NI 9263 puts out) and the session readable."""

import dataclasses
import signal
import socket
import subprocess
import sys
import threading
import time
import json
from pathlib import Path

import pytest

from logger import ConfigError
from logger.lab.config import load_lab_config, replace_plan, validate
from logger.lab.run import LabRun
from logger.lab.sim_devices import ReadFault
from logger.reader import Recording
from processing.lab.analysis import analyse_lab

ROOT = Path(__file__).resolve().parents[2]


def _cfg(**plan):
    cfg, raw = load_lab_config(None)
    plan.setdefault("freqs", "8.6,8.8,9.0")
    plan.setdefault("repeats", 2)
    plan.setdefault("seconds", 2.0)
    return replace_plan(cfg, **plan), raw


def _with(cfg, section, **changes):
    lab = dataclasses.replace(cfg.lab, **{section: dataclasses.replace(getattr(cfg.lab, section), **changes)})
    return dataclasses.replace(cfg, lab=lab)


@pytest.mark.parametrize("section,changes,message", [
    ("excitation", {"amplitude_v": 0.8}, "amplitude_v: 0.8 V is outside"),
    ("excitation", {"limit_v": 12.0}, "limit_v: must be in (0, 10]"),
    ("excitation", {"physical_channel": "cDAQ1Mod3/ai0"}, "not an analog output channel"),
    ("force", {"rated_output_mv_per_v": 0.0}, "has no calibration"),
    ("force", {"sample_rate_hz": 200.0}, "at most 100 S/s"),
    ("accel", {"sample_rate_hz": 2000.0}, "not an NI 9234 rate"),
])
def test_bad_configuration_refused(section, changes, message):
    cfg, _ = _cfg()
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("]", r"\]")):
        validate(_with(cfg, section, **changes))


def test_frequency_outside_the_limits_refused():
    with pytest.raises(ConfigError, match="50 Hz is outside the configured limits"):
        _cfg(freqs="8:10:1,50")


def test_output_on_a_module_that_is_not_ao_refused_before_any_output(tmp_path, lab_server):
    srv = lab_server()
    cfg, raw = _cfg()
    cfg = _with(cfg, "excitation", physical_channel="cDAQ1Mod1/ao0")  # the 9234 slot
    with pytest.raises(ConfigError, match="is on a NI 9234, not an analog output module"):
        LabRun(cfg, tmp_path / "s", address=f"grpc://{srv.address}", fast=True, config_bytes=raw).run()
    assert not (tmp_path / "s").exists()
    assert srv.hw.ao_max_abs_v == 0.0 and "WriteAnalogF64" not in srv.calls and "CreateAOVoltageChan" not in srv.calls


def test_cli_refusal_is_one_line_exit_2(tmp_path):
    out = subprocess.run([sys.executable, "-m", "processing.cli", "lab", "run", "--daq", "sim://", "--fast",
                          "--freqs", "8:9:0.5", "--seconds", "0.1", "--out", str(tmp_path / "s")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "fewer than 4 periods" in out.stderr
    out = subprocess.run([sys.executable, "-m", "processing.cli", "lab", "run", "--daq", "grpc://127.0.0.1:1",
                          "--fast", "--out", str(tmp_path / "s")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 2 and "Traceback" not in out.stderr


def _check_zero_and_readable(srv, out, status):
    assert srv.hw.ao_output_v == 0.0
    assert srv.hw.ao_last_written_v == 0.0
    rec = Recording(out)
    assert rec.closing["exit_status"] == status
    assert rec.closing["output_zeroed"] == "true"
    return rec


def test_stop_mid_step_ramps_down_and_zeroes(tmp_path, lab_server):
    # Paced (real-time clocks): the stop comes a few seconds into a 30-s plan.
    srv = lab_server(speedup=1.0)
    cfg, raw = _cfg(freqs="8.6,8.8,9.0,9.2", repeats=2, seconds=2.0)
    cfg = _with(cfg, "excitation", lead_s=1.5)  # a loaded test machine: write well ahead
    stop = threading.Event()
    run = LabRun(cfg, tmp_path / "s", address=f"grpc://{srv.address}", config_bytes=raw, stop_event=stop)

    def press_ctrl_c():  # what the CLI's SIGINT handler does
        while run._generated_cache < run.schedule.steps[1].start + 500:
            time.sleep(0.01)
        stop.set()

    threading.Thread(target=press_ctrl_c, daemon=True).start()
    closing = run.run()
    rec = _check_zero_and_readable(srv, tmp_path / "s", "abort")
    assert int(closing["steps"]) < len(run.schedule.steps)
    assert any(e.kind == "WARNING" and "stopped by the user" in e.message for e in rec.events)
    # The drive that was written ramps down to zero: no step.
    from logger.reader import PartInfo, iter_part
    from logger import format as fmt
    import numpy as np

    v = np.concatenate([fmt.unpack_samples(fmt.AccelBlock.FromString(m.data).samples)
                        for _, m in iter_part(rec.parts[0].path, PartInfo(rec.parts[0].path), topics={"/excitation/drive"})])
    assert v[-1] == 0.0 and np.max(np.abs(np.diff(v))) < 0.1 * 2 * np.pi * 9.2 / 1000 * 1.01
    r = analyse_lab(tmp_path / "s")  # the completed repeats analyse, the cut ones are left out
    assert r.response.points[0].repeats >= 1
    # Every announced recording reaching into the ramp down is left out, the others are used.
    steps = [e for e in rec.events if e.kind == "STEP"]
    cuts = [e for e in rec.events if e.kind == "MARK" and e.tag == "step_cut"]
    import re

    warn = next(e for e in rec.events if e.kind == "WARNING" and "stopped by the user" in e.message)
    ramp_from = int(re.search(r"ramped down from sample (\d+)", warn.message)[1])  # AO sample index
    n_cut = sum(1 for e in steps if e.sample_index + round(e.duration_s * 1000) > ramp_from)
    assert len(cuts) == n_cut and sum(1 for x in r.skipped if "cut short by a stop" in x) == n_cut
    assert sum(p.repeats for p in r.response.points) == len(steps) - n_cut


def test_device_error_during_a_step_zeroes_the_output(tmp_path, lab_server):
    srv = lab_server(faults=[ReadFault(at_s=1e9, task_kind="accel")])
    cfg, raw = _cfg()
    run = LabRun(cfg, tmp_path / "s", address=f"grpc://{srv.address}", fast=True, config_bytes=raw)
    # Arm the fault at the second step's device time, once the run has started.
    def arm():
        while not srv._tasks or not any(t.started and t.t0 is not None for t in srv._tasks.values()):
            time.sleep(0.005)
        t0 = next(t.t0 for t in srv._tasks.values() if t.started and t.t0 is not None)
        srv.faults[0] = ReadFault(at_s=t0 + run.schedule.steps[1].start / 1000.0 + 0.5, task_kind="accel")
    threading.Thread(target=arm, daemon=True).start()
    closing = run.run()
    assert closing["exit_status"] == "fail" and "-200361" in closing["reason"]
    rec = _check_zero_and_readable(srv, tmp_path / "s", "fail")
    assert any(e.kind == "ERROR" and "-200361" in e.message for e in rec.events)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _server(port, state):
    p = subprocess.Popen([sys.executable, "-m", "processing.cli", "sim-daq", "--lab", "--fast", "--port", str(port),
                          "--state", str(state)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    assert p.stdout.readline().strip() == f"grpc://127.0.0.1:{port}"
    return p


def test_killed_server_output_zeroed_when_it_returns_and_session_recoverable(tmp_path):
    port, state = _free_port(), tmp_path / "hw.json"
    srv = _server(port, state)
    cfg, raw = _cfg(freqs="8.6,8.8,9.0,9.2", repeats=3, seconds=3.0)
    out = tmp_path / "s"
    client = subprocess.Popen([sys.executable, "-m", "processing.cli", "lab", "run", "--daq", f"grpc://127.0.0.1:{port}",
                               "--fast", "--freqs", "8.6,8.8,9.0,9.2", "--repeats", "3", "--seconds", "3",
                               "--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # kill -9 the server while the drive is on
            if state.exists():
                s = json.loads(state.read_text())
                if abs(s["ao_output_v"]) > 0.02:  # the output itself is driven
                    break
            time.sleep(0.02)
        srv.send_signal(signal.SIGKILL)
        srv.wait(10)
        held = json.loads(state.read_text())
        assert abs(held["ao_output_v"]) > 0  # what a dead server leaves on the output: not zero
        time.sleep(1.0)
        srv = _server(port, state)  # the device server comes back (the chassis kept its output)
        rc = client.wait(120)
    finally:
        client.kill()
        srv.send_signal(signal.SIGTERM)
        srv.wait(10)
    assert rc == 1, client.stderr.read()
    assert json.loads(state.read_text())["ao_output_v"] == 0.0
    rec = Recording(out)
    assert rec.closing["exit_status"] == "fail" and rec.closing["output_zeroed"] == "true"
    assert any("zeroed by recovery" in e.message for e in rec.events)
