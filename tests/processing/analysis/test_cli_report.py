"""`carbody analyse` tables and JSON, several sessions at once, `carbody report` in a browser."""

import json
import re
import shutil
import subprocess
import tempfile

import pytest

from processing.analysis.session import AnalysisConfig
from processing.analysis.batch import analyse_many
from processing.cli import main


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_analyse_json_has_every_field(capsys, model_run):
    rc, out, err = _run(capsys, "analyse", model_run, "--json")
    assert rc == 0, err
    doc = json.loads(out)
    assert doc["schema_version"] == 1 and doc["errors"] == [] and len(doc["analyses"]) == 1
    a = doc["analyses"][0]
    seq = a["sequences"][10]
    for key in ("start_utc", "duration_s", "speed_kmh", "speed_min_kmh", "speed_max_kmh", "rms_ms2", "rms_band_ms2",
                "rms_wb_ms2", "peak_ms2", "crest_factor", "bounce_hz", "bounce_psd", "bounce_amplitude_ms2", "bounce_damping",
                "bounce_prominence_db", "bending_hz", "bending_damping", "dominant", "cc_z_max", "a_zp_ms2", "sperling_wz", "flags"):
        assert key in seq, key
    b = a["bins"][0]
    for key in ("speed_kmh", "sequences", "rms_ms2", "rms_q1_ms2", "rms_q3_ms2", "bounce_hz", "bending_hz", "bounce_hz_spread",
                "dominant", "rms_wb_ms2", "excluded", "psd"):
        assert key in b, key
    assert len(b["psd"]) == len(a["frequencies_hz"]) == len(a["bin_amplitude_ms2"][0])
    assert a["chain"]["applied"] is False and a["comfort_zones"][0]["n_mvz"] > 0
    assert a["quality"]["gps_speed_coverage"] > 0.9


def test_analyse_writes_tables_with_custom_bins(capsys, tmp_path, model_run):
    import pyarrow.parquet as pq

    rc, out, err = _run(capsys, "analyse", model_run, "--out", tmp_path / "t", "--bin-edges", "0,50,100,200")
    assert rc == 0, err
    seq = pq.read_table(tmp_path / "t" / "sequences.parquet").to_pylist()
    bins = pq.read_table(tmp_path / "t" / "bins.parquet").to_pylist()
    assert [(b["speed_min_kmh"], b["speed_max_kmh"]) for b in bins] == [(0, 50), (50, 100), (100, 200)]
    used = [s for s in seq if not s["flags"] and s["speed_kmh"] is not None]
    assert sum(b["sequences"] for b in bins) == len(used)
    csv_lines = (tmp_path / "t" / "sequences.csv").read_text().splitlines()
    assert len(csv_lines) == len(seq) + 1 and csv_lines[0].startswith("session_id,label,channel,index")
    assert (tmp_path / "t" / "comfort_zones.parquet").exists() and (tmp_path / "t" / "bins.csv").exists()


def test_several_sessions_one_bad(capsys, tmp_path, model_run, short_run):
    rc, out, err = _run(capsys, "analyse", short_run, tmp_path / "nope", model_run, "--jobs", "2")
    assert rc == 2
    assert out.count("sequences of 20 s") == 2  # the good ones are done
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "1 of 3 recordings could not be analysed" in lines[0] and "no such file" in lines[0]


def test_parallel_batch_equals_one_by_one(model_run, short_run):
    cfg = AnalysisConfig()
    par = analyse_many([model_run, short_run], cfg, jobs=2, progress=False)
    seq = analyse_many([model_run], cfg, progress=False) + analyse_many([short_run], cfg, progress=False)
    for (p1, a, e1), (p2, b, e2) in zip(par, seq):
        assert p1 == p2 and e1 is None and e2 is None
        assert [s.rms_ms2 for s in a.sequences] == [s.rms_ms2 for s in b.sequences]
        assert [x.bending_hz for x in a.bins] == [x.bending_hz for x in b.bins]


@pytest.fixture(scope="module")
def report(tmp_path_factory, model_run, short_run):
    out = tmp_path_factory.mktemp("report") / "r"
    rc = main(["report", str(model_run), str(short_run), "--out", str(out), "--chain-correction", "--ac-coupling-hz", "0.5"])
    assert rc == 0
    return out


def test_report_is_self_contained(report):
    page = (report / "report.html").read_text()
    imgs = re.findall(r'<img [^>]*src="([^"]*)"', page)
    assert len(imgs) == 7 and all(i.startswith("data:image/png;base64,") for i in imgs)
    assert not re.search(r'(src|href)="(?!data:)', page)  # no external resource
    for key in ("map", "run", "rms-vs-speed", "spectra", "peaks-vs-speed", "modal-spectrum", "comfort-vs-speed"):
        assert (report / f"fig-{key}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for text in ("Measurement chain", "Data quality", "Per speed bin", "correction <b>applied</b>", "configured",
                 "model: parameter set series_21_76"):
        assert text in page, text


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install chromium)")
def test_report_opens_in_headless_chromium(report):
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--virtual-time-budget=5000"]
    url = (report / "report.html").resolve().as_uri()
    with tempfile.TemporaryDirectory() as prof:
        dom = subprocess.run([CHROMIUM, *flags, f"--user-data-dir={prof}", "--dump-dom", url],
                             capture_output=True, text=True, timeout=120)
    n_images = len(re.findall(r"<img ", (report / "report.html").read_text()))
    assert n_images >= 7 and f'data-images="ok {n_images}"' in dom.stdout, dom.stderr[-2000:]
    shot = report / "screenshot.png"
    with tempfile.TemporaryDirectory() as prof:
        subprocess.run([CHROMIUM, *flags, f"--user-data-dir={prof}", f"--screenshot={shot}", "--window-size=1400,3000", url],
                       capture_output=True, timeout=120)
    assert shot.stat().st_size > 100_000  # figures drawn, not a blank page
