"""carbody.gps — the GPS side of the logger: NMEA framing and strict parsing, fix assembly,
the serial (pyserial) and simulated receivers, and the simulated train route.

This package sits at the bottom of the dependency chain (``gps`` <- ``logger`` <- ``processing``)
and imports neither of the other two.
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())


class GpsError(Exception):
    """Base of every error raised by the gps package."""
