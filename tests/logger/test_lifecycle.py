"""The recorder's lifecycle without holes: sources closed on any refusal, stop without timeouts,
a failed rotation ending cleanly, back-pressure with exact OVERFLOW accounting, SIGINT.

The first three tests are the regression tests of the three defects of issue 12 (each fails on
main before the fix, as its docstring says)."""

from __future__ import annotations

import dataclasses
import errno
import os
import signal
import socket
import subprocess
import threading
import time

import numpy as np
import pytest

from gps.route import SpeedProfile
from logger import RecordingError
from logger.reader import Recording, load_channel
from logger.recorder import Recorder
from logger.simulate import SimulatedTrain, TwoResonanceWaveform
from logger.sources import ni9233_scaling


def _train(cfg, duration_s, fast=True):
    return SimulatedTrain(cfg, fast=fast, duration_s=duration_s)


def _cfg(simulated_config, **recorder):
    return simulated_config(simulation={"waveform": "two-resonance"}, recorder=recorder) if recorder else \
        simulated_config(simulation={"waveform": "two-resonance"})


# ----------------------------------------------------------------------------- defect 1
def test_a_rotation_whose_next_part_cannot_be_opened_ends_cleanly_with_the_reason(tmp_path, simulated_config):
    """Defect 1 of issue 12. On main (4d39337) the run ended with ``ValueError: write to closed
    file`` out of Recorder.run (reported as bad input, exit 2) and part-0000 said ``continued``
    with nothing after it. Now: part-0000 stays open until the next part exists; the next part
    is tried twice, then the recording ends with part-0000 closed as ``fail`` (disk/OS error)."""
    cfg = _cfg(simulated_config, part_minutes=0.1)  # a rotation every 6 s of data
    out = tmp_path / "s"
    train = _train(cfg, 20.0)
    obstacle = out / "part-0001.mcap"

    def block_the_next_part(status):  # the writer thread, once the session folder exists
        if not obstacle.exists():
            obstacle.mkdir()  # open(..., "xb") of the next part fails (FileExistsError)

    rec = Recorder(cfg, out, train, train.gps_source(), clock=train.clock, status=block_the_next_part, status_interval_s=0.0)
    closing = rec.run(duration_s=20.0)
    assert closing["exit_status"] == "fail"
    assert closing.failure == "disk"
    assert closing["reason"].startswith("disk/OS error: cannot open the next part part-0001.mcap")
    read = Recording(out)  # the folder holds the one good part (the obstacle is not a part file)
    assert [p.path.name for p in read.parts] == ["part-0000.mcap"]
    assert not read.recovered
    assert read.closing["exit_status"] == "fail" and read.closing["reason"] == closing["reason"]
    idx, _ = load_channel(read, "carbody_mid_z")
    assert np.array_equal(idx, np.arange(len(idx))) and len(idx) >= 6 * 2000  # everything up to the rotation
    from logger.cli import exit_status

    assert exit_status(closing) == 1  # the work ran and failed: not bad input (2), not internal (3)


def test_a_rotation_that_fails_once_continues_in_the_next_part(tmp_path, simulated_config, monkeypatch):
    """The second attempt at the next part succeeds: the session goes on, nothing lost. (The
    first open fails with ENOSPC injected into the part writer: a real disk cannot be made to
    fail exactly once.)"""
    from logger import recorder as recorder_mod

    real = recorder_mod.PartWriter
    failures = []

    class FlakyPart(real):
        def __init__(self, path, *a, **kw):
            if path.name == "part-0001.mcap" and not failures:
                failures.append(path)
                raise OSError(errno.ENOSPC, "No space left on device")
            super().__init__(path, *a, **kw)

    monkeypatch.setattr(recorder_mod, "PartWriter", FlakyPart)
    cfg = _cfg(simulated_config, part_minutes=0.1)
    train = _train(cfg, 15.0)
    closing = Recorder(cfg, tmp_path / "s", train, train.gps_source(), clock=train.clock).run(duration_s=15.0)
    assert failures and closing["exit_status"] == "success" and closing["parts"] == "3"
    read = Recording(tmp_path / "s")
    assert [p.closing["exit_status"] for p in read.parts] == ["continued", "continued", "success"]
    idx, _ = load_channel(read, "carbody_mid_z")
    assert np.array_equal(idx, np.arange(15 * 2000))


# ----------------------------------------------------------------------------- defect 2
class CountingSource:
    """An acceleration source that says whether it was closed (and holds a thread until then)."""

    channels = ()
    sample_rate_hz = 2000.0

    def __init__(self):
        self.closed = 0
        self._held = threading.Event()
        self.thread = None

    def open(self):
        from logger.sources import ChannelDescriptor

        self.channels = (ChannelDescriptor(name="carbody_mid_z"),)
        self.thread = threading.Thread(target=self._held.wait, daemon=True)
        self.thread.start()

    def start(self, sink):
        pass

    def stop(self):
        pass

    def close(self):
        self.closed += 1
        self._held.set()
        self.thread.join()


def test_a_preflight_refusal_closes_every_source(tmp_path, simulated_config):
    """Defect 2 of issue 12: on main a refusal after the source was opened left it open (sources
    had no close(); nothing was called). Both sources are closed, exactly once each."""
    cfg = simulated_config(recorder={"min_free_bytes": 10**18})  # more disk than any machine has
    accel, gps = CountingSource(), CountingSource()
    gps.open()
    with pytest.raises(RecordingError, match="not enough free disk"):
        Recorder(cfg, tmp_path / "s", accel, gps).run(duration_s=10.0)
    assert accel.closed == 1 and gps.closed == 1
    assert not accel.thread.is_alive()
    assert not (tmp_path / "s").exists()


def test_a_preflight_refusal_closes_the_ni_task_and_the_in_process_fake(tmp_path, simulated_config):
    """Defect 2 with the real NI source on the in-process fake NI gRPC server (sim://): after the
    refusal the fake's port is closed. On main it stayed open (task and server alive)."""
    pytest.importorskip("nidaqmx")
    from logger.daq_source import open_ni_source

    cfg = dataclasses.replace(simulated_config(recorder={"min_free_bytes": 10**18}),
                              daq=dataclasses.replace(simulated_config().daq, sample_rate_hz=2000.0))
    src = open_ni_source(cfg, "sim://")  # the in-process fake is already listening
    with pytest.raises(RecordingError, match="not enough free disk"):
        Recorder(cfg, tmp_path / "s", src, None).run(duration_s=10.0)
    host, port = src.address.removeprefix("grpc://").rsplit(":", 1)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            socket.create_connection((host, int(port)), timeout=0.5).close()
        except OSError:
            break  # refused: the fake server is gone
        time.sleep(0.1)
    else:
        pytest.fail(f"the in-process fake still listens on {src.address} after the refusal")


# ----------------------------------------------------------------------------- defect 3
def test_stop_while_the_producer_waits_on_a_full_queue_takes_no_timeout(tmp_path, simulated_config):
    """Defect 3 of issue 12: with a bounded queue, stop asked the sources to stop before
    draining; the producer sat in put() on the full queue and stop waited out the 5-s join
    timeout (on main this takes > 5 s). Now stop is request → drain → join: well under 1 s."""
    cfg = _cfg(simulated_config)
    train = _train(cfg, 600.0)
    stop = threading.Event()
    asked = []

    def stall_then_stop(status):  # the writer thread: let the queue fill up, then ask to stop
        if status.data_s >= 2.0 and not asked:
            time.sleep(0.5)  # the fast producer fills the queue and blocks on it
            asked.append(time.monotonic())
            stop.set()

    rec = Recorder(cfg, tmp_path / "s", train, train.gps_source(), clock=train.clock, queue_maxsize=64,
                   status=stall_then_stop, status_interval_s=0.0)
    closing = rec.run(duration_s=600.0, stop_event=stop)
    took = time.monotonic() - asked[0]
    assert closing["exit_status"] == "abort"
    assert took < 1.0, f"stop took {took:.2f} s"
    assert not train._thread.is_alive()
    read = Recording(tmp_path / "s")
    idx, _ = load_channel(read, "carbody_mid_z")
    assert np.array_equal(idx, np.arange(len(idx)))  # what the producer delivered was drained: no hole
    assert int(read.closing["samples_per_channel"]) == len(idx)


# ----------------------------------------------------------------------------- back-pressure
def test_a_stalled_writer_drops_whole_blocks_as_exact_overflows_and_resumes(tmp_path, simulated_config):
    """A paced source cannot hold back: with the writer blocked 3 s and a 1-s queue, blocks are
    dropped; every dropped sample is inside an OVERFLOW range, every other sample is recorded
    (and is the waveform's sample at that index), the queue never held more than its bound."""
    cfg = _cfg(simulated_config, queue_seconds=1.0)
    train = _train(cfg, 7.0, fast=False)
    stalled = []

    def stall(status):
        if status.data_s >= 1.5 and not stalled:
            stalled.append(status.data_s)
            time.sleep(3.0)  # the disk stalls

    rec = Recorder(cfg, tmp_path / "s", train, train.gps_source(), clock=train.clock, status=stall, status_interval_s=0.0)
    closing = rec.run(duration_s=7.0)
    assert closing["exit_status"] == "success", closing["reason"]
    read = Recording(tmp_path / "s")
    overflows = [e for e in read.events if e.kind == "OVERFLOW"]
    assert overflows, "a 3-s stall with a 1-s queue must drop"
    lost = sum(e.lost_samples for e in overflows)
    assert 1.0 * 2000 <= lost <= 2.5 * 2000  # ~3 s stalled minus what the 1-s queue held
    assert int(read.closing["lost_samples"]) == lost and int(read.closing["overflows"]) == len(overflows)
    idx, x = load_channel(read, "carbody_mid_z")
    dropped = np.concatenate([np.arange(e.sample_index, e.sample_index + e.lost_samples) for e in overflows])
    assert np.array_equal(np.sort(np.concatenate([idx, dropped])), np.arange(7 * 2000))  # exact ranges
    assert int(read.closing["samples_per_channel"]) == len(idx)
    # Recorded samples are the waveform's own at their indices (the recording resumed in step).
    profile = SpeedProfile.build()
    sim = cfg.simulation
    w = TwoResonanceWaveform(2000.0, seed=sim.seed, bounce_hz=sim.bounce_hz, bending_hz=sim.bending_hz,
                             bounce_damping=sim.bounce_damping, bending_damping=sim.bending_damping)
    t = np.arange(7 * 2000) / 2000.0
    want = np.concatenate([w.next_block(t[i:i + 200], profile.speed(t[i:i + 200]), profile.distance(t[i:i + 200]))[0]
                           for i in range(0, 7 * 2000, 200)])
    scaling = ni9233_scaling(cfg.channels[0].sensitivity_mv_per_ms2 * 1e-3)  # the simulated converter's codes (2.0)
    assert np.array_equal(x, scaling.values(scaling.quantise(want))[idx])
    assert float(read.closing["queue_peak_s"]) <= 1.0 + 0.1  # the bound (plus at most one block)
    assert read.closing["queue_seconds"] == "1.0"


def test_gps_lines_and_events_are_never_dropped_by_a_full_queue(simulated_config):
    from gps.events import SourceEvent
    from gps.nmea import RawLine
    from logger.recorder import WriterQueue
    from logger.sources import AccelBlock, BlockDropper, sink_has_room, sink_offer

    q = WriterQueue(0.5)
    q.set_rate(2000.0)
    block = lambda i: AccelBlock(i * 200, 0, 0, 2000.0, np.zeros((1, 200), np.float32))  # noqa: E731
    drop = BlockDropper(q, clock=lambda: 7)
    assert [drop(block(i)) for i in range(8)] == [True] * 5 + [False] * 3  # 5 × 0.1 s fill 0.5 s
    assert not sink_has_room(q) and not sink_offer(q, block(99))
    assert sink_offer(q, RawLine(1, b"$GPRMC")) and sink_offer(q, SourceEvent("WARNING", 1, "x"))
    q(RawLine(2, b"$GPGGA"))  # calling never blocks for a line
    for _ in range(3):
        q.get_nowait()
    assert drop(block(8))  # room again: the pending OVERFLOW goes first, then the block
    items = [q.get_nowait() for _ in range(q.qsize())]
    ov = [i for i in items if isinstance(i, SourceEvent) and i.kind == "OVERFLOW"]
    assert len(ov) == 1 and (ov[0].sample_index, ov[0].lost_samples, ov[0].time_ns) == (1000, 600, 7)
    assert items.index(ov[0]) == len(items) - 2 and items[-1].first_sample_index == 1600
    assert q.peak_s == pytest.approx(0.5)


# ----------------------------------------------------------------------------- SIGINT
def test_sigint_during_a_paced_recording_exits_within_a_second(tmp_path, env, carbody):
    """Ctrl-C: the part is closed (abort) within 1 s and the process is gone within 1 s. The
    stop itself takes milliseconds; what remains is Python's own exit, which a machine with more
    runnable processes than cores starves: there the exit bound is 5 s (the close stays 1 s)."""
    out = tmp_path / "p"
    part = out / "part-0000.mcap"
    proc = subprocess.Popen([*carbody, "record", "--simulate", "--duration", "120", "--out", str(out), "--quiet"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (part.exists() and part.stat().st_size > 20_000):
        assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read() if proc.poll() is not None else "no part"
        time.sleep(0.05)
    time.sleep(1.0)
    sent, sent_wall = time.monotonic(), time.time()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    took = time.monotonic() - sent
    closed_after = part.stat().st_mtime - sent_wall  # the summary is the part's last write
    assert proc.returncode == 0, stderr
    assert "abort (stopped by the user" in stdout and "Traceback" not in stderr
    read = Recording(out)
    assert not read.recovered and read.closing["exit_status"] == "abort"
    assert [p.name for p in out.iterdir()] == ["part-0000.mcap"]  # the marks inbox is gone too
    assert closed_after < 1.0, f"the part was closed {closed_after:.2f} s after SIGINT"
    overloaded = os.getloadavg()[0] > (os.cpu_count() or 1)
    assert took < (5.0 if overloaded else 1.0), f"exit took {took:.2f} s after SIGINT (load {os.getloadavg()[0]:.1f})"
