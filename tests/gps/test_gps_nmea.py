"""Framing and strict parsing (gps.nmea)."""

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gps import GpsError
from gps.nmea import (
    MAX_LINE_BYTES,
    LineFramer,
    NmeaRejected,
    has_valid_checksum,
    parse_sentence,
    sentence_with_checksum,
    ubx_frame,
)

RMC = b"$GNRMC,001031.00,A,4404.13993,N,12118.86023,W,0.146,,100117,,,A*7B"
VTG = b"$GNVTG,,T,,M,0.146,N,0.271,K,A*31"


def frame_all(data: bytes, chunk: int | None = None) -> tuple[list[bytes], LineFramer]:
    fr = LineFramer()
    out = []
    if chunk is None:
        out += fr.feed(data)
    else:
        for i in range(0, len(data), chunk):
            out += fr.feed(data[i:i + chunk])
    out += fr.flush()
    return out, fr


def test_crlf_and_lf_and_partial_lines_across_reads():
    data = RMC + b"\r\n" + VTG + b"\n" + b"$GNGGA,partial"
    fr = LineFramer()
    assert fr.feed(data[:10]) == []
    assert fr.feed(data[10:]) == [RMC, VTG]
    assert fr.flush() == [b"$GNGGA,partial"]
    assert fr.flush() == []
    assert fr.counters["lines"] == 3


def test_two_sentences_run_together_are_split_at_the_second_dollar():
    # triton400: an unterminated GGA followed by a complete GLL on one line
    line = b"$GPGGA,030130$GPGLL,2638.1728,N,08011.3893,W,030131.000,A,A*41"
    out, fr = frame_all(line + b"\n")
    assert out == [b"$GPGGA,030130", b"$GPGLL,2638.1728,N,08011.3893,W,030131.000,A,A*41"]
    assert fr.counters["split_lines"] == 1
    with pytest.raises(NmeaRejected) as exc:
        parse_sentence(out[0])
    assert exc.value.reason == "no_checksum"
    assert parse_sentence(out[1]).sentence_type == "GLL"


def test_nul_bytes_end_a_line_and_are_counted():
    out, fr = frame_all(b"$GPRMC,000346.03,A,4808\x00\x00\x00   \r\n" + RMC + b"\r\n")
    assert out == [b"$GPRMC,000346.03,A,4808", b"   ", RMC]
    assert fr.counters["nul_bytes"] == 3


def test_ubx_frame_is_skipped_by_its_length_even_with_lf_nul_and_dollar_inside():
    payload = b"\x0a\x00$\r\n\x00" * 10
    frame = ubx_frame(0x0A, 0x04, payload)
    data = frame + RMC + b"\r\n" + frame + frame + VTG + b"\r\n"
    for chunk in (None, 1, 7):
        out, fr = frame_all(data, chunk)
        assert out == [RMC, VTG], chunk
        assert fr.counters["ubx_frames"] == 3
        assert fr.counters["ubx_bytes"] == 3 * len(frame)


def test_ubx_lookalike_with_bad_checksum_is_kept_as_data():
    frame = bytearray(ubx_frame(0x01, 0x07, b"\x01\x02\x03"))
    frame[-1] ^= 0xFF
    out, fr = frame_all(bytes(frame) + b"\r\n" + RMC + b"\r\n")
    assert fr.counters["ubx_frames"] == 0
    assert out[-1] == RMC
    # NUL bytes end lines; every other byte is kept
    assert b"".join(out[:-1]) == bytes(frame).replace(b"\x00", b"")


def test_incomplete_ubx_frame_at_end_is_returned_by_flush():
    frame = ubx_frame(0x01, 0x07, b"\x00" * 40)
    fr = LineFramer()
    assert fr.feed(RMC + b"\r\n" + frame[:20]) == [RMC]
    rest = fr.flush()
    assert b"".join(rest).replace(b"\x00", b"") == frame[:20].replace(b"\x00", b"")


def test_endless_garbage_is_cut_to_one_bounded_line_and_the_rest_counted():
    out, fr = frame_all(b"\xff\xfe" * 2000 + b"\n" + RMC + b"\r\n")
    assert out == [(b"\xff\xfe" * 2000)[:MAX_LINE_BYTES], RMC]
    assert fr.counters["cut_lines"] == 1 and fr.counters["discarded_bytes"] == 4000 - MAX_LINE_BYTES


def _framing_cpu_s(n_bytes: int, read_size: int) -> float:
    data = b"\xff" * n_bytes  # no line ending, no special byte
    best = float("inf")
    for _ in range(3):
        fr = LineFramer()
        t = time.process_time()
        for i in range(0, n_bytes, read_size):
            fr.feed(data[i:i + read_size])
        fr.flush()
        best = min(best, time.process_time() - t)
    assert fr.counters["discarded_bytes"] == n_bytes - MAX_LINE_BYTES
    return best


@pytest.mark.parametrize("read_size", [4096, 4 << 20])  # a serial port's reads; a file read at once
def test_a_long_line_without_an_end_is_framed_in_linear_time(read_size):
    """Why: 1 MB took 5 s, 4 MB 28 s, 20 MB more than 10 min (quadratic). Linear: 4x the bytes
    costs about 4x the time (quadratic would be 16x); loose bound, not a wall-clock threshold."""
    t1, t4 = _framing_cpu_s(1 << 20, read_size), _framing_cpu_s(4 << 20, read_size)
    assert t4 < 8 * max(t1, 1e-3), (t1, t4)


def test_twenty_megabytes_without_a_newline_through_gps_file(tmp_path):
    from gps.fix import parse_capture

    fixes, c = parse_capture(b"\xab" * (20 << 20) + b"\n" + RMC + b"\r\n")
    assert c["framer_lines"] == 2 and c["framer_discarded_bytes"] == (20 << 20) - MAX_LINE_BYTES
    assert c["framer_work"] <= 2 * (20 << 20)  # each byte looked at a bounded number of times


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.integers(min_value=1, max_value=50), min_size=1, max_size=40))
def test_framing_does_not_depend_on_how_the_stream_is_cut(cuts):
    frame = ubx_frame(0x01, 0x35, b"\x0a$\x00" * 9)
    data = (b"# comment\n" + RMC + b"\r\n" + frame + VTG + b"\r\n\x00\x00"
            + b"$GPGGA,030130$GPGLL,1,N,2,W,030131.000,A,A*41\r\n" + b"$GNRMC,partial")
    whole, _ = frame_all(data)
    fr = LineFramer()
    pieces = []
    pos = 0
    for c in cuts:
        pieces += fr.feed(data[pos:pos + c])
        pos += c
    pieces += fr.feed(data[pos:]) + fr.flush()
    assert pieces == whole


@pytest.mark.parametrize(
    "line, reason",
    [
        (b"# Name: a capture comment", "comment"),
        (b"FOOBAR", "not_nmea"),
        (b"$GPRMC,\xff\xfe*00", "not_nmea"),
        (b"$GNRMC,001053.00,A,4404.14083,N,12118.85886,W,0.", "no_checksum"),  # ublox-8 last line
        (b"$GPRMC,172142.00,A,4404.1,N,12118.8,W,0.D", "no_checksum"),  # pynmea2 default: valid
        (RMC[:-2] + b"7C", "bad_checksum"),
        (sentence_with_checksum("GPABC,1,2,3").encode(), "unknown_type"),
        (b"$GPGGA,1*" + b"0" * 200 + b"*00", "too_long"),
        (b"$GPGSA,A,1,,,,,,,,,,,,,,,*1E*43", "malformed"),
        (sentence_with_checksum("GPRMC,172142.00,A,4404.1,N,12118.8,W,0.D,,100117,,,A").encode(),
         "bad_field"),
        (sentence_with_checksum("GPRMC,235946.005,V,8960.000000,N,00000.000000,E,0.000,0.00,050180,,,N").encode(),
         "bad_field"),  # MediaTek placeholder latitude: 89 deg 60 min
        (sentence_with_checksum("GPGGA,123519,48.1173,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,").encode(),
         "bad_field"),  # decimal degrees in a ddmm field
        (sentence_with_checksum("GPVTG,054.7,T,034.4,M,005.5,N,01x.2,K").encode(), "bad_field"),
    ],
)
def test_rejections_have_a_reason(line, reason):
    with pytest.raises(NmeaRejected) as exc:
        parse_sentence(line)
    assert exc.value.reason == reason
    assert isinstance(exc.value, GpsError) and isinstance(exc.value, ValueError)


def test_accepts_good_sentences_with_whitespace_and_lowercase_checksum():
    msg = parse_sentence(b"  " + RMC[:-2] + RMC[-2:].lower() + b"\r\n")
    assert msg.sentence_type == "RMC" and msg.spd_over_grnd == pytest.approx(0.146)
    # pre-2.3 RMC (11 fields, no mode) and empty no-fix sentences are acceptable
    assert parse_sentence(b"$GPRMC,,V,,,,,,,,,,N*53").status == "V"
    assert parse_sentence(b"$GPVTG,,,,,,,,,N*30").sentence_type == "VTG"


def test_cheap_checksum_test_agrees_with_parser():
    assert has_valid_checksum(RMC)
    assert not has_valid_checksum(RMC[:-1] + b"C")
    assert not has_valid_checksum(b"$GNRMC,001053.00,A")
    assert not has_valid_checksum(b"\xb5b\x01")
