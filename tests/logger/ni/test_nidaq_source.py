"""NidaqSource through the real nidaqmx gRPC client against the fake NI gRPC Device Server."""

from __future__ import annotations

import time

import numpy as np
import pytest

from logger import ConfigError
from logger.nidaq import NidaqSource
from logger.sim_daq import DriverError, Stall, Unplug


RATE = 2000.0


def _open(server, cfg, **kw) -> NidaqSource:
    src = NidaqSource(cfg, address="grpc://" + server.address, **kw)
    src.open()
    return src


def test_four_channels_recorded_bit_identical_with_contiguous_indices(fake_server, ni):
    server = fake_server()
    src = _open(server, ni.make_cfg())
    assert src.sample_rate_hz == RATE
    assert [c.name for c in src.channels] == ["ch0", "ch1", "ch2", "ch3"]
    c = src.channels[2]
    assert (c.physical_channel, c.daq_module, c.daq_serial) == ("cDAQ1Mod1/ai2", "NI 9233", "1F2A3B4")
    assert (c.sensitivity, c.iepe_current_a, c.actual_rate_hz, c.sensor_serial) == (10.0, 0.002, RATE, "SN102")
    assert c.extra["chassis"] == "cDAQ-9171"
    t_wall = time.time_ns()
    items = ni.collect(src, 1.6)
    blocks = ni.blocks_of(items)
    assert [e.kind for e in ni.events_of(items)] == ["SETTLING"]  # after START, nothing else
    assert len(blocks) >= 10
    assert all(b.samples.shape == (4, 200) for b in blocks)
    assert [b.first_sample_index for b in blocks] == list(range(0, 200 * len(blocks), 200))
    ni.assert_bit_identical(server, blocks)
    # Times: host clock, monotonic, spaced by the sample clock, close to when the task started.
    times = np.array([b.first_sample_time_ns for b in blocks])
    spacing = np.diff(times) * 1e-9
    assert np.all(spacing > 199 / RATE) and np.all(np.abs(spacing - 0.1) < 0.002)
    assert abs(times[0] - t_wall) < 0.5e9
    # A block never arrives before its last sample exists, except by what the monotonic
    # placement had to hold back (reported, small).
    rep = src.clock_report()
    held_back_ns = float(rep["max_monotonic_adjust_us"]) * 1e3
    assert held_back_ns < 20e6
    for b in blocks:
        assert b.arrival_time_ns + held_back_ns + 1 >= b.first_sample_time_ns + (b.n_samples - 1) / RATE * 1e9
    assert rep["gaps"] == "0" and int(rep["samples_read"]) == 200 * len(blocks)


def test_overrun_gives_gap_with_the_servers_exact_count_and_right_indices_and_times(fake_server, ni):
    # 0.4 s ring buffer; the host gets no events for 1.2 s from sample 1000: ≥ 0.8 s overwritten.
    server = fake_server(faults=[Stall(at_index=1000, seconds=1.2)])
    src = _open(server, ni.make_cfg(buffer_s=0.4))
    items = ni.collect(src, 4.0, until=lambda it: len(ni.events_of(it, "GAP")) and len(ni.blocks_of(it)) > 22)
    gaps = ni.events_of(items, "GAP")
    assert len(gaps) == 1 and not ni.events_of(items, "ERROR")
    gap = gaps[0]
    assert server.dropped_samples > 0.7 * RATE
    assert gap.lost_samples == server.dropped_samples
    assert gap.sample_index == server.skipped[0][0]
    blocks = ni.blocks_of(items)
    before = [b for b in blocks if b.first_sample_index < gap.sample_index]
    after = [b for b in blocks if b.first_sample_index >= gap.sample_index]
    assert before[-1].first_sample_index + 200 == gap.sample_index
    assert after[0].first_sample_index == gap.sample_index + gap.lost_samples
    assert [b.first_sample_index for b in after] == list(range(after[0].first_sample_index,
                                                            after[0].first_sample_index + 200 * len(after), 200))
    ni.assert_bit_identical(server, blocks)
    # The sample clock kept running: time still follows the index across the gap.
    t0 = before[0].first_sample_time_ns
    for b in after:
        expected = t0 + (b.first_sample_index - before[0].first_sample_index) / RATE * 1e9
        assert abs(b.first_sample_time_ns - expected) < 3e6
    assert src.clock_report()["lost_samples_exact"] == str(gap.lost_samples)


def test_unplugged_device_lost_regained_gap_estimated_from_host_time(fake_server, ni):
    server = fake_server(faults=[Unplug(at_index=1200, seconds=1.0)])
    src = _open(server, ni.make_cfg(), retry_backoff_s=(0.2,))
    items = ni.collect(src, 6.0, until=lambda it: ni.events_of(it, "DEVICE_REGAINED") and len(ni.blocks_of(it)) > 16)
    kinds = [e.kind for e in ni.events_of(items)]
    assert kinds == ["SETTLING", "DEVICE_LOST", "DEVICE_REGAINED", "SETTLING", "GAP"]
    gap = ni.events_of(items, "GAP")[0]
    assert "ESTIMATED" in gap.message
    blocks = ni.blocks_of(items)
    last_before = max(b.first_sample_index for b in blocks if b.first_sample_index < gap.sample_index)
    assert last_before + 200 == gap.sample_index
    # Truth: the device index where the restarted clock's first delivered sample lies.
    true_first_after = next(first for first, _ in server.delivered if first > gap.sample_index)
    true_lost = true_first_after - gap.sample_index
    assert true_lost >= 1.0 * RATE
    assert abs(gap.lost_samples - true_lost) <= 0.02 * RATE  # host-time estimate: within 20 ms
    after = [b for b in blocks if b.first_sample_index > gap.sample_index]
    assert after[0].first_sample_index == gap.sample_index + gap.lost_samples
    shift = true_first_after - after[0].first_sample_index
    for b in after:
        want = server.expected_samples(b.first_sample_index + shift, b.n_samples, 4, RATE).astype(np.float32)
        assert np.array_equal(b.samples.astype(np.float32), want)
    assert src.clock_report()["lost_samples_estimated"] == str(gap.lost_samples)


def test_fifo_overflow_during_acquisition_restarts_the_task_and_the_recording_goes_on(fake_server, ni):
    """−200361 (onboard FIFO overflow) used to end the recording; now it is a restart with an estimated GAP."""
    server = fake_server(faults=[DriverError(at_index=700)])
    src = _open(server, ni.make_cfg())
    items = ni.collect(src, 5.0, until=lambda it: ni.events_of(it, "GAP") and len(ni.blocks_of(it)) > 14)
    kinds = [e.kind for e in ni.events_of(items)]
    assert kinds == ["SETTLING", "DEVICE_LOST", "DEVICE_REGAINED", "SETTLING", "GAP"]
    lost = ni.events_of(items, "DEVICE_LOST")[0]
    assert "-200361" in lost.message and "\n" not in lost.message
    blocks = ni.blocks_of(items)
    gap = ni.events_of(items, "GAP")[0]
    assert max(b.first_sample_index for b in blocks if b.first_sample_index < gap.sample_index) + 200 == gap.sample_index
    assert gap.sample_index <= 800
    assert any(b.first_sample_index >= gap.sample_index + gap.lost_samples for b in blocks)
    assert not ni.events_of(items, "ERROR")


@pytest.mark.parametrize(
    "cfg_kwargs, server_kwargs, expected",
    [
        (dict(rate=3000.0), {}, "3000 S/s is not an NI 9233 rate"),
        (dict(n_channels=5), {}, "5 channels on cDAQ1Mod1, an NI 9233 has 4"),
        (dict(sensitivity_mv_per_ms2=0.0), {}, "sensitivity_mv_per_ms2: must be > 0, got 0"),
        (dict(sensitivity_mv_per_ms2=-10.0), {}, "sensitivity_mv_per_ms2: must be > 0, got -10"),
        (dict(physical_channel="cDAQ9Mod1/ai0"), {}, "device 'cDAQ9Mod1' not found"),
        ({}, dict(module_product_type="NI 9234"), "cDAQ1Mod1 is a NI 9234, not an NI 9233"),
        (dict(iepe_current_a=0.004), {}, "Property: AI.Excit.Val; Requested Value: 0.004"),
    ],
    ids=["rate-3000", "5-channels", "sensitivity-0", "sensitivity-negative", "unknown-device",
         "not-a-9233", "iepe-4mA"],
)
def test_configuration_errors_refused_at_open_with_one_line(fake_server, ni, cfg_kwargs, server_kwargs, expected):
    server = fake_server(**server_kwargs)
    n = cfg_kwargs.pop("n_channels", 1)
    rate = cfg_kwargs.pop("rate", RATE)
    cfg = ni.make_cfg(n_channels=n, rate=rate, **cfg_kwargs)
    src = NidaqSource(cfg, address="grpc://" + server.address)
    with pytest.raises(ConfigError) as err:
        src.open()
    msg = str(err.value)
    assert expected in msg
    assert "\n" not in msg
    assert "StartTask" not in server.calls  # refused before anything was recorded


def test_unreachable_server_is_a_config_error(ni):
    cfg = ni.make_cfg(n_channels=1)
    with pytest.raises(ConfigError, match="not reachable"):
        NidaqSource(cfg, address="grpc://127.0.0.1:1").open()


def test_bad_address_is_a_config_error(ni):
    with pytest.raises(ConfigError, match="expected grpc://HOST:PORT"):
        NidaqSource(ni.make_cfg(n_channels=1), address="tcp://x:1").open()


def test_sim_address_runs_an_in_process_fake_through_nidaqmx(ni):
    from logger.daq_source import open_ni_source

    calls = []

    def waveform(first, n, n_channels, rate):
        calls.append(first)
        return np.full((n_channels, n), 1.5) + np.arange(first, first + n) * 1e-3

    src = open_ni_source(ni.make_cfg(n_channels=2), "sim://?settling-tau-s=0", waveform=waveform)
    src.open()
    assert src.address.startswith("grpc://127.0.0.1:")
    items = ni.collect(src, 0.6)
    blocks = ni.blocks_of(items)
    assert blocks and calls
    b = blocks[1]
    # Within half a code of the 9233's converter (raw reads, format 2.0): 5 V / 2²³ / 2 over 10 mV/(m/s²).
    half_code = 5.0 / 2 ** 23 / 2 / 0.01 * 1.0003
    assert np.allclose(b.samples[1], 1.5 + np.arange(b.first_sample_index, b.first_sample_index + b.n_samples) * 1e-3,
                       rtol=0, atol=half_code)
    assert b.codes is not None and b.codes.dtype == np.int32


def test_grpc_server_gone_and_back_is_a_device_loss_not_the_end(ni):
    from logger.sim_daq import FakeDaqServer

    first = FakeDaqServer().start()
    port = int(first.address.rsplit(":", 1)[1])
    src = _open(first, ni.make_cfg(n_channels=2), retry_backoff_s=(0.2,))
    items: list = []
    src.start(items.append)
    second = None
    try:
        time.sleep(0.6)
        first.stop()  # the network or the server went away
        time.sleep(1.0)
        second = FakeDaqServer(port=port).start()
        deadline = time.monotonic() + 15
        while not ni.events_of(items, "GAP") and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
    finally:
        src.stop()
        if second is not None:
            second.stop()
    events = ni.events_of(items)
    assert [e.kind for e in events] == ["SETTLING", "DEVICE_LOST", "DEVICE_REGAINED", "SETTLING", "GAP"], \
        [e.message for e in events]
    gap = ni.events_of(items, "GAP")[0]
    assert gap.lost_samples >= 1.0 * RATE and "ESTIMATED" in gap.message
    after = [b for b in ni.blocks_of(items) if b.first_sample_index > gap.sample_index]
    assert after and after[0].first_sample_index == gap.sample_index + gap.lost_samples


def test_input_delay_is_recorded_and_subtracted_from_sample_times(fake_server, ni):
    """The 9233's filter delay (samples ÷ fs + µs) moves every sample time back by that much."""
    import dataclasses

    server = fake_server(settling_tau_s=0)
    cfg = ni.make_cfg(n_channels=1)
    times = {}
    for samples, us in ((0.0, 0.0), (1000.0, 250.0)):  # 0.5 s + 0.25 ms at 2 kS/s
        c = dataclasses.replace(cfg, daq=dataclasses.replace(cfg.daq, input_delay_samples=samples, input_delay_us=us))
        src = _open(server, c)
        assert src.channels[0].extra["input_delay_applied_ns"] == str(int(round((samples / RATE + us * 1e-6) * 1e9)))
        blocks = ni.blocks_of(ni.collect(src, 0.8))
        src.close()
        # host time of each block's first sample, against its arrival: the clock estimate's latency
        # floor is the same for both runs; only the delay differs.
        times[samples] = np.median([b.arrival_time_ns - b.first_sample_time_ns for b in blocks[2:]])
    shift = (times[1000.0] - times[0.0]) * 1e-9
    assert abs(shift - 0.50025) < 0.01


def test_fast_grpc_copy_gives_what_nidaqmx_own_copy_gives():
    """The vectorised copy installed for nidaqmx 1.7's gRPC reads (speed_up_grpc_reads) writes the
    same values as nidaqmx's element-wise one, and leaves strided arrays and bytes to it."""
    from nidaqmx import _grpc_interpreter as gi

    from logger.nidaq import grpc_stubs, speed_up_grpc_reads

    assert speed_up_grpc_reads()
    fast = gi._assign_numpy_array
    pb2 = grpc_stubs()[0]
    values = np.random.default_rng(1).normal(size=4 * 300)
    field = pb2.ReadAnalogF64Response.FromString(pb2.ReadAnalogF64Response(read_array=values).SerializeToString()).read_array
    a, b = np.zeros((4, 400)), np.zeros((4, 400))
    fast(a, field)
    fast.original(b, field)
    assert np.array_equal(a, b) and np.array_equal(a.reshape(-1)[:1200], values)
    strided, strided_ref = np.zeros((4, 800))[:, ::2], np.zeros((4, 800))[:, ::2]
    fast(strided, field)
    fast.original(strided_ref, field)
    assert np.array_equal(strided, strided_ref)


def test_grpc_reads_are_grpc_block_seconds_long_and_read_no_attribute_once_caught_up(fake_server, ni):
    # A remote read costs ~1 ms of CPU whatever its size: over gRPC the block is
    # daq.grpc_block_seconds (here 0.25 s, the local block_seconds 0.1 s), and a reader that
    # keeps up asks no avail_samp_per_chan (one more round trip) per read.
    import dataclasses

    server = fake_server()
    cfg = ni.make_cfg()
    cfg = dataclasses.replace(cfg, daq=dataclasses.replace(cfg.daq, block_seconds=0.1, grpc_block_seconds=0.25))
    src = _open(server, cfg)
    assert src.block_seconds == 0.25
    calls_before = len(server.calls)
    items = ni.collect(src, 3.2)
    blocks = ni.blocks_of(items)
    assert len(blocks) >= 10 and all(b.samples.shape == (4, 500) for b in blocks)
    assert [b.first_sample_index for b in blocks] == list(range(0, 500 * len(blocks), 500))
    ni.assert_bit_identical(server, blocks)
    during = server.calls[calls_before:]
    # Raw reads (format 2.0): the converter's codes through nidaqmx's own gRPC client, never a scaled read.
    reads = during.count("ReadBinaryI32")
    assert during.count("ReadAnalogF64") == 0
    assert all(b.codes is not None and np.array_equal(b.codes, server.expected_codes(b.first_sample_index, b.n_samples, 4))
               for b in blocks)
    scaling = blocks[0].scaling
    assert scaling[0].coefficients == (-3.1e-6, 5.0 / 2 ** 23 * 1.00021, 0.0, 0.0)  # the module's, not the nominal
    assert len(blocks) - 1 <= reads <= len(blocks) + 1  # one read per block
    # The bursty USB delivery may leave a block waiting now and then (a catch-up query each).
    assert during.count("GetReadAttributeUInt32") <= 0.1 * reads  # the old once-a-second query: 0.25
    assert src.clock_report()["read_block_samples"] == "500"
