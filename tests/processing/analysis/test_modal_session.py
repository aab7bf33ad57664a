"""Modes of a recorded session: named from the phase with two channels, the JSON's ``modes``
and per-bin / per-sequence mode fields, and the column tables the campaign writes."""

import dataclasses
import json

import numpy as np
import pytest

from logger.reader import Recording
from processing.analysis import modal
from processing.analysis.session import AnalysisConfig, analyse
from processing.model.simulate import ModelWaveform

BOGIE_X_M = 9.5  # the 21-76's bogie pivots at ±a_c = 9.5 m (processing/model/params/series_21_76.toml)


@pytest.fixture(scope="module")
def two_channel_run(tmp_path_factory, record_fast, simulated_config):
    """20 simulated minutes of the vehicle model with accelerometers at mid-carbody and above the
    leading bogie (the thesis's model evaluates both points)."""
    cfg = simulated_config()
    mid = cfg.channels[0]
    bogie = dataclasses.replace(mid, name="carbody_bogie1_z", physical_channel="cDAQ1Mod1/ai1", position_m=BOGIE_X_M)
    cfg = dataclasses.replace(cfg, channels=(mid, bogie))
    out = tmp_path_factory.mktemp("two") / "run"
    record_fast(out, 1200.0, cfg, waveform=ModelWaveform("series_21_76", cfg.daq.sample_rate_hz, seed=cfg.simulation.seed,
                                                         points=(0.0, BOGIE_X_M)))
    return Recording(out)


def test_two_channels_name_the_modes_from_the_phase(two_channel_run):
    a = analyse(two_channel_run)
    modes = {m.name: m for m in a.modes}
    assert set(modes) == {"bounce", "bending"}
    assert modes["bounce"].naming.startswith("shape along the carbody")
    assert modes["bounce"].channels == ("carbody_mid_z", "carbody_bogie1_z")
    assert abs(modes["bounce"].phase_deg) < 30 and abs(modes["bending"].phase_deg) > 150  # in phase / antiphase
    assert min(modes["bounce"].coherence, modes["bending"].coherence) > 0.8
    assert 1.6 < modes["bounce"].frequency_hz < 1.9 and 8.2 < modes["bending"].frequency_hz < 8.7
    sv = a.modal["singular_values"]
    assert sv.shape == (len(a.frequencies_hz), 2) and np.all(sv[:, 0] >= sv[:, 1])
    # the configured bands swapped: the same names on the same modes, and the output says so
    b = analyse(two_channel_run, AnalysisConfig(bounce_band_hz=(6.0, 12.0), bending_band_hz=(0.8, 2.5)))
    swapped = {m.name: m for m in b.modes}
    for name in ("bounce", "bending"):
        assert swapped[name].frequency_hz == pytest.approx(modes[name].frequency_hz, abs=1e-9)
    assert any("named from their shape" in n for n in b.notes)
    assert [s.bending_hz for s in b.sequences] == [s.bending_hz for s in a.sequences]


def test_polarity_is_applied(two_channel_run, tmp_path):
    """A sensor recorded as mounted reversed (polarity -1) flips the measured phase back."""
    from processing.analysis.session import naming_channels, session_modes

    a = analyse(two_channel_run)
    orig = two_channel_run.channel_metadata

    def flipped(ch):
        meta = dict(orig(ch))
        if ch == "carbody_bogie1_z":
            meta["polarity"] = "-1"
        return meta

    two_channel_run.channel_metadata = flipped
    try:
        modes, info = session_modes(a.sequences, a.frequencies_hz, a.config, (a.channel,))
        naming_channels(two_channel_run, a.channel, a.sequences, modes, info, a.config, 40_000, [])
    finally:
        del two_channel_run.channel_metadata
    by_band = {m.band_hz: m for m in modes}
    assert by_band[(0.8, 2.5)].name == "bending" and by_band[(6.0, 12.0)].name == "bounce"  # (the data were not flipped)


def test_one_channel_names_from_the_bands_and_says_so(model_analysis):
    for m in model_analysis.modes:
        assert m.naming == "configured band (one vertical channel)" and m.channels == (model_analysis.channel,)


def test_json_modes_and_mode_fields(model_analysis):
    d = json.loads(json.dumps(model_analysis.to_json(), allow_nan=True))
    assert [m["name"] for m in d["modes"]] == ["bounce", "bending"]
    for m in d["modes"]:
        assert m["method"] == modal.SSI_METHOD and len(m["damping_ratio_ci"]) == 2 and len(m["frequency_ci"]) == 2
    reasons = set(d["modal"]["reasons"])
    for row in d["sequences"] + d["bins"]:
        for name in ("bounce", "bending"):
            assert {f"{name}_hz", f"{name}_identified", f"{name}_reason", f"{name}_level"} <= set(row)
            if not row[f"{name}_identified"]:
                assert row[f"{name}_hz"] is None and row[f"{name}_reason"] in reasons
        assert row["dominant"] in (None, "bounce", "bending")


def test_tables_are_the_json_rows_as_columns(model_analysis):
    t = model_analysis.tables()
    assert set(t) == {"sequences", "bins", "modes", "comfort_zones"}
    d = model_analysis.to_json()
    sid = model_analysis.session["session_id"]
    for name, rows in (("sequences", d["sequences"]), ("modes", d["modes"]), ("comfort_zones", d["comfort_zones"])):
        cols = t[name]
        assert all(len(v) == len(rows) for v in cols.values()) and cols["session_id"] == [sid] * len(rows)
        assert set(cols) == {"session_id", *rows[0]}
        for i, r in enumerate(rows):
            assert {k: cols[k][i] for k in r} == r
    bins = [{k: v for k, v in b.items() if k != "psd"} for b in d["bins"]]
    assert {k: t["bins"][k][0] for k in bins[0]} == bins[0]
    pa = pytest.importorskip("pyarrow")
    for name, cols in t.items():
        assert pa.table(cols).num_rows == len(cols["session_id"])
