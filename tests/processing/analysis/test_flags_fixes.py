"""Sequences flagged from the recording's events (SETTLING, MARK), comfort without flagged
sequences, validated options, sessions pooled on one grid, figures with degenerate ranges,
and the report's traceability."""

import dataclasses

import numpy as np
import pytest

from gps.events import SourceEvent
from logger.config import load_config
from logger.reader import Recording
from logger.recorder import Recorder
from logger.simulate import SimulatedTrain
from logger.sources import AccelBlock, ChannelDescriptor
from processing import AnalysisError
from processing.analysis.session import AnalysisConfig, analyse

T0 = 1_700_000_000_000_000_000


class EventTrain(SimulatedTrain):
    """The simulated train, with source events handed to the recorder just before the block
    holding their time (as the NI source writes SETTLING after START / DEVICE_REGAINED)."""

    def __init__(self, cfg, events, **kw):
        super().__init__(cfg, **kw)
        self._pending = sorted(events, key=lambda e: e.time_ns)

    def start(self, sink):
        def with_events(item):
            if isinstance(item, AccelBlock):
                end = item.first_sample_time_ns + int(item.n_samples / item.sample_rate_hz * 1e9)
                while self._pending and self._pending[0].time_ns < end:
                    sink(self._pending.pop(0))
            sink(item)

        super().start(with_events)


def _record_events(out, simulated_config, duration_s, events_at):
    cfg = simulated_config(simulation={"waveform": "two-resonance"})
    probe = SimulatedTrain(cfg, fast=True)
    t0 = probe.start_time_ns
    events = [f(t0) for f in events_at]
    train = EventTrain(cfg, events, fast=True, duration_s=duration_s)
    Recorder(cfg, out, train, train.gps_source(), clock=train.clock, queue_maxsize=64, fsync_interval_s=1.0,
             config_bytes=load_config(None)[1]).run(duration_s=duration_s)
    return Recording(out), t0


@pytest.fixture(scope="module")
def event_run(tmp_path_factory, simulated_config):
    s = 1_000_000_000
    rec, t0 = _record_events(tmp_path_factory.mktemp("events") / "run", simulated_config, 600.0, [
        lambda t0: SourceEvent("SETTLING", t0, "IEPE settling after START", source="daq", duration_s=5.0),
        lambda t0: SourceEvent("SETTLING", t0 + 300 * s, "after DEVICE_REGAINED", source="daq", duration_s=3.0),
        lambda t0: SourceEvent("MARK", t0 + 410 * s, "knock on the sensor", source="operator", tag="knock"),
        lambda t0: SourceEvent("MARK", t0 + 451 * s, "Fetești", source="operator", tag="station"),
    ])
    return rec, t0


def _seq_at(a, t_ns):
    return next(s for s in a.sequences if s.start_time_ns <= t_ns < s.start_time_ns + s.duration_s * 1e9)


def test_settling_and_marker_events_flag_their_sequences(event_run):
    rec, t0 = event_run
    assert {e.kind for e in rec.events} >= {"SETTLING", "MARK"}
    a = analyse(rec)
    s = 1_000_000_000
    assert "settling" in a.sequences[0].flags  # 0–5 s
    assert "settling" in _seq_at(a, t0 + 301 * s).flags  # 300–303 s
    assert "settling" not in _seq_at(a, t0 + 285 * s).flags and "settling" not in _seq_at(a, t0 + 325 * s).flags
    knocked = _seq_at(a, t0 + 410 * s)
    assert "marker" in knocked.flags and knocked.markers == ["knock"]
    station = _seq_at(a, t0 + 451 * s)  # a station mark is not a disturbance by default
    assert station.markers == ["station"] and "marker" not in station.flags
    assert sum("settling" in q.flags for q in a.sequences) == 2 and sum("marker" in q.flags for q in a.sequences) == 1
    assert a.quality["flag_counts"]["settling"] == 2 and a.quality["flag_counts"]["marker"] == 1
    # flagged sequences are kept out of the bins: every binned sequence is an unflagged one
    clean = [q for q in a.sequences if not q.flags and q.psd is not None and q.speed_kmh is not None]
    assert sum(b.sequences for b in a.bins) == len(clean)
    # the kinds to exclude are an option: "station" now flags, "knock" no longer does
    b = analyse(rec, AnalysisConfig(exclude_markers=("station",)))
    assert "marker" in _seq_at(b, t0 + 451 * s).flags and "marker" not in _seq_at(b, t0 + 410 * s).flags
    assert sum(x.sequences for x in b.bins) == sum(not q.flags and q.psd is not None and q.speed_kmh is not None
                                                   for q in b.sequences)


def test_exclude_markers_default_comes_from_the_recording(tmp_path, simulated_config, event_run):
    rec, _ = event_run
    assert rec.config["analysis"]["exclude_markers"] == ["knock"]


class KnockSource:
    """600 s of a quiet 0.05 m/s² ride-like sine, with handling knocks (20 m/s² spikes) at
    40–60 s while the train stands; no GPS (speed unknown: still counts for comfort)."""

    sample_rate_hz = 500.0

    def __init__(self):
        self.channels = (ChannelDescriptor(name="z"),)

    def open(self):
        pass

    def start(self, sink):
        fs, n = self.sample_rate_hz, 500
        sink(SourceEvent("MARK", T0 + 45 * 1_000_000_000, "sensor knocked", source="operator", tag="knock"))
        for k in range(int(600 * fs / n)):
            t = (k * n + np.arange(n)) / fs
            x = 0.05 * np.sin(2 * np.pi * 3.0 * t)
            if 40 <= t[0] < 60:
                x[::50] += 20.0
            sink(AccelBlock(k * n, T0 + int(k * n / fs * 1e9), T0 + int((k + 1) * n / fs * 1e9), fs, x[np.newaxis].astype(np.float32)))

    def stop(self):
        pass


def test_comfort_zones_leave_flagged_sequences_out(tmp_path, simulated_config):
    cfg = simulated_config()
    cfg = dataclasses.replace(cfg, channels=(dataclasses.replace(cfg.channels[0], name="z"),))
    Recorder(cfg, tmp_path / "knock", KnockSource(), None, clock=lambda: T0).run(duration_s=600.0)
    rec = Recording(tmp_path / "knock")
    a = analyse(rec)
    z0 = a.zones[0]
    assert z0.excluded_windows == 4 and z0.windows == 56  # the knocked 40–60 s sequence: 4 values of 5 s
    quiet = analyse(rec, AnalysisConfig(include_flagged=True)).zones[0]
    assert quiet.n_mvz > 10 * z0.n_mvz  # with the knocks in it the zone would read "uncomfortable"
    assert z0.to_json()["scale"] == "very comfortable" and quiet.to_json()["scale"] in ("uncomfortable", "very uncomfortable")


@pytest.mark.parametrize("kw, what", [
    ({"df_hz": 0.0}, "df_hz"), ({"sequence_s": -1.0}, "sequence_s"), ({"sequence_s": 5.0}, "shorter than one PSD segment"),
    ({"bounce_band_hz": (2.5, 0.8)}, "bounce_band_hz"), ({"bending_band_hz": (6.0, 80.0)}, "psd_max_hz"),
    ({"rms_band_hz": (1.0,)}, "rms_band_hz"), ({"bin_edges_kmh": (0.0, 50.0, 40.0)}, "bin_edges_kmh"),
    ({"bin_width_kmh": float("nan")}, "bin_width_kmh"), ({"ac_coupling_hz": -0.5}, "ac_coupling_hz"),
    ({"max_chain_correction": 0.5}, "max_chain_correction"), ({"min_prominence_db": -1.0}, "min_prominence_db"),
    ({"exclude_markers": ("",)}, "exclude_markers"), ({"timezone": "Mars/Olympus"}, "timezone"),
    ({"comfort_zone_s": 1.0}, "comfort_zone_s"),
])
def test_analysis_options_are_validated_in_the_config(kw, what):
    with pytest.raises(AnalysisError, match=what) as exc:
        AnalysisConfig(**kw)
    assert "\n" not in str(exc.value)


def test_lists_are_kept_as_tuples():
    c = AnalysisConfig(bounce_band_hz=[0.7, 2.6], bin_edges_kmh=[0, 50, 100], exclude_markers=["knock", "works"])
    assert c.bounce_band_hz == (0.7, 2.6) and c.bin_edges_kmh == (0, 50, 100) and hash(c)


def test_traceability_of_the_run(event_run):
    rec, t0 = event_run
    a = analyse(rec, AnalysisConfig(timezone="Europe/Bucharest"))
    t = a.traceability
    assert t["start_utc"].startswith("2024-06-14T06:30:00") and t["start_local"].startswith("2024-06-14T09:30:00+03:00")
    assert t["timezone"] == "Europe/Bucharest" and t["duration_s"] == pytest.approx(600.0, abs=0.01)
    assert t["software_version"].startswith("carbody") and t["format_version"]
    chain = t["chain"]["carbody_mid_z"]
    for key in ("sensor_model", "sensitivity", "sensitivity_units", "daq_module", "position_m", "axis", "polarity"):
        assert key in chain, key
    assert a.to_json()["traceability"] == t


def _with_rate(a, factor):
    """The same analysis as if recorded at a rate ``factor`` times the first's (grid scaled)."""
    return dataclasses.replace(a, sample_rate_hz=a.sample_rate_hz * factor, frequencies_hz=a.frequencies_hz * factor,
                               path=a.path + "-b")


def test_sessions_with_slightly_different_rates_are_pooled_on_one_grid(event_run):
    from processing.report.html import pooled_bins

    a = analyse(event_run[0])
    b = _with_rate(a, 431.678 / 431.668)
    freqs, bins, note = pooled_bins([a, b])
    assert len(freqs) == len(a.frequencies_hz) and "common frequency grid" in note
    assert sum(x.sequences for x in bins) == 2 * sum(x.sequences for x in a.bins)  # both sessions, not the first only
    with pytest.raises(AnalysisError, match="frequency grids differ"):
        pooled_bins([a, _with_rate(a, 1.01)])
    c = dataclasses.replace(a, config=dataclasses.replace(a.config, df_hz=0.2))
    with pytest.raises(AnalysisError, match="different df_hz"):
        pooled_bins([a, c])


def test_figures_with_degenerate_speed_ranges_say_so():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from processing.report.plots import speed_axis

    fig, ax = plt.subplots()
    assert speed_axis(ax, [3.0, 3.2, 2.9]) and ax.get_xlim() == (0.0, 20.0)  # every speed under walking pace
    assert speed_axis(ax, [120.0, 120.0]) and ax.get_xlim() == (110.0, 130.0)
    assert not speed_axis(ax, [None]) and "no sequence with a known speed" in ax.texts[-1].get_text()
    plt.close(fig)
