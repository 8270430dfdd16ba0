"""PX4's auto-mode trajectory generator (v1.14-v1.16), re-implemented for the mock.

What PX4 does (lib/motion_planning, lib/mathlib/math/TrajMath.hpp,
flight_mode_manager/tasks/Auto/FlightTaskAuto.cpp), and so what this module does:

* Each axis is a jerk-limited *velocity* smoother (:class:`AxisSmoother`, PX4's
  ``VelocitySmoothing``): every cycle it plans the minimum-time jerk/acceleration-limited
  change to the velocity set-point (|jerk| <= MPC_JERK_AUTO, |acc| <= MPC_ACC_HOR
  horizontally), the x and y plans are stretched to the same duration (``timeSynchronization``),
  and the state is integrated along the plan of the previous cycle.  Limits are per axis, so a
  diagonal leg can accelerate at up to sqrt(2) MPC_ACC_HOR.
* The velocity set-point (:meth:`PositionSmoothing.velocity_setpoint`) points from the
  trajectory position to the target (or, while turning, to an L1 point on the previous->target
  line) with the horizontal speed of :func:`xy_speed_from_waypoints`: going backwards over
  (trajectory position, target, next) it assumes a *stop at next* and limits the speed at the
  target by the corner law :func:`max_speed_in_waypoint` and the braking law
  :func:`max_speed_from_distance`.

Coordinates are ENU metres (z up); PX4 works in NED, which only flips the vertical limits.
"""

from __future__ import annotations

import math

EPS = 1.1920929e-07  # FLT_EPSILON


def max_speed_from_distance(jerk: float, accel: float, distance: float, final_speed: float) -> float:
    """Largest speed v that still reaches ``final_speed`` within ``distance`` (TrajMath.hpp).

    Solves v^2 + (4 a^2 / j) v = 2 a d + v_end^2: constant deceleration a after a delay of
    2 a / j (the time to swing the acceleration from +a to -a)."""
    b = 4.0 * accel * accel / jerk
    c = -2.0 * accel * distance - final_speed * final_speed
    return 0.5 * (-b + math.sqrt(max(b * b - 4.0 * c, 0.0)))


def max_speed_in_waypoint(alpha: float, accel: float, radius: float) -> float:
    """Corner law: speed on the circle tangent to both legs at ``radius`` from the waypoint,
    flown at centripetal acceleration ``accel``; ``alpha`` is the interior angle (rad)."""
    return math.sqrt(max(accel * radius * math.tan(alpha / 2.0), 0.0))


def _unit2(x: float, y: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    return (x / n, y / n) if n > EPS else (0.0, 0.0)


def start_xy_speed(start, target, nxt, exit_speed: float, lim: "Limits") -> float:
    """``computeStartXYSpeedFromWaypoints``: the speed allowed at ``start`` on start->target
    when the vehicle may pass ``target`` at the corner speed (capped by ``exit_speed``)."""
    d_next = math.hypot(target[0] - nxt[0], target[1] - nxt[1])
    speed_at_target = 0.0
    # v1.14-v1.16 also demand that the altitude is reached and stays the same at the target
    # (newer main dropped these two conditions)
    reached_alt = abs(target[2] - start[2]) < lim.z_accept_rad
    same_alt = abs(nxt[2] - target[2]) < lim.z_accept_rad
    if d_next > 0.001 and not d_next < lim.xy_accept_rad and reached_alt and same_alt:
        ux, uy = _unit2(target[0] - start[0], target[1] - start[1])
        vx, vy = _unit2(target[0] - nxt[0], target[1] - nxt[1])
        alpha = math.acos(max(-1.0, min(1.0, ux * vx + uy * vy)))
        alpha = min(max(alpha, 0.0), math.pi - EPS)
        turn = max_speed_in_waypoint(alpha, lim.traj_p * lim.acc_xy, lim.xy_accept_rad)
        speed_at_target = min(turn, exit_speed, lim.cruise)
    d = math.hypot(start[0] - target[0], start[1] - target[1])
    return min(lim.cruise, max_speed_from_distance(lim.jerk, lim.acc_xy, d, speed_at_target))


def xy_speed_from_waypoints(points, lim: "Limits") -> float:
    """``computeXYSpeedFromWaypoints<3>``: backwards over the points, a stop at the last."""
    speed = 0.0
    n = len(points)
    for i in range(n - 2, -1, -1):
        speed = start_xy_speed(points[i], points[i + 1], points[min(i + 2, n - 1)], speed, lim)
    return speed


class Limits:
    """The constraints one trajectory update uses (PX4 parameter values, SI units)."""

    __slots__ = ("cruise", "vel_xy", "acc_xy", "jerk", "traj_p", "xy_accept_rad", "z_accept_rad",
                 "vel_up", "vel_down", "acc_up", "acc_down", "err_max")

    def __init__(self, **kw: float):
        for k in self.__slots__:
            setattr(self, k, float(kw[k]))


class AxisSmoother:
    """One axis of PX4's ``VelocitySmoothing``: jerk-limited minimum-time velocity tracking."""

    __slots__ = ("j", "a", "v", "x", "a0", "v0", "x0", "T1", "T2", "T3", "t", "dir", "vel_sp",
                 "max_jerk", "max_acc", "max_vel")

    def __init__(self, x: float = 0.0, v: float = 0.0, a: float = 0.0):
        self.max_jerk, self.max_acc, self.max_vel = 4.0, 3.0, 12.0
        self.reset(x, v, a)

    def reset(self, x: float, v: float = 0.0, a: float = 0.0) -> None:
        self.j, self.a, self.v, self.x = 0.0, a, v, x
        self.a0, self.v0, self.x0 = a, v, x
        self.T1 = self.T2 = self.T3 = self.t = 0.0
        self.dir = 0
        self.vel_sp = v

    @property
    def total_time(self) -> float:
        return self.T1 + self.T2 + self.T3

    # ---- planning (updateDurations and helpers)
    def _sat_t1(self, a0: float, jm: float, t1: float) -> float:
        acc = a0 + jm * t1
        if acc > self.max_acc:
            return (self.max_acc - a0) / jm
        if acc < -self.max_acc:
            return (-self.max_acc - a0) / jm
        return t1

    def _t1(self, a0: float, dv: float, jm: float) -> float:
        delta = 2.0 * a0 * a0 + 4.0 * jm * dv
        if delta < 0.0:
            return 0.0
        sd = math.sqrt(delta)
        t1p, t1m = (-a0 + 0.5 * sd) / jm, (-a0 - 0.5 * sd) / jm
        t1 = 0.0
        if t1p >= 0.0 and a0 / jm + t1p >= 0.0:
            t1 = t1p
        elif t1m >= 0.0 and a0 / jm + t1m >= 0.0:
            t1 = t1m
        return max(self._sat_t1(a0, jm, t1), 0.0)

    def _t1_given_total(self, T: float, a0: float, dv: float, jm: float) -> float:
        b = jm * T - a0
        delta = T * T * jm * jm + 2.0 * T * a0 * jm - a0 * a0 - 4.0 * jm * dv
        if delta < 0.0:
            return 0.0
        sd = math.sqrt(delta)
        inv = 1.0 / (-2.0 * jm)
        t1p, t1m = max((-b + sd) * inv, 0.0), max((-b - sd) * inv, 0.0)
        t3p, t3m = a0 / jm + t1p, a0 / jm + t1m
        t1 = 0.0
        if t1p >= 0.0 and t3p >= 0.0 and t1p + t3p <= T:
            t1 = t1p
        elif t1m >= 0.0 and t3m >= 0.0 and t1m + t3m <= T:
            t1 = t1m
        return self._sat_t1(a0, jm, t1)

    def plan(self, vel_sp: float) -> None:
        """``updateDurations``: plan from the current state to ``vel_sp`` (clamped to max_vel)."""
        self.vel_sp = min(max(vel_sp, -self.max_vel), self.max_vel)
        self.t = 0.0
        self.a0, self.v0, self.x0 = self.a, self.v, self.x
        v_zero_acc = self.v
        if abs(self.a) > EPS:
            jz = -math.copysign(self.max_jerk, self.a)
            tz = -self.a / jz
            v_zero_acc = self.v + self.a * tz + 0.5 * jz * tz * tz
        diff = self.vel_sp - v_zero_acc
        d = (diff > 0) - (diff < 0)
        if d == 0:
            d = (self.a > 0) - (self.a < 0)
        self.dir = d
        if d == 0:
            self.T1 = self.T2 = self.T3 = 0.0
            return
        jm = d * self.max_jerk
        dv = self.vel_sp - self.v
        self.T1 = self._t1(self.a, dv, jm)
        self.T3 = max(self.a / jm + self.T1, 0.0)
        den = self.a + jm * self.T1
        t2 = 0.0
        if abs(den) > EPS:
            T1, T3, a0 = self.T1, self.T3, self.a
            t2 = (-0.5 * T1 * T1 * jm - T1 * T3 * jm - T1 * a0 + 0.5 * T3 * T3 * jm - T3 * a0 + dv) / den
        self.T2 = max(t2, 0.0)

    def plan_total(self, T: float) -> None:
        """``updateDurationsGivenTotalTime``: reach the same set-point in exactly ``T`` seconds."""
        if self.dir == 0:
            return
        jm = self.dir * self.max_jerk
        dv = self.vel_sp - self.v
        self.T1 = self._t1_given_total(T, self.a, dv, jm)
        self.T3 = max(self.a / jm + self.T1, 0.0)
        self.T2 = max(T - self.T1 - self.T3, 0.0)

    # ---- integration (updateTraj)
    def advance(self, dt: float, stretch: float = 1.0) -> None:
        self.t += dt * stretch
        r = self.t
        jm = self.max_jerk * self.dir
        a, v, x = self.a0, self.v0, self.x0
        j = 0.0
        for dur, jj in ((self.T1, jm), (self.T2, 0.0), (self.T3, -jm)):
            if r <= 0.0:
                break
            s = min(r, dur)
            x += v * s + 0.5 * a * s * s + jj * s * s * s / 6.0
            v += a * s + 0.5 * jj * s * s
            a += jj * s
            j = jj
            r -= s
        if r > 0.0:
            x += v * r
            a = j = 0.0
        self.j, self.a, self.v, self.x = j, a, v, x


def sync_durations(axes) -> None:
    """``timeSynchronization``: every axis finishes its plan when the slowest one does."""
    longest = max(axes, key=lambda s: s.total_time)
    T = longest.total_time
    if T > EPS:
        for s in axes:
            if s is not longest and s.total_time < T:
                s.plan_total(T)


class PositionSmoothing:
    """PX4's ``PositionSmoothing`` for the (previous, target, next) triplet of auto modes."""

    def __init__(self):
        self.axes = (AxisSmoother(), AxisSmoother(), AxisSmoother())
        self._max_speed_previous = 0.0

    def reset(self, pos, vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)) -> None:
        for s, x, v, a in zip(self.axes, pos, vel, acc):
            s.reset(x, v, a)

    @property
    def pos(self) -> tuple[float, float, float]:
        return (self.axes[0].x, self.axes[1].x, self.axes[2].x)

    @property
    def vel(self) -> tuple[float, float, float]:
        return (self.axes[0].v, self.axes[1].v, self.axes[2].v)

    @property
    def acc(self) -> tuple[float, float, float]:
        return (self.axes[0].a, self.axes[1].a, self.axes[2].a)

    def _turning(self, target, radius: float) -> bool:
        """Speed > 0.2 m/s, target more than ~11 deg off the velocity and outside the radius."""
        vx, vy = self.axes[0].v, self.axes[1].v
        dx, dy = target[0] - self.axes[0].x, target[1] - self.axes[1].x
        if math.hypot(vx, vy) <= 0.2 or math.hypot(dx, dy) <= radius:
            return False
        ux, uy = _unit2(vx, vy)
        tx, ty = _unit2(dx, dy)
        return ux * tx + uy * ty < 0.98

    def _l1_point(self, prev, target, radius: float):
        """A point max(R, 5 m) ahead on the prev->target line (v1.14-v1.16: no overshoot guard)."""
        p = self.pos
        lx, ly, lz = target[0] - prev[0], target[1] - prev[1], target[2] - prev[2]
        ll = math.sqrt(lx * lx + ly * ly + lz * lz)
        if ll <= EPS:
            return target
        ux, uy, uz = lx / ll, ly / ll, lz / ll
        along = (p[0] - prev[0]) * ux + (p[1] - prev[1]) * uy + (p[2] - prev[2]) * uz
        c = (prev[0] + ux * along, prev[1] + uy * along, prev[2] + uz * along)
        cross = math.dist(c, p)
        l1 = max(radius, 5.0)
        at = math.sqrt(l1 * l1 - cross * cross) if l1 > cross else 0.0
        return (c[0] + at * ux, c[1] + at * uy, c[2] + at * uz)

    def _z_speed(self, target, nxt, lim: Limits, up: bool) -> float:
        """``_getMaxZSpeed``: braking law on the vertical distance to the target."""
        z = self.axes[2]
        arrival = 0.0
        if abs(target[2] - nxt[2]) > 0.001:
            p = self.pos
            s = (math.hypot(p[0], p[1]), p[2])
            t = (math.hypot(target[0], target[1]), target[2])
            n = (math.hypot(nxt[0], nxt[1]), nxt[2])
            ux, uy = _unit2(t[0] - s[0], t[1] - s[1])
            vx, vy = _unit2(t[0] - n[0], t[1] - n[1])
            alpha = min(max(math.acos(max(-1.0, min(1.0, ux * vx + uy * vy))), 0.0), math.pi - EPS)
            arrival = min(max_speed_in_waypoint(alpha, z.max_acc, lim.z_accept_rad), z.max_vel)
        d = abs(target[2] - z.x)
        return min(z.max_vel, max_speed_from_distance(z.max_jerk, z.max_acc, d, arrival))

    def update(self, waypoints, lim: Limits, dt: float, vehicle_pos, vz_ff: float | None = None,
               takeoff_ramp: tuple[float, float] | None = None, force_zero: bool = False) -> None:
        """One FlightTaskAuto cycle: velocity set-point from the triplet, then smoothing.

        ``waypoints`` = (prev, target, next) as ENU tuples; a target z of None means "descend
        at ``vz_ff``" (land).  ``takeoff_ramp`` = (climb rate, climb acceleration) replaces
        the auto climb limits (PX4 does so below MPC_LAND_ALT1 during takeoff)."""
        prev, target, nxt = waypoints
        ax, ay, az = self.axes
        for s in (ax, ay):
            s.max_jerk, s.max_acc, s.max_vel = lim.jerk, lim.acc_xy, lim.vel_xy
        az.max_jerk = lim.jerk
        vsp = [0.0, 0.0, 0.0]
        climbing = False
        if not force_zero:
            if target[2] is None:  # land: xy to the land point, z from the feed-forward rate
                tgt3 = (target[0], target[1], az.x)
                nx3 = (nxt[0], nxt[1], az.x)
                cp = self._crossing(prev, tgt3, lim.xy_accept_rad)
                ux, uy = _unit2(cp[0] - ax.x, cp[1] - ay.x)
                xy = self._limit_turning(xy_speed_from_waypoints((self.pos, tgt3, nx3), lim), tgt3, lim)
                vsp = [ux * xy, uy * xy, vz_ff]
            else:
                climbing = target[2] > az.x
                self._z_limits(lim, climbing, takeoff_ramp)
                cp = self._crossing(prev, target, lim.xy_accept_rad)
                p = self.pos
                dx, dy, dz = cp[0] - p[0], cp[1] - p[1], cp[2] - p[2]
                n = math.sqrt(dx * dx + dy * dy + dz * dz)
                u = (dx / n, dy / n, dz / n) if n > EPS else (0.0, 0.0, 0.0)
                xy = self._limit_turning(xy_speed_from_waypoints((p, target, nxt), lim), target, lim)
                zs = self._z_speed(target, nxt, lim, climbing)
                m = math.sqrt(xy * xy + zs * zs)
                vsp = [u[0] * m, u[1] * m, u[2] * m]
                _clamp_norm(vsp, math.hypot(vsp[0], vsp[1]), xy, (0, 1))
                _clamp_norm(vsp, abs(vsp[2]), zs, (2,))
        if vsp[2] is not None and vsp[2] > 0.0:
            climbing = True
        self._z_limits(lim, climbing, takeoff_ramp)
        # v1.14-v1.16 order: integrate along the previous plan, then re-plan; x/y synchronised
        ex, ey = ax.x - vehicle_pos[0], ay.x - vehicle_pos[1]
        err = math.hypot(ex, ey)
        stretch = 1.0
        if lim.err_max > EPS and ex * ax.v + ey * ay.v >= 0.0:
            stretch = 1.0 - min(max(err / lim.err_max, 0.0), 1.0)
        for s in self.axes:
            s.advance(dt, stretch)
        for s, v in zip(self.axes, vsp):
            s.plan(v)
        sync_durations((ax, ay))

    def _z_limits(self, lim: Limits, climbing: bool, takeoff_ramp) -> None:
        az = self.axes[2]
        if climbing:
            az.max_vel, az.max_acc = (takeoff_ramp if takeoff_ramp is not None else (lim.vel_up, lim.acc_up))
        else:
            az.max_vel, az.max_acc = lim.vel_down, lim.acc_down

    def _crossing(self, prev, target, radius: float):
        return self._l1_point(prev, target, radius) if self._turning(target, radius) else target

    def _limit_turning(self, xy: float, target, lim: Limits) -> float:
        """While turning the speed is frozen at its last non-turning value (it can only drop)."""
        if self._turning(target, lim.xy_accept_rad):
            return min(self._max_speed_previous, xy)
        self._max_speed_previous = xy
        return xy


def _clamp_norm(v: list, norm: float, max_norm: float, idx: tuple) -> None:
    """``clampToXYNorm`` / ``clampToZNorm``: scale the whole vector down to fit ``max_norm``."""
    if norm <= EPS:
        return
    scale = max_norm / norm
    if scale < 1.0:
        if max_norm < 0.5 and norm < 0.5:
            for i in idx:
                v[i] *= scale
        else:
            v[0] *= scale
            v[1] *= scale
            v[2] *= scale
