"""A damaged session (one flipped byte inside a chunk) is analysed, exported and replayed on what
is left, exit 0 with one warning line naming the loss, and the analysis's quality and notes, the
report and the campaign flag say so (issue 23: "a damaged session copied from a field laptop
would be published short")."""

import json
import shutil
import subprocess

import pytest
from mcap.reader import make_reader

from logger.reader import Recording


@pytest.fixture(scope="module")
def damaged(tmp_path_factory, record_fast):
    base = tmp_path_factory.mktemp("damaged")
    record_fast(base / "s", 120.0)
    part = base / "s" / "part-0000.mcap"
    with open(part, "rb") as f:
        chunks = [(c.chunk_start_offset, c.chunk_length) for c in make_reader(f).get_summary().chunk_indexes]
    off, length = chunks[len(chunks) // 2]
    data = bytearray(part.read_bytes())
    data[off + length // 2] ^= 0x10  # inside the chunk's compressed records: its CRC fails
    damaged = base / "d"
    shutil.copytree(base / "s", damaged)
    (damaged / "part-0000.mcap").write_bytes(bytes(data))
    rec = Recording(damaged)
    assert rec.loss.damaged and rec.loss.chunks == 1
    return damaged, rec.loss


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("carbody: warning:") and "damaged chunk" in line]


def test_analyse_says_what_was_lost_and_exits_0(damaged, carbody, env):
    path, loss = damaged
    r = subprocess.run([*carbody, "analyse", str(path), "--json"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    a = json.loads(r.stdout)["analyses"][0]
    assert a["quality"]["damaged"] is True
    assert a["quality"]["loss"]["chunks"] == 1 and a["quality"]["loss"]["samples"] == dict(loss.samples)
    assert any("damaged chunk" in n for n in a["notes"])
    assert len(_warnings(r.stderr)) >= 1


@pytest.mark.parametrize("command", ["export", "replay"])
def test_export_and_replay_warn_in_one_line(damaged, carbody, env, tmp_path, command):
    pytest.importorskip("rerun") if command == "replay" else None
    path, _ = damaged
    out = tmp_path / ("x.csv" if command == "export" else "x.rrd")
    argv = ["export", str(path), "--format", "csv", "--out", str(out)] if command == "export" else ["replay", str(path), "--save", str(out)]
    r = subprocess.run([*carbody, *argv], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(_warnings(r.stderr)) == 1, r.stderr
    assert out.exists()


def test_report_names_the_damage(damaged, carbody, env, tmp_path):
    pytest.importorskip("matplotlib")
    path, _ = damaged
    r = subprocess.run([*carbody, "report", str(path), "--out", str(tmp_path / "rep"), "--no-model"], capture_output=True, text=True,
                       env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "rep" / "report.html").read_text(encoding="utf-8")
    assert "damage skipped" in page and "damaged chunk" in page


def test_campaign_flags_a_session_damaged_past_its_chunks(damaged):
    from processing.campaign.run import recording_damage

    path, loss = damaged
    d = recording_damage(Recording(path))
    assert d["damaged"] is True and d["loss"]["chunks"] == 1
    assert any("damaged chunk" in r for r in d["reasons"])
    intact = recording_damage(Recording(path.parent / "s"))
    assert intact["damaged"] is False and intact["loss"]["chunks"] == 0
