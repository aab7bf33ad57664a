"""`carbody report A B` of one car measured without and then with anti-bending bars: the
measured change against the model's predicted change (simulated runs through the recorder)."""

import dataclasses

import numpy as np
import pytest

from logger.config import ConfigError, load_config, validate
from logger.reader import Recording
from processing.analysis.session import AnalysisConfig, analyse
from processing.model.bars import load_bar_params
from processing.model.bars_report import bars_change, session_bars
from processing.model.simulate import ModelWaveform
from processing.report.html import write_report


@pytest.fixture(scope="module")
def pair(tmp_path_factory, record_fast, simulated_config):
    root = tmp_path_factory.mktemp("bars")
    out = {}
    for state, bars in (("none", "none"), ("fitted", "non-inertia")):
        cfg = simulated_config(session={"label": f"bars {state}", "anti_bending_bars": state})
        w = ModelWaveform("series_21_76", cfg.daq.sample_rate_hz, seed=3, bars=bars,
                          bar_params=load_bar_params("reference") if bars != "none" else None)
        record_fast(root / state, 900.0, cfg, waveform=w)
        out[state] = Recording(root / state)
    return out


def test_session_records_its_bars(pair):
    assert session_bars(pair["none"].session) == "none"
    assert session_bars(pair["fitted"].session) == "fitted"
    assert session_bars({}) == "unknown"


def test_config_refuses_an_unknown_bars_state():
    cfg, _ = load_config(None)
    assert cfg.session.anti_bending_bars == "unknown"
    bad = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, anti_bending_bars="yes"))
    with pytest.raises(ConfigError, match="anti_bending_bars"):
        validate(bad)


def test_measured_change_against_predicted(pair, tmp_path):
    cfg = AnalysisConfig(bending_band_hz=(6.0, 20.0))
    a0, a1 = analyse(pair["none"], cfg), analyse(pair["fitted"], cfg)
    assert a0.session["anti_bending_bars"] == "none" and a1.session["anti_bending_bars"] == "fitted"
    ch = bars_change([a1, a0], "series_21_76", cfg.rms_band_hz)
    assert ch is not None and ch["with"] == "bars fitted"
    f0, f1 = ch["bending_predicted_hz"]
    assert f1 > 1.5 * f0
    m0, m1 = ch["bending_measured_hz"]
    p0, p1 = ch["bending_predicted_peak_hz"]
    assert m0 == pytest.approx(p0, abs=0.25) and m1 == pytest.approx(p1, abs=0.4)
    assert m1 - m0 == pytest.approx(p1 - p0, rel=0.1)
    fast = [r for r in ch["bins"] if r["speed_min_kmh"] >= 60]
    assert len(fast) >= 2
    for r in fast:  # the simulation is the model: measured and predicted ratios agree within the estimate's
        # scatter (a bin spans 30 km/h of geometric filtering; the prediction is at its middle)
        assert r["measured_ratio"] == pytest.approx(r["predicted_ratio"], abs=0.15)
    assert min(r["measured_ratio"] for r in ch["bins"]) < 0.85  # the bars do reduce the vibration somewhere
    page = write_report([a0, a1], tmp_path / "rep").read_text(encoding="utf-8")
    assert "Anti-bending bars: measured against predicted change" in page
    assert f"{f1:.2f}" in page
    # one session alone: no comparison section
    page1 = write_report([a0], tmp_path / "rep1").read_text(encoding="utf-8")
    assert "measured against predicted change" not in page1
    assert np.isfinite(m1)
