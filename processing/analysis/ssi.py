"""Covariance-driven stochastic subspace identification (SSI-cov) of the carbody's modes on the
decimated session, with lines recognised and excluded, and batch-means intervals
(docs/analysis.md, "Modes").

- SSI-cov (Peeters & De Roeck, "Reference-based stochastic subspace identification for
  output-only modal analysis", MSSP 13(6), 1999; Brincker & Ventura, *Introduction to
  Operational Modal Analysis*, Wiley 2015, ch. 9): output correlations R_k of one channel,
  the block Toeplitz matrix of R_{i..2i-1}, its SVD truncated at each model order n, the
  discrete state matrix from the shifted observability matrix, poles λ = fs·log μ,
  f = |λ|/2π, ζ = −Re λ/|λ| (as ``carbody model eigen`` names them). The model order goes well
  beyond two poles per mode so that the excitation's own colour (track spectrum, suspension,
  geometric filter of the bogies and wheelsets) is absorbed by extra poles instead of biasing
  the modes'.
- Stabilisation: a pole is stable when the next lower order has one within ``STAB_DF`` in f and
  ``STAB_DZ`` in ζ; per band, the stable poles are grouped by frequency and the group present
  at the most orders is the mode (its median f and ζ over the orders).
- Lines: a pole with ζ below ``LINE_ZETA`` (a sinusoid has no bandwidth) is a line, not a
  mode; a group whose band-passed signal has a kurtosis below ``LINE_KURTOSIS`` (a sinusoid's
  is 1.5, a Gaussian response's 3; Brincker & Ventura §10.3) is a line too, and so is one
  within ``ORDER_TOL`` of a wheel order k·V/(π·D) at the block's speed.
- Intervals (90 %): batch means. The session is cut into independent blocks (each ≥
  ``BLOCK_MIN_S``); the mode is identified per block; the estimate is the mean over the blocks
  where it was identified and the interval mean ± t₀.₉₅(B−1)·s/√B (ζ on log ζ). No model is
  assumed for the estimate's variance: it is measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Block rows of the Toeplitz matrix, in seconds of lag: at least two periods of the lowest
#: band edge (0.8 Hz) and long enough for the colour of the excitation.
LAG_S = 1.0
#: Model orders (states) scanned for the stabilisation diagram.
ORDERS = tuple(range(8, 49, 4))
#: Stability: relative change in f, and in ζ, between consecutive orders.
STAB_DF = 0.02
STAB_DZ = 0.30
#: A pole with ζ at or below this is a line (a sinusoid, zero bandwidth), never a mode.
LINE_ZETA = 0.002
#: Kurtosis of the band-passed signal below which the group is a sinusoid (1.5) rather than
#: a random response (3).
LINE_KURTOSIS = 2.2
#: A group within this relative distance of a wheel order k·V/(πD) is the order, not a mode,
#: when its ζ is at most ORDER_LINE_ZETA: a line estimated from a short noisy block keeps a
#: little bandwidth, while a carbody mode that the order crosses at one speed (the bending at
#: 8.45 Hz meets the first order of 0.92-m wheels at 88 km/h) stays broad (ζ 0.02–0.03 here).
ORDER_TOL = 0.01
ORDER_LINE_ZETA = 0.005
#: Default wheel diameter for the wheel orders: UIC coach wheel, new (920 mm; ~840 mm at the
#: wear limit) [ASSUMPTION: not in the recording; AnalysisConfig.wheel_diameter_m overrides it].
WHEEL_DIAMETER_M = 0.92
#: Default fixed lines: 16.7 Hz traction supply, 50 Hz mains and its 100 Hz rectifier harmonic
#: [ASSUMPTION: AnalysisConfig.fixed_lines_hz overrides them, e.g. for converter lines].
FIXED_LINES_HZ = (16.7, 50.0, 100.0)
#: A line is listed only when found in at least this share of the blocks.
LINE_MIN_SHARE = 0.5
#: Blocks for the batch means: each at least this long, at most MAX_BLOCKS of them.
BLOCK_MIN_S = 120.0
MAX_BLOCKS = 30
MIN_BLOCKS = 4
#: A mode must be identified in at least this share of the blocks to be identified at all.
MIN_BLOCK_SHARE = 0.5
#: In a block, the mode is the stable group nearest the session's (all blocks' correlations
#: averaged), within this relative distance.
NEAR_REL = 0.05
ZETA_MAX = 0.5
#: Batch means of ζ itself (False) or of log ζ (True: a geometric mean, low by ≈ σ²/2 of the
#: blocks' log ζ).
ZETA_LOG = False
#: The point estimate from the pooled correlations (all blocks) rather than the blocks' mean.
POINT_POOLED = True
#: Pool every block's correlations (True), or only the blocks where the mode was found alone.
POOL_ALL = True
#: Pool the blocks' correlations divided by each block's r.m.s. (weight ∝ r.m.s.) instead of as
#: they are (weight ∝ variance).
NORMALISE = False


@dataclass
class Poles:
    order: int
    f: np.ndarray
    z: np.ndarray
    w: np.ndarray  # each pole's share of the correlation sequence |c_m g_m| (modal contribution)


def correlations(y: np.ndarray, lags: int) -> np.ndarray:
    """Biased output correlations R_0..R_{lags-1} of a zero-mean record (FFT)."""
    import scipy.fft

    y = np.asarray(y, float) - float(np.mean(y))
    n = len(y)
    nfft = scipy.fft.next_fast_len(n + lags)
    Y = scipy.fft.rfft(y, nfft)
    r = scipy.fft.irfft(Y.real ** 2 + Y.imag ** 2, nfft)[:lags]
    return r / n


def ssi_cov(r: np.ndarray, fs: float, rows: int, orders=ORDERS) -> list[Poles]:
    """Poles of one channel's correlation sequence ``r`` (≥ 2·rows + 1 lags) at each order."""
    i = int(rows)
    idx = i + np.arange(i)[:, None] - np.arange(i)[None, :]  # T[a, b] = R_{i + a − b}
    T = r[idx]
    U, s, _ = np.linalg.svd(T)
    # A = pinv(O↑) O↓ with O = U_n S_n^½ is similar (S_n^½) to M_n = pinv(U↑_n) U↓_n, and
    # U↑ (U without its last row) has U↑ᵀU↑ = I − u uᵀ (u: that row): pinv(U↑_n) =
    # (I + u uᵀ/(1 − uᵀu)) U↑_nᵀ (Sherman–Morrison), so one product P = U↑ᵀU↓ serves every order.
    nmax = min(max(orders), i - 1)
    Uu, Ud = U[:-1, :nmax], U[1:, :nmax]
    P = Uu.T @ Ud
    last = U[-1, :nmax]
    top = U[0, :nmax]
    UtT = U[:, :nmax].T @ T[:, i - 1]  # T[:, i−1] = (R_1 … R_i) = O G
    out = []
    for n in orders:
        if n > nmax or s[n - 1] <= 0:
            break
        u = last[:n]
        Pn = P[:n, :n]
        M = Pn + np.outer(u, u @ Pn) / (1.0 - float(u @ u))
        mu, phi = np.linalg.eig(M)
        # modal contributions to the correlations: c_m g_m with c = U[0] Φ, g = Φ⁻¹ U_nᵀ T[:, i−1]
        cg = np.abs((top[:n] @ phi) * np.linalg.solve(phi, UtT[:n].astype(complex)))
        keep = (mu.imag > 0) & (np.abs(mu) > 0)
        lam = np.log(mu[keep]) * fs
        f = np.abs(lam) / (2 * np.pi)
        z = -lam.real / np.abs(lam)
        out.append(Poles(int(n), f, z, cg[keep]))
    return out


@dataclass
class BandPick:
    f: float | None
    z: float | None
    reason: str | None  # None when a mode was found
    line_hz: float | None = None


def pick(poles: list[Poles], band: tuple[float, float], near: float | None = None,
         ) -> tuple[float | None, float | None, int, list[float]]:
    """The mode in ``band``: the group of stable poles present at the most orders (median f, ζ,
    number of orders); also the frequencies of the line poles (ζ ≤ LINE_ZETA) seen there."""
    stable: list[tuple[float, float, float]] = []
    lines: list[float] = []
    for prev, cur in zip(poles[:-1], poles[1:]):
        for f, z, w in zip(cur.f, cur.z, cur.w):
            if not (band[0] <= f <= band[1]) or len(prev.f) == 0:
                continue
            k = int(np.argmin(np.abs(prev.f - f)))
            if abs(prev.f[k] - f) > STAB_DF * f:
                continue
            if abs(z) <= LINE_ZETA and abs(prev.z[k]) <= LINE_ZETA:  # a line: stable in f, no bandwidth
                lines.append(float(f))  # (its ζ estimate on either side of 0)
                continue
            if z <= LINE_ZETA:  # a line at one order only, or a spurious pole of negative ζ: neither
                continue        # (counting negative-ζ poles as lines turned a real bending into "line")
            if z < ZETA_MAX and abs(prev.z[k] - z) <= STAB_DZ * z:
                stable.append((float(f), float(z), float(w)))
    if not stable:
        return None, None, 0, lines
    st = np.array(sorted(stable))
    groups: list[list[int]] = [[0]]
    for k in range(1, len(st)):
        if st[k, 0] - st[groups[-1][-1], 0] <= STAB_DF * st[k, 0]:
            groups[-1].append(k)
        else:
            groups.append([k])
    # the mode: of the groups stable over at least a third of the orders, the one carrying the
    # largest share of the correlations (the excitation's and the noise's poles carry little)
    need = max(2, len(poles) // 3)
    cand = [g for g in groups if len(g) >= need] or [max(groups, key=len)]
    if near is not None:  # a block: the group nearest the session's mode, within NEAR_REL
        cand = [g for g in cand if abs(float(np.median(st[g, 0])) - near) <= NEAR_REL * near]
        if not cand:
            return None, None, 0, lines
        g = min(cand, key=lambda g: abs(float(np.median(st[g, 0])) - near))
    else:
        g = max(cand, key=lambda g: float(np.median(st[g, 2])))
    return float(np.median(st[g, 0])), float(np.median(st[g, 1])), len(g), lines


def kurtosis_at(y: np.ndarray, fs: float, f0: float, zeta: float) -> float:
    """Kurtosis of ``y`` band-passed around f0 (±max(2 ζ f0, 0.05 f0)): 1.5 for a sinusoid, 3 for
    a Gaussian random response."""
    from processing.analysis.dsp import bandpass_zero_phase

    hw = max(2.0 * zeta * f0, 0.05 * f0)
    lo, hi = max(f0 - hw, 0.05), min(f0 + hw, 0.49 * fs)
    if hi <= lo:
        return 3.0
    x = bandpass_zero_phase(y, fs, lo, hi)  # not scipy.signal: its import is 0.4 s of every analysis
    m2 = float(np.mean(x * x))
    return float(np.mean(x ** 4) / (m2 * m2)) if m2 > 0 else 3.0


def wheel_order(f: float, speed_kmh: float | None, diameter_m: float = WHEEL_DIAMETER_M) -> int | None:
    """k when f is within ORDER_TOL of the k-th wheel-rotation order k·V/(πD), else None."""
    if speed_kmh is None or not speed_kmh > 1.0:
        return None
    f1 = speed_kmh / 3.6 / (math.pi * diameter_m)
    k = int(round(f / f1))
    return k if k >= 1 and abs(f - k * f1) <= ORDER_TOL * f else None


def fixed_line(f: float, lines_hz: tuple[float, ...] = FIXED_LINES_HZ) -> bool:
    return any(abs(f - fl) <= ORDER_TOL * fl for fl in lines_hz)


@dataclass
class BlockResult:
    f: list[float | None]
    z: list[float | None]
    reasons: list[str | None]
    speed_kmh: float | None
    lines: list[tuple[float, int | None]] = field(default_factory=list)


def identify_block(y: np.ndarray | None, fs: float, bands, speed_kmh: float | None, rows: int | None = None,
                   r: np.ndarray | None = None, near: list[float | None] | None = None,
                   wheel_diameter_m: float = WHEEL_DIAMETER_M,
                   fixed_lines_hz: tuple[float, ...] = FIXED_LINES_HZ) -> BlockResult:
    """The modes in ``bands`` of one block (SSI-cov, stabilisation, lines excluded); ``r`` its
    correlations when already computed, ``near`` the session's frequency per band; wheel orders
    k·V/(π·wheel_diameter_m) and ``fixed_lines_hz`` are lines."""
    rows = rows or int(round(LAG_S * fs))
    if y is not None:
        rows = min(rows, max(len(y) // 8, 4))
    if r is None:
        assert y is not None
        r = correlations(y, 2 * rows + 1)
    fs_out: list[float | None] = []
    zs: list[float | None] = []
    reasons: list[str | None] = []
    lines: list[tuple[float, int | None]] = []
    if not np.all(np.isfinite(r)) or r[0] <= 0:
        return BlockResult([None] * len(bands), [None] * len(bands), ["no_spectrum"] * len(bands), speed_kmh)
    poles = ssi_cov(r, fs, rows)
    for bi, band in enumerate(bands):
        nf = near[bi] if near is not None else None
        if near is not None and nf is None:
            fs_out.append(None)
            zs.append(None)
            reasons.append("no_stable_pole")
            continue
        f, z, n, line_f = pick(poles, band, nf)
        for lf in line_f:
            lines.append((lf, wheel_order(lf, speed_kmh, wheel_diameter_m)))
        if f is None:
            fs_out.append(None)
            zs.append(None)
            reasons.append("line" if len(line_f) >= 2 else "no_stable_pole")
            continue
        order = wheel_order(f, speed_kmh, wheel_diameter_m)
        why = None
        if (order is not None or fixed_line(f, fixed_lines_hz)) and z <= ORDER_LINE_ZETA:
            why = "line"  # on a wheel order or fixed line and narrow: the line (a broad pole there is a mode)
        elif y is not None and kurtosis_at(y, fs, f, z) < LINE_KURTOSIS:
            why = "line"
        if why:
            lines.append((f, order))
            fs_out.append(None)
            zs.append(None)
            reasons.append(why)
            continue
        fs_out.append(f)
        zs.append(z)
        reasons.append(None)
    return BlockResult(fs_out, zs, reasons, speed_kmh, lines)


def split_blocks(runs: list[np.ndarray], fs: float, block_min_s: float = BLOCK_MIN_S,
                 max_blocks: int = MAX_BLOCKS) -> list[tuple[int, int, int]]:
    """(run, start, stop) sample ranges: each run cut into equal blocks ≥ block_min_s, the total
    at most max_blocks (longer blocks when the session is long)."""
    total = sum(len(r) for r in runs) / fs
    blk = max(block_min_s, total / max_blocks)
    out: list[tuple[int, int, int]] = []
    for j, r in enumerate(runs):
        nb = int(len(r) / fs // blk)
        if nb < 1:
            continue
        step = len(r) // nb
        out.extend((j, k * step, (k + 1) * step) for k in range(nb))
    return out


@dataclass
class SessionMode:
    frequency_hz: float | None
    damping_ratio: float | None
    frequency_ci: tuple[float, float] | None
    damping_ratio_ci: tuple[float, float] | None
    identified: bool
    reason: str | None
    blocks: int  # blocks where identified
    blocks_total: int
    #: the delete-one-block replicates (f₋ᵢ, ζ₋ᵢ) and the blocks' weights in the pooled
    #: correlations (n·r₀), for studies of the interval (not part of the output)
    replicates: tuple | None = field(default=None, repr=False, compare=False)


def batch_means(vals: list[float], log: bool) -> tuple[float, tuple[float, float] | None]:
    from processing.analysis.dsp import t_quantile

    v = np.log(vals) if log else np.asarray(vals, float)
    m = float(np.mean(v))
    b = len(v)
    if b < 2:
        return (math.exp(m) if log else m), None
    s = float(np.std(v, ddof=1))
    h = t_quantile(0.95, b - 1) * s / math.sqrt(b)
    if not (math.isfinite(h) and h > 0):
        return (math.exp(m) if log else m), None
    if log:
        return math.exp(m), (math.exp(m - h), math.exp(m + h))
    return m, (m - h, m + h)


def _pooled_jackknife(rs, ns, got: list[int], fs: float, band, rows: int, near: float | None, nt: int,
                      cache: dict | None = None) -> SessionMode:
    """The mode from the correlations of the blocks ``got`` (where it was identified) pooled, and
    its 90 % intervals by the delete-one-block jackknife (the estimate is a smooth function of
    the pooled correlations, which are means over independent blocks): var = (B−1)/B Σ(θ₋ᵢ − θ̄)²,
    Student t with B − 1 dof (Efron & Stein 1981; batch means over blocks). ``cache`` shares
    the replicates' poles between the bands (same blocks, same correlations)."""
    from processing.analysis.dsp import t_quantile

    R = np.array([rs[k] for k in got])
    w = np.array([ns[k] for k in got], float)
    tot = (R * w[:, None]).sum(axis=0)
    B = len(got)

    def poles_of(key, r):
        if cache is None or key not in cache:
            poles = ssi_cov(r, fs, rows)
            if cache is not None:
                cache[key] = poles
            return poles
        return cache[key]

    def est(key, r):
        f, z, _, _ = pick(poles_of(key, r), band, near)
        return f, z

    f0, z0 = est(("all",), tot / w.sum())
    if f0 is None or z0 is None:
        return SessionMode(None, None, None, None, False, "no_stable_pole", B, nt)

    fj, zj = [], []
    for k in range(B):
        fk, zk = est(("without", got[k]), (tot - R[k] * w[k]) / (w.sum() - w[k]))
        if fk is not None and zk is not None:
            fj.append(fk)
            zj.append(zk)
    if len(fj) < max(MIN_BLOCKS, B - 1):  # a replicate that loses the mode: the estimate is not stable
        return SessionMode(f0, z0, None, None, False, "no_interval", B, nt)
    q = t_quantile(0.95, B - 1)
    sf = math.sqrt((B - 1) / B * float(np.sum((np.array(fj) - np.mean(fj)) ** 2)) * B / len(fj))
    lz = np.log(zj)
    sz = math.sqrt((B - 1) / B * float(np.sum((lz - np.mean(lz)) ** 2)) * B / len(fj))
    if not (sf > 0 and sz > 0 and math.isfinite(sf) and math.isfinite(sz)) or q * sz > 5.0:
        return SessionMode(f0, z0, None, None, False, "no_interval", B, nt)
    rep = (np.array(fj), np.array(zj), w * R[:, 0])
    return SessionMode(f0, z0, (f0 - q * sf, f0 + q * sf), (z0 * math.exp(-q * sz), z0 * math.exp(q * sz)), True, None, B, nt,
                       rep)


def identify_session(runs: list[np.ndarray], fs: float, bands, speeds: list[list[float | None]] | None = None,
                     wheel_diameter_m: float = WHEEL_DIAMETER_M, fixed_lines_hz: tuple[float, ...] = FIXED_LINES_HZ,
                     ) -> tuple[list[SessionMode], list[dict], list[BlockResult]]:
    """Identify each band's mode on the decimated runs ``runs`` (fs S/s); ``speeds[j]`` gives
    run j's speed (km/h) per second of samples, or None. Returns the modes, the lines found
    (frequency, wheel order or None, blocks) and the per-block results."""
    nb_bands = len(bands)
    blocks = split_blocks(runs, fs)
    rows = int(round(LAG_S * fs))
    results: list[BlockResult] = []
    rs, vs, ys = [], [], []
    ns: list[int] = []
    for j, a, b in blocks:
        v = None
        if speeds is not None and j < len(speeds) and speeds[j]:
            sv = [s for s in speeds[j][int(a / fs):int(b / fs) + 1] if s is not None]
            v = float(np.mean(sv)) if sv else None
        ys.append(runs[j][a:b])
        rk = correlations(ys[-1], 2 * rows + 1)
        # weighted by the block's variance (NORMALISE off). Measured on the study's generators
        # (50 seeds each): equal weights (r/r₀) gave bending +0.046 Hz, ζ +10.7 % (the slow blocks,
        # where noise and lines dominate, get as much say); r.m.s. weights (r/√r₀) bounce
        # −0.014 Hz and intervals covering 100 %; variance weights the table in docs/analysis.md.
        # The price: where the level rises steeply with speed (∝ V^2.5) the fastest blocks carry
        # the estimate and the interval widens accordingly.
        rs.append(rk / math.sqrt(rk[0]) if NORMALISE and rk[0] > 0 else rk)
        ns.append(b - a)
        vs.append(v)
    session = None
    if rs:
        r_all = np.average(rs, axis=0, weights=ns)
        try:
            session = identify_block(None, fs, bands, None, rows, r=r_all,  # (kurtosis: per block)
                                     wheel_diameter_m=wheel_diameter_m, fixed_lines_hz=fixed_lines_hz)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            session = None
    near: list[float | None] = list(session.f) if session is not None else [None] * nb_bands
    for y, r, v in zip(ys, rs, vs):
        try:
            results.append(identify_block(y, fs, bands, v, rows, r=r, near=near, wheel_diameter_m=wheel_diameter_m,
                                          fixed_lines_hz=fixed_lines_hz))
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            results.append(BlockResult([None] * nb_bands, [None] * nb_bands, ["fit_failed"] * nb_bands, v))
    modes = []
    nt = len(results)
    cache: dict = {}
    for i in range(nb_bands):
        got = [k for k, r in enumerate(results) if r.f[i] is not None]
        if nt < MIN_BLOCKS:
            modes.append(SessionMode(None, None, None, None, False, "too_few_sequences", len(got), nt))
            continue
        if session is not None and session.f[i] is None:
            modes.append(SessionMode(None, None, None, None, False, session.reasons[i] or "no_stable_pole", 0, nt))
            continue
        if len(got) < max(MIN_BLOCKS, MIN_BLOCK_SHARE * nt):
            rsn = [r.reasons[i] for r in results if r.reasons[i]]
            reason = max(set(rsn), key=rsn.count) if rsn else "no_stable_pole"
            modes.append(SessionMode(None, None, None, None, False, reason, len(got), nt))
            continue
        # Pooled: every block (measured: pooling only the blocks where the mode was found on its
        # own selects the blocks where it looks narrowest, ζ −14 to −17 % on the generators)
        pool = list(range(nt)) if POOL_ALL else got
        modes.append(_pooled_jackknife(rs, ns, pool, fs, bands[i], rows, session.f[i] if session else None, nt,
                                       cache if POOL_ALL else None))
    lines: dict[tuple[float, int | None], int] = {}
    for br in results:
        for lf, k in br.lines:
            key = (round(lf, 1) if k is None else 0.0, k)
            lines[key] = lines.get(key, 0) + 1
    # listed only when found in at least LINE_MIN_SHARE of the blocks: a sinusoid is there all the
    # time, a noise pole that happens to be narrow in one block is not (measured on generator (c),
    # 2 h: 60 "lines" in the bands, found in 2–28 of 30 blocks, 9.1 and 11.7 Hz in more than half;
    # the generator's wheel orders move with its continuous speed)
    need = max(2, math.ceil(LINE_MIN_SHARE * len(results)))
    found = [{"frequency_hz": None if k is not None else lf, "wheel_order": k, "blocks": n}
             for (lf, k), n in sorted(lines.items(), key=lambda t: -t[1]) if n >= need]
    return modes, found, results
