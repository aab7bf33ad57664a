"""`carbody model` handlers, run stand-alone through processing.cli.model.main."""

import json
import subprocess
import sys

import pytest

from processing.cli.model import main, parse_speeds_kmh


def test_eigen_json(capsys):
    assert main(["eigen", "--json", "--params", "reference"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["schema_version"] == 1
    names = [m["name"] for m in out["modes"]]
    assert "carbody bounce" in names and "carbody bending" in names
    for m in out["modes"]:
        assert set(m) == {"name", "frequency_hz", "damping_ratio"}
    bounce = next(m for m in out["modes"] if m["name"] == "carbody bounce")
    assert bounce["frequency_hz"] == pytest.approx(1.17, rel=0.01)


def test_default_set_is_the_measured_car(capsys):
    """The model's default set is the one the simulator and the report use (series 21-76)."""
    assert main(["eigen", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["params"] == "series_21_76"
    from processing.model.matrices import VehicleModel
    from processing.model.params import load_params
    from processing.model.response import find_mode, modes

    bounce = next(m for m in out["modes"] if m["name"] == "carbody bounce")
    expected = find_mode(modes(VehicleModel(load_params("series_21_76"))), "carbody bounce").frequency_hz
    assert bounce["frequency_hz"] == pytest.approx(expected, abs=1e-5)


def test_frf_and_psd_take_several_speeds(capsys):
    assert main(["frf", "--speed", "60,120", "--json", "--n", "30"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["speed_kmh"] == [60.0, 120.0]
    mag = out["magnitude"]
    assert len(mag) == 2 and len(mag[0]) == 1 and len(mag[0][0]) == 30
    assert mag[0][0] != mag[1][0]  # geometric filtering differs between the speeds
    assert main(["psd", "--speed", "100:200:50", "--n", "20"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "100kmh,x=0m" in lines[1] and "200kmh,x=0m" in lines[1] and len(lines) == 2 + 20


def test_eigen_has_no_plot_option(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eigen", "--plot", "x.png"])
    assert exc.value.code == 2


def test_eigen_with_overrides_and_variants(capsys):
    assert main(["eigen", "--json", "--params", "reference", "--suspension", "C", "--track", "elastic", "--set", "k_xc=20e6"]) == 0
    out = json.loads(capsys.readouterr().out)
    pitch = next(m for m in out["modes"] if m["name"] == "carbody pitch")
    assert pitch["frequency_hz"] == pytest.approx(1.89, rel=0.02)
    assert any(m["name"].startswith("wheelset on track") for m in out["modes"])


def test_rms_table_and_json(capsys):
    assert main(["rms", "--params", "series_21_76", "--speed", "60:140:40", "--point", "middle", "--point", "bogie1"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if not ln.startswith("#")]
    assert len(lines) == 1 + 3
    assert main(["rms", "--speed", "100,200", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["rms_mps2"]) == 1 and len(out["rms_mps2"][0]) == 2
    assert out["speed_kmh"] == [100.0, 200.0]
    assert all(0.01 < x < 2.0 for x in out["rms_mps2"][0] + out["rms_wb_mps2"][0])


def test_psd_and_frf_json(capsys):
    assert main(["psd", "--speed", "160", "--json", "--n", "50", "--irregularity", "FRA_4"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["f_hz"]) == 50 and len(out["psd"][0]) == 50 and min(out["psd"][0]) >= 0
    assert main(["frf", "--speed", "120", "--json", "--n", "20", "--quantity", "displacement", "--point", "-9.5"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["points_m"] == [-9.5]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["eigen", "--set", "bogus=1"], "unknown parameter 'bogus'"),
        (["eigen", "--set", "m_b=0"], "m_b must be > 0"),
        (["eigen", "--set", "k_zc=-3"], "k_zc must be > 0"),
        (["psd", "--speed", "0"], "speed must be > 0"),
        (["rms", "--speed", "0:100:10"], "speed must be > 0"),
        (["frf", "--point", "14"], "outside the carbody"),
        (["frf", "--point", "roof"], "--point expects"),
        (["eigen", "--params", "/no/such.toml"], "cannot read parameter file"),
        (["psd", "--speed", "1:200:1"], "at most 50 speeds"),
    ],
)
def test_bad_input_one_line_exit_2(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("carbody: error: ") and message in err
    assert err.count("\n") == 1


def test_module_entry_point_runs():
    r = subprocess.run([sys.executable, "-m", "processing.cli.model", "eigen", "--params", "reference", "--set", "EI=-1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.strip() == "carbody: error: parameter EI must be > 0, got -1"
    assert "Traceback" not in r.stderr


def test_register_adds_model_subcommand(capsys):
    import argparse

    from processing.cli.model import register

    top = argparse.ArgumentParser(prog="carbody")
    sub = top.add_subparsers(dest="command")
    register(sub)
    args = top.parse_args(["model", "eigen", "--json", "--carbody", "rigid"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert not any(m["name"].startswith("carbody bending") for m in out["modes"])


def test_speed_parsing():
    assert parse_speeds_kmh("20:60:20").tolist() == [20.0, 40.0, 60.0]
    assert parse_speeds_kmh("100,140").tolist() == [100.0, 140.0]


def test_plot(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "psd.png"
    assert main(["psd", "--speed", "140", "--n", "100", "--plot", str(out)]) == 0
    assert out.stat().st_size > 1000
