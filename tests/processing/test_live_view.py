"""The live view (`carbody record --live-save`): a tap that leaves the recording untouched; the
.rrd read back with Rerun's own reader (rerun.chunk.RrdReader) holds acceleration, spectrum,
speed and map entities with the expected content."""

from __future__ import annotations

import subprocess
import time
from collections import defaultdict

import numpy as np
import pytest
from scipy import signal

from logger.reader import Recording, load_channel

pytest.importorskip("rerun")

TWO_RESONANCE = '[simulation]\nwaveform = "two-resonance"\nseed = 3\n'


def read_rrd(path) -> dict[str, dict]:
    """entity path → {"rows": n, "timelines": set, "components": set, "last": {component: value}}."""
    import rerun.chunk as rc

    out: dict[str, dict] = defaultdict(lambda: {"rows": 0, "timelines": set(), "components": set(), "last": {}})
    for ch in rc.RrdReader(path).stream():
        e = out[ch.entity_path]
        rb = ch.to_record_batch()
        names = [f.name for f in rb.schema if f.name != "rerun.controls.RowId" and f.name not in ch.timeline_names]
        e["components"] |= set(names)
        if ch.is_static:
            continue
        e["rows"] += ch.num_rows
        e["timelines"] |= set(ch.timeline_names)
        for n in names:
            e["last"][n] = rb.column(n).to_pylist()[-1]
    return dict(out)


@pytest.fixture(scope="module")
def with_and_without(tmp_path_factory, carbody):
    import os
    from pathlib import Path

    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    d = tmp_path_factory.mktemp("live")
    (d / "c.toml").write_text(TWO_RESONANCE)
    # Paced, as on a train (the two runs side by side: one minute for both).
    base = [*carbody, "record", "--simulate", "--duration", "60", "--config", str(d / "c.toml"), "--quiet"]
    procs = [subprocess.Popen(base + ["--out", str(d / "plain")], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
             subprocess.Popen(base + ["--out", str(d / "live"), "--live-save", str(d / "live.rrd")], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    results = [p.communicate(timeout=300) for p in procs]
    for p, (o, e) in zip(procs, results):
        assert p.returncode == 0, e
    return d


@pytest.mark.slow  # two paced 60-s recordings (real time, as on a train): the long target
def test_the_acceleration_is_identical_with_and_without_the_live_view(with_and_without):
    d = with_and_without
    plain, live = Recording(d / "plain"), Recording(d / "live")
    i0, x0 = load_channel(plain, "carbody_mid_z")
    i1, x1 = load_channel(live, "carbody_mid_z")
    assert len(i0) == 60 * 2000 and np.array_equal(i0, np.arange(60 * 2000))
    assert np.array_equal(i0, i1) and x0.tobytes() == x1.tobytes()
    assert live.closing["lost_samples"] == "0" and int(live.closing["live_view_frames"]) > 600
    assert live.closing["live_view_dropped"] == "0"  # paced, the view keeps up
    assert plain.closing["live_view_frames"] == "0"


@pytest.mark.slow  # two paced 60-s recordings (real time, as on a train): the long target
def test_the_rrd_holds_acceleration_spectrum_speed_and_map(with_and_without):
    d = with_and_without
    rrd = read_rrd(d / "live.rrd")
    rec = Recording(d / "live")
    acc = rrd["/acceleration/carbody_mid_z"]
    assert acc["rows"] == 60 * 200 and "Scalars:scalars" in acc["components"]  # decimated 2000 → 200 S/s
    spec = rrd["/spectrum/carbody_mid_z"]
    assert spec["rows"] >= 60 // 3 - 4 and {"BarChart:values", "BarChart:abscissa"} <= spec["components"]
    f = np.asarray(spec["last"]["BarChart:abscissa"][0]["buffer"] if isinstance(spec["last"]["BarChart:abscissa"][0], dict)
                   else spec["last"]["BarChart:abscissa"][0])
    assert f.max() <= 50.0 and f[1] - f[0] == pytest.approx(0.2)
    assert "/spectrum/carbody_mid_z/bounce" in rrd and "/spectrum/carbody_mid_z/bending" in rrd
    # The bounce of the two-resonance waveform (simulation.bounce_hz 1.75) is found. (Its bending
    # grows as V^2.5 and is still buried at the speed of the first minute: see the next test.)
    assert rrd["/peaks/carbody_mid_z/bounce_hz"]["last"]["Scalars:scalars"][0] == pytest.approx(1.75, abs=0.3)
    with_speed = sum(f.valid and f.speed_known for f in rec.fixes)
    assert rrd["/speed_kmh"]["rows"] == with_speed >= 59
    assert rrd["/map/position"]["rows"] == sum(f.valid for f in rec.fixes)
    assert "GeoPoints:positions" in rrd["/map/position"]["components"]
    assert rrd["/events"]["rows"] >= 2  # START (and any fault) ... and, last, the view's own count
    assert rrd["/events"]["last"]["TextLog:text"][0].startswith("live view: 0 of")
    assert "/live/dropped_frames" in rrd


def test_the_decimated_spectrum_finds_bounce_and_bending_and_no_alias():
    """A 2000-S/s signal with the bounce (1.75 Hz), the bending (8.45 Hz) and a strong 190-Hz
    component (would alias to 10 Hz at 200 S/s without the low-pass): decimated block by block,
    the 20-s PSD peaks at the two modes and has nothing at 10 Hz."""
    from processing.replay.live_view import Decimator, LiveViewConfig, band_peak, sequence_psd

    fs, cfg = 2000.0, LiveViewConfig()
    t = np.arange(int(20 * fs)) / fs
    rng = np.random.default_rng(2)
    x = (np.sin(2 * np.pi * 1.75 * t) + 0.5 * np.sin(2 * np.pi * 8.45 * t) + 3.0 * np.sin(2 * np.pi * 190.0 * t)
         + 0.05 * rng.standard_normal(t.size))
    d = Decimator(fs, cfg.display_rate_hz)
    y = np.concatenate([d.feed(i, x[i:i + 200])[1] for i in range(0, x.size, 200)])
    f, p = sequence_psd(y[200:], d.rate_hz, cfg)  # after the filter's start-up
    assert f.max() == 50.0 and f[1] == pytest.approx(0.2)
    assert band_peak(f, p, cfg.bounce_band_hz) == pytest.approx(1.75, abs=0.2)
    assert band_peak(f, p, cfg.bending_band_hz) == pytest.approx(8.45, abs=0.2)
    at_10 = p[np.argmin(abs(f - 10.0))]
    assert at_10 < 1e-4 * p.max()  # the 190-Hz line did not fold onto 10 Hz


def test_decimation_is_block_independent_and_matches_one_pass():
    from processing.replay.live_view import Decimator

    rng = np.random.default_rng(1)
    x = rng.standard_normal(50_000)
    ref = Decimator(50_000.0, 200.0)
    y_ref = signal.sosfilt(ref.sos, x, zi=signal.sosfilt_zi(ref.sos) * x[0])[0][::ref.q]
    d = Decimator(50_000.0, 200.0)
    cuts = [0, 1234, 5000, 5001, 17_333, 50_000]
    out = [d.feed(a, x[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    y = np.concatenate([v for _, v in out])
    assert d.q == 250 and d.rate_hz == 200.0
    assert [k for k, _ in out] == [0, 5, 20, 21, 70]
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-12)


def test_a_slow_view_drops_its_own_frames_and_the_count_is_recorded(tmp_path, record_fast, simulated_config):
    import rerun as rr

    from processing.replay.live_view import LiveView, LiveViewConfig

    class Slow(LiveView):
        def _handle(self, kind, item):
            time.sleep(0.01)
            super()._handle(kind, item)

    stream = rr.RecordingStream("test-live")
    stream.memory_recording()
    view = Slow(stream, LiveViewConfig(queue_items=8))
    t0 = time.monotonic()
    closing, _ = record_fast(tmp_path / "s", 30.0, simulated_config(simulation={"waveform": "two-resonance"}), taps=[view])
    assert time.monotonic() - t0 < 60
    rec = Recording(tmp_path / "s")
    assert closing["exit_status"] == "success" and closing["lost_samples"] == "0"
    assert load_channel(rec, "carbody_mid_z")[1].size == 30 * 2000
    dropped = int(rec.closing["live_view_dropped"])
    assert dropped == view.dropped > 0 and int(rec.closing["live_view_frames"]) == view.frames
    warn = [e for e in rec.events if e.kind == "WARNING" and e.source == "live-view"]
    assert len(warn) == 1 and f"dropped {dropped} of {view.frames} frames" in warn[0].message


def test_a_failing_view_is_switched_off_and_the_recording_goes_on(tmp_path, record_fast, simulated_config):
    class Closed:
        """A viewer the user closed: every call fails after a while."""

        def __init__(self):
            self.calls = 0
            self.closed = False

        def open(self, session, channels):
            pass

        def block(self, b):
            self.calls += 1
            if self.calls > 10:
                raise ConnectionError("viewer closed")

        def fix(self, f):
            pass

        def event(self, e):
            pass

        def close(self):
            self.closed = True
            return {"frames": self.calls, "dropped": 0}

    tap = Closed()
    closing, _ = record_fast(tmp_path / "s", 10.0, simulated_config(simulation={"waveform": "two-resonance"}), taps=[tap])
    assert closing["exit_status"] == "success" and tap.closed and tap.calls == 11
    assert load_channel(Recording(tmp_path / "s"), "carbody_mid_z")[1].size == 10 * 2000


def test_live_save_refuses_an_existing_file_and_the_session_folder(tmp_path, env, carbody):
    (tmp_path / "x.rrd").write_bytes(b"keep")
    for target, why in ((tmp_path / "x.rrd", "already exists"), (tmp_path / "s" / "v.rrd", "inside the session folder"),
                        (tmp_path / "v.txt", "should end in .rrd")):
        r = subprocess.run([*carbody, "record", "--simulate", "--fast", "--duration", "1", "--out", str(tmp_path / "s"),
                            "--live-save", str(target), "--quiet"], env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and why in r.stderr, r.stderr
        assert not (tmp_path / "s").exists()
    assert (tmp_path / "x.rrd").read_bytes() == b"keep"


def test_live_serve_binds_localhost_only_and_stops_with_the_recording(tmp_path, record_fast, simulated_config):
    import socket
    import sys
    import urllib.request

    from logger.cli import LiveViewOptions
    from processing.replay.live_view import LiveView

    if sys.platform == "win32":
        pytest.skip("checks the listening sockets through /proc")

    def free_port() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    web, grpc = free_port(), free_port()
    cfg = simulated_config(simulation={"waveform": "two-resonance"})
    view = LiveView.create(LiveViewOptions("serve", web_port=web, grpc_port=grpc), cfg)
    assert urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10).status == 200
    listening = open("/proc/net/tcp").read().splitlines()[1:]
    local = {(int(line.split()[1].split(":")[1], 16), line.split()[1].split(":")[0]) for line in listening
             if line.split()[3] == "0A"}  # LISTEN
    assert (web, "0100007F") in local and (grpc, "0100007F") in local  # 127.0.0.1 only
    assert not any(port in (web, grpc) and addr == "00000000" for port, addr in local)
    closing, _ = record_fast(tmp_path / "s", 5.0, cfg, taps=[view])
    assert closing["exit_status"] == "success" and int(closing["live_view_frames"]) > 50
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2)  # the viewer stopped with the recording
