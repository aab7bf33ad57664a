"""A frozen NI gRPC Device Server never hangs a recording (issue 23, item 2).

Why (the issue): with `sim-daq` SIGSTOPped 10 s into a `record --daq grpc://…` there was no event
during the freeze, Ctrl-C was ignored, `--duration` ignored and `kill -9` needed: nidaqmx passes
no deadline to its stubs. Now every unary call has a deadline (the read's own timeout + margin,
`logger.nidaq.call_deadline_s`), the freeze becomes DEVICE_LOST "server not answering" within 5 s,
and Ctrl-C, SIGTERM and `--duration` end the recording within 3 s with the prefix kept.
"""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from logger.nidaq import NidaqSource, call_deadline_s
from logger.reader import Recording, load_channel
from logger.recorder import Recorder
from logger.sim_daq import FakeDaqServer, Freeze

RATE = 2000.0
FREEZE_AT = 4000  # 2 s of samples served, then silence

CONFIG = """
[daq]
sample_rate_hz = 2000.0
grpc_block_seconds = 0.5   # as in logger/default.toml
settle_seconds = 0.0
[recorder]
flush_seconds = 0.5
""" + "".join(f"""
[[channels]]
name = "ch{i}"
physical_channel = "cDAQ1Mod1/ai{i}"
""" for i in range(2))


def _prefix_is_the_servers(rec: Recording, server: FakeDaqServer, n_min: int) -> int:
    """The recovered samples are a gap-free prefix from 0, bit-identical (float32) to the device's."""
    counts = []
    for c, name in enumerate(rec.channels):
        idx, samples = load_channel(rec, name)
        assert np.array_equal(idx, np.arange(len(idx))), f"{name}: not a prefix"
        want = server.expected_samples(0, len(idx), 2, RATE)[c].astype(np.float32)
        assert np.array_equal(samples, want), f"{name}: samples differ from the device's"
        counts.append(len(idx))
    assert min(counts) >= n_min, counts
    return min(counts)


def test_every_unary_call_gets_a_deadline_from_its_read_length():
    """The deadline rule itself: a read's DAQmx timeout + 1.5 s, 3 s for a call without one, a
    cap while stopping; an infinite DAQmx wait still gets a deadline."""
    from nidaqmx._stubs import nidaqmx_pb2 as pb

    assert call_deadline_s(pb.ReadAnalogF64Request(timeout=1.0)) == pytest.approx(2.5)
    assert call_deadline_s(pb.ReadRawRequest(timeout=0.2)) == pytest.approx(1.7)
    assert call_deadline_s(pb.ReadAnalogF64Request(timeout=-1.0)) == pytest.approx(60.0)
    assert call_deadline_s(pb.StartTaskRequest()) == pytest.approx(3.0)
    assert call_deadline_s(pb.ReadAnalogF64Request(timeout=10.0), cap=1.0) == pytest.approx(1.0)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals to a child process")
def test_frozen_server_event_within_5s_and_a_signal_ends_the_recording_within_3s(carbody, env, tmp_path, sig):
    """Through the real `carbody record --daq grpc://…`: the fake stops answering for 60 s once
    2 s of samples were served. Leniency caught: a fake that always answers (the old one) cannot
    show the hang; a source without deadlines writes no event and ignores the signal."""
    server = FakeDaqServer(faults=[Freeze(FREEZE_AT, 60.0)], settling_tau_s=0).start()
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "s"
    proc = subprocess.Popen(carbody + ["record", "--daq", "grpc://" + server.address, "--config", str(cfg),
                                       "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    lines: list[tuple[float, str]] = []
    reader = threading.Thread(target=lambda: [lines.append((time.monotonic(), ln)) for ln in proc.stderr], daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while not server.frozen and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.01)
        assert server.frozen, f"the server never froze: {lines}"
        frozen_at = time.monotonic()
        while time.monotonic() < frozen_at + 6 and not any("DEVICE_LOST" in ln for _, ln in lines):
            time.sleep(0.02)
        lost = [(t, ln) for t, ln in lines if "DEVICE_LOST" in ln]
        assert lost, f"no DEVICE_LOST within 6 s of the freeze: {lines}"
        assert lost[0][0] - frozen_at <= 5.0 and "server not answering" in lost[0][1], lost
        sent = time.monotonic()
        proc.send_signal(sig)
        proc.wait(timeout=30)
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        server.stop()
    print(f"{sig.name}: DEVICE_LOST {lost[0][0] - frozen_at:.2f} s after the freeze; exit {took:.2f} s after the signal")
    assert took <= 3.0, f"the recording took {took:.2f} s to end after {sig.name}"
    rec = Recording(out)
    assert rec.closing is not None and rec.closing["exit_status"] == "abort", rec.closing
    ev = [e for e in rec.events if e.kind == "DEVICE_LOST"]
    assert len(ev) == 1 and "server not answering" in ev[0].message and "DEADLINE_EXCEEDED" in ev[0].message
    assert ev[0].time_ns - server.frozen_at_wall_ns <= 5e9
    # Everything served before the freeze (2 s), less at most the read in flight, is in the file.
    _prefix_is_the_servers(rec, server, FREEZE_AT - int(0.5 * RATE))


def _cfg(ni, **daq):
    cfg = ni.make_cfg(n_channels=2, buffer_s=2.0, block_s=0.5)
    return dataclasses.replace(cfg, daq=dataclasses.replace(cfg.daq, settle_seconds=0.0, **daq))


def test_duration_ends_the_recording_within_3s_while_the_server_is_frozen(fake_server, ni, tmp_path):
    """`--duration 4` with the server frozen from 2 s on for a minute: the run ends by 4 + 3 s
    (it waited 30 s more before), cleanly, with its prefix and the reason."""
    server = fake_server(faults=[Freeze(FREEZE_AT, 60.0)], settling_tau_s=0)
    cfg = _cfg(ni)
    src = NidaqSource(cfg, address="grpc://" + server.address, retry_backoff_s=(0.0, 0.5))
    t0 = time.monotonic()
    closing = Recorder(cfg, tmp_path / "s", src, None).run(duration_s=4.0)
    took = time.monotonic() - t0
    print(f"--duration 4 with a frozen server: ended after {took:.2f} s")
    assert took <= 4.0 + 3.0, took
    assert closing["exit_status"] == "fail" and "did not arrive" in closing["reason"], closing
    rec = Recording(tmp_path / "s")
    assert [e.kind for e in rec.events if e.source == "nidaq"][:1] == ["DEVICE_LOST"]
    _prefix_is_the_servers(rec, server, FREEZE_AT - int(0.5 * RATE))


def test_a_server_that_answers_again_is_recovered_and_the_recording_goes_on(fake_server, ni, tmp_path):
    """Frozen 4 s: DEVICE_LOST (server not answering) within 5 s, then the source takes its own
    session over (the old task was never cleared: the ClearTask met the deadline) and records on."""
    server = fake_server(faults=[Freeze(FREEZE_AT, 4.0)], settling_tau_s=0)
    cfg = _cfg(ni)
    src = NidaqSource(cfg, address="grpc://" + server.address, retry_backoff_s=(0.0, 0.5))
    closing = Recorder(cfg, tmp_path / "s", src, None).run(duration_s=12.0)
    assert closing["exit_status"] == "success", closing["reason"]
    rec = Recording(tmp_path / "s")
    kinds = [e.kind for e in rec.events if e.source == "nidaq"]
    assert kinds == ["DEVICE_LOST", "DEVICE_REGAINED", "GAP"], kinds
    lost = next(e for e in rec.events if e.kind == "DEVICE_LOST")
    assert "server not answering" in lost.message
    assert 0 <= lost.time_ns - server.frozen_at_wall_ns <= 5e9
    gap = rec.gaps()[0]
    # The gap covers the freeze (4 s) and is within 20 ms of the device's own count.
    true_first_after = next(first for first, _ in server.delivered if first > gap.sample_index)
    assert abs(gap.lost_samples - (true_first_after - gap.sample_index)) <= 0.02 * RATE
    assert gap.lost_samples >= 3.0 * RATE
    blocks = list(rec.blocks("ch0"))
    after = [b for b in blocks if b.first_sample_index >= gap.sample_index + gap.lost_samples]
    assert sum(len(b.samples) for b in after) >= 3.0 * RATE  # it went on recording
    # Before the gap the indices are the device's own: bit-identical. After it, the index is the
    # recovery's estimate (the gap's length within 20 ms, asserted above): the samples are still
    # the device's, bit for bit, at one offset within that tolerance for the whole rest of the run.
    end_of_gap = gap.sample_index + gap.lost_samples
    for b in blocks:
        if b.first_sample_index < end_of_gap:
            want = server.expected_samples(b.first_sample_index, len(b.samples), 2, RATE)[0].astype(np.float32)
            assert np.array_equal(b.samples, want)
    tol = int(0.02 * RATE)
    first = after[0]
    offsets = [d for d in range(-tol, tol + 1)
               if np.array_equal(first.samples, server.expected_samples(first.first_sample_index + d, len(first.samples), 2, RATE)[0]
                                 .astype(np.float32))]
    assert len(offsets) == 1, offsets
    for b in after:
        want = server.expected_samples(b.first_sample_index + offsets[0], len(b.samples), 2, RATE)[0].astype(np.float32)
        assert np.array_equal(b.samples, want)


@pytest.mark.skipif(sys.platform == "win32", reason="SIGSTOP/SIGCONT are POSIX")
def test_a_really_sigstopped_server_process_is_detected_recovered_and_stopped(carbody, env, ni):
    """The real thing the fake's freeze stands for: `carbody sim-daq` SIGSTOPped (its gRPC threads
    answer nothing, keepalive pings included), then SIGCONTed."""
    proc = subprocess.Popen(carbody + ["sim-daq", "--settling-tau-s", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        address = proc.stdout.readline().strip()
        assert address.startswith("grpc://"), address
        cfg = _cfg(ni)
        src = NidaqSource(cfg, address=address, retry_backoff_s=(0.0, 0.5))
        src.open()
        items: list = []
        src.start(items.append)
        time.sleep(2.0)
        proc.send_signal(signal.SIGSTOP)
        stopped = time.monotonic()
        while time.monotonic() < stopped + 8 and not ni.events_of(items, "DEVICE_LOST"):
            time.sleep(0.02)
        seen = time.monotonic() - stopped
        assert ni.events_of(items, "DEVICE_LOST"), "no DEVICE_LOST for a stopped server"
        assert seen <= 5.0, seen
        assert "server not answering" in ni.events_of(items, "DEVICE_LOST")[0].message
        time.sleep(1.0)
        proc.send_signal(signal.SIGCONT)
        resumed = time.monotonic()
        while time.monotonic() < resumed + 20 and not ni.events_of(items, "DEVICE_REGAINED"):
            time.sleep(0.05)
        assert ni.events_of(items, "DEVICE_REGAINED"), [e.message for e in ni.events_of(items)]
        n_before = len(ni.blocks_of(items))
        time.sleep(1.5)
        assert len(ni.blocks_of(items)) > n_before  # samples flow again
        proc.send_signal(signal.SIGSTOP)  # frozen again: the stop must not wait for it
        time.sleep(0.3)
        t0 = time.monotonic()
        src.close()
        took = time.monotonic() - t0
        print(f"SIGSTOP: DEVICE_LOST after {seen:.2f} s; close() with the server stopped: {took:.2f} s")
        assert took <= 3.0, took
    finally:
        proc.send_signal(signal.SIGCONT)
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_fault_options_for_freeze_and_removal_parse_and_refuse_in_one_line():
    from logger import ConfigError
    from logger.daq_source import fake_options
    from logger.sim_daq import Unplug

    assert fake_options([("freeze-at", "4000:2.5")])["faults"] == [Freeze(4000, 2.5)]
    assert fake_options([("inject", "-88705:4000:3")])["faults"] == [Unplug(4000, 3.0, -88705)]
    assert fake_options([("inject", "-50405:10")])["faults"] == [Unplug(10, 2.0, -50405)]  # removal: 2 s default
    for bad in ("4000", "x:1", "4000:0", "-1:2"):
        with pytest.raises(ConfigError, match="expected INDEX:SECONDS") as exc:
            fake_options([("freeze-at", bad)])
        assert "\n" not in str(exc.value)
