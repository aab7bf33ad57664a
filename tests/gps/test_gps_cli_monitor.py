"""`carbody gps` (gps.cli) and the fix-lost/regained monitor (gps.monitor)."""

import io
import json
import os
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

from gps import GpsError
from gps.cli import NotNmeaError, main, run_file, run_live
from gps.fix import Fix
from gps.monitor import FixMonitor
from gps.route import SpeedProfile
from gps.simulated import NmeaSimulator, Tunnel

DATA = Path(__file__).parent.parent / "data"
ROOT = Path(__file__).parent.parent.parent


def fix(valid, t_ns):
    return Fix(utc_ns=None, receive_time_ns=t_ns, lat=None, lon=None, alt_m=None,
               speed_mps=1.0 if valid else None, course_deg=None, quality=int(valid),
               satellites=0, hdop=None, valid=valid, source="RMC" if valid else "")


def test_monitor_reports_every_state_change_once():
    m = FixMonitor(silence_s=3.0)
    s = 10**9
    seq = [(False, 0), (False, 1), (True, 2), (True, 3), (False, 4), (False, 5), (True, 9)]
    events = [(e.kind, e.time_ns // s) for v, t in seq for e in m.on_fix(fix(v, t * s))]
    assert events == [("GPS_LOST", 0), ("GPS_REGAINED", 2), ("GPS_LOST", 4), ("GPS_REGAINED", 9)]
    assert m.poll(11 * s) == []  # 2 s of silence: not yet
    (ev,) = m.poll(13 * s)  # 4 s after the last fix
    assert ev.kind == "GPS_LOST" and "no NMEA" in ev.message
    assert m.poll(20 * s) == []
    (ev,) = m.on_fix(fix(True, 21 * s))
    assert ev.kind == "GPS_REGAINED" and "12.0 s" in ev.message


def test_monitor_on_a_simulated_tunnel():
    sim = NmeaSimulator(SpeedProfile.build(), 1_800_000_000_000_000_000,
                        faults=(Tunnel(start_s=30, length_s=15),))
    from gps.fix import parse_capture

    fixes, _ = parse_capture(b"".join(b"".join(sim.epoch(k)[1]) for k in range(60)))
    m = FixMonitor()
    kinds = [(e.kind, round(fx.tod_s - fixes[0].tod_s)) for fx in fixes for e in m.on_fix(fx)]
    assert kinds == [("GPS_REGAINED", 0), ("GPS_LOST", 30), ("GPS_REGAINED", 45)]


def test_file_json_one_object_per_fix():
    out = io.StringIO()
    assert run_file(DATA / "gpsd" / "bt451.log", as_json=True, out=out) == 0
    recs = [json.loads(line) for line in out.getvalue().splitlines()]
    assert len(recs) == 19
    assert {"utc", "lat", "lon", "speed_mps", "valid", "source", "time_of_day"} <= set(recs[0])
    moving = [r for r in recs if r["speed_mps"] and r["speed_mps"] > 16]
    assert moving and moving[0]["utc"].startswith("2009-12-09T") and moving[0]["source"] == "RMC"
    assert all(r["speed_mps"] is None for r in recs if not r["valid"])


def test_file_table_and_counters():
    out = io.StringIO()
    assert run_file(DATA / "gpsd" / "firefly-II.log", out=out) == 0
    text = out.getvalue().splitlines()
    assert len(text) == 1 + 23 + 1
    assert "bad_checksum 23" in text[-1]


def test_not_nmea_file_is_a_gps_error(tmp_path):
    junk = tmp_path / "junk.bin"
    junk.write_bytes(os.urandom(3000))
    with pytest.raises(NotNmeaError) as exc:
        run_file(junk)
    assert isinstance(exc.value, GpsError) and "not NMEA" in str(exc.value)
    assert main(["gps", "--file", str(junk)]) == 2
    assert main(["gps", "--file", str(tmp_path / "missing.nmea")]) == 2


def test_module_entry_point_exit_codes(tmp_path):
    junk = tmp_path / "junk.txt"
    junk.write_text("time,speed\n1,2\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "gps.cli", "gps", "--file", str(junk)],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and r.stderr.startswith("carbody: error:")
    r = subprocess.run([sys.executable, "-m", "gps.cli", "gps", "--json", "--file",
                        str(DATA / "gpsd" / "neo-m8n.log")],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=60)
    assert r.returncode == 0 and len(r.stdout.splitlines()) == 24


def test_live_view_on_a_pty_stops_after_seconds():
    master, slave = os.openpty()
    tty.setraw(slave)
    sim = NmeaSimulator(SpeedProfile.build(), 1_800_000_000_000_000_000)
    stop = threading.Event()

    def receiver():
        k = 200
        time.sleep(0.4)  # let the port open first (pyserial drops older input)
        while not stop.is_set():
            os.write(master, b"".join(sim.epoch(k)[1]))
            k += 1
            stop.wait(0.15)

    t = threading.Thread(target=receiver)
    t.start()
    out = io.StringIO()
    try:
        t0 = time.monotonic()
        assert run_live(os.ttyname(slave), 9600, seconds=1.5, out=out) == 0
        assert 1.4 < time.monotonic() - t0 < 3.0
    finally:
        stop.set()
        t.join()
        os.close(master)
        os.close(slave)
    text = out.getvalue()
    assert "GPS_REGAINED: fix acquired" in text
    assert "FIX" in text and "km/h" in text and "sats" in text and "HDOP" in text
    assert "rejected 0" in text


@pytest.mark.parametrize("path", sorted((DATA / "gpsd").glob("*.log")) + sorted(
    (DATA / "nmea-drives").glob("*.nmea")), ids=lambda p: p.stem[:24])
def test_file_json_on_every_capture(path, capsys):
    from gps.fix import parse_capture

    out = io.StringIO()
    assert run_file(path, as_json=True, out=out) == 0
    recs = [json.loads(line) for line in out.getvalue().splitlines()]
    fixes, _ = parse_capture(path.read_bytes())
    assert [r["speed_mps"] for r in recs] == [f.speed_mps for f in fixes]
    assert "fixes" in capsys.readouterr().err  # the counters line


def test_monitor_a_fix_received_before_a_silence_loss_does_not_regain_it():
    """Why (issue 23): GPS_REGAINED stamped 9.71 s after a GPS_LOST at 13.0 s. An epoch cut
    by a vanished receiver and completed after the replug carries its old receive time."""
    from types import SimpleNamespace

    m = FixMonitor(silence_s=3.0)
    s = 1_000_000_000
    assert [e.kind for e in m.on_fix(SimpleNamespace(valid=True, receive_time_ns=9 * s))] == ["GPS_REGAINED"]
    lost = m.poll(13 * s)
    assert [e.kind for e in lost] == ["GPS_LOST"] and lost[0].time_ns == 13 * s
    assert m.on_fix(SimpleNamespace(valid=True, receive_time_ns=int(9.71 * s))) == []  # stale: nothing
    back = m.on_fix(SimpleNamespace(valid=True, receive_time_ns=15 * s))
    assert [(e.kind, e.time_ns) for e in back] == [("GPS_REGAINED", 15 * s)]
