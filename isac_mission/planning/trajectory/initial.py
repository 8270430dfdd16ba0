"""Initial and benchmark trajectories (Algorithm 1, line 1; the SF and FHF benchmarks).

With ``[uav] max_accel_mps2`` set, SF and FHF are the accelerate-cruise-brake profiles of
:mod:`dynamics` (rest to rest, at least one pause step at the hover point) and the graph route
is flown rest to rest per straight leg (:func:`dynamics.route_profile`), so every initial
trajectory meets the acceleration limit by construction.

* :func:`straight_trajectory` -- SF: constant speed from start to end.
* :func:`fly_hover_fly_trajectory` -- FHF: at V_max to the hover point, hover, at V_max to the
  end (or hover at the furthest point of that segment from which the end is still reachable).
* :func:`initial_trajectory` -- fly-hover-fly toward the P1 hover point when every slot of it
  is feasible, else the shortest feasible grid route (:func:`feasibility.fp2_route`), retimed to
  N slots by hovering.
* :func:`choose_hover_point` -- which of P1's equally good optima the trajectory heads for.
* :func:`start_candidates` / :func:`best_start` -- Algorithm 1 starts from the best of FHF (the
  paper's start, or its graph-route repair), SF and any given trajectories (e.g. the comm-only
  plan), each made feasible: the ISAC plan is then >= every benchmark by construction (the
  outer loop never decreases). A candidate with slots outside Q^h is blended toward a feasible
  one, q_t = (1 - t) q + t q_feasible with the smallest t (bisection) that puts every slot in
  Q^h: the speed and acceleration limits are convex, so the blend keeps them.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from ...beams import Method, min_sensing_power
from ...errors import InfeasibleProblem
from ...model import dynamics, vehicle
from ...model.scenario import Scenario
from ...solution import Solution
from ..feasibility import (Reachability, graph_route, route_steps, slot_gamma_max,
                           speed_infeasible)


#: The profiles are built for an acceleration this much below the limit, so the convex steps
#: that start from them have room under their tightened bound (vehicle.ACCEL_MARGIN).
PROFILE_ACCEL_MARGIN = 2e-6


def _profile_limits(sc: Scenario) -> tuple[float, float, float]:
    """(slot_s, V, A) for the rest-to-rest profiles of this scenario (``max_accel_mps2`` set)."""
    return sc.slot_s, sc.max_speed_mps, sc.plan_accel_mps2 * (1.0 - PROFILE_ACCEL_MARGIN)


def hops(dist_m: float, step_m: float) -> int:
    """Steps of at most ``step_m`` needed to cover ``dist_m`` (1e-9 slack against round-off)."""
    return int(math.ceil(dist_m / step_m - 1e-9)) if dist_m > 0 else 0


def straight_trajectory(sc: Scenario) -> np.ndarray:
    """SF: N equally spaced positions from start to end (constant speed), (N, 2) [m]."""
    N = sc.slots
    if N == 1:
        if not np.allclose(sc.start_m, sc.end_m):
            raise speed_infeasible(sc, "straight flight")
        return sc.start_m[None].copy()
    if sc.max_accel_mps2 is not None:
        try:
            return dynamics.straight_profile(sc.start_m, sc.end_m, N, *_profile_limits(sc))
        except ValueError:
            raise speed_infeasible(sc, "straight flight") from None
    L = float(np.linalg.norm(sc.end_m - sc.start_m))
    if L / (N - 1) > sc.max_step_m * (1 + 1e-12):
        raise speed_infeasible(sc, "straight flight")
    t = np.arange(N) / (N - 1)
    q = sc.start_m + t[:, None] * (sc.end_m - sc.start_m)
    q[0], q[-1] = sc.start_m, sc.end_m
    return q


def fly_hover_fly_trajectory(sc: Scenario, hover_point) -> tuple[np.ndarray, dict]:
    """FHF: at V_max toward ``hover_point``, hover, at V_max to the end; (N, 2) and info.

    When the hover point cannot be reached and left in N - 1 steps, the UAV hovers at the
    furthest point x of the segment start -> hover point with
    ceil(|x - start| / V) + ceil(|end - x| / V) <= N - 1 (V = V_max dt); ``info["hover_reached"]``
    says which case applies. The last outbound step and the first inbound step may be shorter
    than V so that the hover point and the endpoints are exact.
    """
    s, e = sc.start_m.astype(float), sc.end_m.astype(float)
    p = np.asarray(hover_point, dtype=float).reshape(2)
    N = sc.slots
    steps = N - 1
    V = sc.max_step_m
    if N == 1:
        if not np.allclose(s, e):
            raise speed_infeasible(sc, "fly-hover-fly")
        return s[None].copy(), {"hover_point_m": p.tolist(), "hover_at_m": s.tolist(),
                                "hover_reached": bool(np.allclose(s, p)), "hover_slots": 1}
    if sc.max_accel_mps2 is not None:
        try:
            return dynamics.fly_hover_fly_profile(s, p, e, N, *_profile_limits(sc))
        except ValueError:
            raise speed_infeasible(sc, "fly-hover-fly") from None
    L1 = float(np.linalg.norm(p - s))
    u = (p - s) / L1 if L1 > 0 else np.zeros(2)
    t = None
    if hops(L1, V) + hops(float(np.linalg.norm(e - p)), V) <= steps:
        t, m1 = L1, hops(L1, V)
    else:
        # largest t in ((m1 - 1) V, m1 V] n [0, L1] with |e - (s + t u)| <= (steps - m1) V
        b = float(u @ (s - e))
        c = float((s - e) @ (s - e))
        for m1 in range(min(hops(L1, V), steps), -1, -1):
            r = (steps - m1) * V
            disc = b * b - c + r * r
            if disc < 0:
                continue
            hi = min(-b + math.sqrt(disc), m1 * V, L1)
            lo = max(-b - math.sqrt(disc), (m1 - 1) * V if m1 > 0 else 0.0, 0.0)
            if hi >= lo and hi >= 0:
                t = hi if m1 > 0 else 0.0
                break
        if t is None:
            raise speed_infeasible(sc, "fly-hover-fly")
        m1 = hops(t, V)
    x = s + t * u
    D = float(np.linalg.norm(e - x))
    m2 = hops(D, V)
    if m1 + m2 > steps:   # round-off at the boundary: the analytic t was a hair too far
        raise speed_infeasible(sc, "fly-hover-fly")
    out = [s + min(n * V, t) * u for n in range(m1 + 1)]
    v = (x - e) / D if D > 0 else np.zeros(2)
    back = [e + min(m * V, D) * v for m in range(m2 - 1, -1, -1)]   # after x, ends at e
    hover = steps - m1 - m2                                          # extra slots at x
    q = np.array(out + [x] * hover + back) if back else np.array(out + [x] * hover)
    assert q.shape == (N, 2)
    q[0], q[-1] = s, e
    q[m1:m1 + hover + 1] = x
    return q, {"hover_point_m": p.tolist(), "hover_at_m": x.tolist(),
               "hover_reached": bool(t == L1), "hover_slots": int(hover + 1)}


def _retime(sc: Scenario, nodes: np.ndarray, hover_index: int) -> np.ndarray:
    """Path nodes -> N slot positions: the spare slots hover at ``nodes[hover_index]``.

    With an acceleration limit every straight leg is flown rest to rest
    (:func:`dynamics.route_profile`; the caller checks the intermediate slots' Gamma_max).
    """
    N = sc.slots
    if sc.max_accel_mps2 is not None:
        try:
            q = dynamics.route_profile(nodes, N - 1, nodes[hover_index], *_profile_limits(sc))
        except ValueError as exc:
            raise InfeasibleProblem(f"the graph route flown rest to rest: {exc}") from None
        q[0], q[-1] = sc.start_m, sc.end_m
        return q
    extra = N - len(nodes)
    assert extra >= 0
    q = np.vstack([nodes[:hover_index + 1], np.repeat(nodes[hover_index:hover_index + 1], extra, 0),
                   nodes[hover_index + 1:]])
    q[0], q[-1] = sc.start_m, sc.end_m
    return q


def initial_trajectory(sc: Scenario, hover_point, gamma: float, *, method: Method = "fast",
                       feasible_points: np.ndarray | None = None,
                       route: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Algorithm 1's starting trajectory (see the module docstring): (N, 2) and info."""
    p = np.asarray(hover_point, dtype=float).reshape(2)
    try:
        q, info = fly_hover_fly_trajectory(sc, p)
    except InfeasibleProblem:
        if gamma <= 0 or route is None:
            raise
        q, info = None, {"hover_point_m": p.tolist()}
    if gamma <= 0:
        return q, {**info, "method": "fly-hover-fly"}
    if q is not None:
        gmax = slot_gamma_max(sc, q, method)
        if np.all(gmax >= gamma):
            return q, {**info, "method": "fly-hover-fly"}
        info["fhf_infeasible_slots"] = np.flatnonzero(gmax < gamma).tolist()
    if feasible_points is None or route is None:
        raise InfeasibleProblem("the fly-hover-fly trajectory leaves the feasible set and no "
                                "feasibility map was given for the graph-path fallback")
    scg = sc.replace(gamma=gamma) if gamma != sc.gamma else sc
    nodes = None
    if min_sensing_power(sc, p, method).gamma_max >= gamma:
        r1 = graph_route(scg, feasible_points, sc.start_m, p, method)
        r2 = graph_route(scg, feasible_points, p, sc.end_m, method)
        if (r1 is not None and r2 is not None
                and route_steps(sc, r1) + route_steps(sc, r2) + (sc.max_accel_mps2 is not None)
                <= sc.slots - 1):
            nodes = np.vstack([r1, r2[1:]])
            hover_index = len(r1) - 1
            info["method"] = "graph-path via hover point"
    if nodes is None:
        nodes = route
        hover_index = int(np.argmin(np.linalg.norm(nodes - p, axis=1)))
        info["method"] = "graph-path, hovering at the node nearest the hover point"
    q = _retime(sc, nodes, hover_index)
    info["hover_at_m"] = nodes[hover_index].tolist()
    if sc.max_accel_mps2 is not None:
        # the rest-to-rest legs put slots between the route's nodes: check them as well
        gmax = slot_gamma_max(sc, q, method)
        if np.any(gmax < gamma):
            raise InfeasibleProblem(
                f"the rest-to-rest graph route leaves the feasible set at slots "
                f"{np.flatnonzero(gmax < gamma).tolist()}: raise uav.duration_s or "
                f"uav.max_accel_mps2")
    return q, info


def choose_hover_point(sc: Scenario, hover: Solution) -> np.ndarray:
    """The hover point of a P1 solution for the FHF / initial trajectory.

    P1 often has several equally good optima (mirror images in symmetric layouts; placement
    lists every optimum within its OPTIMA_RTOL in ``Solution.hover_optima``). Which one ranks first
    can hinge on solver round-off, so the choice here does not use the objective: the optimum
    whose FHF trajectory hovers longest (fewest flight steps), then the lexicographically
    smallest (x, y). Deterministic whatever the number of workers.
    """
    return min(hover.hover_points_m, key=functools.partial(_hover_rank, sc))


def _hover_rank(sc: Scenario, p: np.ndarray) -> tuple:
    """Flight steps start -> p -> end, then (x, y): the order of :func:`choose_hover_point`."""
    d1, d2 = float(np.linalg.norm(p - sc.start_m)), float(np.linalg.norm(sc.end_m - p))
    if sc.max_accel_mps2 is None:
        flight = hops(d1, sc.max_step_m) + hops(d2, sc.max_step_m)
    else:
        lim = (sc.slot_s, sc.max_speed_mps, sc.plan_accel_mps2)
        flight = dynamics.min_steps(d1, *lim) + dynamics.min_steps(d2, *lim)
    return flight, round(float(p[0]), 6), round(float(p[1]), 6)


@dataclasses.dataclass(frozen=True, eq=False)
class Start:
    """A candidate start of Algorithm 1: its name, slot positions (N, 2) and how it was made."""

    name: str
    q: np.ndarray
    info: dict


#: Bisection steps of the blend toward a feasible start (t to 1/64).
BLEND_STEPS = 6


def _feasible(sc: Scenario, q: np.ndarray, gamma: float, method: Method) -> bool:
    if not vehicle.all_hold(sc.vehicle_limits, q):
        return False
    return gamma <= 0 or bool(np.all(slot_gamma_max(sc, q, method) >= gamma))


def blend_into_feasible_set(sc: Scenario, q: np.ndarray, anchor: np.ndarray, gamma: float,
                            method: Method) -> tuple[np.ndarray, float]:
    """(1 - t) q + t anchor with the smallest t found by bisection (``anchor`` feasible, t = 1
    at worst) such that every slot is in Q^h and the vehicle limits hold; (trajectory, t)."""
    lo, hi = 0.0, 1.0
    for _ in range(BLEND_STEPS):
        mid = 0.5 * (lo + hi)
        if _feasible(sc, (1.0 - mid) * q + mid * anchor, gamma, method):
            hi = mid
        else:
            lo = mid
    out = (1.0 - hi) * q + hi * anchor
    out[0], out[-1] = sc.start_m, sc.end_m
    return out, hi


def start_candidates(sc: Scenario, hover_point, gamma: float, *, method: Method = "fast",
                     fp2: Reachability | None = None, extra=()) -> list[Start]:
    """Algorithm 1's candidate starts, every one feasible (slots in Q^h, vehicle limits).

    1. :func:`initial_trajectory` (FHF toward ``hover_point``, or its graph-route repair);
    2. SF (:func:`straight_trajectory`), when the end is reachable in a straight line;
    3. ``extra``: (name, (N, 2) trajectory) pairs, e.g. the comm-only plan.
    A candidate outside Q^h (FHF itself when 1. fell back to the route) is blended toward the
    first feasible one (:func:`blend_into_feasible_set`); the FP2 witness trajectory is used when
    nothing else is feasible. Duplicates are dropped.
    """
    p = np.asarray(hover_point, dtype=float).reshape(2)
    route = fp2.route if fp2 is not None and fp2.witness == "grid route" else None
    pts = fp2.feasible_points if fp2 is not None else None
    good: list[Start] = []
    bad: list[Start] = []
    try:
        q, info = initial_trajectory(sc, p, gamma, method=method, feasible_points=pts,
                                     route=route)
        good.append(Start(info["method"], q, info))
    except InfeasibleProblem:
        info = None
    if info is None or info["method"] != "fly-hover-fly":
        try:
            q, finfo = fly_hover_fly_trajectory(sc, p)
            bad.append(Start("fly-hover-fly", q, {**finfo, "method": "fly-hover-fly"}))
        except InfeasibleProblem:
            pass
    raw = []
    try:
        raw.append(Start("straight", straight_trajectory(sc), {"method": "straight"}))
    except InfeasibleProblem:
        pass
    raw += _given(sc, extra)
    for c in raw:
        (good if _feasible(sc, c.q, gamma, method) else bad).append(c)
    if not good and fp2 is not None and fp2.trajectory is not None:
        good.append(Start(fp2.witness, fp2.trajectory, {"method": fp2.witness}))
    if not good:
        raise InfeasibleProblem("no feasible starting trajectory: the fly-hover-fly trajectory, "
                                "the straight flight and the graph route all leave the feasible "
                                "set or break a vehicle limit")
    return with_feasible(sc, good, bad, gamma, method)


def _given(sc: Scenario, extra) -> list[Start]:
    """(name, trajectory) pairs with the scenario's shape and endpoints, as Starts."""
    out = []
    for name, q in extra:
        q = np.asarray(q, dtype=float).copy()
        if q.shape != (sc.slots, 2) or not (np.allclose(q[0], sc.start_m, atol=1e-6)
                                           and np.allclose(q[-1], sc.end_m, atol=1e-6)):
            continue
        q[0], q[-1] = sc.start_m, sc.end_m
        out.append(Start(name, q, {"method": name}))
    return out


def with_feasible(sc: Scenario, good: list[Start], bad, gamma: float, method: Method,
                  extra=()) -> list[Start]:
    """``good`` (feasible, the first is the anchor) + ``extra`` (name, trajectory) pairs and the
    ``bad`` starts, each blended into the feasible set toward the anchor when needed;
    duplicates dropped."""
    good, bad = list(good), list(bad)
    for c in _given(sc, extra):
        (good if _feasible(sc, c.q, gamma, method) else bad).append(c)
    anchor = good[0]
    for c in bad:
        if not vehicle.all_hold(sc.vehicle_limits, c.q):
            continue
        q, t = blend_into_feasible_set(sc, c.q, anchor.q, gamma, method)
        if t < 1.0:
            good.append(Start(f"{c.name} made feasible", q,
                              {**c.info, "method": f"{c.name} made feasible",
                               "blend_toward": anchor.name, "blend_t": t}))
    out: list[Start] = []
    for c in good:
        if not any(np.allclose(c.q, o.q, rtol=0, atol=1e-9) for o in out):
            out.append(c)
    return out


def best_start(sc: Scenario, starts: list[Start], design: str, *, method: Method, workers,
               warm=None, prefetched=None):
    """Beams (P6, cold) at every candidate in one round across processes; the best candidate.

    Returns (index, its BeamRound, objectives of all candidates). Ties go to the earlier
    candidate (FHF first). The candidate's beams are those its own benchmark design computes
    (cold P6 with design ``design``), so the start is >= each benchmark by construction.
    ``prefetched``: a :class:`slots.PrefetchedRound` of one candidate's cold problems (solved
    in the workers' idle time; the same results), used if that candidate is among the cold
    ones, else cancelled.
    """
    from .gradients import slot_objectives
    from .slots import beam_round
    N = sc.slots
    first = None
    if warm is not None:            # the given start keeps its warm beams, the others are cold
        first = beam_round(sc, starts[0].q, design, method=method, workers=workers, warm=warm,
                           description="P6 beams, round 0")
    cold = starts[1:] if first is not None else starts
    rounds = [first] if first is not None else []
    solved = None
    if prefetched is not None:
        if any(np.array_equal(c.q, prefetched.q) for c in cold):
            solved = prefetched.solved()
        else:
            prefetched.cancel()
    if cold:
        b = beam_round(sc, np.vstack([c.q for c in cold]), design, method=method,
                       workers=workers, description=f"P6 beams at {len(cold)} candidate start(s)",
                       solved=solved)
        for i in range(len(cold)):
            sl = slice(i * N, (i + 1) * N)
            rounds.append(dataclasses.replace(
                b, w=b.w[sl], R=b.R[sl], iterations=b.iterations[sl], feasible=b.feasible[sl],
                sensing_dual=None if b.sensing_dual is None else b.sensing_dual[sl]))
    objs = [float(slot_objectives(sc, c.q, r.w, r.R).mean()) for c, r in zip(starts, rounds)]
    k = int(np.argmax(objs))       # first maximum: FHF on ties
    return k, rounds[k], objs
