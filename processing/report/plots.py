"""Figures of the analysis report (matplotlib, Agg backend; only here and in report.py).

Every function takes plain data (analyses, the model overlay) and returns PNG bytes.
"""

from __future__ import annotations

import io
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DPI = 100
COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _label(a) -> str:
    return a.session.get("label") or a.session.get("session_id") or a.path


def speed_vs_time(analyses) -> bytes:
    fig, ax = plt.subplots(figsize=(11, 3.2))
    for i, a in enumerate(analyses):
        c = COLOURS[i % len(COLOURS)]
        if a.speed_trace is not None:
            t, v = a.speed_trace
            ax.plot(t / 60, v, color=c, lw=1, label=_label(a))
        for s in a.sequences:
            if s.flags:
                ax.axvspan((s.start_time_ns - a.sequences[0].start_time_ns) / 60e9,
                           (s.start_time_ns - a.sequences[0].start_time_ns) / 60e9 + s.duration_s / 60, color="0.85", lw=0)
    ax.set_xlabel("time since the start of the recording (min)")
    ax.set_ylabel("GPS speed (km/h)")
    ax.set_title("The run: speed against time (grey: flagged sequences)")
    ax.grid(alpha=0.3)
    if any(a.speed_trace is not None for a in analyses):
        ax.legend(fontsize=8, loc="upper right")
    else:
        ax.text(0.5, 0.5, "no GPS speed in the recording", transform=ax.transAxes, ha="center")
    return _png(fig)


def route_map(analyses) -> bytes | None:
    """The run on a map (longitude/latitude, equal distances; no tiles: the report stays
    offline), every sequence a dot at its middle, coloured by its r.m.s."""
    routes = [(a, a.route) for a in analyses if a.route is not None]
    if not routes:
        return None
    fig, ax = plt.subplots(figsize=(11, 5))
    sc = None
    vmax = max([s.rms_ms2 for a, _ in routes for s in a.sequences] + [1e-9])
    for i, (a, (t, lat, lon)) in enumerate(routes):
        ax.plot(lon, lat, "-", color="0.6", lw=1)
        ax.plot(lon[:1], lat[:1], "o", color=COLOURS[i % len(COLOURS)], label=f"{_label(a)}: start")
        mids = np.array([s.start_time_ns + s.duration_s * 5e8 for s in a.sequences])
        inside = (mids >= t[0]) & (mids <= t[-1])
        if inside.any():
            la = np.interp(mids[inside], t, lat)
            lo = np.interp(mids[inside], t, lon)
            sc = ax.scatter(lo, la, c=np.array([s.rms_ms2 for s in a.sequences])[inside], s=14, cmap="viridis",
                            vmin=0, vmax=vmax, zorder=3)
    # equal distances east and north; the limits grow instead of the axes shrinking
    ax.set_aspect(1.0 / max(np.cos(np.radians(np.mean(routes[0][1][1]))), 0.1), adjustable="datalim")
    ax.set_xlabel("longitude (°)")
    ax.set_ylabel("latitude (°)")
    ax.set_title("The run on a map: sequences coloured by r.m.s.")
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="r.m.s. (m/s²)", shrink=0.8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return _png(fig)


def speed_axis(ax, speeds, what: str = "sequence") -> bool:
    """Limits of a speed axis that always make sense: a note instead of a plot when no speed is
    known, a ±10 km/h window around a single speed (every sequence at one speed, or all under
    walking pace) instead of a collapsed axis. Returns False when there is nothing to plot."""
    v = [x for x in speeds if x is not None and np.isfinite(x)]
    if not v:
        ax.text(0.5, 0.5, f"no {what} with a known speed", transform=ax.transAxes, ha="center", va="center")
        ax.set_xlim(0, 1)
        ax.set_xticks([])
        return False
    lo, hi = min(v), max(v)
    if hi - lo < 5.0:
        mid = 0.5 * (lo + hi)
        ax.set_xlim(max(0.0, mid - 10.0), max(0.0, mid - 10.0) + 20.0)
    else:
        pad = 0.04 * (hi - lo)
        ax.set_xlim(max(0.0, lo - pad), hi + pad)
    return True


def rms_vs_speed(analyses, model) -> bytes:
    """The band r.m.s. (``rms_band_ms2``, the AnalysisConfig's rms_band_hz) of every sequence
    against speed over the model's r.m.s. in the same band: like compared with like."""
    fig, ax = plt.subplots(figsize=(8, 5))
    band = analyses[0].config.rms_band_hz
    speeds = []
    for i, a in enumerate(analyses):
        c = COLOURS[i % len(COLOURS)]
        ok = [s for s in a.sequences if s.speed_kmh is not None and not s.flags and s.rms_band_ms2 is not None]
        fl = [s for s in a.sequences if s.speed_kmh is not None and s.flags and s.rms_band_ms2 is not None]
        speeds += [s.speed_kmh for s in ok + fl]
        ax.plot([s.speed_kmh for s in ok], [s.rms_band_ms2 for s in ok], "o", ms=3.5, color=c, label=f"{_label(a)} (sequences)")
        if fl:
            ax.plot([s.speed_kmh for s in fl], [s.rms_band_ms2 for s in fl], "x", ms=3.5, color=c, alpha=0.4, label="flagged")
    has = speed_axis(ax, speeds)
    if model is not None and has:
        v = model["rms_speed_kmh"]
        ax.fill_between(v, model["rms_low"], model["rms_high"], color="k", alpha=0.12,
                        label=f"model {model['params']} ({model['band_hz'][0]:g}–{model['band_hz'][1]:g} Hz), ORE B176 low–high")
        ax.plot(v, model["rms_low"], "k-", lw=0.8)
        ax.plot(v, model["rms_high"], "k--", lw=0.8)
    ax.set_xlabel("speed (km/h)")
    ax.set_ylabel(f"r.m.s. of vertical acceleration, {band[0]:g}–{band[1]:g} Hz (m/s²)")
    ax.set_title(f"r.m.s. in {band[0]:g}–{band[1]:g} Hz of every sequence against speed (measured and model, same band)")
    ax.grid(alpha=0.3)
    if has:
        ax.legend(fontsize=7)
    return _png(fig)


def spectra_per_bin(freqs, bins, model, df_hz: float) -> bytes:
    n = max(len(bins), 1)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False, sharex=True)
    for k, b in enumerate(bins):
        ax = axes[k // cols][k % cols]
        ax.semilogy(freqs, b.psd, color="C0", lw=1, label=f"measured ({b.sequences} seq.)")
        if model is not None and b.speed_kmh > 0:
            lo, hi = model["psd_by_bin"].get(round(b.speed_kmh, 3), (None, None))
            if lo is not None:
                ax.fill_between(model["psd_f"], lo, hi, color="C1", alpha=0.3, label="model, low–high track")
        if model is not None:
            for name, f0 in model["eigen_hz"].items():
                if f0 <= freqs[-1]:
                    ax.axvline(f0, color="0.4", lw=0.6, ls=":")
        for f0, c in ((b.bounce_hz, "C2"), (b.bending_hz, "C3")):
            if f0 is not None:
                ax.axvline(f0, color=c, lw=0.8)
        ax.set_title(f"{b.speed_min_kmh:g}–{b.speed_max_kmh:g} km/h: bounce "
                     f"{'-' if b.bounce_hz is None else f'{b.bounce_hz:.2f}'}, bending "
                     f"{'-' if b.bending_hz is None else f'{b.bending_hz:.2f}'} Hz", fontsize=8)
        ax.set_xlim(0, min(20.0, freqs[-1]))
        pos = b.psd[(freqs > 0.3) & (freqs < 20)]
        if len(pos) and np.max(pos) > 0:
            ax.set_ylim(max(np.min(pos[pos > 0]) / 3, np.max(pos) * 1e-5), np.max(pos) * 5)
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(fontsize=6)
    for k in range(len(bins), rows * cols):
        axes[k // cols][k % cols].axis("off")
    if not bins:
        axes[0][0].text(0.5, 0.5, "no speed bin (no sequence with a known speed and no flag)", ha="center",
                        transform=axes[0][0].transAxes)
    for ax in axes[-1]:
        ax.set_xlabel("frequency (Hz)")
    for row in axes:
        row[0].set_ylabel("PSD ((m/s²)²/Hz)")
    fig.suptitle(f"Mean PSD per speed bin (Welch, Hann, Δf {df_hz:g} Hz); dotted: model eigenfrequencies", fontsize=10)
    return _png(fig)


def peak_vs_speed(analyses, bins, model, modes=None) -> bytes:
    """Mode tracking against speed: each session mode (frequency, 90 % interval as a band), the
    frequency tracked in every bin (± spread of its sequences' tracked frequencies) and in the
    sequences (grey); bins where the mode is not identified are drawn as open markers at the
    session frequency, labelled with the reason, never at a shoulder's frequency."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    modes = modes if modes is not None else (analyses[0].modes if analyses else [])
    for a in analyses:
        ok = [s for s in a.sequences if s.speed_kmh is not None and not s.flags]
        a1.plot([s.speed_kmh for s in ok if s.bounce_hz], [s.bounce_hz for s in ok if s.bounce_hz], ".", color="0.6", ms=3)
        a2.plot([s.speed_kmh for s in ok if s.bending_hz], [s.bending_hz for s in ok if s.bending_hz], ".", color="0.6", ms=3)
    for ax in (a1, a2):
        speed_axis(ax, [b.speed_mean_kmh for b in bins] + [s.speed_kmh for a in analyses for s in a.sequences], "bin")
    for ax, key in ((a1, "bounce"), (a2, "bending")):
        mode = next((m for m in modes if m.name == key), None)
        f_mode = mode.frequency_hz if mode is not None and mode.identified else None
        if f_mode is not None:
            ax.axhline(f_mode, color="C2", lw=1.2, label=f"session mode {f_mode:.3f} Hz")
            if mode.frequency_ci:
                ax.axhspan(*mode.frequency_ci, color="C2", alpha=0.15, lw=0, label="its 90 % interval")
        pts = [(b.speed_mean_kmh, getattr(b, f"{key}_hz"), getattr(b, f"{key}_hz_spread") or 0) for b in bins if getattr(b, f"{key}_hz")]
        if pts:
            v, f, e = zip(*pts)
            ax.errorbar(v, f, yerr=e, fmt="o", color="C0", capsize=3, label="tracked in the bin (± spread of sequences)")
        missing = [b for b in bins if not getattr(b, f"{key}_identified")]
        if missing and f_mode is not None:
            ax.plot([b.speed_mean_kmh for b in missing], [f_mode] * len(missing), "o", mfc="none", color="C3", ms=8,
                    label="not identified in the bin")
            for b in missing:
                ax.annotate(str(getattr(b, f"{key}_reason") or ""), (b.speed_mean_kmh, f_mode), fontsize=6, color="C3",
                            xytext=(0, -12), textcoords="offset points", ha="center")
        if model is not None:
            f0 = model["eigen_hz"].get(f"carbody {key}")
            if f0:
                ax.axhline(f0, color="k", lw=0.8, ls="--", label=f"model eigenfrequency {f0:.2f} Hz")
            if model.get(f"{key}_peak_by_speed"):
                sv, sf = zip(*model[f"{key}_peak_by_speed"])
                ax.plot(sv, sf, "-", color="C1", lw=1, label="model PSD maximum")
        ax.set_xlabel("speed (km/h)")
        ax.set_ylabel("frequency (Hz)")
        ax.set_title(f"{key} mode tracked against speed (grey: sequences)", fontsize=10)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    return _png(fig)


def modal_spectrum(analysis) -> bytes | None:
    """The identification's own evidence: the averaged PSD of the clean sequences (or, with two
    channels, the singular values of their averaged cross-spectral matrix, as in frequency-domain
    decomposition) with the fitted modal model over the fitted bins and each mode's frequency."""
    info = analysis.modal or {}
    f = info.get("frequencies_hz")
    pooled = info.get("pooled_psd")
    if f is None or pooled is None:
        return None
    fig, ax = plt.subplots(figsize=(11, 4))
    sv = info.get("singular_values")
    if sv is not None:
        ax.semilogy(f, sv[:, 0], color="C0", lw=1, label=f"1st singular value ({', '.join(info.get('naming_channels', []))})")
        ax.semilogy(f, sv[:, 1], color="C0", lw=0.8, ls=":", label="2nd singular value")
    ax.semilogy(f, pooled, color="0.3", lw=1, label=f"mean PSD of {info.get('sequences_used', 0)} clean sequences ({analysis.channel})")
    fit = info.get("fit")
    if fit is not None and fit.model_f is not None:
        seg = f"{fit.segment_s:g}-s" if fit.segment_s else ""
        if fit.data_psd is not None:
            ax.semilogy(fit.model_f, fit.data_psd, color="C1", lw=0.6, alpha=0.8,
                        label=f"mean periodogram of the {seg} segments fitted")
        ax.semilogy(fit.model_f, fit.model_psd, ".", color="C3", ms=2,
                    label=f"fitted modal model, expected {seg} periodogram (Hann kernel included)")
    for m in analysis.modes:
        if m.identified:
            z = "" if m.damping_ratio is None else f", ζ {m.damping_ratio:.3f}"
            ax.axvline(m.frequency_hz, color="C2", lw=0.8, ls="--")
            ax.text(m.frequency_hz, ax.get_ylim()[1], f" {m.name} {m.frequency_hz:.3f} Hz{z}", fontsize=7, va="top", rotation=90)
    ax.set_xlim(0, min(20.0, float(f[-1])))
    pos = pooled[(f > 0.3) & (f < 20)]
    if len(pos) and np.max(pos) > 0:
        ax.set_ylim(max(np.min(pos[pos > 0]) / 3, np.max(pos) * 1e-5), np.max(pos) * 5)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("PSD ((m/s²)²/Hz)")
    ax.set_title(f"Modal identification: {info.get('method', '')}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _png(fig)


def comfort_vs_speed(analyses) -> bytes:
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a2b = a2.twinx()
    for i, a in enumerate(analyses):
        c = COLOURS[i % len(COLOURS)]
        ok = [s for s in a.sequences if s.speed_kmh is not None and s.cc_z_max is not None]
        a1.plot([s.speed_kmh for s in ok], [s.rms_wb_ms2 for s in ok], "o", ms=3, color=c, label=f"{_label(a)}: Wb r.m.s. (20 s)")
        a1.plot([s.speed_kmh for s in ok], [s.cc_z_max for s in ok], "^", ms=3, color=c, alpha=0.5, label="max C_Cz (5 s)")
        zs = [z for z in a.zones if z.speed_kmh is not None]
        a2.plot([z.speed_kmh for z in zs], [z.n_mvz for z in zs], "s", color=c, label=f"{_label(a)}: N_MVZ per 5-min zone")
        wz = [s for s in ok if s.sperling_wz is not None]
        a2b.plot([s.speed_kmh for s in wz], [s.sperling_wz for s in wz], ".", color="C3", ms=3, alpha=0.6)
    speed_axis(a1, [s.speed_kmh for a in analyses for s in a.sequences if s.cc_z_max is not None])
    speed_axis(a2, [z.speed_kmh for a in analyses for z in a.zones], "comfort zone")
    a2b.set_ylabel("Sperling Wz (dots)", color="C3")
    a1.set_xlabel("speed (km/h)")
    a1.set_ylabel("Wb-weighted acceleration (m/s²)")
    a1.set_title("EN 12299 vertical: Wb r.m.s., continuous comfort C_Cz")
    a2.set_xlabel("mean speed of the zone (km/h)")
    a2.set_ylabel("N_MVZ = 6·a_ZP95")
    a2.set_title("mean comfort (vertical part) and Sperling Wz")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper left")
    return _png(fig)
