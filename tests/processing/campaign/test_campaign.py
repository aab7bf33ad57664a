"""carbody campaign (processing/campaign/run.py): the dataset equals each session's own analysis,
the cache analyses only what is new, a local cluster and an external scheduler/worker pair give
the same dataset, bad input is one line each."""

from __future__ import annotations

import json
import math
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pytest.importorskip("distributed")
import pyarrow.parquet as pq

from gps.route import BUCHAREST_CONSTANTA, Route
from processing.cli import main

def _campaign(capsys, *args) -> tuple[int, dict]:
    code, summary, _ = _campaign_err(capsys, *args)
    return code, summary


def _campaign_err(capsys, *args) -> tuple[int, dict, str]:
    """(exit status, the --json summary or {}, stderr) of one ``carbody campaign``."""
    code = main(["campaign", *map(str, args), "--json", "--jobs", "1"])
    captured = capsys.readouterr()
    text = captured.out
    return code, json.loads(text) if text.strip().startswith("{") else {}, captured.err


def _analyse_json(capsys, path) -> dict:
    assert main(["analyse", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)["analyses"][0]


def _close(a, b, rel=1e-9) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            return a is None and b is None
        return math.isclose(a, b, rel_tol=rel, abs_tol=1e-300)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b))
    return a == b


def _rows(folder: Path, table: str) -> list[dict]:
    t = pq.read_table(folder / table)
    rows = t.to_pylist()
    for r in rows:
        r["session_id"] = str(r["session_id"])
    return sorted(rows, key=lambda r: (r["session_id"], r.get("index", 0), r.get("speed_min_kmh", 0), r.get("name", "")))


def test_three_sessions_equal_their_own_analysis_then_only_the_fourth(sessions, tmp_path, capsys):
    out = tmp_path / "camp"
    paths = [sessions[i][0] for i in range(3)]
    code, summary = _campaign(capsys, *paths, "--out", out)
    assert code == 0, summary
    assert summary["schema_version"] == 2 and summary["failed"] == [] and summary["cached"] == []
    assert len(summary["analysed"]) == 3
    seq = pq.read_table(out / "sequences")
    assert "session_id" in seq.column_names
    by_path = {s["path"]: s for s in summary["sessions"]}
    for i in range(3):
        path, direction = sessions[i]
        own = _analyse_json(capsys, path)
        sid = own["session"]["session_id"]
        s = by_path[str(path)]
        assert s["session_id"] == sid and s["direction"] == direction, s
        ds_rows = [r for r in seq.to_pylist() if str(r["session_id"]) == sid]
        ds_rows.sort(key=lambda r: r["index"])
        assert len(ds_rows) == len(own["sequences"]) >= 3
        for mine, theirs in zip(ds_rows, own["sequences"]):
            assert set(theirs) <= set(mine)
            for k, v in theirs.items():
                assert _close(mine[k], v), (sid, mine["index"], k, mine[k], v)
            assert mine["direction"] == direction
        # the bins of each session equal its own too (same fields)
        bins = sorted((r for r in pq.read_table(out / "bins").to_pylist() if str(r["session_id"]) == sid),
                      key=lambda r: r["speed_min_kmh"])
        assert len(bins) == len(own["bins"])
        for mine, theirs in zip(bins, own["bins"]):
            for k, v in theirs.items():
                if k != "psd":
                    assert _close(mine[k], v), (k, mine[k], v)
        # the session's modes (when this carbody's analysis identifies them) equal its own
        modes = sorted((r for r in pq.read_table(out / "modes").to_pylist() if str(r["session_id"]) == sid),
                       key=lambda r: r["band_hz"][0])
        assert len(modes) == len(own.get("modes", []))
        for mine, theirs in zip(modes, sorted(own.get("modes", []), key=lambda m: m["band_hz"][0])):
            for k, v in theirs.items():
                assert _close(mine[k], v), (k, mine[k], v)
    # km along the route: outbound grows from the first station, the return run starts at the far end
    ses = {s["session_id"]: s for s in summary["sessions"]}
    for s in ses.values():
        if s["direction"] == "outbound":
            assert s["km_start"] < 0.05 and s["km_end"] > s["km_start"] + 0.2
        else:
            assert s["km_start"] > summary["route"]["length_km"] - 0.05 and s["km_end"] < s["km_start"] - 0.2
    cmp = pq.read_table(out / "compare_bins.parquet").to_pylist()
    all_bins = pq.read_table(out / "bins").to_pylist()
    # (a short run leaving a station may have no clean sequence for a bin: only directions with bins)
    assert {r["direction"] for r in cmp} == {"all"} | {b["direction"] for b in all_bins} >= {"all", "outbound"}
    # the comparison is the median and spread over the sessions' own bin values
    for r in cmp:
        own_vals = [b["rms_ms2"] for b in all_bins if b["speed_min_kmh"] == r["speed_min_kmh"]
                    and r["direction"] in ("all", b["direction"])]
        assert r["sessions"] == len(own_vals)
        assert math.isclose(r["rms_ms2"], float(np.median(own_vals)), rel_tol=1e-12)
        if len(own_vals) > 1:
            assert math.isclose(r["rms_ms2_spread"], float(np.std(own_vals, ddof=1)), rel_tol=1e-9)
    # pooled identification over the campaign, per direction: each direction's sessions' modal sequences
    modes_rows = pq.read_table(out / "modes").to_pylist()
    for m in summary["pooled_modes"]:
        assert m["direction"] in ("outbound", "return") and m["name"] in ("bounce", "bending")
        assert "long segments where" not in m["method"] and f"{m['direction']} session" in m["method"]
        assert m["sessions"] == sum(1 for s in summary["sessions"] if s["direction"] == m["direction"])
        assert m["sequences"] == sum(r["sequences"] for r in modes_rows if r["name"] == m["name"]
                                     and r["direction"] == m["direction"])
        if m["identified"] and m["name"] == "bounce" and m["frequency_ci"]:
            lo, hi = m["frequency_ci"]
            assert lo <= m["frequency_hz"] <= hi and 1.5 < m["frequency_hz"] < 2.0
    assert {m["direction"] for m in summary["pooled_modes"]} == {"outbound", "return"}
    # the campaign page
    assert main(["report", "--campaign", str(out), "--out", str(tmp_path / "page")]) == 0
    page = (tmp_path / "page" / "report.html").read_text(encoding="utf-8")
    assert all(s["session_id"] in page for s in summary["sessions"]) and "return" in page
    capsys.readouterr()
    assert main(["report", "--campaign", str(tmp_path), "--out", str(tmp_path / "page2")]) == 2
    assert "not a campaign folder" in capsys.readouterr().err

    # a fourth session: only it is analysed
    before = {t: _rows(out, t) for t in ("sequences", "bins", "comfort_zones")}
    code, again = _campaign(capsys, *paths, sessions[3][0], "--out", out)
    assert code == 0
    fourth = _analyse_json(capsys, sessions[3][0])["session"]["session_id"]
    assert again["analysed"] == [fourth]
    assert sorted(again["cached"]) == sorted(summary["analysed"])
    after = {t: [r for r in _rows(out, t) if r["session_id"] != fourth] for t in before}
    for t in before:
        assert len(after[t]) == len(before[t])
        for x, y in zip(before[t], after[t]):
            assert all(_close(x[k], y[k]) for k in x), t
    # pandas reads each dataset as one table (last: the checks above need no pandas)
    pd = pytest.importorskip("pandas")
    assert len(pd.read_parquet(out / "sequences")) == pq.read_table(out / "sequences").num_rows == len(_rows(out, "sequences"))


def test_external_scheduler_gives_the_same_dataset_and_names_a_path_its_worker_cannot_see(sessions, tmp_path, capsys,
                                                                                          dask_procs):
    """The same dataset through a `dask scheduler` + `dask worker` pair; a session the worker cannot
    see (its folder hidden in the worker's own mount namespace) is reported as that, not as a
    missing file, and the others are analysed."""
    paths = [sessions[i][0] for i in range(3)]
    local = tmp_path / "local"
    assert _campaign(capsys, *paths, "--out", local)[0] == 0
    hidden = None
    if dask_procs.can_hide_a_folder(tmp_path):
        hidden = tmp_path / "only-here"
        shutil.copytree(sessions[3][0], hidden / "run3")
    port = dask_procs.free_port()
    procs = []
    try:
        procs.append(dask_procs.start_scheduler(port))
        procs.append(dask_procs.start_worker(port, hide=hidden))
        remote = tmp_path / "remote"
        extra = [hidden / "run3"] if hidden else []
        code, summary, err = _campaign_err(capsys, *paths, *extra, "--out", remote, "--scheduler", f"tcp://127.0.0.1:{port}")
    finally:
        dask_procs.stop(procs)
    assert summary["executor"]["kind"] == "scheduler" and len(summary["analysed"]) == 3, summary
    if hidden is not None:
        assert code == 1
        (f,) = summary["failed"]
        assert f["path"] == str(hidden / "run3")
        assert "not readable where the task ran" in f["reason"] and "same absolute path" in f["reason"], f
        assert "No such file" not in f["reason"]
        lines = [ln for ln in err.splitlines() if str(hidden) in ln]
        assert len(lines) == 1 and "not readable where the task ran" in lines[0], err
    else:
        assert code == 0
    for table in ("sequences", "bins", "modes", "comfort_zones"):
        a, b = _rows(local, table), _rows(remote, table)
        assert len(a) == len(b), table
        for x, y in zip(a, b):
            assert x.keys() == y.keys()
            for k in x:
                assert _close(x[k], y[k]), (table, k, x[k], y[k])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bad_input_one_line_each(sessions, tmp_path, capsys):
    good = sessions[0][0]
    # an unreachable scheduler: one line, exit 2, quickly
    port = _free_port()
    t0 = time.monotonic()
    code = main(["campaign", str(good), "--out", str(tmp_path / "c0"), "--scheduler", f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "unreachable" in err[0], err
    assert time.monotonic() - t0 < 30
    # a folder with no sessions: one line, exit 2
    empty = tmp_path / "empty"
    empty.mkdir()
    code = main(["campaign", str(empty), "--out", str(tmp_path / "c1")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and any("no session" in e for e in err) and all(e.startswith("carbody: ") for e in err)
    # a non-campaign folder that is not empty is refused
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main(["campaign", str(good), "--out", str(other)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "mine"
    # garbage in a part folder: failed, the campaign completes
    tree = tmp_path / "tree"
    damaged = tree / "damaged"
    damaged.mkdir(parents=True)
    (damaged / "part-0000.mcap").write_bytes(b"not an mcap file at all")
    out = tmp_path / "c2"
    code = main(["campaign", str(tree), str(good), "--out", str(out), "--json", "--jobs", "1"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 1 and len(summary["sessions"]) == 1
    failed = {Path(f["path"]).name: f["reason"] for f in summary["failed"]}
    assert "damaged" in failed and "not an MCAP file" in failed["damaged"]
    assert (out / "campaign.json").exists()


def _cut(part: Path, fraction: float) -> None:
    data = part.read_bytes()
    part.write_bytes(data[: int(len(data) * fraction)])


def test_copies_partial_copies_and_damaged_sessions(sessions, tmp_path, capsys):
    """An identical copy is listed once; a partial copy of a session in another folder (same id,
    a part cut short) is reported once and the intact one analysed from its cache (which
    survives); a damaged session with an id of its own is analysed as read and flagged."""
    good = sessions[0][0]
    tree = tmp_path / "tree"
    shutil.copytree(good, tree / "a" / "run0")
    out = tmp_path / "camp"
    code, first = _campaign(capsys, tree / "a" / "run0", "--out", out)
    assert code == 0 and len(first["analysed"]) == 1
    key = first["sessions"][0]["cache_key"]
    shutil.copytree(good, tree / "b" / "run0-copy")
    twin = tree / "twin"  # a partial copy: the same session id, its part cut short
    shutil.copytree(good, twin)
    _cut(sorted(twin.glob("part-*.mcap"))[0], 0.5)
    cut = tree / "cut"  # a session copied short from a field laptop, with no intact copy here
    shutil.copytree(sessions[1][0], cut)
    _cut(sorted(cut.glob("part-*.mcap"))[-1], 0.6)
    code, summary, err = _campaign_err(capsys, tree, "--out", out)
    assert code == 0, summary
    by_path = {s["path"]: s for s in summary["sessions"]}
    assert set(by_path) == {str(tree / "a" / "run0"), str(cut)}
    assert by_path[str(tree / "a" / "run0")]["status"] == "cached" and (out / ".cache" / f"{key}.json").exists()
    assert summary["failed"] == []
    dup = {Path(d["path"]).name: d for d in summary["duplicates"]}
    assert set(dup) == {"run0-copy", "twin"}
    assert dup["run0-copy"]["kind"] == "identical" and dup["twin"]["kind"] == "partial_copy"
    assert dup["twin"]["same_as"] == str(tree / "a" / "run0") and "cut short" in dup["twin"]["reason"]
    twin_lines = [ln for ln in err.splitlines() if str(twin) in ln]
    assert len(twin_lines) == 1 and "partial copy" in twin_lines[0] and "intact one analysed" in twin_lines[0], err
    # the damaged one: flagged in campaign.json, sessions.parquet and one warning line
    s = by_path[str(cut)]
    assert s["damaged"] is True and "cut short or not closed" in s["damage"] and s["exit_status"] == "unknown (not closed)"
    (d,) = summary["damaged"]
    assert d["path"] == str(cut) and d["cut_parts"] == [sorted(cut.glob("part-*.mcap"))[-1].name]
    assert sum(str(cut) in ln and "damaged" in ln for ln in err.splitlines()) == 1
    intact = by_path[str(tree / "a" / "run0")]
    assert intact["damaged"] is False and intact["damage"] is None and intact["exit_status"] == "success"
    table = {r["path"]: r for r in pq.read_table(out / "sessions.parquet").to_pylist()}
    assert table[str(cut)]["damaged"] is True and table[str(tree / "a" / "run0")]["damaged"] is False


def test_route_km_direction_and_mode_drift_arithmetic():
    from processing.campaign.run import mode_drift, route_km, travel_direction

    st = BUCHAREST_CONSTANTA
    route = Route()
    # points on the route at known distances: their km is that distance; the far end is the length
    d = [0.0, 10_000.0, 100_000.0, route.length_m]
    lat, lon, _ = route.position(d)
    km, off = route_km(lat, lon)
    assert [round(v, 3) for v in km] == [round(v / 1000, 3) for v in d]
    assert max(off) < 0.01
    assert travel_direction(km, off, 5.0) == "outbound"
    assert travel_direction(km[::-1], off, 5.0) == "return"
    assert travel_direction(np.array([12.0, 12.05]), np.array([0.0, 0.0]), 5.0) == "unknown"
    far_km, far_off = route_km([st[0].lat + 0.5, st[-1].lat + 0.5], [st[0].lon, st[-1].lon])  # ~55 km north
    assert min(far_off) > 50 and travel_direction(far_km, far_off, 5.0) == "off_route"
    # drift: 8.40, 8.41, 8.42 Hz on three days is +0.01 Hz/day, exactly
    rows = [{"name": "bending", "session_id": f"s{i}", "date": f"2024-06-{14 + i}", "start_utc": f"2024-06-{14 + i}T06:30:00Z",
             "direction": "outbound", "frequency_hz": 8.40 + 0.01 * i, "identified": True} for i in range(3)]
    table, drift = mode_drift(rows)
    assert [r["session_id"] for r in table] == ["s0", "s1", "s2"]
    assert math.isclose(drift["bending"]["hz_per_day"], 0.01, rel_tol=1e-9)
    assert drift["bending"]["hz_per_day_se"] < 1e-9
    assert math.isclose(drift["bending"]["frequency_hz_mean"], 8.41, rel_tol=1e-12)
