"""Bad scenario input (issue 15): every value checked where it enters, one line naming the field,
exit 2; never a traceback, never a hang.

The catalogue in ``scenario_cases.py`` is asserted case by case; a property-based test
(hypothesis) then generates valid scenarios around quick.toml with small sizes and mutated or
garbage ones, loads them through the library, and a handful through the real command line.
"""

from __future__ import annotations

import copy
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from isac_mission import ScenarioError, load_scenario, parse_scenario
from isac_mission.model import scenario as S
from isac_mission.solution import Solution

from scenario_cases import CASES, to_toml

ROOT = Path(__file__).resolve().parents[1]
CLI_TIMEOUT_S = 300      # the bound past which a run counts as a hang

#: What a one-line message may start with after "<file>: ": a field of the schema, an unknown
#: key (quoted unless plain), or a file-level problem.
FIELD_START = re.compile(r"^(name|origin|radio|uav|users|sensing|search|<file>|'|\"|not UTF-8 text|"
                         r"not valid TOML|file is larger than|cannot read|[A-Za-z0-9_-]+: unknown key)")


def assert_one_line_naming_a_field(message: str, where: str) -> None:
    assert "\n" not in message and "\r" not in message, repr(message)
    assert message.startswith(f"{where}: "), message
    assert FIELD_START.match(message[len(where) + 2:]), message
    assert len(message) < 1000, message


def assert_valid(sc: S.Scenario) -> None:
    """A returned Scenario is finite and inside every limit."""
    for v in (sc.spacing_wavelengths, sc.max_power_w, sc.ref_gain, sc.noise_w, sc.gamma,
              sc.altitude_m, sc.max_speed_mps, sc.duration_s, sc.search_step_m, *sc.origin):
        assert math.isfinite(v), sc
    for arr in (sc.users_m, sc.alpha, sc.targets_m, sc.start_m, sc.end_m, sc.search_x_m, sc.search_y_m):
        assert np.all(np.isfinite(arr))
    assert sc.gamma >= 0 and sc.noise_w > 0 and sc.ref_gain > 0 and sc.max_power_w > 0
    assert 1 <= sc.M <= S.MAX_ANTENNAS and 1 <= sc.K <= S.MAX_USERS
    assert 1 <= sc.J <= S.MAX_SENSING_POINTS and 1 <= sc.slots <= S.MAX_SLOTS
    assert sc.slots * (sc.K + sc.J) * sc.M <= S.MAX_CHANNEL_ENTRIES
    assert len(sc.search_grid()) <= S.MAX_SEARCH_POINTS


# ------------------------------------------------------------------------------- the catalogue

@pytest.mark.parametrize("case", CASES, ids=[f"{c.category}:{c.label}" for c in CASES])
def test_catalogue_case_is_refused_naming_the_field_or_accepted(case, quick_toml, tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_bytes(case.content(quick_toml))
    if case.field is None:
        assert_valid(load_scenario(path))
        return
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert_one_line_naming_a_field(msg, str(path))
    assert case.field in msg, msg


def test_a_million_users_are_refused_before_their_items_are_validated(quick_toml):
    d = copy.deepcopy(quick_toml)
    d["users"] = [{"position_m": [500.0, 300.0]}] * 1_000_000
    with pytest.raises(ScenarioError, match=r"users: 1000000 entries, more than MAX_USERS = 100$"):
        parse_scenario(d)


def test_replace_keeps_the_size_limits(quick):
    with pytest.raises(ScenarioError, match=r"radio\.antennas: .*MAX_ANTENNAS"):
        quick.replace(antennas=S.MAX_ANTENNAS + 1)
    with pytest.raises(ScenarioError, match=r"uav\.slots: .*MAX_SLOTS"):
        quick.replace(slots=S.MAX_SLOTS + 1, duration_s=S.MAX_DURATION_S)
    with pytest.raises(ScenarioError, match="MIN_SLOT_S"):
        quick.replace(slots=S.MAX_SLOTS)
    assert quick.replace(antennas=S.MAX_ANTENNAS).M == S.MAX_ANTENNAS


def test_search_grid_at_the_limit_is_accepted(quick_toml):
    """The paper's 1 km square at the finest step the limit allows loads; one step finer does not."""
    d = copy.deepcopy(quick_toml)
    d["uav"]["duration_s"] = 8.0            # the paper's 1 s slots: 30 m flight steps
    d["search"] = {"area_m": {"x": [0.0, 1000.0], "y": [0.0, 1000.0]}, "step_m": 4.5}
    assert 222 * 223 <= len(parse_scenario(d).search_grid()) <= S.MAX_SEARCH_POINTS
    d["search"]["step_m"] = 4.4
    with pytest.raises(ScenarioError, match="MAX_SEARCH_POINTS"):
        parse_scenario(d)


def test_cli_prints_markup_in_messages_literally(quick_toml, tmp_path):
    d = copy.deepcopy(quick_toml)
    d["search"]["area_m"]["x"] = [700.0, 300.0]
    d["radio"]["[/x]"] = 1
    path = tmp_path / "s.toml"
    path.write_text(to_toml(d))
    r = run_cli("check", path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert "radio.'[/x]': unknown key" in r.stderr
    assert "x must be [min, max] with min <= max" in r.stderr


# ------------------------------------------------------------------------------ property-based

def _coord(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False).map(lambda v: round(v, 1))


@st.composite
def valid_scenarios(draw, search_step=st.sampled_from([25.0, 50.0, 100.0])) -> dict:
    """Scenario tables around quick.toml with small sizes (K <= 4, M <= 8, J <= 9, N <= 8)."""
    slots = draw(st.integers(1, 8))
    users = [{"position_m": [draw(_coord(320, 680)), draw(_coord(220, 680))],
              "weight": draw(st.sampled_from([0.0, 0.5, 1.0, 2.0]))}
             for _ in range(draw(st.integers(1, 4)))]
    users[0]["weight"] = 1.0
    if draw(st.booleans()):
        x0, y0 = draw(_coord(400, 560)), draw(_coord(560, 640))
        sensing = {"area_m": {"x": [x0, x0 + draw(_coord(0, 80))], "y": [y0, y0 + draw(_coord(0, 40))]},
                   "grid": [draw(st.integers(1, 3)), draw(st.integers(1, 3))]}
    else:
        sensing = {"points_m": [[draw(_coord(400, 600)), draw(_coord(550, 650))]
                                for _ in range(draw(st.integers(1, 4)))]}
    data = {
        "name": draw(st.sampled_from(["quick", "q [/x] :smile:", "名前", "a b.c-d"])),
        "origin": {"lat_deg": draw(_coord(-60, 60)), "lon_deg": draw(_coord(-170, 170)),
                   "alt_amsl_m": draw(_coord(0, 500))},
        "radio": {"antennas": draw(st.integers(1, 8)),
                  "spacing_wavelengths": draw(st.sampled_from([0.25, 0.5, 1.0])),
                  "max_power_w": draw(st.sampled_from([0.1, 0.5, 2.0])),
                  "ref_gain_db": -60.0, "noise_dbm": draw(st.sampled_from([-110.0, -100.0])),
                  "gamma_db": draw(st.sampled_from([-math.inf, -60.0, -50.0, -43.0, -38.0]))},
        "uav": {"altitude_m": draw(st.sampled_from([50.0, 100.0, 200.0])),
                "max_speed_mps": draw(st.sampled_from([10.0, 30.0])),
                "start_m": [draw(_coord(350, 650)), draw(_coord(300, 650))],
                "end_m": [draw(_coord(350, 650)), draw(_coord(300, 650))],
                "duration_s": slots * draw(st.sampled_from([1.0, 2.0, 4.0])), "slots": slots},
        "users": users,
        "sensing": sensing,
        "search": {"area_m": {"x": [300.0, 700.0], "y": [200.0, 700.0]}, "step_m": draw(search_step)},
    }
    return data


GARBAGE = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 5e-324, 0.0, -1.0, 0, -1,
                     10**30, -(10**30), 10**4, 10**6, True, False, "", "[/x]", "[bold red]x",
                     ":smile:", "a\nb", "six", [], {}, [1.0], [math.nan, 0.0], [1e12, -1e12],
                     [[0.0, 0.0]], [100_000, 100_000], {"x": [1.0, 0.0]}, 1e-6]),
    st.text(max_size=20), st.integers(), st.floats(),
    st.lists(st.floats(), max_size=3),
)
KEYS = st.one_of(st.sampled_from(["[/x]", "[bold]", "a\nb", "antenas", "", "x" * 200]), st.text(max_size=10))


def _paths(node, prefix=()):
    """Every (path, value) of nested dicts and lists, tables included."""
    yield prefix, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated_scenarios(draw) -> dict:
    """A valid scenario with one to three edits: a value replaced by garbage, a key removed,
    an unknown key added, or a size set huge."""
    data = draw(valid_scenarios())
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p, _ in _paths(data) if p]
        path = draw(st.sampled_from(paths))
        parent = data
        for p in path[:-1]:
            parent = parent[p]
        action = draw(st.sampled_from(["garbage", "garbage", "delete", "unknown", "huge"]))
        if action == "garbage":
            parent[path[-1]] = draw(GARBAGE)
        elif action == "delete" and isinstance(parent, dict):
            del parent[path[-1]]
        elif action == "unknown" and isinstance(parent, dict):
            parent[draw(KEYS)] = draw(GARBAGE)
        elif all(isinstance(data.get(k), dict) for k in ("radio", "uav", "search")):
            _make_huge(data, draw(st.sampled_from(["antennas", "grid", "step", "area", "slots",
                                                   "duration", "users"])))
        if not all(isinstance(data.get(k), t) for k, t in
                   (("radio", dict), ("uav", dict), ("search", dict), ("sensing", dict), ("users", list))):
            break
    return data


def _make_huge(data: dict, which: str) -> None:
    """Set one size far beyond its limit (the tables it needs are intact: checked by the caller)."""
    huge = {
        "antennas": ("radio", "antennas", 10**4),
        "grid": (None, "sensing", {"area_m": {"x": [0.0, 1.0], "y": [0.0, 1.0]}, "grid": [10**5, 10**5]}),
        "step": ("search", "step_m", 1e-6),
        "area": ("search", "area_m", {"x": [-1e12, 1e12], "y": [-1e12, 1e12]}),
        "slots": ("uav", "slots", 10**6),
        "duration": ("uav", "duration_s", 1e12),
        "users": (None, "users", [{"position_m": [500.0, 300.0]}] * 200),
    }
    table, key, value = huge[which]
    (data if table is None else data[table])[key] = value


@st.composite
def corrupted_bytes(draw) -> bytes:
    """A valid scenario file with bytes broken: truncated, a byte replaced, a byte inserted."""
    raw = to_toml(draw(valid_scenarios())).encode()
    i = draw(st.integers(0, len(raw) - 1))
    how = draw(st.sampled_from(["truncate", "replace", "insert"]))
    if how == "truncate":
        return raw[:i]
    b = bytes([draw(st.integers(0, 255))])
    return raw[:i] + b + raw[i + (how == "replace"):]


def _load_outcome(path: Path) -> S.Scenario | None:
    try:
        sc = load_scenario(path)
    except ScenarioError as exc:
        assert_one_line_naming_a_field(str(exc), str(path))
        return None
    assert_valid(sc)
    return sc


PROPERTY = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                    HealthCheck.function_scoped_fixture, HealthCheck.data_too_large])


@PROPERTY
@given(valid_scenarios())
def test_generated_valid_scenarios_load_with_the_values_written(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("valid") / "s.toml"
    path.write_text(to_toml(data))
    sc = _load_outcome(path)
    assert sc is not None
    assert sc.M == data["radio"]["antennas"] and sc.K == len(data["users"])
    assert sc.slots == data["uav"]["slots"]
    np.testing.assert_allclose(sc.start_m, data["uav"]["start_m"])


@PROPERTY
@given(st.one_of(mutated_scenarios(), st.dictionaries(KEYS, GARBAGE, max_size=4)))
def test_mutated_scenarios_load_or_fail_with_one_line_naming_a_field(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("mutated") / "s.toml"
    try:
        text = to_toml(data)
    except TypeError:           # not expressible as TOML (no null): nothing to write
        return
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    _load_outcome(path)


@PROPERTY
@given(corrupted_bytes())
def test_corrupted_files_load_or_fail_with_one_line(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("bytes") / "s.toml"
    path.write_bytes(raw)
    _load_outcome(path)


# ---------------------------------------------------------------------------- the real CLI

def run_cli(*args) -> subprocess.CompletedProcess:
    env = dict(os.environ, ISAC_NO_PROGRESS="1")
    return subprocess.run([sys.executable, "-m", "isac_mission.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=CLI_TIMEOUT_S, env=env)


def assert_cli_outcome(r: subprocess.CompletedProcess, out_dir: Path | None) -> None:
    """Exit 0 (with a verified solution when ``out_dir`` is given) or exit 2 with one line."""
    assert "Traceback" not in r.stderr, r.stderr
    if r.returncode == 0:
        if out_dir is not None:
            sol = Solution.load(out_dir)
            assert sol.violations() == [], sol.violations()
        return
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr


CLI = settings(max_examples=2, deadline=None, suppress_health_check=[HealthCheck.too_slow,
               HealthCheck.function_scoped_fixture])


@CLI
@given(valid_scenarios(search_step=st.just(50.0)))
def test_cli_plan_of_a_generated_scenario_is_verified_or_refused(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("cli")
    (d / "s.toml").write_text(to_toml(data))
    r = run_cli("plan", d / "s.toml", "--mode", "hover", "--workers", "1", "--out", d / "out")
    assert_cli_outcome(r, d / "out")


@settings(CLI, max_examples=3)
@given(st.one_of(mutated_scenarios(), corrupted_bytes()))
def test_cli_check_of_garbage_exits_2_with_one_line(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("cli")
    raw = data if isinstance(data, bytes) else to_toml(data).encode()
    (d / "s.toml").write_bytes(raw)
    r = run_cli("check", d / "s.toml", "--workers", "1")
    assert_cli_outcome(r, None)
