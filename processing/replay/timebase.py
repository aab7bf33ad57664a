"""The replay's time base: host clock → GPS UTC through the recording's one clock mapping
(processing/speed.py), GPS UTC → distance along the route from the /gps/fix positions, and the
Rerun timelines they feed (``gps_time``, ``distance_m``, ``sample_index``; docs/replay.md)."""

from __future__ import annotations

import math

import numpy as np

from gps.route import haversine_m
from logger.reader import Recording

TIMELINE_UTC = "gps_time"
TIMELINE_DISTANCE = "distance_m"
TIMELINE_SAMPLE = "sample_index"


def cumulative_distance_m(lat, lon) -> np.ndarray:
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    if len(lat) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(haversine_m(lat[:-1], lon[:-1], lat[1:], lon[1:]))])


class RouteClock:
    """Host clock → GPS UTC (one offset), and GPS UTC → distance along the route from the
    /gps/fix positions, which arrive during the pass over the acceleration."""

    def __init__(self, offset_ns: int, distance_timeline: bool):
        self.offset_ns = offset_ns  # host − UTC (0 when the recording has no valid fix)
        self.distance_timeline = distance_timeline
        self._utc: list[int] = []
        self._lat: list[float] = []
        self._lon: list[float] = []
        self._arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def add_position(self, utc_ns: int, lat: float, lon: float) -> None:
        """One /gps/fix position (its time is GPS UTC)."""
        t, lat, lon = int(utc_ns), float(lat), float(lon)
        if t > 0 and math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180:
            self._utc.append(t)
            self._lat.append(lat)
            self._lon.append(lon)
            self._arrays = None

    @property
    def positions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(utc_ns, lat, lon, cumulative distance m) in time order, one per GPS epoch (the last
        recorded: a revision of an epoch replaces the earlier record)."""
        if self._arrays is None:
            t = np.array(self._utc, np.int64)
            o = np.argsort(t, kind="stable")
            t, lat, lon = t[o], np.array(self._lat, float)[o], np.array(self._lon, float)[o]
            last = np.append(np.diff(t) > 0, True) if len(t) else np.zeros(0, bool)
            t, lat, lon = t[last], lat[last], lon[last]
            self._arrays = (t, lat, lon, cumulative_distance_m(lat, lon))
        return self._arrays

    def utc(self, host_ns) -> np.ndarray:
        return np.asarray(host_ns, np.int64) - self.offset_ns

    def distance(self, utc_ns) -> np.ndarray:
        t, _, _, d = self.positions
        if len(t) == 0:
            return np.zeros(np.shape(utc_ns), np.int64)
        return np.floor(np.interp(np.asarray(utc_ns, np.float64), t.astype(np.float64), d)).astype(np.int64)


def indexes(rr, clock: RouteClock, utc_ns, sample_index=None) -> list:
    utc_ns = np.asarray(utc_ns, np.int64)
    cols = [rr.TimeColumn(TIMELINE_UTC, timestamp=utc_ns.astype("datetime64[ns]"))]
    if clock.distance_timeline:
        cols.append(rr.TimeColumn(TIMELINE_DISTANCE, sequence=clock.distance(utc_ns)))
    if sample_index is not None:
        cols.append(rr.TimeColumn(TIMELINE_SAMPLE, sequence=np.asarray(sample_index, np.int64)))
    return cols


def clock_offset_ns(recording: Recording) -> int | None:
    """The host − UTC offset: the analysis's own mapping (processing/speed.py, recording_speed)."""
    from processing.speed import recording_speed

    _, mapping = recording_speed(recording)
    return mapping.offset_ns if mapping else None


def route_clock(recording: Recording, offset_ns: int) -> RouteClock:
    """The clock of a replay, with every recorded position (the reader's scan already has them)."""
    clock = RouteClock(offset_ns, distance_timeline=bool(recording.positions))
    for p in recording.positions:
        clock.add_position(p.gps_time_ns, p.lat, p.lon)
    return clock
