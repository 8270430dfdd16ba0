"""Horizontal position and velocity control as PX4's mc_pos_control ``PositionControl`` does it.

``_positionControl``: vel_sp = v_ff + MPC_XY_P (p_sp - p), limited to MPC_XY_VEL_MAX with the
position term given priority (``ControlMath::constrainXY``); a NaN set-point component (masked
in OFFBOARD) has no influence.  ``_velocityControl``: acc_sp = a_ff + MPC_XY_VEL_P_ACC e +
integral(MPC_XY_VEL_I_ACC e) + MPC_XY_VEL_D_ACC de/dt, e = vel_sp - v, limited by the tilt
MPC_TILTMAX_AIR (45 deg: |acc| <= g).  Mock choices: the derivative acts on the velocity
*error* (PX4 differentiates the velocity alone, which drags against the feed-forward); the
integral is limited to the tilt limit.

The vehicle obeys acc = acc_sp + MOCK_DRAG (wind - v) + MOCK_DRAG v_ff: linear drag on the
air-relative velocity, with the still-air drag at the set-point velocity fed forward (a thrust
model that knows its drag).  So in still air the vehicle tracks a smooth set-point exactly, as
the mock always did, and wind or gusts show up as tracking error that the loop's finite
bandwidth removes only gradually.
"""

from __future__ import annotations

import math

G = 9.80665
TILT_MAX_RAD = math.radians(45.0)


def _finite(x: float) -> bool:
    return x == x and abs(x) != math.inf


def constrain_xy(v0: tuple, v1: tuple, vmax: float) -> tuple[float, float]:
    """``ControlMath::constrainXY``: v0 + s v1 with the largest s in [0, 1] keeping |.| <= vmax
    (v0 alone scaled to vmax if it is already too long)."""
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if math.hypot(sx, sy) <= vmax:
        return sx, sy
    n0 = math.hypot(*v0)
    if n0 >= vmax:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax) if n0 > 0 else (0.0, 0.0)
    # |v0 + s v1| = vmax: s^2 |v1|^2 + 2 s v0.v1 + |v0|^2 - vmax^2 = 0
    a = v1[0] ** 2 + v1[1] ** 2
    b = 2.0 * (v0[0] * v1[0] + v0[1] * v1[1])
    c = n0 * n0 - vmax * vmax
    s = (-b + math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a)
    return v0[0] + s * v1[0], v0[1] + s * v1[1]


class HorizontalControl:
    """PX4's horizontal position + velocity loops and the vehicle they fly (2 axes, ENU)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0]
        self._a_ff_prev: tuple | None = None
        self._err_prev: tuple | None = None

    def step(self, dt: float, params, pos_est, vel, acc_prev, p_sp, v_ff, a_ff, wind) -> tuple[list, list, list]:
        """Advance the true horizontal state by ``dt``; returns (acceleration, new velocity,
        displacement), true, ENU.

        ``pos_est`` is the estimate the controller sees; ``vel``/``acc_prev`` the vehicle's
        velocity and last acceleration; ``p_sp``/``v_ff``/``a_ff`` the set-point (NaN = not
        controlled); ``wind`` the air velocity."""
        kp, kv = params["MPC_XY_P"], params["MPC_XY_VEL_P_ACC"]
        ki, kd = params["MPC_XY_VEL_I_ACC"], params["MPC_XY_VEL_D_ACC"]
        drag = params["MOCK_DRAG"]
        vp = [kp * (p_sp[i] - pos_est[i]) if _finite(p_sp[i]) else 0.0 for i in range(2)]
        ff = [v_ff[i] if _finite(v_ff[i]) else 0.0 for i in range(2)]
        vel_sp = constrain_xy(vp, ff, params["MPC_XY_VEL_MAX"])
        af = [a_ff[i] if _finite(a_ff[i]) else 0.0 for i in range(2)]
        # the set-point acceleration is linear over the step: its mean drives the feed-forward
        prev = self._a_ff_prev if self._a_ff_prev is not None else af
        af_mean = [0.5 * (prev[i] + af[i]) for i in range(2)]
        self._a_ff_prev = tuple(af)
        err = [vel_sp[i] - vel[i] for i in range(2)]
        derr = [af[i] - acc_prev[i] for i in range(2)]  # d/dt (vel_sp - v), with vel_sp' ~ a_ff
        acc_max = G * math.tan(TILT_MAX_RAD)
        acc_sp = [af_mean[i] + kv * err[i] + self.vel_int[i] + kd * derr[i] for i in range(2)]
        n = math.hypot(*acc_sp)
        if n > acc_max:
            acc_sp = [a / n * acc_max for a in acc_sp]
        self.vel_int = [self.vel_int[i] + ki * err[i] * dt for i in range(2)]
        ni = math.hypot(*self.vel_int)
        if ni > acc_max:
            self.vel_int = [a / ni * acc_max for a in self.vel_int]
        acc = [acc_sp[i] + drag * (wind[i] - vel[i]) + drag * ff[i] for i in range(2)]
        new_vel = [vel[i] + acc[i] * dt for i in range(2)]
        return acc, new_vel, [0.5 * (vel[i] + new_vel[i]) * dt for i in range(2)]
