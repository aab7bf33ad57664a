"""Benchmark of the per-bin damping intervals (prints figures; not a test): bins of N 20-s
sequences of a synthetic modal response (their 10-s Welch PSDs averaged), fitted as
processing.analysis.session._bin_damping does (the session model, K = N × 2.84); bias, scatter and
90 %-interval coverage of ζ over seeds, for the six cases of bench_modal.py.

Usage: python benchmarks/bench_modal_bins.py [--sequences 15] [--seeds 40]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from processing.analysis import modal  # noqa: E402
from processing.analysis.spectra import welch_psd  # noqa: E402

FS = 100.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=15)
    ap.add_argument("--seeds", type=int, default=40)
    args = ap.parse_args()
    k1 = modal.equivalent_segments([3])
    for zb, ze in ((0.05, 0.01), (0.1, 0.02), (0.2, 0.05)):
        rows = []
        for s in range(args.seeds):
            x = modal.synthetic_modal_response(FS, args.sequences * 20, [(1.75, zb, 1.0), (8.45, ze, 0.5)], seed=5000 + s,
                                               noise_rms=0.01)
            seqs = x.reshape(-1, int(20 * FS))
            f = welch_psd(seqs[0], FS, 0.1, 50)[0]
            units = np.array([welch_psd(q, FS, 0.1, 50)[1] for q in seqs])
            fit = modal.fit_modes(f, units.mean(axis=0), [(1.75, zb), (8.45, ze)], [(0.8, 2.5), (6.0, 12.0)], 0.1,
                                  k_eff=args.sequences * k1, iterations=2, units=units)
            if not fit.ok or fit.sd_log_damping is None:
                rows.append([(np.nan, np.nan, 0.0)] * 2)
                continue
            r = []
            for j, z in enumerate((zb, ze)):
                est, sz = fit.damping_ratio[j], fit.sd_log_damping[j]
                q = modal.quantile90(fit.interval_dof)
                lo, hi = est * np.exp(-q * sz), est * np.exp(q * sz)
                r.append((est / z - 1, sz, float(lo <= z <= hi)))
            rows.append(r)
        a = np.array(rows, float)
        for j, name in enumerate(("bounce", "bending")):
            ok = np.isfinite(a[:, j, 0])
            print(f"N={args.sequences} {name} ζ {(zb, ze)[j]}: fits {ok.sum()}/{args.seeds}, bias {100 * np.nanmean(a[:, j, 0]):+.1f} % "
                  f"sd {100 * np.nanstd(a[:, j, 0]):.1f} %, mean sd(log ζ) {100 * np.nanmean(a[:, j, 1]):.1f} %, "
                  f"interval covers {int(a[ok, j, 2].sum())}/{ok.sum()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
