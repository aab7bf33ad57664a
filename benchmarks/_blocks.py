"""What the recorder benchmarks share: a 4-channel configuration and a source of pre-generated
blocks (the fake DAQ's waveform), delivered as fast as the queue takes them or at the sample
clock's pace."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from logger.config import ChannelConfig, DaqConfig, RecordingConfig
from logger.sim_daq import default_waveform
from logger.sources import AccelBlock, ChannelDescriptor


def four_channel_config(rate_hz: float) -> RecordingConfig:
    cfg = RecordingConfig(daq=DaqConfig(sample_rate_hz=rate_hz),
                          channels=tuple(ChannelConfig(name=f"ch{i}", physical_channel=f"cDAQ1Mod1/ai{i}") for i in range(4)))
    return dataclasses.replace(cfg, recorder=dataclasses.replace(cfg.recorder, flush_seconds=0.5))


class PregeneratedBlocks:
    """An AccelSource replaying 10 s of pre-generated blocks, cyclically.

    ``paced``: block k is handed over at start + (k+1)·n/fs of wall time (copy per block, as a
    driver read would); otherwise as fast as the queue takes them, for ``seconds`` of data, on
    a simulated clock (``now_ns``) starting at ``t0_ns``.
    """

    def __init__(self, rate_hz: float, *, seconds: float | None = None, paced: bool = False, n_channels: int = 4,
                 block_s: float = 0.1, seed: int = 7, t0_ns: int = 1_718_346_600 * 10**9, hold_back: bool = True):
        self.rate = rate_hz
        self.paced = paced
        # hold_back False: a stream that cannot wait for a full queue (drops blocks: OVERFLOW).
        self.hold_back = hold_back
        self.n = int(round(rate_hz * block_s))
        self.n_blocks = None if seconds is None else int(np.ceil(seconds * rate_hz / self.n))
        wave = default_waveform(seed=seed)
        self.bank = [wave(k * self.n, self.n, n_channels, rate_hz) for k in range(int(10 / block_s))]
        self._channels = tuple(ChannelDescriptor(name=f"ch{i}", physical_channel=f"cDAQ1Mod1/ai{i}",
                                                 actual_rate_hz=rate_hz, requested_rate_hz=rate_hz)
                               for i in range(n_channels))
        self.t0 = t0_ns
        self.now_ns = t0_ns
        self._stop = threading.Event()
        self._thread = None

    channels = property(lambda self: self._channels)
    sample_rate_hz = property(lambda self: self.rate)

    def open(self) -> None:
        pass

    def start(self, sink) -> None:
        self._thread = threading.Thread(target=self._run, args=(sink,), daemon=True)
        self._thread.start()

    def _run(self, sink) -> None:
        t0 = time.time_ns() if self.paced else self.t0
        mono0 = time.monotonic()
        k = 0
        if not self.hold_back:
            from logger.sources import BlockDropper

            dropper = BlockDropper(sink, time.time_ns)
        while not self._stop.is_set() and (self.n_blocks is None or k < self.n_blocks):
            first = k * self.n
            block = self.bank[k % len(self.bank)]
            if self.paced:
                due = mono0 + (k + 1) * self.n / self.rate
                if self._stop.wait(max(0.0, due - time.monotonic())):
                    return
                arrival, block = time.time_ns(), block.copy()
            else:
                arrival = self.now_ns = t0 + int((first + self.n) / self.rate * 1e9)
            item = AccelBlock(first, t0 + int(first / self.rate * 1e9), arrival, self.rate, block)
            if self.hold_back:
                sink(item)
            else:
                dropper(item)
            k += 1
        if not self.hold_back:
            dropper.flush()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)


def write_session(path, *, rate: float, hours: float, session_id: str, label: str, t0_ns: int, samples,
                  codes: bool = True) -> None:
    """Write a synthetic one-channel session (``carbody_mid_z``) straight through
    ``logger.recorder.PartWriter``: 10-minute parts of 0.1-s blocks ``samples(i0, t_s) -> (x, v)``
    (m/s², speed m/s) and a 1-Hz GPS velocity record; written as ``path.partial`` and renamed, so
    an interrupted run leaves no half session to be taken as cached. ``codes``: the samples as an
    NI 9233's 24-bit codes (format 2.0, as the recorder writes a module's channels; 10 mV/(m/s²),
    the nominal scaling of logger.sources), else float32 (an import's encoding)."""
    import json
    import shutil
    from pathlib import Path

    from logger import format as fmt
    from logger.config import load_config
    from logger.recorder import PartWriter

    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    cfg, raw = load_config(None)
    ch = "carbody_mid_z"
    block = int(rate * 0.1)
    part_blocks = int(600 / 0.1)
    n_blocks = int(hours * 3600 / 0.1)
    topics = [fmt.accel_topic(ch), fmt.TOPIC_VELOCITY, fmt.TOPIC_EVENT]
    from logger.sources import ni9233_scaling

    scaling = ni9233_scaling(0.010) if codes else None
    chain = {"sample_encoding": "int32-zigzag-delta", **scaling.to_metadata()} if scaling is not None else {}
    header = {
        fmt.META_SESSION: {"session_id": session_id, "sample_rate_hz": repr(float(rate)), "channels": ch,
                           "label": label, "config_json": json.dumps(cfg.to_dict())},
        fmt.META_CHANNEL_PREFIX + ch: {"coupling": "AC", "sensor_model": "Brüel & Kjær 4514", "topic": fmt.accel_topic(ch),
                                          **chain},
        fmt.META_GPS: {"present": "true"},
    }
    writer = None
    for k in range(n_blocks):
        if k % part_blocks == 0:
            if writer is not None:
                writer.close({"exit_status": "continued"})
            writer = PartWriter(tmp / fmt.PART_PATTERN.format(index=k // part_blocks), topics, header, raw)
        i0 = k * block
        x, v = samples(i0, (i0 + np.arange(block)) / rate)
        t_ns = t0_ns + int(round(i0 * 1e9 / rate))
        coded = {"codes": scaling.quantise(x)} if scaling is not None else {"samples": np.asarray(x, np.float32)}
        writer.write(fmt.accel_topic(ch), t_ns, t_ns, fmt.encode_accel_block(
            first_sample_time_ns=t_ns, first_sample_index=i0, sample_rate_hz=rate, speed_valid=True, speed_mps=v,
            speed_age_s=0.0, **coded))
        if k % 10 == 0:  # one GPS epoch per second
            recv = t_ns + 100_000_000
            vel = fmt.GpsVelocity(gps_time_ns=t_ns, receive_time_ns=recv, epoch_receive_time_ns=recv, valid=True,
                                  speed_known=True, speed_mps=v, source="RMC", quality=1, satellites=9, hdop=0.9)
            writer.write(fmt.TOPIC_VELOCITY, recv, t_ns, vel.SerializeToString())
        if k % 50 == 0:
            writer.flush()
    writer.close({"exit_status": "success", "first_sample_time_ns": str(t0_ns)})
    tmp.rename(path)
