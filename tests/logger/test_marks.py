"""Operator's markers: a key in the recording terminal (a real pty) and `carbody mark` from
another process both become MARK events with the host time of the mark."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from logger.marks import ALIVE, INBOX, MAX_KIND, MAX_TEXT, STALE_AFTER_S, MarkError, parse_mark_keys, post_mark
from logger.reader import Recording

posix_only = pytest.mark.skipif(sys.platform == "win32", reason="the pty side of the test is POSIX")


@pytest.fixture(scope="module")
def marked(tmp_path_factory, carbody):
    """A paced recording on a pty: key 's' pressed, then two `carbody mark` calls, then SIGINT."""
    import pty
    import termios

    env = dict(os.environ, PYTHONPATH=str(__import__("pathlib").Path(__file__).resolve().parents[2]))
    out = tmp_path_factory.mktemp("marks") / "s"
    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    proc = subprocess.Popen([*carbody, "record", "--simulate", "--duration", "60", "--out", str(out), "--quiet"],
                            env=env, stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / INBOX).exists():
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    time.sleep(1.0)  # the key reader is up (it starts with the sources)
    key_before = time.time_ns()
    os.write(master, b"s")
    key_after = time.time_ns()
    time.sleep(0.5)
    marks = []
    for text, kind in (("Medgidia, platform 2", "station"), ("knock on the sensor", None)):
        t0 = time.time_ns()
        args = [*carbody, "mark", str(out), text] + (["--kind", kind] if kind else [])
        r = subprocess.run(args, env=env, capture_output=True, text=True, timeout=60)
        marks.append((t0, time.time_ns(), r))
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    after = termios.tcgetattr(slave)
    os.close(master)
    os.close(slave)
    return dict(out=out, proc=proc, stdout=stdout, stderr=stderr, key=(key_before, key_after), marks=marks,
                tty=(before, after))


@posix_only
def test_mark_command_writes_a_mark_event_with_its_host_time(marked):
    assert marked["proc"].returncode == 0, marked["stderr"]
    rec = Recording(marked["out"])
    by_source = {}
    for e in rec.marks:
        by_source.setdefault(e.source, []).append(e)
    cmd = by_source["mark"]
    assert [(e.tag, e.message) for e in cmd] == [("station", "Medgidia, platform 2"), ("mark", "knock on the sensor")]
    for e, (t0, t1, r) in zip(cmd, marked["marks"]):
        assert r.returncode == 0 and "recorded" in r.stdout, r.stderr
        assert t0 <= e.time_ns <= t1  # the time of the `mark` command, not of its processing
    assert int(rec.closing["marks"]) == 3 and "3 mark(s)" in marked["stdout"]


@posix_only
def test_a_key_in_the_recording_terminal_marks_and_the_terminal_is_restored(marked):
    import termios

    rec = Recording(marked["out"])
    keys = [e for e in rec.marks if e.source == "key"]
    assert len(keys) == 1 and keys[0].tag == "station"  # recorder.mark_keys: s=station
    k0, k1 = marked["key"]
    assert k0 - 0.2e9 <= keys[0].time_ns <= k1 + 0.5e9  # read within its 0.1-s poll
    before, after = marked["tty"]
    assert after[3] & (termios.ECHO | termios.ICANON) == before[3] & (termios.ECHO | termios.ICANON)
    assert "marks: m mark, s station" in marked["stderr"]  # the keys are announced


@posix_only
def test_the_inbox_is_gone_after_the_recording(marked):
    assert sorted(p.name for p in marked["out"].iterdir()) == ["part-0000.mcap"]


def test_mark_without_a_running_recording_is_refused_in_one_line(tmp_path, env, carbody):
    (tmp_path / "done").mkdir()
    r = subprocess.run([*carbody, "mark", str(tmp_path / "done"), "tunnel"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no recording is running there" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    with pytest.raises(MarkError, match="no such session folder"):
        post_mark(tmp_path / "nope", "x")
    with pytest.raises(MarkError, match="text is empty"):
        post_mark(tmp_path / "done", "  ")


def test_an_inbox_nobody_reads_is_refused_at_once(tmp_path):
    (tmp_path / INBOX).write_bytes(b"")  # a recorder killed with -9 leaves its inbox behind
    t = time.monotonic()
    with pytest.raises(MarkError, match="the inbox is stale"):
        post_mark(tmp_path, "late")
    assert time.monotonic() - t < 0.5
    assert (tmp_path / INBOX).read_bytes() == b""  # nothing appended to a dead inbox
    (tmp_path / ALIVE).write_text("1\n")
    old = time.time() - 60
    os.utime(tmp_path / ALIVE, (old, old))  # a heartbeat that stopped a minute ago
    with pytest.raises(MarkError, match="no heartbeat from the recorder for 60 s"):
        post_mark(tmp_path, "late")


@posix_only
def test_mark_after_kill_9_is_refused_in_one_line_promptly(tmp_path, env, carbody):
    """Why (issue 23): after a kill -9, `carbody mark` appended to the dead inbox and exited 1
    after 5 s."""
    out = tmp_path / "s"
    proc = subprocess.Popen([*carbody, "record", "--simulate", "--duration", "60", "--out", str(out), "--quiet", "--no-keys"],
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not (out / ALIVE).exists():
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        ok = subprocess.run([*carbody, "mark", str(out), "alive"], env=env, capture_output=True, text=True, timeout=60)
        assert ok.returncode == 0, ok.stderr
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert (out / INBOX).exists()  # left behind
    time.sleep(STALE_AFTER_S + 0.5)
    r = subprocess.run([*carbody, "mark", str(out), "too late"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "the inbox is stale" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    t = time.monotonic()  # promptly: no wait for an acknowledgement (the command's own part of it)
    with pytest.raises(MarkError, match="stale"):
        post_mark(out, "too late")
    assert time.monotonic() - t < 0.5


@pytest.mark.parametrize("text,kind", [("a\x1b[2Jb", "mark"), ("line\rover", "mark"), ("nul\x00", "mark"),
                                       ("evil\u202etxt.exe", "mark"), ("ok", "k\x1bind"), ("ok", "\u2066x"),
                                       ("ok", "k" * (MAX_KIND + 1)), ("x" * (MAX_TEXT + 1), "mark")])
def test_control_and_bidi_characters_and_long_texts_are_refused(tmp_path, text, kind):
    """Why (issue 23): labels, mark text and --kind kept ESC/CR/NUL/U+202E, --kind had no limit."""
    (tmp_path / INBOX).write_bytes(b"")
    with pytest.raises(MarkError) as e:
        post_mark(tmp_path, text, kind)
    assert "\n" not in str(e.value) and ("control or bidirectional" in str(e.value) or "at most" in str(e.value))


def test_the_recorder_escapes_what_another_writer_put_in_the_inbox(tmp_path):
    from logger.marks import MarkInbox

    box = MarkInbox(tmp_path)
    (tmp_path / INBOX).write_text('{"id": "1", "time_ns": 5, "kind": "k\\u001b[31m", "text": "a\\u202eb"}\n', encoding="utf-8")
    (ev,) = box.poll(force=True)
    assert ev.message == "a\\u202eb" and ev.tag == "k\\x1b[31m"


@pytest.mark.parametrize("label", ["\x1b[31mred", "a\rb", "x\u202ey", "y" * 201])
def test_a_label_with_control_characters_is_refused_with_its_field(tmp_path, env, carbody, label):
    r = subprocess.run([*carbody, "record", "--simulate", "--fast", "--duration", "1", "--out", str(tmp_path / "s"),
                        "--label", label, "--quiet"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "session.label" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_info_never_prints_control_or_bidi_characters_raw(tmp_path, env, carbody):
    """A recording may hold them (written before the checks, or by another writer): info escapes."""
    import json

    import numpy as np

    from logger import format as fmt
    from logger.recorder import PartWriter

    evil = "IR\x1b[2J 1681\u202e\r"
    header = {fmt.META_SESSION: fmt.SessionStart(session_id="x", channels=("z",), sample_rate_hz=100.0, label=evil,
                                                 route=evil).to_metadata(),
              fmt.META_CHANNEL_PREFIX + "z": fmt.ChannelChain(name="z", topic="/accel/z", sensor_model=evil).to_metadata()}
    d = tmp_path / "s"
    d.mkdir()
    part = PartWriter(d / "part-0000.mcap", ["/accel/z", fmt.TOPIC_EVENT], header, b"")
    part.write("/accel/z", 1, 1, fmt.encode_accel_block(first_sample_time_ns=1, first_sample_index=0, sample_rate_hz=100.0,
                                                       samples=np.ones(10), speed_valid=False, speed_mps=0, speed_age_s=0))
    part.close({})
    for args in ([], ["--json"]):
        r = subprocess.run([*carbody, "info", str(d), *args], env=env, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert not any(c in r.stdout for c in "\x1b\u202e\r"), repr(r.stdout[:300])
    assert json.loads(r.stdout)["label"] == evil  # the JSON still carries the value, escaped


def test_mark_keys_configuration():
    assert parse_mark_keys(("s=station", "t= tunnel ")) == {"s": "station", "t": "tunnel"}
    from logger import ConfigError

    for bad in (("st=station",), ("s",), ("s=",), ("s=a", "s=b")):
        with pytest.raises(ConfigError, match="recorder.mark_keys"):
            parse_mark_keys(bad)
