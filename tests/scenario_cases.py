"""Catalogue of bad (and borderline good) scenario files, by category (issue 15).

Shared by ``tests/test_scenario_input.py`` (each case asserted) and
``benchmarks/bench_scenario_input.py`` (each case run through ``isac-mission check``, table in
benchmarks/RESULTS.md). A case turns the parsed quick.toml into the content of a scenario file:
a dict (written as TOML by :func:`to_toml`) or raw bytes. ``field`` is what the one-line error
must name, or None when the file is valid.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from typing import Any, Callable

from isac_mission.model import scenario as S


def to_toml(data: dict) -> str:
    """TOML text for a dict of tables, lists and scalars (inline tables, one key per line)."""
    def key(k: str) -> str:
        return json.dumps(k, ensure_ascii=False)

    def value(v: Any) -> str:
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
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + "}"
        raise TypeError(f"no TOML form for {type(v).__name__}")

    return "".join(f"{key(k)} = {value(v)}\n" for k, v in data.items())


@dataclass(frozen=True)
class Case:
    category: str
    label: str
    make: Callable[[dict], dict | bytes]
    field: str | None          # what the message names; None = the file is valid
    #: False: only loaded, never planned (M = 64 needs the large-array beam method: with the cone
    #: methods one location takes minutes, and `check` over the grid was killed for memory).
    plannable: bool = True

    def content(self, base: dict) -> bytes:
        out = self.make(copy.deepcopy(base))
        return out if isinstance(out, bytes) else to_toml(out).encode()


def _set(path: str | tuple, value: Any) -> Callable[[dict], dict]:
    """Set ``"a.b[1].c"`` (or a tuple of keys and list indices) to ``value``."""
    if isinstance(path, str):
        path = tuple(int(p[1:-1]) if p.startswith("[") else p
                     for p in path.replace("[", ".[").split("."))

    def make(d: dict) -> dict:
        node: Any = d
        for p in path[:-1]:
            node = node[p] if isinstance(p, int) else node.setdefault(p, {})
        node[path[-1]] = value
        return d
    return make


def _text(edit: Callable[[str], str | bytes]) -> Callable[[dict], bytes]:
    def make(d: dict) -> bytes:
        out = edit(to_toml(d))
        return out if isinstance(out, bytes) else out.encode()
    return make


def _far_users(d: dict) -> dict:
    d.pop("search")
    d["users"][0]["position_m"] = [-90_000.0, -90_000.0]
    return d


def _nested(depth: int) -> Callable[[str], str]:
    return lambda t: t + "deep = " + "[" * depth + "]" * depth + "\n"


NAN, INF = math.nan, math.inf

CASES: list[Case] = [
    # --- encoding and syntax
    Case("encoding", "Latin-1 byte in a string", _text(lambda t: t.encode().replace(b'"quick"', b'"caf\xe9"')), "UTF-8"),
    Case("encoding", "UTF-16 file", _text(lambda t: t.encode("utf-16")), "UTF-8"),
    Case("encoding", "UTF-8 with BOM (accepted)", _text(lambda t: "\ufeff" + t), None),
    Case("encoding", "NUL byte", _text(lambda t: t.replace("quick", "qu\x00ick")), "TOML"),
    Case("encoding", "truncated mid-table", _text(lambda t: t[: len(t) // 2]), "TOML"),
    Case("encoding", f"file over {S.MAX_SCENARIO_BYTES} bytes", _text(lambda t: t + "#" * S.MAX_SCENARIO_BYTES), "MAX_SCENARIO_BYTES"),
    Case("encoding", "arrays nested 100000 deep", _text(_nested(100_000)), "nested too deeply"),
    Case("encoding", "integer literal of 5000 digits", _text(lambda t: t.replace('"antennas" = 6', '"antennas" = 1' + "0" * 5000)), "TOML"),
    # --- rich markup and control characters in keys and values
    Case("markup", "unknown key '[/x]'", _set(("radio", "[/x]"), 1), "radio.'[/x]'"),
    Case("markup", "unknown key '[bold red]x[/]'", _set(("[bold red]x[/]",), 1), "'[bold red]x[/]'"),
    Case("markup", "search x = [max, min] (message keeps '[min, max]')", _set("search.area_m.x", [700.0, 300.0]), "must be [min, max] with min <= max"),
    Case("markup", "name '[/x] :smile:' (accepted, printed literally)", _set("name", "[/x] :smile:"), None),
    Case("markup", "key with a newline", _set(("uav", "a\nb"), 1), "uav.'a\\nb'"),
    Case("markup", "name with a newline", _set("name", "a\nb"), "name"),
    Case("markup", "gamma_db = '[/x]'", _set("radio.gamma_db", "[/x]"), "radio.gamma_db"),
    # --- NaN and infinities
    Case("nan-inf", "gamma_db = nan", _set("radio.gamma_db", NAN), "radio.gamma_db"),
    Case("nan-inf", "gamma_db = +inf", _set("radio.gamma_db", INF), "radio.gamma_db"),
    Case("nan-inf", "gamma_db = -inf (accepted: Gamma = 0)", _set("radio.gamma_db", -INF), None),
    Case("nan-inf", "max_power_w = nan", _set("radio.max_power_w", NAN), "radio.max_power_w"),
    Case("nan-inf", "noise_dbm = -inf", _set("radio.noise_dbm", -INF), "radio.noise_dbm"),
    Case("nan-inf", "ref_gain_db = nan", _set("radio.ref_gain_db", NAN), "radio.ref_gain_db"),
    Case("nan-inf", "spacing_wavelengths = inf", _set("radio.spacing_wavelengths", INF), "radio.spacing_wavelengths"),
    Case("nan-inf", "altitude_m = nan", _set("uav.altitude_m", NAN), "uav.altitude_m"),
    Case("nan-inf", "max_speed_mps = inf", _set("uav.max_speed_mps", INF), "uav.max_speed_mps"),
    Case("nan-inf", "duration_s = nan", _set("uav.duration_s", NAN), "uav.duration_s"),
    Case("nan-inf", "start_m = [nan, 0]", _set("uav.start_m", [NAN, 525.0]), "uav.start_m[0]"),
    Case("nan-inf", "user position [0, inf]", _set("users[1].position_m", [500.0, INF]), "users[1].position_m[1]"),
    Case("nan-inf", "user weight nan", _set("users[0].weight", NAN), "users[0].weight"),
    Case("nan-inf", "sensing points_m with nan", _set("sensing", {"points_m": [[NAN, 600.0]]}), "sensing.points_m[0][0]"),
    Case("nan-inf", "search step_m = inf", _set("search.step_m", INF), "search.step_m"),
    Case("nan-inf", "origin lat_deg = nan", _set("origin.lat_deg", NAN), "origin.lat_deg"),
    Case("nan-inf", "literal 1e400 (overflows to inf)", _text(lambda t: t.replace('"max_power_w" = 0.5', '"max_power_w" = 1e400')), "radio.max_power_w"),
    # --- sizes
    Case("sizes", "antennas = 10000", _set("radio.antennas", 10_000), "MAX_ANTENNAS"),
    Case("sizes", f"antennas = {S.MAX_ANTENNAS} (accepted)", _set("radio.antennas", S.MAX_ANTENNAS), None, plannable=False),
    Case("sizes", f"{3 * (S.MAX_USERS // 3 + 1)} users", lambda d: {**d, "users": d["users"] * (S.MAX_USERS // 3 + 1)}, "MAX_USERS"),
    Case("sizes", "sensing grid 100000 x 100000", _set("sensing.grid", [100_000, 100_000]), "MAX_SENSING_POINTS"),
    Case("sizes", f"{S.MAX_SENSING_POINTS + 1} explicit sensing points", _set("sensing", {"points_m": [[500.0, 600.0]] * (S.MAX_SENSING_POINTS + 1)}), "MAX_SENSING_POINTS"),
    Case("sizes", "search step_m = 1e-6", _set("search.step_m", 1e-6), "MIN_SEARCH_STEP_M"),
    Case("sizes", "search step_m = 0.05 over 400 x 500 m", _set("search.step_m", 0.05), "MAX_SEARCH_POINTS"),
    Case("sizes", "one-point search area, step_m = 1e-300 (P1's compass search never ended)",
         lambda d: _set("uav.end_m", [450.0, 525.0])(
             _set("search", {"area_m": {"x": [450.0, 450.0], "y": [525.0, 525.0]}, "step_m": 1e-300})(d)),
         "MIN_SEARCH_STEP_M"),
    Case("sizes", "search area 10^12 m", _set("search.area_m.x", [-1e12, 1e12]), "MAX_COORDINATE_M"),
    Case("sizes", "search area 200 km at 20 m", _set("search.area_m", {"x": [-1e5, 1e5], "y": [-1e5, 1e5]}), "MAX_SEARCH_POINTS"),
    Case("sizes", "no [search], a user 90 km away", _far_users, "MAX_SEARCH_POINTS"),
    Case("sizes", "slots = 10^6", _set("uav.slots", 1_000_000), "MAX_SLOTS"),
    Case("sizes", "duration_s = 1e9", _set("uav.duration_s", 1e9), "MAX_DURATION_S"),
    Case("sizes", "slots = 1000 over 16 s (16 ms slots)", _set("uav.slots", 1000), "MIN_SLOT_S"),
    Case("sizes", "flight step 3.6 km over a 2.5 m search grid", lambda d: _set("search.step_m", 2.5)(_set("uav.max_speed_mps", 100.0)(_set("uav.duration_s", 3600.0)(_set("uav.slots", 100)(d)))), "MAX_GRAPH_EDGES"),
    Case("sizes", "1000 slots x 2000 points x 64 antennas", lambda d: _set("sensing.grid", [50, 40])(_set("radio.antennas", 64)(_set("uav.duration_s", 3600.0)(_set("uav.slots", 1000)(d)))), "MAX_CHANNEL_ENTRIES"),
    # --- physical ranges
    Case("ranges", "altitude_m = 0", _set("uav.altitude_m", 0.0), "uav.altitude_m"),
    Case("ranges", "altitude_m = 1e6", _set("uav.altitude_m", 1e6), "ALTITUDE_RANGE_M"),
    Case("ranges", "max_speed_mps = 1e4", _set("uav.max_speed_mps", 1e4), "SPEED_RANGE_MPS"),
    Case("ranges", "max_power_w = 1e6", _set("radio.max_power_w", 1e6), "POWER_RANGE_W"),
    Case("ranges", "max_power_w = 1e-300", _set("radio.max_power_w", 1e-300), "POWER_RANGE_W"),
    Case("ranges", "noise_dbm = 1e300", _set("radio.noise_dbm", 1e300), "NOISE_RANGE_DBM"),
    Case("ranges", "gamma_db = 1e300", _set("radio.gamma_db", 1e300), "GAMMA_RANGE_DB"),
    Case("ranges", "lat_deg = 95", _set("origin.lat_deg", 95.0), "origin.lat_deg"),
    Case("ranges", "user weight 1e9", _set("users[0].weight", 1e9), "MAX_WEIGHT"),
    Case("ranges", "start_m = [1e300, 0]", _set("uav.start_m", [1e300, 0.0]), "MAX_COORDINATE_M"),
    # --- types and structure
    Case("types", "antennas = 'six'", _set("radio.antennas", "six"), "radio.antennas"),
    Case("types", "antennas = 6.0", _set("radio.antennas", 6.0), "radio.antennas"),
    Case("types", "antennas = true", _set("radio.antennas", True), "radio.antennas"),
    Case("types", "start_m = 'x'", _set("uav.start_m", "x"), "uav.start_m"),
    Case("types", "users is a table", _set("users", {"position_m": [0.0, 0.0]}), "users"),
    Case("types", "radio is a number", _set("radio", 3), "radio"),
    Case("types", "name = 1", _set("name", 1), "name"),
]
