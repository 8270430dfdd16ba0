"""``isac-mission fly DIR --replan`` in mission mode: the re-planned rest is compiled for PX4's
mission mode and uploaded in flight (real sitl-mock over UDP), the vehicle continues at the
flagged item without leaving AUTO.MISSION, the re-plan and its beams are in flight.rrd and the
review evaluates the re-plan's beams; a vehicle that refuses the in-flight upload is logged and
the flight goes on. Also the pieces: the upload list, the compiled rest, the beams along the
re-planned path and the review's arithmetic with re-plans."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import MISSIONS, run_isac_mission
from conftest_sitl import sitl  # noqa: F401
from isac_mission.analysis import delivered as dl
from isac_mission.analysis import flown
from isac_mission.flight import compiler
from isac_mission.flight.link import MAV
from isac_mission.flight.mission import MissionItem, read_mission
from isac_mission.flight.recording import FlightRecorder, read_rrd
from isac_mission.flight.replan_loop import rest_beam_schedule
from isac_mission.flight.replan_mission import compile_rest, upload_items
from isac_mission.planning import replan as rp
from isac_mission.solution import Solution

WAYPOINT, SPEED = MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_CMD_DO_CHANGE_SPEED


@pytest.fixture(scope="module")
def px4_plan_dir(tmp_path_factory):
    """``isac-mission plan missions/quick_px4.toml``: a dynamics-aware plan compiled for PX4."""
    out = tmp_path_factory.mktemp("quick-px4-plan")
    r = run_isac_mission("plan", MISSIONS / "quick_px4.toml", "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    return out


# ------------------------------------------------------------------------------ the pieces
def _mission(commands):
    items = [MissionItem(seq=i, frame=MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=c,
                         param2=2.0 + i, x=10 * i, y=20 * i) for i, c in enumerate(commands)]
    return types.SimpleNamespace(items=tuple(items))


def test_upload_list_flags_the_speed_item_of_the_target_leg_current():
    takeoff, land = MAV.MAV_CMD_NAV_TAKEOFF, MAV.MAV_CMD_NAV_LAND
    wps = [types.SimpleNamespace(cruise_mps=c) for c in (0.0, 7.0, 9.5)]
    # takeoff, wp0, speed, wp1, wp2, land: wp2 has no speed item of its own -> one is inserted
    m = _mission([takeoff, WAYPOINT, SPEED, WAYPOINT, WAYPOINT, land])
    items, flagged = upload_items(m, wps, 2)
    assert [it.seq for it in items] == list(range(7))
    assert [it.current for it in items] == [0, 0, 0, 0, 1, 0, 0] and flagged == 4
    assert items[4].command == SPEED and items[4].param2 == pytest.approx(9.5)
    assert items[5].command == WAYPOINT and (items[5].x, items[5].y) == (40, 80)  # old item 4
    # wp1 has its speed item right before it: that one is flagged, nothing inserted
    items, flagged = upload_items(m, wps, 1)
    assert len(items) == 6 and flagged == 2 and [it.current for it in items] == [0, 0, 1, 0, 0, 0]


def _line_plan(n=201, dt=0.1, speed=10.0):
    """A straight flight east at constant speed: schedule point i at (speed i dt, 0), its beams
    tagged by index (w[i] = i)."""
    q = np.column_stack([speed * dt * np.arange(n), np.zeros(n)])
    w = np.arange(n, dtype=complex)[:, None, None] * np.ones((1, 1, 2))
    return types.SimpleNamespace(q=q, slot_s=dt, N=n, w=w, Rs=np.zeros((n, 2, 2), complex),
                                 diagnostics={"plan_q": q[::10], "plan_slot_s": 1.0})


def test_beams_along_a_rest_behind_the_plan_are_the_schedules_where_the_vehicle_is():
    plan, speed = _line_plan(), 10.0
    lag_s, tau_r, dt2 = 1.3, 6.0, 1.0
    # the rest: planned at plan clock 6 s from where the plan was at 4.7 s, same speed
    x0 = speed * (tau_r - lag_s)
    steps = 8
    rest = types.SimpleNamespace(q=np.column_stack([x0 + speed * dt2 * np.arange(steps + 1),
                                                    np.zeros(steps + 1)]),
                                 slot_s=dt2, N=steps + 1,
                                 scenario=types.SimpleNamespace(initial_velocity_mps=(speed, 0.0)))
    b = rest_beam_schedule(plan, rest, tau_r)
    assert b.slot_s == plan.slot_s and b.N == int(steps * dt2 / plan.slot_s) + 1
    k = np.arange(b.N)
    cruise = k * plan.slot_s <= (steps - 1) * dt2          # before the rest brakes at its end
    # at rest time s the vehicle is where the plan was at tau_r - lag + s
    want = np.rint((tau_r - lag_s + k * plan.slot_s) / plan.slot_s).astype(int)
    assert_allclose(b.index[cruise], want[cruise])
    assert_allclose(b.w[cruise, 0, 0].real, want[cruise])


def test_review_with_replans_is_the_schedule_when_they_carry_the_schedules_beams(px4_plan_dir):
    """Second formulation of the re-plans' beams in force: a re-plan whose beams are the
    schedule itself (offset 0), or the schedule shifted by one point with its clock one point
    later, gives the schedule's delivered rate and margin; other beams change it."""
    sol = Solution.load(px4_plan_dir)
    t0 = 50.0
    rng = np.random.default_rng(7)
    tt = t0 - 1.0 + np.linspace(0.0, sol.N * sol.slot_s + 2.0, 300)
    plan_t = np.arange(sol.N) * sol.slot_s
    pos = np.column_stack([np.interp(tt - t0, plan_t, sol.q[:, 0]),
                           np.interp(tt - t0, plan_t, sol.q[:, 1])]) + rng.normal(0, 1.5, (tt.size, 2))
    alt = np.full(tt.size, sol.altitude_m)
    none = flown.LoggedBeams.none(sol)
    ref = dl.along_track(sol, tt, pos, alt, mission_start_s=t0)

    def with_replans(times, ws, Rs, dts, offs):
        r = flown.LoggedReplans(np.asarray(times, float), tuple(ws), tuple(Rs),
                                np.asarray(dts, float), np.asarray(offs, float))
        return flown.along_track_in_force(sol, tt, pos, alt, mission_start_s=t0, beams=none,
                                          replans=r)

    same = with_replans([t0 - 1.0], [sol.w], [sol.Rs], [sol.slot_s], [0.0])
    assert_allclose(same.avg_weighted_sum_rate, ref.avg_weighted_sum_rate, rtol=1e-9)
    assert_allclose(same.worst_margin_db, ref.worst_margin_db, atol=1e-9)
    # first the schedule itself, then from t = 0.5 slot a re-plan on its own clock (0 = one
    # point later) with the points from 1 on: point k of it is schedule point k + 1
    shifted = with_replans([t0 - 1.0, t0 + 0.5 * sol.slot_s], [sol.w, sol.w[1:]],
                           [sol.Rs, sol.Rs[1:]], [sol.slot_s] * 2, [0.0, sol.slot_s])
    assert_allclose(shifted.avg_weighted_sum_rate, ref.avg_weighted_sum_rate, rtol=1e-9)
    assert_allclose(shifted.worst_margin_db, ref.worst_margin_db, atol=1e-9)
    late = with_replans([t0 + 0.5 * sol.slot_s], [sol.w[:1]], [sol.Rs[:1]], [sol.slot_s], [0.0])
    assert late.avg_weighted_sum_rate < 0.9 * ref.avg_weighted_sum_rate


def test_recorder_logs_the_replans_beams_and_the_review_reports_them(px4_plan_dir, tmp_path):
    from test_recording import sample_at
    sol = Solution.load(px4_plan_dir)
    t0, n = 20.0, 120
    tt = t0 + np.linspace(0.0, (sol.N - 1) * sol.slot_s, n)
    plan_t = np.arange(sol.N) * sol.slot_s
    track = np.column_stack([np.interp(tt - t0, plan_t, sol.q[:, 0]) + 1.0,
                             np.interp(tt - t0, plan_t, sol.q[:, 1])])
    zero = types.SimpleNamespace(w=np.zeros_like(sol.w[:3]), Rs=np.zeros_like(sol.Rs[:3]),
                                 slot_s=1.0, N=3)
    paths = {}
    for name, rest in (("plain", None), ("schedule", sol), ("zero", zero)):
        paths[name] = tmp_path / f"{name}.rrd"
        with FlightRecorder(paths[name], sol, mission_start_s=t0) as rec:
            got = []
            for i, (t, xy) in enumerate(zip(tt, track)):
                if rest is not None and i == n // 2:
                    rec.log_replan_beams(t, rest, 0.0 if rest is sol else t - t0)
                got.append(rec.log_sample(sample_at(sol, t, xy, sol.altitude_m)).sum_rate)
        if name == "zero":       # no beams in force after the switch: no rate
            assert_allclose(got[n // 2:], 0.0, atol=1e-12)
            assert min(got[:n // 2]) > 0
    base = flown.review_flight(sol, paths["plain"])
    same = flown.review_flight(sol, paths["schedule"])
    assert same.beams_source == "re-plan" and same.replans_applied == 1
    assert_allclose(same.delivered, base.delivered, rtol=1e-9)
    assert "replan/beams" in read_rrd(paths["schedule"]).entities
    zero_r = flown.review_flight(sol, paths["zero"])
    assert_allclose(zero_r.delivered_schedule, base.delivered, rtol=1e-12)
    # no rate after the switch: the schedule's integral up to it, over the whole window
    d = flown.along_track_in_force(sol, tt, track, np.full(n, sol.altitude_m), mission_start_s=t0,
                                   beams=flown.LoggedBeams.none(sol))
    lo, hi = dl.schedule_window_s(sol)
    before = d.times_s < tt[n // 2] - t0
    assert_allclose(zero_r.delivered, d.weights_s[before] @ d.sum_rate[before] / (hi - lo), rtol=1e-4)
    assert any("re-plans applied" in line for line in zero_r.lines())


def test_compiled_rest_starts_at_the_state_ends_landing_at_the_end_on_the_rest_clock(px4_plan_dir):
    sol = Solution.load(px4_plan_dir)
    tau = 0.35 * sol.N * sol.slot_s
    i = int(round(tau / sol.slot_s))
    v = (sol.q[i + 1] - sol.q[i - 1]) / (2 * sol.slot_s)
    res = rp.replan_rest(sol, tau, sol.q[i] + [1.0, -1.0], v, budget_s=1.0, workers=1,
                         flight_mode="mission")
    assert res.solution is not None, res.reason
    rest = res.solution
    # planned as the plan is, for PX4's per-axis MPC_ACC_HOR
    assert rest.scenario.rest_accel == pytest.approx(sol.scenario.plan_accel_mps2)
    mp = sol.diagnostics["mission_params"]
    mission, wps, flight, (t, pos) = compile_rest(rest, tolerance_m=sol.diagnostics["mission_tolerance_m"],
                                                  jerk=mp["MPC_JERK_AUTO"], vel_max=mp["MPC_XY_VEL_MAX"],
                                                  acc_hor=mp["MPC_ACC_HOR"])
    # the path starts at the moving average's point for the state: s(t_0) = q_0 + (v_0 - v) dt / 8
    # (model.dynamics.smooth_positions with the virtual point q_-1 = q_0 - v dt)
    v_first = (rest.q[1] - rest.q[0]) / rest.slot_s
    start = rest.q[0] + (v_first - rest.scenario.initial_velocity_mps) * rest.slot_s / 8.0
    assert_allclose(pos[0], start, atol=1e-9)
    assert_allclose([wps[0].east_m, wps[0].north_m], start, atol=1e-9)
    assert_allclose([wps[-1].east_m, wps[-1].north_m], sol.scenario.end_m, atol=1e-6)
    assert mission.items[-1].command == MAV.MAV_CMD_NAV_LAND
    assert sum(it.command == WAYPOINT for it in mission.items) == len(wps)
    assert all(it.param2 <= mp["MPC_XY_VEL_MAX"] + 1e-9 for it in mission.items if it.command == SPEED)
    # the modelled PX4 flight enters every waypoint's radius in order and reaches the end about
    # when the rest does; it leaves at the vehicle's velocity (PX4 keeps its smoothing state
    # through a mission update)
    entry = np.asarray(flight.entry_s[:len(wps)])
    assert np.all(np.isfinite(entry)) and np.all(np.diff(entry) > 0)
    assert abs(entry[-1] - wps[-1].plan_time_s) <= 0.2 * wps[-1].plan_time_s
    assert_allclose(flight.velocities_mps[0], rest.scenario.initial_velocity_mps, rtol=0, atol=0)
    assert flight.speeds_mps[0] == pytest.approx(np.linalg.norm(v))
    # ... and so follows the rest's path closer and is at rest at the end sooner than the same
    # items flown from rest at the first point (the model before: ~2.5-3.4 s late)
    _, wps0, from_rest = compiler.compile_path(rest, t, pos, sol.diagnostics["mission_tolerance_m"],
                                               end="land", jerk=mp["MPC_JERK_AUTO"],
                                               vel_max=mp["MPC_XY_VEL_MAX"],
                                               acc_hor=mp["MPC_ACC_HOR"])
    assert np.all(from_rest.velocities_mps[0] == 0.0)
    gap = [float(np.linalg.norm(f.at(t) - pos, axis=1).mean()) for f in (flight, from_rest)]
    assert gap[0] < 0.5 * gap[1], gap
    end = sol.scenario.end_m
    at_rest = [f.rest_s(end, compiler.END_TOL_M, compiler.END_SPEED_MPS) for f in (flight, from_rest)]
    T = (rest.N - 1) * rest.slot_s
    assert at_rest[0] < at_rest[1] and abs(at_rest[0] - T) < abs(at_rest[1] - T), (at_rest, T)
    # the same rest planned at the vehicle's full A (as offboard) is flown later by PX4 at
    # MPC_ACC_HOR = A / sqrt 2: why mission mode plans it at the plan's acceleration
    fast = rp.replan_rest(sol, tau, sol.q[i] + [1.0, -1.0], v, budget_s=1.0, workers=1,
                          flight_mode="offboard").solution
    _, wps_a, flight_a, _ = compile_rest(fast, tolerance_m=sol.diagnostics["mission_tolerance_m"],
                                         jerk=mp["MPC_JERK_AUTO"], vel_max=mp["MPC_XY_VEL_MAX"],
                                         acc_hor=mp["MPC_ACC_HOR"])
    late_a = flight_a.entry_s[len(wps_a) - 1] - wps_a[-1].plan_time_s
    assert late_a > entry[-1] - wps[-1].plan_time_s


# ------------------------------------------------------------------------------ in flight
def _fly(sitl, plan_dir, rec, *extra, mock_args=()):
    sol = Solution.load(plan_dir)
    lat, lon, alt = np.asarray(sol.origin, dtype=float)[:3]
    mock = sitl("--speedup", "2", f"--home={lat:.7f},{lon:.7f},{alt:.2f}", "--wind-mps", "8",
                "--gust-mps", "3", "--gps-noise-m", "0.5", "--seed", "1",
                "--param", "MPC_Z_VEL_MAX_UP=8", "--param", "MPC_Z_V_AUTO_UP=8", *mock_args)
    r = run_isac_mission("fly", plan_dir, "--connect", f"udpout:127.0.0.1:{mock.port}", "--replan",
                         "--replan-cadence", "1", "--replan-budget", "1", "--record", rec, "-v",
                         *extra, timeout=600)
    return r, mock


def _docs(rec):
    data = read_rrd(rec)
    return data, [json.loads(v[0]) for _, v in data.component("replan/record", "TextDocument:text")]


def _tlog_after_upload(tlog):
    """Our MISSION_COUNTs, and after the vehicle's MISSION_ACK ACCEPTED of our first in-flight
    upload (the second count) its HEARTBEAT modes and MISSION_CURRENT (seq, state, total)."""
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(tlog))
    counts, modes, current, accepted = [], [], [], False
    try:
        while (m := log.recv_match(type=["MISSION_COUNT", "MISSION_ACK", "HEARTBEAT",
                                         "MISSION_CURRENT"])) is not None:
            kind, src = m.get_type(), m.get_srcSystem()
            if kind == "MISSION_COUNT" and src == 255:
                counts.append(m.count)
            elif kind == "MISSION_ACK" and src == 1 and len(counts) >= 2:
                accepted = accepted or m.type == MAV.MAV_MISSION_ACCEPTED
            elif accepted and src == 1 and kind == "HEARTBEAT" and m.type != MAV.MAV_TYPE_GCS:
                modes.append(((m.custom_mode >> 16) & 0xFF, m.custom_mode >> 24, m.base_mode))
            elif src == 1 and kind == "MISSION_CURRENT" and (accepted or len(counts) >= 2):
                current.append((m.seq, m.mission_state, m.total, accepted))
    finally:
        log.close()
    return counts, modes, current


def test_mission_mode_replan_uploads_in_flight_and_the_beams_switch(sitl, px4_plan_dir, tmp_path):
    rec = tmp_path / "flight.rrd"
    r, _ = _fly(sitl, px4_plan_dir, rec)
    assert r.returncode == 0, r.stderr
    data, docs = _docs(rec)
    applied = [ev for ev in docs if ev["applied"]]
    assert applied, r.stderr
    assert all(ev["note"].startswith("uploaded ") for ev in applied)
    assert_allclose(data.scalars("replan/applied").values, [float(ev["applied"]) for ev in docs])
    # the beams switched once per applied re-plan, at its upload
    switches = data.component("replan/beams", "offset_s")
    assert len(switches) == len(applied)
    # the vehicle took the upload in flight and flew on in AUTO.MISSION at the flagged item
    counts, modes, current = _tlog_after_upload(rec.with_suffix(".tlog"))
    assert len(counts) == 1 + sum(ev["note"].startswith(("uploaded", "upload failed")) for ev in docs)
    flagged = int(applied[0]["note"].split("current ")[1].split(" ")[0])
    after = [c for c in current if c[3]]
    assert after and after[0][0] in (flagged, flagged + 1), after
    assert after[0][1] == MAV.MISSION_STATE_ACTIVE
    armed = [md for md in modes if md[2] & MAV.MAV_MODE_FLAG_SAFETY_ARMED]
    assert armed and all(md[:2] == (4, 4) for md in armed), set(md[:2] for md in armed)
    assert "re-plans: " in r.stderr and "flight completed" in r.stderr
    rep = flown.review_flight(Solution.load(px4_plan_dir), rec)
    assert rep.beams_source == "re-plan" and rep.replans_applied == len(applied)
    assert np.isfinite(rep.delivered) and rep.delivered > 0


@pytest.mark.slow
def test_a_vehicle_that_refuses_the_inflight_upload_is_logged_and_the_flight_goes_on(
        sitl, px4_plan_dir, tmp_path):
    rec = tmp_path / "flight.rrd"
    r, _ = _fly(sitl, px4_plan_dir, rec, mock_args=("--param", "MOCK_MIS_AIR_RO=1"))
    assert r.returncode == 0, r.stderr
    assert "flight completed" in r.stderr
    data, docs = _docs(rec)
    tried = [ev for ev in docs if ev["note"].startswith("upload failed")]
    assert tried, r.stderr
    assert all("MAV_MISSION_ERROR" in ev["note"] and not ev["applied"] for ev in tried)
    assert "replan/beams" not in data.entities
    # the original mission was flown to the end
    n = len(read_mission(px4_plan_dir / "mission.plan").items)
    counts, _, current = _tlog_after_upload(rec.with_suffix(".tlog"))
    assert counts[0] == n and len(counts) == 1 + len(tried)
    assert current and all(total == n for _, _, total, _ in current)
    assert current[-1][1] == MAV.MISSION_STATE_COMPLETE
    assert compiler.is_dynamics_aware(Solution.load(px4_plan_dir))
