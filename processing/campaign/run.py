"""A measurement campaign: many sessions analysed as one (``carbody campaign``; docs/analysis.md,
"Campaigns").

The sessions under the given paths are found (a session is a folder of ``part-NNNN.mcap``),
each is analysed once by :func:`processing.analysis.session.analyse` as a task on Dask distributed (a
``LocalCluster`` on the machine's cores, or an existing cluster at ``--scheduler``), and the
results are written as one Parquet dataset per table, hive-partitioned by ``session_id``:

    DIR/sequences/session_id=…/part-0.parquet   every sequence of every session
    DIR/bins/…, DIR/modes/…, DIR/comfort_zones/…
    DIR/sessions.parquet                        one row per session (date, direction, km, …)
    DIR/compare_bins.parquet                    per speed bin (and direction) across sessions
    DIR/compare_km.parquet                      per km of the route (and direction) across sessions
    DIR/mode_drift.parquet                      each session's modes against its date
    DIR/campaign.json                           the summary (fields: docs/analysis.md)

Each dataset folder reads as one table: ``pyarrow.parquet.read_table(DIR/"sequences")``,
``pandas.read_parquet(DIR/"sequences")``, ``polars.read_parquet(DIR/"sequences/**/*.parquet",
hive_partitioning=True)``.

Cache: a session's result is kept in ``DIR/.cache/KEY.json`` where KEY hashes the session's
*content* (BLAKE2b of every part's bytes, so a copy or a moved folder is the same session and a
re-written part is not; the hash itself is remembered per (path, size, mtime) so a re-run does not
read the bytes again), the analysis configuration, the carbody version and the recording-format
version: adding a session analyses only the new one; an upgrade or another option re-analyses, and
switching back finds the old entries (kept by their full key, the least recently used dropped
beyond ``CampaignOptions.cache_max_bytes``).

What a session's files lack (a part cut short or not closed, a part missing) is decided in one
place, :func:`recording_damage`, and flagged in ``campaign.json``.

Direction of travel: the GPS positions are projected on the route (by default CFR line 800,
București Nord – Constanța, :data:`gps.route.BUCHAREST_CONSTANTA`); km from the first station
growing is ``outbound``, shrinking ``return``; ``unknown`` when the train moved less than
:data:`MIN_TRAVEL_KM` or without positions, ``off_route`` when the track is more than
``max_offset_km`` from the route.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from logger import LoggerError
from logger import format as fmt

from processing import ProcessingError
from processing.output import json_finite
from processing.analysis.session import AnalysisConfig

log = logging.getLogger(__name__)

#: Version of ``campaign.json`` and of the tables' columns: raised when a field changes meaning or goes.
SCHEMA_VERSION = 2
#: Version of the cached per-session result (part of the cache key).
CACHE_VERSION = 2
TABLES = ("sequences", "bins", "modes", "comfort_zones")
SUMMARY = "campaign.json"
CACHE_DIR = ".cache"
#: Less travel than this between the first and the last position: direction ``unknown``.
MIN_TRAVEL_KM = 0.1


class CampaignError(ProcessingError):
    """A campaign that cannot run (no session, unreachable scheduler, ...)."""


class SchedulerLost(CampaignError):
    """The Dask scheduler went away during the run (the sessions finished before are cached)."""


@dataclass(frozen=True)
class CampaignOptions:
    """How the campaign runs (typed; the CLI adapts its arguments to this)."""

    jobs: int = 0  # LocalCluster workers (0: the machine's cores)
    scheduler: str = ""  # tcp://HOST:PORT of an existing Dask cluster ("" = a LocalCluster)
    connect_timeout_s: float = 5.0  # an unreachable scheduler is reported after this long
    km_cell_km: float = 1.0  # cell of the per-km comparison
    max_offset_km: float = 5.0  # farther from the route: direction off_route, km unknown
    progress: bool = True  # tqdm bar on stderr (drawn only on a terminal)
    # HOST:PORT of the local cluster's Dask dashboard (needs bokeh); "" = no dashboard (the
    # scheduler's own HTTP routes then listen on 127.0.0.1 at a free port, like everything else)
    dashboard: str = ""
    # cached results beyond this many bytes: the least recently used dropped (never this run's)
    cache_max_bytes: int = 4 << 30


# ------------------------------------------------------------------------------ finding sessions

def find_sessions(paths, exclude: Path | None = None) -> tuple[list[Path], list[str]]:
    """Session folders under ``paths`` (a session, a part file, or any folder searched
    recursively), in a stable order; and one warning per path holding none."""
    found: list[Path] = []
    warnings: list[str] = []
    ex = exclude.resolve() if exclude is not None else None
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise CampaignError(f"{p}: no such file or folder")
        if p.is_file():
            if not fmt.PART_RE.match(p.name):
                raise CampaignError(f"{p}: not a session folder or a part-NNNN.mcap file")
            p = p.parent
        here = []
        for root, dirs, files in os.walk(p):
            r = Path(root)
            if ex is not None and (r.resolve() == ex or ex in r.resolve().parents):
                dirs[:] = []
                continue
            if any(fmt.PART_RE.match(f) for f in files):
                here.append(r)
                dirs[:] = []  # a session's folder holds no other session
            else:
                dirs.sort()
        if not here:
            warnings.append(f"{p}: no session here (no folder of part-NNNN.mcap files)")
        found.extend(here)
    return found, warnings


def _parts(session: Path) -> list[Path]:
    parts = [q for q in session.iterdir() if fmt.PART_RE.match(q.name)]
    return sorted(parts, key=lambda q: int(fmt.PART_RE.match(q.name)[1]))


def content_hash(session: Path, known: dict | None = None) -> str:
    """BLAKE2b over each part's name and bytes. ``known`` maps "path|size|mtime_ns" to a part's
    digest from an earlier run (updated in place): an unchanged file is not read again."""
    h = hashlib.blake2b(digest_size=16)
    for name, digest in part_digests(session, known):
        h.update(name.encode() + b"\0" + digest.encode() + b"\0")
    return h.hexdigest()


def part_digests(session: Path, known: dict | None = None) -> list[tuple[str, str]]:
    """(name, BLAKE2b of the bytes) of each part, in part order (see :func:`content_hash`)."""
    out = []
    for part in _parts(session):
        st = part.stat()
        tag = f"{part.resolve()}|{st.st_size}|{st.st_mtime_ns}"
        digest = (known or {}).get(tag)
        if digest is None:
            ph = hashlib.blake2b(digest_size=16)
            with open(part, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    ph.update(chunk)
            digest = ph.hexdigest()
            if known is not None:
                known[tag] = digest
        out.append((part.name, digest))
    return out


def carbody_version() -> str:
    from processing import version

    return version()


def cache_key(content: str, cfg: AnalysisConfig, options: CampaignOptions) -> str:
    doc = {"content": content, "analysis": dataclasses.asdict(cfg), "carbody": carbody_version(),
           "format": fmt.FORMAT_VERSION, "cache": CACHE_VERSION, "km_cell_km": options.km_cell_km,
           "max_offset_km": options.max_offset_km}
    return hashlib.blake2b(json.dumps(doc, sort_keys=True, default=str).encode(), digest_size=16).hexdigest()


# ------------------------------------------------------------------------------ route geometry

def route_km(lat, lon, waypoints=None) -> tuple[np.ndarray, np.ndarray]:
    """(km from the first station, distance from the route in km) of positions, by projection on
    the route's polyline (a local equirectangular projection per segment: the segments are a few
    tens of km, where its error is far below the GPS's)."""
    from gps.route import EARTH_RADIUS_M, Route

    route = Route(tuple(waypoints)) if waypoints else Route()
    la, lo = np.radians(route.lat), np.radians(route.lon)
    cum = route.cumulative_m
    plat, plon = np.radians(np.asarray(lat, float))[:, None], np.radians(np.asarray(lon, float))[:, None]
    lat0 = 0.5 * (la[:-1] + la[1:])[None, :]
    ax, ay = (lo[:-1][None, :]) * np.cos(lat0), la[:-1][None, :]
    bx, by = (lo[1:][None, :]) * np.cos(lat0), la[1:][None, :]
    px, py = plon * np.cos(lat0), plat
    dx, dy = bx - ax, by - ay
    seg2 = np.maximum(dx * dx + dy * dy, 1e-30)
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / seg2, 0.0, 1.0)
    ex, ey = px - (ax + t * dx), py - (ay + t * dy)
    dist = np.sqrt(ex * ex + ey * ey) * EARTH_RADIUS_M
    k = np.argmin(dist, axis=1)
    rows = np.arange(len(k))
    km = (cum[k] + t[rows, k] * (cum[k + 1] - cum[k])) / 1000.0
    return km, dist[rows, k] / 1000.0


def travel_direction(km: np.ndarray, offset_km: np.ndarray, max_offset_km: float) -> str:
    """``outbound`` (km from the first station grows), ``return``, ``unknown`` or ``off_route``."""
    if len(km) < 2:
        return "unknown"
    if float(np.median(offset_km)) > max_offset_km:
        return "off_route"
    n = max(1, min(10, len(km) // 10))
    delta = float(np.median(km[-n:]) - np.median(km[:n]))
    if abs(delta) < MIN_TRAVEL_KM:
        return "unknown"
    return "outbound" if delta > 0 else "return"


# ------------------------------------------------------------------------------ the task



def recording_damage(rec) -> dict:
    """What a session's files lack, decided here only (the campaign's ``damaged`` flag): a part
    cut short or not closed (the reader's ``recovered``, with why its reading stopped), a part
    missing from the numbering, or a last part whose closing record says the recording went on
    (``continued``) in a part that is not here. Returns ``{"damaged", "reasons", "cut_parts",
    "missing_parts", "exit_status", "failure"}``; ``exit_status`` is the last part's closing
    status (``unknown (not closed)`` without one).

    Extend here when the reader reports more (e.g. chunks skipped past damage, with the time span
    and samples lost): every campaign output takes the flag and the reasons from this dict."""
    reasons: list[str] = []
    cut = []
    for p in rec.parts:
        if p.recovered:
            cut.append(p.path.name)
            why = " ".join(str(p.error).split())
            reasons.append(f"{p.path.name} cut short or not closed" + (f" (reading stopped: {why[:160]})" if why else ""))
    numbers = [int(m[1]) for m in (fmt.PART_RE.match(p.path.name) for p in rec.parts) if m]
    missing = sorted(set(range(0, max(numbers) + 1)) - set(numbers)) if numbers else []
    if missing:
        reasons.append(f"part(s) {', '.join(f'{k:04d}' for k in missing)} missing")
    closing = rec.closing
    exit_status = (closing or {}).get("exit_status") or "unknown (not closed)"
    if closing is not None and exit_status == "continued":
        reasons.append(f"the recording continued after {rec.parts[-1].path.name}, whose next part is not here")
    loss = rec.loss  # chunks skipped past damage, metadata failing its check (logger.reader.Loss)
    reasons.extend(loss.warnings)
    return {"damaged": bool(reasons), "reasons": reasons, "cut_parts": cut, "missing_parts": missing,
            "exit_status": exit_status, "failure": (closing or {}).get("failure", ""), "loss": loss.to_json()}


def _worker_name() -> str:
    import socket

    try:
        from distributed import get_worker

        return f"{get_worker().address} on {socket.gethostname()}"
    except (ImportError, ValueError):
        return socket.gethostname()


def analyse_session(path: str, cfg: AnalysisConfig, options: CampaignOptions = CampaignOptions()) -> dict:
    """The task run on a worker: one session analysed, as plain rows (picklable, JSON-able).
    Returns ``{"error": reason}`` for a session that cannot be analysed, with ``"unreachable":
    worker`` when the folder is not there where the task runs (the campaign then tells a worker
    that cannot see a path from a folder that went away)."""
    from logger.reader import Recording

    from processing.analysis import session as analysis_mod
    from processing.analysis.session import analyse

    if not os.path.isdir(path):
        return {"error": f"{path}: no such folder where the task ran ({_worker_name()})", "unreachable": _worker_name()}
    try:
        rec = Recording(path)
        a = analyse(rec, cfg)
    except (ProcessingError, LoggerError, OSError, ValueError) as exc:
        msg = f"{exc.filename}: {exc.strerror}" if isinstance(exc, OSError) and exc.filename else str(exc)
        out: dict[str, Any] = {"error": " ".join(msg.split()) or type(exc).__name__}
        if isinstance(exc, FileNotFoundError):
            out["unreachable"] = _worker_name()
            out["missing"] = str(exc.filename or path)
        return out
    damage = recording_damage(rec)
    sid = a.session.get("session_id", "") or Path(path).name
    trace = a.traceability or {}
    start_utc = trace.get("start_utc", a.sequences[0].start_utc if a.sequences else "")
    # Position along the route, from the recorded position fixes (host clock).
    pos = [p for p in rec.positions if math.isfinite(p.lat) and math.isfinite(p.lon) and (p.lat or p.lon)]
    direction, km_start, km_end = "unknown", None, None
    seq_km: list[float | None] = [None] * len(a.sequences)
    if pos:
        step = max(1, len(pos) // 20000)
        pos = pos[::step]
        t = np.array([p.log_time_ns for p in pos], dtype=np.int64)
        km, off = route_km([p.lat for p in pos], [p.lon for p in pos])
        direction = travel_direction(km, off, options.max_offset_km)
        if direction != "off_route":
            km_start, km_end = float(km[0]), float(km[-1])
            for i, s in enumerate(a.sequences):
                mid = s.start_time_ns + int(s.duration_s * 5e8)
                j = int(np.searchsorted(t, mid))
                # only between two fixes at most 10 s apart (no km invented across a GPS outage)
                if 0 < j < len(t) and t[j] - t[j - 1] <= 10_000_000_000 and off[j] <= options.max_offset_km:
                    seq_km[i] = float(np.interp(mid, t[j - 1:j + 1], km[j - 1:j + 1]))
    date = start_utc[:10]
    common = {"label": a.session.get("label", ""), "date": date, "direction": direction}
    sequences = [{"session_id": sid, **common, "channel": a.channel, **s.to_json(), "route_km": seq_km[i]}
                 for i, s in enumerate(a.sequences)]
    bins = [{"session_id": sid, **common, "channel": a.channel, **b.to_json(with_psd=False)} for b in a.bins]
    zones = [{"session_id": sid, **common, **z.to_json()} for z in a.zones]
    modes = [{"session_id": sid, **common, "start_utc": start_utc, **m.to_json()} for m in getattr(a, "modes", []) or []]
    clean = [s.psd for s in a.sequences if s.psd is not None and not s.flags]
    # the sequences the session's own modal identification uses (its exclusion rule), for the pooled one
    excluded = getattr(analysis_mod, "MODAL_EXCLUDED_FLAGS", ("standstill", "clipping", "settling", "marker", "gap", "too_short"))
    modal_psds = [s.psd for s in a.sequences if s.psd is not None and (cfg.include_flagged or not any(f in excluded for f in s.flags))]
    session = {"session_id": sid, "label": a.session.get("label", ""), "route": a.session.get("route", ""),
               "vehicle": a.session.get("vehicle", ""), "path": str(path), "start_utc": start_utc, "date": date,
               "duration_s": float(trace.get("duration_s", sum(s.duration_s for s in a.sequences))),
               "direction": direction, "km_start": km_start, "km_end": km_end, "channel": a.channel,
               "sample_rate_hz": a.sample_rate_hz, "sequences": len(a.sequences), "clean_sequences": len(clean),
               "bins": len(a.bins), "modes": len(modes), "recovered_parts": a.quality.get("recovered_parts", 0),
               "parts": len(rec.parts), "lost_samples": int(a.quality.get("lost_samples", 0) or 0),
               "damaged": damage["damaged"], "damage": "; ".join(damage["reasons"]) or None,
               "exit_status": damage["exit_status"],
               "software_version": trace.get("software_version", ""), "format_version": trace.get("format_version", "")}
    doc = json_finite({"session": session, "damage": damage, "sequences": sequences, "bins": bins, "modes": modes,
                   "comfort_zones": zones, "frequencies_hz": [float(v) for v in a.frequencies_hz],
                   "segments_per_psd": analysis_mod._segments_per_psd(int(round(cfg.sequence_s * cfg.df_hz * 1000)), 1000),
                   "notes": list(a.notes)})
    doc["modal_psds"] = np.array(modal_psds, dtype=np.float64) if modal_psds else None  # kept beside the JSON cache (.npz)
    return doc


# ------------------------------------------------------------------------------ execution on Dask

def check_dashboard(options: CampaignOptions) -> tuple[str, int] | None:
    """(host, port) of the dashboard asked for, None when none is; CampaignError on a bad value,
    with ``--scheduler`` (that cluster's dashboard is its own) or without bokeh."""
    if not options.dashboard:
        return None
    host, sep, port = options.dashboard.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise CampaignError(f"--dashboard {options.dashboard!r}: expected HOST:PORT, e.g. 127.0.0.1:8787")
    if options.scheduler:
        raise CampaignError("--dashboard is the local cluster's; the scheduler at "
                            f"{options.scheduler} serves its own dashboard")
    try:
        import bokeh  # noqa: F401  (Dask's dashboard is drawn with it)
    except ImportError:
        raise CampaignError("--dashboard needs bokeh, which Dask's dashboard is drawn with: pip install bokeh") from None
    return host, int(port)


def _client(options: CampaignOptions, n_tasks: int):
    """A Dask client: to the scheduler asked for, or to a LocalCluster of process workers with one
    thread each (Dask's nanny pins OMP/MKL/OpenBLAS threads to 1 in its workers:
    ``distributed.nanny.pre-spawn-environ``). The local cluster listens on 127.0.0.1 only: its
    scheduler, workers and nannies (``host``), and the scheduler's HTTP server, which carries the
    dashboard only when ``options.dashboard`` asks for it (at that address; Dask's default,
    ``:8787``, is every interface)."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise CampaignError("carbody campaign needs Dask distributed: pip install 'carbody[campaign]'") from None
    if options.scheduler:
        addr = options.scheduler
        if "://" not in addr:
            addr = "tcp://" + addr
        try:
            return Client(addr, timeout=f"{options.connect_timeout_s}s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"Dask scheduler {options.scheduler} unreachable ({type(exc).__name__}: "
                                f"{' '.join(str(exc).split())[:160]})") from None
    dash = check_dashboard(options)
    workers = max(1, min(options.jobs or (os.cpu_count() or 1), n_tasks))
    address = f"{dash[0]}:{dash[1]}" if dash else "127.0.0.1:0"
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=address, scheduler_kwargs={"dashboard": dash is not None})
    return Client(cluster), cluster


class _QuietDistributed:
    """Dask's own log lines (a lost connection is logged at ERROR with an empty message and a
    traceback) kept off the terminal while the campaign runs, unless --debug: the campaign says
    what happened in its own line. Levels restored after."""

    def __enter__(self):
        self.saved = {}
        level = logging.DEBUG if log.isEnabledFor(logging.DEBUG) else logging.CRITICAL + 1
        names = ["distributed", "tornado", "bokeh"] + [n for n in logging.root.manager.loggerDict
                                                       if n.startswith(("distributed.", "tornado."))]
        for name in names:
            lg = logging.getLogger(name)
            self.saved[name] = lg.level
            lg.setLevel(level)
        return self

    def __exit__(self, *exc):
        for name, level in self.saved.items():
            logging.getLogger(name).setLevel(level)
        return False


def _lost(exc: BaseException, client) -> bool:
    """Whether a task's exception is the scheduler's loss rather than the task's own failure: the
    client cancels every pending future (reason ``scheduler-connection-lost``), and a result being
    fetched when the connection broke raises CommClosedError (no task raises either)."""
    from concurrent.futures import CancelledError

    try:
        from distributed.comm.core import CommClosedError
    except ImportError:  # pragma: no cover - the module moved
        CommClosedError = ()  # type: ignore[assignment,misc]
    if isinstance(exc, (CancelledError, CommClosedError)):
        return True
    return getattr(client, "status", "running") not in ("running", "newly-created")


def run_tasks(tasks: list[tuple[str, str]], cfg: AnalysisConfig, options: CampaignOptions,
              on_result=None) -> tuple[dict[str, dict], dict]:
    """{key: result} of ``analyse_session`` for each (key, path), on Dask; and how it ran.
    ``on_result(key, result)`` is called as each arrives (the caller caches it at once). Raises
    SchedulerLost when the scheduler goes away (the results so far were given to ``on_result``)."""
    if not tasks:
        return {}, {"kind": "none", "workers": 0, "dashboard": None}
    from dask.distributed import as_completed

    from processing.analysis.batch import Progress

    out: dict[str, dict] = {}
    lost: BaseException | None = None
    with _QuietDistributed():
        client, cluster = _client(options, len(tasks))
        info = {"kind": "scheduler" if options.scheduler else "local", "address": options.scheduler or "LocalCluster",
                "workers": len(client.scheduler_info().get("workers", {})),
                "dashboard": client.dashboard_link if options.dashboard else None}
        bar = Progress(f"analysing {len(tasks)} sessions", len(tasks)) if options.progress else None
        try:
            futures = {}
            for key, path in tasks:
                fut = client.submit(analyse_session, path, cfg, options, key=f"carbody-campaign-{key}", pure=False)
                futures[fut] = key
            for i, fut in enumerate(as_completed(list(futures)), 1):
                key = futures[fut]
                try:
                    r = fut.result()
                except Exception as exc:
                    if _lost(exc, client):
                        lost = lost or exc
                        continue
                    # the task raised or its worker died: that session failed, the others go on
                    name = "its worker died" if type(exc).__name__ == "KilledWorker" else "internal error on the worker"
                    r = {"error": f"{name}: {type(exc).__name__}: {' '.join(str(exc).split())}"}
                out[key] = r
                if on_result is not None:
                    on_result(key, r)
                if bar:
                    bar(i, len(tasks))
        finally:
            if bar:
                bar.close()
            for closing in (client, cluster):
                if closing is not None:
                    try:
                        closing.close()
                    except Exception as exc:  # closing after a lost scheduler: nothing left to close
                        log.debug("closing %s: %s", type(closing).__name__, exc)
    if lost is not None:
        where = options.scheduler or "(local cluster)"
        done = sum("error" not in r for r in out.values())
        failed = len(out) - done
        raise SchedulerLost(f"Dask scheduler {where} lost during the run: {done} of {len(tasks)} sessions "
                            f"analysed (kept in the cache), " + (f"{failed} failed, " if failed else "")
                            + f"{len(tasks) - len(out)} not; run the campaign again to finish them")
    return out, info


# ------------------------------------------------------------------------------ tables

def _column_type(values):
    import pyarrow as pa

    try:
        t = pa.array(values).type
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.string()
    return t


def _table(rows: list[dict]):
    """A pyarrow table of the rows (every row's keys, in first-seen order); a column that is null in
    every row is float64 (the nullable numbers of the analysis), so the dataset's schema is the same
    whatever the sessions."""
    import pyarrow as pa

    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    arrays = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        t = _column_type(vals)
        if pa.types.is_null(t):
            t = pa.float64()
        elif pa.types.is_list(t) and pa.types.is_null(t.value_type):
            t = pa.list_(pa.float64())
        elif pa.types.is_integer(t) and any(isinstance(v, float) for v in vals):
            t = pa.float64()
        arrays[c] = pa.array(vals, type=t)
    return pa.table(arrays)


def write_dataset(rows: list[dict], folder: Path) -> int:
    """One Parquet dataset, hive-partitioned by session_id, written beside and swapped in."""
    import pyarrow.dataset as ds

    tmp = folder.with_name(folder.name + ".writing")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    if rows:
        table = _table(rows)
        ds.write_dataset(table, tmp, format="parquet", partitioning=["session_id"], partitioning_flavor="hive",
                         basename_template="part-{i}.parquet", existing_data_behavior="overwrite_or_ignore")
    old = folder.with_name(folder.name + ".old")
    if folder.exists():
        if old.exists():
            shutil.rmtree(old)
        folder.rename(old)
    tmp.rename(folder)
    if old.exists():
        shutil.rmtree(old)
    return len(rows)


def _write_table(rows: list[dict], path: Path) -> int:
    import pyarrow.parquet as pq

    from processing.output import temporary_beside

    tmp = temporary_beside(path)
    pq.write_table(_table(rows) if rows else _table([{"session_id": None}]).slice(0, 0), tmp)
    os.replace(tmp, path)
    return len(rows)


# ------------------------------------------------------------------------------ comparisons

def _stat(vals) -> tuple[float | None, float | None, int]:
    v = np.array([x for x in vals if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return None, None, 0
    return float(np.median(v)), (float(np.std(v, ddof=1)) if len(v) > 1 else None), int(len(v))


def compare_bins(bins: list[dict]) -> list[dict]:
    """Per speed bin, for all sessions and per direction: each quantity's median over the sessions
    (each session's own bin value) and its spread (sample standard deviation across sessions)."""
    groups: dict[tuple, list[dict]] = {}
    for b in bins:
        key = (b["speed_min_kmh"], b["speed_max_kmh"])
        groups.setdefault(key + ("all",), []).append(b)
        groups.setdefault(key + (b.get("direction", "unknown"),), []).append(b)
    quantities = ("rms_ms2", "rms_band_ms2", "rms_wb_ms2", "cc_z_max", "sperling_wz", "bounce_hz", "bending_hz",
                  "bounce_damping", "bending_damping")
    out = []
    for (lo, hi, direction), rows in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][2] != "all", kv[0][2])):
        row: dict[str, Any] = {"speed_min_kmh": lo, "speed_max_kmh": hi, "direction": direction,
                               "sessions": len({r["session_id"] for r in rows}), "sequences": int(sum(r["sequences"] for r in rows))}
        for q in quantities:
            med, spread, n = _stat([r.get(q) for r in rows])
            row[q] = med
            row[q + "_spread"] = spread
            row[q + "_sessions"] = n
        out.append(row)
    return out


def compare_km(sequences: list[dict], cell_km: float) -> list[dict]:
    """The same place across runs: per ``cell_km`` of the route (and direction), the clean
    sequences' r.m.s. and Wb r.m.s. (median over each session's median in the cell, spread across
    sessions)."""
    cells: dict[tuple[int, str], dict[str, list]] = {}
    for s in sequences:
        km = s.get("route_km")
        if km is None or s.get("flags"):
            continue
        k = int(math.floor(km / cell_km))
        for direction in ("all", s.get("direction", "unknown")):
            per = cells.setdefault((k, direction), {})
            per.setdefault(s["session_id"], []).append(s)
    out = []
    for (k, direction), per in sorted(cells.items(), key=lambda kv: (kv[0][0], kv[0][1] != "all", kv[0][1])):
        row: dict[str, Any] = {"km_from": k * cell_km, "km_to": (k + 1) * cell_km, "direction": direction,
                               "sessions": len(per), "sequences": sum(len(v) for v in per.values())}
        for q in ("rms_ms2", "rms_wb_ms2", "speed_kmh"):
            med, spread, n = _stat([_stat([s.get(q) for s in v])[0] for v in per.values()])
            row[q], row[q + "_spread"] = med, spread
        out.append(row)
    return out


DRIFT_MODEL = ("frequency = a level per direction of travel + one straight line in time (least squares); "
               "90 % interval of the slope from Student's t")


def _days(stamps) -> np.ndarray:
    import datetime as dt

    return np.array([dt.datetime.fromisoformat(t.replace("Z", "+00:00")).timestamp() / 86400.0 for t in stamps])


def drift_fit(days, freqs, groups) -> dict:
    """Slope of ``freqs`` against ``days`` with one level per group (direction as a factor: a
    mode that differs between directions is not a drift): ``hz_per_day``, ``hz_per_day_se``,
    ``hz_per_day_ci`` (90 %), ``drift_detected`` (the interval excludes 0) and the levels' offsets
    from the first group's; {} when no slope can be told (no group with two dates, or no degree
    of freedom left)."""
    days, f = np.asarray(days, float), np.asarray(freqs, float)
    names = sorted(set(groups))
    g = np.array([names.index(x) for x in groups])
    within = any(np.ptp(days[g == k]) > 0 for k in range(len(names)) if np.sum(g == k) > 1)
    dof = len(f) - 1 - len(names)
    if not within or dof < 1:
        return {}
    t = days - days.mean()
    A = np.column_stack([t] + [(g == k).astype(float) for k in range(len(names))])
    coef, *_ = np.linalg.lstsq(A, f, rcond=None)
    resid = f - A @ coef
    s2 = float(resid @ resid) / dof
    cov = s2 * np.linalg.pinv(A.T @ A)
    se = math.sqrt(max(float(cov[0, 0]), 0.0))
    from scipy import stats

    q = float(stats.t.ppf(0.95, dof))
    slope = float(coef[0])
    return {"hz_per_day": slope, "hz_per_day_se": se, "hz_per_day_ci": [slope - q * se, slope + q * se],
            "drift_detected": bool(abs(slope) > q * se), "dof": dof,
            "level_offsets_hz": {n: float(coef[1 + k] - coef[1]) for k, n in enumerate(names)}}


def mode_drift(modes: list[dict]) -> tuple[list[dict], dict]:
    """Each session's identified modes in date order, and per mode its drift in time with the
    direction of travel as a factor (:func:`drift_fit`: a mode that is higher on the return run is
    an offset, not a drift), the mean and spread per direction and, per direction with three or
    more dated sessions, that direction's own straight line."""
    rows = sorted((m for m in modes if m.get("identified")), key=lambda m: (m.get("name", ""), m.get("start_utc", "")))
    out = [{k: m.get(k) for k in ("name", "session_id", "date", "start_utc", "direction", "frequency_hz", "frequency_ci",
                                  "damping_ratio", "damping_ratio_ci", "sequences")} for m in rows]
    drift = {}
    for name in sorted({m["name"] for m in out}):
        pts = [(m["start_utc"], m.get("direction") or "unknown", m["frequency_hz"]) for m in out
               if m["name"] == name and m["frequency_hz"] is not None and m.get("start_utc")]
        freqs = [v for *_, v in pts]
        entry: dict[str, Any] = {"sessions": len(pts), "directions": sorted({d for _, d, _ in pts}), "model": DRIFT_MODEL,
                                 "frequency_hz_mean": float(np.mean(freqs)) if freqs else None,
                                 "frequency_hz_spread": float(np.std(freqs, ddof=1)) if len(freqs) > 1 else None}
        if pts:
            entry.update(drift_fit(_days([t for t, _, _ in pts]), freqs, [d for _, d, _ in pts]))
        by_dir = {}
        for d in entry["directions"]:
            sel = [(t, v) for t, dd, v in pts if dd == d]
            vals = [v for _, v in sel]
            one: dict[str, Any] = {"sessions": len(sel), "frequency_hz_mean": float(np.mean(vals)),
                                   "frequency_hz_spread": float(np.std(vals, ddof=1)) if len(vals) > 1 else None}
            if len(sel) >= 3:
                fit = drift_fit(_days([t for t, _ in sel]), vals, [d] * len(sel))
                one.update({k: fit[k] for k in ("hz_per_day", "hz_per_day_se", "hz_per_day_ci", "drift_detected") if k in fit})
            by_dir[d] = one
        entry["by_direction"] = by_dir
        drift[name] = entry
    return out, drift


def pooled_method(direction: str, sessions: int, sequences: int, segments_per_psd: int, sequence_s: float) -> str:
    """What the pooled identification used, exactly."""
    return (f"processing.analysis.modal.identify (maximum-likelihood Whittle fit, Hann kernel modelled, 90 % intervals "
            f"from the Fisher information) on one group of {sequences} {sequence_s:g}-s sequence PSDs ({segments_per_psd} "
            f"Hann segments each) pooled from the {sessions} {direction} session(s): the sequences each session's own "
            f"identification used, not its long segments; directions pooled apart")


def _name_pooled(modes, session_modes: list[dict]) -> None:
    """Where the sessions named their modes by shape (two or more channels), the pooled
    candidates take those names by frequency (:func:`processing.analysis.naming.name_pooled`),
    whatever the bands; a candidate near no shape-named mode is not identified (``shape_unmatched``)."""
    from processing.analysis import naming

    ident = [m for m in modes if m.identified]
    got = naming.name_pooled([m.frequency_hz for m in ident], session_modes)
    if got is None:
        return
    names, how = got
    for m, nm in zip(ident, names):
        if nm is None:
            m.name, m.identified, m.reason = "unnamed", False, "shape_unmatched"
        else:
            m.name = nm
    rest = [n for n in ("bounce", "bending") if n not in {m.name for m in modes if m.identified}]
    for m in modes:
        m.naming = how
        if not m.identified and m.name in ("bounce", "bending"):
            m.name = rest.pop(0) if rest else "unnamed"


def pooled_modes(results: list[dict], cfg: AnalysisConfig) -> list[dict]:
    """Modal identification over the campaign, per direction of travel (a mode that differs
    between directions is two populations, not one wide peak): the session modal identification
    (:func:`processing.analysis.modal.identify`) on the 20-s PSDs of the sequences every session
    of that direction used for its own, pooled in date order as one spectrum group (not on the
    sessions' long segments; ``method`` says so). Empty when the sessions' frequency grids
    differ."""
    from processing.analysis import modal
    from processing.analysis.session import MODE_NAMES

    usable = [r for r in results if r.get("frequencies_hz")]
    if not usable:
        return []
    f = np.asarray(usable[0]["frequencies_hz"])
    if any(len(r["frequencies_hz"]) != len(f) or not np.allclose(r["frequencies_hz"], f) for r in usable):
        return []
    out: list[dict] = []
    for direction in sorted({r["session"]["direction"] for r in usable}):
        group = [r for r in usable if r["session"]["direction"] == direction
                 and r.get("modal_psds") is not None and len(r["modal_psds"])]
        if not group:
            continue
        stack = np.concatenate([np.asarray(r["modal_psds"]) for r in group], axis=0)
        segments = int(group[0].get("segments_per_psd") or 3)
        channels = tuple(sorted({r["session"]["channel"] for r in group}))
        modes, _, _ = modal.identify(f, stack, [cfg.bounce_band_hz, cfg.bending_band_hz], list(MODE_NAMES), cfg.df_hz,
                                     min_prominence_db=modal.SESSION_MIN_PROMINENCE_DB, channels=channels,
                                     segments_per_psd=segments)
        method = pooled_method(direction, len(group), len(stack), segments, cfg.sequence_s)
        _name_pooled(modes, [m for r in group for m in r.get("modes") or []])
        out.extend({**m.to_json(), "method": method, "direction": direction, "sessions": len(group)} for m in modes)
    return json_finite(out)


# ------------------------------------------------------------------------------ the campaign

def _load_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _save_psds(psds, path: Path) -> None:
    from processing.output import temporary_beside

    if psds is None:
        return
    tmp = temporary_beside(path)
    with open(tmp, "wb") as f:
        np.save(f, np.asarray(psds, dtype=np.float64))
    os.replace(tmp, path)


def _load_psds(path: Path):
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        return None


def _dump_json(doc: dict, path: Path) -> None:
    from processing.output import atomic_write

    with atomic_write(path, "w", encoding="utf-8") as f:
        json.dump(json_finite(doc), f, indent=1, ensure_ascii=False, allow_nan=False)


def _touch(path: Path) -> None:
    try:
        os.utime(path)
    except OSError:
        pass


def prune_cache(cache: Path, keep: set[str], max_bytes: int) -> list[str]:
    """Drop the least recently used cache entries (``KEY.json`` with its ``KEY.npz``, and
    ``pooled-KEY.json``; last use = the JSON's mtime, touched on every hit) until the cache holds
    at most ``max_bytes``; the keys in ``keep`` (this run's) are never dropped. Returns the keys
    dropped."""
    entries: dict[str, list] = {}  # key -> [last use, bytes, files]
    for q in cache.iterdir():
        if q.name == "hashes.json" or q.suffix not in (".json", ".npz") or not q.is_file():
            continue
        e = entries.setdefault(q.stem, [0.0, 0, []])
        st = q.stat()
        e[1] += st.st_size
        e[2].append(q)
        if q.suffix == ".json":
            e[0] = st.st_mtime
    total = sum(e[1] for e in entries.values())
    dropped = []
    for key, (_, size, files) in sorted(entries.items(), key=lambda kv: kv[1][0]):
        if total <= max_bytes:
            break
        if key in keep:
            continue
        for q in files:
            q.unlink(missing_ok=True)
        total -= size
        dropped.append(key)
    return dropped


def choose_intact(members: list[dict]) -> tuple[dict | None, list[tuple[dict, str]]]:
    """Among sessions claiming one id with different contents (``{"path", "result", "parts":
    set of (name, digest)}``), the intact one and, for each other, why it is its partial copy:
    its parts are a subset of the intact one's, or it is damaged (cut short, a part missing)
    where the other is not, or both are damaged and it holds less. (None, []) when that cannot
    be told (two intact sessions that differ): then none is analysed."""
    def rank(m):
        s = m["result"]["session"]
        return (not s.get("damaged", False), len(m["parts"]), float(s.get("duration_s") or 0.0))

    ordered = sorted(members, key=rank, reverse=True)
    best, rest = ordered[0], ordered[1:]
    best_damaged = best["result"]["session"].get("damaged", False)
    out = []
    for m in rest:
        s = m["result"]["session"]
        if m["parts"] < best["parts"]:
            why = f"its {len(m['parts'])} part(s) are {len(m['parts'])} of the {len(best['parts'])} of"
        elif s.get("damaged", False) and not best_damaged:
            why = f"damaged ({s.get('damage') or 'cut short'}) where the other is intact:"
        elif s.get("damaged", False) and float(s.get("duration_s") or 0.0) <= float(best["result"]["session"].get("duration_s") or 0.0):
            why = f"damaged and shorter ({float(s.get('duration_s') or 0.0):.0f} s) than"
        else:
            return None, []
        out.append((m, why))
    return best, out


def run_campaign(paths, out: str | Path, cfg: AnalysisConfig | None = None,
                 options: CampaignOptions | None = None) -> dict:
    """Find, analyse (or take from the cache) and tabulate every session; returns the summary
    (also written to ``out/campaign.json``). Raises CampaignError before any work on bad input,
    SchedulerLost when the Dask scheduler goes away during the run (what finished is cached)."""
    from processing.output import OutputFolder

    cfg = cfg if cfg is not None else AnalysisConfig()
    options = options if options is not None else CampaignOptions()
    t_start = time.monotonic()
    check_dashboard(options)  # refused before any work
    folder = OutputFolder(out, "campaign", maintained=True)  # refused here, before any work
    out = folder.path
    found, warnings = find_sessions(paths, exclude=out)
    for w in warnings:
        log.warning("%s", w)
    if not found:
        raise CampaignError("no session found under " + ", ".join(str(p) for p in paths))
    out.mkdir(parents=True, exist_ok=True)
    cache = out / CACHE_DIR
    cache.mkdir(exist_ok=True)
    hashes_path = cache / "hashes.json"
    known = _load_json(hashes_path)
    failed: list[dict] = []
    duplicates: list[dict] = []
    by_content: dict[str, Path] = {}
    part_sets: dict[str, set] = {}
    order: list[tuple[str, Path]] = []
    seen_dirs: set[Path] = set()
    for s in found:
        if s.resolve() in seen_dirs:
            continue
        seen_dirs.add(s.resolve())
        try:
            digests = part_digests(s, known)
            h = content_hash(s, known)
        except OSError as exc:
            failed.append({"path": str(s), "session_id": None, "reason": f"cannot read: {exc.strerror or exc}"})
            continue
        if h in by_content:
            msg = f"{s}: the same session as {by_content[h]} (identical parts): listed once"
            log.warning("%s", msg)
            duplicates.append({"path": str(s), "same_as": str(by_content[h]), "kind": "identical"})
            continue
        by_content[h] = s
        part_sets[h] = set(digests)
        order.append((h, s))
    keys = {h: cache_key(h, cfg, options) for h, _ in order}
    results: dict[str, dict] = {}
    todo = []
    for h, s in order:
        doc = _load_json(cache / f"{keys[h]}.json")
        if doc.get("key") == keys[h] and "result" in doc:
            results[h] = doc["result"]
            results[h]["modal_psds"] = _load_psds(cache / f"{keys[h]}.npz")
            _touch(cache / f"{keys[h]}.json")
        else:
            todo.append((h, s))
    path_of = {keys[h]: (h, s) for h, s in todo}
    analysed_keys = set()

    def keep(key: str, r: dict) -> None:  # each result cached as it arrives (a lost scheduler keeps them)
        h, s = path_of[key]
        results[h] = r
        if "error" not in r:
            analysed_keys.add(h)
            _save_psds(r.get("modal_psds"), cache / f"{key}.npz")
            _dump_json({"key": key, "content_hash": h, "path": str(s),
                        "result": {k: v for k, v in r.items() if k != "modal_psds"}}, cache / f"{key}.json")

    live = {str(p.resolve()) for d in seen_dirs if d.is_dir() for p in _parts(d)}
    try:
        fresh, executor = run_tasks([(keys[h], str(s.resolve())) for h, s in todo], cfg, options, on_result=keep)
    except BaseException:  # a lost scheduler, Ctrl-C: still a campaign folder, whose cache the next run starts from
        folder.finish()  # (the tables and campaign.json stay those of the last complete run)
        raise
    finally:
        _dump_json({k: v for k, v in known.items() if k.split("|")[0] in live}, hashes_path)
    for h, s in todo:
        results.setdefault(h, {"error": "no result from the worker"})
    # A failure says what it is: a folder the worker could not see is not a missing file.
    by_id: dict[str, list[str]] = {}
    for h, s in order:
        r = results[h]
        if "error" in r:
            reason = r["error"]
            if r.get("unreachable"):
                reason = (f"not readable where the task ran ({r['unreachable']}): the folder is here but not there; "
                          f"the Dask workers must read the sessions at the same absolute path (a shared file system)"
                          if s.is_dir() and Path(r.get("missing") or s).exists()
                          else f"a file went away during the run ({r['error']})")
            failed.append({"path": str(s), "session_id": None, "reason": reason})
            continue
        by_id.setdefault(r["session"]["session_id"], []).append(h)
    # Sessions claiming one id with different contents: a partial copy (some parts, a cut part)
    # is listed once beside the intact one, which is analysed; two intact ones that differ fail.
    good: list[tuple[str, Path, dict]] = []
    for h, s in order:
        r = results[h]
        if "error" in r or by_id[r["session"]["session_id"]][0] != h:
            continue
        sid = r["session"]["session_id"]
        members = [{"h": o, "path": by_content[o], "result": results[o], "parts": part_sets[o]} for o in by_id[sid]]
        if len(members) == 1:
            good.append((h, s, r))
            continue
        best, copies = choose_intact(members)
        if best is None:
            paths_ = ", ".join(str(m["path"]) for m in members)
            reason = f"session id {sid} is claimed by {len(members)} folders whose content differs and none is a part of another: {paths_}"
            log.warning("%s", reason)
            failed.extend({"path": str(m["path"]), "session_id": sid, "reason": reason, "logged": True} for m in members)
            continue
        good.append((best["h"], best["path"], best["result"]))
        for m, why in copies:
            log.warning("%s: a partial copy of session %s (%s %s): the intact one analysed", m["path"], sid, why, best["path"])
            duplicates.append({"path": str(m["path"]), "same_as": str(best["path"]), "kind": "partial_copy",
                               "session_id": sid, "reason": f"{why} {best['path']}"})
    good.sort(key=lambda g: (g[2]["session"]["start_utc"], g[2]["session"]["session_id"]))
    for f in failed:
        if not f.pop("logged", False):
            log.warning("%s: failed: %s", f["path"], f["reason"])
    damaged = [{"session_id": r["session"]["session_id"], "path": str(s), **r.get("damage", {})}
               for _, s, r in good if r["session"].get("damaged")]
    for d in damaged:
        msg = f"{d['path']}: session {d['session_id']} is damaged: {'; '.join(d.get('reasons', []))} (analysed as read)"
        log.warning("%s", msg)
        warnings.append(msg)
    rows = {t: [row for _, _, r in good for row in r[t]] for t in TABLES}
    counts = {t: write_dataset(rows[t], out / t) for t in TABLES}
    sessions = []
    for h, s, r in good:
        sessions.append({**r["session"], "path": str(s), "content_hash": h, "cache_key": keys[h],
                         "status": "analysed" if h in analysed_keys else "cached",
                         "copies": [d["path"] for d in duplicates if Path(d["same_as"]) == s]})
    cb = compare_bins(rows["bins"])
    ck = compare_km(rows["sequences"], options.km_cell_km)
    drift_rows, drift = mode_drift(rows["modes"])
    counts["sessions"] = _write_table([{k: v for k, v in s.items() if k != "copies"} for s in sessions], out / "sessions.parquet")
    counts["compare_bins"] = _write_table(cb, out / "compare_bins.parquet")
    counts["compare_km"] = _write_table(ck, out / "compare_km.parquet")
    counts["mode_drift"] = _write_table(drift_rows, out / "mode_drift.parquet")
    # The pooled identification costs seconds on a large campaign: cached by the sessions' keys.
    pooled_key = "pooled-" + hashlib.blake2b(" ".join(sorted(keys[h] for h, _, _ in good)).encode(),
                                             digest_size=16).hexdigest()
    pooled_doc = _load_json(cache / f"{pooled_key}.json")
    if isinstance(pooled_doc.get("pooled_modes"), list):
        pooled = pooled_doc["pooled_modes"]
        _touch(cache / f"{pooled_key}.json")
    else:
        pooled = pooled_modes([r for _, _, r in good], cfg)
        _dump_json({"pooled_modes": pooled}, cache / f"{pooled_key}.json")
    # Old entries stay (switching a setting back finds them), within the cache's bound.
    prune_cache(cache, {keys[h] for h, _ in order} | {pooled_key}, options.cache_max_bytes)
    from gps.route import Route

    route = Route()
    summary = {
        "schema_version": SCHEMA_VERSION,
        "folder": str(out),
        "written_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "carbody_version": carbody_version(),
        "format_version": fmt.FORMAT_VERSION,
        "analysis_config": dataclasses.asdict(cfg),
        "route": {"first_station": route.waypoints[0].name, "last_station": route.waypoints[-1].name,
                  "length_km": route.length_m / 1000.0, "km_cell_km": options.km_cell_km},
        "executor": executor,
        "sessions": sessions,
        "analysed": [s["session_id"] for s in sessions if s["status"] == "analysed"],
        "cached": [s["session_id"] for s in sessions if s["status"] == "cached"],
        "failed": failed,
        "duplicates": duplicates,
        "damaged": damaged,
        "warnings": warnings,
        "tables": {t: {"path": t if t in TABLES else f"{t}.parquet", "rows": n, "partitioned_by": "session_id" if t in TABLES else None}
                   for t, n in counts.items()},
        "modes_source": ("session modes (processing.analysis.session: Analysis.modes)" if _has_modes()
                         else "none: this carbody's analysis identifies no session modes (the modes table is empty)"),
        "pooled_modes": pooled,
        "pooled_key": pooled_key,
        "mode_drift": drift,
        "elapsed_s": time.monotonic() - t_start,
    }
    _dump_json(summary, out / SUMMARY)
    folder.finish()
    return summary


def _has_modes() -> bool:
    from processing.analysis.session import Analysis

    return "modes" in {f.name for f in dataclasses.fields(Analysis)}


# ------------------------------------------------------------------------------ the campaign report

def _html_table(rows: list[dict], cols: list[str], fmt_: dict | None = None) -> str:
    import html

    fmt_ = fmt_ or {}

    def cell(c, v):
        if v is None:
            return "–"
        if isinstance(v, float):
            return format(v, fmt_.get(c, ".4g"))
        if isinstance(v, list):
            return ", ".join(cell(c, x) for x in v)
        return html.escape(str(v))

    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{cell(c, r.get(c))}</td>" for c in cols) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>" if rows else "<p>(none)</p>"


def campaign_report_html(folder: str | Path) -> str:
    """A self-contained HTML page of a campaign folder: its sessions, the comparisons per speed bin
    (all and per direction), per km, the modes' drift over dates, the pooled modes and the failures.
    Tables only (figures are the report module's: docs/analysis.md)."""
    import html

    import pyarrow.parquet as pq

    d = Path(folder)
    summary = _load_json(d / SUMMARY)
    if summary.get("schema_version") is None:
        raise CampaignError(f"{d}: not a campaign folder (no {SUMMARY}; make one with carbody campaign)")

    def table(name):
        p = d / name
        return pq.read_table(p).to_pylist() if p.exists() else []

    cb = table("compare_bins.parquet")
    ck = table("compare_km.parquet")
    drift = table("mode_drift.parquet")
    parts = [f"<h1>Campaign {html.escape(str(d.name))}</h1>",
             f"<p>{len(summary['sessions'])} sessions ({len(summary['analysed'])} analysed in the last run, "
             f"{len(summary['cached'])} from the cache, {len(summary['failed'])} failed); route "
             f"{html.escape(summary['route']['first_station'])} → {html.escape(summary['route']['last_station'])} "
             f"({summary['route']['length_km']:.1f} km); carbody {html.escape(summary['carbody_version'])}, written "
             f"{summary['written_utc']}; modes: {html.escape(summary.get('modes_source', ''))}.</p>",
             "<h2>Sessions</h2>",
             _html_table(summary["sessions"], ["session_id", "label", "start_utc", "direction", "km_start", "km_end",
                                               "duration_s", "sequences", "clean_sequences", "status", "damage"],
                         {"km_start": ".1f", "km_end": ".1f", "duration_s": ".0f"}),
             "<h2>Per speed bin across sessions</h2><p>Median over the sessions of each session's bin value, and its "
             "spread (sample standard deviation across sessions).</p>"]
    for direction in sorted({r["direction"] for r in cb}, key=lambda x: (x != "all", x)):
        parts.append(f"<h3>{html.escape(direction)}</h3>")
        parts.append(_html_table([r for r in cb if r["direction"] == direction],
                                 ["speed_min_kmh", "speed_max_kmh", "sessions", "sequences", "rms_ms2", "rms_ms2_spread",
                                  "rms_wb_ms2", "rms_wb_ms2_spread", "cc_z_max", "bounce_hz", "bounce_hz_spread",
                                  "bending_hz", "bending_hz_spread", "bending_damping", "bending_damping_spread"]))
    parts.append("<h2>Modes over the campaign</h2>")
    parts.append("<p>Pooled per direction of travel (a mode that differs between directions is not one peak).</p>")
    parts.append(_html_table(summary.get("pooled_modes", []), ["direction", "name", "frequency_hz", "frequency_ci",
                                                               "damping_ratio", "damping_ratio_ci", "sessions",
                                                               "sequences", "identified", "reason"]))
    parts.append("<h3>Drift over dates</h3><p>" + html.escape(DRIFT_MODEL) + ".</p>")
    parts.append(_html_table([{"name": k, **v} for k, v in summary.get("mode_drift", {}).items()],
                             ["name", "sessions", "directions", "frequency_hz_mean", "frequency_hz_spread", "hz_per_day",
                              "hz_per_day_se", "hz_per_day_ci", "drift_detected"]))
    parts.append(_html_table([{"name": k, "direction": d, **e} for k, v in summary.get("mode_drift", {}).items()
                              for d, e in v.get("by_direction", {}).items()],
                             ["name", "direction", "sessions", "frequency_hz_mean", "frequency_hz_spread", "hz_per_day",
                              "hz_per_day_se", "drift_detected"]))
    parts.append(_html_table(drift, ["name", "date", "session_id", "direction", "frequency_hz", "frequency_ci",
                                     "damping_ratio", "damping_ratio_ci", "sequences"]))
    parts.append(f"<h2>Along the route (cells of {summary['route']['km_cell_km']:g} km)</h2>")
    parts.append(_html_table(ck, ["km_from", "km_to", "direction", "sessions", "sequences", "speed_kmh", "rms_ms2",
                                  "rms_ms2_spread", "rms_wb_ms2", "rms_wb_ms2_spread"]))
    if summary.get("damaged"):
        parts.append("<h2>Damaged sessions (analysed as read)</h2>")
        parts.append(_html_table([{**d, "reasons": "; ".join(d.get("reasons", []))} for d in summary["damaged"]],
                                 ["session_id", "path", "reasons", "exit_status"]))
    if summary["failed"]:
        parts.append("<h2>Failed sessions</h2>")
        parts.append(_html_table(summary["failed"], ["path", "session_id", "reason"]))
    style = ("body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;margin:.5em 0}"
             "td,th{border:1px solid #ccc;padding:2px 6px;font-size:90%;text-align:right}th{background:#eee}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>carbody campaign {html.escape(d.name)}</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")
