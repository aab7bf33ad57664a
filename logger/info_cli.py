"""``carbody info``: what a part or a session folder holds."""

from __future__ import annotations

import datetime as dt
import json
import math
from typing import Any

from . import RecordingError
from . import format as fmt
from .marks import BIDI_CONTROLS, escape_text
from .reader import Recording

#: Version of the ``info --json`` shape (docs/cli.md): raised when a field changes meaning or goes.
#: 2: ``damage`` and ``integrity`` (issue 23), the chain's ``sensitivity``, ``ac_coupling_hz``,
#: ``sensor_highpass_hz`` as numbers (null: unknown), per part ``integrity`` and ``damaged_chunks``.
INFO_SCHEMA_VERSION = 2


def register(subparsers) -> None:
    p = subparsers.add_parser("info", help="what a part or session contains", description="Summarise a part or a session folder.")
    p.add_argument("path", metavar="PATH", help="a part (.mcap) or a session folder")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)


def summarise(rec: Recording) -> dict[str, Any]:
    """What `carbody info --json` prints (documented in docs/recording-format.md)."""
    channels: list[dict[str, Any]] = []
    for name in rec.channels:
        samples, first, end, rate = 0, None, None, 0.0
        for b in rec.blocks(name):
            samples += len(b.samples)
            first = b.first_sample_index if first is None else first
            end = b.first_sample_index + len(b.samples)
            rate = b.sample_rate_hz
        lost = sum(e.lost_samples for e in rec.losses())  # GAP and OVERFLOW
        channels.append({
            "name": name, "topic": fmt.accel_topic(name), "sample_rate_hz": rate, "samples": samples,
            "lost_samples": lost, "duration_s": samples / rate if rate else 0.0,
            "first_sample_index": first if first is not None else 0, "end_sample_index": end if end is not None else 0,
            "sensor": rec.channel_metadata(name).get("sensor_model", ""),
            "chain": _chain(rec, name),
        })
    closing = rec.closing
    start_ns = _start_ns(rec)
    s = rec.session
    return {
        "schema_version": INFO_SCHEMA_VERSION,
        "path": str(rec.path),
        "session_id": s.get("session_id", ""),
        "label": s.get("label", ""),
        "route": s.get("route", ""),
        "vehicle": s.get("vehicle", ""),
        "operator": s.get("operator", ""),
        # The first sample's time on the recording host's clock (an import: the data's own).
        "start_utc": _iso(start_ns, dt.timezone.utc),
        "start_local": _iso(start_ns, None),
        "software_version": s.get("software_version", ""),
        "format_version": s.get("format_version", ""),
        "duration_s": max((c["duration_s"] for c in channels), default=0.0),
        "channels": channels,
        "gps": {"fixes": len(rec.fixes), "valid_fixes": sum(f.valid for f in rec.fixes),
                "with_speed": sum(f.valid and f.speed_known for f in rec.fixes),
                "nmea_sentences": rec.message_count(fmt.TOPIC_NMEA)},
        "events": {k: sum(e.kind == k for e in rec.events) for k in sorted({e.kind for e in rec.events})},
        "recovered": rec.recovered,
        "exit_status": closing.get("exit_status") if closing else None,
        "reason": closing.get("reason") if closing else None,
        "parts": [{"path": str(p.path), "recovered": p.recovered, "closed": p.closing is not None,
                   "exit_status": (p.closing or {}).get("exit_status"), "integrity": dict(p.integrity),
                   "damaged_chunks": len(p.damage)} for p in rec.parts],
        # What damage took (docs/recording-format.md, "Damage and integrity"); integrity of the metadata.
        "damage": rec.loss.to_json(),
        "integrity": rec.loss.integrity,
    }


def _iso(ns: int | None, tz) -> str | None:
    if ns is None:
        return None
    d = dt.datetime.fromtimestamp(ns / 1e9, dt.timezone.utc)
    d = d if tz is not None else d.astimezone()
    return d.isoformat(timespec="milliseconds").replace("+00:00", "Z") if tz is not None else d.isoformat(timespec="milliseconds")


def _start_ns(rec: Recording) -> int | None:
    closing = rec.closing or {}
    for p in rec.parts:
        v = (p.closing or {}).get("first_sample_time_ns") if p is rec.parts[0] else None
        if v:
            return int(v)
    if closing.get("first_sample_time_ns"):
        return int(closing["first_sample_time_ns"])
    for name in rec.channels:
        for b in rec.blocks(name):
            return b.first_sample_time_ns
    return None


#: channel metadata key -> info key (the measurement chain, docs/recording-format.md)
_CHAIN = (("sensor_model", "sensor_model"), ("sensor_serial", "sensor_serial"), ("sensitivity", "sensitivity"),
          ("sensitivity_units", "sensitivity_units"), ("calibration_date", "calibration_date"), ("daq_module", "module"),
          ("daq_serial", "module_serial"), ("physical_channel", "physical_channel"), ("coupling", "coupling"),
          ("ac_coupling_hz", "ac_coupling_hz"), ("sensor_highpass_hz", "sensor_highpass_hz"), ("location", "location"),
          ("direction", "direction"))


#: chain keys given as numbers (null when unknown) since schema 2
_NUMERIC_CHAIN = ("sensitivity", "ac_coupling_hz", "sensor_highpass_hz")


def _number(text: str) -> float | None:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _chain(rec: Recording, name: str) -> dict[str, Any]:
    meta = rec.channel_metadata(name)
    out: dict[str, Any] = {k: meta.get(m, "") for m, k in _CHAIN}
    for k in _NUMERIC_CHAIN:
        out[k] = _number(out[k])
    # The configured range, else the one the NI source derived and recorded (0/absent: unknown).
    rng = None
    try:
        rng = float(rec.config["channels"][rec.channels.index(name)]["range_ms2"]) or None
    except (KeyError, IndexError, TypeError, ValueError):
        pass
    if rng is None:
        try:
            rng = float(meta.get("range_ms2", "")) or None
        except ValueError:
            rng = None
    out["range_ms2"] = rng
    # Format 2.0: how the samples are stored, and the codes' scaling (null: float samples).
    out["sample_encoding"] = meta.get("sample_encoding", "") or "float32"
    try:
        scaling = rec.scaling(name)
    except RecordingError:
        scaling = None
    out["scale_coefficients"] = list(scaling.coefficients) if scaling else None
    out["scale_volts_per_unit"] = scaling.volts_per_unit if scaling else None
    return out


def _escaped(v: Any) -> Any:
    """Every string of the summary with its control and bidirectional characters escaped: a
    recording may hold anything (written before the checks on input, or by another writer)."""
    if isinstance(v, str):
        return escape_text(v)
    if isinstance(v, dict):
        return {escape_text(k) if isinstance(k, str) else k: _escaped(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_escaped(x) for x in v]
    return v


def cmd_info(args) -> int:
    raw = summarise(Recording(args.path))
    if args.json:
        # JSON escapes C0 controls itself; bidirectional ones it leaves raw with ensure_ascii=False
        text = json.dumps(raw, indent=2, ensure_ascii=False)
        print("".join(f"\\u{ord(c):04x}" if c in BIDI_CONTROLS or c in "\u2028\u2029" else c for c in text))
        return 0
    info = _escaped(raw)
    print(f"{info['path']}  session {info['session_id']}  {info['label']}")
    where = "; ".join(x for x in (info["route"], info["vehicle"], info["operator"]) if x)
    if where:
        print(f"  {where}")
    print(f"  start {info['start_utc'] or 'unknown'} (local {info['start_local'] or 'unknown'}), "
          f"recorded with {info['software_version'] or 'an unknown carbody'}, format {info['format_version'] or 'unknown'}")
    print(f"  {len(info['parts'])} part(s), {info['duration_s']:.1f} s of acceleration"
          f"{'  (recovered: at least one part was cut short)' if info['recovered'] else ''}"
          f"  exit: {info['exit_status'] or 'unknown (not closed)'}")
    for c in info["channels"]:
        print(f"  {c['topic']:<24} {c['sample_rate_hz']:>8g} S/s  {c['samples']:>10} samples  {c['lost_samples']} lost  {c['sensor']}")
        k = c["chain"]
        sens = f"{k['sensitivity']:g} {k['sensitivity_units']}" if k["sensitivity"] else "sensitivity unknown"
        rng = f"±{k['range_ms2']:g} m/s²" if k["range_ms2"] else "range unknown"
        print(f"    sensor {k['sensor_model'] or 'unknown'} s/n {k['sensor_serial'] or '-'}, {sens}, calibrated {k['calibration_date'] or '-'}, "
              f"{rng}; module {k['module'] or '-'} s/n {k['module_serial'] or '-'} {k['physical_channel']}, "
              f"coupling {k['coupling'] or '-'} (corners {_g(k['ac_coupling_hz'])} / {_g(k['sensor_highpass_hz'])} Hz)")
        if k["scale_coefficients"]:
            poly = " + ".join(f"{c:.6g}" + ("" if j == 0 else "·code" if j == 1 else f"·code^{j}")
                             for j, c in enumerate(k["scale_coefficients"]) if c) or "0"
            print(f"    stored as converter codes ({k['sample_encoding']}): m/s² = ({poly} V) / {k['scale_volts_per_unit']:.6g} V/(m/s²)")
    g = info["gps"]
    print(f"  GPS: {g['fixes']} fixes, {g['valid_fixes']} valid, {g['with_speed']} with speed, {g['nmea_sentences']} NMEA lines")
    if info["events"]:
        print("  events: " + ", ".join(f"{k} {v}" for k, v in info["events"].items()))
    print(f"  metadata integrity: {_INTEGRITY[info['integrity']]}")
    for w in info["damage"]["warnings"]:
        print(f"  warning: {w}")
    return 0


_INTEGRITY = {fmt.CHECK_OK: "checked, intact", fmt.CHECK_UNCHECKED: "unchecked (written before format 1.2)",
              fmt.CHECK_MISMATCH: "MISMATCH (a record was changed since it was written; see the warnings)"}


def _g(v: float | None) -> str:
    return "-" if v is None else f"{v:g}"
