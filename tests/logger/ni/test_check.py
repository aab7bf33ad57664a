"""`carbody check` against the strict fake: PASS on a healthy chain, FAIL (exit 1) with a dead channel,
a silent GPS port, a reserved module; no session folder is ever created."""

from __future__ import annotations

import json
import subprocess
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import grpc

DATA = Path(__file__).resolve().parents[2] / "data" / "nmea-drives" / "tizen-replay-2009-07-07-duesseldorf.nmea"

CONFIG = """
[daq]
sample_rate_hz = 2000.0
settle_seconds = 1.0
[[channels]]
name = "mid"
physical_channel = "cDAQ1Mod1/ai0"
sensitivity_mv_per_ms2 = 10.0
[[channels]]
name = "bogie_end"
physical_channel = "cDAQ1Mod1/ai1"
sensitivity_mv_per_ms2 = 10.0
"""

#: Items a test machine cannot satisfy (no logind session to inhibit sleep in a container): WARN
#: there, PASS on a laptop. Everything else must PASS.
HOST_DEPENDENT = {"sleep and USB suspend"}


def _feed_nmea(device, stop: threading.Event):
    lines = DATA.read_bytes().splitlines(keepends=True)[:400]
    device.plug()
    while not stop.is_set():
        for ln in lines:
            if stop.is_set():
                return
            device.write(ln.replace(b"\n", b"\r\n") if not ln.endswith(b"\r\n") else ln)
            stop.wait(0.01)


def _check(carbody, env, tmp_path, address, name, gps_port=None):
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(CONFIG)
    out_dir = tmp_path / f"sessions-{name}"
    args = carbody + ["check", "--config", str(cfg), "--daq", address, "--seconds", "1", "--json",
                      "--out-dir", str(out_dir)]
    if gps_port:
        args += ["--gps-port", str(gps_port)]
    res = subprocess.run(args, capture_output=True, text=True, env=env, timeout=90)
    assert not out_dir.exists(), "check created a session folder"
    return res


def test_check_pass_and_each_fail(carbody, env, tmp_path, fake_server, device):
    healthy = fake_server(settling_tau_s=0.05)
    dead = fake_server(settling_tau_s=0.05, dead_channels=[1])
    reserved = fake_server(settling_tau_s=0.05)
    import nidaqmx
    from nidaqmx.constants import AccelSensitivityUnits, AccelUnits, AcquisitionType, TaskMode

    ch = grpc.insecure_channel(reserved.address)
    holder = nidaqmx.Task("other-program", grpc_options=nidaqmx.GrpcSessionOptions(ch, "other-program"))
    holder.ai_channels.add_ai_accel_chan("cDAQ1Mod1/ai2", min_val=-100, max_val=100,
                                         units=AccelUnits.METERS_PER_SECOND_SQUARED, sensitivity=98.0665,
                                         sensitivity_units=AccelSensitivityUnits.MILLIVOLTS_PER_G,
                                         current_excit_val=0.002)
    holder.timing.cfg_samp_clk_timing(2000.0, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=20000)
    holder.control(TaskMode.TASK_COMMIT)
    silent = tmp_path / "silent-receiver"
    quiet = type(device)(silent)  # tests/conftest.py's PtyReceiver
    quiet.plug()  # a port that exists and opens, but nothing comes
    stop = threading.Event()
    feeder = threading.Thread(target=_feed_nmea, args=(device, stop), daemon=True)
    feeder.start()
    try:
        runs = {
            "healthy": ("grpc://" + healthy.address, device.link),
            "dead": ("grpc://" + dead.address, None),
            "silent-gps": ("grpc://" + healthy.address, silent),
            "reserved": ("grpc://" + reserved.address, None),
        }
        # healthy and silent-gps share a server: run them one after the other (the module is
        # reserved by whichever runs), the others in parallel.
        with ThreadPoolExecutor(3) as pool:
            f_dead = pool.submit(_check, carbody, env, tmp_path, runs["dead"][0], "dead")
            f_res = pool.submit(_check, carbody, env, tmp_path, runs["reserved"][0], "reserved")
            r_healthy = _check(carbody, env, tmp_path, runs["healthy"][0], "healthy", runs["healthy"][1])
            r_silent = _check(carbody, env, tmp_path, runs["silent-gps"][0], "silent-gps", silent)
            r_dead, r_res = f_dead.result(), f_res.result()
    finally:
        stop.set()
        feeder.join(timeout=5)
        quiet.close()
        holder.close()
        ch.close()

    def items(res):
        doc = json.loads(res.stdout)
        assert set(doc) == {"schema_version", "verdict", "items"} and doc["schema_version"] == 1 and doc["verdict"] in ("PASS", "WARN", "FAIL")
        for i in doc["items"]:
            assert set(i) == {"name", "verdict", "detail"}
        return doc["verdict"], {i["name"]: i for i in doc["items"]}

    verdict, it = items(r_healthy)
    assert r_healthy.returncode == 0, r_healthy.stderr
    bad = {n: i for n, i in it.items() if i["verdict"] not in ("PASS", "SKIP") and n not in HOST_DEPENDENT}
    assert not bad, bad
    assert it["GPS"]["verdict"] == "PASS" and "valid fixes" in it["GPS"]["detail"]
    for name in ("device and module", "rate accepted", "sensitivity and range", "signal mid", "signal bogie_end",
                 "samples contiguous", "disk", "host clock"):
        assert it[name]["verdict"] == "PASS", (name, it[name])
    assert verdict in ("PASS", "WARN") and (verdict == "PASS") == all(
        it[n]["verdict"] in ("PASS", "SKIP") for n in HOST_DEPENDENT)

    verdict, it = items(r_dead)
    assert r_dead.returncode == 1 and verdict == "FAIL"
    assert it["signal bogie_end"]["verdict"] == "FAIL" and "dead" in it["signal bogie_end"]["detail"]
    assert it["signal mid"]["verdict"] == "PASS"

    verdict, it = items(r_silent)
    assert r_silent.returncode == 1 and verdict == "FAIL"
    assert it["GPS"]["verdict"] == "FAIL" and "no NMEA line" in it["GPS"]["detail"]
    assert it["signal mid"]["verdict"] == "PASS"

    verdict, it = items(r_res)
    assert r_res.returncode == 1 and verdict == "FAIL"
    assert it["device and module"]["verdict"] == "FAIL" and "-50103" in it["device and module"]["detail"]
