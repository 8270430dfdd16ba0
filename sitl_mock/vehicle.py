"""PX4-like multicopter (v1.14-v1.16 auto modes) and mission executor.

Pure simulation: no sockets, no wall clock.  :meth:`Vehicle.step` advances simulated time by a
fixed step ``dt`` (seconds); commands are plain method calls returning a ``MAV_RESULT`` and a
reason; everything a ground station should hear about is appended to :attr:`Vehicle.events`
(drained by the server).  Parameters are PX4's (:mod:`sitl_mock.params`), read every step, so
a PARAM_SET takes effect at once.

Navigator (every 50 ms of simulated time, PX4's 20 Hz loop)
    Keeps the position set-point triplet: previous set-point, current (position / takeoff /
    land / loiter, with its acceptance radius R = waypoint param2 if > 0 else NAV_ACC_RAD) and
    the next *position* item (DO items such as DO_CHANGE_SPEED are skipped when looking
    ahead).  A waypoint is a stop (no next) if it holds (param1 > 0), has autocontinue off, or
    no position item follows.  A waypoint is reached when the vehicle is within R horizontally
    *and* NAV_MC_ALT_RAD vertically; its hold counts from that moment and MISSION_ITEM_REACHED
    is sent when the hold ends.  A DO item is issued when it becomes current and is reached on
    the next cycle; DO_CHANGE_SPEED param2 > 0 sets the cruise speed (anything else restores
    MPC_XY_CRUISE), which the trajectory caps at MPC_XY_VEL_MAX.  Starting or resuming the
    mission resets the cruise speed and replays the speed items before the current one (v1.15+).  NAV_LAND first flies to the land point at the current altitude (a stop
    waypoint), then descends there; MISSION_SET_CURRENT, mode changes and a new mission make the
    next leg a direct flight (no valid previous set-point).

Trajectory (every step; :mod:`sitl_mock.trajectory`)
    PX4's FlightTaskAuto + PositionSmoothing: per-axis jerk-limited velocity smoothing
    (MPC_JERK_AUTO, MPC_ACC_HOR horizontally, MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX vertically),
    x and y time-synchronised, speed from the look-ahead over (trajectory position, target,
    next) that assumes a stop at next: corner law sqrt(MPC_XY_TRAJ_P MPC_ACC_HOR R tan(alpha/2))
    and braking law v^2 + (4a^2/j) v = 2ad + v_end^2.  Climb at MPC_Z_V_AUTO_UP (MPC_TKO_SPEED
    during takeoff below MPC_LAND_ALT1, acceleration <= MPC_TKO_SPEED / MPC_TKO_RAMP_T),
    descend at MPC_Z_V_AUTO_DN; landing descends at MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1,
    MPC_LAND_SPEED below MPC_LAND_ALT2, linear in between.

Vehicle
    Flies the set-point through PX4's PositionControl (:mod:`sitl_mock.control`) in the wind of
    :mod:`sitl_mock.disturbance`; in still air it is exactly on the trajectory set-point, in
    wind or gusts it lags (and the MPC_XY_ERR_MAX time stretch engages).  ``pos`` is the
    estimate (truth + GPS error) that the navigator, the controller and the telemetry use;
    ``true_pos`` is the truth.  The vertical axis follows its set-point exactly.  Touchdown is detected when the trajectory reaches the ground while
    descending; the vehicle disarms COM_DISARM_LAND seconds later.  Heading follows the
    horizontal velocity; roll and pitch follow the horizontal acceleration.

OFFBOARD (PX4 commander + mc_pos_control)
    Refused (TEMPORARILY_REJECTED) unless a set-point controlling position or velocity arrived
    within COM_OF_LOSS_T; flown straight by PositionControl (no smoothing, no acceptance
    radius).  A stream older than COM_OF_LOSS_T switches to AUTO.LOITER (hold) and, after
    COM_FAIL_ACT_T, to COM_OBL_RC_ACT's action (0/2 POSCTL, 1 ALTCTL, 3 RTL, 4 LAND, 5 stay in
    hold, 6/7 disarm); another mode change in between cancels it.

Takeoff, RTL, modes (PX4)
    NAV_TAKEOFF climbs at the current position to its altitude (MIS_TAKEOFF_ALT if none), then
    flies to its lat/lon if that is farther than R.  A mission started on the ground whose
    first navigation item is a waypoint climbs first.  NAV_RETURN_TO_LAUNCH climbs to at least
    RTL_RETURN_ALT, flies home and lands.  AUTO.MISSION runs the mission; AUTO.LOITER / POSCTL
    / ... hold at the braking stop point; AUTO.TAKEOFF climbs to MIS_TAKEOFF_ALT then holds;
    AUTO.LAND lands here; AUTO.RTL returns.  Leaving AUTO.MISSION pauses the mission; coming
    back resumes the current item.  Starting a completed mission restarts it from item 0.
    A mission upload during a mission continues at the item flagged current in the upload, else
    at the same seq in the new list (PX4 v1.15+, :meth:`Vehicle.set_mission`); a clear during a
    mission switches to AUTO.LOITER.  Items with
    lat = lon = 0 mean "the current position".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from . import px4
from ._mavlink import mavlink
from .control import HorizontalControl
from .disturbance import Disturbances
from .geo import LocalFrame
from .items import AMSL_FRAMES, MissionItem
from .params import Params
from .trajectory import EPS, Limits, PositionSmoothing

G = 9.80665

NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
NAV_LOITER_UNLIM = mavlink.MAV_CMD_NAV_LOITER_UNLIM
NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME
NAV_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND = mavlink.MAV_CMD_NAV_LAND
NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
DO_JUMP = mavlink.MAV_CMD_DO_JUMP

#: Navigation commands the executor flies.
NAV_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF})
#: Altitudes above home beyond this (m) are refused.
MAX_ALT_M = 10_000.0
#: Navigator period (s): PX4 limits its loop to 20 Hz.
NAV_DT = 0.05
#: Highest MAV_CMD id that is a navigation command (MAV_CMD_NAV_LAST).
NAV_LAST = 95

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
OFFBOARD = (px4.MAIN_OFFBOARD, 0)
#: COM_OBL_RC_ACT values and the mode (or action) each one ends in.
OBL_ACTIONS = {0: "POSCTL", 1: "ALTCTL", 2: "POSCTL", 3: "RTL", 4: "LAND", 5: "HOLD", 6: "TERMINATE", 7: "DISARM"}
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

NO_MISSION = mavlink.MISSION_STATE_NO_MISSION
NOT_STARTED = mavlink.MISSION_STATE_NOT_STARTED
ACTIVE = mavlink.MISSION_STATE_ACTIVE
PAUSED = mavlink.MISSION_STATE_PAUSED
COMPLETE = mavlink.MISSION_STATE_COMPLETE


def finite(v) -> bool:
    """True for a finite real number (MAVLink uses NaN for "unused")."""
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


@dataclass(frozen=True)
class Snapshot:
    """Vehicle state at simulated time ``t`` (s): ENU position (m), velocity (m/s), angles (rad)."""

    t: float
    e: float
    n: float
    u: float
    ve: float
    vn: float
    vu: float
    roll: float
    pitch: float
    yaw: float


@dataclass(frozen=True)
class Event:
    """Something a ground station should hear about, at simulated time ``t`` (s).

    kind: ``current`` (seq became current), ``reached`` (seq reached), ``complete`` (mission
    done), ``mode``, ``armed``, ``disarmed``, ``airborne``, ``landed``, ``info``, ``warning``.
    """

    t: float
    kind: str
    seq: int = -1
    text: str = ""
    state: Snapshot | None = None


@dataclass
class _Work:
    """One navigator set-point (the 'current' of PX4's position set-point triplet).

    kind: ``position`` (waypoint, hold), ``takeoff`` (climb here), ``land`` (descend at e/n),
    ``loiter`` (hold until told otherwise).  ``target`` entries may be None (= the vehicle's
    value when the set-point becomes active); ``next`` is the next position set-point, None
    for a stop waypoint."""

    kind: str
    target: tuple
    radius: float
    hold: float = 0.0
    next: tuple | None = None
    seq: int = -1  # mission item reported reached when this set-point completes
    on_done: Callable[[], None] | None = None
    started: bool = False
    resolved: tuple | None = None
    next_resolved: tuple | None = None
    prev: tuple | None = None
    t_in: float | None = None  # when the position condition first held (the hold counts from it)


class Vehicle:
    """PX4-like multicopter: navigator at 20 Hz, FlightTaskAuto trajectory at every step."""

    def __init__(self, frame: LocalFrame, params: Params | None = None, seed: int | None = None):
        self.frame = frame
        self.params = params if params is not None else Params()
        self.t = 0.0
        self.true_pos = [0.0, 0.0, 0.0]  # the truth (ENU, m); ``pos`` is the estimate PX4 flies by
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.dist = Disturbances(self.params, seed)
        self.ctrl = HorizontalControl()
        self._exact = True  # the vehicle is on its auto-mode set-point (still air, no error)
        self._ob_sp: tuple | None = None  # (t, pos, vel, acc) of the last offboard set-point, ENU
        self._failsafe: tuple | None = None  # (time of the action, COM_OBL_RC_ACT) while holding
        self.acc = [0.0, 0.0, 0.0]
        self.roll = self.pitch = self.yaw = 0.0
        self.armed = False
        self.on_ground = True
        self.mode = px4.LOITER
        self.cruise_mps = -1.0  # navigator cruise speed; <= 0 means MPC_XY_CRUISE
        self._pending_speed: float | None = None
        self.mission: list[MissionItem] = []
        self.current = 0
        self._state = NO_MISSION
        self.events: list[Event] = []
        self._works: list[_Work] = []
        self._works_item: int | None = None
        self._sp: _Work | None = None  # the active set-point (kept while a DO item is handled)
        self._prev_valid = False
        self._disarm_at: float | None = None
        self._jumps: dict[int, int] = {}
        self._nav_t = 0.0
        self._do_cycle = False
        self._do_issued: int | None = None
        self.traj = PositionSmoothing()
        self._ft_key = None
        self._ft_state = None
        self._ft_wps = None

    # ------------------------------------------------------------------ state access
    @property
    def mission_state(self) -> int:
        """MISSION_STATE_* for MISSION_CURRENT."""
        return NO_MISSION if not self.mission else self._state

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE_* for EXTENDED_SYS_STATE."""
        if self.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        sp = self._sp
        if sp is not None and sp.kind == "land":
            return mavlink.MAV_LANDED_STATE_LANDING
        if sp is not None and sp.kind == "takeoff" and self.pos[2] < 2.0 and self.vel[2] > 0.1:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def cruise_speed(self) -> float:
        """Horizontal cruise the trajectory uses: DO_CHANGE_SPEED or MPC_XY_CRUISE, <= MPC_XY_VEL_MAX."""
        p = self.params
        c = self.cruise_mps if finite(self.cruise_mps) and self.cruise_mps > EPS else p["MPC_XY_CRUISE"]
        return min(c, p["MPC_XY_VEL_MAX"])

    def snapshot(self) -> Snapshot:
        e, n, u = self.pos
        ve, vn, vu = self.vel
        return Snapshot(self.t, e, n, u, ve, vn, vu, self.roll, self.pitch, self.yaw)

    def _emit(self, kind: str, seq: int = -1, text: str = "", state: bool = False) -> None:
        self.events.append(Event(self.t, kind, seq, text, self.snapshot() if state else None))

    def drain_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    # ------------------------------------------------------------------ commands
    def arm(self) -> tuple[int, str]:
        """Arm (preflight checks always pass)."""
        if not self.armed:
            self.armed = True
            self._disarm_at = None
            self._emit("armed", text="Armed")
            if self.mode != px4.MISSION:
                self._enter_mode(self.mode)
        return ACCEPTED, "armed"

    def disarm(self, force: bool = False) -> tuple[int, str]:
        """Disarm; refused in the air unless forced (then the vehicle drops to the ground)."""
        if not self.armed:
            return ACCEPTED, "already disarmed"
        if not self.on_ground and not force:
            return DENIED, "disarm refused: in air"
        self._set_disarmed("Disarmed" if self.on_ground else "Force disarmed in air")
        return ACCEPTED, "disarmed"

    def set_mode(self, mode: tuple[int, int]) -> tuple[int, str]:
        """Switch PX4 mode (main, sub)."""
        mode = (int(mode[0]), int(mode[1]) if int(mode[0]) == px4.MAIN_AUTO else 0)
        if not px4.is_known(mode) or mode == (px4.MAIN_AUTO, px4.SUB_AUTO_READY):
            return DENIED, f"unknown mode {mode}"
        if mode == OFFBOARD:
            if not self.offboard_signal_ok():
                return TEMPORARILY_REJECTED, "offboard refused: no recent setpoint stream"
            self._failsafe = None
            self._change_mode(OFFBOARD, build=False)
            return ACCEPTED, "OFFBOARD"
        self._failsafe = None
        if mode == px4.MISSION:
            return self.start_mission()
        if mode == px4.TAKEOFF:
            return self.takeoff(None)
        if mode in (px4.LAND, px4.RTL):
            if not self.armed or self.on_ground:
                return DENIED, f"{px4.name(mode)} refused: not flying"
        self._change_mode(mode)
        return ACCEPTED, px4.name(mode)

    # ------------------------------------------------------------------ offboard
    def offboard_setpoint(self, pos, vel, acc) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, in ENU (NaN = not controlled): PX4 publishes
        offboard_control_mode (the proof of life) for every one, and the set-point is flown
        only while in OFFBOARD."""
        self._ob_sp = (self.t, tuple(pos), tuple(vel), tuple(acc))

    def offboard_signal_ok(self) -> bool:
        """OffboardChecks: a set-point controlling position or velocity no older than COM_OF_LOSS_T."""
        sp = self._ob_sp
        if sp is None or self.t - sp[0] > self.params["COM_OF_LOSS_T"] + 1e-9:
            return False
        return any(finite(x) for x in sp[1] + sp[2])

    def _offboard_lost(self) -> None:
        """Failsafe: hold for COM_FAIL_ACT_T, then COM_OBL_RC_ACT."""
        act = int(self.params["COM_OBL_RC_ACT"])
        self._emit("warning", text=f"Offboard signal lost: hold, then {OBL_ACTIONS.get(act, act)}")
        self._change_mode(px4.LOITER)
        self._failsafe = (self.t + self.params["COM_FAIL_ACT_T"], act)

    def _failsafe_action(self) -> None:
        act = self._failsafe[1]
        self._failsafe = None
        name = OBL_ACTIONS.get(act, "HOLD")
        if name == "POSCTL":
            self._change_mode((px4.MAIN_POSCTL, 0))
        elif name == "ALTCTL":
            self._change_mode((px4.MAIN_ALTCTL, 0))
        elif name == "RTL":
            self.rtl()
        elif name == "LAND":
            self.land()
        elif name in ("TERMINATE", "DISARM"):
            self.disarm(force=True)

    def start_mission(self, first: int | None = None, last: int | None = None) -> tuple[int, str]:
        """Start (or resume) the mission in AUTO.MISSION; ``first`` (optional) becomes current."""
        if not self.armed:
            return DENIED, "mission start refused: disarmed"
        if not self.mission:
            return DENIED, "mission start refused: no mission"
        if first is not None and not (0 <= first < len(self.mission)):
            return DENIED, f"mission start refused: bad first item {first}"
        if self.mode == px4.MISSION and self._state == ACTIVE and first is None:
            return ACCEPTED, "mission already running"
        if first is not None:
            self._set_current(first)
        elif self._state == COMPLETE:
            self._jumps = {}
            self._set_current(0)
        self._state = ACTIVE
        # activation resets the cruise speed; v1.15+ replays the speed items already passed
        self.cruise_mps = self._cached_speed()
        self._pending_speed = None
        self._change_mode(px4.MISSION)
        return ACCEPTED, "mission started"

    def _cached_speed(self) -> float:
        """Cruise after the DO_CHANGE_SPEED items before the current one (-1 = MPC_XY_CRUISE)."""
        for it in reversed(self.mission[:self.current]):
            if it.command == DO_CHANGE_SPEED:
                return float(it.param2) if finite(it.param2) and it.param2 > EPS else -1.0
        return -1.0

    def set_current(self, seq: int) -> tuple[int, str]:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT (the next leg is a direct flight)."""
        if not (0 <= seq < len(self.mission)):
            return DENIED, f"no mission item {seq}"
        if self._state == COMPLETE:
            self._state = NOT_STARTED
        self._set_current(seq)
        return ACCEPTED, f"current item {seq}"

    def set_mission(self, items: list[MissionItem], current: int = -1) -> None:
        """Replace the mission (after a completed upload or a clear).

        ``current`` is the seq of the uploaded item flagged ``current = 1`` (-1: none).  A new
        mission while the mission runs is flown on as PX4 v1.15+ does
        (``MissionBase::updateMavlinkMission`` / ``onMissionUpdate``): the current item becomes
        the flagged one, else the old index constrained to the new list, the triplet is reset
        (a direct flight to that item, its reached / hold state restarted) and the cruise speed
        is kept; an empty mission while running holds (PX4: "No valid mission available,
        loitering").  On the ground or paused, the mission starts at the flagged item or 0.
        """
        running = self.mode == px4.MISSION and self._state == ACTIVE
        old = self.current
        self.mission = list(items)
        self._jumps = {}
        n = len(self.mission)
        if 0 <= current < n:
            seq = current
        elif running and n:
            seq = min(max(old, 0), n - 1)
        else:
            seq = 0
        self._state = (ACTIVE if running else NOT_STARTED) if n else NO_MISSION
        self.current = seq
        self._works, self._works_item = [], None
        self._do_issued = None
        self._prev_valid = False
        self._emit("current", seq)
        if running and not n:
            self._emit("warning", text="Mission cleared during flight: holding")
            self._change_mode(px4.LOITER)
        elif running:
            self._emit("info", seq, f"Mission updated during flight: continuing at item {seq}")

    def takeoff(self, alt_rel_m: float | None, en: tuple[float, float] | None = None) -> tuple[int, str]:
        """NAV_TAKEOFF command: climb to ``alt_rel_m`` above home (None = MIS_TAKEOFF_ALT), then hold."""
        if not self.armed:
            return DENIED, "takeoff refused: disarmed"
        if not self.on_ground:
            return DENIED, "takeoff refused: already flying"
        alt = alt_rel_m if alt_rel_m is not None and finite(alt_rel_m) and alt_rel_m > 0.5 else self.params["MIS_TAKEOFF_ALT"]
        if alt > MAX_ALT_M:
            return DENIED, f"takeoff refused: altitude {alt:g} m"
        self._change_mode(px4.TAKEOFF, build=False)
        self._works = [_Work("takeoff", (None, None, alt), self._acc_rad(), on_done=self._takeoff_done)]
        return ACCEPTED, f"takeoff to {alt:.1f} m"

    def land(self, en: tuple[float, float] | None = None) -> tuple[int, str]:
        """NAV_LAND command: land at ``en`` (ENU east/north) or here."""
        if not self.armed or self.on_ground:
            return DENIED, "land refused: not flying"
        self._change_mode(px4.LAND, build=False)
        self._works = self._land_works(en)
        return ACCEPTED, "landing"

    def rtl(self) -> tuple[int, str]:
        """NAV_RETURN_TO_LAUNCH command."""
        if not self.armed or self.on_ground:
            return DENIED, "RTL refused: not flying"
        self._change_mode(px4.RTL)
        return ACCEPTED, "returning"

    def change_speed(self, kind: float, speed: float) -> tuple[int, str]:
        """DO_CHANGE_SPEED as PX4's navigator handles it, on its next cycle: param2 > 0 sets the
        cruise speed (capped at MPC_XY_VEL_MAX when flown), anything else restores MPC_XY_CRUISE;
        param1 (speed type) is ignored."""
        v = float(speed) if finite(speed) and speed > EPS else -1.0
        self._pending_speed = v
        if v < 0:
            return ACCEPTED, "speed back to MPC_XY_CRUISE"
        cap = self.params["MPC_XY_VEL_MAX"]
        return ACCEPTED, f"speed {v:.2f} m/s" + (f" (flown at MPC_XY_VEL_MAX {cap:g})" if v > cap else "")

    # ------------------------------------------------------------------ mode machinery
    def _change_mode(self, mode: tuple[int, int], build: bool = True) -> None:
        old = self.mode
        if old == px4.MISSION and mode != px4.MISSION and self._state == ACTIVE:
            self._state = PAUSED
        if mode == px4.MISSION and self._state == PAUSED:
            self._state = ACTIVE
        self.mode = mode
        if old != mode:
            self._emit("mode", text=px4.name(mode))
        self._works, self._works_item = [], None
        self._prev_valid = False
        if build:
            self._enter_mode(mode)

    def _enter_mode(self, mode: tuple[int, int]) -> None:
        """Set-points of a non-mission mode."""
        self._works = []
        if not self.armed or self.on_ground:
            return
        if mode == px4.RTL:
            self._works = self._rtl_works()
        elif mode == px4.LAND:
            self._works = self._land_works(None)
        elif mode != px4.MISSION:
            self._works = [self._loiter_work()]

    def _stop_point(self) -> tuple[float, float]:
        """Where the vehicle can stop from its current horizontal speed (braking law)."""
        ve, vn, _ = self.vel
        v = math.hypot(ve, vn)
        if v < 0.1:
            return self.pos[0], self.pos[1]
        a, j = self.params["MPC_ACC_HOR"], self.params["MPC_JERK_AUTO"]
        d = (v * v + 4.0 * a * a * v / j) / (2.0 * a)
        return self.pos[0] + ve / v * d, self.pos[1] + vn / v * d

    def _loiter_work(self) -> _Work:
        e, n = self._stop_point()
        return _Work("loiter", (e, n, self.pos[2]), self._acc_rad(), hold=math.inf)

    def _rtl_works(self) -> list[_Work]:
        alt = max(self.pos[2], self.params["RTL_RETURN_ALT"])
        r = self._acc_rad()
        works = []
        if alt - self.pos[2] > self.params["NAV_MC_ALT_RAD"]:
            works.append(_Work("position", (None, None, alt), r))
        works.append(_Work("position", (0.0, 0.0, alt), r))
        works += self._land_works((0.0, 0.0))
        return works

    def _land_works(self, en: tuple | None, seq: int = -1) -> list[_Work]:
        """Fly to the land position at the current altitude, stop, then descend (PX4's
        'move to land' work item for rotary wings)."""
        works = []
        if en is not None and math.hypot(en[0] - self.pos[0], en[1] - self.pos[1]) > self._acc_rad():
            u = self._sp.resolved[2] if self._sp is not None and self._sp.resolved and self._sp.resolved[2] is not None else None
            works.append(_Work("position", (en[0], en[1], u), self._acc_rad()))
        works.append(_Work("land", (None, None, None) if en is None else (en[0], en[1], None), self._acc_rad(), seq=seq))
        return works

    def _takeoff_done(self) -> None:
        self._change_mode(px4.LOITER)

    def _set_disarmed(self, text: str) -> None:
        self.armed = False
        self._disarm_at = None
        self._works, self._works_item = [], None
        self._sp = None
        if self.mode == px4.MISSION and self._state == ACTIVE:
            self._state = PAUSED
        if not self.on_ground:
            self.true_pos[2] = self.pos[2] = 0.0
            self.on_ground = True
            self._emit("landed", text="Vehicle dropped to the ground")
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]
        self.traj.reset(self.pos)
        self._emit("disarmed", text=text)

    def _acc_rad(self) -> float:
        return self.params["NAV_ACC_RAD"]

    # ------------------------------------------------------------------ mission execution
    def _set_current(self, seq: int) -> None:
        self.current = seq
        self._works_item = None
        self._do_issued = None
        if self.mode == px4.MISSION:
            self._works = []
            self._prev_valid = False  # MISSION_SET_CURRENT invalidates the previous set-point
        self._emit("current", seq)

    def _item_target(self, item: MissionItem) -> tuple:
        """(e | None, n | None, up) of a nav item; None when lat = lon = 0 (current position)."""
        if item.x == 0 and item.y == 0:
            e = n = None
        else:
            e, n, _ = self.frame.to_enu(item.lat_deg, item.lon_deg, self.frame.alt0_m)
        u = item.z - self.frame.alt0_m if item.frame in AMSL_FRAMES else item.z
        return (e, n, u if finite(u) else None)

    def _radius(self, item: MissionItem) -> float:
        """param2 of a waypoint if > 0, else NAV_ACC_RAD (multicopter rule)."""
        r = item.param2 if item.command == NAV_WAYPOINT else float("nan")
        return float(r) if finite(r) and r > EPS else self._acc_rad()

    def _next_position(self, seq: int, here: tuple) -> tuple | None:
        """The next position set-point after item ``seq`` (skipping DO items such as
        DO_CHANGE_SPEED), with its unknown coordinates taken from ``here``; None = stop."""
        for it in self.mission[seq + 1:]:
            c = it.command
            if c == DO_JUMP:
                return None
            if c in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_TAKEOFF):
                e, n, u = self._item_target(it)
                return (here[0] if e is None else e, here[1] if n is None else n, here[2] if u is None else u)
            if c == NAV_LAND:  # PX4 first moves to the land point at the current altitude
                e, n, _ = self._item_target(it)
                return here if e is None else (e, n, here[2])
            if c in NAV_COMMANDS:
                return None
        return None

    def _mission_tick(self) -> bool:
        """Make sure the set-points belong to the current item.  A DO item is executed and
        reached at once but costs a navigator cycle (False = wait for the next cycle)."""
        for _ in range(64):
            if self._works_item == self.current or self._state != ACTIVE:
                return True
            if not (0 <= self.current < len(self.mission)):
                self._mission_complete()
                return False
            item = self.mission[self.current]
            if item.command in NAV_COMMANDS:
                self._works = self._nav_works(item)
                self._works_item = self.current
                return True
            if item.command == DO_JUMP:
                self._do_jump(item)
                continue
            seq = self.current
            if self._do_issued != seq:  # issued on this cycle, reached on the next
                self._do_issued = seq
                if item.command == DO_CHANGE_SPEED:
                    result, text = self.change_speed(item.param1, item.param2)
                    self._emit("info" if result == ACCEPTED else "warning", seq, f"item {seq}: {text}")
                else:
                    self._emit("info", seq, f"item {seq}: command {item.command} ignored")
                return False
            if self._do_cycle:
                return False
            self._do_cycle = True
            self._do_issued = None
            self._emit("reached", seq, state=True)
            self._advance()
        return False

    def _do_jump(self, item: MissionItem) -> None:
        seq = self.current
        target = int(item.param1) if finite(item.param1) else -1
        repeat = int(item.param2) if finite(item.param2) else 0
        left = self._jumps.get(seq, repeat)
        if 0 <= target < len(self.mission) and (repeat < 0 or left > 0):
            self._jumps[seq] = left - 1 if repeat >= 0 else -1
            self._set_current(target)
            self._prev_valid = True  # a jump keeps flying the mission's legs
            return
        self._advance()

    def _advance(self) -> None:
        if self.current + 1 < len(self.mission):
            self.current += 1
            self._works_item = None
            self._emit("current", self.current)
        else:
            self._mission_complete()

    def _mission_complete(self) -> None:
        self._state = COMPLETE
        self._works, self._works_item = [], None
        self._emit("complete", self.current, "Mission finished")
        if not self.on_ground and self.armed:
            self._change_mode(px4.LOITER)

    def _nav_works(self, item: MissionItem) -> list[_Work]:
        """Set-points flying one navigation item (the last one reports the item reached)."""
        seq = self.current
        e, n, u = self._item_target(item)
        radius = self._radius(item)
        cmd = item.command
        p = self.params
        if cmd in (NAV_LAND, NAV_RTL) and self.on_ground:
            self._emit("reached", seq, state=True)
            return [_Work("position", (None, None, 0.0), radius, seq=-1, on_done=self._advance)]
        if cmd == NAV_LAND:
            works = self._land_works(None if e is None else (e, n), seq=seq)
        elif cmd == NAV_RTL:
            works = self._rtl_works()
            works[-1].seq = seq
        elif cmd == NAV_TAKEOFF:
            alt = u if u is not None and u > 0.5 else p["MIS_TAKEOFF_ALT"]
            works = []
            if self.on_ground or abs(self.pos[2] - alt) > p["NAV_MC_ALT_RAD"]:
                works.append(_Work("takeoff", (None, None, alt), radius))
            if e is not None and math.hypot(e - self.pos[0], n - self.pos[1]) > radius:
                works.append(_Work("position", (e, n, alt), radius))
            if not works:
                works.append(_Work("position", (None, None, alt), radius))
            works[-1].seq = seq
        else:  # NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM
            if u is None:
                u = self._sp.resolved[2] if self._sp is not None and self._sp.resolved else self.pos[2]
            if self.on_ground and u < p["NAV_MC_ALT_RAD"]:
                self._emit("info", seq, f"item {seq}: waypoint on the ground, skipped")
                self._emit("reached", seq, state=True)
                return [_Work("position", (None, None, 0.0), radius, on_done=self._advance)]
            hold = math.inf if cmd == NAV_LOITER_UNLIM else (
                float(item.param1) if finite(item.param1) and item.param1 > 0 else 0.0)
            works = []
            if self.on_ground:  # a mission without takeoff climbs first, as PX4 does
                works.append(_Work("takeoff", (None, None, max(u, p["MIS_TAKEOFF_ALT"])), radius))
            # a stop waypoint: hold > 0, autocontinue off, or no next position item
            nxt = None
            if cmd == NAV_WAYPOINT and hold == 0.0 and item.autocontinue:
                nxt = (e, n, u)  # resolved against the target when the set-point starts
            works.append(_Work("position", (e, n, u), radius, hold=hold, next=nxt, seq=seq))
        works[-1].on_done = self._advance
        return works

    # ------------------------------------------------------------------ navigator (20 Hz)
    def _activate(self, w: _Work) -> None:
        w.started = True
        e, n, u = w.target
        here = self.pos
        w.resolved = (here[0] if e is None else e, here[1] if n is None else n,
                      None if w.kind == "land" else (here[2] if u is None else u))
        if w.next is not None:
            tgt = (w.resolved[0], w.resolved[1], w.resolved[2])
            w.next_resolved = self._next_position(self.current, tgt) if w.seq >= 0 else None
        prev = self._sp
        if self._prev_valid and prev is not None and prev.resolved is not None and prev.kind != "land":
            w.prev = (prev.resolved[0], prev.resolved[1], prev.resolved[2])
        else:
            w.prev = tuple(self.pos)  # no valid previous set-point: direct flight
        self._prev_valid = True
        w.t_in = None
        self._sp = w

    def _work_done(self, w: _Work) -> bool:
        """MissionBlock::is_mission_item_reached: radius and altitude together, then the hold."""
        if w.kind == "land":
            return self.on_ground
        if w.kind == "loiter":
            return False
        e, n, u = w.resolved
        if w.t_in is None:
            inside = (math.hypot(e - self.pos[0], n - self.pos[1]) <= w.radius
                      and abs(u - self.pos[2]) <= self.params["NAV_MC_ALT_RAD"])
            if not inside:
                return False
            w.t_in = self.t
        return self.t - w.t_in >= w.hold - 1e-9

    def _navigate(self) -> None:
        """One navigator cycle: pending DO_CHANGE_SPEED first, then the mission/mode logic."""
        self._do_cycle = False
        if self._pending_speed is not None:
            self.cruise_mps, self._pending_speed = self._pending_speed, None
        mission = self.mode == px4.MISSION
        for _ in range(64):
            if mission and self._state == ACTIVE and not self._mission_tick():
                return
            if not self._works:
                return
            w = self._works[0]
            if not w.started:
                self._activate(w)
            if not self._work_done(w):
                return
            self._works.pop(0)
            if w.seq >= 0 and self.mode == px4.MISSION:
                self._emit("reached", w.seq, state=True)
            if w.on_done is not None:
                w.on_done()
            if not mission:
                if self._works:
                    continue
                return

    # ------------------------------------------------------------------ flight task + physics
    def step(self, dt: float) -> None:
        """Advance simulated time by ``dt`` seconds."""
        self.t += dt
        if self._disarm_at is not None and self.t >= self._disarm_at - 1e-9:
            self._disarm_at = None
            if self.armed and self.on_ground:
                self._set_disarmed("Disarmed after landing")
        d = self.dist
        d.step(dt, self.true_pos[2], (self.vel[0], self.vel[1]))
        self._update_estimate()
        if not self.armed:
            return
        if self._failsafe is not None and self.t >= self._failsafe[0] - 1e-9:
            self._failsafe_action()
            if not self.armed:
                return
        if self.mode == OFFBOARD:
            if not self.offboard_signal_ok():
                self._offboard_lost()
            else:
                self._fly_offboard(dt)
                return
        if self.t >= self._nav_t - 1e-9:
            self._nav_t = max(self._nav_t + NAV_DT, self.t)
            self._navigate()
        self._fly(dt)

    def _limits(self) -> Limits:
        p = self.params
        sp = self._sp
        return Limits(
            cruise=self.cruise_speed, vel_xy=p["MPC_XY_VEL_MAX"], acc_xy=p["MPC_ACC_HOR"],
            jerk=p["MPC_JERK_AUTO"], traj_p=p["MPC_XY_TRAJ_P"],
            xy_accept_rad=sp.radius if sp is not None else p["NAV_ACC_RAD"],
            z_accept_rad=p["NAV_MC_ALT_RAD"], vel_up=p["MPC_Z_V_AUTO_UP"], vel_down=p["MPC_Z_V_AUTO_DN"],
            acc_up=p["MPC_ACC_UP_MAX"], acc_down=p["MPC_ACC_DOWN_MAX"], err_max=p["MPC_XY_ERR_MAX"])

    def _waypoints(self, sp: _Work) -> tuple:
        """FlightTaskAuto::_getCurrentState / _updateInternalWaypoints on the triplet."""
        tgt = sp.resolved
        nxt = sp.next_resolved if sp.next_resolved is not None else tgt
        if sp.kind == "loiter":
            nxt = tgt
        prev = sp.prev
        pe, pn = self.pos[0], self.pos[1]
        lx, ly = tgt[0] - prev[0], tgt[1] - prev[1]
        ll = math.hypot(lx, ly)
        state = "none"
        closest = None
        if ll > EPS:
            ux, uy = lx / ll, ly / ll
            along = (pe - prev[0]) * ux + (pn - prev[1]) * uy
            closest = (prev[0] + ux * along, prev[1] + uy * along, tgt[2])
            if ux * (tgt[0] - pe) + uy * (tgt[1] - pn) < 0.0:
                state = "target_behind"
            elif along < 0.0 and math.hypot(pe - prev[0], pn - prev[1]) > sp.radius:
                state = "previous_infront"
            elif math.hypot(pe - closest[0], pn - closest[1]) > sp.radius:
                state = "offtrack"
        key = id(sp)
        if key != self._ft_key or state != self._ft_state or state == "offtrack":
            here = tuple(self.pos)
            if state == "target_behind":
                wps = (here, tgt, nxt)
            elif state == "previous_infront":
                wps = (here, prev, tgt)
            elif state == "offtrack":
                wps = (here, closest, tgt)
            else:
                wps = (prev, tgt, nxt)
            self._ft_key, self._ft_state, self._ft_wps = key, state, wps
        return self._ft_wps

    def _fly(self, dt: float) -> None:
        sp = self._sp
        p = self.params
        if sp is None or sp.resolved is None:
            sp = self._sp = _Work("loiter", tuple(self.pos), self._acc_rad(), hold=math.inf)
            sp.started, sp.resolved, sp.prev = True, tuple(self.pos), tuple(self.pos)
        if self.on_ground:
            wants_up = sp.kind != "land" and sp.resolved[2] is not None and sp.resolved[2] > self.pos[2] + 0.05
            if not wants_up:
                self.traj.reset(self.pos)
                self.vel = [0.0, 0.0, 0.0]
                self.acc = [0.0, 0.0, 0.0]
                return
        lim = self._limits()
        wps = self._waypoints(sp)
        vz_ff = None
        if sp.kind == "land":
            vz_ff = -_interpolate(self.pos[2], p["MPC_LAND_ALT2"], max(p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]),
                                  p["MPC_LAND_SPEED"], p["MPC_Z_VEL_MAX_DN"])
        ramp = None
        if sp.kind == "takeoff" and self.pos[2] < p["MPC_LAND_ALT1"]:
            acc = p["MPC_ACC_UP_MAX"]
            if p["MPC_TKO_RAMP_T"] > EPS:
                acc = min(acc, p["MPC_TKO_SPEED"] / p["MPC_TKO_RAMP_T"])
            ramp = (p["MPC_TKO_SPEED"], acc)
        if self.on_ground:  # nothing moves sideways before lift-off
            wps = tuple((self.pos[0], self.pos[1], w[2]) if w[2] is not None else w for w in wps)
        self.traj.update(wps, lim, dt, self.pos, vz_ff=vz_ff, takeoff_ramp=ramp)
        self._integrate(dt)

    def _update_estimate(self) -> None:
        """The position estimate PX4 flies by: the truth plus the GPS error (horizontal)."""
        err = self.dist.gps_err_en
        self.pos = [self.true_pos[0] + err[0], self.true_pos[1] + err[1], self.true_pos[2]]

    def _fly_offboard(self, dt: float) -> None:
        """OFFBOARD: the set-point goes straight to PositionControl (no smoothing, no
        acceptance radius); vertically vz = vz_ff + MPC_Z_P (z_sp - z) within the climb and
        descent limits (the vertical loop is taken as ideal)."""
        p = self.params
        _, psp, vsp, asp = self._ob_sp
        vz = (vsp[2] if finite(vsp[2]) else 0.0) + (p["MPC_Z_P"] * (psp[2] - self.pos[2]) if finite(psp[2]) else 0.0)
        vz = min(max(vz, -p["MPC_Z_VEL_MAX_DN"]), p["MPC_Z_VEL_MAX_UP"])
        u = self.true_pos[2] + vz * dt
        self._move(dt, u, vz, 0.0, psp, vsp, asp)
        self._exact = False
        self.traj.reset(self.pos, self.vel, self.acc)  # a later auto mode starts from here

    def _move(self, dt: float, u: float, vu: float, au: float, psp, vsp, asp) -> None:
        """Vertical state from the set-point (ground contact handled here), horizontal state
        from :class:`~sitl_mock.control.HorizontalControl` in the wind."""
        if u <= 0.0:
            u = 0.0
            if not self.on_ground and vu <= 0.0:
                vu = au = 0.0
                self.on_ground = True
                self.traj.reset((self.pos[0], self.pos[1], 0.0))
                self._emit("landed", text="Landing detected")
                if self.armed and self.params["COM_DISARM_LAND"] > 0:
                    self._disarm_at = self.t + self.params["COM_DISARM_LAND"]
            elif self.on_ground and vu < 0.0:
                vu = au = 0.0
                self.traj.reset((self.pos[0], self.pos[1], 0.0))
        elif self.on_ground and u > 0.05:
            self.on_ground = False
            self._disarm_at = None
            self._emit("airborne", text="Takeoff detected")
        if self.on_ground:
            ae = an = ve = vn = 0.0
            self.ctrl.reset()
        else:
            (ae, an), (ve, vn), (de, dn) = self.ctrl.step(
                dt, self.params, self.pos, self.vel, self.acc, psp, vsp, asp, self.dist.wind_enu)
            self.true_pos[0] += de
            self.true_pos[1] += dn
        self.true_pos[2] = u
        self.vel = [ve, vn, vu]
        self.acc = [ae, an, au]
        self._update_estimate()

    def _integrate(self, dt: float) -> None:
        """The vehicle flies the trajectory set-point through PositionControl: exactly in
        still air, with tracking error in wind."""
        tp, tv, ta = self.traj.pos, self.traj.vel, self.traj.acc
        if not self.dist.active and self._exact:
            # nothing to correct and nothing disturbing: the loop's output is its feed-forward,
            # so the vehicle is the set-point (bit-exact, as PX4 timing tests expect)
            self.ctrl.reset()
            self._move(dt, tp[2], tv[2], ta[2], tp, tv, ta)
            if not self.on_ground:
                self.true_pos = [tp[0], tp[1], self.true_pos[2]]
                self.vel = [tv[0], tv[1], self.vel[2]]
                self.acc = [ta[0], ta[1], self.acc[2]]
                self._update_estimate()
        else:
            self._move(dt, tp[2], tv[2], ta[2], tp, tv, ta)
            self._exact = (math.hypot(tp[0] - self.true_pos[0], tp[1] - self.true_pos[1]) < 1e-3
                           and math.hypot(tv[0] - self.vel[0], tv[1] - self.vel[1]) < 1e-3)
        ve, vn, _ = self.vel
        ae, an, _ = self.acc
        # attitude: heading along the horizontal velocity, tilt from the horizontal acceleration
        if math.hypot(ve, vn) > 0.5:
            self.yaw = math.atan2(ve, vn)
        fwd = ae * math.sin(self.yaw) + an * math.cos(self.yaw)
        right = ae * math.cos(self.yaw) - an * math.sin(self.yaw)
        self.pitch = -math.atan2(fwd, G)
        self.roll = math.atan2(right, G)


def _interpolate(x: float, x_low: float, x_high: float, y_low: float, y_high: float) -> float:
    """math::interpolate: y_low below x_low, y_high above x_high, linear in between."""
    if x <= x_low:
        return y_low
    if x >= x_high:
        return y_high
    return y_low + (x - x_low) / (x_high - x_low) * (y_high - y_low)
