"""The replay's filters (pure NumPy/SciPy, no Rerun): the decimation of the acceleration above
the full-rate limit (a linear-phase Kaiser-window FIR evaluated polyphase at every q-th sample,
its delay compensated exactly), the running 1-s r.m.s. and the PSD in dB. See docs/replay.md."""

from __future__ import annotations

import math

import numpy as np

from processing.replay.viewer import ReplayError


def decimation_factor(rate_hz: float, limit_hz: float) -> int:
    """Smallest integer q with rate/q <= limit (1: full rate); a 0.1 % tolerance keeps a
    read-back rate like 2000.0003 S/s at full rate."""
    if limit_hz <= 0:
        raise ReplayError(f"full-rate limit must be > 0 Hz, got {limit_hz:g}")
    return max(1, math.ceil(rate_hz / limit_hz / 1.001))


def anti_alias_taps(q: int, stopband_db: float = 60.0) -> np.ndarray:
    """Linear-phase low-pass for decimation by q: pass band to 0.8, stop band from 1.0 of the new
    Nyquist frequency. Length 2·m·q + 1 so that the delay (m·q samples) is a whole number of
    output samples (the polyphase outputs then fall exactly on every q-th input sample)."""
    from scipy import signal as sps  # lazily: keeps `carbody --help` fast
    nyq_new = 0.5 / q  # in cycles per input sample
    width = 0.2 * nyq_new / 0.5  # transition width as a fraction of the input Nyquist
    n, beta = sps.kaiserord(stopband_db, width)
    m = max(1, math.ceil((n - 1) / (2 * q)))
    numtaps = 2 * m * q + 1
    return sps.firwin(numtaps, 0.9 * nyq_new, window=("kaiser", beta), fs=1.0)


class FirDecimator:
    """Streaming FIR decimation over one contiguous run of samples (no gap inside).

    Outputs are centred on input sample indices that are multiples of q; near a gap or the end
    the last (N−1)/2 input samples have no full filter support and give no output.
    """

    def __init__(self, q: int, taps: np.ndarray, chunk: int = 1 << 20):
        self.q, self.h = q, np.asarray(taps, np.float64)
        self.delay = (len(self.h) - 1) // 2
        self.chunk = chunk
        self.reset()

    def reset(self) -> None:
        self._parts: list[np.ndarray] = []
        self._have = 0
        self._start: int | None = None  # absolute index of the first buffered sample
        self._next_centre = 0

    def push(self, first_index: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._start is None:
            self._start = first_index
            c = first_index + self.delay
            self._next_centre = -(-c // self.q) * self.q  # first multiple of q with full support
        self._parts.append(np.asarray(x, np.float64))
        self._have += len(x)
        if self._have >= self.chunk:
            return self._run()
        return np.zeros(0, np.int64), np.zeros(0)

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        out = self._run() if self._start is not None else (np.zeros(0, np.int64), np.zeros(0))
        self.reset()
        return out

    def _run(self) -> tuple[np.ndarray, np.ndarray]:
        from scipy import signal as sps  # lazily: keeps `carbody --help` fast
        buf = np.concatenate(self._parts) if len(self._parts) > 1 else self._parts[0]
        first = self._next_centre - self.delay - self._start  # offset of the first input needed
        seg = buf[first:] if first >= 0 else buf[:0]
        n_full = len(self.h) - 1
        k = (len(seg) - 1 - n_full) // self.q + 1 if len(seg) > n_full else 0
        if k <= 0:
            return np.zeros(0, np.int64), np.zeros(0)
        y = sps.upfirdn(self.h, seg, up=1, down=self.q)
        m0 = n_full // self.q  # first output with full overlap
        y = y[m0:m0 + k]
        centres = self._next_centre + self.q * np.arange(k, dtype=np.int64)
        self._next_centre += k * self.q
        keep_from = self._next_centre - self.delay - self._start
        rest = buf[keep_from:]
        self._start += keep_from
        self._parts, self._have = [rest], len(rest)
        return centres, y


class WindowRms:
    """r.m.s. over windows of n samples aligned on sample indices that are multiples of n.
    Blocks are buffered and reduced in batches (vectorised); only window sums are kept."""

    def __init__(self, n: int, batch: int = 1 << 20):
        self.n, self.batch = n, batch
        self._sumsq: dict[int, float] = {}
        self._count: dict[int, int] = {}
        self._idx: list[int] = []
        self._x: list[np.ndarray] = []
        self._have = 0

    def push(self, first_index: int, x: np.ndarray) -> None:
        if len(x):
            self._idx.append(first_index)  # block starts only: no per-sample index array
            self._x.append(x)
            self._have += len(x)
            if self._have >= self.batch:
                self._reduce()

    def _reduce(self) -> None:
        if not self._have:
            return
        firsts = np.array(self._idx, np.int64)
        lens = np.array([len(x) for x in self._x], np.int64)
        x = np.concatenate(self._x).astype(np.float64)
        self._idx, self._x, self._have = [], [], 0
        pos = np.concatenate([[0], np.cumsum(lens)[:-1]])  # each block's position in the batch
        # Segments: each block, cut again where a window boundary (index % n == 0) falls inside.
        cuts = [pos]
        k0 = (-firsts) % self.n
        for j in range(int(np.max(lens) // self.n) + 1):
            inside = k0 + j * self.n
            ok = (inside > 0) & (inside < lens)
            cuts.append(pos[ok] + inside[ok])
        starts = np.unique(np.concatenate(cuts))
        block = np.searchsorted(pos, starts, side="right") - 1
        windows = (firsts[block] + starts - pos[block]) // self.n
        sums = np.add.reduceat(x * x, starts)
        counts = np.diff(np.append(starts, len(x)))
        for k, sq, c in zip(windows.tolist(), sums.tolist(), counts.tolist()):
            self._sumsq[k] = self._sumsq.get(k, 0.0) + sq
            self._count[k] = self._count.get(k, 0) + c

    def result(self, min_fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """(centre sample index, r.m.s.) of the windows at least ``min_fraction`` full (a gap
        can leave a window short)."""
        self._reduce()
        keys = np.array(sorted(k for k, c in self._count.items() if c >= min_fraction * self.n), dtype=np.int64)
        if len(keys) == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        r = np.sqrt(np.array([self._sumsq[k] / self._count[k] for k in keys]))
        return keys * self.n + self.n // 2, r


def psd_db(psd: np.ndarray) -> np.ndarray:
    """PSD in dB re 1 (m/s²)²/Hz, floored so a zero bin does not give -inf."""
    return 10.0 * np.log10(np.maximum(np.asarray(psd, np.float64), 1e-20))
