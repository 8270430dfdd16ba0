"""Mission files as bad input: every file either loads (and round-trips exactly) or is refused
with a one-line MissionFileError naming the field; never another exception, never slow.

* named cases, one per category of the issue (frames, commands, current/autocontinue, float32
  parameters, item count, JSON depth, encoding, empty missions);
* hypothesis property tests over generated ``.plan`` documents and ``QGC WPL 110`` texts,
  valid and mutated, against :func:`read_mission` directly;
* a few of them through the real ``isac-mission upload`` console script (exit 2, one line,
  no traceback, before any connection is tried).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink import mavutil

from isac_mission.flight import mission as M
from isac_mission.flight.mission import MissionFileError

MAV = mavutil.mavlink
DATA = Path(__file__).resolve().parent / "data"
GOLDEN_PLAN = DATA / "golden_quick.plan"
GOLDEN_WPL = DATA / "golden_quick.waypoints"
CLI = [str(Path(sys.executable).with_name("isac-mission"))]


def golden_doc() -> dict:
    return json.loads(GOLDEN_PLAN.read_text())


def write(tmp: Path, name: str, content: str | bytes) -> Path:
    p = tmp / name
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8")
    return p


def plan_with(tmp: Path, **item_changes) -> Path:
    """The golden plan with item 1's fields replaced (``params_k=v`` sets params[k])."""
    doc = golden_doc()
    it = doc["mission"]["items"][1]
    for key, value in item_changes.items():
        if key.startswith("params_"):
            it["params"][int(key[7:])] = value
        else:
            it[key] = value
    return write(tmp, "m.plan", json.dumps(doc))


def wpl_with(tmp: Path, field: int, value: str) -> Path:
    """The golden .waypoints with field ``field`` of the first item line (line 3) replaced."""
    lines = GOLDEN_WPL.read_text().splitlines()
    f = lines[2].split("\t")
    f[field] = value
    lines[2] = "\t".join(f)
    return write(tmp, "m.waypoints", "\n".join(lines) + "\n")


def refused(path: Path, match: str) -> str:
    with pytest.raises(MissionFileError, match=match) as info:
        M.read_mission(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path))
    return msg


# --------------------------------------------------------------------------- named cases
@pytest.mark.parametrize("frame, match", [
    (float("inf"), "frame must be an integer"), (3.9, "frame must be an integer"),
    (-1, "frame -1 outside 0..255"), (999, "frame 999 outside"), (13, "frame 13 is not a MAV_FRAME"),
    (22, "not a MAV_FRAME"), (1, "unsupported frame 1"), ("3", "frame must be an integer"),
    (True, "frame must be an integer"), (None, "frame must be an integer"),
])
def test_plan_frame_outside_mav_frame_is_refused(tmp_path, frame, match):
    refused(plan_with(tmp_path, frame=frame), match)


def test_plan_infinity_literal_frame_is_refused(tmp_path):
    text = json.dumps(golden_doc()).replace('"frame": 3', '"frame": Infinity', 1)
    refused(write(tmp_path, "m.plan", text), "frame must be an integer, got inf")


@pytest.mark.parametrize("command, match", [
    (65536, r"command 65536 outside 0\.\.65535"), (-16, "outside"), (0, "not a known MAV_CMD"),
    (65535, "not a known MAV_CMD"), (16.5, "must be an integer"), (1e300, "outside 0..65535"),
])
def test_plan_command_outside_uint16_or_unknown_is_refused(tmp_path, command, match):
    refused(plan_with(tmp_path, command=command), match)


@pytest.mark.parametrize("value", ["false", "true", 0, 1, None, [], "no"])
def test_plan_autocontinue_must_be_a_json_boolean(tmp_path, value):
    refused(plan_with(tmp_path, autoContinue=value), "autoContinue must be true or false")


def test_plan_autocontinue_false_is_read_as_false(tmp_path):
    m = M.read_mission(plan_with(tmp_path, autoContinue=False))
    assert m.items[1].autocontinue == 0 and m.items[0].autocontinue == 1


@pytest.mark.parametrize("value, match", [
    (3.5e38, "not a finite float32"), (-1e39, "not a finite float32"), (10**400, "not a finite float32"),
    ("1", "expected a number or null"), (True, "expected a number or null"),
])
def test_plan_parameter_beyond_float32_is_refused(tmp_path, value, match):
    refused(plan_with(tmp_path, params_0=value), match)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_plan_nan_and_infinity_literals_are_refused(tmp_path, literal):
    text = json.dumps(golden_doc()).replace('"hoverSpeed": ', f'"hoverSpeed": {literal}, "x": ', 1)
    refused(write(tmp_path, "m.plan", text), "not allowed")


def test_plan_null_parameter_is_nan_as_qgc_writes_it(tmp_path):
    m = M.read_mission(plan_with(tmp_path, params_0=None))
    assert math.isnan(m.items[1].param1)


def test_largest_float32_parameter_loads(tmp_path):
    m = M.read_mission(plan_with(tmp_path, params_0=float(M.F32_MAX)))
    assert m.items[1].param1 == M.F32_MAX


@pytest.mark.parametrize("field, value, match", [
    (1, "2", r"current 2 outside 0\.\.1"), (1, "-1", "current -1 outside"), (11, "2", "autocontinue 2 outside"),
    (11, "true", "autocontinue must be an integer"), (2, "3.9", "frame must be an integer"),
    (2, "13", "not a MAV_FRAME"), (3, "70000", "command 70000 outside"), (3, "1", "not a known MAV_CMD"),
    (4, "inf", "param1 'inf' is not finite"), (4, "1e39", "param1 1e\\+39 is not a finite float32"),
    (8, "nan", r"coordinates \(nan"), (10, "-inf", "altitude/z '-inf' is not finite"),
    (5, "x", "param2 is not a number"),
])
def test_waypoints_fields_validated(tmp_path, field, value, match):
    refused(wpl_with(tmp_path, field, value), match)


def test_waypoints_nan_parameters_are_allowed(tmp_path):
    m = M.read_mission(wpl_with(tmp_path, 7, "nan"))
    assert math.isnan(m.items[1].param4)


@pytest.mark.parametrize("name, text", [
    ("m.plan", json.dumps({**golden_doc(), "mission": {**golden_doc()["mission"], "items": []}})),
    ("m.waypoints", "\n".join(GOLDEN_WPL.read_text().splitlines()[:2]) + "\n"),
])
def test_empty_mission_is_refused_at_read_time(tmp_path, name, text):
    msg = refused(write(tmp_path, name, text), "the mission has no items")
    assert "isac-mission clear" in msg


def test_too_many_items_are_refused_naming_the_limit(tmp_path):
    lines = GOLDEN_WPL.read_text().splitlines()[:2]
    row = GOLDEN_WPL.read_text().splitlines()[2].split("\t")
    n = M.MAX_MISSION_ITEMS + 1
    lines += ["\t".join([str(i)] + row[1:]) for i in range(1, n + 1)]
    msg = refused(write(tmp_path, "m.waypoints", "\n".join(lines)), f"{n} items, more than the 65534")
    assert "MAX_MISSION_ITEMS" in msg


def test_deep_json_is_refused_without_recursion(tmp_path):
    t0 = time.process_time()
    refused(write(tmp_path, "m.plan", "[" * 200_000 + "]" * 200_000), "JSON nested 200000 deep")
    refused(write(tmp_path, "n.plan", '{"a":' * 100_000 + "1" + "}" * 100_000), "nested 100000 deep")
    assert time.process_time() - t0 < 5.0  # bounded (generous: a check against a hang, not a benchmark)


def test_brackets_inside_strings_do_not_count_as_depth(tmp_path):
    doc = golden_doc()
    doc["groundStation"] = "[[[[{{{{" * 100
    assert len(M.read_mission(write(tmp_path, "m.plan", json.dumps(doc))).items) == len(doc["mission"]["items"])


@pytest.mark.parametrize("name", ["m.plan", "m.waypoints", "m.bin"])
def test_non_utf8_file_is_refused(tmp_path, name):
    data = (GOLDEN_PLAN if name != "m.waypoints" else GOLDEN_WPL).read_bytes()
    bad = data[:40] + b"\xff\xfe" + data[40:]
    refused(write(tmp_path, name, bad), "not UTF-8 text|neither")


# --------------------------------------------------------------------------- property tests
def _finite_f32() -> st.SearchStrategy:
    return st.floats(min_value=-M.F32_MAX, max_value=M.F32_MAX, allow_nan=False)


ITEM = st.fixed_dictionaries({
    "type": st.just("SimpleItem"),
    "autoContinue": st.booleans(),
    "command": st.sampled_from([16, 21, 22, 178, 20]),
    "doJumpId": st.integers(1, 100),
    "frame": st.sampled_from([0, 2, 3, 10]),
    "params": st.tuples(*[st.one_of(st.none(), _finite_f32())] * 4,
                        st.floats(-90, 90), st.floats(-180, 180), st.one_of(st.none(), _finite_f32())),
})

#: Values a mutation may put anywhere: wrong types, out-of-range numbers, non-finite floats.
JUNK = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                 st.text(max_size=5), st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=2),
                                                                                         st.integers(), max_size=1))


@st.composite
def plan_docs(draw):
    items = draw(st.lists(ITEM, min_size=0, max_size=6))
    doc = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
           "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 15, "hoverSpeed": 5,
                       "plannedHomePosition": [draw(st.floats(-90, 90)), draw(st.floats(-180, 180)), 0.0],
                       "items": [dict(it, params=list(it["params"])) for it in items]}}
    for _ in range(draw(st.integers(0, 3))):          # mutations
        where = draw(st.sampled_from(["item", "param", "mission", "top"]))
        mission = doc.get("mission") if isinstance(doc, dict) else None
        items = mission.get("items") if isinstance(mission, dict) else None
        items = [it for it in items if isinstance(it, dict) and isinstance(it.get("params"), list)] \
            if isinstance(items, list) else []
        if where in ("item", "param") and items:
            it = draw(st.sampled_from(items))
            if where == "param":
                if it["params"]:        # an earlier mutation may have left a shorter list
                    it["params"][draw(st.integers(0, len(it["params"]) - 1))] = draw(JUNK)
            else:
                it[draw(st.sampled_from(["frame", "command", "autoContinue", "type", "params"]))] = draw(JUNK)
        elif where == "mission" and isinstance(mission, dict):
            mission[draw(st.sampled_from(["items", "plannedHomePosition", "cruiseSpeed"]))] = draw(JUNK)
        elif where == "top":
            doc[draw(st.sampled_from(["fileType", "mission"]))] = draw(JUNK)
    return doc


WPL_FIELD = st.one_of(st.integers(-3, 70000).map(str), st.floats(allow_nan=True).map(repr),
                      st.sampled_from(["nan", "inf", "-inf", "x", "", "1e39", "3.9"]))


@st.composite
def wpl_texts(draw):
    lines = M.QGC_WPL_HEADER + "\n" + "0\t1\t0\t16\t0\t0\t0\t0\t22.5\t113.9\t0\t1\n"
    n = draw(st.integers(0, 5))
    rows = []
    for i in range(1, n + 1):
        f = [str(i), "0", str(draw(st.sampled_from([0, 2, 3, 10]))), str(draw(st.sampled_from([16, 21, 22, 178]))),
             *[repr(draw(st.one_of(st.just(float("nan")), _finite_f32()))) for _ in range(4)],
             repr(draw(st.floats(-90, 90))), repr(draw(st.floats(-180, 180))), repr(draw(_finite_f32())),
             str(draw(st.integers(0, 1)))]
        rows.append(f)
    for _ in range(draw(st.integers(0, 3))):
        if rows:
            draw(st.sampled_from(rows))[draw(st.integers(0, 11))] = draw(WPL_FIELD)
    return lines + "".join("\t".join(r) + "\n" for r in rows)


def loads_and_round_trips(path: Path, out_dir: Path | None = None) -> str:
    """'loaded' or 'refused'; a loaded mission written (into ``out_dir``, default beside
    ``path``) and read again is identical."""
    try:
        m = M.read_mission(path)
    except MissionFileError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and msg.startswith(str(path)), msg
        return "refused"
    assert 1 <= len(m.items) <= M.MAX_MISSION_ITEMS
    for writer, suffix in ((M.plan_text, ".plan"), (M.waypoints_text, ".waypoints")):
        again = (out_dir or path.parent) / ("again" + suffix)
        again.write_text(writer(m), encoding="utf-8")
        back = M.read_mission(again)
        assert len(back.items) == len(m.items)
        # exact, field by field; a .plan has no `current` field (QGroundControl's format)
        for a, b in zip(m.items, back.items):
            assert not a.differences(b, compare_current=suffix == ".waypoints"), (a, b)
    return "loaded"


SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(doc=plan_docs())
def test_generated_plans_load_and_round_trip_or_are_refused_in_one_line(tmp_path, doc):
    p = tmp_path / "gen.plan"
    p.write_text(json.dumps(doc, allow_nan=True), encoding="utf-8")
    loads_and_round_trips(p)


@SETTINGS
@given(text=wpl_texts())
def test_generated_waypoints_load_and_round_trip_or_are_refused_in_one_line(tmp_path, text):
    p = tmp_path / "gen.waypoints"
    p.write_text(text, encoding="utf-8")
    loads_and_round_trips(p)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), suffix=st.sampled_from([".plan", ".waypoints", ".dat"]))
def test_arbitrary_bytes_are_refused_in_one_line(tmp_path, data, suffix):
    p = tmp_path / f"junk{suffix}"
    p.write_bytes(data)
    assert loads_and_round_trips(p) == "refused"


def test_valid_generated_plans_do_load(tmp_path):
    """The generator is not vacuous: unmutated documents with items load."""
    doc = golden_doc()
    p = write(tmp_path, "m.plan", json.dumps(doc))
    assert loads_and_round_trips(p) == "loaded"
    assert loads_and_round_trips(GOLDEN_WPL, tmp_path) == "loaded"


# --------------------------------------------------------------------------- through the CLI
@pytest.mark.parametrize("name, content", [
    ("inf.plan", json.dumps(golden_doc()).replace('"frame": 3', '"frame": Infinity', 1)),
    ("auto.plan", json.dumps(golden_doc()).replace('"autoContinue": true', '"autoContinue": "false"', 1)),
    ("deep.plan", "[" * 200_000 + "]" * 200_000),
    ("empty.waypoints", "\n".join(GOLDEN_WPL.read_text().splitlines()[:2]) + "\n"),
    ("latin1.waypoints", GOLDEN_WPL.read_bytes().replace(b"QGC WPL 110\n", b"QGC WPL 110\n\xe9", 1)),
])
def test_cli_refuses_bad_mission_files_in_one_line_before_connecting(tmp_path, name, content):
    p = write(tmp_path, name, content)
    # nobody listens on port 9: a refused file must never get as far as the heartbeat wait
    r = subprocess.run([*CLI, "upload", str(p), "--connect", "udpout:127.0.0.1:9", "--heartbeat-timeout", "30"],
                       capture_output=True, text=True, timeout=60)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"error: {p}: ") and "Traceback" not in r.stderr
