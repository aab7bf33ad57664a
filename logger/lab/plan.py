"""The stepped-sine plan and the drive it generates, as pure functions of the AO sample index.

Per frequency f: a raised-cosine ramp up (``ramp_s``), the wait for the steady state (``settle``),
``repeats`` recordings of ``seconds`` each, a raised-cosine ramp down, ``gap_s`` at zero. The
drive is ``amplitude · envelope · sin(2π f (k − k₀)/rate)``; the envelope is continuous and never
above 1, so the drive never exceeds ``amplitude ≤ limit`` and is never switched as a step.
An abort ramps down from wherever the drive is (:meth:`DriveSchedule.abort_at`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import ConfigError


def parse_freqs(text: str) -> tuple[float, ...]:
    """``"5:20:0.2"`` (inclusive), ``"8.6,8.7"``, or comma-separated mixes; sorted, unique (to 1 µHz)."""
    out: list[float] = []
    try:
        for item in str(text).split(","):
            item = item.strip()
            if not item:
                continue
            if ":" in item:
                parts = [float(x) for x in item.split(":")]
                if len(parts) != 3 or not parts[2] > 0 or parts[1] < parts[0]:
                    raise ValueError
                lo, hi, step = parts
                n = int(math.floor((hi - lo) / step + 1e-9))
                out.extend(lo + i * step for i in range(n + 1))
            else:
                out.append(float(item))
    except ValueError:
        raise ConfigError(f"frequencies {text!r}: expected START:STOP:STEP or F1,F2,… in Hz") from None
    freqs = sorted({round(f, 6) for f in out})
    if not freqs or any(not (f > 0 and math.isfinite(f)) for f in freqs):
        raise ConfigError(f"frequencies {text!r}: need at least one frequency > 0 Hz")
    return tuple(freqs)


@dataclass(frozen=True)
class Step:
    """One recording: ``n`` AO samples from ``start`` at ``frequency_hz`` (repeat number ``repeat``)."""

    frequency_hz: float
    repeat: int
    start: int
    n: int


@dataclass(frozen=True)
class _Segment:
    frequency_hz: float
    start: int  # first AO sample of the ramp up
    ramp: int
    on: int  # samples at full amplitude (settle + repeats)
    end: int  # first sample after the ramp down


class DriveSchedule:
    """The whole plan on the AO sample clock (rate ``rate_hz``)."""

    def __init__(self, freqs, *, rate_hz: float, amplitude_v: float, limit_v: float, repeats: int, seconds: float,
                 ramp_s: float, settle_s: float, settle_cycles: float, gap_s: float):
        if not 0 < amplitude_v <= limit_v:
            raise ConfigError(f"drive amplitude {amplitude_v:g} V is outside (0, limit {limit_v:g} V]")
        self.rate_hz = float(rate_hz)
        self.amplitude_v = float(amplitude_v)
        self.limit_v = float(limit_v)
        self.ramp = max(2, int(round(ramp_s * rate_hz)))
        self.segments: list[_Segment] = []
        self.steps: list[Step] = []
        k = 0
        rec = int(round(seconds * rate_hz))
        gap = int(round(gap_s * rate_hz))
        for f in freqs:
            settle = int(math.ceil(max(settle_s, settle_cycles / f) * rate_hz))
            on = settle + repeats * rec
            seg = _Segment(float(f), k, self.ramp, on, k + 2 * self.ramp + on)
            self.segments.append(seg)
            for r in range(repeats):
                self.steps.append(Step(float(f), r, k + self.ramp + settle + r * rec, rec))
            k = seg.end + gap
        self.total = k
        self._abort_at: int | None = None
        self._starts = np.array([s.start for s in self.segments])

    @property
    def duration_s(self) -> float:
        return self.total / self.rate_hz

    def abort_at(self, k: int) -> int:
        """Ramp down from sample ``k`` on (idempotent: the first call wins). Returns the index from
        which the drive is zero."""
        if self._abort_at is None or k < self._abort_at:
            self._abort_at = int(k)
        return self._abort_at + self.ramp

    @property
    def aborted(self) -> bool:
        return self._abort_at is not None

    @property
    def end(self) -> int:
        """First index from which the drive stays at zero."""
        return self.total if self._abort_at is None else min(self.total, self._abort_at + self.ramp)

    def envelope(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(envelope in [0, 1], frequency in Hz) per sample index."""
        k = np.asarray(k, np.int64)
        env = np.zeros(len(k))
        freq = np.zeros(len(k))
        seg_i = np.searchsorted(self._starts, k, side="right") - 1
        for i in np.unique(seg_i[seg_i >= 0]):
            s = self.segments[int(i)]
            m = seg_i == i
            kk = k[m] - s.start
            e = np.zeros(len(kk))
            up = kk < s.ramp
            e[up] = 0.5 - 0.5 * np.cos(np.pi * kk[up] / s.ramp)
            full = (kk >= s.ramp) & (kk < s.ramp + s.on)
            e[full] = 1.0
            down = (kk >= s.ramp + s.on) & (kk < 2 * s.ramp + s.on)
            e[down] = 0.5 + 0.5 * np.cos(np.pi * (kk[down] - s.ramp - s.on) / s.ramp)
            env[m] = e
            freq[m] = s.frequency_hz
        if self._abort_at is not None:
            # From the abort on, a ramp down from the envelope the drive had at that moment.
            a = self._abort_at
            e0 = float(self.envelope_at(a))
            after = k >= a
            ka = k[after] - a
            ramp = np.where(ka < self.ramp, 0.5 + 0.5 * np.cos(np.pi * ka / self.ramp), 0.0)
            env[after] = np.minimum(env[after], e0 * ramp)
        return env, freq

    def envelope_at(self, k: int) -> float:
        saved, self._abort_at = self._abort_at, None
        try:
            return float(self.envelope(np.array([k]))[0][0])
        finally:
            self._abort_at = saved

    def samples(self, k0: int, n: int) -> np.ndarray:
        """Drive voltages of AO samples [k0, k0 + n): never above ``amplitude_v`` (≤ ``limit_v``)."""
        k = np.arange(k0, k0 + n, dtype=np.int64)
        env, freq = self.envelope(k)
        seg_i = np.searchsorted(self._starts, k, side="right") - 1
        start = np.where(seg_i >= 0, self._starts[np.clip(seg_i, 0, None)], 0)
        v = self.amplitude_v * env * np.sin(2 * np.pi * freq * (k - start) / self.rate_hz)
        return np.clip(v, -self.limit_v, self.limit_v)

    def quiet_end(self, k_min: int, k_max: int) -> int | None:
        """Where to end a write ahead of the generation: the end ``e`` in ``[k_min, k_max]`` whose
        last sample ``e − 1`` is the one nearest a zero crossing of the drive (the latest such).

        A non-regenerative generation that runs out of samples holds its last value (NI-DAQmx
        Help, "Regeneration"; error −200290): a host that stalls longer than its lead then leaves
        this value on the amplifier. Ending every write next to a zero crossing makes it
        ≤ amplitude × sin(π f / rate) (6.3 mV for 0.1 V at 20 Hz and 1 kS/s) instead of up to the
        amplitude. None when no crossing lies in the window."""
        if k_max < k_min:
            return None
        lo = max(0, k_min - 2)
        x = self.samples(lo, k_max + 1 - lo)  # x[j] is sample lo + j, up to sample k_max
        # Sample j is "quiet" when it is zero or the nearer of the two samples around a sign change
        # (before it, or after it).
        a, b, c = np.abs(x[:-2]), np.abs(x[1:-1]), np.abs(x[2:])  # samples j-1, j, j+1
        sa, sb, sc = np.sign(x[:-2]), np.sign(x[1:-1]), np.sign(x[2:])
        quiet = (b == 0) | ((sb != sc) & (b <= c)) | ((sa != sb) & (b <= a))
        # quiet[i] is about sample lo + 1 + i; the last written sample e − 1 ∈ [k_min − 1, k_max − 1]
        i0 = k_min - 2 - lo
        hits = np.nonzero(quiet[max(i0, 0):])[0]
        return None if len(hits) == 0 else int(lo + 1 + max(i0, 0) + hits[-1] + 1)
