"""The new-user trial of every README command (issue 21, "Done when").

README.md's command table is parsed (its first column: every ``carbody ...`` form, with its
``[optional]`` parts, ``(a | b)`` and ``a|b`` alternatives), every form is expanded into a few
command lines that between them use every documented flag and every alternative once, the
placeholders (SESSION, FILE, DIR, PORT, ...) become real values, and each line is run as a new user
runs it: ``python -m processing.cli ...`` in a subprocess, against a small simulated session made
once per module (``carbody record --simulate --fast --duration 30``), each run with its own copy of
it (``model fit`` gets a 240-s one: 30 s hold no clean sequence at a steady speed). A row added to the README's table is exercised without touching this file (only a new
placeholder needs a value in ``placeholder_value``).

Every run must give: no traceback and no internal error (exit 3), no "unrecognized arguments",
an exit status of docs/cli.md's exit table; the session folder unchanged (only ``record``,
``lab run`` and ``mark`` may write into one); a second identical run of a command that wrote an
output refuses it (exit 2, every file unchanged: bytes and mtime); ``--debug`` before and after the
command gives the same exit status. An output option pointed into the session folder is refused
(exit 2) and the session is left unchanged. Commands that need hardware (``--daq local``,
``devices`` without NI-DAQmx, ``gps --port auto``) give one line and exit 1 or 2.

docs/cli.md's shared option names are checked against the commands it names (in-process parser).
Durations are kept short (``placeholder_value``, ``SHORT``); only the cheap commands run in the
quick suite, the rest is marked slow.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CLI_MD = ROOT / "docs" / "cli.md"
CARBODY = [sys.executable, "-m", "processing.cli"]
HAS_DISPLAY = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))

# Commands cheap enough for the quick suite (a few seconds each on 2 cores); every other form of
# the table runs in the slow target (analysis, report, campaign, recordings, the lab, servers).
QUICK_COMMANDS = {"info", "export", "mark", "devices"}
# Commands that may write into a session folder (docs/cli.md, issue 21).
SESSION_WRITERS = {"record", "lab run", "mark"}
# Commands whose --out is a new session (never a file inside one).
SESSION_CREATORS = {"record", "import", "lab run"}
OUTPUT_FLAGS = ("--out", "--save", "--live-save", "--plot")


# --------------------------------------------------------------------------- the README's grammar

def _table_cells() -> list[str]:
    """First cells of the README's '## Commands' table rows that start with `carbody`."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## Commands", 1)[1].split("\n## ", 1)[0]
    cells = []
    for line in section.splitlines():
        if line.startswith("| `carbody"):
            cell = line.replace("\\|", "\x00").split("|")[1]
            cells.append(cell.replace("\x00", "|").strip())
    return cells


def _tokens(span: str) -> list[str]:
    out: list[str] = []
    for word in span.split():
        if word == "|":
            out.append("|")
            continue
        lead, trail = [], []
        while word and word[0] in "[(":
            lead.append(word[0])
            word = word[1:]
        while word and word[-1] in "])":
            trail.insert(0, word[-1])
            word = word[:-1]
        out.extend(lead)
        if word:
            parts = word.split("|")
            if len(parts) > 1 and any(p.startswith("-") for p in parts[1:]):
                for i, p in enumerate(parts):  # `10|--follow`: an alternative of options
                    out.extend((["|"] if i else []) + [p])
            else:
                out.append(word)
        out.extend(trail)
    return out


def _parse(tokens: list[str], i: int = 0, close: str | None = None):
    """-> (node, next index); nodes: ('seq', [..]), ('opt', node), ('alt', [..]), ('word', w),
    ('choice', [w, ..])."""
    branches: list[list] = [[]]
    while i < len(tokens):
        t = tokens[i]
        if t in "])" and close is not None:
            assert t == close, f"unbalanced README form: {tokens}"
            break
        if t == "|":
            branches.append([])
        elif t in "[(":
            node, i = _parse(tokens, i + 1, "]" if t == "[" else ")")
            branches[-1].append(("opt", node) if t == "[" else node)
        elif "|" in t:
            branches[-1].append(("choice", t.split("|")))
        else:
            branches[-1].append(("word", t))
        i += 1
    seqs = [("seq", b) for b in branches]
    return (seqs[0] if len(seqs) == 1 else ("alt", seqs)), i


def _expand(node) -> list[list[str]]:
    """A few token lists that between them take every optional part and every alternative once:
    variant 0 is the minimal form (no optional part, first alternatives)."""
    kind, body = node
    if kind == "word":
        return [[body]]
    if kind == "choice":
        return [[c] for c in body]
    if kind == "opt":
        return [[]] + _expand(body)
    if kind == "alt":
        return [v for b in body for v in _expand(b)]
    parts = [_expand(c) for c in body]
    n = max((len(p) for p in parts), default=1)
    return [[t for p in parts for t in p[i % len(p)]] for i in range(n)]


@dataclass(frozen=True)
class Form:
    command: tuple[str, ...]  # e.g. ("model", "fit"); ("model", "eigen|frf|psd|rms") stays a choice
    template: tuple[str, ...]  # one expanded variant, placeholders not yet replaced


def _command_path(tokens: list[str]) -> list[str]:
    path = []
    for t in tokens[1:]:  # after "carbody"
        if re.fullmatch(r"[a-z][a-z|-]*", t):
            path.append(t)
        else:
            break
    return path


def readme_forms() -> list[tuple[str, list[list[str]]]]:
    """[(the form as written, [variant tokens, ...]), ...] for every `carbody` form of the table."""
    forms = []
    minimal: dict[str, list[str]] = {}
    for cell in _table_cells():
        prefix: list[str] = []
        for span in re.findall(r"`([^`]*)`", cell):
            span = span.replace("…", "HOST:PORT") if "grpc://…" in span else span
            tokens = _tokens(span)
            if tokens and tokens[0] == "carbody":
                prefix = ["carbody", *_command_path(tokens)]
            elif tokens and tokens[0].startswith("--") and prefix:  # `/ --file CAPTURE [--json]`
                tokens = prefix + tokens
            else:
                continue
            path = prefix[1:]
            rest = tokens[len(prefix):]
            head: list = [("choice", w.split("|")) if "|" in w else ("word", w) for w in path]
            if rest[:1] == ["..."] and " ".join(path) in minimal:  # `record ... --live`: a form above
                head += [("word", w) for w in minimal[" ".join(path)]]
                rest = rest[1:]
            cleaned = [t[:-3].rstrip(",") if t.endswith("...") else t for t in rest if t != "..."]
            node, _ = _parse(cleaned)  # `--range ...`: "and the others" (listed already)
            variants = _expand(("seq", [*head, node]))
            minimal.setdefault(" ".join(path), variants[0][len(path):])
            forms.append((span, variants))
    return forms


# --------------------------------------------------------------------------- the program's parser

def _subparser(path: list[str]):
    from processing.cli import build_parser

    p = build_parser()
    for word in path:
        sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
        p = sub.choices[word]
    return p


_PARSERS: dict[tuple[str, ...], object] = {}


def parser_for(path: tuple[str, ...]):
    if path not in _PARSERS:
        _PARSERS[path] = _subparser(list(path))
    return _PARSERS[path]


def _split_path(tokens: list[str]) -> tuple[tuple[str, ...], list[str]]:
    """The concrete command path of an expanded variant (after 'carbody') and its arguments."""
    path: list[str] = []
    i = 0
    while i < len(tokens) and re.fullmatch(r"[a-z][a-z-]*", tokens[i]):
        try:
            parser_for(tuple(path + [tokens[i]]))
        except (KeyError, StopIteration):
            break
        path.append(tokens[i])
        i += 1
    return tuple(path), tokens[i:]


def documented_flags() -> list[tuple[tuple[str, ...], str]]:
    seen = []
    for _, variants in readme_forms():
        for v in variants:
            path, args = _split_path(v)
            for a in args:
                if a.startswith("--") and (path, a) not in seen:
                    seen.append((path, a))
    return seen


# --------------------------------------------------------------------------- placeholders

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


METAVAR_VALUES = {"ROUTE": "Bucuresti Nord - Constanta", "VEHICLE": "series 21-76", "LABEL": "trial",
                  "TEXT": "trial", "MV_PER_MS2": "10.2", "MS2": "500", "OPERATOR": "new user"}
SHORT = {  # short durations where a new user's defaults would run for minutes
    ("record",): [("--duration", "2")],
    ("demo",): [("--duration", "30")],
    ("check",): [("--seconds", "2")],
    ("lab", "run"): [("--freqs", "8:9:0.5"), ("--repeats", "1"), ("--seconds", "0.5"), ("--fast", None)],
}


@dataclass
class Inputs:
    """What the module made once: the session, lab sessions, servers, files."""
    base: Path
    session: Path
    start_utc: str
    channel: str
    lazy: dict = field(default_factory=dict)
    procs: list = field(default_factory=list)


def _copy_session(src: Path, dst: Path) -> Path:
    if not dst.exists():
        shutil.copytree(src, dst)
    return dst


class Instance:
    """One concrete command line: argv, where it runs, which session copies it uses."""

    def __init__(self, inputs: Inputs, run_dir: Path, path: tuple[str, ...], args: list[str]):
        self.inputs, self.run_dir, self.path = inputs, run_dir, path
        self.command = " ".join(path)
        self.sessions: list[Path] = []
        self.outputs: list[Path] = []
        self.recorder: subprocess.Popen | None = None
        self.argv = self._instantiate(list(args))

    def _session(self, which: str) -> Path:
        if self.path[:1] == ("lab",):
            src = self.inputs.lazy["lab"](bars=(which == "B"))
        elif self.command == "model fit":  # 30 s are all standing or speeding up: nothing to fit
            src = self.inputs.lazy["long"]()
        elif self.command == "mark":  # a mark goes to a running recording: start one
            return self._running_recording()
        else:
            src = self.inputs.session
        dst = _copy_session(src, self.run_dir / ("s" if which != "B" else "s-b"))
        self.sessions.append(dst)
        return dst

    def _running_recording(self) -> Path:
        from logger.marks import INBOX

        out = self.run_dir / "live-session"
        self.recorder = subprocess.Popen([*CARBODY, "record", "--simulate", "--duration", "120", "--quiet", "--no-keys",
                                          "--out", str(out)], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, env=_env(), cwd=self.run_dir)
        deadline = time.monotonic() + 120
        while not (out / INBOX).exists():
            assert self.recorder.poll() is None and time.monotonic() < deadline, self.recorder.stderr.read()
            time.sleep(0.1)
        return out

    def stop(self) -> None:
        """Stop the recording a `mark` went to (Ctrl-C: a normal stop, exit 0)."""
        if self.recorder is not None:
            self.recorder.send_signal(signal.SIGINT)
            _, err = self.recorder.communicate(timeout=60)
            assert self.recorder.returncode == 0, err
            self.recorder = None

    def _fresh(self, name: str) -> Path:
        p = self.run_dir / "out" / name
        p.parent.mkdir(parents=True, exist_ok=True)
        self.outputs.append(p)
        return p

    def placeholder_value(self, flag: str | None, ph: str, args: list[str]) -> str:
        cmd = self.command
        if ph in ("SESSION", "PATH", "SESSION_OR_FOLDER", "A") and flag is None:
            return str(self._session("A"))
        if ph == "B" and flag is None:
            return str(self._session("B"))
        if ph == "TEXT" and cmd == "mark":
            return "Medgidia, platform 2"
        if flag == "--out":
            if cmd == "export":
                fmt = args[args.index("--format") + 1] if "--format" in args else "csv"
                return str(self._fresh(f"export.{fmt}"))
            return str(self._fresh(ph.lower().replace("file", "output")))
        if flag in ("--save", "--live-save"):
            return str(self._fresh("view.rrd"))
        if flag == "--plot":
            return str(self._fresh("plot.png"))
        if flag == "--config":
            src = ROOT / "logger" / ("lab/default_lab.toml" if cmd == "lab run" else "default.toml")
            dst = self.run_dir / src.name
            shutil.copyfile(src, dst)
            return str(dst)
        if flag == "--daq" and "grpc://" in ph:
            return self.inputs.lazy["grpc"](lab=cmd == "lab run")
        if flag == "--scheduler":
            return f"tcp://127.0.0.1:{free_port()}"  # nothing listens: refused in one line
        if flag in ("--gps-port", "--port") and ph == "PORT":
            return self.inputs.lazy["pty"]()
        if flag in ("--tcp-port", "--web-port", "--grpc-port", "--live-port"):
            return str(free_port())
        if flag in ("--nmea", "--file"):
            return str(ROOT / "tests" / "data" / "receivers" / "gn803g-5hz.nmea")
        if flag == "--accel":
            return str(self.inputs.lazy["csv"](time_column="--time-column" in args))
        if flag == "--time-column":
            return "t"
        if flag == "--channel":
            return self.inputs.channel
        if flag in ("--start", "--end") and cmd == "export":
            from datetime import datetime, timedelta

            t0 = datetime.fromisoformat(self.inputs.start_utc.replace("Z", "+00:00"))
            return (t0 + timedelta(seconds=5 if flag == "--start" else 15)).isoformat().replace("+00:00", "Z")
        if flag == "--start":
            return "2024-06-14T06:30:00Z"
        if flag == "--rate":
            return "2000"
        if flag == "--inject":
            return "200279:20000"  # DAQmx -200279 (buffer overwrite) at sample 20000 (see sim-daq --help)
        if flag == "--kind":
            return "station"
        values = {"S": "2", "N": "1", "T": "0.5", "HZ": "2000", "START:STOP:STEP": "8:9:0.5", "LIST": "8,9",
                  "ISO": "2024-06-14T06:30:05Z"}
        if ph in values:
            return values[ph]
        raise AssertionError(f"README placeholder {ph!r} (after {flag}) of `carbody {cmd}` has no value in this test")

    def _instantiate(self, args: list[str]) -> list[str]:
        simulated = any(a.startswith(("sim://", "grpc://")) for a in args)
        for flag, value in SHORT.get(self.path, []):
            if flag == "--fast" and self.command == "lab run" and not simulated:
                continue  # --fast is refused with the real chain
            if flag not in args:
                args += [flag] + ([value] if value is not None else [])
            elif value is not None:
                args[args.index(flag) + 1] = value
        if self.command == "gps" and "--port" in args and not {"--seconds", "--follow"} & set(args):
            args += ["--seconds", "2"]
        if self.command == "replay" and "--serve" in args:
            args += ["--web-port", str(free_port()), "--grpc-port", str(free_port())]
        if self.command == "record" and "--live-serve" in args:
            args += ["--live-port", str(free_port())]
        parser = parser_for(self.path)
        out: list[str] = []
        flag = None
        for j, t in enumerate(args):
            is_ph = bool(re.fullmatch(r"[A-Z][A-Z0-9_]*([.:/][A-Za-z0-9_:/]*)*", t) or "HOST:PORT" in t)
            if t.startswith("-"):
                flag = t
                out.append(t)
                action = parser._option_string_actions.get(t)  # type: ignore[attr-defined]
                needs_value = action is not None and action.nargs != 0
                nxt = args[j + 1] if j + 1 < len(args) else None
                if needs_value and (nxt is None or nxt.startswith("--")):  # `[--route --vehicle --label]`
                    meta = action.metavar or action.dest.upper()
                    out.append(METAVAR_VALUES.get(meta, "x"))
                continue
            out.append(self.placeholder_value(flag if out and out[-1] == flag else None, t, args) if is_ph else t)
            flag = None
        return out


# --------------------------------------------------------------------------- snapshots

def snapshot(folder: Path) -> dict[str, tuple[str, int]]:
    files = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            files[str(p.relative_to(folder))] = (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
    return files


def tree(folder: Path) -> dict[str, tuple[str, int]]:
    return snapshot(folder) if folder.exists() else {}


# --------------------------------------------------------------------------- cases

@dataclass(frozen=True)
class Case:
    id: str
    written: str  # the README form
    path: tuple[str, ...]
    args: tuple[str, ...]
    kind: str  # plain | debug-before | debug-after | into-session


def _cases() -> list[Case]:
    cases: list[Case] = []
    for written, variants in readme_forms():
        for vi, v in enumerate(variants):
            path, args = _split_path(v)
            label = " ".join([*path, *args])
            cases.append(Case(label, written, path, tuple(args), "plain"))
            if vi == 0:
                cases.append(Case("--debug " + label, written, path, tuple(args), "debug-before"))
                cases.append(Case(label + " --debug", written, path, tuple(args), "debug-after"))
        seen_flags = set()
        for v in variants:
            path, args = _split_path(v)
            command = " ".join(path)
            for f in OUTPUT_FLAGS:
                if f in args and f not in seen_flags and not (f == "--out" and command in SESSION_CREATORS):
                    seen_flags.add(f)
                    cases.append(Case(" ".join([*path, *args]) + f" [{f} inside SESSION]", written, path, tuple(args),
                                      "into-session"))
    ids = [c.id for c in cases]
    return [c for i, c in enumerate(cases) if c.id not in ids[:i]]


# Known traps other branches fix (issue 21): the lead removes a mark once its fix is merged.
# (substring of the case id, reason)
XFAIL: list[tuple[str, str]] = []


def _params():
    out = []
    for c in _cases():
        marks = []
        if " ".join(c.path) not in QUICK_COMMANDS:
            marks.append(pytest.mark.slow)
        for needle, reason in XFAIL:
            if needle in c.id:
                marks.append(pytest.mark.xfail(strict=False, reason=reason))
        if not HAS_DISPLAY and ({"--spawn", "--live"} & set(c.args)):
            marks.append(pytest.mark.skip(reason="needs a display (a Rerun viewer window)"))
        out.append(pytest.param(c, id=c.id, marks=marks))
    return out


# --------------------------------------------------------------------------- fixtures

def _env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT)
    e.pop("DISPLAY", None) if not HAS_DISPLAY else None
    return e


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    base = tmp_path_factory.mktemp("readme-trial")
    session = base / "inputs" / "session"
    r = subprocess.run([*CARBODY, "record", "--simulate", "--fast", "--duration", "30", "--quiet", "--out", str(session)],
                       capture_output=True, text=True, env=_env(), timeout=300, cwd=base)
    assert r.returncode == 0, r.stderr
    import json

    info = json.loads(subprocess.run([*CARBODY, "info", str(session), "--json"], capture_output=True, text=True,
                                     env=_env(), timeout=120, check=True).stdout)
    inp = Inputs(base=base, session=session, start_utc=info["start_utc"], channel=info["channels"][0]["name"])
    cache: dict = {}

    def lab(bars: bool) -> Path:
        key = ("lab", bars)
        if key not in cache:
            out = base / "inputs" / ("lab-bars" if bars else "lab")
            r = subprocess.run([*CARBODY, "lab", "run", "--daq", "sim://", "--fast", "--freqs", "8:9:0.5", "--repeats", "1",
                                "--seconds", "1", "--quiet", "--out", str(out)] + (["--bars"] if bars else []),
                               capture_output=True, text=True, env=_env(), timeout=300, cwd=base)
            assert r.returncode == 0, r.stderr
            cache[key] = out
        return cache[key]

    def long() -> Path:
        if "long" not in cache:  # the first 240 s: clean sequences at a steady speed (model fit)
            out = base / "inputs" / "session-240s"
            r = subprocess.run([*CARBODY, "record", "--simulate", "--fast", "--duration", "240", "--quiet", "--out", str(out)],
                               capture_output=True, text=True, env=_env(), timeout=600, cwd=base)
            assert r.returncode == 0, r.stderr
            cache["long"] = out
        return cache["long"]

    def grpc(lab: bool) -> str:
        key = ("grpc", lab)
        if key not in cache:
            port = free_port()
            p = subprocess.Popen([*CARBODY, "sim-daq", "--tcp-port", str(port)] + (["--lab", "--fast"] if lab else []),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=base)
            inp.procs.append(p)
            line = p.stdout.readline().strip()
            assert line.startswith("grpc://127.0.0.1:"), p.stderr.read() if p.poll() is not None else line
            cache[key] = line.split()[0]
        return cache[key]

    def pty() -> str:
        if "pty" not in cache:  # a serial port that is there but silent (a receiver without NMEA)
            master, slave = os.openpty()
            cache["pty"] = (master, slave, os.ttyname(slave))
        return cache["pty"][2]

    def csv(time_column: bool) -> Path:
        path = base / "inputs" / ("accel-t.csv" if time_column else "accel.csv")
        if not path.exists():
            import numpy as np

            t = np.arange(20000) / 2000.0
            a = 0.3 * np.sin(2 * np.pi * 1.75 * t) + 0.1 * np.sin(2 * np.pi * 8.45 * t)
            cols = np.column_stack([t, a]) if time_column else a[:, None]
            np.savetxt(path, cols, delimiter=",", header="t,accel_z" if time_column else "accel_z", comments="", fmt="%.6f")
        return path

    inp.lazy.update(lab=lab, long=long, grpc=grpc, pty=pty, csv=csv)
    yield inp
    for p in inp.procs:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    if "pty" in cache:
        os.close(cache["pty"][0])
        os.close(cache["pty"][1])


_RUN_NUMBER = [0]
PLAIN_EXIT: dict = {}  # exit status of each plain run, for its --debug runs


def run(argv: list[str], cwd: Path, long_running: bool) -> subprocess.CompletedProcess:
    cmd = [*CARBODY, *argv]
    if not long_running:
        return subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=cwd, timeout=600,
                              stdin=subprocess.DEVNULL)
    # sim-daq, gps --follow, replay --serve run until Ctrl-C: give them a few seconds, then SIGINT
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=cwd,
                         stdin=subprocess.DEVNULL)
    try:
        out, err = p.communicate(timeout=8)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def _documented_exits() -> set[int]:
    text = CLI_MD.read_text(encoding="utf-8").split("## Exit statuses", 1)[1].split("\n## ", 1)[0]
    return {int(m) for m in re.findall(r"^\| (\d+) \|", text, flags=re.M)}


def _needs_hardware(path: tuple[str, ...], argv: list[str]) -> bool:
    cmd = " ".join(path)
    daq = argv[argv.index("--daq") + 1] if "--daq" in argv else None
    if daq == "local":
        return True
    if daq is None and (cmd in ("devices", "check", "lab run") or (cmd == "record" and "--simulate" not in argv)):
        return True
    return cmd == "gps" and "--port" in argv and argv[argv.index("--port") + 1] == "auto"


def _one_line_problem(stderr: str) -> str | None:
    lines = [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("carbody: warning:")
             and not ln.startswith("check:")]
    return None if len(lines) == 1 else f"expected one line on stderr, got {len(lines)}: {stderr[-800:]}"


def _first_line(stderr: str) -> str:
    return next((ln for ln in stderr.splitlines() if ln.strip() and "warning" not in ln), "")


@pytest.mark.parametrize("case", _params())
def test_readme_command(case: Case, inputs: Inputs):
    _RUN_NUMBER[0] += 1
    run_dir = inputs.base / "runs" / f"{_RUN_NUMBER[0]:03d}"
    run_dir.mkdir(parents=True)
    inst = Instance(inputs, run_dir, case.path, list(case.args))
    argv = [*case.path, *inst.argv]
    command = inst.command
    if case.kind == "into-session":
        target = inst.sessions[0] if inst.sessions else _copy_session(inputs.session, run_dir / "s")
        if target not in inst.sessions:
            inst.sessions.append(target)
        for f in OUTPUT_FLAGS:
            if f in argv and not (f == "--out" and command in SESSION_CREATORS):
                i = argv.index(f) + 1
                argv[i] = str(target / Path(argv[i]).name)
                break
    elif case.kind == "debug-before":
        argv = ["--debug", *argv]
    elif case.kind == "debug-after":
        argv = [*argv, "--debug"]
    long_running = command == "sim-daq" or "--follow" in argv or "--serve" in argv
    sessions_before = {s: snapshot(s) for s in inst.sessions}
    try:
        r = run(argv, run_dir, long_running)
    finally:
        inst.stop()
    shown = f"carbody {' '.join(argv)}\nexit {r.returncode}\nstderr: {r.stderr[-1500:]}"
    assert "unrecognized arguments" not in r.stderr, shown
    assert "internal error" not in r.stderr and r.returncode != 3, shown
    if case.kind == "plain" or case.kind == "into-session":
        assert "Traceback" not in r.stderr, shown
    assert r.returncode in _documented_exits() - {3}, shown
    for s, before in sessions_before.items():
        if command not in SESSION_WRITERS or case.kind == "into-session":
            assert snapshot(s) == before, f"wrote inside the session folder {s.name}:\n{shown}"
    if case.kind == "into-session":
        assert r.returncode == 2, f"an output inside a session folder was not refused:\n{shown}"
        return
    if _needs_hardware(case.path, argv):
        assert r.returncode in (1, 2), shown
        # refused: one line (with --debug a traceback comes first, docs/cli.md); a `check` that
        # FAILs (exit 1) prints its verdict table on stdout
        if case.kind == "plain" and r.returncode == 2:
            problem = _one_line_problem(r.stderr)
            assert problem is None, f"{problem}\n{shown}"
        return
    if case.kind == "plain":
        PLAIN_EXIT[(case.path, case.args)] = r.returncode
    if case.kind != "plain" and (case.path, case.args) in PLAIN_EXIT:
        assert PLAIN_EXIT[(case.path, case.args)] == r.returncode, (
            f"--debug changed the exit status ({PLAIN_EXIT[(case.path, case.args)]} without):\n{shown}")
        return
    if case.kind != "plain":
        (run_dir / "plain").mkdir(exist_ok=True)
        plain = Instance(inputs, run_dir / "plain", case.path, list(case.args))  # a fresh copy: same outcome
        try:
            rp = run([*case.path, *plain.argv], run_dir / "plain", long_running)
        finally:
            plain.stop()
        assert rp.returncode == r.returncode, f"--debug changed the exit status ({rp.returncode} without):\n{shown}"
        return
    if long_running or r.returncode != 0 or command == "campaign":
        return  # a campaign folder is the command's own, reused without --force (docs/cli.md, Output safety)
    # A second identical run: an output the first run wrote is refused, nothing changes.
    written = tree(run_dir)
    for s in inst.sessions:
        for rel in snapshot(s):
            written.pop(str((s / rel).relative_to(run_dir)), None)
    if not written:
        return
    before_all = tree(run_dir)
    argv = [a for a in argv if a != "--force"]  # the second run without --force must refuse
    r2 = run(argv, run_dir, long_running)
    shown2 = f"second run: carbody {' '.join(argv)}\nexit {r2.returncode}\nstderr: {r2.stderr[-1500:]}"
    assert "Traceback" not in r2.stderr and r2.returncode != 3, shown2
    after_all = tree(run_dir)
    changed = [k for k, v in before_all.items() if after_all.get(k) != v]
    assert not changed, f"the second run replaced {changed[:5]}:\n{shown2}"
    if any(f in argv for f in OUTPUT_FLAGS):  # (without --out, record/demo name a new session by its time)
        assert r2.returncode == 2, f"the second run did not refuse the existing output:\n{shown2}"
        assert after_all == before_all, f"the refused second run wrote {set(after_all) - set(before_all)}:\n{shown2}"


# --------------------------------------------------------------------------- quick, in-process checks

def test_the_readme_table_is_parsed_into_runnable_forms():
    forms = readme_forms()
    cells = _table_cells()
    assert len(cells) >= 20 and len(forms) >= len(cells)  # every row gives at least one form
    commands = {_split_path(v)[0] for _, variants in forms for v in variants}
    # every table row's command exists in the program (a row naming an unknown command fails here)
    for cell in cells:
        first = re.findall(r"`([^`]*)`", cell)[0]
        assert any(c and c[0] == _command_path(_tokens(first))[0] for c in commands), cell
    # the grammar: alternatives and optional parts become separate variants
    gps = [v for w, vs in forms if w.startswith("carbody gps --port") for v in vs]
    assert ["gps", "--port", "auto", "--seconds", "10"] in gps and ["gps", "--port", "PORT", "--follow"] in gps
    assert ["gps", "--file", "CAPTURE", "--json"] in [v for w, vs in forms if w.startswith("--file") for v in vs]
    model = [tuple(v) for w, vs in forms if w.startswith("carbody model eigen") for v in vs]
    assert [v[:2] for v in model] == [("model", s) for s in ("eigen", "frf", "psd", "rms")]  # each alternative once
    assert any("--json" in v for v in model) and any("--json" not in v for v in model)  # the optional part both ways


def test_every_flag_the_readme_documents_is_an_option_of_its_command():
    missing = [(" ".join(p), f) for p, f in documented_flags()
               if f not in parser_for(p)._option_string_actions]  # type: ignore[attr-defined]
    assert not missing, f"README documents options the commands do not take: {missing}"


def _shared_options() -> list[tuple[str, str]]:
    """(option, command) pairs of docs/cli.md's 'One spelling for one thing' table."""
    text = CLI_MD.read_text(encoding="utf-8").split("## One spelling for one thing", 1)[1].split("\n## ", 1)[0]
    pairs = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or not cells[0].startswith("`--"):
            continue
        options = [o for o in re.findall(r"`(--[a-z][a-z-]*)", cells[0])]
        where = cells[2].split(";")[0]  # a "; never …" clause names the commands that do not take it
        for item in re.split(r",\s*(?![^()]*\))", where):
            m = re.match(r"\s*([a-z][a-z -]*?)\s*(\((.*)\))?\s*$", item)
            assert m, f"docs/cli.md: cannot read the 'where' entry {item!r}"
            words = [w for w in m.group(1).split() if not w.startswith("-")]
            own = re.findall(r"`(--[a-z][a-z-]*)", m.group(3) or "")
            if words[:1] == ["never"]:
                continue
            for o in own or options:
                pairs.append((o, " ".join(words)))
    return pairs


def test_docs_cli_shared_option_names_are_options_of_the_commands_named():
    pairs = _shared_options()
    assert len(pairs) >= 30
    missing = []
    for option, command in pairs:
        path = tuple(command.split())
        p = parser_for(path)
        subs = [a for a in p._actions if a.__class__.__name__ == "_SubParsersAction"]  # type: ignore[attr-defined]
        if subs:  # `model`: the option is one of at least one subcommand
            ok = any(option in sp._option_string_actions for sp in subs[0].choices.values())
        else:
            ok = option in p._option_string_actions  # type: ignore[attr-defined]
        if not ok:
            missing.append((command, option))
    assert not missing, f"docs/cli.md names options the commands do not take: {missing}"
