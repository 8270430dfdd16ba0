"""Vehicle dynamics of a discrete trajectory: speed and acceleration limits, rest at both ends.

The discrete model (issue 13)
-----------------------------
A trajectory is N positions q[0..N-1] [m] at the instants t_n = n * slot_s. Its velocities are

    v[n] = (q[n+1] - q[n]) / slot_s,    n = 0 .. N-2            (the paper's eq. 13 bounds them)

and *rest at both ends* means two virtual velocities v[-1] = v[N-1] = 0, so that the
acceleration limit

    ||v[n] - v[n-1]|| <= max_accel_mps2 * slot_s,    n = 0 .. N-1

covers the departure (||q[1] - q[0]|| <= A dt^2) and the arrival (||q[N-1] - q[N-2]|| <= A dt^2)
as well. In second differences: ||D2 q||_rows <= A dt^2 with D2 the (N, N) matrix of
:func:`second_difference_matrix`.

What it means in continuous time (why this is the right "rest"): let p(t) be the linear
interpolation of the q[n] (q[0] before t = 0, q[N-1] after t_{N-1}) and s(t) its moving average
over one slot, s(t) = (1/dt) int_{t-dt/2}^{t+dt/2} p. Then s' is the velocity ramped linearly
from v[n-1] to v[n] over [t_n - dt/2, t_n + dt/2], so ||s'|| <= max ||v[n]|| and
||s''|| = ||v[n] - v[n-1]|| / dt <= A: s is flyable by a vehicle with these limits. s(t) = q[0]
for t <= -dt/2 and s(t) = q[N-1] for t >= (N - 1/2) dt, i.e. the vehicle hangs at rest above the
start (the take-off climb has ended) until the plan window [-dt/2, (N - 1/2) dt] opens and is at
rest above the end (where the landing descent begins) when it closes; the window is N dt = T
long, each schedule point owns one slot of it (the beams of point n are in force while
round(t / dt) = n, see :mod:`delivered`). s passes through p at every mid-slot instant and is
within ||v[n] - v[n-1]|| dt / 8 <= A dt^2 / 8 of q[n] at t_n (:func:`smooth_positions`).

Straight-line profiles (accelerate-cruise-brake, ACB)
-----------------------------------------------------
Over m steps from rest to rest along a line, with u = A dt, the largest speed at step n is
min(V, u k_n), k_n = min(n + 1, m - n), so the longest distance is (:func:`max_distance_m`)

    D_max(m) = dt * u * floor((m + 1)^2 / 4)                 if m <= 2c   (no cruise)
             = dt * (u c (c + 1) + V (m - 2c))               if m >= 2c,  c = floor(V / u),

and the fewest steps for a distance D is its inverse (:func:`min_steps`). The continuous-time
counterpart is the classic ACB time D / V + V / A (or 2 sqrt(D / A) without cruise),
:func:`acb_time_s`; the discrete schedule of m steps flies from rest to rest in (m + 1) dt.
"""

from __future__ import annotations

import dataclasses
import math

import cvxpy as cp
import numpy as np

#: Relative slack of the checks (round-off of positions stored in files).
CHECK_RTOL = 1e-6


# ---------------------------------------------------------------------------------------------
# Measuring a trajectory
# ---------------------------------------------------------------------------------------------

def velocities(q: np.ndarray, slot_s: float) -> np.ndarray:
    """[v[-1] = 0, v[0], ..., v[N-2], v[N-1] = 0]: (N + 1, 2) [m/s] (rest at both ends)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    z = np.zeros((1, q.shape[1]))
    return np.vstack([z, np.diff(q, axis=0) / slot_s, z])


def accelerations(q: np.ndarray, slot_s: float) -> np.ndarray:
    """(v[n] - v[n-1]) / slot_s for n = 0 .. N-1, (N, 2) [m/s^2] (first and last = the rests)."""
    return np.diff(velocities(q, slot_s), axis=0) / slot_s


def second_difference_matrix(N: int) -> np.ndarray:
    """D2 (N, N) with (D2 q)[n] = dt^2 (v[n] - v[n-1]) under the virtual rests v[-1] = v[N-1] = 0."""
    D = np.zeros((N, N))
    for n in range(N):
        if n + 1 < N:
            D[n, n + 1] += 1.0
            D[n, n] -= 1.0
        if n - 1 >= 0:
            D[n, n - 1] += 1.0
            D[n, n] -= 1.0
    return D


@dataclasses.dataclass(frozen=True)
class Motion:
    """What a trajectory asks of the vehicle.

    max_speed_mps : max_n ||v[n]||
    max_accel_mps2 : max_n ||v[n] - v[n-1]|| / dt, the rests at both ends included
    start_accel_mps2, end_accel_mps2 : the departure and arrival terms ||v[0]|| / dt and
        ||v[N-2]|| / dt (the rest conditions)
    """

    max_speed_mps: float
    max_accel_mps2: float
    start_accel_mps2: float
    end_accel_mps2: float


def measure(q: np.ndarray, slot_s: float) -> Motion:
    """Speeds and accelerations used by the trajectory ``q`` (N, 2) sampled every ``slot_s``."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if q.shape[0] < 2:
        return Motion(0.0, 0.0, 0.0, 0.0)
    v = np.linalg.norm(velocities(q, slot_s), axis=1)
    a = np.linalg.norm(accelerations(q, slot_s), axis=1)
    return Motion(float(v.max()), float(a.max()), float(a[0]), float(a[-1]))


def violations(q: np.ndarray, slot_s: float, max_speed_mps: float,
               max_accel_mps2: float | None, rtol: float = CHECK_RTOL) -> list[str]:
    """The speed and acceleration limits that ``q`` breaks, one message each (empty = none).

    ``max_accel_mps2=None`` is the paper's kinematic model: speed only, no rest condition.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    out = []
    if q.shape[0] < 2:
        return out
    speed = np.linalg.norm(np.diff(q, axis=0), axis=1) / slot_s
    for n in np.flatnonzero(speed > max_speed_mps * (1 + rtol)):
        out.append(f"step {n}->{n + 1}: speed {speed[n]:.6g} m/s > max_speed_mps "
                   f"{max_speed_mps:g}")
    if max_accel_mps2 is None:
        return out
    acc = np.linalg.norm(accelerations(q, slot_s), axis=1)
    N = q.shape[0]
    for n in np.flatnonzero(acc > max_accel_mps2 * (1 + rtol)):
        where = ("departure from rest at q[0]" if n == 0 else
                 "arrival at rest at q[N-1]" if n == N - 1 else f"point {n}")
        out.append(f"{where}: acceleration {acc[n]:.6g} m/s^2 > max_accel_mps2 "
                   f"{max_accel_mps2:g}")
    return out


def smooth_positions(q: np.ndarray, slot_s: float, times_s: np.ndarray) -> np.ndarray:
    """s(t): the one-slot moving average of the linear interpolation of ``q`` (module docstring).

    Its speed never exceeds max ||v[n]|| and its acceleration max ||v[n] - v[n-1]|| / dt, and
    it is at rest at q[0] for t <= -dt/2 and at q[N-1] for t >= (N - 1/2) dt. Exact: inside
    [t_n - dt/2, t_n + dt/2] the velocity is the linear ramp from v[n-1] to v[n].
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    t = np.asarray(times_s, dtype=float)
    N = q.shape[0]
    if N == 1:
        return np.broadcast_to(q[0], t.shape + (2,)).copy()
    dt = float(slot_s)
    v = velocities(q, dt)                                    # v[-1] .. v[N-1] as rows 0 .. N
    # s(t_n - dt/2) = midpoint of q[n-1], q[n] (p at mid-slot), with q[-1] = q[0], q[N] = q[N-1]
    qp = np.vstack([q[:1], q, q[-1:]])
    mid = 0.5 * (qp[:-1] + qp[1:])                            # (N + 1): s at t = (n - 1/2) dt
    n = np.clip(np.floor(t / dt + 0.5).astype(int), 0, N - 1)  # ramp of point n
    tau = np.clip(t - (n - 0.5) * dt, 0.0, dt)[..., None]     # time into the ramp
    v0, v1 = v[n], v[n + 1]                                    # v[n-1], v[n]
    return mid[n] + v0 * tau + (v1 - v0) * tau**2 / (2.0 * dt)


# ---------------------------------------------------------------------------------------------
# Straight-line accelerate-cruise-brake
# ---------------------------------------------------------------------------------------------

def _check_limits(slot_s: float, max_speed_mps: float, max_accel_mps2: float | None) -> None:
    if not (slot_s > 0 and math.isfinite(slot_s)):
        raise ValueError(f"slot_s must be > 0, not {slot_s!r}")
    if not (max_speed_mps > 0 and math.isfinite(max_speed_mps)):
        raise ValueError(f"max_speed_mps must be > 0, not {max_speed_mps!r}")
    if max_accel_mps2 is not None and not (max_accel_mps2 > 0 and math.isfinite(max_accel_mps2)):
        raise ValueError(f"max_accel_mps2 must be > 0, not {max_accel_mps2!r}")


def _ramp_steps(slot_s: float, max_speed_mps: float, max_accel_mps2: float) -> int:
    """c = floor(V / (A dt)): the steps at which the speed is still limited by the ramp."""
    return int(math.floor(max_speed_mps / (max_accel_mps2 * slot_s) * (1 + 1e-12)))


def max_distance_m(steps: int, slot_s: float, max_speed_mps: float,
                   max_accel_mps2: float | None) -> float:
    """D_max(m): the longest rest-to-rest straight flight in ``steps`` steps (module docstring)."""
    _check_limits(slot_s, max_speed_mps, max_accel_mps2)
    m = int(steps)
    if m <= 0:
        return 0.0
    if max_accel_mps2 is None:
        return m * max_speed_mps * slot_s
    u = max_accel_mps2 * slot_s
    c = _ramp_steps(slot_s, max_speed_mps, max_accel_mps2)
    if m <= 2 * c:
        return slot_s * u * ((m + 1) ** 2 // 4)
    return slot_s * (u * c * (c + 1) + max_speed_mps * (m - 2 * c))


def min_steps(distance_m: float, slot_s: float, max_speed_mps: float,
              max_accel_mps2: float | None, rtol: float = 1e-9) -> int:
    """The fewest steps m with D_max(m) >= ``distance_m`` (closed form; 0 for no distance).

    ``rtol`` forgives round-off: a distance within ``rtol`` of D_max(m) counts as reachable.
    """
    _check_limits(slot_s, max_speed_mps, max_accel_mps2)
    D = float(distance_m) * (1 - rtol)
    if D <= 0:
        return 0
    if max_accel_mps2 is None:
        return int(math.ceil(D / (max_speed_mps * slot_s)))
    u = max_accel_mps2 * slot_s
    c = _ramp_steps(slot_s, max_speed_mps, max_accel_mps2)
    if D <= slot_s * u * c * (c + 1):
        # floor((m + 1)^2 / 4) >= ceil(x)  <=>  (m + 1)^2 / 4 >= ceil(x)
        x = math.ceil(D / (slot_s * u))
        m = int(math.ceil(2.0 * math.sqrt(x))) - 1
        while (m + 1) ** 2 // 4 < x:         # guard the sqrt's round-off (at most one step)
            m += 1
        while m > 1 and m ** 2 // 4 >= x:
            m -= 1
        return m
    return 2 * c + int(math.ceil((D / slot_s - u * c * (c + 1)) / max_speed_mps))


def acb_time_s(distance_m: float, max_speed_mps: float, max_accel_mps2: float | None) -> float:
    """Shortest rest-to-rest time over ``distance_m`` in continuous time (accelerate at A,
    cruise at V, brake at A): D / V + V / A if D >= V^2 / A, else 2 sqrt(D / A)."""
    D = float(distance_m)
    if D <= 0:
        return 0.0
    if max_accel_mps2 is None:
        return D / max_speed_mps
    V, A = float(max_speed_mps), float(max_accel_mps2)
    return D / V + V / A if D >= V * V / A else 2.0 * math.sqrt(D / A)


def shortest_slot_s(distance_m: float, steps: int, max_speed_mps: float,
                    max_accel_mps2: float | None) -> float:
    """The shortest slot dt with D_max(steps; dt) >= ``distance_m`` (N fixed, T = N dt varies).

    D_max(m; dt) = sum_n min(V dt, A dt^2 k_n) is continuous and increasing in dt, a quadratic
    between the breakpoints dt = V / (A k); the interval is found and its quadratic solved.
    """
    m = int(steps)
    D = float(distance_m)
    if D <= 0:
        return 0.0
    if m <= 0:
        return math.inf
    V = float(max_speed_mps)
    if max_accel_mps2 is None:
        return D / (m * V)
    A = float(max_accel_mps2)
    k = np.minimum(np.arange(1, m + 1), np.arange(m, 0, -1)).astype(float)

    def dmax(dt: float) -> float:
        return float(np.sum(np.minimum(V * dt, A * dt * dt * k)))

    bps = np.sort(np.unique(V / (A * k)))                     # where a term switches to cruise
    lo = 0.0
    for b in np.append(bps, math.inf):
        if b == math.inf or dmax(b) >= D:
            # on (lo, b): terms with V/(A k) <= lo cruise (V dt), the others ramp (A dt^2 k)
            probe = lo * 1.0000001 if b == math.inf else 0.5 * (lo + b)
            ramp = V * probe > A * probe * probe * k             # still ramping at probe
            qa = A * float(np.sum(k[ramp]))
            lb = V * float(np.sum(~ramp))
            if qa > 0:
                return (-lb + math.sqrt(lb * lb + 4.0 * qa * D)) / (2.0 * qa)
            return D / lb
        lo = float(b)
    raise AssertionError("unreachable")   # pragma: no cover - the last interval is unbounded


def profile_speeds(distance_m: float, steps: int, slot_s: float, max_speed_mps: float,
                   max_accel_mps2: float | None) -> np.ndarray:
    """ACB speeds (steps,) [m/s] covering ``distance_m`` in exactly ``steps`` steps, rest to rest.

    v[n] = min(v_c, A dt k_n) with the cruise speed v_c <= V chosen so that sum v dt = D
    (the slowest cruise that arrives on time; with ample time this is constant speed, the
    paper's straight flight, ramps only where the acceleration limit needs them).

    Raises ValueError when D > D_max(steps).
    """
    _check_limits(slot_s, max_speed_mps, max_accel_mps2)
    m = int(steps)
    D = float(distance_m)
    if D <= 0:
        return np.zeros(max(m, 0))
    dmax = max_distance_m(m, slot_s, max_speed_mps, max_accel_mps2)
    if m <= 0 or D > dmax * (1 + 1e-9):
        raise ValueError(f"{D:.6g} m needs {min_steps(D, slot_s, max_speed_mps, max_accel_mps2)}"
                         f" steps, only {m} given")
    if max_accel_mps2 is None:
        return np.full(m, D / (m * slot_s))
    cap = max_accel_mps2 * slot_s * np.minimum(np.arange(1, m + 1), np.arange(m, 0, -1))
    # sum_n min(vc, cap_n) dt = D: piecewise linear increasing in vc; breakpoints = sorted caps
    caps = np.sort(cap)
    below = np.concatenate([[0.0], np.cumsum(caps)])         # sum of caps under breakpoint i
    vc = max_speed_mps
    for i in range(m):
        # for vc in [caps[i-1], caps[i]]: distance = dt (below[i] + (m - i) vc)
        top = min(caps[i], max_speed_mps)
        if slot_s * (below[i] + (m - i) * top) >= D * (1 - 1e-12):
            vc = min((D / slot_s - below[i]) / (m - i), max_speed_mps)
            break
    v = np.minimum(vc, cap)
    return v * (D / (float(v.sum()) * slot_s))                # exact distance (round-off only)


def line_profile(start_m, end_m, steps: int, slot_s: float, max_speed_mps: float,
                 max_accel_mps2: float | None) -> np.ndarray:
    """Positions (steps + 1, 2) from ``start_m`` to ``end_m`` along the ACB profile, rest to rest."""
    s = np.asarray(start_m, dtype=float).reshape(2)
    e = np.asarray(end_m, dtype=float).reshape(2)
    L = float(np.linalg.norm(e - s))
    if steps <= 0:
        if L > 0:
            raise ValueError("a non-zero distance needs at least one step")
        return s[None].copy()
    v = profile_speeds(L, steps, slot_s, max_speed_mps, max_accel_mps2)
    arc = np.concatenate([[0.0], np.cumsum(v) * slot_s])
    u = (e - s) / L if L > 0 else np.zeros(2)
    q = s + arc[:, None] * u
    q[0], q[-1] = s, e
    return q


def straight_profile(start_m, end_m, slots: int, slot_s: float, max_speed_mps: float,
                     max_accel_mps2: float | None) -> np.ndarray:
    """SF with dynamics: N = ``slots`` positions start -> end, accelerate-cruise-brake, (N, 2)."""
    return line_profile(start_m, end_m, slots - 1, slot_s, max_speed_mps, max_accel_mps2)


def fly_hover_fly_profile(start_m, hover_m, end_m, slots: int, slot_s: float,
                          max_speed_mps: float, max_accel_mps2: float | None
                          ) -> tuple[np.ndarray, dict]:
    """FHF with dynamics: fastest ACB start -> hover point, hover, fastest ACB -> end; (N, 2), info.

    The legs are rest to rest, so with an acceleration limit the hover lasts at least one
    zero step whenever both legs move (two legs of ramps cannot meet at a point otherwise).
    When the hover point cannot be reached in time, the UAV hovers at the furthest point x of
    the segment start -> hover point that still leaves the end reachable (as the kinematic FHF
    does); ``info["hover_reached"]`` says which case applies.

    Raises ValueError when the end is unreachable even without a hover.
    """
    s = np.asarray(start_m, dtype=float).reshape(2)
    p = np.asarray(hover_m, dtype=float).reshape(2)
    e = np.asarray(end_m, dtype=float).reshape(2)
    steps = slots - 1
    lim = (slot_s, max_speed_mps, max_accel_mps2)
    pause = 0 if max_accel_mps2 is None else 1

    def fits(x: np.ndarray) -> int | None:
        """Hover steps left at x, or None."""
        m1 = min_steps(float(np.linalg.norm(x - s)), *lim)
        m2 = min_steps(float(np.linalg.norm(e - x)), *lim)
        extra = steps - m1 - m2 - (pause if (m1 > 0 and m2 > 0) else 0)
        return extra if extra >= 0 else None

    L1 = float(np.linalg.norm(p - s))
    x, reached = p, True
    if fits(p) is None:
        reached = False
        if L1 == 0:
            raise ValueError(f"the end is {np.linalg.norm(e - s):.1f} m from the start: more than "
                             f"{steps} steps reach ({max_distance_m(steps, *lim):.1f} m)")
        u = (p - s) / L1
        b, c = float(u @ (s - e)), float((s - e) @ (s - e))
        x = None
        for m1 in range(min(min_steps(L1, *lim), steps), -1, -1):
            m2 = steps - m1 - (pause if m1 > 0 else 0)
            r = max_distance_m(m2, *lim) if m2 > 0 else 0.0
            disc = b * b - c + r * r
            if disc < 0:
                continue
            hi = min(-b + math.sqrt(disc), max_distance_m(m1, *lim), L1)
            lo = max(-b - math.sqrt(disc), max_distance_m(m1 - 1, *lim) if m1 > 0 else 0.0, 0.0)
            if hi >= lo:
                for t in (hi, hi * (1 - 1e-9), lo):      # round-off at the boundary
                    cand = s + t * u
                    if fits(cand) is not None:
                        x = cand
                        break
                if x is not None:
                    break
        if x is None:
            raise ValueError(f"the end is {np.linalg.norm(e - s):.1f} m from the start: more than "
                             f"{steps} steps reach ({max_distance_m(steps, *lim):.1f} m)")
    m1 = min_steps(float(np.linalg.norm(x - s)), *lim)
    m2 = min_steps(float(np.linalg.norm(e - x)), *lim)
    hover = steps - m1 - m2
    out = line_profile(s, x, m1, *lim)
    back = line_profile(x, e, m2, *lim)
    q = np.vstack([out, np.repeat(x[None], hover, axis=0), back[1:]])
    assert q.shape == (slots, 2)
    return q, {"hover_point_m": p.tolist(), "hover_at_m": x.tolist(), "hover_reached": reached,
               "hover_slots": int(hover + 1)}


# ---------------------------------------------------------------------------------------------
# Polyline routes flown rest to rest (the graph-route fallback and its FP2 bound)
# ---------------------------------------------------------------------------------------------

def route_legs(nodes_m: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """The corners of a polyline: consecutive collinear edges (same direction) merged, repeated
    nodes dropped; (L + 1, 2) [m]."""
    p = np.atleast_2d(np.asarray(nodes_m, dtype=float))
    keep = [p[0]]
    for x in p[1:]:
        if np.linalg.norm(x - keep[-1]) > tol:
            keep.append(x)
    out = [keep[0]]
    for i in range(1, len(keep)):
        if len(out) >= 2 and i < len(keep):
            a = out[-1] - out[-2]
            b = keep[i] - out[-1]
            cross = abs(a[0] * b[1] - a[1] * b[0])
            if cross <= tol * np.linalg.norm(a) * np.linalg.norm(b) and a @ b > 0:
                out[-1] = keep[i]
                continue
        out.append(keep[i])
    return np.array(out)


def route_steps(nodes_m: np.ndarray, slot_s: float, max_speed_mps: float,
                max_accel_mps2: float | None) -> int:
    """Steps to fly the polyline ``nodes_m`` with every leg rest to rest (one pause step at each
    inner corner under an acceleration limit; kinematic: each leg at full speed, no pause)."""
    legs = route_legs(nodes_m)
    lengths = np.linalg.norm(np.diff(legs, axis=0), axis=1)
    m = sum(min_steps(float(L), slot_s, max_speed_mps, max_accel_mps2) for L in lengths)
    pauses = max(len(lengths) - 1, 0) if max_accel_mps2 is not None else 0
    return int(m + pauses)


def route_profile(nodes_m: np.ndarray, steps: int, hover_m, slot_s: float,
                  max_speed_mps: float, max_accel_mps2: float | None) -> np.ndarray:
    """The polyline flown rest to rest per leg in exactly ``steps`` steps, (steps + 1, 2) [m].

    Each leg takes its fewest steps (:func:`min_steps`, ACB :func:`line_profile`), one pause
    step at each inner corner; the spare steps hover at the corner nearest ``hover_m``. Every
    step meets the speed and acceleration limits by construction.

    Raises ValueError when the route needs more than ``steps`` steps.
    """
    legs = route_legs(nodes_m)
    lim = (slot_s, max_speed_mps, max_accel_mps2)
    need = route_steps(legs, *lim)
    if need > steps:
        raise ValueError(f"the route needs {need} steps, only {steps} given")
    h = int(np.argmin(np.linalg.norm(legs - np.asarray(hover_m, float).reshape(2), axis=1)))
    pause = 1 if max_accel_mps2 is not None else 0
    out = [legs[:1]]
    for i in range(len(legs)):
        if i == h:
            out.append(np.repeat(legs[i:i + 1], steps - need, axis=0))
        if i + 1 < len(legs):
            if i > 0:
                out.append(np.repeat(legs[i:i + 1], pause, axis=0))
            m = min_steps(float(np.linalg.norm(legs[i + 1] - legs[i])), *lim)
            out.append(line_profile(legs[i], legs[i + 1], m, *lim)[1:])
    q = np.vstack(out)
    assert q.shape == (steps + 1, 2), q.shape
    return q


def shortest_route_slot_s(nodes_m: np.ndarray, steps: int, max_speed_mps: float,
                          max_accel_mps2: float | None) -> float:
    """The shortest slot dt with :func:`route_steps` (dt) <= ``steps`` (bisection; the step
    count is non-increasing in dt)."""
    legs = route_legs(nodes_m)
    if len(legs) < 2:
        return 0.0
    if steps <= 0:
        return math.inf
    lim = (max_speed_mps, max_accel_mps2)
    lengths = np.linalg.norm(np.diff(legs, axis=0), axis=1)
    # lower bound: every leg alone; upper: each leg gets an equal share of the steps
    pauses = (len(lengths) - 1) if max_accel_mps2 is not None else 0
    if steps - pauses < len(lengths):
        return math.inf
    hi = max(shortest_slot_s(float(L), (steps - pauses) // len(lengths), *lim) for L in lengths)
    lo = 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= 0 or route_steps(legs, mid, *lim) > steps:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-9 * hi:
            break
    return hi


# ---------------------------------------------------------------------------------------------
# The convex constraint for the trajectory subproblem
# ---------------------------------------------------------------------------------------------

class AccelerationCone:
    """||v[n] - v[n-1]|| <= A dt, rests included, as N second-order cones on ``D2 q`` (DPP).

    Build once per N, use in a cvxpy problem, and set the bound before each solve::

        lim = AccelerationCone(N, slot_s, max_accel_mps2)
        cons += lim.constraints(q_l + delta)     # any affine (N, 2) expression of the variable
        lim.update(q_l)                          # bound = max(A dt^2 (1 - margin), used at q_l)

    The bound is a ``cp.Parameter`` so the problem stays DPP; :meth:`update` relaxes it to what
    the current trajectory already uses, so that the expansion point is always feasible (as the
    planner does with the speed limit; a trajectory that already meets the limit keeps it).
    """

    def __init__(self, N: int, slot_s: float, max_accel_mps2: float, margin: float = 1e-6):
        _check_limits(slot_s, 1.0, max_accel_mps2)
        self.N = int(N)
        self.slot_s = float(slot_s)
        self.max_accel_mps2 = float(max_accel_mps2)
        self.margin = float(margin)
        self.D2 = second_difference_matrix(self.N)
        self.bound = cp.Parameter(nonneg=True, name="accel_dt2")   # [m]: A dt^2
        self.bound.value = self.limit_m

    @property
    def limit_m(self) -> float:
        """A dt^2 [m], the largest second difference."""
        return self.max_accel_mps2 * self.slot_s ** 2

    def constraints(self, q_expr) -> list:
        """The N cones on the (N, 2) affine expression ``q_expr`` (empty for N = 1)."""
        if self.N < 2:
            return []
        return [cp.norm(self.D2 @ q_expr, 2, axis=1) <= self.bound]

    def used_m(self, q: np.ndarray) -> float:
        """max_n ||(D2 q)[n]|| [m] of a numeric trajectory."""
        return float(np.linalg.norm(self.D2 @ np.asarray(q, dtype=float), axis=1).max())

    def update(self, q_l: np.ndarray) -> None:
        """Set the bound for an expansion at ``q_l`` (see the class docstring)."""
        self.bound.value = max(self.limit_m * (1 - self.margin),
                               self.used_m(q_l) if self.N >= 2 else 0.0)
