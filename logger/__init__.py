"""carbody.logger — acquisition and recording: sources of acceleration (simulated, NI-DAQmx),
the crash-safe MCAP recorder, the recording format and its reader.

Imports ``gps``; never ``processing``.
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())


class LoggerError(Exception):
    """Base of every error raised by the logger package (configuration, recording, reading)."""


class ConfigError(LoggerError, ValueError):
    """A configuration file or value is wrong; the message names the field and the value."""


class RecordingError(LoggerError, ValueError):
    """A recording cannot be read or written; the message names the file."""
