"""Mission compiler for dynamics-aware plans: items a PX4 multicopter flies on schedule (issue 14).

A plan with ``[uav] max_accel_mps2`` is flyable (its smooth realisation s(t),
:func:`dynamics.smooth_positions`, meets the speed and acceleration limits), but one waypoint per
slot is not how PX4 flies it: PX4's 3-point look-ahead assumes a stop at the next waypoint, so
a short leg caps the speed through the waypoint before it (30 m: 9.7 m/s at the defaults).
This module turns the plan into a mission PX4 flies on the plan's clock:

1. **Path.** s(t) sampled every :data:`PATH_STEP_S` on the schedule clock (0 = the motion
   leaves q[0]; for a beam schedule, plan time + plan_slot_s / 2).
2. **Stops.** Where the plan's speed falls below :data:`STOP_SPEED_MPS` (its start, its end and
   the pauses of a hover point) the mission has a *stop* waypoint; PX4 brakes to it.
3. **Straight runs merged.** Between stops the path is simplified (Douglas-Peucker) to the
   fewest vertices within a tolerance of it: long legs, so the look-ahead cap (the braking law
   to the next waypoint) does not limit the speed. Each tolerance of :data:`STRAIGHT_TOLS_M`
   is compiled and predicted (steps 4-5); the mission is the one with the highest predicted
   delivered rate among those keeping the sensing margin >= :data:`MARGIN_GOAL_DB` (else the
   highest overall).
4. **Acceptance radii.** At a pass-through vertex with interior angle alpha flown at v, PX4's
   corner law sqrt(MPC_XY_TRAJ_P MPC_ACC_HOR R tan(alpha/2)) >= v needs
   R >= v^2 / (P a tan(alpha/2)). A vertex accepted R early is still in front of the vehicle,
   which then flies to it first with the *next* waypoint's radius in the corner law
   (FlightTaskAuto "previous_infront"), so R_k covers the need of vertex k and of vertex k - 1
   (x :data:`RADIUS_MARGIN`), within [:data:`MIN_RADIUS_M`, :data:`RADIUS_LEG_FRACTION` x the
   shorter adjacent leg] (a next waypoint closer than R forces a stop). The first stop gets
   :data:`STOP_RADIUS_M`.
5. **Speeds and holds from PX4's mission mode.** :func:`simulate` flies the items in
   :mod:`px4_model` (2-D: navigator at 20 Hz, acceptance within R, holds counted from radius
   entry, DO_CHANGE_SPEED one cycle late, FlightTaskAuto's triplet, PositionSmoothing's
   look-ahead, L1 point and speed freeze while turning, per-axis jerk-limited smoothing). The
   cruise speed of each leg (its DO_CHANGE_SPEED) is iterated until the predicted passes match
   the plan's, and the hold of each stop ends at the plan's departure time (a late arrival is
   absorbed by a shorter hold; a stop keeps :data:`MIN_HOLD_S` so that PX4 stops there).
6. **Parameters** the items assume (:func:`required_params`): MPC_XY_VEL_MAX >= the fastest
   leg, MPC_ACC_HOR = max_accel_mps2 / sqrt(2) (PX4 limits each axis to it, so the flown norm
   stays within max_accel_mps2; the optimiser plans below it, :func:`vehicle.plan_accel_mps2`),
   MPC_JERK_AUTO (of :data:`JERKS`: first a flight at rest at the end by T, then the default 4
   unless a higher one's predicted flight is clearly better) and MPC_XY_TRAJ_P as modelled. Values
   outside PX4's ranges are refused (:class:`~isac_mission.errors.ScenarioError`, exit 2).
   They are written to ``mission.params`` (QGroundControl's parameter file format) and set and
   read back by ``isac-mission upload`` (:mod:`params`).

The prediction (:class:`Prediction`) is the plan's beams along the predicted flight
(:func:`analysis.delivered.along_path`). ``isac-mission plan`` then saves the plan *as PX4 flies
it* (:func:`prepare`, :func:`fly_as_planned`): the beam schedule solved along the predicted
flight (from the optimiser's slot beams; the schedule along the optimiser's own path only if
tied candidates need it for their ranking), and reports what that keeps of the optimiser's
slot average.
Kinematic plans (no ``max_accel_mps2``) and hover plans keep the one-waypoint-per-slot mapping
of :mod:`mission`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..model import dynamics, vehicle
from . import px4_model
from .mission import (MAV, SPEED_RTOL, SPEED_TYPE_GROUND, Home, Mission, MissionItem, _geodetic,
                      e7_to_deg, write_plan, write_waypoints)

#: PX4's ranges (@min/@max of the parameter definitions, v1.14-v1.16) of what we set.
PX4_RANGES = {
    "MPC_XY_VEL_MAX": (0.0, 20.0),
    "MPC_ACC_HOR": (2.0, 15.0),
    "MPC_JERK_AUTO": (1.0, 80.0),
    "MPC_XY_TRAJ_P": (0.1, 1.0),
}
#: PX4 defaults the compiler models (and sets, so that the vehicle flies as modelled).
PX4_JERK_AUTO = 4.0
PX4_XY_TRAJ_P = 0.5
#: Sample step of the plan's path and of the timing model [s].
PATH_STEP_S = 0.02
#: The plan stops where its speed is below this [m/s]: a stop waypoint at the slowest
#: point of each such run (PX4 brakes to it and re-accelerates, as the plan does; passing it
#: instead would need a corner radius the legs do not allow).
STOP_SPEED_MPS = 0.3
#: Tolerances [m] tried for merging straight runs (largest distance of a leg from the plan's
#: path): fewer, longer legs fly faster through PX4's look-ahead but further from the path; the
#: compiler keeps the one whose predicted flight delivers most (sensing margin >= -1 dB first).
STRAIGHT_TOLS_M = (1.0, 2.0, 5.0, 12.0)
#: MPC_JERK_AUTO values tried [m/s^3] (PX4 default 4, range 1-80): PX4's braking law starts
#: 2 a v / j earlier than an ideal profile (30 m at 20 m/s with the default), which a plan at
#: its speed limit cannot make up; a higher jerk is a (documented) tuning change set by upload.
JERKS = (4.0, 10.0, 20.0, 40.0)
#: Sensing margin [dB] a candidate must keep to be preferred.
MARGIN_GOAL_DB = -1.0
#: Acceptance radii [m]: at least PX4's multicopter NAV_ACC_RAD, 2 m. R is also
#: FlightTaskAuto's off-track threshold (a vehicle more than R off the leg flies to the closest
#: point on it first, braking), so a small R makes a leg's timing hang on centimetres.
MIN_RADIUS_M = 2.0
STOP_RADIUS_M = 2.0
RADIUS_LEG_FRACTION = 0.4
RADIUS_MARGIN = 1.2
#: Shortest hold [s] of a stop waypoint (param1 > 0 makes PX4 stop there); a stop's hold also
#: lasts until the predicted speed is below REST_SPEED_MPS (rest-to-rest legs fly predictably).
MIN_HOLD_S = 0.05
REST_SPEED_MPS = 0.05
#: The timing fit stops when every leg's predicted time is within this of the plan's (or a
#: leg at the speed cap is early/late by what the cap allows).
FIT_RTOL = 0.005
#: Cruise-speed iterations of the timing fit.
FIT_ITERATIONS = 12
#: Lowest commanded cruise [m/s] (DO_CHANGE_SPEED param2 must be > 0).
MIN_CRUISE_MPS = 0.5
#: The end of the plan: the predicted flight must be at rest (within END_TOL_M of the end point,
#: slower than END_SPEED_MPS, from then on) by the plan's end time T; the timing fit aims the last
#: leg at T - END_LEAD_S (PX4's braking law approaches the last waypoint exponentially, time
#: constant 2 MPC_ACC_HOR / MPC_JERK_AUTO, so "arrived" means "within END_TOL_M").
END_TOL_M = 0.05
END_SPEED_MPS = 0.05
END_LEAD_S = 0.1
#: A candidate mission that rests this long before T is preferred to one that rests just by T
#: (PX4's 20 Hz navigator and a real vehicle's lag are not modelled to the centisecond).
END_SLACK_S = 0.05


@dataclasses.dataclass
class Waypoint:
    """One waypoint of the compiled mission (local metres, schedule clock)."""

    east_m: float
    north_m: float
    plan_time_s: float      # when the plan passes here
    stop: bool              # the plan is at rest here (PX4 must stop: hold > 0 or last)
    radius_m: float
    cruise_mps: float       # cruise of the leg arriving here (unused for the first)
    hold_s: float = 0.0
    depart_s: float = 0.0   # plan departure (stops)


def _rests(end_rest_s: float, end_s: float) -> tuple[bool, bool]:
    """(at rest at the end point :data:`END_SLACK_S` before the plan's end time ``end_s``, at
    rest there by ``end_s``), the flight being at rest there from ``end_rest_s`` [s]."""
    return (bool(end_rest_s <= end_s - END_SLACK_S + 1e-9), bool(end_rest_s <= end_s + 1e-9))


@dataclasses.dataclass(frozen=True, eq=False)
class Prediction:
    """What the compiled mission is predicted to deliver against the plan."""

    planned: float             # the plan's reported average (bps/Hz)
    delivered: float           # plan's beams along the predicted flight
    worst_margin_db: float
    max_slot_error_m: float    # predicted position error at the schedule instants
    flight: px4_model.ModelFlight
    end_rest_s: float = math.nan   # at rest at the end point from then on (flight.rest_s)
    end_s: float = math.nan        # the plan's end time T on the same clock

    @property
    def rests_by_end(self) -> bool:
        """At rest at the end point by the plan's end time (the saved plan ends at rest)."""
        return _rests(self.end_rest_s, self.end_s)[1]

    @property
    def rests_with_slack(self) -> bool:
        """At rest at the end point :data:`END_SLACK_S` before the plan's end time."""
        return _rests(self.end_rest_s, self.end_s)[0]

    @property
    def ratio(self) -> float:
        return self.delivered / self.planned


@dataclasses.dataclass(frozen=True, eq=False)
class Compiled:
    """A compiled mission. ``prediction`` is None only inside :func:`prepare` (a candidate
    chosen by its flight alone, predicted once its beams are solved along ``flight``)."""

    mission: Mission
    params: dict
    waypoints: list
    prediction: Prediction | None
    tolerance_m: float
    flight: px4_model.ModelFlight | None = None

    def __post_init__(self) -> None:
        if self.flight is None and self.prediction is not None:
            object.__setattr__(self, "flight", self.prediction.flight)


# --------------------------------------------------------------------------- PX4 laws
braking_speed = px4_model.braking_speed
corner_speed = px4_model.corner_speed


def _interior(prev: np.ndarray, here: np.ndarray, nxt: np.ndarray) -> float:
    a, b = prev - here, nxt - here
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-9 or nb < 1e-9:
        return math.pi
    return float(math.acos(np.clip(a @ b / (na * nb), -1.0, 1.0)))


# --------------------------------------------------------------------------- path
def plan_path(sol: Any) -> tuple[np.ndarray, np.ndarray]:
    """The plan's flyable path s(t): times on the schedule clock (0 = leaves q[0]) and (L, 2)."""
    d = sol.diagnostics
    if "plan_q" in d:
        pq, dt = np.asarray(d["plan_q"], dtype=float), float(d["plan_slot_s"])
    else:
        pq, dt = np.asarray(sol.q, dtype=float), float(sol.slot_s)
    N = pq.shape[0]
    steps = int(math.ceil(N * dt / PATH_STEP_S))
    t_plan = -0.5 * dt + np.linspace(0.0, N * dt, steps + 1)
    q = dynamics.smooth_positions(pq, dt, t_plan)
    q[0], q[-1] = pq[0], pq[-1]
    return t_plan + 0.5 * dt, q


def _douglas_peucker(q: np.ndarray, tol: float) -> list[int]:
    """Indices of the simplified polyline of ``q`` (first and last kept), max deviation <= tol."""
    keep = {0, len(q) - 1}
    stack = [(0, len(q) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        a, b = q[i], q[j]
        ab = b - a
        L = float(np.linalg.norm(ab))
        pts = q[i + 1:j] - a
        if L < 1e-9:
            dist = np.linalg.norm(pts, axis=1)
        else:
            dist = np.abs(pts[:, 0] * ab[1] - pts[:, 1] * ab[0]) / L
        k = int(np.argmax(dist))
        if dist[k] > tol:
            m = i + 1 + k
            keep.add(m)
            stack += [(i, m), (m, j)]
    return sorted(keep)


def waypoints_from_path(t: np.ndarray, q: np.ndarray, accel: float, *,
                        tol_m: float) -> list[Waypoint]:
    """Stops, merged straight runs and acceptance radii (module docstring, steps 2-4)."""
    v = np.linalg.norm(np.gradient(q, t, axis=0), axis=1)
    slow = v < STOP_SPEED_MPS
    stops: list[tuple[int, int]] = []       # (first, last) index of each slow run
    i = 0
    while i < len(t):
        if slow[i]:
            j = i
            while j + 1 < len(t) and slow[j + 1]:
                j += 1
            stops.append((i, j))
            i = j + 1
        else:
            i += 1
    if not stops or stops[0][0] != 0:
        stops.insert(0, (0, 0))
    if stops[-1][1] != len(t) - 1:
        stops.append((len(t) - 1, len(t) - 1))
    last = len(t) - 1
    centres = []
    for k, (a0, a1) in enumerate(stops):
        c = 0 if k == 0 else last if k == len(stops) - 1 else a0 + int(np.argmin(v[a0:a1 + 1]))
        if 0 < k < len(stops) - 1:      # a pause or a near-stop turn: passed at t[c]
            centres.append((c, float(t[c]), float(t[c])))
        else:
            centres.append((c, float(t[a0]) if k else 0.0, float(t[a1]) if k else 0.0))
    idx: list[int] = []
    stop_at: dict[int, tuple[float, float]] = {}
    for (c0, arr, dep), (c1, _, _) in zip(centres[:-1], centres[1:]):
        stop_at[c0] = (arr, dep)
        run = _douglas_peucker(q[c0:c1 + 1], tol_m)
        idx += [c0 + r for r in run[:-1]]
    idx.append(last)
    stop_at[last] = (centres[-1][1], float(t[last]))
    wps: list[Waypoint] = []
    for k, n in enumerate(idx):
        stop = n in stop_at
        arr, dep = stop_at.get(n, (float(t[n]), float(t[n])))
        wps.append(Waypoint(float(q[n, 0]), float(q[n, 1]), arr, stop, STOP_RADIUS_M, 0.0,
                            depart_s=dep))
    P = np.array([[w.east_m, w.north_m] for w in wps])
    for k in range(1, len(wps)):
        seg = slice(idx[k - 1], idx[k] + 1)
        wps[k].cruise_mps = max(float(v[seg].max()), MIN_CRUISE_MPS)
    need = np.zeros(len(wps))
    for k in range(1, len(wps) - 1):
        if wps[k].stop:
            continue
        alpha = _interior(P[k - 1], P[k], P[k + 1])
        tan_half = math.tan(min(alpha, math.pi - 1e-4) / 2.0)
        need[k] = RADIUS_MARGIN * float(v[idx[k]]) ** 2 / (PX4_XY_TRAJ_P * accel * tan_half)
    for k in range(1, len(wps)):
        legs = [np.linalg.norm(P[k] - P[k - 1])]
        if k + 1 < len(wps):
            legs.append(np.linalg.norm(P[k + 1] - P[k]))
        # R_k also sets the corner speed at k - 1 when k - 1 is accepted early (previous_infront)
        wps[k].radius_m = float(np.clip(max(need[k], need[k - 1]), MIN_RADIUS_M,
                                        max(MIN_RADIUS_M, RADIUS_LEG_FRACTION * min(legs))))
    return wps


# --------------------------------------------------------------------------- timing model
def model_waypoints(wps: list[Waypoint]) -> list[px4_model.MissionWaypoint]:
    """The items of :func:`_items` as :mod:`px4_model` flies them (the same rounding)."""
    out = []
    for k, (w, change) in enumerate(zip(wps, _speed_items(wps))):
        hold = _hold_param(w) if k else 0.0
        out.append(px4_model.MissionWaypoint(w.east_m, w.north_m, round(w.radius_m, 2), hold,
                                             round(w.cruise_mps, 3) if change else None))
    return out


def _hold_param(w: Waypoint) -> float:
    """param1 of a waypoint after the first: its hold; a stop keeps at least :data:`MIN_HOLD_S`
    so that PX4 stops there (a zero hold would make it a pass-through waypoint). The first is
    flown at rest (the take-off point) with no hold: its MISSION_ITEM_REACHED starts the plan
    clock."""
    return round(max(w.hold_s, MIN_HOLD_S), 2) if w.stop else 0.0


def simulate(wps: list[Waypoint], *, accel: float, jerk: float = PX4_JERK_AUTO,
             traj_p: float = PX4_XY_TRAJ_P, vel_max: float = 20.0,
             until_s: float | None = None,
             initial_velocity_mps=None) -> px4_model.ModelFlight:
    """Fly the items of ``wps`` in :mod:`px4_model` (time 0 = the first waypoint reached: the
    recorder's plan clock, the MISSION_ITEM_REACHED of the waypoint at q[0]; at rest there, or
    moving at ``initial_velocity_mps`` for a rest uploaded in flight)."""
    params = px4_model.Px4Params(MPC_ACC_HOR=accel, MPC_JERK_AUTO=jerk, MPC_XY_TRAJ_P=traj_p,
                                 MPC_XY_VEL_MAX=vel_max)
    return px4_model.fly(model_waypoints(wps), params, until_s=until_s,
                         initial_velocity_mps=initial_velocity_mps)


def _speed_items(wps: list[Waypoint]) -> list[bool]:
    out = [False]
    speed = None
    for w in wps[1:]:
        change = speed is None or abs(w.cruise_mps - speed) > SPEED_RTOL * max(speed, w.cruise_mps)
        out.append(change)
        if change:
            speed = w.cruise_mps
    return out


def fit_timing(wps: list[Waypoint], *, accel: float, vel_max: float,
               jerk: float = PX4_JERK_AUTO, iterations: int = FIT_ITERATIONS,
               until_s: float | None = None,
               initial_velocity_mps=None) -> px4_model.ModelFlight:
    """Cruise speeds and holds so that the predicted passes match the plan (in place): each
    leg's cruise is scaled by (flown / planned leg time)^0.8, both counted from the plan's
    departure of the waypoint before (so a lag is made up where the cruise allows), each stop's
    hold ends at the plan's departure (counted from the predicted radius entry). The last leg is
    aimed at rest at the end (:meth:`px4_model.ModelFlight.rest_s`) by the plan's end time less
    :data:`END_LEAD_S` (its closest pass is the end of PX4's exponential approach, not an
    arrival time), with exponent 1.5."""
    last = len(wps) - 1
    end = (wps[-1].east_m, wps[-1].north_m)
    for _ in range(iterations):
        flight = simulate(wps, accel=accel, jerk=jerk, vel_max=vel_max, until_s=until_s,
                          initial_velocity_mps=initial_velocity_mps)
        worst = 0.0
        for k in range(1, len(wps)):
            w, p = wps[k], wps[k - 1]
            planned = w.plan_time_s - p.depart_s
            # against the plan's departure, not the flown one: a lag of the legs before is
            # made up where the cruise allows (the end must be reached by T)
            got = flight.pass_s[k] - p.depart_s
            gain = 0.8
            if k == last:
                # the braking law makes this leg's time depend weakly on the cruise: a bigger step
                planned = w.depart_s - END_LEAD_S - p.depart_s
                got = flight.rest_s(end, END_TOL_M, END_SPEED_MPS) - p.depart_s
                gain = 1.5
            if np.isfinite(got) and planned > 0 and got > 0:
                if not (w.cruise_mps >= vel_max - 1e-9 and got > planned):  # late at the cap
                    worst = max(worst, abs(got / planned - 1.0))
                w.cruise_mps = float(np.clip(w.cruise_mps * (got / planned) ** gain,
                                             MIN_CRUISE_MPS, vel_max))
        for k, w in enumerate(wps):
            if w.stop and k > 0 and np.isfinite(flight.entry_s[k]):
                # at least until the vehicle is at rest: the next leg then starts from rest
                # and is flown straight (a departure while still moving curves the leg, and
                # more than R off it FlightTaskAuto goes "offtrack" to the line and brakes)
                after = flight.times_s >= flight.entry_s[k]
                slow = np.flatnonzero(after & (flight.speeds_mps < REST_SPEED_MPS))
                rest = float(flight.times_s[slow[0]]) if slow.size else w.depart_s
                w.hold_s = float(max(w.depart_s, rest) - flight.entry_s[k])
        if worst <= FIT_RTOL:
            break
    return simulate(wps, accel=accel, jerk=jerk, vel_max=vel_max, until_s=until_s,
                    initial_velocity_mps=initial_velocity_mps)


# --------------------------------------------------------------------------- parameters
def required_params(sol: Any, wps: list[Waypoint], jerk: float = PX4_JERK_AUTO) -> dict:
    """The onboard parameters the compiled mission assumes; refuses values outside PX4's range.
    MPC_ACC_HOR = max_accel_mps2 / sqrt(2): PX4 limits each axis to it, so the flown
    acceleration norm stays <= max_accel_mps2 (:data:`vehicle.PX4_AXIS_FACTOR`)."""
    check_scenario(sol)
    A = vehicle.px4_acc_hor_mps2(sol.max_accel_mps2)
    top = max(w.cruise_mps for w in wps[1:]) if len(wps) > 1 else MIN_CRUISE_MPS
    vel = math.ceil(top * 100.0) / 100.0
    lo, hi = PX4_RANGES["MPC_XY_VEL_MAX"]
    if vel > hi:
        raise ScenarioError(f"uav.max_speed_mps: the mission needs a cruise of {top:.2f} m/s, more "
                            f"than PX4's MPC_XY_VEL_MAX maximum {hi:g} m/s; set max_speed_mps <= {hi:g}")
    return {"MPC_XY_VEL_MAX": vel, "MPC_ACC_HOR": A, "MPC_JERK_AUTO": float(jerk),
            "MPC_XY_TRAJ_P": PX4_XY_TRAJ_P}


def hover_params(sol: Any) -> dict:
    """Parameters of a hover plan with ``max_accel_mps2``: its transits (take-off point -> hover
    point -> end, each leg flown rest to rest by PX4's stop waypoints) must not accelerate harder
    than the plan assumes (MPC_ACC_HOR = max_accel_mps2 / sqrt(2) per axis: the norm stays within
    max_accel_mps2), and cruise at most at the plan's speed limit."""
    check_scenario(sol)
    vel = min(float(sol.max_speed_mps), PX4_RANGES["MPC_XY_VEL_MAX"][1])
    return {"MPC_XY_VEL_MAX": vel, "MPC_ACC_HOR": vehicle.px4_acc_hor_mps2(sol.max_accel_mps2)}


def check_scenario(sc: Any) -> None:
    """Before planning: a dynamics-aware scenario PX4 cannot be set to fly (exit 2, one line)."""
    if getattr(sc, "max_accel_mps2", None) is None:
        return
    lo, hi = PX4_RANGES["MPC_ACC_HOR"]
    acc = vehicle.px4_acc_hor_mps2(sc.max_accel_mps2)
    if not lo <= acc <= hi:
        f = 1.0 / vehicle.PX4_AXIS_FACTOR
        raise ScenarioError(f"uav.max_accel_mps2: {sc.max_accel_mps2:g} m/s^2 needs PX4's per-axis "
                            f"MPC_ACC_HOR = max_accel_mps2 / sqrt(2) = {acc:.3g} m/s^2, outside its "
                            f"range [{lo:g}, {hi:g}]; use {lo * f:.3g} to {hi * f:.3g} m/s^2")
    if sc.max_speed_mps > PX4_RANGES["MPC_XY_VEL_MAX"][1]:
        raise ScenarioError(f"uav.max_speed_mps: {sc.max_speed_mps:g} m/s is more than PX4's "
                            f"MPC_XY_VEL_MAX maximum {PX4_RANGES['MPC_XY_VEL_MAX'][1]:g} m/s")


PARAM_FILE_HEADER = ("# Onboard parameters the mission assumes (isac-mission); QGroundControl format\n"
                     "# Vehicle-Id\tComponent-Id\tName\tValue\tType\n")


def params_text(params: dict, system: int = 1, component: int = 1) -> str:
    """QGroundControl ``.params`` text (type 9 = MAV_PARAM_TYPE_REAL32)."""
    lines = [f"{system}\t{component}\t{name}\t{value:.9g}\t{MAV.MAV_PARAM_TYPE_REAL32}"
             for name, value in params.items()]
    return PARAM_FILE_HEADER + "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- compile
def is_dynamics_aware(sol: Any) -> bool:
    return sol.mode == "mobile" and getattr(sol, "max_accel_mps2", None) is not None


def _fit_candidate(choice: tuple, sol: Any, end: str) -> tuple:
    """One candidate's items and predicted flight, not yet judged against the beams."""
    tol, jerk = choice
    return _fit(sol, float(tol), end=end, jerk=float(jerk))


def compile_mission(sol: Any, *, end: str = "land",
                    tolerances_m: tuple = STRAIGHT_TOLS_M, jerks: tuple = JERKS,
                    workers: int | None = 1, judge=None) -> Compiled:
    """The mission, its parameters and the predicted flight of a dynamics-aware plan: the best
    tolerance of ``tolerances_m`` and jerk of ``jerks`` (module docstring, step 3), the
    candidates compiled across ``workers`` processes (None: all cores; the same result). A
    plan that is already the predicted flight (:func:`fly_as_planned`) is compiled with its own
    choice.

    The choice is lexicographic: at rest at the end :data:`END_SLACK_S` before T, at rest by T
    (both from the flight alone), the margin goal, then the delivered rate (the default jerk
    unless another is clearly better). The beams are evaluated along a candidate's flight
    (:func:`predict`, most of a candidate's cost) only where the flight alone does not already
    rank it below another: the choice is the one of judging every candidate.

    ``judge``: a callable returning the Solution whose beams judge the candidates (default
    ``sol``'s own), called only when more than one candidate is left after the flight's own
    rank; when one is left, its ``prediction`` is None (the caller predicts it, :func:`prepare`)."""
    from ..parallel import pmap

    if not is_dynamics_aware(sol):
        raise ValueError("compile_mission needs a mobile plan with max_accel_mps2")
    check_scenario(sol)
    d = sol.diagnostics
    if d.get("flown_as") == FLOWN_AS:
        return compile_with(sol, float(d["mission_tolerance_m"]), end=end,
                            jerk=float(d["mission_params"]["MPC_JERK_AUTO"]))
    choices = [(tol, jerk) for jerk in jerks for tol in tolerances_m]
    fits = pmap(functools.partial(_fit_candidate, sol=sol, end=end), choices,
                workers=workers, description="PX4 mission candidates")
    end_m = np.asarray(sol.end_m, dtype=float)
    end_s = float((sol.N - 1) * sol.slot_s)
    # at rest at the end by T first (the saved plan must end at rest): the flight's own rank
    rests = [_rests(flight.rest_s(end_m, END_TOL_M, END_SPEED_MPS), end_s)
             for _, _, _, flight, _ in fits]
    top = max(rests)
    judged = [i for i, r in enumerate(rests) if r == top]
    if judge is not None and len(judged) == 1:
        wps, params, mission, flight, tol = fits[judged[0]]
        return Compiled(mission, params, wps, None, tol, flight=flight)
    preds = pmap(functools.partial(predict, sol if judge is None else judge()),
                 [fits[i][3] for i in judged],
                 workers=workers, description="PX4 mission candidates' beams")
    best = None
    for i, p in zip(judged, preds):
        jerk = choices[i][1]
        # then the margin, then the default jerk unless another is clearly better (0.5 % of
        # the rate)
        key = (p.rests_with_slack, p.rests_by_end, p.worst_margin_db >= MARGIN_GOAL_DB,
               p.delivered * (1.005 if jerk == PX4_JERK_AUTO else 1.0))
        if best is None or key > best[0]:
            wps, params, mission, _, tol = fits[i]
            best = (key, Compiled(mission, params, wps, p, tol))
    return best[1]


def compile_path(sol: Any, t: np.ndarray, q: np.ndarray, tol_m: float, *, end: str = "land",
                 jerk: float = PX4_JERK_AUTO, vel_max: float | None = None,
                 acc_hor: float | None = None,
                 initial_velocity_mps=None) -> tuple[Mission, list[Waypoint], px4_model.ModelFlight]:
    """(mission, waypoints, modelled PX4 flight) of the flyable path (``t`` [s], ``q`` (L, 2)
    [m]) of ``sol`` (steps 2-5): the plan's path (:func:`compile_with`) or a re-planned rest's
    from the vehicle's state (flight.replan_mission). ``acc_hor``: PX4's MPC_ACC_HOR (default
    max_accel_mps2 / sqrt 2, as :func:`required_params` sets it); ``vel_max``: MPC_XY_VEL_MAX
    (default the plan's speed limit within PX4's range); ``initial_velocity_mps``: the
    vehicle's (east, north) velocity at the path's start (a rest uploaded in flight; None: at
    rest, as a plan from its take-off point)."""
    A = vehicle.px4_acc_hor_mps2(sol.max_accel_mps2) if acc_hor is None else float(acc_hor)
    wps = waypoints_from_path(t, q, A, tol_m=tol_m)
    if vel_max is None:
        vel_max = min(PX4_RANGES["MPC_XY_VEL_MAX"][1], max(float(sol.max_speed_mps), 1.0))
    flight = fit_timing(wps, accel=A, vel_max=float(vel_max), jerk=jerk,
                        initial_velocity_mps=initial_velocity_mps)
    return _items(sol, wps, end), wps, flight


def _fit(sol: Any, tol_m: float, *, end: str = "land", jerk: float = PX4_JERK_AUTO) -> tuple:
    """(waypoints, parameters, mission, predicted flight, tolerance) for one merge tolerance."""
    t, q = plan_path(sol)
    mission, wps, flight = compile_path(sol, t, q, tol_m, end=end, jerk=jerk)
    params = required_params(sol, wps, jerk)
    return wps, params, mission, flight, tol_m


def compile_with(sol: Any, tol_m: float, *, end: str = "land", jerk: float = PX4_JERK_AUTO) -> Compiled:
    """Compile with one merge tolerance ``tol_m`` [m] and predict the flight."""
    wps, params, mission, flight, tol = _fit(sol, tol_m, end=end, jerk=jerk)
    return Compiled(mission, params, wps, predict(sol, flight), tol)


def predict(sol: Any, flight: px4_model.ModelFlight) -> Prediction:
    """``sol``'s beams along ``flight`` against its reported average."""
    from ..analysis.delivered import along_path

    d = along_path(sol, flight.times_s, flight.positions_m)
    err = float(np.linalg.norm(flight.at(np.arange(sol.N) * sol.slot_s) - sol.q, axis=1).max())
    end = np.asarray(sol.end_m, dtype=float)
    return Prediction(float(sol.avg_weighted_sum_rate), d.avg_weighted_sum_rate,
                      d.worst_margin_db, err, flight,
                      end_rest_s=flight.rest_s(end, END_TOL_M, END_SPEED_MPS),
                      end_s=float((sol.N - 1) * sol.slot_s))


def _items(sol: Any, wps: list[Waypoint], end: str) -> Mission:
    origin = [float(v) for v in np.asarray(sol.origin, dtype=float).ravel()]
    if len(origin) == 2:
        origin.append(0.0)
    H = float(sol.altitude_m)
    rel = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    nan = math.nan
    items: list[MissionItem] = []

    def add(**kw: Any) -> None:
        items.append(MissionItem(seq=len(items), **kw))

    wire = [_geodetic(origin, w.east_m, w.north_m) for w in wps]
    add(frame=rel, command=MAV.MAV_CMD_NAV_TAKEOFF, param4=nan, x=wire[0][0], y=wire[0][1], z=H)
    for k, (w, (x, y), change) in enumerate(zip(wps, wire, _speed_items(wps))):
        if change:
            add(frame=MAV.MAV_FRAME_MISSION, command=MAV.MAV_CMD_DO_CHANGE_SPEED,
                param1=float(SPEED_TYPE_GROUND), param2=round(w.cruise_mps, 3), param3=-1.0,
                param4=0.0)
        add(frame=rel, command=MAV.MAV_CMD_NAV_WAYPOINT, param1=_hold_param(w) if k else 0.0,
            param2=round(w.radius_m, 2), param3=0.0, param4=nan, x=x, y=y, z=H)
    if end == "land":
        add(frame=rel, command=MAV.MAV_CMD_NAV_LAND, param4=nan, x=wire[-1][0], y=wire[-1][1], z=0.0)
    else:
        add(frame=MAV.MAV_FRAME_MISSION, command=MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    home = Home(e7_to_deg(wire[0][0]), e7_to_deg(wire[0][1]), origin[2])
    top = max(w.cruise_mps for w in wps[1:])
    return Mission(items=tuple(items), home=home, cruise_speed_mps=round(top, 3),
                   hover_speed_mps=round(top, 3))


def report_lines(compiled: Compiled, sol: Any = None) -> list[str]:
    """What ``plan`` prints about flying the mission in PX4's mission mode; ``sol`` = the plan
    as saved (for one that is its predicted flight, the loss against the optimiser's slot
    average, or its schedule's when the flight was re-timed from a schedule)."""
    p = compiled.prediction
    n_wp = len(compiled.waypoints)
    lines = [f"mission: {n_wp} waypoints (straight runs merged within {compiled.tolerance_m:g} m), "
             f"parameters {', '.join(f'{k}={v:g}' for k, v in compiled.params.items())} "
             f"(mission.params; set and verified by `isac-mission upload`)"]
    d = {} if sol is None else sol.diagnostics
    if d.get("flown_as") == FLOWN_AS:
        opt = float(d["optimiser_avg_weighted_sum_rate"])
        kept = p.planned / opt
        # the optimiser's own average over its slots, or its beam schedule's along its path
        of = (f"{len(d['plan_q'])}-slot average" if d.get("optimiser_rate_of") == "slots"
              else "schedule")
        lines.append(f"PX4 mission mode (px4_model): the plan is its predicted flight with beams "
                     f"re-optimised along it: {p.planned:.3f} bps/Hz = {100 * kept:.1f} % of the "
                     f"optimiser's {of} {opt:.3f}; in continuous time along the flight "
                     f"{p.delivered:.3f} ({100 * p.ratio:.1f} %), worst sensing margin "
                     f"{p.worst_margin_db:+.2f} dB")
        lines.append(_end_line(p))
        if kept < 0.97:
            lines.append(f"warning: PX4's mission mode cannot fly the optimiser's trajectory on "
                         f"schedule: expected loss {100 * (1 - kept):.1f} % of its rate")
        if p.worst_margin_db < MARGIN_GOAL_DB:
            lines.append(f"warning: the sensing margin along the predicted flight falls to "
                         f"{p.worst_margin_db:+.2f} dB")
        return lines
    lines.append(f"PX4 mission mode (px4_model): predicted delivered {p.delivered:.3f} bps/Hz = "
                 f"{100 * p.ratio:.1f} % of the planned {p.planned:.3f}; worst sensing margin "
                 f"{p.worst_margin_db:+.2f} dB; slot-time position error up to {p.max_slot_error_m:.1f} m")
    lines.append(_end_line(p))
    if p.ratio < 0.97 or p.worst_margin_db < MARGIN_GOAL_DB:
        lines.append(f"warning: PX4's mission mode cannot fly this plan on schedule: expected loss "
                     f"{100 * (1 - p.ratio):.1f} % of the rate"
                     + (f", sensing margin down to {p.worst_margin_db:+.2f} dB"
                        if p.worst_margin_db < MARGIN_GOAL_DB else ""))
    return lines


def _end_line(p: Prediction) -> str:
    """The predicted arrival at rest at the end point against the plan's end time T."""
    if p.rests_by_end:
        return (f"predicted flight at rest at the end point (within {END_TOL_M:g} m) from "
                f"t = {p.end_rest_s:.2f} s, T = {p.end_s:.2f} s")
    return (f"warning: the predicted flight is not at rest at the end point by T = {p.end_s:.2f} s "
            f"(from t = {p.end_rest_s:.2f} s): the saved plan does not end at rest")


#: Beam sets per slot of the schedule along the plan's own path that ranks mission candidates
#: tied on their flight (:func:`prepare`). The ranking compares flights, whose beams are then
#: solved along the chosen one (:func:`fly_as_planned`); beams that hold over each slot's
#: interval (the segment problem over it, its sensing rows on it) rank them as the dense
#: schedule does at a fraction of its solves: paper_px4 (a variant with 3 tied candidates)
#: chose the same mission with 1 set per slot as with its 5 (25 s -> 5.7 s of judging under
#: load), and so does quick.toml (tests/test_plan_from_slots.py).
JUDGE_SUB_SLOTS = 1


def prepare(sol: Any, *, workers: int | None = None, method: str = "fast",
            sub_slots: int | None = None) -> tuple[Any, Compiled | None]:
    """Before saving a plan: a dynamics-aware one is compiled and replaced by its predicted PX4
    flight (:func:`fly_as_planned`); others are returned as they are (no compiled mission).

    ``sol`` is the optimiser's plan or its beam schedule (:func:`beams.schedule.with_schedule`).
    Given the plan, the schedule's beam sets (``sub_slots`` per slot, None = automatic, as
    with_schedule's) are solved along the predicted flight only, from the plan's beams at its
    slots (``plan=`` of :func:`fly_as_planned`): the mission is compiled from the plan's path,
    and a schedule along the plan's own path (:data:`JUDGE_SUB_SLOTS` beam sets per slot) is
    solved only if candidates tied on their flight need beams to be ranked. ``sub_slots`` = 0:
    the plan's own slots, per point."""
    if not is_dynamics_aware(sol) or sol.diagnostics.get("flown_as") == FLOWN_AS:
        return sol, None
    import time

    from ..beams import schedule

    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    if "plan_q" in sol.diagnostics or sub_slots == 0 or sol.design == "sensing-only":
        c = compile_mission(sol, workers=workers)
        t1 = time.perf_counter()
        flown = fly_as_planned(sol, c, workers=workers, method=method)
    else:
        frame = schedule.schedule_frame(sol, sub_slots, method=method)

        def judge():
            t = time.perf_counter()
            ranked = schedule.with_schedule(sol, JUDGE_SUB_SLOTS, method=method,
                                            workers=workers)
            timing["ranking_schedule_s"] = time.perf_counter() - t
            return ranked

        c = compile_mission(frame, workers=workers, judge=judge)
        t1 = time.perf_counter()
        flown = fly_as_planned(frame, c, workers=workers, method=method, plan=sol)
    timing.update(compile_s=t1 - t0 - timing.get("ranking_schedule_s", 0.0),
                  retime_s=time.perf_counter() - t1)
    flown.diagnostics["plan_timing"] = timing
    if "ranking_schedule_s" in timing:
        flown.diagnostics["schedule_s"] = timing["ranking_schedule_s"]
    # compiling ``flown`` gives the same items (its plan_q and choice): only the prediction changes
    return flown, dataclasses.replace(c, prediction=predict(flown, c.flight))


def write_mission(sol: Any, directory: str | Path, *, end: str = "land",
                  compiled: Compiled | None = None) -> tuple[list[Path], Compiled | None]:
    """Write mission.plan, mission.waypoints (and mission.params for a dynamics-aware plan);
    ``compiled`` = :func:`compile_mission` of ``sol`` if already done."""
    from ..beams.schedule import mission_solution
    from .mission import write_mission_files

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    params_path = d / "mission.params"
    if not is_dynamics_aware(sol):
        paths = list(write_mission_files(mission_solution(sol), d, end=end))
        if sol.mode == "hover" and getattr(sol, "max_accel_mps2", None) is not None:
            params_path.write_text(params_text(hover_params(sol)), encoding="utf-8")
            return paths + [params_path], None
        params_path.unlink(missing_ok=True)       # a stale file would be set by upload
        return paths, None
    c = compiled if compiled is not None and end == "land" else compile_mission(sol, end=end)
    paths = [write_plan(c.mission, d / "mission.plan"), write_waypoints(c.mission, d / "mission.waypoints")]
    params_path.write_text(params_text(c.params), encoding="utf-8")
    return paths + [params_path], c


# --------------------------------------------------------------------------- a plan PX4 flies
#: ``diagnostics["flown_as"]`` of a plan that is its predicted PX4 flight.
FLOWN_AS = "px4-mission-model"
#: Beam re-optimisation along the predicted flight: SCA iterations per beam set and their
#: stopping tolerance (relative gain; the beam schedule's, beams.schedule.SCHEDULE_RTOL: each
#: beam set starts from its neighbour's along the flight or from the optimiser's schedule at
#: the same instant, whichever was solved nearer), and the sensing rows per point's interval of
#: a per-point schedule (as the schedule: beams/schedule.SEGMENT_POINTS).
RETIME_MAX_ITER = 30
RETIME_RTOL = 1e-3
RETIME_SEGMENT_POINTS = 3
#: Largest distance [m] the predicted flight moves between two schedule points: the schedule is
#: refined by an integer factor (at most RETIME_MAX_FACTOR) to keep to it. With beams held
#: between points the continuous-time rate falls short of the points' average (interference
#: nulls are sharp): 2.5 m at paper_px4's 20 m/s loses 2.2 %, half of it about 1.2 %.
#: A schedule of beam sets (``rate_points`` L > 1, the segment problem over L points) keeps its
#: beam sets within RETIME_SET_SPACING_M instead (the schedule's own spacing, 3.5 m).
RETIME_SPACING_M = 1.25
#: Beams solved along the flight from the optimiser's slots (:func:`_beams_from_slots`): a set
#: is solved again from a neighbour's beams when they beat its own by this much (relative; the
#: SCA's own tolerance), in at most this many passes.
RETIME_IMPROVE_GAIN = 1e-3
RETIME_IMPROVE_PASSES = 8
RETIME_SET_SPACING_M = 3.5
RETIME_MAX_FACTOR = 4
#: The walks from the optimiser's slots (:func:`_retime_slot`) linearise a warm start that misses
#: the set's sensing rows as it is (segment.optimize_segment_beams(linearise_warm=True)): fewer
#: SCA steps (paper_px4: 333 -> 280). The improvement walks keep the repaired start: where a
#: walk stops decides a set's local optimum, and there it stopped one walk early (-0.09 %).
RETIME_LINEARISE_WARM = True


def _retime_step_attempts() -> tuple[dict, ...]:
    """The conic solver's settings for the SCA steps of the beam sets along the flight
    (:func:`beams.segment.optimize_segment_beams`): the first attempt of conic.SOLVER_ATTEMPTS
    solved to RETIME_SOLVER_TOL (gap and feasibility) instead of 1e-8 and without Clarabel's
    iterative refinement of each Newton step; the retries (which refine) as they are.

    Why it is safe: a step is the surrogate's maximiser, kept only if the beams' exact rate,
    recomputed from the vectors, beats the last point's, with the sensing rows recomputed and
    repaired (fast.GramProgram.repair); the SCA stops at a relative gain of RETIME_RTOL = 1e-3.
    A step solved to 1e-6 (relative) is off by ~3e-5 bps/Hz of a 32 bps/Hz objective, 1/1000 of
    that stop. Without refinement the interior-point method takes the same number of
    iterations here (it reaches ``optimal`` on every step); a solve that does not is retried
    with refinement (conic.solve_checked). Measured on paper_px4's 101 beam sets (121 segment
    solves, 407 steps, no retry): interior-point iterations per step 24.9 -> 21.4, Clarabel
    time per step -40 %, the sets' mean rate 31.98550 -> 31.98524 bps/Hz; 1e-5 lost 0.1 % there
    (rejected). Kinematic plans never come here (their floats are unchanged)."""
    from ..conic import SOLVER_ATTEMPTS

    first = dict(SOLVER_ATTEMPTS[0], tol_gap_abs=RETIME_SOLVER_TOL, tol_gap_rel=RETIME_SOLVER_TOL,
                 tol_feas=RETIME_SOLVER_TOL, iterative_refinement_enable=False)
    return (first,) + tuple(SOLVER_ATTEMPTS[1:])


#: Gap and feasibility tolerance of the conic solves of the SCA steps along the flight
#: (:func:`_retime_step_attempts`; conic.SOLVER_ATTEMPTS' first attempt has 1e-8).
RETIME_SOLVER_TOL = 1e-6


def _solve_at(q, seg, warm, sc, design: str, method: str, max_iter: int, rtol: float,
              rates=None, cache=None, linearise_warm: bool = False):
    """Beams at ``q`` warm from ``warm``: the segment problem over the positions ``rates`` (with
    sensing at ``seg``; ``cache`` a :class:`beams.segment.SensingCache` carried along the
    chain) when given, else P3 with the sensing constraint on the positions ``seg`` when
    feasible there, at ``q`` otherwise; None when Gamma is infeasible at q."""
    from ..beams.schedule import segment_scenario
    from ..beams.sca import optimize_beams
    from ..beams.segment import optimize_segment_beams
    from ..errors import InfeasibleProblem

    if rates is not None:
        try:
            return optimize_segment_beams(sc, q, rates, design=design, warm=warm,
                                          sensing_positions_m=seg, max_iter=max_iter, rtol=rtol,
                                          sensing_cache=cache,
                                          step_attempts=_retime_step_attempts(),
                                          linearise_warm=linearise_warm)
        except InfeasibleProblem:
            seg = None
    for s in ((segment_scenario(sc, q, seg),) if seg is not None else ()) + (sc,):
        try:
            return optimize_beams(s, q, method=method, design=design, warm=warm,
                                  max_iter=max_iter, rtol=rtol)
        except InfeasibleProblem:
            continue
    return None


def _solve_from(q, seg, start, fallback, sc, design: str, method: str, max_iter: int,
                rtol: float, rates=None, cache=None, linearise_warm: bool = False):
    """:func:`_solve_at` warm from ``start``, again from ``fallback`` if that fails and it is
    another start; None when both fail."""
    best = _solve_at(q, seg, start, sc, design, method, max_iter, rtol, rates, cache,
                     linearise_warm)
    if best is None and start is not fallback:
        best = _solve_at(q, seg, fallback, sc, design, method, max_iter, rtol, rates, cache,
                         linearise_warm)
    return best


def _retime_chunk(item, sc, design: str, method: str, max_iter: int, rtol: float = RETIME_RTOL):
    """Beams at a run of predicted positions (or beam sets: ``rates`` = each set's positions),
    each warm from the optimiser's schedule at the same instant (solved at ``sources``) or from
    the previous one, whichever was solved nearer: the sensing constraint on the point's (the
    set's) segment when feasible, at the point otherwise, the optimiser's beams as a last resort
    (the margin says so)."""
    from ..beams.segment import SensingCache

    points, segments, warms, sources, rates = item
    cache = SensingCache()
    out = []
    prev = prev_q = None
    for i, (q, seg, warm) in enumerate(zip(points, segments, warms)):
        start = warm
        if prev is not None and np.linalg.norm(prev_q - q) < np.linalg.norm(sources[i] - q):
            start = prev
        best = _solve_from(q, seg, start, warm, sc, design, method, max_iter, rtol,
                           None if rates is None else rates[i], cache)
        wr = (best.w, best.R) if best is not None else warm
        out.append(wr)
        prev, prev_q = wr, q
    return out


def _retime_slot(item, sc, design: str, method: str, max_iter: int, rtol: float):
    """The beam sets along the flight that fall in one optimiser slot: from the set nearest the
    slot's instant outward, the first from the plan's beams there, each next from the last (the
    plan's beams again if the last ones fail); the beams in force before as a last resort (the
    margin says so)."""
    from ..beams.schedule import walk_chains
    from ..beams.segment import SensingCache

    index, points, segments, rates, order, warm0 = item
    cache = SensingCache()

    def solve(k, warm):
        best = _solve_from(points[k], segments[k], warm, warm0, sc, design, method,
                           max_iter, rtol, None if rates is None else rates[k], cache,
                           RETIME_LINEARISE_WARM)
        return (best.w, best.R) if best is not None else warm

    return {int(index[k]): b for k, b in walk_chains(order, warm0, solve).items()}


def _set_rows(sc, design: str, point, segment, rates):
    """What a beam set is judged on: the scaled user channels at its rate positions (the set's
    points, or its point) and the steering vectors and thresholds of its sensing rows (its
    segment's positions, or its point; None without sensing)."""
    from ..beams.location import location_data
    from ..beams.schedule import segment_scenario
    from ..beams.segment import segment_channels

    pts = np.asarray(point, dtype=float).reshape(1, 2) if rates is None else rates
    g = segment_channels(sc, pts)
    if design == "comm-only" or sc.gamma <= 0:
        return g, None
    seg = np.asarray(point, dtype=float).reshape(1, 2) if segment is None else segment
    ld = location_data(segment_scenario(sc, point, seg), point)
    return g, (ld.a, ld.t)


def _set_score(rows, sc, beams) -> tuple[float, float]:
    """(average weighted sum rate over the set's rate positions [bps/Hz], smallest ratio of a
    sensing row's gain to its threshold (inf without sensing)) of physical ``beams`` (w, R)."""
    from ..beams.segment import segment_objective
    from ..model import channel

    g, sens = rows
    P = sc.max_power_w
    w, R = beams[0] / math.sqrt(P), beams[1] / P
    value = segment_objective(g, sc.alpha, w, R)
    if sens is None:
        return value, math.inf
    return value, float(np.min(channel.beampattern_gains(sens[0], w, R) / sens[1]))


def _improve_walk(item, sc, design: str, method: str, max_iter: int, rtol: float,
                  gain: float):
    """Beam sets solved again along one direction from a neighbour's beams while that gains:
    each set's solve starts from the last improved set's beams and is kept only if its rate
    beats the set's own by ``gain`` (relative) with its sensing rows still met."""
    from ..beams.segment import SensingCache

    seq, warm = item
    cache = SensingCache()
    out = []
    for b, point, segment, rates, own in seq:
        rows = _set_rows(sc, design, point, segment, rates)
        if _set_score(rows, sc, warm)[0] <= own[0] * (1.0 + gain):
            break
        r = _solve_at(point, segment, warm, sc, design, method, max_iter, rtol, rates, cache)
        if r is None:
            break
        score = _set_score(rows, sc, (r.w, r.R))
        if score[0] <= own[0] * (1.0 + gain) or score[1] < min(own[1], 1.0) - 1e-9:
            break
        out.append((b, (r.w, r.R), score))
        warm = (r.w, r.R)
    return out


def _beams_from_slots(plan: Any, points: np.ndarray, plan_times_s: np.ndarray, segments: list,
                      rates: list | None, *, design: str, method: str, max_iter: int,
                      rtol: float, workers: int | None) -> list:
    """Beams of the sets at ``points`` (plan clock ``plan_times_s``) along the flight, from the
    optimiser's beams at its slots (:func:`_retime_slot`, slots in parallel), then improved: the
    segment problem is not convex, and a chain that starts in a worse local optimum stays in it,
    so a set at which a neighbour's beams beat its own by :data:`RETIME_IMPROVE_GAIN` is solved
    again from them, and so on along that direction while it gains (:func:`_improve_walk`), for
    at most :data:`RETIME_IMPROVE_PASSES` passes. Every set keeps the best beams found for it."""
    from ..beams.schedule import slot_chains
    from ..parallel import pmap

    sc = plan.scenario
    dt = float(plan.slot_s)
    n_sets = len(points)
    items = []
    for n, idx, c in slot_chains(plan_times_s, dt, plan.N):
        items.append((idx, points[idx], [segments[i] for i in idx],
                      None if rates is None else [rates[i] for i in idx],
                      [list(range(c, idx.size)), list(range(c - 1, -1, -1))],
                      (plan.w[n], plan.Rs[n])))
    parts = pmap(functools.partial(_retime_slot, sc=sc, design=design, method=method,
                                   max_iter=max_iter, rtol=rtol), items,
                 workers=workers, description="beams along the PX4 flight")
    found = {i: wr for part in parts for i, wr in part.items()}
    beams = [found[i] for i in range(n_sets)]

    def spec(b):
        return (b, points[b], segments[b], None if rates is None else rates[b])

    rows = [_set_rows(sc, design, *spec(b)[1:]) for b in range(n_sets)]
    score = [_set_score(rows[b], sc, beams[b]) for b in range(n_sets)]
    for _ in range(RETIME_IMPROVE_PASSES):
        seeds = []
        for b in range(n_sets):
            for d in (-1, 1):
                if 0 <= b + d < n_sets and (_set_score(rows[b], sc, beams[b + d])[0]
                                            > score[b][0] * (1.0 + RETIME_IMPROVE_GAIN)):
                    seeds.append((b, d))
        # a walk from (b, d) passes b - d: a seed there in the same direction waits a pass
        seeded = set(seeds)
        starts = [(b, d) for b, d in seeds if (b + d, d) not in seeded]
        if not starts:
            break
        walks = [([(*spec(c), score[c]) for c in range(b, -1 if d > 0 else n_sets, -d)],
                  beams[b + d]) for b, d in starts]
        parts = pmap(functools.partial(_improve_walk, sc=sc, design=design, method=method,
                                       max_iter=max_iter, rtol=rtol, gain=RETIME_IMPROVE_GAIN),
                     walks, workers=workers, description="beams along the PX4 flight, improved")
        changed = False
        for part in parts:
            for b, wr, sc_b in part:
                if sc_b[0] > score[b][0]:
                    beams[b], score[b], changed = wr, sc_b, True
        if not changed:
            break
    return beams


def fly_as_planned(sol: Any, compiled: Compiled, *, workers: int | None = None,
                   method: str = "fast", max_iter: int = RETIME_MAX_ITER,
                   segment_points: int = RETIME_SEGMENT_POINTS, rtol: float = RETIME_RTOL,
                   set_spacing_m: float = RETIME_SET_SPACING_M, plan: Any = None) -> Any:
    """The plan as PX4's mission mode flies it: ``sol``'s schedule re-timed to the compiled
    mission's predicted flight (:mod:`px4_model`).

    Point i of the schedule (its own clock, i slot_s; 0 = the first waypoint reached) moves to
    the predicted position at that instant and its beams are re-optimised there (eq. 14; SCA to
    ``rtol``, warm-started from ``sol``'s beams of the same instant or from the previous beams
    along the flight, :func:`_retime_chunk`). A schedule of beam sets (``rate_points`` L > 1,
    :mod:`beams.segment`) keeps them: every group of L points gets one beam set, the segment
    problem over the group's predicted positions with the sensing constraint there and at both
    ends of its interval, as :func:`beams.schedule.dense_schedule` builds them; a per-point
    schedule gets P3 per point with the sensing constraint on the predicted positions over the
    interval in which its beams are in force (``segment_points``,
    :func:`beams.schedule.segment_scenario`). The schedule is refined by an integer factor where
    the flight moves more than :data:`RETIME_SPACING_M` per point (:data:`RETIME_SET_SPACING_M`
    per beam set). The mission (``plan_q``, the optimiser's sparse
    trajectory, from which the compiler places the waypoints) is unchanged, so compiling the
    result gives the same items. ``diagnostics`` keep what the optimiser's schedule promised
    (``optimiser_avg_weighted_sum_rate``) and the predicted flight's end (``flight_end_s``).

    ``plan``: the optimiser's plan behind ``sol`` when ``sol`` is only the schedule's frame
    (:func:`beams.schedule.schedule_frame`, its beams not solved): the beam sets are then solved
    from the plan's beams (:func:`_beams_from_slots`), and ``optimiser_avg_weighted_sum_rate`` is
    the plan's own average over its slots (``optimiser_rate_of`` = "slots")."""
    from ..beams.location import resolve_method
    from ..beams.schedule import beam_set_rows, interval_positions
    from ..parallel import default_workers, pmap
    from ..solution import Solution

    f = compiled.flight
    design = sol.design if sol.design in ("isac", "comm-only", "sensing-only") else "isac"
    L = int(sol.diagnostics.get("rate_points", 1) or 1)
    if L < 2 or design not in ("isac", "comm-only") or resolve_method(method, sol.scenario.M) != "fast":
        L = 1                  # per-point beams (the segment problem is the fast method's)
    spacing = set_spacing_m / L if L > 1 else RETIME_SPACING_M
    # denser than the optimiser's schedule where the flight moves more than spacing per point
    m = 1 if sol.N < 2 else int(min(max(math.ceil(
        float(np.max(f.speeds_mps)) * sol.slot_s / spacing - 1e-9), 1), RETIME_MAX_FACTOR))
    dt = float(sol.slot_s) / m
    n_pts = (sol.N - 1) * m + 1
    t = np.arange(n_pts) * dt
    q = f.at(t)
    near_pt = np.clip(np.rint(np.arange(n_pts) / m).astype(int), 0, sol.N - 1)

    def at(ts):                        # the predicted flight, held within the plan window
        ts = np.clip(ts, t[0], t[-1])
        return f.at(ts.reshape(-1)).reshape(*ts.shape, 2)

    if L > 1:
        # beam sets as the optimiser's schedule holds them (beams.schedule.dense_schedule)
        beam_of, rates, segments = beam_set_rows(t, q, at, L, dt, sol.gamma > 0)
        centre = np.minimum(np.arange(len(rates)) * L, n_pts - 1)
        if segments is None:
            segments = [None] * len(rates)
    else:
        beam_of = np.arange(n_pts)
        centre = beam_of
        rates = None
        segments = [None] * n_pts
        if sol.gamma > 0 and segment_points > 0:
            segments = list(interval_positions(t, at, dt, segment_points))
    extra = dict(sol.diagnostics)
    if plan is not None:
        offset = float(extra.get("plan_time_offset_s", -0.5 * plan.slot_s))
        beams = _beams_from_slots(plan, q[centre], t[centre] + offset, segments, rates,
                                  design=design, method=method, max_iter=int(max_iter),
                                  rtol=float(rtol), workers=workers)
        extra.update(optimiser_avg_weighted_sum_rate=float(plan.avg_weighted_sum_rate),
                     optimiser_rate_of="slots")
    else:
        near = near_pt[centre]
        warms = [(sol.w[i], sol.Rs[i]) for i in near]
        n_sets = len(centre)
        n_chunks = max(1, min(n_sets, 4 * (default_workers() if workers is None
                                           else max(1, workers))))
        bounds = np.linspace(0, n_sets, n_chunks + 1).astype(int)
        items = [(q[centre[a:b]], segments[a:b], warms[a:b], sol.q[near[a:b]],
                  None if rates is None else rates[a:b])
                 for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        parts = pmap(functools.partial(_retime_chunk, sc=sol.scenario, design=design,
                                       method=method, max_iter=int(max_iter), rtol=float(rtol)),
                     items, workers=workers, description="beams along the PX4 flight")
        beams = [wr for part in parts for wr in part]
        extra.setdefault("optimiser_avg_weighted_sum_rate", float(sol.avg_weighted_sum_rate))
    extra.update(flown_as=FLOWN_AS,
                 flight_end_s=float(f.times_s[-1]), mission_tolerance_m=compiled.tolerance_m,
                 mission_params=dict(compiled.params), retime_factor=m, retime_rtol=float(rtol))
    if "sub_slots" in extra:           # the schedule's points per optimiser slot
        extra["sub_slots"] = int(extra["sub_slots"]) * m
    if "rate_points" in extra:         # beam sets of L points (L = 1: every point its own)
        extra.update(rate_points=L, beam_sub_slots=extra["sub_slots"] // L)
    return Solution.build(sol.scenario, q, np.stack([beams[b][0] for b in beam_of]),
                          np.stack([beams[b][1] for b in beam_of]), design=sol.design,
                          mode=sol.mode, gamma=sol.gamma, slot_s=dt, iterations=sol.iterations,
                          history=sol.history, solve_s=sol.solve_s, feasible=sol.feasible,
                          diagnostics=extra)
