"""Every recovery path of the NI source recorded and survivable (issue 23, item 3).

Why (the issue): an error inside the overwrite skip went to the outer handler and ended the
acquisition (an overwrite followed by −201003, or a second −200279); −50103 during recovery was
logged at DEBUG only and retried silently; the fake answered a timed-out read with 0 samples, so
the partial-sample code never ran; injected removals left the device present; `coupling = "DC"`
was accepted for the AC-only NI 9233.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time

import grpc
import numpy as np
import pytest

from logger import ConfigError
from logger.nidaq import NidaqSource
from logger.reader import Recording
from logger.recorder import Recorder
from logger.sim_daq import FailCall, Silence, Stall, Unplug

RATE = 2000.0
AT = 2000


def _cfg(ni, buffer_s=0.5, **daq):
    cfg = ni.make_cfg(n_channels=2, buffer_s=buffer_s)
    return dataclasses.replace(cfg, daq=dataclasses.replace(cfg.daq, settle_seconds=0.0, **daq))


def _record(server, cfg, out, seconds, backoff=(0.0, 0.2)):
    src = NidaqSource(cfg, address="grpc://" + server.address, retry_backoff_s=backoff)
    return Recorder(cfg, out, src, None).run(duration_s=seconds)


def _device(server, first, n):
    return server.expected_samples(first, n, 2, RATE)[0].astype(np.float32)


def _assert_goes_on(rec, server, closing, seconds, tol_samples=0):
    """The run closed cleanly, the clock went on, and every block holds the device's samples bit
    for bit. Before the first gap at the device's own indices; after each gap at one offset for
    all its blocks, within ``tol_samples`` (0 where the gap's count is the driver's exact one; the
    recovery's estimated count, after a restarted task, is asserted within that tolerance)."""
    assert closing["exit_status"] == "success", closing["reason"]
    assert not [e for e in rec.events if e.kind == "ERROR"], [e.message for e in rec.events if e.kind == "ERROR"]
    blocks = list(rec.blocks("ch0"))
    last = max(b.first_sample_index + len(b.samples) for b in blocks)
    assert last >= seconds * RATE * 0.95  # the sample clock went on to the planned end
    ends = sorted(g.sample_index + g.lost_samples for g in rec.gaps())
    offset = 0
    for b in blocks:
        if ends and b.first_sample_index >= ends[0]:  # the first block after a gap: find its offset
            ends.pop(0)
            found = [d for d in range(-tol_samples, tol_samples + 1)
                     if np.array_equal(b.samples, _device(server, b.first_sample_index + d, len(b.samples)))]
            assert len(found) == 1, (b.first_sample_index, found)
            offset = found[0]
        assert np.array_equal(b.samples, _device(server, b.first_sample_index + offset, len(b.samples))), b.first_sample_index


def test_device_gone_during_the_skip_past_an_overwrite_goes_to_the_recovery(fake_server, ni, tmp_path):
    """−200279, then −201003 on the skip's first call (the chassis pulled meanwhile, gone 1 s).
    The old source let the skip's error reach the outer handler: ERROR, acquisition stopped."""
    server = fake_server(faults=[Stall(AT, 1.5), FailCall("GetReadAttributeUInt64", 1, -201003, removed_s=1.0)],
                         settling_tau_s=0)
    closing = _record(server, _cfg(ni), tmp_path / "s", 5.0)
    rec = Recording(tmp_path / "s")
    kinds = [e.kind for e in rec.events if e.source == "nidaq"]
    assert kinds == ["DEVICE_LOST", "DEVICE_REGAINED", "GAP"], kinds
    assert "-201003" in next(e for e in rec.events if e.kind == "DEVICE_LOST").message
    gap = rec.gaps()[0]
    true_first_after = next(first for first, _ in server.delivered if first > gap.sample_index)
    assert abs(gap.lost_samples - (true_first_after - gap.sample_index)) <= 0.02 * RATE
    _assert_goes_on(rec, server, closing, 5.0, tol_samples=int(0.02 * RATE))


def test_a_second_overwrite_during_the_skip_is_skipped_again_with_the_exact_count(fake_server, ni, tmp_path):
    """The host stalls again on the skip's own read (a second −200279). The old source ended the
    acquisition; now the skip is retried with fresh counts: one GAP, the server's exact count."""
    server = fake_server(faults=[Stall(AT, 1.5), Stall(AT + 1, 1.5)], settling_tau_s=0)
    closing = _record(server, _cfg(ni), tmp_path / "s", 6.0)
    rec = Recording(tmp_path / "s")
    kinds = [e.kind for e in rec.events if e.source == "nidaq"]
    assert kinds == ["GAP"], kinds
    assert rec.gaps()[0].lost_samples == server.dropped_samples > 2 * 1.5 * RATE - 0.5 * RATE
    _assert_goes_on(rec, server, closing, 6.0)


def _holder(server, name="ni-max-test-panel"):
    import nidaqmx
    from nidaqmx.constants import AccelSensitivityUnits, AccelUnits, AcquisitionType, TaskMode

    ch = grpc.insecure_channel(server.address)
    task = nidaqmx.Task(name, grpc_options=nidaqmx.GrpcSessionOptions(ch, name))
    task.ai_channels.add_ai_accel_chan("cDAQ1Mod1/ai3", min_val=-100, max_val=100,
                                       units=AccelUnits.METERS_PER_SECOND_SQUARED, sensitivity=98.0665,
                                       sensitivity_units=AccelSensitivityUnits.MILLIVOLTS_PER_G,
                                       current_excit_val=0.002)
    task.timing.cfg_samp_clk_timing(2000.0, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=20000)
    task.control(TaskMode.TASK_COMMIT)
    return task, ch


def test_a_module_reserved_during_recovery_is_an_event_with_nis_hint_and_a_warning(fake_server, ni, tmp_path, caplog):
    """The chassis is gone 0.5 s; when it is back, the NI MAX test panel grabs the module before
    the recording does. The old source retried silently (DEBUG) for ever; now: one WARNING event
    with the hint, a WARNING log line, and the recording resumes once the panel lets go."""
    server = fake_server(faults=[Unplug(AT, 0.5)], settling_tau_s=0)
    cfg = _cfg(ni)
    src = NidaqSource(cfg, address="grpc://" + server.address, retry_backoff_s=(0.0, 1.0))
    items: list = []
    holder: list = []

    def grab_then_release():
        while not server.started or server._device_present() or not ni.events_of(items, "DEVICE_LOST"):
            time.sleep(0.005)
        while not server._device_present():
            time.sleep(0.005)
        holder.append(_holder(server))
        deadline = time.monotonic() + 10
        while not ni.events_of(items, "WARNING") and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.5)
        task, ch = holder[0]
        task.close()
        ch.close()

    src.open()
    t = threading.Thread(target=grab_then_release, daemon=True)
    t.start()
    with caplog.at_level(logging.WARNING, logger="logger.nidaq"):
        src.start(items.append)
        deadline = time.monotonic() + 15
        while not ni.events_of(items, "DEVICE_REGAINED") and time.monotonic() < deadline:
            time.sleep(0.05)
        src.close()
    t.join(5)
    events = ni.events_of(items)
    kinds = [e.kind for e in events]
    assert kinds.count("WARNING") == 1 and "DEVICE_REGAINED" in kinds, kinds
    assert kinds.index("DEVICE_LOST") < kinds.index("WARNING") < kinds.index("DEVICE_REGAINED")
    warning = next(e for e in events if e.kind == "WARNING")
    assert "another task or the MAX test panel holds cDAQ1Mod1" in warning.message and "-50103" in warning.message
    assert any("MAX test panel holds cDAQ1Mod1" in r.getMessage() and r.levelno == logging.WARNING
               for r in caplog.records)


def test_a_timed_out_read_keeps_the_partial_samples_the_server_returned(fake_server, ni):
    """Samples stop reaching the host mid-block for 0.9 s (a hung transfer): the read times out
    (0.6 s) and the server answers OK + −200284 + the samples it had. They are kept: the indices
    stay contiguous and bit-identical. The old fake aborted with 0 samples: this path never ran."""
    server = fake_server(faults=[Silence(AT + 50, 0.9)], settling_tau_s=0)
    cfg = _cfg(ni, buffer_s=10.0, watchdog_seconds=5.0)
    src = NidaqSource(cfg, address="grpc://" + server.address)
    src.open()
    items = ni.collect(src, 3.5)
    src.close()
    blocks = ni.blocks_of(items)
    n = int(round(RATE * 0.1))
    partial = [b for b in blocks if b.n_samples < n]
    assert partial, [b.n_samples for b in blocks]
    assert any(k < n for _, k in server.delivered)  # the server did answer a partial read
    idx = [b.first_sample_index for b in blocks]
    ends = [b.first_sample_index + b.n_samples for b in blocks]
    assert idx[1:] == ends[:-1] and idx[0] == 0  # contiguous: nothing dropped, nothing repeated
    assert not ni.events_of(items, "GAP") and not ni.events_of(items, "DEVICE_LOST")
    ni.assert_bit_identical(server, blocks, n_channels=2)


def test_a_removed_device_is_absent_until_it_re_enumerates(fake_server, ni):
    """An injected −88705 takes the chassis out of the system for 2 s: the recovery meets it
    absent (System.Devices empty, task creation failing) and must wait. The old fake's device
    stayed present: the first retry always worked."""
    import nidaqmx.system

    from logger.sim_daq import inject

    server = fake_server(faults=[inject(-88705, AT)], settling_tau_s=0)
    src = NidaqSource(_cfg(ni, buffer_s=10.0), address="grpc://" + server.address, retry_backoff_s=(0.0, 0.25))
    src.open()
    seen_absent: list = []

    def watch(items):
        if ni.events_of(items, "DEVICE_LOST") and not seen_absent and not server._device_present():
            ch = grpc.insecure_channel(server.address)
            names = nidaqmx.system.System.remote(nidaqmx.GrpcSessionOptions(ch, "")).devices.device_names
            ch.close()
            seen_absent.append(list(names))
        return bool(ni.events_of(items, "DEVICE_REGAINED"))

    items = ni.collect(src, 10.0, until=watch)
    src.close()
    lost = ni.events_of(items, "DEVICE_LOST")[0]
    regained = ni.events_of(items, "DEVICE_REGAINED")[0]
    assert seen_absent == [[]]
    assert (regained.time_ns - lost.time_ns) * 1e-9 >= 1.8  # it had to wait for the re-enumeration
    attempts = int(regained.message.split("after ")[1].split(" ")[0])
    assert attempts >= 3, regained.message


@pytest.mark.parametrize("coupling", ["DC", "dc", "GND"])
def test_coupling_other_than_ac_refused_for_the_9233_with_one_line(fake_server, ni, coupling):
    server = fake_server()
    cfg = ni.make_cfg(n_channels=2)
    cfg = dataclasses.replace(cfg, channels=(cfg.channels[0], dataclasses.replace(cfg.channels[1], coupling=coupling)))
    src = NidaqSource(cfg, address="grpc://" + server.address)
    with pytest.raises(ConfigError) as exc:
        src.open()
    msg = str(exc.value)
    assert msg.startswith("channels[1].coupling:") and "AC-coupled only" in msg and "\n" not in msg
    assert "CreateTask" not in server.calls


def test_the_coupling_recorded_is_the_one_the_driver_was_given(fake_server, ni):
    """AC is set on every channel (AI.Coupling), so the driver verifies what the file says."""
    server = fake_server()
    src = NidaqSource(ni.make_cfg(n_channels=2), address="grpc://" + server.address)
    src.open()
    try:
        assert server.calls.count("SetChanAttributeInt32") == 2
        task = next(t for t in server._tasks.values() if not t.cleared)
        assert [c.coupling for c in task.channels] == ["AC", "AC"]
        assert [c.coupling for c in src.channels] == ["AC", "AC"]
    finally:
        src.close()
