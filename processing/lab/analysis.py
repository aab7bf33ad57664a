"""Lab (stepped-sine) analysis: accelerance of the scale carbody from a lab session (the thesis,
section 8.3.2), the comparison of two sessions (without/with anti-bending bars), the lab report page.

Method (docs/lab.md):

- Per frequency and repeat (one STEP event each: its interval is the repeat), the amplitude of
  acceleration and of force **at the excitation frequency** from the spectrum: the Hann-windowed
  discrete-time Fourier transform evaluated exactly at the drive frequency, amplitude-normalised
  (2|Σ w x e^{-jωt}| / Σ w) — the thesis's "maximum spectral amplitude" of a record dominated by
  the excitation, without the scalloping of the nearest FFT bin. Accelerance = a / F.
- Accelerance mean and sample standard deviation (ddof = 1) over the repeats, per channel.
- H1 = S_Fa / S_FF and the coherence γ² at the drive frequency **only where force and
  acceleration share a sample clock** (the force on a channel of the accelerometers' task, e.g.
  an IEPE force sensor on the NI 9234); the NI 9219 and the NI 9234 cannot share a task, so with
  the thesis's bridge force cell ``coherence`` is null and the analysis uses amplitudes only.
- Resonance and peak: the parabola through the largest mean accelerance and its two neighbours
  (on the measured, possibly non-uniform, frequencies); its vertex is the resonance frequency and
  the peak accelerance.
- Damping: half-power bandwidth of the mean accelerance curve, ζ = (f₂ − f₁)/(2 f_n), f₁, f₂
  where the curve crosses peak/√2 (linear interpolation). No circle fit: it needs the phase of
  the FRF, which two unsynchronised tasks do not give.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from processing import AnalysisError
from processing.output import json_finite

log = logging.getLogger(__name__)

#: Below this force amplitude (N) a repeat has no usable excitation (drive off, cut short).
MIN_FORCE_N = 1e-3


# ---- pure maths ------------------------------------------------------------------------------

def tone_amplitude(x: np.ndarray, rate_hz: float, f_hz: float) -> complex:
    """Complex amplitude of the tone at ``f_hz`` in ``x`` (Hann window, amplitude-normalised):
    |result| is the sine's amplitude whatever the bin alignment."""
    x = np.asarray(x, float)
    n = len(x)
    if n < 4:
        raise AnalysisError(f"a repeat of {n} samples is too short for a spectrum")
    w = np.hanning(n)
    t = np.arange(n) / rate_hz
    return complex(2.0 * np.sum(w * (x - np.mean(x)) * np.exp(-2j * np.pi * f_hz * t)) / np.sum(w))


def h1_coherence(force: np.ndarray, accel: np.ndarray, rate_hz: float, f_hz: float) -> tuple[complex, float]:
    """H1 = S_Fa/S_FF and the coherence at ``f_hz`` (Welch, Hann, 4 segments, 50 % overlap) of two
    signals sampled on the same clock."""
    from scipy.signal import csd, welch

    n = min(len(force), len(accel))
    nper = max(16, n // 4)
    f, s_ff = welch(force[:n], rate_hz, nperseg=nper)
    _, s_aa = welch(accel[:n], rate_hz, nperseg=nper)
    _, s_fa = csd(force[:n], accel[:n], rate_hz, nperseg=nper)
    k = int(np.argmin(np.abs(f - f_hz)))
    coh = float(abs(s_fa[k]) ** 2 / (s_ff[k] * s_aa[k])) if s_ff[k] > 0 and s_aa[k] > 0 else float("nan")
    return complex(s_fa[k] / s_ff[k]), coh


def interpolate_peak(freqs: np.ndarray, values: np.ndarray) -> tuple[float, float]:
    """Vertex of the parabola through the largest value and its two neighbours (frequencies may be
    non-uniform). At an end of the plan, the end point itself."""
    f = np.asarray(freqs, float)
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    f, v = f[ok], v[ok]
    if len(f) == 0:
        raise AnalysisError("no accelerance points: nothing to find a peak in")
    k = int(np.argmax(v))
    if k == 0 or k == len(f) - 1:
        return float(f[k]), float(v[k])
    x, y = f[k - 1:k + 2], v[k - 1:k + 2]
    a, b, c = np.polyfit(x - x[1], y, 2)
    if a >= 0:
        return float(f[k]), float(v[k])
    dx = float(np.clip(-b / (2 * a), x[0] - x[1], x[2] - x[1]))
    return float(x[1] + dx), float(c + b * dx + a * dx * dx)


def half_power_damping(freqs: np.ndarray, values: np.ndarray, f_peak: float, a_peak: float) -> float | None:
    """ζ = (f₂ − f₁)/(2 f_n) from the crossings of a_peak/√2 on both sides of the peak (None when
    the plan does not reach the half-power level on both sides)."""
    f = np.asarray(freqs, float)
    v = np.asarray(values, float)
    level = a_peak / math.sqrt(2.0)
    k = int(np.argmin(np.abs(f - f_peak)))
    f1 = f2 = None
    for i in range(k, 0, -1):
        if v[i - 1] < level <= v[i]:
            f1 = f[i - 1] + (level - v[i - 1]) / (v[i] - v[i - 1]) * (f[i] - f[i - 1])
            break
    for i in range(k, len(f) - 1):
        if v[i + 1] < level <= v[i]:
            f2 = f[i] + (v[i] - level) / (v[i] - v[i + 1]) * (f[i + 1] - f[i])
            break
    if f1 is None or f2 is None:
        return None
    return float((f2 - f1) / (2.0 * f_peak))


# ---- reading a lab session ------------------------------------------------------------------


@dataclass
class _Channel:
    """All blocks of one channel: samples concatenated, block starts for time look-ups."""

    name: str
    rate_hz: float = 0.0
    t0: list = field(default_factory=list)  # first sample time (ns) of each block
    pos: list = field(default_factory=list)  # position of each block's first sample in `data`
    idx: list = field(default_factory=list)  # its sample index
    parts: list = field(default_factory=list)
    data: np.ndarray | None = None

    def finish(self) -> None:
        order = np.argsort(self.idx, kind="stable")
        blocks = [self.parts[i] for i in order]
        self.t0 = [self.t0[i] for i in order]
        self.idx = [self.idx[i] for i in order]
        self.pos = list(np.cumsum([0] + [len(b) for b in blocks[:-1]])) if blocks else []
        self.data = np.concatenate(blocks).astype(np.float64) if blocks else np.zeros(0)
        self.parts = []

    def window(self, t_ns: int, duration_s: float) -> np.ndarray | None:
        """Samples of [t, t + duration) or None when they are not all there (gap, cut short)."""
        if not self.t0 or self.rate_hz <= 0:
            return None
        n = int(round(duration_s * self.rate_hz))
        b = bisect.bisect_right(self.t0, t_ns) - 1
        if b < 0:
            return None
        k = int(math.ceil((t_ns - self.t0[b]) * 1e-9 * self.rate_hz - 1e-6))
        start_index = self.idx[b] + k
        start = self.pos[b] + k
        if start + n > len(self.data):
            return None
        # Contiguity: the sample index of the window's last sample must be where we expect it.
        e = bisect.bisect_right(self.pos, start + n - 1) - 1
        if self.idx[e] + (start + n - 1 - self.pos[e]) != start_index + n - 1:
            return None
        return self.data[start:start + n]


def _read_channels(rec, names_by_topic: dict[str, str]) -> dict[str, _Channel]:
    from logger import format as fmt
    from logger.reader import PartInfo, iter_part

    chans = {name: _Channel(name) for name in names_by_topic.values()}
    for p in rec.parts:
        for topic, msg in iter_part(p.path, PartInfo(p.path), topics=set(names_by_topic)):
            m = fmt.AccelBlock.FromString(msg.data)
            c = chans[names_by_topic[topic]]
            c.rate_hz = m.sample_rate_hz
            c.t0.append(m.first_sample_time_ns)
            c.idx.append(m.first_sample_index)
            c.parts.append(fmt.unpack_samples(m.samples))
    for c in chans.values():
        c.finish()
    return chans


@dataclass(frozen=True)
class LabPoint:
    frequency_hz: float
    accelerance: float
    accelerance_sd: float
    coherence: float | None
    repeats: int
    force_n: float = 0.0  # mean force amplitude
    accel_ms2: float = 0.0  # mean acceleration amplitude

    def to_json(self) -> dict:
        return {"frequency_hz": self.frequency_hz, "accelerance": self.accelerance,
                "accelerance_sd": self.accelerance_sd, "coherence": self.coherence, "repeats": self.repeats}


@dataclass(frozen=True)
class LabChannelResult:
    channel: str
    points: tuple[LabPoint, ...]
    peak_frequency_hz: float
    peak_accelerance: float
    damping_ratio: float | None

    def to_json(self) -> dict:
        return {"channel": self.channel, "points": [p.to_json() for p in self.points],
                "peak": {"frequency_hz": self.peak_frequency_hz, "accelerance": self.peak_accelerance,
                         "damping_ratio": self.damping_ratio}}


@dataclass(frozen=True)
class LabAnalysis:
    path: str
    label: str
    configuration: str  # e.g. "without bars"
    force_channel: str
    h1: bool  # force and accelerations on one clock
    response: LabChannelResult  # the mid-beam accelerometer
    others: tuple[LabChannelResult, ...]
    skipped: tuple[str, ...]  # repeats not used, and why
    recovered: bool
    bars: bool | None = None  # the bench had the anti-bending bars (recorded; None: not recorded)

    def to_json(self) -> dict:
        out = {"schema_version": LAB_SCHEMA_VERSION, **self.response.to_json()}
        out["channels"] = [c.to_json() for c in self.others]
        return out


#: Version of the ``lab analyse --json`` (and ``lab.json``) and ``lab compare`` documents (docs/cli.md).
LAB_SCHEMA_VERSION = 1


def session_bars(lab: Mapping[str, str]) -> bool | None:
    """Whether a lab session's bench had the anti-bending bars, from what the session recorded:
    the simulated bench's own configuration (``bench_bars``), else ``session.configuration``
    ("with bars" / "without bars"); None when neither says."""
    bench = lab.get("bench_bars", "")
    if bench in ("true", "false"):
        return bench == "true"
    text = " ".join(lab.get("configuration", "").lower().split())
    if text in ("without bars", "no bars", "without anti-bending bars"):
        return False
    if text in ("with bars", "with anti-bending bars"):
        return True
    return None


def is_lab_session(path: str | Path) -> bool:
    """A session recorded by ``carbody lab run``: its first part carries the lab metadata record
    (written before the first chunk, so only the part's head is read)."""
    from mcap.records import Chunk, Message, Metadata
    from mcap.stream_reader import StreamReader

    from logger import format as fmt
    from logger.reader import part_paths

    try:
        with open(part_paths(path)[0], "rb") as f:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=True).records:
                if isinstance(rec, Metadata) and rec.name == fmt.META_LAB:
                    return True
                if isinstance(rec, (Chunk, Message)):
                    return False
    except Exception:  # noqa: BLE001 - not a readable recording: not a lab session either
        return False
    return False


def analyse_lab(path: str | Path) -> LabAnalysis:
    """Accelerance per channel of a lab session (see the module docstring)."""
    from logger import RecordingError
    from logger import format as fmt
    from logger.reader import Recording

    try:
        rec = Recording(path)
    except RecordingError as exc:
        raise AnalysisError(str(exc)) from None
    lab = rec.parts[0].metadata.get(fmt.META_LAB)
    if lab is None:
        raise AnalysisError(f"{path}: not a lab session (no {fmt.META_LAB} metadata; record it with `carbody lab run`)")
    accel = [c for c in lab.get("accel_channels", "").split(",") if c]
    force = lab.get("force_channel", "")
    if not accel or not force:
        raise AnalysisError(f"{path}: the lab metadata names no accelerometer or no force channel")
    topics = {fmt.accel_topic(c): c for c in accel}
    topics[fmt.force_topic(force)] = "force:" + force
    chans = _read_channels(rec, topics)
    fch = chans["force:" + force]
    shared_clock = lab.get("force_shares_accel_clock", "false") == "true"
    steps = sorted((e for e in rec.events if e.kind == "STEP"), key=lambda e: (e.time_ns, e.repeat))
    if not steps:
        raise AnalysisError(f"{path}: no STEP events: no excitation step was recorded")
    skipped: list[str] = []
    cut = {(round(e.frequency_hz, 9), e.repeat) for e in rec.events if e.kind == "MARK" and e.tag == "step_cut"}
    per_channel: dict[str, dict[float, list[tuple[float, float, float, float | None]]]] = {c: {} for c in accel}
    for ev in steps:
        fwin = fch.window(ev.time_ns, ev.duration_s)
        label = f"{ev.frequency_hz:g} Hz repeat {ev.repeat}"
        if (round(ev.frequency_hz, 9), ev.repeat) in cut:
            skipped.append(f"{label}: cut short by a stop (the drive was ramping down)")
            continue
        if fwin is None:
            skipped.append(f"{label}: force samples incomplete")
            continue
        fa = abs(tone_amplitude(fwin, fch.rate_hz, ev.frequency_hz))
        if fa < MIN_FORCE_N:
            skipped.append(f"{label}: no excitation (force {fa:.2g} N)")
            continue
        for c in accel:
            ch = chans[c]
            awin = ch.window(ev.time_ns, ev.duration_s)
            if awin is None:
                skipped.append(f"{label}: {c} samples incomplete")
                continue
            aa = abs(tone_amplitude(awin, ch.rate_hz, ev.frequency_hz))
            coh = None
            if shared_clock and abs(ch.rate_hz - fch.rate_hz) < 1e-9:
                _, coh = h1_coherence(fwin, awin, ch.rate_hz, ev.frequency_hz)
            per_channel[c].setdefault(round(ev.frequency_hz, 9), []).append((aa / fa, fa, aa, coh))
    results = []
    for c in accel:
        pts = []
        for f in sorted(per_channel[c]):
            vals = per_channel[c][f]
            acc = np.array([v[0] for v in vals])
            cohs = [v[3] for v in vals if v[3] is not None]
            pts.append(LabPoint(f, float(acc.mean()), float(acc.std(ddof=1)) if len(acc) > 1 else 0.0,
                                float(np.mean(cohs)) if cohs else None, len(acc),
                                float(np.mean([v[1] for v in vals])), float(np.mean([v[2] for v in vals]))))
        if not pts:
            raise AnalysisError(f"{path}: no usable repeat for channel {c} ({'; '.join(skipped[:3])})")
        fr = np.array([p.frequency_hz for p in pts])
        av = np.array([p.accelerance for p in pts])
        fp, ap = interpolate_peak(fr, av)
        results.append(LabChannelResult(c, tuple(pts), fp, ap, half_power_damping(fr, av, fp, ap)))
    response = lab.get("response_channel") or accel[0]
    main = next((r for r in results if r.channel == response), results[0])
    return LabAnalysis(str(path), rec.session.get("label", ""), lab.get("configuration", ""), force, shared_clock,
                       main, tuple(r for r in results if r is not main), tuple(skipped), rec.recovered, session_bars(lab))


def compare(a: LabAnalysis, b: LabAnalysis) -> dict:
    """Frequency shift and vibration reduction rate from ``a`` (e.g. without bars) to ``b``
    (with bars), from their mid-beam peaks (the thesis, section 8.3.2: +50 %, 41 %)."""
    fa, fb = a.response.peak_frequency_hz, b.response.peak_frequency_hz
    pa, pb = a.response.peak_accelerance, b.response.peak_accelerance
    return {"schema_version": LAB_SCHEMA_VERSION,
            "frequency_shift_pct": (fb - fa) / fa * 100.0, "reduction_pct": (pa - pb) / pa * 100.0,
            "a": {"path": a.path, "configuration": a.configuration, "bars": a.bars},
            "b": {"path": b.path, "configuration": b.configuration, "bars": b.bars}}


def format_table(r: LabAnalysis) -> str:
    lines = [f"{r.path}  {r.label}  ({r.configuration or 'configuration not recorded'})",
             f"force channel {r.force_channel}; H1/coherence: "
             + ("yes (force on the accelerometers' clock)" if r.h1 else "no (force on its own module and clock)")]
    for c in (r.response, *r.others):
        lines.append(f"\n{c.channel}: peak {c.peak_frequency_hz:.3f} Hz, {c.peak_accelerance:.4g} m/(N·s²), "
                     f"damping ratio {'–' if c.damping_ratio is None else f'{c.damping_ratio:.4f}'} "
                     "(parabola through the 3 highest points; half-power bandwidth)")
        lines.append("  f (Hz)   accelerance   sd        repeats  coherence")
        for p in c.points:
            coh = "–" if p.coherence is None else f"{p.coherence:.3f}"
            lines.append(f"  {p.frequency_hz:7.3f}  {p.accelerance:10.4g}  {p.accelerance_sd:9.3g}  {p.repeats:5d}    {coh}")
    if r.skipped:
        lines.append(f"\nskipped {len(r.skipped)} repeat(s): " + "; ".join(r.skipped[:5]) + (" …" if len(r.skipped) > 5 else ""))
    if r.recovered:
        lines.append("note: at least one part was cut short and read by recovery")
    return "\n".join(lines)


def write_tables(r: LabAnalysis, out_dir: str | Path) -> list[Path]:
    """``accelerance.csv`` (every channel and point) and ``lab.json`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "accelerance.csv"
    with open(csv, "w", encoding="utf-8") as f:
        f.write("channel,frequency_hz,accelerance,accelerance_sd,coherence,repeats,force_n,accel_ms2\n")
        for c in (r.response, *r.others):
            for p in c.points:
                f.write(f"{c.channel},{p.frequency_hz:.6g},{p.accelerance:.8g},{p.accelerance_sd:.6g},"
                        f"{'' if p.coherence is None else f'{p.coherence:.6g}'},{p.repeats},{p.force_n:.6g},{p.accel_ms2:.6g}\n")
    js = out / "lab.json"
    js.write_text(json.dumps(json_finite(r.to_json()), indent=1), encoding="utf-8")
    return [csv, js]




# ---- the lab report page ----------------------------------------------------------------------

def write_lab_report(paths, out_dir, *, model: bool = True) -> Path:
    """``carbody report`` of one or two lab sessions: DIR/report.html (figure embedded, offline)
    and DIR/accelerance.png — accelerance against frequency (mean ± sd over the repeats) of the
    mid-beam accelerometer, the chapter-6 beam model's prediction beside it, peaks, damping and,
    for two sessions, the frequency shift and the reduction rate."""
    import base64
    import html
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    analyses = [analyse_lab(p) for p in paths]
    if len(analyses) > 2:
        raise AnalysisError("the lab report compares one or two sessions (without/with bars)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    colours = ("tab:blue", "tab:red")
    lo = min(p.frequency_hz for a in analyses for p in a.response.points)
    hi = max(p.frequency_hz for a in analyses for p in a.response.points)
    model_rows = []
    for a, c in zip(analyses, colours):
        f = np.array([p.frequency_hz for p in a.response.points])
        v = np.array([p.accelerance for p in a.response.points])
        sd = np.array([p.accelerance_sd for p in a.response.points])
        label = a.configuration or a.label or Path(a.path).name
        ax.errorbar(f, v, yerr=sd, fmt="o-", ms=3, color=c, capsize=2, label=f"measured, {label}")
        ax.plot([a.response.peak_frequency_hz], [a.response.peak_accelerance], "x", color=c, ms=9)
        if model:
            try:
                from processing.lab.model import bench_model, predicted_accelerance

                bars = "with" in (a.configuration or "") and "without" not in (a.configuration or "")
                fm = np.linspace(max(lo - 1, 0.5), hi + 1, 600)
                am = predicted_accelerance(bars, fm)
                ax.plot(fm, am, "--", color=c, lw=1, label=f"model ({bench_model(bars).params.name})")
                k = int(np.argmax(am))
                model_rows.append((label, float(fm[k]), float(am[k])))
            except Exception as exc:  # noqa: BLE001 - the page stands without the model
                log.warning("no model overlay: %s", exc)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("accelerance (m/(N·s²))")
    ax.set_title(f"accelerance at {analyses[0].response.channel} (mean ± sd over the repeats)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    png = out / "accelerance.png"
    fig.savefig(png, dpi=110)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    img = base64.b64encode(buf.getvalue()).decode()
    rows = "".join(
        f"<tr><td>{html.escape(a.configuration or a.label or Path(a.path).name)}</td><td>{a.response.peak_frequency_hz:.3f}</td>"
        f"<td>{a.response.peak_accelerance:.4g}</td><td>{'–' if a.response.damping_ratio is None else f'{a.response.damping_ratio:.4f}'}</td>"
        f"<td>{sum(p.repeats for p in a.response.points)}</td><td>{len(a.skipped)}</td><td>{html.escape(a.path)}</td></tr>"
        for a in analyses)
    cmp = ""
    if len(analyses) == 2:
        shift = compare(*analyses)
        cmp = (f"<p>From the first to the second session: frequency shift <b>{shift['frequency_shift_pct']:+.1f} %</b>, "
               f"vibration reduction rate <b>{shift['reduction_pct']:.1f} %</b> (the thesis, section 8.3.2: +50 %, 41 %).</p>")
    mrows = "".join(f"<tr><td>{html.escape(n)}</td><td>{f:.3f}</td><td>{v:.4g}</td></tr>" for n, f, v in model_rows)
    model_html = ("<h2>Model (chapter-6 beam model, inferred bench parameters)</h2><table><tr><th>session</th>"
                  f"<th>peak (Hz)</th><th>peak (m/(N·s²))</th></tr>{mrows}</table>") if mrows else ""
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>carbody lab report</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}td,th{{padding:.2em .6em;border-bottom:1px solid #ddd}}</style>
</head><body><h1>Stepped-sine accelerance of the scale carbody</h1>
<img alt="accelerance" src="data:image/png;base64,{img}" style="max-width:100%">
<table><tr><th>session</th><th>resonance (Hz)</th><th>peak (m/(N·s²))</th><th>damping ratio</th><th>repeats</th>
<th>skipped</th><th>path</th></tr>{rows}</table>{cmp}
{model_html}
<p>Method: amplitude of acceleration and force at the excitation frequency (Hann-windowed DFT at the drive
frequency) per repeat; accelerance = ratio, mean and sd over the repeats; resonance and peak from the parabola
through the three highest points; damping from the half-power bandwidth (no circle fit: force and acceleration
are on separate sample clocks, no phase). See docs/lab.md.</p></body></html>"""
    report = out / "report.html"
    report.write_text(page, encoding="utf-8")
    return report
