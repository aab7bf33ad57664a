"""The analysis of a recording: 20-s sequences, their speed, r.m.s., PSD and the bounce and
bending peaks, then statistics per speed bin (thesis §8.2.3).

Streaming: acceleration is read block by block and cut into sequences as it comes; only each
sequence's PSD up to ``psd_max_hz`` is kept, so memory does not grow with the sample rate.
No sequence spans a gap: a gap (or the end) closes the sequence in progress, which is kept
(flagged ``too_short``) if it is shorter than ``sequence_s``.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from logger.reader import Recording

from . import AnalysisError
from .spectra import find_peak, rms, welch_psd
from .speed import speed_track

log = logging.getLogger(__name__)

FLAGS = ("speed_unknown", "speed_varying", "standstill", "too_short", "clipping")


@dataclass(frozen=True)
class AnalysisConfig:
    channel: str = ""  # "" = the first channel of the recording
    sequence_s: float = 20.0
    df_hz: float = 0.1
    psd_max_hz: float = 50.0
    bounce_band_hz: tuple[float, float] = (0.8, 2.5)
    bending_band_hz: tuple[float, float] = (6.0, 12.0)
    # Half-widths of the least-squares parabola through the log PSD around each peak: the bounce
    # is broad (ζ ≈ 0.12 → half-power width ≈ 0.4 Hz), the bending narrow (ζ ≈ 0.02 → 0.3 Hz).
    bounce_fit_hz: float = 0.4
    bending_fit_hz: float = 0.2
    bin_width_kmh: float = 10.0
    max_speed_gap_s: float = 3.0
    max_speed_range_kmh: float = 10.0  # a sequence whose speed varies more is flagged
    standstill_kmh: float = 5.0  # below this mean speed the train stands: flagged
    gps_latency_s: float | None = None  # None: the recording's gps.output_latency_s (unconfirmed)
    clip_ms2: float = 0.0  # |a| at or above this is clipping (0: take the channel's range)
    include_flagged: bool = False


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
    rms_ms2: float
    peak_ms2: float
    crest_factor: float
    bounce_hz: float | None
    bounce_prominence_db: float | None
    bending_hz: float | None
    bending_prominence_db: float | None
    dominant: str | None
    flags: list[str] = field(default_factory=list)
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
    psd: np.ndarray | None = field(default=None, repr=False)

    @property
    def speed_kmh(self) -> float:
        return 0.5 * (self.speed_min_kmh + self.speed_max_kmh)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("psd")
        return {"speed_kmh": self.speed_kmh, **d}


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

    def to_json(self) -> dict:
        return {
            "path": self.path,
            "channel": self.channel,
            "sample_rate_hz": self.sample_rate_hz,
            "config": dataclasses.asdict(self.config),
            "gps_clock": {"offset_s": self.gps_offset_s, "spread_s": self.gps_offset_spread_s},
            "notes": self.notes,
            "sequences": [s.to_json() for s in self.sequences],
            "bins": [b.to_json() for b in self.bins],
        }


def iso_utc(t_ns: int) -> str:
    return dt.datetime.fromtimestamp(t_ns / 1e9, tz=dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _dominant(bounce, bending) -> str | None:
    if bounce is None and bending is None:
        return None
    if bending is None or (bounce is not None and bounce.psd >= bending.psd):
        return "bounce"
    return "bending"


def sequence_spans(recording: Recording, channel: str, n_seq: int):
    """Yield (start_index, start_time_ns, rate, samples) of contiguous runs of at most n_seq
    samples; a discontinuity in sample indices (gap) ends the run in progress."""
    buf: list[np.ndarray] = []
    have = 0
    start_idx = start_t = None
    expected = None
    rate = 0.0
    for b in recording.blocks(channel):
        rate = b.sample_rate_hz
        if expected is not None and b.first_sample_index != expected and have:
            yield start_idx, start_t, rate, np.concatenate(buf)
            buf, have, start_idx = [], 0, None
        x = b.samples
        pos = 0
        while pos < len(x):
            if start_idx is None:
                start_idx = b.first_sample_index + pos
                start_t = b.first_sample_time_ns + int(round(pos * 1e9 / rate))
            take = min(n_seq - have, len(x) - pos)
            buf.append(x[pos:pos + take])
            have += take
            pos += take
            if have == n_seq:
                yield start_idx, start_t, rate, np.concatenate(buf)
                buf, have, start_idx = [], 0, None
        expected = b.first_sample_index + len(x)
    if have:
        yield start_idx, start_t, rate, np.concatenate(buf)


def analyse(recording: Recording, cfg: AnalysisConfig = AnalysisConfig()) -> Analysis:
    channels = recording.channels
    if not channels:
        raise AnalysisError(f"{recording.path}: the recording has no acceleration channel")
    channel = cfg.channel or channels[0]
    if channel not in channels:
        raise AnalysisError(f"{recording.path}: no channel {channel!r} (channels: {', '.join(channels)})")
    notes: list[str] = []
    latency = cfg.gps_latency_s
    if latency is None:
        latency = float(recording.config.get("gps", {}).get("output_latency_s", 0.0))
    track, mapping = speed_track(recording.fixes, latency_s=latency, max_gap_s=cfg.max_speed_gap_s)
    if len(track.time_ns) == 0:
        notes.append("no valid GPS speed in the recording: every sequence's speed is unknown")
    rate = float(recording.session.get("sample_rate_hz", "0") or 0)
    if rate <= 0:
        raise AnalysisError(f"{recording.path}: no sample rate in the session metadata")
    clip = cfg.clip_ms2
    if clip <= 0:
        try:
            clip = 0.99 * float(recording.config["channels"][channels.index(channel)]["range_ms2"])
        except (KeyError, IndexError, TypeError, ValueError):
            clip = math.inf
    n_seq = int(round(cfg.sequence_s * rate))
    nperseg = int(round(rate / cfg.df_hz))
    freqs = None
    sequences: list[Sequence] = []
    for start_idx, start_t, fs, x in sequence_spans(recording, channel, n_seq):
        flags = []
        duration = len(x) / fs
        if len(x) < n_seq:
            flags.append("too_short")
        # Speed on a 10 Hz grid over the sequence: enough to see its mean, min and max.
        grid = start_t + (np.arange(0.0, duration, 0.1) * 1e9).astype(np.int64)
        v = track.at(grid) * 3.6
        if len(v) == 0 or np.isnan(v).any():
            flags.append("speed_unknown")
            vmean = vmin = vmax = None
        else:
            vmean, vmin, vmax = float(np.mean(v)), float(np.min(v)), float(np.max(v))
            if vmax - vmin > cfg.max_speed_range_kmh:
                flags.append("speed_varying")
            if vmean < cfg.standstill_kmh:
                flags.append("standstill")
        peak = float(np.max(np.abs(x))) if len(x) else 0.0
        if peak >= clip:
            flags.append("clipping")
        r = float(rms(x)) if len(x) else 0.0
        bounce = bending = None
        psd = None
        if len(x) >= nperseg:
            f, psd = welch_psd(x, fs, cfg.df_hz, cfg.psd_max_hz)
            freqs = f if freqs is None else freqs
            bounce = find_peak(f, psd, cfg.bounce_band_hz, cfg.bounce_fit_hz)
            bending = find_peak(f, psd, cfg.bending_band_hz, cfg.bending_fit_hz)
        sequences.append(Sequence(
            index=len(sequences), start_sample_index=int(start_idx), start_time_ns=int(start_t),
            start_utc=iso_utc(start_t - (mapping.offset_ns if mapping else 0)), duration_s=duration,
            speed_kmh=vmean, speed_min_kmh=vmin, speed_max_kmh=vmax, rms_ms2=r, peak_ms2=peak,
            crest_factor=peak / r if r > 0 else 0.0,
            bounce_hz=bounce.frequency_hz if bounce and not bounce.at_edge else None,
            bounce_prominence_db=bounce.prominence_db if bounce and not bounce.at_edge else None,
            bending_hz=bending.frequency_hz if bending and not bending.at_edge else None,
            bending_prominence_db=bending.prominence_db if bending and not bending.at_edge else None,
            dominant=_dominant(bounce, bending), flags=flags, psd=psd))
    if not sequences:
        raise AnalysisError(f"{recording.path}: no acceleration samples on channel {channel!r}")
    bins = speed_bins(sequences, freqs, cfg)
    return Analysis(str(recording.path), channel, rate, cfg, freqs if freqs is not None else np.zeros(0), sequences, bins,
                    mapping.offset_ns / 1e9 if mapping else None, mapping.spread_s if mapping else None, notes)


def speed_bins(sequences: list[Sequence], freqs, cfg: AnalysisConfig) -> list[SpeedBin]:
    """Statistics per speed bin over the sequences that have a PSD and, unless asked, no flag."""
    usable = [s for s in sequences if s.psd is not None and s.speed_kmh is not None
              and (cfg.include_flagged or not s.flags)]
    groups: dict[int, list[Sequence]] = {}
    for s in usable:
        groups.setdefault(int(math.floor(s.speed_kmh / cfg.bin_width_kmh)), []).append(s)
    bins = []
    for k in sorted(groups):
        seqs = groups[k]
        mean_psd = np.mean([s.psd for s in seqs], axis=0)
        bounce = find_peak(freqs, mean_psd, cfg.bounce_band_hz, cfg.bounce_fit_hz)
        bending = find_peak(freqs, mean_psd, cfg.bending_band_hz, cfg.bending_fit_hz)
        r = np.array([s.rms_ms2 for s in seqs])
        q1, med, q3 = np.percentile(r, [25, 50, 75])

        def spread(vals):
            vals = [v for v in vals if v is not None]
            return float(np.std(vals)) if len(vals) > 1 else None

        bins.append(SpeedBin(
            speed_min_kmh=k * cfg.bin_width_kmh, speed_max_kmh=(k + 1) * cfg.bin_width_kmh, sequences=len(seqs),
            rms_ms2=float(med), rms_q1_ms2=float(q1), rms_q3_ms2=float(q3),
            bounce_hz=bounce.frequency_hz if bounce and not bounce.at_edge else None,
            bending_hz=bending.frequency_hz if bending and not bending.at_edge else None,
            bounce_hz_spread=spread([s.bounce_hz for s in seqs]), bending_hz_spread=spread([s.bending_hz for s in seqs]),
            dominant=_dominant(bounce, bending), psd=mean_psd))
    return bins


def format_table(a: Analysis) -> str:
    """The readable summary printed by `carbody analyse` and `carbody demo`."""
    flagged = sum(bool(s.flags) for s in a.sequences)
    lines = [f"{a.path}: channel {a.channel}, {a.sample_rate_hz:g} S/s, {len(a.sequences)} sequences of "
             f"{a.config.sequence_s:g} s ({flagged} flagged, left out of the bins)"]
    if a.gps_offset_s is not None:
        lines.append(f"GPS UTC → host clock offset {a.gps_offset_s * 1e3:+.1f} ms (spread {a.gps_offset_spread_s * 1e3:.1f} ms)")
    lines.extend(a.notes)
    lines.append("")
    lines.append(" speed bin km/h  seq   rms m/s² (q1–q3)        bounce Hz  bending Hz  dominant")
    for b in a.bins:
        fb = f"{b.bounce_hz:9.2f}" if b.bounce_hz is not None else "        -"
        fe = f"{b.bending_hz:10.2f}" if b.bending_hz is not None else "         -"
        lines.append(f" {b.speed_min_kmh:5.0f}–{b.speed_max_kmh:<5.0f}    {b.sequences:4d}   {b.rms_ms2:.4f} "
                     f"({b.rms_q1_ms2:.4f}–{b.rms_q3_ms2:.4f})  {fb}  {fe}  {b.dominant or '-'}")
    if not a.bins:
        lines.append("  (no sequence qualifies for a speed bin)")
    counts = {f: sum(f in s.flags for s in a.sequences) for f in FLAGS}
    if any(counts.values()):
        lines.append("")
        lines.append("flagged sequences: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
    return "\n".join(lines)
