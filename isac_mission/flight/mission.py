"""Solution -> MAVLink mission items; QGroundControl ``.plan`` and ``.waypoints`` read and write.

Mapping (docs/design.md "Mission mapping")
-------------------------------------
A mobile solution (N > 1 slots, slot length ``slot_s``) becomes::

    0  NAV_TAKEOFF       at q[1], z = H                 (params 0, 0, 0, yaw NaN)
    1  NAV_WAYPOINT      at q[1]                        (hold, acceptance radius, pass radius 0, yaw NaN)
       DO_CHANGE_SPEED   ground speed of the next leg   (param1 = 1 ground speed, param2 = m/s, param3 = -1)
       NAV_WAYPOINT      at q[2] ...                    one per slot; DO_CHANGE_SPEED only when the speed changes
    .  NAV_LAND          at q[N], z = 0                 (or NAV_RETURN_TO_LAUNCH with ``end="rtl"``)

* The ground speed of the leg q[n] -> q[n+1] is ||q[n+1] - q[n]|| / slot_s, clipped to
  ``max_speed_mps`` (clipping only removes rounding for feasible trajectories), so the vehicle
  arrives at the waypoint of slot n at slot time (n - 1) * slot_s after the end of the takeoff
  at q[1].
* Consecutive positions closer than :data:`MERGE_TOL_M` merge into one waypoint whose hold time
  (param1) is the time the trajectory stays there (slot_s per repeated slot).
* A DO_CHANGE_SPEED is emitted before the first leg and then only when the speed differs from
  the one in force by more than :data:`SPEED_RTOL` (relative).
* The acceptance radius (param2 of every waypoint) is min(:data:`ACCEPT_MAX_M`,
  :data:`ACCEPT_FRACTION` x the shortest leg between consecutive waypoints as sent), i.e.
  always smaller than half the shortest leg, so a waypoint is never accepted early.
* A hover solution (N = 1) flies start_m -> q[1] at ``max_speed_mps``, holds there for T
  (``slot_s`` of a hover solution), flies to end_m and lands there.

Coordinates: local east/north metres -> geodetic with :func:`pymap3d.enu2geodetic` from the
solution's origin (at up = 0, i.e. the ground point below the UAV); the UAV flies at H relative
to home. On the wire lat/lon are int32 degE7 (rounded half away from zero), frame
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT; commands without a position (DO_CHANGE_SPEED,
NAV_RETURN_TO_LAUNCH) use MAV_FRAME_MISSION with x = y = z = 0, as QGroundControl and PX4 do.

:class:`MissionItem` stores exactly what goes on the wire (frames are the ``*_INT`` frames,
``x``/``y`` are degE7 integers), so file round trips are exact to 1e-7 degrees.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from pathlib import Path
from typing import Any, Iterable, Sequence

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pymap3d  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from ..errors import IsacError  # noqa: E402

MAV = mavutil.mavlink

#: Consecutive trajectory positions closer than this [m] are one waypoint with a hold time.
#: The trajectory optimiser leaves sub-metre drift where the UAV really hovers; as separate
#: waypoints those would become crawling legs (DO_CHANGE_SPEED to a few cm/s) and force a
#: centimetre acceptance radius on the whole mission. Half a metre is far below GPS accuracy and
#: PX4's 2 m acceptance radius, and far above the degE7 quantum (~1.1 cm).
MERGE_TOL_M = 0.5
#: Largest acceptance radius [m] (PX4's default NAV_ACC_RAD for multicopters).
ACCEPT_MAX_M = 2.0
#: Acceptance radius as a fraction of the shortest leg (< 0.5 by design).
ACCEPT_FRACTION = 0.4
#: A DO_CHANGE_SPEED is emitted only when the speed changes by more than this (relative).
SPEED_RTOL = 1e-4
#: Speed type for DO_CHANGE_SPEED param1: 1 = ground speed.
SPEED_TYPE_GROUND = 1

#: Wire (``*_INT``) frame -> file frame (QGroundControl writes the float frames).
FILE_FRAME = {
    MAV.MAV_FRAME_GLOBAL_INT: MAV.MAV_FRAME_GLOBAL,
    MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
#: File frame -> wire frame.
WIRE_FRAME = {v: k for k, v in FILE_FRAME.items()}
#: Frames whose x/y are latitude/longitude (degE7 on the wire).
GLOBAL_FRAMES = frozenset(FILE_FRAME) | frozenset(WIRE_FRAME)
#: Frames a file may use (global ones, plus MAV_FRAME_MISSION for commands without position).
_FILE_FRAMES_OK = frozenset(WIRE_FRAME) | {MAV.MAV_FRAME_MISSION}

QGC_WPL_HEADER = "QGC WPL 110"
PLAN_FIRMWARE_PX4 = MAV.MAV_AUTOPILOT_PX4          # 12
PLAN_VEHICLE_QUADROTOR = MAV.MAV_TYPE_QUADROTOR    # 2
PLAN_ALTITUDE_MODE_RELATIVE = 1                    # QGroundControl AltitudeModeRelative


class MissionFileError(IsacError, ValueError):
    """A ``.plan`` / ``.waypoints`` file cannot be read; the message names the file and the item.

    Bad input: the CLI maps it to exit code 2.
    """


# --------------------------------------------------------------------------- helpers
def deg_to_e7(deg: float) -> int:
    """Degrees -> int32 degE7, rounded half away from zero (``22.59600005`` -> ``225960001``)."""
    v = float(deg) * 1e7
    if not math.isfinite(v):
        raise ValueError(f"coordinate {deg!r} is not finite")
    return int(math.copysign(math.floor(abs(v) + 0.5), v))


def e7_to_deg(e7: int) -> float:
    """int degE7 -> degrees (the nearest double; ``deg_to_e7(e7_to_deg(x)) == x``)."""
    return int(e7) / 1e7


def command_name(command: int) -> str:
    """``16`` -> ``"NAV_WAYPOINT"`` (the MAV_CMD name without its prefix)."""
    entry = MAV.enums["MAV_CMD"].get(int(command))
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)


def _f32(x: float) -> float:
    return float(np.float32(x))


def _same_f32(a: float, b: float) -> bool:
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return _f32(a) == _f32(b)


# --------------------------------------------------------------------------- item record
@dataclasses.dataclass(frozen=True, eq=False)
class MissionItem:
    """One mission item exactly as it goes on the wire (MISSION_ITEM_INT).

    Attributes
    ----------
    seq : int                     position in the mission, 0-based (the takeoff is 0)
    frame : int                   MAV_FRAME, always the wire frame: ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT``
                                  for positions, ``MAV_FRAME_MISSION`` for commands without one
    command : int                 MAV_CMD
    current, autocontinue : int   0 / 1
    param1 .. param4 : float      command parameters (NaN allowed, e.g. yaw "unchanged")
    x, y : int                    latitude / longitude in degE7 for global frames; otherwise the raw
                                  int32 param5 / param6
    z : float                     altitude [m] (relative to home in the relative frame), param7
    mission_type : int            MAV_MISSION_TYPE (0 = mission)

    Equality (``==``) is the verification comparison of :meth:`differences`: x/y within 1 degE7
    (1e-7 deg), z within 1 mm, params equal at float32 precision with NaN == NaN; ``current``
    is ignored (autopilots report their own current item on download).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MAV.MAV_MISSION_TYPE_MISSION

    __hash__ = None  # type: ignore[assignment]  # equality has tolerances

    # ---- construction
    @classmethod
    def at(cls, seq: int, command: int, lat_deg: float, lon_deg: float, z: float,
           params: Sequence[float] = (0.0, 0.0, 0.0, 0.0), *,
           frame: int = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, **kw: Any) -> "MissionItem":
        """A positional item from degrees (rounded to degE7)."""
        p = [float(v) for v in params] + [0.0] * (4 - len(params))
        return cls(seq=int(seq), frame=int(frame), command=int(command), param1=p[0], param2=p[1],
                   param3=p[2], param4=p[3], x=deg_to_e7(lat_deg), y=deg_to_e7(lon_deg),
                   z=float(z), **kw)

    @classmethod
    def from_message(cls, msg: Any) -> "MissionItem":
        """From a pymavlink MISSION_ITEM_INT (or legacy MISSION_ITEM: float lat/lon -> degE7)."""
        kind = msg.get_type()
        frame = int(msg.frame)
        if kind == "MISSION_ITEM_INT":
            x, y = int(msg.x), int(msg.y)
        elif kind == "MISSION_ITEM":
            if frame in WIRE_FRAME:
                frame = WIRE_FRAME[frame]
            if frame in GLOBAL_FRAMES:
                x, y = deg_to_e7(msg.x), deg_to_e7(msg.y)
            elif frame == MAV.MAV_FRAME_MISSION:
                x, y = int(round(msg.x)), int(round(msg.y))
            else:  # local frames: MISSION_ITEM_INT carries metres * 1e4
                x, y = int(round(msg.x * 1e4)), int(round(msg.y * 1e4))
        else:
            raise TypeError(f"not a mission item message: {kind}")
        return cls(seq=int(msg.seq), frame=frame, command=int(msg.command),
                   current=int(msg.current), autocontinue=int(msg.autocontinue),
                   param1=float(msg.param1), param2=float(msg.param2), param3=float(msg.param3),
                   param4=float(msg.param4), x=x, y=y, z=float(msg.z),
                   mission_type=int(getattr(msg, "mission_type", 0) or 0))

    def to_message(self, target_system: int = 1, target_component: int = 1) -> Any:
        """A pymavlink MISSION_ITEM_INT message for ``target_system/target_component``."""
        return MAV.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.x, self.y, self.z, self.mission_type)

    def replace(self, **changes: Any) -> "MissionItem":
        return dataclasses.replace(self, **changes)

    # ---- derived
    @property
    def is_global(self) -> bool:
        """True when x/y are latitude/longitude."""
        return self.frame in GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        return e7_to_deg(self.x)

    @property
    def lon_deg(self) -> float:
        return e7_to_deg(self.y)

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    @property
    def name(self) -> str:
        return command_name(self.command)

    # ---- comparison
    def differences(self, other: "MissionItem", *, compare_current: bool = False
                    ) -> list[tuple[str, Any, Any]]:
        """Fields that differ beyond the verification tolerances: ``[(field, mine, theirs)]``."""
        out: list[tuple[str, Any, Any]] = []
        exact = ["seq", "frame", "command", "autocontinue", "mission_type"]
        if compare_current:
            exact.append("current")
        for name in exact:
            a, b = getattr(self, name), getattr(other, name)
            if int(a) != int(b):
                out.append((name, a, b))
        for name in ("param1", "param2", "param3", "param4"):
            a, b = getattr(self, name), getattr(other, name)
            if not _same_f32(a, b):
                out.append((name, a, b))
        for name in ("x", "y"):
            a, b = getattr(self, name), getattr(other, name)
            if abs(int(a) - int(b)) > 1:
                out.append((name, a, b))
        a, b = float(self.z), float(other.z)
        if not (abs(a - b) <= 1e-3 or (math.isnan(a) and math.isnan(b))):
            out.append(("z", a, b))
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MissionItem):
            return NotImplemented
        return not self.differences(other)

    def __str__(self) -> str:
        where = (f"{self.lat_deg:.7f},{self.lon_deg:.7f}" if self.is_global else f"{self.x},{self.y}")
        ps = ",".join(f"{p:g}" for p in self.params)
        return f"#{self.seq} {self.name} [{ps}] @ {where} z={self.z:g}"


@dataclasses.dataclass(frozen=True)
class Home:
    """Planned home position: degrees and altitude above mean sea level [m]."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclasses.dataclass(frozen=True, eq=False)
class Mission:
    """Mission items plus the planned home (and QGC's default speeds, ``None`` if unknown)."""

    items: tuple[MissionItem, ...]
    home: Home
    cruise_speed_mps: float | None = None
    hover_speed_mps: float | None = None

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self):
        return iter(self.items)


# --------------------------------------------------------------------------- mapping
@dataclasses.dataclass(frozen=True)
class _Stop:
    east_m: float
    north_m: float
    hold_s: float
    speed_mps: float | None   # ground speed of the leg arriving here (None for the first stop)


def _path(solution: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (P, 2), leg durations (P-1,) and holds (P,) before merging."""
    q = np.atleast_2d(np.asarray(solution.q, dtype=float))
    if not np.all(np.isfinite(q)):
        raise ValueError("solution.q has non-finite positions")
    if q.shape[0] == 1:
        vmax = float(solution.max_speed_mps)
        pts = np.vstack([np.asarray(solution.start_m, float), q[0], np.asarray(solution.end_m, float)])
        dist = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        return pts, dist / vmax, np.array([0.0, float(solution.slot_s), 0.0])
    n = q.shape[0]
    return q, np.full(n - 1, float(solution.slot_s)), np.zeros(n)


def _stops(solution: Any) -> list[_Stop]:
    pts, durations, holds = _path(solution)
    vmax = float(solution.max_speed_mps)
    stops = [[pts[0], float(holds[0]), None]]
    for i in range(1, len(pts)):
        anchor = stops[-1][0]
        d = float(np.linalg.norm(pts[i] - anchor))
        if d < MERGE_TOL_M:
            stops[-1][1] += float(durations[i - 1]) + float(holds[i])
        else:
            dur = float(durations[i - 1])
            v = min(d / dur, vmax) if dur > 0 else vmax
            stops.append([pts[i], float(holds[i]), v])
    return [_Stop(float(p[0]), float(p[1]), h, v) for p, h, v in stops]


def _geodetic(origin: Sequence[float], east_m: float, north_m: float) -> tuple[int, int]:
    lat0, lon0, h0 = (float(v) for v in origin)
    lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, lat0, lon0, h0)
    return deg_to_e7(lat), deg_to_e7(lon)


def _local(origin: Sequence[float], x: int, y: int) -> tuple[float, float]:
    lat0, lon0, h0 = (float(v) for v in origin)
    e, n, _ = pymap3d.geodetic2enu(e7_to_deg(x), e7_to_deg(y), h0, lat0, lon0, h0)
    return float(e), float(n)


def mission_items(solution: Any, *, end: str = "land") -> list[MissionItem]:
    """The mission items for a :class:`~isac_mission.solution.Solution` (see module docstring).

    Parameters
    ----------
    solution : Solution     needs ``q``, ``slot_s``, ``max_speed_mps``, ``altitude_m``, ``origin``
                            (and ``start_m``/``end_m`` for a hover solution)
    end : "land" | "rtl"    finish with NAV_LAND at the last position or NAV_RETURN_TO_LAUNCH
    """
    return list(mission_from_solution(solution, end=end).items)


def mission_from_solution(solution: Any, *, end: str = "land") -> Mission:
    """:func:`mission_items` plus the planned home (the first position, at the origin's AMSL)."""
    if end not in ("land", "rtl"):
        raise ValueError(f"end must be 'land' or 'rtl', not {end!r}")
    origin = [float(v) for v in np.asarray(solution.origin, dtype=float).ravel()]
    if len(origin) == 2:
        origin.append(0.0)
    H = float(solution.altitude_m)
    stops = _stops(solution)
    wire = [_geodetic(origin, s.east_m, s.north_m) for s in stops]
    local = [_local(origin, x, y) for x, y in wire]
    legs = [math.dist(a, b) for a, b in zip(local[:-1], local[1:])]
    accept = min(ACCEPT_MAX_M, ACCEPT_FRACTION * min(legs)) if legs else ACCEPT_MAX_M
    nan = math.nan
    rel = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

    items: list[MissionItem] = []

    def add(**kw: Any) -> None:
        items.append(MissionItem(seq=len(items), **kw))

    add(frame=rel, command=MAV.MAV_CMD_NAV_TAKEOFF, param4=nan, x=wire[0][0], y=wire[0][1], z=H)
    speed: float | None = None
    for stop, (x, y) in zip(stops, wire):
        if stop.speed_mps is not None and (
                speed is None or abs(stop.speed_mps - speed) > SPEED_RTOL * max(speed, stop.speed_mps)):
            speed = stop.speed_mps
            add(frame=MAV.MAV_FRAME_MISSION, command=MAV.MAV_CMD_DO_CHANGE_SPEED,
                param1=float(SPEED_TYPE_GROUND), param2=speed, param3=-1.0, param4=0.0)
        add(frame=rel, command=MAV.MAV_CMD_NAV_WAYPOINT, param1=stop.hold_s, param2=accept,
            param3=0.0, param4=nan, x=x, y=y, z=H)
    if end == "land":
        add(frame=rel, command=MAV.MAV_CMD_NAV_LAND, param4=nan, x=wire[-1][0], y=wire[-1][1], z=0.0)
    else:
        add(frame=MAV.MAV_FRAME_MISSION, command=MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    home = Home(e7_to_deg(wire[0][0]), e7_to_deg(wire[0][1]), origin[2])
    vmax = float(solution.max_speed_mps)
    return Mission(items=tuple(items), home=home, cruise_speed_mps=vmax, hover_speed_mps=vmax)


def planned_schedule(items: Iterable[MissionItem], origin: Sequence[float] | None = None
                     ) -> list[tuple[int, float, float]]:
    """``[(seq, arrival_s, departure_s)]`` of every NAV_WAYPOINT, integrating the commanded speeds.

    Times are relative to the end of the takeoff; distances are horizontal, between the items'
    own lat/lon (ENU about the first positional item, or ``origin`` = (lat, lon, alt)).
    Legs flown before any DO_CHANGE_SPEED are ignored (their speed is the autopilot's default).
    """
    items = list(items)
    pos = [it for it in items if it.is_global]
    if origin is None:
        if not pos:
            return []
        origin = (pos[0].lat_deg, pos[0].lon_deg, 0.0)
    out: list[tuple[int, float, float]] = []
    t = 0.0
    speed = math.nan
    here: tuple[float, float] | None = None
    for it in items:
        if it.command == MAV.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
            speed = float(it.param2)
        elif it.command == MAV.MAV_CMD_NAV_TAKEOFF and it.is_global:
            here = _local(origin, it.x, it.y)
        elif it.command == MAV.MAV_CMD_NAV_WAYPOINT and it.is_global:
            p = _local(origin, it.x, it.y)
            if here is not None:
                d = math.dist(here, p)
                if d > 0:
                    t += d / speed if math.isfinite(speed) else 0.0
            out.append((it.seq, t, t + float(it.param1)))
            t += float(it.param1)
            here = p
    return out


def estimated_duration_s(mission: Mission | Sequence[MissionItem], *, altitude_rate_mps: float = 1.0
                         ) -> float:
    """Rough flight time [s]: takeoff and landing at ``altitude_rate_mps`` plus the schedule."""
    items = list(mission.items if isinstance(mission, Mission) else mission)
    sched = planned_schedule(items)
    climb = max((it.z for it in items if it.command == MAV.MAV_CMD_NAV_TAKEOFF), default=0.0)
    return 2.0 * climb / altitude_rate_mps + (sched[-1][2] if sched else 0.0)


# --------------------------------------------------------------------------- file formats
def _jnum(v: float) -> float | int | None:
    """JSON number as QGroundControl writes it: NaN -> null, integral values without '.0'."""
    v = float(v)
    if math.isnan(v):
        return None
    if math.isinf(v):
        raise ValueError("infinite mission parameter")
    if v.is_integer() and abs(v) < 2**53:
        return int(v)
    return v


def _tnum(v: float) -> str:
    """Deterministic text number for the WPL file (shortest round-trip repr)."""
    j = _jnum(v) if not math.isnan(float(v)) else None
    return "nan" if j is None else (str(j) if isinstance(j, int) else repr(j))


def _e7_text(e7: int) -> str:
    """degE7 -> exactly 7 decimals, exact (no float formatting)."""
    e7 = int(e7)
    sign = "-" if e7 < 0 else ""
    a = abs(e7)
    return f"{sign}{a // 10**7}.{a % 10**7:07d}"


def _file_frame(it: MissionItem) -> int:
    return FILE_FRAME.get(it.frame, it.frame)


def _e7_token(e7: int) -> str:
    return f"__E7_{int(e7)}__"


_E7_TOKEN = re.compile(r'"__E7_(-?\d+)__"')


def plan_document(mission: Mission, *, _exact_coords: bool = False) -> dict:
    """The QGroundControl plan (fileType "Plan", version 1, mission version 2) as a dict."""
    def coord(e7: int) -> Any:
        return _e7_token(e7) if _exact_coords else _jnum(e7_to_deg(e7))

    items = []
    for it in mission.items:
        if it.is_global:
            lat, lon = coord(it.x), coord(it.y)
        else:
            lat, lon = _jnum(it.x), _jnum(it.y)
        d: dict[str, Any] = {
            "type": "SimpleItem",
            "autoContinue": bool(it.autocontinue),
            "command": int(it.command),
            "doJumpId": it.seq + 1,
            "frame": _file_frame(it),
            "params": [_jnum(it.param1), _jnum(it.param2), _jnum(it.param3), _jnum(it.param4),
                       lat, lon, _jnum(it.z)],
        }
        if it.is_global:
            d.update({"AMSLAltAboveTerrain": None, "Altitude": _jnum(it.z),
                      "AltitudeMode": PLAN_ALTITUDE_MODE_RELATIVE})
        items.append(d)
    h = mission.home
    cruise = mission.cruise_speed_mps if mission.cruise_speed_mps is not None else 15.0
    hover = mission.hover_speed_mps if mission.hover_speed_mps is not None else 5.0
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {
            "version": 2,
            "firmwareType": PLAN_FIRMWARE_PX4,
            "vehicleType": PLAN_VEHICLE_QUADROTOR,
            "cruiseSpeed": _jnum(cruise),
            "hoverSpeed": _jnum(hover),
            "globalPlanAltitudeMode": PLAN_ALTITUDE_MODE_RELATIVE,
            "plannedHomePosition": [coord(deg_to_e7(h.lat_deg)), coord(deg_to_e7(h.lon_deg)),
                                    _jnum(h.alt_amsl_m)],
            "items": items,
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }


def plan_text(mission: Mission) -> str:
    """Deterministic ``.plan`` text: JSON, 4-space indent, sorted keys, trailing newline;
    latitudes/longitudes written from degE7 with exactly 7 decimals."""
    text = json.dumps(plan_document(mission, _exact_coords=True), indent=4, sort_keys=True,
                      allow_nan=False)
    return _E7_TOKEN.sub(lambda m: _e7_text(int(m.group(1))), text) + "\n"


def waypoints_text(mission: Mission) -> str:
    """Deterministic ``QGC WPL 110`` text: tab separated, line 0 = home (current 1, frame 0)."""
    h = mission.home
    lines = [QGC_WPL_HEADER,
             "\t".join(["0", "1", str(MAV.MAV_FRAME_GLOBAL), str(MAV.MAV_CMD_NAV_WAYPOINT),
                        "0", "0", "0", "0", _e7_text(deg_to_e7(h.lat_deg)),
                        _e7_text(deg_to_e7(h.lon_deg)), _tnum(h.alt_amsl_m), "1"])]
    for it in mission.items:
        if it.is_global:
            xs, ys = _e7_text(it.x), _e7_text(it.y)
        else:
            xs, ys = str(int(it.x)), str(int(it.y))
        lines.append("\t".join([str(it.seq + 1), str(int(it.current)), str(_file_frame(it)),
                                str(int(it.command)), _tnum(it.param1), _tnum(it.param2),
                                _tnum(it.param3), _tnum(it.param4), xs, ys, _tnum(it.z),
                                str(int(it.autocontinue))]))
    return "\n".join(lines) + "\n"


def write_plan(mission: Mission, path: str | Path) -> Path:
    from ..outputs import write_text      # atomic: a symlink at ``path`` is replaced, not followed
    return write_text(path, plan_text(mission))


def write_waypoints(mission: Mission, path: str | Path) -> Path:
    from ..outputs import write_text
    return write_text(path, waypoints_text(mission))


def write_mission_files(solution: Any, directory: str | Path, *, end: str = "land"
                        ) -> tuple[Path, Path]:
    """Write ``mission.plan`` and ``mission.waypoints`` for ``solution`` into ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    m = mission_from_solution(solution, end=end)
    return write_plan(m, d / "mission.plan"), write_waypoints(m, d / "mission.waypoints")


# --------------------------------------------------------------------------- reading (validated)
#: Most items a mission file may hold: PX4's own limit on SITL (NUM_MISSIONS_SUPPORTED =
#: UINT16_MAX - 1 in navigation.h; flight controllers store 2000). MISSION_COUNT is a uint16.
MAX_MISSION_ITEMS = 65534
#: Largest mission file read [bytes] (a 65534-item .plan with QGC's indentation is ~ 30 MB).
MAX_FILE_BYTES = 64 * 1024 * 1024
#: Deepest JSON nesting accepted in a .plan (QGroundControl writes 5 levels).
MAX_JSON_DEPTH = 32
#: Largest finite float32: mission parameters travel as float32 (MISSION_ITEM_INT).
F32_MAX = float(np.finfo(np.float32).max)
UINT16_MAX = 65535

#: MAV_CMD values pymavlink knows (all dialects), without the ``*_ENUM_END`` sentinel.
KNOWN_COMMANDS = frozenset(k for k, e in MAV.enums["MAV_CMD"].items() if not e.name.endswith("_ENUM_END"))
#: MAV_FRAME values (reserved numbers and the ``ENUM_END`` sentinel are not frames).
MAV_FRAMES = frozenset(k for k, e in MAV.enums["MAV_FRAME"].items()
                       if not (e.name.endswith("_ENUM_END") or "_RESERVED_" in e.name))
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)


def _read_bytes(p: Path) -> bytes:
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise MissionFileError(f"{p}: {size} bytes, more than the {MAX_FILE_BYTES} a mission file "
                                   f"may have (MAX_FILE_BYTES)")
        with open(p, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise MissionFileError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if len(data) > MAX_FILE_BYTES:
        raise MissionFileError(f"{p}: more than the {MAX_FILE_BYTES} bytes a mission file may have")
    return data


def _decode(p: Path, data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionFileError(f"{p}: not UTF-8 text (invalid byte at offset {exc.start})") from None


def _json_depth(data: bytes) -> int:
    """Deepest [ / { nesting outside strings (vectorised: fast for any size)."""
    stripped = _JSON_STRING.sub(b'""', data)
    b = np.frombuffer(stripped, dtype=np.uint8)
    step = (np.isin(b, (ord("["), ord("{"))).astype(np.int64)
            - np.isin(b, (ord("]"), ord("}"))).astype(np.int64))
    return int(np.cumsum(step).max()) if step.size else 0


def _int_field(v: Any, where: str, name: str, lo: int, hi: int) -> int:
    """An integer field: an int (or an integral finite float) within [lo, hi]; bools refused."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionFileError(f"{where}: {name} must be an integer, got {v!r}")
    if isinstance(v, float):
        if not (math.isfinite(v) and v.is_integer()):
            raise MissionFileError(f"{where}: {name} must be an integer, got {v!r}")
        v = int(v)
    if not lo <= v <= hi:
        raise MissionFileError(f"{where}: {name} {v} outside {lo}..{hi}")
    return int(v)


def _param(v: float, where: str, name: str, *, nan_ok: bool) -> float:
    """A float32 mission parameter: finite within float32 range (NaN only where allowed)."""
    v = float(v)
    if math.isnan(v):
        if nan_ok:
            return v
        raise MissionFileError(f"{where}: {name} is NaN (a .plan writes an unset value as null)")
    if not abs(v) <= F32_MAX:
        raise MissionFileError(f"{where}: {name} {v!r} is not a finite float32 (|x| <= {F32_MAX:.7g})")
    return v


def _item_from_file(where: str, seq: int, frame: Any, command: Any, current: Any, autocontinue: Any,
                    params: Sequence[float], x: float, y: float, z: float) -> MissionItem:
    """One validated item. ``params``/``z`` may be NaN (unset, QGC's null); x/y must be finite."""
    frame = _int_field(frame, where, "frame", 0, 255)
    if frame not in MAV_FRAMES:
        raise MissionFileError(f"{where}: frame {frame} is not a MAV_FRAME value")
    if frame not in _FILE_FRAMES_OK:
        raise MissionFileError(f"{where}: unsupported frame {frame} (use 3 = GLOBAL_RELATIVE_ALT, "
                               f"0 = GLOBAL, 10 = GLOBAL_TERRAIN_ALT or 2 = MISSION)")
    command = _int_field(command, where, "command", 0, UINT16_MAX)
    if command not in KNOWN_COMMANDS:
        raise MissionFileError(f"{where}: command {command} is not a known MAV_CMD")
    current = _int_field(current, where, "current", 0, 1)
    autocontinue = _int_field(autocontinue, where, "autocontinue", 0, 1)
    wire = WIRE_FRAME.get(frame, frame)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise MissionFileError(f"{where}: coordinates ({x}, {y}) are not finite numbers")
    if wire in GLOBAL_FRAMES:
        if not (-90.0 <= x <= 90.0 and -180.0 <= y <= 180.0):
            raise MissionFileError(f"{where}: latitude/longitude ({x}, {y}) out of range")
        xi, yi = deg_to_e7(x), deg_to_e7(y)
    else:
        if max(abs(x), abs(y)) >= 2**31:
            raise MissionFileError(f"{where}: x/y ({x}, {y}) do not fit int32")
        xi, yi = int(round(x)), int(round(y))
    p = [_param(v, where, f"param{i + 1}", nan_ok=True) for i, v in enumerate(params)]
    z = _param(z, where, "param7 (altitude)", nan_ok=True)
    return MissionItem(seq=seq, frame=wire, command=command, current=current,
                       autocontinue=autocontinue, param1=p[0], param2=p[1], param3=p[2],
                       param4=p[3], x=xi, y=yi, z=z)


def _pnum(v: Any, where: str) -> float:
    """A JSON parameter: a number or null (= NaN, as QGroundControl writes it)."""
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionFileError(f"{where}: expected a number or null, got {v!r}")
    if isinstance(v, int) and abs(v) > 2**63:
        raise MissionFileError(f"{where}: {v} is not a finite float32")
    v = float(v)
    if not math.isfinite(v):
        # json.loads reads NaN / Infinity literals; QGroundControl writes neither (NaN is null)
        raise MissionFileError(f"{where}: {v!r} is not allowed (write an unset value as null)")
    return v


def _check_count(p: Path, n: int) -> None:
    if n == 0:
        raise MissionFileError(f"{p}: the mission has no items (uploading it would clear the "
                               f"vehicle's mission; use `isac-mission clear` for that)")
    if n > MAX_MISSION_ITEMS:
        raise MissionFileError(f"{p}: {n} items, more than the {MAX_MISSION_ITEMS} a mission may have "
                               f"(MAX_MISSION_ITEMS)")


def _home(p: Path, lat: float, lon: float, alt: float) -> Home:
    if not (math.isfinite(lat) and math.isfinite(lon) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise MissionFileError(f"{p}: home latitude/longitude ({lat}, {lon}) out of range")
    if not (math.isfinite(alt) and abs(alt) <= F32_MAX):
        raise MissionFileError(f"{p}: home altitude {alt} is not a finite number")
    return Home(lat, lon, alt)


def read_plan(path: str | Path) -> Mission:
    """Read a QGroundControl ``.plan`` (SimpleItems only) -> :class:`Mission`.

    Every field is validated (MissionFileError naming the item and field): frame a supported
    MAV_FRAME, command a known MAV_CMD, ``autoContinue`` a JSON boolean, parameters float32
    (unset = null = NaN), 1 .. :data:`MAX_MISSION_ITEMS` items, nesting at most
    :data:`MAX_JSON_DEPTH`, at most :data:`MAX_FILE_BYTES`, UTF-8.
    """
    p = Path(path)
    data = _read_bytes(p)
    text = _decode(p, data)
    depth = _json_depth(data)
    if depth > MAX_JSON_DEPTH:
        raise MissionFileError(f"{p}: JSON nested {depth} deep, more than {MAX_JSON_DEPTH} (MAX_JSON_DEPTH)")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{p}: not a JSON plan file ({exc})") from None
    except (RecursionError, ValueError) as exc:  # ValueError: e.g. an integer of 10^5 digits
        raise MissionFileError(f"{p}: not a JSON plan file ({type(exc).__name__})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFileError(f'{p}: fileType must be "Plan"')
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise MissionFileError(f"{p}: mission: " + ("is missing" if mission is None else
                                                     "must be an object with an items list"))
    if not isinstance(mission.get("items"), list):
        raise MissionFileError(f"{p}: mission.items: " + ("is missing" if "items" not in mission
                                                           else "must be a list of items"))
    home_raw = mission.get("plannedHomePosition")
    if not (isinstance(home_raw, list) and len(home_raw) == 3):
        raise MissionFileError(f"{p}: mission.plannedHomePosition must be [lat, lon, alt]")
    home = _home(p, *(_pnum(v, f"{p}: mission.plannedHomePosition") for v in home_raw))
    _check_count(p, len(mission["items"]))
    items = []
    for i, raw in enumerate(mission["items"]):
        where = f"{p}: mission.items[{i}]"
        if not isinstance(raw, dict):
            raise MissionFileError(f"{where}: must be an object")
        if raw.get("type") != "SimpleItem":
            raise MissionFileError(f"{where}: only SimpleItem is supported, got {str(raw.get('type'))[:40]!r}")
        params = raw.get("params")
        if not (isinstance(params, list) and len(params) == 7):
            raise MissionFileError(f"{where}: params must list 7 values")
        if "frame" not in raw or "command" not in raw:
            raise MissionFileError(f"{where}: frame and command are required")
        auto = raw.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise MissionFileError(f"{where}: autoContinue must be true or false, got {str(auto)[:40]!r}")
        vals = [_pnum(v, f"{where}.params[{k}]") for k, v in enumerate(params)]
        items.append(_item_from_file(where, i, raw["frame"], raw["command"], 0, int(auto),
                                     vals[:4], vals[4], vals[5], vals[6]))
    speeds = []
    for key in ("cruiseSpeed", "hoverSpeed"):
        v = mission.get(key)
        if v is None:
            speeds.append(None)
            continue
        s = _pnum(v, f"{p}: mission.{key}")
        if not 0.0 < s <= F32_MAX:
            raise MissionFileError(f"{p}: mission.{key} must be a speed > 0 m/s, got {v!r}")
        speeds.append(s)
    return Mission(items=tuple(items), home=home, cruise_speed_mps=speeds[0], hover_speed_mps=speeds[1])


def _wpl_int(v: str, where: str, name: str) -> int:
    try:
        return int(v)
    except ValueError:
        raise MissionFileError(f"{where}: {name} must be an integer, got {v[:40]!r}") from None


def _wpl_float(v: str, where: str, name: str) -> float:
    try:
        x = float(v)
    except ValueError:
        raise MissionFileError(f"{where}: {name} is not a number: {v[:40]!r}") from None
    if math.isinf(x):
        raise MissionFileError(f"{where}: {name} {v[:40]!r} is not finite")
    return x


_WPL_PARAMS = ("param1", "param2", "param3", "param4", "latitude/x", "longitude/y", "altitude/z")


def read_waypoints(path: str | Path) -> Mission:
    """Read a ``QGC WPL 110`` file -> :class:`Mission` (line 0 is the home position).

    Validated as :func:`read_plan` (``nan`` is allowed for params 1-4 and the altitude, as
    QGroundControl writes an unset value; current and autocontinue must be 0 or 1).
    """
    p = Path(path)
    text = _decode(p, _read_bytes(p))
    lines = [(i, ln) for i, ln in enumerate(text.splitlines(), start=1) if ln.strip()]
    if not lines or lines[0][1].strip() != QGC_WPL_HEADER:
        raise MissionFileError(f'{p}: first line must be "{QGC_WPL_HEADER}"')
    if len(lines) < 2:
        raise MissionFileError(f"{p}: no home line")
    _check_count(p, len(lines) - 2)
    rows = []
    for lineno, ln in lines[1:]:
        where = f"{p}: line {lineno}"
        f = ln.strip().split("\t") if "\t" in ln else ln.split()
        if len(f) != 12:
            raise MissionFileError(f"{where}: expected 12 tab-separated fields, got {len(f)}")
        ints = [_wpl_int(f[k], where, name) for k, name in
                ((0, "index"), (1, "current"), (2, "frame"), (3, "command"), (11, "autocontinue"))]
        vals = [_wpl_float(v, where, name) for v, name in zip(f[4:11], _WPL_PARAMS)]
        rows.append((lineno, ints, vals))
    _, _, hv = rows[0]
    home = _home(p, hv[4], hv[5], hv[6])
    items = []
    for k, (lineno, (index, current, frame, command, auto), v) in enumerate(rows[1:], start=1):
        where = f"{p}: line {lineno}"
        if index != k:
            raise MissionFileError(f"{where}: index {index}, expected {k}")
        items.append(_item_from_file(where, k - 1, frame, command, current, auto, v[:4], v[4], v[5], v[6]))
    return Mission(items=tuple(items), home=home)


def read_mission(path: str | Path) -> Mission:
    """Read a ``.plan`` or ``.waypoints`` file (by suffix; other suffixes by content).

    Raises :class:`MissionFileError` (one line naming the file, item and field) for anything a
    vehicle should not be sent, including an empty mission.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".plan":
        return read_plan(p)
    if suffix in (".waypoints", ".txt", ".mission"):
        return read_waypoints(p)
    try:
        with open(p, "rb") as fh:
            head = fh.read(64).decode("utf-8", errors="replace").lstrip()[:16]
    except OSError as exc:
        raise MissionFileError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if head.startswith("QGC WPL"):
        return read_waypoints(p)
    if head.startswith("{"):
        return read_plan(p)
    raise MissionFileError(f"{p}: neither a QGroundControl .plan nor a QGC WPL 110 file")
