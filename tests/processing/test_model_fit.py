"""``carbody model fit``: the vehicle model calibrated from a recording.

Data: SIMULATED — the realistic simulated train (logger/simulate.py with
processing/model/simulate.py) driven by a PERTURBED copy of the ``series_21_76`` set (EI, k_zc,
c_zc, zeta_structural and the track level changed by ±10–30 %), recorded through the real
recorder (--fast). The fit starts from the unperturbed ``series_21_76`` and sees only the
recording. Its forward model is not the simulator: it has no speed fluctuation inside a
sequence, no GPS noise, no settling, and averages the model over the sequences' mean speeds.
"""

import dataclasses
import json
import math
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest

from logger.config import load_config
from logger.recorder import Recorder
from logger.simulate import SimulatedTrain
from processing import AnalysisError
from processing.model.excitation import load_excitation
from processing.model.fit import fit_sessions, write_fit_toml
from processing.model.params import load_params
from processing.model.simulate import ModelWaveform, waveform_from_config

SET = Path(__file__).resolve().parents[2] / "processing" / "model" / "params" / "series_21_76.toml"
FITTED = ("EI", "k_zc", "c_zc", "zeta_structural", "track_level")
STIFFNESS = ("EI", "k_zc")


def perturbation(seed: int) -> dict[str, float]:
    """Factors of ±10–30 % with random signs, one per fitted parameter."""
    rng = np.random.default_rng(1000 + seed)
    return {n: float(1 + rng.choice([-1, 1]) * rng.uniform(0.10, 0.30)) for n in FITTED}


def perturbed_set(path: Path, factors: dict[str, float]) -> Path:
    out = []
    for line in SET.read_text(encoding="utf-8").splitlines():
        key = line.split("=")[0].strip()
        if "=" in line and not line.lstrip().startswith("#") and key in factors and key != "track_level":
            value = float(line.split("=")[1].split("#")[0])
            line = f"{key} = {value * factors[key]!r}"
        out.append(line)
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path


def record(out: Path, seed: int, params: Path, track_level: float, duration_s: float = 1200.0) -> Path:
    cfg, _ = load_config(None)
    cfg = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, seed=seed, vehicle_params=str(params),
                                                                  track_level=track_level))
    train = SimulatedTrain(cfg, fast=True, waveform=waveform_from_config(cfg), duration_s=duration_s)
    assert train.realistic
    Recorder(cfg, out, train, train.gps_source(), clock=train.clock, queue_maxsize=512, fsync_interval_s=1.0).run(duration_s=duration_s)
    return out


def fit_one(tmp: Path, seed: int):
    factors = perturbation(seed)
    truth_set = perturbed_set(tmp / f"truth{seed}.toml", factors)
    level = factors["track_level"] * load_excitation("series_21_76").track_level
    rec = record(tmp / f"run{seed}", seed, truth_set, level)
    result, start = fit_sessions([rec], params="series_21_76", names=FITTED)
    truth = load_params(truth_set)
    truths = {n: (level if n == "track_level" else getattr(truth, n)) for n in FITTED}
    return result, start, truths, rec


def check_recovery(result, truths):
    errors = {}
    for n in FITTED:
        p = result.parameters[n]
        assert p["fitted"], (n, result.unidentifiable)
        errors[n] = p["value"] / truths[n] - 1
    return errors


@pytest.fixture(scope="module")
def one_fit(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fit")
    return (*fit_one(tmp, 1), tmp)


def test_fit_recovers_perturbed_parameters_from_the_recording(one_fit):
    result, start, truths, rec, _ = one_fit
    errors = check_recovery(result, truths)
    for n, e in errors.items():
        assert abs(e) <= (0.05 if n in STIFFNESS else 0.15), (n, e, errors)
    covered = sum(result.parameters[n]["ci"][0] <= truths[n] <= result.parameters[n]["ci"][1] for n in FITTED)
    assert covered >= 4, result.parameters
    assert result.unidentifiable == []
    assert 0 < result.residual < 1.0
    # the starting set is really off: the fit moved every parameter towards the truth
    for n in FITTED:
        assert abs(result.parameters[n]["value"] - truths[n]) < abs(result.parameters[n]["start"] - truths[n])


def test_fitted_set_is_a_parameter_set_with_provenance(one_fit, tmp_path):
    result, start, truths, rec, _ = one_fit
    out = write_fit_toml(result, start, tmp_path / "fitted.toml")
    doc = tomllib.loads(out.read_text(encoding="utf-8"))
    prov = doc["provenance"]
    assert prov["sessions"] == [str(rec)] and prov["start_set"] == "series_21_76"
    assert prov["residual"] == pytest.approx(result.residual)
    for n in FITTED:
        assert prov["parameters"][n]["fitted"] is True
        assert prov["parameters"][n]["value"] == pytest.approx(result.parameters[n]["value"])
    # taken where a built-in set is: --params, simulation.vehicle_params (with its excitation)
    fitted = load_params(out)
    assert fitted.EI == pytest.approx(result.parameters["EI"]["value"])
    assert load_excitation(out).track_level == pytest.approx(result.parameters["track_level"]["value"])
    cfg, _ = load_config(None)
    cfg = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, vehicle_params=str(out)))
    w = waveform_from_config(cfg)
    assert isinstance(w, ModelWaveform) and w.track_level == pytest.approx(result.parameters["track_level"]["value"])


def test_cli_json_and_exit_codes(one_fit, carbody, env, tmp_path):
    _, _, _, rec, _ = one_fit
    r = subprocess.run([*carbody, "model", "fit", str(rec), "--fit", "EI,k_zc", "--json", "--out", str(tmp_path / "f.toml")],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {"schema_version", "parameters", "residual", "noise_floor", "poor_fit", "unidentifiable", "sessions"}
    assert out["schema_version"] == 1 and out["poor_fit"] is False and 0 < out["noise_floor"] < out["residual"] * 1.25
    assert set(out["parameters"]) == {"EI", "k_zc"}
    for p in out["parameters"].values():
        assert set(p) == {"value", "ci", "start", "fitted"} and p["ci"][0] <= p["value"] <= p["ci"][1]
    assert (tmp_path / "f.toml").is_file()
    bad = subprocess.run([*carbody, "model", "fit", str(rec), "--fit", "EI,stiffness"], capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "cannot fit 'stiffness'" in bad.stderr and "Traceback" not in bad.stderr
    missing = subprocess.run([*carbody, "model", "fit", str(tmp_path / "nothing")], capture_output=True, text=True, env=env)
    assert missing.returncode == 2 and "no such session" in missing.stderr


@pytest.mark.slow
def test_fit_from_the_published_reference_values_reaches_the_truths_minimum(one_fit):
    """Issue 22 item 6: the fitted parameters started at the reference set's values (k_zc there is
    0.39× this run's truth, c_zc 0.43×, EI 0.82×), the unfitted ones as simulated: the same
    minimum as started at the truth (0.5 % on every value), intervals covering the truth, the
    residual at the noise floor. Inputs: the truth set (unfitted values), the reference set's
    values of the fitted five; everything else is read from the recording."""
    _, _, truths, rec, tmp = one_fit
    truth_set = tmp / "truth1.toml"
    at_truth, _ = fit_sessions([rec], params=truth_set, names=FITTED)
    far, _ = fit_sessions([rec], params=truth_set, names=FITTED, start_from="reference")
    assert far.parameters["k_zc"]["start"] / truths["k_zc"] < 0.5  # really far
    for n in FITTED:
        assert far.parameters[n]["value"] == pytest.approx(at_truth.parameters[n]["value"], rel=5e-3), n
    covered = sum(far.parameters[n]["ci"][0] <= truths[n] <= far.parameters[n]["ci"][1] for n in FITTED)
    assert covered >= 4, far.parameters
    assert far.quality["poor_fit"] is False and far.quality["ratio"] < 1.1, far.quality
    # and from a corner of the factor-2 box around the truth (×2, ÷2 alternating; track level ×2)
    from logger.reader import Recording
    from processing.analysis.session import AnalysisConfig, analyse
    from processing.model.fit import bins_from_analyses, fit_bins

    a = analyse(Recording(rec), AnalysisConfig(df_hz=0.05))
    bins, f, corners, seg = bins_from_analyses([a])
    factor = dict(zip(FITTED, (2.0, 0.5, 2.0, 0.5, 2.0)))
    truth = load_params(truth_set)
    box = fit_bins(bins, f, start=truth.replace(**{n: truths[n] * factor[n] for n in FITTED if n != "track_level"}),
                   names=FITTED, excitation=dataclasses.replace(load_excitation("series_21_76"),
                                                                track_level=truths["track_level"] * 2.0),
                   corners_hz=corners, segment_s=seg, sequence_s=a.config.sequence_s)
    for n in FITTED:
        assert box.parameters[n]["value"] == pytest.approx(at_truth.parameters[n]["value"], rel=5e-3), n


@pytest.mark.slow
def test_a_fit_whose_unfitted_parameters_cannot_explain_the_data_says_so(one_fit):
    """The whole reference set as start (its masses, primary suspension and geometry unfitted): the
    residual is far above the noise floor (1.8× measured), so no intervals are reported."""
    _, _, _, rec, _ = one_fit
    poor, _ = fit_sessions([rec], params="reference", names=FITTED)
    assert poor.quality["poor_fit"] is True and poor.quality["ratio"] > 1.5, poor.quality
    assert "noise floor" in poor.quality["note"]
    assert all(p["ci"] is None for p in poor.parameters.values() if p["fitted"])
    assert poor.to_json()["poor_fit"] is True


def test_noise_floor_is_the_log_periodograms_spread():
    """ln of an average of n two-dof periodogram values has the spread √ψ′(n): the floor, checked
    against a χ² draw (4 × 10⁵ values: 1 % of the r.m.s. is 10 standard errors)."""
    from scipy.special import digamma
    from processing.model.fit import BinData, _Forward, noise_floor
    from processing.model.params import load_params as lp

    rng = np.random.default_rng(0)
    n = 6
    x = rng.chisquare(2, size=(400_000, n)).mean(axis=1) / 2
    spread = np.std(np.log(x) - (digamma(n) - np.log(n)))
    f = np.arange(0, 20, 0.05)
    bins = [BinData(0, 10, np.ones_like(f), np.full(n, 50.0))]
    fwd = _Forward(lp("series_21_76"), "flexible", "A", bins, f, (0.7, 16.0), 20.0, 0.0, (), load_excitation("series_21_76"),
                   ("EI",))
    assert noise_floor(fwd) == pytest.approx(spread, rel=0.01)


def test_a_narrow_session_keeps_what_it_cannot_constrain(tmp_path):
    # Five minutes at one speed: no speed range, so the incoherent part (whose notches move
    # with speed) is not fitted, and the primary suspension is hardly seen at mid-carbody.
    from gps.route import Route, SpeedProfile

    cfg, _ = load_config(None)
    profile = SpeedProfile.build(Route(), ((0.0, 102.0),))
    train = SimulatedTrain(cfg, fast=True, waveform=waveform_from_config(cfg), profile=profile, duration_s=330.0)
    out = tmp_path / "narrow"
    Recorder(cfg, out, train, train.gps_source(), clock=train.clock, queue_maxsize=512, fsync_interval_s=1.0).run(duration_s=330.0)
    result, _ = fit_sessions([out], names=("EI", "k_zc", "k_zb", "c_zb", "incoherent_ratio"))
    kept = {u["name"]: u["reason"] for u in result.unidentifiable}
    assert "incoherent_ratio" in kept and "speed bins" in kept["incoherent_ratio"]
    for name in kept:
        assert result.parameters[name]["fitted"] is False
        assert result.parameters[name]["value"] == result.parameters[name]["start"]
    assert result.parameters["EI"]["fitted"] and abs(result.parameters["EI"]["value"] / load_params("series_21_76").EI - 1) < 0.03


def test_unusable_input_is_refused(tmp_path):
    with pytest.raises(AnalysisError, match="cannot fit"):
        fit_sessions([tmp_path], names=("EI", "mass"))


@pytest.mark.slow
def test_ten_seeds_recovery_and_coverage(tmp_path):
    """Done-when of issue 14: ten seeds, each a new perturbation; stiffnesses within 5 %,
    damping and track level within 15 %, each nominal 95 % interval covering its truth in at
    least 8 of 10."""
    covered = {n: 0 for n in FITTED}
    worst = {n: 0.0 for n in FITTED}
    for seed in range(1, 11):
        result, _, truths, rec = fit_one(tmp_path, seed)
        errors = check_recovery(result, truths)
        for n in FITTED:
            worst[n] = max(worst[n], abs(errors[n]))
            lo, hi = result.parameters[n]["ci"]
            covered[n] += lo <= truths[n] <= hi
        shutil.rmtree(rec)  # keep the disk small over ten runs
    print("worst relative error", worst, "coverage", covered)
    for n in FITTED:
        assert worst[n] <= (0.05 if n in STIFFNESS else 0.15), (n, worst)
        assert covered[n] >= 8, (n, covered)
    assert not math.isnan(sum(worst.values()))


def test_report_shows_the_fitted_set_beside_its_start(one_fit, tmp_path):
    pytest.importorskip("matplotlib")
    from logger.reader import Recording
    from processing.analysis.session import analyse
    from processing.report.html import write_report

    result, start, _, rec, _ = one_fit
    fitted = write_fit_toml(result, start, tmp_path / "fitted.toml")
    page = write_report([analyse(Recording(rec))], tmp_path / "report", model_params=str(fitted)).read_text(encoding="utf-8")
    assert "Fitted model parameters" in page and "starting set series_21_76" in page and "fitted set fitted" in page
    for n in FITTED:
        assert f"<td>{n}</td>" in page
    for key in ("rms-vs-speed-fitted", "rms-vs-speed-start", "spectra-fitted", "spectra-start"):
        assert (tmp_path / "report" / f"fig-{key}.png").stat().st_size > 1000
    # a built-in set has no provenance: no fitted section
    plain = write_report([analyse(Recording(rec))], tmp_path / "plain", model_params="series_21_76").read_text(encoding="utf-8")
    assert "Fitted model parameters" not in plain
