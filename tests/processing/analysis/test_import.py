"""`carbody import` (logger/importer.py): CSV/TDMS + NMEA into a session that analyses like the direct
recording, and imports that cannot lie (the whole time column checked, gaps refused or carried as
GAP events, the chain and route as given, the start from the data)."""

import datetime as dt

import numpy as np
import pytest

from logger import format as fmt
from logger.reader import Recording, load_channel, part_paths, read_messages
from processing.analysis.session import analyse
from processing.cli import main


def _export(session, out):
    """The direct recording's samples as CSV, its NMEA lines as a capture; returns (csv, nmea, start ISO)."""
    rec = Recording(session)
    idx, x = load_channel(rec, rec.channels[0])
    assert idx[-1] == len(idx) - 1  # no gap in this recording
    csv = out / "accel.csv"
    with open(csv, "w") as f:
        f.write(rec.channels[0] + "\n")
        np.savetxt(f, x, fmt="%.9g")
    lines = []
    for p in part_paths(session):
        for _, msg in read_messages(p, topics={fmt.TOPIC_NMEA}):
            lines.append(fmt.NmeaSentence.FromString(msg.data).raw)
    nmea = out / "gps.nmea"
    nmea.write_bytes(b"\r\n".join(lines) + b"\r\n")
    t0 = int(rec.closing["first_sample_time_ns"])
    start = dt.datetime.fromtimestamp(t0 / 1e9, dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    return csv, nmea, start, x


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def exported(short_run, tmp_path_factory):
    return _export(short_run, tmp_path_factory.mktemp("export"))


def _same_analysis(a, b):
    assert len(a.sequences) == len(b.sequences)
    for s, t in zip(a.sequences, b.sequences):
        assert (s.start_sample_index, s.duration_s, s.flags) == (t.start_sample_index, t.duration_s, t.flags)
        assert s.start_utc == t.start_utc
        assert s.rms_ms2 == pytest.approx(t.rms_ms2, rel=1e-7)
        if s.speed_kmh is None:
            assert t.speed_kmh is None
        else:
            assert t.speed_kmh == pytest.approx(s.speed_kmh, abs=1e-6)
            assert t.speed_max_kmh == pytest.approx(s.speed_max_kmh, abs=1e-6)
        assert (s.bounce_hz, s.bending_hz) == pytest.approx((t.bounce_hz, t.bending_hz), abs=1e-9)
    assert [(b.speed_min_kmh, b.sequences) for b in a.bins] == [(b.speed_min_kmh, b.sequences) for b in b.bins]


def test_csv_and_nmea_import_gives_the_direct_recordings_numbers(capsys, tmp_path, short_run, exported):
    csv, nmea, start, _ = exported
    rc, out, err = _run(capsys, "import", "--accel", csv, "--rate", "2000", "--start", start, "--nmea", nmea, "--out", tmp_path / "imp")
    assert rc == 0, err
    direct, imported = analyse(Recording(short_run)), analyse(Recording(tmp_path / "imp"))
    assert imported.gps_offset_s == pytest.approx(direct.gps_offset_s, abs=1e-6)
    _same_analysis(direct, imported)
    assert any(s.speed_kmh for s in imported.sequences)


def test_csv_with_a_time_column(capsys, tmp_path, short_run, exported):
    csv, nmea, start, x = exported
    t0 = dt.datetime.fromisoformat(start.replace("Z", "+00:00")).timestamp()
    timed = tmp_path / "timed.csv"
    with open(timed, "w") as f:
        f.write("time,az\n")
        for i, v in enumerate(x[:30_000]):
            f.write(f"{t0 + i / 2000:.6f},{v:.9g}\n")
    rc, out, err = _run(capsys, "import", "--accel", timed, "--time-column", "time", "--nmea", nmea, "--out", tmp_path / "imp")
    assert rc == 0, err
    rec = Recording(tmp_path / "imp")
    assert rec.channels == ["az"] and float(rec.session["sample_rate_hz"]) == pytest.approx(2000.0, rel=1e-6)
    idx, y = load_channel(rec, "az")
    assert np.array_equal(y, x[:30_000])


def test_tdms_import_equals_the_csv_import(capsys, tmp_path, short_run, exported):
    from nptdms import ChannelObject, TdmsWriter

    csv, nmea, start, x = exported
    tdms = tmp_path / "a.tdms"
    props = {"wf_increment": 1 / 2000.0, "wf_start_time": np.datetime64(start.rstrip("Z"), "ns")}
    with TdmsWriter(str(tdms)) as w:
        w.write_segment([ChannelObject("accel", "carbody_mid_z", x.astype(np.float64), properties=props)])
    rc, out, err = _run(capsys, "import", "--accel", tdms, "--channel", "carbody_mid_z", "--nmea", nmea, "--out", tmp_path / "imp")
    assert rc == 0, err
    _same_analysis(analyse(Recording(short_run)), analyse(Recording(tmp_path / "imp")))


def _one_line_error(rc, err, needle):
    assert rc == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carbody: error: ") and needle in lines[0], err


def test_bad_import_inputs(capsys, tmp_path, exported):
    csv, nmea, start, x = exported
    bad = tmp_path / "bad.csv"
    bad.write_text("az\n0.1\n0.2\nabc\n0.3\n")
    rc, _, err = _run(capsys, "import", "--accel", bad, "--rate", "2000", "--start", start, "--out", tmp_path / "o1")
    _one_line_error(rc, err, "line 4 is not numeric")
    rc, _, err = _run(capsys, "import", "--accel", csv, "--rate", "2000", "--start", start, "--channel", "ay", "--out", tmp_path / "o2")
    _one_line_error(rc, err, "no column 'ay' (columns: carbody_mid_z)")
    rc, _, err = _run(capsys, "import", "--accel", csv, "--rate", "2000", "--start", "2023-01-01T00:00:00Z", "--nmea", nmea,
                      "--out", tmp_path / "o3")
    _one_line_error(rc, err, "does not overlap the acceleration")
    rc, _, err = _run(capsys, "import", "--accel", csv, "--start", start, "--out", tmp_path / "o4")
    _one_line_error(rc, err, "--rate")
    rc, _, err = _run(capsys, "import", "--accel", csv, "--rate", "2000", "--start", "yesterday", "--out", tmp_path / "o5")
    _one_line_error(rc, err, "not an ISO 8601 time")
    for o in ("o1", "o2", "o3", "o4", "o5"):
        assert not (tmp_path / o).exists()  # nothing written for bad input


def test_import_without_nmea_has_no_speed(capsys, tmp_path, exported):
    csv, nmea, start, x = exported
    rc, out, err = _run(capsys, "import", "--accel", csv, "--rate", "2000", "--start", start, "--out", tmp_path / "imp")
    assert rc == 0, err
    a = analyse(Recording(tmp_path / "imp"))
    assert all("speed_unknown" in s.flags for s in a.sequences)
    assert any("no GPS receiver was recorded" in n for n in a.notes)


# ---- imports that cannot lie (issue 10 item 2) -------------------------------------------------

FS = 431.67  # a phone's accelerometer rate (another tool's recording)
HOLE_AFTER = 100_010  # rows before the 60-s hole


def _phone_csv(path, n=120_000, hole_after=HOLE_AFTER, hole_s=60.0, t0=1_718_346_600.0, relative=False):
    """A time column at FS with a hole of ``hole_s`` after row ``hole_after`` (0-based rows)."""
    rng = np.random.default_rng(7)
    x = np.array([float(f"{v:.6g}") for v in rng.normal(0.0, 0.3, n)])  # the values as written
    i = np.arange(n)
    t = i / FS + np.where(i > hole_after, hole_s, 0.0) + (0.0 if relative else t0)
    with open(path, "w") as f:
        f.write("time,az\n")
        for ti, xi in zip(t, x):
            f.write(f"{ti:.6f},{xi:.6g}\n")
    return t, x


@pytest.fixture(scope="module")
def phone(tmp_path_factory):
    p = tmp_path_factory.mktemp("phone") / "phone.csv"
    t, x = _phone_csv(p)
    return p, t, x


def test_a_hole_anywhere_in_the_time_column_is_refused(capsys, tmp_path, phone):
    p, t, x = phone
    rc, _, err = _run(capsys, "import", "--accel", p, "--time-column", "time", "--out", tmp_path / "s")
    _one_line_error(rc, err, f"jumps by 60.0023 s at line {HOLE_AFTER + 3}")
    assert "never interpolated" in err and "--gaps event" in err
    assert not (tmp_path / "s").exists()


def test_a_hole_carried_as_a_gap_event_of_its_exact_length(capsys, tmp_path, phone):
    p, t, x = phone
    rc, out, err = _run(capsys, "import", "--accel", p, "--time-column", "time", "--gaps", "event", "--out", tmp_path / "s")
    assert rc == 0, err
    rec = Recording(tmp_path / "s")
    assert float(rec.session["sample_rate_hz"]) == pytest.approx(FS, rel=1e-6)  # not 355 S/s: the hole is left out
    gaps = [e for e in rec.events if e.kind == "GAP"]
    assert len(gaps) == 1
    g = gaps[0]
    lost = round((t[HOLE_AFTER + 1] - t[HOLE_AFTER]) * FS) - 1
    step = float(f"{t[HOLE_AFTER + 1]:.6f}") - float(f"{t[HOLE_AFTER]:.6f}")  # as written in the file
    assert (g.sample_index, g.lost_samples) == (HOLE_AFTER + 1, lost) and f"jumps by {step:.6f} s" in g.message
    idx, y = load_channel(rec, "az")
    assert len(idx) == len(x) and np.array_equal(y, x.astype(np.float32))  # every row, nothing interpolated
    assert idx[HOLE_AFTER + 1] - idx[HOLE_AFTER] == lost + 1
    # The samples after the hole carry the time column's own time.
    blocks = [b for b in rec.blocks("az")]
    after = next(b for b in blocks if b.first_sample_index == HOLE_AFTER + 1 + lost)
    assert after.first_sample_time_ns == int(round(t[HOLE_AFTER + 1] * 1e6)) * 1000
    a = analyse(rec)
    assert sum("gap" in s.flags for s in a.sequences) >= 1 and a.sample_rate_hz == pytest.approx(FS, rel=1e-6)


def test_uneven_steps_are_refused_over_the_whole_file(capsys, tmp_path):
    p = tmp_path / "jitter.csv"
    _phone_csv(p, n=3000, hole_after=2500, hole_s=0.3 / FS)  # one step 1.3 × the others, far past row 1000
    rc, _, err = _run(capsys, "import", "--accel", p, "--time-column", "time", "--gaps", "event", "--out", tmp_path / "s")
    _one_line_error(rc, err, "not evenly spaced")
    assert "line 2503" in err


def test_the_session_starts_at_the_datas_first_sample_and_says_what_was_given(capsys, tmp_path, phone):
    p, t, x = phone
    rc, out, err = _run(capsys, "import", "--accel", p, "--time-column", "time", "--gaps", "event", "--out", tmp_path / "s",
                        "--route", "Düsseldorf Hbf – Köln Hbf", "--vehicle", "car", "--label", "phone drive",
                        "--sensor-model", "phone IMU", "--sensor-serial", "A1", "--sensitivity", "1.0", "--range", "78.4",
                        "--calibration-date", "2024-05-01")
    assert rc == 0, err
    rec = Recording(tmp_path / "s")
    s = rec.session
    assert (s["route"], s["vehicle"], s["label"]) == ("Düsseldorf Hbf – Köln Hbf", "car", "phone drive")
    assert rec.session["session_id"].startswith("20240614T063000Z-")  # the data's start, not today
    start = next(e for e in rec.events if e.kind == "START")
    assert start.time_ns == int(round(t[0] * 1e6)) * 1000
    ch = rec.channel_metadata("az")
    assert (ch["sensor_model"], ch["sensor_serial"], ch["sensitivity"], ch["calibration_date"], ch["range_ms2"]) == \
        ("phone IMU", "A1", "1.0", "2024-05-01", "78.4")
    assert rec.config["channels"][0]["range_ms2"] == 78.4


def test_without_options_the_chain_and_route_are_unknown_not_the_thesis_defaults(capsys, tmp_path, exported):
    csv, nmea, start, x = exported
    rc, out, err = _run(capsys, "import", "--accel", csv, "--rate", "2000", "--start", start, "--nmea", nmea, "--out", tmp_path / "s")
    assert rc == 0, err
    rec = Recording(tmp_path / "s")
    assert rec.session["route"] == "" and rec.session["vehicle"] == ""
    ch = rec.channel_metadata(rec.channels[0])
    assert ch["sensor_model"] == "" and float(ch["sensitivity"]) == 0.0 and ch["range_ms2"] == "unknown"
    assert float(ch["ac_coupling_hz"]) == 0.0 and float(ch["sensor_highpass_hz"]) == 0.0
    assert "assumed" in rec.parts[0].metadata[fmt.META_GPS]["receive_times"]  # the capture's clock was not measured
    a = analyse(rec)
    assert not any("clipping" in q.flags for q in a.sequences)  # no range stated: none to clip against
    assert any("assumed" in n for n in a.notes)


def test_the_chain_and_session_from_a_config(capsys, tmp_path, exported):
    csv, nmea, start, x = exported
    cfg = tmp_path / "chain.toml"
    cfg.write_text('[session]\nroute = "Ruse – Giurgiu"\nvehicle = "series 21-76 car 5"\n'
                   '[[channels]]\nname = "floor"\nsensor_model = "B&K 4514"\nsensor_serial = "3012"\n'
                   'sensitivity_mv_per_ms2 = 10.21\nrange_ms2 = 400.0\n')
    rc, out, err = _run(capsys, "import", "--accel", csv, "--rate", "2000", "--start", start, "--config", cfg,
                        "--sensor-serial", "3013", "--out", tmp_path / "s")
    assert rc == 0, err
    rec = Recording(tmp_path / "s")
    assert rec.session["route"] == "Ruse – Giurgiu"
    ch = rec.channel_metadata(rec.channels[0])  # matched by position: the CSV's one column
    assert (ch["sensor_model"], ch["sensor_serial"], float(ch["sensitivity"])) == ("B&K 4514", "3013", 10.21)
    assert rec.config["channels"][0]["range_ms2"] == 400.0


def test_each_channel_position_axis_and_polarity_recorded_with_its_chain(capsys, tmp_path):
    # Two sensors (mid-carbody and above the front bogie, the second mounted upside down): the
    # placement given per channel lands in the channel's recorded chain, where the modal
    # analysis reads it; a flag naming no imported channel, or a bad value, is one line, exit 2.
    rng = np.random.default_rng(5)
    csv = tmp_path / "two.csv"
    with open(csv, "w") as f:
        f.write("mid,front\n")
        np.savetxt(f, rng.standard_normal((4000, 2)) * 0.1, fmt="%.6g", delimiter=",")
    common = ["import", "--accel", csv, "--rate", "400", "--start", "2024-06-14T06:30:00Z"]
    rc, out, err = _run(capsys, *common, "--position", "mid=0", "--position", "front=9.5", "--axis", "front=Z",
                        "--polarity", "front=-1", "--out", tmp_path / "s")
    assert rc == 0, err
    rec = Recording(tmp_path / "s")
    mid, front = (rec.channel_chain(c) for c in ("mid", "front"))
    assert (mid.position_m, mid.axis, mid.polarity) == (0.0, "z", 1)
    assert (front.position_m, front.axis, front.polarity) == (9.5, "z", -1)
    assert [c["position_m"] for c in rec.config["channels"]] == [0.0, 9.5]
    for bad, says in ((["--position", "rear=-9.5"], "no imported channel 'rear'"),
                      (["--polarity", "front=2"], "+1 or -1"),
                      (["--axis", "front=up"], "z (vertical)"),
                      (["--position", "front"], "NAME=VALUE")):
        rc, out, err = _run(capsys, *common, *bad, "--out", tmp_path / f"bad{len(says)}")
        assert rc == 2 and says in err and err.strip().count("\n") == 0, err
        assert not (tmp_path / f"bad{len(says)}").exists()


def test_carbodys_own_csv_export_imports_as_it_is(capsys, tmp_path, short_run, exported):
    """issue 21: the export did not import back (`line 2 is not numeric`: the empty flags). Now the
    header is recognised; the samples come back exactly and the analysis gives the same numbers."""
    _, nmea, _, x = exported
    csv = tmp_path / "export.csv"
    rc, out, err = _run(capsys, "export", short_run, "--format", "csv", "--out", csv)
    assert rc == 0, err
    rc, out, err = _run(capsys, "import", "--accel", csv, "--nmea", nmea, "--out", tmp_path / "imp")
    assert rc == 0, err
    direct, rec = Recording(short_run), Recording(tmp_path / "imp")
    assert rec.channels == direct.channels and float(rec.session["sample_rate_hz"]) == 2000.0
    idx, y = load_channel(rec, rec.channels[0])
    assert np.array_equal(y, x) and idx.tolist() == list(range(len(x)))
    a, b = analyse(direct), analyse(rec)
    assert [s.rms_ms2 for s in b.sequences] == pytest.approx([s.rms_ms2 for s in a.sequences], rel=1e-9)
    assert [s.start_utc for s in b.sequences] == [s.start_utc for s in a.sequences]
    # without the capture: the same samples, no speed, and it says why the speed column is not taken
    rc, out, err = _run(capsys, "import", "--accel", csv, "--out", tmp_path / "imp2")
    assert rc == 0 and "speed_kmh column is not imported" in err
    assert np.array_equal(load_channel(Recording(tmp_path / "imp2"), rec.channels[0])[1], x)
