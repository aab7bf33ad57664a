"""``carbody demo``: a simulated run recorded in fast mode, analysed and summarised."""

from __future__ import annotations

import time
from pathlib import Path


def register(sub, carbody_main, waveform_factory=None) -> None:
    """``carbody_main``: the dispatcher (processing.cli.main), passed in so that no CLI module imports it."""
    p = sub.add_parser("demo", help="record a simulated run (--fast), analyse it, print the summary")
    p.add_argument("--duration", type=float, default=1200.0, metavar="SECONDS", help="simulated seconds (default 1200)")
    p.add_argument("--out", metavar="SESSION_DIR", help="where to record (default recordings/demo-<time>)")
    p.add_argument("--seed", type=int, default=1)
    p.set_defaults(func=lambda a: run_demo(carbody_main, a.duration, Path(a.out) if a.out else None, a.seed))


def run_demo(main, duration_s: float, out: Path | None = None, seed: int = 1) -> int:
    """Record ``duration_s`` simulated seconds into ``out`` (default recordings/demo-<time>),
    analyse and print the per-speed-bin table. The recording is made by ``carbody record``
    itself, so the demo shows exactly what a user's command does."""
    from logger.reader import Recording

    from processing import AnalysisError
    from processing.analysis.session import AnalysisConfig, analyse, format_table

    if not 0 < duration_s < float("inf"):
        raise AnalysisError(f"demo: --duration must be a number of seconds > 0, got {duration_s:g}")
    out = out or Path("recordings") / time.strftime("demo-%Y%m%dT%H%M%S", time.localtime())
    from logger.config import load_config

    sim = load_config(None)[0].simulation
    print(f"carbody demo: recording a SIMULATED {duration_s / 60:.0f}-minute run București Nord → Constanța "
          f"(vehicle model, parameter set {sim.vehicle_params}; the data are simulated, not measured) into {out} ...", flush=True)
    t0 = time.monotonic()
    rc = main(["record", "--simulate", "--fast", "--quiet", "--duration", repr(duration_s), "--seed", str(seed),
               "--label", "carbody demo", "--out", str(out)])
    if rc != 0:
        return rc
    t1 = time.monotonic()
    print(f"recorded in {t1 - t0:.1f} s ({duration_s / max(t1 - t0, 1e-9):.0f}× real time); analysing ...", flush=True)
    result = analyse(Recording(out), AnalysisConfig())
    print(format_table(result))
    print(f"\nanalysed in {time.monotonic() - t1:.1f} s. Next: carbody info {out}; carbody analyse {out} --json")
    return 0
