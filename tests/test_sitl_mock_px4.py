"""The mock flies missions as a PX4 multicopter (v1.14-v1.16) does (no sockets).

Reference values are PX4's laws evaluated in closed form here (numpy.roots for the braking law)
and the worked example of PX4's default parameters (a = MPC_ACC_HOR 3, j = MPC_JERK_AUTO 4,
P = MPC_XY_TRAJ_P 0.5): 30 m legs cap the pass-through speed at 9.7 m/s, 60 m at 15, 100 m at 20.4.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest_sitl import HOME, Item, offset
from sitl_mock._mavlink import mavlink
from sitl_mock.geo import LocalFrame
from sitl_mock.items import MissionItem
from sitl_mock.params import Params
from sitl_mock.trajectory import Limits, max_speed_from_distance, xy_speed_from_waypoints
from sitl_mock.vehicle import Vehicle

FRAME = LocalFrame(*HOME)
DT = 0.02
NAN = float("nan")
A, J, P = 3.0, 4.0, 0.5
ALT = 30.0


def braking_speed(d: float, v_end: float, a: float = A, j: float = J) -> float:
    """Positive root of v^2 + (4 a^2 / j) v - (2 a d + v_end^2) = 0."""
    return float(max(np.roots([1.0, 4 * a * a / j, -(2 * a * d + v_end * v_end)]).real))


def corner_speed(turn_deg: float, radius: float) -> float:
    """sqrt(P a R tan(alpha / 2)) with the interior angle alpha = 180 deg - turn."""
    return math.sqrt(P * A * radius * math.tan(math.radians(180.0 - turn_deg) / 2))


def mission(points, radius: float = 0.0, speed: float = 20.0, land=None) -> list[MissionItem]:
    """Takeoff here to ALT, DO_CHANGE_SPEED ``speed``, waypoints (east, north), NAV_LAND at
    ``land`` (default: the last waypoint)."""
    items = [Item(mavlink.MAV_CMD_NAV_TAKEOFF, 3, (0, 0, 0, NAN), 0.0, 0.0, ALT),
             Item(mavlink.MAV_CMD_DO_CHANGE_SPEED, 2, (1, speed, -1, 0), 0, 0, 0)]
    for e, n in points:
        lat, lon = offset(e, n)
        items.append(Item(mavlink.MAV_CMD_NAV_WAYPOINT, 3, (0, radius, 0, NAN), lat, lon, ALT))
    lat, lon = offset(*(land if land is not None else points[-1]))
    items.append(Item(mavlink.MAV_CMD_NAV_LAND, 3, (0, 0, 0, NAN), lat, lon, 0.0))
    return [MissionItem(i, it.frame, it.command, 0, 1, *it.params, it.x, it.y, it.z) for i, it in enumerate(items)]


def fly(items, params: Params | None = None, on_step=None):
    """Fly to disarm; returns (vehicle, events)."""
    v = Vehicle(FRAME, params or Params())
    v.set_mission(items)
    v.arm()
    v.start_mission()
    events = []
    while v.armed and v.t < 900:
        v.step(DT)
        events += v.drain_events()
        if on_step is not None:
            on_step(v)
    assert not v.armed and v.on_ground, "mission flown to the landing"
    return v, events


def reached_speeds(events) -> dict[int, float]:
    return {ev.seq: math.hypot(ev.state.ve, ev.state.vn) for ev in events if ev.kind == "reached"}


def zigzag(turn_deg: float, n: int = 6, leg: float = 30.0):
    pts, h, e, nn = [], 0.0, 0.0, 0.0
    for k in range(n):
        e, nn = e + leg * math.sin(h), nn + leg * math.cos(h)
        pts.append((e, nn))
        h += math.radians(turn_deg) * (1 if k % 2 == 0 else -1)
    return pts


def default_limits(radius: float, cruise: float = 20.0) -> Limits:
    return Limits(cruise=cruise, vel_xy=20.0, acc_xy=A, jerk=J, traj_p=P, xy_accept_rad=radius,
                  z_accept_rad=0.8, vel_up=3.0, vel_down=1.5, acc_up=4.0, acc_down=3.0, err_max=2.0)


# ----------------------------------------------------------------------------- the laws
@pytest.mark.parametrize("leg_m, cap_mps", [(10, 4.5), (20, 7.3), (30, 9.7), (45, 12.5), (60, 15.0), (100, 20.4)])
def test_braking_law_caps_speed_by_next_leg(leg_m, cap_mps):
    ours = max_speed_from_distance(J, A, leg_m, 0.0)
    assert_allclose(ours, braking_speed(leg_m, 0.0), rtol=1e-12)
    assert_allclose(ours, cap_mps, atol=0.05)
    # the braking distance form: d = v^2 / 2a + 2 a v / j
    assert_allclose(ours ** 2 / (2 * A) + 2 * A * ours / J, leg_m, rtol=1e-12)


# (turn, R): corner law, allowed at the waypoint, set-point when crossing R (worked example)
WORKED = [
    (6.0, 2.0, 7.57, 7.57, 4.96),
    (20.0, 2.0, 4.12, 4.12, 2.52),
    (90.0, 2.0, 1.73, 1.73, 1.44),
    (6.0, 10.0, 16.92, 9.65, 8.67),
    (20.0, 10.0, 9.22, 9.22, 8.36),
    (90.0, 10.0, 3.87, 3.87, 5.26),
]


@pytest.mark.parametrize("turn, radius, corner, allowed, at_radius", WORKED)
def test_corner_law_in_the_planner(turn, radius, corner, allowed, at_radius):
    """The look-ahead (trajectory position R before the target, target, next 30 m on after a
    turn) gives min(corner law, stop-at-next exit speed, cruise) at the target and the braking
    law from there back to R."""
    assert_allclose(corner_speed(turn, radius), corner, atol=0.01)
    v_allowed = min(corner_speed(turn, radius), braking_speed(30.0, 0.0), 20.0)
    assert_allclose(v_allowed, allowed, atol=0.01)
    h = math.radians(turn)
    start, target = (0.0, -radius, ALT), (0.0, 0.0, ALT)
    nxt = (30.0 * math.sin(h), 30.0 * math.cos(h), ALT)
    ours = xy_speed_from_waypoints((start, target, nxt), default_limits(radius))
    assert_allclose(ours, braking_speed(radius, v_allowed), rtol=1e-9)
    assert_allclose(ours, at_radius, atol=0.02)


@pytest.mark.parametrize("turn, radius, corner, allowed, at_radius", WORKED)
def test_flown_corner_speed_follows_px4_law(turn, radius, corner, allowed, at_radius):
    """On 30 m legs at DO_CHANGE_SPEED 20 (MPC_XY_VEL_MAX 20) the speed when a pass-through
    waypoint's radius is entered is the law's set-point at R plus the jerk-limited lag."""
    v, events = fly(mission(zigzag(turn), radius), Params(MPC_XY_VEL_MAX=20.0))
    speeds = reached_speeds(events)
    for seq in range(3, 7):  # the pass-through waypoints after the first
        assert at_radius - 0.05 <= speeds[seq] <= at_radius + 2.5, (seq, speeds[seq])


@pytest.mark.parametrize("leg_m", [30.0, 60.0, 100.0])
def test_leg_length_caps_pass_through_speed(leg_m):
    """A straight line of waypoints at DO_CHANGE_SPEED 20: every waypoint assumes a stop at the
    next, so the speed through it stays under the next leg's braking-law cap."""
    cap = braking_speed(leg_m, 0.0)
    peak = [0.0]

    def watch(v):
        if 3 * leg_m < v.pos[1] < 5 * leg_m:
            peak[0] = max(peak[0], math.hypot(v.vel[0], v.vel[1]))

    v, events = fly(mission([(0.0, leg_m * (k + 1)) for k in range(7)], 2.0), Params(MPC_XY_VEL_MAX=20.0), watch)
    speeds = reached_speeds(events)
    for seq in range(3, 8):
        assert braking_speed(2.0, min(cap, 20.0)) - 0.05 <= speeds[seq] < min(cap, 20.0), (seq, speeds[seq])
    assert peak[0] <= min(cap + 2.0, 20.0) + 1e-9  # the jerk-limited trajectory overshoots the cap a little
    if leg_m <= 60.0:
        assert peak[0] < 18.0, "short legs never reach the commanded 20 m/s"


@pytest.mark.parametrize("vel_max, flown", [(None, 12.0), (20.0, 20.0)])
def test_vel_max_caps_do_change_speed(vel_max, flown):
    """DO_CHANGE_SPEED 20 m/s is flown at min(20, MPC_XY_VEL_MAX): 12 with PX4's default."""
    params = Params() if vel_max is None else Params(MPC_XY_VEL_MAX=vel_max)
    peak = [0.0]

    def watch(v):
        peak[0] = max(peak[0], math.hypot(v.vel[0], v.vel[1]))

    fly(mission([(0.0, 1000.0)], speed=20.0), params, watch)
    assert_allclose(peak[0], flown, atol=1e-6)


def test_change_speed_applies_one_navigator_cycle_later():
    items = mission([(0.0, 300.0)], speed=6.0)
    lat, lon = offset(0.0, 900.0)
    items = items[:3] + [
        MissionItem(3, 2, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1, 9.0, -1, 0, 0, 0, 0),
        MissionItem(4, 3, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, NAN, round(lat * 1e7), round(lon * 1e7), ALT),
        MissionItem(5, 3, mavlink.MAV_CMD_NAV_LAND, 0, 1, 0, 0, 0, NAN, round(lat * 1e7), round(lon * 1e7), 0.0),
    ]
    cruise_at = {}

    def watch(v):
        cruise_at.setdefault(v.current, v.cruise_speed)

    v, events = fly(items, on_step=watch)
    t = {ev.seq: ev.t for ev in events if ev.kind == "reached"}
    # issued when waypoint 2 is reached, reached (and the speed applied) on the next 20 Hz cycle
    assert 0.04 - 1e-9 <= t[3] - t[2] <= 0.06 + 1e-9, "one navigator cycle (physics steps of 0.02 s)"
    assert cruise_at[3] == 6.0 and cruise_at[4] == 9.0
    # the DO item is skipped when looking ahead: waypoint 2 is passed, not stopped at
    assert reached_speeds(events)[2] > 3.0


def test_nav_land_stops_at_land_point_before_descending():
    """NAV_LAND 100 m past the last waypoint: fly there at altitude, stop, then descend.

    As in PX4 the 'move to land' waypoint counts as reached at NAV_ACC_RAD while the vehicle
    still brakes, so the descent starts with at most the braking law's speed at R."""
    land = (0.0, 400.0)
    track = []

    def watch(v):
        track.append((v.pos[0], v.pos[1], v.pos[2], math.hypot(v.vel[0], v.vel[1]), v.vel[2]))

    v, events = fly(mission([(0.0, 300.0)], speed=12.0, land=land), on_step=watch)
    tr = np.array(track)
    assert math.hypot(v.pos[0] - land[0], v.pos[1] - land[1]) <= 1.0, "touchdown at the land point"
    descending = tr[:, 2] < ALT - 1.0
    after_takeoff = np.argmax(tr[:, 2] > ALT - 1.0)
    desc = tr[after_takeoff:][descending[after_takeoff:]]
    assert np.hypot(desc[0, 0] - land[0], desc[0, 1] - land[1]) <= 2.0, "descent starts at the land point"
    assert np.all(desc[:, 3] < braking_speed(2.0, 0.0)), "stopped (braking within R) before descending"
    assert np.all(desc[desc[:, 2] < ALT - 10.0, 3] < 0.05), "no horizontal motion in the descent"


def test_takeoff_and_landing_rates_follow_px4_parameters():
    p = Params()
    track = []
    v, events = fly(mission([(0.0, 50.0)]), p, lambda v: track.append((v.pos[2], v.vel[2])))
    tr = np.array(track)
    climb = tr[tr[:, 1] > 0]
    assert np.all(climb[climb[:, 0] < p["MPC_LAND_ALT1"] - 0.5, 1] <= p["MPC_TKO_SPEED"] + 1e-9)
    assert np.all(climb[:, 1] <= p["MPC_Z_V_AUTO_UP"] + 1e-9)
    assert np.max(climb[:, 1]) > p["MPC_Z_V_AUTO_UP"] - 0.05
    down = tr[tr[:, 1] < 0]
    assert np.all(-down[:, 1] <= p["MPC_Z_V_AUTO_DN"] + 1e-9)
    # below MPC_LAND_ALT2 the set-point is MPC_LAND_SPEED; the trajectory is on it within 1 m
    assert_allclose(-down[down[:, 0] < p["MPC_LAND_ALT2"] - 1.0, 1], p["MPC_LAND_SPEED"], atol=0.05)


def test_hold_counts_from_radius_entry():
    """A 5 s hold starts when the vehicle enters R (still braking) and MISSION_ITEM_REACHED
    comes when it ends, both on 20 Hz navigator cycles."""
    items = mission([(0.0, 200.0), (0.0, 400.0)], radius=3.0, speed=12.0)
    items[2] = MissionItem(2, items[2].frame, items[2].command, 0, 1, 5.0, 3.0, 0, NAN,
                           items[2].x, items[2].y, items[2].z)
    target = (0.0, 200.0)
    entry = {}

    def watch(v):
        if "t" not in entry and math.hypot(v.pos[0] - target[0], v.pos[1] - target[1]) <= 3.0 \
                and abs(v.pos[2] - ALT) <= 0.8:
            entry["t"], entry["speed"] = v.t, math.hypot(v.vel[0], v.vel[1])

    v, events = fly(items, on_step=watch)
    t_reached = next(ev.t for ev in events if ev.kind == "reached" and ev.seq == 2)
    assert entry["speed"] > 0.5, "the radius is entered while braking"
    assert 5.0 - 1e-9 <= t_reached - entry["t"] <= 5.0 + 0.12


def test_resume_replays_the_speed_items_already_passed():
    """Leaving AUTO.MISSION and coming back keeps the DO_CHANGE_SPEED cruise (v1.15+ replay)."""
    from sitl_mock import px4

    v = Vehicle(FRAME, Params())
    v.set_mission(mission([(0.0, 300.0), (0.0, 600.0)], speed=9.0))
    v.arm()
    v.start_mission()
    assert v.cruise_speed == 5.0, "MPC_XY_CRUISE until the first DO_CHANGE_SPEED"
    while v.current < 3:
        v.step(DT)
    assert v.cruise_speed == 9.0
    assert v.set_mode(px4.LOITER)[0] == mavlink.MAV_RESULT_ACCEPTED
    v.change_speed(1, 4.0)  # a speed command while loitering ...
    for _ in range(100):
        v.step(DT)
    assert v.cruise_speed == 4.0
    assert v.set_mode(px4.MISSION)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert v.cruise_speed == 9.0, "... is reset on activation and the mission's speed item replayed"
