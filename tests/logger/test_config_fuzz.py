"""Seeded fuzz of the recording configuration (issue 23): mutations of logger/default.toml —
wrong types, nan/inf, negatives, huge and tiny values, missing and extra keys, odd strings —
give exit 0 (a valid configuration records) or exit 2 (one line naming the field), never 3."""

import copy
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from logger import ConfigError
from logger.config import load_config
from processing.cli import main

@pytest.fixture(autouse=True)
def _no_handler_left_behind():
    """main() in-process installs its stderr handler (captured here): remove it afterwards."""
    import logging

    yield
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_carbody", False):
            root.removeHandler(h)


DEFAULT = tomllib.loads((Path(__file__).resolve().parents[2] / "logger" / "default.toml").read_text("utf-8"))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(doc: dict) -> str:
    lines = []
    for name, sec in doc.items():
        if isinstance(sec, list) and sec and all(isinstance(x, dict) for x in sec):
            for item in sec:
                lines.append(f"[[{name}]]")
                lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in item.items()]
        elif isinstance(sec, dict):
            lines.append(f"[{name}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in sec.items()]
        else:
            lines.insert(0, f"{json.dumps(name)} = {_toml_value(sec)}")
    return "\n".join(lines) + "\n"


def _tables(doc):
    out = []
    for name, sec in doc.items():
        if isinstance(sec, dict):
            out.append(sec)
        elif isinstance(sec, list):
            out += [x for x in sec if isinstance(x, dict)]
    return out


def mutate(rng: np.random.Generator) -> dict:
    doc = copy.deepcopy(DEFAULT)
    for _ in range(int(rng.integers(1, 4))):
        tables = _tables(doc)
        kind = int(rng.integers(0, 12))
        if kind == 10:  # a whole section missing, or odd channel lists
            choice = int(rng.integers(0, 3))
            if choice == 0 and doc:
                doc.pop(list(doc)[int(rng.integers(0, len(doc)))])
            elif choice == 1:
                doc["channels"] = []
            else:
                doc["channels"] = [dict(DEFAULT["channels"][0], name=f"c{i}", physical_channel=f"cDAQ1Mod1/ai{i}") for i in range(int(rng.integers(2, 7)))]
            continue
        if not tables:
            continue
        t = tables[int(rng.integers(0, len(tables)))]
        if kind == 11 or not t:  # an extra key
            t[f"bogus_{int(rng.integers(0, 99))}"] = 1
            continue
        key = list(t)[int(rng.integers(0, len(t)))]
        v = t[key]
        num = isinstance(v, (int, float)) and not isinstance(v, bool)
        if kind == 0:
            del t[key]
        elif kind == 1:  # wrong type
            t[key] = [ "x", 7, 1.5, True, [1, 2], {"a": 1}, ""][int(rng.integers(0, 7))]
        elif kind == 2:
            t[key] = [math.nan, math.inf, -math.inf][int(rng.integers(0, 3))]
        elif kind == 3:
            t[key] = (-abs(v) - 1) if num else -1
        elif kind == 4:
            t[key] = [1e12, 10**18, 1e300, 2**63 - 1][int(rng.integers(0, 4))]
        elif kind == 5:
            t[key] = [0, 0.0, 1e-9, 1e-300, -0.0][int(rng.integers(0, 5))]
        elif kind == 6 and num:
            t[key] = type(v)(v * float(rng.choice([0.5, 2.0, 10.0, 0.1, -1.0])))
        elif kind == 7:  # odd strings: control, bidi, long, empty
            t[key] = ["", "\x1b[31mred", "a\rb", "\u202eevil", "x" * 5000, "é", "auto", "none", "../../etc"][int(rng.integers(0, 9))]
        elif kind == 8 and isinstance(v, list):
            t[key] = [] if rng.random() < 0.5 else v * 5
        else:
            t[key] = int(rng.integers(-5, 5)) if rng.random() < 0.5 else float(rng.normal() * 1e3)
    return doc


def _run(cases: int, records: int, seed: int, tmp_path, capsys):
    rng = np.random.default_rng(seed)
    outcomes = {0: 0, 2: 0}
    recorded = 0
    for k in range(cases):
        doc = mutate(rng)
        path = tmp_path / f"c{k}.toml"
        path.write_text(to_toml(doc), "utf-8")
        try:
            load_config(path)
        except ConfigError as exc:
            assert "\n" not in str(exc)
            outcomes[2] += 1
            continue
        if recorded >= records:
            continue
        recorded += 1
        rc = main(["record", "--simulate", "--fast", "--duration", "2", "--config", str(path), "--out", str(tmp_path / f"o{k}"), "--quiet"])
        err = capsys.readouterr().err
        assert rc in (0, 2), (k, rc, err, to_toml(doc))
        if rc == 2:
            assert len(err.strip().splitlines()) == 1, err
        outcomes[rc] += 1
    return outcomes, recorded


def test_fifty_mutations_of_the_default_configuration_give_exit_0_or_2(tmp_path, capsys):
    outcomes, recorded = _run(50, 6, 23, tmp_path, capsys)
    assert outcomes[2] >= 20 and recorded >= 3  # the mutations reach both sides


@pytest.mark.slow
def test_five_hundred_mutations_of_the_default_configuration_give_exit_0_or_2(tmp_path, capsys):
    outcomes, recorded = _run(500, 500, 2023, tmp_path, capsys)
    assert outcomes[2] >= 200 and recorded >= 50


@pytest.mark.parametrize("section,key,value,field", [
    ("daq", "sample_rate_hz", 1e12, "daq.sample_rate_hz"),  # MemoryError before
    ("daq", "sample_rate_hz", 0.001, "daq.sample_rate_hz"),
    ("simulation", "seed", -1, "simulation.seed"),  # exit 3 before
    ("gps", "output_latency_s", math.nan, "gps.output_latency_s"),  # accepted, then analyse failed unnamed
    ("daq", "settle_seconds", -5.0, "daq.settle_seconds"),
    ("daq", "watchdog_seconds", math.nan, "daq.watchdog_seconds"),
    ("daq", "buffer_seconds", -5.0, "daq.buffer_seconds"),
    ("recorder", "min_free_bytes", -1, "recorder.min_free_bytes"),
])
def test_the_reported_values_are_refused_with_their_field(tmp_path, section, key, value, field):
    doc = copy.deepcopy(DEFAULT)
    doc[section][key] = value
    p = tmp_path / "c.toml"
    p.write_text(to_toml(doc), "utf-8")
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config(p)


def test_every_numeric_field_has_a_range():
    from logger.config import NUMERIC_RANGES, numeric_fields

    assert set(numeric_fields()) == set(NUMERIC_RANGES)
