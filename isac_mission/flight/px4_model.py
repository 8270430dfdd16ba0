"""A PX4 multicopter (v1.14-v1.16) flying a mission in the horizontal plane: the compiler's model.

The mission compiler (:mod:`compiler`) predicts with this what a PX4 vehicle flies from its
items, so that the plan can report the flight PX4 will make (issue 14). It follows PX4's
sources (lib/motion_planning/VelocitySmoothing.cpp, PositionSmoothing.cpp,
TrajectoryConstraints.hpp, lib/mathlib/math/TrajMath.hpp,
flight_mode_manager/tasks/Auto/FlightTaskAuto.cpp, navigator/mission_block.cpp) at a constant
altitude and in still air (the vehicle is on its trajectory set-point):

* **Navigator** at 20 Hz (:data:`NAV_CYCLE_S`): a waypoint is reached within its acceptance
  radius R (param2); its hold counts from radius entry; a DO_CHANGE_SPEED between two waypoints
  is issued on the cycle the first is reached and applied (and the next waypoint made current)
  one cycle later. A waypoint with a hold, or the last one before NAV_LAND at its own position,
  is a *stop* (no next set-point).
* **FlightTaskAuto**: the (previous, target, next) triplet, re-based on the vehicle when the
  target is behind it, the previous waypoint is in front of it or it is more than R off track.
* **PositionSmoothing**: the velocity set-point points at the target (or, while *turning* -
  speed > 0.2 m/s, target > ~11 deg off the velocity and outside R - at an L1 point max(R, 5 m)
  ahead on the previous->target line, with the speed frozen at its last non-turning value);
  its magnitude is the look-ahead over (trajectory position, target, next) that assumes a stop at
  next: the corner law :func:`corner_speed` at the target, the braking law
  :func:`braking_speed` back from it, at most the cruise speed.
* **VelocitySmoothing** per axis: minimum-time jerk- and acceleration-limited tracking of the
  set-point (|jerk| <= MPC_JERK_AUTO, |acc| <= MPC_ACC_HOR on each axis), x and y synchronised;
  v1.14-v1.16 integrate along the previous cycle's plan, then re-plan.

The model is written from PX4's sources, not from ``sitl_mock`` (which may not be imported
here); tests/test_mission_compiler.py checks it against closed forms.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

EPS = 1.1920929e-07          # FLT_EPSILON
#: Navigator period [s] (orb_set_interval 50 ms in Navigator::run).
NAV_CYCLE_S = 0.05
_PI_LESS_EPS = math.pi - EPS
#: Trajectory step [s] (the flight task's rate in the model).
STEP_S = 0.02


# --------------------------------------------------------------------------- PX4's laws
def braking_speed(distance_m: float, end_speed_mps: float, accel: float, jerk: float) -> float:
    """``computeMaxSpeedFromDistance``: the v with v^2 + (4 a^2 / j) v = 2 a d + v_end^2 (a
    constant deceleration a after 2 a / j, the time to swing the acceleration from +a to -a)."""
    b = 4.0 * accel * accel / jerk
    d = 0.0 if 0.0 > distance_m else distance_m            # max(distance_m, 0.0)
    c = 2.0 * accel * d + end_speed_mps * end_speed_mps
    return 0.5 * (-b + math.sqrt(b * b + 4.0 * c))


def corner_speed(radius_m: float, interior_rad: float, accel: float, traj_p: float) -> float:
    """``computeMaxSpeedInWaypoint`` with a = P MPC_ACC_HOR: sqrt(P a R tan(alpha / 2)), alpha the
    interior angle (clamped below pi: straight on does not limit; a U-turn gives 0)."""
    alpha = 0.0 if 0.0 > interior_rad else interior_rad     # min(max(., 0), pi - EPS)
    alpha = _PI_LESS_EPS if _PI_LESS_EPS < alpha else alpha
    c = traj_p * accel * radius_m * math.tan(alpha / 2.0)
    return math.sqrt(0.0 if 0.0 > c else c)


def _unit(x: float, y: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    return (x / n, y / n) if n > EPS else (0.0, 0.0)


def _unit_norm(x: float, y: float) -> tuple[float, float, float]:
    """:func:`_unit` and the norm."""
    n = math.hypot(x, y)
    return (x / n, y / n, n) if n > EPS else (0.0, 0.0, n)


@dataclasses.dataclass(frozen=True)
class Px4Params:
    """The parameters that shape mission timing (PX4 names, SI units; defaults = PX4's)."""

    MPC_ACC_HOR: float = 3.0
    MPC_JERK_AUTO: float = 4.0
    MPC_XY_TRAJ_P: float = 0.5
    MPC_XY_VEL_MAX: float = 12.0
    MPC_XY_CRUISE: float = 5.0
    NAV_ACC_RAD: float = 2.0


def start_speed(start, target, nxt, exit_speed: float, cruise: float, radius: float,
                p: Px4Params) -> float:
    """``computeStartXYSpeedFromWaypoints``: the speed allowed at ``start`` on start->target when
    ``target`` may be passed at min(corner law, ``exit_speed``, cruise)."""
    return _start_speed(start[0], start[1], target, nxt, exit_speed, cruise, radius,
                        p.MPC_ACC_HOR, p.MPC_JERK_AUTO, p.MPC_XY_TRAJ_P)


def _start_speed(sx: float, sy: float, target, nxt, exit_speed: float, cruise: float,
                 radius: float, acc: float, jerk: float, traj_p: float) -> float:
    """:func:`start_speed` from (``sx``, ``sy``) with the parameters as numbers."""
    ux, uy, d = _unit_norm(target[0] - sx, target[1] - sy)
    return _start_speed_at(d, ux, uy, _next_leg(target, nxt, radius), exit_speed, cruise,
                           radius, acc, jerk, traj_p)


def _next_leg(target, nxt, radius: float):
    """What :func:`start_speed` needs of target -> ``nxt``: the unit vector from ``nxt`` to
    ``target`` when the vehicle may pass ``target``, None when the legs overlap
    ("waypoint_overlap": a stop at ``target``). Fixed while the flight's triplet is."""
    d_next = math.hypot(target[0] - nxt[0], target[1] - nxt[1])
    if d_next > 0.001 and not d_next < radius:
        return _unit(target[0] - nxt[0], target[1] - nxt[1])
    return None


def _start_speed_at(d: float, ux: float, uy: float, leg, exit_speed: float, cruise: float,
                    radius: float, acc: float, jerk: float, traj_p: float) -> float:
    """:func:`start_speed` from a point ``d`` from the target, (``ux``, ``uy``) the unit vector
    to it, ``leg`` = :func:`_next_leg`: the one implementation, which the flight's every step
    calls with the distance and direction it has already computed."""
    at_target = 0.0
    if leg is not None:                     # Python's min/max spelled out (first of equals)
        c = ux * leg[0] + uy * leg[1]
        c = c if c < 1.0 else 1.0
        alpha = math.acos(c if c > -1.0 else -1.0)
        at_target = corner_speed(radius, alpha, acc, traj_p)
        at_target = exit_speed if exit_speed < at_target else at_target
        at_target = cruise if cruise < at_target else at_target
    v = braking_speed(d, at_target, acc, jerk)
    return v if v < cruise else cruise


def look_ahead_speed(points, cruise: float, radius: float, p: Px4Params) -> float:
    """``computeXYSpeedFromWaypoints<3>``: backwards over the points, a stop at the last."""
    speed = 0.0
    n = len(points)
    for i in range(n - 2, -1, -1):
        speed = start_speed(points[i], points[i + 1], points[min(i + 2, n - 1)], speed, cruise,
                            radius, p)
    return speed


# --------------------------------------------------------------------------- VelocitySmoothing
def _sat_t1(a0: float, jm: float, t1: float, acc_max: float) -> float:
    """``saturateT1ForAccel``: T1 shortened so that a0 + jm T1 stays within +-``acc_max``."""
    acc = a0 + jm * t1
    if acc > acc_max:
        return (acc_max - a0) / jm
    if acc < -acc_max:
        return (-acc_max - a0) / jm
    return t1


class _Axis:
    """One axis of ``VelocitySmoothing``: plan (T1, T2, T3) to a velocity set-point, integrate.
    The state (a, v, x) is where the current plan starts: the model re-plans at every state
    it integrates to (:meth:`step`)."""

    __slots__ = ("a", "v", "x", "T1", "T2", "T3", "dir", "vel_sp", "jerk", "acc", "vmax")

    def __init__(self, x: float, jerk: float, acc: float, vmax: float, v: float = 0.0):
        self.jerk, self.acc, self.vmax = jerk, acc, vmax
        self.a = 0.0
        self.v = v
        self.x = x
        self.T1 = self.T2 = self.T3 = 0.0
        self.dir = 0
        self.vel_sp = 0.0

    @property
    def total(self) -> float:
        return self.T1 + self.T2 + self.T3

    def step(self, dt: float, vel_sp: float) -> float:
        """``updateTraj`` by ``dt`` along the current plan (the phases T1 at +jerk, T2 at 0, T3
        at -jerk, then constant velocity), then ``updateDurations``
        (``updateDurationsMinimizeTotalTime``) to ``vel_sp`` from there (v1.14-v1.16's order);
        returns :attr:`total`. Runs twice per model step: one method, with locals and Python's
        min/max spelled out (the same values); every plan starts at the state it is made at,
        so the time into it is ``dt``."""
        r = dt
        jm = self.jerk * self.dir
        a, v, x = self.a, self.v, self.x
        if r > 0.0:
            s = self.T1
            s = s if s < r else r                          # min(r, T1)
            x += v * s + 0.5 * a * s * s + jm * s * s * s / 6.0
            v += a * s + 0.5 * jm * s * s
            a += jm * s
            r -= s
            if r > 0.0:
                s = self.T2                                # (the zero jerk's terms kept)
                s = s if s < r else r
                x += v * s + 0.5 * a * s * s + 0.0 * s * s * s / 6.0
                v += a * s + 0.5 * 0.0 * s * s
                a += 0.0 * s
                r -= s
                if r > 0.0:
                    jj = -jm
                    s = self.T3
                    s = s if s < r else r
                    x += v * s + 0.5 * a * s * s + jj * s * s * s / 6.0
                    v += a * s + 0.5 * jj * s * s
                    a += jj * s
                    r -= s
                    if r > 0.0:
                        x += v * r
                        a = 0.0
        self.a, self.v, self.x = a, v, x
        # ---- re-plan from (a, v, x)
        vmax = self.vmax
        v_sp = -vmax if -vmax > vel_sp else vel_sp          # max(vel_sp, -vmax)
        v_sp = vmax if vmax < v_sp else v_sp                # min(., vmax)
        self.vel_sp = v_sp
        a0, j = a, self.jerk
        v_zero_acc = v
        if a0 > EPS or a0 < -EPS:                   # computeVelAtZeroAcc (|a0| > EPS)
            tz = (a0 if a0 > 0.0 else -a0) / j      # abs(a0) / j
            v_zero_acc = v + a0 * tz - 0.5 * (j if a0 > 0.0 else -j) * tz * tz   # copysign
        diff = v_sp - v_zero_acc
        d = (diff > 0) - (diff < 0) or (a0 > 0) - (a0 < 0)
        self.dir = d
        if d == 0:
            self.T1 = self.T2 = self.T3 = 0.0
            return 0.0
        jm = d * j
        dv = v_sp - v
        delta = 2.0 * a0 * a0 + 4.0 * jm * dv       # computeT1 (minimum total time)
        t1 = 0.0
        a0_jm = a0 / jm
        if delta >= 0.0:
            sd = math.sqrt(delta)
            t1p, t1m = (-a0 + 0.5 * sd) / jm, (-a0 - 0.5 * sd) / jm
            if t1p >= 0.0 and a0_jm + t1p >= 0.0:
                t1 = t1p
            elif t1m >= 0.0 and a0_jm + t1m >= 0.0:
                t1 = t1m
        t1 = _sat_t1(a0, jm, t1, self.acc)
        self.T1 = T1 = 0.0 if 0.0 > t1 else t1
        T3 = a0_jm + T1                             # computeT3
        self.T3 = T3 = 0.0 if 0.0 > T3 else T3
        den = a0 + jm * T1                          # computeT2
        t2 = 0.0
        if den > EPS or den < -EPS:
            t2 = (-0.5 * T1 * T1 * jm - T1 * T3 * jm - T1 * a0 + 0.5 * T3 * T3 * jm - T3 * a0 + dv) / den
        self.T2 = T2 = 0.0 if 0.0 > t2 else t2
        return T1 + T2 + T3

    def plan_total(self, T: float) -> None:
        """``updateDurationsGivenTotalTime``: the same set-point reached in exactly ``T``."""
        if self.dir == 0:
            return
        jm = self.dir * self.jerk
        a0 = self.a
        dv = self.vel_sp - self.v
        b = jm * T - a0
        delta = T * T * jm * jm + 2.0 * T * a0 * jm - a0 * a0 - 4.0 * jm * dv
        t1 = 0.0
        a0_jm = a0 / jm
        if delta >= 0.0:
            sd = math.sqrt(delta)
            inv = 1.0 / (-2.0 * jm)
            t1p, t1m = (-b + sd) * inv, (-b - sd) * inv
            t1p = 0.0 if 0.0 > t1p else t1p
            t1m = 0.0 if 0.0 > t1m else t1m
            if t1p + a0_jm + t1p <= T and a0_jm + t1p >= 0.0:
                t1 = t1p
            elif t1m + a0_jm + t1m <= T and a0_jm + t1m >= 0.0:
                t1 = t1m
        self.T1 = T1 = _sat_t1(a0, jm, t1, self.acc)
        T3 = a0_jm + T1
        self.T3 = T3 = 0.0 if 0.0 > T3 else T3
        T2 = T - T1 - T3
        self.T2 = 0.0 if 0.0 > T2 else T2


# --------------------------------------------------------------------------- the flight
@dataclasses.dataclass(frozen=True)
class MissionWaypoint:
    """A NAV_WAYPOINT as the model flies it: local metres, param2 radius, param1 hold, and the
    DO_CHANGE_SPEED before it (None = none)."""

    east_m: float
    north_m: float
    radius_m: float
    hold_s: float = 0.0
    speed_before_mps: float | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class ModelFlight:
    """Times [s] from the first waypoint's MISSION_ITEM_REACHED, positions (L, 2) [m], speeds;
    per waypoint the radius entry, the reach (acceptance plus hold) and the closest pass."""

    times_s: np.ndarray
    positions_m: np.ndarray
    speeds_mps: np.ndarray
    entry_s: np.ndarray
    reached_s: np.ndarray
    pass_s: np.ndarray
    velocities_mps: np.ndarray

    def rest_s(self, point_m, tol_m: float, speed_mps: float) -> float:
        """First time [s] from which the vehicle stays within ``tol_m`` of ``point_m`` below
        ``speed_mps`` to the end of the flight (NaN = never)."""
        d = np.hypot(self.positions_m[:, 0] - point_m[0], self.positions_m[:, 1] - point_m[1])
        bad = np.flatnonzero((d > tol_m) | (self.speeds_mps > speed_mps))
        if bad.size == 0:
            return float(self.times_s[0])
        if bad[-1] + 1 >= len(self.times_s):
            return math.nan
        return float(self.times_s[bad[-1] + 1])

    def at(self, t_s) -> np.ndarray:
        """Positions (len(t), 2) [m] at times ``t_s``: cubic Hermite between the steps (from
        positions and velocities; exact to O(jerk step^3)), held outside the flight."""
        T = self.times_s
        t = np.clip(np.asarray(t_s, dtype=float).reshape(-1), T[0], T[-1])
        i = np.clip(np.searchsorted(T, t, side="right") - 1, 0, len(T) - 2)
        h = T[i + 1] - T[i]
        s = ((t - T[i]) / h)[:, None]
        p0, p1 = self.positions_m[i], self.positions_m[i + 1]
        m0, m1 = self.velocities_mps[i] * h[:, None], self.velocities_mps[i + 1] * h[:, None]
        return ((2 * s**3 - 3 * s**2 + 1) * p0 + (s**3 - 2 * s**2 + s) * m0
                + (-2 * s**3 + 3 * s**2) * p1 + (s**3 - s**2) * m1)


def fly(wps: list[MissionWaypoint], params: Px4Params, *, until_s: float | None = None,
        land_after: bool = True, step_s: float = STEP_S,
        initial_velocity_mps: tuple[float, float] | None = None) -> ModelFlight:
    """Fly the waypoints from the moment the first is reached (at rest on it, or moving at
    ``initial_velocity_mps`` (east, north)) until the last is reached and the vehicle stops
    there (or ``until_s``). ``land_after``: NAV_LAND at the last waypoint's position follows
    (the last waypoint is a stop).

    Moving at the start: a mission uploaded in flight (a re-planned rest). PX4 keeps flying
    the same FlightTaskAuto through a mission update: only ``activate`` (a mode switch) resets
    its PositionSmoothing, to the last set-point's velocity; a new triplet does not, so the
    smoothing goes on from the vehicle's velocity (acceleration unknown here: 0), and the
    speed frozen while turning is the speed it had."""
    p = params
    n = len(wps)
    P = [(w.east_m, w.north_m) for w in wps]
    v0e, v0n = (0.0, 0.0) if initial_velocity_mps is None else (
        float(initial_velocity_mps[0]), float(initial_velocity_mps[1]))
    ax = _Axis(P[0][0], p.MPC_JERK_AUTO, p.MPC_ACC_HOR, p.MPC_XY_VEL_MAX, v0e)
    ay = _Axis(P[0][1], p.MPC_JERK_AUTO, p.MPC_ACC_HOR, p.MPC_XY_VEL_MAX, v0n)
    cruise_cmd = -1.0                              # <= 0: MPC_XY_CRUISE
    acc, jerk, traj_p = p.MPC_ACC_HOR, p.MPC_JERK_AUTO, p.MPC_XY_TRAJ_P

    def nxt_of(k: int):
        if k + 1 < n and wps[k].hold_s <= 0.0:
            return P[k + 1]
        return P[k]                                # a stop: next = target (land at its position)

    entry = np.full(n, np.nan)
    reached = np.full(n, np.nan)
    entry[0] = reached[0] = 0.0
    # navigator state: the active set-point k (its prev/next), a pending DO item
    k = 0
    prev = P[0]
    pending_do = None                              # (speed) issued, applied next cycle
    if n > 1 and wps[1].speed_before_mps is not None:
        pending_do = wps[1].speed_before_mps
    else:
        k, prev = (1, P[0]) if n > 1 else (0, P[0])
    done = n == 1
    t_in = None if k > 0 else 0.0
    hypot = math.hypot
    # the triplet (prev, target, next) and what follows from it alone: recomputed when the
    # navigator moves on (k or done; prev and the commanded cruise change only with them)
    seg_k, seg_done = -1, False
    ft_state = None
    max_prev = v = hypot(v0e, v0n)
    vx, vy = v0e, v0n
    ts, xs, ys, vs, vxs, vys = [0.0], [ax.x], [ay.x], [v], [vx], [vy]
    t = 0.0
    nav_t = NAV_CYCLE_S
    limit = until_s if until_s is not None else 600.0
    stopped_for = 0.0
    while t < limit - 1e-9:
        t += step_s
        # ---- navigator (20 Hz)
        if t >= nav_t - 1e-9:
            nav_t += NAV_CYCLE_S
            nav_t = t if t > nav_t else nav_t      # max(nav_t + NAV_CYCLE_S, t)
            if pending_do is not None:             # applied, the DO item reached, next made current
                cruise_cmd = pending_do
                pending_do = None
                prev, k, t_in = P[k], k + 1, None
            for _ in range(n + 1):
                if done:
                    break
                tgt = P[k]
                if t_in is None:
                    if hypot(tgt[0] - ax.x, tgt[1] - ay.x) <= wps[k].radius_m:
                        t_in = t
                        entry[k] = t
                    else:
                        break
                if t - t_in < wps[k].hold_s - 1e-9:
                    break
                reached[k] = t
                if k + 1 >= n:            # NAV_LAND: to the land point from here, then down
                    done, prev = True, P[k]
                    break
                if wps[k + 1].speed_before_mps is not None:
                    pending_do = wps[k + 1].speed_before_mps
                    break
                prev, k, t_in = P[k], k + 1, None
        # ---- flight task: triplet, internal waypoints (FlightTaskAuto)
        new_seg = k != seg_k or done != seg_done
        if new_seg:
            seg_k, seg_done = k, done
            tgt, nxt = P[k], nxt_of(k) if not done else P[k]
            R = wps[k].radius_m if not (done and land_after) else p.NAV_ACC_RAD
            if done and land_after:
                nxt = tgt
            cruise = cruise_cmd if cruise_cmd > EPS else p.MPC_XY_CRUISE
            cruise = min(cruise, p.MPC_XY_VEL_MAX)
            prx, pry = prev
            tgx, tgy = tgt
            lx, ly = tgx - prx, tgy - pry
            ll = hypot(lx, ly)
            if ll > EPS:
                lux, luy = lx / ll, ly / ll
        pe, pn = ax.x, ay.x
        state = "none"
        if ll > EPS:
            along = (pe - prx) * lux + (pn - pry) * luy
            cx, cy = prx + lux * along, pry + luy * along       # the closest point on the line
            if lux * (tgx - pe) + luy * (tgy - pn) < 0.0:
                state = "target_behind"
            elif along < 0.0 and hypot(pe - prx, pn - pry) > R:
                state = "previous_infront"
            elif hypot(pe - cx, pn - cy) > R:
                state = "offtrack"
        if new_seg or state != ft_state or state == "offtrack":
            here = (pe, pn)
            if state == "target_behind":
                w_prev, w_tgt, w_next = here, tgt, nxt
            elif state == "previous_infront":
                w_prev, w_tgt, w_next = here, prev, tgt
            elif state == "offtrack":
                w_prev, w_tgt, w_next = here, (cx, cy), tgt
            else:
                w_prev, w_tgt, w_next = prev, tgt, nxt
            ft_state = state
            wtx, wty = w_tgt
            # look_ahead_speed over (vehicle, target, next), a stop at next: next's part
            # (target -> next) is fixed with the triplet, the vehicle's part per step below
            exit_speed = _start_speed(wtx, wty, w_next, w_next, 0.0, cruise, R, acc, jerk,
                                      traj_p)
            leg = _next_leg(w_tgt, w_next, R)
        # ---- PositionSmoothing: velocity set-point
        dxt, dyt = wtx - pe, wty - pn
        # _unit(dxt, dyt) and its norm: the direction to the target, the look-ahead's distance
        d_tgt_m = hypot(dxt, dyt)
        if d_tgt_m > EPS:
            utx, uty = dxt / d_tgt_m, dyt / d_tgt_m
        else:
            utx = uty = 0.0
        turning = False
        if v > 0.2 and d_tgt_m > R:            # (vx, vy, v): the velocity, recorded below
            turning = (vx / v) * utx + (vy / v) * uty < 0.98
        speed = _start_speed_at(d_tgt_m, utx, uty, leg, exit_speed, cruise, R, acc, jerk, traj_p)
        ux, uy = utx, uty
        if turning:                                # _getL1Point (v1.14-v1.16: no overshoot guard)
            speed = min(max_prev, speed)
            qx, qy = wtx - w_prev[0], wty - w_prev[1]
            ql = hypot(qx, qy)
            if ql > EPS:
                qux, quy = qx / ql, qy / ql
                along = (pe - w_prev[0]) * qux + (pn - w_prev[1]) * quy
                cx, cy = w_prev[0] + qux * along, w_prev[1] + quy * along
                cross = hypot(cx - pe, cy - pn)
                l1 = max(R, 5.0)
                at = math.sqrt(l1 * l1 - cross * cross) if l1 > cross else 0.0
                ux, uy = _unit(cx + at * qux - pe, cy + at * quy - pn)
        else:
            max_prev = speed
        # ---- integrate along the previous plan, then re-plan (v1.14-v1.16 order)
        tx = ax.step(step_s, ux * speed)
        ty = ay.step(step_s, uy * speed)
        if tx >= ty:                               # the other axis timed to the longer
            if tx > EPS and ty < tx:
                ay.plan_total(tx)
        elif ty > EPS and tx < ty:
            ax.plan_total(ty)
        ts.append(t)
        xs.append(ax.x)
        ys.append(ay.x)
        vx, vy = ax.v, ay.v
        v = hypot(vx, vy)
        vs.append(v)
        vxs.append(vx)
        vys.append(vy)
        if done and until_s is None:
            stopped_for = stopped_for + step_s if v < 1e-3 else 0.0
            if stopped_for >= 0.2:
                break
    T = np.array(ts)
    Q = np.column_stack([xs, ys])
    # closest pass of each waypoint while it (or the one after it) is the target
    passed = np.full(n, np.nan)
    passed[0] = 0.0
    for i in range(1, n):
        lo = reached[i - 1] if np.isfinite(reached[i - 1]) else 0.0
        hi = reached[i + 1] if i + 1 < n and np.isfinite(reached[i + 1]) else T[-1]
        # the steps with lo - 1e-9 <= T <= hi + 1e-9: a run of them (T increases)
        a = int(np.searchsorted(T, lo - 1e-9, side="left"))
        b = int(np.searchsorted(T, hi + 1e-9, side="right"))
        if b > a:
            d = np.hypot(Q[a:b, 0] - P[i][0], Q[a:b, 1] - P[i][1])
            passed[i] = T[a + int(np.argmin(d))]
    return ModelFlight(T, Q, np.array(vs), entry, reached, passed,
                       np.column_stack([vxs, vys]))
