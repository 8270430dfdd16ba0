"""sitl-mock as a subprocess on 127.0.0.1, driven by a small pymavlink ground station."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from conftest_sitl import HOME, Gcs, free_udp_port, same_item, sample_mission, schedule, sitl  # noqa: F401
from sitl_mock._mavlink import mavlink

NAN = float("nan")
PX4_MISSION = (4, 4)


def wait_for(gcs: Gcs, types, cond, timeout: float, what: str):
    m = gcs.recv(types, timeout=timeout, cond=cond)
    assert m is not None, f"timed out waiting for {what}"
    return m


def test_identity_streams_and_requests(sitl):
    mock = sitl()
    with Gcs(mock.port) as gcs:
        hb = gcs.connect()
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        ss = wait_for(gcs, "SYS_STATUS", None, 3, "SYS_STATUS")
        need = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS
                | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        for f in ("onboard_control_sensors_present", "onboard_control_sensors_enabled", "onboard_control_sensors_health"):
            assert getattr(ss, f) & need == need
        gps = wait_for(gcs, "GPS_RAW_INT", None, 3, "GPS_RAW_INT")
        assert gps.fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible >= 6
        home = wait_for(gcs, "HOME_POSITION", None, 4, "HOME_POSITION")
        assert (home.latitude, home.longitude) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))
        pos = wait_for(gcs, "GLOBAL_POSITION_INT", None, 2, "GLOBAL_POSITION_INT")
        assert abs(pos.lat - home.latitude) <= 1 and pos.relative_alt == 0
        for t in ("LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD"):
            wait_for(gcs, t, None, 2, t)
        ext = wait_for(gcs, "EXTENDED_SYS_STATE", None, 2, "EXTENDED_SYS_STATE")
        assert ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        mc = wait_for(gcs, "MISSION_CURRENT", None, 3, "MISSION_CURRENT")
        assert mc.mission_state == mavlink.MISSION_STATE_NO_MISSION

        ack = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.target_system == 255 and ack.target_component == 190
        av = wait_for(gcs, "AUTOPILOT_VERSION", None, 2, "AUTOPILOT_VERSION")
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        assert av.capabilities & caps == caps
        gcs.drain()
        assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == 0
        wait_for(gcs, "HOME_POSITION", None, 1, "requested HOME_POSITION")
        # stop a stream, then bring it back
        ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD, -1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        # the stream stops: a whole second without VFR_HUD comes within 5 s (packets already
        # in flight when the command was acknowledged may still arrive first)
        deadline = time.monotonic() + 5.0
        while gcs.recv("VFR_HUD", timeout=1.0) is not None:
            assert time.monotonic() < deadline, "VFR_HUD still streams after interval -1"
        assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD, 50000).result == 0
        wait_for(gcs, "VFR_HUD", None, 1, "VFR_HUD again")
        assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == mavlink.MAV_RESULT_DENIED
        # parameters
        gcs.mav.param_request_read_send(1, 1, b"MPC_XY_CRUISE", -1)
        pv = wait_for(gcs, "PARAM_VALUE", None, 2, "PARAM_VALUE")
        assert pv.param_id == "MPC_XY_CRUISE" and pv.param_value == pytest.approx(5.0)  # PX4 default


def test_commands_never_crash_on_nan_and_refuse_sensibly(sitl):
    mock = sitl()
    with Gcs(mock.port) as gcs:
        gcs.connect()
        c = mavlink
        assert gcs.command(c.MAV_CMD_MISSION_START, 0, 0).result == c.MAV_RESULT_DENIED  # no mission, disarmed
        assert gcs.command(c.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == c.MAV_RESULT_DENIED
        assert gcs.command(c.MAV_CMD_DO_SET_SERVO, 1, 1500).result == c.MAV_RESULT_UNSUPPORTED
        assert gcs.command(c.MAV_CMD_NAV_LAND).result == c.MAV_RESULT_DENIED  # on the ground
        supported = [c.MAV_CMD_REQUEST_MESSAGE, c.MAV_CMD_SET_MESSAGE_INTERVAL, c.MAV_CMD_COMPONENT_ARM_DISARM,
                     c.MAV_CMD_DO_SET_MODE, c.MAV_CMD_MISSION_START, c.MAV_CMD_NAV_TAKEOFF, c.MAV_CMD_NAV_LAND,
                     c.MAV_CMD_NAV_RETURN_TO_LAUNCH, c.MAV_CMD_DO_CHANGE_SPEED, c.MAV_CMD_DO_SET_MISSION_CURRENT,
                     c.MAV_CMD_GET_HOME_POSITION, c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES]
        for use_int in (False, True):
            for cmd in supported:
                if use_int:
                    ack = gcs.command(cmd, NAN, NAN, NAN, NAN, 0, 0, NAN, use_int=True)
                else:
                    ack = gcs.command(cmd, *([NAN] * 7))
                assert ack is not None, f"no ACK for {cmd}"
                assert ack.result != c.MAV_RESULT_FAILED, f"{cmd} failed internally"
        # arm, take off with COMMAND_LONG (param7 AMSL), change speed with COMMAND_INT, return
        assert gcs.command(c.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == c.MAV_RESULT_ACCEPTED
        wait_for(gcs, "HEARTBEAT", lambda m: m.base_mode & c.MAV_MODE_FLAG_SAFETY_ARMED, 2, "armed heartbeat")
        assert gcs.command(c.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, HOME[2] + 15.0).result == 0
        assert gcs.command(c.MAV_CMD_DO_CHANGE_SPEED, 1, 8, -1, 0, 0, 0, 0, use_int=True).result == 0
        wait_for(gcs, "GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1000, 10, "lift-off")
        assert gcs.command(c.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == c.MAV_RESULT_DENIED  # in air
        assert gcs.command(c.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196).result == c.MAV_RESULT_ACCEPTED  # forced
        assert "Traceback" not in mock.log()
    assert mock.alive()


def test_takeoff_rtl_over_the_wire(sitl):
    mock = sitl("--speedup", "20")
    c = mavlink
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert gcs.command(c.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert gcs.command(c.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, HOME[2] + 25.0).result == 0
        wait_for(gcs, "GLOBAL_POSITION_INT", lambda m: m.relative_alt > 24_000, 10, "takeoff altitude")
        wait_for(gcs, "HEARTBEAT", lambda m: (m.custom_mode >> 16) & 0xFF == 4 and m.custom_mode >> 24 == 3, 5,
                 "AUTO.LOITER after takeoff")
        assert gcs.command(c.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == 0
        wait_for(gcs, "EXTENDED_SYS_STATE", lambda m: m.landed_state == c.MAV_LANDED_STATE_ON_GROUND, 15, "landing")
        wait_for(gcs, "HEARTBEAT", lambda m: not m.base_mode & c.MAV_MODE_FLAG_SAFETY_ARMED, 5, "disarm after landing")


def test_wrong_target_ids_are_ignored(sitl):
    mock = sitl()
    items = sample_mission()
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert gcs.upload(items) == mavlink.MAV_MISSION_ACCEPTED
        gcs.mav.mission_clear_all_send(2, 1, 0)
        gcs.mav.mission_clear_all_send(1, 99, 0)
        gcs.mav.mission_count_send(3, 1, 0, 0)
        gcs.mav.command_long_send(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert gcs.recv(["MISSION_ACK", "COMMAND_ACK"], timeout=1.0) is None
        got = gcs.download()
        assert all(same_item(m, it) for m, it in zip(got, items, strict=True))


def test_flight_timing_at_speedup_20(sitl):
    """Flown (simulated) time to each waypoint within PX4's bounds (distance / min(DO_CHANGE_SPEED,
    MPC_XY_VEL_MAX) + holds, plus at most a stop and restart per waypoint); taken from the
    GLOBAL_POSITION_INT the mock sends just before each MISSION_ITEM_REACHED (stamped with the
    simulated time of the report)."""
    accel = 5.0
    mock = sitl("--speedup", "20", "--max-accel-mps2", str(accel), "--param", "MPC_XY_VEL_MAX=20")
    legs = ((400.0, 0.0, 10.0, 0.0), (800.0, 0.0, 25.0, 0.0), (800.0, 500.0, 25.0, 5.0), (300.0, 500.0, 30.0, 0.0))
    items = sample_mission(legs=legs)
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert gcs.upload(items) == mavlink.MAV_MISSION_ACCEPTED
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *PX4_MISSION).result == 0
        t_reached: dict[int, float] = {}
        last_pos = None
        complete = landed = False
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (complete and landed):
            m = gcs.recv(["GLOBAL_POSITION_INT", "MISSION_ITEM_REACHED", "MISSION_CURRENT", "EXTENDED_SYS_STATE"],
                         timeout=1.0)
            if m is None:
                continue
            kind = m.get_type()
            if kind == "GLOBAL_POSITION_INT":
                last_pos = m
            elif kind == "MISSION_ITEM_REACHED":
                assert m.seq not in t_reached, f"item {m.seq} reported twice"
                t_reached[m.seq] = last_pos.time_boot_ms / 1000.0
            elif kind == "MISSION_CURRENT":
                complete = m.mission_state == mavlink.MISSION_STATE_COMPLETE
            elif kind == "EXTENDED_SYS_STATE":
                landed = bool(t_reached) and m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        assert complete and landed, f"mission did not finish: {t_reached}\n{mock.log()[-2000:]}"
    assert sorted(t_reached) == list(range(len(items)))
    t0 = t_reached[0]
    for seq, t_lo, t_hi in schedule(items, accel, vel_max=20.0):
        flown = t_reached[seq] - t0
        assert t_lo <= flown <= t_hi, (seq, flown, t_lo, t_hi)
    # the final position is the landing point
    assert abs(last_pos.lat - items[-1].x) <= 30 and abs(last_pos.lon - items[-1].y) <= 30


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_upload_survives_loss_and_duplication(sitl, seed):
    mock = sitl("--loss", "0.2", "--duplicate", "0.05", "--seed", str(seed))
    items = sample_mission(legs=((300.0, 0.0, 10.0, 0.0), (300.0, 300.0, 20.0, 2.0), (0.0, 300.0, 30.0, 0.0),
                                 (-200.0, 100.0, 15.0, 0.0)))
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert gcs.upload(items, timeout=0.25) == mavlink.MAV_MISSION_ACCEPTED
        got = gcs.download(timeout=0.25)
    assert len(got) == len(items)
    assert all(same_item(m, it) for m, it in zip(got, items))
    assert [m.current for m in got].count(1) == 1


def test_upload_cut_off_halfway_keeps_old_mission(sitl):
    mock = sitl("--mission-timeout-s", "1.5")
    old = sample_mission()
    new = sample_mission(legs=((50.0, 50.0, 5.0, 0.0), (60.0, 60.0, 6.0, 0.0), (70.0, 70.0, 7.0, 0.0)))
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert gcs.upload(old) == mavlink.MAV_MISSION_ACCEPTED
        gcs.mav.mission_count_send(1, 1, len(new), 0)
        for _ in range(len(new) // 2):
            req = wait_for(gcs, "MISSION_REQUEST_INT", None, 2, "request")
            it = new[req.seq]
            gcs.mav.mission_item_int_send(1, 1, req.seq, it.frame, it.command, 0, 1, *it.params, it.x, it.y, it.z, 0)
        # meanwhile a download request is ignored, as PX4 does during an upload ("already active") ...
        gcs.mav.mission_request_list_send(1, 1, 0)
        first = wait_for(gcs, ["MISSION_ACK", "MISSION_COUNT"], None, 5, "cancel ACK")
        assert first.get_type() == "MISSION_ACK" and first.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
        # ... and the stored mission is still the old one after the mock gives up on the upload
        got = gcs.download()
        assert len(got) == len(old) and all(same_item(m, it) for m, it in zip(got, old))


def test_sigint_is_a_clean_shutdown(sitl):
    mock = sitl()
    with Gcs(mock.port) as gcs:
        gcs.connect()
    mock.proc.send_signal(signal.SIGINT)
    assert mock.proc.wait(10) == 0


@pytest.mark.parametrize("args", [
    ["--connect", "udpin:0.0.0.0:14999"],
    ["--loss", "1.5"],
    ["--home", "95,10,0"],
    ["--speedup", "0"],
    ["--param", "MPC_XY_VEL_MAX=25"],
    ["--param", "NO_SUCH_PARAM=1"],
    ["--param", "MPC_ACC_HOR=nan"],
])
def test_cli_rejects_bad_input(args):
    r = subprocess.run([sys.executable, "-m", "sitl_mock", *args], capture_output=True, timeout=30)
    assert r.returncode == 2, r.stderr.decode()


def test_udpout_connection_reaches_a_listening_client(sitl):
    """The mode MAVSDK uses: the client listens, the mock sends to it."""
    import os

    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)
    try:
        sitl(connect=f"udpout:127.0.0.1:{port}")
        hb = listener.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        listener.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        av = listener.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5)
        assert av is not None
    finally:
        listener.close()


def test_set_current_and_fence_rally_over_the_wire(sitl):
    mock = sitl()
    items = sample_mission()
    c = mavlink
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert gcs.upload(items) == c.MAV_MISSION_ACCEPTED
        gcs.mav.mission_set_current_send(1, 1, 3)
        wait_for(gcs, "MISSION_CURRENT", lambda m: m.seq == 3, 2, "MISSION_CURRENT 3")
        assert [m.current for m in gcs.download()] == [int(i == 3) for i in range(len(items))]
        assert gcs.command(c.MAV_CMD_DO_SET_MISSION_CURRENT, 2).result == c.MAV_RESULT_ACCEPTED
        assert gcs.command(c.MAV_CMD_DO_SET_MISSION_CURRENT, 99).result == c.MAV_RESULT_DENIED
        mc = wait_for(gcs, "MISSION_CURRENT", None, 2, "MISSION_CURRENT")
        assert (mc.seq, mc.total, mc.mission_state) == (2, len(items), c.MISSION_STATE_NOT_STARTED)
        gcs.mav.mission_set_current_send(1, 1, 500)  # out of range: ignored
        assert gcs.recv("MISSION_CURRENT", timeout=1.5).seq == 2
        # fence (3 inclusion vertices) and one rally point live beside the mission
        home = items[0]
        fence = [type(home)(c.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, (3.0, 0.0, 0.0, 0.0),
                            home.lat + dlat, home.lon + dlon, 0.0)
                 for dlat, dlon in [(0.01, 0.0), (0.0, 0.01), (-0.01, -0.01)]]
        rally = [type(home)(c.MAV_CMD_NAV_RALLY_POINT, 3, (0.0, 0.0, 0.0, 0.0), home.lat, home.lon + 0.001, 30.0)]
        assert gcs.upload(fence, mission_type=c.MAV_MISSION_TYPE_FENCE) == c.MAV_MISSION_ACCEPTED
        assert gcs.upload(rally, mission_type=c.MAV_MISSION_TYPE_RALLY) == c.MAV_MISSION_ACCEPTED
        for kind, expect in ((c.MAV_MISSION_TYPE_MISSION, items), (c.MAV_MISSION_TYPE_FENCE, fence),
                             (c.MAV_MISSION_TYPE_RALLY, rally)):
            got = gcs.download(mission_type=kind)
            assert len(got) == len(expect) and all(same_item(m, it) for m, it in zip(got, expect))
        gcs.mav.mission_clear_all_send(1, 1, c.MAV_MISSION_TYPE_ALL)
        assert wait_for(gcs, "MISSION_ACK", None, 2, "clear ACK").type == c.MAV_MISSION_ACCEPTED
        assert gcs.download() == [] and gcs.download(mission_type=c.MAV_MISSION_TYPE_FENCE) == []
