"""What the command-line adapters of ``processing/cli/`` share: the analysis options (``analyse``,
``report``, ``campaign``, ``replay``) and their translation into an ``AnalysisConfig``. It imports
no other CLI module, so no adapter imports another (tests/test_layout.py).
"""

from __future__ import annotations

import argparse

from processing import AnalysisError


def parse_band(text: str, name: str) -> tuple[float, float]:
    """``LO:HI`` in Hz (the spelling of every band option, as ``model rms --band``); the older
    ``LO,HI`` is accepted too."""
    try:
        lo, hi = (float(v) for v in text.replace(",", ":").split(":"))
    except ValueError:
        raise AnalysisError(f"{name} expects LOW:HIGH in Hz, got {text!r}") from None
    return lo, hi


def add_analysis_options(p) -> None:
    """Every option defaults to the analysis's own default (processing.analysis.session.AnalysisConfig,
    where the values are validated): only what the user gives is passed on. The figures in the
    help are checked against AnalysisConfig by tests/test_cli.py."""
    S = argparse.SUPPRESS
    p.add_argument("--channel", default=S, help="channel to analyse (default: the first with samples)")
    p.add_argument("--sequence", type=float, default=S, metavar="SECONDS", help="sequence length (default 20)")
    p.add_argument("--df", type=float, default=S, metavar="HZ", help="PSD resolution (default 0.1)")
    p.add_argument("--bin-width", type=float, default=S, metavar="KMH", help="speed bin width (default 10)")
    p.add_argument("--bin-edges", default=S, metavar="KMH,KMH,...", help="explicit speed bin edges instead of --bin-width")
    p.add_argument("--bounce-band", default=S, metavar="LO:HI", help="bounce peak search band, Hz (default 0.8:2.5)")
    p.add_argument("--bending-band", default=S, metavar="LO:HI", help="bending peak search band, Hz (default 6:12)")
    p.add_argument("--rms-band", default=S, metavar="LO:HI", help="band of the band-limited r.m.s., Hz (default 0.5:20)")
    p.add_argument("--max-speed-gap", type=float, default=S, metavar="SECONDS", help="longest fix gap bridged (default 3)")
    p.add_argument("--max-speed-range", type=float, default=S, metavar="KMH",
                   help="a sequence whose speed varies more is flagged speed_varying (default 10)")
    p.add_argument("--include-flagged", action="store_true", default=S, help="use flagged sequences in the bins too")
    p.add_argument("--chain-correction", action="store_true", default=S,
                   help="correct the spectra for the AC coupling and sensor roll-off (values recorded with the channel, else defaults)")
    p.add_argument("--ac-coupling-hz", type=float, default=S, metavar="HZ", help="AC-coupling corner to use (overrides the recorded value; 0: none)")
    p.add_argument("--sensor-highpass-hz", type=float, default=S, metavar="HZ", help="sensor roll-off corner to use (0: none)")
    p.add_argument("--modal-segment", type=float, default=S, metavar="SECONDS",
                   help="long segments of the session modal identification over contiguous clean sequences "
                        "(default 160; 0: the sequences' own PSDs only)")
    p.add_argument("--jobs", type=int, default=0, metavar="N", help="processes for several sessions (default: all cores)")


#: option dest -> AnalysisConfig field
_FIELDS = {"channel": "channel", "sequence": "sequence_s", "df": "df_hz", "bin_width": "bin_width_kmh",
           "bin_edges": "bin_edges_kmh", "bounce_band": "bounce_band_hz", "bending_band": "bending_band_hz",
           "rms_band": "rms_band_hz", "max_speed_gap": "max_speed_gap_s", "max_speed_range": "max_speed_range_kmh",
           "include_flagged": "include_flagged", "chain_correction": "chain_correction",
           "ac_coupling_hz": "ac_coupling_hz", "sensor_highpass_hz": "sensor_highpass_hz", "modal_segment": "modal_segment_s"}


def analysis_options(args: argparse.Namespace) -> dict:
    """The AnalysisConfig fields the user gave, parsed (the CLI adapter: text to typed values)."""
    given = {field: getattr(args, dest) for dest, field in _FIELDS.items() if hasattr(args, dest)}
    for key in ("bounce_band_hz", "bending_band_hz", "rms_band_hz"):
        if key in given:
            given[key] = parse_band(given[key], "--" + key[:-3].replace("_", "-"))
    if "bin_edges_kmh" in given:
        try:
            given["bin_edges_kmh"] = tuple(float(v) for v in given["bin_edges_kmh"].split(",") if v.strip())
        except ValueError:
            raise AnalysisError(f"--bin-edges expects KMH,KMH,..., got {given['bin_edges_kmh']!r}") from None
    return given


def analysis_config(args: argparse.Namespace):
    from processing.analysis.session import AnalysisConfig

    return AnalysisConfig(**analysis_options(args))
