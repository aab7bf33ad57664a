"""The parser against the outside world: 20 gpsd regression captures and two real drives.

Oracle: gpsd's decoded output (tests/data/gpsd/*.expected.csv, extracted from the .chk files
by the shared tools/gpsd_expected.py). Only ``reported`` epochs are used (gpsd's speed equals
an RMC/VTG speed of the log); ``derived``/``conflict`` ones are gpsd's own inventions. The
comparison is on UTC time of day (gpsd shifts some dates by 1024 weeks) and, like gpsd, the
last fix wins when a time repeats (humminbird's clock goes backwards).
"""

import csv
import re
from pathlib import Path

import pytest

from gps.fix import KMH_MPS, KNOT_MPS, parse_capture

DATA = Path(__file__).parent.parent / "data"
GPSD = DATA / "gpsd"
LOGS = sorted(p.stem for p in GPSD.glob("*.log"))
DRIVES = sorted((DATA / "nmea-drives").glob("*.nmea"))


def expected(name):
    with open(GPSD / f"{name}.expected.csv", newline="") as fh:
        return [r for r in csv.DictReader(fh) if r["speed_source"] == "reported"]


_CLEAN = re.compile(rb"^\$([A-Z]{2})([A-Z]{3}),([^$*]*)\*([0-9A-F]{2})\r?$")


def clean_sentences(data: bytes):
    """(type, fields) of the lines that are exactly one sentence with a correct checksum —
    written independently of gps.nmea, on purpose."""
    out = []
    for raw in data.split(b"\n"):
        raw = b"$" + raw.rsplit(b"$", 1)[-1] if b"$" in raw else raw  # after junk
        m = _CLEAN.match(raw)
        if not m:
            continue
        body = raw[1:raw.index(b"*")]
        c = 0
        for b in body:
            c ^= b
        if c == int(m.group(4), 16):
            out.append((m.group(2).decode(), m.group(3).decode().split(",")))
    return out


def tod(hms: str):
    return round(int(hms[:2]) * 3600 + int(hms[2:4]) * 60 + float(hms[4:]), 3)


def test_all_twenty_captures_are_here():
    assert len(LOGS) == 20
    assert (GPSD / "COPYING.gpsd").exists()


@pytest.mark.parametrize("name", LOGS)
def test_gpsd_capture_speeds_match_gpsd_on_every_reported_epoch(name):
    fixes, counters = parse_capture((GPSD / f"{name}.log").read_bytes())
    mine = {}
    for f in fixes:
        if f.tod_s is not None and f.speed_mps is not None:
            mine[f.tod_s] = f.speed_mps  # last wins, as in the oracle
    rows = expected(name)
    missing = [r["time"] for r in rows if round(float(r["tod_s"]), 3) not in mine]
    wrong = [(r["time"], r["speed_mps"], mine[round(float(r["tod_s"]), 3)]) for r in rows
             if round(float(r["tod_s"]), 3) in mine
             and abs(mine[round(float(r["tod_s"]), 3)] - float(r["speed_mps"])) > 0.01]
    assert wrong == []
    assert missing == []
    assert counters["rejected_comment"] >= 1  # the '#' header is skipped, not parsed


@pytest.mark.parametrize("name", LOGS)
def test_every_speed_comes_from_a_clean_valid_sentence(name):
    data = (GPSD / f"{name}.log").read_bytes()
    fixes, _ = parse_capture(data)
    rmc_a, rmc_v, vtg = {}, set(), set()
    for typ, f in clean_sentences(data):
        if typ == "RMC" and len(f) > 8 and f[0]:
            if f[1] == "A" and f[6]:
                rmc_a.setdefault(tod(f[0]), set()).add(round(float(f[6]) * KNOT_MPS, 9))
            elif f[1] == "V":
                rmc_v.add(tod(f[0]))
        elif typ == "VTG":
            kn = f[4] if len(f) > 5 and f[1] == "T" else (f[2] if len(f) > 2 else "")
            kmh = f[6] if len(f) > 6 and f[1] == "T" else ""
            if kn:
                vtg.add(round(float(kn) * KNOT_MPS, 9))
            elif kmh:
                vtg.add(round(float(kmh) * KMH_MPS, 9))
    for f in fixes:
        if f.speed_mps is None:
            continue
        assert f.valid
        if f.source == "RMC":
            assert round(f.speed_mps, 9) in rmc_a.get(f.tod_s, ()), f
        else:
            assert f.source == "VTG" and round(f.speed_mps, 9) in vtg, f
    # no speed in an epoch whose (clean) RMC says V
    assert [f for f in fixes if f.tod_s in rmc_v and f.speed_mps is not None] == []


def test_ublox8_truncated_last_rmc_gives_no_speed():
    data = (GPSD / "ublox-8.log").read_bytes()
    last = data.rstrip().split(b"\n")[-1].rstrip(b"\r")
    assert last == b"$GNRMC,001053.00,A,4404.14083,N,12118.85886,W,0."
    fixes, c = parse_capture(data)
    assert [f for f in fixes if f.tod_s == tod("001053.00") and f.source == "RMC"] == []
    assert c["rejected_no_checksum"] == 1


def test_triton400_concatenated_gga_is_rejected_and_the_gll_kept():
    fixes, c = parse_capture((GPSD / "triton400.log").read_bytes())
    by_tod = {f.tod_s: f for f in fixes}
    assert by_tod[tod("030130")].sentences == ("GLL",)  # its GGA was the unterminated one
    assert by_tod[tod("030130")].speed_mps is None
    assert by_tod[tod("030131")].source == "RMC"
    assert c["framer_split_lines"] == 1 and c["rejected_no_checksum"] == 1


def test_firefly_bad_checksum_ggas_are_all_rejected():
    data = (GPSD / "firefly-II.log").read_bytes()
    n_gga = sum(1 for line in data.split(b"\n") if line.startswith(b"$GPGGA"))
    fixes, c = parse_capture(data)
    assert n_gga == 23 and c["rejected_bad_checksum"] == n_gga
    assert c.get("type_GGA", 0) == 0
    assert all("GGA" not in f.sentences for f in fixes)
    assert len(fixes) == 23 and all(f.source == "RMC" for f in fixes)


def test_isync_collision_is_rejected():
    data = (GPSD / "isync.log").read_bytes()
    fixes, c = parse_capture(data)
    assert c["framer_split_lines"] == 1
    assert c["rejected_no_checksum"] == 1  # the GSV head before the injected $PTNTA
    assert c["rejected_not_nmea"] == 1  # the GSV tail after the $PTNTA checksum
    assert len(fixes) == 12


def test_gp320fw_garbage_gives_no_speed_from_any_broken_line():
    data = (GPSD / "gp-320fw-2019-04-07-coldboot.log").read_bytes()
    fixes, c = parse_capture(data)
    assert c["framer_nul_bytes"] == 12
    rejected = sum(v for k, v in c.items() if k.startswith("rejected_") and k != "rejected_comment")
    assert rejected >= 40
    with_speed = [f for f in fixes if f.speed_mps is not None]
    # the only speed is from the one clean A-status RMC of the spoofed start-up
    assert [(f.tod_s, f.source) for f in with_speed] == [(225.03, "RMC")]


@pytest.fixture(scope="module", params=DRIVES, ids=lambda p: p.name[:25])
def drive(request):
    data = request.param.read_bytes()
    return data, *parse_capture(data)


def test_drives_parse_completely(drive):
    data, fixes, c = drive
    n_rmc = sum(1 for line in data.split(b"\n") if line.startswith(b"$GPRMC"))
    assert len(fixes) == n_rmc  # one fix per epoch, none dropped
    assert c["rejected"] == 0
    # time always advances, except in the no-fix start-up of Suwon (time frozen at 000000.000)
    valid_tods = [f.tod_s for f in fixes if f.valid]
    assert all(b > a for a, b in zip(valid_tods, valid_tods[1:]))
    assert max(f.speed_mps or 0.0 for f in fixes) > 22.0


def test_both_drives_make_about_6400_fixes():
    total = sum(len(parse_capture(p.read_bytes())[0]) for p in DRIVES)
    assert total == 596 + 5773


def test_drive_speeds_agree_with_vtg(drive):
    data, fixes, _ = drive
    kmh, kn, cur = {}, {}, None
    for typ, f in clean_sentences(data):
        if typ in ("RMC", "GGA") and f[0]:
            cur = tod(f[0])
        elif typ == "VTG" and cur is not None:
            if f[6]:
                kmh.setdefault(cur, float(f[6]) * KMH_MPS)
            if f[4]:
                kn.setdefault(cur, float(f[4]) * KNOT_MPS)
    both = [f for f in fixes if f.speed_mps is not None and f.tod_s in kmh]
    assert len(both) > 500
    # Same unit (knots, 0.1 kn): equal within 0.01 m/s.
    assert max(abs(f.speed_mps - kn[f.tod_s]) for f in both) < 0.01
    # Against km/h the fields are two roundings (0.1 kn, 0.1 km/h) of one measurement: they
    # can differ by half of both steps, 0.0257 + 0.0139 = 0.0396 m/s, and no more.
    bound = 0.05 * KNOT_MPS + 0.05 * KMH_MPS + 1e-9
    diffs = [abs(f.speed_mps - kmh[f.tod_s]) for f in both]
    assert max(diffs) <= bound
    assert sum(d <= 0.01 for d in diffs) / len(diffs) > 0.5
    assert all(f.speed_step_mps == pytest.approx(0.1 * KNOT_MPS) for f in both)


def test_duesseldorf_valid_rmcs_with_empty_speed_take_the_vtg_speed():
    data = next(p for p in DRIVES if "duesseldorf" in p.name).read_bytes()
    fixes, c = parse_capture(data)
    assert c["speed_vtg"] == 131
    assert all(f.valid and f.speed_mps == 0.0 for f in fixes if f.source == "VTG")
