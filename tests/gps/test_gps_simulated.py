"""The simulated GN-803G (gps.simulated)."""

import time

import numpy as np
import pytest

from gps.events import SourceEvent
from gps.fix import FixAssembler, parse_capture
from gps.nmea import LineFramer, RawLine, has_valid_checksum, parse_sentence
from gps.route import SpeedProfile
from gps.simulated import (
    BadChecksum,
    ColdStart,
    GarbageBurst,
    NmeaSimulator,
    SimulatedReceiver,
    Tunnel,
    TruncatedLines,
    Unplug,
)

START = 1_800_000_000_000_000_000  # 2027-01-15T08:00:00Z


@pytest.fixture(scope="module")
def profile():
    return SpeedProfile.build()


def run(sim, n):
    return b"".join(b"".join(sim.epoch(k)[1]) for k in range(n))


def test_same_seed_same_bytes_other_seed_other_bytes(profile):
    a = NmeaSimulator(profile, START, seed=3, faults=(BadChecksum(rate=0.05),))
    b = NmeaSimulator(profile, START, seed=3, faults=(BadChecksum(rate=0.05),))
    c = NmeaSimulator(profile, START, seed=4, faults=(BadChecksum(rate=0.05),))
    ks = [0, 1, 500, 4000]
    assert [a.epoch(k) for k in ks] == [b.epoch(k) for k in ks]
    assert [a.epoch(k) for k in reversed(ks)][::-1] == [b.epoch(k) for k in ks]  # order-free
    assert [a.epoch(k) for k in ks] != [c.epoch(k) for k in ks]


def test_ublox_m8_sentence_set_with_valid_checksums(profile):
    sim = NmeaSimulator(profile, START)
    utc0, first = sim.epoch(0)
    utc1, lines = sim.epoch(1)
    assert (utc0, utc1) == (START, START + 10**9)
    assert sum(line.startswith(b"$GNTXT") for line in first) == 10
    assert not any(line.startswith(b"$GNTXT") for line in lines)
    assert all(line.endswith(b"\r\n") and has_valid_checksum(line) for line in first + lines)
    kinds = [line[1:6] for line in lines]
    assert kinds[:5] == [b"GNRMC", b"GNVTG", b"GNGGA", b"GNGSA", b"GNGSA"]
    assert b"GPGSV" in kinds and b"GLGSV" in kinds and kinds[-1] == b"GNGLL"
    assert lines[0].split(b"*")[0].endswith(b",A,V")  # NMEA 4.10 nav status
    for line in first + lines:
        parse_sentence(line)  # strictly acceptable


def test_speed_round_trip_within_a_millimetre_per_second_along_the_whole_route(profile):
    sim = NmeaSimulator(profile, START)
    ks = np.linspace(1, profile.duration_s - 1, 400).astype(int)
    asm = FixAssembler()
    got = []
    for k in ks:
        for line in sim.epoch(int(k))[1]:
            got += asm.feed_line(line.rstrip(b"\r\n"), 0)
        got += asm.flush()
    assert len(got) == len(ks)
    truth = np.array([sim.true_state(int(k))[3] for k in ks])
    speed = np.array([f.speed_mps for f in got])
    assert truth.max() > 40  # the 160 km/h sections are covered
    assert np.abs(speed - truth).max() < 0.001
    assert all(f.utc_ns == sim.utc_ns(int(k)) for f, k in zip(got, ks))


def test_ten_hz_epochs_carry_centiseconds(profile):
    sim = NmeaSimulator(profile, START, rate_hz=10)
    assert sim.epoch_count(2.0) == 20
    fixes, _ = parse_capture(run(sim, 20))
    assert len(fixes) == 20
    assert np.allclose(np.diff([f.utc_ns for f in fixes]), 1e8)


def test_tunnel_and_cold_start_give_invalid_fixes_without_speed(profile):
    sim = NmeaSimulator(profile, START, faults=(ColdStart(5), Tunnel(start_s=300, length_s=20)))
    fixes, _ = parse_capture(b"".join(b"".join(sim.epoch(k)[1]) for k in range(0, 330)))
    valid = np.array([f.valid for f in fixes])
    assert len(fixes) == 330
    assert not valid[:5].any() and all(f.tod_s is None for f in fixes[:5])
    assert not valid[300:320].any() and valid[5:300].all() and valid[320:].all()
    assert all(f.speed_mps is None for f in fixes[300:320])
    assert all(f.utc_ns == sim.utc_ns(300 + i) for i, f in enumerate(fixes[300:320]))


def test_bad_checksum_and_truncated_rmc_lose_only_that_epochs_speed(profile):
    sim = NmeaSimulator(profile, START, faults=(BadChecksum(at_s=(100.0,)),
                                                TruncatedLines(at_s=(200.5,))))
    fixes, c = parse_capture(run(sim, 250))
    by_tod = {round(f.tod_s - fixes[0].tod_s): f for f in fixes}
    assert c["rejected_bad_checksum"] == 1 and c["rejected_no_checksum"] == 1
    # The RMC is gone; the VTG after it cannot be attributed to an epoch (its time came
    # with the rejected RMC), so the epoch (opened by its GGA) has a position but no speed.
    for t in (100, 200):
        assert "RMC" not in by_tod[t].sentences and "VTG" not in by_tod[t].sentences
        assert by_tod[t].valid and by_tod[t].speed_mps is None
    assert c["unattributed"] == 2
    others = [f for t, f in by_tod.items() if t not in (100, 200)]
    assert len(others) == 248 and all(f.source == "RMC" for f in others)


def test_garbage_burst_and_unplug(profile):
    sim = NmeaSimulator(profile, START, faults=(GarbageBurst(at_s=10, n_bytes=300),
                                                Unplug(at_s=20, duration_s=3)))
    assert len(sim.epoch(10)[1][0]) == 300 and not sim.epoch(10)[1][0].endswith(b"\n")
    assert [len(sim.epoch(k)[1]) for k in (19, 20, 22, 23)][1:3] == [0, 0]
    fixes, _ = parse_capture(run(sim, 30))
    tods = [round(f.tod_s - fixes[0].tod_s) for f in fixes]
    assert 10 in tods and tods == [t for t in range(30) if not 20 <= t < 23]


def test_simulated_receiver_delivers_rawlines_in_real_time(profile):
    faults = (Unplug(at_s=1, duration_s=1),)
    rx = SimulatedReceiver(profile, seed=2, faults=faults, latency_s=0.02, duration_s=3)
    items = []
    assert set(rx.describe()) >= {"kind", "receiver", "rate_hz"}
    t0 = time.time_ns()
    rx.start(items.append)
    deadline = time.monotonic() + 6
    while rx._thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    rx.stop()
    lines = [i for i in items if isinstance(i, RawLine)]
    events = [i.kind for i in items if isinstance(i, SourceEvent)]
    assert events == ["DEVICE_LOST", "RECONNECT"]
    sim = rx.simulator
    assert sim.start_utc_ns % 10**9 == 0 and sim.start_utc_ns > t0
    assert all(line.receive_time_ns >= sim.start_utc_ns for line in lines)
    expected = [x for k in (0, 2) for x in LineFramer().feed(b"".join(sim.epoch(k)[1]))]
    assert [line.data for line in lines] == expected


def test_receivers_satisfy_the_gps_source_protocol(profile):
    from logger.sources import GpsSource

    from gps.serial_source import SerialReceiver

    assert isinstance(SimulatedReceiver(profile), GpsSource)
    rx = SerialReceiver("/dev/ttyACM0", 9600)
    assert isinstance(rx, GpsSource)
    assert rx.describe()["port"] == "/dev/ttyACM0" and rx.describe()["baud"] == "9600"
