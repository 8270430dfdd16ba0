"""Unit tests of the mock's PX4-like vehicle and mission executor (no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest_sitl import HOME, Item, offset, sample_mission, schedule
from sitl_mock import px4
from sitl_mock._mavlink import mavlink
from sitl_mock.geo import LocalFrame
from sitl_mock.items import MissionItem
from sitl_mock.params import Params
from sitl_mock.vehicle import ACCEPTED, DENIED, Vehicle

FRAME = LocalFrame(*HOME)
DT = 0.02
NAN = float("nan")


def to_items(items: list[Item]) -> list[MissionItem]:
    return [
        MissionItem(i, it.frame, it.command, 0, 1, *it.params, it.x, it.y, it.z)
        for i, it in enumerate(items)
    ]


def fly(v: Vehicle, t_max: float = 900.0, until=None):
    """Step until disarmed (or ``until(v)``); returns all events."""
    events = []
    while v.t < t_max:
        v.step(DT)
        events += v.drain_events()
        if until is not None and until(v):
            break
        if until is None and not v.armed:
            break
    return events


def reached(events) -> dict[int, float]:
    out = {}
    for ev in events:
        if ev.kind == "reached":
            assert ev.seq not in out, f"item {ev.seq} reported twice"
            out[ev.seq] = ev.t
    return out


def start(items, params=None) -> Vehicle:
    v = Vehicle(FRAME, params or Params())
    v.set_mission(to_items(items))
    assert v.arm()[0] == ACCEPTED
    assert v.start_mission()[0] == ACCEPTED
    return v


@pytest.mark.parametrize("accel", [3.0, 5.0])
def test_flown_times_within_px4_bounds(accel):
    legs = ((300.0, 0.0, 10.0, 0.0), (700.0, 0.0, 20.0, 0.0), (700.0, 400.0, 20.0, 4.0),
            (300.0, 700.0, 30.0, 0.0), (0.0, 700.0, 15.0, 0.0))
    items = sample_mission(legs=legs)
    v = start(items, Params(MPC_ACC_HOR=accel, MPC_XY_VEL_MAX=20.0))
    events = fly(v)
    t = reached(events)
    assert sorted(t) == list(range(len(items))), "every item reached exactly once"
    t0 = t[0]  # takeoff complete
    for seq, t_lo, t_hi in schedule(items, accel, vel_max=20.0):
        flown = t[seq] - t0
        assert t_lo <= flown <= t_hi, (seq, flown, t_lo, t_hi)
    assert v.mission_state == mavlink.MISSION_STATE_COMPLETE
    assert v.on_ground and not v.armed


def test_straight_leg_is_tight():
    """One 1000 m leg at 12 m/s from hover to a stop: d/v plus the jerk-limited start
    (v/a + a/j s for v^2/2a + va/2j m) and the braking law's stop, reached R early."""
    items = sample_mission(legs=((1000.0, 0.0, 12.0, 0.0),))
    v = start(items)
    t = reached(fly(v))
    flown = t[2] - t[0]
    a, j, vc = 3.0, 4.0, 12.0
    start_loss = vc / a + a / j - (vc * vc / (2 * a) + vc * a / (2 * j)) / vc
    stop_loss_max = vc / (2 * a) + 2 * a / j
    assert 1000 / vc + start_loss - 2.0 / vc <= flown <= 1000 / vc + start_loss + stop_loss_max


def test_hold_counts_from_radius_entry_and_pass_through():
    items = sample_mission(legs=((200.0, 0.0, 10.0, 6.0), (400.0, 0.0, 10.0, 0.0), (600.0, 0.0, 10.0, 0.0)))
    v = start(items)
    events = fly(v)
    t = reached(events)
    snaps = {ev.seq: ev.state for ev in events if ev.kind == "reached"}
    # seq: 0 takeoff, 1 speed, 2 wp(hold 6), 3 wp, 4 wp, 5 land
    assert math.hypot(snaps[2].ve, snaps[2].vn) < 0.5, "stopped at the end of the hold"
    # MISSION_ITEM_REACHED comes after the hold, which started at radius entry (a 20 Hz cycle)
    entry = [ev.t for ev in events if ev.kind == "current" and ev.seq == 2][0]
    assert t[2] - entry > 6.0
    assert [ev.t for ev in events if ev.kind == "current" and ev.seq == 3][0] == pytest.approx(t[2], abs=1e-9)
    # a straight pass-through is still braked towards it: the braking law with v_end = cruise at
    # d = R gives the set-point at radius entry; the jerk-limited trajectory lags above it
    a, j, r, vc = 3.0, 4.0, 2.0, 10.0
    v_r = max(np.roots([1.0, 4 * a * a / j, -(2 * a * r + vc * vc)]).real)
    assert v_r <= math.hypot(snaps[3].ve, snaps[3].vn) < vc, "passes through without stopping"
    # 200 m at 10 m/s to a stop waypoint that is reported while braking
    assert 20.0 - 0.3 <= t[4] - t[3] <= 20.0 + 10 / 6 + 1.5


def test_limits_never_exceeded():
    """Speed <= MPC_XY_VEL_MAX, per-axis acceleration <= MPC_ACC_HOR, jerk <= MPC_JERK_AUTO."""
    p = Params(MPC_XY_VEL_MAX=12.0, MPC_ACC_HOR=3.0)
    items = sample_mission(legs=((300.0, 0.0, 50.0, 0.0), (300.0, 300.0, 50.0, 0.0), (0.0, 0.0, 8.0, 0.0)))
    v = Vehicle(FRAME, p)
    v.set_mission(to_items(items))
    v.arm()
    v.start_mission()
    vmax = 0.0
    while v.armed and v.t < 900:
        prev_v, prev_a = list(v.vel), list(v.acc)
        v.step(DT)
        v.drain_events()
        vmax = max(vmax, math.hypot(v.vel[0], v.vel[1]))
        for k in (0, 1):
            assert abs(v.vel[k] - prev_v[k]) <= 3.0 * DT + 1e-9
            assert abs(v.acc[k]) <= 3.0 + 1e-9
            assert abs(v.acc[k] - prev_a[k]) <= 4.0 * DT + 1e-9
    assert vmax <= 12.0 + 1e-9 and vmax > 11.9
    assert v.mission_state == mavlink.MISSION_STATE_COMPLETE


def test_start_refused_when_disarmed_or_empty():
    v = Vehicle(FRAME)
    v.arm()
    assert v.start_mission()[0] == DENIED  # empty
    assert v.set_mode(px4.MISSION)[0] == DENIED
    v.disarm()
    v.set_mission(to_items(sample_mission()))
    assert v.start_mission()[0] == DENIED  # disarmed
    assert v.mission_state == mavlink.MISSION_STATE_NOT_STARTED
    v.arm()
    assert v.set_mode(px4.MISSION)[0] == ACCEPTED
    assert v.mission_state == mavlink.MISSION_STATE_ACTIVE


def test_rtl_mission_returns_home_and_disarms():
    items = sample_mission(legs=((400.0, 300.0, 20.0, 0.0),), end="rtl")
    v = start(items)
    events = fly(v)
    assert len(reached(events)) == len(items)
    assert math.hypot(v.pos[0], v.pos[1]) < 1.5 and v.pos[2] == 0.0
    assert not v.armed and any(ev.kind == "disarmed" for ev in events)


def test_nan_parameters_are_harmless():
    lat, lon = offset(100.0, 0.0)
    items = [
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, 3, (NAN, NAN, NAN, NAN), 0.0, 0.0, 30.0),
        Item(mavlink.MAV_CMD_DO_CHANGE_SPEED, 3, (NAN, NAN, NAN, NAN), 0.0, 0.0, NAN),
        Item(mavlink.MAV_CMD_NAV_WAYPOINT, 3, (NAN, NAN, NAN, NAN), lat, lon, 30.0),
        Item(mavlink.MAV_CMD_NAV_LAND, 3, (NAN, NAN, NAN, NAN), 0.0, 0.0, NAN),
    ]
    v = start(items)
    events = fly(v)
    assert len(reached(events)) == 4
    assert v.pos[0] == pytest.approx(100.0, abs=2.0)  # lands where it is when the waypoint (R 2 m) is reached
    assert v.change_speed(NAN, NAN)[0] == ACCEPTED
    assert v.takeoff(NAN)[0] == DENIED  # disarmed after landing


def test_takeoff_command_then_modes():
    v = Vehicle(FRAME)
    assert v.takeoff(20.0)[0] == DENIED
    v.arm()
    assert v.takeoff(20.0)[0] == ACCEPTED
    fly(v, until=lambda v: v.mode == px4.LOITER)
    assert v.pos[2] == pytest.approx(20.0, abs=1.0)
    v.set_mission(to_items(sample_mission(alt=20.0)))
    assert v.start_mission()[0] == ACCEPTED
    fly(v, until=lambda v: v.current >= 3)
    assert v.set_mode(px4.LOITER)[0] == ACCEPTED
    assert v.mission_state == mavlink.MISSION_STATE_PAUSED
    fly(v, t_max=v.t + 10, until=lambda v: False)
    assert math.hypot(*v.vel[:2]) < 0.2, "holds position"
    assert v.set_mode(px4.MISSION)[0] == ACCEPTED
    assert v.mission_state == mavlink.MISSION_STATE_ACTIVE
    assert v.set_mode(px4.LAND)[0] == ACCEPTED
    fly(v)
    assert v.on_ground and not v.armed
    assert v.set_mode((99, 0))[0] == DENIED


def test_do_jump_repeats():
    lat, lon = offset(50.0, 0.0)
    items = [
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, 3, (0, 0, 0, NAN), 0.0, 0.0, 10.0),
        Item(mavlink.MAV_CMD_NAV_WAYPOINT, 3, (0, 1, 0, NAN), lat, lon, 10.0),
        Item(mavlink.MAV_CMD_NAV_WAYPOINT, 3, (0, 1, 0, NAN), 0.0 + offset(0, 1)[0], offset(0, 1)[1], 10.0),
        Item(mavlink.MAV_CMD_DO_JUMP, 2, (1, 2, 0, 0), 0, 0, 0),
        Item(mavlink.MAV_CMD_NAV_LAND, 3, (0, 0, 0, NAN), 0.0, 0.0, 0.0),
    ]
    v = start(items)
    events = fly(v)
    visits = [ev.seq for ev in events if ev.kind == "current" and ev.seq == 1]
    assert len(visits) == 3  # first pass + 2 jumps
    assert v.mission_state == mavlink.MISSION_STATE_COMPLETE


def test_new_mission_during_flight_continues_at_the_same_seq_as_px4():
    """PX4 v1.15+ MissionBase::onMissionUpdate: no item flagged current -> the old index
    (constrained to the new list), still AUTO.MISSION, a direct flight to that item."""
    v = start(sample_mission())
    fly(v, until=lambda v: v.current >= 2)
    seq = v.current
    v.set_mission(to_items(sample_mission()))
    assert v.mode == px4.MISSION and v.current == seq
    assert v.mission_state == mavlink.MISSION_STATE_ACTIVE
    fly(v)
    assert v.mission_state == mavlink.MISSION_STATE_COMPLETE and v.on_ground


def test_new_mission_during_flight_starts_at_the_flagged_item():
    v = start(sample_mission())
    fly(v, until=lambda v: v.current >= 2)
    v.set_mission(to_items(sample_mission()), current=1)
    assert v.mode == px4.MISSION and v.current == 1


def test_cleared_mission_during_flight_holds():
    v = start(sample_mission())
    fly(v, until=lambda v: v.current >= 2)
    v.set_mission([])
    assert v.mode == px4.LOITER
    assert v.disarm()[0] == DENIED  # in air
    assert v.disarm(force=True)[0] == ACCEPTED and v.on_ground
