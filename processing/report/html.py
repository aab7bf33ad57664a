"""``carbody report``: one self-contained HTML page (figures embedded as base64 PNG, no
external resource: it opens offline in any browser) plus every figure as a PNG file.

Contents: the run on a map (positions, sequences coloured by r.m.s.; no map tiles, so that
the page stays offline) and as speed against time, r.m.s. against speed per session (route direction)
with the model's r.m.s. band, mean spectra per speed bin with the model's PSD band (ORE B176
low–high level track) and eigenfrequencies, peak frequency against speed, comfort against
speed, a table per bin, data quality (GPS coverage, gaps, flagged sequences), and the
measurement chain with whether its correction was applied.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import logging
from pathlib import Path

import numpy as np

from processing import AnalysisError
from processing.analysis.session import Analysis, session_modes, speed_bins

log = logging.getLogger(__name__)


def _damage_cell(loss: dict) -> str:
    """The data-quality table's "damage skipped" cell: what the reader skipped past damage
    (logger.reader.Loss), bold so that a damaged session cannot be published unnoticed."""
    if not loss.get("damaged"):
        return "none" if loss.get("integrity") != "unchecked" else "none (metadata unchecked: written before format 1.2)"
    return "<b>" + html.escape("; ".join(loss.get("warnings") or ["damaged"])) + "</b>"


def model_overlay(params: str, freqs: np.ndarray, bin_speeds_kmh, band_hz, speed_range_kmh, bars: str = "unknown") -> dict:
    """The vehicle model's predictions for the overlays: PSD at every bin's speed (low and high
    ORE B176 track), r.m.s. against speed over ``band_hz``, eigenfrequencies, PSD maxima."""
    from processing.model.matrices import VehicleModel
    from processing.model.params import load_params
    from processing.model.response import acceleration_psd, modes, response_peak_hz, rms_vs_speed

    from processing.model.bars_report import overlay_model

    model = overlay_model(params, bars) if bars == "fitted" else VehicleModel(load_params(params))
    eig = {}
    for m in modes(model, fmax_hz=30.0):
        eig.setdefault(m.name.rstrip(" 0123456789"), float(m.frequency_hz))
    f = np.linspace(0.2, max(float(freqs[-1]) if len(freqs) else 20.0, 1.0), 600)
    speeds = [v for v in bin_speeds_kmh if v > 0]
    psd_by_bin = {}
    if speeds:
        lo = acceleration_psd(model, f, np.array(speeds) / 3.6, (0.0,), track="ORE_B176_low")[:, 0, :]
        hi = acceleration_psd(model, f, np.array(speeds) / 3.6, (0.0,), track="ORE_B176_high")[:, 0, :]
        psd_by_bin = {round(v, 3): (lo[i], hi[i]) for i, v in enumerate(speeds)}
    vmin, vmax = speed_range_kmh
    v = np.linspace(max(vmin, 10.0), max(vmax, vmin + 20.0), 30)
    rl = rms_vs_speed(model, v / 3.6, (0.0,), track="ORE_B176_low", band_hz=band_hz, n_f=800)
    rh = rms_vs_speed(model, v / 3.6, (0.0,), track="ORE_B176_high", band_hz=band_hz, n_f=800)
    pv = np.linspace(max(vmin, 20.0), max(vmax, vmin + 20.0), 12)
    return {
        "params": model.params.name, "bars": model.bars, "eigen_hz": eig, "psd_f": f, "psd_by_bin": psd_by_bin,
        "rms_speed_kmh": v, "rms_low": rl.rms[:, 0], "rms_high": rh.rms[:, 0], "band_hz": band_hz,
        "bounce_peak_by_speed": [(x, response_peak_hz(model, (0.8, 2.5), x / 3.6, 0.0, df_hz=0.01)) for x in pv],
        "bending_peak_by_speed": [(x, response_peak_hz(model, (6.0, 12.0), x / 3.6, 0.0, df_hz=0.01)) for x in pv],
    }


def pooled_bins(analyses: list[Analysis], *, with_modes: bool = False):
    """(frequencies, bins, note) over the sequences of all sessions.

    Sessions whose PSD grids differ only by their sample rates' small differences (e.g.
    431.668 vs 431.678 S/s: the same Δf within a few parts per million) are pooled on a common
    grid — the first session's, cut to the shortest — with every PSD linearly interpolated onto
    it (a shift of well under 1 % of a bin). Sessions analysed with different settings
    (Δf, sequence length, bands, bins) or whose grids differ by more are refused with one line:
    their bins cannot be averaged."""
    result = _pooled(analyses)
    return result if with_modes else result[:3]


def _pooled(analyses: list[Analysis]):
    a0 = analyses[0]
    if len(analyses) == 1:
        return a0.frequencies_hz, a0.bins, "", a0.modes
    fields = ("df_hz", "sequence_s", "psd_max_hz", "bin_width_kmh", "bin_edges_kmh", "include_flagged", "chain_correction")
    for a in analyses[1:]:
        diff = [f for f in fields if getattr(a.config, f) != getattr(a0.config, f)]
        if diff:
            raise AnalysisError(f"cannot pool {a.path} with {a0.path}: analysed with different {', '.join(diff)}")
    grids = [a.frequencies_hz for a in analyses if len(a.frequencies_hz)]
    if not grids:
        return a0.frequencies_hz, a0.bins, "", a0.modes
    n = min(len(g) for g in grids)
    common = grids[0][:n]
    step = common[1] - common[0] if n > 1 else a0.config.df_hz
    worst = max(float(np.max(np.abs(g[:n] - common))) for g in grids)
    if worst > 0.05 * step:
        raise AnalysisError(f"cannot pool the sessions: their frequency grids differ by {worst:.3g} Hz "
                            f"(more than 5 % of the {step:.4g} Hz resolution); analyse them with one sample rate")
    seqs = []
    for a in analyses:
        f = a.frequencies_hz
        for s in a.sequences:
            if s.psd is not None and (len(f) != n or np.any(f[:n] != common)):
                s = dataclasses.replace(s, psd=np.interp(common, f, s.psd))
            seqs.append(s)
    note = ""
    if worst > 0:
        note = (f"sessions pooled on a common frequency grid (sample rates {', '.join(f'{a.sample_rate_hz:g}' for a in analyses)} S/s; "
                f"largest grid shift {worst:.2g} Hz, PSDs interpolated)")
    modes, _ = session_modes(seqs, common, a0.config, (a0.channel,))
    for m in modes:
        m.naming = f"configured band (sessions pooled: {len(analyses)})"
    return common, speed_bins(seqs, common, a0.config, modes), note, modes


def _fmt(v, spec=".3f") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    return format(v, spec) if isinstance(v, (int, float)) else html.escape(str(v))


def _table(header, rows) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def write_report(analyses: list[Analysis], out_dir: str | Path, *, model_params: str | None = "series_21_76",
                 failed: list[str] | None = None) -> Path:
    """Write out_dir/report.html and out_dir/fig-*.png; returns the HTML's path."""
    from processing.report import plots
    from processing.model.bars_report import bars_change_html

    if not analyses:
        raise AnalysisError("nothing to report: no recording could be analysed")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    freqs, bins, pool_note, pooled_modes = pooled_bins(analyses, with_modes=True)
    cfg = analyses[0].config
    model = None
    model_note = "no model overlay (--no-model)"
    if model_params:
        speeds = [s.speed_kmh for a in analyses for s in a.sequences if s.speed_kmh is not None]
        rng = (min(speeds), max(speeds)) if speeds else (30.0, 140.0)
        try:
            states = {a.session.get("anti_bending_bars", "unknown") for a in analyses}  # bars: all sessions fitted
            model = model_overlay(model_params, freqs, [b.speed_kmh for b in bins], cfg.rms_band_hz, rng,
                                  bars="fitted" if states == {"fitted"} else "none")
            model_note = (f"model: parameter set {model['params']}, flexible carbody, suspension A, rigid track, "
                          f"{'anti-bending bars (non-inertia, reference bar set), ' if model['bars'] != 'none' else ''}mid-carbody; "
                          "track ORE B176 low to high level (band)")
        except (AnalysisError, ValueError, OSError) as exc:
            model_note = f"no model overlay: {exc}"
            log.warning("%s", model_note)
    figures = [
        ("map", "The run on a map", plots.route_map(analyses)),
        ("run", "Speed against time", plots.speed_vs_time(analyses)),
        ("rms-vs-speed", "r.m.s. against speed", plots.rms_vs_speed(analyses, model)),
        ("spectra", "Spectra per speed bin", plots.spectra_per_bin(freqs, bins, model, cfg.df_hz) if len(freqs) else None),
        ("peaks-vs-speed", "Mode tracking against speed", plots.peak_vs_speed(analyses, bins, model, pooled_modes)),
        ("modal-spectrum", "Modal identification: spectrum and fit", plots.modal_spectrum(analyses[0])),
        ("comfort-vs-speed", "Comfort against speed", plots.comfort_vs_speed(analyses)),
    ]
    from processing.model.fit import fit_report  # a fitted set: its overlay beside the starting set's, its table (issue 14)

    fit = fit_report(model_params, freqs, [b.speed_kmh for b in bins], cfg.rms_band_hz,
                     [s.speed_kmh for a in analyses for s in a.sequences]) if len(freqs) else None
    for key, title, m in (fit or {}).get("overlays", []):
        figures.append((f"rms-vs-speed-{key}", f"r.m.s. against speed, {title}", plots.rms_vs_speed(analyses, m)))
        figures.append((f"spectra-{key}", f"Spectra per speed bin, {title}", plots.spectra_per_bin(freqs, bins, m, cfg.df_hz)))
    parts = []
    if fit:
        parts.append(f"<h2>Fitted model parameters</h2>{_table(fit['header'], fit['rows'])}<p class=\"note\">{html.escape(fit['note'])}</p>")
    for key, title, png in figures:
        if png is None:
            why = ("no position fix in the recording" if key == "map" else
                   "no modal identification (too few clean sequences)" if key == "modal-spectrum" else
                   "no spectra (sequences shorter than one PSD segment)")
            parts.append(f"<h2>{html.escape(title)}</h2><p>{why}</p>")
            continue
        (out / f"fig-{key}.png").write_bytes(png)
        b64 = base64.b64encode(png).decode("ascii")
        parts.append(f'<h2>{html.escape(title)}</h2><img alt="{html.escape(title)}" src="data:image/png;base64,{b64}">')
    def tracked(b, key):
        if getattr(b, f"{key}_identified"):
            return _fmt(getattr(b, f"{key}_hz"), ".2f")
        return f"<i>not identified: {html.escape(str(getattr(b, f'{key}_reason')))}</i>"

    def zeta(b, key):
        z, ci = getattr(b, f"{key}_damping"), getattr(b, f"{key}_damping_ci")
        return "–" if z is None else f"{z:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"

    bin_rows = [[f"{b.speed_min_kmh:g}–{b.speed_max_kmh:g}", b.sequences, b.excluded, _fmt(b.rms_ms2, ".4f"),
                 f"{_fmt(b.rms_q1_ms2, '.4f')}–{_fmt(b.rms_q3_ms2, '.4f')}", _fmt(b.rms_wb_ms2, ".4f"), tracked(b, "bounce"),
                 _fmt(b.bounce_hz_spread, ".2f"), zeta(b, "bounce"), tracked(b, "bending"), _fmt(b.bending_hz_spread, ".2f"),
                 zeta(b, "bending"), _fmt(b.bending_band_max_hz, ".2f"), _fmt(b.dominant), _fmt(b.sperling_wz, ".2f")] for b in bins]
    table = _table(["speed km/h", "seq.", "flagged left out", "r.m.s. median m/s²", "q1–q3", "Wb r.m.s.", "bounce Hz", "±",
                    "bounce ζ [90 %]", "bending Hz", "±", "bending ζ [90 %]", "bending band max Hz", "dominant", "Sperling Wz"], bin_rows)
    mode_rows = []
    for label, ms in [(html.escape(a.session.get("label") or a.session.get("session_id") or a.path), a.modes) for a in analyses] + \
            ([("<b>pooled</b>", pooled_modes)] if len(analyses) > 1 else []):
        for m in ms:
            fci = f"[{m.frequency_ci[0]:.3f}, {m.frequency_ci[1]:.3f}]" if m.frequency_ci else "–"
            zci = f"[{m.damping_ratio_ci[0]:.4f}, {m.damping_ratio_ci[1]:.4f}]" if m.damping_ratio_ci else "–"
            mode_rows.append([label, html.escape(m.name), _fmt(m.frequency_hz, ".3f"), fci, _fmt(m.damping_ratio, ".4f"), zci,
                              "identified" if m.identified else f"<i>not identified: {html.escape(str(m.reason))}</i>",
                              m.sequences, html.escape(", ".join(m.channels)), html.escape(m.naming), html.escape(m.method)])
    mode_table = _table(["session", "mode", "f_n Hz", "90 % interval", "ζ", "90 % interval", "verdict", "sequences", "channels",
                         "named by", "method"], mode_rows)
    qrows, crows, srows = [], [], []
    for a in analyses:
        q = a.quality
        name = html.escape(a.session.get("label") or a.session.get("session_id") or a.path)
        qrows.append([name, _fmt(q.get("duration_s", 0) / 60, ".1f"), q.get("sequences"), q.get("flagged_sequences"),
                      html.escape(", ".join(f"{k} {v}" for k, v in q.get("flag_counts", {}).items() if v) or "none"),
                      _fmt(100 * q.get("gps_speed_coverage", 0), ".1f") + " %", q.get("gps_fixes_with_speed"),
                      _fmt(q.get("gps_longest_fix_gap_s"), ".1f"), q.get("gaps"), q.get("lost_samples"), q.get("overflows"),
                      f"{q.get('recovered_parts')} of {q.get('parts')}", _damage_cell(q.get("loss") or {})])
        c = a.chain
        if c is not None:
            crows.append([name, html.escape(a.channel), _fmt(c.sensor_model or "not recorded"), _fmt(c.coupling or "not recorded"),
                          _fmt(c.ac_coupling_hz, "g") + f" ({html.escape(c.ac_coupling_source)})",
                          _fmt(c.sensor_highpass_hz, "g") + f" ({html.escape(c.sensor_highpass_source)})",
                          "<b>applied</b>" if c.applied else "not applied", html.escape(c.note)])
        srows.append([name, html.escape(a.path), html.escape(a.session.get("route", "")), html.escape(a.session.get("vehicle", "")),
                      _fmt(a.sample_rate_hz, "g"), html.escape(a.channel), html.escape("; ".join(a.notes) or "–")])
    trows = []
    for a in analyses:
        t = a.traceability or {}
        name = html.escape(a.session.get("label") or a.session.get("session_id") or a.path)
        for ch, chain in (t.get("chain") or {}).items():
            sens = chain.get("sensitivity", "")
            trows.append([name, _fmt(t.get("start_utc")), _fmt(f"{t.get('start_local', '')} ({t.get('timezone', '')})"),
                          _fmt((t.get("duration_s") or 0) / 60, ".1f"), html.escape(ch) + (" <b>(analysed)</b>" if ch == a.channel else ""),
                          _fmt(chain.get("sensor_model", "not recorded")), _fmt(chain.get("sensor_serial", "not recorded")),
                          _fmt(f"{sens} {chain.get('sensitivity_units', '')}" if sens else "not recorded"),
                          _fmt(chain.get("calibration_date", "not recorded")),
                          _fmt(" / ".join(v for v in (chain.get("daq_module", ""), chain.get("daq_serial", "")) if v) or "not recorded"),
                          _fmt(" / ".join(v for v in (chain.get("chassis", ""), chain.get("chassis_serial", "")) if v) or "–"),
                          _fmt(f"AC {chain.get('ac_coupling_hz', '–')} Hz, sensor {chain.get('sensor_highpass_hz', '–')} Hz"),
                          _fmt(f"x {chain.get('position_m', '?')} m, {chain.get('axis', '?')}, polarity {chain.get('polarity', '?')}"),
                          _fmt(t.get("software_version") or "not recorded"), _fmt(t.get("format_version"))])
    applied = [a.chain.applied for a in analyses if a.chain]
    chain_line = ("Measurement-chain correction <b>applied</b>" if all(applied) else
                  "Measurement-chain correction <b>not applied</b>" if not any(applied) else
                  "Measurement-chain correction applied to some sessions only")
    fails = "".join(f"<li>{html.escape(f)}</li>" for f in failed or [])
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>carbody report</title>
<style>body{{font-family:sans-serif;max-width:1250px;margin:1em auto;padding:0 1em;color:#222}}
img{{max-width:100%;display:block;margin:0.5em 0 1.5em}} table{{border-collapse:collapse;font-size:0.85em;margin-bottom:1.5em}}
td,th{{border:1px solid #bbb;padding:2px 6px;text-align:right}} th{{background:#eee}} .note{{color:#555;font-size:0.9em}}</style>
</head><body>
<h1>carbody analysis report</h1>
<p>{len(analyses)} session(s); sequences of {cfg.sequence_s:g} s, Welch PSD Hann Δf {cfg.df_hz:g} Hz, bounce band
{cfg.bounce_band_hz[0]:g}–{cfg.bounce_band_hz[1]:g} Hz, bending band {cfg.bending_band_hz[0]:g}–{cfg.bending_band_hz[1]:g} Hz;
flagged sequences {'included in' if cfg.include_flagged else 'left out of'} the bins. {chain_line}.</p>
<p class="note">{html.escape(model_note)}</p>
{f'<p class="note">{html.escape(pool_note)}</p>' if pool_note else ''}
{f'<p><b>Not analysed:</b></p><ul>{fails}</ul>' if fails else ''}
{_table(["session", "path", "route", "vehicle", "S/s", "channel", "notes"], srows)}
<h2>Modes of the carbody</h2>
<p class="note">Identified once per session from all clean sequences together (docs/analysis.md, "Modes"); each mode is then
tracked per speed bin and per sequence within a narrow window around the session frequency: a bin where it is not a real local
maximum of enough prominence says "not identified" with the reason instead of a frequency.</p>
{mode_table}
{''.join(parts)}
<h2>Per speed bin</h2>{table}
{bars_change_html(analyses, model_params, cfg.rms_band_hz)}
<h2>Data quality</h2>
{_table(["session", "minutes", "sequences", "flagged", "flags", "GPS speed coverage", "fixes with speed", "longest fix gap s",
         "gaps", "lost samples", "overflows", "recovered parts", "damage skipped"], qrows)}
<h2>Measurement chain</h2>
{_table(["session", "channel", "sensor", "coupling", "AC corner Hz (source)", "sensor corner Hz (source)", "correction", "note"], crows)}
<h2>Traceability</h2>
<p class="note">When each run started (UTC and local time) and how long it lasted, the whole measurement chain of every
channel as recorded in the session, and the software that recorded it.</p>
{_table(["session", "start UTC", "start local", "minutes", "channel", "sensor", "sensor serial", "sensitivity",
         "calibration date", "module / serial", "chassis / serial", "chain corners", "position, axis, polarity",
         "recorded by", "format"], trows)}
<p class="note">Generated by carbody; fields are described in docs/analysis.md.</p>
<script>/* self-check for headless tests: every figure embedded and decoded */
window.addEventListener("load", function () {{
  var im = Array.prototype.slice.call(document.images);
  var bad = im.filter(function (i) {{ return !i.complete || i.naturalWidth === 0 || i.src.indexOf("data:image/png;base64,") !== 0; }});
  document.body.setAttribute("data-images", bad.length ? "missing " + bad.length : "ok " + im.length);
}});</script>
</body></html>
"""
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
