"""carbody export: CSV and MATLAB files with time, speed and flags, checked against the recording
and the analysis's own speed; an existing output refused unless --force."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import scipy.io

from gps.simulated import Tunnel
from logger.reader import Recording, load_channel
from processing.cli import main
from processing.speed import recording_speed


@pytest.fixture(scope="module")
def session(tmp_path_factory, record_fast, simulated_config):
    out = tmp_path_factory.mktemp("export") / "s"
    cfg = simulated_config(simulation={"waveform": "two-resonance"})
    record_fast(out, 30.0, cfg, gps_faults=(Tunnel(start_s=10.0, length_s=8.0),))
    return out


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr()


def test_csv_holds_every_sample_with_its_utc_speed_and_flags(session, tmp_path, capsys):
    out = tmp_path / "s.csv"
    rc, cap = _run(capsys, "export", session, "--format", "csv", "--out", out)
    assert rc == 0 and f"to {out}" in cap.out, cap.err
    rec = Recording(session)
    idx, x = load_channel(rec, rec.channels[0])
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(idx) == 60_000
    assert [int(r["sample_index"]) for r in rows[:3]] == [0, 1, 2]
    col = f"{rec.channels[0]}_ms2"
    assert np.allclose([float(r[col]) for r in rows], x, rtol=1e-6, atol=1e-7)
    track, mapping = recording_speed(rec)
    t_host = np.array([int(r["utc_s"].replace(".", "")) for r in rows]) + mapping.offset_ns
    want = track.at(t_host) * 3.6
    got = np.array([float(r["speed_kmh"]) if r["speed_kmh"] else np.nan for r in rows])
    assert np.array_equal(np.isnan(got), np.isnan(want)) and np.allclose(got[~np.isnan(got)], want[~np.isnan(want)], atol=1e-3)
    unknown = np.array(["speed_unknown" in r["flags"] for r in rows])
    assert np.array_equal(unknown, np.isnan(want)) and 0.1 < unknown.mean() < 0.5  # the tunnel, in time


def test_mat_window_and_one_channel(session, tmp_path, capsys):
    rec = Recording(session)
    first = next(rec.blocks(rec.channels[0]))
    _, mapping = recording_speed(rec)
    import datetime as dt

    t0 = (first.first_sample_time_ns - mapping.offset_ns) / 1e9
    iso = lambda s: dt.datetime.fromtimestamp(s, dt.timezone.utc).isoformat().replace("+00:00", "Z")  # noqa: E731
    out = tmp_path / "w.mat"
    rc, cap = _run(capsys, "export", session, "--format", "mat", "--channel", rec.channels[0], "--start", iso(t0 + 5),
                   "--end", iso(t0 + 7), "--out", out)
    assert rc == 0, cap.err
    m = scipy.io.loadmat(out)
    assert m["accel_ms2"].shape == (4000, 1) and m["utc_s"].size == 4000
    assert m["utc_s"].ravel()[0] == pytest.approx(t0 + 5, abs=1e-3) and np.all(np.diff(m["utc_s"].ravel()) > 0)
    assert m["sample_rate_hz"].item() == 2000.0 and str(m["time_base"][0]) == "GPS UTC"
    assert [str(n[0]) for n in m["flag_names"].ravel()] == ["speed_unknown", "after_gap", "clipping", "settling"]
    _, x = load_channel(rec, rec.channels[0])
    assert np.array_equal(m["accel_ms2"].ravel(), x[10_000:14_000])


def test_export_never_destroys_a_file(session, tmp_path, capsys):
    out = tmp_path / "s.csv"
    out.write_text("my notes")
    rc, cap = _run(capsys, "export", session, "--format", "csv", "--out", out)
    assert rc == 2 and "already exists; use --force" in cap.err and out.read_text() == "my notes"
    rc, cap = _run(capsys, "export", session, "--format", "mat", "--out", tmp_path / "x.csv")
    assert rc == 2 and "named *.mat" in cap.err
    rc, cap = _run(capsys, "export", session, "--format", "csv", "--out", session / "x.csv", "--force")
    assert rc == 2 and "a session is never written to" in cap.err and not (session / "x.csv").exists()
    rc, cap = _run(capsys, "export", session, "--format", "csv", "--start", "2001-01-01T00:00:00Z", "--end", "2001-01-01T00:01:00Z",
                   "--out", tmp_path / "empty.csv")
    assert rc == 2 and "no sample between" in cap.err and not (tmp_path / "empty.csv").exists()
    rc, cap = _run(capsys, "export", session, "--format", "csv", "--out", out, "--force")
    assert rc == 0 and out.read_text().startswith("utc_s,sample_index,")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.csv"]  # no temporary left


# ---- issue 21, item 4: an export that round-trips, at library speed ---------------------------
def test_flags_are_always_text_for_pandas(session, tmp_path, capsys):
    import warnings

    pd = pytest.importorskip("pandas")
    out = tmp_path / "s.csv"
    assert _run(capsys, "export", session, "--format", "csv", "--out", out)[0] == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a DtypeWarning (mixed types) fails the test
        df = pd.read_csv(out)
    assert df["flags"].isna().sum() == 0 and all(isinstance(v, str) for v in df["flags"])
    counts = df["flags"].value_counts()
    assert counts["none"] > 10_000 and counts["speed_unknown"] > 10_000  # clean samples and the tunnel's
    assert df["speed_kmh"].dtype == np.float64 and df["speed_kmh"].isna().sum() == counts["speed_unknown"]


@pytest.mark.parametrize("engine", ["pyarrow", "numpy"])
def test_both_csv_engines_give_the_recorded_samples_exactly(session, tmp_path, engine):
    if engine == "pyarrow":
        pytest.importorskip("pyarrow")
    from pathlib import Path

    from processing.export import ExportOptions, export

    out = tmp_path / f"{engine}.csv"
    n, _ = export(ExportOptions(session=Path(session), out=out, progress=False, csv_engine=engine))
    rec = Recording(session)
    idx, x = load_channel(rec, rec.channels[0])
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["utc_s", "sample_index", f"{rec.channels[0]}_ms2", "speed_kmh", "flags"] and len(rows) - 1 == n == len(x)
    got = np.array([float(r[2]) for r in rows[1:]], dtype=np.float64).astype(np.float32)
    assert np.array_equal(got, x)  # the same float32 values, not just close
    assert [int(r[1]) for r in rows[1:]] == idx.tolist()
    track, mapping = recording_speed(rec)
    utc = np.array([int(r[0].replace(".", "")) for r in rows[1:]])
    assert all(len(r[0].split(".")[1]) == 9 for r in rows[1:50])
    assert np.all(np.diff(utc) == 500_000)  # exact to the ns at 2 kS/s
    want = track.at(utc + mapping.offset_ns) * 3.6
    speeds = [r[3] for r in rows[1:]]
    assert [s == "" for s in speeds] == np.isnan(want).tolist()
    assert all(len(s.split(".")[1]) == 3 for s in speeds if s)  # three decimals, as %.3f
    got_v = np.array([float(s) for s in speeds if s])
    assert np.all(np.abs(got_v - want[~np.isnan(want)]) <= 0.0005 + 1e-9)  # rounded to the nearest 0.001


def test_the_numpy_formatter_against_python_formatting():
    from processing.export import FLAG_NAMES, format_csv_rows

    rng = np.random.default_rng(3)
    n = 5000
    mags = 10.0 ** rng.integers(-9, 10, n)
    x = (rng.standard_normal((n, 2)) * mags[:, None]).astype(np.float32)
    x[:8, 0] = [0.0, -0.0, 1.0, -1.0, 1e-5, 9.999999e-6, 123456789.0, np.float32(0.1)]
    x[:3, 1] = [np.nan, np.inf, -np.inf]
    utc = rng.integers(0, 4_000_000_000 * 10**9, n)
    idx = rng.integers(-5, 10**12, n)
    speed = rng.uniform(0, 400, n)
    speed[::7] = np.nan
    flags = rng.integers(0, 16, n).astype(np.uint8)
    lines = format_csv_rows(utc, idx, x, speed, flags).decode().splitlines()
    assert len(lines) == n
    for i, line in enumerate(lines):
        f = line.split(",")
        assert f[0] == f"{utc[i] // 10**9}.{utc[i] % 10**9:09d}" and f[1] == str(idx[i])
        for j in range(2):
            v = np.float32(float(f[2 + j]))
            assert (v == x[i, j] or (np.isnan(v) and np.isnan(x[i, j]))) and len(f[2 + j].replace("-", "")) <= 15, f[2 + j]
        if np.isnan(speed[i]):
            assert f[4] == ""
        else:  # %.3f, up to a tie lost in speed * 1000's rounding
            assert len(f[4].split(".")[1]) == 3 and abs(float(f[4]) - speed[i]) <= 0.0005 + 1e-9
        assert f[5] == (";".join(nm for b, nm in enumerate(FLAG_NAMES) if flags[i] >> b & 1) or "none")


def test_mat_vectors_are_all_columns(session, tmp_path, capsys):
    out = tmp_path / "all.mat"
    assert _run(capsys, "export", session, "--format", "mat", "--out", out)[0] == 0
    m = scipy.io.loadmat(out)
    n = 60_000
    for name in ("utc_s", "sample_index", "speed_kmh", "flags"):
        assert m[name].shape == (n, 1), name
    assert m["accel_ms2"].shape == (n, 1) and m["flags"].dtype == np.uint8
    assert m["flag_names"].shape == (4, 1) and m["channels"].shape == (1, 1)
