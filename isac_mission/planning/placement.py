"""Quasi-stationary UAV (P1): 2D search over the deployment location (paper section IV).

(P1) = max over q of the (P3) optimum at q. The search:

1. a coarse grid (``coarse_factor`` x the scenario's ``search.step_m``) over the search area;
   each location is first screened with the sensing-only SDP (Gamma_max(q) < Gamma means
   infeasible, skipped), then beams are optimised from the same cold start everywhere, to a
   looser tolerance (``COARSE_RTOL``): warm starts would make the ranking depend on the order
   in which locations are visited (the SCA keeps the neighbour's set of served users), and
   symmetric layouts would lose one of their mirror-image optima;
2. refinement: the best ``candidates`` coarse points, plus any within 0.1 % of the best,
   are each improved by a compass search whose spacing halves down to ``search.step_m``,
   so results land on the ``step_m`` lattice. Its evaluations start cold too unless
   ``warm_refinement=True`` (warm-started from the current centre's beams). Measured on
   paper.toml (benchmarks/RESULTS.md): warm starts save only ~2 of ~11 SCA iterations, and at
   8 of 50 random locations a warm start from a 20 m neighbour ends in a different local
   optimum (6 worse, by up to 18 %), because the SCA keeps the neighbour's served users; the
   P1 search with cold refinement finds the same optima in less CPU time. Neighbours are
   compared at ``COARSE_RTOL`` too; the winners are then solved to the full tolerance.
   With cold starts the starts are refined one after the other (the 8 neighbours of a step in
   parallel) sharing one cache of solves, the coarse ones included; a point and its mirror
   image share an entry (on paper.toml three of the four starts climb to the same point:
   79 -> 21 refinement solves);
3. the polish below the grid (:func:`_polish`): quasi-Newton ascent along the value's
   gradient with the sensing multipliers, then a multi-start check of the 1 m grid about the
   result that restarts the ascent in a better local optimum of the beam problem;
4. every refined optimum within ``OPTIMA_RTOL`` of the best and at a distinct location is
   reported: symmetric layouts give both mirror-image optima (``Solution.hover_optima``).

``exhaustive=True`` evaluates every point of the ``step_m`` grid instead.

Large arrays (``screen_steps``; by default from :data:`SCREEN_FROM_M` antennas on): every
location costs seconds there (benchmarks/RESULTS.md "Large arrays"), so step 1 becomes a
screen: every coarse point gets only ``screen_steps`` SCA iterations from the same cold start
(a deterministic prefix of the cold run, so the ranking still does not depend on the order),
the best :data:`SCREEN_KEEP` are continued from there to ``COARSE_RTOL``, and on a symmetric
layout a start (or an optimum to polish) whose mirror image ranks higher is left to the mirror
evaluation at the end, which re-solves every optimum's image anyway. Measured against the full
search at M = 12 in benchmarks/RESULTS.md ("Large arrays (issue 17)").
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from typing import Callable

import numpy as np

from ..beams import (BEAM_DESIGNS, BeamResult, Design, Method, infeasible_here,
                         min_sensing_power, optimize_beams)
from ..errors import InfeasibleProblem
from ..parallel import default_workers, pmap
from ..model.scenario import Scenario
from ..solution import HoverOptima, Solution

log = logging.getLogger(__name__)

#: SCA tolerance of the coarse stage (ranking only; refinement uses the full tolerance).
COARSE_RTOL = 1e-3
#: Optima whose objective is within this relative distance of the best are all reported.
OPTIMA_RTOL = 2e-3
#: The polish (continuous pattern search below the grid step) stops below this step [m] ...
POLISH_TOL_M = 0.1
#: ... and a move must gain more than this (relative) to count as an improvement.
POLISH_RTOL = 1e-6
#: A mirror pair of optima nearer than the distinct-optimum distance is two optima when the
#: objective half-way is lower than both by more than this (relative to the best) ...
SADDLE_RTOL = 1e-4
#: ... and an image within this distance [m] of its original is the same optimum.
IMAGE_MIN_M = 1.0
#: P1 plans every design the per-location beams know.
HOVER_DESIGNS = BEAM_DESIGNS
#: From this many antennas on, the coarse stage screens (see the module docstring) ...
SCREEN_FROM_M = 24
#: ... with this many SCA iterations per coarse point ...
SCREEN_STEPS = 2
#: ... and continues this many of the best screened points to COARSE_RTOL; the best
#: SCREEN_CANDIDATES of those (one of each mirror pair) are refined.
SCREEN_KEEP = 6
SCREEN_CANDIDATES = 2


@dataclasses.dataclass(frozen=True, eq=False)
class Evaluation:
    """One location of the search: objective (-inf if infeasible) and the beams found there."""

    q: np.ndarray
    objective: float
    gamma_max: float
    beams: BeamResult | None


def evaluate_location(sc: Scenario, q, design: Design, method: Method,
                      warm: tuple[np.ndarray, np.ndarray] | None = None,
                      rtol: float | None = None, max_iter: int | None = None) -> Evaluation:
    """The (P3) optimum at q (or Gamma_max(q) for sensing-only); -inf when infeasible.
    ``max_iter`` caps the SCA iterations (the screen of large arrays)."""
    q = np.asarray(q, dtype=float)
    sens = None
    gmax = math.inf
    if design == "sensing-only" or (design == "isac" and sc.gamma > 0):
        sens = min_sensing_power(sc, q, method)
        gmax = sens.gamma_max
        if design == "isac" and gmax < sc.gamma:
            return Evaluation(q=q, objective=-math.inf, gamma_max=gmax, beams=None)
    kw = {} if rtol is None else {"rtol": rtol}
    if max_iter is not None:
        kw["max_iter"] = max_iter
    res = optimize_beams(sc, q, method=method, design=design, warm=warm, sensing=sens, **kw)
    return Evaluation(q=q, objective=res.objective, gamma_max=gmax, beams=res)


def _evaluate_points(points: np.ndarray, sc: Scenario, design: Design, method: Method,
                     rtol: float | None, max_iter: int | None = None) -> list[Evaluation]:
    return [evaluate_location(sc, p, design, method, rtol=rtol, max_iter=max_iter)
            for p in points]


def _continue(ev: Evaluation, sc: Scenario, design: Design, method: Method,
              rtol: float | None) -> Evaluation:
    """A screened point's SCA continued from its beams to ``rtol``."""
    warm = (ev.beams.w, ev.beams.R) if design != "sensing-only" else None
    return evaluate_location(sc, ev.q, design, method, warm, rtol=rtol)


def _drop_mirrored(evals: list[Evaluation], axes: list[tuple[str, float]],
                   sc: Scenario) -> list[Evaluation]:
    """``evals`` (best first) without those whose mirror image (about any axis or both)
    comes earlier in the list: the final mirror evaluation re-solves every image."""
    if not axes:
        return list(evals)
    out: list[Evaluation] = []
    for e in evals:
        images = [p for p, _ in mirror_candidates(sc, [e], axes)]
        if not any(np.linalg.norm(p - o.q) <= 1e-6 for p in images for o in out):
            out.append(e)
    return out


def _evaluate_many(points: list, sc: Scenario, design: Design, method: Method, warm,
                   rtol: float | None, workers) -> list[Evaluation]:
    """evaluate_location at every point, across the worker processes."""
    fn = functools.partial(evaluate_location, sc, design=design, method=method, warm=warm,
                           rtol=rtol)
    return pmap(fn, points, workers=workers, description="P1 neighbours")


def _compass_search(start: Evaluation, sc: Scenario, design: Design, method: Method,
                    spacing_m: float, min_spacing_m: float,
                    within: Callable[[np.ndarray], np.ndarray] | None = None,
                    warm_starts: bool = True, parallel: bool = False,
                    workers: int | None = None) -> tuple[Evaluation, int]:
    """Compass search from ``start``: try the 8 neighbours at ``spacing_m``, move to a better
    one, halve the spacing when none is better, stop below ``min_spacing_m``.

    ``parallel``: the 8 neighbours of the centre are evaluated at once across ``workers``
    processes and the search moves to the best improving one (sequentially it moves to the
    first improving one and carries on from there)."""
    if parallel:
        return _compass_parallel(start, sc, design, method, spacing_m, min_spacing_m, within,
                                 warm_starts, workers)
    best = start
    h = spacing_m
    evaluated = 0
    seen: dict[tuple, Evaluation] = {}
    lo = np.array([sc.search_x_m[0], sc.search_y_m[0]])
    hi = np.array([sc.search_x_m[1], sc.search_y_m[1]])
    while h >= min_spacing_m - 1e-9:
        moved = False
        warm = ((best.beams.w, best.beams.R) if warm_starts and best.beams is not None
                and design != "sensing-only" else None)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                p = best.q + h * np.array([dx, dy])
                if np.any(p < lo - 1e-9) or np.any(p > hi + 1e-9):
                    continue
                if within is not None and not within(p[None, :])[0]:
                    continue
                key = (round(p[0], 6), round(p[1], 6))
                ev = seen.get(key)
                if ev is None:
                    ev = evaluate_location(sc, p, design, method, warm, rtol=COARSE_RTOL)
                    seen[key] = ev
                    evaluated += 1
                if ev.objective > best.objective * (1 + 1e-9) + 1e-12:
                    best, moved = ev, True
        if not moved:
            h /= 2.0
    return best, evaluated


def _neighbours(sc: Scenario, centre: np.ndarray, h: float, within, diagonal_unit: bool
                ) -> list[np.ndarray]:
    """The 8 compass/diagonal points at spacing h (diagonals at distance h if
    ``diagonal_unit``, else at h sqrt 2) inside the search area and ``within``."""
    lo = np.array([sc.search_x_m[0], sc.search_y_m[0]])
    hi = np.array([sc.search_x_m[1], sc.search_y_m[1]])
    out = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            if dx == 0 and dy == 0:
                continue
            d = np.array([dx, dy], float)
            p = centre + h * (d / np.linalg.norm(d) if diagonal_unit else d)
            if np.any(p < lo - 1e-9) or np.any(p > hi + 1e-9):
                continue
            if within is not None and not within(p[None, :])[0]:
                continue
            out.append(p)
    return out


def _compass_parallel(start: Evaluation, sc: Scenario, design: Design, method: Method,
                      spacing_m: float, min_spacing_m: float, within, warm_starts: bool,
                      workers, cache: "_Cache | None" = None) -> tuple[Evaluation, int]:
    """``cache``: cold evaluations shared between searches (several starts climb the same hill;
    on a symmetric layout a point and its mirror image share one solve); only without warm
    starts, whose values depend on the path."""
    best, h, evaluated = start, spacing_m, 0
    if cache is None or warm_starts:
        cache = _Cache(sc, [])
    while h >= min_spacing_m - 1e-9:
        warm = ((best.beams.w, best.beams.R) if warm_starts and best.beams is not None
                and design != "sensing-only" else None)
        pts = _neighbours(sc, best.q, h, within, diagonal_unit=False)
        new, keys = [], set()
        for p in pts:
            k = cache.key(p)
            if cache.get(p) is None and k not in keys:
                new.append(p)
                keys.add(k)
        for p, ev in zip(new, _evaluate_many(new, sc, design, method, warm, COARSE_RTOL,
                                             workers)):
            cache.put(ev)
        evaluated += len(new)
        cand = max((cache.get(p) for p in pts), key=lambda e: e.objective, default=None)
        if cand is not None and cand.objective > best.objective * (1 + 1e-9) + 1e-12:
            best = cand
        else:
            h /= 2.0
    return best, evaluated


class _Cache:
    """Evaluations by location, a point and its mirror images (``axes``) under one key; an
    image's entry is returned at the asked point without its beams (the value is the same:
    the mirrored beams give the mirror point exactly the same rates)."""

    def __init__(self, sc: Scenario, axes: list[tuple[str, float]]) -> None:
        self._refl = []
        for name, c in axes:
            self._refl.append((0 if name == "x" else 1, c))
        self._d: dict[tuple, Evaluation] = {}

    def _images(self, p: np.ndarray) -> list[np.ndarray]:
        out = [np.asarray(p, float)]
        for i, c in self._refl:
            out += [_reflect(o, i, c) for o in out]
        return out

    def key(self, p) -> tuple:
        return min((round(float(o[0]), 6), round(float(o[1]), 6)) for o in self._images(p))

    def get(self, p) -> Evaluation | None:
        ev = self._d.get(self.key(p))
        if ev is None or np.linalg.norm(ev.q - p) <= 1e-6:
            return ev
        return Evaluation(q=np.asarray(p, float), objective=ev.objective,
                          gamma_max=ev.gamma_max, beams=None)

    def put(self, ev: Evaluation) -> None:
        self._d.setdefault(self.key(ev.q), ev)


def _refine(start: Evaluation, sc: Scenario, design: Design, method: Method,
            spacing_m: float, within=None, warm_starts: bool = True, parallel: bool = False,
            workers: int | None = None) -> tuple[Evaluation, int]:
    return _compass_search(start, sc, design, method, spacing_m, sc.search_step_m, within,
                           warm_starts, parallel, workers)


def _value_gradient(sc: Scenario, ev: Evaluation, design: Design) -> np.ndarray | None:
    """dV/dq (2,) [bps/Hz per m] of the value with re-optimised beams at ``ev``: the fixed-beam
    gradient (eqs 26-36) plus the sensing multipliers' term (envelope theorem with the active
    constraints, :func:`gradients.sensing_multiplier_grad`). None for sensing-only (its value,
    a minimum over the sensing points, has no such gradient)."""
    from .trajectory.gradients import sensing_multiplier_grad, slot_objective_and_grad
    b = ev.beams
    if design == "sensing-only" or b is None:
        return None
    q, w, R = ev.q[None], b.w[None], b.R[None]
    _, g = slot_objective_and_grad(sc, q, w, R)
    if design == "isac" and sc.gamma > 0 and b.sensing_dual is not None:
        g = g + sensing_multiplier_grad(sc, q, w, R, np.asarray(b.sensing_dual)[None], sc.gamma)
    return g[0]


def _evaluate_start(item, sc: Scenario, design: Design, method: Method) -> Evaluation:
    """evaluate_location at ``item = (point, warm beams or None)`` (picklable for pmap)."""
    p, warm = item
    return evaluate_location(sc, p, design, method, warm)


def _evaluate_starts(items: list, sc: Scenario, design: Design, method: Method, parallel: bool,
                     workers) -> list[Evaluation]:
    fn = functools.partial(_evaluate_start, sc=sc, design=design, method=method)
    if parallel:
        return pmap(fn, items, workers=workers, description="P1 polish")
    return [fn(it) for it in items]


def _inside(sc: Scenario, p: np.ndarray, within) -> bool:
    lo = np.array([sc.search_x_m[0], sc.search_y_m[0]])
    hi = np.array([sc.search_x_m[1], sc.search_y_m[1]])
    if np.any(p < lo - 1e-9) or np.any(p > hi + 1e-9):
        return False
    return within is None or bool(within(p[None, :])[0])


def _better(ev: Evaluation, than: Evaluation) -> bool:
    return ev.objective > than.objective * (1 + POLISH_RTOL)


def _gradient_ascent(best: Evaluation, sc: Scenario, design: Design, method: Method, h: float,
                     tol_m: float, within, parallel: bool, workers) -> tuple[Evaluation, int, float]:
    """Quasi-Newton ascent on V(q) (BFGS in 2D on the gradient of :func:`_value_gradient`,
    which every solve gives for free): from the centre, the points at t = 1 and t = 1/2 of the
    quasi-Newton step d (|d| at most ``h``; the first step is along the gradient at length h),
    warm-started from the centre's beams (a sub-step move keeps its served users); move to the
    better improving one and update the inverse-Hessian model, else shrink the step by 4;
    stop when the step falls below ``tol_m``. Steepest ascent zigzags on the anisotropic V
    (twice the solves on quick.toml). Returns (best, evaluations, the shortest step tried [m])."""
    n, last, cap = 0, h, h
    g = _value_gradient(sc, best, design)
    H = None
    t = 1.0
    while True:
        gn = float(np.linalg.norm(g)) if g is not None else 0.0
        if not np.isfinite(gn) or gn <= 1e-12:
            break
        if H is None:
            H = np.eye(2) * (cap / gn)
        d = H @ g
        dn = float(np.linalg.norm(d))
        if dn > cap:
            d, dn = d * (cap / dn), cap
        if t * dn < tol_m:
            last = min(last, t * dn)
            break
        warm = (best.beams.w, best.beams.R)
        steps = [s for s in (t, t / 2) if _inside(sc, best.q + s * d, within)]
        if not steps:
            t /= 4.0
            continue
        evs = _evaluate_starts([(best.q + s * d, warm) for s in steps], sc, design, method,
                               parallel and len(steps) > 1, workers)
        n += len(evs)
        last = min(last, min(steps) * dn)
        cand = max((e for e in evs if _better(e, best) and e.beams is not None),
                   key=lambda e: e.objective, default=None)
        if cand is None:
            t /= 4.0
            continue
        g_new = _value_gradient(sc, cand, design)
        sv, yv = cand.q - best.q, -(g_new - g)      # BFGS on -V (a minimisation)
        sy = float(sv @ yv)
        if sy > 1e-12 * float(np.linalg.norm(sv) * np.linalg.norm(yv)):
            rho = 1.0 / sy
            V = np.eye(2) - rho * np.outer(sv, yv)
            H = V @ H @ V.T + rho * np.outer(sv, sv)
        best, g, t = cand, g_new, 1.0
    return best, n, last


def _grid_check(best: Evaluation, sc: Scenario, design: Design, method: Method, ring_m: float,
                within, parallel: bool, workers) -> tuple[Evaluation, int]:
    """Multi-start around the polished point: the 3 x 3 grid of spacing ``ring_m`` about it
    (the centre included) solved from the cold start, and the centre from the beams of every
    grid point better than it; returns the best of all (and the number of solves). The cold
    start ends in different local optima of the beam problem (different served users) metres
    apart, so a neighbour's basin can be better at the centre itself. (From the centre's own
    beams the grid points stay in its basin, where the ascent has converged.)"""
    pts = [best.q + ring_m * np.array([dx, dy], float) for dx in (-1, 0, 1) for dy in (-1, 0, 1)
           if (dx, dy) != (0, 0)]
    pts = [p for p in pts if _inside(sc, p, within)]
    items = [(best.q, None)] + [(p, None) for p in pts]
    evs = _evaluate_starts(items, sc, design, method, parallel, workers)
    n = len(evs)
    cross = [(best.q, (e.beams.w, e.beams.R)) for e in evs[: 1 + len(pts)]
             if e.beams is not None and e.objective > best.objective * (1 + POLISH_RTOL)]
    if cross:       # the centre from the better basins' beams
        evs += _evaluate_starts(cross, sc, design, method, parallel, workers)
        n += len(cross)
    for ev in evs:
        if np.isfinite(ev.objective) and _better(ev, best):
            best = ev
    return best, n


#: The polish's final multi-start grid (:func:`_grid_check`): spacing [m] and a safety bound on
#: how many times the ascent may restart from a better grid point. The polish ends at a grid
#: check that finds nothing better, so the bound is not a tolerance: each restart gains more
#: than POLISH_RESTART_RTOL. On a ridge that the ascent cannot follow (paper.toml hover,
#: M = 28: V rises along a diagonal, falls along both axes) every restart moves about 1 m, and
#: a bound of 3 stopped 3 m short of the top, 0.15 % below it (benchmarks/RESULTS.md, seventh
#: session); 7 restarts reached it.
POLISH_GRID_M = 1.0
POLISH_RESTARTS = 20
#: ... when the grid's best beats the ascent's end by more than this (relative; the SCA's
#: tolerance is 1e-5, the goal of issue 16 is 5e-4).
POLISH_RESTART_RTOL = 1e-4


def _polish(start: Evaluation, sc: Scenario, design: Design, method: Method, spacing_m: float,
            within=None, tol_m: float | None = None, parallel: bool = False,
            workers: int | None = None) -> tuple[Evaluation, int, float]:
    """Continuous local search below the grid step (not restricted to any lattice), solved to
    the full SCA tolerance: steepest ascent on the value V(q) with re-optimised beams, along
    its gradient with the sensing multipliers (:func:`_gradient_ascent`), from step
    ``spacing_m`` down to ``tol_m`` (default :data:`POLISH_TOL_M`); then a multi-start
    :func:`_grid_check` of spacing :data:`POLISH_GRID_M` about the result (cold starts, the
    centre's beams at the grid points and the grid points' beams at the centre); if it finds
    a better point (another local optimum of the beam problem, or a ridge the ascent could not
    follow), the ascent restarts there, and the grid is checked again about its end, until a
    check finds nothing better (at most :data:`POLISH_RESTARTS` restarts; reaching that bound
    is logged as a warning). Sensing-only (no gradient): the compass search of
    :func:`_polish_compass`. Returns (best, evaluations, final step [m]).

    Infeasible points (Gamma_max < Gamma, outside the search area or ``within``) are skipped.
    ``parallel``: the trial points are evaluated across ``workers`` processes (same result).
    """
    tol_m = POLISH_TOL_M if tol_m is None else tol_m
    if start.beams is None or not np.isfinite(start.objective):
        return start, 0, float(spacing_m)
    if design == "sensing-only":
        return _polish_compass(start, sc, design, method, spacing_m, within, tol_m, parallel,
                               workers)
    best, n, h = _gradient_ascent(start, sc, design, method, float(spacing_m), tol_m, within,
                                  parallel, workers)
    final = h
    restarts = 0
    while True:
        checked, k = _grid_check(best, sc, design, method, POLISH_GRID_M, within, parallel,
                                 workers)
        n += k
        if checked.objective <= best.objective * (1 + POLISH_RESTART_RTOL):
            best = checked      # within the SCA's own tolerance: no new basin to climb
            break
        if restarts == POLISH_RESTARTS:
            log.warning("P1 polish: the 1 m grid about q=%s still gains %.3g %% after %d "
                        "restarts; stopping there", checked.q,
                        100 * (checked.objective / best.objective - 1), restarts)
            best = checked
            break
        best, k, final = _gradient_ascent(checked, sc, design, method, POLISH_GRID_M, tol_m,
                                          within, parallel, workers)
        n += k
        restarts += 1
    return best, n, final


def _polish_compass(start: Evaluation, sc: Scenario, design: Design, method: Method,
                    spacing_m: float, within=None, tol_m: float | None = None,
                    parallel: bool = False,
                    workers: int | None = None) -> tuple[Evaluation, int, float]:
    """Continuous pattern search below the grid step: the 8 compass/diagonal neighbours at
    spacing h (not restricted to any lattice), solved to the full SCA tolerance and warm-started
    from the centre's beams (a sub-metre move keeps the served users); move to the best improving
    one, halve h when none improves by more than ``POLISH_RTOL`` (relative), stop when h falls
    below ``tol_m`` (default :data:`POLISH_TOL_M`). Returns (best, evaluations, final h [m]).
    """
    tol_m = POLISH_TOL_M if tol_m is None else tol_m
    best, h, n = start, float(spacing_m), 0
    if best.beams is None or not np.isfinite(best.objective):
        return best, 0, h
    while h >= tol_m:
        warm = (best.beams.w, best.beams.R) if design != "sensing-only" else None
        pts = _neighbours(sc, best.q, h, within, diagonal_unit=True)
        if parallel:
            evs = _evaluate_many(pts, sc, design, method, warm, None, workers)
        else:
            evs = [evaluate_location(sc, p, design, method, warm) for p in pts]
        n += len(evs)
        cand = None
        for ev in evs:      # the first of equals wins
            if ev.objective > best.objective * (1 + POLISH_RTOL) and (
                    cand is None or ev.objective > cand.objective):
                cand = ev
        if cand is not None:
            best = cand
        else:
            h /= 2.0
    return best, n, h * 2.0


def mirror_axes(sc: Scenario, atol_m: float = 1e-6) -> list[tuple[str, float]]:
    """The axes ("x", c) (the line x = c) or ("y", c) about which the layout is symmetric.

    Symmetric means: the reflection maps the users onto users of the same weight, the sensing
    points onto sensing points, {start, end} onto itself and the search area onto itself. The
    candidate axis is the centre of the search area.
    """
    out = []
    for i, name in enumerate(("x", "y")):
        area = sc.search_x_m if i == 0 else sc.search_y_m
        c = 0.5 * (area[0] + area[1])
        if _user_permutation(sc, i, c, atol_m) is None:
            continue
        if not _maps_onto(sc.targets_m, i, c, atol_m):
            continue
        if not _maps_onto(np.array([sc.start_m, sc.end_m]), i, c, atol_m):
            continue
        out.append((name, float(c)))
    return out


def _reflect(p: np.ndarray, axis: int, c: float) -> np.ndarray:
    r = np.array(p, dtype=float, copy=True)
    r[..., axis] = 2.0 * c - r[..., axis]
    return r


def _maps_onto(pts: np.ndarray, axis: int, c: float, atol_m: float) -> bool:
    r = _reflect(pts, axis, c)
    dist = np.linalg.norm(r[:, None, :] - pts[None, :, :], axis=-1)
    return bool(np.all(dist.min(axis=1) <= atol_m))


def _user_permutation(sc: Scenario, axis: int, c: float, atol_m: float) -> np.ndarray | None:
    """perm with reflect(user k) = user perm[k] (same weight), or None."""
    r = _reflect(sc.users_m, axis, c)
    dist = np.linalg.norm(r[:, None, :] - sc.users_m[None, :, :], axis=-1)
    perm = dist.argmin(axis=1)
    if np.any(dist[np.arange(len(perm)), perm] > atol_m) or len(set(perm.tolist())) != len(perm):
        return None
    if not np.allclose(sc.alpha[perm], sc.alpha):
        return None
    return perm


def mirror_candidates(sc: Scenario, optima: list[Evaluation],
                      axes: list[tuple[str, float]]) -> list[tuple[np.ndarray, tuple | None]]:
    """Mirror images of every optimum (:func:`mirror_images` of its point and beams)."""
    out = []
    for ev in optima:
        b = ev.beams
        out += mirror_images(sc, ev.q, None if b is None else b.w, None if b is None else b.R,
                             None if b is None else b.design, axes)
    return out


def mirror_images(sc: Scenario, q: np.ndarray, w: np.ndarray | None, R: np.ndarray | None,
                  design: str | None, axes: list[tuple[str, float]]
                  ) -> list[tuple[np.ndarray, tuple | None]]:
    """Mirror images of the hover point ``q`` with beams ``w`` (K, M), ``R`` (M, M) of
    ``design``: (point, warm beams) with the beams of the mirrored users swapped (with a
    vertical ULA the channel depends on the distance only, so these beams give the mirror point
    exactly the same rates), for every axis and both axes together. Warm beams are None without
    beams or for sensing-only (no user beams to swap)."""
    out = []
    for sel in ([0], [1], [0, 1]) if len(axes) == 2 else ([0],):
        p, perm = q.copy(), np.arange(sc.K)
        for j in sel:
            name, c = axes[j]
            i = 0 if name == "x" else 1
            p = _reflect(p, i, c)
            perm = _user_permutation(sc, i, c, 1e-6)[perm]
        if np.linalg.norm(p - q) <= 1e-6:
            continue
        warm = None
        if w is not None and design != "sensing-only":
            warm = (w[np.argsort(perm)], R)
        out.append((p, warm))
    return out


def _evaluate_mirror(cand, sc: Scenario, design: Design, method: Method,
                     within=None) -> Evaluation | None:
    p, warm = cand
    if within is not None and not within(p[None, :])[0]:
        return None
    ev = evaluate_location(sc, p, design, method, warm)
    return ev if np.isfinite(ev.objective) else None


def _distinct_optima(evals: list[Evaluation], min_dist_m: float) -> list[Evaluation]:
    evals = sorted([e for e in evals if np.isfinite(e.objective)], key=lambda e: -e.objective)
    if not evals:
        return []
    best = evals[0].objective
    tol = OPTIMA_RTOL * max(abs(best), 1e-12)
    out: list[Evaluation] = []
    for e in evals:
        if best - e.objective > tol:
            break
        if all(np.linalg.norm(e.q - o.q) > min_dist_m for o in out):
            out.append(e)
    return out


def with_mirror_optima(optima: list[Evaluation], images: list[Evaluation | None],
                       sc: Scenario, design: Design, method: Method,
                       axes: list[tuple[str, float]], within=None) -> list[Evaluation]:
    """The distinct optima among ``optima`` and their evaluated mirror ``images`` (best first;
    ``axes`` the layout's :func:`mirror_axes`).

    Optima closer than 1.5 search steps count as one (:func:`_distinct_optima`), except a
    mirror image near its original: an optimum a few metres off the axis and its image are
    two optima when the objective dips between them. The point half-way (on the axis) is
    evaluated (warm from the kept optimum's beams): if it is lower than both by more than
    :data:`SADDLE_RTOL`, the image is reported too, after the others (the best stays first, so
    the plan's point does not change). Images within :data:`IMAGE_MIN_M` are the same optimum.
    """
    images = [e for e in images if e is not None]
    kept = _distinct_optima(optima + images, 1.5 * sc.search_step_m)
    if not kept:
        return kept
    best = kept[0].objective
    extra: list[Evaluation] = []
    for e in sorted(optima + images, key=lambda e: -e.objective):
        if best - e.objective > OPTIMA_RTOL * abs(best):
            break
        if any(e is k for k in kept):
            continue
        near = min(kept, key=lambda k: float(np.linalg.norm(k.q - e.q)))
        if min(np.linalg.norm(o.q - e.q) for o in kept + extra) <= IMAGE_MIN_M:
            continue
        if not _is_mirror_pair(sc, near.q, e.q, axes):
            continue
        mid = 0.5 * (near.q + e.q)
        if within is not None and not within(mid[None, :])[0]:
            continue
        b = near.beams
        warm = None if b is None or design == "sensing-only" else (b.w, b.R)
        m = evaluate_location(sc, mid, design, method, warm)
        if m.objective < min(near.objective, e.objective) - SADDLE_RTOL * abs(best):
            extra.append(e)
    return kept + extra


def _is_mirror_pair(sc: Scenario, a: np.ndarray, b: np.ndarray,
                    axes: list[tuple[str, float]]) -> bool:
    return any(np.linalg.norm(p - b) <= 1e-6
               for p, _ in mirror_images(sc, np.asarray(a, float), None, None, None, axes))


def _centred_grid(sc: Scenario, step: float) -> np.ndarray:
    """The ``step`` grid over the search area, its leftover margin split equally on both
    sides of each axis (the grid is mirror-symmetric when the area is)."""
    g = sc.search_grid(step)
    span = np.array([sc.search_x_m[1] - sc.search_x_m[0], sc.search_y_m[1] - sc.search_y_m[0]])
    used = g.max(axis=0) - g.min(axis=0)
    return g + 0.5 * np.maximum(span - used, 0.0)


def _mirror_copy(ev: Evaluation, p: np.ndarray, sc: Scenario,
                 axes: list[tuple[str, float]]) -> Evaluation | None:
    """``ev`` carried to its mirror image ``p``: the same value, the mirrored users' beams
    swapped (:func:`mirror_candidates`; the same rates exactly), no multipliers."""
    for img, warm in mirror_candidates(sc, [ev], axes):
        if np.linalg.norm(img - p) > 1e-6:
            continue
        q = np.asarray(p, dtype=float)
        b = ev.beams
        if b is not None:
            b = dataclasses.replace(b, q=q, w=b.w if warm is None else warm[0],
                                    sensing_dual=None)
        return Evaluation(q=q, objective=ev.objective, gamma_max=ev.gamma_max, beams=b)
    return None


def _coarse(grid: np.ndarray, axes, fn, chunks_of, workers, label: str,
            sc: Scenario) -> tuple[list[Evaluation], int]:
    """``fn`` over the grid's chunks, one solve per mirror pair of grid points; (evaluations
    of every grid point, solves)."""
    cache = _Cache(sc, axes)
    first: dict[tuple, int] = {}
    for i, p in enumerate(grid):
        first.setdefault(cache.key(p), i)
    uniq = sorted(first.values())
    solved = [e for part in pmap(fn, chunks_of(grid[uniq]), workers=workers, description=label)
              for e in part]
    by_key = {cache.key(e.q): e for e in solved}
    out = []
    for p in grid:
        e = by_key[cache.key(p)]
        if np.linalg.norm(e.q - p) > 1e-6:
            e = _mirror_copy(e, p, sc, axes)
        out.append(e)
    return out, len(uniq)


def plan_hover(sc: Scenario, design: Design = "isac", *, method: Method = "fast",
               exhaustive: bool = False, coarse_factor: int = 4, candidates: int = 4,
               workers: int | None = None,
               within: Callable[[np.ndarray], np.ndarray] | None = None,
               warm_refinement: bool = False, polish: bool = True,
               screen_steps: int | None = None) -> Solution:
    """Solve (P1) by 2D search; returns a hover Solution (N = 1, ``mode="hover"``).

    ``polish=False`` skips the continuous pattern search below ``search.step_m`` (results on
    the step_m lattice; the mobile planner's dynamics-aware start needs no more).

    ``within`` restricts the search to the points (P, 2) [m] it maps to True (picklable; the
    mobile planner passes the region a trajectory can reach). ``screen_steps``: SCA iterations
    of the coarse screen (0: no screen; default :data:`SCREEN_STEPS` from
    :data:`SCREEN_FROM_M` antennas on, else 0; never with ``exhaustive``).

    Raises
    ------
    InfeasibleProblem
        when no searched location meets Gamma; the message gives the largest Gamma_max found
        on the grid and where.
    """
    t0 = time.perf_counter()
    step = sc.search_step_m if exhaustive else sc.search_step_m * coarse_factor
    axes = [] if exhaustive else mirror_axes(sc)
    # The coarse grid is centred in the search area: on a symmetric layout it is then
    # symmetric too, and a point and its mirror image share one solve.
    grid = sc.search_grid(step) if exhaustive else _centred_grid(sc, step)
    if within is not None:
        grid = grid[within(grid)]
        if len(grid) == 0:
            raise InfeasibleProblem("the search region is empty: no grid point of search.area_m "
                                    "lies where the UAV can go")
    if screen_steps is None:
        screen_steps = SCREEN_STEPS if sc.M >= SCREEN_FROM_M else 0
    screen = screen_steps > 0 and not exhaustive and design != "sensing-only"

    def chunks_of(points):
        return np.array_split(points, max(1, min(len(points), 8 * (workers or 2))))
    fn = functools.partial(_evaluate_points, sc=sc, design=design, method=method,
                           rtol=None if exhaustive else COARSE_RTOL,
                           max_iter=screen_steps if screen else None)
    label = ("P1 exhaustive search" if exhaustive else
             "P1 coarse screen" if screen else "P1 coarse search")
    evals, n_eval = _coarse(grid, axes, fn, chunks_of, workers, label, sc)
    n_continued = 0
    if screen:
        ranked = sorted([e for e in evals if np.isfinite(e.objective)], key=lambda e: -e.objective)
        keep = _drop_mirrored(ranked, axes, sc)[:SCREEN_KEEP]
        cont = functools.partial(_continue, sc=sc, design=design, method=method,
                                 rtol=COARSE_RTOL)
        done = {id(e): c for e, c in zip(keep, pmap(cont, keep, workers=workers,
                                                        description="P1 screened points"))}
        n_continued = len(keep)
        # The points not kept stay in ``evals`` (for the infeasibility message) with their
        # screened values, which rank below the kept ones.
        evals = [done.get(id(e), e) for e in evals]
    feasible = [e for e in evals if np.isfinite(e.objective)]
    if not feasible:
        g = np.array([e.gamma_max for e in evals])
        i = int(np.argmax(g))
        sens = min_sensing_power(sc, evals[i].q, method)
        err = infeasible_here(sc, sens, sc.gamma)
        raise InfeasibleProblem(
            f"no location of the search area meets Gamma = {10 * math.log10(sc.gamma):.2f} dB: "
            f"the largest feasible Gamma is {sens.gamma_max_db:.2f} dB at "
            f"({evals[i].q[0]:.1f}, {evals[i].q[1]:.1f}) m (lower radio.gamma_db or raise "
            f"radio.max_power_w)", gamma_max=err.gamma_max, where_m=err.where_m)

    if exhaustive:
        finals = feasible
    else:
        if screen:      # only the continued points compete; one of each mirror pair
            ranked = sorted([done[k] for k in done], key=lambda e: -e.objective)
            ranked = _drop_mirrored(ranked, axes, sc)
        else:       # one of each mirror pair (the image climbs the image of the same hill)
            ranked = _drop_mirrored(sorted(feasible, key=lambda e: -e.objective), axes, sc)
        top = ranked[0].objective
        starts = ranked[:candidates] + [e for e in ranked[candidates:]
                                        if top - e.objective <= 1e-3 * abs(top)]
        ref = functools.partial(_refine, sc=sc, design=design, method=method, spacing_m=step / 2,
                                within=within, warm_starts=warm_refinement)
        if screen:
            starts = starts[:SCREEN_CANDIDATES]
        if warm_refinement:
            results = pmap(ref, starts, workers=workers, description="P1 refinement")
        else:
            # One start after the other, the neighbours of each compass step in parallel, all
            # sharing one cache of the cold solves (the coarse ones too; of a screen only the
            # continued ones, the others stopped early): starts climb the same hills (on
            # paper.toml three of four end at the same point) and, on a symmetric layout,
            # mirror images cost one solve.
            cache = _Cache(sc, axes)
            for e in (list(done.values()) if screen else evals):
                cache.put(e)
            results = [_compass_parallel(e, sc, design, method, step / 2, sc.search_step_m,
                                         within, False, workers, cache) for e in starts]
        finals = [r[0] for r in results]
        n_eval += sum(r[1] for r in results)
        # The search compared locations at the coarse tolerance; solve the winners fully.
        top = max(e.objective for e in finals)
        win, won = [], _Cache(sc, axes)
        for i, e in enumerate(finals):      # one solve per point (and mirror pair)
            if top - e.objective <= 10 * OPTIMA_RTOL * abs(top) and won.get(e.q) is None:
                win.append(i)
                won.put(e)
        full = functools.partial(_evaluate_points, sc=sc, design=design, method=method, rtol=None)
        solved = pmap(full, [finals[i].q[None, :] for i in win], workers=workers,
                      description="P1 optima")
        # (the others are more than 10 x OPTIMA_RTOL below, or repeat a winner or its image,
        # which the mirror evaluation below re-makes)
        finals = [ev for (ev,) in solved]
    optima = _distinct_optima(finals, 1.5 * sc.search_step_m)
    # Below the grid: the best optima are polished by a continuous pattern search, then every
    # optimum's mirror image (on a symmetric layout) is evaluated, not assumed.
    # (``exhaustive`` is the grid search by definition: neither is done there.)
    n_polish = n_mirror = 0
    final_step = None
    if screen or (polish and not exhaustive):
        # one of each mirror pair; the mirror evaluation below makes the other (polishing both
        # of a pair doubles the work for the same optima: with a vertical ULA the objective is
        # exactly mirror-symmetric, and the polish compares all 8 neighbours of its centre)
        optima = _drop_mirrored(optima, axes, sc)
    if not exhaustive and polish:
        polish_fn = functools.partial(_polish, sc=sc, design=design, method=method,
                                      spacing_m=sc.search_step_m / 2, within=within)
        n_workers = default_workers() if workers is None else max(1, int(workers))
        if screen or len(optima) < n_workers:      # the neighbours of each step in parallel
            polished = [polish_fn(e, parallel=True, workers=workers) for e in optima]
        else:
            polished = pmap(polish_fn, optima, workers=workers, description="P1 polish")
        optima = [ev for ev, _, _ in polished]
        n_polish = sum(n for _, n, _ in polished)
        final_step = max(h for _, _, h in polished)
    if axes:
        mirrors = mirror_candidates(sc, optima, axes)
        mev = pmap(functools.partial(_evaluate_mirror, sc=sc, design=design, method=method,
                                     within=within),
                   mirrors, workers=workers, description="P1 mirror images")
        n_mirror = len(mev)
        optima = with_mirror_optima(optima, mev, sc, design, method, axes, within)
    best = optima[0]
    b = best.beams
    return Solution.build(
        sc, best.q[None, :], b.w[None], b.R[None], design=design, mode="hover",
        gamma=b.gamma, iterations=b.iterations, history=b.history,
        solve_s=time.perf_counter() - t0, feasible=True,
        hover_optima=HoverOptima(points_m=tuple(tuple(o.q.tolist()) for o in optima),
                                 objectives=tuple(o.objective for o in optima)),
        diagnostics={"locations_evaluated": n_eval, "method": method, "exhaustive": exhaustive,
               "coarse_step_m": step, "gamma_max_db_at_hover": 10 * math.log10(best.gamma_max)
               if np.isfinite(best.gamma_max) else None,
               "polish_final_step_m": final_step, "polish_tol_m": POLISH_TOL_M,
               "polish_evaluations": n_polish, "mirror_axes": [list(a) for a in axes],
               "mirror_evaluations": n_mirror, "screen_steps": screen_steps if screen else 0,
               "screened_continued": n_continued})


def solve_beams(sc: Scenario, q, design: Design = "isac", *, method: Method = "fast") -> Solution:
    """Beams at one given location: a Solution with N = 1 (``mode="hover"``)."""
    t0 = time.perf_counter()
    q = np.asarray(q, dtype=float).reshape(2)
    r = optimize_beams(sc, q, method=method, design=design)
    return Solution.build(sc, q[None], r.w[None], r.R[None], design=design, mode="hover",
                          gamma=r.gamma, iterations=r.iterations, history=r.history,
                          solve_s=time.perf_counter() - t0,
                          diagnostics={"method": method, "status": r.status})
