"""Where the NI source's samples come from: ``local``, ``grpc://HOST:PORT`` or ``sim://[?options]``.

``sim://`` starts the fake NI gRPC Device Server (:mod:`logger.sim_daq`) in this process and
hands it to the source, which stops it on close; the samples still go through the real nidaqmx
gRPC client. Resolved here, outside :mod:`logger.nidaq`, so that the NI source and the fake do
not import each other (the fake takes nidaqmx's stubs from :func:`logger.nidaq.grpc_stubs`).

``sim://`` options, as a query string (the same as ``carbody sim-daq``'s)::

    sim://?inject=-88705:4000&inject=-200361:9000&dead-channel=1&seed=3&unplug=6000:2&stall=2000:1.5&freeze-at=8000:6
"""

from __future__ import annotations

from urllib.parse import parse_qsl, urlsplit

from . import ConfigError
from .config import RecordingConfig

SIM_PREFIX = "sim://"


def fake_options(pairs: list[tuple[str, str]], *, buffer_seconds: float = 10.0) -> dict:
    """``[("inject", "-88705:4000"), ("dead-channel", "1"), …]`` → FakeDaqServer keyword arguments."""
    from .sim_daq import INJECTABLE_CODES, Freeze, Stall, Unplug, inject

    faults: list = []
    dead: list[int] = []
    kw: dict[str, float] = {}
    for key, value in pairs:
        key = key.replace("_", "-")
        try:
            if key == "inject":
                code_s, sep, rest = value.partition(":")
                idx_s, sep2, sec_s = rest.partition(":")
                code, idx = -abs(int(code_s)), int(idx_s)  # DAQmx errors are negative: 88705 = -88705
                seconds = float(sec_s) if sep2 else None
                if not sep or idx < 0 or (seconds is not None and not 0 < seconds < 3600):
                    raise ValueError
                if code not in INJECTABLE_CODES:
                    raise ConfigError(f"fault option inject={value!r}: code {code} is not injectable "
                                      f"(one of {', '.join(str(c) for c in INJECTABLE_CODES)})")
                faults.append(inject(code, idx, buffer_seconds_hint=buffer_seconds, seconds=seconds))
            elif key in ("stall", "unplug", "freeze-at"):
                idx_s, sep, sec_s = value.partition(":")
                idx, sec = int(idx_s), float(sec_s)
                if not sep or idx < 0 or not 0 < sec < 3600:
                    raise ValueError
                faults.append({"stall": Stall, "unplug": Unplug, "freeze-at": Freeze}[key](idx, sec))
            elif key == "dead-channel":
                k = int(value)
                if not 0 <= k < 32:
                    raise ValueError
                dead.append(k)
            elif key == "seed":
                kw["seed"] = int(value)
            elif key == "rate-drift-ppm":
                kw["rate_drift_ppm"] = float(value)
            elif key == "settling-tau-s":
                kw["settling_tau_s"] = float(value)
            else:
                raise ConfigError(f"fault option {key!r}: unknown (inject, stall, unplug, freeze-at, dead-channel, "
                                  "seed, rate-drift-ppm, settling-tau-s)")
        except ConfigError:
            raise
        except ValueError:
            raise ConfigError(f"fault option {key}={value!r}: expected "
                              + ("CODE:INDEX[:SECONDS]" if key == "inject"
                                 else "INDEX:SECONDS" if key in ("stall", "unplug", "freeze-at")
                                 else "a number")) from None
    return dict(faults=faults, dead_channels=tuple(dead), **kw)


def open_ni_source(cfg: RecordingConfig, daq: str, *, take_over: bool = False, waveform=None, **source_kw):
    """An :class:`logger.nidaq.NidaqSource` for ``--daq`` (``local``/``""``, ``grpc://…``, ``sim://…``); not opened."""
    from .nidaq import NidaqSource, parse_address

    daq = daq or cfg.daq.address
    if daq == "local":
        daq = ""
    if not daq.startswith(SIM_PREFIX):
        if waveform is not None:
            raise ConfigError("a waveform only applies to the sim:// fake")
        parse_address(daq)
        return NidaqSource(cfg, address=daq, take_over=take_over, **source_kw)
    from .sim_daq import FakeDaqServer

    query = urlsplit(daq).query
    opts = fake_options(parse_qsl(query, keep_blank_values=True), buffer_seconds=cfg.daq.buffer_seconds)
    server = FakeDaqServer(waveform=waveform, **opts).start()
    try:
        return NidaqSource(cfg, address="grpc://" + server.address, take_over=take_over, owned=[server], **source_kw)
    except BaseException:
        server.stop()
        raise
