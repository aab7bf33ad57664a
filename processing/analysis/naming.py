"""Naming the carbody's modes from their measured shape along the carbody (issue 22, item 5).

With two or more vertical channels at known positions ``x`` (m from the carbody's centre,
positive forward: ``channels[*].position_m`` of the recording's channel metadata), the shape of
a candidate mode is the first singular vector of the cross-spectral matrix at its frequency
(frequency-domain decomposition, Brincker & Ventura, *Introduction to Operational Modal
Analysis*, Wiley 2015, ch. 10): the amplitude ratio and phase between the positions. It is
compared, by the modal assurance criterion (MAC, Allemang & Brown 1982), with

- the rigid **bounce** shape: 1 at every position (in phase, equal amplitude);
- the rigid **pitch** shape: ``x`` (antiphase between the ends, 0 at the centre);
- the **first vertical bending** shape of a free–free Euler–Bernoulli beam of the carbody's
  length L (closed form, e.g. Blevins, *Formulas for Natural Frequency and Mode Shape*, table
  8-1): φ(ξ) = cosh βξ + cos βξ − σ (sinh βξ + sin βξ), ξ = x + L/2, βL = 4.7300, σ = 0.9825;
  nodes at 0.224 L from each end, so a sensor above a bogie is in antiphase with mid-carbody.

A candidate is named bounce or bending when its shape matches that shape (MAC ≥
:data:`MIN_MAC`) clearly better than the other shapes (by :data:`MAC_MARGIN`); otherwise it is
named neither (``shape_unmatched``: e.g. pitch, or a noise-dominated line). Two candidates with
the same shape (MACs within :data:`DUPLICATE_MAC_TIE`): the lowest frequency keeps the name — the
rigid bounce is the lowest symmetric mode on the suspension, the first bending the lowest
elastic one; a clearly better match wins otherwise — the others are ``shape_duplicate``. The
configured bands play no part. Where the positions cannot tell bounce from bending (one
position, or positions symmetric about the centre, where both shapes are constant), the bands
decide and the naming says so.

The carbody length L is an input (the analysis's ``carbody_length_m``, 26.4 m for the UIC-X
coaches of the thesis's vehicle); the beam is an idealisation (a real carbody's bending shape
deviates from a uniform beam's), which :data:`MIN_MAC` leaves room for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: βL of the first flexible mode of a free–free uniform beam (root of cos βL cosh βL = 1).
BETA_L = 4.730040744862704
#: A candidate takes a name when its shape's MAC with that name's shape is at least this ...
MIN_MAC = 0.8
#: ... and exceeds its MAC with every other reference shape by at least this.
MAC_MARGIN = 0.1
#: Reference shapes whose MAC exceeds this cannot be told apart at the given positions.
MAX_REFERENCE_MAC = 0.6
#: The first singular value must carry at least this share of the spectral matrix's trace at the
#: mode (one mode dominates there); below, the shape is not determined.
MIN_DOMINANCE = 0.6
#: Candidates claiming one name whose MACs differ by less than this have the same shape.
DUPLICATE_MAC_TIE = 0.05

REASONS = {
    "shape_unmatched": "the measured shape along the carbody (phase and amplitude ratio between positions) "
                       "matches neither bounce nor the free-free beam's first bending",
    "shape_duplicate": "another candidate has the same measured shape and matches it better",
    "shape_undetermined": "no single mode dominates the cross-spectral matrix at the candidate's frequency",
}


def beam_first_bending(x_m, length_m: float) -> np.ndarray:
    """The free–free Euler–Bernoulli beam's first bending shape at ``x_m`` (m from the centre),
    scaled to 1 at the centre (so negative towards the ends, beyond the nodes at ±(0.5 − 0.224) L)."""
    if not (math.isfinite(length_m) and length_m > 0):
        raise ValueError(f"carbody length must be > 0 m, got {length_m!r}")
    b = BETA_L
    sigma = (math.cosh(b) - math.cos(b)) / (math.sinh(b) - math.sin(b))

    def phi(xi):
        z = b * xi
        return np.cosh(z) + np.cos(z) - sigma * (np.sinh(z) + np.sin(z))

    xi = np.clip(np.asarray(x_m, dtype=float) / length_m + 0.5, 0.0, 1.0)
    return phi(xi) / phi(0.5)


def reference_shapes(x_m, length_m: float) -> dict[str, np.ndarray]:
    x = np.asarray(x_m, dtype=float)
    return {"bounce": np.ones_like(x), "bending": beam_first_bending(x, length_m), "pitch": x / (length_m / 2)}


def mac(u, v) -> float:
    """Modal assurance criterion |uᴴv|² / (|u|²|v|²) (1: the same shape, 0: orthogonal)."""
    u, v = np.asarray(u, complex), np.asarray(v, complex)
    d = float(np.vdot(u, u).real * np.vdot(v, v).real)
    return float(abs(np.vdot(u, v)) ** 2 / d) if d > 0 else 0.0


def measured_shape(G: np.ndarray) -> tuple[np.ndarray, float]:
    """The first singular vector of one Hermitian cross-spectral matrix (n × n), rotated so that
    its largest component is real and positive, and the share of the trace its singular value
    carries (a matrix that is not finite, e.g. a dead channel's NaN: no shape, share 0)."""
    G = np.asarray(G, complex)
    if not np.all(np.isfinite(G)):
        return np.zeros(G.shape[0], complex), 0.0
    w, V = np.linalg.eigh(G)
    u = V[:, -1]
    k = int(np.argmax(np.abs(u)))
    u = u * np.exp(-1j * np.angle(u[k]))
    tr = float(np.sum(np.maximum(w, 0.0)))
    return u, float(max(w[-1], 0.0) / tr) if tr > 0 else 0.0


@dataclass(frozen=True)
class ShapeName:
    name: str | None  # "bounce", "bending", or None (named neither)
    reason: str | None  # a key of REASONS when name is None
    mac: dict[str, float]  # MAC with each reference shape
    shape: tuple[complex, ...]  # the measured shape, per position
    dominance: float


def distinguishable(x_m, length_m: float) -> bool:
    """Whether channels at ``x_m`` can tell bounce from bending (their reference shapes differ)."""
    ref = reference_shapes(x_m, length_m)
    return len(set(np.round(np.asarray(x_m, float), 3))) >= 2 and mac(ref["bounce"], ref["bending"]) <= MAX_REFERENCE_MAC


def name_by_shape(spectral_matrices, x_m, length_m: float, frequencies_hz=None) -> list[ShapeName]:
    """Name each candidate from its cross-spectral matrix (one n × n matrix per candidate, at its
    frequency ``frequencies_hz``, polarity already applied) and the channels' positions ``x_m``. Positions that
    cannot tell bounce from bending (:func:`distinguishable`) raise ValueError: the caller names
    by the bands."""
    x = np.asarray(x_m, dtype=float)
    if not distinguishable(x, length_m):
        raise ValueError("the channel positions cannot tell bounce from bending")
    ref = reference_shapes(x, length_m)
    freqs = None if frequencies_hz is None else [float(v) for v in frequencies_hz]
    out: list[ShapeName] = []
    for G in spectral_matrices:
        u, dom = measured_shape(G)
        macs = {k: mac(u, v) for k, v in ref.items()}
        name, reason = None, "shape_unmatched"
        if dom < MIN_DOMINANCE:
            reason = "shape_undetermined"
        else:
            for cand in ("bounce", "bending"):
                others = [macs[k] for k in macs if k != cand]
                if macs[cand] >= MIN_MAC and macs[cand] >= max(others) + MAC_MARGIN:
                    name, reason = cand, None
        out.append(ShapeName(name, reason, macs, tuple(complex(c) for c in u), dom))
    for cand in ("bounce", "bending"):
        claim = [i for i, s in enumerate(out) if s.name == cand]
        if len(claim) > 1:
            top = max(out[i].mac[cand] for i in claim)
            tied = [i for i in claim if out[i].mac[cand] >= top - DUPLICATE_MAC_TIE]
            best = min(tied, key=lambda i: freqs[i]) if freqs is not None else max(tied, key=lambda i: out[i].mac[cand])
            for i in claim:
                if i != best:
                    s = out[i]
                    out[i] = ShapeName(None, "shape_duplicate", s.mac, s.shape, s.dominance)
    return out


#: A pooled candidate takes a name from the sessions' shape-named modes within this fraction of
#: their median frequency (the tracking window's cap, processing.analysis.modal.window_hz).
POOLED_NAME_TOLERANCE = 0.06


def name_pooled(frequencies_hz, session_modes) -> tuple[list[str | None], str] | None:
    """Names for the candidates of a pooled identification (several sessions' PSDs of one
    channel, where no shape can be measured) from the sessions' own shape naming:
    ``session_modes`` are the sessions' mode rows (``name``, ``frequency_hz``, ``identified``,
    ``naming``); a candidate takes the shape-named mode whose median frequency over the sessions
    is nearest, within :data:`POOLED_NAME_TOLERANCE`; two candidates on one name: the nearer keeps
    it; no match: None. Returns None when no session named its modes by shape (the bands decide)."""
    named: dict[str, list[float]] = {}
    for m in session_modes:
        if m.get("identified") and m.get("name") in ("bounce", "bending") and m.get("frequency_hz") is not None \
                and str(m.get("naming", "")).startswith("shape along the carbody"):
            named.setdefault(m["name"], []).append(float(m["frequency_hz"]))
    if not named:
        return None
    med = {k: float(np.median(v)) for k, v in named.items()}
    out: list[str | None] = []
    dist: list[float] = []
    for fr in frequencies_hz:
        if fr is None:
            out.append(None)
            dist.append(math.inf)
            continue
        k = min(med, key=lambda n: abs(med[n] - fr) / med[n])
        d = abs(med[k] - fr) / med[k]
        out.append(k if d <= POOLED_NAME_TOLERANCE else None)
        dist.append(d)
    for k in med:
        claim = [i for i, n in enumerate(out) if n == k]
        for i in sorted(claim, key=lambda i: dist[i])[1:]:
            out[i] = None
    sessions = {m.get("session_id") for m in session_modes if str(m.get("naming", "")).startswith("shape along the carbody")}
    how = (f"the sessions' shape naming ({len(sessions)} session(s) named by shape: "
           + ", ".join(f"{k} median {v:.3f} Hz" for k, v in sorted(med.items())) + f"; within {POOLED_NAME_TOLERANCE:.0%})")
    return out, how
