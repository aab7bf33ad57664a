"""Format 2.0: the converter's 24-bit codes on disk, losslessly, with the channel's scaling once
per part; older readers refuse the files in one line; the mcap library and Rerun read them."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from logger import RecordingError
from logger import format as fmt
from logger.config import ChannelConfig, DaqConfig, RecordingConfig
from logger.reader import Recording, iter_part, load_channel
from logger.recorder import Recorder
from logger.sources import AccelBlock, ChannelDescriptor, scaling_fields

RATE = 2000.0
# A scaling that is not the nominal one: offset, gain error and a (small) square term, so that
# a decoder that drops a coefficient or assumes 5 V / 2²³ is caught.
SCALINGS = (fmt.Scaling((-3.1e-6, 5.0 / 2 ** 23 * 1.00021, 1.5e-15, 0.0), 0.0102),
            fmt.Scaling((2.0e-6, 5.0 / 2 ** 23 * 0.99987), 0.0098))


class CodeSource:
    """Blocks of known 24-bit codes (random over the whole code range, the extremes, runs of
    one code, a slow sine), 0.1 s each and a short last one, as fast as the recorder takes them."""

    def __init__(self, seconds: float, seed: int = 3):
        rng = np.random.default_rng(seed)
        n = int(seconds * RATE)
        t = np.arange(n) / RATE
        codes = np.empty((2, n), np.int32)
        codes[0] = np.clip(np.rint(3e6 * np.sin(2 * np.pi * 1.75 * t) + rng.normal(0, 40, n)), -2 ** 23, 2 ** 23 - 1)
        codes[1] = rng.integers(-2 ** 23, 2 ** 23, n)
        codes[:, :4] = [[-2 ** 23, 2 ** 23 - 1, 0, -1]] * 2
        codes[:, 100:300] = 12345
        self.codes = codes
        self.sizes = [200] * (n // 200) + ([n % 200] if n % 200 else [])
        self._channels = tuple(ChannelDescriptor(name=f"c{i}", physical_channel=f"cDAQ1Mod1/ai{i}", actual_rate_hz=RATE,
                                                 requested_rate_hz=RATE, **scaling_fields(SCALINGS[i]))  # type: ignore[arg-type]
                               for i in range(2))
        self.now_ns = 1_718_346_600 * 10 ** 9
        self._thread: threading.Thread | None = None

    channels = property(lambda self: self._channels)
    sample_rate_hz = property(lambda self: RATE)

    def open(self) -> None:
        pass

    def start(self, sink) -> None:
        def run():
            i = 0
            for n in self.sizes:
                c = self.codes[:, i:i + n].copy()
                values = np.stack([SCALINGS[k].values(c[k]) for k in range(2)])
                t = 1_718_346_600 * 10 ** 9 + int(i / RATE * 1e9)
                self.now_ns = t + int(n / RATE * 1e9)
                sink(AccelBlock(i, t, self.now_ns, RATE, values, c, SCALINGS))
                i += n

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=10)


@pytest.fixture(scope="module")
def code_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("codes") / "s"
    src = CodeSource(20.05)
    cfg = RecordingConfig(daq=DaqConfig(sample_rate_hz=RATE),
                          channels=tuple(ChannelConfig(name=f"c{i}", physical_channel=f"cDAQ1Mod1/ai{i}") for i in range(2)))
    closing = Recorder(cfg, out, src, None, clock=lambda: src.now_ns).run(duration_s=20.05)
    assert closing["exit_status"] == "success"
    return out, src


def test_every_code_is_read_back_exactly_and_the_values_are_the_recorded_polynomial(code_session):
    out, src = code_session
    rec = Recording(out)
    assert rec.session["format_version"] == "2.0"
    for k, name in enumerate(rec.channels):
        assert rec.scaling(name) == SCALINGS[k]  # recorded once per part, exactly (repr floats)
        assert rec.channel_metadata(name)["sample_encoding"] == "int32-zigzag-delta"
        msgs = [fmt.AccelBlock.FromString(m.data) for _, m in iter_part(out / "part-0000.mcap", topics={fmt.accel_topic(name)})]
        assert {m.encoding for m in msgs} == {fmt.INT32_ZIGZAG_DELTA}
        codes = fmt.block_codes_many(msgs)
        assert codes.dtype == np.int32 and np.array_equal(codes, src.codes[k])  # every code, bulk
        assert np.array_equal(np.concatenate([fmt.block_codes(m) for m in msgs]), src.codes[k])  # and block by block
        # m/s² = polynomial(code) / volts per unit, evaluated independently (numpy's polyval, float64), as float32.
        want = (np.polynomial.polynomial.polyval(src.codes[k].astype(np.float64), SCALINGS[k].coefficients)
                / SCALINGS[k].volts_per_unit).astype(np.float32)
        idx, x = load_channel(rec, name)
        assert np.array_equal(idx, np.arange(src.codes.shape[1]))
        assert x.dtype == np.float32 and x.tobytes() == want.tobytes()
        assert fmt.block_samples_many(msgs, SCALINGS[k]).tobytes() == want.tobytes()


def test_a_block_of_codes_without_its_scaling_is_one_clear_line():
    msg = fmt.AccelBlock.FromString(fmt.encode_accel_block(first_sample_time_ns=1, first_sample_index=0, sample_rate_hz=RATE,
                                                           codes=np.arange(5), speed_valid=False, speed_mps=0, speed_age_s=0))
    with pytest.raises(RecordingError, match="no scaling"):
        fmt.block_samples(msg, None)
    msg.encoding = 7  # a later encoding
    with pytest.raises(RecordingError, match="encoding 7 is unknown"):
        fmt.block_samples_many([msg], SCALINGS[0])


def test_a_1x_reader_refuses_a_2_0_file_in_one_line(code_session, monkeypatch):
    """The 1.x rule (check_format_version with FORMAT_VERSION 1.2, what every 1.x carbody runs)
    against a file this writer wrote."""
    out, _ = code_session
    monkeypatch.setattr(fmt, "FORMAT_VERSION", "1.2")
    with pytest.raises(RecordingError) as err:
        Recording(out)
    msg = str(err.value)
    assert "format version 2.0 is newer than this carbody reads (1.x): upgrade carbody to read it" in msg
    assert "\n" not in msg


def test_the_mcap_library_and_rerun_read_the_codes(code_session):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out, src = code_session
    part = out / "part-0000.mcap"
    with open(part, "rb") as f:
        got = [dec for _, ch, _, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=[fmt.accel_topic("c1")])]
    # Decoded through the schema embedded in the file (not our classes): codes intact.
    assert type(got[0]).__name__ == "AccelBlock" and got[0].encoding == fmt.INT32_ZIGZAG_DELTA
    assert np.array_equal(np.concatenate([fmt.unpack_codes(m.samples) for m in got]), src.codes[1])
    rerun = str(Path(sys.executable).with_name("rerun"))
    r = subprocess.run([rerun, "mcap", "check", str(part)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = [ln.split() for ln in r.stdout.splitlines() if "/accel/" in ln]
    assert rows and all(row[0] == "ok" for row in rows), r.stdout


def _session_ratio(out: Path, seconds: float) -> float:
    size = sum(p.stat().st_size for p in out.glob("part-*.mcap"))
    return seconds * RATE * 4 / size


def test_a_simulated_session_stores_at_least_1_5x_smaller_than_its_float32_samples(tmp_path, record_fast):
    # The whole files (GPS, metadata, indexes included) against the float32 samples alone;
    # measured 1.63x for `carbody record --simulate` of 120 s, 1.68x for 1 h (docs/recording-format.md).
    record_fast(tmp_path / "s", 120.0)
    assert _session_ratio(tmp_path / "s", 120.0) >= 1.5


@pytest.mark.slow
def test_a_simulated_hour_stores_at_least_1_5x_smaller_and_losslessly(tmp_path, record_fast):
    record_fast(tmp_path / "h", 3600.0)
    rec = Recording(tmp_path / "h")
    assert len(rec.parts) == 6 and _session_ratio(tmp_path / "h", 3600.0) >= 1.5
    # Every block's samples are exactly its codes through the recorded scaling.
    scaling = rec.scaling("carbody_mid_z")
    for p in rec.parts:
        msgs = [fmt.AccelBlock.FromString(m.data) for _, m in iter_part(p.path, topics={fmt.accel_topic("carbody_mid_z")})]
        assert np.array_equal(fmt.block_samples_many(msgs, scaling), scaling.values(fmt.block_codes_many(msgs)))
