"""The analysis written the obvious way, as the benchmark's baseline (not used by carbody).

Decode every message of every part, concatenate the whole channel into one array, then per
20-s sequence: ``scipy.signal.welch`` (Hann, Δf 0.1 Hz), r.m.s., speed by ``np.interp``
between the GPS velocity records, the bending peak. Memory grows with the recording.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from logger import format as fmt
from logger.reader import PartInfo, decode_block, decode_fix, part_paths, read_messages
from processing.analysis.spectra import find_peak


def baseline(path, rate: float, sequence_s: float = 20.0, df_hz: float = 0.1) -> list[tuple[float, float, float | None]]:
    """(r.m.s., mean speed km/h, bending Hz) per full sequence."""
    blocks, fixes = [], []
    for p in part_paths(path):
        info = PartInfo(p)  # filled with the part's metadata as it is read (written before the blocks)
        scalings = {}  # per channel: its codes' scaling in this part (format 2.0; None for float32)
        for topic, msg in read_messages(p, info):
            if topic.startswith(fmt.ACCEL_TOPIC_PREFIX):
                if topic not in scalings:
                    meta = info.metadata.get(fmt.META_CHANNEL_PREFIX + topic[len(fmt.ACCEL_TOPIC_PREFIX):], {})
                    scalings[topic] = fmt.ChannelChain.from_metadata(meta).scaling
                blocks.append(decode_block(topic, msg, scalings[topic]).samples)
            elif topic == fmt.TOPIC_VELOCITY:
                fixes.append(decode_fix(msg))
    x = np.concatenate(blocks).astype(np.float64)
    del blocks
    ft = np.array([f.gps_time_ns for f in fixes], dtype=np.float64)
    fv = np.array([f.speed_mps for f in fixes])
    n_seq = int(sequence_s * rate)
    nperseg = int(rate / df_hz)
    out = []
    for lo in range(0, len(x) - n_seq + 1, n_seq):
        seg = x[lo:lo + n_seq]
        f, p = signal.welch(seg, fs=rate, window="hann", nperseg=nperseg, noverlap=nperseg // 2)
        r = float(np.sqrt(np.mean(seg**2)))
        tt = ft[0] + (lo + np.arange(0, n_seq, int(rate / 10))) / rate * 1e9
        v = float(np.mean(np.interp(tt, ft, fv))) * 3.6
        pk = find_peak(f, p, (6.0, 12.0), 0.2)
        out.append((r, v, pk.frequency_hz if pk else None))
    return out
