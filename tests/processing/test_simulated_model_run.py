"""The default simulated series 21-76 run against the thesis's measurement (section 8.2.3).

Data: SIMULATED by the realistic simulated train (vehicle model over a random track with
partially incoherent wheelset inputs, chain roll-off, noise floor, speed fluctuation, GPS
noise) with the parameter set ``series_21_76`` (logger/default.toml's [simulation]); recorded
through the real recorder, read back and analysed. The criteria are the thesis's qualitative
statements (issue 14): both peaks identified in every 10 km/h bin 30–150 km/h, bounce dominant
up to 60 km/h, bending dominant in the bin holding 140 km/h, raw r.m.s. of each bin at least
90 % of the bin below it.
"""

import numpy as np
import pytest

from gps.route import Route, SpeedProfile
from logger.reader import Recording
from logger.recorder import Recorder
from logger.simulate import SimulatedTrain
from processing.analysis.session import analyse
from processing.cli import model_waveform_factory

#: A plateau in every 10 km/h bin from 30 to 150 km/h.
CRUISE_KMH = tuple(range(35, 150, 10))
PLATEAU_MIN = 3.5


def local_identified_check(f, psd, f_mode, halfwidth_hz, band, threshold_db=3.0):
    """LOCAL stand-in for the analysis's ``<mode>_identified`` until it lands (issue 13): a
    real local maximum within ``halfwidth_hz`` of the mode's frequency, not on the window's
    edge, at least ``threshold_db`` above the higher of the minima either side of it in the
    mode's band. Returns (identified, level at the maximum)."""
    sel = np.flatnonzero((f >= f_mode - halfwidth_hz) & (f <= f_mode + halfwidth_hz))
    k = sel[np.argmax(psd[sel])]
    if k in (sel[0], sel[-1]):
        return False, float(psd[k])
    b = np.flatnonzero((f >= band[0]) & (f <= band[1]))
    floor = max(np.min(psd[b[0]:k + 1]), np.min(psd[k:b[-1] + 1]))
    return bool(10 * np.log10(psd[k] / floor) >= threshold_db), float(psd[k])


@pytest.fixture(scope="module")
def run_21_76(tmp_path_factory, simulated_config):
    limits = ((0.0, CRUISE_KMH[0] + 2),)
    km = 0.5
    for v_prev, v in zip(CRUISE_KMH, CRUISE_KMH[1:]):
        km += v_prev / 60 * PLATEAU_MIN
        limits += ((km, v + 2),)
    cfg = simulated_config()
    assert cfg.simulation.waveform == "model" and cfg.simulation.vehicle_params == "series_21_76"
    sim = cfg.simulation
    profile = SpeedProfile.build(Route(), limits, fluctuation_kmh=sim.speed_fluctuation_kmh, fluctuation_s=sim.speed_fluctuation_s,
                                 seed=sim.seed)
    train = SimulatedTrain(cfg, fast=True, waveform=model_waveform_factory(cfg), profile=profile)
    assert train.realistic
    out = tmp_path_factory.mktemp("model") / "run"
    duration = 60.0 * PLATEAU_MIN * len(CRUISE_KMH) + 120.0
    Recorder(cfg, out, train, train.gps_source(), clock=train.clock, queue_maxsize=512, fsync_interval_s=1.0).run(duration_s=duration)
    rec = Recording(out)
    return rec, analyse(rec), train


def test_recording_says_it_is_simulated_and_by_which_set(run_21_76):
    rec, a, train = run_21_76
    meta = rec.channel_metadata("carbody_mid_z")
    assert meta["params"] == "series_21_76" and meta["realistic"] == "true"
    assert float(meta["incoherent_ratio"]) == 4.0  # the set's [excitation]
    assert meta["chain_corners_hz"] == "0.5,0.484"
    assert a.chain.coupling.startswith("AC (simulated")
    assert a.chain.ac_coupling_source == "recorded" and a.chain.ac_coupling_hz == 0.5


def test_chapter_8_2_criteria(run_21_76):
    rec, a, train = run_21_76
    d = train.waveform.describe()
    f_bounce, f_bending = float(d["bounce_hz"]), float(d["bending_hz"])
    bins = {int(b.speed_min_kmh): b for b in a.bins if b.sequences >= 3}
    wanted = list(range(30, 150, 10))
    assert sorted(set(wanted) - set(bins)) == []  # every bin 30–150 km/h has sequences
    f = np.asarray(a.frequencies_hz)
    rows = {}
    for lo in wanted:
        b = bins[lo]
        ok_b, lev_b = local_identified_check(f, b.psd, f_bounce, 0.3, a.config.bounce_band_hz)
        ok_e, lev_e = local_identified_check(f, b.psd, f_bending, 0.35, a.config.bending_band_hz)
        dominant = None if not (ok_b or ok_e) else ("bounce" if ok_b and (not ok_e or lev_b >= lev_e) else "bending")
        rows[lo] = (ok_b, ok_e, dominant, lev_b / lev_e, b.rms_ms2)
    table = "\n".join(f"{lo}: {r}" for lo, r in rows.items())
    # 1. both peaks identified in every bin from 30 to 150 km/h
    assert all(r[0] and r[1] for r in rows.values()), table
    # 2. bounce dominant in the bins up to 60 km/h
    assert all(rows[lo][2] == "bounce" for lo in (30, 40, 50)), table
    # 3. bending dominant in the bin holding 140 km/h
    assert rows[140][2] == "bending", table
    # 4. raw r.m.s. of each bin at least 90 % of the bin below it
    r = [rows[lo][4] for lo in wanted]
    assert all(r[i + 1] >= 0.9 * r[i] for i in range(len(r) - 1)), table
    assert r[-1] > 2 * r[0]  # and it grows with speed overall (thesis figs. 8.5, 8.6)


def test_peaks_stand_at_the_modes_in_every_bin(run_21_76):
    # The incoherent wheelset inputs fill the geometric filter's notches: the bins' peaks stay
    # within 0.12 (bounce) and 0.15 Hz (bending) of the natural frequencies at every speed (the thesis: "stand out clearly").
    rec, a, train = run_21_76
    d = train.waveform.describe()
    for b in a.bins:
        if b.sequences >= 3 and 30 <= b.speed_min_kmh < 150:
            assert b.bounce_hz == pytest.approx(float(d["bounce_hz"]), abs=0.12), b.speed_min_kmh
            assert b.bending_hz == pytest.approx(float(d["bending_hz"]), abs=0.15), b.speed_min_kmh


def test_chapter_8_2_criteria_by_the_analysis_own_fields(run_21_76):
    """The same qualitative criteria judged by the analysis's own mode tracking (``<mode>_identified``,
    ``dominant`` as processing.analysis.session defines them), not a local peak test."""
    rec, a, train = run_21_76
    bins = {int(b.speed_min_kmh): b for b in a.bins if b.sequences >= 3}
    wanted = list(range(30, 150, 10))
    table = "\n".join(f"{lo}: bounce {bins[lo].bounce_identified} bending {bins[lo].bending_identified} "
                      f"dominant {bins[lo].dominant} rms {bins[lo].rms_ms2:.4f}" for lo in wanted if lo in bins)
    assert all(bins[lo].bounce_identified and bins[lo].bending_identified for lo in wanted), table
    assert all(bins[lo].dominant == "bounce" for lo in (30, 40, 50)), table
    assert bins[140].dominant == "bending", table
