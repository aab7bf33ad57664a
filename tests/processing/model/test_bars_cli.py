"""`carbody model ... --bars`, `--bogies`, `--set bars.*` and `bars-study`."""

import json

import numpy as np
import pytest

from processing.model.bars import BarParams
from processing.model.matrices import beam_model
from processing.cli.model import main
from processing.model.response import accelerance, find_mode, modes


def _eigen(capsys, *argv):
    assert main(["eigen", "--json", "--params", "reference", *argv]) == 0
    return {m["name"]: m["frequency_hz"] for m in json.loads(capsys.readouterr().out)["modes"]}


def test_eigen_with_bars(capsys):
    none = _eigen(capsys)
    non = _eigen(capsys, "--bars", "non-inertia")
    assert none["carbody bending"] == pytest.approx(8.01, rel=0.01)
    assert non["carbody bending"] == pytest.approx(14.1, rel=0.02)
    ine = _eigen(capsys, "--bars", "inertia", "--set", "bars.k_z=1e7", "--suspension", "C", "--fmax", "100")
    assert ine["bar bounce"] == pytest.approx(11.18, rel=0.02) and ine["bar pitch"] == pytest.approx(40.29, rel=0.02)
    assert ine["bar bending"] == pytest.approx(58.55, rel=0.02)


def test_set_bar_parameters_and_inf(capsys):
    stiff = _eigen(capsys, "--bars", "inertia", "--bogies", "imposed", "--set", "bars.k_z=1e11", "--set", "bars.K=inf")
    soft = _eigen(capsys, "--bars", "inertia", "--bogies", "imposed", "--set", "bars.k_z=1e11", "--set", "bars.K=0.5")
    assert stiff["carbody bending"] == pytest.approx(13.56, rel=0.02)
    assert soft["carbody bending"] == pytest.approx(9.23, rel=0.02)
    longer = _eigen(capsys, "--bars", "non-inertia", "--set", "bars.l=6.88", "--set", "bars.h=1.4", "--set", "L=26.4")
    assert longer["carbody bending"] > _eigen(capsys, "--bars", "non-inertia")["carbody bending"]


def test_json_header_records_the_bars(capsys):
    assert main(["rms", "--params", "reference", "--bars", "inertia", "--speed", "100,200", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["bars"] == "inertia" and out["bogies"] == "dynamic"
    assert out["bar_params"]["K"] is None and out["bar_params"]["l"] == 5.28  # inf as null in JSON
    assert len(out["comfort_index"][0]) == 2
    assert out["comfort_index"][0][0] == pytest.approx(6 * out["rms_wb_mps2"][0][0])


def test_bars_reduce_the_mid_carbody_psd_at_the_bending(capsys):
    def psd(*extra):
        assert main(["psd", "--params", "reference", "--speed", "200", "--fmin", "7", "--fmax", "9", "--n", "21", "--json", *extra]) == 0
        return np.array(json.loads(capsys.readouterr().out)["psd"][0])

    assert psd("--bars", "non-inertia").sum() < 0.2 * psd().sum()  # power around the 8-Hz bending


@pytest.mark.parametrize("argv, message", [
    (["eigen", "--bars", "inertia", "--set", "bars.k_z=0"], "bars.k_z must be > 0"),
    (["eigen", "--bars", "inertia", "--set", "bars.l=-5"], "bars.l must be > 0"),
    (["eigen", "--bars", "inertia", "--set", "bars.l=30"], "not shorter than the carbody"),
    (["eigen", "--bars", "inertia", "--set", "bars.offset=12"], "outside the carbody"),
    (["eigen", "--bars", "inertia", "--set", "bars.stiffness=1"], "unknown bar parameter bars.stiffness"),
    (["eigen", "--bars", "inertia", "--set", "bars.k_z=inf"], "inf only for bars.K"),
    (["eigen", "--bars", "inertia", "--set", "bars.K=abc"], "is not a number"),
    (["eigen", "--set", "bars.k_z=1e9"], "needs --bars"),
    (["eigen", "--bogies", "imposed", "--track", "elastic"], "rigid track"),
    (["eigen", "--bars", "inertia", "--carbody", "rigid"], "flexible carbody"),
    (["eigen", "--set", "l=5"], "unknown parameter 'l'"),
    (["bars-study", "--param", "bars.nope", "--values", "1"], "--param expects a bar parameter"),
    (["bars-study", "--param", "k_z", "--values", "1"], "--param expects a bar parameter"),
    (["bars-study", "--values", "1e7,x"], "--values expects"),
    (["bars-study", "--param", "bars.l", "--values", "5,40"], "not shorter than the carbody"),
    (["bars-study", "--bars", "none"], "needs --bars"),
])
def test_bad_input_one_line_exit_2(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("carbody: error: ") and message in err and err.count("\n") == 1


def test_bars_study_table_json_and_plot(capsys, tmp_path):
    argv = ["bars-study", "--params", "reference", "--param", "bars.K", "--values", "inf,1,0.5", "--speeds", "176,250"]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["param"] == "bars.K" and [r["value"] for r in out["rows"]] == [None, 1.0, 0.5]
    bend = [r["bending_hz"] for r in out["rows"]]
    assert bend[0] > bend[1] > bend[2] > out["without_bars"]["bending_hz"]
    assert all(0 < x < 1.2 for r in out["rows"] for x in r["rms_ratio"])
    pytest.importorskip("matplotlib")
    png = tmp_path / "study.png"
    assert main([*argv, "--plot", str(png)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0].startswith("# bars-study of bars.K") and len([ln for ln in text if not ln.startswith("#")]) == 1 + 1 + 3
    assert png.stat().st_size > 5000


def test_force_accelerance_of_a_free_free_beam():
    """The lab bench's model: a beam on two soft supports driven at one end; the accelerance
    peaks at the beam's bending (free-free, the supports barely shift it) and the bars raise it."""
    beam = dict(length=2.64, mass=20.0, EI=2.0e4, zeta=0.02, support_k=2e3, support_c=5.0, support_x=0.6)
    m = beam_model(**beam)
    f_bend = find_mode(modes(m), "carbody bending").frequency_hz
    assert f_bend == pytest.approx(m.bending_free_free_hz, rel=0.01)
    f = np.linspace(2, 60, 5801)
    H = accelerance(m, f, -1.32, (0.0, 1.32))
    assert f[np.argmax(np.abs(H[0]) * (f > 10))] == pytest.approx(f_bend, abs=0.05)
    # reciprocity: drive at A, measure at B equals drive at B, measure at A
    np.testing.assert_allclose(H[1], accelerance(m, f, 1.32, (-1.32,))[0], rtol=1e-9)
    # far above every mode the beam is a free mass for the drive point: |a/F| -> 1/m + x²/J + X(x)²/m
    hi = accelerance(m, [2000.0], -1.32, (-1.32,))[0, 0]
    expect = 1 / 20.0 + 1.32**2 / (20.0 * 2.64**2 / 12) + float(m.mode.shape(-1.32)) ** 2 / 20.0
    assert abs(hi) == pytest.approx(expect, rel=0.02)
    bars = BarParams(k_z=1e7, K=float("inf"), r_theta=0.0127, l=0.6, h=0.06, d=0.008, E=2.1e11, density=7850, zeta=0.005)
    mb = beam_model(**beam, bars="inertia", bar_params=bars)
    fb = find_mode(modes(mb), "carbody bending").frequency_hz
    assert fb > 1.2 * f_bend
    Hb = accelerance(mb, f, -1.32, (0.0,), on="carbody")
    assert f[np.argmax(np.abs(Hb[0]) * (f > 10))] == pytest.approx(fb, abs=0.05)
    assert accelerance(mb, f[:5], -1.32, (0.0,), on="bars").shape == (1, 5)


def test_beam_modes_option_gives_the_converged_beam(capsys):
    """--beam-modes N: the thesis's one-bending-mode method (N = 1) against the converged beam.
    Without bars the first bending does not move with N (the free-free modes are orthogonal and the
    supports barely couple them); with the bars' end moments it falls from 14.05 Hz towards ~10.3 Hz."""
    def bending(*extra):
        assert main(["eigen", "--params", "reference", "--bogies", "imposed", "--json", *extra]) == 0
        doc = json.loads(capsys.readouterr().out)
        return doc, min(m["frequency_hz"] for m in doc["modes"] if m["name"].startswith("carbody bending"))

    doc1, f1 = bending("--bars", "non-inertia")
    doc20, f20 = bending("--bars", "non-inertia", "--beam-modes", "20")
    _, g12 = bending("--bars", "non-inertia", "--beam-modes", "12")
    _, n1 = bending()
    _, n20 = bending("--beam-modes", "20")
    assert doc1["beam_modes"] == 1 and doc20["beam_modes"] == 20
    assert f1 == pytest.approx(14.05, rel=0.002)
    assert 10.0 < f20 < 10.6 and g12 - f20 < 0.15  # converging from above (a Ritz basis)
    assert n20 == pytest.approx(n1, rel=0.002)
    assert main(["eigen", "--beam-modes", "0"]) == 2
    assert "--beam-modes" in capsys.readouterr().err
