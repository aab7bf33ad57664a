"""Bad input anywhere: one clear line on stderr, exit status 2, never a traceback."""

import json
import subprocess
from pathlib import Path

import pytest

from processing.cli import main

DATA = Path(__file__).parent / "data"


def run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, needle):
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("carbody: error: ")
    assert needle in lines[0]
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def good_part(tmp_path_factory, record_fast):
    out = tmp_path_factory.mktemp("cli") / "s"
    record_fast(out, 25.0)
    return out / "part-0000.mcap"


def bad_inputs(tmp, good_part):
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "noise.mcap").write_bytes(bytes(range(256)) * 10)
    (tmp / "cut.mcap").write_bytes(good_part.read_bytes()[:40])
    (tmp / "nothing").mkdir()
    (tmp / "nothing" / "notes.txt").write_text("no parts here")
    return {
        "missing": (tmp / "nope", "no such file or folder"),
        "empty": (tmp / "empty.mcap", "empty file"),
        "corrupt": (tmp / "noise.mcap", "not an MCAP file"),
        "truncated": (tmp / "cut.mcap", "not a carbody recording"),
        "foreign": (DATA / "mcap-conformance" / "OneMessage.mcap", "not a carbody recording"),
        "folder without recordings": (tmp / "nothing", "no recording here"),
    }


@pytest.mark.parametrize("case", ["missing", "empty", "corrupt", "truncated", "foreign", "folder without recordings"])
@pytest.mark.parametrize("command", ["info", "analyse"])
def test_bad_recording(capsys, tmp_path, good_part, case, command):
    path, needle = bad_inputs(tmp_path, good_part)[case]
    rc, out, err = run(capsys, command, str(path))
    assert_one_line_error(rc, err, needle)


@pytest.mark.parametrize("text,needle", [
    ("[recorder]\npart_minute = 5\n", "recorder.part_minute: unknown field"),
    ("[daq]\nsample_rate_hz = \"2k\"\n", "daq.sample_rate_hz: expected a number"),
    ("[[channels]]\nsensitivity_mv_per_ms2 = -1.0\n", "must be > 0"),
    ("not toml at all [", "not valid TOML"),
])
def test_bad_configuration(capsys, tmp_path, text, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc, out, err = run(capsys, "record", "--simulate", "--fast", "--duration", "1", "--config", str(cfg), "--out", str(tmp_path / "s"))
    assert_one_line_error(rc, err, needle)
    assert not (tmp_path / "s").exists()


def test_existing_session_folder_is_refused(capsys, tmp_path):
    (tmp_path / "s").mkdir()
    rc, out, err = run(capsys, "record", "--simulate", "--fast", "--duration", "1", "--out", str(tmp_path / "s"))
    assert_one_line_error(rc, err, "already exists")
    assert list((tmp_path / "s").iterdir()) == []


@pytest.mark.parametrize("argv,needle", [
    (["record", "--duration", "5"], "--simulate or --daq"),
    (["record", "--simulate", "--fast", "--duration", "-3"], "--duration must be > 0"),
    (["analyse", "--df", "0", "X"], "--df must be > 0"),
])
def test_bad_arguments(capsys, tmp_path, argv, needle):
    rc, out, err = run(capsys, *[a if a != "X" else str(tmp_path) for a in argv])
    assert_one_line_error(rc, err, needle)


def test_info_json_of_a_good_part(capsys, good_part):
    rc, out, err = run(capsys, "info", str(good_part), "--json")
    assert rc == 0
    info = json.loads(out)
    assert info["recovered"] is False and info["exit_status"] == "success"
    ch = info["channels"][0]
    assert ch["topic"] == "/accel/carbody_mid_z" and ch["sample_rate_hz"] == 2000.0 and ch["lost_samples"] == 0
    assert ch["samples"] >= 25 * 2000 and info["duration_s"] == ch["samples"] / 2000
    assert info["gps"]["fixes"] >= 25 and info["gps"]["valid_fixes"] == info["gps"]["fixes"]


def test_analyse_json_fields(capsys, good_part):
    rc, out, err = run(capsys, "analyse", str(good_part.parent), "--json")
    assert rc == 0
    a = json.loads(out)
    seq = a["sequences"][0]
    for key in ("start_utc", "duration_s", "speed_kmh", "rms_ms2", "bounce_hz", "bending_hz", "flags"):
        assert key in seq
    assert seq["duration_s"] == 20.0
    assert isinstance(a["bins"], list)


def test_a_traceback_never_reaches_the_user(tmp_path, carbody, env):
    (tmp_path / "x.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 100)
    r = subprocess.run([*carbody, "analyse", str(tmp_path / "x.mcap")], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.count("\n") == 1
