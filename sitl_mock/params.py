"""PX4 parameters the mock flies by: names, defaults, units, ranges and types as PX4 defines them.

Defaults are PX4 v1.14-v1.16 multicopter defaults (``NAV_ACC_RAD`` is 2 m, as
``rc.mc_defaults`` sets it on multicopters).  Ranges are the ``@min``/``@max`` of PX4's parameter
definitions; a value outside them, or a non-finite one, is refused and changes nothing.

On the wire (PARAM_VALUE / PARAM_SET) PX4 encodes INT32 parameters *bytewise*: the 4 bytes of
the int32 travel in the float field.  :func:`encode` / :func:`decode` do the same.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from ._mavlink import mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
INF = math.inf


@dataclass(frozen=True)
class ParamDef:
    """One PX4 parameter: default, inclusive range, unit, MAV_PARAM_TYPE and meaning."""

    name: str
    default: float
    min: float
    max: float
    unit: str
    type: int
    doc: str


_DEFS = (
    ParamDef("MPC_XY_CRUISE", 5.0, 3.0, 20.0, "m/s", REAL32, "horizontal speed when no DO_CHANGE_SPEED is active"),
    ParamDef("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", REAL32, "cap on the cruise speed and on each horizontal axis"),
    ParamDef("MPC_ACC_HOR", 3.0, 2.0, 15.0, "m/s^2", REAL32, "per-axis trajectory acceleration in auto modes"),
    ParamDef("MPC_ACC_HOR_MAX", 5.0, 2.0, 15.0, "m/s^2", REAL32, "horizontal acceleration in manual modes"),
    ParamDef("MPC_JERK_AUTO", 4.0, 1.0, 80.0, "m/s^3", REAL32, "trajectory jerk in auto modes"),
    ParamDef("MPC_XY_TRAJ_P", 0.5, 0.1, 1.0, "", REAL32, "fraction of MPC_ACC_HOR used as corner centripetal acceleration"),
    ParamDef("MPC_XY_ERR_MAX", 2.0, 0.1, 10.0, "m", REAL32, "trajectory time stretch when the vehicle lags"),
    ParamDef("MPC_XY_P", 0.95, 0.0, 2.0, "1/s", REAL32, "horizontal position gain"),
    ParamDef("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "1/s", REAL32, "horizontal velocity gain"),
    ParamDef("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "1/s^2", REAL32, "horizontal velocity integral gain"),
    ParamDef("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "", REAL32, "horizontal velocity derivative gain"),
    ParamDef("MPC_Z_P", 1.0, 0.0, 1.5, "1/s", REAL32, "vertical position gain (OFFBOARD)"),
    ParamDef("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0, "m/s", REAL32, "climb rate in auto modes"),
    ParamDef("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "m/s", REAL32, "descent rate in auto modes"),
    ParamDef("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", REAL32, "maximum climb rate"),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", REAL32, "maximum descent rate (land speed above MPC_LAND_ALT1)"),
    ParamDef("MPC_ACC_UP_MAX", 4.0, 2.0, 15.0, "m/s^2", REAL32, "upward trajectory acceleration"),
    ParamDef("MPC_ACC_DOWN_MAX", 3.0, 2.0, 15.0, "m/s^2", REAL32, "downward trajectory acceleration"),
    ParamDef("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "m/s", REAL32, "takeoff climb rate (below MPC_LAND_ALT1)"),
    ParamDef("MPC_TKO_RAMP_T", 3.0, 0.0, 5.0, "s", REAL32, "takeoff ramp time (climb acceleration <= MPC_TKO_SPEED / this)"),
    ParamDef("MPC_LAND_SPEED", 0.7, 0.6, INF, "m/s", REAL32, "descent rate below MPC_LAND_ALT2"),
    ParamDef("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", REAL32, "below this the descent slows from MPC_Z_VEL_MAX_DN"),
    ParamDef("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m", REAL32, "below this the descent is MPC_LAND_SPEED"),
    ParamDef("MPC_YAW_MODE", 0, 0, 4, "", INT32, "heading in auto modes (the mock always faces its velocity)"),
    ParamDef("MPC_YAWRAUTO_MAX", 45.0, 5.0, 360.0, "deg/s", REAL32, "auto yaw rate (served, not simulated)"),
    ParamDef("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m", REAL32, "default horizontal acceptance radius"),
    ParamDef("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0, "m", REAL32, "vertical acceptance radius"),
    ParamDef("MIS_YAW_ERR", 12.0, 0.0, 90.0, "deg", REAL32, "heading acceptance (served, not simulated)"),
    ParamDef("MIS_YAW_TMT", -1.0, -1.0, 20.0, "s", REAL32, "heading acceptance timeout (served, not simulated)"),
    ParamDef("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "m", REAL32, "takeoff altitude when none is given"),
    ParamDef("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "m", REAL32, "return altitude above home"),
    ParamDef("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", REAL32, "disarm this long after landing"),
    ParamDef("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", REAL32, "offboard signal timeout"),
    ParamDef("COM_OBL_RC_ACT", 0, 0, 7, "", INT32, "offboard loss action after COM_FAIL_ACT_T of hold: "
             "0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    ParamDef("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "s", REAL32, "hold this long after a failsafe before its action"),
    # PX4 SIH's wind (simulator_sih): the wind blows FROM this direction (N, E components);
    # the +-30 m/s range is the mock's (PX4's SIH @min/@max were not checked)
    ParamDef("SIH_WIND_N", 0.0, -30.0, 30.0, "m/s", REAL32, "steady wind, north component of where it blows from"),
    ParamDef("SIH_WIND_E", 0.0, -30.0, 30.0, "m/s", REAL32, "steady wind, east component of where it blows from"),
    # mock-only (no PX4 counterpart): gusts, GPS error of the estimate, drag
    ParamDef("MOCK_GUST_SPD", 0.0, 0.0, 20.0, "m/s", REAL32, "gust standard deviation per horizontal axis"),
    ParamDef("MOCK_GUST_MODEL", 0, 0, 1, "", INT32, "gust model: 0 Gauss-Markov (MOCK_GUST_TAU), 1 Dryden"),
    ParamDef("MOCK_GUST_TAU", 2.0, 0.1, 600.0, "s", REAL32, "Gauss-Markov gust correlation time"),
    ParamDef("MOCK_GPS_NOISE", 0.0, 0.0, 50.0, "m", REAL32, "standard deviation of the position estimate error per horizontal axis"),
    ParamDef("MOCK_DRAG", 0.35, 0.0, 5.0, "1/s", REAL32, "linear drag: acceleration per m/s of air-relative velocity"),
    ParamDef("MOCK_MIS_AIR_RO", 0, 0, 1, "", INT32, "1: refuse a mission upload in the air (MAV_MISSION_ERROR)"),
)

#: Parameter definitions by name, in PX4 parameter-index order of this mock.
DEFS: dict[str, ParamDef] = {d.name: d for d in _DEFS}
NAMES: tuple[str, ...] = tuple(DEFS)


def encode(name: str, value: float) -> float:
    """The float that carries ``value`` in PARAM_VALUE.param_value (INT32: bytewise, as PX4)."""
    if DEFS[name].type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode(name: str, wire: float, wire_type: int | None = None) -> float:
    """The value a PARAM_SET carries for ``name`` (INT32 bytewise, REAL32 as is)."""
    if DEFS[name].type == INT32:
        return float(struct.unpack("<i", struct.pack("<f", float(wire)))[0])
    return float(wire)


class ParamError(ValueError):
    """A refused parameter value; the message names the parameter and the reason."""


class Params:
    """The mock's parameter table (PX4 names); every value is checked against PX4's range."""

    def __init__(self, **overrides: float):
        self._v: dict[str, float] = {n: float(d.default) for n, d in DEFS.items()}
        for name, value in overrides.items():
            self.set(name, value)

    def __getitem__(self, name: str) -> float:
        return self._v[name]

    def __contains__(self, name: str) -> bool:
        return name in self._v

    def __iter__(self):
        return iter(NAMES)

    def __len__(self) -> int:
        return len(NAMES)

    def index(self, name: str) -> int:
        return NAMES.index(name)

    def check(self, name: str, value) -> float:
        """``value`` as the parameter would store it, or :class:`ParamError` saying why not."""
        d = DEFS.get(name)
        if d is None:
            raise ParamError(f"{name}: unknown parameter")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{name}: not a number ({value!r})") from None
        if not math.isfinite(v):
            raise ParamError(f"{name}: {v} is not finite")
        if d.type == INT32 and v != int(v):
            raise ParamError(f"{name}: {v:g} is not an integer")
        if not d.min <= v <= d.max:
            unit = f" {d.unit}" if d.unit else ""
            raise ParamError(f"{name}: {v:g} outside [{d.min:g}, {d.max:g}]{unit}")
        return v

    def set(self, name: str, value) -> float:
        """Set one parameter (checked); returns the stored value."""
        v = self.check(name, value)
        self._v[name] = v
        return v

    def clamp(self, name: str, value: float) -> float:
        """Set ``name`` to ``value`` limited to PX4's range (for the legacy CLI shortcuts)."""
        d = DEFS[name]
        return self.set(name, min(max(float(value), d.min), d.max))
