"""processing/output.py: the one output-safety helper of every writing command."""

from __future__ import annotations

import json

import pytest

from processing.output import MANIFEST, OutputFolder, OutputRefused, atomic_write, output_file


@pytest.fixture
def session(tmp_path):
    s = tmp_path / "session"
    s.mkdir()
    (s / "part-0000.mcap").write_bytes(b"x")
    return s


def test_output_file_refuses_existing_folders_and_sessions(tmp_path, session):
    f = tmp_path / "a.csv"
    assert output_file(f) == f
    f.write_text("mine")
    with pytest.raises(OutputRefused, match="already exists; use --force"):
        output_file(f)
    assert output_file(f, force=True) == f and f.read_text() == "mine"  # checking never writes
    with pytest.raises(OutputRefused, match="is a folder"):
        output_file(tmp_path)
    for target in (session / "x.csv", session / "sub" / "x.csv"):
        with pytest.raises(OutputRefused, match="inside the session folder"):
            output_file(target, force=True)
    assert output_file(tmp_path / "new" / "deep" / "x.csv").parent.is_dir()


def test_atomic_write_leaves_the_old_file_when_interrupted(tmp_path):
    f = tmp_path / "a.csv"
    f.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(f, "w") as out:
            out.write("half of the new")
            raise KeyboardInterrupt
    assert f.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]
    with atomic_write(f, "w") as out:
        out.write("new")
    assert f.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]


def test_folder_refused_when_not_empty_and_force_replaces_only_its_own(tmp_path):
    out = tmp_path / "r"
    folder = OutputFolder(out, "report")
    assert not out.exists()  # nothing is created by the check
    out.mkdir()
    (out / "report.html").write_text("1")
    (out / "fig-a.png").write_text("1")
    (out / "fig-old.png").write_text("1")
    assert [p.name for p in folder.finish()] == ["fig-a.png", "fig-old.png", "report.html"]
    (out / "my-notes.txt").write_text("the user's")
    with pytest.raises(OutputRefused, match="already exists and is not empty; use --force"):
        OutputFolder(out, "report")
    again = OutputFolder(out, "report", force=True)
    (out / "report.html").write_text("2")
    (out / "fig-a.png").write_text("22")
    assert [p.name for p in again.finish()] == ["fig-a.png", "report.html"]
    # The previous run's figure that this run did not draw is gone; the user's file stays.
    assert sorted(p.name for p in out.iterdir()) == sorted([MANIFEST, "fig-a.png", "my-notes.txt", "report.html"])
    assert json.loads((out / MANIFEST).read_text())["files"] == ["fig-a.png", "report.html"]


def test_force_never_removes_another_commands_files(tmp_path):
    out = tmp_path / "t"
    out.mkdir()
    a = OutputFolder(out, "analyse", force=True)
    (out / "bins.csv").write_text("1")
    a.finish()
    r = OutputFolder(out, "report", force=True)
    (out / "report.html").write_text("1")
    r.finish()
    assert (out / "bins.csv").exists()


def test_never_a_session_folder_or_inside_one(session):
    for target in (session, session / "report"):
        for force in (False, True):
            with pytest.raises(OutputRefused, match="a session is never written to"):
                OutputFolder(target, "report", force=force)


def test_a_maintained_folder_is_reused_by_its_command(tmp_path):
    out = tmp_path / "campaign"
    c = OutputFolder(out, "campaign", maintained=True)
    out.mkdir()
    (out / "sessions.csv").write_text("1")
    c.finish()
    again = OutputFolder(out, "campaign", maintained=True)  # no --force needed: the command keeps it
    assert again.reused
    (out / "sessions.csv").write_text("12")
    (out / "summary.html").write_text("1")
    assert sorted(p.name for p in again.finish()) == ["sessions.csv", "summary.html"]
    with pytest.raises(OutputRefused):
        OutputFolder(out, "report")  # another command does not take it over


# ---- issue 21 / 23: refused before the work, named after the target, the umask's mode ------------
def test_atomic_path_renames_on_success_and_names_the_target_in_errors(tmp_path):
    import errno

    from processing.output import atomic_path

    target = tmp_path / "fit.toml"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".toml") and tmp != target  # a library sees the suffix
        tmp.write_text("a = 1\n")
    assert target.read_text() == "a = 1\n" and sorted(p.name for p in tmp_path.iterdir()) == ["fit.toml"]
    with pytest.raises(OSError) as info:
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp))  # what a full disk raises
    assert info.value.filename == str(target) and ".part" not in str(info.value)
    assert target.read_text() == "a = 1\n" and sorted(p.name for p in tmp_path.iterdir()) == ["fit.toml"]


def test_a_place_that_cannot_be_written_is_refused_at_the_check(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputRefused, match="is not a folder"):
        output_file(blocker / "out.csv")
    with pytest.raises(OutputRefused, match="not a folder"):
        OutputFolder(blocker / "tables", "analyse")
    # a folder yet to be made is probed where it would be made (the nearest existing folder)
    assert output_file(tmp_path / "a" / "b" / "c.csv").parent.is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "file"]  # the probe leaves nothing


def test_temporaries_get_the_umask_mode(tmp_path):
    import os
    import sys

    from processing import output

    if sys.platform == "win32":
        pytest.skip("no POSIX file modes")
    for mask, mode in ((0o022, 0o644), (0o077, 0o600), (0o002, 0o664)):
        old = os.umask(mask)
        output._UMASK = None
        try:
            t = output.temporary_beside(tmp_path / f"x{mask}.csv")
            direct = tmp_path / f"d{mask}"
            direct.write_text("d")
            assert t.stat().st_mode & 0o777 == mode == direct.stat().st_mode & 0o777
        finally:
            os.umask(old)
            output._UMASK = None
