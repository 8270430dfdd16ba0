"""A mission uploaded while the mission flies, over real UDP: the mock continues as PX4 v1.15+.

PX4's navigator (``MissionBase::updateMavlinkMission`` / ``onMissionUpdate``, navigator/
mission_base.cpp; ``MavlinkMissionManager`` sets ``_transfer_current_seq = -1`` on MISSION_COUNT
and takes the seq of an item flagged ``current``): the current item of the new mission is the
flagged one, else the old index constrained to the new list; the mode stays AUTO.MISSION and the
triplet is reset, so the vehicle flies straight to that item of the *new* list.
"""

from __future__ import annotations

import math
import time

from conftest_sitl import Gcs, sample_mission, sitl  # noqa: F401
from sitl_mock._mavlink import mavlink

PX4_MISSION = (4, 4)
ALT = 30.0


def _until(gcs: Gcs, types, cond, timeout: float, what: str):
    m = gcs.recv(types, timeout=timeout, cond=cond)
    assert m is not None, f"timed out waiting for {what}"
    return m


def _east_north(m) -> tuple[float, float]:
    """GLOBAL_POSITION_INT -> east, north of home [m] (small-offset approximation)."""
    import pymap3d
    from conftest_sitl import HOME

    e, n, _ = pymap3d.geodetic2enu(m.lat / 1e7, m.lon / 1e7, HOME[2], HOME[0], HOME[1], HOME[2])
    return float(e), float(n)


def _start_mission(gcs: Gcs, mission) -> None:
    """Upload ``mission``, arm and switch to PX4's AUTO.MISSION (each step acknowledged)."""
    c = mavlink
    assert gcs.upload(mission) == c.MAV_MISSION_ACCEPTED
    assert gcs.command(c.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == c.MAV_RESULT_ACCEPTED
    assert gcs.command(c.MAV_CMD_DO_SET_MODE, c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                       *PX4_MISSION).result == c.MAV_RESULT_ACCEPTED


def _next_reached(gcs: Gcs, what: str):
    """The next MISSION_ITEM_REACHED after a position report, and that last position report
    (where the vehicle was when the item was reported)."""
    last = None
    while True:
        m = _until(gcs, ["GLOBAL_POSITION_INT", "MISSION_ITEM_REACHED"], None, 60, what)
        if m.get_type() == "GLOBAL_POSITION_INT":
            last = m
        elif last is not None:
            return m, last


def test_mission_uploaded_in_flight_continues_at_the_same_seq_of_the_new_list(sitl):
    mock = sitl("--speedup", "10")
    old = sample_mission(alt=ALT, legs=((200.0, 0.0, 10.0, 0.0), (200.0, 200.0, 10.0, 0.0),
                                        (0.0, 200.0, 10.0, 0.0)))
    # same layout of items (takeoff, speed, 3 waypoints, land), other waypoints
    new = sample_mission(alt=ALT, legs=((200.0, 0.0, 10.0, 0.0), (100.0, 60.0, 10.0, 0.0),
                                        (-50.0, 60.0, 10.0, 0.0)))
    wp2 = 3                                       # takeoff 0, speed 1, waypoints 2, 3, 4, land 5
    assert old[wp2].command == new[wp2].command == mavlink.MAV_CMD_NAV_WAYPOINT
    c = mavlink
    with Gcs(mock.port) as gcs:
        gcs.connect()
        _start_mission(gcs, old)
        _until(gcs, "MISSION_CURRENT", lambda m: m.seq == wp2, 60, f"item {wp2} current")
        time.sleep(0.3)                           # well into the leg toward the old item 3
        assert gcs.upload(new) == c.MAV_MISSION_ACCEPTED
        mc = _until(gcs, "MISSION_CURRENT", None, 3, "MISSION_CURRENT after the update")
        assert mc.seq == wp2 and mc.mission_state == c.MISSION_STATE_ACTIVE
        hb = _until(gcs, "HEARTBEAT", lambda m: m.get_srcSystem() == 1, 3, "HEARTBEAT")
        assert ((hb.custom_mode >> 16) & 0xFF, hb.custom_mode >> 24) == PX4_MISSION
        # the item reached next is the new list's item 3, where the vehicle is when it is reported
        m, last = _next_reached(gcs, "MISSION_ITEM_REACHED after the update")
        assert m.seq == wp2
        e, n = _east_north(last)
        assert math.hypot(e - 100.0, n - 60.0) <= 2.5, (e, n)   # NAV_ACC_RAD 2 m + one report
        # and the rest of the new list is flown to the end
        _until(gcs, "MISSION_CURRENT", lambda m: m.mission_state == c.MISSION_STATE_COMPLETE,
               90, "mission complete")
        got = gcs.download()
        assert len(got) == len(new)
        assert all(abs(g.x - it.x) <= 1 and abs(g.y - it.y) <= 1 for g, it in zip(got, new))


def test_mission_set_current_after_an_in_flight_update_flies_to_that_item(sitl):
    mock = sitl("--speedup", "10")
    old = sample_mission(alt=ALT, legs=((200.0, 0.0, 10.0, 0.0), (200.0, 200.0, 10.0, 0.0)))
    new = sample_mission(alt=ALT, legs=((80.0, 0.0, 10.0, 0.0), (80.0, -40.0, 10.0, 0.0)))
    c = mavlink
    with Gcs(mock.port) as gcs:
        gcs.connect()
        _start_mission(gcs, old)
        _until(gcs, "MISSION_CURRENT", lambda m: m.seq == 2, 60, "item 2 current")
        assert gcs.upload(new) == c.MAV_MISSION_ACCEPTED
        _until(gcs, "MISSION_CURRENT", lambda m: m.seq == 2, 3, "item 2 still current")
        gcs.mav.mission_set_current_send(1, 1, 3)
        _until(gcs, "MISSION_CURRENT", lambda m: m.seq == 3, 3, "item 3 current")
        m, last = _next_reached(gcs, "MISSION_ITEM_REACHED")
        assert m.seq == 3                        # item 2 of the new list was skipped
        e, n = _east_north(last)
        assert math.hypot(e - 80.0, n + 40.0) <= 2.5, (e, n)
