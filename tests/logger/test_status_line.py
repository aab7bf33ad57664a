"""The status line fits the terminal (shutil.get_terminal_size), dropping the least important
fields first; bad --duration values are one line, exit 2."""

from __future__ import annotations

import subprocess

import pytest

from logger.cli import format_status
from logger.recorder import Status


def _status(**kw):
    base = dict(elapsed_s=3725.0, data_s=3724.6, samples=7449200, sample_rate_hz=2000.0, lost_samples=12,
                speed_kmh=143.2, fix_valid=True, rms_1s=0.4123, part="part-0006.mcap", free_bytes=81_300_000_000,
                queue_s=0.3, queue_capacity_s=5.0, marks=2, overflows=0, live_dropped=0)
    base.update(kw)
    return Status(**base)


@pytest.mark.parametrize("width", [30, 40, 60, 80, 120, 250])
def test_the_line_fits_and_keeps_what_matters_most(width):
    line = format_status(_status(), width)
    assert len(line) <= width
    if width >= 30:
        assert "3725 s" in line and "lost 12" in line
    if width >= 60:
        assert "143.2 km/h" in line and "queue 0.3/5 s" in line
    if width >= 120:
        assert "rms 0.412" in line and "81.3 GB free" in line and "marks 2" in line and "part-0006.mcap" in line
    if width >= 250:
        assert "7449200 samples @ 2000 S/s" in line and "3725 s wall" in line


def test_no_fix_and_live_view_drops_are_shown():
    line = format_status(_status(speed_kmh=None, live_dropped=7), 250)
    assert "no fix" in line and "live dropped 7" in line


@pytest.mark.parametrize("value", ["nan", "0", "-5", "-inf"])
def test_a_duration_that_is_not_a_positive_number_is_bad_input(tmp_path, env, carbody, value):
    r = subprocess.run([*carbody, "record", "--simulate", f"--duration={value}", "--out", str(tmp_path / "s")],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--duration must be > 0" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "s").exists()


def test_a_device_warning_stays_on_the_line_until_the_device_is_back():
    # −50103 during a recovery (another task or the MAX test panel holds the module) is a
    # WARNING event of the NI source: the status line says so, even narrow, until DEVICE_REGAINED.
    from gps.events import SourceEvent
    from logger.recorder import device_warning

    text = ("cDAQ1Mod1 is reserved (NI-DAQmx error -50103): another task or the MAX test panel holds cDAQ1Mod1; "
            "close it (NI MAX: stop the test panel) and the recording resumes")
    shown = device_warning("", SourceEvent("DEVICE_LOST", 1, "device lost", source="nidaq"))
    assert shown == ""
    shown = device_warning(shown, SourceEvent("WARNING", 2, text, source="nidaq"))
    assert shown == "DEVICE: cDAQ1Mod1 is reserved"
    assert device_warning(shown, SourceEvent("WARNING", 3, "channel 0 dead", source="signal")) == shown  # its own field
    assert device_warning(shown, SourceEvent("GAP", 4, "gap", source="nidaq")) == shown
    line = format_status(_status(device_warning=shown), 60)  # narrow: speed, queue, r.m.s. ... dropped first
    assert "DEVICE: cDAQ1Mod1 is reserved" in line and "km/h" not in line and len(line) <= 60
    assert device_warning(shown, SourceEvent("DEVICE_REGAINED", 5, "back", source="nidaq")) == ""
