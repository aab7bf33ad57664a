"""Recordings stay readable forever: the version-1 files in tests/data/format-v1/ (written by the
format-1 writer, main at 4d39337, before the typed documents) are read with every figure they
had; a newer minor version's unknown event kinds and topics are ignored with a note; a newer
major version is refused in one line. And the typed documents round-trip."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from mcap_protobuf.schema import register_schema

from logger import RecordingError
from logger import format as fmt
from logger.reader import Recording, load_channel
from logger.recorder import PartWriter

V1 = __import__("pathlib").Path(__file__).resolve().parents[1] / "data" / "format-v1"


def _sha(x: np.ndarray) -> str:
    return hashlib.sha256(np.asarray(x, "<f4").tobytes()).hexdigest()[:16]


def test_version_1_session_reads_with_all_its_figures():
    rec = Recording(V1 / "session")
    assert rec.format_version == (1, 0) and not rec.recovered and not rec.notes
    assert [p.path.name for p in rec.parts] == ["part-0000.mcap", "part-0001.mcap", "part-0002.mcap"]
    idx, x = load_channel(rec, "carbody_mid_z")
    assert np.array_equal(idx, np.arange(1600)) and _sha(x) == "882ac3e75ed0e2e5"  # 8 s at 200 S/s, as written
    assert len(rec.fixes) == 8 and all(f.valid and f.speed_known for f in rec.fixes)
    assert rec.fixes[1].speed_mps == pytest.approx(0.157, abs=1e-3)
    assert len(rec.positions) == 8 and rec.positions[0].lat == pytest.approx(44.4466)
    assert [e.kind for e in rec.events] == ["START", "ROTATION", "ROTATION", "ROTATION", "ROTATION", "STOP"]
    # Typed documents from version-1 metadata (every old key readable).
    s = rec.session_start
    assert (s.session_id, s.part_index, s.format_version, s.label) == ("20261214T203505Z-b88001", 0, "1", "format 1 reference")
    assert s.channels == ("carbody_mid_z",) and s.sample_rate_hz == 200.0 and s.config["daq"]["sample_rate_hz"] == 200.0
    chain = rec.channel_chain("carbody_mid_z")
    assert chain.sensitivity == 10.0 and chain.sensor_model == "simulated (Brüel & Kjær 4514)"
    assert chain.topic == "/accel/carbody_mid_z" and chain.extra["bounce_hz"] == "1.75"
    c = rec.closing_record
    assert (c.exit_status, c.reason, c.parts, c.samples_per_channel, c.lost_samples) == ("success", "duration reached", 3, 1600, 0)
    assert c.failure == "" and c.queue_seconds == 0.0  # keys a version-1 writer did not have: defaults
    assert c.extra["nmea_type_RMC"] == "8"
    gps = fmt.GpsReceiver.from_metadata(rec.parts[0].metadata[fmt.META_GPS])
    assert gps.baud == 9600 and gps.present


def test_version_1_cut_part_recovers():
    rec = Recording(V1 / "cut")
    assert rec.recovered and rec.closing is None and rec.closing_record is None
    idx, x = load_channel(rec, "carbody_mid_z")
    assert np.array_equal(idx, np.arange(1200, 1600)) and _sha(x) == "b7d8cbb6390b7f51"


def _part(path, version: str, *, future_topic: bool = False, future_kind: bool = False) -> None:
    header = {fmt.META_SESSION: fmt.SessionStart(session_id="x", format_version=version, channels=("z",),
                                                 sample_rate_hz=100.0).to_metadata()}
    part = PartWriter(path, ["/accel/z", fmt.TOPIC_EVENT], header, b"")
    part.write("/accel/z", 1, 1, fmt.encode_accel_block(first_sample_time_ns=1, first_sample_index=0, sample_rate_hz=100.0,
                                                       samples=np.ones(10), speed_valid=False, speed_mps=0, speed_age_s=0))
    part.write(fmt.TOPIC_EVENT, 2, 2, fmt.Event(2, "MARK", "station", tag="station").to_proto().SerializeToString())
    if future_kind:  # an event kind a later minor version added (the enum value is unknown here)
        part.write(fmt.TOPIC_EVENT, 3, 3, fmt.LoggerEvent(time_ns=3, kind=99, message="from the future").SerializeToString())
    if future_topic:
        w = part._writer
        cid = w.register_channel(topic="/future/thing", message_encoding="protobuf", schema_id=register_schema(w, fmt.LoggerEvent))
        w.add_message(cid, log_time=4, publish_time=4, data=b"", sequence=0)
    part.close(fmt.Closing(exit_status="success").to_metadata())


def test_a_newer_minor_version_is_read_ignoring_what_it_does_not_know(tmp_path, caplog):
    _part(tmp_path / "part-0000.mcap", "2.7", future_topic=True, future_kind=True)
    caplog.set_level("INFO", logger="logger.reader")
    rec = Recording(tmp_path)
    assert rec.format_version == (2, 7)
    assert [e.kind for e in rec.events] == ["MARK"] and rec.marks[0].tag == "station"
    assert len(rec.notes) == 2
    assert "1 event(s) of a kind this carbody does not know ignored" in rec.notes[0]
    assert "/future/thing" in rec.notes[1]
    assert any("/future/thing" in r.getMessage() for r in caplog.records)
    assert load_channel(rec, "z")[1].tolist() == [1.0] * 10


def test_a_newer_major_version_is_refused_in_one_line(tmp_path, env, carbody):
    _part(tmp_path / "part-0000.mcap", "3.0")
    with pytest.raises(RecordingError) as err:
        Recording(tmp_path)
    msg = str(err.value)
    assert "format version 3.0 is newer than this carbody reads (2.x)" in msg and "\n" not in msg
    import subprocess

    r = subprocess.run([*carbody, "info", str(tmp_path)], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "newer than this carbody reads" in r.stderr


def test_the_writer_writes_the_current_version(tmp_path, record_fast, simulated_config):
    closing, _ = record_fast(tmp_path / "s", 2.0, simulated_config(simulation={"waveform": "two-resonance"}))
    rec = Recording(tmp_path / "s")
    assert rec.session["format_version"] == fmt.FORMAT_VERSION == "2.0"
    assert rec.closing_record == fmt.Closing.from_metadata(closing.to_metadata())
    assert rec.closing_record.queue_seconds == 5.0 and rec.closing_record.failure == ""


@pytest.mark.parametrize("doc", [
    fmt.SessionStart(session_id="a", part_index=3, label="IR 1681", channels=("a", "b"), sample_rate_hz=2000.0,
                     extra={"later_key": "v"}),
    fmt.ChannelChain(name="a", topic="/accel/a", sensitivity=10.12, calibration_date="2024-05-01"),
    fmt.GpsReceiver(model="GN-803G", baud=9600, rate_hz=10, present=True),
    fmt.Closing(exit_status="fail", reason="disk/OS error: x", failure="disk", parts=2, lost_samples=5, queue_peak_s=0.25),
])
def test_documents_round_trip_through_metadata(doc):
    md = doc.to_metadata()
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in md.items())
    assert type(doc).from_metadata(md) == doc


def test_events_round_trip_and_unknown_kinds_are_refused_by_the_decoder():
    ev = fmt.Event(5, "OVERFLOW", "queue full", "daq", sample_index=1000, lost_samples=600)
    assert fmt.Event.from_proto(fmt.LoggerEvent.FromString(ev.to_proto().SerializeToString())) == ev
    with pytest.raises(ValueError):
        fmt.Event.from_proto(fmt.LoggerEvent(kind=99))


def test_the_reference_files_are_the_committed_ones():
    """They are the point of the tests above: never regenerate them with a newer writer."""
    sizes = {p.name: p.stat().st_size for p in (V1 / "session").iterdir()}
    assert sizes == {"part-0000.mcap": 21310, "part-0001.mcap": 20930, "part-0002.mcap": 17893}
