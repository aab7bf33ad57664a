"""Output safety (docs/cli.md, issue 21 item 3): every command with an output option, found by
walking the real argparse tree of ``carbody``, refuses an existing target without ``--force`` and
a target inside a session folder even with ``--force``, through the one helper
(processing/output.py: ``output_file`` / ``OutputFolder``). A new command with an output option
that is not in :data:`CASES` fails :func:`test_every_output_option_is_known`: add it there, and
its refusals are then checked like the others'."""

from __future__ import annotations

import argparse
import importlib.util
import re
from pathlib import Path

import pytest

import processing.output as output
from processing.cli import build_parser, main

#: An option that names something the command writes.
OUTPUT_OPTION = re.compile(r"^--(?:[a-z]+-)*(?:out|output|save|plot|write|dump)(?:-[a-z]+)*$")

# How each writing command is run (``{S}``: a recorded session, ``{T}``: the target) and what it
# writes: "file" and "folder" go through the helper and take --force; "session" makes a new
# session (record, import, demo, lab run: an existing folder is refused, there is no --force);
# "none" names a place without writing to it. ``needs``: a module without which the command
# stops before its output check (an extra; the case is skipped where it is not installed).
CASES: dict[tuple[str, ...], dict] = {
    ("analyse", "--out"): {"kind": "folder", "argv": "analyse {S} --out {T}"},
    ("report", "--out"): {"kind": "folder", "argv": "report {S} --out {T}", "needs": "matplotlib"},
    ("campaign", "--out"): {"kind": "folder", "argv": "campaign {S} --out {T}", "needs": "dask", "force": False},
    ("lab", "analyse", "--out"): {"kind": "folder", "argv": "lab analyse {S} --out {T}"},
    ("export", "--out"): {"kind": "file", "argv": "export {S} --format csv --out {T}", "ext": ".csv"},
    ("replay", "--save"): {"kind": "file", "argv": "replay {S} --save {T}", "ext": ".rrd", "needs": "rerun"},
    ("model", "frf", "--plot"): {"kind": "file", "argv": "model frf --n 20 --plot {T}", "ext": ".png", "needs": "matplotlib"},
    ("model", "psd", "--plot"): {"kind": "file", "argv": "model psd --n 20 --plot {T}", "ext": ".png", "needs": "matplotlib"},
    ("model", "rms", "--plot"): {"kind": "file", "argv": "model rms --speed 100 --plot {T}", "ext": ".png", "needs": "matplotlib"},
    ("model", "bars-study", "--plot"): {"kind": "file", "argv": "model bars-study --values 1e8 --speeds 120 --plot {T}",
                                        "ext": ".png", "needs": "matplotlib"},
    ("model", "fit", "--out"): {"kind": "file", "argv": "model fit {S} --out {T}", "ext": ".toml"},
    # record has no --force: an existing FILE.rrd is refused by record itself, another session by the helper.
    ("record", "--live-save"): {"kind": "file", "argv": "record --simulate --fast --quiet --duration 1 --no-keys "
                                                        "--out {NEW} --live-save {T}", "ext": ".rrd", "needs": "rerun",
                                "force": False, "exists": "already exists"},
    ("record", "--out"): {"kind": "session", "argv": "record --simulate --fast --quiet --duration 1 --out {T}"},
    ("import", "--out"): {"kind": "session", "argv": "import --accel {CSV} --rate 100 --start 2024-06-14T06:30:00Z --out {T}"},
    ("demo", "--out"): {"kind": "session", "argv": "demo --duration 1 --out {T}"},
    ("lab", "run", "--out"): {"kind": "session", "argv": "lab run --daq sim:// --fast --quiet --out {T}"},
    ("check", "--out-dir"): {"kind": "none"},  # where sessions would go: only its free space is read
}


def _output_options(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command path, option, the command's parser) for every output option in the tree."""
    seen = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if id(sub) in seen:  # an alias (analyze)
                    continue
                seen.add(id(sub))
                yield from _output_options(sub, (*path, name))
        else:
            for opt in action.option_strings:
                if OUTPUT_OPTION.match(opt):
                    yield path, opt, parser


def test_every_output_option_is_known():
    found = {(*path, opt) for path, opt, _ in _output_options(build_parser())}
    unknown = sorted(found - set(CASES))
    assert not unknown, f"output options not checked by this test (add them to CASES, through processing/output.py): {unknown}"
    assert sorted(set(CASES) - found) == []  # no case for an option that is gone
    assert len(found) >= 16


def test_force_where_the_helper_replaces_and_never_for_a_session():
    for path, opt, parser in _output_options(build_parser()):
        case = CASES[(*path, opt)]
        has_force = any("--force" in a.option_strings for a in parser._actions)
        if case["kind"] == "session" or not case.get("force", True):
            assert not has_force, f"carbody {' '.join(path)}: a session (or a maintained folder) takes no --force"
        elif case["kind"] in ("file", "folder"):
            assert has_force, f"carbody {' '.join(path)} {opt}: an output the helper refuses needs a --force"


@pytest.fixture(scope="module")
def session(tmp_path_factory, record_fast):
    s = tmp_path_factory.mktemp("safety") / "session"
    record_fast(s, 3.0)
    return s


@pytest.fixture
def spy(monkeypatch):
    """The targets the helper was asked about (its functions, wrapped)."""
    seen: list[str] = []
    real_file, real_folder = output.output_file, output.OutputFolder

    def output_file(path, *a, **kw):
        seen.append(str(path))
        return real_file(path, *a, **kw)

    class OutputFolder(real_folder):
        def __init__(self, path, *a, **kw):
            seen.append(str(path))
            super().__init__(path, *a, **kw)

    monkeypatch.setattr(output, "output_file", output_file)
    monkeypatch.setattr(output, "OutputFolder", OutputFolder)
    return seen


def _argv(case, session, target, tmp_path):
    csv = tmp_path / "a.csv"
    csv.write_text("az\n" + "0.1\n" * 200)
    text = case["argv"].format(S=session, T=target, NEW=tmp_path / "new-session", CSV=csv)
    return text.split()


def _snapshot(folder):
    return sorted((p.relative_to(folder).as_posix(), p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*"))


@pytest.mark.parametrize("key", [k for k, c in CASES.items() if c["kind"] in ("file", "folder")], ids=" ".join)
def test_an_existing_output_is_refused_and_a_session_never_written(key, session, tmp_path, capsys, spy):
    case = CASES[key]
    if case.get("needs") and importlib.util.find_spec(case["needs"]) is None:
        pytest.skip(f"{case['needs']} not installed")
    # 1. An existing target, without --force: exit 2, one line, the target untouched.
    if case["kind"] == "file":
        target = tmp_path / ("mine" + case["ext"])
        target.write_text("the user's")
    else:
        target = tmp_path / "mine"
        target.mkdir()
        (target / "notes.txt").write_text("the user's")
    argv = _argv(case, session, target, tmp_path)
    before = _snapshot(tmp_path)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert case.get("exists", "already exists") in err and str(target) in err, err
    assert _snapshot(tmp_path) == before  # nothing written, not even a temporary
    # 2. Inside a session folder, with --force where the command takes it: refused by the helper.
    inside = session / (("x" + case["ext"]) if case["kind"] == "file" else "out")
    argv = _argv(case, session, inside, tmp_path) + (["--force"] if case.get("force", True) else [])
    before = _snapshot(session)
    spy.clear()
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and "a session is never written to" in err, err
    assert str(inside) in spy  # through the one helper
    assert _snapshot(session) == before


@pytest.mark.parametrize("key", [k for k, c in CASES.items() if c["kind"] == "session"], ids=" ".join)
def test_a_new_session_never_replaces_a_folder(key, session, tmp_path, capsys):
    case = CASES[key]
    target = tmp_path / "exists"
    target.mkdir()
    (target / "notes.txt").write_text("the user's")
    rc = main(_argv(case, session, target, tmp_path))
    err = capsys.readouterr().err
    assert rc == 2 and "already exists" in err and "Traceback" not in err, err
    assert [p.name for p in target.iterdir()] == ["notes.txt"]


def test_a_read_only_folder_is_refused_before_the_work(session, tmp_path, capsys):
    """issue 23: `analyse --out` on a read-only folder analysed everything before failing, and
    export's error named its temporary file."""
    import os
    import sys
    import time

    if sys.platform == "win32":
        pytest.skip("a folder is not made read-only by mode bits on Windows")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() == 0:  # root writes in a 0555 folder: a read-only mount instead, if there is one
        ro.chmod(0o755)
        ro = Path("/sys")
        if not ro.is_dir() or os.access(ro, os.W_OK) and _writable(ro):
            pytest.skip("running as root without a read-only folder to write into")
    try:
        for argv, target in ((["export", str(session), "--format", "csv", "--out"], ro / "x.csv"),
                             (["analyse", str(session), "--out"], ro / "tables"),
                             (["model", "frf", "--plot"], ro / "p.png")):
            t = time.monotonic()
            rc = main([*argv, str(target)])
            err = capsys.readouterr().err
            assert rc == 2 and "cannot write in" in err and str(target) in err and ".part" not in err, err
            assert time.monotonic() - t < 5
        if ro.is_relative_to(tmp_path):
            assert list(ro.iterdir()) == []
    finally:
        if ro.is_relative_to(tmp_path):
            ro.chmod(0o755)


def _writable(folder: Path) -> bool:
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def test_files_follow_the_umask(session, tmp_path, capsys):
    """One file-mode policy: what carbody writes through a temporary file has the umask's mode
    (mkstemp alone gives 0600), like what it writes directly."""
    import os
    import sys

    if sys.platform == "win32":
        pytest.skip("no POSIX file modes")
    old = os.umask(0o027)
    output._UMASK = None  # read again
    try:
        csv = tmp_path / "x.csv"
        assert main(["export", str(session), "--format", "csv", "--out", str(csv)]) == 0
        with output.atomic_write(tmp_path / "y.txt", "w") as f:
            f.write("y")
        with output.atomic_path(tmp_path / "z.bin") as p:
            p.write_bytes(b"z")
        for name in ("x.csv", "y.txt", "z.bin"):
            assert (tmp_path / name).stat().st_mode & 0o777 == 0o640, name
    finally:
        os.umask(old)
        output._UMASK = None
