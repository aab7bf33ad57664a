"""Optional parts of carbody (the extras of pyproject.toml) and the one line a user sees when a
command needs one that is not installed (exit status 2, docs/cli.md)."""

from __future__ import annotations

import importlib.util

from processing import ProcessingError

#: top-level module -> the extra that installs it
EXTRA_OF = {"nidaqmx": "ni", "grpc": "ni", "serial": "serial", "matplotlib": "report", "pyarrow": "report", "rerun": "replay",
            "rerun_cli": "replay", "nptdms": "tdms", "dask": "campaign", "distributed": "campaign"}


class MissingExtra(ProcessingError):
    """A command needs an optional part of carbody that is not installed."""


def hint(module: str) -> str:
    extra = EXTRA_OF.get(module.split(".")[0])
    return f"pip install 'carbody[{extra}]'" if extra else f"pip install {module}"


def missing_extra_message(exc: ModuleNotFoundError) -> str | None:
    """The user's line for an import of an optional dependency that failed (None: not one)."""
    root = (exc.name or "").split(".")[0]
    if root not in EXTRA_OF:
        return None
    return f"{root} is not installed (optional part '{EXTRA_OF[root]}' of carbody): {hint(root)}"


def require(module: str, what: str) -> None:
    """Refuse before any work starts when ``what`` needs ``module`` and it is not installed."""
    if importlib.util.find_spec(module) is None:
        raise MissingExtra(f"{what} needs {module}, which is not installed: {hint(module)}")


def available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None
