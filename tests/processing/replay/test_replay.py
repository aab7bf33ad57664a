"""carbody replay: a simulated session (two parts, a GPS tunnel) converted to .rrd and read back
with Rerun's reader; counts and values checked against the recording and the analysis."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gps.simulated import Tunnel
from logger import format as fmt
from logger.reader import Recording, iter_part, load_channel
from processing.analysis.session import analyse
from processing.cli import main
from processing.replay.session import anti_alias_taps
from processing.speed import latest_per_epoch

TUNNEL = Tunnel(start_s=50.0, length_s=15.0)
CHANNEL = "carbody_mid_z"


@pytest.fixture(scope="module")
def session(tmp_path_factory, record_fast, simulated_config):
    out = tmp_path_factory.mktemp("replay") / "s"
    cfg = simulated_config(simulation={"waveform": "two-resonance"}, recorder={"part_minutes": 1.0})
    _, train = record_fast(out, 100.0, cfg, gps_faults=(TUNNEL,))
    rrd = out.parent / "s.rrd"
    assert main(["replay", str(out), "--save", str(rrd)]) == 0
    return out, rrd, train


@pytest.fixture(scope="module")
def entities(session, rrd_entities):
    return rrd_entities(session[1])


@pytest.fixture(scope="module")
def expected(session):
    rec = Recording(session[0])
    return rec, analyse(rec), load_channel(rec, CHANNEL)


def test_session_has_two_parts_a_rotation_and_gps_loss(session, expected):
    rec, _, _ = expected
    kinds = {e.kind for e in rec.events}
    assert len(rec.parts) == 2 and {"ROTATION", "GPS_LOST", "GPS_REGAINED"} <= kinds


def test_entities_and_timelines(entities):
    full = {"gps_time", "distance_m", "sample_index"}
    gps = {"gps_time", "distance_m"}
    want = {f"/accel/{CHANNEL}": full, f"/rms_1s/{CHANNEL}": full, "/gps/speed_kmh": gps, "/gps/position": gps,
            "/sequences/rms_ms2": gps, "/sequences/bounce_hz": gps, "/sequences/bending_hz": gps,
            "/sequences/table": gps, "/sequences/psd_db": gps, "/events": gps}
    for path, timelines in want.items():
        assert path in entities, path
        assert entities[path].timelines == timelines, path
    for static in ("/gps/track", "/spectrogram", "/about"):
        assert entities[static].static_rows >= 1 and entities[static].rows == 0
    assert "GeoPoints:positions" in entities["/gps/position"].components
    assert "GeoLineStrings:line_strings" in entities["/gps/track"].components
    assert "Tensor:data" in entities["/spectrogram"].components
    assert {"TextLog:text", "TextLog:level"} <= entities["/events"].components
    assert {"rms_ms2", "bounce_hz", "bending_hz", "flags", "speed_kmh"} <= entities["/sequences/table"].components


def test_acceleration_at_full_rate_every_sample_once_with_its_index_and_value(entities, expected):
    _, _, (idx, x) = expected
    e = entities[f"/accel/{CHANNEL}"]
    si = e.column("sample_index")
    order = np.argsort(si, kind="stable")
    assert e.rows == len(idx) == len(si)
    np.testing.assert_array_equal(si[order], idx)
    np.testing.assert_array_equal(e.column("Scalars:scalars")[order], x.astype(np.float64))


def test_gps_time_is_host_time_minus_the_analysis_offset(entities, expected):
    rec, a, _ = expected
    e = entities[f"/accel/{CHANNEL}"]
    by_index = dict(zip(e.column("sample_index").tolist(), e.column("gps_time").tolist()))
    offset_ns = round(a.gps_offset_s * 1e9)
    blocks = list(rec.blocks(CHANNEL))
    err = [abs(by_index[b.first_sample_index] + offset_ns - b.first_sample_time_ns) for b in blocks[::50]]
    assert max(err) < 2_000  # ns: rounding of the offset only


def test_distance_follows_the_simulated_route(entities, session):
    train = session[2]
    pos = entities["/gps/position"]
    order = np.argsort(pos.column("gps_time"))
    t, d = pos.column("gps_time")[order], pos.column("distance_m")[order]
    assert np.all(np.diff(d) >= 0)
    true = train.profile.distance((t - train.start_time_ns) / 1e9)
    travelled = true - true[0]
    assert travelled[-1] > 300.0  # the train moved
    assert np.max(np.abs(d - travelled)) < 0.01 * travelled[-1] + 5.0
    acc = entities[f"/accel/{CHANNEL}"]
    assert acc.column("distance_m").max() == d[-1]  # held at the last fix's after it


def test_gps_counts_match_the_recording(entities, expected, session):
    rec, _, _ = expected
    valid_with_speed = [f for f in latest_per_epoch(rec.fixes) if f.valid and f.speed_known and f.gps_time_ns > 0]
    assert entities["/gps/speed_kmh"].rows == len(valid_with_speed)
    speeds = np.sort(entities["/gps/speed_kmh"].column("Scalars:scalars"))
    np.testing.assert_allclose(speeds, np.sort([f.speed_mps * 3.6 for f in valid_with_speed]))
    n_fix = len({p.gps_time_ns for p in rec.positions})  # one per epoch (revisions replace)
    assert entities["/gps/position"].rows == n_fix
    # The tunnel leaves a hole in the fixes: the track on the map is two lines.
    first = next(iter_part(rec.parts[0].path, topics={fmt.TOPIC_FIX}))[1]
    lf = fmt.TOPIC_MESSAGES[fmt.TOPIC_FIX].FromString(first.data)
    p = entities["/gps/position"]
    k = int(np.argmin(p.column("gps_time")))
    np.testing.assert_allclose(p.column("positions")[k], [lf.latitude, lf.longitude])
    import rerun.chunk as rc

    strips = [ch.to_record_batch().column("GeoLineStrings:line_strings").to_pylist()[0]
              for ch in rc.RrdReader(session[1]).stream() if ch.entity_path == "/gps/track"]
    assert len(strips) == 1 and len(strips[0]) == 2
    assert sum(len(s) for s in strips[0]) == n_fix


def test_rms_1s_matches_a_direct_computation(entities, expected, session):
    _, _, (idx, x) = expected
    e = entities[f"/rms_1s/{CHANNEL}"]
    rate = float(Recording(session[0]).session["sample_rate_hz"])
    n = int(round(rate))
    w = idx // n
    full = [k for k in np.unique(w) if np.sum(w == k) >= n / 2]
    assert e.rows == len(full)
    order = np.argsort(e.column("sample_index"))
    got = e.column("Scalars:scalars")[order]
    want = [np.sqrt(np.mean(x[w == k].astype(np.float64) ** 2)) for k in full]
    np.testing.assert_allclose(got, want, rtol=1e-9)


def test_sequences_and_spectrogram_match_the_analysis(entities, expected, session):
    _, a, _ = expected
    seqs = a.sequences
    assert entities["/sequences/rms_ms2"].rows == entities["/sequences/table"].rows == len(seqs)
    np.testing.assert_allclose(np.sort(entities["/sequences/rms_ms2"].column("Scalars:scalars")),
                               np.sort([s.rms_ms2 for s in seqs]))
    assert entities["/sequences/bounce_hz"].rows == sum(s.bounce_hz is not None for s in seqs)
    assert entities["/sequences/bending_hz"].rows == sum(s.bending_hz is not None for s in seqs)
    assert entities.get("/sequences/flags") is None or entities["/sequences/flags"].rows == sum(bool(s.flags) for s in seqs)
    assert entities["/sequences/psd_db"].rows == sum(s.psd is not None for s in seqs)
    # The spectrogram: frequency (0–30 Hz at the analysis's Δf) × sequence.
    import rerun.chunk as rc

    for ch in rc.RrdReader(session[1]).stream():
        if ch.entity_path == "/spectrogram":
            tensor = ch.to_record_batch().column("Tensor:data").to_pylist()[0][0]
    n_f = int(np.sum(a.frequencies_hz <= 30.0))
    assert tensor["shape"] == [n_f, sum(s.psd is not None for s in seqs)]


def test_events_are_text_log_entries(entities, expected):
    rec, _, _ = expected
    assert entities["/events"].rows == len(rec.events)


def test_blueprint_opens_on_map_series_spectrogram_table(session, rrd_views):
    views = rrd_views(session[1])
    classes = set(views.values())
    assert {"Map", "TimeSeries", "Tensor", "Dataframe", "TextLog"} <= classes
    assert views["Route (GPS)"] == "Map" and views["Sequences"] == "Dataframe"


def test_decimated_above_the_limit_with_the_fir_at_the_centre_samples(tmp_path, record_fast, simulated_config, rrd_entities):
    out = tmp_path / "fast"
    rate = 25000.0
    cfg = simulated_config(simulation={"waveform": "two-resonance"}, daq={"sample_rate_hz": rate})
    record_fast(out, 12.0, cfg)
    rrd = tmp_path / "fast.rrd"
    assert main(["replay", str(out), "--save", str(rrd)]) == 0
    e = rrd_entities(rrd)[f"/accel/{CHANNEL}"]
    idx, x = load_channel(Recording(out), CHANNEL)
    q = 13  # 25000 / 13 = 1923 S/s ≤ 2000
    h = anti_alias_taps(q)
    half = (len(h) - 1) // 2
    assert np.all(np.diff(idx) == 1)  # one run: no gap
    centres = np.arange(-(-(idx[0] + half) // q) * q, idx[-1] - half + 1, q)
    si = e.column("sample_index")
    order = np.argsort(si)
    np.testing.assert_array_equal(si[order], centres)
    # Values: the FIR centred on each output sample (spot check against a direct dot product).
    y = e.column("Scalars:scalars")[order]
    for k in (0, len(centres) // 2, len(centres) - 1):
        j = centres[k] - idx[0]
        np.testing.assert_allclose(y[k], np.dot(h[::-1], x[j - half:j + half + 1].astype(np.float64)), rtol=1e-9, atol=1e-12)


def test_bad_input_one_line_and_exit_2(tmp_path, env):
    r = subprocess.run([sys.executable, "-m", "processing.cli", "replay", str(tmp_path / "nothing"), "--save", str(tmp_path / "x.rrd")],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 2
    assert r.stderr.startswith("carbody: error:") and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_without_display_saves_beside_the_session(session, env, tmp_path):
    src = session[0]
    env = {k: v for k, v in env.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    # A copy of one part in a fresh folder, so the default file does not collide with others.
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "part-0000.mcap").write_bytes((src / "part-0000.mcap").read_bytes())
    r = subprocess.run([sys.executable, "-m", "processing.cli", "replay", str(folder)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "run.rrd").stat().st_size > 0
    assert sorted(p.name for p in folder.iterdir()) == ["part-0000.mcap"]  # the session is not written to


def test_a_session_cut_by_kill_9_replays_what_was_recovered(killed_part, tmp_path, rrd_entities):
    rec = Recording(killed_part.parent)
    assert rec.recovered
    rrd = tmp_path / "killed.rrd"
    assert main(["replay", str(killed_part.parent), "--save", str(rrd)]) == 0
    idx, _ = load_channel(rec, CHANNEL)
    e = rrd_entities(rrd)
    assert e[f"/accel/{CHANNEL}"].rows == len(idx) > 0
    assert e["/gps/position"].rows == len({p.gps_time_ns for p in rec.positions})


def test_refuses_to_write_inside_the_session(session, capsys):
    out = session[0]
    assert main(["replay", str(out), "--save", str(out / "x.rrd")]) == 2
    assert "never written to" in capsys.readouterr().err
    assert not (out / "x.rrd").exists()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> set[str]:
    """Local addresses listening on ``port`` (IPv4 and IPv6), from /proc/net/tcp*."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if state == "0A" and int(p, 16) == port:  # 0A: LISTEN
                found.add(addr)
    return found


def test_serve_listens_on_localhost_only_and_cleans_up(session, env, tmp_path):
    import signal
    import time
    import urllib.request

    web, grpc = _free_port(), _free_port()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(env, TMPDIR=str(tmp))
    p = subprocess.Popen([sys.executable, "-m", "processing.cli", "replay", str(session[0]), "--serve", "--port", str(web),
                          "--grpc-port", str(grpc)], env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        status, deadline = None, time.monotonic() + 30
        while status is None and time.monotonic() < deadline:
            try:
                status = urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=1).status
            except OSError:
                time.sleep(0.2)
        assert status == 200
        assert _listening(web) == {"0100007F"} and _listening(grpc) == {"0100007F"}  # 127.0.0.1, nothing else
        assert len(list(tmp.iterdir())) == 1  # the temporary .rrd's folder
    finally:
        p.send_signal(signal.SIGTERM)
        rc = p.wait(timeout=15)
    assert rc == 0
    assert _listening(web) == set() and _listening(grpc) == set()  # the viewer stopped with it
    assert list(tmp.iterdir()) == []


def test_spawn_without_a_display_is_a_clear_error(session, env):
    env = {k: v for k, v in env.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "processing.cli", "replay", str(session[0]), "--spawn"], capture_output=True, text=True,
                       env=env, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "needs a display" in r.stderr
