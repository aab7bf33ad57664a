"""The recording format module: generated code in sync, messages round-trip, enums agree."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from gps.events import EVENT_KINDS
from logger import format as fmt
from logger.proto import carbody_pb2

PROTO_DIR = Path(fmt.__file__).parent / "proto"


def test_generated_code_matches_the_proto(tmp_path):
    subprocess.run([sys.executable, "-m", "grpc_tools.protoc", f"-I{PROTO_DIR}", f"--python_out={tmp_path}", "carbody.proto"],
                   check=True, cwd=PROTO_DIR)
    assert (tmp_path / "carbody_pb2.py").read_bytes() == (PROTO_DIR / "carbody_pb2.py").read_bytes(), \
        "logger/proto/carbody_pb2.py is stale: regenerate it (see docs/recording-format.md)"


def test_event_kinds_are_the_protobuf_enum():
    names = [v.name for v in carbody_pb2.EventKind.DESCRIPTOR.values if v.number != 0]
    assert tuple(names) == EVENT_KINDS
    for k in EVENT_KINDS:
        assert fmt.event_kind_name(fmt.event_kind_value(k)) == k


def test_accel_block_round_trip_is_bit_exact():
    rng = np.random.default_rng(3)
    x = rng.standard_normal(2000).astype(np.float32) * 0.3
    data = fmt.encode_accel_block(first_sample_time_ns=1_718_346_600_123_456_789, first_sample_index=123_456_789_012,
                                  sample_rate_hz=2000.0, samples=x, speed_valid=True, speed_mps=38.88, speed_age_s=0.42)
    m = fmt.AccelBlock.FromString(data)
    y = fmt.unpack_samples(m.samples)
    assert y.tobytes() == x.tobytes()
    assert m.sample_count == 2000
    assert m.first_sample_index == 123_456_789_012
    assert m.first_sample_time_ns == 1_718_346_600_123_456_789
    assert (m.speed.valid, m.speed.speed_mps, m.speed.age_s) == (True, 38.88, 0.42)


def test_location_fix_is_the_foxglove_schema():
    loc = fmt.location_fix(gps_time_ns=1_718_346_600_500_000_000, lat=44.4466, lon=26.0731, alt_m=80.0, hdop=0.9)
    assert loc.DESCRIPTOR.full_name == "foxglove.LocationFix"
    assert loc.timestamp.ToNanoseconds() == 1_718_346_600_500_000_000
    assert abs(loc.position_covariance[0] - (0.9 * 5) ** 2) < 1e-9
    assert fmt.message_class(fmt.TOPIC_FIX) is type(loc)


def test_each_channel_position_axis_and_polarity_are_recorded_with_its_chain(tmp_path, record_fast, simulated_config):
    # The modal analysis names bounce and bending from the phase between positions: the
    # placement is part of the channel's recorded chain (not only of the configuration).
    import dataclasses

    from logger.reader import Recording

    cfg = simulated_config()
    mid = cfg.channels[0]
    bogie = dataclasses.replace(mid, name="carbody_bogie2_z", physical_channel="cDAQ1Mod1/ai1", position_m=-9.5, polarity=-1)
    cfg = dataclasses.replace(cfg, channels=(mid, bogie))

    class TwoChannels:  # the foundation's waveform on both channels
        n_channels = 2

        def __init__(self, rate):
            from logger.simulate import TwoResonanceWaveform

            self.one = TwoResonanceWaveform(rate)

        def next_block(self, t_s, speed_mps, distance_m):
            x = self.one.next_block(t_s, speed_mps, distance_m)
            return np.vstack([x, -x])

        def describe(self):
            return {"waveform": "two channels"}

    record_fast(tmp_path / "s", 3.0, cfg, waveform=TwoChannels(cfg.daq.sample_rate_hz))
    rec = Recording(tmp_path / "s")
    chains = {c: rec.channel_chain(c) for c in rec.channels}
    assert (chains["carbody_mid_z"].position_m, chains["carbody_mid_z"].axis, chains["carbody_mid_z"].polarity) == (0.0, "z", 1)
    assert (chains["carbody_bogie2_z"].position_m, chains["carbody_bogie2_z"].polarity) == (-9.5, -1)
    meta = rec.channel_metadata("carbody_bogie2_z")
    assert (meta["position_m"], meta["axis"], meta["polarity"]) == ("-9.5", "z", "-1")
