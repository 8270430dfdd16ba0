"""The mission compiler for dynamics-aware plans (flight/compiler.py, issue 14): PX4's laws,
straight runs merged, stops, speed items and acceptance radii on hand cases."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pymavlink import mavutil

from isac_mission.flight import compiler as C
from isac_mission.flight import px4_model as M

MAV = mavutil.mavlink
A, J = 3.0, 4.0


def test_braking_speed_reproduces_px4_look_ahead_caps():
    # issue 14's PX4 timing notes' table (PX4 computeMaxSpeedFromDistance, a = 3, j = 4, stop at next)
    caps = [C.braking_speed(d, 0.0, A, J) for d in (10, 20, 30, 45, 60, 100)]
    assert_allclose(caps, [4.5, 7.3, 9.7, 12.5, 15.0, 20.4], atol=0.06)
    # and it solves d = (v^2 - v_end^2) / 2a + 2 a v / j
    v = C.braking_speed(37.0, 4.0, A, J)
    assert_allclose((v * v - 16.0) / (2 * A) + 2 * A * v / J, 37.0, rtol=1e-12)


def test_corner_speed_follows_px4_law():
    # 90 degree turn, R = 10: sqrt(0.5 * 3 * 10 * tan 45) = 3.87 (worked example in issue 14's PX4 timing notes)
    assert_allclose(C.corner_speed(10.0, math.pi / 2, A, 0.5), 3.873, atol=1e-3)
    assert C.corner_speed(2.0, 0.0, A, 0.5) == 0.0                    # U-turn
    assert C.corner_speed(2.0, math.pi, A, 0.5) > 100.0                # straight on: no limit


def acb_path(points, speed=10.0, accel=A, step=0.02):
    """Rest-to-rest accelerate-cruise-brake along each straight leg of ``points`` (a stop at
    every vertex), sampled every ``step`` s: times and positions."""
    ts, qs, t0 = [], [], 0.0
    for a, b in zip(points[:-1], points[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        L = np.linalg.norm(b - a)
        tr = speed / accel
        T = L / speed + tr
        t = np.arange(0.0, T, step)
        s = np.where(t < tr, 0.5 * accel * t**2,
                     np.where(t < T - tr, 0.5 * accel * tr**2 + speed * (t - tr),
                              L - 0.5 * accel * (T - t) ** 2))
        ts.append(t0 + t)
        qs.append(a + s[:, None] * (b - a) / L)
        t0 += T
    ts.append([t0])
    qs.append([points[-1]])
    return np.concatenate(ts), np.vstack(qs)


def test_straight_run_is_one_leg_and_rests_are_stops():
    t, q = acb_path([(0.0, 0.0), (200.0, 0.0)])
    wps = C.waypoints_from_path(t, q, A, tol_m=1.0)
    assert [(round(w.east_m, 6), round(w.north_m, 6), w.stop) for w in wps] == \
        [(0.0, 0.0, True), (200.0, 0.0, True)]
    assert_allclose(wps[1].cruise_mps, 10.0, rtol=1e-3)      # the leg's top speed to start from


def test_a_pause_between_legs_becomes_a_stop_waypoint():
    t, q = acb_path([(0.0, 0.0), (150.0, 0.0), (150.0, 150.0)])
    wps = C.waypoints_from_path(t, q, A, tol_m=1.0)
    assert [w.stop for w in wps] == [True, True, True]
    assert_allclose([[w.east_m, w.north_m] for w in wps], [[0, 0], [150, 0], [150, 150]], atol=0.3)
    assert_allclose(wps[1].plan_time_s, 150 / 10 + 10 / 3, atol=0.1)


def test_a_curve_gets_vertices_within_the_tolerance_and_radii_for_its_corners():
    # quarter circle of radius 100 m flown at 10 m/s
    rho, v = 100.0, 10.0
    t = np.arange(0.0, rho * math.pi / 2 / v, 0.02)
    ang = v * t / rho
    q = np.column_stack([rho * np.sin(ang), rho * (1 - np.cos(ang))])
    q = np.vstack([np.repeat(q[:1], 20, axis=0), q, np.repeat(q[-1:], 20, axis=0)])
    t = np.arange(len(q)) * 0.02
    for tol in (0.5, 2.0, 8.0):
        wps = C.waypoints_from_path(t, q, A, tol_m=tol)
        P = np.array([[w.east_m, w.north_m] for w in wps])
        # every path point within tol of the polyline; sagitta law: chord ~ sqrt(8 rho tol)
        seg_len = np.linalg.norm(np.diff(P, axis=0), axis=1)
        assert seg_len.max() <= math.sqrt(8 * rho * tol) * 1.05
        mid = np.linalg.norm(0.5 * (P[1:] + P[:-1]) - [0.0, rho], axis=1)
        assert np.all(rho - mid <= tol * 1.001)
        for k in range(1, len(wps) - 1):
            alpha = C._interior(P[k - 1], P[k], P[k + 1])
            cap = C.RADIUS_LEG_FRACTION * min(seg_len[k - 1], seg_len[k])
            if wps[k].radius_m < cap - 1e-9:       # not capped by the legs: the law is met
                assert C.corner_speed(wps[k].radius_m, alpha, A, C.PX4_XY_TRAJ_P) >= v * 0.999
            assert wps[k].radius_m <= max(C.MIN_RADIUS_M, cap) + 1e-9


def _fake_plan():
    return types.SimpleNamespace(origin=(22.596, 113.993, 0.0), altitude_m=100.0)


def test_items_place_speed_changes_before_the_leg_they_apply_to():
    W = C.Waypoint
    wps = [W(0, 0, 0, True, 1.0, 0.0), W(100, 0, 8, False, 12.0, 10.0),
           W(200, 0, 16, False, 12.0, 10.0), W(200, 100, 26, True, 1.0, 8.0, hold_s=2.5)]
    m = C._items(_fake_plan(), wps, "land")
    names = [it.name for it in m.items]
    assert names == ["NAV_TAKEOFF", "NAV_WAYPOINT", "DO_CHANGE_SPEED", "NAV_WAYPOINT",
                     "NAV_WAYPOINT", "DO_CHANGE_SPEED", "NAV_WAYPOINT", "NAV_LAND"]
    speeds = [it.param2 for it in m.items if it.command == MAV.MAV_CMD_DO_CHANGE_SPEED]
    assert speeds == [10.0, 8.0]                          # none where the speed is unchanged
    wp = [it for it in m.items if it.command == MAV.MAV_CMD_NAV_WAYPOINT]
    assert [it.param2 for it in wp] == [1.0, 12.0, 12.0, 1.0]    # acceptance radii
    assert [it.param1 for it in wp] == [0.0, 0.0, 0.0, 2.5]      # holds
    assert all(math.isnan(it.param4) for it in wp)                # no yaw gate


def test_timing_model_flies_a_straight_leg_like_px4_and_holds_from_radius_entry():
    W = C.Waypoint
    wps = [W(0, 0, 0, True, 1.0, 0.0), W(300, 0, 30, True, 2.0, 12.0, hold_s=3.0)]
    f = C.simulate(wps, accel=A, jerk=J, vel_max=12.0)
    assert_allclose(f.speeds_mps.max(), 12.0, rtol=1e-6)             # cruise, never above
    assert_allclose(f.positions_m[-1], [300.0, 0.0], atol=0.01)      # stops on the waypoint
    # slower than the ideal accelerate-cruise-brake (jerk ramps, PX4's early braking)
    assert f.pass_s[1] > 300 / 12 + 12 / 3
    # PX4 starts braking from 12 m/s where the braking law gives 12: v^2/2a + 2av/j = 42 m out
    # (the set-point is taken before the step and planned after it: within 3 steps of travel)
    i = int(np.argmax(f.speeds_mps))
    brake_start = np.flatnonzero(f.speeds_mps[i:] < 12.0 - 1e-6)[0] + i
    assert_allclose(300.0 - f.positions_m[brake_start, 0], 12**2 / (2 * A) + 2 * A * 12 / J,
                    atol=3 * 12.0 * M.STEP_S)
    # the hold counts from radius entry: reached hold_s after it (to the 50 ms navigator cycle)
    assert f.entry_s[1] < f.pass_s[1]
    assert 3.0 - 1e-9 <= f.reached_s[1] - f.entry_s[1] <= 3.0 + M.NAV_CYCLE_S + 1e-9


def _accel_norms(f) -> np.ndarray:
    return np.linalg.norm(np.diff(f.velocities_mps, axis=0), axis=1) / np.diff(f.times_s)


def test_px4_limits_each_axis_so_a_diagonal_accelerates_at_sqrt2_mpc_acc_hor():
    """PositionSmoothing gives MPC_ACC_HOR to the x and the y VelocitySmoothing: on a 45 deg leg
    both axes saturate, the norm reaches sqrt(2) MPC_ACC_HOR; along an axis only MPC_ACC_HOR.
    With MPC_ACC_HOR = A / sqrt(2) (what the compiler sets) no direction exceeds A."""
    W = C.Waypoint
    for end, peak in (((300.0, 300.0), math.sqrt(2.0) * A), ((400.0, 0.0), A)):
        wps = [W(0, 0, 0, True, 1.0, 0.0), W(*end, 30, True, 2.0, 12.0, hold_s=1.0)]
        f = C.simulate(wps, accel=A, jerk=J, vel_max=12.0)
        assert_allclose(_accel_norms(f).max(), peak, rtol=1e-3)
    for end in ((300.0, 300.0), (400.0, 0.0), (400.0, 150.0)):
        wps = [W(0, 0, 0, True, 1.0, 0.0), W(*end, 30, True, 2.0, 12.0, hold_s=1.0)]
        f = C.simulate(wps, accel=A / math.sqrt(2.0), jerk=J, vel_max=12.0)
        assert _accel_norms(f).max() <= A * (1 + 1e-6)


def test_rest_time_is_when_the_flight_stays_at_the_point_slowly():
    t = np.arange(6) * 1.0
    pos = np.array([[0, 0], [5, 0], [9.9, 0], [10.02, 0], [9.99, 0], [10, 0]], dtype=float)
    speed = np.array([0, 5, 2, 0.04, 0.2, 0.0])        # at 4 s not yet slow: rest from 5 s
    f = M.ModelFlight(t, pos, speed, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros((6, 2)))
    assert f.rest_s((10.0, 0.0), 0.05, 0.05) == 5.0
    assert f.rest_s((10.0, 0.0), 0.05, 0.5) == 3.0
    assert math.isnan(f.rest_s((20.0, 0.0), 0.05, 0.5))


def test_model_reaches_cruise_in_the_closed_form_s_curve_time_and_distance():
    """From rest with |jerk| <= j and |acc| <= a, VelocitySmoothing reaches v in v/a + a/j (for
    v >= a^2/j) covering v (v/a + a/j) / 2 (the S-curve is symmetric about v/2), after the one
    navigator cycle that applies the DO_CHANGE_SPEED."""
    v = 12.0
    wps = [M.MissionWaypoint(0.0, 0.0, 1.0), M.MissionWaypoint(0.0, 500.0, 1.0, 0.0, v)]
    f = M.fly(wps, M.Px4Params(MPC_XY_VEL_MAX=20.0))
    start = f.times_s[np.flatnonzero(f.speeds_mps > 0)[0] - 1]
    i = np.flatnonzero(f.speeds_mps >= v - 1e-9)[0]
    assert_allclose(f.times_s[i] - start, v / A + A / J, atol=M.STEP_S + 1e-9)
    assert_allclose(f.positions_m[i, 1], v * (v / A + A / J) / 2, atol=v * M.STEP_S)
    assert_allclose(f.positions_m[:, 0], 0.0, atol=1e-9)             # straight along the leg
    # a diagonal leg accelerates at a on each axis: sqrt(2) a along it, same time per axis
    d = [M.MissionWaypoint(0.0, 0.0, 1.0), M.MissionWaypoint(400.0, 400.0, 1.0, 0.0, 20.0)]
    g = M.fly(d, M.Px4Params(MPC_XY_VEL_MAX=20.0))
    acc = np.diff(g.speeds_mps) / np.diff(g.times_s)
    assert_allclose(acc.max(), math.sqrt(2) * A, rtol=1e-6)


def test_model_look_ahead_gives_the_corner_law_at_the_target():
    """Worked example of issue 14's PX4 timing notes (30 m legs at 20 m/s, a 3, j 4, P 0.5): the set-point R before a
    pass-through waypoint is the braking law to min(corner law, stop-at-next exit speed)."""
    p = M.Px4Params(MPC_XY_VEL_MAX=20.0)
    for turn, R, at_radius in [(6.0, 2.0, 4.96), (20.0, 2.0, 2.52), (90.0, 2.0, 1.44),
                               (6.0, 10.0, 8.67), (20.0, 10.0, 8.36), (90.0, 10.0, 5.26)]:
        h = math.radians(turn)
        nxt = (30.0 * math.sin(h), 30.0 * math.cos(h))
        v_wp = min(C.corner_speed(R, math.pi - h, A, 0.5), C.braking_speed(30.0, 0.0, A, J), 20.0)
        got = M.look_ahead_speed(((0.0, -R), (0.0, 0.0), nxt), 20.0, R, p)
        assert_allclose(got, C.braking_speed(R, v_wp, A, J), rtol=1e-9)
        assert_allclose(got, at_radius, atol=0.02)


@pytest.mark.parametrize("approach_m, entry_mps", [(200.0, 5.7), (30.0, 7.3)])
def test_speed_at_radius_entry_depends_on_the_approach(approach_m, entry_mps):
    """90 deg turn, R = 10, next leg 30 m: the set-point R out is 5.26 m/s whatever the approach
    (test_model_look_ahead_gives_the_corner_law_at_the_target); the jerk-limited trajectory lags
    it by what its history left: after a long braking
    approach 5.7 m/s (issue 14's PX4 timing notes' simulated value), 7.3 after a 30 m leg from rest (which
    sitl-mock's zig-zag of 30 m legs also flies: tests/test_sitl_mock_px4.py)."""
    pts = [(0.0, 0.0), (0.0, approach_m), (30.0, approach_m)]
    wps = [M.MissionWaypoint(e, n, 10.0, 0.0, 20.0 if k == 1 else None) for k, (e, n) in enumerate(pts)]
    f = M.fly(wps, M.Px4Params(MPC_XY_VEL_MAX=20.0))
    at_entry = float(np.interp(f.entry_s[1], f.times_s, f.speeds_mps))
    assert_allclose(at_entry, entry_mps, atol=0.1)
    # the entry is seen on a 50 ms navigator cycle: at most a cycle of travel inside R
    d = np.linalg.norm(f.at([f.entry_s[1]])[0] - pts[1])
    assert 10.0 - entry_mps * M.NAV_CYCLE_S - 0.05 <= d <= 10.0


def zigzag(turn_deg: float, n: int = 6, leg: float = 30.0):
    pts, h, e, nn = [(0.0, 0.0)], 0.0, 0.0, 0.0
    for k in range(n):
        e, nn = e + leg * math.sin(h), nn + leg * math.cos(h)
        pts.append((e, nn))
        h += math.radians(turn_deg) * (1 if k % 2 == 0 else -1)
    return pts


def _mock_track(pts, radius, holds, speed, params):
    """sitl-mock (in process) flying takeoff, waypoints ``pts`` (DO_CHANGE_SPEED ``speed`` after
    the first), NAV_LAND at the last: reached times and the track from the first waypoint."""
    from conftest_sitl import HOME, Item, offset
    from sitl_mock.geo import LocalFrame
    from sitl_mock.items import MissionItem
    from sitl_mock.params import Params
    from sitl_mock.vehicle import Vehicle

    nan = float("nan")
    items = [Item(MAV.MAV_CMD_NAV_TAKEOFF, 3, (0, 0, 0, nan), *offset(*pts[0]), 30.0),
             Item(MAV.MAV_CMD_NAV_WAYPOINT, 3, (0, radius, 0, nan), *offset(*pts[0]), 30.0),
             Item(MAV.MAV_CMD_DO_CHANGE_SPEED, 2, (1, speed, -1, 0), 0, 0, 0)]
    items += [Item(MAV.MAV_CMD_NAV_WAYPOINT, 3, (h, radius, 0, nan), *offset(*p), 30.0)
              for p, h in zip(pts[1:], holds[1:])]
    items.append(Item(MAV.MAV_CMD_NAV_LAND, 3, (0, 0, 0, nan), *offset(*pts[-1]), 0.0))
    v = Vehicle(LocalFrame(*HOME), Params(**params))
    v.set_mission([MissionItem(i, it.frame, it.command, 0, 1, *it.params, it.x, it.y, it.z)
                   for i, it in enumerate(items)])
    v.arm()
    v.start_mission()
    log, t0, reached = [], None, {}
    while v.armed and v.t < 300:
        v.step(0.02)
        for ev in v.drain_events():
            if ev.kind == "reached":
                t0 = ev.t if ev.seq == 1 else t0
                reached[ev.seq] = ev.t
        log.append((v.t, v.pos[0], v.pos[1]))
    L = np.array(log)
    return [reached[s] - t0 for s in range(3, 3 + len(pts) - 1)], L[:, 0] - t0, L[:, 1:]


@pytest.mark.parametrize("turn, R", [(90.0, 10.0), (20.0, 2.0), (6.0, 10.0)])
def test_model_and_sitl_mock_fly_the_same_mission(turn, R):
    """Two implementations of PX4's mission mode written separately (the compiler's model and
    sitl-mock's vehicle): the same zig-zag with DO_CHANGE_SPEED 20 flies the same track."""
    pts = zigzag(turn)
    mock_reached, t, track = _mock_track(pts, R, [0.0] * len(pts), 20.0, dict(MPC_XY_VEL_MAX=20.0))
    wps = [M.MissionWaypoint(e, n, R, 0.0, 20.0 if k == 1 else None) for k, (e, n) in enumerate(pts)]
    f = M.fly(wps, M.Px4Params(MPC_XY_VEL_MAX=20.0))
    # the navigator's 50 ms phase against the 20 ms steps may differ by a step: a waypoint
    # switch a step apart moves the track by at most the top speed times a step
    assert_allclose(f.reached_s[1:], mock_reached, atol=0.05 + 1e-9)
    sel = (t >= 0) & (t <= f.reached_s[-1])
    assert_allclose(f.at(t[sel]), track[sel], atol=20.0 * M.STEP_S)


def test_model_and_sitl_mock_fly_a_turnaround_stop_the_same():
    """paper_px4's shape: out to a stop held until at rest, back on a diagonal leg at 20 m/s
    (MPC_JERK_AUTO 20): rest-to-rest legs, the same track to centimetres."""
    pts = [(0.0, 0.0), (-23.3, -78.9), (100.0, 0.0)]
    params = dict(MPC_XY_VEL_MAX=20.0, MPC_JERK_AUTO=20.0)
    holds = [0.0, 1.5, 0.05]
    mock_reached, t, track = _mock_track(pts, 2.0, holds, 20.0, params)
    wps = [M.MissionWaypoint(e, n, 2.0, h, 20.0 if k == 1 else None)
           for k, ((e, n), h) in enumerate(zip(pts, holds))]
    f = M.fly(wps, M.Px4Params(**params))
    assert_allclose(f.reached_s[1:], mock_reached, atol=0.05 + 1e-9)
    sel = (t >= 0) & (t <= f.reached_s[-1])
    assert_allclose(f.at(t[sel]), track[sel], atol=0.1)



def test_limits_px4_cannot_be_set_to_are_refused():
    from isac_mission.errors import ScenarioError
    sc = types.SimpleNamespace(max_accel_mps2=1.0, max_speed_mps=15.0)
    with pytest.raises(ScenarioError, match="MPC_ACC_HOR"):
        C.check_scenario(sc)
    # MPC_ACC_HOR = A / sqrt(2) >= 2: A = 2.8 is refused, 2.9 is not
    with pytest.raises(ScenarioError, match=r"uav.max_accel_mps2: 2.8 m/s\^2 needs .*MPC_ACC_HOR"):
        C.check_scenario(types.SimpleNamespace(max_accel_mps2=2.8, max_speed_mps=15.0))
    C.check_scenario(types.SimpleNamespace(max_accel_mps2=2.9, max_speed_mps=15.0))
    sc = types.SimpleNamespace(max_accel_mps2=3.0, max_speed_mps=30.0)
    with pytest.raises(ScenarioError, match="MPC_XY_VEL_MAX"):
        C.check_scenario(sc)
    C.check_scenario(types.SimpleNamespace(max_accel_mps2=None, max_speed_mps=30.0))   # kinematic


def test_params_file_round_trips(tmp_path):
    from isac_mission.flight.params import read_params
    p = tmp_path / "mission.params"
    p.write_text(C.params_text({"MPC_XY_VEL_MAX": 17.07, "MPC_ACC_HOR": 3.0}))
    assert read_params(p) == {"MPC_XY_VEL_MAX": (17.07, 9), "MPC_ACC_HOR": (3.0, 9)}
