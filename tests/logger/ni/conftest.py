"""Fixtures of the NI tests: a fake NI gRPC Device Server and helpers (``ni`` fixture)."""

from __future__ import annotations

import dataclasses
import time
import types

import numpy as np
import pytest

from logger.config import ChannelConfig, DaqConfig, RecordingConfig
from logger.sim_daq import FakeDaqServer


def make_cfg(n_channels: int = 4, rate: float = 2000.0, buffer_s: float = 10.0, block_s: float = 0.1,
             **channel_overrides) -> RecordingConfig:
    chans = tuple(
        dataclasses.replace(ChannelConfig(name=f"ch{i}", physical_channel=f"cDAQ1Mod1/ai{i}",
                                          sensor_serial=f"SN{100 + i}"), **channel_overrides)
        for i in range(n_channels)
    )
    return RecordingConfig(daq=DaqConfig(sample_rate_hz=rate, buffer_seconds=buffer_s, block_seconds=block_s,
                                         grpc_block_seconds=block_s),
                           channels=chans)


def collect(source, seconds: float, until=None):
    """Run a started-later source for ``seconds`` (or until ``until(items)``), return the items."""
    items: list = []
    source.start(items.append)
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            if until is not None and until(items):
                break
            time.sleep(0.05)
    finally:
        source.stop()
    return items


def blocks_of(items):
    return [i for i in items if hasattr(i, "samples")]


def events_of(items, kind=None):
    return [i for i in items if hasattr(i, "kind") and (kind is None or i.kind == kind)]


def assert_bit_identical(server, blocks, n_channels=4, rate=2000.0):
    for b in blocks:
        want = server.expected_samples(b.first_sample_index, b.n_samples, n_channels, rate).astype(np.float32)
        got = b.samples.astype(np.float32)
        assert np.array_equal(got, want), f"block at {b.first_sample_index} differs"


@pytest.fixture(scope="session")
def ni():
    """Helpers: make_cfg, collect, blocks_of, events_of, assert_bit_identical."""
    return types.SimpleNamespace(make_cfg=make_cfg, collect=collect, blocks_of=blocks_of, events_of=events_of,
                                 assert_bit_identical=assert_bit_identical, HoldBackSink=HoldBackSink)


@pytest.fixture
def fake_server():
    """Factory: ``fake_server(**kwargs)`` starts a FakeDaqServer, stopped after the test."""
    servers = []

    def make(**kwargs) -> FakeDaqServer:
        s = FakeDaqServer(**kwargs).start()
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.stop()


class HoldBackSink:
    """A bounded sink as the recorder's: ``has_room()`` is False while ``full`` is set (the NI
    source must then not read: the samples stay in the driver's buffer)."""

    def __init__(self):
        import threading

        self.items: list = []
        self.full = threading.Event()

    def has_room(self) -> bool:
        return not self.full.is_set()

    def __call__(self, item) -> None:
        self.items.append(item)
