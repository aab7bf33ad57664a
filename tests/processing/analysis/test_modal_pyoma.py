"""Cross-check of the session modal identification against an established operational modal
analysis implementation: pyOMA2's covariance-driven SSI (``pyoma-2``; one channel, so SSI —
its FDD needs several). Kept in the ``oma-check`` extra: skipped when pyOMA2 is not installed."""

import logging

import numpy as np
import pytest

from processing.analysis import modal
from processing.analysis.spectra import welch_psd

pyoma2 = pytest.importorskip("pyoma2")

TRUTH = ((1.75, 0.1), (8.45, 0.02))


def ssi_cov(x, fs, targets, *, br=80, ordmax=40):
    """pyOMA2 SSI-cov on one channel; per target the median pole over the model orders within
    ±10 % of it (one channel: no mode-shape criteria, MPC/MPD switched off)."""
    from pyoma2.algorithms import SSI
    from pyoma2.setup import SingleSetup

    logging.getLogger("pyoma2").setLevel(logging.ERROR)
    setup = SingleSetup(x[:, None], fs=fs)
    setup.decimate_data(q=2)  # 100 → 50 S/s: lags of br samples span 1.6 s
    ssi = SSI(name="ssi", method="cov", br=br, ordmax=ordmax, calc_unc=False,
              hc={"xi_max": 0.5, "mpc_lim": None, "mpd_lim": None, "CoV_max": None})
    setup.add_algorithms(ssi)
    setup.run_by_name("ssi")
    fn, xi = ssi.result.Fn_poles, ssi.result.Xi_poles
    out = []
    for f0 in targets:
        sel = np.isfinite(fn) & (np.abs(fn - f0) < 0.1 * f0) & (xi > 0)
        out.append((float(np.median(fn[sel])), float(np.median(xi[sel]))))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_modes_agree_with_pyoma2_ssi(seed):
    fs = 100.0
    x = modal.synthetic_modal_response(fs, 1200, [(1.75, 0.1, 1.0), (8.45, 0.02, 0.5)], seed=500 + seed, noise_rms=0.01)
    seqs = x.reshape(-1, int(20 * fs))
    f = welch_psd(seqs[0], fs, 0.1, 50)[0]
    psds = np.array([welch_psd(s, fs, 0.1, 50)[1] for s in seqs])
    ours, _, _ = modal.identify(f, psds, [(0.8, 2.5), (6.0, 12.0)], ["bounce", "bending"], 0.1, min_prominence_db=3.0,
                                spectra=[modal.long_segment_group(x, fs, 160.0, 20.0)])
    theirs = ssi_cov(x, fs, [t[0] for t in TRUTH])
    for m, (fs_ssi, z_ssi), (fn, z) in zip(ours, theirs, TRUTH):
        assert abs(m.frequency_hz - fs_ssi) < 0.04, (m.name, m.frequency_hz, fs_ssi)
        assert 0.7 < m.damping_ratio / z_ssi < 1.4, (m.name, m.damping_ratio, z_ssi)
        # both near the truth
        assert abs(z_ssi / z - 1) < 0.35 and abs(m.damping_ratio / z - 1) < 0.2  # one seed of 20 min: 4–7 % scatter
