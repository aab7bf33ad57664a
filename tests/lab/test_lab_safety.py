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


# ---- issue 23, item 10: the lab's output safety ------------------------------------------------

import math
import os

from logger.lab.run import REGISTRY_GLOB, _console_ctrl, install_stop_handlers
from logger.lab.sim_devices import BenchHardware, LabFakeServer, SlowCall


def _short(**plan):
    plan.setdefault("freqs", "8.8")
    plan.setdefault("repeats", 1)
    plan.setdefault("seconds", 2.0)
    plan.setdefault("settle_s", 0.5)
    plan.setdefault("settle_cycles", 4.0)
    return _cfg(**plan)


def test_zero_volts_before_the_first_sample_and_through_offset_nulling(tmp_path, lab_server):
    """A crashed run left 0.3 V on the 9263 (the chassis keeps its output). Why (the issue): no
    0 V write at start, the value stayed on through offset nulling. Now 0 V comes first."""
    state = tmp_path / "hw.json"
    state.write_text(json.dumps({"ao_output_v": 0.3}))
    srv = lab_server(state_file=state)
    assert srv.hw.ao_output_v == pytest.approx(0.3)
    cfg, raw = _short()
    closing = LabRun(cfg, tmp_path / "s", address=f"grpc://{srv.address}", fast=True, config_bytes=raw).run()
    assert closing["exit_status"] == "success", closing["reason"]
    assert srv.hw.ao_at_offset_nulling == [0.0]
    rec = _check_zero_and_readable(srv, tmp_path / "s", "success")
    assert rec.parts[0].metadata[fmt_lab()]["output_zeroed_at_start"] == "true"


def fmt_lab():
    from logger import format as fmt

    return fmt.META_LAB


def _paced(tmp_path, **hw):
    hw.setdefault("speedup", 1.0)
    faults = hw.pop("faults", ())
    return LabFakeServer(0, hardware=BenchHardware(**hw), faults=faults).start()


def test_a_host_stall_longer_than_the_lead_leaves_the_output_at_a_zero_crossing(tmp_path):
    """Paced: the server answers one call 1.2 s late (> the 0.5-s lead): the generation runs out
    (−200290). Why (the issue): the 9263 then held up to 0.08 V (the drive's value where the
    writes stopped). Every write now ends next to a zero crossing: the value held is
    ≤ amplitude × sin(π f / rate) (2.8 mV at 8.8 Hz), within one lead of the stall's start."""
    srv = _paced(tmp_path, faults=[SlowCall("GetWriteAttributeUInt64", 30, 1.2)])
    try:
        cfg, raw = _short()
        run = LabRun(cfg, tmp_path / "s", address=f"grpc://{srv.address}", config_bytes=raw)
        closing = run.run()
        bound = 0.1 * math.sin(math.pi * 8.8 / 1000.0) * 1.02
        assert srv.slow_calls, "the stall never happened"
        assert len(srv.hw.underflows) == 1, srv.hw.underflows
        t_under, held = srv.hw.underflows[0]
        assert abs(held) <= bound, (held, bound)
        assert t_under - srv.slow_calls[0][1] <= cfg.lab.excitation.lead_s + 0.05
        assert run.quiet_held_v and max(run.quiet_held_v) <= bound  # every write ended quiet
        print(f"stall past the lead: held {held * 1e3:.2f} mV (bound {bound * 1e3:.2f} mV), "
              f"{t_under - srv.slow_calls[0][1]:.2f} s after the stall began")
        assert closing["output_zeroed"] == "true" and srv.hw.ao_output_v == 0.0
    finally:
        srv.stop(grace=0.1)


def test_a_slow_disk_does_not_starve_the_drive_and_an_empty_interlock_needs_confirmation(tmp_path, monkeypatch):
    """Every fsync takes 0.8 s (a stalling disk). Why (the issue): the loop fsynced on the AO
    thread, so a stall longer than the 0.5-s lead underflowed the output. The devices report they
    are real (not simulated) and `lab.amplifier.interlock` is empty: refused unless confirmed."""
    srv = _paced(tmp_path, reports_simulated=False)
    try:
        cfg, raw = _short()
        assert cfg.lab.amplifier.interlock == ""
        with pytest.raises(ConfigError, match=r"^lab\.amplifier\.interlock: empty .* --confirm-no-interlock"):
            LabRun(cfg, tmp_path / "refused", address=f"grpc://{srv.address}", config_bytes=raw).run()
        assert not (tmp_path / "refused").exists() and srv.hw.ao_max_abs_v == 0.0
        assert "WriteAnalogF64" not in srv.calls and "CreateAOVoltageChan" not in srv.calls
        real_fsync = os.fsync
        threads = []

        def slow_fsync(fd):
            threads.append(threading.current_thread().name)
            time.sleep(0.8)
            real_fsync(fd)

        monkeypatch.setattr(os, "fsync", slow_fsync)
        run = LabRun(cfg, tmp_path / "s", address=f"grpc://{srv.address}", config_bytes=raw, confirm_no_interlock=True)
        closing = run.run()
        monkeypatch.setattr(os, "fsync", real_fsync)
        assert closing["exit_status"] == "success", closing["reason"]
        assert srv.hw.underflows == []
        assert "lab-housekeeping" in threads
        assert srv.hw.ao_output_v == 0.0
    finally:
        srv.stop(grace=0.1)


def test_a_crashed_runs_tasks_are_cleared_by_the_next_run(tmp_path, lab_server):
    """A `lab run` killed with -9 leaves its tasks on the gRPC server (sessions persist), the AO
    one keeping the NI 9263 reserved. Why (the issue): random task names, so a restart could
    not find them. Now they are named per run and listed beside the session folders."""
    srv = lab_server()
    out = tmp_path / "a"
    client = subprocess.Popen([sys.executable, "-m", "processing.cli", "lab", "run", "--daq", f"grpc://{srv.address}",
                               "--fast", "--freqs", "8.6,8.8,9.0,9.2", "--repeats", "3", "--seconds", "3",
                               "--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              cwd=ROOT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (srv.hw.task_owner is not None and srv.hw.task_owner.started
                                                    and srv.hw.ao_max_abs_v > 0.02):
            time.sleep(0.01)
        client.send_signal(signal.SIGKILL)
        client.wait(10)
    finally:
        if client.poll() is None:
            client.kill()
        client.stdout.close()
        client.stderr.close()
    left = [n for n in srv.sessions if n.startswith("carbody-lab-")]
    assert any(n.endswith("-ao") for n in left), srv.sessions
    registry = list(tmp_path.glob(REGISTRY_GLOB))
    assert len(registry) == 1 and set(json.loads(registry[0].read_text())["tasks"]) >= set(left)
    cfg, raw = _short()
    # Within REGISTRY_STALE_S the crashed run may still be alive: its output is not touched.
    with pytest.raises(ConfigError, match="reserved by another task"):
        LabRun(cfg, tmp_path / "b", address=f"grpc://{srv.address}", fast=True, config_bytes=raw).run()
    os.utime(registry[0], (time.time() - 60, time.time() - 60))  # … its heartbeat stopped a minute ago
    closing = LabRun(cfg, tmp_path / "c", address=f"grpc://{srv.address}", fast=True, config_bytes=raw).run()
    assert closing["exit_status"] == "success", closing["reason"]
    rec = _check_zero_and_readable(srv, tmp_path / "c", "success")
    assert any(e.kind == "WARNING" and "crashed lab run" in e.message for e in rec.events)
    assert not [n for n in srv.sessions if n in left]
    assert list(tmp_path.glob(REGISTRY_GLOB)) == []  # the clean run removed its own


def test_console_close_handler_stops_and_waits_for_zero(tmp_path, lab_server):
    """Windows ends a console process a few seconds after its window is closed (CTRL_CLOSE_EVENT).
    Why (the issue): no handler, the last value stayed on. On Linux the handler function runs
    directly: it sets the emergency stop and returns only once the output is at 0 V."""
    srv = lab_server(speedup=1.0)
    cfg, raw = _short(freqs="8.6,8.8", repeats=2)
    stop = threading.Event()
    run = LabRun(cfg, tmp_path / "s", address=f"grpc://{srv.address}", config_bytes=raw, stop_event=stop)
    assert _console_ctrl(run, stop, 0) is False and not stop.is_set()  # Ctrl-C: Python's SIGINT handler
    result = {}

    def close_console():
        while run._generated_cache < run.schedule.steps[0].start + 200:
            time.sleep(0.01)
        t0 = time.monotonic()
        result["handled"] = _console_ctrl(run, stop, 2)  # CTRL_CLOSE_EVENT
        result["waited"] = time.monotonic() - t0
        result["output"] = srv.hw.ao_output_v

    th = threading.Thread(target=close_console, daemon=True)
    th.start()
    closing = run.run()
    th.join(10)
    assert result["handled"] is True and result["output"] == 0.0 and result["waited"] < 4.5, result
    assert closing["exit_status"] == "abort" and closing["output_zeroed"] == "true"
    assert run.estop_event.is_set()


def test_stop_handlers_installed_and_restored(tmp_path):
    run = LabRun(_short()[0], tmp_path / "s", address="sim://")
    stop = threading.Event()
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    restore = install_stop_handlers(run, stop)
    try:
        handler = signal.getsignal(signal.SIGTERM)
        assert handler is not before[signal.SIGTERM]
        handler(signal.SIGTERM, None)
        assert stop.is_set()
    finally:
        restore()
    assert {s: signal.getsignal(s) for s in before} == before


@pytest.mark.skipif(sys.platform != "win32", reason="SIGBREAK and SetConsoleCtrlHandler exist on Windows only")
def test_windows_sigbreak_and_console_handler_installed(tmp_path):  # pragma: no cover - CI is Linux
    run = LabRun(_short()[0], tmp_path / "s", address="sim://")
    stop = threading.Event()
    restore = install_stop_handlers(run, stop)
    try:
        signal.getsignal(signal.SIGBREAK)(signal.SIGBREAK, None)
        assert stop.is_set()
        assert getattr(run, "_console_routine", None) is not None
    finally:
        restore()
