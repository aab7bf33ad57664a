"""carbody.processing — offline analysis of recordings: sequences, r.m.s., spectra, peaks,
speed bins, the vehicle model, reports and replay. Imports ``logger`` and ``gps``.
Works without nidaqmx and pyserial installed.
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())


class ProcessingError(Exception):
    """Base of every error raised by the processing package."""


class AnalysisError(ProcessingError, ValueError):
    """Input that cannot be analysed; the message says which and why."""


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("carbody")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "unknown"
