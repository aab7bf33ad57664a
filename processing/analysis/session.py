"""The analysis of a recording: 20-s sequences, their speed, r.m.s., PSD, the bounce and
bending peaks, comfort, then statistics per speed bin (thesis §8.2.3). Fields: docs/analysis.md.

Streaming: acceleration is read block by block and cut into sequences as it comes; only each
sequence's PSD up to ``psd_max_hz`` and a few numbers are kept, so memory does not grow with
the recording's length or (beyond one sequence) its sample rate. No sequence spans a gap: a
gap (or the end) closes the sequence in progress, which is kept (flagged ``too_short``, and
``gap`` when a gap closed it) if it is shorter than ``sequence_s``.

Measurement chain: the NI 9233's AC coupling and the sensor's low-frequency roll-off attenuate
the 1–2 Hz band. With ``chain_correction`` the PSD (so peaks, bins, band and Wb r.m.s.,
comfort) is divided by the chain's |H|², from the corner frequencies recorded with the channel
or documented defaults; ``Analysis.chain`` says what was applied and where each value came from.
``rms_ms2`` is always the r.m.s. of the recorded samples themselves.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import math
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from logger import format as fmt
from logger.config import ChannelConfig
from logger.reader import ChannelRun, Recording

from processing import AnalysisError
from processing.analysis.comfort import (ComfortZone, band_rms, n_mvz, running_rms, sequence_spectrum, sequence_spectrum_many,
                                         sperling_wz, wb_weighted)
from processing.analysis.spectra import amplitude_spectrum, chain_power_gain, find_peak, welch_csd_matrix, welch_psd, welch_psd_many
from processing.speed import recording_speed

log = logging.getLogger(__name__)

FLAGS = ("speed_unknown", "speed_varying", "standstill", "too_short", "gap", "clipping", "settling", "marker")
#: Flags whose sequences do not stand for the ride's comfort (the train stands, the signal is
#: clipped or settling, or the operator marked a disturbance): left out of the comfort zones.
#: A sequence without speed still counts for comfort (EN 12299 needs no speed).
COMFORT_EXCLUDED_FLAGS = ("standstill", "clipping", "settling", "marker")
#: MARK kinds flagged by default when neither the analysis nor the recording names any.
DEFAULT_EXCLUDE_MARKERS = ("knock",)

#: Default −3 dB corner of the NI 9233's AC coupling (NI 9233 datasheet: about 0.5 Hz,
#: **unconfirmed**) when the channel's metadata does not record one.
DEFAULT_AC_COUPLING_HZ = ChannelConfig.ac_coupling_hz  # logger/config.py, where the value is argued
#: Default first-order corner standing for the B&K 4514's low-frequency roll-off when the
#: channel records none: **derived** from its "1 Hz – 10 kHz (±10 %)" range (B&K 4514 product data,
#: unconfirmed): a first-order high-pass that is −10 % at 1 Hz has its corner at 0.484 Hz.
DEFAULT_SENSOR_HIGHPASS_HZ = ChannelConfig.sensor_highpass_hz


@dataclass(frozen=True)
class AnalysisConfig:
    channel: str = ""  # "" = the first channel of the recording that has samples
    sequence_s: float = 20.0
    df_hz: float = 0.1
    psd_max_hz: float = 50.0
    bounce_band_hz: tuple[float, float] = (0.8, 2.5)
    bending_band_hz: tuple[float, float] = (6.0, 12.0)
    # Half-widths of the least-squares parabola through the log PSD around each peak: the bounce
    # is broad (ζ ≈ 0.12 → half-power width ≈ 0.4 Hz), the bending narrow (ζ ≈ 0.02 → 0.3 Hz).
    bounce_fit_hz: float = 0.3
    bending_fit_hz: float = 0.2
    rms_band_hz: tuple[float, float] = (0.5, 20.0)  # band of rms_band_ms2 (and of the model's r.m.s.)
    bin_width_kmh: float = 10.0
    bin_edges_kmh: tuple[float, ...] = ()  # explicit bin edges (km/h, increasing); () = bins of bin_width_kmh
    max_speed_gap_s: float = 3.0
    max_speed_range_kmh: float = 10.0  # a sequence whose speed varies more is flagged
    standstill_kmh: float = 5.0  # below this mean speed the train stands: flagged
    gps_latency_s: float | None = None  # None: the recording's gps.output_latency_s (unconfirmed)
    clip_ms2: float = 0.0  # |a| at or above this is clipping (0: take the channel's range)
    include_flagged: bool = False
    chain_correction: bool = False  # divide the spectra by the measurement chain's response
    ac_coupling_hz: float | None = None  # None: the channel's recorded value, else DEFAULT_AC_COUPLING_HZ if AC-coupled
    sensor_highpass_hz: float | None = None  # None: the channel's recorded value, else DEFAULT_SENSOR_HIGHPASS_HZ
    max_chain_correction: float = 10.0  # the correction never multiplies a PSD value by more
    comfort_step_s: float = 1.0  # C_Cz evaluated every this many seconds
    comfort_zone_s: float = 300.0  # EN 12299 mean-comfort zone (60 × 5 s)
    # MARK kinds (event tag) that flag a sequence ``marker``; None: the recording's
    # [analysis].exclude_markers, else DEFAULT_EXCLUDE_MARKERS.
    exclude_markers: tuple[str, ...] | None = None
    # A tracked mode is identified in a bin or sequence only with at least this prominence (dB
    # over the higher of the minima either side, within its band): 10 dB, a tenfold PSD. On the
    # simulated train real bin peaks stand 10–40 dB, the filtered-out bending at 150–160 km/h 7.8.
    min_prominence_db: float = 10.0
    # Segment length of the session modal identification's long Hann segments over contiguous
    # runs of clean sequences (processing.analysis.modal.LongSegments): long enough to resolve the
    # lightest damped mode (ζ 0.01 at 1.75 Hz: half-power width 0.035 Hz = 6 bins of 1/160 s).
    # Runs shorter than this use their sequences' PSDs. 0: the sequences' PSDs only.
    modal_segment_s: float = 160.0
    # Length of the carbody (m) for naming modes by their shape along it
    # (processing.analysis.naming): 26.4 m, the UIC-X coach of the thesis's vehicle (an input).
    carbody_length_m: float = 26.4
    # Wheel diameter (m) for the wheel-rotation orders k·V/(πD) that the session modal
    # identification treats as lines: 0.92 m, a new UIC coach wheel (~0.84 m at the wear limit)
    # [ASSUMPTION: the recording does not carry it; set the vehicle's].
    wheel_diameter_m: float = 0.92
    # Fixed lines (Hz) that are never modes: 16.7 Hz traction supply, 50 Hz mains, 100 Hz
    # (rectified mains); add converter lines of the vehicle [ASSUMPTION].
    fixed_lines_hz: tuple[float, ...] = (16.7, 50.0, 100.0)
    timezone: str = ""  # IANA zone of the report's local times ("" = the analysing machine's)

    def __post_init__(self) -> None:
        # Sequences given as lists (TOML, JSON) are kept as tuples: the config stays hashable.
        for name in ("bounce_band_hz", "bending_band_hz", "rms_band_hz", "bin_edges_kmh", "exclude_markers", "fixed_lines_hz"):
            v = getattr(self, name)
            if isinstance(v, list):
                object.__setattr__(self, name, tuple(v))
        _validate_config(self)


def _validate_config(c: "AnalysisConfig") -> None:
    """One clear line for each option that cannot be analysed (the CLI relies on this)."""

    def bad(name: str, why: str, value) -> None:
        raise AnalysisError(f"analysis option {name}: {why}, got {value!r}")

    def finite(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    for name in ("sequence_s", "df_hz", "psd_max_hz", "bin_width_kmh", "max_speed_gap_s", "max_speed_range_kmh",
                 "comfort_step_s", "comfort_zone_s", "carbody_length_m", "wheel_diameter_m"):
        v = getattr(c, name)
        if not (finite(v) and v > 0):
            bad(name, "must be a number > 0", v)
    for name in ("standstill_kmh", "clip_ms2", "bounce_fit_hz", "bending_fit_hz", "min_prominence_db", "modal_segment_s"):
        v = getattr(c, name)
        if not (finite(v) and v >= 0):
            bad(name, "must be a number >= 0", v)
    for name in ("gps_latency_s", "ac_coupling_hz", "sensor_highpass_hz"):
        v = getattr(c, name)
        if v is not None and not (finite(v) and v >= 0):
            bad(name, "must be a number >= 0 (or unset)", v)
    if not (finite(c.max_chain_correction) and c.max_chain_correction >= 1):
        bad("max_chain_correction", "must be a number >= 1", c.max_chain_correction)
    if finite(c.sequence_s) and finite(c.df_hz) and c.sequence_s < 1.0 / c.df_hz - 1e-9:
        raise AnalysisError(f"analysis option sequence_s: {c.sequence_s:g} s is shorter than one PSD segment "
                            f"(1/df_hz = {1 / c.df_hz:g} s)")
    if finite(c.modal_segment_s) and 0 < c.modal_segment_s < c.sequence_s:
        raise AnalysisError(f"analysis option modal_segment_s: {c.modal_segment_s:g} s is shorter than a sequence "
                            f"({c.sequence_s:g} s); use 0 for the sequences' own PSDs")
    if c.comfort_zone_s < 5.0:
        bad("comfort_zone_s", "must be at least one 5-s window", c.comfort_zone_s)
    for name in ("bounce_band_hz", "bending_band_hz", "rms_band_hz"):
        band = getattr(c, name)
        if not (isinstance(band, tuple) and len(band) == 2 and all(finite(v) for v in band) and 0 <= band[0] < band[1]):
            bad(name, "must be (low, high) in Hz with 0 <= low < high", band)
        if name != "rms_band_hz" and band[1] > c.psd_max_hz:
            bad(name, f"reaches above psd_max_hz ({c.psd_max_hz:g} Hz)", band)
    e = c.bin_edges_kmh
    if e and not (len(e) >= 2 and all(finite(v) for v in e) and all(b > a for a, b in zip(e, e[1:]))):
        bad("bin_edges_kmh", "must be at least two increasing speeds (km/h)", e)
    if not (isinstance(c.fixed_lines_hz, tuple) and all(finite(v) and v > 0 for v in c.fixed_lines_hz)):
        bad("fixed_lines_hz", "must be a list of frequencies > 0 (Hz)", c.fixed_lines_hz)
    if c.exclude_markers is not None and not all(isinstance(m, str) and m for m in c.exclude_markers):
        bad("exclude_markers", "must be marker kinds (non-empty strings)", c.exclude_markers)
    if not isinstance(c.channel, str):
        bad("channel", "must be a channel name", c.channel)
    if c.timezone:
        try:
            import zoneinfo

            zoneinfo.ZoneInfo(c.timezone)
        except (ValueError, zoneinfo.ZoneInfoNotFoundError):
            bad("timezone", "is not an IANA time zone (e.g. Europe/Bucharest)", c.timezone)


@dataclass(frozen=True)
class ChainInfo:
    """The measurement chain of the analysed channel and what the analysis did about it."""

    coupling: str
    sensor_model: str
    ac_coupling_hz: float | None
    ac_coupling_source: str  # recorded | configured | default (unconfirmed) | none
    sensor_highpass_hz: float | None
    sensor_highpass_source: str
    requested: bool
    applied: bool
    note: str

    def corners(self) -> tuple[float, ...]:
        return tuple(c for c in (self.ac_coupling_hz, self.sensor_highpass_hz) if c)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class Sequence:
    index: int
    start_sample_index: int
    start_time_ns: int  # host clock
    start_utc: str
    duration_s: float
    speed_kmh: float | None
    speed_min_kmh: float | None
    speed_max_kmh: float | None
    rms_ms2: float  # of the recorded samples
    peak_ms2: float
    crest_factor: float
    bounce_hz: float | None
    bounce_prominence_db: float | None
    bending_hz: float | None
    bending_prominence_db: float | None
    dominant: str | None
    flags: list[str] = field(default_factory=list)
    rms_band_ms2: float | None = None  # r.m.s. in rms_band_hz (ideal band-pass on the sequence's FFT; chain-corrected when applied)
    rms_wb_ms2: float | None = None  # Wb-weighted r.m.s. of the whole sequence (its FFT × |Wb|)
    bounce_psd: float | None = None  # interpolated peak density, (m/s²)²/Hz
    bending_psd: float | None = None
    bounce_amplitude_ms2: float | None = None  # sine amplitude equivalent to the peak density
    bending_amplitude_ms2: float | None = None
    bounce_damping: float | None = None  # never estimated per 20-s sequence (null): see Analysis.modes and the bins
    bending_damping: float | None = None
    bounce_identified: bool = False  # the session's bounce mode tracked in this spectrum (modal.track_mode)
    bounce_reason: str | None = None  # why not (modal.REASONS)
    bounce_level: float | None = None  # PSD at the tracked peak, else at the session frequency, (m/s²)²/Hz
    bounce_band_max_hz: float | None = None  # the bounce band's maximum as such (not a mode)
    bending_identified: bool = False
    bending_reason: str | None = None
    bending_level: float | None = None
    bending_band_max_hz: float | None = None
    cc_z_max: float | None = None  # max of the continuous comfort C_Cz (running 5-s Wb r.m.s.), m/s²
    cc_z_mean: float | None = None
    sperling_wz: float | None = None
    a_zp_ms2: list[float] = field(default_factory=list)  # consecutive 5-s Wb r.m.s. (EN 12299 a_ZP)
    markers: list[str] = field(default_factory=list)  # kinds (tags) of the MARK events inside the sequence
    psd: np.ndarray | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("psd")
        return d


@dataclass
class SpeedBin:
    speed_min_kmh: float
    speed_max_kmh: float
    sequences: int
    rms_ms2: float  # median
    rms_q1_ms2: float
    rms_q3_ms2: float
    bounce_hz: float | None  # from the bin's mean PSD
    bending_hz: float | None
    bounce_hz_spread: float | None  # std of the sequences' own peaks
    bending_hz_spread: float | None
    dominant: str | None
    speed_mean_kmh: float | None = None
    excluded: int = 0  # flagged sequences in this speed range left out
    rms_band_ms2: float | None = None  # medians over the bin's sequences
    rms_wb_ms2: float | None = None
    sperling_wz: float | None = None
    cc_z_max: float | None = None
    bounce_psd: float | None = None  # of the bin's mean PSD
    bending_psd: float | None = None
    bounce_amplitude_ms2: float | None = None
    bending_amplitude_ms2: float | None = None
    bounce_damping: float | None = None  # modal fit of the bin's mean PSD where it has enough sequences
    bending_damping: float | None = None
    bounce_prominence_db: float | None = None
    bending_prominence_db: float | None = None
    bounce_damping_ci: list[float] | None = None  # approximate 90 % interval (Gauss–Newton)
    bending_damping_ci: list[float] | None = None
    bounce_identified: bool = False
    bounce_reason: str | None = None
    bounce_level: float | None = None
    bounce_band_max_hz: float | None = None
    bending_identified: bool = False
    bending_reason: str | None = None
    bending_level: float | None = None
    bending_band_max_hz: float | None = None
    psd: np.ndarray | None = field(default=None, repr=False)

    @property
    def speed_kmh(self) -> float:
        return 0.5 * (self.speed_min_kmh + self.speed_max_kmh)

    def to_json(self, with_psd: bool = True) -> dict:
        d = dataclasses.asdict(self)
        d.pop("psd")
        out = {"speed_kmh": self.speed_kmh, **d}
        if with_psd and self.psd is not None:
            out["psd"] = [float(v) for v in self.psd]
        return out


@dataclass
class Analysis:
    path: str
    channel: str
    sample_rate_hz: float
    config: AnalysisConfig
    frequencies_hz: np.ndarray
    sequences: list[Sequence]
    bins: list[SpeedBin]
    gps_offset_s: float | None
    gps_offset_spread_s: float | None
    notes: list[str]
    session: dict = field(default_factory=dict)  # session_id, label, route, vehicle
    chain: ChainInfo | None = None
    zones: list[ComfortZone] = field(default_factory=list)
    quality: dict = field(default_factory=dict)
    speed_trace: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)  # (s since start, km/h)
    route: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)  # (host ns, lat, lon), reports only
    gps_latency_s: float = 0.0  # receiver output latency assumed when mapping GPS UTC
    traceability: dict = field(default_factory=dict)  # start, duration, measurement chain, software (traceability())
    modes: list = field(default_factory=list)  # modal.Mode, identified from the session's clean sequences
    modal: dict = field(default_factory=dict, repr=False)  # pooled spectra, fit, naming (reports; modal_summary in JSON)

    def tables(self) -> dict[str, dict[str, list]]:
        """The result as column tables (``sequences``, ``bins``, ``modes``, ``comfort_zones``):
        {table: {column: list}}, one list per column, every table with a ``session_id`` column —
        ready for ``pyarrow.table(...)`` and Parquet without pandas (docs/analysis.md)."""
        return analysis_tables(self)

    def to_json(self) -> dict:
        df = self.config.df_hz
        return {
            "path": self.path,
            "channel": self.channel,
            "sample_rate_hz": self.sample_rate_hz,
            "session": self.session,
            "config": dataclasses.asdict(self.config),
            "gps_clock": {"offset_s": self.gps_offset_s, "spread_s": self.gps_offset_spread_s,
                          "latency_s": self.gps_latency_s,
                          "arrival_after_epoch_s": None if self.gps_offset_s is None else self.gps_offset_s + self.gps_latency_s},
            "chain": self.chain.to_json() if self.chain else None,
            "quality": self.quality,
            "notes": self.notes,
            "sequences": [s.to_json() for s in self.sequences],
            "bins": [b.to_json() for b in self.bins],
            "frequencies_hz": [float(v) for v in self.frequencies_hz],
            "bin_amplitude_ms2": [[float(v) for v in amplitude_spectrum(b.psd, df)] if b.psd is not None else None
                                  for b in self.bins],
            "comfort_zones": [z.to_json() for z in self.zones],
            "traceability": self.traceability,
            "modes": [m.to_json() for m in self.modes],
            "modal": {k: v for k, v in self.modal.items() if not isinstance(v, np.ndarray) and k not in ("fit", "long_group")},
        }


def iso_utc(t_ns: int) -> str:
    return dt.datetime.fromtimestamp(t_ns / 1e9, tz=dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


_NO_OFFSET = np.zeros(1, np.int64)


def _channel_runs(recording, channel: str):
    """The channel in bulk (:meth:`Recording.channel_runs`); a view of a recording that is not
    a :class:`Recording` (the replay's, which sees the blocks as the analysis reads them) is read
    through its ``blocks``, one run per block."""
    if isinstance(recording, Recording):
        yield from recording.channel_runs(channel)
        return
    for b in recording.blocks(channel):
        yield ChannelRun(b.channel, b.first_sample_index, b.sample_rate_hz, b.samples, _NO_OFFSET,
                         np.array([b.first_sample_time_ns], np.int64))


def sequence_spans(recording: Recording, channel: str, n_seq: int, progress: Callable[[int], None] | None = None):
    """Yield (start_index, start_time_ns, rate, samples, closed_by_gap) of contiguous runs of
    at most n_seq samples; a discontinuity in sample indices (gap) ends the run in progress.
    Reads the channel in bulk (:meth:`logger.reader.Recording.channel_runs`: a chunk's blocks
    at a time); a sequence's start time is that of the block holding its first sample plus its
    offset in the block, as block by block. ``progress(blocks read)`` about every 500 blocks."""
    buf = np.empty(n_seq, dtype=np.float32)
    have = 0
    start_idx = start_t = None
    expected = None
    rate = 0.0
    nb = tick = 0
    for run in _channel_runs(recording, channel):
        if progress is not None and nb >= tick:
            progress(nb)
            tick = nb - nb % 500 + 500
        nb += len(run.block_offsets)
        rate = run.sample_rate_hz
        if expected is not None and run.first_sample_index != expected and have:
            yield start_idx, start_t, rate, buf[:have].copy(), True
            have, start_idx = 0, None
        x = run.samples
        pos = 0
        while pos < len(x):
            if start_idx is None:
                start_idx = run.first_sample_index + pos
                start_t = run.time_ns(pos)
            take = min(n_seq - have, len(x) - pos)
            if take == n_seq:  # a whole sequence inside the run: handed out as a view
                yield start_idx, start_t, rate, x[pos:pos + n_seq], False
                pos += take
                start_idx = None
                continue
            buf[have:have + take] = x[pos:pos + take]
            have += take
            pos += take
            if have == n_seq:
                yield start_idx, start_t, rate, buf.copy(), False
                have, start_idx = 0, None
        expected = run.first_sample_index + len(x)
    if have:
        yield start_idx, start_t, rate, buf[:have].copy(), False


#: Samples per batch of sequences whose spectra are computed together: 6 sequences of 20 s at
#: 2 kS/s (one at 25 kS/s). Measured (540 sequences of 20 s at 2 kS/s, one core): Welch + FFT
#: 0.32 s one by one, 0.23 s in batches of 4–8, 0.33 s in batches of 52 (their intermediates,
#: tens of MB, no longer stay in cache).
SPECTRA_BATCH_SAMPLES = 1 << 18


_Pair = tuple[np.ndarray, np.ndarray]


def spectra_batches(spans, rate: float, n_seq: int, nperseg: int, cfg: "AnalysisConfig", batch_samples: int = SPECTRA_BATCH_SAMPLES
                    ) -> Iterator[tuple[tuple, np.ndarray | None, _Pair | None, _Pair | None]]:
    """The spans of :func:`sequence_spans`, each with (x64, welch, spectrum): its samples as
    float64, its Welch PSD ``(f, psd)`` (:func:`welch_psd`) and its FFT ``(f, X)``
    (:func:`sequence_spectrum`), computed for batches of full sequences at the session's rate
    in one FFT each (:func:`welch_psd_many`, :func:`sequence_spectrum_many`); None for a span
    outside a batch (short, or at another rate): its caller computes them on its own. Memory:
    one batch of about ``batch_samples`` samples."""
    size = max(1, batch_samples // max(n_seq, 1))
    pending: list = []

    def flush():
        full = [i for i, sp in enumerate(pending) if len(sp[3]) == n_seq and sp[2] == rate]
        rows: dict[int, int] = {i: j for j, i in enumerate(full)}
        X = welch = spec = None
        if full:
            X = np.empty((len(full), n_seq))
            for j, i in enumerate(full):
                X[j] = pending[i][3]
            if n_seq >= nperseg:
                welch = welch_psd_many(X, rate, cfg.df_hz, cfg.psd_max_hz)
            if n_seq >= 2:
                spec = sequence_spectrum_many(X, rate)
        for i, sp in enumerate(pending):
            j = rows.get(i)
            if j is None or X is None:
                yield sp, None, None, None
            else:
                yield (sp, X[j], (welch[0], welch[1][j]) if welch is not None else None,
                       (spec[0], spec[1][j]) if spec is not None else None)
        pending.clear()

    for sp in spans:
        pending.append(sp)
        if len(pending) >= size or len(sp[3]) < n_seq:  # a short span (gap, end): flush, keeps memory to one batch
            yield from flush()
    yield from flush()


def _float_or_none(text) -> float | None:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def resolve_chain(meta: dict[str, str], cfg: AnalysisConfig) -> ChainInfo:
    """The chain's corner frequencies: configured > recorded with the channel > default."""
    coupling = meta.get("coupling", "")
    sensor = meta.get("sensor_model", "")
    simulated = "simulated" in coupling.lower() or "simulated" in sensor.lower()
    if cfg.ac_coupling_hz is not None:
        ac, ac_src = (cfg.ac_coupling_hz or None), "configured"
    elif _float_or_none(meta.get("ac_coupling_hz") or meta.get("coupling_corner_hz")):
        ac, ac_src = _float_or_none(meta.get("ac_coupling_hz") or meta.get("coupling_corner_hz")), "recorded"
    elif coupling.strip().upper().startswith("AC") and not simulated:
        ac, ac_src = DEFAULT_AC_COUPLING_HZ, "default (unconfirmed)"
    else:
        ac, ac_src = None, f"none (coupling {coupling or 'not recorded'})"
    if cfg.sensor_highpass_hz is not None:
        sh, sh_src = (cfg.sensor_highpass_hz or None), "configured"
    elif _float_or_none(meta.get("sensor_highpass_hz")):
        sh, sh_src = _float_or_none(meta.get("sensor_highpass_hz")), "recorded"
    elif sensor and not simulated and "4514" in sensor:
        sh, sh_src = DEFAULT_SENSOR_HIGHPASS_HZ, "default (derived from the 4514's ±10 % at 1 Hz, unconfirmed)"
    else:
        sh, sh_src = None, f"none (sensor {sensor or 'not recorded'})"
    applied = bool(cfg.chain_correction and (ac or sh))
    if not cfg.chain_correction:
        note = "chain correction not applied (not asked: --chain-correction)"
    elif applied:
        note = "chain correction applied: PSD divided by |H|² of first-order high-passes at " + \
            ", ".join(f"{c:g} Hz" for c in (ac, sh) if c) + f" (at most ×{cfg.max_chain_correction:g})"
    else:
        note = "chain correction asked but not applied: no corner frequency known for this channel"
    return ChainInfo(coupling, sensor, ac, ac_src, sh, sh_src, bool(cfg.chain_correction), applied, note)


def _pick_channel(recording: Recording, cfg: AnalysisConfig, notes: list[str]) -> str:
    channels = recording.channels
    if not channels:
        raise AnalysisError(f"{recording.path}: the recording has no acceleration channel")
    counts = {c: recording.message_count(fmt.accel_topic(c)) for c in channels}
    if cfg.channel:
        if cfg.channel not in channels:
            raise AnalysisError(f"{recording.path}: no channel {cfg.channel!r} (channels: {', '.join(channels)})")
        if counts[cfg.channel] == 0:
            raise AnalysisError(f"{recording.path}: channel {cfg.channel!r} has no samples"
                                + (f" (channels with samples: {', '.join(c for c in channels if counts[c])})" if any(counts.values()) else ""))
        return cfg.channel
    for c in channels:
        if counts[c]:
            if c != channels[0]:
                notes.append(f"channel {channels[0]!r} has no samples; analysing {c!r}")
            missing = [m for m in channels if not counts[m]]
            if missing and c == channels[0]:
                notes.append(f"channel(s) without samples: {', '.join(missing)}")
            return c
    raise AnalysisError(f"{recording.path}: no acceleration samples in the recording (channels: {', '.join(channels)})")


def analyse(recording: Recording, cfg: AnalysisConfig = AnalysisConfig(), *,
            progress: Callable[[int, int], None] | None = None) -> Analysis:
    """Analyse one recording. ``progress(done_blocks, total_blocks)`` is called now and then."""
    notes: list[str] = list(recording.loss.warnings)  # damage skipped by the reader, said first
    channel = _pick_channel(recording, cfg, notes)
    latency = cfg.gps_latency_s
    if latency is None:
        latency = float(recording.config.get("gps", {}).get("output_latency_s", 0.0))
    track, mapping = recording_speed(recording, latency_s=latency, max_gap_s=cfg.max_speed_gap_s)
    if mapping is not None and not mapping.measured:
        notes.append("GPS clock assumed, not measured: the capture was imported, its receive times are its GPS UTC "
                     "+ gps.output_latency_s")
    if len(track.time_ns) == 0:
        present = recording.parts[0].metadata.get(fmt.META_GPS, {}).get("present", "")
        why = " (no GPS receiver was recorded)" if present == "false" else ""
        notes.append(f"no valid GPS speed in the recording{why}: every sequence's speed is unknown")
    rate = float(recording.session.get("sample_rate_hz", "0") or 0)
    if rate <= 0:
        raise AnalysisError(f"{recording.path}: no sample rate in the session metadata")
    channels = recording.channels
    clip = cfg.clip_ms2
    if clip <= 0:
        try:
            rng = float(recording.config["channels"][channels.index(channel)]["range_ms2"])
            # 0 = derived from the sensitivity by the NI source, which records the range it used
            rng = rng or float(recording.channel_metadata(channel).get("range_ms2", "inf"))
            clip = 0.99 * rng
        except (KeyError, IndexError, TypeError, ValueError):
            clip = math.inf
        if not clip > 0:  # no range stated (an import without one): nothing to clip against
            clip = math.inf
    chain = resolve_chain(recording.channel_metadata(channel), cfg)
    n_seq = int(round(cfg.sequence_s * rate))
    nperseg = int(round(rate / cfg.df_hz))
    freqs = None
    gain = None
    # Sample indices where the source reported an overflow or gap: a sequence holding one is flagged.
    fault_idx = np.array(sorted(e.sample_index for e in recording.events if e.kind in ("GAP", "OVERFLOW")), dtype=np.int64)
    settling = settling_intervals(recording.events)
    excluded_marks = set(exclude_markers(recording, cfg))
    marks = sorted(((e.time_ns, e.tag) for e in recording.events if e.kind == "MARK"), key=lambda m: m[0])
    mark_t = np.array([m[0] for m in marks], dtype=np.int64)
    total_blocks = recording.message_count(fmt.accel_topic(channel))
    tick = (lambda nb: progress(nb, total_blocks)) if progress else None
    sequences: list[Sequence] = []
    long_acc = None
    if cfg.modal_segment_s > 0:
        from processing.analysis.modal import LongSegments, fit_range

        top = max(fit_range(cfg.bounce_band_hz)[1], fit_range(cfg.bending_band_hz)[1]) + 1.0
        long_acc = LongSegments(rate, cfg.modal_segment_s, min(top, rate / 2))
    long_end = None  # sample index after the last sequence fed to the long segments
    spans = sequence_spans(recording, channel, n_seq, tick)
    for (start_idx, start_t, fs, x, by_gap), x64_batch, welch_batch, spec_batch in spectra_batches(spans, rate, n_seq, nperseg, cfg):
        flags = []
        duration = len(x) / fs
        if len(x) < n_seq:
            flags.append("too_short")
        end_idx = start_idx + len(x)
        lo = np.searchsorted(fault_idx, start_idx, side="right")
        if by_gap or (lo < len(fault_idx) and fault_idx[lo] <= end_idx):
            flags.append("gap")
        end_t = start_t + int(round(duration * 1e9))
        if any(a < end_t and b > start_t for a, b in settling):
            flags.append("settling")
        inside = [marks[i][1] for i in range(int(np.searchsorted(mark_t, start_t, side="left")),
                                             int(np.searchsorted(mark_t, end_t, side="left")))]
        if any(m in excluded_marks for m in inside):
            flags.append("marker")
        # Speed on a 10 Hz grid over the sequence: enough to see its mean, min and max.
        grid = start_t + (np.arange(0.0, duration, 0.1) * 1e9).astype(np.int64)
        v = track.at(grid) * 3.6
        if len(v) == 0 or np.isnan(v).any():
            flags.insert(0, "speed_unknown")
            vmean = vmin = vmax = None
        else:
            vmin, vmax = float(np.min(v)), float(np.max(v))
            vmean = min(max(float(np.mean(v)), vmin), vmax)  # (rounding of a constant speed)
            if vmax - vmin > cfg.max_speed_range_kmh:
                flags.append("speed_varying")
            if vmean < cfg.standstill_kmh:
                flags.append("standstill")
        x64 = x64_batch if x64_batch is not None else x.astype(np.float64)
        peak = float(np.max(np.abs(x64))) if len(x) else 0.0
        if peak >= clip:
            flags.append("clipping")
        r = float(np.sqrt(np.mean(x64 * x64))) if len(x) else 0.0
        psd = None
        seq = Sequence(
            index=len(sequences), start_sample_index=int(start_idx), start_time_ns=int(start_t),
            start_utc=iso_utc(start_t - (mapping.offset_ns if mapping else 0)), duration_s=duration,
            speed_kmh=vmean, speed_min_kmh=vmin, speed_max_kmh=vmax, rms_ms2=r, peak_ms2=peak,
            crest_factor=peak / r if r > 0 else 0.0, bounce_hz=None, bounce_prominence_db=None, bending_hz=None,
            bending_prominence_db=None, dominant=None, flags=flags, markers=inside)
        correction = (lambda f: chain_power_gain(f, chain.corners(), cfg.max_chain_correction)) if chain.applied else None
        if len(x) >= nperseg:
            f, psd = welch_batch if welch_batch is not None else welch_psd(x64, fs, cfg.df_hz, cfg.psd_max_hz)
            if freqs is None:
                freqs = f
                gain = correction(f) if correction else None
            if gain is not None:
                psd = psd / gain
            _set_band_max(seq, f, psd, cfg)
            seq.sperling_wz = sperling_wz(f, psd)
        if len(x) >= 2:
            spec = spec_batch if spec_batch is not None else sequence_spectrum(x64, fs)
            seq.rms_band_ms2 = band_rms(*spec, len(x), cfg.rms_band_hz, correction)
            y, fy = wb_weighted(x64, fs, power_correction=correction, spectrum=spec)
            seq.rms_wb_ms2 = float(np.sqrt(np.mean(y * y)))
            _, cc = running_rms(y, fy, 5.0, cfg.comfort_step_s)
            if len(cc):
                seq.cc_z_max, seq.cc_z_mean = float(cc.max()), float(cc.mean())
            _, azp = running_rms(y, fy, 5.0, 5.0)
            seq.a_zp_ms2 = [float(a) for a in azp]
        seq.psd = psd
        if long_acc is not None and psd is not None and len(x) >= n_seq and fs == rate and modal_clean(seq, cfg):
            long_acc.add(x64, member=seq.index, contiguous=long_end == start_idx)
            long_end = end_idx
        sequences.append(seq)
    if progress:
        progress(total_blocks, total_blocks)
    if not sequences:
        raise AnalysisError(f"{recording.path}: no acceleration samples on channel {channel!r}")
    if freqs is None:
        notes.append(f"no sequence is long enough for one PSD segment (1/Δf = {1 / cfg.df_hz:g} s): no spectra")
    if chain.requested:
        notes.append(chain.note)
    long_group = None
    if long_acc is not None:
        long_group = long_acc.group((lambda f: chain_power_gain(f, chain.corners(), cfg.max_chain_correction))
                                    if chain.applied else None)
    modes, modal_info = session_modes(sequences, freqs, cfg, (channel,), long_group=long_group,
                                      covered=set(long_acc.covered) if long_acc is not None else set(),
                                      segments_per_psd=_segments_per_psd(n_seq, nperseg))
    modal_info["long_segments_s"] = long_acc.seconds if long_acc is not None else 0.0
    if freqs is not None:
        naming_channels(recording, channel, sequences, modes, modal_info, cfg, n_seq, notes)
    for seq in sequences:
        track_sequence(seq, freqs, modes, cfg)
    bins = speed_bins(sequences, freqs, cfg, modes)
    t0 = sequences[0].start_time_ns
    zones = comfort_zones(sequences, cfg, t0, mapping.offset_ns if mapping else 0)
    session = {k: recording.session.get(k, "") for k in ("session_id", "label", "route", "vehicle", "operator")}
    from processing.model.bars_report import session_bars  # the car's anti-bending bars (issue 15)

    session["anti_bending_bars"] = session_bars(recording.session)
    quality = data_quality(recording, channel, sequences, track, cfg)
    trace = None
    if len(track.time_ns):
        trace = ((track.time_ns - t0) / 1e9, track.speed_mps * 3.6)
    trace_info = traceability(recording, sequences, mapping.offset_ns if mapping else 0, cfg, have_gps_clock=mapping is not None)
    return Analysis(str(recording.path), channel, rate, cfg, freqs if freqs is not None else np.zeros(0), sequences, bins,
                    mapping.offset_ns / 1e9 if mapping else None, mapping.spread_s if mapping else None, notes,
                    session=session, chain=chain, zones=zones, quality=quality, speed_trace=trace,
                    gps_latency_s=latency, traceability=trace_info, modes=modes, modal=modal_info)


#: Channel metadata keys shown as the measurement chain (in this order), when recorded.
CHAIN_KEYS = ("physical_channel", "sensor_model", "sensor_serial", "sensitivity", "sensitivity_units", "calibration_date",
              "daq_module", "daq_serial", "chassis", "chassis_serial", "coupling", "iepe_current_a", "ac_coupling_hz",
              "sensor_highpass_hz", "range_ms2", "position_m", "axis", "polarity", "location", "direction",
              "requested_rate_hz", "actual_rate_hz", "daq_address")


def channel_chain(recording: Recording, channel: str) -> dict[str, str]:
    """The recorded chain of one channel (its metadata; position, axis, polarity and range
    completed from the recorded configuration for recordings whose descriptor lacks them)."""
    meta = dict(recording.channel_metadata(channel))
    try:
        conf = recording.config["channels"][recording.channels.index(channel)]
    except (KeyError, IndexError, TypeError, ValueError):
        conf = {}
    for key in ("position_m", "axis", "polarity", "range_ms2"):
        if key not in meta and key in conf:
            meta[key] = str(conf[key])
    return {k: meta[k] for k in CHAIN_KEYS if meta.get(k, "") != ""}


def _local_time(t_ns: int, tz_name: str) -> tuple[str, str]:
    t = dt.datetime.fromtimestamp(t_ns / 1e9, tz=dt.timezone.utc)
    if tz_name:
        import zoneinfo

        loc = t.astimezone(zoneinfo.ZoneInfo(tz_name))
    else:
        loc = t.astimezone()
    return loc.isoformat(timespec="seconds"), tz_name or (loc.tzname() or "local")


def traceability(recording: Recording, sequences: list[Sequence], utc_offset_ns: int, cfg: AnalysisConfig, *,
                 have_gps_clock: bool) -> dict:
    """Where the numbers come from: when the run started (UTC and local) and how long it
    lasted, every channel's measurement chain, the software and format versions, for the report,
    ``info`` and the JSON."""
    first = sequences[0].start_time_ns - utc_offset_ns
    last = sequences[-1].start_time_ns + int(sequences[-1].duration_s * 1e9) - utc_offset_ns
    local, zone = _local_time(first, cfg.timezone)
    sess = recording.session
    return {
        "start_utc": iso_utc(first),
        "start_local": local,
        "timezone": zone,
        "clock": "GPS UTC (host clock corrected)" if have_gps_clock else "host clock (no GPS clock)",
        "end_utc": iso_utc(last),
        "duration_s": (last - first) / 1e9,
        "software_version": sess.get("software_version", ""),
        "format_version": sess.get("format_version", ""),
        "host": sess.get("host", ""),
        "chain": {c: channel_chain(recording, c) for c in recording.channels},
    }


def settling_intervals(events) -> list[tuple[int, int]]:
    """Host-clock (start, end) ns of the SETTLING intervals the source recorded (IEPE bias and AC
    coupling settling after START and each DEVICE_REGAINED)."""
    return [(e.time_ns, e.time_ns + int(round(max(e.duration_s, 0.0) * 1e9))) for e in events if e.kind == "SETTLING"]


def exclude_markers(recording: Recording, cfg: AnalysisConfig) -> tuple[str, ...]:
    """MARK kinds that flag a sequence: the analysis option, else the recording's
    ``[analysis].exclude_markers``, else :data:`DEFAULT_EXCLUDE_MARKERS`."""
    if cfg.exclude_markers is not None:
        return tuple(cfg.exclude_markers)
    rec = recording.config.get("analysis", {}).get("exclude_markers") if isinstance(recording.config, dict) else None
    if isinstance(rec, list) and all(isinstance(m, str) for m in rec):
        return tuple(rec)
    return DEFAULT_EXCLUDE_MARKERS


def route_positions(recording: Recording, max_points: int = 5000):
    """(host time ns, lat, lon) of the recorded position fixes (``/gps/fix``), thinned to at
    most ``max_points``; None without any. For reports."""
    pos = recording.positions
    if not pos:
        return None
    step = max(1, len(pos) // max_points)
    pos = pos[::step]
    return (np.asarray([p.log_time_ns for p in pos], dtype=np.int64), np.asarray([p.lat for p in pos]),
            np.asarray([p.lon for p in pos]))


MODE_NAMES = ("bounce", "bending")
#: Flags that keep a sequence out of the session's modal identification (no excitation at a
#: standstill; clipped, settling, marked or gap-cut data). Speed does not matter for the
#: modes: sequences without speed or with varying speed are used.
MODAL_EXCLUDED_FLAGS = ("standstill", "clipping", "settling", "marker", "gap", "too_short")


def _set_band_max(obj, f, psd, cfg: AnalysisConfig) -> None:
    """``<mode>_band_max_hz``: the search band's maximum (parabola on log PSD, least squares
    over ±``<mode>_fit_hz``), reported as what it is — the highest point of the band, which
    may be a shoulder or a filter lobe; null on the band's edge."""
    for name, band, half in (("bounce", cfg.bounce_band_hz, cfg.bounce_fit_hz), ("bending", cfg.bending_band_hz, cfg.bending_fit_hz)):
        pk = find_peak(f, psd, band, half)
        setattr(obj, f"{name}_band_max_hz", pk.frequency_hz if pk is not None and not pk.at_edge else None)


def modal_clean(seq, cfg: AnalysisConfig) -> bool:
    """Whether a sequence takes part in the session's modal identification."""
    return cfg.include_flagged or not any(f in MODAL_EXCLUDED_FLAGS for f in seq.flags)


def _segments_per_psd(n_seq: int, nperseg: int) -> int:
    """Hann segments (50 % overlap) in one full sequence's Welch PSD: 3 in 20 s at Δf 0.1 Hz."""
    return max(1, (n_seq - nperseg) // (nperseg - nperseg // 2) + 1) if nperseg > 0 else 1


def session_modes(sequences, freqs, cfg: AnalysisConfig, channels: tuple[str, ...], *, long_group=None,
                  covered: set | frozenset = frozenset(), segments_per_psd: int | None = None):
    """Identify the modes in the configured bands from the clean sequences together
    (:func:`processing.analysis.modal.identify`): on ``long_group`` (the long-segment periodograms of
    the runs of contiguous clean sequences, :class:`processing.analysis.modal.LongSegments`) plus the PSDs
    of the clean sequences no run ``covered`` (sequence indices), or on the sequences' PSDs alone;
    also usable on the sequences of several sessions pooled (a campaign) when their PSD grids are
    equal. Returns (modes, modal_info)."""
    from processing.analysis import modal

    used = [s for s in sequences if s.psd is not None and modal_clean(s, cfg)]
    stack = np.array([s.psd for s in used]) if used and freqs is not None else None
    if segments_per_psd is None:
        segments_per_psd = _segments_per_psd(int(round(cfg.sequence_s * cfg.df_hz * 1000)), 1000)
    spectra = []
    if long_group is not None and stack is not None:
        spectra.append(long_group)
        rest = [s.psd for s in used if s.index not in covered]
        if rest:
            spectra.append(modal.sequence_group(freqs, np.array(rest), cfg.df_hz, segments_per_psd, cfg.sequence_s))
    import time

    t0 = time.perf_counter()
    if long_group is not None and long_group.series and stack is not None:
        # SSI-cov on the decimated contiguous clean runs (docs/analysis.md, "Modes")
        speed_of = {s.index: s.speed_kmh for s in sequences}
        per_s = max(1, int(round(cfg.sequence_s)))
        speeds = [[speed_of.get(m) for m in members for _ in range(per_s)] for members in (long_group.series_members or [])]
        modes, lines, summary = modal.identify_ssi(long_group.series, long_group.series_fs,
                                                   [cfg.bounce_band_hz, cfg.bending_band_hz], list(MODE_NAMES), speeds,
                                                   channels, len(used), cfg.df_hz, cfg.wheel_diameter_m,
                                                   cfg.fixed_lines_hz)
        identify_s = time.perf_counter() - t0
        for m in modes:
            m.naming = "configured band (one vertical channel)" if len(channels) == 1 else m.naming
        info = {"method": modal.SSI_METHOD, "sequences_used": len(used),
                "duration_used_s": float(sum(s.duration_s for s in used)),
                "excluded_flags": list(MODAL_EXCLUDED_FLAGS) if not cfg.include_flagged else [],
                "naming": modes[0].naming if modes else "", "reasons": dict(modal.REASONS),
                "min_prominence_db": cfg.min_prominence_db, "frequencies_hz": freqs,
                "pooled_psd": stack.mean(axis=0), "fit": None, "lines": lines, "ssi": summary,
                "used_start_indices": [s.start_sample_index for s in used],
                "spectra": [g.summary() for g in spectra], "long_group": long_group, "identify_s": identify_s}
        if not all(m.reason == "too_few_sequences" for m in modes):
            return modes, info
        # Too short for the SSI's blocks (ssi.MIN_BLOCKS of ssi.MIN_BLOCK_S): the Whittle fit of the
        # sequences' spectra below, as before SSI-cov, and the output says so (its intervals are
        # those of a white-input model: docs/analysis.md, "Modes").
        ssi_note = (f"too short for SSI-cov ({len(long_group.series)} contiguous run(s)): "
                    "Whittle fit of the sequences' spectra")
    else:
        ssi_note = None
    modes, fit, pooled = modal.identify(freqs, stack, [cfg.bounce_band_hz, cfg.bending_band_hz], list(MODE_NAMES),
                                        cfg.df_hz, min_prominence_db=modal.SESSION_MIN_PROMINENCE_DB, channels=channels,
                                        spectra=spectra or None, segments_per_psd=segments_per_psd)
    identify_s = time.perf_counter() - t0
    for m in modes:
        m.naming = "configured band (one vertical channel)" if len(channels) == 1 else m.naming
        if ssi_note is not None and m.identified and m.damping_note is None:
            m.damping_note = ("short session: Whittle fit, whose intervals assume a white excitation and are too narrow "
                              "under a train's (docs/analysis.md, \"Modes\")")
    info = {"method": modal.METHOD if ssi_note is None else f"{modal.METHOD} ({ssi_note})", "sequences_used": len(used),
            "duration_used_s": float(sum(s.duration_s for s in used)),
            "excluded_flags": list(MODAL_EXCLUDED_FLAGS) if not cfg.include_flagged else [],
            "naming": modes[0].naming if modes else "", "reasons": dict(modal.REASONS),
            "min_prominence_db": cfg.min_prominence_db,
            "frequencies_hz": freqs if freqs is not None else None, "pooled_psd": pooled, "fit": fit,
            "used_start_indices": [s.start_sample_index for s in used],
            "spectra": [g.summary() for g in spectra] if spectra else
            ([modal.sequence_group(freqs, stack, cfg.df_hz, segments_per_psd, cfg.sequence_s).summary()] if stack is not None else []),
            "long_group": long_group, "identify_s": identify_s}
    return modes, info


def _mode_by_name(modes, name):
    return next((m for m in modes if m.name == name), None)


def _track_into(obj, f, psd, modes, cfg: AnalysisConfig) -> dict:
    """Track every named mode in one spectrum and fill ``<mode>_*`` of a Sequence or SpeedBin."""
    from processing.analysis import modal

    tracks = {}
    for name in MODE_NAMES:
        m = _mode_by_name(modes, name)
        band = m.band_hz if m is not None else getattr(cfg, f"{name}_band_hz")
        fn = m.frequency_hz if m is not None and m.identified else None
        if psd is None:
            t = modal.track_mode(f, None, fn, 0.0, band, cfg.min_prominence_db)
        elif fn is None:
            t = modal.Track(None, False, "not_in_session", None, None, None)
        else:
            t = modal.track_mode(f, psd, fn, modal.window_hz(fn, m.damping_ratio, cfg.df_hz), band,
                                 m.tracking_prominence_db(cfg.min_prominence_db), _fit_halfwidth(cfg, name))
        tracks[name] = t
        setattr(obj, f"{name}_hz", t.frequency_hz)
        setattr(obj, f"{name}_identified", t.identified)
        setattr(obj, f"{name}_reason", None if t.identified else t.reason)
        setattr(obj, f"{name}_level", t.level)
        setattr(obj, f"{name}_prominence_db", t.prominence_db)
        setattr(obj, f"{name}_psd", t.psd)
        setattr(obj, f"{name}_amplitude_ms2", float(amplitude_spectrum(t.psd, cfg.df_hz)) if t.identified else None)
    ident = [(t.level, n) for n, t in tracks.items() if t.identified and t.level is not None]
    obj.dominant = max(ident)[1] if ident else None
    return tracks


def _fit_halfwidth(cfg: AnalysisConfig, name: str) -> float:
    """The parabola half-width configured for the mode of that name (the broad bounce, the
    narrow bending), whichever band it was found in."""
    return cfg.bounce_fit_hz if name == "bounce" else cfg.bending_fit_hz


def track_sequence(seq: Sequence, freqs, modes, cfg: AnalysisConfig) -> None:
    _track_into(seq, freqs, seq.psd, modes, cfg)


#: A bin's own damping estimate needs at least this many sequences (5 min at 20 s).
BIN_DAMPING_MIN_SEQUENCES = 15


def _bin_damping(b: "SpeedBin", freqs, modes, cfg: AnalysisConfig, n_seq: int, units=None) -> None:
    """ζ of the modes identified in a bin from its mean PSD (the session's model, started at the
    session's values) with a Gauss–Newton 90 % interval, where the bin has enough sequences."""
    from processing.analysis import modal

    names = [n for n in MODE_NAMES if getattr(b, f"{n}_identified")]
    if n_seq < BIN_DAMPING_MIN_SEQUENCES or not names or b.psd is None:
        return
    ms = [_mode_by_name(modes, n) for n in names]
    k_eff = n_seq * modal.equivalent_segments([_segments_per_psd(int(round(cfg.sequence_s * cfg.df_hz * 1000)), 1000)])
    fit = modal.fit_modes(freqs, b.psd, [(m.frequency_hz, m.damping_ratio or 0.01) for m in ms], [m.band_hz for m in ms],
                          cfg.df_hz, k_eff=k_eff, iterations=2, units=units)
    if not fit.ok or fit.sd_log_damping is None:
        return
    for j, n in enumerate(names):
        _, zci = modal.intervals90(fit, j)
        if zci is None:  # no finite interval: no damping for this bin
            continue
        setattr(b, f"{n}_damping", fit.damping_ratio[j])
        setattr(b, f"{n}_damping_ci", list(zci))


def _position(chain: dict) -> float | None:
    try:
        v = float(chain.get("position_m", ""))
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def naming_channels(recording: Recording, channel: str, sequences, modes, info: dict, cfg: AnalysisConfig,
                    n_seq: int, notes: list[str]) -> None:
    """With two or more vertical channels at known positions, name the modes from their measured
    shape along the carbody (:mod:`processing.analysis.naming`: the cross-spectral matrix at each
    mode, polarity applied, against bounce, pitch and the free-free beam's first bending), whatever
    the configured bands; a candidate that matches neither is not identified (reason). Also gives
    the singular values of the pooled spectral matrix. With one channel the bands name them."""
    from processing.analysis import naming

    chains = {c: channel_chain(recording, c) for c in recording.channels}
    vertical = [c for c in recording.channels if chains[c].get("axis", "z") == "z" and _position(chains[c]) is not None
                and recording.message_count(fmt.accel_topic(c)) > 0]
    if len(vertical) < 2:
        return
    vertical = [channel, *[c for c in vertical if c != channel]] if channel in vertical else vertical
    x = [_position(chains[c]) for c in vertical]
    if not naming.distinguishable(x, cfg.carbody_length_m):
        info["naming"] = "configured band (the channels' positions cannot tell bounce from bending)"
        for m in modes:
            m.naming = info["naming"]
        return
    used = set(info.get("used_start_indices", []))
    total, count, freqs = None, 0, None
    for spans in zip(*(sequence_spans(recording, c, n_seq) for c in vertical)):
        if len({s[0] for s in spans}) != 1 or spans[0][0] not in used or len({len(s[3]) for s in spans}) != 1 \
                or len(spans[0][3]) < n_seq:
            continue
        freqs, G = welch_csd_matrix(np.vstack([s[3] for s in spans]), spans[0][2], cfg.df_hz, cfg.psd_max_hz)
        total = G if total is None else total + G
        count += 1
    if total is None:
        return
    G = total / count
    sign = np.ones(len(vertical))
    for i, c in enumerate(vertical):
        try:
            sign[i] = float(chains[c].get("polarity", "1"))
        except ValueError:
            pass
    G = G * sign[None, :, None] * sign[None, None, :]
    ident = [m for m in modes if m.identified]
    ks = [int(np.argmin(np.abs(freqs - m.frequency_hz))) for m in ident]
    shapes = naming.name_by_shape([G[k] for k in ks], x, cfg.carbody_length_m, [m.frequency_hz for m in ident])
    how = (f"shape along the carbody ({', '.join(f'{c} at {p:+g} m' for c, p in zip(vertical, x))}; "
           f"carbody {cfg.carbody_length_m:g} m): MAC with bounce, pitch and free-free first bending")
    for m, k, sh in zip(ident, ks, shapes):
        gab = G[k, 0, 1]
        m.coherence = float(abs(gab) ** 2 / max(G[k, 0, 0].real * G[k, 1, 1].real, 1e-300))
        m.phase_deg = float(np.degrees(np.angle(gab)))
        if sh.name is None:
            m.name, m.identified, m.reason = "unnamed", False, sh.reason
        else:
            m.name = sh.name
    rest = [n for n in MODE_NAMES if n not in {m.name for m in modes if m.identified}]
    for m in modes:
        m.channels, m.naming = tuple(vertical), how
        if not m.identified and m.name in MODE_NAMES:
            m.name = rest.pop(0) if rest else "unnamed"
    info["naming"] = how
    info["naming_channels"] = list(vertical)
    info["naming_mac"] = [dict(sh.mac) for sh in shapes]
    info.setdefault("reasons", {}).update(naming.REASONS)
    info["singular_values"] = np.linalg.eigvalsh(G)[:, ::-1].real  # (n_f, n), largest first
    if any(m.name != lab for m, lab in zip(modes, MODE_NAMES)):
        notes.append(f"modes named from their shape along the carbody ({', '.join(vertical)}): the candidate in the "
                     f"bounce band is {modes[0].name}, in the bending band {modes[1].name}")


def analysis_tables(a: "Analysis") -> dict[str, dict[str, list]]:
    """Column tables of an analysis (see :meth:`Analysis.tables`): the rows are exactly the
    JSON's ``sequences``, ``bins`` (without the PSD), ``modes`` and ``comfort_zones``, each with
    the session's ``session_id`` in front."""
    sid = a.session.get("session_id", "")

    def columns(rows: list[dict], keys: list[str]) -> dict[str, list]:
        out: dict[str, list] = {"session_id": [sid] * len(rows)}
        out.update({k: [r.get(k) for r in rows] for k in keys})
        return out

    def keys_of(cls, extra=()) -> list[str]:
        return [*extra, *(f.name for f in dataclasses.fields(cls) if f.name != "psd")]

    from processing.analysis.modal import Mode

    mode_keys = list(Mode("", (0.0, 1.0), None, None, None, None, False, None, "", (), "", 0).to_json())
    zone_keys = list(ComfortZone(0, 0, "", 0, None, 0.0, 0.0, False).to_json())
    return {
        "sequences": columns([s.to_json() for s in a.sequences], keys_of(Sequence)),
        "bins": columns([b.to_json(with_psd=False) for b in a.bins], keys_of(SpeedBin, ("speed_kmh",))),
        "modes": columns([m.to_json() for m in a.modes], mode_keys),
        "comfort_zones": columns([z.to_json() for z in a.zones], zone_keys),
    }


def bin_edges(cfg: AnalysisConfig, speeds) -> np.ndarray:
    if cfg.bin_edges_kmh:
        e = np.asarray(cfg.bin_edges_kmh, dtype=float)
        if len(e) < 2 or np.any(np.diff(e) <= 0):
            raise AnalysisError(f"speed bin edges must be at least two increasing values, got {list(cfg.bin_edges_kmh)}")
        return e
    w = cfg.bin_width_kmh
    top = max([0.0, *speeds])
    return np.arange(0.0, (math.floor(top / w) + 2) * w, w)


def speed_bins(sequences: list[Sequence], freqs, cfg: AnalysisConfig, modes=None) -> list[SpeedBin]:
    """Statistics per speed bin over the sequences that have a PSD and, unless asked, no flag."""
    known = [s for s in sequences if s.speed_kmh is not None]
    edges = bin_edges(cfg, [s.speed_kmh for s in known])
    groups: dict[int, list[Sequence]] = {}
    excluded: dict[int, int] = {}
    for s in known:
        k = int(np.searchsorted(edges, s.speed_kmh, side="right")) - 1
        if not 0 <= k < len(edges) - 1:
            continue
        if s.psd is not None and (cfg.include_flagged or not s.flags):
            groups.setdefault(k, []).append(s)
        else:
            excluded[k] = excluded.get(k, 0) + 1

    def median(vals):
        vals = [v for v in vals if v is not None]
        return float(np.median(vals)) if vals else None

    def spread(vals):
        vals = [v for v in vals if v is not None]
        return float(np.std(vals)) if len(vals) > 1 else None

    bins = []
    for k in sorted(groups):
        seqs = groups[k]
        stack = np.array([s.psd for s in seqs])
        mean_psd = stack.mean(axis=0)
        r = np.array([s.rms_ms2 for s in seqs])
        q1, med, q3 = np.percentile(r, [25, 50, 75])
        b = SpeedBin(
            speed_min_kmh=float(edges[k]), speed_max_kmh=float(edges[k + 1]), sequences=len(seqs),
            rms_ms2=float(med), rms_q1_ms2=float(q1), rms_q3_ms2=float(q3), bounce_hz=None, bending_hz=None,
            bounce_hz_spread=spread([s.bounce_hz for s in seqs]), bending_hz_spread=spread([s.bending_hz for s in seqs]),
            dominant=None, speed_mean_kmh=float(np.mean([s.speed_kmh for s in seqs])), excluded=excluded.get(k, 0),
            rms_band_ms2=median([s.rms_band_ms2 for s in seqs]), rms_wb_ms2=median([s.rms_wb_ms2 for s in seqs]),
            sperling_wz=median([s.sperling_wz for s in seqs]), cc_z_max=median([s.cc_z_max for s in seqs]), psd=mean_psd)
        _set_band_max(b, freqs, mean_psd, cfg)
        _track_into(b, freqs, mean_psd, modes or [], cfg)
        _bin_damping(b, freqs, modes or [], cfg, len(seqs), stack)
        bins.append(b)
    return bins


def comfort_zones(sequences: list[Sequence], cfg: AnalysisConfig, t0_ns: int, utc_offset_ns: int) -> list[ComfortZone]:
    """EN 12299 mean comfort (vertical part) per zone of ``comfort_zone_s`` of the recording's
    time, from the sequences' consecutive 5-s values. A zone is ``complete`` with all of its
    60 values (gaps and the ends make incomplete zones; their N_MVZ is still given). Sequences
    with a flag of :data:`COMFORT_EXCLUDED_FLAGS` are left out (counted in ``excluded_windows``)
    unless ``include_flagged``: a standstill with handling knocks is no ride."""
    zone_s = cfg.comfort_zone_s
    per = max(1, int(round(zone_s / 5.0)))
    acc: dict[int, tuple[list[float], list[float]]] = {}
    left_out: dict[int, int] = {}
    for s in sequences:
        if not cfg.include_flagged and any(f in COMFORT_EXCLUDED_FLAGS for f in s.flags):
            for j in range(len(s.a_zp_ms2)):
                z = int(math.floor(((s.start_time_ns - t0_ns) / 1e9 + 5.0 * j) / zone_s + 1e-9))
                left_out[z] = left_out.get(z, 0) + 1
            continue
        for j, a in enumerate(s.a_zp_ms2):
            t = (s.start_time_ns - t0_ns) / 1e9 + 5.0 * j
            z = int(math.floor(t / zone_s + 1e-9))
            vals, speeds = acc.setdefault(z, ([], []))
            vals.append(a)
            if s.speed_kmh is not None:
                speeds.append(s.speed_kmh)
    zones = []
    for z in sorted(acc):
        vals, speeds = acc[z]
        p95, n = n_mvz(vals)
        t = t0_ns + int(z * zone_s * 1e9)
        zones.append(ComfortZone(z, t, iso_utc(t - utc_offset_ns), len(vals), float(np.mean(speeds)) if speeds else None,
                                 p95, n, len(vals) >= per, left_out.get(z, 0)))
    return zones


def data_quality(recording: Recording, channel: str, sequences: list[Sequence], track, cfg: AnalysisConfig) -> dict:
    """GPS coverage, gaps, overflows and flagged sequences, for the report and the JSON."""
    total_s = sum(s.duration_s for s in sequences)
    known_s = track.known_seconds([s.start_time_ns for s in sequences], [s.duration_s for s in sequences])
    fixes = recording.fixes
    t = track.time_ns
    longest = float(np.max(np.diff(t)) / 1e9) if len(t) > 1 else None
    gaps = [e for e in recording.events if e.kind == "GAP"]
    counts = {f: sum(f in s.flags for s in sequences) for f in FLAGS}
    return {
        "duration_s": total_s,
        "sequences": len(sequences),
        "flagged_sequences": sum(bool(s.flags) for s in sequences),
        "flag_counts": counts,
        "gps_fixes": len(fixes),
        "gps_valid_fixes": sum(f.valid for f in fixes),
        "gps_fixes_with_speed": int(len(t)),
        "gps_speed_coverage": known_s / total_s if total_s else 0.0,
        "gps_longest_fix_gap_s": longest,
        "gaps": len(gaps),
        "lost_samples": int(sum(e.lost_samples for e in gaps)),
        "overflows": sum(e.kind == "OVERFLOW" for e in recording.events),
        "recovered_parts": sum(p.recovered for p in recording.parts),
        "parts": len(recording.parts),
        # What damage made the reader skip (chunks, seconds, samples, metadata failing its
        # check): a damaged session is analysed on what is left and says so (docs/recording-format.md).
        "damaged": recording.loss.damaged,
        "loss": recording.loss.to_json(),
    }


def format_table(a: Analysis) -> str:
    """The readable summary printed by `carbody analyse` and `carbody demo`."""
    flagged = sum(bool(s.flags) for s in a.sequences)
    lines = [f"{a.path}: channel {a.channel}, {a.sample_rate_hz:g} S/s, {len(a.sequences)} sequences of "
             f"{a.config.sequence_s:g} s ({flagged} flagged, {'used' if a.config.include_flagged else 'left out of the bins'})"]
    if a.gps_offset_s is not None:
        lines.append(f"GPS: an epoch's first sentence arrives {(a.gps_offset_s + a.gps_latency_s) * 1e3:+.1f} ms after its UTC "
                     f"on the host clock (median; IQR {a.gps_offset_spread_s * 1e3:.1f} ms); less the receiver latency of "
                     f"{a.gps_latency_s * 1e3:.0f} ms (gps.output_latency_s, unconfirmed) the host clock is "
                     f"{a.gps_offset_s * 1e3:+.1f} ms off GPS UTC")
    if a.chain is not None and not a.chain.requested:
        lines.append(a.chain.note)
    lines.extend(a.notes)
    for m in a.modes:
        if m.identified:
            z = "ζ not resolved" if m.damping_ratio is None else (
                f"ζ {m.damping_ratio:.4f}" + (f" [{m.damping_ratio_ci[0]:.4f}, {m.damping_ratio_ci[1]:.4f}]" if m.damping_ratio_ci else ""))
            ci = f" [{m.frequency_ci[0]:.3f}, {m.frequency_ci[1]:.3f}]" if m.frequency_ci else ""
            note = f"; {m.damping_note}" if m.damping_note else ""
            lines.append(f"mode {m.name}: {m.frequency_hz:.3f} Hz{ci}, {z} (90 % intervals; {m.sequences} sequences; "
                         f"named by {m.naming}{note})")
        else:
            lines.append(f"mode {m.name}: not identified ({m.reason}) in {m.band_hz[0]:g}–{m.band_hz[1]:g} Hz")
    lines.append("")
    lines.append(" speed bin km/h  seq   rms m/s² (q1–q3)        Wb rms  bounce Hz  bending Hz  dominant   (-: mode not identified in the bin)")
    for b in a.bins:
        fb = f"{b.bounce_hz:9.2f}" if b.bounce_hz is not None else "        -"
        fe = f"{b.bending_hz:10.2f}" if b.bending_hz is not None else "         -"
        wb = f"{b.rms_wb_ms2:.4f}" if b.rms_wb_ms2 is not None else "     -"
        lines.append(f" {b.speed_min_kmh:5.0f}–{b.speed_max_kmh:<5.0f}    {b.sequences:4d}   {b.rms_ms2:.4f} "
                     f"({b.rms_q1_ms2:.4f}–{b.rms_q3_ms2:.4f})  {wb}  {fb}  {fe}  {b.dominant or '-'}")
    if not a.bins:
        lines.append("  (no sequence qualifies for a speed bin)")
    complete = [z for z in a.zones if z.complete]
    if complete:
        worst = max(complete, key=lambda z: z.n_mvz)
        lines.append("")
        lines.append(f"mean comfort N_MVZ (vertical part, {len(complete)} complete 5-min zones): median "
                     f"{np.median([z.n_mvz for z in complete]):.2f}, worst {worst.n_mvz:.2f} at {worst.start_utc}")
    counts = {f: sum(f in s.flags for s in a.sequences) for f in FLAGS}
    if any(counts.values()):
        lines.append("")
        lines.append("flagged sequences: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
    return "\n".join(lines)
