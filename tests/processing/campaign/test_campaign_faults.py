"""carbody campaign when things go wrong or mislead (issue 23 item 8, issue 22 item 7): the local
cluster listens on loopback only; a lost scheduler is one line; switching a setting back takes
the old cache entries; modes that differ by direction of travel are not a drift."""

from __future__ import annotations

import ipaddress
import json
import re
import threading
import time

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")

from processing.cli import main


def _campaign(capsys, *args, jobs="1") -> tuple[int, dict, str]:
    code = main(["campaign", *map(str, args), "--json", "--jobs", jobs])
    captured = capsys.readouterr()
    return code, json.loads(captured.out) if captured.out.strip().startswith("{") else {}, captured.err


def _listening() -> set[tuple[int, str, int]]:
    me = psutil.Process()
    out = set()
    for p in [me, *me.children(recursive=True)]:
        try:
            for c in p.net_connections(kind="inet"):
                if c.status == psutil.CONN_LISTEN:
                    out.add((p.pid, c.laddr.ip, c.laddr.port))
        except psutil.Error:
            continue
    return out


def test_local_cluster_listens_on_loopback_only_and_the_dashboard_only_on_request(sessions, tmp_path, capsys):
    from processing.campaign.run import CampaignOptions, _client, _QuietDistributed

    before = _listening()
    with _QuietDistributed():  # as run_tasks runs it
        client, cluster = _client(CampaignOptions(jobs=1), 1)
        try:
            new = _listening() - before
            hosts = {ip for _, ip, _ in new}
            # the scheduler, its HTTP server, the worker and its nanny: every one on loopback
            assert len(new) >= 3, new
            assert all(ipaddress.ip_address(ip).is_loopback for ip in hosts), new
        finally:
            client.close()
            cluster.close()
    capsys.readouterr()
    # a dashboard is asked for explicitly, and refused in one line when it cannot be given
    good = sessions[0][0]
    for args, words in ((["--dashboard", "8787"], "expected HOST:PORT"),
                        (["--dashboard", "127.0.0.1:8787", "--scheduler", "tcp://127.0.0.1:1"], "local cluster's")):
        code = main(["campaign", str(good), "--out", str(tmp_path / "c"), *args])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and words in err[0], err
        assert not (tmp_path / "c").exists()  # refused before any work
    try:
        import bokeh  # noqa: F401
    except ImportError:
        code = main(["campaign", str(good), "--out", str(tmp_path / "c"), "--dashboard", "127.0.0.1:0"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and "needs bokeh" in err[0], err
    else:
        before = _listening()
        with _QuietDistributed():
            client, cluster = _client(CampaignOptions(jobs=1, dashboard="127.0.0.1:0"), 1)
            try:
                assert client.dashboard_link.startswith("http://127.0.0.1:")
                new = _listening() - before
                assert all(ipaddress.ip_address(ip).is_loopback for _, ip, _ in new), new
            finally:
                client.close()
                cluster.close()


def test_a_lost_scheduler_is_one_line_and_the_finished_sessions_are_kept(sessions, tmp_path, capsys, dask_procs):
    """The scheduler killed after the first session's result: one line (no FutureCancelledError
    per session, no empty error line), exit 1; the next run takes the finished one from the cache."""
    paths = [sessions[i][0] for i in range(3)]
    out = tmp_path / "camp"
    port = dask_procs.free_port()
    procs = [dask_procs.start_scheduler(port)]
    procs.append(dask_procs.start_worker(port))
    killed = threading.Event()

    def kill_after_first_result():  # the first session's result is cached as it arrives: then the kill
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not killed.is_set():
            if any(q.name != "hashes.json" for q in (out / ".cache").glob("*.json")):
                break
            time.sleep(0.02)
        procs[0].kill()
        killed.set()

    watcher = threading.Thread(target=kill_after_first_result, daemon=True)
    watcher.start()
    try:
        code, summary, err = _campaign(capsys, *paths, "--out", out, "--scheduler", f"tcp://127.0.0.1:{port}")
    finally:
        killed.set()
        watcher.join(10)
        dask_procs.stop(procs)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    m = re.fullmatch(r"carbody: error: Dask scheduler tcp://127\.0\.0\.1:\d+ lost during the run: (\d) of 3 sessions "
                     r"analysed \(kept in the cache\), (\d) not; run the campaign again to finish them", lines[0])
    assert m and 1 <= int(m[1]) < 3 and int(m[1]) + int(m[2]) == 3, lines
    assert "Cancelled" not in err
    # run again (here on the local cluster): the finished sessions come from the cache
    code, summary, err = _campaign(capsys, *paths, "--out", out)
    assert code == 0 and len(summary["cached"]) == int(m[1]) and len(summary["analysed"]) == 3 - int(m[1]), summary


def test_switching_a_setting_back_takes_the_old_cache_entries(sessions, tmp_path, capsys):
    from processing.campaign.run import CampaignOptions, run_campaign

    paths = [sessions[i][0] for i in range(2)]
    out = tmp_path / "camp"
    code, a, _ = _campaign(capsys, *paths, "--out", out)
    assert code == 0 and len(a["analysed"]) == 2
    code, b, _ = _campaign(capsys, *paths, "--out", out, "--bin-width", "20")
    assert code == 0 and len(b["analysed"]) == 2 and b["cached"] == []
    code, again, _ = _campaign(capsys, *paths, "--out", out)
    assert code == 0 and again["analysed"] == [] and sorted(again["cached"]) == sorted(a["analysed"])
    assert again["pooled_modes"] == a["pooled_modes"]
    code, back, _ = _campaign(capsys, *paths, "--out", out, "--bin-width", "20")
    assert code == 0 and back["analysed"] == [] and len(back["cached"]) == 2
    cache = out / ".cache"
    keys = {s["cache_key"] for s in a["sessions"]} | {s["cache_key"] for s in b["sessions"]}
    assert len(keys) == 4 and all((cache / f"{k}.json").exists() for k in keys)
    # bounded: at 1 byte only this run's entries stay (never those the run uses)
    from processing.analysis.session import AnalysisConfig

    s = run_campaign([str(p) for p in paths], out, AnalysisConfig(), CampaignOptions(jobs=1, progress=False, cache_max_bytes=1))
    assert s["analysed"] == [] and len(s["cached"]) == 2
    left = {q.stem for q in cache.glob("*.json")} - {"hashes"}
    assert left == {x["cache_key"] for x in s["sessions"]} | {s["pooled_key"]}


@pytest.fixture(scope="module")
def by_direction(tmp_path_factory, recorded_session):
    """Five 200-s sessions: outbound on four days with the bounce at 1.75 Hz, and a return run
    five days later whose bounce is at 1.95 Hz (e.g. another loading that way); no mode drifts."""
    root = tmp_path_factory.mktemp("by_direction")
    plan = [(0, "outbound", 1.75), (1, "outbound", 1.75), (2, "outbound", 1.75), (3, "outbound", 1.75), (8, "return", 1.95)]
    return [recorded_session(root / f"day{d}", f"2024-06-{14 + d}T06:30:00Z", direction, 11 + d, duration_s=200.0,
                             bounce_hz=hz) for d, direction, hz in plan]


def test_modes_that_differ_by_direction_are_not_a_drift(by_direction, tmp_path, capsys):
    from processing.campaign.run import _days, drift_fit

    code, summary, _ = _campaign(capsys, *by_direction, "--out", tmp_path / "camp", jobs="2")
    assert code == 0, summary
    assert [s["direction"] for s in summary["sessions"]] == ["outbound"] * 4 + ["return"]
    drift = summary["mode_drift"]
    bounce = drift["bounce"]
    assert bounce["sessions"] == 5 and bounce["directions"] == ["outbound", "return"]
    # the data would fool a straight line over all the sessions (the old report): a "drift"
    import pyarrow.parquet as pq

    pts = [r for r in pq.read_table(tmp_path / "camp" / "mode_drift.parquet").to_pylist() if r["name"] == "bounce"]
    naive = drift_fit(_days([r["start_utc"] for r in pts]), [r["frequency_hz"] for r in pts], ["all"] * len(pts))
    assert naive["drift_detected"] and naive["hz_per_day"] > 0.02, naive
    # with the direction as a factor: no drift, and the return level 0.2 Hz above the outbound one
    assert bounce["drift_detected"] is False, bounce
    lo, hi = bounce["hz_per_day_ci"]
    assert lo < 0 < hi and abs(bounce["hz_per_day"]) < 1.5 * bounce["hz_per_day_se"], bounce
    assert bounce["level_offsets_hz"]["return"] == pytest.approx(0.2, abs=0.06)
    assert bounce["by_direction"]["outbound"]["sessions"] == 4 and bounce["by_direction"]["return"]["sessions"] == 1
    assert bounce["by_direction"]["outbound"]["drift_detected"] is False
    assert drift["bending"]["drift_detected"] is False
    # pooled per direction, each near its own bounce, with what was used said exactly
    pooled = {(m["direction"], m["name"]): m for m in summary["pooled_modes"]}
    assert set(pooled) == {(d, n) for d in ("outbound", "return") for n in ("bounce", "bending")}
    out_b, ret_b = pooled[("outbound", "bounce")], pooled[("return", "bounce")]
    assert out_b["identified"] and ret_b["identified"]
    assert out_b["frequency_hz"] == pytest.approx(1.75, abs=0.04) and ret_b["frequency_hz"] == pytest.approx(1.95, abs=0.05)
    assert out_b["frequency_ci"][1] < ret_b["frequency_ci"][0]
    assert out_b["sessions"] == 4 and "4 outbound session(s)" in out_b["method"] and "not its long segments" in out_b["method"]
    assert out_b["sequences"] == sum(r["sequences"] for r in pts if r["direction"] == "outbound")
    assert np.isfinite(pooled[("outbound", "bending")]["frequency_hz"])
