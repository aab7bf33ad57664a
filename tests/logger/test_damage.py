"""Damaged parts (issue 23): a flipped byte in a chunk loses that chunk only, and says so;
a changed metadata value is detected and not used."""

import json
import subprocess

import numpy as np
import pytest
from mcap.reader import make_reader

from logger import RecordingError
from logger import format as fmt
from logger.reader import Recording, load_channel

CH = "carbody_mid_z"


@pytest.fixture(scope="module")
def part600(tmp_path_factory, record_fast):
    """A real 10-min part written by the recorder (simulated train, fast)."""
    out = tmp_path_factory.mktemp("dmg") / "s"
    record_fast(out, 600.0)
    path = out / "part-0000.mcap"
    with open(path, "rb") as f:
        chunks = [(c.chunk_start_offset, c.chunk_length) for c in make_reader(f).get_summary().chunk_indexes]
    rec = Recording(out)
    idx, x = load_channel(rec, CH)
    return path, path.read_bytes(), chunks, (idx, x), len(rec.fixes), len(rec.events)


def _flip(data: bytes, pos: int, bit: int = 0x01) -> bytes:
    b = bytearray(data)
    b[pos] ^= bit
    return bytes(b)


@pytest.mark.parametrize("flips,seed", [(10, 23), pytest.param(120, 2023, marks=pytest.mark.slow)])
def test_a_flipped_byte_anywhere_in_a_chunk_loses_at_most_that_chunk(part600, tmp_path, flips, seed):
    path, full, chunks, (idx_full, x_full), nfix, nev = part600
    assert len(chunks) > 200  # 0.5-s chunks: one is well under 1 % of the part
    n_full = len(x_full)
    rng = np.random.default_rng(seed)
    hit = rng.choice(len(chunks), flips, replace=False)
    reported = 0
    for k in hit:
        off, length = chunks[k]
        pos = int(off + rng.integers(0, length))  # the record's header included (opcode, lengths, CRC)
        p = tmp_path / f"flip-{pos}.mcap"
        p.write_bytes(_flip(full, pos, 1 << int(rng.integers(0, 8))))
        rec = Recording(p)
        idx, x = load_channel(rec, CH)
        lost = n_full - len(x)
        assert lost <= 0.01 * n_full, (pos, pos - off, lost, rec.parts[0].error, [(d.offset, d.reason) for d in rec.parts[0].damage])
        # what is read is what was written, sample for sample
        keep = np.isin(idx_full, idx)
        assert x.tobytes() == x_full[keep].tobytes()
        assert rec.closing is not None and rec.closing["exit_status"] == "success"  # read past the damage
        if lost or len(rec.fixes) < nfix or len(rec.events) < nev:
            reported += 1
            assert rec.loss.damaged and rec.loss.chunks == 1
            assert rec.loss.samples[CH] == lost  # exact count of what went
            assert rec.loss.fixes == nfix - len(rec.fixes) and rec.loss.events == nev - len(rec.events)
            assert len(rec.loss.warnings) == 1 and "damaged chunk" in rec.loss.warnings[0]
            assert abs(rec.loss.seconds - lost / 2000.0) < 1e-9
    assert reported >= 0.7 * flips  # most flips break the chunk; the few others change nothing (e.g. an unused byte)


def test_the_bug_report_one_bad_byte_no_longer_hides_half_the_part(part600, tmp_path):
    """Why: 'a 600-s part keeps 306 s' after one flipped byte in the middle chunk."""
    path, full, chunks, (_, x_full), _, _ = part600
    off, length = chunks[len(chunks) // 2]
    p = tmp_path / "mid.mcap"
    p.write_bytes(_flip(full, off + length // 2))
    rec = Recording(p)
    _, x = load_channel(rec, CH)
    assert len(x) >= 0.99 * len(x_full)
    assert rec.loss.chunks == 1 and "CRC" in rec.loss.warnings[0] or "decompression" in rec.loss.warnings[0]


def test_a_changed_chunk_length_is_stepped_over_with_the_chunk_index(part600, tmp_path):
    path, full, chunks, (_, x_full), _, _ = part600
    off, _ = chunks[100]
    p = tmp_path / "len.mcap"
    p.write_bytes(_flip(full, off + 1 + 7, 0x40))  # the record length's top byte: the stream is lost
    rec = Recording(p)
    _, x = load_channel(rec, CH)
    assert len(x) >= 0.99 * len(x_full) and rec.loss.chunks == 1 and rec.loss.samples[CH] == len(x_full) - len(x)


def test_info_names_the_loss_in_text_and_json(part600, tmp_path, env, carbody):
    path, full, chunks, _, _, _ = part600
    off, length = chunks[10]
    d = tmp_path / "s"
    d.mkdir()
    (d / "part-0000.mcap").write_bytes(_flip(full, off + length // 2))
    r = subprocess.run([*carbody, "info", str(d), "--json"], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["schema_version"] == 2
    assert info["damage"]["damaged"] and info["damage"]["chunks"] == 1 and info["damage"]["samples"][CH] > 0
    assert info["integrity"] == "ok"
    t = subprocess.run([*carbody, "info", str(d)], env=env, capture_output=True, text=True, timeout=120)
    assert t.returncode == 0 and "damaged chunk(s) skipped" in t.stdout


def _edit_metadata_value(data: bytes, old: bytes, new: bytes) -> bytes:
    assert len(old) == len(new) and data.count(old) == 1
    return data.replace(old, new)


def test_a_changed_sample_rate_is_detected_and_refused(part600, tmp_path):
    """Why: sample_rate_hz edited from 2000.0 to 2500.0 in the file was believed by every command."""
    path, full, _, _, _, _ = part600
    p = tmp_path / "rate.mcap"
    p.write_bytes(_edit_metadata_value(full, b"sample_rate_hz\x06\x00\x00\x002000.0", b"sample_rate_hz\x06\x00\x00\x002500.0"))
    with pytest.raises(RecordingError, match="carbody.session fails its integrity check") as e:
        Recording(p)
    assert "\n" not in str(e.value)


def test_a_changed_metadata_value_in_one_part_uses_the_intact_copy(tmp_path, record_fast, simulated_config):
    record_fast(tmp_path / "s", 30.0, simulated_config(recorder={"part_minutes": 0.25}))
    p1 = tmp_path / "s" / "part-0001.mcap"
    data = p1.read_bytes()
    p1.write_bytes(_edit_metadata_value(data, b"sample_rate_hz\x06\x00\x00\x002000.0", b"sample_rate_hz\x06\x00\x00\x002500.0"))
    rec = Recording(tmp_path / "s")
    assert rec.parts[1].session["sample_rate_hz"] == "2000.0" and rec.parts[1].session["part_index"] == "1"
    assert rec.loss.integrity == fmt.CHECK_MISMATCH and rec.loss.untrusted == ("part-0001.mcap carbody.session",)
    assert any("intact copy in part-0000.mcap" in w for w in rec.loss.warnings)


def test_a_changed_closing_record_is_not_used(part600, tmp_path):
    path, full, _, _, _, _ = part600
    p = tmp_path / "closing.mcap"
    p.write_bytes(_edit_metadata_value(full, b"exit_status\x07\x00\x00\x00success", b"exit_status\x07\x00\x00\x00failure"[:len(b"exit_status\x07\x00\x00\x00success")]))
    rec = Recording(p)
    assert rec.closing is None and rec.loss.untrusted == ("closing.mcap carbody.closing",)


def test_old_files_without_the_check_read_as_unchecked():
    from pathlib import Path
    rec = Recording(Path(__file__).resolve().parents[1] / "data" / "format-v1" / "session")
    assert rec.loss.integrity == fmt.CHECK_UNCHECKED and not rec.loss.damaged


def _runs_bytes(rec: Recording, ch: str) -> tuple[bytes, list[int], list[int]]:
    runs = list(rec.channel_runs(ch))
    x = np.concatenate([r.samples for r in runs]) if runs else np.zeros(0, np.float32)
    return (x.tobytes(), [r.first_sample_index + int(o) for r in runs for o in r.block_offsets],
            [int(t) for r in runs for t in r.block_times_ns])


def test_one_pass_keeping_the_samples_reads_what_two_passes_read(part600, tmp_path):
    """Recording(keep_samples_bytes=...) (the analysis' single pass) against reading the channel
    again: the same samples, indices and times, the same loss, on a damaged and an intact part;
    a budget smaller than the part (here a quarter of its samples' bytes) falls back to the
    second reading."""
    path, full, chunks, (idx_full, x_full), nfix, nev = part600
    off, length = chunks[len(chunks) // 3]
    p = tmp_path / "flip.mcap"
    p.write_bytes(_flip(full, off + length // 2, 0x10))
    for q in (path, p):
        two, one = Recording(q), Recording(q, keep_samples_bytes=1 << 30)
        assert one._kept is not None and CH in one._kept
        assert _runs_bytes(one, CH) == _runs_bytes(two, CH)
        assert one._kept[CH] is None  # given out once, let go: a second reading reads the part again
        assert _runs_bytes(one, CH) == _runs_bytes(two, CH)
        assert one.loss == two.loss and one.fixes == two.fixes and one.events == two.events
        assert [pi.message_counts for pi in one.parts] == [pi.message_counts for pi in two.parts]
    assert Recording(p).loss.chunks == 1
    small = Recording(path, keep_samples_bytes=len(x_full))  # float32: 4 bytes a sample, over budget
    assert small._kept is None
    assert _runs_bytes(small, CH)[0] == x_full.tobytes()
