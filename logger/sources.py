"""What flows from the sources into the recorder.

Every source (simulated, NI-DAQmx, serial GPS, simulated GPS) runs on its own thread or driver
callback and hands items to a *sink* (``Callable[[object], None]``, normally ``queue.put``).
The callback side only copies and queues; the recorder's writer thread does everything else
(the python-sounddevice rule: no file I/O, no blocking in the callback).

Items:

- :class:`AccelBlock` — a block of samples of all channels of one acquisition task.
- ``gps.events.SourceEvent`` — a fault or state change of a source (gap, overflow, unplug, ...).
- ``gps.nmea.RawLine`` — one NMEA line as received, with its host receive time.

Lifecycle: every source is a context manager whose ``close()`` releases everything it holds
(driver task, port, threads, an in-process fake server); ``close()`` is idempotent and may be
called in any state (never opened, opened, started, stopped). The recorder enters every source
into one ``contextlib.ExitStack`` before the pre-flight, so a refusal or a failure anywhere
closes all of them (:func:`managed`). ``stop()`` ends delivery and returns once the source's
threads have ended: the recorder first stops blocking the sink (nothing a source hands over
then waits), so a stop never waits on a full queue.
"""

from __future__ import annotations

import contextlib
import logging

from dataclasses import dataclass
from typing import Callable, Mapping, Protocol, runtime_checkable

import numpy as np

from gps.events import EVENT_KINDS, SourceEvent  # noqa: F401  (re-exported)

from .format import ENCODING_NAMES, INT32_ZIGZAG_DELTA, ChannelChain, Scaling

log = logging.getLogger(__name__)

Sink = Callable[[object], None]


class SourceLifecycle:
    """Mixin: ``with source:`` closes it on the way out (``close()`` defaults to ``stop()``)."""

    def close(self) -> None:
        stop = getattr(self, "stop", None)
        if stop is not None:
            stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def close_source(source: object) -> None:
    """Close a source whatever it is: its ``close()``, else its ``stop()`` (older sources whose
    stop also releases the driver). A failure to close is logged in one line, never raised: it
    must not hide the reason the recording ended."""
    close = getattr(source, "close", None) or getattr(source, "stop", None)
    if close is None:
        return
    try:
        close()
    except Exception as exc:  # noqa: BLE001 - closing after a fault may fail again
        log.warning("closing %s failed: %s", type(source).__name__, exc, exc_info=log.isEnabledFor(logging.DEBUG))


@contextlib.contextmanager
def managed(source: object):
    """``with managed(src):`` — ``src`` is closed on the way out, whether or not it is a context
    manager itself (for :class:`contextlib.ExitStack`)."""
    try:
        yield source
    finally:
        close_source(source)


class BlockDropper:
    """For a source that cannot hold back (a real-time stream with no buffer of its own):
    offers each block to the sink and, when the sink is full, drops it. Consecutive dropped
    blocks are one ``OVERFLOW`` event with the exact range (``sample_index`` = first dropped
    sample, ``lost_samples`` = count), handed over just before the next block that fits (or at
    :meth:`flush`), so the event always precedes the samples after the hole."""

    def __init__(self, sink: Sink, clock: Callable[[], int], source: str = "daq"):
        self.sink, self.clock, self.source = sink, clock, source
        self._pending: tuple[int, int, int] | None = None  # (first index, count, time of the first drop)
        self.dropped_blocks = 0
        self.dropped_samples = 0

    def __call__(self, block: "AccelBlock") -> bool:
        """Hand ``block`` over, or drop it (False); never blocks."""
        if self._pending is not None:
            if not sink_has_room(self.sink):
                return self._drop(block)
            self.flush()
        if sink_offer(self.sink, block):
            return True
        return self._drop(block)

    def _drop(self, block: "AccelBlock") -> bool:
        self.dropped_blocks += 1
        self.dropped_samples += block.n_samples
        if self._pending is None:
            self._pending = (block.first_sample_index, block.n_samples, self.clock())
        else:
            first, _count, t = self._pending
            self._pending = (first, block.first_sample_index + block.n_samples - first, t)
        return False

    def flush(self) -> None:
        if self._pending is None:
            return
        first, count, t = self._pending
        self._pending = None
        self.sink(SourceEvent("OVERFLOW", t, f"writer queue full: {count} samples dropped at the source "
                              f"(samples {first}–{first + count - 1})", first, count, self.source))


def sink_has_room(sink: Sink) -> bool:
    """Whether a sink can take a block now without blocking (a plain callable always can).

    The recorder's sink is bounded (its queue is sized in seconds of data); a source that can
    hold back (the NI source leaves samples in the driver's buffer, where an overrun is counted
    exactly) asks this before reading, a source that cannot uses :func:`sink_offer`.
    """
    has_room = getattr(sink, "has_room", None)
    return True if has_room is None else bool(has_room())


def sink_offer(sink: Sink, item: object) -> bool:
    """Hand ``item`` over without blocking; False when the sink is full (the caller records the drop)."""
    offer = getattr(sink, "offer", None)
    if offer is None:
        sink(item)
        return True
    return bool(offer(item))


#: The NI 9233's converter as the simulated sources and the fake DAQ model it: 24-bit codes over
#: its ±5 V input range (NI 9233 specifications: 24-bit resolution, ±5 V), i.e. a code of
#: 5 V / 2²³ ≈ 0.596 µV, no offset. Nominal (assumed): a real module's polynomial is its own
#: calibration and is read from the driver (``ai_dev_scaling_coeff``), never taken from here.
NI9233_BITS = 24
NI9233_NOMINAL_COEFFICIENTS = (0.0, 5.0 / 2 ** 23, 0.0, 0.0)


def ni9233_scaling(volts_per_unit: float, coefficients: tuple[float, ...] = NI9233_NOMINAL_COEFFICIENTS) -> Scaling:
    """The scaling of a channel on an NI 9233 with a sensor of ``volts_per_unit`` V per m/s²."""
    return Scaling(tuple(float(c) for c in coefficients), float(volts_per_unit))


def scaling_fields(scaling: Scaling | None) -> dict[str, object]:
    """The :class:`ChannelDescriptor` fields that record a channel's scaling (none: float samples)."""
    if scaling is None:
        return {}
    meta = scaling.to_metadata()
    return {"sample_encoding": ENCODING_NAMES[INT32_ZIGZAG_DELTA], "scale_coefficients": meta["scale_coefficients"],
            "scale_volts_per_unit": float(scaling.volts_per_unit)}


@dataclass(frozen=True)
class AccelBlock:
    """Samples of every channel of a task, contiguous in the sample clock.

    ``samples`` has shape (n_channels, n) in m/s². ``first_sample_index`` counts samples since
    the start of the session on the sample clock (it jumps forward over a gap, never back).
    ``first_sample_time_ns`` is the host-clock time of the first sample (start time + index ÷
    actual rate); ``arrival_time_ns`` is the host clock when the block reached the sink.

    ``codes`` (format 2.0): the converter's int32 codes, shape (n_channels, n), when the source
    has them (the NI raw read, the simulated converter), with ``scaling`` (one
    :class:`logger.format.Scaling` per channel) such that ``samples[i] ==
    scaling[i].values(codes[i])``. The recorder writes the codes of a channel whose scaling is
    the one recorded in the part, the float samples otherwise.
    """

    first_sample_index: int
    first_sample_time_ns: int
    arrival_time_ns: int
    sample_rate_hz: float
    samples: np.ndarray
    codes: np.ndarray | None = None
    scaling: tuple[Scaling, ...] | None = None

    @property
    def n_samples(self) -> int:
        return int(self.samples.shape[1])


@dataclass(frozen=True)
class ChannelDescriptor(ChannelChain):
    """One acceleration channel and its measurement chain, as a source describes it: the
    recorded document (:class:`logger.format.ChannelChain`, every field written to every part)
    with a source's defaults — the thesis's position (section 8.2: mid-carbody, on the floor,
    vertical, positive up). ``name`` is the topic suffix (``/accel/<name>``); ``topic`` is set
    by the recorder."""

    location: str = "carbody middle, floor"
    direction: str = "vertical"
    axis: str = "z"
    polarity: int = 1


@runtime_checkable
class AccelSource(Protocol):
    """An acquisition task: one sample clock, 1–n channels.

    ``open()`` checks and configures (raising ``logger.ConfigError`` before anything is
    recorded), after which ``channels`` and ``sample_rate_hz`` (the *actual* rate) are valid.
    ``start(sink)`` begins delivering :class:`AccelBlock` and :class:`SourceEvent` items from
    the source's own thread or callback; ``stop()`` ends it and returns when no more items come;
    ``close()`` releases everything (see the module docstring; optional for older sources, whose
    ``stop()`` then stands in).
    """

    @property
    def channels(self) -> tuple[ChannelDescriptor, ...]: ...

    @property
    def sample_rate_hz(self) -> float: ...

    def open(self) -> None: ...

    def start(self, sink: Sink) -> None: ...

    def stop(self) -> None: ...


@runtime_checkable
class GpsSource(Protocol):
    """A receiver: delivers ``gps.nmea.RawLine`` and :class:`SourceEvent` items to the sink."""

    def describe(self) -> Mapping[str, str]: ...

    def start(self, sink: Sink) -> None: ...

    def stop(self) -> None: ...


@runtime_checkable
class AccelWaveform(Protocol):
    """A generator of simulated acceleration, given the train's motion at each sample.

    ``next_block`` is called with contiguous blocks; it keeps its own filter state. Arrays are
    per sample: time since departure (s), speed (m/s), distance along the route (m). Returns
    shape (n_channels, n) in m/s². ``describe()`` gives what the recording should say about the
    simulation (e.g. the true bounce and bending frequencies), as strings.
    """

    n_channels: int

    def next_block(self, t_s: np.ndarray, speed_mps: np.ndarray, distance_m: np.ndarray) -> np.ndarray: ...

    def describe(self) -> Mapping[str, str]: ...
