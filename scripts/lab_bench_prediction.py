"""The lab bench's with-bars prediction and its sensitivity to the guessed fastening (docs/lab.md).

    .venv/bin/python scripts/lab_bench_prediction.py

Prints the bench's no-bars calibration, the predicted with-bars peak (Ritz beam, 8 and 20 bending
modes; the thesis's one-mode method), the sensitivity to the fastening's K and loss factor, and
what loss factor the thesis's 1.25 m/(N·s²) would need (a diagnosis, not a parameter).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import brentq

from logger.lab import bench
from processing.lab.model import predicted_accelerance


def main() -> None:
    p = bench.THESIS_BENCH
    f0, a0 = bench.peak(p, False)
    print(f"no bars (calibrated): {f0:.3f} Hz, {a0:.4f} m/(N s^2), zeta {bench.modal_damping(p, False)[2]:.4f}")
    line = p.bar_line
    print(f"bars: span {line.l:.3f} m, depth {line.h:.3f} m, d {line.d * 1e3:.2f} mm, K {line.K:g}, "
          f"k_e {line.k_e:.4g} N/m, n k_e h^2 {line.rot_stiffness:.4g} N m/rad, line loss factor {line.eta:.4f}")
    for nb in (8, 20):
        q = dataclasses.replace(p, n_bending=nb)
        f1, a1 = bench.peak(q, True)
        print(f"with bars, Ritz {nb:2d} modes: {f1:.3f} Hz ({(f1 / f0 - 1) * 100:+.1f} %), {a1:.4f} m/(N s^2) "
              f"({(a0 - a1) / a0 * 100:+.1f} % reduction), zeta {bench.modal_damping(q, True)[2]:.4f}")
    f = np.arange(5, 20, 0.001)
    am = predicted_accelerance(True, f)
    k = int(np.argmax(am))
    print(f"with bars, one bending mode (the thesis's method): {f[k]:.3f} Hz, {am[k]:.4f} m/(N s^2)")
    print("thesis (section 8.3.2): 13.2 Hz (+50 %), 1.25 m/(N s^2) (41 % reduction)")
    print("\nsensitivity (Ritz, 8 modes): K, eta_joint -> f (Hz), peak, reduction")
    for K in (math.inf, 5.0, 2.0, 1.0):
        for eta in (0.0, 0.1, 0.3):
            q = dataclasses.replace(p, bars_K=K, bars_eta_joint=eta)
            f1, a1 = bench.peak(q, True)
            print(f"  K {K:>4g}  eta {eta:4.2f}:  {f1:6.3f}  {a1:6.4f}  {(a0 - a1) / a0 * 100:+6.1f} %")

    f1, a1 = bench.peak(p, True)
    z1 = bench.modal_damping(p, True)[2]
    print(f"\nthe thesis's 1.25 m/(N s^2) at the predicted mode shape needs a bending damping ratio of about "
          f"{z1 * a1 / 1.25:.4f} (predicted {z1:.4f}; peak height ~ 1/zeta)")
    for K in (2.0, 1.0):
        try:
            eta = brentq(lambda e, K=K: bench.peak(dataclasses.replace(p, bars_K=K, bars_eta_joint=e), True)[1] - 1.25,
                         0.0, 1.0, xtol=1e-4)
            print(f"  K = {K:g}: a fastening loss factor {eta:.2f} would give it")
        except ValueError:
            print(f"  K = {K:g}: no fastening loss factor up to 1 gives it")


if __name__ == "__main__":
    main()
