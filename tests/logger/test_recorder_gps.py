"""GPS faults during a recording: a tunnel, and a receiver unplugged and replugged through a
real pty while acceleration is recorded."""

import threading
import time

import numpy as np
import pytest

from gps.route import SpeedProfile
from gps.serial_source import SerialReceiver
from gps.simulated import NmeaSimulator, Tunnel
from logger.reader import Recording, load_channel
from logger.recorder import Recorder
from logger.simulate import SimulatedTrain
from processing.analysis.session import analyse
from processing.speed import speed_track

TUNNEL = Tunnel(start_s=300.0, length_s=60.0)


@pytest.fixture(scope="module")
def tunnel_run(tmp_path_factory, record_fast, simulated_config):
    out = tmp_path_factory.mktemp("tunnel") / "s"
    cfg = simulated_config(simulation={"waveform": "two-resonance"})
    _, train = record_fast(out, 600.0, cfg, gps_faults=(TUNNEL,))
    return Recording(out), train


def test_no_speed_on_samples_in_the_tunnel_beyond_the_max_gap(tunnel_run):
    rec, train = tunnel_run
    t0 = train.start_time_ns
    lo, hi = TUNNEL.start_s, TUNNEL.start_s + TUNNEL.length_s
    max_age = 3.0
    tagged = [(b.first_sample_time_ns - t0) / 1e9 for b in rec.blocks("carbody_mid_z") if b.speed_valid]
    inside = [t for t in tagged if lo + max_age + 0.5 < t < hi]
    assert inside == []
    # Offline: the interpolated speed is unknown inside, known and right outside.
    track, mapping = speed_track(rec.fixes, latency_s=0.1, max_gap_s=3.0)
    t = np.arange(2.0, 598.0, 0.05)
    v = track.at(t0 + (t * 1e9).astype(np.int64))
    in_tunnel = (t > lo + 0.5) & (t < hi - 0.5)
    assert np.isnan(v[in_tunnel]).all()
    outside = (t < lo - 1.5) | (t > hi + 1.5)
    err_kmh = np.abs(v[outside] - train.profile.speed(t[outside])) * 3.6
    assert np.isfinite(v[outside]).all()
    assert err_kmh.max() < 0.1, err_kmh.max()
    kinds = [(e.kind, (e.time_ns - t0) / 1e9) for e in rec.events if e.kind.startswith("GPS")]
    assert [k for k, _ in kinds] == ["GPS_LOST", "GPS_REGAINED"]
    assert lo <= kinds[0][1] <= lo + 1.5 and hi <= kinds[1][1] <= hi + 1.5


def test_closing_record_counts_sentences_by_type(tunnel_run):
    rec, _ = tunnel_run
    c = rec.closing
    # One epoch a second for 600 s (a u-blox M8: RMC, VTG, GGA, GSA, GSV each); the 60 tunnel
    # epochs have no fix; speed from RMC on every valid one.
    fixes = int(c["fixes"])
    assert fixes in (600, 601)
    assert int(c["nmea_type_RMC"]) == int(c["nmea_type_VTG"]) == int(c["nmea_type_GGA"]) == fixes
    assert int(c["nmea_speed_rmc"]) == int(c["valid_fixes"]) == fixes - 60
    assert int(c["nmea_rejected"]) == sum(int(v) for k, v in c.items() if k.startswith("nmea_rejected_"))


def test_sequences_in_the_tunnel_are_flagged_and_left_out(tunnel_run):
    rec, train = tunnel_run
    a = analyse(rec)
    t0 = train.start_time_ns
    # The fixes around the tunnel: 61 s apart, so nothing between them has a speed.
    fix_s = np.array([(f.gps_time_ns - t0) / 1e9 for f in rec.fixes if f.valid and f.speed_known])
    before = fix_s[fix_s < TUNNEL.start_s].max()
    after = fix_s[fix_s > TUNNEL.start_s].min()
    assert after - before > 60
    for s in a.sequences:
        start = (s.start_time_ns - t0) / 1e9
        end = start + s.duration_s
        overlaps = start < after and end - 0.1 > before  # the speed is sampled every 0.1 s
        overlaps |= end - 0.1 > fix_s.max()  # after the last fix: never extrapolated
        assert ("speed_unknown" in s.flags) == overlaps, (start, s.flags)
    assert sum("speed_unknown" in s.flags for s in a.sequences) >= 3
    assert sum(b.sequences for b in a.bins) == sum(not s.flags for s in a.sequences)


def test_unplug_and_replug_the_receiver_during_a_recording(tmp_path, device, simulated_config):
    cfg = simulated_config(simulation={"waveform": "two-resonance"}, gps={"port": str(device.link)})
    train = SimulatedTrain(cfg, fast=False, emit_gps=False)
    gps = SerialReceiver(str(device.link), 9600)
    device.plug()
    sim = NmeaSimulator(SpeedProfile.build(), time.time_ns() // 1_000_000_000 * 1_000_000_000)
    stop = threading.Event()
    marks = {}

    def receiver():
        k = 0
        t_start = time.monotonic()
        while not stop.is_set():
            elapsed = time.monotonic() - t_start
            if "unplug" not in marks and elapsed > 2.5:
                marks["unplug"] = time.time_ns()
                device.unplug()
            if "replug" not in marks and elapsed > 4.5:
                device.plug()
                marks["replug"] = time.time_ns()  # after: the port exists from here on
            if device.master is not None:
                try:
                    device.write(b"".join(sim.epoch(k)[1]))
                except OSError:
                    pass
            k += 1
            stop.wait(max(0.0, k * 1.0 - (time.monotonic() - t_start)))

    feeder = threading.Thread(target=receiver, daemon=True)
    rec_stop = threading.Event()
    out = tmp_path / "s"
    result = {}
    recorder = threading.Thread(target=lambda: result.update(Recorder(cfg, out, train, gps).run(stop_event=rec_stop)))
    recorder.start()
    feeder.start()
    time.sleep(9.0)
    rec_stop.set()
    stop.set()
    recorder.join(timeout=20)
    feeder.join(timeout=5)
    assert result["exit_status"] == "abort"
    rec = Recording(out)
    events = {e.kind: e for e in rec.events}
    assert "DEVICE_LOST" in events and "RECONNECT" in events
    assert events["DEVICE_LOST"].time_ns >= marks["unplug"]
    assert events["RECONNECT"].time_ns - marks["replug"] < 2_000_000_000
    # Not one acceleration sample lost meanwhile.
    idx, x = load_channel(rec, "carbody_mid_z")
    assert np.array_equal(idx, np.arange(len(idx)))
    assert "GAP" not in events and result["lost_samples"] == "0"
    assert len(idx) >= 8.0 * 2000
    # Fixes before the unplug and after the replug.
    times = [f.receive_time_ns for f in rec.fixes]
    assert any(t < marks["unplug"] for t in times) and any(t > marks["replug"] for t in times)
    # Why (issue 23): after the receiver vanished, GPS_REGAINED was stamped before the GPS_LOST
    # it ended (an epoch from before the loss, completed after the replug). GPS state events are
    # in time order, alternate, and the regain is after the replug.
    gps_events = [e for e in rec.events if e.kind in ("GPS_LOST", "GPS_REGAINED")]
    print([(e.kind, (e.time_ns - marks["unplug"]) / 1e9, e.message) for e in rec.events])
    assert [e.time_ns for e in gps_events] == sorted(e.time_ns for e in gps_events)
    assert all(a.kind != b.kind for a, b in zip(gps_events, gps_events[1:]))
    lost = [e for e in gps_events if e.kind == "GPS_LOST" and e.time_ns > marks["unplug"]]
    assert lost, "no GPS_LOST after the unplug"
    regained = [e for e in gps_events if e.kind == "GPS_REGAINED" and e.time_ns > lost[0].time_ns]
    assert regained and regained[0].time_ns > marks["replug"]


class BrokenReceiver:
    """A GPS source whose reader thread dies at once (as SerialReceiver reports a crash)."""

    def describe(self):
        return {"model": "broken"}

    def start(self, sink):
        from gps.events import SourceEvent

        sink(SourceEvent("ERROR", time.time_ns(), "GPS reader on /dev/ttyACM0 stopped: boom", source="gps"))

    def stop(self):
        pass


def test_a_gps_failure_does_not_end_the_recording(tmp_path, simulated_config):
    cfg = simulated_config(simulation={"waveform": "two-resonance"})
    train = SimulatedTrain(cfg, fast=True, emit_gps=False, duration_s=5.0)
    closing = Recorder(cfg, tmp_path / "s", train, BrokenReceiver(), clock=train.clock, queue_maxsize=64).run(duration_s=5.0)
    assert closing["exit_status"] == "success"
    assert int(closing["samples_per_channel"]) == 10_000
    rec = Recording(tmp_path / "s")
    assert [e.kind for e in rec.events if e.kind == "ERROR"] == ["ERROR"]


def test_a_receiver_vanishing_mid_epoch_gives_gps_events_in_time_order(tmp_path, device, simulated_config):
    """Why (issue 23): after a pty receiver vanished, GPS_REGAINED was stamped 9.71 s, after a
    GPS_LOST at 13.0 s: the epoch cut by the unplug was completed by the first sentence after
    the replug and, valid, 'regained' the fix at its old receive time. The receiver here
    vanishes after the RMC and VTG of an epoch, for longer than gps.max_speed_age_s."""
    cfg = simulated_config(simulation={"waveform": "two-resonance"}, gps={"port": str(device.link)})
    train = SimulatedTrain(cfg, fast=False, emit_gps=False)
    gps = SerialReceiver(str(device.link), 9600)
    device.plug()
    sim = NmeaSimulator(SpeedProfile.build(), time.time_ns() // 1_000_000_000 * 1_000_000_000)
    stop = threading.Event()
    marks = {}

    def receiver():
        for k in range(40):
            if stop.is_set():
                return
            lines = sim.epoch(k)[1]
            if k == 3:
                device.write(b"".join(lines[:2]))  # RMC, VTG: the epoch is cut here
                time.sleep(0.2)
                marks["unplug"] = time.time_ns()
                device.unplug()
                stop.wait(4.5)
                device.plug()
                marks["replug"] = time.time_ns()
                continue
            if device.master is not None:
                try:
                    device.write(b"".join(lines))
                except OSError:
                    pass
            stop.wait(0.5)

    rec_stop = threading.Event()
    out = tmp_path / "s"
    result = {}
    recorder = threading.Thread(target=lambda: result.update(Recorder(cfg, out, train, gps).run(stop_event=rec_stop)))
    recorder.start()
    feeder = threading.Thread(target=receiver, daemon=True)
    feeder.start()
    deadline = time.monotonic() + 30
    while "replug" not in marks and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(3.0)
    rec_stop.set()
    stop.set()
    recorder.join(timeout=20)
    feeder.join(timeout=5)
    rec = Recording(out)
    gps_events = [e for e in rec.events if e.kind in ("GPS_LOST", "GPS_REGAINED")]
    assert [e.time_ns for e in gps_events] == sorted(e.time_ns for e in gps_events)
    assert all(a.kind != b.kind for a, b in zip(gps_events, gps_events[1:]))
    lost = [e for e in gps_events if e.kind == "GPS_LOST" and e.time_ns > marks["unplug"]]
    assert len(lost) == 1 and lost[0].time_ns < marks["replug"]
    regained = [e for e in gps_events if e.kind == "GPS_REGAINED" and e.time_ns > lost[0].time_ns]
    assert regained and regained[0].time_ns > marks["replug"]
    # the cut epoch's fix is recorded all the same, with its own (earlier) time
    assert any(marks["unplug"] - 1_000_000_000 < f.receive_time_ns < marks["unplug"] for f in rec.fixes)
