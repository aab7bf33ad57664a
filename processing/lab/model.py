"""The lab bench in the chapter-6 beam model: ``carbody model accelerance`` (force input, distinct
from the track-input ``frf``) and the model overlay of the lab report page.

The scale carbody is :func:`processing.model.bars.beam_model` (a free-free Euler–Bernoulli beam
on two elastic supports, bogies imposed, with or without the non-inertia bars) built from the
simulated bench's parameters (:data:`logger.lab.bench.THESIS_BENCH`, all inferred, four of them
fitted to the thesis's 8.8 Hz / 2.119 and 13.2 Hz / 1.25 m/(N·s²)); the accelerance is
:func:`processing.model.response.accelerance` for a force at the shaker's end.

The bars: the bench's rotational stiffness k_e·e² is carried by a round steel bar pair with
rigid fastenings (K = ∞), axis ``BAR_DEPTH_M`` below the neutral axis, between the bench's bar
sections; the bar diameter follows from k_e = n·E·A/l (inferred: the thesis does not give the
scale model's bars).
"""

from __future__ import annotations

import json
import math

import numpy as np

from processing import AnalysisError

BAR_DEPTH_M = 0.05  # inferred
STEEL_E_PA = 210e9
STEEL_DENSITY = 7850.0


def bench_model(bars: bool, params=None):
    """The bench as a :class:`processing.model.matrices.VehicleModel` (chapter-6 beam model)."""
    from logger.lab.bench import THESIS_BENCH

    from processing.model.bars import BarParams, beam_model

    p = params or THESIS_BENCH
    L = p.length_m
    support_x = abs(p.support_x[1] - 0.5) * L
    # Rubber supports: Kelvin–Voigt, c from the bench's damping ratio of the bounce on them.
    support_c = p.support_zeta * math.sqrt(2 * p.support_k_n_per_m * p.mass_kg)
    bar_params = None
    if bars:
        l_bar = (p.bars_x[1] - p.bars_x[0]) * L
        k_e = p.bars_rot_stiffness_nm_per_rad / BAR_DEPTH_M ** 2  # both bars together
        area = k_e / 2 * l_bar / STEEL_E_PA
        bar_params = BarParams(k_z=1e9, K=math.inf, r_theta=0.0, l=l_bar, h=BAR_DEPTH_M,
                               d=math.sqrt(4 * area / math.pi), E=STEEL_E_PA, density=STEEL_DENSITY, zeta=0.01,
                               name="lab bench bars (inferred)")
    return beam_model(length=L, mass=p.mass_kg, EI=p.bending_ei,
                      zeta=p.bars_bending_zeta if bars else p.bending_zeta, support_k=p.support_k_n_per_m,
                      support_c=support_c, support_x=support_x, bars="non-inertia" if bars else "none",
                      bar_params=bar_params, name=f"lab bench {'with' if bars else 'without'} bars")


def predicted_accelerance(bars: bool, freqs_hz, point_x: float = 0.5, params=None) -> np.ndarray:
    """|a/F| (m/(N·s²)) at ``point_x`` (fraction of the length from the shaker's end)."""
    from logger.lab.bench import THESIS_BENCH

    from processing.model.response import accelerance

    p = params or THESIS_BENCH
    model = bench_model(bars, p)
    L = p.length_m
    a = accelerance(model, np.asarray(freqs_hz, float), (p.drive_x - 0.5) * L, ((point_x - 0.5) * L,))
    return np.abs(a[0])


def add_parser(sub) -> None:
    """``carbody model accelerance`` (registered in processing/cli/model.py)."""
    p = sub.add_parser("accelerance", help="force-input accelerance of the lab bench's scale carbody (thesis 8.3)",
                       description="Accelerance a/F of the 1:10 scale carbody (chapter-6 beam model, the simulated "
                                   "bench's inferred parameters) for a force at the shaker's end: what `carbody lab "
                                   "analyse` measures. Distinct from `model frf` (track input).")
    p.add_argument("--bars", choices=("none", "non-inertia"), default="none", help="anti-bending bars (default none)")
    p.add_argument("--freqs", default="5:20:0.05", metavar="START:STOP:STEP", help="frequencies in Hz (default 5:20:0.05)")
    p.add_argument("--point", type=float, default=0.5, metavar="X",
                   help="accelerometer position, fraction of the length from the shaker's end (default 0.5, mid-beam)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_accelerance)


def cmd_accelerance(args) -> int:
    from logger import ConfigError
    from logger.lab.plan import parse_freqs

    try:
        f = np.array(parse_freqs(args.freqs))
    except ConfigError as exc:
        raise AnalysisError(str(exc)) from None
    if not 0 <= args.point <= 1:
        raise AnalysisError(f"--point must be in [0, 1] (fraction of the length), got {args.point:g}")
    a = predicted_accelerance(args.bars != "none", f, args.point)
    k = int(np.argmax(a))
    out = {"schema_version": 1,  # the model documents' version (docs/cli.md, JSON)
           "model": bench_model(args.bars != "none").params.name, "point_x": args.point,
           "peak": {"frequency_hz": float(f[k]), "accelerance": float(a[k])},
           "points": [{"frequency_hz": float(x), "accelerance": float(y)} for x, y in zip(f, a)]}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"{out['model']}: peak {f[k]:.3f} Hz, {a[k]:.4g} m/(N·s²) at x = {args.point:g} L")
    for x, y in zip(f, a):
        print(f"  {x:8.3f}  {y:10.4g}")
    return 0
