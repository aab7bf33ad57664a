"""Bad input anywhere: one clear line on stderr, exit status 2, never a traceback."""

import json
import subprocess
from pathlib import Path

import pytest

from processing.cli import main

DATA = Path(__file__).parent / "data"


def run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, needle):
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("carbody: error: ")
    assert needle in lines[0]
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def good_part(tmp_path_factory, record_fast):
    out = tmp_path_factory.mktemp("cli") / "s"
    record_fast(out, 25.0)
    return out / "part-0000.mcap"


def bad_inputs(tmp, good_part):
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "noise.mcap").write_bytes(bytes(range(256)) * 10)
    (tmp / "cut.mcap").write_bytes(good_part.read_bytes()[:40])
    (tmp / "nothing").mkdir()
    (tmp / "nothing" / "notes.txt").write_text("no parts here")
    return {
        "missing": (tmp / "nope", "no such file or folder"),
        "empty": (tmp / "empty.mcap", "empty file"),
        "corrupt": (tmp / "noise.mcap", "not an MCAP file"),
        "truncated": (tmp / "cut.mcap", "not a carbody recording"),
        "foreign": (DATA / "mcap-conformance" / "OneMessage.mcap", "not a carbody recording"),
        "folder without recordings": (tmp / "nothing", "no recording here"),
    }


@pytest.mark.parametrize("case", ["missing", "empty", "corrupt", "truncated", "foreign", "folder without recordings"])
@pytest.mark.parametrize("command", ["info", "analyse"])
def test_bad_recording(capsys, tmp_path, good_part, case, command):
    path, needle = bad_inputs(tmp_path, good_part)[case]
    rc, out, err = run(capsys, command, str(path))
    assert_one_line_error(rc, err, needle)


@pytest.mark.parametrize("text,needle", [
    ("[recorder]\npart_minute = 5\n", "recorder.part_minute: unknown field"),
    ("[daq]\nsample_rate_hz = \"2k\"\n", "daq.sample_rate_hz: expected a number"),
    ("[[channels]]\nsensitivity_mv_per_ms2 = -1.0\n", "must be > 0"),
    ("not toml at all [", "not valid TOML"),
])
def test_bad_configuration(capsys, tmp_path, text, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc, out, err = run(capsys, "record", "--simulate", "--fast", "--duration", "1", "--config", str(cfg), "--out", str(tmp_path / "s"))
    assert_one_line_error(rc, err, needle)
    assert not (tmp_path / "s").exists()


def test_existing_session_folder_is_refused(capsys, tmp_path):
    (tmp_path / "s").mkdir()
    rc, out, err = run(capsys, "record", "--simulate", "--fast", "--duration", "1", "--out", str(tmp_path / "s"))
    assert_one_line_error(rc, err, "already exists")
    assert list((tmp_path / "s").iterdir()) == []


@pytest.mark.parametrize("argv,needle", [
    (["record", "--duration", "5"], "--simulate or --daq"),
    (["record", "--simulate", "--fast", "--duration", "-3"], "--duration must be > 0"),
    (["analyse", "--df", "0", "X"], "analysis option df_hz: must be a number > 0"),
])
def test_bad_arguments(capsys, tmp_path, argv, needle):
    rc, out, err = run(capsys, *[a if a != "X" else str(tmp_path) for a in argv])
    assert_one_line_error(rc, err, needle)


def test_info_json_of_a_good_part(capsys, good_part):
    rc, out, err = run(capsys, "info", str(good_part), "--json")
    assert rc == 0
    info = json.loads(out)
    assert info["recovered"] is False and info["exit_status"] == "success"
    ch = info["channels"][0]
    assert ch["topic"] == "/accel/carbody_mid_z" and ch["sample_rate_hz"] == 2000.0 and ch["lost_samples"] == 0
    assert ch["samples"] >= 25 * 2000 and info["duration_s"] == ch["samples"] / 2000
    assert info["gps"]["fixes"] >= 25 and info["gps"]["valid_fixes"] == info["gps"]["fixes"]


def test_analyse_json_fields(capsys, good_part):
    rc, out, err = run(capsys, "analyse", str(good_part.parent), "--json")
    assert rc == 0
    doc = json.loads(out)
    assert doc["schema_version"] == 1 and doc["errors"] == [] and len(doc["analyses"]) == 1
    a = doc["analyses"][0]
    seq = a["sequences"][0]
    for key in ("start_utc", "duration_s", "speed_kmh", "rms_ms2", "bounce_hz", "bending_hz", "flags"):
        assert key in seq
    assert seq["duration_s"] == 20.0
    assert isinstance(a["bins"], list)


def test_a_traceback_never_reaches_the_user(tmp_path, carbody, env):
    (tmp_path / "x.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 100)
    r = subprocess.run([*carbody, "analyse", str(tmp_path / "x.mcap")], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.count("\n") == 1


# ---- one dispatcher, one error policy (docs/cli.md) -----------------------------------------

@pytest.mark.parametrize("argv,needle", [
    (["record", "--gps-rate", "3", "--simulate"], "invalid choice: 3"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    (["analyse"], "the following arguments are required: PATH"),
    (["info", "a", "--no-such-option"], "unrecognized arguments: --no-such-option"),
])
def test_argparse_errors_are_one_line_exit_2(capsys, argv, needle):
    rc, out, err = run(capsys, *argv)
    assert_one_line_error(rc, err, needle)
    assert "usage:" not in err


def test_version(capsys):
    from importlib.metadata import version

    rc, out, err = run(capsys, "--version")
    assert rc == 0 and out.strip() == f"carbody {version('carbody')}"


def test_warnings_carry_no_module_name(capsys):
    import logging

    from processing.cli import _setup_logging

    _setup_logging(False)
    logging.getLogger("logger.recorder").warning("GPS receiver not found")
    assert capsys.readouterr().err == "carbody: warning: GPS receiver not found\n"
    _setup_logging(True)
    logging.getLogger("logger.recorder").warning("GPS receiver not found")
    assert capsys.readouterr().err == "carbody: warning: logger.recorder: GPS receiver not found\n"
    _setup_logging(False)


def test_an_internal_error_is_exit_3_one_line(capsys, monkeypatch):
    import processing.cli.analyse as analyse_cli

    def broken(args):
        raise ValueError("write to closed file")  # a bug, not the user's input: never exit 2

    monkeypatch.setattr(analyse_cli, "cmd_analyse", broken)
    rc, out, err = run(capsys, "analyse", "x")
    assert rc == 3 and err.count("\n") == 1
    assert err.startswith("carbody: internal error: ValueError: write to closed file") and "Traceback" not in err


def test_duration_nan_refused_and_inf_records_until_stopped(capsys, tmp_path, carbody, env):
    import signal
    import time

    rc, out, err = run(capsys, "record", "--simulate", "--fast", "--duration", "nan", "--out", str(tmp_path / "n"))
    assert_one_line_error(rc, err, "--duration must be > 0")
    assert not (tmp_path / "n").exists()
    p = subprocess.Popen([*carbody, "record", "--simulate", "--fast", "--quiet", "--duration", "inf", "--out", str(tmp_path / "s")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob("s/part-*.mcap")) and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert "abort" in out and "Traceback" not in err


def test_analyse_json_has_one_shape_for_one_or_many(capsys, good_part):
    one = json.loads(run(capsys, "analyse", str(good_part), "--json")[1])
    rc, out, err = run(capsys, "analyse", str(good_part), str(good_part.parent), "--json", "--jobs", "1")
    two = json.loads(out)
    assert rc == 0 and set(one) == set(two) == {"schema_version", "analyses", "errors"}
    assert len(one["analyses"]) == 1 and len(two["analyses"]) == 2
    assert two["analyses"][0]["sequences"] == one["analyses"][0]["sequences"]


def test_analyse_json_lists_the_sessions_that_failed(capsys, tmp_path, good_part):
    rc, out, err = run(capsys, "analyse", str(good_part), str(tmp_path / "nope"), "--json", "--jobs", "1")
    doc = json.loads(out)
    assert rc == 2 and len(doc["analyses"]) == 1
    assert doc["errors"][0]["path"] == str(tmp_path / "nope") and "no such file or folder" in doc["errors"][0]["error"]


def test_info_json_has_a_schema_version(capsys, good_part):
    assert json.loads(run(capsys, "info", str(good_part), "--json")[1])["schema_version"] == 2


def test_band_options_take_lo_colon_hi_and_the_old_comma(capsys, good_part):
    from processing.cli.common import parse_band

    assert parse_band("0.8:2.5", "--bounce-band") == parse_band("0.8,2.5", "--bounce-band") == (0.8, 2.5)
    rc, out, err = run(capsys, "analyse", str(good_part), "--rms-band", "20:0.5")
    assert_one_line_error(rc, err, "analysis option rms_band_hz: must be (low, high) in Hz with 0 <= low < high")


def test_modal_segment_option_reaches_the_analysis(good_part, capsys):
    from processing.cli.common import analysis_config
    from processing.cli import build_parser

    args = build_parser().parse_args(["analyse", str(good_part), "--modal-segment", "0"])
    assert analysis_config(args).modal_segment_s == 0.0
    rc, out, err = run(capsys, "analyse", str(good_part), "--modal-segment", "5")
    assert_one_line_error(rc, err, "analysis option modal_segment_s: 5 s is shorter than a sequence")


def test_help_defaults_are_the_analysis_defaults():
    # The CLI passes only what the user gives; the figures its help shows must be AnalysisConfig's.
    import re

    from processing.analysis.session import AnalysisConfig
    from processing.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    helps = {a.dest: a.help for a in sub.choices["analyse"]._actions}
    c = AnalysisConfig()
    expect = {"sequence": c.sequence_s, "df": c.df_hz, "bin_width": c.bin_width_kmh, "max_speed_gap": c.max_speed_gap_s,
              "max_speed_range": c.max_speed_range_kmh}
    for dest, value in expect.items():
        assert float(re.search(r"default ([0-9.]+)\)", helps[dest])[1]) == value, dest
    assert float(re.search(r"default ([0-9.]+);", helps["modal_segment"])[1]) == c.modal_segment_s
    for dest, value in {"bounce_band": c.bounce_band_hz, "bending_band": c.bending_band_hz, "rms_band": c.rms_band_hz}.items():
        lo, hi = re.search(r"default ([0-9.]+):([0-9.]+)\)", helps[dest]).groups()
        assert (float(lo), float(hi)) == value, dest


def test_output_survives_a_cp1252_stream(tmp_path, carbody, env, record_fast):
    # A Windows console or a redirected stream in cp1252 cannot encode "ș", "ζ" or "→".
    import dataclasses

    from logger.config import load_config

    cfg, _ = load_config(None)
    cfg = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, label="București → Constanța, ζ 0.02"))
    record_fast(tmp_path / "s", 2.0, cfg)
    e = dict(env, PYTHONIOENCODING="cp1252")
    r = subprocess.run([*carbody, "info", str(tmp_path / "s")], capture_output=True, env=e)
    assert r.returncode == 0, r.stderr
    text = r.stdout.decode("cp1252")
    assert "Bucure\\u0219ti \\u2192 Constan\\u021ba, \\u03b6 0.02" in text
    r = subprocess.run([*carbody, "info", str(tmp_path / "nope")], capture_output=True, env=e)
    assert r.returncode == 2 and b"Traceback" not in r.stderr


def test_progress_is_quiet_when_not_a_terminal():
    import io

    from processing.analysis.batch import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    quiet, tty = io.StringIO(), Tty()
    for stream in (quiet, tty):
        with Progress("analysing", 100, stream=stream) as bar:
            for i in range(0, 101, 10):
                bar(i, 100)
    assert quiet.getvalue() == ""
    assert "analysing:" in tty.getvalue() and "/100 [" in tty.getvalue()


# ---- outputs are never destroyed (processing/output.py) -------------------------------------

def test_analyse_out_refuses_a_non_empty_folder_and_force_replaces_its_tables(capsys, tmp_path, good_part):
    out = tmp_path / "tables"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    rc, _, err = run(capsys, "analyse", str(good_part), "--out", str(out))
    assert_one_line_error(rc, err, "already exists and is not empty; use --force")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    rc, o, err = run(capsys, "analyse", str(good_part), "--out", str(out), "--force")
    assert rc == 0 and f"tables written to {out}" in o
    names = sorted(p.name for p in out.iterdir())
    assert "notes.txt" in names and "bins.csv" in names and "sequences.parquet" in names


@pytest.mark.parametrize("command", ["analyse", "report"])
def test_no_output_inside_a_session(capsys, good_part, command):
    session = good_part.parent
    before = sorted(p.name for p in session.iterdir())
    for target in (session, session / "out"):
        rc, _, err = run(capsys, command, str(session), "--out", str(target), "--force")
        assert_one_line_error(rc, err, "a session is never written to")
    assert sorted(p.name for p in session.iterdir()) == before


def test_report_refuses_an_existing_report_and_force_rewrites_it(capsys, tmp_path, good_part):
    out = tmp_path / "report"
    out.mkdir()
    (out / "report.html").write_text("last week's report")
    rc, _, err = run(capsys, "report", str(good_part.parent), "--out", str(out), "--no-model")
    assert_one_line_error(rc, err, "already exists and is not empty")
    assert (out / "report.html").read_text() == "last week's report"
    rc, o, err = run(capsys, "report", str(good_part.parent), "--out", str(out), "--no-model", "--force")
    assert rc == 0 and f"report written to {out}" in o
    assert "<html" in (out / "report.html").read_text()


@pytest.mark.parametrize("command", [["record", "--simulate"], ["import", "--accel", "a.csv", "--out", "s"]])
def test_record_and_import_take_no_force(capsys, command):
    rc, _, err = run(capsys, *command, "--force")
    assert_one_line_error(rc, err, "unrecognized arguments: --force")


def test_info_shows_start_chain_route_and_software(capsys, tmp_path, record_fast, simulated_config):
    cfg = simulated_config(session={"route": "Ruse – Giurgiu", "vehicle": "21-76 car 5"})
    import dataclasses

    ch = dataclasses.replace(cfg.channels[0], sensor_serial="3012", calibration_date="2024-03-01", sensitivity_mv_per_ms2=10.21,
                             range_ms2=490.0)
    cfg = dataclasses.replace(cfg, channels=(ch,))
    record_fast(tmp_path / "s", 2.0, cfg)
    rc, out, err = run(capsys, "info", str(tmp_path / "s"), "--json")
    info = json.loads(out)
    assert (info["route"], info["vehicle"]) == ("Ruse – Giurgiu", "21-76 car 5")
    assert info["start_utc"] == "2024-06-14T06:30:00.000Z" and info["software_version"].startswith("carbody ")
    k = info["channels"][0]["chain"]
    assert (k["sensor_serial"], k["calibration_date"], float(k["sensitivity"]), k["range_ms2"]) == ("3012", "2024-03-01", 10.21, 490.0)
    rc, out, err = run(capsys, "info", str(tmp_path / "s"))
    assert "start 2024-06-14T06:30:00.000Z (local " in out and "s/n 3012" in out and "calibrated 2024-03-01" in out


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_anywhere_on_the_line(capsys, good_part, where):
    # --debug is the program's option: before the command or after it, never "unrecognized".
    def line(*words):
        return ["--debug", *words] if where == "before" else [*words, "--debug"]

    rc, out, err = run(capsys, *line("info", str(good_part), "--json"))
    assert rc == 0 and json.loads(out)["channels"][0]["samples"] > 0
    assert "unrecognized arguments" not in err
    for cmd in (["analyse"], ["report", "--out", "x"], ["export", "--format", "csv", "--out", "x.csv"], ["replay"]):
        rc, out, err = run(capsys, *line(*cmd, "/no/such/session"))
        assert rc == 2 and "unrecognized arguments" not in err, (cmd, err)
        assert err.strip().splitlines()[-1].startswith("carbody: error: ")
    for cmd in (["model", "eigen", "--json"], ["gps", "--file", str(DATA / "gpsd" / "neo-m8n.log"), "--json"]):
        rc, out, err = run(capsys, *line(*cmd))
        assert rc == 0 and "unrecognized arguments" not in err, (cmd, err)


def test_debug_keeps_bad_input_exit_2_and_shows_an_internal_error(capsys, monkeypatch):
    import processing.cli.analyse as analyse_cli

    rc, out, err = run(capsys, "analyse", "x", "--no-such-option", "--debug")
    assert_one_line_error(rc, err, "unrecognized arguments: --no-such-option")

    def broken(args):
        raise ValueError("write to closed file")

    monkeypatch.setattr(analyse_cli, "cmd_analyse", broken)
    rc, out, err = run(capsys, "analyse", "x", "--debug")
    assert rc == 3 and "Traceback" in err and err.strip().splitlines()[-1].startswith("carbody: internal error: ValueError")


def test_debug_after_a_double_dash_is_an_argument():
    from processing.cli import split_debug

    assert split_debug(["mark", "S", "--debug"]) == (["mark", "S"], True)
    assert split_debug(["mark", "S", "--", "--debug"]) == (["mark", "S", "--", "--debug"], False)


def test_every_command_module_registers_the_help_the_dispatcher_lists():
    # `carbody --help` lists COMMANDS without importing the modules: each module's own help must
    # be the one listed, and every command a module registers must be in the list.
    from processing.cli import ALIASES, COMMANDS, build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert set(sub.choices) - set(ALIASES) == set(COMMANDS)
    assert helps == {name: text for name, (_, text) in COMMANDS.items()}
    assert [a.dest for a in sub._choices_actions] == list(COMMANDS)


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["analyse", "--help"]])
def test_start_up_imports_no_command_module_it_does_not_run(argv):
    # The start-up cost is what is imported: --version and --help import no command module and
    # not numpy; a command's --help imports that command's module only.
    import sys

    code = ("import sys\nfrom processing.cli import main\ntry:\n    main(%r)\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'logger', 'gps', 'processing')))" % argv)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    loaded = set(eval(out.stdout.strip().splitlines()[-1]))
    assert "numpy" not in loaded
    commands = {m for m in loaded if m.startswith("processing.cli.") or m in ("logger.cli", "logger.info_cli", "logger.check", "gps.cli")}
    assert commands == ({"processing.cli.analyse", "processing.cli.common"} if argv[0] == "analyse" else set())


# ---- issue 21, item 5: the small traps ------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]


def _subparsers(parser):
    import argparse

    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def test_help_lists_every_model_subcommand(capsys):
    from processing.cli import build_parser

    model = _subparsers(build_parser()).choices["model"]
    names = list(_subparsers(model).choices)
    assert {"eigen", "frf", "psd", "rms", "bars-study", "accelerance", "fit"} <= set(names)
    rc, out, _ = run(capsys, "--help")
    assert rc == 0
    import re

    model_line = " ".join(re.split(r"\n    (?=\S)", out[out.index("\n    model") + 1:])[0].split())  # its wrapped entry
    assert all(n in model_line for n in names), model_line
    rc, out, _ = run(capsys, "model", "--help")
    assert rc == 0 and all(n in out for n in names)


def test_record_help_names_every_daq_address(capsys):
    rc, out, _ = run(capsys, "record", "--help")
    text = " ".join(out.split())
    assert rc == 0 and all(a in text for a in ("'local'", "grpc://HOST:PORT", "sim://"))


def test_sim_daq_port_has_one_documented_spelling(capsys):
    from processing.cli import build_parser

    p = _subparsers(build_parser()).choices["sim-daq"]
    port = next(a for a in p._actions if a.dest == "listen_port")
    assert port.option_strings[0] == "--tcp-port"  # the spelling help, README and docs use
    for alias in port.option_strings:
        assert p.parse_args([alias, "31763"]).listen_port == 31763
    for doc in ("README.md", "docs/cli.md", "docs/ni-daq.md", "docs/lab.md"):
        text = (ROOT / doc).read_text(encoding="utf-8")
        assert "sim-daq" in text and "--tcp-port" in text, doc
        for line in text.splitlines():  # an old spelling only where it is named as one
            if "--listen-port" in line:
                assert "older spelling" in line or "alias" in line, (doc, line)
    rc, out, _ = run(capsys, "sim-daq", "--help")
    assert "--tcp-port PORT" in out and "older" in out


@pytest.mark.parametrize("argv,needle", [
    (["record", "--simulate", "--fast", "--rate", "inf", "--duration", "1"], "--rate must be a finite number > 0"),
    (["record", "--simulate", "--fast", "--rate", "nan", "--duration", "1"], "--rate must be a finite number > 0"),
    (["import", "--accel", "{csv}", "--rate", "inf", "--start", "2024-06-14T06:30:00Z"], "--rate must be a finite number > 0"),
    (["lab", "run", "--daq", "sim://", "--fast", "--seconds", "inf"], "must be a finite number of seconds"),
    (["lab", "run", "--daq", "sim://", "--fast", "--repeats", "100000000"], "must be between 1 and 1000"),
    (["lab", "run", "--daq", "sim://", "--fast", "--repeats", "0"], "must be between 1 and 1000"),
    (["record", "--simulate", "--fast", "--duration", "0.0001"], "shorter than one block of samples (0.1 s)"),
])
def test_numbers_out_of_range_are_refused_in_one_line(capsys, tmp_path, argv, needle):
    csv = tmp_path / "a.csv"
    csv.write_text("az\n0.1\n0.2\n")
    out = tmp_path / "s"
    rc, _, err = run(capsys, *[a.format(csv=csv) for a in argv], "--out", str(out))
    assert_one_line_error(rc, err, needle)
    assert not out.exists()  # refused before anything was made


def test_the_shortest_recording_is_one_block(capsys, tmp_path):
    from logger.reader import Recording

    rc, _, err = run(capsys, "record", "--simulate", "--fast", "--quiet", "--duration", "0.1", "--out", str(tmp_path / "s"))
    assert rc == 0, err
    rec = Recording(tmp_path / "s")
    assert rec.closing["exit_status"] == "success" and int(rec.closing["samples_per_channel"]) == 200  # 0.1 s at 2 kS/s


def test_model_json_documents_carry_schema_version(capsys):
    for argv in (["model", "bars-study", "--values", "1e8", "--speeds", "120", "--json"],
                 ["model", "accelerance", "--freqs", "8:9:0.5", "--json"], ["model", "eigen", "--json"]):
        rc, out, err = run(capsys, *argv)
        assert rc == 0, err
        doc = json.loads(out)
        assert next(iter(doc)) == "schema_version" and doc["schema_version"] == 1, argv


@pytest.fixture(scope="module")
def lab_pair(tmp_path_factory):
    """Two simulated bench sessions: A without the bars, B with them (what each records)."""
    base = tmp_path_factory.mktemp("labpair")
    for name, freqs, bars in (("a", "8.4,8.8,9.2", []), ("b", "12.8,13.2,13.6", ["--bars"])):
        assert main(["lab", "run", "--daq", "sim://", "--fast", "--quiet", *bars, "--freqs", freqs, "--repeats", "1",
                     "--seconds", "0.5", "--out", str(base / name)]) == 0
    return base / "a", base / "b"


def test_lab_compare_knows_which_session_has_the_bars(capsys, lab_pair):
    a, b = lab_pair
    for extra in ([], ["--json"]):
        rc, out, err = run(capsys, "lab", "compare", str(a), str(b), *extra)
        assert rc == 0 and err == "", err
        doc = json.loads(out)
        assert doc["schema_version"] == 1 and doc["a"]["bars"] is False and doc["b"]["bars"] is True
        assert doc["frequency_shift_pct"] == pytest.approx(50.0, abs=5.0)  # the bench's +50 % (thesis 8.3.2)
    rc, out, err = run(capsys, "lab", "compare", str(b), str(a))  # reversed: refused, not −33 % without a word
    assert_one_line_error(rc, err, "has the anti-bending bars")
    assert out == "" and f"carbody lab compare {a} {b}" in err
    rc, out, err = run(capsys, "lab", "compare", str(a), str(a))  # one configuration twice: said
    assert rc == 0 and "both sessions are recorded without the anti-bending bars" in err
    rc, out, err = run(capsys, "lab", "analyse", str(a), "--json")
    assert rc == 0 and json.loads(out)["schema_version"] == 1


@pytest.mark.parametrize("keep", [9, 17, 30, 60, 200])
def test_a_very_short_cut_part_names_no_parser_internals(capsys, tmp_path, good_part, keep):
    # A part cut within its first records: one line saying what the file is, not the parser's
    # words ("unpack requires a buffer of 4 bytes", "RecordLengthLimitExceeded", "EndOfFile").
    p = tmp_path / "cut.mcap"
    p.write_bytes(good_part.read_bytes()[:keep])
    rc, out, err = run(capsys, "info", str(p))
    assert_one_line_error(rc, err, "cut short before its session record")
    for internal in ("unpack", "RecordLengthLimitExceeded", "EndOfFile", "struct"):
        assert internal not in err


def test_the_ni_chain_names_its_extra_when_nidaqmx_is_missing(capsys, monkeypatch):
    # The core install has no nidaqmx: `devices` (and `record --daq local`) say which extra brings it.
    import sys

    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # `import nidaqmx` raises ImportError
    rc, out, err = run(capsys, "devices")
    assert rc == 2 and "pip install 'carbody[ni]'" in err and "Traceback" not in err
