"""Feasibility of (P1) and (P2) (paper section III-B).

* FP3 / FP4 at a location: (P1) is feasible at q iff the sensing-only problem is, and the
  largest feasible threshold there is the P9 value Gamma_max(q) (one SDP, see
  :func:`isac_mission.beams.sensing.min_sensing_power`).
* A Gamma_max map over the search grid, and the feasible set Q^h = {q : Gamma_max(q) >= Gamma}.
* FP2: a trajectory exists iff the end can be reached from the start inside Q^h in N - 1 steps
  of at most V_max dt. The paper checks connectivity by DFS; connectivity is not enough when N
  is fixed, so this uses a shortest-hop search on the graph of grid points closer than
  V_max dt, with the start and end added as nodes. The routing the planners need (the
  Gamma_max map of the reachable region, the route itself, the slot checks) is here too.

FP2 is one computation, :func:`reachability`, for ``isac-mission check`` and for the planner:
a trajectory that stays in Q^h is a proof, whichever it is. The witnesses are tried in order:
the grid route (cheap), the straight flight SF, then (when a hover point is given) the
fly-hover-fly FHF toward it, each checked slot by slot (Gamma_max(q[n]) >= Gamma, the speed and
acceleration limits by construction). So no design is refused where a benchmark flies: the
grid route alone can need more hops than a straight line (edges below V_max dt on a grid whose
step divides V_max dt give 2/3 of it along the line).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import numpy as np

from ..beams import Method, min_sensing_power
from ..errors import InfeasibleProblem, ScenarioError
from ..parallel import pmap
from ..model import dynamics
from ..model.scenario import Scenario


def _gamma_max_chunk(points: np.ndarray, sc: Scenario, method: str) -> np.ndarray:
    return np.array([min_sensing_power(sc, p, method).gamma_max for p in points])


def gamma_max_at(sc: Scenario, points: np.ndarray, *, method: Method = "fast",
                 workers: int | None = None, description: str = "Gamma_max map") -> np.ndarray:
    """Gamma_max (linear) at each location of ``points`` (G, 2) [m], across processes."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    n_chunks = max(1, min(len(points), 4 * (workers or 2), 64))
    chunks = np.array_split(points, n_chunks)
    fn = functools.partial(_gamma_max_chunk, sc=sc, method=method)
    parts = pmap(fn, chunks, workers=workers, description=description)
    return np.concatenate(parts) if parts else np.empty(0)


@dataclasses.dataclass(frozen=True, eq=False)
class GammaMap:
    """Gamma_max over the search grid.

    xs : (nx,) [m], ys : (ny,) [m], gamma_max : (ny, nx) linear, points : (ny*nx, 2) row-major
    """

    xs: np.ndarray
    ys: np.ndarray
    gamma_max: np.ndarray

    @property
    def points(self) -> np.ndarray:
        gx, gy = np.meshgrid(self.xs, self.ys)
        return np.column_stack([gx.ravel(), gy.ravel()])

    def feasible(self, gamma: float) -> np.ndarray:
        """Boolean (ny, nx) mask of Q^h for threshold ``gamma`` (linear)."""
        return self.gamma_max >= gamma if gamma > 0 else np.ones_like(self.gamma_max, bool)

    def best(self) -> tuple[np.ndarray, float]:
        """Location [m] and value of the largest Gamma_max on the grid."""
        i = int(np.argmax(self.gamma_max))
        return self.points[i], float(self.gamma_max.ravel()[i])


def gamma_max_map(sc: Scenario, step_m: float | None = None, *, method: Method = "fast",
                  workers: int | None = None) -> GammaMap:
    """Gamma_max on the scenario's search grid (``step_m`` overrides search.step_m)."""
    pts = sc.search_grid(step_m)
    xs = np.unique(pts[:, 0])
    ys = np.unique(pts[:, 1])
    g = gamma_max_at(sc, pts, method=method, workers=workers)
    return GammaMap(xs=xs, ys=ys, gamma_max=g.reshape(ys.size, xs.size))


def db(x: float) -> float:
    return 10.0 * math.log10(x) if x > 0 else -math.inf


@dataclasses.dataclass(frozen=True)
class FeasibilityReport:
    """What ``isac-mission check`` prints."""

    gamma_db: float
    feasible_fraction: float
    best_m: tuple[float, float]
    best_gamma_max_db: float
    start_gamma_max_db: float
    end_gamma_max_db: float
    start_feasible: bool
    end_feasible: bool
    reachable: bool | None
    hops_needed: int | None
    hops_available: int
    min_duration_s: float | None
    grid_points: int
    step_m: float
    witness: str | None = None

    def lines(self) -> list[str]:
        out = [
            f"sensing threshold Gamma = {self.gamma_db:.2f} dB",
            f"feasible fraction of the search area: {100 * self.feasible_fraction:.1f} % "
            f"of {self.grid_points} grid points (step {self.step_m:g} m)",
            f"best location ({self.best_m[0]:.1f}, {self.best_m[1]:.1f}) m with "
            f"Gamma_max = {self.best_gamma_max_db:.2f} dB",
            f"start: Gamma_max = {self.start_gamma_max_db:.2f} dB -> "
            f"{'feasible' if self.start_feasible else 'INFEASIBLE'}",
            f"end:   Gamma_max = {self.end_gamma_max_db:.2f} dB -> "
            f"{'feasible' if self.end_feasible else 'INFEASIBLE'}",
        ]
        if self.reachable is None:
            out.append("reachability: not checked (start or end infeasible)")
        elif self.reachable:
            by = {"grid route": "a grid route"}.get(self.witness, f"the {self.witness}")
            out.append(f"reachability: end reached in {self.hops_needed} of "
                       f"{self.hops_available} available steps by {by}")
        else:
            need = (f"about {self.min_duration_s:.1f} s" if self.min_duration_s is not None
                    else "no duration suffices: start and end lie in different feasible regions")
            out.append(f"reachability: end NOT reachable in {self.hops_available} steps; "
                       f"shortest feasible duration {need}")
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class Path:
    """Result of the FP2 search. ``points`` (H+1, 2) [m] from start to end, ``hops`` = H."""

    points: np.ndarray
    hops: int
    length_m: float


def feasible_graph_path(points: np.ndarray, start: np.ndarray, end: np.ndarray, max_step_m: float,
                        *, weighted: bool = False) -> Path | None:
    """Shortest path from ``start`` to ``end`` through ``points`` (the feasible grid Q^h).

    Edges join nodes closer than ``max_step_m`` (+ 1 mm). ``weighted=False`` minimises the
    number of hops (FP2 with N fixed); ``True`` minimises the length. None if unreachable.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path
    from scipy.spatial import cKDTree

    nodes = np.vstack([np.asarray(start, float), np.asarray(end, float),
                       np.asarray(points, float).reshape(-1, 2)])
    tree = cKDTree(nodes)
    pairs = tree.query_pairs(max_step_m + 1e-3, output_type="ndarray")
    if pairs.size == 0:
        return None if not np.allclose(start, end) else Path(nodes[:1], 0, 0.0)
    lengths = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1)
    weights = lengths if weighted else np.ones(len(pairs))
    weights = np.maximum(weights, 1e-9)
    n = len(nodes)
    G = csr_matrix((weights, (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    dist, pred = shortest_path(G, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        return None
    chain = [1]
    while chain[-1] != 0:
        chain.append(int(pred[chain[-1]]))
    chain.reverse()
    pts = nodes[chain]
    return Path(points=pts, hops=len(chain) - 1,
                length_m=float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()))


def check_scenario(sc: Scenario, *, gamma_map: GammaMap | None = None, method: Method = "fast",
                   workers: int | None = None,
                   hover_point: Callable[[], np.ndarray] | None = None
                   ) -> tuple[FeasibilityReport, GammaMap]:
    """The feasibility report of ``isac-mission check`` (FP3 over the grid, FP2 reachability).

    FP2 is :func:`reachability`, the planner's computation. ``hover_point`` gives the FHF
    witness its hover point; by default it is the ISAC P1 optimum the planner's FHF flies to
    (:func:`trajectory.planner.plan_hover_point`), computed only when neither the grid route
    nor the straight flight is a witness.
    """
    gm = gamma_map or gamma_max_map(sc, method=method, workers=workers)
    mask = gm.feasible(sc.gamma)
    best_q, best_g = gm.best()
    g_start = min_sensing_power(sc, sc.start_m, method).gamma_max
    g_end = min_sensing_power(sc, sc.end_m, method).gamma_max
    s_ok = sc.gamma <= g_start
    e_ok = sc.gamma <= g_end
    reachable = hops = min_dur = witness = None
    if s_ok and e_ok:
        if hover_point is None:
            def hover_point():
                from .trajectory.planner import plan_hover_point
                return plan_hover_point(sc, "isac", method, workers)
        fp = reachability(sc, gm, method, hover_point=hover_point)
        reachable, hops, witness = fp.reachable, fp.steps, fp.witness
        if not reachable:
            min_dur = shortest_feasible_duration(sc, gm.points[mask.ravel()], method)
    return FeasibilityReport(
        gamma_db=db(sc.gamma), feasible_fraction=float(mask.mean()),
        best_m=(float(best_q[0]), float(best_q[1])), best_gamma_max_db=db(best_g),
        start_gamma_max_db=db(g_start), end_gamma_max_db=db(g_end), start_feasible=bool(s_ok),
        end_feasible=bool(e_ok), reachable=reachable, hops_needed=hops,
        hops_available=sc.slots - 1, min_duration_s=min_dur, grid_points=int(mask.size),
        step_m=sc.search_step_m, witness=witness), gm


def shortest_feasible_duration(sc: Scenario, feasible_points: np.ndarray,
                               method: Method = "fast") -> float | None:
    """The shortest duration T (N fixed) for which FP2 has a grid-route or straight-flight
    witness (:func:`reachability` without the FHF), or None.

    ``feasible_points`` are Q^h's grid points (of an unpruned map: a longer T reaches further).
    None when no path connects start and end through them at the finest connectivity the grid
    expresses (edges up to the grid diagonal): then no duration suffices. Otherwise T is found by
    bisection between the duration at which the shortest such path fits at full speed (a lower
    bound) and a duration that has a witness (doubling), to 0.1 %; the returned T has a witness
    (the planner succeeds with it), so it is never below a duration that failed.
    """
    pts = np.asarray(feasible_points, dtype=float).reshape(-1, 2)
    link = max(sc.search_step_m * math.sqrt(2.0), sc.max_step_m)
    path = feasible_graph_path(pts, sc.start_m, sc.end_m, link, weighted=True)
    if path is None:
        return None
    n = max(sc.slots - 1, 1)
    if sc.max_accel_mps2 is not None:
        lo = sc.slots * dynamics.shortest_route_slot_s(path.points, n, sc.max_speed_mps,
                                                       sc.plan_accel_mps2)
    else:
        lo = path.length_m * sc.slots / (n * sc.max_speed_mps)
    gcache: dict = {}

    def ok(T: float) -> bool:
        scT = sc.replace(duration_s=T)
        return reachability(scT, pts, method, _gamma_cache=gcache).reachable

    lo = max(lo, 1e-9)
    hi = max(lo, sc.duration_s)
    try:
        for _ in range(12):
            if ok(hi):
                break
            lo, hi = hi, 2.0 * hi
        else:
            return None
    except ScenarioError:       # beyond the scenario's size limits (uav.duration_s / slots)
        return None
    while hi - lo > 1e-3 * hi:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def require_feasible_endpoints(sc: Scenario, method: Method = "fast") -> None:
    """Raise InfeasibleProblem naming the start or end point when it violates Gamma."""
    if sc.gamma <= 0:
        return
    for label, p in (("start", sc.start_m), ("end", sc.end_m)):
        res = min_sensing_power(sc, p, method)
        if res.gamma_max < sc.gamma:
            raise InfeasibleProblem(
                f"the {label} point ({p[0]:.1f}, {p[1]:.1f}) m (uav.{label}_m) violates the sensing "
                f"threshold Gamma = {db(sc.gamma):.2f} dB: its largest feasible Gamma is "
                f"{res.gamma_max_db:.2f} dB; lower radio.gamma_db or move the point",
                gamma_max=res.gamma_max, where_m=(float(p[0]), float(p[1])))


# ---------------------------------------------------------------------------------------------
# FP2 for the trajectory planner: reachable region, routes, slot checks
# ---------------------------------------------------------------------------------------------

def straight_steps(sc: Scenario) -> int:
    """Fewest steps from start to end along the straight line (rest to rest with an
    acceleration limit, :func:`dynamics.min_steps`; else ceil(L / (V_max dt)))."""
    L = float(np.linalg.norm(sc.end_m - sc.start_m))
    return dynamics.min_steps(L, sc.slot_s, sc.max_speed_mps, sc.plan_accel_mps2)


def speed_infeasible(sc: Scenario, what: str) -> InfeasibleProblem:
    L = float(np.linalg.norm(sc.end_m - sc.start_m))
    n = max(sc.slots - 1, 1)
    t_min = sc.slots * dynamics.shortest_slot_s(L, n, sc.max_speed_mps, sc.plan_accel_mps2)
    if sc.max_accel_mps2 is None:
        limit = f"of at most V_max dt = {sc.max_step_m:.2f} m"
        fix = "raise uav.duration_s or uav.max_speed_mps"
    else:
        limit = (f"from rest to rest at uav.max_speed_mps = {sc.max_speed_mps:g} m/s and "
                 f"uav.max_accel_mps2 = {sc.max_accel_mps2:g} m/s^2 (planned at "
                 f"{sc.plan_accel_mps2:.3g} m/s^2 for PX4's per-axis MPC_ACC_HOR)")
        fix = "raise uav.duration_s, uav.max_speed_mps or uav.max_accel_mps2"
    return InfeasibleProblem(
        f"{what}: the end ({sc.end_m[0]:.1f}, {sc.end_m[1]:.1f}) m is {L:.1f} m from the start, "
        f"more than the {sc.slots - 1} steps {limit} allow ({straight_steps(sc)} steps "
        f"needed); the shortest feasible duration is about {t_min:.1f} s "
        f"(uav.duration_s = {sc.duration_s:g} s): {fix}")


def require_reachable(sc: Scenario, what: str = "no feasible trajectory") -> None:
    """Raise InfeasibleProblem when the end is farther from the start than N - 1 steps allow."""
    if sc.slots == 1 and not np.array_equal(sc.start_m, sc.end_m):
        # one slot is q[1] = q^I = q^F (eqs 11, 12): no step at all, whatever the duration
        raise InfeasibleProblem(
            f"{what}: uav.slots = 1 leaves no step from uav.start_m ({sc.start_m[0]:g}, "
            f"{sc.start_m[1]:g}) to uav.end_m ({sc.end_m[0]:g}, {sc.end_m[1]:g}) m; use "
            f"uav.slots >= 2, the same start and end, or --mode hover")
    if sc.slots > 1 and straight_steps(sc) > sc.slots - 1:
        raise speed_infeasible(sc, what)


def _unique_rows(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keys = np.round(q, 9)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.sort(first)
    remap = {int(f): i for i, f in enumerate(order)}
    inv = np.array([remap[int(first[j])] for j in np.asarray(inverse).reshape(-1)])
    return q[order], inv


def slot_gamma_max(sc: Scenario, q: np.ndarray, method: Method = "fast") -> np.ndarray:
    """Gamma_max(q[n]) (linear) at every slot (repeated positions solved once)."""
    uq, inv = _unique_rows(np.asarray(q, dtype=float))
    g = np.array([min_sensing_power(sc, p, method).gamma_max for p in uq])
    return g[inv]


def graph_route(sc: Scenario, pts: np.ndarray, a, b, method: Method) -> np.ndarray | None:
    """Shortest-hop route a -> b through feasible points with steps <= V_max dt; nodes or None.

    Edges are kept strictly below V_max dt (the graph search adds 1 mm). When V_max dt is
    shorter than the grid step, edges of k V_max dt are used and split into k steps whose
    intermediate points must pass the FP4 check themselves (None otherwise).
    """
    V = sc.max_step_m
    link = V * (1 - 1e-9) - 1.001e-3
    k = 1
    if link < sc.search_step_m * (1 + 1e-9):
        k = int(math.ceil(sc.search_step_m * (1 + 1e-6) / link))
    path = feasible_graph_path(pts, np.asarray(a, float), np.asarray(b, float), k * link)
    if path is None:
        return None
    nodes = path.points
    if k > 1 and len(nodes) > 1:
        fine = [nodes[0]]
        for p0, p1 in zip(nodes[:-1], nodes[1:]):
            fine += [p0 + (p1 - p0) * (i / k) for i in range(1, k + 1)]
        nodes = np.array(fine)
        if sc.gamma > 0:
            mid = np.ones(len(nodes), bool)
            mid[::k] = False
            if np.any(slot_gamma_max(sc, nodes[mid], method) < sc.gamma):
                return None
    return nodes


def reachable_mask(sc: Scenario, points: np.ndarray) -> np.ndarray:
    """Points some trajectory can visit: |p - start| + |p - end| <= (N - 1) V_max dt."""
    pts = np.asarray(points, dtype=float)
    budget = max(sc.slots - 1, 0) * sc.max_step_m
    return (np.linalg.norm(pts - sc.start_m, axis=1) + np.linalg.norm(pts - sc.end_m, axis=1)
            <= budget * (1 + 1e-9) + 1e-6)


def passable_at_rest_ends(sc: Scenario, points: np.ndarray) -> np.ndarray:
    """Under ``max_accel_mps2``: points p (P, 2) a trajectory at rest at both ends can pass,
    |p - start| + |end - p| <= D_max(N - 1) (:func:`dynamics.max_distance_m` at the planned
    acceleration, the longest rest-to-rest flight in N - 1 steps: whatever its directions, a
    trajectory's k-th step is at most min(V, A dt min(k, N - k)) dt long, its speed ramping up
    from rest and down to rest by at most A dt per step, so its path is no longer);
    :func:`reachable_mask` without a limit."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    ok = reachable_mask(sc, pts)
    if sc.max_accel_mps2 is None:
        return ok
    budget = dynamics.max_distance_m(sc.slots - 1, sc.slot_s, sc.max_speed_mps,
                                     sc.plan_accel_mps2)
    return ok & (np.linalg.norm(pts - sc.start_m, axis=1) + np.linalg.norm(pts - sc.end_m, axis=1)
                 <= budget * (1 + 1e-6) + 1e-6)


def plan_gamma_map(sc: Scenario, *, method: Method = "fast",
                   workers: int | None = None) -> tuple[GammaMap, bool]:
    """The Gamma_max map one plan needs: only grid points inside the reachable ellipse
    (:func:`reachable_mask`) are evaluated, the others are set to 0 (infeasible for any
    Gamma > 0), which does not change FP2 or the graph paths. Under an acceleration limit
    only the points a trajectory at rest at both ends can pass (:func:`passable_at_rest_ends`;
    paper_px4: 141 of the ellipse's 435): a grid route flown rest to rest per leg within N - 1
    steps passes such points only (its length is at most D_max(N - 1)), so no route that fits
    is lost; the shortest-hop route among them may fit where one through all points did not.
    Returns (map, pruned)."""
    pts = sc.search_grid()
    reach = passable_at_rest_ends(sc, pts)
    if reach.all():
        return gamma_max_map(sc, method=method, workers=workers), False
    g = np.zeros(len(pts))
    if reach.any():
        g[reach] = gamma_max_at(sc, pts[reach], method=method, workers=workers)
    xs, ys = np.unique(pts[:, 0]), np.unique(pts[:, 1])
    return GammaMap(xs=xs, ys=ys, gamma_max=g.reshape(ys.size, xs.size)), True


@dataclasses.dataclass(frozen=True, eq=False)
class Reachability:
    """FP2's answer (:func:`reachability`).

    witness : "grid route" | "straight flight" | "fly-hover-fly" | None (not reachable)
    steps : steps the witness flies (the grid route's :func:`route_steps`; a trajectory's moving
        steps), or, without a witness, the grid route's steps (None: no grid route at all)
    available : N - 1
    route : the grid route's nodes start -> end (None when there is none)
    trajectory : (N, 2) slot positions of a benchmark witness (None for the grid route)
    feasible_points : the grid points of Q^h inside the reachable ellipse (:func:`reachable_mask`)
    left_feasible_set : the benchmark trajectories tried that fly but leave Q^h
    """

    witness: str | None
    steps: int | None
    available: int
    route: np.ndarray | None
    trajectory: np.ndarray | None
    feasible_points: np.ndarray
    left_feasible_set: tuple = ()

    @property
    def reachable(self) -> bool:
        return self.witness is not None


def _moving_steps(q: np.ndarray) -> int:
    return int(np.count_nonzero(np.linalg.norm(np.diff(q, axis=0), axis=1) > 1e-9))


def _slots_feasible(sc: Scenario, q: np.ndarray, method: Method, cache: dict | None) -> bool:
    """Gamma_max(q[n]) >= Gamma at every slot (``cache``: position -> Gamma_max)."""
    if sc.gamma <= 0:
        return True
    if cache is None:
        return bool(np.all(slot_gamma_max(sc, q, method) >= sc.gamma))
    for p in np.asarray(q, dtype=float):
        key = tuple(np.round(p, 9))
        if key not in cache:
            cache[key] = min_sensing_power(sc, p, method).gamma_max
        if cache[key] < sc.gamma:
            return False
    return True


def reachability(sc: Scenario, gm, method: Method = "fast", *,
                 hover_point: Callable[[], np.ndarray] | None = None,
                 _gamma_cache: dict | None = None) -> Reachability:
    """FP2 (section III-B), the one computation of ``check`` and the planner; never raises.

    ``gm`` is a :class:`GammaMap` (pruned or not) or the feasible grid points (G, 2). Only the
    points inside the reachable ellipse are used, so a pruned and a full map give the same
    answer. Witnesses, in order: the shortest-hop grid route (:func:`graph_route`) if it fits
    into N - 1 steps; else the straight flight SF (``straight_trajectory``: constant speed, or
    accelerate-cruise-brake under ``max_accel_mps2``) if every slot is in Q^h; else, when
    ``hover_point()`` is given (called only then), FHF toward it likewise.
    """
    from .trajectory.initial import fly_hover_fly_trajectory, straight_trajectory
    pts = gm.points[gm.feasible(sc.gamma).ravel()] if isinstance(gm, GammaMap) else \
        np.asarray(gm, dtype=float).reshape(-1, 2)
    inside = pts[reachable_mask(sc, pts)]
    available = sc.slots - 1
    nodes = graph_route(sc, inside, sc.start_m, sc.end_m, method)
    steps = None if nodes is None else route_steps(sc, nodes)
    if nodes is not None and steps <= available:
        return Reachability(witness="grid route", steps=steps, available=available, route=nodes,
                            trajectory=None, feasible_points=inside)
    # not within reach: the route through all the points says how many steps it would need
    nodes = graph_route(sc, pts, sc.start_m, sc.end_m, method) if len(inside) < len(pts) \
        else nodes
    steps = None if nodes is None else route_steps(sc, nodes)
    found = dict(steps=steps, available=available, route=nodes, feasible_points=inside)
    candidates = [("straight flight", lambda: straight_trajectory(sc))]
    if hover_point is not None:
        candidates.append(("fly-hover-fly",
                           lambda: fly_hover_fly_trajectory(sc, hover_point())[0]))
    left = []
    for name, make in candidates:
        try:
            q = make()
        except InfeasibleProblem:       # the end is too far for any trajectory at this speed
            break
        if _slots_feasible(sc, q, method, _gamma_cache):
            found["steps"] = _moving_steps(q)
            return Reachability(witness=name, trajectory=q, left_feasible_set=tuple(left), **found)
        left.append(name)
    return Reachability(witness=None, trajectory=None, left_feasible_set=tuple(left), **found)


def require_reachable_fp2(sc: Scenario, gm: GammaMap, method: Method, *,
                          hover_point: Callable[[], np.ndarray] | None = None,
                          full_map: Callable[[], GammaMap] | None = None) -> Reachability:
    """:func:`reachability`, raising InfeasibleProblem with the steps and the shortest feasible
    duration when there is no witness. ``full_map()`` gives the unpruned map for that duration
    when ``gm`` was pruned to the reachable ellipse."""
    fp = reachability(sc, gm, method, hover_point=hover_point)
    if fp.reachable:
        return fp
    full = full_map() if full_map is not None else gm
    if full is not gm:       # the same verdict; the steps a route would need, beyond reach
        fp = reachability(sc, full, method, hover_point=hover_point)
    t_min = shortest_feasible_duration(sc, full.points[full.feasible(sc.gamma).ravel()], method)
    available = fp.available
    how = (f"of at most {sc.max_step_m:.2f} m" if sc.max_accel_mps2 is None else
           f"flown rest to rest per leg at uav.max_accel_mps2 = {sc.max_accel_mps2:g} m/s^2 "
           f"(planned at {sc.plan_accel_mps2:.3g})")
    need = (f"the shortest feasible grid path needs {fp.steps} steps {how}, {available} are "
            f"available" if fp.route is not None else
            "no feasible grid path connects them at this speed")
    if fp.left_feasible_set:
        need += f" (the {' and the '.join(fp.left_feasible_set)} leave the feasible set)"
    dur = (f"the shortest feasible duration is about {t_min:.1f} s (uav.duration_s = "
           f"{sc.duration_s:g} s): raise uav.duration_s or uav.max_speed_mps"
           + (" or uav.max_accel_mps2" if sc.max_accel_mps2 is not None else "")
           if t_min is not None else
           "no duration suffices: start and end lie in different feasible regions "
           "(lower radio.gamma_db)")
    raise InfeasibleProblem(
        f"no feasible trajectory: start ({sc.start_m[0]:.1f}, {sc.start_m[1]:.1f}) m and end "
        f"({sc.end_m[0]:.1f}, {sc.end_m[1]:.1f}) m cannot be connected inside the feasible "
        f"set of Gamma = {db(sc.gamma):.2f} dB in {available} steps: {need}; {dur}",
        gamma_max=None, where_m=None)


def fp2_route(sc: Scenario, gm: GammaMap, method: Method,
              full_map=None) -> tuple[np.ndarray, np.ndarray | None]:
    """FP2 (:func:`require_reachable_fp2`): (feasible grid points, grid route nodes or None)."""
    fp = require_reachable_fp2(sc, gm, method, full_map=full_map)
    return fp.feasible_points, fp.route


def route_steps(sc: Scenario, nodes: np.ndarray) -> int:
    """Steps the route ``nodes`` needs: one per hop (kinematic), or every straight leg flown rest
    to rest with a pause at each corner under an acceleration limit (:mod:`dynamics`)."""
    if sc.max_accel_mps2 is None:
        return len(nodes) - 1
    return dynamics.route_steps(nodes, sc.slot_s, sc.max_speed_mps, sc.plan_accel_mps2)


def require_feasible_slots(sc: Scenario, q: np.ndarray, method: Method, what: str) -> None:
    if sc.gamma <= 0:
        return
    g = slot_gamma_max(sc, q, method)
    bad = np.flatnonzero(g < sc.gamma)
    if bad.size:
        n = int(bad[np.argmin(g[bad])])
        raise InfeasibleProblem(
            f"{what}: slot {n + 1} at ({q[n, 0]:.1f}, {q[n, 1]:.1f}) m violates the sensing "
            f"threshold Gamma = {db(sc.gamma):.2f} dB (its largest feasible Gamma is "
            f"{db(g[n]):.2f} dB; {bad.size} of {len(q)} slots are infeasible)",
            gamma_max=float(g[n]), where_m=(float(q[n, 0]), float(q[n, 1])))
