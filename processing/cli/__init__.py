"""The ``carbody`` program: one dispatcher, one error policy (docs/cli.md).

Subcommands are registered by the package they belong to (``gps``: gps; ``logger``: record,
info, import, sim-daq, devices; ``processing``: analyse, report, replay, export, model, demo).
A handler returns its exit status; bad input raises its package's error. Exit statuses:

    0  success (a recording stopped by the user, ``abort``, included)
    1  the work ran but failed (``record`` ending in ``fail``, a ``check`` that FAILs, ...)
    2  bad input, or refused before starting (``GpsError``, ``LoggerError``,
       ``ProcessingError``, an OS error on a file named by the user, an argparse error)
    3  internal error (anything else): one line, the traceback only with ``--debug``
  130  interrupted (Ctrl-C) outside a recording

Every message is one line on stderr: ``carbody: error: …``, ``carbody: warning: …``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import NoReturn

from gps import GpsError
from logger import LoggerError

from processing import ProcessingError, version

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class UsageError(ProcessingError):
    """A command line argparse refused (unknown option, missing argument, bad choice)."""


class CarbodyArgumentParser(argparse.ArgumentParser):
    """argparse with its errors as one line through the dispatcher (not usage + message + exit)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def model_waveform_factory(cfg):
    """The simulated train's waveform: the vehicle model's time-domain simulation, unless the
    configuration asks for the simple two-resonance shaping (None: logger's default)."""
    if cfg.simulation.waveform != "model":
        return None
    from processing.model.simulate import waveform_from_config

    return waveform_from_config(cfg)


def live_view_factory(options, cfg):
    """`record --live*`: the Rerun live view (processing.replay.live_view, imported only when asked)."""
    from processing.replay.live_view import LiveView

    return LiveView.create(options, cfg)


#: Every top-level command, in the order of ``carbody --help``: the module that registers it and
#: its one-line help. A module is imported only when one of its commands runs, so ``carbody
#: --help`` and ``--version`` import none of them (start-up; tests/test_cli.py checks that each
#: module registers its commands with the help written here).
COMMANDS: dict[str, tuple[str, str]] = {
    "record": ("logger.cli", "record a session (simulated train, NI-DAQmx, or NI gRPC)"),
    "mark": ("logger.cli", "mark a moment in a running recording (from another terminal)"),
    "info": ("logger.info_cli", "what a part or session contains"),
    "sim-daq": ("logger.daq_cli", "run a fake NI-DAQmx gRPC Device Server (cDAQ-9171 + NI 9233) on 127.0.0.1"),
    "devices": ("logger.daq_cli", "list NI-DAQmx devices and modules, and serial ports"),
    "check": ("logger.check", "pre-run check of the chain (DAQ, signal, GPS, disk, clock, sleep); no session"),
    "gps": ("gps.cli", "GPS receiver: live view of a port, or parse an NMEA capture file"),
    "analyse": ("processing.cli.analyse", "sequences, r.m.s., spectra, peaks, comfort per speed bin"),
    "report": ("processing.cli.analyse", "one self-contained HTML report of one or more sessions"),
    "import": ("logger.import_cli", "make a carbody session from another logger's acceleration file and an NMEA capture"),
    "model": ("processing.cli.model", "vertical vehicle model: eigen, frf, psd, rms, bars-study, accelerance, fit"),
    "replay": ("processing.cli.replay", "replay a recording in Rerun (map, speed, acceleration, sequences, spectrogram)"),
    "export": ("processing.cli.export", "a session's samples with time, speed and flags as CSV or MATLAB .mat"),
    "demo": ("processing.cli.demo", "record a simulated run (--fast), analyse it, print the summary"),
    "lab": ("processing.cli.lab", "lab demonstrator: stepped-sine accelerance of the scale carbody (thesis 8.3)"),
    "campaign": ("processing.cli.campaign", "many sessions analysed as one: Parquet datasets, comparisons (Dask)"),
}
ALIASES = {"analyze": "analyse"}


def _register(module_name: str, sub) -> None:
    import importlib

    module = importlib.import_module(module_name)
    if module_name == "logger.cli":  # the model's waveform and the live view are injected (logger never imports processing)
        module.register(sub, waveform_factory=model_waveform_factory, live_view_factory=live_view_factory)
    elif module_name == "processing.cli.demo":
        module.register(sub, main, waveform_factory=model_waveform_factory)
    else:
        module.register(sub)


def build_parser(command: str | None = "*") -> argparse.ArgumentParser:
    """The program's parser. ``command``: the command about to run (its module is registered,
    every other command is listed with its help only); ``"*"``: every command registered."""
    parser = CarbodyArgumentParser(prog="carbody", description="On-train logger and spectral analyser of vertical carbody acceleration.")
    parser.add_argument("--debug", action="store_true", help="verbose logging; show tracebacks of internal errors")
    parser.add_argument("--version", action="version", version=f"carbody {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    command = ALIASES.get(command, command) if command else command
    modules = dict.fromkeys(m for name, (m, _) in COMMANDS.items() if command == "*" or name == command)
    for module_name in modules:
        _register(module_name, sub)
    # The others as entries of `carbody --help` only, in COMMANDS' order (argparse lists them
    # in the order added, so the list is rebuilt in that order).
    registered = dict(sub._name_parser_map)
    actions = {a.dest: a for a in sub._choices_actions}
    sub._choices_actions.clear()
    for name, (_, text) in COMMANDS.items():
        if name in actions:
            sub._choices_actions.append(actions[name])
        elif name not in registered:
            sub.add_parser(name, help=text, add_help=False)
    return parser


def _command_word(argv: list[str]) -> str | None:
    """The command of a command line (its first word that is not an option), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


class _Formatter(logging.Formatter):
    """``carbody: warning: message`` (with --debug the logger's name too)."""

    def __init__(self, debug: bool):
        super().__init__()
        self.debug = debug

    def format(self, record: logging.LogRecord) -> str:
        where = f"{record.name}: " if self.debug else ""
        text = f"carbody: {record.levelname.lower()}: {where}{record.getMessage()}"
        if record.exc_info and self.debug:
            text += "\n" + self.formatException(record.exc_info)
        return text


def _setup_logging(debug: bool) -> None:
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_carbody", False):
            root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler._carbody = True  # type: ignore[attr-defined]  # ours to replace on the next main()
    handler.setFormatter(_Formatter(debug))
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if debug else logging.WARNING)


def _safe_output() -> None:
    """Never a UnicodeEncodeError ("București", "ζ", "→") on a console or a redirected stream
    in a narrow code page (cp1252 on Windows): unencodable characters become \\uXXXX escapes."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="backslashreplace")
            except (ValueError, OSError):  # a closed or detached stream: nothing to protect
                pass


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename:
        return f"{exc.filename}: {exc.strerror or exc}"
    text = str(exc).strip() or type(exc).__name__
    return " ".join(text.splitlines())


def split_debug(argv: list[str]) -> tuple[list[str], bool]:
    """``--debug`` is the program's own option, accepted anywhere on the line (before or after
    the command, docs/cli.md); it is taken out before argparse sees the command's options.
    After a lone ``--`` every word is an argument, never an option."""
    end = argv.index("--") if "--" in argv else len(argv)
    rest = [a for a in argv[:end] if a != "--debug"] + argv[end:]
    return rest, len(rest) != len(argv)


def _traceback(exc: BaseException) -> None:
    import traceback

    traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    argv, debug = split_debug(sys.argv[1:] if argv is None else list(argv))
    _safe_output()
    _setup_logging(debug)
    if argv[:1] == ["--version"]:  # answered before any command module is imported
        print(f"carbody {version()}")
        return EXIT_OK
    try:
        parser = build_parser(_command_word(argv))
        args = parser.parse_args(argv)
        args.debug = debug
        return int(args.func(args) or 0)
    except SystemExit as exc:  # --help, --version
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_BAD_INPUT
    except BrokenPipeError:  # `carbody analyse ... | head`: the reader went away
        return EXIT_OK
    except ModuleNotFoundError as exc:  # an optional part of carbody (an extra) not installed
        from processing.extras import missing_extra_message

        msg = missing_extra_message(exc)
        if debug:
            _traceback(exc)
        if msg is None:  # not an optional part: a broken installation, an internal error
            print(f"carbody: internal error: {type(exc).__name__}: {_one_line(exc)} (run with --debug for details)", file=sys.stderr)
            return EXIT_INTERNAL
        print(f"carbody: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (GpsError, LoggerError, ProcessingError, OSError) as exc:
        # Bad input stays bad input with --debug: the same line and exit 2; --debug adds where it
        # was raised (a usage error has no interesting stack).
        if debug and not isinstance(exc, UsageError):
            _traceback(exc)
        print(f"carbody: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("carbody: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # never a traceback in the field
        if debug:
            _traceback(exc)
        print(f"carbody: internal error: {type(exc).__name__}: {_one_line(exc)} (run with --debug for details)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
