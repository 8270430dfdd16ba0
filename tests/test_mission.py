"""Solution -> mission items mapping, the MissionItem record and the .plan / .waypoints files."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pymap3d
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from pymavlink import mavutil

from isac_mission.flight import mission as M
from isac_mission.flight.mission import MissionFileError, MissionItem
from isac_mission.model.scenario import load_scenario
from isac_mission.solution import Solution

MAV = mavutil.mavlink
ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"
NAV_WP, TAKEOFF, LAND, DCS, RTL = (MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_CMD_NAV_TAKEOFF,
                                   MAV.MAV_CMD_NAV_LAND, MAV.MAV_CMD_DO_CHANGE_SPEED,
                                   MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH)


@pytest.fixture(scope="module")
def quick():
    return load_scenario(ROOT / "missions" / "quick.toml")


def make_solution(sc, q, *, mode="mobile", slot_s=None, max_speed=None):
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if max_speed is not None:
        sc = sc.replace(max_speed_mps=float(max_speed))
    n = q.shape[0]
    w = np.zeros((n, sc.K, sc.M), complex)
    rs = np.tile(np.eye(sc.M, dtype=complex) * (0.5 * sc.max_power_w / sc.M), (n, 1, 1))
    return Solution.build(sc, q, w, rs, design="isac", mode=mode, slot_s=slot_s)


def local(origin, item):
    e, n, _ = pymap3d.geodetic2enu(item.lat_deg, item.lon_deg, origin[2], *origin)
    return np.array([e, n])


def integrate(items, origin):
    """Independent integration: [(seq, arrival_s, hold_s)] per waypoint, t = 0 at end of takeoff."""
    out, t, speed, here = [], 0.0, None, None
    for it in items:
        if it.command == DCS:
            assert it.param1 == 1 and it.param3 == -1
            speed = it.param2
        elif it.command == TAKEOFF:
            here = local(origin, it)
        elif it.command == NAV_WP:
            p = local(origin, it)
            d = float(np.linalg.norm(p - here))
            if d > 0:
                assert speed is not None, "a leg is flown before any DO_CHANGE_SPEED"
                t += d / speed
            out.append((it.seq, t, it.param1))
            t += it.param1
            here = p
    return out


def run_starts(q, tol=M.MERGE_TOL_M):
    """Slot index at which each merged run of equal positions starts, and its length."""
    starts, lengths = [0], [1]
    for i in range(1, len(q)):
        if np.linalg.norm(q[i] - q[starts[-1]]) < tol:
            lengths[-1] += 1
        else:
            starts.append(i)
            lengths.append(1)
    return starts, lengths


def wire_legs(items, origin):
    wps = [local(origin, it) for it in items if it.command == NAV_WP]
    return [float(np.linalg.norm(b - a)) for a, b in zip(wps[:-1], wps[1:])]


def commands(items):
    return [it.command for it in items]


# --------------------------------------------------------------------------- mapping
def test_straight_line(quick):
    q = np.linspace(quick.start_m, quick.end_m, quick.slots)
    sol = make_solution(quick, q)
    items = M.mission_items(sol)
    assert commands(items) == [TAKEOFF, NAV_WP, DCS] + [NAV_WP] * (quick.slots - 1) + [LAND]
    assert [it.seq for it in items] == list(range(len(items)))
    speed = np.linalg.norm(quick.end_m - quick.start_m) / (quick.slots - 1) / quick.slot_s
    assert items[2].param2 == pytest.approx(speed, rel=1e-12)
    assert items[0].z == quick.altitude_m and all(it.z == quick.altitude_m for it in items if it.command == NAV_WP)
    assert items[-1].z == 0.0 and (items[-1].x, items[-1].y) == (items[-2].x, items[-2].y)
    for it in items:
        if it.command in (TAKEOFF, NAV_WP, LAND):
            assert it.frame == MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            assert math.isnan(it.param4)          # yaw unchanged
        else:
            assert it.frame == MAV.MAV_FRAME_MISSION
        assert it.autocontinue == 1 and it.mission_type == MAV.MAV_MISSION_TYPE_MISSION
    wps = [it for it in items if it.command == NAV_WP]
    assert all(it.param1 == 0 and it.param3 == 0 for it in wps)   # no hold, pass radius 0
    # takeoff and the first waypoint are at q[1] = start, the last waypoint at q[N] = end
    lat, lon, _ = pymap3d.enu2geodetic(*quick.start_m, 0.0, *quick.origin)
    assert (items[0].x, items[0].y) == (M.deg_to_e7(lat), M.deg_to_e7(lon))
    assert (wps[0].x, wps[0].y) == (items[0].x, items[0].y)
    lat, lon, _ = pymap3d.enu2geodetic(*quick.end_m, 0.0, *quick.origin)
    assert (wps[-1].x, wps[-1].y) == (M.deg_to_e7(lat), M.deg_to_e7(lon))


def test_end_rtl(quick):
    sol = make_solution(quick, np.linspace(quick.start_m, quick.end_m, quick.slots))
    items = M.mission_items(sol, end="rtl")
    assert items[-1].command == RTL and items[-1].frame == MAV.MAV_FRAME_MISSION
    assert LAND not in commands(items)
    with pytest.raises(ValueError):
        M.mission_items(sol, end="crash")


def test_hover_solution(quick):
    q = np.array([[500.0, 560.0]])
    sol = make_solution(quick, q, mode="hover")
    assert sol.N == 1 and sol.slot_s == quick.duration_s
    items = M.mission_items(sol)
    assert commands(items) == [TAKEOFF, NAV_WP, DCS, NAV_WP, NAV_WP, LAND]
    origin = quick.origin
    np.testing.assert_allclose(local(origin, items[0]), quick.start_m, atol=0.02)
    np.testing.assert_allclose(local(origin, items[3]), q[0], atol=0.02)
    np.testing.assert_allclose(local(origin, items[4]), quick.end_m, atol=0.02)
    np.testing.assert_allclose(local(origin, items[5]), quick.end_m, atol=0.02)
    assert items[2].param2 == quick.max_speed_mps
    assert items[3].param1 == quick.duration_s            # hold for T
    assert items[1].param1 == 0 and items[4].param1 == 0
    sched = integrate(items, origin)
    t1 = np.linalg.norm(q[0] - quick.start_m) / quick.max_speed_mps
    t2 = t1 + quick.duration_s + np.linalg.norm(quick.end_m - q[0]) / quick.max_speed_mps
    assert [s[1] for s in sched] == pytest.approx([0.0, t1, t2], abs=2e-3)


def test_hover_at_start_merges(quick):
    sol = make_solution(quick, quick.start_m, mode="hover")
    items = M.mission_items(sol)
    assert commands(items) == [TAKEOFF, NAV_WP, DCS, NAV_WP, LAND]
    assert items[1].param1 == quick.duration_s


def test_repeated_positions_hold(quick):
    s, e = quick.start_m, quick.end_m
    mid = (s + e) / 2
    q = np.array([s, s, mid, mid, mid, e, e, e])
    sol = make_solution(quick, q)
    items = M.mission_items(sol)
    wps = [it for it in items if it.command == NAV_WP]
    assert len(wps) == 3
    assert [w.param1 for w in wps] == [quick.slot_s, 2 * quick.slot_s, 2 * quick.slot_s]
    # equal legs (50 m / 2 s both): one DO_CHANGE_SPEED only
    assert commands(items) == [TAKEOFF, NAV_WP, DCS, NAV_WP, NAV_WP, LAND]
    # near-equal positions (below MERGE_TOL_M) merge too
    q2 = q + np.array([[0, 0], [0.01, 0], [0, 0], [0.02, -0.01], [0, 0], [0, 0], [0, 0], [0, 0]])
    assert commands(M.mission_items(make_solution(quick, q2))) == commands(items)


def test_speed_change_only_on_change(quick):
    s = quick.start_m
    steps = [10.0, 10.0, 20.0, 20.0, 20.0, 10.0, 10.0]      # metres per 2 s slot
    x = s[0] + np.concatenate([[0.0], np.cumsum(steps)])
    q = np.column_stack([x, np.full_like(x, s[1])])
    items = M.mission_items(make_solution(quick, q))
    speeds = [it.param2 for it in items if it.command == DCS]
    assert speeds == pytest.approx([5.0, 10.0, 5.0], rel=1e-12)
    # every DO_CHANGE_SPEED is directly followed by the waypoint whose leg it sets
    for a, b in zip(items, items[1:]):
        if a.command == DCS:
            assert b.command == NAV_WP


def test_speed_never_above_max(quick):
    vmax = quick.max_speed_mps
    step = vmax * quick.slot_s
    s = quick.start_m
    # feasible up to rounding (1 + 1e-9), and one clearly infeasible leg (1.5 V_max)
    x = s[0] + np.cumsum([0.0, step * (1 + 1e-9), step, 1.5 * step, 10.0])
    q = np.column_stack([x, np.full_like(x, s[1])])
    items = M.mission_items(make_solution(quick, q))
    speeds = [it.param2 for it in items if it.command == DCS]
    assert max(speeds) <= vmax
    assert speeds[0] == vmax
    # the feasible part keeps its slot timing
    sched = integrate(items, quick.origin)
    assert [t for _, t, _ in sched[:3]] == pytest.approx([0.0, quick.slot_s, 2 * quick.slot_s], abs=2e-3)


def test_acceptance_radius_below_half_shortest_leg(quick):
    s = quick.start_m
    x = s[0] + np.cumsum([0.0, 30.0, 0.3, 40.0, 0.08, 10.0])
    q = np.column_stack([x, np.full_like(x, s[1])])
    items = M.mission_items(make_solution(quick, q))
    legs = wire_legs(items, quick.origin)
    radii = {it.param2 for it in items if it.command == NAV_WP}
    assert len(radii) == 1
    r = radii.pop()
    assert 0 < r < 0.5 * min(legs)
    assert r <= M.ACCEPT_MAX_M
    # long legs: the default radius
    q = np.linspace(quick.start_m, quick.end_m, quick.slots)
    assert {it.param2 for it in M.mission_items(make_solution(quick, q)) if it.command == NAV_WP} == {M.ACCEPT_MAX_M}


def test_acceptance_radius_is_four_tenths_of_a_short_leg(quick):
    """min(2 m, 0.4 x shortest leg) below the cap: legs of 20 m, 3 m and 20 m give 1.2 m."""
    s = quick.start_m
    x = s[0] + np.array([0.0, 20.0, 23.0, 43.0])
    q = np.column_stack([x, np.full_like(x, s[1])])
    items = M.mission_items(make_solution(quick, q))
    radii = {it.param2 for it in items if it.command == NAV_WP}
    assert len(radii) == 1
    r = radii.pop()
    # the rule on the legs as sent (degE7 positions read back), to float32 (MAVLink params)
    assert r == np.float32(0.4 * min(wire_legs(items, quick.origin)))
    # and the hand value: 0.4 x 3 m, up to the degE7 quantum (1.1 cm) on each end of the leg
    assert_allclose(r, 1.2, atol=0.4 * 2 * 0.012)


def test_merge_tolerance_is_half_a_metre_from_the_first_position_of_a_run(quick):
    """Positions closer than 0.5 m to the first position of a run join it (hold slot_s each);
    0.51 m starts a new waypoint; drift is measured from the run's first position, so two
    0.3 m steps (0.6 m in all) split the run."""
    assert M.MERGE_TOL_M == 0.5
    s = quick.start_m
    east = [0.0, 0.49, 20.0, 20.51, 40.0, 40.3, 40.6, 60.0]
    q = np.column_stack([s[0] + np.array(east), np.full(len(east), s[1])])
    items = M.mission_items(make_solution(quick, q))
    wps = [it for it in items if it.command == NAV_WP]
    xs = [local(quick.origin, it)[0] - s[0] for it in wps]
    assert_allclose(xs, [0.0, 20.0, 20.51, 40.0, 40.6, 60.0], atol=0.02)
    assert [it.param1 for it in wps] == [quick.slot_s, 0.0, 0.0, quick.slot_s, 0.0, 0.0]
    # leg speeds from each run's first position, over the one slot the leg takes: the
    # 0.51 m and 0.6 m legs are real, slow legs
    speeds = [it.param2 for it in items if it.command == DCS]
    legs_m = [20.0, 0.51, 19.49, 0.6, 19.4]
    assert speeds == pytest.approx([d / quick.slot_s for d in legs_m], rel=1e-9)


def test_arrival_at_slot_times(quick):
    q = np.array([(450, 525), (470, 560), (490, 585), (500, 590), (500, 590), (510, 585),
                  (530, 560), (550, 525)], dtype=float)
    sol = make_solution(quick, q)
    items = M.mission_items(sol)
    sched = integrate(items, quick.origin)
    starts, lengths = run_starts(q)
    assert len(sched) == len(starts)
    for (seq, t, hold), a, n in zip(sched, starts, lengths):
        assert t == pytest.approx(a * quick.slot_s, abs=2e-3)
        assert hold == pytest.approx((n - 1) * quick.slot_s)
    # the module's own schedule agrees with the independent integration
    ours = M.planned_schedule(items, quick.origin)
    assert [s for s, _, _ in ours] == [s for s, _, _ in sched]
    assert [t for _, t, _ in ours] == pytest.approx([t for _, t, _ in sched], abs=1e-9)


@st.composite
def feasible_trajectories(draw):
    n = draw(st.integers(2, 10))
    slot = draw(st.sampled_from([0.5, 1.0, 2.0, 5.0]))
    vmax = 30.0
    q = [np.array([450.0, 525.0])]
    for _ in range(n - 1):
        if draw(st.booleans()) and draw(st.booleans()):
            q.append(q[-1].copy())                       # hover a slot
            continue
        ang = draw(st.floats(0, 2 * math.pi))
        frac = draw(st.floats(0.05, 1.0))              # >= 5 % of V_max dt: legs >= 0.75 m
        q.append(q[-1] + frac * vmax * slot * np.array([math.cos(ang), math.sin(ang)]))
    return np.array(q), slot


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(feasible_trajectories())
def test_arrival_times_property(quick, case):
    q, slot = case
    sol = make_solution(quick, q, slot_s=slot)
    assert not [v for v in sol.violations() if "step" in v]
    items = M.mission_items(sol)
    sched = integrate(items, quick.origin)
    starts, lengths = run_starts(q)
    vmin = min([it.param2 for it in items if it.command == DCS], default=1.0)
    tol = 1e-3 * slot + 0.03 / vmin        # SPEED_RTOL drift + degE7 quantisation (<= 1.5 cm/end)
    for (seq, t, hold), a, n in zip(sched, starts, lengths):
        assert t == pytest.approx(a * slot, abs=tol)
        assert hold == pytest.approx((n - 1) * slot)
    assert all(it.param2 <= quick.max_speed_mps for it in items if it.command == DCS)
    legs = wire_legs(items, quick.origin)
    if legs:
        assert max(it.param2 for it in items if it.command == NAV_WP) < 0.5 * min(legs)


# --------------------------------------------------------------------------- degE7
def test_deg_to_e7_rounding():
    assert M.deg_to_e7(22.596) == 225960000
    assert M.deg_to_e7(22.59600004) == 225960000
    assert M.deg_to_e7(22.59600006) == 225960001
    assert M.deg_to_e7(-33.86881996) == -338688200
    assert M.deg_to_e7(-33.86881994) == -338688199
    assert M.deg_to_e7(113.99300005000001) == 1139930001     # half away from zero
    assert M.deg_to_e7(-113.99300005000001) == -1139930001
    assert M.deg_to_e7(180.0) == 1800000000
    for e7 in (0, 1, -1, 225960000, 1139930000, -1799999999, 899999999):
        assert M.deg_to_e7(M.e7_to_deg(e7)) == e7
    with pytest.raises(ValueError):
        M.deg_to_e7(float("nan"))


def test_items_are_rounded_geodetic(quick):
    q = np.array([[450.123456, 525.987654], [470.0, 560.0]])
    items = M.mission_items(make_solution(quick, q))
    lat, lon, _ = pymap3d.enu2geodetic(q[0, 0], q[0, 1], 0.0, *quick.origin)
    assert items[0].x == round(lat * 1e7) and items[0].y == round(lon * 1e7)
    assert isinstance(items[0].x, int) and isinstance(items[0].y, int)
    np.testing.assert_allclose(local(quick.origin, items[0]), q[0], atol=0.012)


# --------------------------------------------------------------------------- item record
def _sample_items(quick):
    q = np.array([(450, 525), (470, 560), (490, 585), (500, 590), (500, 590), (550, 525)], float)
    return M.mission_items(make_solution(quick, q))


def test_message_round_trip_through_bytes(quick):
    mav = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    for it in _sample_items(quick):
        msg = it.to_message(1, 1)
        assert msg.get_type() == "MISSION_ITEM_INT"
        decoded = mav.parse_char(msg.pack(mav))
        back = MissionItem.from_message(decoded)
        assert back == it
        assert not back.differences(it)
        assert (back.x, back.y) == (it.x, it.y)


def test_from_legacy_mission_item():
    msg = MAV.MAVLink_mission_item_message(1, 1, 3, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT, NAV_WP, 0, 1,
                                           1.5, 2.0, 0.0, float("nan"), 22.5960001, 113.993, 100.0, 0)
    it = MissionItem.from_message(msg)
    assert it.frame == MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (it.x, it.y) == (225960001, 1139930000)
    assert it.seq == 3 and it.param1 == 1.5


def test_equality_tolerances():
    a = MissionItem.at(4, NAV_WP, 22.596, 113.993, 100.0, (0.2, 2.0, 0.0, float("nan")))
    assert a == a.replace()
    assert a == a.replace(param1=float(np.float32(0.2)))           # float32 precision
    assert a != a.replace(param1=0.2001)
    assert a == a.replace(param4=float("nan"))                      # NaN == NaN
    assert a != a.replace(param4=0.0)
    assert a == a.replace(x=a.x + 1) and a != a.replace(x=a.x + 2)  # 1e-7 deg
    assert a == a.replace(z=100.0009) and a != a.replace(z=100.002)  # 1 mm
    assert a == a.replace(current=1)                                 # current ignored
    assert a.differences(a.replace(current=1), compare_current=True) == [("current", 0, 1)]
    assert a != a.replace(command=LAND) and a != a.replace(seq=5)
    assert a.differences(a.replace(z=101.0)) == [("z", 100.0, 101.0)]
    assert a.lat_deg == 22.596 and a.is_global and a.name == "NAV_WAYPOINT"
    with pytest.raises(TypeError):
        hash(a)


# --------------------------------------------------------------------------- files
def test_plan_schema(quick, tmp_path):
    sol = make_solution(quick, np.linspace(quick.start_m, quick.end_m, 4))
    plan, wpl = M.write_mission_files(sol, tmp_path / "out")
    assert plan.name == "mission.plan" and wpl.name == "mission.waypoints"
    doc = json.loads(plan.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1 and doc["groundStation"] == "QGroundControl"
    assert doc["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert doc["rallyPoints"] == {"points": [], "version": 2}
    m = doc["mission"]
    assert (m["version"], m["firmwareType"], m["vehicleType"], m["globalPlanAltitudeMode"]) == (2, 12, 2, 1)
    assert m["cruiseSpeed"] == quick.max_speed_mps and m["hoverSpeed"] == quick.max_speed_mps
    lat, lon, _ = pymap3d.enu2geodetic(*quick.start_m, 0.0, *quick.origin)
    assert m["plannedHomePosition"] == pytest.approx([lat, lon, quick.origin[2]], abs=1e-7)
    for i, item in enumerate(m["items"]):
        assert item["type"] == "SimpleItem" and item["doJumpId"] == i + 1 and item["autoContinue"] is True
        assert len(item["params"]) == 7
        if item["command"] in (TAKEOFF, NAV_WP, LAND):
            assert item["frame"] == MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT == 3
            assert item["AltitudeMode"] == 1 and item["AMSLAltAboveTerrain"] is None
            assert item["Altitude"] == item["params"][6]
            assert item["params"][3] is None                          # NaN yaw -> null
        else:
            assert item["frame"] == MAV.MAV_FRAME_MISSION
    text = plan.read_text()
    assert "NaN" not in text and text.endswith("}\n")
    # every latitude / longitude (params 5, 6 of positional items, home) has 7 decimals
    coords = [c for it in m["items"] if it["frame"] == 3 for c in it["params"][4:6]]
    coords += m["plannedHomePosition"][:2]
    for c in coords:
        assert re.search(rf"\s{re.escape(f'{c:.7f}')}[,\n]", text), c


def test_waypoints_format(quick, tmp_path):
    sol = make_solution(quick, np.linspace(quick.start_m, quick.end_m, 4))
    _, wpl = M.write_mission_files(sol, tmp_path)
    lines = wpl.read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    home = lines[1].split("\t")
    assert home[:4] == ["0", "1", "0", "16"] and home[-1] == "1" and len(home) == 12
    items = M.mission_items(sol)
    assert len(lines) == 2 + len(items)
    for it, ln in zip(items, lines[2:]):
        f = ln.split("\t")
        assert len(f) == 12 and int(f[0]) == it.seq + 1 and int(f[3]) == it.command
        if it.is_global:
            assert f[2] == "3" and len(f[8].split(".")[1]) >= 7 and len(f[9].split(".")[1]) >= 7


@pytest.mark.parametrize("end", ["land", "rtl"])
def test_file_round_trip(quick, tmp_path, end):
    q = np.array([(450.1234, 525.5678), (470, 560), (490, 585), (500, 590), (500, 590),
                  (510, 585), (530, 560), (550, 525)], dtype=float)
    sol = make_solution(quick, q)
    mission = M.mission_from_solution(sol, end=end)
    plan, wpl = M.write_mission_files(sol, tmp_path, end=end)
    for path in (plan, wpl):
        back = M.read_mission(path)
        assert len(back.items) == len(mission.items)
        for a, b in zip(mission.items, back.items):
            assert a == b
            assert (a.x, a.y) == (b.x, b.y)                          # exact to 1e-7 deg
            assert a.frame == b.frame and a.seq == b.seq
            for pa, pb in zip(a.params, b.params):
                assert (math.isnan(pa) and math.isnan(pb)) or pa == pb  # float64-exact in files
        assert abs(back.home.lat_deg - mission.home.lat_deg) <= 1e-7
        assert abs(back.home.lon_deg - mission.home.lon_deg) <= 1e-7
        assert back.home.alt_amsl_m == mission.home.alt_amsl_m
        # writing what was read reproduces the file byte for byte
        again = M.plan_text(back) if path.suffix == ".plan" else M.waypoints_text(back)
        assert again == path.read_text()
    assert M.read_plan(plan).cruise_speed_mps == quick.max_speed_mps


def test_read_mission_dispatch_by_content(quick, tmp_path):
    sol = make_solution(quick, np.linspace(quick.start_m, quick.end_m, 3))
    plan, wpl = M.write_mission_files(sol, tmp_path)
    (tmp_path / "a.json").write_text(plan.read_text())
    (tmp_path / "b.dat").write_text(wpl.read_text())
    assert len(M.read_mission(tmp_path / "a.json").items) == len(M.read_mission(tmp_path / "b.dat").items)


@pytest.mark.parametrize("name, text, match", [
    ("x.plan", "not json", "not a JSON plan"),
    ("x.plan", '{"fileType": "Fence"}', "fileType"),
    ("x.plan", '{"fileType": "Plan", "mission": {}}', "mission.items"),
    ("x.plan", '{"fileType": "Plan", "mission": {"plannedHomePosition": [1, 2, 3], "items": '
               '[{"type": "ComplexItem"}]}}', r"items\[0\]: only SimpleItem"),
    ("x.plan", '{"fileType": "Plan", "mission": {"plannedHomePosition": [1, 2, 3], "items": '
               '[{"type": "SimpleItem", "frame": 3, "command": 16, "params": [0, 0]}]}}', "7 values"),
    ("x.plan", '{"fileType": "Plan", "mission": {"plannedHomePosition": [1, 2, 3], "items": '
               '[{"type": "SimpleItem", "frame": 1, "command": 16, "params": [0,0,0,0,0,0,0]}]}}',
     "unsupported frame"),
    ("x.waypoints", "QGC WPL 100\n", "first line"),
    ("x.waypoints", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n1\t0\t3\t16\t0\n", "line 3: expected 12"),
    ("x.waypoints", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n2\t0\t3\t16\t0\t0\t0\t0\t1\t2\t3\t1\n",
     "index 2, expected 1"),
    ("x.waypoints", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n1\t0\t3\t16\t0\t0\t0\t0\t91\t2\t3\t1\n",
     "out of range"),
    ("x.bin", "garbage", "neither"),
])
def test_reader_errors(tmp_path, name, text, match):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(MissionFileError, match=match):
        M.read_mission(p)
    with pytest.raises(MissionFileError, match="cannot read"):
        M.read_mission(tmp_path / "missing.plan")


# --------------------------------------------------------------------------- golden files
def _golden_module():
    spec = importlib.util.spec_from_file_location("make_golden_missions", DATA / "make_golden_missions.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_golden_files_byte_for_byte(tmp_path):
    sol = Solution.load(DATA / "golden_solution")
    plan, wpl = M.write_mission_files(sol, tmp_path)
    assert plan.read_bytes() == (DATA / "golden_quick.plan").read_bytes()
    assert wpl.read_bytes() == (DATA / "golden_quick.waypoints").read_bytes()


def test_golden_generator_is_deterministic(tmp_path):
    paths = _golden_module().write_all(tmp_path)
    for p in paths:
        if p.suffix in (".plan", ".waypoints", ".json"):
            assert p.read_bytes() == (DATA / p.relative_to(tmp_path)).read_bytes(), p.name


def test_golden_mission_shape():
    m = M.read_mission(DATA / "golden_quick.plan")
    cmds = commands(m.items)
    assert cmds[0] == TAKEOFF and cmds[-1] == LAND
    assert cmds.count(NAV_WP) == 7                      # 8 slots, one repeated position
    holds = [it.param1 for it in m.items if it.command == NAV_WP]
    assert holds.count(2.0) == 1 and holds.count(0.0) == 6
    w = M.read_mission(DATA / "golden_quick.waypoints")
    assert len(w.items) == len(m.items) and all(a == b for a, b in zip(w.items, m.items))
    assert w.home == m.home
