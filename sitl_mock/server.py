"""The mock autopilot process: link, command handling, telemetry timers and the main loop."""

from __future__ import annotations

import logging
import math
import select
import sys
import threading
import time
from dataclasses import dataclass, field

from . import px4, telemetry
from ._mavlink import COMPID, SYSID, mavlink
from .geo import LocalFrame
from .link import Link
from .mission_store import MISSION, MissionStore
from . import params as px4params
from .params import ParamError, Params
from .vehicle import ACCEPTED, DENIED, UNSUPPORTED, Vehicle, finite

log = logging.getLogger("sitl_mock")

FORCE_MAGIC = 21196  # ARM_DISARM param2 that forces the action


@dataclass
class Config:
    """Everything the mock is started with (see ``sitl-mock --help``)."""

    connect: str = "udpin:127.0.0.1:14550"
    home: tuple = (22.5960, 113.9930, 0.0)  # lat deg, lon deg, alt m AMSL
    speedup: float = 1.0
    loss: float = 0.0
    duplicate: float = 0.0
    seed: int | None = None
    params: Params = field(default_factory=Params)
    physics_step_s: float = 0.02
    mission_retry_s: float = 0.5
    mission_timeout_s: float = 5.0


#: Default stream intervals in wall-clock seconds.  The fast streams run at 10 Hz, times
#: min(speedup, 5) so that a sped-up flight is still sampled densely enough.
SLOW_STREAMS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 0.2,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
FAST_STREAMS = (
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_DEBUG_VECT,
)


def default_intervals(speedup: float) -> dict[int, float]:
    """Stream intervals (wall seconds) by message id for a given speed-up."""
    iv = dict(SLOW_STREAMS)
    fast = 0.1 / max(1.0, min(float(speedup), 5.0))
    for mid in FAST_STREAMS:
        iv[mid] = fast
    return iv


class MockAutopilot:
    """A PX4-like vehicle behind one MAVLink connection.

    ``run()`` blocks until :meth:`stop` is called (from a signal handler or another thread).
    """

    def __init__(self, config: Config):
        self.cfg = config
        lat, lon, alt = config.home
        self.frame = LocalFrame(float(lat), float(lon), float(alt))
        self.vehicle = Vehicle(self.frame, config.params, seed=config.seed)
        self.store = MissionStore(
            on_change=self._on_mission_change,
            get_current=lambda: self.vehicle.current,
            retry_s=config.mission_retry_s,
            timeout_s=config.mission_timeout_s,
        )
        self.link: Link | None = None
        self._stop = threading.Event()
        self._defaults = default_intervals(config.speedup)
        self.intervals = dict(self._defaults)
        self._due: dict[int, float] = {}
        self._peers: set = set()
        self._wall0 = 0.0
        self.params = config.params
        self._builders = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: lambda: telemetry.heartbeat(self.vehicle),
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: lambda: telemetry.sys_status(self.vehicle),
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: lambda: telemetry.gps_raw_int(self.vehicle, self.frame),
            mavlink.MAVLINK_MSG_ID_VFR_HUD: lambda: telemetry.vfr_hud(self.vehicle, self.frame),
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: telemetry.extended_sys_state(self.vehicle),
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: lambda: telemetry.home_position(self.vehicle, self.frame),
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: lambda: telemetry.mission_current(self.vehicle),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda: telemetry.global_position_int(self.vehicle.snapshot(), self.frame),
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda: telemetry.local_position_ned(self.vehicle.snapshot()),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: lambda: telemetry.attitude(self.vehicle.snapshot()),
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: telemetry.autopilot_version,
            mavlink.MAVLINK_MSG_ID_DEBUG_VECT: lambda: telemetry.true_position(self.vehicle),
        }
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
        }
        for name in ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST",
                     "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_CLEAR_ALL"):
            self._handlers[name] = self._on_mission_protocol

    # ================================================================== lifecycle
    def stop(self) -> None:
        """Ask the main loop to finish (thread- and signal-safe)."""
        self._stop.set()

    def run(self) -> None:
        """Open the link and serve until :meth:`stop`."""
        self.link = Link(self.cfg.connect, self.cfg.loss, self.cfg.duplicate, self.cfg.seed)
        lat, lon, alt = self.frame.lat0_deg, self.frame.lon0_deg, self.frame.alt0_m
        print(
            f"sitl-mock: {self.cfg.connect} home={lat:.7f},{lon:.7f},{alt:.1f} speedup={self.cfg.speedup:g} "
            f"loss={self.cfg.loss:g} duplicate={self.cfg.duplicate:g} seed={self.cfg.seed}",
            file=sys.stderr, flush=True,
        )
        self._wall0 = time.monotonic()
        try:
            while not self._stop.is_set():
                self._iterate()
        finally:
            self.link.close()
            log.info("sitl-mock stopped (t_sim=%.1f s)", self.vehicle.t)

    def _iterate(self) -> None:
        now = time.monotonic()
        for msg in self.link.read():
            self._dispatch(msg, now)
        self._advance_physics(time.monotonic())
        self._process_events()
        now = time.monotonic()
        for reply in self.store.tick(now):
            self.send(reply)
        next_due = self._send_streams(now)
        timeout = max(0.0, min(0.01, next_due - time.monotonic()))
        fd = self.link.fileno
        if fd is not None:
            try:
                select.select([fd], [], [], timeout)
            except (OSError, ValueError):
                time.sleep(timeout)
        else:
            time.sleep(timeout)

    def send(self, msg) -> None:
        if self.link is not None:
            self.link.send(msg)

    # ================================================================== simulation
    def _advance_physics(self, now: float) -> None:
        dt = self.cfg.physics_step_s
        target = (now - self._wall0) * self.cfg.speedup
        n = int((target - self.vehicle.t) / dt)
        max_steps = max(50, int(0.5 * self.cfg.speedup / dt))  # at most 0.5 s of wall time behind
        if n > max_steps:
            lag = (n - max_steps) * dt / self.cfg.speedup
            log.warning("simulation fell %.2f s (wall) behind; skipping ahead", lag)
            self._wall0 += lag
            n = max_steps
        for _ in range(max(0, n)):
            self.vehicle.step(dt)

    def _process_events(self) -> None:
        v = self.vehicle
        for ev in v.drain_events():
            try:
                self._event(ev)
            except Exception:
                log.exception("event %s failed", ev.kind)

    def _event(self, ev) -> None:
        info = mavlink.MAV_SEVERITY_INFO
        if ev.kind == "current":
            log.debug("t=%.2f s: current item %d", ev.t, ev.seq)
            self.send(telemetry.mission_current(self.vehicle))
        elif ev.kind == "reached":
            s = ev.state
            if s is not None:
                log.info("t=%.2f s: item %d reached at E=%.1f N=%.1f U=%.1f m", ev.t, ev.seq, s.e, s.n, s.u)
                self.send(telemetry.global_position_int(s, self.frame))
            else:
                log.info("t=%.2f s: item %d reached", ev.t, ev.seq)
            self.send(mavlink.MAVLink_mission_item_reached_message(ev.seq))
        elif ev.kind == "complete":
            log.info("t=%.2f s: mission complete (%d items)", ev.t, len(self.vehicle.mission))
            self.send(telemetry.mission_current(self.vehicle))
            self.send(telemetry.statustext(info, "Mission finished"))
        elif ev.kind in ("mode", "armed", "disarmed"):
            log.info("t=%.2f s: %s", ev.t, ev.text if ev.kind != "mode" else f"mode {ev.text}")
            self.send(telemetry.heartbeat(self.vehicle))
            if ev.kind != "mode":
                self.send(telemetry.statustext(info, ev.text))
        elif ev.kind in ("airborne", "landed"):
            log.info("t=%.2f s: %s", ev.t, ev.text)
            self.send(telemetry.extended_sys_state(self.vehicle))
            self.send(telemetry.statustext(info, ev.text))
        elif ev.kind == "warning":
            log.warning("t=%.2f s: %s", ev.t, ev.text)
            self.send(telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, ev.text))
        else:
            log.info("t=%.2f s: %s", ev.t, ev.text)

    def _send_streams(self, now: float) -> float:
        """Send every stream that is due; returns the wall time the next one is due."""
        next_due = now + 1.0
        for mid, iv in self.intervals.items():
            if iv is None or iv <= 0:
                continue
            due = self._due.get(mid, now)
            if now >= due:
                try:
                    self.send(self._builders[mid]())
                except Exception:
                    log.exception("building message %d failed", mid)
                due = max(due + iv, now + 0.5 * iv)
                self._due[mid] = due
            next_due = min(next_due, due)
        return next_due

    # ================================================================== dispatch
    @staticmethod
    def _for_us(msg) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, SYSID):
            return False
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, COMPID):
            return False
        return True

    def _dispatch(self, msg, now: float) -> None:
        try:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                log.debug("bad data: %s", getattr(msg, "reason", "?"))
                return
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if src == (SYSID, COMPID):
                return  # our own traffic echoed back
            if src not in self._peers:
                self._peers.add(src)
                log.info("first message from %d/%d (%s)", src[0], src[1], kind)
            handler = self._handlers.get(kind)
            if handler is None:
                log.debug("%s from %d/%d ignored", kind, *src)
                return
            if not self._for_us(msg):
                log.debug("%s for %s/%s ignored (not us)", kind, getattr(msg, "target_system", "-"),
                          getattr(msg, "target_component", "-"))
                return
            handler(msg, now)
        except Exception:
            log.exception("handling %s failed; message ignored", getattr(msg, "get_type", lambda: "?")())

    def _on_heartbeat(self, msg, now: float) -> None:
        pass

    def _on_mission_protocol(self, msg, now: float) -> None:
        if (msg.get_type() == "MISSION_COUNT" and int(getattr(msg, "mission_type", 0) or 0) == MISSION
                and self.vehicle.params["MOCK_MIS_AIR_RO"] and not self.vehicle.on_ground):
            # mock-only: a vehicle that takes no mission upload in the air (tests of the ground
            # station's failure path); the mission it flies is kept
            log.warning("MISSION_COUNT from %d/%d refused (MAV_MISSION_ERROR): MOCK_MIS_AIR_RO, in the air",
                        msg.get_srcSystem(), msg.get_srcComponent())
            self.send(mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          mavlink.MAV_MISSION_ERROR, MISSION))
            return
        for reply in self.store.handle(msg, now):
            self.send(reply)

    def _on_mission_change(self, mission_type: int, items: list) -> None:
        if mission_type == MISSION:
            self.vehicle.set_mission(items, current=self.store.upload_current)

    def _on_mission_set_current(self, msg, now: float) -> None:
        result, text = self.vehicle.set_current(int(msg.seq))
        if result != ACCEPTED:
            log.info("MISSION_SET_CURRENT %d ignored: %s", msg.seq, text)
            self.send(telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, text))
        self.send(telemetry.mission_current(self.vehicle))

    def _on_set_mode(self, msg, now: float) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            log.info("SET_MODE without custom mode ignored")
            return
        result, text = self.vehicle.set_mode(px4.decode(msg.custom_mode))
        log.info("SET_MODE %s: %s", px4.name(px4.decode(msg.custom_mode)), text)

    # ================================================================== commands
    def _on_command_long(self, msg, now: float) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(msg, int(msg.command), p, frame=None)

    def _on_command_int(self, msg, now: float) -> None:
        frame = int(msg.frame)
        if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                     mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                     mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            x, y = msg.x / 1e7, msg.y / 1e7
        else:
            x, y = float(msg.x), float(msg.y)
        p = [msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z]
        self._command(msg, int(msg.command), p, frame=frame)

    def _command(self, msg, command: int, p: list, frame: int | None) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            result, text, follow = self._execute(command, p, frame)
        except Exception:
            log.exception("command %d failed", command)
            result, text, follow = mavlink.MAV_RESULT_FAILED, "internal error", []
        self.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1]))
        for m in follow:
            self.send(m)
        name = mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)
        rname = mavlink.enums["MAV_RESULT"][result].name if result in mavlink.enums["MAV_RESULT"] else str(result)
        level = logging.DEBUG if command in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                             mavlink.MAV_CMD_GET_HOME_POSITION,
                                             mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) else logging.INFO
        if result != ACCEPTED and level == logging.DEBUG and command != mavlink.MAV_CMD_REQUEST_MESSAGE:
            level = logging.INFO
        log.log(level, "%s from %d/%d: %s (%s)", name, src[0], src[1], rname[len("MAV_RESULT_"):], text)
        if result in (DENIED,) and level == logging.INFO:
            self.send(telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, text))

    def _alt_rel(self, alt: float, frame: int | None) -> float | None:
        """Altitude relative to home from a command's altitude (COMMAND_LONG: AMSL, as PX4)."""
        if not finite(alt):
            return None
        if frame is None or frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return float(alt) - self.frame.alt0_m
        return float(alt)

    def _en(self, lat: float, lon: float) -> tuple | None:
        if not (finite(lat) and finite(lon)) or (lat == 0 and lon == 0):
            return None
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return None
        e, n, _ = self.frame.to_enu(float(lat), float(lon), self.frame.alt0_m)
        return (e, n)

    def _execute(self, command: int, p: list, frame: int | None) -> tuple[int, str, list]:
        """Run one command: (MAV_RESULT, reason, messages to send after the ACK)."""
        v = self.vehicle
        c = mavlink
        if command == c.MAV_CMD_REQUEST_MESSAGE:
            if not finite(p[0]):
                return DENIED, "no message id", []
            mid = int(p[0])
            builder = self._builders.get(mid)
            if builder is None:
                return UNSUPPORTED, f"message {mid} not available", []
            return ACCEPTED, f"message {mid}", [builder()]
        if command == c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return ACCEPTED, "autopilot version", [telemetry.autopilot_version()]
        if command == c.MAV_CMD_GET_HOME_POSITION:
            return ACCEPTED, "home position", [telemetry.home_position(v, self.frame)]
        if command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (finite(p[0]) and finite(p[1])):
                return DENIED, "bad parameters", []
            mid, us = int(p[0]), float(p[1])
            if mid not in self._builders or mid == c.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return DENIED, f"message {mid} cannot be streamed", []
            if mid == c.MAVLINK_MSG_ID_HEARTBEAT:
                return DENIED, "the heartbeat rate is fixed at 1 Hz", []
            if us < 0:
                self.intervals[mid] = None
                return ACCEPTED, f"message {mid} stopped", []
            if us == 0:
                iv = self._defaults.get(mid)
            else:
                iv = max(us / 1e6, 0.005)
            self.intervals[mid] = iv
            self._due.pop(mid, None)
            return ACCEPTED, f"message {mid} every {iv if iv else 0:.3f} s", []
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            if not finite(p[0]):
                return DENIED, "arm: bad param1", []
            force = finite(p[1]) and int(p[1]) == FORCE_MAGIC
            if round(p[0]) == 1:
                r, t = v.arm()
            elif round(p[0]) == 0:
                r, t = v.disarm(force)
            else:
                return DENIED, f"arm: bad param1 {p[0]}", []
            return r, t, []
        if command == c.MAV_CMD_DO_SET_MODE:
            if not finite(p[0]) or not int(p[0]) & c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return DENIED, "only PX4 custom modes are supported", []
            main = int(p[1]) if finite(p[1]) else 0
            sub = int(p[2]) if finite(p[2]) else 0
            r, t = v.set_mode((main, sub))
            return r, t, []
        if command == c.MAV_CMD_MISSION_START:
            if v.mode == px4.MISSION and v.mission_state == c.MISSION_STATE_ACTIVE:
                return ACCEPTED, "mission already running", []
            first = int(p[0]) if finite(p[0]) and p[0] >= 0 else None
            if first is not None and first >= len(v.mission) and v.mission:
                return DENIED, f"no mission item {first}", []
            r, t = v.start_mission(first)
            return r, t, []
        if command == c.MAV_CMD_NAV_TAKEOFF:
            r, t = v.takeoff(self._alt_rel(p[6], frame))
            return r, t, []
        if command == c.MAV_CMD_NAV_LAND:
            r, t = v.land(self._en(p[4], p[5]))
            return r, t, []
        if command == c.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            r, t = v.rtl()
            return r, t, []
        if command == c.MAV_CMD_DO_CHANGE_SPEED:
            r, t = v.change_speed(p[0], p[1])
            return r, t, []
        if command == c.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not finite(p[0]):
                return DENIED, "bad sequence", []
            r, t = v.set_current(int(p[0]))
            return r, t, [telemetry.mission_current(v)]
        return UNSUPPORTED, "not supported", []

    # ================================================================== parameters
    def _param_value(self, name: str):
        """PARAM_VALUE as PX4 sends it (INT32 bytewise in the float field)."""
        d = px4params.DEFS[name]
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), px4params.encode(name, self.params[name]), d.type,
            len(self.params), self.params.index(name))

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _on_param_request_list(self, msg, now: float) -> None:
        for name in self.params:
            self.send(self._param_value(name))

    def _on_param_request_read(self, msg, now: float) -> None:
        names = px4params.NAMES
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self.send(self._param_value(names[msg.param_index]))
            else:
                log.info("PARAM_REQUEST_READ: no parameter with index %d", msg.param_index)
            return
        name = self._param_name(msg.param_id)
        if name in self.params:
            self.send(self._param_value(name))
        else:
            log.info("PARAM_REQUEST_READ: unknown parameter %r", name)

    def _on_param_set(self, msg, now: float) -> None:
        """Set a parameter if PX4 would accept the value; always answer a known name with its
        (possibly unchanged) PARAM_VALUE, and say why a value was refused."""
        name = self._param_name(msg.param_id)
        try:
            if name not in self.params:
                raise ParamError(f"{name}: unknown parameter")
            value = self.params.set(name, px4params.decode(name, msg.param_value, msg.param_type))
        except ParamError as exc:
            log.warning("PARAM_SET refused: %s", exc)
            self.send(telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, str(exc)))
            if name in self.params:
                self.send(self._param_value(name))
            return
        log.info("parameter %s set to %g", name, value)
        self.send(self._param_value(name))

    def _on_set_position_target_local_ned(self, msg, now: float) -> None:
        """MavlinkReceiver::handle_message_set_position_target_local_ned: the type_mask's ignored
        fields become NaN (not controlled); LOCAL_NED, or BODY_NED for velocity and
        acceleration (rotated by the heading); FORCE_SET is refused.  Every accepted message is
        proof of life for OFFBOARD; it is flown only in OFFBOARD."""
        c = mavlink
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        if mask & c.POSITION_TARGET_TYPEMASK_FORCE_SET:
            log.info("SET_POSITION_TARGET_LOCAL_NED: force set-points are not supported")
            return
        if frame not in (c.MAV_FRAME_LOCAL_NED, c.MAV_FRAME_BODY_NED):
            log.info("SET_POSITION_TARGET_LOCAL_NED: frame %d not supported", frame)
            return
        nan = float("nan")

        def field(bit, value):
            return nan if mask & bit else float(value)

        t = c
        ned_p = (field(t.POSITION_TARGET_TYPEMASK_X_IGNORE, msg.x), field(t.POSITION_TARGET_TYPEMASK_Y_IGNORE, msg.y),
                 field(t.POSITION_TARGET_TYPEMASK_Z_IGNORE, msg.z))
        ned_v = (field(t.POSITION_TARGET_TYPEMASK_VX_IGNORE, msg.vx), field(t.POSITION_TARGET_TYPEMASK_VY_IGNORE, msg.vy),
                 field(t.POSITION_TARGET_TYPEMASK_VZ_IGNORE, msg.vz))
        ned_a = (field(t.POSITION_TARGET_TYPEMASK_AX_IGNORE, msg.afx), field(t.POSITION_TARGET_TYPEMASK_AY_IGNORE, msg.afy),
                 field(t.POSITION_TARGET_TYPEMASK_AZ_IGNORE, msg.afz))
        if frame == c.MAV_FRAME_BODY_NED:
            ned_p = (nan, nan, nan)
            ned_v, ned_a = self._body_to_ned(ned_v), self._body_to_ned(ned_a)
        enu = lambda v: (v[1], v[0], -v[2])  # noqa: E731
        self.vehicle.offboard_setpoint(enu(ned_p), enu(ned_v), enu(ned_a))

    def _body_to_ned(self, v: tuple) -> tuple:
        yaw = self.vehicle.yaw  # heading from north, clockwise
        cy, sy = math.cos(yaw), math.sin(yaw)
        return (cy * v[0] - sy * v[1], sy * v[0] + cy * v[1], v[2])

    def _on_ping(self, msg, now: float) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request, not a response
            self.send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_timesync(self, msg, now: float) -> None:
        if msg.tc1 == 0:
            self.send(mavlink.MAVLink_timesync_message(int(self.vehicle.t * 1e9), msg.ts1))
