"""Shared recordings of the analysis tests (recorded once per test session)."""

import pytest

from logger.reader import Recording


@pytest.fixture(scope="session")
def model_run(tmp_path_factory, record_fast, simulated_config):
    """20 simulated minutes of the vehicle model (series 21-76 over ORE B176 low track), on the
    idealised simulated train (simulation.realistic = false: coherent inputs, no chain)."""
    from processing.cli import model_waveform_factory

    out = tmp_path_factory.mktemp("model") / "run"
    cfg = simulated_config(simulation={"realistic": False})
    record_fast(out, 1200.0, cfg, waveform=model_waveform_factory(cfg))
    return out


@pytest.fixture(scope="session")
def short_run(tmp_path_factory, record_fast, simulated_config):
    """100 s of the two-resonance waveform (clean peaks at 1.75 and 8.45 Hz)."""
    out = tmp_path_factory.mktemp("short") / "run"
    record_fast(out, 100.0, simulated_config(simulation={"waveform": "two-resonance"}))
    return out


@pytest.fixture(scope="session")
def model_analysis(model_run):
    from processing.analysis.session import analyse

    return analyse(Recording(model_run))
