"""Telemetry messages built from the vehicle state (pure functions of the state).

All ``time_boot_ms`` / ``time_usec`` fields are *simulated* time since the mock started, so a
client can rebuild the simulated timeline from any stream regardless of ``--speedup``.
"""

from __future__ import annotations

import math

from . import px4
from ._mavlink import mavlink
from .geo import LocalFrame
from .vehicle import Snapshot, Vehicle

UINT16_MAX = 65535

#: SYS_STATUS sensors reported present, enabled and healthy: a ready-to-fly vehicle.
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)

#: PX4 v1.14.0, official release (major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL).
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255


def _ms(t: float) -> int:
    return int(t * 1000.0) & 0xFFFFFFFF


def _us(t: float) -> int:
    return int(t * 1e6)


def _clamp16(v: float) -> int:
    return max(-32768, min(32767, int(round(v)))) if math.isfinite(v) else 0


def _i32(v: float) -> int:
    return max(-(2**31), min(2**31 - 1, int(round(v)))) if math.isfinite(v) else 0


def heartbeat(v: Vehicle):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if v.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    main = v.mode[0]
    if main == px4.MAIN_AUTO:
        base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif main in (px4.MAIN_POSCTL, px4.MAIN_ALTCTL):
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif main == px4.MAIN_OFFBOARD:
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    else:
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, px4.encode(*v.mode), status, 3
    )


#: Health-only bits: no geofence breach (MAVProxy reads a missing bit as a breach).
HEALTH_ONLY = mavlink.MAV_SYS_STATUS_GEOFENCE


def sys_status(v: Vehicle):
    return mavlink.MAVLink_sys_status_message(
        SENSORS, SENSORS, SENSORS | HEALTH_ONLY, 250, 16200, 1200 if v.armed else 50, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )


def gps_raw_int(v: Vehicle, frame: LocalFrame):
    s = v.snapshot()
    lat, lon, alt = frame.to_geodetic(s.e, s.n, s.u)
    gs = math.hypot(s.ve, s.vn)
    cog = int(round(math.degrees(math.atan2(s.ve, s.vn)) * 100)) % 36000 if gs > 0.2 else UINT16_MAX
    return mavlink.MAVLink_gps_raw_int_message(
        _us(s.t), mavlink.GPS_FIX_TYPE_3D_FIX, _i32(lat * 1e7), _i32(lon * 1e7),
        _i32(alt * 1000), 70, 100, min(UINT16_MAX - 1, int(round(gs * 100))), cog, 16,
        _i32(alt * 1000), 500, 800, 100, 0, 0,
    )


def global_position_int(s: Snapshot, frame: LocalFrame):
    lat, lon, alt = frame.to_geodetic(s.e, s.n, s.u)
    hdg = int(round(math.degrees(s.yaw) * 100)) % 36000
    return mavlink.MAVLink_global_position_int_message(
        _ms(s.t), _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000),
        _i32(s.u * 1000), _clamp16(s.vn * 100), _clamp16(s.ve * 100), _clamp16(-s.vu * 100), hdg,
    )


def local_position_ned(s: Snapshot):
    return mavlink.MAVLink_local_position_ned_message(_ms(s.t), s.n, s.e, -s.u, s.vn, s.ve, -s.vu)


def attitude(s: Snapshot):
    yaw = math.atan2(math.sin(s.yaw), math.cos(s.yaw))
    return mavlink.MAVLink_attitude_message(_ms(s.t), s.roll, s.pitch, yaw, 0.0, 0.0, 0.0)


def vfr_hud(v: Vehicle, frame: LocalFrame):
    s = v.snapshot()
    gs = math.hypot(s.ve, s.vn)
    hdg = int(round(math.degrees(s.yaw))) % 360
    throttle = 0 if not v.armed else (20 if v.on_ground else 50)
    return mavlink.MAVLink_vfr_hud_message(gs, gs, hdg, throttle, frame.alt0_m + s.u, s.vu)


def extended_sys_state(v: Vehicle):
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, v.landed_state)


def home_position(v: Vehicle, frame: LocalFrame):
    return mavlink.MAVLink_home_position_message(
        int(round(frame.lat0_deg * 1e7)), int(round(frame.lon0_deg * 1e7)), int(round(frame.alt0_m * 1000)),
        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, _us(v.t),
    )


def mission_current(v: Vehicle):
    n = len(v.mission)
    if n == 0:
        mode = 0
    else:
        mode = 1 if v.mode == px4.MISSION else 2
    return mavlink.MAVLink_mission_current_message(
        v.current if n else 0, n if n else UINT16_MAX, v.mission_state, mode
    )


def autopilot_version():
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x4D4F434B, [0] * 18
    )


def statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text.encode("utf-8", "replace")[:50], 0, 0)


#: DEBUG_VECT name of the mock's true position (the telemetry reports the estimate).
TRUE_POSITION_NAME = "TRUE_NED"


def true_position(v: Vehicle):
    """Mock-only ground truth: DEBUG_VECT ``TRUE_NED`` = the true local position (x north, y east,
    z down, m, relative to home) at simulated ``time_usec``; every position message reports
    the estimate, which differs from it by the GPS error."""
    n_, e_, u_ = v.true_pos[1], v.true_pos[0], v.true_pos[2]
    return mavlink.MAVLink_debug_vect_message(TRUE_POSITION_NAME.encode("ascii"), _us(v.t), n_, e_, -u_)
