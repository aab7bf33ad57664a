"""Benchmark of the session modal identification on synthetic modal responses (prints figures;
not a test): bias, scatter and 90 %-interval coverage of f_n and ζ over seeds, at the ends of
each mode's range on a carbody, and — when pyOMA2 is installed (``pip install -e '.[oma-check]'``)
— pyOMA2's SSI-cov on the same data (median pole over orders, one channel).

Usage: python benchmarks/bench_modal.py [--minutes 20] [--seeds 20] [--ssi-seeds 5]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from processing.analysis import modal  # noqa: E402
from processing.analysis.spectra import welch_psd  # noqa: E402

CASES = ((0.05, 0.01), (0.1, 0.02), (0.2, 0.05))  # (bounce ζ at 1.75 Hz, bending ζ at 8.45 Hz)
FS = 100.0


def ours(x, segment_s):
    """As a session is identified: the 20-s sequences' PSDs find the modes, the long segments
    over the contiguous record (AnalysisConfig.modal_segment_s; 0: none) are fitted."""
    seqs = x.reshape(-1, int(20 * FS))
    f = welch_psd(seqs[0], FS, 0.1, 50)[0]
    psds = np.array([welch_psd(s, FS, 0.1, 50)[1] for s in seqs])
    t = time.perf_counter()
    spectra = [modal.long_segment_group(x, FS, segment_s, 20.0)] if segment_s > 0 else None
    modes, _, _ = modal.identify(f, psds, [(0.8, 2.5), (6.0, 12.0)], ["bounce", "bending"], 0.1, min_prominence_db=3.0,
                                 spectra=spectra)
    return modes, time.perf_counter() - t


def ssi(x, targets):
    from pyoma2.algorithms import SSI
    from pyoma2.setup import SingleSetup

    logging.getLogger("pyoma2").setLevel(logging.ERROR)
    setup = SingleSetup(x[:, None], fs=FS)
    setup.decimate_data(q=2)
    alg = SSI(name="ssi", method="cov", br=80, ordmax=40, calc_unc=False,
              hc={"xi_max": 0.5, "mpc_lim": None, "mpd_lim": None, "CoV_max": None})
    setup.add_algorithms(alg)
    t = time.perf_counter()
    setup.run_by_name("ssi")
    fn, xi = alg.result.Fn_poles, alg.result.Xi_poles
    out = []
    for f0 in targets:
        sel = np.isfinite(fn) & (np.abs(fn - f0) < 0.1 * f0) & (xi > 0)
        out.append((float(np.median(fn[sel])), float(np.median(xi[sel]))))
    return out, time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--ssi-seeds", type=int, default=5)
    ap.add_argument("--segment-s", type=float, default=160.0, help="long segments (0: the sequences' 10-s PSDs only)")
    args = ap.parse_args()
    try:
        import pyoma2  # noqa: F401
        have_ssi = True
    except ImportError:
        have_ssi = False
    print(f"bench_modal: {args.minutes:g}-min synthetic responses at {FS:g} S/s, {args.seeds} seeds, segments {args.segment_s:g} s"
          + ("" if have_ssi else " (pyOMA2 not installed: no SSI cross-check)"))
    for zb, ze in CASES:
        truth = ((1.75, zb), (8.45, ze))
        rows, srows, times, stimes = [], [], [], []
        for seed in range(args.seeds):
            x = modal.synthetic_modal_response(FS, args.minutes * 60, [(1.75, zb, 1.0), (8.45, ze, 0.5)], seed=1000 + seed,
                                               noise_rms=0.01)
            modes, t = ours(x, args.segment_s)
            times.append(t)
            rows.append([(m.frequency_hz - fn, m.damping_ratio / z - 1, m.damping_ratio_ci[0] <= z <= m.damping_ratio_ci[1],
                          m.frequency_ci[0] <= fn <= m.frequency_ci[1]) for m, (fn, z) in zip(modes, truth)])
            if have_ssi and seed < args.ssi_seeds:
                s, t = ssi(x, [1.75, 8.45])
                stimes.append(t)
                srows.append([(sf - fn, sz / z - 1) for (sf, sz), (fn, z) in zip(s, truth)])
        r = np.array(rows, dtype=float)
        for j, (name, (fn, z)) in enumerate(zip(("bounce", "bending"), truth)):
            df_, dz = r[:, j, 0], r[:, j, 1]
            line = (f"  {name:7s} f {fn:g} Hz ζ {z:<5g}: Δf mean {df_.mean():+.4f} sd {df_.std():.4f} max {np.abs(df_).max():.4f} Hz, "
                    f"within 0.02 Hz: {(np.abs(df_) <= 0.02).sum()}/{len(r)}; ζ bias {100 * dz.mean():+.1f} % sd {100 * dz.std():.1f} % "
                    f"max |err| {100 * np.abs(dz).max():.1f} %, within 10 %: {(np.abs(dz) <= 0.1).sum()}/{len(r)}; "
                    f"90 % interval covers ζ {int(r[:, j, 2].sum())}/{len(r)}, f {int(r[:, j, 3].sum())}/{len(r)}")
            if srows:
                s = np.array(srows)
                line += f" | SSI-cov ({len(s)} seeds): Δf mean {s[:, j, 0].mean():+.4f} Hz, ζ bias {100 * s[:, j, 1].mean():+.1f} % sd {100 * s[:, j, 1].std():.1f} %"
            print(line, flush=True)
        print(f"    identification {np.mean(times):.2f} s per session" + (f"; SSI-cov {np.mean(stimes):.1f} s" if stimes else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
