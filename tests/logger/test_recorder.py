"""The recorder end to end on the simulated train: round trip, reproducibility, parts, crash
recovery at any byte offset, kill -9, and refusal to overwrite."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gps.route import SpeedProfile
from logger import RecordingError
from logger import format as fmt
from logger.reader import Recording, load_channel, read_messages
from logger.simulate import TwoResonanceWaveform
from logger.sources import ni9233_scaling


@pytest.fixture(scope="module")
def session60(tmp_path_factory, record_fast):
    out = tmp_path_factory.mktemp("rec") / "s60"
    closing, train = record_fast(out, 60.0)
    return out, closing, train


def expected_samples(n, cfg, seed=1, block=200):
    """What the simulated waveform produces for the first n samples (independent run)."""
    profile = SpeedProfile.build()
    w = TwoResonanceWaveform(cfg.daq.sample_rate_hz, seed=seed, bounce_hz=cfg.simulation.bounce_hz, bending_hz=cfg.simulation.bending_hz,
                             bounce_damping=cfg.simulation.bounce_damping, bending_damping=cfg.simulation.bending_damping)
    out = []
    for i in range(0, n, block):
        t = (i + np.arange(block)) / cfg.daq.sample_rate_hz
        out.append(w.next_block(t, profile.speed(t), profile.distance(t))[0])
    # ... as the simulated NI 9233 converter records it: its 24-bit code, scaled back (format 2.0).
    scaling = ni9233_scaling(cfg.channels[0].sensitivity_mv_per_ms2 * 1e-3)
    return scaling.values(scaling.quantise(np.concatenate(out)[:n]))


def test_round_trip_samples_times_and_counts(session60, simulated_config):
    out, closing, train = session60
    rec = Recording(out)
    assert not rec.recovered
    assert rec.closing["exit_status"] == "success"
    idx, x = load_channel(rec, "carbody_mid_z")
    assert len(x) >= 60 * 2000
    assert np.array_equal(idx, np.arange(len(x)))  # gapless, in order
    assert x.tobytes() == expected_samples(len(x), simulated_config()).tobytes()
    assert int(rec.closing["samples_per_channel"]) == len(x)
    assert int(rec.closing["lost_samples"]) == 0
    blocks = list(rec.blocks("carbody_mid_z"))
    t0 = blocks[0].first_sample_time_ns
    for b in blocks:
        assert b.first_sample_time_ns == t0 + round(b.first_sample_index * 1e9 / 2000)
        assert b.sample_rate_hz == 2000.0


def test_speed_tag_is_the_measured_speed_and_fresh(session60):
    out, _, train = session60
    rec = Recording(out)
    fixes = [f for f in rec.fixes if f.valid and f.speed_known]
    assert len(fixes) >= 59
    for f in fixes:  # the fix carries the profile's speed at its UTC time (3-decimal knots)
        t = (f.gps_time_ns - train.start_time_ns) / 1e9
        assert abs(f.speed_mps - float(train.profile.speed(t))) < 0.001
    tagged = [b for b in rec.blocks("carbody_mid_z") if b.speed_valid]
    untagged = [b for b in rec.blocks("carbody_mid_z") if not b.speed_valid]
    # Before the first fix arrives the samples have no speed; after it, every block has one.
    assert all(b.first_sample_time_ns < fixes[0].receive_time_ns + 1 for b in untagged)
    assert all(-0.2 <= b.speed_age_s <= 1.2 for b in tagged)
    assert len(tagged) > 0.95 * (len(tagged) + len(untagged))


def test_metadata_describes_the_chain(session60):
    out, _, _ = session60
    part = Recording(out).parts[0]
    md = part.metadata
    assert md[fmt.META_SESSION]["format_version"] == fmt.FORMAT_VERSION
    cfg = json.loads(md[fmt.META_SESSION]["config_json"])
    assert cfg["daq"]["sample_rate_hz"] == 2000.0
    ch = md[fmt.META_CHANNEL_PREFIX + "carbody_mid_z"]
    assert ch["sensitivity"] == "10.0" and ch["iepe_current_a"] == "0.002" and ch["actual_rate_hz"] == "2000.0"
    assert md[fmt.META_GPS]["baud"] == "9600"
    assert b"[daq]" in part.config


def test_same_seed_same_samples_other_seed_other_samples(tmp_path, record_fast, simulated_config):
    a, _ = record_fast(tmp_path / "a", 5.0, simulated_config(simulation={"seed": 7}))
    b, _ = record_fast(tmp_path / "b", 5.0, simulated_config(simulation={"seed": 7}))
    c, _ = record_fast(tmp_path / "c", 5.0, simulated_config(simulation={"seed": 8}))
    xa = load_channel(Recording(tmp_path / "a"), "carbody_mid_z")[1]
    xb = load_channel(Recording(tmp_path / "b"), "carbody_mid_z")[1]
    xc = load_channel(Recording(tmp_path / "c"), "carbody_mid_z")[1]
    n = min(len(xa), len(xb), len(xc))
    assert xa[:n].tobytes() == xb[:n].tobytes()
    # Samples are the converter's codes (6e-5 m/s² each at 10 mV/(m/s²)): two seeds meet on the
    # same code where both signals are small (2.4 % of these 5 s), never on most samples.
    assert np.mean(xa[:n] == xc[:n]) < 0.05


def test_parts_rotate_and_repeat_metadata(tmp_path, record_fast, simulated_config):
    cfg = simulated_config(recorder={"part_minutes": 0.25})
    closing, _ = record_fast(tmp_path / "s", 40.0, cfg)
    rec = Recording(tmp_path / "s")
    assert [p.path.name for p in rec.parts] == ["part-0000.mcap", "part-0001.mcap", "part-0002.mcap"]
    assert [p.closing["exit_status"] for p in rec.parts] == ["continued", "continued", "success"]
    assert len({p.session["session_id"] for p in rec.parts}) == 1
    assert all(fmt.META_CHANNEL_PREFIX + "carbody_mid_z" in p.metadata for p in rec.parts)
    idx, _ = load_channel(rec, "carbody_mid_z")
    assert np.array_equal(idx, np.arange(len(idx)))  # continuous across parts
    assert sum(e.kind == "ROTATION" for e in rec.events) == 4
    assert closing["parts"] == "3"


def test_part_cut_at_any_offset_recovers_a_prefix(session60, tmp_path):
    out, _, _ = session60
    full = (out / "part-0000.mcap").read_bytes()
    _, x_full = load_channel(Recording(out), "carbody_mid_z")
    # Independently of the reader (mcap's own parser): the samples in the chunks that end
    # before each offset. A cut part must give every one of them (issue 21: no complete chunk
    # before the cut may be dropped).
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader, breakup_chunk
    with open(out / "part-0000.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
        cid = next(c.id for c in summary.channels.values() if c.topic == "/accel/carbody_mid_z")
        ends = []
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset)
            chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
            n = sum(fmt.AccelBlock.FromString(r.data).sample_count for r in breakup_chunk(chunk)
                    if getattr(r, "channel_id", None) == cid and hasattr(r, "data"))
            ends.append((ci.chunk_start_offset + ci.chunk_length, n))

    def complete_before(off):
        return sum(n for end, n in ends if end <= off)
    rng = np.random.default_rng(0)
    offsets = sorted(set(rng.integers(8, len(full), 40).tolist()) | {9, 100, len(full) - 1, len(full) - 30})
    last = -1
    for off in offsets:
        p = tmp_path / f"cut-{off}.mcap"
        p.write_bytes(full[:off])
        try:
            rec = Recording(p)
        except RecordingError as e:  # cut before the metadata: nothing to recover, said clearly
            assert "not a carbody recording" in str(e) or "not an MCAP" in str(e)
            assert off < 50_000
            continue
        assert rec.recovered
        idx, x = load_channel(rec, "carbody_mid_z")
        assert x.tobytes() == x_full[: len(x)].tobytes()
        assert np.array_equal(idx, np.arange(len(x)))
        assert len(x) == complete_before(off), off  # every complete chunk before the cut, none after
        assert len(x) >= last
        last = len(x)
    assert last > 0.95 * len(x_full)


def test_existing_session_folder_is_never_touched(tmp_path, record_fast):
    out = tmp_path / "s"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(RecordingError, match="already exists"):
        record_fast(out, 1.0)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_kill_9_loses_at_most_a_second_and_recovers(tmp_path, env, carbody):
    out = tmp_path / "k"
    proc = subprocess.Popen([*carbody, "record", "--simulate", "--duration", "60", "--out", str(out), "--quiet"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 30
    while not (out / "part-0000.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    started = time.monotonic()
    time.sleep(4.0)
    os.kill(proc.pid, signal.SIGKILL)
    elapsed = time.monotonic() - started
    proc.wait(timeout=10)
    info = json.loads(subprocess.run([*carbody, "info", str(out), "--json"], env=env, capture_output=True, text=True, check=True).stdout)
    assert info["recovered"] is True and info["exit_status"] is None
    assert info["duration_s"] >= elapsed - 1.0, (info["duration_s"], elapsed)
    assert info["channels"][0]["lost_samples"] == 0
    # An independent reader (rerun's CLI) reads the cut part and sees the map topic's schema.
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    r = subprocess.run([rerun, "mcap", "info", "--recover", str(out / "part-0000.mcap")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    text = r.stdout + r.stderr
    assert "/gps/fix" in text and "foxglove.LocationFix" in text


def test_full_disk_ends_the_recording_cleanly(tmp_path, env, carbody):
    """A write error (here the file-size limit, as a full disk would) ends the recording with
    a clear line and exit 1; what was written stays readable."""
    import resource

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # get EFBIG as an OSError, like ENOSPC
        resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))

    out = tmp_path / "full"
    r = subprocess.run([*carbody, "record", "--simulate", "--fast", "--duration", "600", "--out", str(out), "--quiet"],
                       env=env, capture_output=True, text=True, preexec_fn=limit, timeout=120)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert "fail [disk/OS error] (disk/OS error: write failed" in r.stdout
    info = json.loads(subprocess.run([*carbody, "info", str(out), "--json"], env=env, capture_output=True, text=True, check=True).stdout)
    assert info["recovered"] is True
    assert info["duration_s"] > 10  # ~400 kB of the part were written before the error
    # Why (issue 23): the summary said 67 600 samples where 61 200 were on disk. It says what is.
    said = int(r.stdout.split(" samples per channel on disk")[0].rsplit(" ", 1)[1])
    assert said == info["channels"][0]["samples"], (said, info["channels"][0]["samples"])


def _tmpfs(path, size):
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if r.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root on Linux)")


@pytest.mark.skipif(sys.platform != "linux", reason="a small real filesystem: tmpfs")
def test_a_fast_fill_of_a_small_disk_closes_the_part_before_it_is_full(tmp_path, env, carbody):
    """Why (issue 23): free space was read every 5 s, so a fast fill ran the disk full between
    two readings and left the part unclosed. Tracked from the bytes written, the recording stops
    below recorder.stop_free_bytes with the part properly closed, on a real 3 MB filesystem
    that the fast simulation fills in about a second."""
    disk = tmp_path / "disk"
    _tmpfs(disk, "3m")
    try:
        cfg = tmp_path / "c.toml"
        cfg.write_text("[recorder]\nmin_free_bytes = 0\nstop_free_bytes = 500000\n")
        out = disk / "s"
        r = subprocess.run([*carbody, "record", "--simulate", "--fast", "--out", str(out), "--config", str(cfg), "--quiet"],
                           env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 1, r.stderr
        assert "disk almost full" in r.stdout and "write failed" not in r.stdout, r.stdout
        rec = Recording(out)
        assert not rec.recovered and [p.closing["failure"] for p in rec.parts][-1] == "disk"
        said = int(r.stdout.split(" samples per channel on disk")[0].rsplit(" ", 1)[1])
        _, x = load_channel(rec, "carbody_mid_z")
        assert said == len(x) and len(x) > 60 * 2000  # most of the 3 MB used
        assert _shutil_free(disk) >= 400_000
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def _shutil_free(path):
    import shutil

    return shutil.disk_usage(path).free


def test_status_line_figures(tmp_path, record_fast):
    seen = []
    record_fast(tmp_path / "s", 30.0, status=seen.append, status_interval_s=0.0)
    last = seen[-1]
    assert last.sample_rate_hz == 2000.0 and last.lost_samples == 0 and last.part == "part-0000.mcap"
    assert last.samples >= 29 * 2000 and last.fix_valid and last.speed_kmh is not None
    # the 1-s r.m.s. is the r.m.s. of the last second of samples
    x = load_channel(Recording(tmp_path / "s"), "carbody_mid_z")[1]
    k = last.samples
    assert last.rms_1s == pytest.approx(float(np.sqrt(np.mean(x[k - 2000:k].astype(np.float64) ** 2))), rel=1e-6)


def test_nearly_full_disk_stops_and_closes_the_part(tmp_path, record_fast, simulated_config, monkeypatch):
    """Below recorder.stop_free_bytes the recording ends with its part properly closed. (The
    free space is faked: filling a real disk is not something a test should do.)"""
    import shutil as _shutil

    from logger import recorder as recorder_mod

    real = _shutil.disk_usage
    calls = []

    def usage(path):
        calls.append(path)
        u = real(path)
        # plenty at the pre-flight, then 10 MB left
        return u if len(calls) <= 1 else u._replace(free=10_000_000)

    monkeypatch.setattr(recorder_mod.shutil, "disk_usage", usage)
    monkeypatch.setattr(recorder_mod, "DISK_CHECK_INTERVAL_S", 0.0)
    closing, _ = record_fast(tmp_path / "s", 600.0, simulated_config())
    assert closing["exit_status"] == "fail" and closing["reason"].startswith("disk almost full: 10 MB free")
    rec = Recording(tmp_path / "s")
    assert not rec.recovered and rec.closing["exit_status"] == "fail"
    assert int(rec.closing["samples_per_channel"]) < 600 * 2000


def test_an_internal_error_closes_the_part_and_prints_no_traceback(tmp_path, simulated_config, caplog):
    import threading as _threading

    from logger.recorder import Recorder
    from logger.sources import AccelBlock, ChannelDescriptor

    class Malformed:
        """Delivers good blocks, then one whose samples have the wrong shape."""

        channels = (ChannelDescriptor(name="carbody_mid_z"),)
        sample_rate_hz = 2000.0

        def open(self):
            pass

        def start(self, sink):
            def run():
                for k in range(5):
                    sink(AccelBlock(k * 200, k * 10**8, k * 10**8, 2000.0, np.zeros((1, 200), np.float32)))
                sink(AccelBlock(1000, 5 * 10**8, 5 * 10**8, 2000.0, np.zeros(200, np.float32)))  # 1-D
            self.t = _threading.Thread(target=run)
            self.t.start()

        def stop(self):
            self.t.join()

    caplog.set_level("WARNING")  # as `carbody` runs without --debug
    closing = Recorder(simulated_config(), tmp_path / "s", Malformed(), None, clock=lambda: 10**9).run(duration_s=10.0)
    assert closing["exit_status"] == "fail"
    assert closing["reason"] == "internal error: ValueError: malformed block at sample 1000: samples of shape (200,), expected (1, n)"
    rec = Recording(tmp_path / "s")
    assert not rec.recovered and rec.closing["exit_status"] == "fail"
    assert load_channel(rec, "carbody_mid_z")[1].size == 1000  # everything before it is kept
    # one error line, no traceback attached (that is for --debug)
    errors = [r for r in caplog.records if r.levelname == "ERROR"]
    assert [r.getMessage() for r in errors] == ["recording failed: ValueError('" + closing["reason"].split(": ", 2)[2] + "')"]
    assert not any(r.exc_info for r in errors)


def test_a_damaged_chunk_is_skipped_and_the_rest_read(session60, tmp_path):
    """Issue 23: one flipped byte used to end the read at its chunk (half the part gone, said
    nowhere). The chunk is skipped, the rest read, the loss counted."""
    out, _, _ = session60
    data = bytearray((out / "part-0000.mcap").read_bytes())
    idx_full, x_full = load_channel(Recording(out), "carbody_mid_z")
    from mcap.reader import SeekingReader

    with open(out / "part-0000.mcap", "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    mid = chunks[len(chunks) // 2]  # one flipped bit pattern inside a chunk in the middle of the data section
    data[mid.chunk_start_offset + mid.chunk_length // 2] ^= 0xFF
    p = tmp_path / "damaged.mcap"
    p.write_bytes(bytes(data))
    rec = Recording(p)
    assert not rec.recovered and rec.closing["exit_status"] == "success"
    idx, x = load_channel(rec, "carbody_mid_z")
    assert 0.99 * len(x_full) < len(x) < len(x_full)
    assert rec.loss.chunks == 1 and rec.loss.samples["carbody_mid_z"] == len(x_full) - len(x)
    assert x.tobytes() == x_full[np.isin(idx_full, idx)].tobytes()  # nothing wrong before or after


def test_a_part_converts_to_rerun_and_verifies(tmp_path, record_fast):
    """Why (issue 23): `rerun mcap convert` of a part, then `rerun rrd verify`, failed
    ("GeoPoints:colors … Expected non-nullable data"): LocationFix is now written with a color."""
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    if not os.path.exists(rerun):
        pytest.skip("rerun CLI not installed (rerun-sdk)")
    record_fast(tmp_path / "s", 5.0)
    rrd = tmp_path / "p.rrd"
    c = subprocess.run([rerun, "mcap", "convert", str(tmp_path / "s" / "part-0000.mcap"), "-o", str(rrd)],
                       capture_output=True, text=True, timeout=120)
    assert c.returncode == 0, c.stderr
    v = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0 and "verified without error" in v.stdout + v.stderr, v.stdout + v.stderr
    fix = fmt.TOPIC_MESSAGES[fmt.TOPIC_FIX]
    (topic, msg), *_ = [(t, m) for t, m in read_messages(tmp_path / "s" / "part-0000.mcap", topics={fmt.TOPIC_FIX})]
    assert fix.FromString(msg.data).color.a == 1.0
