"""Cramér–Rao bounds of the session modal fit's model on the synthetic cases (prints figures;
not a test): the Fisher information of the two-mode model (numerators a0, a1, a2 free, floor)
of the exact PSD of ``processing.analysis.modal.synthetic_modal_response`` over 0.5–15 Hz and T seconds
of data, T ∫ w wᵀ df with w = ∂log S/∂θ (Whittle); its inverse bounds any unbiased estimator's
variance. "a1 only" fixes a0 = a2 = 0 (a model that knows the excitation is white).

Usage: python benchmarks/modal_cramer_rao.py [T_SECONDS]
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from processing.analysis import modal  # noqa: E402

FS = 100.0


def bounds(zb: float, ze: float, t_s: float, lo: float = 0.5, hi: float = 15.0, drop: tuple[int, ...] = ()) -> list[float]:
    """(sd f bounce, sd log ζ bounce, sd f bending, sd log ζ bending)."""
    f = np.arange(lo, hi, 1e-3)
    s_true = modal.synthetic_psd(f, FS, [(1.75, zb, 1.0), (8.45, ze, 0.5)], 0.01)
    th = np.array([1.75, math.log(zb), 0, 1, 0, 8.45, math.log(ze), 0, 1, 0, 0.01 ** 2 / (FS / 2)])
    t1, _ = modal._terms(np.r_[th[:5], 0.0], f[:, None], 1, False)
    t2, _ = modal._terms(np.r_[th[5:10], 0.0], f[:, None], 1, False)
    a = np.column_stack([t1[:, 0], t2[:, 0]])
    th[3], th[8] = np.linalg.lstsq(a / s_true[:, None], (s_true - th[-1]) / s_true, rcond=None)[0]
    tot, cols = modal._terms(th, f[:, None], 2, True)
    s = tot[:, 0] + th[-1]
    w = np.column_stack([c[:, 0] for c in cols] + [np.ones(len(f))]) / s[:, None]
    keep = [k for k in range(11) if k not in drop]
    cov = np.linalg.inv(t_s * (w[:, keep].T @ w[:, keep]) * 1e-3)
    ik = {k: i for i, k in enumerate(keep)}
    return [math.sqrt(cov[ik[k], ik[k]]) for k in (0, 1, 5, 6)]


def main() -> int:
    t_s = float(sys.argv[1]) if len(sys.argv) > 1 else 1200.0
    print(f"Cramér–Rao bounds over {t_s:g} s (bounce 1.75 Hz r.m.s. 1, bending 8.45 Hz r.m.s. 0.5, floor 0.01, {FS:g} S/s)")
    for zb, ze in ((0.05, 0.01), (0.1, 0.02), (0.2, 0.05)):
        a = bounds(zb, ze, t_s)
        b = bounds(zb, ze, t_s, drop=(2, 4, 7, 9))
        print(f"  bounce ζ {zb}, bending ζ {ze}: free numerators: bounce sd f {a[0]:.4f} Hz, sd ζ {100 * a[1]:.2f} %; "
              f"bending sd f {a[2]:.4f} Hz, sd ζ {100 * a[3]:.2f} % | a1 only: {b[0]:.4f}, {100 * b[1]:.2f} %; {b[2]:.4f}, {100 * b[3]:.2f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
