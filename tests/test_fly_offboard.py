"""``isac-mission fly DIR --offboard``: the plan streamed as SET_POSITION_TARGET_LOCAL_NED on
the autopilot's clock, OFFBOARD engaged only after the stream started, landing at the end; a
vehicle that refuses OFFBOARD is exit 3 naming the COMMAND_ACK result.  Real sitl-mock over UDP
on 127.0.0.1 (the refusing vehicle is a bare pymavlink responder: it is not one of ours)."""

from __future__ import annotations

import re

import threading

import numpy as np
from numpy.testing import assert_allclose
from pymavlink import mavutil

from conftest import run_isac_mission
from conftest_sitl import free_udp_port, read_plan_items, sitl  # noqa: F401
from isac_mission.flight.offboard import OffboardPlan
from isac_mission.solution import Solution

MAV = mavutil.mavlink


def test_offboard_plan_points_are_the_solution_in_the_home_frame(quick_plan_dir):
    sol = Solution.load(quick_plan_dir)
    lat0, lon0, h0 = np.asarray(sol.origin, dtype=float)[:3]
    plan = OffboardPlan.from_solution(sol, (lat0, lon0, h0))  # home at the origin: NED = (n, e, -H)
    assert_allclose(plan.pos_ned[:, 0], sol.q[:, 1], atol=1e-3)
    assert_allclose(plan.pos_ned[:, 1], sol.q[:, 0], atol=1e-3)
    assert_allclose(plan.pos_ned[:, 2], -sol.altitude_m)
    # feed-forward by central differences: (q[i+1] - q[i-1]) / (2 dt) inside, rest at the ends
    i = sol.N // 2
    assert_allclose(plan.vel_ned[i, :2], (plan.pos_ned[i + 1, :2] - plan.pos_ned[i - 1, :2]) / (2 * sol.slot_s))
    assert_allclose(plan.vel_ned[[0, -1]], 0.0)
    p, v, a = plan.at(sol.slot_s * (i + 0.5))
    assert_allclose(p, 0.5 * (plan.pos_ned[i] + plan.pos_ned[i + 1]))


def test_fly_offboard_on_sitl_mock_streams_on_the_plan_clock(sitl, quick_plan_dir, tmp_path):
    items, home = read_plan_items(quick_plan_dir / "mission.plan")
    mock = sitl("--speedup", "4", f"--home={home[0]:.7f},{home[1]:.7f},{home[2]:.2f}", "--max-speed-mps", "20")
    rec = tmp_path / "flight.rrd"
    r = run_isac_mission("fly", quick_plan_dir, "--connect", f"udpout:127.0.0.1:{mock.port}", "--offboard",
                         "--record", rec, "-v", timeout=400)
    assert r.returncode == 0, r.stderr
    assert "offboard flight completed" in r.stderr
    log = mavutil.mavlink_connection(str(rec.with_suffix(".tlog")))
    sp_wall, modes, first_offboard_hb, first_sp = [], [], None, None
    while (m := log.recv_match()) is not None:
        kind = m.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            sp_wall.append(m._timestamp)
            first_sp = first_sp or m._timestamp
        elif kind == "HEARTBEAT" and m.get_srcSystem() == 1:
            main = (m.custom_mode >> 16) & 0xFF
            modes.append(main)
            if main == 6 and first_offboard_hb is None:
                first_offboard_hb = m._timestamp
    assert first_offboard_hb is not None and first_sp < first_offboard_hb, "stream first, then OFFBOARD"
    gaps = np.diff(sp_wall)
    assert np.median(gaps) <= 1 / 20, "at least 20 Hz"
    assert modes[-1] != 6, "landed in AUTO.LAND after the plan"
    from isac_mission.flight.recording import summarize
    assert summarize(rec)["samples"] > 10


def _refusing_vehicle(port: int, stop: threading.Event) -> None:
    """A PX4-looking vehicle that answers DO_SET_MODE with DENIED."""
    v = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
    last = 0.0
    import time
    while not stop.is_set():
        if time.monotonic() - last > 0.5:
            v.mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                 0, MAV.MAV_STATE_STANDBY)
            v.mav.local_position_ned_send(int(time.monotonic() * 1000) & 0xFFFFFFFF, 0, 0, 0, 0, 0, 0)
            last = time.monotonic()
        m = v.recv_match(blocking=True, timeout=0.05)
        if m is None or m.get_type() != "COMMAND_LONG":
            continue
        if m.command == MAV.MAV_CMD_REQUEST_MESSAGE:
            v.mav.command_ack_send(m.command, MAV.MAV_RESULT_ACCEPTED)
            v.mav.home_position_send(225960000, 1139930000, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
        elif m.command == MAV.MAV_CMD_DO_SET_MODE:
            v.mav.command_ack_send(m.command, MAV.MAV_RESULT_DENIED)
        else:
            v.mav.command_ack_send(m.command, MAV.MAV_RESULT_ACCEPTED)
    v.close()


def test_fly_offboard_refused_exits_3_naming_the_ack(quick_plan_dir):
    port = free_udp_port()
    stop = threading.Event()
    t = threading.Thread(target=_refusing_vehicle, args=(port, stop), daemon=True)
    t.start()
    try:
        r = run_isac_mission("fly", quick_plan_dir, "--connect", f"udpout:127.0.0.1:{port}", "--offboard",
                             timeout=120)
    finally:
        stop.set()
        t.join(5)
    assert r.returncode == 3, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "OFFBOARD refused" in lines[0] and "MAV_RESULT_DENIED" in lines[0], r.stderr


def test_fly_offboard_with_online_beams_records_the_online_beams_in_force(sitl, quick_plan_dir, tmp_path):
    """``fly --offboard --beams online --robust-m``: the beams in force come from the online
    solver, are logged in flight.rrd (read back), and the review judges them at the true position."""
    from isac_mission.analysis.flown import logged_beams, review_flight
    from isac_mission.flight.recording.common import FLIGHT_TIMELINE
    from isac_mission.flight.recording.read import read_rrd
    items, home = read_plan_items(quick_plan_dir / "mission.plan")
    mock = sitl("--speedup", "4", f"--home={home[0]:.7f},{home[1]:.7f},{home[2]:.2f}", "--max-speed-mps", "20",
                "--wind-mps", "5", "--gust-mps", "1", "--gps-noise-m", "0.3", "--seed", "2",
                "--param", "MPC_Z_VEL_MAX_UP=8", "--param", "MPC_LAND_SPEED=3", "--param", "MPC_Z_VEL_MAX_DN=4")
    rec = tmp_path / "flight.rrd"
    r = run_isac_mission("fly", quick_plan_dir, "--connect", f"udpout:127.0.0.1:{mock.port}", "--offboard",
                         "--beams", "online", "--beams-rate-hz", "1", "--robust-m", "0.5", "--record", rec,
                         timeout=600)
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stderr.splitlines() if ln.startswith("online beams:"))
    count = {k: int(re.search(rf"(\d+) {k}", line).group(1))
             for k in ("solves", "kept the schedule's", "by position")}
    data = read_rrd(rec)
    assert data.text("beams/mode").startswith("online")
    sources = [s for _, s in data.component("beams/in_force", "source", FLIGHT_TIMELINE)]
    sources = [s[0] if isinstance(s, list) else s for s in sources]
    # a row per adopted solve and per change of the beams by position (the baseline)
    adopted = count["solves"] - count["kept the schedule's"]
    assert len(sources) == adopted + count["by position"] and count["solves"] >= 2
    assert sources.count("online") == adopted
    assert set(sources) <= {"online", "nearest"} and "online" in sources and "nearest" in sources
    sol = Solution.load(quick_plan_dir)
    lb = logged_beams(data, sol)
    power = np.sum(np.abs(lb.w) ** 2, axis=(1, 2)) + np.real(np.trace(lb.R, axis1=1, axis2=2))
    assert np.all(power <= sol.scenario.max_power_w * (1 + 1e-6))
    online_flag = data.scalars("beams/online", FLIGHT_TIMELINE)
    assert online_flag.values.max() == 1.0
    rep = review_flight(sol, rec)
    assert rep.beams_source == "online" and rep.online_updates == adopted
    assert rep.position_source == "true"           # sitl-mock's TRUE_NED, not the estimate
    assert rep.delivered_schedule is not None and rep.delivered > 0
