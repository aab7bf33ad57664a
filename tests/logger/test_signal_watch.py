"""Dead or saturated channels during a recording (issue 23): carbody check's test on the running
signal, as WARNING events, on the status line and in the closing summary."""

import numpy as np
import pytest

from logger.check import judge_signal, signal_stats
from logger.cli import format_status
from logger.reader import Recording
from logger.simulate import TwoResonanceWaveform


class _Shaped:
    """A simulated waveform with channel ``k`` replaced: 0 (dead: the chain adds its noise
    floor only) or ×``gain`` (clipped at the range by the simulated chain: saturated)."""

    def __init__(self, inner, k, gain):
        self.inner, self.k, self.gain = inner, k, gain

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def next_block(self, *a, **kw):
        x = np.array(self.inner.next_block(*a, **kw), dtype=float)
        x[self.k] *= self.gain
        return x


@pytest.mark.parametrize("gain,verdict", [(0.0, "dead"), (1e4, "saturated")])
def test_a_dead_or_saturated_channel_is_an_event_a_status_warning_and_in_the_summary(tmp_path, record_fast, simulated_config,
                                                                                   gain, verdict):
    """Why: `sim-daq --dead-channel 0` recorded 'success' with no warning; only check saw it."""
    cfg = simulated_config(simulation={"waveform": "two-resonance"})
    s = cfg.simulation
    wave = _Shaped(TwoResonanceWaveform(cfg.daq.sample_rate_hz, seed=s.seed, bounce_hz=s.bounce_hz, bending_hz=s.bending_hz,
                                        bounce_damping=s.bounce_damping, bending_damping=s.bending_damping), 0, gain)
    seen = []
    closing, _ = record_fast(tmp_path / "s", 40.0, cfg, waveform=wave, status=seen.append, status_interval_s=0.0)
    rec = Recording(tmp_path / "s")
    warnings = [e for e in rec.events if e.kind == "WARNING" and e.source == "signal"]
    assert len(warnings) == 1 and warnings[0].message.startswith(f"channel carbody_mid_z {verdict}")
    # not before the settling interval plus one window
    assert warnings[0].time_ns - rec.events[0].time_ns >= (cfg.daq.settle_seconds + 10.0 - 0.5) * 1e9
    assert closing.extra[f"signal_{verdict}"] == "carbody_mid_z" and not closing.extra[f"signal_{'dead' if verdict != 'dead' else 'saturated'}"]
    assert rec.closing[f"signal_{verdict}"] == "carbody_mid_z"
    assert seen[-1].signal_warning == f"{verdict.upper()} carbody_mid_z"
    assert f"{verdict.upper()} carbody_mid_z" in format_status(seen[-1], 60)  # kept on a narrow terminal


def test_a_healthy_recording_has_no_signal_warning(tmp_path, record_fast):
    closing, _ = record_fast(tmp_path / "s", 30.0)
    assert closing.extra["signal_dead"] == closing.extra["signal_saturated"] == ""
    assert not [e for e in Recording(tmp_path / "s").events if e.source == "signal"]


def test_the_one_test_judges_as_check_does():
    x = np.random.default_rng(1).normal(0, 0.5, 20000)
    rms, peak = signal_stats(x)
    assert judge_signal(rms, peak, sensitivity_mv_per_ms2=10.0, range_ms2=500.0).verdict == "ok"
    assert judge_signal(0.005, 0.02, sensitivity_mv_per_ms2=10.0).verdict == "dead"  # ≤ 2 × 3 mm/s²
    assert judge_signal(0.5, 495.0, sensitivity_mv_per_ms2=10.0, range_ms2=500.0).verdict == "saturated"


@pytest.mark.slow
def test_the_reported_case_sim_daq_dead_channel_0_warns(tmp_path, env, carbody):
    """Why, as reported: `record --daq sim://?dead-channel=0` ended "success" with no warning.
    Through the real NI source and the fake server (its dead line carries the 9233's input
    noise only); 17 s of paced acquisition: settling (5 s) plus one 10-s window."""
    import subprocess

    out = tmp_path / "s"
    r = subprocess.run([*carbody, "record", "--daq", "sim://?dead-channel=0", "--duration", "17", "--out", str(out),
                        "--quiet", "--no-keys"], env=env, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    assert "warning: channel(s) dead during the recording: carbody_mid_z" in r.stdout
    ev = [e for e in Recording(out).events if e.source == "signal"]
    assert [e.message.split(":")[0] for e in ev] == ["channel carbody_mid_z dead"]
